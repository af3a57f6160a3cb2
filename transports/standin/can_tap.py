"""A CAN tap: what a USB-CAN adapter on the FPGA-ARM bus would show another computer.

It writes every frame the FPGA stage sends as serial-line CAN (slcan / Lawicel) text, e.g.
``t1238...\\r`` for an 8-byte frame with 11-bit id 0x123 (the format: links.slcan_stream). With a
pty as output, a process that cannot share the stand-in's in-process ``virtual`` bus (the ground
station, when the stand-in runs in its own process) listens with
``CanReader("slcan-stream", path)``, as it would to an slcan adapter on the real bus. Commands a
reader may send the "adapter" (python-can's ``slcan`` sends ``O\\r`` and ``C\\r``) are a few bytes
that stay unread in the pty.
"""

from __future__ import annotations

import can

from ..links.slcan_stream import slcan_line


class SlcanTap:
    """Writes the frames the FPGA puts on the bus to ``out`` (a SerialOut) as slcan lines, one write
    per cell record. The virtual bus delivers every frame to every node, so this is what a listening
    adapter receives; copying the frames as they are sent costs one write per record instead of a
    bus node's receive and copy per frame. Records that do not fit (nobody reading the pty) are
    counted in ``dropped`` (frames); only a record the pty took in part is waited for (SerialOut)."""

    def __init__(self, out):
        self.out = out
        self.frames = 0
        self.dropped = 0

    @property
    def path(self) -> str:
        return self.out.path

    def send(self, messages: list[can.Message]) -> None:
        try:
            self.out.write(b"".join(slcan_line(m) for m in messages))
            self.frames += len(messages)
        except OSError:
            self.dropped += len(messages)

    def unread(self) -> int:
        return self.out.unread()

    def close(self) -> None:
        self.out.close()

