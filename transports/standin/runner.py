"""The stand-in as one object: the simulated camera and FPGA stage paced at the frame rate,
the ARM stage behind a CAN bus, the camera daemon on UDP, the serial output on a pty or a port,
and optionally a CAN tap (the bus's frames as slcan text on a pty, for another process).
`transports.standin.process` runs it in a child process."""

from __future__ import annotations

import fcntl
import math
import os
import select
import termios
import threading
import time
import tty
from collections import deque
from dataclasses import dataclass, field

import can
import cv2
import numpy as np
import serial

from sensor_core import PipelineConfig
from sensor_core.config import EXPOSURE_S
from sensor_core.simulator import CameraOptions, Truth
from sensor_core.trajectory import ConstantRotation, Trajectory, make_trajectory, placed
from sensor_core.world import flight_volume

from .. import icd
from ..codecs import CanCellFrame
from ..sensor_time import check_clock_options
from ..threads import NamedThread
from .arm_board import ArmStage
from .camera_process import CameraFrame, CameraProcess
from .can_tap import SlcanTap
from .daemon import CameraDaemon, Snapshot, StreamSettings
from .faults import FaultInjector, Faults

JITTER_FRAMES = 2000            # inter-frame intervals kept for the pacing jitter
SERIAL_LAG_GRACE_S = 0.5       # how long the ARM's USB serial waits for a lagging host (pty: ~4 KB, 100 ms of records)
PTY_WAIT_S = 0.02              # how long a write waits for a lagging pty reader before giving up
EXPOSURE_US = EXPOSURE_S * 1e6  # paper 3.4: 2.85 ms per frame indoors
DEFAULT_MOTION = ConstantRotation(20.0, 60.0)


_MESSAGE_FIELDS = ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "channel",
                   "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator")


class _SentMessage(can.Message):
    """A frame the FPGA stage sends: what a bus node receives of it is a plain can.Message, field for
    field as `Message.__deepcopy__` makes it (its data a fresh bytearray), copied without the
    constructor and the nested deepcopy of every field (3.6 us a frame before, 1.9 after; the virtual
    bus copies each of the 8,400 frames a second of two cameras)."""

    __slots__ = ()

    def __deepcopy__(self, memo):
        copy = _new_message(can.Message)
        copy.timestamp, copy.arbitration_id, copy.is_extended_id = self.timestamp, self.arbitration_id, self.is_extended_id
        copy.is_remote_frame, copy.is_error_frame, copy.channel = self.is_remote_frame, self.is_error_frame, self.channel
        copy.dlc, copy.data, copy.is_fd, copy.is_rx = self.dlc, bytearray(self.data), self.is_fd, self.is_rx
        copy.bitrate_switch, copy.error_state_indicator = self.bitrate_switch, self.error_state_indicator
        return copy


_new_message = object.__new__
if set(can.Message.__slots__) != {"__weakref__", *_MESSAGE_FIELDS}:  # another python-can: its own deepcopy
    _SentMessage = can.Message                                  # noqa: F811


def _can_message(arbitration_id: int, data: bytes) -> can.Message:
    """A standard-id data frame whose payload stays the immutable ``bytes`` the codec made.

    The virtual bus deep-copies every frame it delivers (one copy per listening node), and
    ``deepcopy`` of the bytearray that ``can.Message`` makes of its data goes through the copy
    module's generic reduce-and-rebuild path: 10 us a frame, 0.1 ms of the frame loop per sensor frame. ``bytes`` is copied
    by reference; each receiver still gets a Message of its own with a fresh bytearray (the copy's
    constructor makes one), so what the ARM and any other node see is unchanged."""
    message = _SentMessage(arbitration_id=arbitration_id, is_extended_id=False, dlc=len(data))
    message.data = data
    return message


@dataclass
class StandInOptions:
    scene: str = "A"                            # the panorama, or the texture of a world's surfaces
    seed: int = 0
    motion: Trajectory | None = None            # the body's trajectory; None: `trajectory` by name
    world: str = "panorama"                     # sensor_core.world.WORLD_NAMES
    trajectory: str | None = None               # a trajectory's name (TRAJECTORY_NAMES) flown in the world's volume
    speed: float | None = None                  # the named flight's speed, m/s (None: its default)
    axis_deg: float = 20.0                      # the named gimbal trajectories' axis, rate, dwell and period
    rate_dps: float = 60.0
    dwell_s: float = 2.0
    period_s: float = 4.0
    camera: CameraOptions = field(default_factory=CameraOptions)   # the camera's departures from the ideal one
    serial: str | None = "pty"                  # "pty", a port path/URL, or None
    udp_targets: list = field(default_factory=list)
    control_port: int | None = icd.DAEMON_PORT
    stream: StreamSettings = field(default_factory=StreamSettings)
    can_interface: str = "virtual"
    can_channel: str | None = None              # default: a private virtual channel
    can_tap: str | None = None                  # "pty" or a port: the bus's frames as slcan text
    faults: Faults = field(default_factory=Faults)
    arithmetic: str = "float"
    realtime: bool = True
    cameras: int = 1                            # 2: camera 1 looks backward (docs/conventions.md section 9)
    serial_version: int = 2                     # ICD version of the ARM's serial records
    udp_version: int = icd.UDP_VERSION_V2       # ICD version of the camera daemon's datagrams
    estimator: str = "gradient"                 # the ARM's estimate in CELLS and ESTIMATE: sensor_core.config.ESTIMATORS
    mavlink: str | None = None                  # a pymavlink connection string: a simulated flight controller (autopilot.py)
    start_t_us: int = 0                         # the sensor clock at its first frame (a wrap of the u32 t_us in seconds)
    reboot_after_s: float | None = None         # the sensor reboots after this many seconds: seq and t_us from 0


@dataclass
class PacingStats:
    frames: int = 0
    late_frames: int = 0                # frames produced more than one period after their due time
    max_lateness_ms: float = 0.0
    first_frame_s: float | None = None  # perf_counter when the first and the newest frame were done
    last_frame_s: float | None = None
    _intervals: deque = field(default_factory=lambda: deque(maxlen=JITTER_FRAMES))   # bounded: it ran for hours

    def rate_hz(self) -> float:
        """Frames produced per second of wall time, first to newest frame (nan before two)."""
        if self.frames < 2 or self.last_frame_s == self.first_frame_s:
            return math.nan
        return (self.frames - 1) / (self.last_frame_s - self.first_frame_s)

    def jitter_ms(self) -> float:
        a = np.asarray(self._intervals)
        return float(a.std() * 1000) if a.size > 1 else math.nan


class SerialOut:
    """Where the ARM writes: the master side of a fresh pty, or an existing port or URL.

    `lag_grace_s` is how long a write waits for a reader that lags before it gives up: the ARM's
    USB CDC link waits for the host (USB flow control), so its records are not lost while the ground
    station is briefly descheduled; a CAN adapter does not wait (0: the tap drops whole frames at
    once). After a write that waited in vain, later writes fail at once until the reader takes data
    again, so a port that nobody reads costs the sender one wait, not one per record.

    A real port is written through its own (non-blocking) descriptor as the pty is: pyserial's
    write with write_timeout=0 spins while the port is full and then returns a partial count, which
    would cut a record on the wire. A URL handler without a descriptor is written by pyserial."""

    def __init__(self, spec: str, lag_grace_s: float = 0.0):
        self.master = None
        self.port = None
        self._fd = None                            # the descriptor written without blocking
        self.lag_grace_s = lag_grace_s
        self._stalled = False
        if spec == "pty":
            self.master, slave = os.openpty()
            tty.setraw(slave)                      # no newline translation of 0x0D / 0x0A
            tty.setraw(self.master)
            self._slave = slave                    # kept open so writes do not fail before a reader opens it
            self.path = os.ttyname(slave)
            os.set_blocking(self.master, False)
            self._fd = self.master
        else:
            try:
                self.port = serial.serial_for_url(spec, baudrate=icd.SERIAL_BAUD, write_timeout=0)
            except (serial.SerialException, ValueError, OSError) as exc:
                raise ValueError(f"cannot open serial port {spec}: {exc}") from None
            self.path = spec
            try:
                self._fd = self.port.fileno()
                os.set_blocking(self._fd, False)
            except (AttributeError, OSError, ValueError):     # socket://, loop://: pyserial writes
                self._fd = None

    def write(self, data: bytes) -> None:
        """Writes all of ``data`` or none of it (OSError) when the pty or port stays full for
        `lag_grace_s`. A write it took in part waits at least PTY_WAIT_S for room for the rest, so
        that records are not cut while a reader merely lags (if it still fails, the reader's decoder
        counts the cut record as malformed)."""
        if self._fd is not None:
            view = memoryview(data)
            deadline = None
            while view:
                try:
                    view = view[os.write(self._fd, view):]
                    self._stalled = False
                except BlockingIOError:
                    whole = len(view) == len(data)
                    if whole and (self._stalled or not self.lag_grace_s):
                        raise OSError("port full: nobody is reading") from None
                    if deadline is None:
                        deadline = time.monotonic() + (self.lag_grace_s if whole else max(PTY_WAIT_S, self.lag_grace_s))
                    remaining = deadline - time.monotonic()
                    if remaining <= 0 or not select.select([], [self._fd], [], remaining)[1]:
                        self._stalled = self._stalled or whole
                        raise OSError("port full: the reader lags") from None
        else:
            try:
                self.port.write(data)
            except serial.SerialTimeoutException:
                raise OSError("serial port full") from None

    def write_some(self, data) -> int:
        """Writes as much of ``data`` as the port takes now, without waiting; how much (0 when full).
        For a caller that keeps the rest itself (the CAN tap, which must not cut its lines). A real
        port is written through its descriptor, as a pty (see the class)."""
        if self._fd is not None:
            try:
                return os.write(self._fd, data)
            except BlockingIOError:
                return 0
        try:
            written = self.port.write(data)
        except serial.SerialTimeoutException:
            return 0
        return len(data) if written is None else written

    def read_available(self) -> bytes:
        """What the other end wrote to us (an slcan host's commands), without waiting; b"" if nothing."""
        if self.master is not None:
            try:
                return os.read(self.master, 4096)
            except BlockingIOError:
                return b""
        waiting = self.port.in_waiting
        return self.port.read(waiting) if waiting else b""

    def unread(self) -> int:
        """Bytes written to the pty that its reader has not read yet (0 for a real port, whose
        driver owns its buffer)."""
        if self.master is None:
            return 0
        try:
            return int.from_bytes(fcntl.ioctl(self._slave, termios.FIONREAD, b"\0\0\0\0"), "little")
        except OSError:
            return 0

    def close(self) -> None:
        if self.master is not None:
            os.close(self.master)
            os.close(self._slave)
            self.master = None
        if self.port is not None:
            self.port.close()
            self.port = None
        self._fd = None


def resolve_motion(o: StandInOptions) -> Trajectory:
    """The trajectory the options name, in their world: `motion` if given, else `trajectory` by name in
    the world's flight volume, else a constant rotation; a gimbal turns at the volume's centre."""
    volume = flight_volume(o.world)
    if o.motion is not None:
        return placed(o.motion, volume)
    if o.trajectory is not None:
        return make_trajectory(o.trajectory, volume, speed=o.speed, seed=o.seed, axis_deg=o.axis_deg,
                               rate_dps=o.rate_dps, dwell_s=o.dwell_s, period_s=o.period_s)
    return placed(DEFAULT_MOTION, volume)


class StandIn:
    def __init__(self, options: StandInOptions):
        # OpenCV splits each remap of the renderer over a pool of worker threads that spin while
        # they wait: on 2 cores that cost 0.65 ms of CPU a frame (1.56 ms instead of 0.91 ms for the
        # whole simulated camera). The sensor's stages have threads or processes of their own
        # (a camera process sets the same, camera_process.py).
        cv2.setNumThreads(1)
        self.options = o = options
        if o.cameras not in (1, 2):
            raise ValueError(f"the sensor has 1 or 2 cameras, got {o.cameras!r}")
        check_clock_options(o.start_t_us, o.reboot_after_s)
        self.config = PipelineConfig(arithmetic=o.arithmetic, estimator=o.estimator)
        self.motion = motion = resolve_motion(o)
        self.fps = self.config.fps
        self.frame_index = 0
        # the sensor's own clock: its frames since its boot (seq) and t_us from start_t_us; a simulated
        # reboot starts both again from 0 (the world, the cameras and the truth's time go on)
        self._boot_index = 0
        self._start_t_us = o.start_t_us
        self._reboot_index = None if o.reboot_after_s is None else max(1, round(o.reboot_after_s * self.fps))
        self.reboots = 0
        # every camera steps in a process of its own (camera_process.py), started first so that they
        # build their worlds meanwhile: measured with one camera, 12-s recordings, the panorama 349.5
        # records/s against 329.0 in the frame loop's thread, the room 339.5 against 266.6
        self._cameras = [CameraProcess((o.world, o.scene, o.seed), motion, o.seed, self.config, camera, o.camera)
                         for camera in range(o.cameras)]
        self.autopilot = None
        try:
            self._build(o)
        except BaseException:
            self._stop_cameras()
            if self.autopilot is not None:
                self.autopilot.stop()
            raise

    def _build(self, o: StandInOptions) -> None:
        if o.mavlink:
            try:
                from .autopilot import SimulatedAutopilot  # pymavlink only when asked for
            except ImportError as exc:
                raise ValueError(f"a simulated flight controller needs pymavlink: {exc}") from None
            # the same motion and seed as the cameras, on the cameras' time (`motion_time`)
            self.autopilot = SimulatedAutopilot(o.mavlink, self.motion, o.seed, motion_clock=self.motion_time)
        self.faults = FaultInjector(o.faults)
        # each camera its own bus into the ARM (private virtual channels), or all on the one bus given
        base = o.can_channel or f"vs-standin-{os.getpid()}-{id(self)}"
        self.can_channels = [base] if o.can_channel else [f"{base}-cam{i}" for i in range(o.cameras)]
        self.fpga_buses, self.arm_buses = [], []
        try:
            for channel in self.can_channels:
                self.fpga_buses.append(can.Bus(interface=o.can_interface, channel=channel))
                self.arm_buses.append(can.Bus(interface=o.can_interface, channel=channel))
        except (can.CanError, OSError, ValueError, ImportError) as exc:
            self._shutdown_buses()
            raise ValueError(f"cannot open CAN interface {o.can_interface}:{channel}: {exc}") from None
        self.serial_out = SerialOut(o.serial, SERIAL_LAG_GRACE_S) if o.serial else None
        self.can_tap = SlcanTap(SerialOut(o.can_tap)) if o.can_tap else None
        self._camera_state = [{"gain": 1.0, "mean_pixel": 0.0, "exposure_us": EXPOSURE_US, "gain_at_limit": False}
                              for _ in range(o.cameras)]
        self.arm = ArmStage(self.arm_buses, self.serial_out.write if self.serial_out else (lambda b: None),
                            self.config, lambda: self._camera_state, self.faults.serial, cameras=o.cameras,
                            version=o.serial_version)
        self.arm.start_t_us = o.start_t_us
        self.daemon = CameraDaemon(o.stream, o.udp_targets, o.control_port, self.faults, udp_version=o.udp_version)
        self.pacing = PacingStats()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.can_frames_sent = 0
        self.on_truth = None                    # optional callback(seq, t_us, Truth, [median depth per camera]) per frame
        try:
            for camera in self._cameras:
                camera.wait_ready()
        except RuntimeError as exc:
            self._shutdown_buses()
            self.daemon.sock.close()
            raise ValueError(str(exc)) from None

    def _stop_cameras(self) -> None:
        for camera in self._cameras:
            camera.stop()

    def motion_time(self, clock_s: float) -> float | None:
        """The trajectory's time at perf_counter time clock_s, on the cameras' clock: the newest
        frame's time plus the clock time since it was done, at most one frame period (None before
        the first frame). When the frame loop keeps up it is the clock since the loop's start; when
        it falls behind (a world slower to render than real time) the flight controller's gyro and
        position stay with the frames instead of running ahead of them."""
        last = self.pacing.last_frame_s
        if last is None:
            return None
        frames = self.pacing.frames                       # done; the newest is frame frames - 1 (before a reboot too)
        return (frames - 1) / self.fps + min(clock_s - last, 1.0 / self.fps)

    @property
    def can_channel(self) -> str:
        """Camera 0's bus (the only one with one camera)."""
        return self.can_channels[0]

    def _shutdown_buses(self) -> None:
        for bus in self.fpga_buses + self.arm_buses:
            bus.shutdown()
        self.fpga_buses, self.arm_buses = [], []

    @property
    def serial_path(self) -> str | None:
        return self.serial_out.path if self.serial_out else None

    @property
    def can_tap_path(self) -> str | None:
        return self.can_tap.path if self.can_tap else None

    def start(self) -> "StandIn":
        self.daemon.start()
        if self.autopilot is not None:
            self.autopilot.start()
        self._thread = NamedThread(target=self._run, name="standin-fpga", daemon=True)
        self._thread.start()
        return self

    def halt(self) -> None:
        """Stops producing (camera/FPGA, daemon, then the ARM once it has taken the frames still on
        the bus) but keeps the ports open, so readers can still take what was written (`drain`)."""
        if getattr(self, "_halted", False):
            return
        self._halted = True
        self._stop.set()
        if self._thread is not None:
            # the frame being made; before the first one (a first run compiling its kernels, for
            # seconds) nothing was written yet, and a Ctrl-C must not wait for the compiler
            self._thread.join(5.0 if self.pacing.frames else 0.2)
        self.daemon.stop()
        if self.autopilot is not None:
            self.autopilot.stop()
        deadline = time.monotonic() + 1.0           # the ARM takes the frames still on the bus
        self.arm.poll()
        while self.arm.can_frames < self.can_frames_sent and time.monotonic() < deadline:
            time.sleep(0.002)
            self.arm.poll()

    def drain(self, timeout: float = 2.0) -> bool:
        """Waits until the readers of the serial pty and of the CAN tap have read every byte written;
        False if they did not within `timeout` (nobody reading). Real ports count as read."""
        deadline = time.monotonic() + timeout
        outs = [out for out in (self.serial_out, self.can_tap) if out]
        while any(out.unread() > 0 for out in outs):
            if time.monotonic() > deadline:
                return False
            time.sleep(0.005)
        return True

    def stop(self) -> None:
        """Stops every stage and closes the buses and the port; calling it again does nothing."""
        if getattr(self, "_stopped", False):
            return
        self._stopped = True
        self.halt()
        self._shutdown_buses()
        self._stop_cameras()
        if self.serial_out:
            self.serial_out.close()
        if self.can_tap:
            self.can_tap.close()

    def wait(self, timeout: float | None = None) -> bool:
        return self._thread.join(timeout) is None and not self._thread.is_alive()

    def run_frames(self, n: int | None) -> None:
        """Run n frames (None: until stop) in the calling thread, paced unless realtime is off."""
        period = 1.0 / self.fps
        start = None
        last = None
        k = 0
        while (n is None or k < n) and not self._stop.is_set():
            self.step()
            now = time.perf_counter()
            if start is None:
                start = now - period          # the first frame loads compiled kernels: not late
            if last is not None:
                self.pacing._intervals.append(now - last)
            if self.pacing.first_frame_s is None:
                self.pacing.first_frame_s = now
            self.pacing.last_frame_s = last = now
            k += 1
            if self.options.realtime:
                due = start + k * period
                lateness = now - due
                if lateness > period:
                    self.pacing.late_frames += 1
                    self.pacing.max_lateness_ms = max(self.pacing.max_lateness_ms, 1000 * lateness)
                elif lateness < 0:
                    time.sleep(-lateness)

    def _run(self) -> None:
        try:
            self.run_frames(None)
        except Exception:
            # halted in the middle of a frame (before the first one, `halt` does not wait for the
            # compiler): the cameras' connections close under it; that is the end asked for
            if not self._stop.is_set():
                raise

    def _images_every(self) -> int:
        """Every how many frames the cameras hand their image and flow over: twice per daemon
        period, so that the daemon never waits for a newer frame than the one it has, and no pipe
        carries 350 images a second."""
        return max(1, int(self.fps // (2.0 * max(self.daemon.settings.stream_fps, 1e-3))))

    def _step_cameras(self) -> tuple[list[CameraFrame], Truth, bool]:
        """Every camera's frame of this index, and whether all of them carry their image."""
        every, stride = self._images_every(), max(1, int(self.daemon.settings.flow_stride))
        index = self.frame_index
        frames = [camera.take(every, stride) for camera in self._cameras]
        for camera, frame in enumerate(frames):
            if frame.frame_index != index:
                raise RuntimeError(f"camera {camera} handed over frame {frame.frame_index}, the sensor is at {index}")
        t = index / self.fps
        self.frame_index += 1
        state = self.motion.state(t)
        truth = Truth(t, state.axis_deg, state.rate_dps, state, frames[0].median_depth_m)
        return frames, truth, all(f.image is not None for f in frames)

    def _reboot(self) -> None:
        """The sensor restarts: seq and t_us from 0, the ARM's state afresh."""
        self._boot_index = self.frame_index
        self._start_t_us = 0
        self.arm.reboot()
        self.reboots += 1

    def step(self) -> None:
        if self.frame_index == self._reboot_index:
            self._reboot()
        frames, truth, images = self._step_cameras()
        booted = frames[0].frame_index - self._boot_index          # frames since the sensor's boot
        seq = booted % icd.SEQ_MODULUS
        t_us = self._start_t_us + int(round(booted * 1e6 / self.fps))     # META's u64: it does not wrap
        if self.on_truth is not None:
            self.on_truth(seq, t_us, truth, [f.median_depth_m for f in frames])
        tapped = []
        for camera, frame in enumerate(frames):
            # the FPGA's frames of this camera frame: its gradient sums (k = 7..9), its translation group
            # (k = 10, 11), then its cells (k = 0..6)
            messages = [_can_message(arbitration_id, data) for arbitration_id, data in
                        CanCellFrame(camera, seq, frame.dendrites, frame.sums, frame.translation).encode()]
            bus = self.fpga_buses[camera if len(self.fpga_buses) > 1 else 0]
            for message in messages:
                bus.send(message)
            self.can_frames_sent += len(messages)
            tapped += messages
            self._camera_state[camera] = {"gain": frame.gain, "mean_pixel": frame.mean_pixel,
                                          "exposure_us": EXPOSURE_US,
                                          "gain_at_limit": bool(frame.flags & icd.FLAG_GAIN_AT_LIMIT)}
        if self.can_tap is not None:                # every camera's frames in one write (in bus order)
            self.can_tap.send(tapped)
        self.arm.poll()                             # the ARM takes the sets off its buses
        if images:                                  # every camera's snapshot of the same seq
            for camera, frame in enumerate(frames):
                self.daemon.offer(Snapshot(seq, t_us, frame.gain, EXPOSURE_US, frame.image, frame.flow,
                                           frame.dendrites, frame.axon, frame.axis_deg, frame.rate_dps, camera,
                                           frame.flow_stride, frame.v_over_d))
        self.pacing.frames += 1
