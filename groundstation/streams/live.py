"""The live sensor: the links the user names (`transports.links.registry`: the camera daemon's
UDP, the ARM board's serial port, the CAN bus, the flight controller...)."""

from __future__ import annotations

from dataclasses import dataclass

from transports import icd
from transports.links.registry import RECEIVE_BIND, LinkSpec, as_spec, link_spec

from .hub import DataHub
from .source import Source


@dataclass(frozen=True)
class LiveConfig:
    """The links of a live source, as specs (`LiveConfig.of("udp:0.0.0.0:5005", "serial:/dev/ttyUSB0")`)."""

    links: tuple[LinkSpec, ...] = (link_spec("udp", f"{RECEIVE_BIND}:{icd.GS_PORT}"),)

    @classmethod
    def of(cls, *links: LinkSpec | str) -> "LiveConfig":
        """From specs or their texts; ValueError with a sentence for one that is not a link."""
        return cls(tuple(as_spec(link) for link in links))


class LiveSource(Source):
    kind = "live"

    def __init__(self, hub: DataHub, config: LiveConfig):
        super().__init__(hub)
        self.config = config
        if not config.links:
            raise ValueError("a live source needs at least one link")
        self.open_links(config.links)

    def describe(self) -> str:
        return "live: " + ", ".join(spec.describe() for spec in self.config.links)
