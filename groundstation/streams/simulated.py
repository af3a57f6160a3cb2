"""The simulated sensor: `transports.standin` in its own process (as the sensor is its own computer)
on loopback UDP, a pty for CELLS, a pty carrying the CAN bus as slcan text and the simulated flight
controller's MAVLink on loopback UDP, so the monitor's receive path is the very one it uses with the
real sensor."""

from __future__ import annotations

from dataclasses import dataclass, field

from sensor_core.config import FPS
from sensor_core.simulator import CameraOptions
from sensor_core.trajectory import AxisSteps, Trajectory
from transports.links import CanReader, SerialReader, UdpControlClient, UdpReceiver
from transports.links.mavlink_link import MavlinkLink
from transports.links.udp import free_udp_port
from transports.standin import StandInOptions
from transports.standin.daemon import StreamSettings
from transports.standin.faults import Faults
from transports.standin.process import StandInProcess, TruthRow

from groundstation.topics import SIM_TRUTH, TruthSample

from .hub import DataHub
from .source import Source

SIMULATED_BIND = "127.0.0.1"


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


class SimulatedSource(Source):
    """The stand-in in a child process on loopback: CELLS over a pty, frames over UDP (subscribed
    on the control port), the CAN link reading the stand-in's slcan tap, and the simulator's truth.
    Raises ValueError with a sentence if the stand-in cannot start."""

    kind = "simulated"

    def __init__(self, hub: DataHub, config: SimulatedConfig):
        super().__init__(hub)
        self.config = config
        self.frames_made = 0                # the simulated sensor's frames so far (its truth rows)
        udp = UdpReceiver((SIMULATED_BIND, 0))
        self._add(udp)
        mavlink = None
        if config.with_flight_controller:
            port = free_udp_port(SIMULATED_BIND)
            self._add(MavlinkLink(f"udpin:{SIMULATED_BIND}:{port}"))
            mavlink = f"udpout:{SIMULATED_BIND}:{port}"
        self.standin = StandInProcess(StandInOptions(scene=config.scene, seed=config.seed,
                                                     motion=None if config.trajectory else config.motion,
                                                     world=config.world, trajectory=config.trajectory,
                                                     speed=config.speed, axis_deg=config.axis_deg,
                                                     rate_dps=config.rate_dps, camera=config.camera,
                                                     serial="pty", udp_targets=[], control_port=0,
                                                     stream=StreamSettings(config.stream_fps, "raw", 80, 4),
                                                     faults=config.faults, can_tap="pty", cameras=config.cameras,
                                                     mavlink=mavlink, start_t_us=config.start_t_us,
                                                     reboot_after_s=config.reboot_after_s),
                                      on_truth=self._truth)
        self._add(SerialReader(self.standin.serial_path))
        self._add(CanReader(interface="slcan-stream", channel=self.standin.can_tap_path))
        self.control = UdpControlClient(self.standin.control_address, subscribe_port=udp.address[1])
        self._add(self.control)

    def _truth(self, row: TruthRow) -> None:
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
