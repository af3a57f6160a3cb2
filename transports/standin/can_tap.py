"""A CAN tap: what a USB-CAN adapter on the FPGA-ARM bus would show another computer.

It behaves like an slcan (Lawicel / CANable) adapter on a pty or a port: the host opens it with
``O`` (or ``L``, listen-only), may first set the bitrate (``S0``..``S8``) and timestamps
(``Z1``), asks for the version, serial number and status (``V``, ``N``, ``F``), and from the open
on gets every frame the FPGA stage sends as slcan text, e.g. ``t1238...\\r`` for an 8-byte frame
with 11-bit id 0x123 (the format: links.slcan_stream); nothing before ``O``, nothing after ``C``.
With a pty as output, a process that cannot share the stand-in's in-process ``virtual`` bus (the
ground station, when the stand-in runs in its own process) listens with
``CanReader("slcan-stream", path)`` (which opens it) or python-can's own ``slcan`` interface, as it
would to an adapter on the real bus.

An adapter does not wait for a slow host: it holds TAP_QUEUE_FRAMES frames for it, and the frames
that find that full are lost whole (``dropped``; the ``F`` status reports a data overrun). The pty
only ever gets whole lines from the queue, so a reader that lags loses frames, never its place in
the text (python-can's ``slcan`` used to die on a cut line after ~860 frames).
"""

from __future__ import annotations

import logging
import select
import threading
import time
from collections import deque
from itertools import islice
from typing import Callable

import can

from .. import icd
from ..links.slcan_stream import TIMESTAMP_DIGITS, slcan_line
from ..threads import NamedThread

log = logging.getLogger(__name__)

# A CANable 2.0's firmware keeps what it has not yet sent the host in 3 USB buffers of 4 KB: ~550
# lines of an 8-byte frame (22 bytes). 512 here: 73 ms of both cameras' buses (7,000 frames/s),
# 146 ms of one, on top of the ~20 KB the pty itself holds.
TAP_QUEUE_FRAMES = 512
# The longest command kept while it waits for its "\r": an extended transmit command with 8 data
# bytes (T + 8 id digits + dlc + 16 digits = 26) fits; more is garbage, answered once with BELL.
COMMAND_MAX = 32
COMMAND_POLL_S = 0.005          # how soon the tap answers a command on its own, on a port it cannot wait on
COMMAND_IDLE_S = 0.05           # how often the tap's command thread looks up while the host is silent
# bytes offered to the port per write: joining the whole queue for every record while the reader lags
# would copy up to 11 KB 350 times a second for a write that takes nothing
WRITE_CHUNK = 4096
ADAPTER_VERSION = "0101"        # V reply: hardware 01, software 01 (python-can reads int(s[1:3]), int(s[3:5]))
ADAPTER_SERIAL = "VS01"         # N reply: 4 alphanumerics
# S0..S8 (Lawicel). S7 is 800 kbit/s for Lawicel and CANable 2.0; python-can and CANable 1.0 say 750k.
SLCAN_BITRATES = {f"S{code}".encode(): rate for code, rate in enumerate(
    (10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000, 800_000, 1_000_000))}
TIMESTAMP_WRAP_MS = 60_000      # Z1 timestamps: milliseconds 0..59999, wrapping each minute (Lawicel)
F_RX_QUEUE_FULL = 0x01          # F status bit 0: the receive queue is full now
F_DATA_OVERRUN = 0x08           # F status bit 3: frames were lost since the last F
ACK, BELL = b"\r", b"\a"
_FRAME_KINDS = (ord("t"), ord("T"))   # the first byte of a frame line; replies start otherwise


class LawicelAdapter:
    """The command side of an slcan adapter, without a port: `feed` takes the bytes the host wrote
    and returns the replies, `passes` says whether the host gets frames now, `frame_lines` formats
    them. Bad input never raises: a command it does not know, or one it refuses in the current
    state, is answered with BELL (the tap only listens, so transmit commands are refused too)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic, queue_full: Callable[[], bool] = lambda: False):
        self.is_open = False
        self.listen_only = False
        self.bitrate = icd.CAN_BITRATE          # with no S command, the adapter runs at the bus's rate
        self.timestamps = False
        self.overrun = False                    # frames lost since the last F
        self._clock = clock
        self._t0 = clock()                      # the adapter's timer starts at power-up
        self._queue_full = queue_full
        self._command = b""
        self._discarding = False                # inside an overlong command: skip to its "\r"

    @property
    def passes(self) -> bool:
        """Open at the bus's bitrate (at any other a real adapter sees only bus errors)."""
        return self.is_open and self.bitrate == icd.CAN_BITRATE

    def feed(self, data: bytes) -> list[bytes]:
        """The replies to the commands that `data` completes, in order."""
        replies = []
        *commands, rest = (self._command + bytes(data)).split(b"\r")
        for command in commands:
            if self._discarding:                # the tail of an overlong command, answered already
                self._discarding = False
                continue
            replies.append(self.command(command))
        if len(rest) > COMMAND_MAX:
            if not self._discarding:
                replies.append(BELL)
            self._discarding, rest = True, b""
        self._command = rest
        return replies

    def command(self, line: bytes) -> bytes:
        """The reply to one command (without its "\\r")."""
        if not line:
            return ACK
        if line in (b"O", b"L"):
            if self.is_open:
                return BELL
            self.is_open, self.listen_only = True, line == b"L"
            if self.bitrate != icd.CAN_BITRATE:
                log.warning("CAN tap: the host chose %g kbit/s and the bus runs at %g kbit/s: a real adapter "
                            "would see only bus errors, so the tap sends no frames", self.bitrate / 1000,
                            icd.CAN_BITRATE / 1000)
            return ACK
        if line == b"C":                        # also when closed: python-can closes before it sets a bitrate
            self.is_open = False
            return ACK
        if line == b"V":
            return b"V" + ADAPTER_VERSION.encode() + ACK
        if line == b"N":
            return b"N" + ADAPTER_SERIAL.encode() + ACK
        if line == b"F" and self.is_open:
            flags = (F_DATA_OVERRUN if self.overrun else 0) | (F_RX_QUEUE_FULL if self._queue_full() else 0)
            self.overrun = False
            return b"F%02X" % flags + ACK
        if self.is_open:                        # settings only while closed
            return BELL
        if line in SLCAN_BITRATES:
            self.bitrate = SLCAN_BITRATES[line]
            return ACK
        if line in (b"Z0", b"Z1"):
            self.timestamps = line == b"Z1"
            return ACK
        return BELL

    def note_dropped(self) -> None:
        """Frames were lost for want of room: the next F reports a data overrun."""
        self.overrun = True

    def frame_lines(self, messages: list[can.Message]) -> list[bytes]:
        """The slcan lines of `messages`, with the timestamp digits when Z1 is on (one time for all:
        they go out in the same millisecond)."""
        lines = [slcan_line(m) for m in messages]
        if self.timestamps:
            ms = int((self._clock() - self._t0) * 1000) % TIMESTAMP_WRAP_MS
            stamp = f"{ms:0{TIMESTAMP_DIGITS}X}\r".encode("ascii")
            lines = [line[:-1] + stamp for line in lines]
        return lines


class SlcanTap:
    """Writes the frames the FPGA puts on the bus to ``out`` (a SerialOut) as slcan lines, once the
    host opened the adapter, and answers its commands (LawicelAdapter). The virtual bus delivers
    every frame to every node, so this is what a listening adapter receives; copying the frames as
    they are sent costs one write per sensor frame (every camera's frames of it) instead of a bus
    node's receive and copy per CAN frame.

    Lines wait in a queue of their own and go to the port without blocking, as much as it takes; the
    rest of a line the port took in part stays at the head of the queue, so the port only ever
    carries whole lines. A frame that finds TAP_QUEUE_FRAMES frames waiting is dropped whole
    (``dropped``); replies are never dropped. ``frames`` counts the frames written whole. The host's
    commands are answered by a thread of the tap's own (within COMMAND_POLL_S), as an adapter answers
    whatever its bus does: the stand-in's first frames can take seconds (its kernels compile on a
    fresh machine), and python-can's slcan asks for the version within a second. They are also read
    when the stand-in sends a record and in `unread`."""

    def __init__(self, out, queue_frames: int = TAP_QUEUE_FRAMES, clock: Callable[[], float] = time.monotonic):
        self.out = out
        self.queue_frames = queue_frames
        self.adapter = LawicelAdapter(clock, queue_full=lambda: self._queued_frames >= self.queue_frames)
        self.frames = 0
        self.dropped = 0
        self._lines: deque[bytes] = deque()
        self._sent = 0                          # bytes of the head line the port has taken
        self._queued_bytes = 0
        self._queued_frames = 0
        self._lock = threading.Lock()           # the sensor's thread sends; drain's may call unread
        self._closed = threading.Event()
        self._thread = NamedThread(target=self._serve, name="can-tap", daemon=True)
        self._thread.start()

    @property
    def path(self) -> str:
        return self.out.path

    def send(self, messages: list[can.Message]) -> None:
        with self._lock:
            self._poll()
            if self.adapter.passes and messages:
                if self._queued_frames + len(messages) > self.queue_frames:
                    self._flush()               # make room first
                taken = messages[:max(0, self.queue_frames - self._queued_frames)]
                lines = self.adapter.frame_lines(taken)
                if not self._lines:
                    lines = self._write_through(lines)
                for line in lines:
                    self._queue(line)
                self._queued_frames += len(lines)
                if len(taken) < len(messages):
                    self.dropped += len(messages) - len(taken)
                    self.adapter.note_dropped()
            self._flush()

    def unread(self) -> int:
        """Bytes the reader has not read yet: the tap's queue and the pty's. Moves the queue and
        answers commands first, so that a drain after the sensor stopped still empties it."""
        with self._lock:
            self._poll()
            self._flush()
            return self._queued_bytes - self._sent + self.out.unread()

    def status(self) -> str:
        """One phrase for a status line: what was written, what was lost, whether the host opened it."""
        a = self.adapter
        if not a.is_open:
            state = "closed (waiting for O)"
        elif a.passes:
            state = "open"
        else:
            state = f"open at {a.bitrate / 1000:g} kbit/s, the bus runs at {icd.CAN_BITRATE / 1000:g}: no frames"
        return f"CAN tap {self.frames} frames, {self.dropped} dropped (reader slow), {state}"

    def close(self) -> None:
        self._closed.set()
        self._thread.join(1.0)
        with self._lock:
            self.out.close()

    def _serve(self) -> None:
        """Answers the host's commands (and moves the queue) between the sensor's records: woken by
        the host's bytes where the port has a descriptor, else every COMMAND_POLL_S."""
        fd = self._descriptor()
        while not self._closed.is_set():
            if fd is None:
                self._closed.wait(COMMAND_POLL_S)
            else:
                try:
                    select.select([fd], [], [], COMMAND_IDLE_S)
                except (OSError, ValueError):           # closed under us
                    return
            with self._lock:
                if self._closed.is_set():
                    return
                self._poll()
                self._flush()

    def _descriptor(self) -> int | None:
        master = getattr(self.out, "master", None)
        if master is not None:
            return master
        try:
            return self.out.port.fileno()
        except (AttributeError, OSError, ValueError):    # a URL handler without one, or a test's port
            return None

    def _write_through(self, lines: list[bytes]) -> list[bytes]:
        """With nothing queued: offers the frames' lines to the port in one write, without queuing
        them first; the lines it did not take whole are returned to be queued (the rest of one it
        took in part, `_sent`, waits at the head as in `_flush`)."""
        data = b"".join(lines)
        try:
            n = self.out.write_some(data)
        except OSError:                         # a port that went away: the queue fills, frames drop
            return lines
        done = 0
        while done < len(lines) and n >= len(lines[done]):
            n -= len(lines[done])
            done += 1
        self.frames += done
        self._sent = n
        return lines[done:]

    def _queue(self, line: bytes) -> None:
        self._lines.append(line)
        self._queued_bytes += len(line)

    def _poll(self) -> None:
        """Answers what the host wrote since the last poll; the replies queue behind the frames."""
        try:
            data = self.out.read_available()
        except OSError:                         # a port that went away: it sends no commands
            return
        if data:
            for reply in self.adapter.feed(data):
                self._queue(reply)

    def _flush(self) -> None:
        """Writes the queue's head, WRITE_CHUNK bytes at a time, until the port takes less."""
        while self._lines:
            chunk, size = [], 0
            for line in islice(self._lines, 0, None):
                chunk.append(line)
                size += len(line)
                if size >= WRITE_CHUNK:
                    break
            offered = size - self._sent
            try:
                written = self.out.write_some(memoryview(b"".join(chunk))[self._sent:])
            except OSError:                     # a port that went away: the queue fills, frames drop
                return
            n = self._sent + written
            while self._lines and n >= len(self._lines[0]):
                line = self._lines.popleft()
                n -= len(line)
                self._queued_bytes -= len(line)
                if line[0] in _FRAME_KINDS:
                    self._queued_frames -= 1
                    self.frames += 1
            self._sent = n                      # the rest of a line taken in part waits at the head
            if written < offered:               # the port is full for now
                return
