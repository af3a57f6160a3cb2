"""Sources of data for the monitor: live links, or the simulated sensor on the same links.

Every source owns its links (and, when simulated, the stand-in), connects them to a DataHub and
stops them. The simulated source runs `transports.standin` in its own process (as the sensor is
its own computer) on loopback UDP, a pty for CELLS and a pty carrying the CAN bus as slcan text, so
the monitor's receive path is the very one it uses with the real sensor.
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

from sensor_core.simulator import AxisSteps, MotionProfile
from transports import icd
from transports.links import CanReader, SerialReader, UdpControlClient, UdpReceiver
from transports.standin import StandInOptions
from transports.standin.process import StandInProcess
from transports.standin.daemon import StreamSettings
from transports.standin.faults import Faults

from .hub import DataHub

log = logging.getLogger(__name__)

SIMULATED_BIND = "127.0.0.1"
LIVE_BIND = "0.0.0.0"
LINK_READY_TIMEOUT_S = 10.0             # the simulated sensor's pty opens in milliseconds; this is for a stalled machine


@dataclass
class LiveConfig:
    udp: tuple[str, int] | None = (LIVE_BIND, icd.GS_PORT)
    serial: str | None = None
    can: tuple[str, str] | None = None
    daemon: tuple[str, int] | None = None        # control port of the camera daemon, to subscribe
    allow: set[str] | None = None


@dataclass
class SimulatedConfig:
    scene: str = "A"
    seed: int = 0
    motion: MotionProfile = field(default_factory=lambda: AxisSteps((-45.0, -15.0, 15.0, 45.0), 3.0, 60.0))
    stream_fps: float = 30.0
    faults: Faults = field(default_factory=Faults)


@dataclass
class ReplayConfig:
    path: str


class Source:
    kind = "source"

    def __init__(self, hub: DataHub):
        self.hub = hub
        self.links: list = []
        self.control: UdpControlClient | None = None
        self.standin: StandInProcess | None = None

    def _add(self, link, on_message) -> None:
        link.subscribe(on_message)
        self.links.append(link)
        self.hub.links[link.name] = link

    def start(self) -> "Source":
        """Starts the links, then the simulated sensor once every link can receive: a serial port
        opened after the sensor's first records would discard them (pyserial flushes on open)."""
        for link in self.links:
            link.start()
        if self.standin is not None:
            deadline = time.monotonic() + LINK_READY_TIMEOUT_S
            for link in self.links:
                if not link.wait_ready(max(0.0, deadline - time.monotonic())):
                    log.warning("%s link not open after %.0f s; starting the simulated sensor anyway: %s",
                                link.name, LINK_READY_TIMEOUT_S, link.stats.status)
            self.standin.start()
        return self

    def stop(self) -> None:
        """Stops the stand-in first and lets the links take what it already sent (a simulated
        session's file then holds every record the ARM stage wrote), then the links."""
        if self.standin is not None:
            self.standin.halt()
        for link in self.links:
            link.stop()
        if self.standin is not None:
            self.standin.stop()

    def describe(self) -> str:
        return self.kind


class LiveSource(Source):
    kind = "live"

    def __init__(self, hub: DataHub, config: LiveConfig):
        super().__init__(hub)
        self.config = config
        if config.udp:
            udp = UdpReceiver(config.udp, allow=config.allow)
            self._add(udp, hub.on_udp)
            if config.daemon:
                self.control = UdpControlClient(config.daemon, subscribe_port=udp.address[1])
                self._add(self.control, hub.on_udp)
        if config.serial:
            self._add(SerialReader(config.serial), hub.on_serial)
        if config.can:
            self._add(CanReader(*config.can), lambda m: None)

    def describe(self) -> str:
        parts = []
        if self.config.udp:
            parts.append(f"UDP {self.config.udp[0]}:{self.config.udp[1]}")
        if self.config.serial:
            parts.append(f"serial {self.config.serial}")
        if self.config.can:
            parts.append(f"CAN {self.config.can[0]}:{self.config.can[1]}")
        return "live: " + ", ".join(parts)


class SimulatedSource(Source):
    """The stand-in in a child process on loopback: CELLS over a pty, frames over UDP (subscribed
    on the control port), the CAN link reading the stand-in's slcan tap, and the simulator's truth.
    Raises ValueError with a sentence if the stand-in cannot start."""

    kind = "simulated"

    def __init__(self, hub: DataHub, config: SimulatedConfig):
        super().__init__(hub)
        self.config = config
        udp = UdpReceiver((SIMULATED_BIND, 0))
        self._add(udp, hub.on_udp)
        self.standin = StandInProcess(StandInOptions(scene=config.scene, seed=config.seed, motion=config.motion,
                                                     serial="pty", udp_targets=[], control_port=0,
                                                     stream=StreamSettings(config.stream_fps, "raw", 80, 4),
                                                     faults=config.faults, can_tap="pty"),
                                      on_truth=hub.on_truth)
        self._add(SerialReader(self.standin.serial_path), hub.on_serial)
        self._add(CanReader(interface="slcan-stream", channel=self.standin.can_tap_path), lambda m: None)
        self.control = UdpControlClient(self.standin.control_address, subscribe_port=udp.address[1])
        self._add(self.control, hub.on_udp)

    def describe(self) -> str:
        text = f"simulated: scene {self.config.scene}, serial {self.standin.serial_path}"
        failure = self.standin.failure()
        return f"{text} — stopped: {failure}; Ctrl+O starts another source" if failure else text


def open_source(hub: DataHub, config) -> Source:
    """The source for a LiveConfig, SimulatedConfig or ReplayConfig (ValueError with a sentence if
    it cannot open)."""
    if isinstance(config, ReplayConfig):
        from .replay import open_replay
        return open_replay(hub, config.path)
    return SimulatedSource(hub, config) if isinstance(config, SimulatedConfig) else LiveSource(hub, config)
