"""The live sensor: the links to the real camera daemon (UDP), ARM board (serial) and CAN bus."""

from __future__ import annotations

from dataclasses import dataclass

from transports import icd
from transports.links import CanReader, SerialReader, UdpControlClient, UdpReceiver

from .hub import DataHub
from .source import Source

LIVE_BIND = "0.0.0.0"


@dataclass
class LiveConfig:
    udp: tuple[str, int] | None = (LIVE_BIND, icd.GS_PORT)
    serial: str | None = None
    can: tuple[str, str] | None = None
    mavlink: str | None = None                  # the flight controller: a pymavlink connection string
    daemon: tuple[str, int] | None = None        # control port of the camera daemon, to subscribe
    allow: set[str] | None = None


class LiveSource(Source):
    kind = "live"

    def __init__(self, hub: DataHub, config: LiveConfig):
        super().__init__(hub)
        self.config = config
        if config.udp:
            udp = UdpReceiver(config.udp, allow=config.allow)
            self._add(udp)
            if config.daemon:
                self.control = UdpControlClient(config.daemon, subscribe_port=udp.address[1])
                self._add(self.control)
        if config.serial:
            self._add(SerialReader(config.serial))
        if config.can:
            self._add(CanReader(*config.can))
        if config.mavlink:
            from transports.links.mavlink_link import MavlinkLink
            self._add(MavlinkLink(config.mavlink))

    def describe(self) -> str:
        parts = []
        if self.config.udp:
            parts.append(f"UDP {self.config.udp[0]}:{self.config.udp[1]}")
        if self.config.serial:
            parts.append(f"serial {self.config.serial}")
        if self.config.can:
            parts.append(f"CAN {self.config.can[0]}:{self.config.can[1]}")
        if self.config.mavlink:
            parts.append(f"MAVLink {self.config.mavlink}")
        return "live: " + ", ".join(parts)
