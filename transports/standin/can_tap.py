"""A CAN tap: what a USB-CAN adapter on the FPGA-ARM bus would show another computer.

It writes every frame the FPGA stage sends in the serial-line CAN (slcan / Lawicel) ASCII protocol that python-can's ``slcan`` interface reads, e.g. ``t1238...\\r``
for an 8-byte frame with 11-bit id 0x123 (``T`` and 8 hex digits for 29-bit ids). With a pty as
output, a process that cannot share the stand-in's in-process ``virtual`` bus (the ground station,
when the stand-in runs in its own process) listens with ``CanReader("slcan", path)``, exactly as it
would with a CANable or Lawicel adapter on the real bus. What the reader sends to the adapter
(``O\\r`` open, ``C\\r`` close, bitrate commands) is read and ignored.
"""

from __future__ import annotations

import os
import can


def slcan_line(msg: can.Message) -> bytes:
    """The slcan text of one data frame (standard or extended id, 0..8 bytes)."""
    data = bytes(msg.data)
    if msg.is_extended_id:
        head = f"T{msg.arbitration_id:08X}{len(data)}"
    else:
        head = f"t{msg.arbitration_id:03X}{len(data)}"
    return head.encode("ascii") + data.hex().upper().encode("ascii") + b"\r"


class SlcanTap:
    """Writes the frames the FPGA puts on the bus to ``out`` (a SerialOut) as slcan lines, one write
    per cell record. The virtual bus delivers every frame to every node, so this is what a listening
    adapter receives; copying the frames as they are sent costs one write per record instead of a
    bus node's receive and copy per frame. Records that do not fit (nobody reading the pty) are
    counted in ``dropped`` (frames), never waited for."""

    def __init__(self, out):
        self.out = out
        self.frames = 0
        self.dropped = 0

    @property
    def path(self) -> str:
        return self.out.path

    def send(self, messages: list[can.Message]) -> None:
        self._discard_commands()
        try:
            self.out.write(b"".join(slcan_line(m) for m in messages))
            self.frames += len(messages)
        except OSError:
            self.dropped += len(messages)

    def unread(self) -> int:
        return self.out.unread()

    def close(self) -> None:
        self.out.close()

    def _discard_commands(self) -> None:
        master = getattr(self.out, "master", None)
        if master is None:
            return
        try:
            os.read(master, 4096)               # the reader's "O\r" and friends
        except (BlockingIOError, OSError):
            pass
