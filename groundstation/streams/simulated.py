"""The simulated sensor: `transports.standin` in its own process (as the sensor is its own computer),
started as a device; the station then opens on the ports it reports the very links it opens to the
real sensor (`live`'s kinds: loopback UDP, a pty for CELLS, a pty carrying the CAN bus as slcan text,
the simulated flight controller's MAVLink on loopback UDP). Only this module starts the stand-in:
the base `Source` and the command line know nothing of it (`add_simulated_options` and
`simulated_config` give the command line its options)."""

from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field

from sensor_core.config import FPS
from sensor_core.simulator import CameraOptions
from sensor_core.trajectory import AxisSteps, ConstantRotation, Trajectory
from transports.links.udp import free_udp_port
from transports.standin import StandInOptions
from transports.standin.daemon import StreamSettings
from transports.standin.faults import Faults
from transports.standin.process import StandInProcess, TruthRow
from transports.standin.startup import last_start_s, remember_start

from groundstation.topics import SIM_TRUTH, TruthSample

from .hub import DataHub
from .source import Source

log = logging.getLogger(__name__)

SIMULATED_BIND = "127.0.0.1"
LINK_READY_TIMEOUT_S = 10.0             # the simulated sensor's pty opens in milliseconds; this is for a stalled machine


@dataclass
class SimulatedConfig:
    scene: str = "A"
    seed: int = 0
    motion: Trajectory | None = field(default_factory=lambda: AxisSteps((-45.0, -15.0, 15.0, 45.0), 3.0, 60.0))
    world: str = "panorama"                 # sensor_core.world.WORLD_NAMES
    trajectory: str | None = None           # a trajectory by name, flown in the world (replaces `motion`)
    speed: float | None = None
    axis_deg: float = 20.0                  # a named gimbal trajectory's axis and rate
    rate_dps: float = 60.0
    camera: CameraOptions = field(default_factory=CameraOptions)
    stream_fps: float = 30.0
    faults: Faults = field(default_factory=Faults)
    cameras: int = 1
    # the simulated autopilot's MAVLink stream (gyros, attitude); None: with one camera only, since the
    # two-camera sensor already takes both cores of the reference machine (with the autopilot as well,
    # `record --simulate --cameras 2` fell to 258-317 records/s per camera)
    flight_controller: bool | None = None
    start_t_us: int = 0                     # the sensor clock at its first frame (StandInOptions.start_t_us)
    reboot_after_s: float | None = None     # a simulated reboot of the sensor after this many seconds

    @property
    def with_flight_controller(self) -> bool:
        return self.cameras == 1 if self.flight_controller is None else bool(self.flight_controller)


def truth_sample(row: TruthRow) -> TruthSample:
    """The hub's /sim/truth message of the stand-in's truth row of a frame."""
    return TruthSample(row.seq, row.axis_deg, row.rate_dps, row.t_us, row.position_ned, row.velocity_ned,
                       row.quaternion, row.body_rates_frd, row.median_depth_m)


def starting_text(config: "SimulatedConfig") -> str:
    """What the station says before it waits for the simulated sensor to start: what it is doing,
    and how long the last start here took (a first start also paints the scene, and compiles)."""
    n = config.cameras
    last = last_start_s(n)
    took = (f"the last start here took {last:.1f} s" if last is not None
            else "a first start here also paints its scene, a few seconds more")
    return (f"starting the simulated sensor: its process and {n} camera process{'es' if n > 1 else ''} import numpy, "
            f"numba and OpenCV and build the {config.world} world ({took})")


class SimulatedSource(Source):
    """The stand-in in a child process on loopback: CELLS over a pty, frames over UDP (subscribed
    on the control port), the CAN link reading the stand-in's slcan tap, and the simulator's truth.
    Raises ValueError with a sentence if the stand-in cannot start."""

    kind = "simulated"

    def __init__(self, hub: DataHub, config: SimulatedConfig):
        super().__init__(hub)
        self.config = config
        self.frames_made = 0                # the simulated sensor's frames so far (its truth rows)
        self.opened_at = time.monotonic()   # when its start began (its first record is timed from here)
        self.first_record_s: float | None = None
        self._said: list[str] = []          # this source's own notices (its start's time)
        self._said_lock = threading.Lock()
        mavlink = f"udpout:{SIMULATED_BIND}:{free_udp_port(SIMULATED_BIND)}" if config.with_flight_controller else None
        # the device: constructed (its pty, tap and control port exist), not yet producing
        self.standin = StandInProcess(StandInOptions(scene=config.scene, seed=config.seed,
                                                     motion=None if config.trajectory else config.motion,
                                                     world=config.world, trajectory=config.trajectory,
                                                     speed=config.speed, axis_deg=config.axis_deg,
                                                     rate_dps=config.rate_dps, camera=config.camera,
                                                     serial="pty", udp_targets=[], control_port=0,
                                                     stream=StreamSettings(config.stream_fps),
                                                     faults=config.faults, can_tap="pty", cameras=config.cameras,
                                                     mavlink=mavlink, start_t_us=config.start_t_us,
                                                     reboot_after_s=config.reboot_after_s),
                                      on_truth=self._truth)
        try:
            self.open_links(self.standin.station_links(SIMULATED_BIND))
        except ValueError:
            self.standin.stop()
            raise
        except BaseException:                   # Ctrl-C while the links open: the device goes at once
            self.standin.kill()
            raise

    def start(self) -> "SimulatedSource":
        """Starts the links, then the device once every link can receive: a serial port opened
        after the sensor's first records would discard them (pyserial flushes on open)."""
        super().start()
        deadline = time.monotonic() + LINK_READY_TIMEOUT_S
        for link in self.links:
            if not link.wait_ready(max(0.0, deadline - time.monotonic())):
                log.warning("%s link not open after %.0f s; starting the simulated sensor anyway: %s",
                            link.name, LINK_READY_TIMEOUT_S, link.stats.status)
        self.standin.start()
        return self

    def stop(self) -> None:
        """Stops the device first and lets the links take what it already sent (a simulated
        session's file then holds every record the ARM stage wrote), then the links and the device."""
        self.standin.halt()
        super().stop()
        self.standin.stop()

    def failure(self) -> str | None:
        return self.standin.failure()

    def notices(self) -> list[str]:
        with self._said_lock:
            said, self._said = self._said, []
        return said + self.standin.notices()

    def records_made(self) -> int | None:
        """The ARM stage's CELLS records (final once `stop` has halted the device)."""
        return self.standin.counters.get("cells_records")

    def _truth(self, row: TruthRow) -> None:
        if not self.frames_made:
            self.first_record_s = time.monotonic() - self.opened_at
            remember_start(self.config.cameras, self.first_record_s)
            with self._said_lock:
                self._said.append(f"the simulated sensor made its first frame {self.first_record_s:.1f} s after its start")
        self.frames_made += 1
        self.hub.publish(SIM_TRUTH, truth_sample(row))

    def session_time_s(self, wall_s: float) -> float:
        """The simulated sensor's own time: the frames it made at FPS, however long a busy machine
        took to make them (`record --simulate --duration 4` holds 4 s of the sensor's flight)."""
        return self.frames_made / FPS

    def describe(self) -> str:
        c = self.config
        cameras = f", {c.cameras} cameras" if c.cameras > 1 else ""
        world = f"{c.world} world, " if c.world != "panorama" else ""
        flight = f", {c.trajectory}" if c.trajectory else ""
        text = f"simulated: {world}scene {c.scene}{flight}{cameras}, serial {self.standin.serial_path}"
        failure = self.standin.failure()
        return f"{text} — stopped: {failure}; Ctrl+O starts another source" if failure else text


# --- the command line's simulated sensor -------------------------------------------------------------
def add_simulated_options(group, *, console: bool = False, console_axis: float = 20.0) -> None:
    """The simulated sensor's options (scene, seed, rotation, UDP loss, cameras, its clock, its flight)
    on an argparse parser or group."""
    from sensor_core.scenes import SCENE_NAMES
    from transports.sensor_time import add_clock_options
    from transports.standin.flight import add_flight_options
    group.add_argument("--scene", default="A", help=f"one of {', '.join(SCENE_NAMES)} (default A)")
    group.add_argument("--seed", type=int, default=0, help="random seed of the simulation (default 0)")
    group.add_argument("--axis", type=_axis, default=None, metavar="DEG",
                       help="a constant rotation axis, deg in (-90, 90) (default: steps through -45..45 deg every 3 s"
                            + (f"; console: a constant {console_axis:g})" if console else ")"))
    group.add_argument("--rate", type=float, default=60.0, metavar="DEG/S", help="rotation rate, deg/s (default 60)")
    group.add_argument("--udp-loss", type=float, default=0.0, metavar="PERCENT",
                       help="drop this %% of the UDP datagrams (default 0)")
    group.add_argument("--cameras", type=int, choices=(1, 2), default=1,
                       help="1, or 2 cameras (the second looks backward)")
    add_clock_options(group)
    add_flight_options(group)


def _axis(text: str) -> float:
    import argparse
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of degrees, got {text!r}") from None
    if not -90 < value < 90:
        raise argparse.ArgumentTypeError(f"the axis lies in (-90, 90) deg, got {text}")
    return value


def simulated_config(args, *, default_axis: float = 20.0) -> SimulatedConfig:
    """The SimulatedConfig of the options `add_simulated_options` added; ValueError with a sentence."""
    from sensor_core.scenes import SCENE_NAMES
    from transports.standin.flight import flight_from_args
    if args.scene not in SCENE_NAMES:
        raise ValueError(f"unknown scene {args.scene!r}; choose one of {', '.join(SCENE_NAMES)}")
    flight = flight_from_args(args)
    cfg = SimulatedConfig(scene=args.scene, seed=args.seed, faults=Faults(udp_loss_percent=args.udp_loss),
                          cameras=args.cameras, start_t_us=args.start_t_us, reboot_after_s=args.reboot_after,
                          world=flight["world"], trajectory=flight["trajectory"], speed=flight["speed"],
                          axis_deg=default_axis if args.axis is None else args.axis, rate_dps=args.rate,
                          camera=flight["camera"])
    if flight["motion"] is not None:
        cfg.motion = flight["motion"]                   # a trajectory file
    elif args.axis is not None:
        cfg.motion = ConstantRotation(args.axis, args.rate)
    return cfg
