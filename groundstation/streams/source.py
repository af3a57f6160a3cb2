"""A source of data for the hub: it owns its links, connects them to a DataHub, starts them and
stops them. What the links are comes from their specs (`transports.links.registry`): a live
sensor's are the user's, a simulated sensor's are the ones its device reports (`simulated`)."""

from __future__ import annotations

from transports.links import UdpControlClient
from transports.links.registry import LinkSpec, open_link

from .hub import DataHub


class Source:
    kind = "source"

    def __init__(self, hub: DataHub):
        self.hub = hub
        self.links: list = []
        self.control: UdpControlClient | None = None

    def open_links(self, specs: tuple[LinkSpec, ...]) -> None:
        """Opens the links of `specs`; ValueError with a sentence if one cannot be set up (those
        already opened are closed again) or if two would share a name."""
        try:
            for spec in specs:
                for link in open_link(spec):
                    self._add(link)
        except ValueError:
            for link in self.links:
                link.stop()
                self.hub.links.pop(link.name, None)
            self.links.clear()
            raise

    def _add(self, link) -> None:
        """A link of this source: its messages go into the hub under their topics."""
        if link.name in self.hub.links:
            link.stop()
            raise ValueError(f"two {link.name} links: the station takes one of each kind")
        link.subscribe(self.hub.receive)
        self.links.append(link)
        self.hub.links[link.name] = link
        if isinstance(link, UdpControlClient):
            self.control = link

    def start(self) -> "Source":
        for link in self.links:
            link.start()
        return self

    def stop(self) -> None:
        for link in self.links:
            link.stop()

    def failure(self) -> str | None:
        """Why the source has stopped delivering for good, in a sentence (None: it has not)."""
        return None

    def notices(self) -> list[str]:
        """Sentences the user should read now, each once (a simulated sensor compiling its kernels)."""
        return []

    def records_made(self) -> int | None:
        """The CELLS records the sensor made in the session, where the source knows (a simulated
        sensor does; a real one is known only by what arrived)."""
        return None

    def session_time_s(self, wall_s: float) -> float:
        """How far a session on this source has come, after `wall_s` seconds of wall time: the
        wall time itself for a real sensor (a simulated one counts its own frames)."""
        return wall_s

    def describe(self) -> str:
        return self.kind
