"""The camera daemon's datagrams, versions 1 and 2 (docs/icd.md sections 3 and 8): the sender's side
(fragments; in version 2 also a head datagram per frame and Reed–Solomon parity) and the receiver's
reassembly. Pure: no sockets or threads. The sections inside a frame are `codecs.encode_frame` /
`codecs.decode_frame`.

Version 2 in one paragraph: a frame's bytes are cut into data shards of 1,400 bytes as in version 1;
the shards are dealt round-robin into B blocks (shard i into block i mod B) and each block gets
parity shards (`fec`); any k of a block's k + m shards rebuild it. The frame's META and CELLS also
travel alone in a head datagram, sent before the fragments and again after the parity, so the
cells of a frame arrive even when its image does not. Every v2 datagram carries a CRC-32 of its own,
so a corrupted datagram is an erasure, which the parity repairs, and never poisons a frame.
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any, Mapping

import numpy as np

from . import fec, icd
from .codecs import (MAX_SECTIONS_PER_FRAME, ControlAck, ControlError, DaemonStatus, Frame, FrameFormatError, ImageRaw,
                     SequenceTracker, _loads_object, decode_frame)

__all__ = ["FrameHeader", "parse_header", "fragment_frame", "frame_datagrams", "frame_layout", "shard_block",
           "encode_daemon_status", "encode_control_ack", "FrameAssembler"]

_U32 = icd.SEQ_MODULUS - 1
_STEP = icd.UDP_MAX_PAYLOAD


# ============================================================================ headers

@dataclass(frozen=True, slots=True)
class FrameHeader:
    """The header of a datagram from the camera daemon: 24 bytes in version 1; in version 2, 30
    (`n_parity`, `blocks` and the datagram's own CRC-32 follow, docs/icd.md section 8.1)."""

    kind: int
    frag_index: int                 # v2: the shard (data 0..n_data-1, parity n_data..), or a head's copy
    frag_count: int                 # v2: n_data
    frame_id: int
    frame_len: int
    frame_crc32: int
    version: int = icd.UDP_VERSION
    reserved: int = 0
    n_parity: int = 0               # v2 only
    blocks: int = 1                 # v2 only

    def pack(self, payload: bytes = b"") -> bytes:
        """The header bytes; for version 2 the payload is needed for the datagram's CRC-32, and the
        result is the whole datagram (header and payload)."""
        if self.version == icd.UDP_VERSION:
            return icd.UDP_HEADER.pack(icd.UDP_MAGIC, self.version, self.kind, self.frag_index, self.frag_count,
                                       self.frame_id, self.frame_len, self.frame_crc32, self.reserved) + payload
        head = icd.UDP_V2_HEADER.pack(icd.UDP_MAGIC, self.version, self.kind, self.frag_index, self.frag_count,
                                      self.frame_id, self.frame_len, self.frame_crc32, self.n_parity, self.blocks,
                                      self.reserved)
        return head + icd.UDP_V2_CRC.pack(zlib.crc32(payload, zlib.crc32(head))) + payload


def parse_header(datagram: bytes) -> FrameHeader | None:
    """The header of a datagram (either version), or None if it is too short or too long for its
    version, not ours (magic), or of an unknown version. The v2 datagram CRC is not checked here."""
    n = len(datagram)
    if n < icd.UDP_HEADER_SIZE or datagram[:4] != icd.UDP_MAGIC:
        return None
    version = datagram[4]
    if version == icd.UDP_VERSION and n <= icd.UDP_HEADER_SIZE + _STEP:
        _, version, kind, index, count, frame_id, frame_len, crc, reserved = icd.UDP_HEADER.unpack_from(datagram)
        return FrameHeader(kind, index, count, frame_id, frame_len, crc, version, reserved)
    if version == icd.UDP_VERSION_V2 and icd.UDP_V2_HEADER_SIZE <= n <= icd.UDP_V2_HEADER_SIZE + _STEP:
        _, version, kind, shard, n_data, frame_id, frame_len, crc, n_parity, blocks, reserved = \
            icd.UDP_V2_HEADER.unpack_from(datagram)
        return FrameHeader(kind, shard, n_data, frame_id, frame_len, crc, version, reserved, n_parity, blocks)
    return None


# ============================================================================ the sender

def _frag_count(frame_len: int) -> int:
    return max(1, -(-frame_len // _STEP))


def frame_layout(frame_len: int, fec_percent: int = icd.DEFAULT_FEC_PERCENT) -> tuple[int, int, int]:
    """(n_data, n_parity, blocks) of a version-2 frame of `frame_len` bytes: n_data as in version 1,
    n_parity = ceil(n_data * fec / 100), blocks = ceil(n_data / FEC_BLOCK_DATA) (the sender's policy)."""
    lo, hi = icd.FEC_PERCENT_RANGE
    if not (isinstance(fec_percent, int) and not isinstance(fec_percent, bool) and lo <= fec_percent <= hi):
        raise ValueError(f"fec must be an integer percentage {lo}..{hi}, got {fec_percent!r}")
    n_data = _frag_count(frame_len)
    return n_data, -(-n_data * fec_percent // 100), -(-n_data // icd.FEC_BLOCK_DATA)


def shard_block(shard: int, n_data: int, blocks: int) -> tuple[int, int]:
    """(block, position in the block's code word) of a shard: data shard i is position i // B of block
    i mod B; parity shard j = shard - n_data is position k_b + j // B of block j mod B."""
    if shard < n_data:
        return shard % blocks, shard // blocks
    j = shard - n_data
    b = j % blocks
    return b, _block_size(n_data, b, blocks) + j // blocks


def _block_size(count: int, block: int, blocks: int) -> int:
    """How many of `count` shards dealt round-robin into `blocks` blocks land in `block`."""
    return (count - block + blocks - 1) // blocks


def fragment_frame(frame_id: int, frame_bytes: bytes) -> list[bytes]:
    """The version-1 datagrams of one frame: header + at most UDP_MAX_PAYLOAD bytes each."""
    frame_bytes = bytes(frame_bytes)
    n = len(frame_bytes)
    if n > icd.MAX_FRAME_LEN:
        raise ValueError(f"frame of {n} bytes exceeds {icd.MAX_FRAME_LEN}")
    count = _frag_count(n)
    crc = zlib.crc32(frame_bytes)
    frame_id &= _U32
    pack = icd.UDP_HEADER.pack
    return [pack(icd.UDP_MAGIC, icd.UDP_VERSION, icd.UDP_KIND_FRAGMENT, i, count, frame_id, n, crc, 0)
            + frame_bytes[i * _STEP:(i + 1) * _STEP] for i in range(count)]


def frame_datagrams(frame_id: int, frame_bytes: bytes, head: bytes | None = None,
                    fec_percent: int = icd.DEFAULT_FEC_PERCENT) -> list[bytes]:
    """The version-2 datagrams of one frame, in the order they are sent: the head (if `head`, the
    encoded META and CELLS sections, is given), the data shards 0..n_data-1, the parity shards, the
    head again."""
    frame_bytes = bytes(frame_bytes)
    n = len(frame_bytes)
    if n > icd.MAX_FRAME_LEN:
        raise ValueError(f"frame of {n} bytes exceeds {icd.MAX_FRAME_LEN}")
    if head is not None and len(head) > _STEP:
        raise ValueError(f"a head of {len(head)} bytes exceeds {_STEP}")
    n_data, n_parity, blocks = frame_layout(n, fec_percent)
    crc = zlib.crc32(frame_bytes)
    frame_id &= _U32
    pack, crc32, pack_crc, join = icd.UDP_V2_HEADER.pack, zlib.crc32, icd.UDP_V2_CRC.pack, b"".join

    def datagram(kind: int, shard: int, payload) -> bytes:
        header = pack(icd.UDP_MAGIC, icd.UDP_VERSION_V2, kind, shard, n_data, frame_id, n, crc, n_parity, blocks, 0)
        return join((header, pack_crc(crc32(payload, crc32(header))), payload))

    view = memoryview(frame_bytes)
    kind = icd.UDP_KIND_FRAGMENT
    out = [datagram(kind, i, view[i * _STEP:(i + 1) * _STEP]) for i in range(n_data)]
    if n_parity:
        size = min(n, _STEP)
        shards = np.zeros((n_data, size), np.uint8)
        shards.reshape(-1)[:n] = np.frombuffer(frame_bytes, np.uint8)
        parity = np.empty((n_parity, size), np.uint8)
        for b in range(blocks):
            m = _block_size(n_parity, b, blocks)
            if m:
                parity[b::blocks] = fec.encode(shards[b::blocks], m)
        flat = memoryview(parity.reshape(-1))
        out += [datagram(kind, n_data + j, flat[j * size:(j + 1) * size]) for j in range(n_parity)]
    if head is not None:
        heads = [datagram(icd.UDP_KIND_HEAD, c, head) for c in range(icd.UDP_HEAD_COPIES)]
        out = heads[:1] + out + heads[1:]
    return out


def _json_datagram(kind: int, obj: Mapping[str, Any], version: int) -> bytes:
    payload = json.dumps(obj, separators=(",", ":"), allow_nan=False).encode("utf-8")
    if len(payload) > _STEP:
        raise ValueError(f"JSON payload of {len(payload)} bytes exceeds {_STEP}")
    return FrameHeader(kind, 0, 1, 0, len(payload), zlib.crc32(payload), version).pack(payload)


def encode_daemon_status(status: DaemonStatus, version: int = icd.UDP_VERSION_V2) -> bytes:
    """A kind-2 datagram carrying the status fields as JSON."""
    return _json_datagram(icd.UDP_KIND_STATUS, dict(status.fields), version)


def encode_control_ack(ack: ControlAck, version: int = icd.UDP_VERSION_V2) -> bytes:
    """A kind-3 datagram answering a control command."""
    return _json_datagram(icd.UDP_KIND_ACK, {"cmd": ack.cmd, "ok": bool(ack.ok), "error": ack.error,
                                             "settings": dict(ack.settings)}, version)


# ============================================================================ the receiver

class _Assembly:
    """A version-1 frame in reassembly: the fragments received."""

    __slots__ = ("frame_len", "frag_count", "crc", "started", "parts", "received")

    def __init__(self, frame_len: int, frag_count: int, crc: int, started: float) -> None:
        self.frame_len, self.frag_count, self.crc, self.started = frame_len, frag_count, crc, started
        self.parts: list = [None] * frag_count
        self.received = 0


class _AssemblyV2:
    """A version-2 frame in reassembly: its shards, each block's count, and its head."""

    __slots__ = ("frame_len", "frag_count", "n_parity", "blocks", "crc", "layout", "started", "parts", "received",
                 "data_received", "have", "k", "ready", "head", "sender", "frame_id")

    def __init__(self, layout: tuple, started: float, sender: Any, frame_id: int) -> None:
        self.layout = layout                    # (frame_len, n_data, n_parity, blocks, frame_crc32)
        self.frame_len, self.frag_count, self.n_parity, self.blocks, self.crc = layout
        self.started, self.sender, self.frame_id = started, sender, frame_id
        self.parts: list = [None] * (self.frag_count + self.n_parity)
        self.received = self.data_received = self.ready = 0
        self.have = [0] * self.blocks           # shards received per block
        self.k = [_block_size(self.frag_count, b, self.blocks) for b in range(self.blocks)]   # data shards per block
        self.head: Frame | None = None


_DELIVERED, _ABANDONED = True, False
_V2_CRC_AT = icd.UDP_V2_HEADER.size     # the datagram CRC follows the 26 header bytes it covers
_V2_SIZE = icd.UDP_V2_HEADER_SIZE
_V2_UNPACK = struct.Struct(icd.UDP_V2_HEADER.format + icd.UDP_V2_CRC.format.lstrip("<")).unpack_from
_crc32 = zlib.crc32
_SUPERSEDE_WINDOW = 1024
EXPIRE_EVERY_S = 0.01               # feed() checks the timeouts at most this often            # a delivered frame supersedes older ones at most this many frame ids back


class FrameAssembler:
    """Reassembles camera-daemon datagrams of either version into Frames; decodes status (kind 2)
    and acks (kind 3). Version 2 frames are rebuilt with their parity when fragments are missing.

    feed(datagram, now, sender) with `now` a monotonic time in seconds and `sender` any hashable
    (e.g. the (host, port) of the datagram) returns the messages that became complete; frames are
    keyed by (sender, frame_id). expire(now) returns what the timeout gives up (see below).

    Accounting: datagrams = fragments + heads + messages + malformed + datagram_crc_errors +
    duplicate_fragments + stale_fragments + redundant, where stale fragments belong to a frame that
    timed out, was evicted, superseded or failed its CRC, and redundant ones arrived when their
    frame was already delivered (parity after the data, the head's second copy). Each frame started
    ends as one of frames, crc_errors, malformed_frames, timeouts, evicted, superseded, or is in
    flight. A v2 frame given up (timeout, evicted, superseded: a newer frame of the same sender was
    delivered) is delivered incomplete (`Frame.complete` False, counted `frames_partial`) when its
    head or part of its image arrived. `recovered_fragments` counts data shards rebuilt from parity,
    `frames_recovered` the frames that needed it. `data_bytes` / `fec_bytes`: bytes of data shards /
    of parity and head datagrams received (their ratio is the overhead of the error correction).
    lost_frames / reordered_frames come from the frame_id of frames delivered complete (u32 wrap),
    per sender: with version 2 that is the frames lost after error correction.
    Memory: at most REASSEMBLY_MAX_IN_FLIGHT frames, each at most MAX_FRAME_LEN of data and as much
    parity, held as the datagrams received; when the limit is reached, a new frame evicts the frame
    with the fewest datagrams received (the oldest of those), so a flood of one-datagram frames
    never evicts a frame that is really arriving. Finished frame ids are remembered for a bounded
    time and number.
    """

    COUNTERS = ("datagrams", "bytes", "fragments", "heads", "messages", "frames", "crc_errors",
                "datagram_crc_errors", "malformed", "malformed_frames", "timeouts", "evicted", "superseded",
                "duplicate_fragments", "stale_fragments", "redundant", "unknown_sections", "recovered_fragments",
                "frames_recovered", "frames_partial", "data_bytes", "fec_bytes", "lost_frames",
                "reordered_frames")
    FINISHED_MEMORY = 64            # frame ids remembered to drop late fragments of finished frames
    FINISHED_MEMORY_S = 4 * icd.REASSEMBLY_TIMEOUT_S
    MAX_SENDERS = 16                # frame_id trackers and previous images kept (one per sender)

    def __init__(self, max_in_flight: int = icd.REASSEMBLY_MAX_IN_FLIGHT,
                 timeout_s: float = icd.REASSEMBLY_TIMEOUT_S) -> None:
        self.max_in_flight = max_in_flight
        self.timeout_s = timeout_s
        for name in self.COUNTERS[:-2]:
            setattr(self, name, 0)
        self._assemblies: OrderedDict[tuple, _Assembly | _AssemblyV2] = OrderedDict()   # oldest first
        self._finished: OrderedDict[tuple, tuple[float, bool]] = OrderedDict()
        self._trackers: OrderedDict[Any, SequenceTracker] = OrderedDict()
        self._next_expire = -math.inf

    @property
    def in_flight(self) -> int:
        return len(self._assemblies)

    @property
    def buffered_bytes(self) -> int:
        """Payload bytes held by incomplete frames."""
        return sum(len(p) for a in self._assemblies.values() for p in a.parts if p is not None)

    lost_frames = property(lambda self: sum(t.lost for t in self._trackers.values()))
    reordered_frames = property(lambda self: sum(t.reordered for t in self._trackers.values()))

    @property
    def overhead_percent(self) -> float:
        """Parity and head bytes received per 100 data bytes (nan before any data)."""
        return 100.0 * self.fec_bytes / self.data_bytes if self.data_bytes else float("nan")

    def counters(self) -> dict[str, float]:
        """Every counter by name, and `fec_overhead_percent` once version-2 data has arrived."""
        out: dict[str, float] = {name: getattr(self, name) for name in self.COUNTERS}
        if self.data_bytes:
            out["fec_overhead_percent"] = round(self.overhead_percent, 2)
        return out

    # --- ending frames -----------------------------------------------------------------------------
    def expire(self, now: float) -> list:
        """Give up frames whose first datagram is older than the timeout (feed calls this too);
        returns what they deliver incomplete (version 2)."""
        out: list = []
        assemblies = self._assemblies
        while assemblies:
            key, a = next(iter(assemblies.items()))
            if now - a.started < self.timeout_s:
                break
            self.timeouts += 1
            self._give_up(key, now, out)
        finished = self._finished
        while finished:
            key, (when, _) = next(iter(finished.items()))
            if now - when < self.FINISHED_MEMORY_S:
                break
            del finished[key]
        self._next_expire = now + EXPIRE_EVERY_S
        return out

    def _finish(self, key: tuple, now: float, state: bool) -> None:
        finished = self._finished
        finished[key] = (now, state)
        finished.move_to_end(key)
        if len(finished) > self.FINISHED_MEMORY:
            finished.popitem(last=False)

    def _give_up(self, key: tuple, now: float, out: list) -> None:
        a = self._assemblies.pop(key)
        self._finish(key, now, _ABANDONED)
        if isinstance(a, _AssemblyV2):
            frame = self._partial(a)
            if frame is not None:
                self.frames_partial += 1
                out.append(frame)

    def _evict(self, now: float, out: list) -> None:
        key = min(self._assemblies, key=lambda k: self._assemblies[k].received)   # the oldest of the least
        self.evicted += 1
        self._give_up(key, now, out)

    # --- feeding -----------------------------------------------------------------------------------
    def feed(self, datagram: bytes, now: float, sender: Any = None) -> list:
        self.datagrams += 1
        n = len(datagram)
        self.bytes += n
        out = self.expire(now) if now >= self._next_expire and (self._assemblies or self._finished) else []
        if n < icd.UDP_HEADER_SIZE or datagram[:4] != icd.UDP_MAGIC:
            self.malformed += 1
            return out
        version = datagram[4]
        if version == icd.UDP_VERSION:
            if n > icd.UDP_HEADER_SIZE + _STEP:
                self.malformed += 1
                return out
            _, _, kind, index, count, frame_id, frame_len, crc, _ = icd.UDP_HEADER.unpack_from(datagram)
            if kind == icd.UDP_KIND_FRAGMENT:
                return out + self._fragment(datagram, n, index, count, frame_id, frame_len, crc, now, sender)
            return out + self._json(kind, datagram[icd.UDP_HEADER_SIZE:], sender)
        if version == icd.UDP_VERSION_V2:
            return out + self._feed_v2(datagram, n, now, sender)
        self.malformed += 1
        return out

    def _json(self, kind: int, payload: bytes, sender: Any) -> list:
        message = self._json_message(kind, payload, sender) \
            if kind in (icd.UDP_KIND_STATUS, icd.UDP_KIND_ACK) else None
        if message is None:
            self.malformed += 1
            return []
        self.messages += 1
        return [message]

    def _json_message(self, kind: int, payload: bytes, sender: Any):
        try:
            obj = _loads_object(payload)
        except ControlError:
            return None
        if kind == icd.UDP_KIND_STATUS:
            return DaemonStatus(MappingProxyType(obj), sender)
        cmd, ok, error = obj.get("cmd"), obj.get("ok"), obj.get("error")
        settings = obj.get("settings", {})
        if not (isinstance(cmd, str) and isinstance(ok, bool) and (error is None or isinstance(error, str))
                and isinstance(settings, dict)):
            return None
        return ControlAck(cmd, ok, error, MappingProxyType(settings), sender)

    def _start(self, key: tuple, now: float, out: list):
        """None if the frame already finished (the datagram is counted by the caller), else room for
        a new frame is made."""
        done = self._finished.get(key)
        if done is not None:
            return done[1]
        if len(self._assemblies) >= self.max_in_flight:
            self._evict(now, out)
        return None

    # --- version 1 ---------------------------------------------------------------------------------
    def _fragment(self, datagram, n, index, count, frame_id, frame_len, crc, now, sender) -> list:
        if frame_len > icd.MAX_FRAME_LEN or count != _frag_count(frame_len) or index >= count:
            self.malformed += 1
            return []
        size = n - icd.UDP_HEADER_SIZE
        if size != (_STEP if index < count - 1 else frame_len - _STEP * (count - 1)):
            self.malformed += 1
            return []
        key = (sender, frame_id)
        assemblies = self._assemblies
        a = assemblies.get(key)
        out: list = []
        if a is None:
            done = self._start(key, now, out)
            if done is not None:
                if done is _DELIVERED:
                    self.duplicate_fragments += 1
                else:
                    self.stale_fragments += 1
                return out
            a = assemblies[key] = _Assembly(frame_len, count, crc, now)
        elif not isinstance(a, _Assembly) or a.frame_len != frame_len or a.frag_count != count or a.crc != crc:
            self.malformed += 1
            return out
        parts = a.parts
        if parts[index] is not None:
            self.duplicate_fragments += 1
            return out
        parts[index] = datagram[icd.UDP_HEADER_SIZE:]
        self.fragments += 1
        a.received += 1
        if a.received < count:
            return out
        del assemblies[key]
        frame = self._complete(key, b"".join(parts), crc, now, sender)
        return out + ([frame] if frame is not None else [])

    def _complete(self, key: tuple, frame_bytes: bytes, crc: int, now: float, sender: Any) -> Frame | None:
        """A frame whose bytes are all in: CRC, sections, counters."""
        if zlib.crc32(frame_bytes) != crc:
            self.crc_errors += 1
            self._finish(key, now, _ABANDONED)
            return None
        self._finish(key, now, _DELIVERED)
        try:
            frame = decode_frame(frame_bytes, key[1], sender)
        except FrameFormatError:
            self.malformed_frames += 1
            return None
        self.frames += 1
        self.unknown_sections += frame.unknown_sections
        self._tracker(sender).update(key[1])
        return frame

    def _tracker(self, sender: Any) -> SequenceTracker:
        tracker = self._trackers.get(sender)
        if tracker is None:
            if len(self._trackers) >= self.MAX_SENDERS:
                self._trackers.popitem(last=False)
            tracker = self._trackers[sender] = SequenceTracker()
        return tracker

    # --- version 2 ---------------------------------------------------------------------------------
    def _feed_v2(self, datagram: bytes, n: int, now: float, sender: Any) -> list:
        if not _V2_SIZE <= n <= _V2_SIZE + _STEP:
            self.malformed += 1
            return []
        _, _, kind, shard, n_data, frame_id, frame_len, crc, n_parity, blocks, _, stated = _V2_UNPACK(datagram)
        view = memoryview(datagram)
        payload = view[_V2_SIZE:]                       # kept as a view: the datagram is not copied again
        if _crc32(payload, _crc32(view[:_V2_CRC_AT])) != stated:
            self.datagram_crc_errors += 1
            return []
        if kind != icd.UDP_KIND_FRAGMENT and kind != icd.UDP_KIND_HEAD:
            return self._json(kind, bytes(payload), sender)
        key = (sender, frame_id)
        layout = (frame_len, n_data, n_parity, blocks, crc)
        a = self._assemblies.get(key)
        known = a is not None and type(a) is _AssemblyV2 and a.layout == layout
        if not known and not self._valid_layout(frame_len, n_data, n_parity, blocks):
            self.malformed += 1
            return []
        size = n - _V2_SIZE
        if kind == icd.UDP_KIND_FRAGMENT:
            if shard >= n_data + n_parity or size != (_STEP if shard < n_data - 1 else
                                                      frame_len - _STEP * (n_data - 1) if shard == n_data - 1
                                                      else min(frame_len, _STEP)):
                self.malformed += 1
                return []
        elif shard >= icd.UDP_HEAD_COPIES:
            self.malformed += 1
            return []
        if kind == icd.UDP_KIND_FRAGMENT and shard < n_data:
            self.data_bytes += n
        else:
            self.fec_bytes += n
        out: list = []
        if a is None:
            done = self._start(key, now, out)
            if done is not None:
                if done is _DELIVERED and (kind == icd.UDP_KIND_HEAD or shard >= n_data):
                    self.redundant += 1
                elif done is _DELIVERED:
                    self.duplicate_fragments += 1
                else:
                    self.stale_fragments += 1
                return out
            a = self._assemblies[key] = _AssemblyV2(layout, now, sender, frame_id)
        elif not known:
            self.malformed += 1
            return out
        if kind == icd.UDP_KIND_HEAD:
            if a.head is not None:
                self.redundant += 1
                return out
            try:
                a.head = decode_frame(bytes(payload), frame_id, sender)
            except FrameFormatError:
                self.malformed += 1
                return out
            self.heads += 1
            a.received += 1
            return out
        parts = a.parts
        if parts[shard] is not None:
            self.duplicate_fragments += 1
            return out
        parts[shard] = payload
        self.fragments += 1
        a.received += 1
        if shard < n_data:
            a.data_received += 1
            b = shard % blocks
        else:
            b = (shard - n_data) % blocks
        have = a.have
        have[b] += 1
        if have[b] == a.k[b]:
            a.ready += 1
        if a.data_received == n_data or a.ready == blocks:
            self._deliver_v2(key, a, now, out)
        return out

    @staticmethod
    def _valid_layout(frame_len: int, n_data: int, n_parity: int, blocks: int) -> bool:
        return (frame_len <= icd.MAX_FRAME_LEN and n_data == _frag_count(frame_len) and n_parity <= n_data
                and 1 <= blocks <= n_data and _block_size(n_data, 0, blocks) <= icd.FEC_MAX_BLOCK_DATA
                and _block_size(n_parity, 0, blocks) <= icd.FEC_MAX_BLOCK_PARITY)

    def _deliver_v2(self, key: tuple, a: _AssemblyV2, now: float, out: list) -> None:
        del self._assemblies[key]
        if a.data_received < a.frag_count:
            self.recovered_fragments += self._recover(a)
            self.frames_recovered += 1
        frame = self._complete(key, b"".join(a.parts[:a.frag_count]), a.crc, now, a.sender)
        if frame is None:
            return
        # frames of the same sender still in flight that are older than this one will not complete:
        # the sender sends a frame's datagrams before the next frame's. Give them up before it.
        for other in [k for k, o in self._assemblies.items() if o.sender == a.sender and isinstance(o, _AssemblyV2)
                      and 0 < (a.frame_id - o.frame_id) % icd.SEQ_MODULUS <= _SUPERSEDE_WINDOW]:
            self.superseded += 1
            self._give_up(other, now, out)
        out.append(frame)

    @staticmethod
    def _recover(a: _AssemblyV2) -> int:
        """Rebuild the missing data shards of every block that has enough shards; returns how many."""
        n_data, blocks, parts = a.frag_count, a.blocks, a.parts
        size = min(a.frame_len, _STEP)
        last = a.frame_len - _STEP * (n_data - 1)
        rebuilt = 0
        for b in range(blocks):
            k = a.k[b]
            m = _block_size(a.n_parity, b, blocks)
            data = list(range(b, n_data, blocks))
            missing = [i for i in data if parts[i] is None]
            if not missing or a.have[b] < k:
                continue
            shards = {}
            for pos, i in enumerate(data):
                if parts[i] is not None:
                    shards[pos] = parts[i] if len(parts[i]) == size else bytes(parts[i]) + bytes(size - len(parts[i]))
            for r, j in enumerate(range(b, a.n_parity, blocks)):
                if parts[n_data + j] is not None:
                    shards[k + r] = parts[n_data + j]
            rows = fec.recover(k, m, shards)
            for i in missing:
                parts[i] = rows[i // blocks].tobytes()[:last if i == n_data - 1 else size]
                rebuilt += 1
        return rebuilt

    def _partial(self, a: _AssemblyV2) -> Frame | None:
        """What a given-up version-2 frame still shows: META and CELLS (the head's, or the frame's own
        sections where their bytes came), FLOW if all its bytes came, and the rows of a raw image whose
        bytes came (the others marked missing). None when nothing of it is usable. Reads only the bytes
        it parses: a forged frame of 4 MiB costs no 4 MiB here."""
        head = a.head
        parts, n_data = a.parts, a.frag_count
        if head is None and parts[0] is None and a.have[0] < a.k[0]:
            return None                          # no head, and no way to read the first section header
        if a.data_received < n_data:
            self._recover(a)                     # blocks with enough shards are whole again
        present = np.array([p is not None for p in parts[:n_data]])
        whole = np.concatenate(([0], np.cumsum(present)))      # whole[j] - whole[i]: shards i..j-1 present

        def have(start: int, stop: int) -> bool:
            if stop <= start:
                return True
            first, last = start // _STEP, (stop - 1) // _STEP
            return stop <= a.frame_len and whole[last + 1] - whole[first] == last - first + 1

        def read(start: int, stop: int) -> bytes:
            """Frame bytes [start, stop); zeros where a shard is missing."""
            out = bytearray(stop - start)
            for i in range(start // _STEP, (stop - 1) // _STEP + 1 if stop > start else 0):
                if parts[i] is not None:
                    lo, hi = max(start, i * _STEP), min(stop, i * _STEP + len(parts[i]))
                    out[lo - start:hi - start] = parts[i][lo - i * _STEP:hi - i * _STEP]
            return bytes(out)

        meta, cells = (head.meta, head.cells) if head is not None else (None, None)
        translation = head.translation if head is not None else None
        flow = image = None
        image_at = None
        pos, header = 0, icd.SECTION_HEADER
        sections = 0
        while pos + header.size <= a.frame_len and have(pos, pos + header.size) and sections < MAX_SECTIONS_PER_FRAME:
            sections += 1
            section_id, _, length = header.unpack_from(read(pos, pos + header.size))
            start, stop = pos + header.size, pos + header.size + length
            if stop > a.frame_len:
                break
            if section_id == icd.SECTION_IMAGE_RAW:
                image_at = (start, length)
            elif section_id in (icd.SECTION_META, icd.SECTION_FLOW, icd.SECTION_CELLS,
                                icd.SECTION_TRANSLATION) and have(start, stop):
                try:
                    one = decode_frame(read(pos, stop), a.frame_id, a.sender)
                except FrameFormatError:
                    break
                meta, flow, cells = meta or one.meta, flow or one.flow, cells or one.cells
                translation = translation or one.translation
            pos = stop
        if image_at is not None and meta is not None and image_at[1] == meta.width * meta.height and meta.width:
            start, length = image_at
            rows = np.arange(meta.height)
            first = (start + rows * meta.width) // _STEP
            last = (start + (rows + 1) * meta.width - 1) // _STEP
            ok = whole[last + 1] - whole[first] == last - first + 1
            if ok.any():
                pixels = np.frombuffer(read(start, start + length), np.uint8).reshape(meta.height, meta.width).copy()
                missing = ~ok
                pixels[missing] = 0                 # also the part of a missing row that did come
                pixels.flags.writeable = missing.flags.writeable = False
                image = ImageRaw(meta.width, meta.height, pixels, missing)
        if meta is None and cells is None and image is None:
            return None
        return Frame(a.frame_id, meta, image, flow, cells, 0, a.sender, complete=False, translation=translation)
