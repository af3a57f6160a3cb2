"""A source of data for the hub: it owns its links (and, when simulated, the sensor's stand-in),
connects them to a DataHub, starts them in an order that loses nothing, and stops them."""

from __future__ import annotations

import logging
import time

from transports.links import UdpControlClient
from transports.standin.process import StandInProcess

from .hub import DataHub

log = logging.getLogger(__name__)

LINK_READY_TIMEOUT_S = 10.0             # the simulated sensor's pty opens in milliseconds; this is for a stalled machine


class Source:
    kind = "source"

    def __init__(self, hub: DataHub):
        self.hub = hub
        self.links: list = []
        self.control: UdpControlClient | None = None
        self.standin: StandInProcess | None = None

    def _add(self, link) -> None:
        """A link of this source: its messages go into the hub under their topics."""
        link.subscribe(self.hub.receive)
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

    def session_time_s(self, wall_s: float) -> float:
        """How far a session on this source has come, after `wall_s` seconds of wall time: the
        wall time itself for a real sensor (a simulated one counts its own frames)."""
        return wall_s

    def describe(self) -> str:
        return self.kind
