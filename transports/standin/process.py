"""The stand-in in its own process, as the real sensor is its own computer.

In one process the stand-in's threads (render, camera, FPGA pipeline, ARM, daemon) and the ground
station's (links, hub, GUI) share one interpreter lock: on two cores the monitor then received
160 CELLS records/s instead of 350. `StandInProcess` runs `StandIn` in a child interpreter
(``python -m transports.standin.process FD``) and keeps only the links in the caller's process:
CELLS on the stand-in's pty, frames over UDP, the CAN bus through the stand-in's slcan tap (a pty),
exactly as the ground station meets the hardware.

Control and the simulator's truth travel over a socket pair as JSON arrays, one per
length-prefixed message (multiprocessing.connection's framing, bytes only; the options go as JSON
too, the trajectory as its description, `Trajectory.describe`, the camera options as theirs):

    child -> parent   ("ready", serial_path, control_address, can_tap_path)   once, after construction
                      ("error", sentence)                                      construction failed
                      ("truth", [row, ...])                                    every TRUTH_BATCH frames,
                                                                               a row of TRUTH_FIELDS per frame
                      ("pacing", counters)                                     every second while running
                      ("halted", counters)                                     after "halt" and the drain
    parent -> child   ("start",), ("halt",), ("stop",)

The child stops by itself when the parent goes away (the socket closes), so it never outlives a
killed ground station.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection

from sensor_core.simulator import CameraOptions, Truth
from sensor_core.trajectory import trajectory_from_description

from ..links.registry import LinkSpec, link_spec
from ..threads import NamedThread

from .daemon import StreamSettings
from . import kernels
from .camera_process import end_with_parent
from .faults import Faults
from .runner import StandInOptions

log = logging.getLogger(__name__)

#: one frame's truth on the wire from the child: seq, the sensor's t_us, the simulation's time,
#: camera 0's equatorial rotation, the vehicle's state, and each camera's median depth (inf: at infinity)
TRUTH_FIELDS = ("seq", "t_us", "t_s", "axis_deg", "rate_dps", "position_ned", "velocity_ned", "quaternion",
                "body_rates_frd", "median_depth_m")


@dataclass(frozen=True, slots=True)
class TruthRow:
    """The simulator's truth of one frame as the parent receives it (TRUTH_FIELDS)."""

    seq: int
    t_us: int
    t_s: float
    axis_deg: float
    rate_dps: float
    position_ned: tuple[float, float, float]
    velocity_ned: tuple[float, float, float]
    quaternion: tuple[float, float, float, float]       # w, x, y, z: body FRD -> NED
    body_rates_frd: tuple[float, float, float]          # rad/s
    median_depth_m: tuple[float, ...]                   # per camera

    @classmethod
    def of(cls, seq: int, t_us: int, truth: Truth, depths) -> "TruthRow":
        s = truth.state
        return cls(int(seq), int(t_us), float(truth.t_s), float(truth.axis_deg), float(truth.rate_dps),
                   tuple(map(float, s.position_ned)), tuple(map(float, s.velocity_ned)), s.quaternion(),
                   tuple(map(float, s.body_rates_frd)), tuple(map(float, depths)))

    def to_list(self) -> list:
        return [self.seq, self.t_us, self.t_s, _json_number(self.axis_deg), self.rate_dps, list(self.position_ned),
                list(self.velocity_ned), list(self.quaternion), list(self.body_rates_frd),
                [_json_number(d) for d in self.median_depth_m]]

    @classmethod
    def from_list(cls, row: list) -> "TruthRow":
        seq, t_us, t_s, axis, rate, p, v, q, w, depths = row
        return cls(int(seq), int(t_us), float(t_s), _number(axis), float(rate), tuple(p), tuple(v), tuple(q), tuple(w),
                   tuple(_number(d, math.inf) for d in depths))


def _json_number(x: float):
    """NaN and inf as null: the stream is JSON."""
    return x if math.isfinite(x) else None


def _number(x, none: float = math.nan) -> float:
    return none if x is None else float(x)

PACING_PERIOD_S = 1.0          # the child reports its counters this often while it runs
TRUTH_BATCH = 16               # frames of truth per message (46 ms): one send per frame cost the sensor's thread a syscall
START_TIMEOUT_S = 60.0          # imports, scene synthesis and the kernels' cache load, on a slow machine
HALT_TIMEOUT_S = 15.0


def options_to_json(options: StandInOptions) -> str:
    fields = dataclasses.asdict(dataclasses.replace(options, motion=None, camera=CameraOptions()))
    fields["motion"] = None if options.motion is None else options.motion.describe()
    fields["camera"] = options.camera.describe()
    return json.dumps(fields)


def options_from_json(text: str) -> StandInOptions:
    fields = json.loads(text)
    motion = fields.pop("motion")
    if motion is not None:
        motion = trajectory_from_description(motion)
    return StandInOptions(**{**fields, "motion": motion, "udp_targets": [tuple(t) for t in fields["udp_targets"]],
                             "stream": StreamSettings(**fields["stream"]), "faults": Faults(**fields["faults"]),
                             "camera": CameraOptions.from_description(fields["camera"])})


def _send_json(conn: Connection, message) -> None:
    conn.send_bytes(json.dumps(message).encode())


def _recv_json(conn: Connection):
    return json.loads(conn.recv_bytes())


class StandInProcess:
    """`StandIn` in a child process. ``on_truth(TruthRow)`` is called on a reader thread for every
    simulated frame. ``counters`` holds the child's figures, updated every second
    while it runs and final after `halt`
    (``cells_records`` of every camera, ``estimates``, ``serial_write_errors``, ``frames``, ``late_frames``, ``frame_rate_hz``, ``can_frames_sent``,
    ``can_tap_frames``, ``can_tap_dropped``, ``udp_frames_sent``, ``udp_frames_late``: stream ticks a camera had no new
    frame for, ``drained``)."""

    def __init__(self, options: StandInOptions, on_truth=None, start_timeout: float = START_TIMEOUT_S):
        if options.serial not in ("pty", None) or options.can_interface != "virtual":
            raise ValueError("a stand-in process writes to its own pty and keeps its CAN bus inside; "
                             "use sensor-standin for real ports and interfaces")
        payload = options_to_json(options).encode()
        self.on_truth = on_truth
        self.truth_errors = 0                       # truth rows on_truth raised on (logged once)
        self.counters: dict = {}
        self._notices: list[str] = []              # what the child says the user should know (`notices`)
        self._stopping = False                      # halt/stop asked for: the child's end is no failure
        self._halted = threading.Event()
        self._lock = threading.Lock()
        ours, theirs = socket.socketpair()
        self._conn = Connection(ours.detach())
        # its own process group: Ctrl-C at a terminal signals the foreground group, i.e. the ground
        # station only, which then stops the child in order (before, the child died first of the
        # SIGINT, and the station's links raised on the dead pty and socket); it ends when our end
        # of the socket pair closes, so it never outlives us
        self._proc = subprocess.Popen([sys.executable, "-m", "transports.standin.process", str(theirs.fileno())],
                                      pass_fds=(theirs.fileno(),), stdin=subprocess.DEVNULL, process_group=0)
        theirs.close()
        try:
            self._conn.send_bytes(payload)
            started = self._conn.poll(start_timeout)
        except BaseException:                       # Ctrl-C while it starts: it goes with us, at once
            self.kill()
            raise
        if not started:
            self.kill()
            raise ValueError(f"the simulated sensor did not start within {start_timeout:.0f} s")
        try:
            first = _recv_json(self._conn)
        except (EOFError, OSError, ValueError):
            self.kill()
            raise ValueError("the simulated sensor's process ended while starting (see its message above)") from None
        if first[0] == "error":
            self.kill()
            raise ValueError(first[1])
        _, self.serial_path, control, self.can_tap_path = first
        self.control_address = tuple(control)
        self._mavlink = options.mavlink
        self._reader = NamedThread(target=self._read, name="standin-process", daemon=True)
        self._reader.start()

    def station_links(self, host: str = "127.0.0.1") -> tuple[LinkSpec, ...]:
        """The links a station opens to this device, as it would to the sensor's boards: the frames
        on UDP (received on `host`, any free port, subscribed on the daemon's control port), the
        CELLS on the stand-in's pty, the CAN bus on its slcan tap, and the flight controller where
        the device sends MAVLink (`StandInOptions.mavlink` udpout:HOST:PORT: the station listens there)."""
        links = [link_spec("udp", f"{host}:0", daemon=f"{self.control_address[0]}:{self.control_address[1]}"),
                 link_spec("serial", self.serial_path), link_spec("slcan", self.can_tap_path)]
        if self._mavlink:
            links.append(link_spec("mavlink", self._mavlink.replace("udpout:", "udpin:", 1)))
        return tuple(links)

    def _send(self, *message) -> None:
        with self._lock:
            try:
                _send_json(self._conn, message)
            except OSError:
                pass                                # the child is gone; stop() reaps it

    def _read(self) -> None:
        while True:
            try:
                message = _recv_json(self._conn)
            except (EOFError, OSError, ValueError):
                self._halted.set()
                return
            if message[0] == "truth":
                if self.on_truth is not None:
                    for row in message[1]:
                        try:
                            self.on_truth(TruthRow.from_list(row))
                        except Exception:           # one bad row must not end this reader (pacing, halt)
                            self.truth_errors += 1
                            if self.truth_errors == 1:
                                log.exception("the simulated sensor's truth row %r could not be taken", row[:3])
            elif message[0] == "pacing":
                self.counters = message[1]
            elif message[0] == "notice":
                with self._lock:
                    self._notices.append(message[1])
            elif message[0] == "halted":
                self.counters = message[1]
                self._halted.set()

    def start(self) -> "StandInProcess":
        self._send("start")
        return self

    def notices(self) -> list[str]:
        """The sentences the device said since the last call (that it compiles its kernels on a
        first run, and how long that took)."""
        with self._lock:
            said, self._notices = self._notices, []
        return said

    def halt(self) -> dict:
        """Stops producing and waits until what was written is read (the links must still run);
        returns the counters."""
        self._stopping = True
        self._send("halt")
        self._halted.wait(HALT_TIMEOUT_S)
        return self.counters

    def stop(self) -> None:
        """Ends the child (after `halt` if it was not called); calling it again does nothing."""
        if self._proc.poll() is None:
            if not self._halted.is_set():
                self.halt()
            self._send("stop")
            try:
                self._proc.wait(10.0)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
        self._conn.close()

    def kill(self) -> None:
        """Ends the child at once, without halting it (an interrupt while the station starts)."""
        self._stopping = True
        self._proc.kill()
        self._proc.wait()
        self._conn.close()

    @property
    def alive(self) -> bool:
        return self._proc.poll() is None

    def failure(self) -> str | None:
        """A sentence if the child ended without being asked to (a crash, a kill), else None."""
        status = self._proc.poll()
        if status is None or self._stopping:
            return None
        how = f"killed by signal {-status}" if status < 0 else f"exit status {status}"
        return f"the simulated sensor's process ended ({how})"


def _child(fd: int) -> int:
    end_with_parent()
    from .runner import StandIn
    conn = Connection(fd)
    lock = threading.Lock()

    def send(*message) -> None:
        with lock:
            try:
                _send_json(conn, message)
            except OSError:
                pass                                # the parent went away: the command loop ends

    try:
        standin = StandIn(options_from_json(conn.recv_bytes().decode()))
    except (ValueError, OSError, TypeError, KeyError) as exc:
        send("error", str(exc))
        return 2
    truth: list = []

    def on_truth(seq, t_us, frame_truth, depths) -> None:          # on the sensor's thread
        truth.append(TruthRow.of(seq, t_us, frame_truth, depths).to_list())
        if len(truth) >= TRUTH_BATCH:
            send("truth", truth[:])
            truth.clear()

    standin.on_truth = on_truth
    send("ready", standin.serial_path, standin.daemon.control_address, standin.can_tap_path)
    def counters() -> dict:
        tap = standin.can_tap
        return {"cells_records": standin.arm.records, "estimates": standin.arm.estimates,
                "serial_write_errors": standin.arm.write_errors,
                "frames": standin.pacing.frames, "late_frames": standin.pacing.late_frames,
                "max_lateness_ms": standin.pacing.max_lateness_ms, "frame_rate_hz": standin.pacing.rate_hz(),
                "can_frames_sent": standin.can_frames_sent,
                "can_tap_frames": tap.frames if tap else 0, "can_tap_dropped": tap.dropped if tap else 0,
                "udp_frames_sent": standin.daemon.frames_sent, "udp_frames_late": standin.daemon.frames_late}

    running = False
    compiling = len(kernels.uncached())            # a first run: its first frame waits for the compiler
    started = 0.0
    try:
        while True:
            try:
                if not conn.poll(PACING_PERIOD_S):
                    if running:                     # the sensor's own figures, live, once a second
                        send("pacing", counters())
                        if compiling and standin.pacing.frames:
                            send("notice", f"the simulated sensor compiled its kernels in "
                                           f"{time.monotonic() - started:.0f} s (cached now for later runs)")
                            compiling = 0
                    continue
                command = _recv_json(conn)[0]
            except (EOFError, OSError, ValueError):
                return 0                            # the parent went away
            if command == "start":
                running, started = True, time.monotonic()
                if compiling:
                    send("notice", f"the simulated sensor is compiling {compiling} kernels before its first frame "
                                   f"(their cache is cold: a first run; `make` fills it at install)")
                standin.start()
            elif command == "halt":
                standin.halt()
                if truth:                           # the sensor's thread has stopped: the rest is ours
                    send("truth", truth[:])
                    truth.clear()
                running = False
                drained = standin.drain()
                send("halted", {**counters(), "drained": drained})
            elif command == "stop":
                return 0
    finally:
        standin.stop()


if __name__ == "__main__":
    sys.exit(_child(int(sys.argv[1])))
