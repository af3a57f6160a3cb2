"""A receive-only python-can bus for a stream of slcan (Lawicel) text, such as the stand-in's CAN
tap on a pty (transports.standin.can_tap), and the text format both use (slcan_line /
parse_slcan_line).

python-can's own ``slcan`` interface reads one byte per call: at the stand-in's 2,450 frames/s of
the time (one camera, before ICD v2's sums frames; now 3,500 frames/s per camera) that alone took
27 % of a core of the ground station's process. This bus reads whatever is waiting, splits it on
the ``\\r`` line ends and parses whole lines. Of the adapter's commands it sends only open (``O``)
when it opens the port and close (``C``) at shutdown: an adapter, and the tap, send frames only
while open; the bitrate stays the adapter's (the tap's is the bus's). The replies (``\\r``, or
BELL for a refusal) are empty lines to it and skipped. For a real adapter whose bitrate must be set,
use ``slcan:PORT``; for a tap, ``slcan-stream:PORT`` (any pyserial URL).

A line that is not a well-formed data frame raises ValueError from ``recv`` once, so the reader
counts it; the lines after it are unaffected.
"""

from __future__ import annotations

import time
from binascii import hexlify
from collections import deque

import can
import serial

_EXTENDED, _STANDARD = ord("T"), ord("t")
TIMESTAMP_DIGITS = 4                # hex digits of an adapter's timestamp after the data (Z1)
OPEN, CLOSE = b"O\r", b"C\r"        # the adapter's commands this bus sends
WRITE_TIMEOUT_S = 0.5               # a command the port does not take by then is given up


_HEADS: dict[tuple[int, int], bytes] = {}     # (standard id, dlc) -> the line's first bytes


def _head(arbitration_id: int, extended: bool, dlc: int) -> bytes:
    if extended:
        return f"T{arbitration_id:08X}{dlc}".encode("ascii")
    key = (arbitration_id, dlc)
    head = _HEADS.get(key)
    if head is None:                    # at most 2,048 ids x 9 lengths of 5 bytes
        head = _HEADS[key] = f"t{arbitration_id:03X}{dlc}".encode("ascii")
    return head


def slcan_line(msg: can.Message) -> bytes:
    """The slcan text of one data frame (standard or extended id, 0..8 bytes)."""
    data = bytes(msg.data)
    return b"".join((_head(msg.arbitration_id, msg.is_extended_id, len(data)), hexlify(data).upper(), b"\r"))


def parse_slcan_frame(line: bytes) -> tuple[int, bytes, bool]:
    """``t1238DEADBEEF00112233`` (or ``T`` + 8 hex id digits) -> (arbitration id, data, extended);
    ValueError if malformed. The 4 hex digits of an adapter's timestamp (Z1: milliseconds in the
    minute) may follow the data; they are checked and dropped."""
    try:
        kind = line[0]
        id_digits = 8 if kind == _EXTENDED else 3 if kind == _STANDARD else 0
        if not id_digits:
            raise ValueError
        dlc = int(line[1 + id_digits:2 + id_digits])
        digits = line[2 + id_digits:]
        # the decoded lengths catch what fromhex would skip (spaces) inside a line of the right length
        data = bytes.fromhex(digits[:2 * dlc].decode("ascii"))
        if not 0 <= dlc <= 8 or len(data) != dlc or len(digits) not in (2 * dlc, 2 * dlc + TIMESTAMP_DIGITS):
            raise ValueError
        if len(digits) > 2 * dlc and len(bytes.fromhex(digits[2 * dlc:].decode("ascii"))) != TIMESTAMP_DIGITS // 2:
            raise ValueError
        return int(line[1:1 + id_digits], 16), data, kind == _EXTENDED
    except (ValueError, IndexError, UnicodeDecodeError):
        raise ValueError(f"malformed slcan line {bytes(line[:24])!r}") from None


def parse_slcan_line(line: bytes) -> can.Message:
    """The data frame of one slcan line (`parse_slcan_frame`), stamped on receipt as python-can's
    slcan does; ValueError if malformed."""
    arbitration_id, data, extended = parse_slcan_frame(line)
    return can.Message(timestamp=time.time(), arbitration_id=arbitration_id, is_extended_id=extended,
                       dlc=len(data), data=data)


class SlcanStreamBus(can.BusABC):
    """Frames parsed from an slcan text stream on ``channel`` (a port path or pyserial URL); opens the
    adapter (or the tap) when it opens the port and closes it at shutdown."""

    def __init__(self, channel: str, **kwargs):
        try:
            self._port = serial.serial_for_url(channel, timeout=0.05, write_timeout=WRITE_TIMEOUT_S)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise ValueError(f"cannot open {channel}: {exc}") from None
        self.channel_info = f"slcan stream on {channel}"
        self._buffer = bytearray()
        self._lines: deque = deque()
        self._command(OPEN)
        super().__init__(channel=channel, **kwargs)

    def _command(self, command: bytes) -> None:
        """Sends an adapter command; a stream that takes none (a read-only URL, a port that went away)
        is read all the same."""
        try:
            self._port.write(command)
        except (serial.SerialException, OSError):
            pass

    def _fill(self, timeout: float | None) -> bool:
        """Reads what the port holds (waiting up to `timeout` for its first byte) into whole lines;
        False if nothing came."""
        deadline = None if timeout is None else time.monotonic() + timeout
        remaining = timeout
        while not self._lines:
            if self._port.timeout != remaining:
                self._port.timeout = remaining          # pyserial reconfigures the port on every set
            data = self._port.read(max(1, self._port.in_waiting))
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not data:
                return False
            self._buffer += data
            # replies to O and C (ACK "\r", BELL "\a") make empty lines, which are skipped
            *lines, rest = self._buffer.replace(b"\a", b"\r").split(b"\r")
            self._buffer = bytearray(rest)
            self._lines.extend(line for line in lines if line)
        return True

    def _recv_internal(self, timeout: float | None):
        if not self._fill(timeout):
            return None, False
        return parse_slcan_line(self._lines.popleft()), False

    def recv_frames(self, timeout: float | None) -> tuple[list[tuple[int, bytes]], int]:
        """Every data frame waiting, as (arbitration id, data), without a can.Message each (the CAN
        link's batch, `CanReader`), and how many lines were malformed; waits up to `timeout` for
        the first. Filters (`can_filters`) are not applied: use `recv` on a filtered bus."""
        if not self._fill(timeout):
            return [], 0
        frames, bad = [], 0
        lines, parse = self._lines, parse_slcan_frame
        while lines:
            try:
                arbitration_id, data, _ = parse(lines.popleft())
            except ValueError:
                bad += 1
                continue
            frames.append((arbitration_id, data))
        return frames, bad

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("an slcan stream is receive-only")

    def shutdown(self) -> None:
        super().shutdown()
        if self._port.is_open:
            self._command(CLOSE)
        self._port.close()
