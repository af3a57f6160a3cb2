"""CAN link: reads the FPGA's cell frames from any python-can interface ("virtual" in tests), or
from an slcan text stream ("slcan-stream:PORT", e.g. the stand-in's CAN tap on a pty)."""

from __future__ import annotations

import time

import can

from .. import icd
from ..codecs import CanDecoder
from .base import Link
from .slcan_stream import SlcanStreamBus

RECV_TIMEOUT_S = 0.1


def can_set_bytes(has_sums: bool, has_translation: bool = False) -> int:
    """Data bytes of a delivered set: its 7 cell frames, its 3 sums frames if it has sums and its 2
    translation frames if it has a translation group (ICD v2)."""
    return icd.CAN_DLC * (icd.CAN_FRAMES_PER_CAMERA_FRAME + (icd.CAN_SUMS_FRAMES if has_sums else 0)
                          + (icd.CAN_TRANSLATION_FRAMES if has_translation else 0))


def parse_can(text: str) -> tuple[str, str]:
    """'INTERFACE:CHANNEL' (e.g. 'socketcan:can0', 'virtual:bench', 'slcan-stream:/dev/pts/4')
    -> (interface, channel)."""
    interface, sep, channel = text.partition(":")
    if not sep or not interface or not channel:
        raise ValueError(f"expected INTERFACE:CHANNEL such as socketcan:can0 or virtual:bench, got {text!r}")
    return interface, channel


class CanReader(Link):
    name = "can"

    def __init__(self, interface: str = "virtual", channel: str = "vs-sensor", bus: can.BusABC | None = None,
                 name: str | None = None, **bus_kwargs):
        super().__init__(name)
        self.decoder = CanDecoder()
        self.stats.attach_codec(self.decoder)
        self._own_bus = bus is None
        if bus is None:
            try:
                if interface == "slcan-stream":
                    bus = SlcanStreamBus(channel, **bus_kwargs)
                else:
                    bus = can.Bus(interface=interface, channel=channel, receive_own_messages=False, **bus_kwargs)
            except (can.CanError, OSError, ValueError, ImportError) as exc:
                raise ValueError(f"cannot open CAN interface {interface}:{channel}: {exc}") from None
        self.bus = bus

    def _run(self) -> None:
        self.stats.connected = True
        self.stats.status = f"{self.bus.channel_info}"
        if isinstance(self.bus, SlcanStreamBus) and not self.bus.filters:
            self._run_frames()
            return
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(RECV_TIMEOUT_S)
            except can.CanError as exc:
                self.stats.count("bus_errors")
                self.stats.status = f"bus error: {exc}"
                continue
            except ValueError:                     # a garbled line from a text interface (slcan)
                self.stats.count("malformed")
                continue
            if msg is None:
                continue
            now = time.monotonic()                 # the decoder counts the frames (merged into stats)
            for cells in self.decoder.feed(msg.arbitration_id, bytes(msg.data), now):
                self.stats.record(can_set_bytes(cells.sums is not None, cells.translation is not None), now)
                self._deliver(cells)

    def _run_frames(self) -> None:
        """An slcan stream's frames in batches (`SlcanStreamBus.recv_frames`): a text stream's 7,000
        frames/s of two cameras cost the link's thread a can.Message and a recv call each before."""
        recv, feed, record, deliver = self.bus.recv_frames, self.decoder.feed, self.stats.record, self._deliver
        while not self._stop.is_set():
            try:
                frames, bad = recv(RECV_TIMEOUT_S)
            except can.CanError as exc:
                self.stats.count("bus_errors")
                self.stats.status = f"bus error: {exc}"
                continue
            if bad:
                self.stats.count("malformed", bad)
            if not frames:
                continue
            now = time.monotonic()
            for arbitration_id, data in frames:
                for cells in feed(arbitration_id, data, now):
                    record(can_set_bytes(cells.sums is not None, cells.translation is not None), now)
                    deliver(cells)

    def _close(self) -> None:
        if self._own_bus:
            self._own_bus = False                  # stop() may come twice: release the bus once
            try:
                self.bus.shutdown()
            except (can.CanError, OSError, ValueError):
                pass                               # the port went away first: nothing to release
