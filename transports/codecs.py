"""Pure wire codecs of docs/icd.md: feed bytes, get messages; no sockets, threads or Qt.

Every decoder here is an object you feed what arrived (serial bytes, UDP datagrams, CAN frames);
it returns the complete messages and counts everything else. A decoder never raises on what it is
fed and keeps its memory bounded: every length field is checked before anything is allocated.
Encoders are plain functions (or methods of the CAN message) for the sender side, used by the
hardware stand-ins and the tests; they raise ValueError on values the wire cannot carry.

Sections: shared helpers, serial (4.1), UDP frame sections (4.2), UDP control (4.3), CAN (4.4).
The UDP datagrams that carry frames (fragments, error correction, reassembly) are in `udp_frames`.
All numbers come from `transports.icd`.
"""

from __future__ import annotations

import binascii
import json
import math
import struct
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Any, Mapping, Union

import numpy as np

from transports import icd

__all__ = [
    # shared
    "SequenceTracker", "cobs_encode", "cobs_decode", "SERIAL_MAX_PACKET",
    # serial
    "CellsRecord", "StatusRecord", "EstimateRecord", "SerialMessage", "encode_cells", "encode_status",
    "encode_estimate", "block_float", "block_float_exponent", "SerialDecoder",
    # UDP frames
    "Meta", "ImageRaw", "ImageJpeg", "Flow", "Cells", "Translation", "RawSection", "Frame",
    "FrameFormatError", "encode_frame", "decode_frame", "DaemonStatus", "ControlAck",
    # UDP control
    "ControlError", "Subscribe", "SetStream", "StatusRequest", "ControlCommand",
    "encode_command", "decode_command", "validate_command",
    # CAN
    "CanCellFrame", "CellsFromCan", "CanDecoder", "encode_can_sums", "encode_can_translation",
]

_U32 = icd.SEQ_MODULUS - 1
_I32_MIN, _I32_MAX = -(2**31), 2**31 - 1
_I16_MIN, _I16_MAX = -(2**15), 2**15 - 1
_U16_MAX, _U8_MAX = 2**16 - 1, 2**8 - 1
_FLT_MAX = float(np.finfo(np.float32).max)
_FLT64_MAX = float(np.finfo(np.float64).max)
_INV_CELL_SCALE = 1.0 / icd.CELL_SCALE          # a power of two: raw * it == raw / 128 exactly
_INV_GAIN_SCALE = 1.0 / icd.GAIN_SCALE


# ============================================================================ shared helpers

def _quantise(value: float, scale: float, lo: int, hi: int) -> int:
    """round(value / scale) saturated to [lo, hi]; NaN -> 0. Infinities saturate."""
    x = value / scale
    if x != x:
        return 0
    if x >= hi:
        return hi
    if x <= lo:
        return lo
    return round(x)


def _saturate_int(value: int, hi: int) -> int:
    return 0 if value < 0 else hi if value > hi else int(value)


def _to_f32_range(value: float) -> float:
    """Python floats beyond the float32 range become +-inf instead of making struct raise."""
    value = float(value)
    if value != value or abs(value) <= _FLT_MAX:
        return value
    return math.copysign(math.inf, value)


class SequenceTracker:
    """Counts lost, duplicate and reordered messages of one u32 counter that wraps (seq, frame_id).

    Keeps a bitmap of the last `WINDOW` counter values. A forward jump of d counts d - 1 lost; a
    late arrival inside the window that was missing counts as reordered and is taken back from
    lost; one already seen is a duplicate. A value further back than the window counts as
    reordered; if the next value follows it, the sender restarted: the tracker re-anchors there and
    counts a restart instead (one stray late value does not re-anchor).
    """

    WINDOW = 64
    __slots__ = ("highest", "_mask", "_span", "_restart_at", "lost", "duplicates", "reordered", "restarts")

    def __init__(self) -> None:
        self.highest: int | None = None
        self._mask = 0
        self._span = 0          # how far `highest` is from the earliest value seen (capped)
        self._restart_at: int | None = None   # the value that would confirm a restart
        self.lost = 0
        self.duplicates = 0
        self.reordered = 0
        self.restarts = 0

    def update(self, seq: int) -> None:
        highest = self.highest
        if highest is None:
            self.highest, self._mask, self._span = seq, 1, 0
            return
        d = (seq - highest) & _U32
        window = self.WINDOW
        if self._restart_at is not None:
            confirmed, self._restart_at = seq == self._restart_at, None
            if confirmed:
                self.reordered -= 1
                self.restarts += 1
                self.highest, self._mask, self._span = seq, 0b11, 1
                return
        if d == 1:                                  # the common case first
            self.highest = seq
            self._mask = ((self._mask << 1) | 1) & ((1 << window) - 1)
            if self._span < window:
                self._span += 1
        elif d == 0:
            self.duplicates += 1
        elif d < icd.SEQ_MODULUS // 2:
            self.lost += d - 1
            self.highest = seq
            self._mask = (((self._mask << d) | 1) & ((1 << window) - 1)) if d < window else 1
            self._span = min(window, self._span + d)
        else:
            back = (highest - seq) & _U32
            if back < window:
                bit = 1 << back
                if self._mask & bit:
                    self.duplicates += 1
                else:
                    self._mask |= bit
                    self.reordered += 1
                    if back < self._span:           # it had been counted lost
                        self.lost -= 1
                    else:                           # before the earliest so far: the gap to it is lost
                        self.lost += back - self._span - 1
                        self._span = back
            else:
                self.reordered += 1
                self._restart_at = (seq + 1) & _U32


def cobs_encode(data: bytes) -> bytes:
    """Consistent-overhead byte stuffing: the result contains no 0x00 (the delimiter is not added)."""
    out = bytearray()
    blocks = bytes(data).split(b"\x00")
    last = len(blocks) - 1
    for index, block in enumerate(blocks):
        peeled = False
        while len(block) >= 0xFE:
            out.append(0xFF)
            out += block[:0xFE]
            block = block[0xFE:]
            peeled = True
        if index == last and peeled and not block:
            break                                   # canonical: no trailing empty block after 0xFF
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(packet: bytes) -> bytes:
    """Inverse of cobs_encode (packet without its delimiter). Raises ValueError if not valid COBS."""
    packet = bytes(packet)
    out = bytearray()
    n, i = len(packet), 0
    while i < n:
        code = packet[i]
        if code == 0:
            raise ValueError("a COBS packet contains no 0x00 byte")
        end = i + code
        if end > n:
            raise ValueError("a COBS block runs past the end of the packet")
        block = packet[i + 1:end]
        if 0 in block:
            raise ValueError("a COBS packet contains no 0x00 byte")
        out += block
        i = end
        if code != 0xFF and i < n:
            out.append(0)
    return bytes(out)


def _cobs_max_len(n: int) -> int:
    return n + 1 + n // 0xFE


# ============================================================================ 4.1 serial

@dataclass(frozen=True, slots=True)
class CellsRecord:
    """One full-rate cell record of one camera (serial type CELLS, version 1 or 2). axis_deg /
    rate_dps are NaN when invalid. `extra`: the extra values (version 2 only): the frame's ten
    gradient sums in gradient.SUM_NAMES order when the ARM had them (docs/icd.md section 7.9), else
    none."""

    seq: int
    t_us: int
    camera: int
    flags: int
    dendrites: tuple[float, ...]    # VS1..VS10, HSN, HSE, HSS
    axon: tuple[float, ...]         # VS1..VS10 axon terminals
    axis_deg: float
    rate_dps: float
    extra: tuple[float, ...] = ()
    # the record's place on the session's time line (transports.sensor_time; not on the wire: the
    # station stamps it, equality ignores it)
    sensor_time: Any = field(default=None, compare=False)

    @property
    def axis_valid(self) -> bool:
        return bool(self.flags & icd.FLAG_AXIS_VALID)

    @property
    def rate_valid(self) -> bool:
        return bool(self.flags & icd.FLAG_RATE_VALID)


@dataclass(frozen=True, slots=True)
class StatusRecord:
    """The ARM board's 1 Hz status (serial type STATUS); version 2 sends one per camera, version 1
    has no camera field and decodes as camera 0."""

    seq: int
    t_us: int
    gain: float
    exposure_us: int
    mean_pixel: int
    can_errors: int
    uptime_s: int
    camera: int = 0
    sensor_time: Any = field(default=None, compare=False)     # see CellsRecord


@dataclass(frozen=True, slots=True)
class EstimateRecord:
    """The fused body-frame estimate of a frame (serial type ESTIMATE, version 2): axis azimuth in
    (-90, 90] deg of body X and the signed rate about it (right-hand rule), NaN when invalid;
    `cameras` bit i set: camera i contributed; `n_cameras`: cameras the ARM has (1 or 2)."""

    seq: int
    t_us: int
    flags: int
    cameras: int
    n_cameras: int
    axis_deg: float
    rate_dps: float
    sensor_time: Any = field(default=None, compare=False)     # see CellsRecord

    @property
    def axis_valid(self) -> bool:
        return bool(self.flags & icd.FLAG_AXIS_VALID)

    @property
    def rate_valid(self) -> bool:
        return bool(self.flags & icd.FLAG_RATE_VALID)


SerialMessage = Union[CellsRecord, StatusRecord, EstimateRecord]

_CELLS_HEAD = icd.SERIAL_HEADER.pack(icd.SERIAL_TYPE_CELLS, icd.SERIAL_VERSION_CELLS)
_STATUS_HEAD = icd.SERIAL_HEADER.pack(icd.SERIAL_TYPE_STATUS, icd.SERIAL_VERSION_STATUS)
_CELLS_V2_HEAD = icd.SERIAL_HEADER.pack(icd.SERIAL_TYPE_CELLS, icd.SERIAL_VERSION_CELLS_V2)
_STATUS_V2_HEAD = icd.SERIAL_HEADER.pack(icd.SERIAL_TYPE_STATUS, icd.SERIAL_VERSION_STATUS_V2)
_ESTIMATE_HEAD = icd.SERIAL_HEADER.pack(icd.SERIAL_TYPE_ESTIMATE, icd.SERIAL_VERSION_ESTIMATE)
_SERIAL_OVERHEAD = icd.SERIAL_HEADER.size + icd.SERIAL_CRC.size
_CELLS_BODY = _SERIAL_OVERHEAD + icd.SERIAL_CELLS_PAYLOAD_SIZE
_STATUS_BODY = _SERIAL_OVERHEAD + icd.SERIAL_STATUS_PAYLOAD_SIZE
_CELLS_V2_BODY = _SERIAL_OVERHEAD + icd.SERIAL_CELLS_V2_PAYLOAD_SIZE                 # with n_extra = 0
_CELLS_V2_MAX_BODY = _CELLS_V2_BODY + icd.SERIAL_EXTRA_SIZE * icd.SERIAL_MAX_EXTRA
_STATUS_V2_BODY = _SERIAL_OVERHEAD + icd.SERIAL_STATUS_V2_PAYLOAD_SIZE
_ESTIMATE_BODY = _SERIAL_OVERHEAD + icd.SERIAL_ESTIMATE_PAYLOAD_SIZE
#: longest valid serial packet (any version) without its delimiter; anything longer is dropped as oversize
SERIAL_MAX_PACKET = _cobs_max_len(max(_CELLS_BODY, _STATUS_BODY, _CELLS_V2_MAX_BODY, _STATUS_V2_BODY,
                                      _ESTIMATE_BODY))
_SERIAL_MIN_PACKET = 1 + _SERIAL_OVERHEAD      # the code byte plus an empty payload
# The decoder compares packet lengths with body + 1: exact while no valid body reaches 254 bytes.
assert SERIAL_MAX_PACKET == max(_CELLS_BODY, _CELLS_V2_MAX_BODY) + 1 and SERIAL_MAX_PACKET - 1 < icd.SERIAL_COBS_BLOCK
# 2**e for every i8 exponent e, indexed by e itself (a negative e wraps to the table's end)
_POW2 = tuple(math.ldexp(1.0, i if i <= icd.BFP_EXP_MAX else i - 256) for i in range(256))
_EXTRA_STRUCTS = tuple(struct.Struct(f"<{n}h") for n in range(icd.SERIAL_MAX_EXTRA + 1))


def _serial_packet(head: bytes, payload: bytes) -> bytes:
    body = head + payload
    body += icd.SERIAL_CRC.pack(binascii.crc_hqx(body, icd.SERIAL_CRC_INIT))
    return cobs_encode(body) + icd.SERIAL_DELIMITER


def block_float_exponent(values, what: str = "values") -> int:
    """The exponent `block_float` gives a group of values (the same checks), without its mantissas."""
    return _block_exponent([float(v) for v in values], what)


def _block_exponent(values: list, what: str) -> int:
    peak = 0.0
    for v in values:
        a = abs(v)
        if not a <= _FLT64_MAX:
            raise ValueError(f"{what} must be finite in ICD v2, got {v!r}")
        if a > peak:
            peak = a
    if peak == 0.0:
        return 0
    _, x = math.frexp(peak)                         # peak = m * 2**x, 0.5 <= m < 1
    e = x - 15                                      # peak / 2**e = m * 2**15 in [16384, 32768)
    if round(math.ldexp(peak, -e)) > icd.BFP_MANTISSA_MAX:
        e += 1                                      # m * 2**15 rounds to 32768
    return min(max(e, icd.BFP_EXP_MIN), icd.BFP_EXP_MAX)


def block_float(values, what: str = "values") -> tuple[int, list[int]]:
    """(exponent, mantissas) of a group of values in ICD v2's block floating point:
    value = mantissa * 2**exponent. The exponent is the smallest e in [-128, 127] with
    round(max|v| / 2**e) <= 32767 (0 for a group of zeros or an empty one); mantissas are
    round(v / 2**e), ties to even, clipped to [-32767, 32767] (which only a peak beyond
    32767.5 * 2**127 needs). NaN or an infinity is a ValueError."""
    values = [float(v) for v in values]
    e = _block_exponent(values, what)
    hi = icd.BFP_MANTISSA_MAX
    lo = -hi
    out = []
    for v in values:
        m = round(math.ldexp(v, -e))
        out.append(hi if m > hi else lo if m < lo else m)
    return e, out


def _axis_rate_raw(flags: int, axis: float, rate: float) -> tuple[int, int, int]:
    """(flags, axis_cdeg, rate_ddps): a NaN clears its valid bit; a field whose bit is clear is 0."""
    if axis != axis:
        flags &= ~icd.FLAG_AXIS_VALID
    if rate != rate:
        flags &= ~icd.FLAG_RATE_VALID
    axis_raw = _quantise(axis, icd.AXIS_SCALE_DEG, _I16_MIN, _I16_MAX) if flags & icd.FLAG_AXIS_VALID else 0
    rate_raw = _quantise(rate, icd.RATE_SCALE_DPS, _I16_MIN, _I16_MAX) if flags & icd.FLAG_RATE_VALID else 0
    return flags, axis_raw, rate_raw


def _check_version(version: int) -> None:
    if version not in (1, 2):
        raise ValueError(f"serial ICD version must be 1 or 2, got {version!r}")


def encode_cells(record: CellsRecord, version: int = 2) -> bytes:
    """One CELLS packet, COBS(body) + 0x00. Axis/rate go to 0.01 deg / 0.1 deg/s saturated to i16;
    a NaN axis or rate goes out as 0 with its valid flag cleared; seq and t_us are taken modulo 2**32.

    version 2: dendrites, axon and extra each as block floating point (`block_float`); NaN or an
    infinity among them is a ValueError, as are more than SERIAL_MAX_EXTRA extra sums.
    version 1: cells are quantised to raw = round(value * 128) and saturated to i32, NaN -> 0; a
    record with extra sums is a ValueError (version 1 cannot carry them)."""
    _check_version(version)
    if len(record.dendrites) != icd.N_DENDRITES or len(record.axon) != icd.N_AXON:
        raise ValueError(f"a CELLS record carries {icd.N_DENDRITES} dendrites and {icd.N_AXON} axon "
                         f"values, got {len(record.dendrites)} and {len(record.axon)}")
    if not 0 <= record.camera < icd.N_CAMERAS:
        raise ValueError(f"camera must be 0..{icd.N_CAMERAS - 1}, got {record.camera!r}")
    if not 0 <= record.flags <= _U8_MAX:
        raise ValueError(f"flags must fit in a u8, got {record.flags!r}")
    extra = record.extra
    flags, axis_raw, rate_raw = _axis_rate_raw(record.flags, record.axis_deg, record.rate_dps)
    if version == 1:
        if extra:
            raise ValueError(f"a version-1 CELLS record has no extra sums, got {len(extra)}")
        cells = [_quantise(v, _INV_CELL_SCALE, _I32_MIN, _I32_MAX) for v in record.dendrites]
        cells += [_quantise(v, _INV_CELL_SCALE, _I32_MIN, _I32_MAX) for v in record.axon]
        payload = icd.SERIAL_CELLS_PAYLOAD.pack(record.seq & _U32, record.t_us & _U32, record.camera,
                                                flags, *cells, axis_raw, rate_raw)
        return _serial_packet(_CELLS_HEAD, payload)
    if len(extra) > icd.SERIAL_MAX_EXTRA:
        raise ValueError(f"a CELLS record carries at most {icd.SERIAL_MAX_EXTRA} extra sums, got {len(extra)}")
    exp_d, dendrites = block_float(record.dendrites, "dendrites")
    exp_a, axon = block_float(record.axon, "axon values")
    exp_x, extras = block_float(extra, "extra sums")
    payload = icd.SERIAL_CELLS_V2_PAYLOAD.pack(
        record.seq & _U32, record.t_us & _U32, record.camera, flags, icd.N_DENDRITES, icd.N_AXON, len(extras),
        exp_d, exp_a, exp_x, *dendrites, *axon, axis_raw, rate_raw) + _EXTRA_STRUCTS[len(extras)].pack(*extras)
    return _serial_packet(_CELLS_V2_HEAD, payload)


def encode_status(record: StatusRecord, version: int = 2) -> bytes:
    """One STATUS packet. gain = round(gain * 256); every field saturates to its wire width.
    Version 2 carries the camera (0 or 1); version 1 has no camera field and refuses camera != 0."""
    _check_version(version)
    if not 0 <= record.camera < icd.N_CAMERAS:
        raise ValueError(f"camera must be 0..{icd.N_CAMERAS - 1}, got {record.camera!r}")
    gain = record.gain
    gain_raw = 0 if gain != gain else _quantise(gain, _INV_GAIN_SCALE, 0, _U16_MAX)
    fields = (_saturate_int(record.exposure_us, _U16_MAX), _saturate_int(record.mean_pixel, _U8_MAX),
              _saturate_int(record.can_errors, _U16_MAX), _saturate_int(record.uptime_s, _U32))
    if version == 1:
        if record.camera:
            raise ValueError("a version-1 STATUS has no camera field: it cannot describe camera "
                             f"{record.camera}")
        payload = icd.SERIAL_STATUS_PAYLOAD.pack(record.seq & _U32, record.t_us & _U32, gain_raw, *fields)
        return _serial_packet(_STATUS_HEAD, payload)
    payload = icd.SERIAL_STATUS_V2_PAYLOAD.pack(record.seq & _U32, record.t_us & _U32, record.camera,
                                                gain_raw, *fields)
    return _serial_packet(_STATUS_V2_HEAD, payload)


def encode_estimate(record: EstimateRecord) -> bytes:
    """One ESTIMATE packet (version 2). Axis and rate as in CELLS (NaN clears the valid bit); a
    valid axis must lie in [-90, 90] deg (ValueError otherwise), and one that rounds to -90.00 deg
    goes out as +90.00 deg with the rate negated: the same line, named from its other end.
    `cameras` may only name cameras 0 .. n_cameras - 1; n_cameras is 1 or 2."""
    if not 0 <= record.flags <= _U8_MAX:
        raise ValueError(f"flags must fit in a u8, got {record.flags!r}")
    if not 1 <= record.n_cameras <= icd.N_CAMERAS:
        raise ValueError(f"n_cameras must be 1..{icd.N_CAMERAS}, got {record.n_cameras!r}")
    if not 0 <= record.cameras < 1 << record.n_cameras:
        raise ValueError(f"cameras must be a bit mask of cameras 0..{record.n_cameras - 1}, got {record.cameras!r}")
    axis = record.axis_deg
    if record.flags & icd.FLAG_AXIS_VALID and axis == axis and not abs(axis) <= icd.ESTIMATE_AXIS_MAX_DEG:
        raise ValueError(f"the fused axis must be in (-90, 90] deg, got {axis!r}")
    flags, axis_raw, rate_raw = _axis_rate_raw(record.flags, axis, record.rate_dps)
    half_turn = round(icd.ESTIMATE_AXIS_MAX_DEG / icd.AXIS_SCALE_DEG)
    if axis_raw == -half_turn:
        axis_raw = half_turn
        rate_raw = min(-rate_raw, _I16_MAX)
    payload = icd.SERIAL_ESTIMATE_PAYLOAD.pack(record.seq & _U32, record.t_us & _U32, flags, record.cameras,
                                               record.n_cameras, 0, axis_raw, rate_raw)
    return _serial_packet(_ESTIMATE_HEAD, payload)


class SerialDecoder:
    """COBS/CRC framing of the serial link: feed() any chunk of bytes, get complete records.

    Decodes every known (type, version): CELLS 1 and 2, STATUS 1 and 2, ESTIMATE 2, whatever
    mixture arrives. Every non-empty delimited packet ends up in exactly one of `messages`,
    `crc_errors`, `malformed` (bad COBS, unknown type/version, a length its type and counts do not
    give, CELLS v2 counts other than 13/10/at most SERIAL_MAX_EXTRA, a camera out of range, ESTIMATE
    cameras/n_cameras out of range) and `oversize` (longer than SERIAL_MAX_PACKET: dropped as it
    streams in, never buffered whole). Empty packets (0x00 0x00) are idle fill and not counted.

    Sequence accounting: `trackers[camera]` follows the CELLS seq of each camera, `estimate_tracker`
    the ESTIMATE seq (u32 wrap); duplicates and late records are still delivered. `lost`,
    `duplicates`, `reordered`, `restarts` are the sums over all three: `lost` counts every
    seq-carrying record (CELLS or ESTIMATE) that never arrived, as `messages` counts every one that
    did. STATUS carries the newest CELLS seq, not a counter of its own, and is not tracked.
    """

    COUNTERS = ("messages", "bytes", "crc_errors", "malformed", "oversize", "lost", "duplicates",
                "reordered", "restarts")

    def __init__(self) -> None:
        self.messages = 0
        self.bytes = 0
        self.crc_errors = 0
        self.malformed = 0
        self.oversize = 0
        self._buf = b""
        self._discarding = False    # inside an oversize packet: drop up to the next delimiter
        self.trackers = tuple(SequenceTracker() for _ in range(icd.N_CAMERAS))
        self.estimate_tracker = SequenceTracker()
        self._all_trackers = self.trackers + (self.estimate_tracker,)

    @property
    def buffered(self) -> int:
        """Bytes held for an incomplete packet (at most SERIAL_MAX_PACKET)."""
        return len(self._buf)

    lost = property(lambda self: sum(t.lost for t in self._all_trackers))
    duplicates = property(lambda self: sum(t.duplicates for t in self._all_trackers))
    reordered = property(lambda self: sum(t.reordered for t in self._all_trackers))
    restarts = property(lambda self: sum(t.restarts for t in self._all_trackers))

    def counters(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.COUNTERS}

    def feed(self, data: bytes) -> list[SerialMessage]:
        if not isinstance(data, bytes):
            data = bytes(data)
        self.bytes += len(data)
        if self._discarding:
            end = data.find(0)
            if end < 0:
                return []
            self._discarding = False
            buf = data[end + 1:]
        else:
            buf = self._buf + data if self._buf else data
        parts = buf.split(b"\x00")
        tail = parts.pop()
        if len(tail) > SERIAL_MAX_PACKET:
            self.oversize += 1
            self._discarding = True
            self._buf = b""
        else:
            self._buf = tail
        if not parts:
            return []

        out: list[SerialMessage] = []
        append = out.append
        crc_hqx = binascii.crc_hqx
        crc_init = icd.SERIAL_CRC_INIT
        unpack_cells = icd.SERIAL_CELLS_PAYLOAD.unpack_from
        unpack_cells2 = icd.SERIAL_CELLS_V2_PAYLOAD.unpack_from
        unpack_status = icd.SERIAL_STATUS_PAYLOAD.unpack_from
        unpack_status2 = icd.SERIAL_STATUS_V2_PAYLOAD.unpack_from
        unpack_estimate = icd.SERIAL_ESTIMATE_PAYLOAD.unpack_from
        extra_structs = _EXTRA_STRUCTS
        pow2 = _POW2
        # packet lengths without the delimiter (body + 1: no valid body reaches 254 bytes)
        cells_len = _CELLS_BODY + 1
        cells2_len = _CELLS_V2_BODY + 1                 # n_extra = 0; + 2 per extra sum
        status_len = _STATUS_BODY + 1
        status2_len = _STATUS_V2_BODY + 1
        estimate_len = _ESTIMATE_BODY + 1
        n_extra_at = 3 + icd.SERIAL_CELLS_V2_N_EXTRA_OFFSET    # body[0] is the first code byte's slot
        extra_at = 3 + icd.SERIAL_CELLS_V2_PAYLOAD_SIZE
        max_extra = icd.SERIAL_MAX_EXTRA
        t_cells, t_status, t_estimate = icd.SERIAL_TYPE_CELLS, icd.SERIAL_TYPE_STATUS, icd.SERIAL_TYPE_ESTIMATE
        v_cells, v_status = icd.SERIAL_VERSION_CELLS, icd.SERIAL_VERSION_STATUS
        v_cells2, v_status2 = icd.SERIAL_VERSION_CELLS_V2, icd.SERIAL_VERSION_STATUS_V2
        v_estimate = icd.SERIAL_VERSION_ESTIMATE
        n_dendrites, n_axon = icd.N_DENDRITES, icd.N_AXON
        n_dend = 4 + n_dendrites                        # v1: index past the dendrites
        n_cells = n_dend + n_axon
        d2 = 10 + n_dendrites                           # v2: dendrites at 10 .. d2, axon d2 .. a2
        a2 = d2 + n_axon
        n_cameras = icd.N_CAMERAS
        axis_bit, rate_bit = icd.FLAG_AXIS_VALID, icd.FLAG_RATE_VALID
        axis_scale, rate_scale = icd.AXIS_SCALE_DEG, icd.RATE_SCALE_DPS
        to_value = _INV_CELL_SCALE.__mul__
        trackers = self.trackers
        estimate_tracker = self.estimate_tracker
        nan = math.nan
        messages = crc_errors = malformed = oversize = 0

        for packet in parts:
            n = len(packet)
            if n < _SERIAL_MIN_PACKET:
                if n:
                    malformed += 1
                continue
            if n > SERIAL_MAX_PACKET:
                oversize += 1
                continue
            # COBS decode in place: each code byte's position becomes the 0x00 it stands for; the
            # decoded body is body[1:]. A packet this short cannot hold a 0xFF block legitimately,
            # and a 0xFF code runs past the end, which the length check rejects.
            body = bytearray(packet)
            i = 0
            while i < n:
                code = packet[i]
                body[i] = 0
                i += code
            if i != n:
                malformed += 1
                continue
            if crc_hqx(body[1:n - 2], crc_init) != body[n - 2] | (body[n - 1] << 8):
                crc_errors += 1
                continue
            kind, version = body[1], body[2]
            if kind == t_cells:
                if version == v_cells2:
                    # the length must be what the counts say; n_extra is read only once the
                    # packet is long enough to hold it, and bounded before anything is unpacked
                    if n < cells2_len or body[n_extra_at] > max_extra or n != cells2_len + 2 * body[n_extra_at]:
                        malformed += 1
                        continue
                    v = unpack_cells2(body, 3)
                    camera = v[2]
                    if camera >= n_cameras or v[4] != n_dendrites or v[5] != n_axon:
                        malformed += 1
                        continue
                    flags = v[3]
                    append(CellsRecord(
                        v[0], v[1], camera, flags,
                        tuple(map(pow2[v[7]].__mul__, v[10:d2])), tuple(map(pow2[v[8]].__mul__, v[d2:a2])),
                        v[a2] * axis_scale if flags & axis_bit else nan,
                        v[a2 + 1] * rate_scale if flags & rate_bit else nan,
                        tuple(map(pow2[v[9]].__mul__, extra_structs[v[6]].unpack_from(body, extra_at)))
                        if v[6] else ()))
                    trackers[camera].update(v[0])
                    messages += 1
                elif version == v_cells and n == cells_len:
                    v = unpack_cells(body, 3)
                    camera = v[2]
                    if camera >= n_cameras:
                        malformed += 1
                        continue
                    flags = v[3]
                    append(CellsRecord(
                        v[0], v[1], camera, flags,
                        tuple(map(to_value, v[4:n_dend])), tuple(map(to_value, v[n_dend:n_cells])),
                        v[n_cells] * axis_scale if flags & axis_bit else nan,
                        v[n_cells + 1] * rate_scale if flags & rate_bit else nan))
                    trackers[camera].update(v[0])
                    messages += 1
                else:
                    malformed += 1
            elif kind == t_estimate and version == v_estimate and n == estimate_len:
                v = unpack_estimate(body, 3)
                cameras, n_cams = v[3], v[4]
                if not 0 < n_cams <= n_cameras or cameras >> n_cams:
                    malformed += 1
                    continue
                flags = v[2]
                append(EstimateRecord(v[0], v[1], flags, cameras, n_cams,
                                      v[6] * axis_scale if flags & axis_bit else nan,
                                      v[7] * rate_scale if flags & rate_bit else nan))
                estimate_tracker.update(v[0])
                messages += 1
            elif kind == t_status:
                if version == v_status2 and n == status2_len:
                    v = unpack_status2(body, 3)
                    if v[2] >= n_cameras:
                        malformed += 1
                        continue
                    append(StatusRecord(v[0], v[1], v[3] * _INV_GAIN_SCALE, v[4], v[5], v[6], v[7], v[2]))
                    messages += 1
                elif version == v_status and n == status_len:
                    v = unpack_status(body, 3)
                    append(StatusRecord(v[0], v[1], v[2] * _INV_GAIN_SCALE, v[3], v[4], v[5], v[6]))
                    messages += 1
                else:
                    malformed += 1
            else:
                malformed += 1

        self.messages += messages
        self.crc_errors += crc_errors
        self.malformed += malformed
        self.oversize += oversize
        return out


# ============================================================================ 4.2 UDP frames

class FrameFormatError(ValueError):
    """A reassembled frame whose sections do not parse (decode_frame)."""


@dataclass(frozen=True, slots=True)
class Meta:
    seq: int
    t_us: int
    gain: float
    exposure_us: float
    width: int
    height: int
    camera: int


@dataclass(frozen=True, slots=True, eq=False)
class ImageRaw:
    """8-bit image, row-major; `pixels` is a read-only uint8 array of shape (height, width).
    `missing_rows`: None for a whole image; for the image of a frame that arrived incomplete (UDP
    version 2, `udp_frames`), a read-only bool array of one value per row, True where the row's bytes
    did not arrive (those pixels are 0)."""

    width: int
    height: int
    pixels: np.ndarray
    missing_rows: np.ndarray | None = None


@dataclass(frozen=True, slots=True)
class ImageJpeg:
    data: bytes


@dataclass(frozen=True, slots=True, eq=False)
class Flow:
    """Local motion sampled every `stride` pixels: values[0] rightward, values[1] downward, float32
    (2, h, w), read-only once decoded. On the wire raw i16 = round(value / scale), saturated."""

    stride: int
    scale: float
    h: int
    w: int
    values: np.ndarray

    @classmethod
    def from_values(cls, values: np.ndarray, stride: int) -> "Flow":
        """A Flow whose scale maps the largest finite |value| to at most FLOW_RAW_MAX."""
        values = np.asarray(values, dtype=np.float32)
        if values.ndim != 3 or values.shape[0] != 2:
            raise ValueError(f"flow values must have shape (2, h, w), got {values.shape}")
        finite = np.abs(values[np.isfinite(values)])
        peak = float(finite.max()) if finite.size else 0.0
        scale = np.float32(peak / icd.FLOW_RAW_MAX) if peak > 0 else np.float32(1.0)
        while scale > 0 and peak / float(scale) > icd.FLOW_RAW_MAX:  # float32 rounding went down
            scale = np.nextafter(scale, np.float32(np.inf))
        if scale == 0:      # denormal peaks: the smallest positive float32 still represents them
            scale = np.nextafter(np.float32(0), np.float32(1))
        return cls(stride, float(scale), values.shape[1], values.shape[2], values)

    def raw(self) -> np.ndarray:
        """The i16 samples as sent: round(value / scale), NaN -> 0, saturated."""
        scaled = np.asarray(self.values, dtype=np.float64) / float(np.float32(self.scale))
        scaled = np.nan_to_num(scaled, nan=0.0, posinf=icd.FLOW_RAW_MAX, neginf=-icd.FLOW_RAW_MAX)
        return np.clip(np.rint(scaled), -icd.FLOW_RAW_MAX, icd.FLOW_RAW_MAX).astype(icd.FLOW_SAMPLE_DTYPE)


@dataclass(frozen=True, slots=True)
class Cells:
    """The cell values of the frame (UDP CELLS section); axis_deg / rate_dps NaN when invalid."""

    dendrites: tuple[float, ...]
    axon: tuple[float, ...]
    axis_deg: float
    rate_dps: float


@dataclass(frozen=True, slots=True)
class Translation:
    """The sensor's translation over depth, v / D, in the camera frame (X forward, Y right, Z up),
    rad/s, from the gradient estimator's joint fit (UDP TRANSLATION section); NaN where not known."""

    v_over_d: tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class RawSection:
    """A section this codec does not interpret, for senders of extensions (and tests)."""

    section_id: int
    data: bytes


Section = Union[Meta, ImageRaw, ImageJpeg, Flow, Cells, Translation, RawSection]


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One reassembled camera-daemon frame; a section absent from the frame is None.
    `complete` is False for what a UDP version-2 receiver delivers of a frame whose fragments did not
    all arrive, even after error correction: its META and CELLS (from the frame's head datagrams),
    and an ImageRaw with `missing_rows` when part of the image came (docs/icd.md section 8.5)."""

    frame_id: int
    meta: Meta | None = None
    image: ImageRaw | ImageJpeg | None = None
    flow: Flow | None = None
    cells: Cells | None = None
    unknown_sections: int = 0
    sender: Any = None
    complete: bool = True
    sensor_time: Any = field(default=None, compare=False)     # META's time on the session's line (CellsRecord)
    translation: Translation | None = None

    def sections(self) -> list[Section]:
        """The known sections present, in canonical order, ready for encode_frame."""
        return [s for s in (self.meta, self.image, self.flow, self.cells, self.translation) if s is not None]


@dataclass(frozen=True, slots=True)
class DaemonStatus:
    """A kind-2 datagram: the daemon's status as a read-only JSON object."""

    fields: Mapping[str, Any]
    sender: Any = None


@dataclass(frozen=True, slots=True)
class ControlAck:
    """A kind-3 datagram: the daemon's answer to a control command.
    JSON: {"cmd": str, "ok": bool, "error": str|null, "settings": {...}}."""

    cmd: str
    ok: bool
    error: str | None = None
    settings: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    sender: Any = None


def _section(section_id: int, data: bytes) -> bytes:
    return icd.SECTION_HEADER.pack(section_id, 0, len(data)) + data


def encode_frame(sections) -> bytes:
    """Frame bytes from sections (Meta, ImageRaw, ImageJpeg, Flow, Cells, RawSection).
    Raises ValueError for what decode_frame would reject (duplicates, an ImageRaw without a
    matching Meta, more than MAX_FRAME_LEN bytes) and for fields that overflow their wire type."""
    try:
        return _encode_frame(list(sections))
    except struct.error as exc:
        raise ValueError(f"a frame field does not fit its wire type: {exc}") from None


def _encode_frame(sections: list) -> bytes:
    seen: set[type] = set()
    meta = next((s for s in sections if isinstance(s, Meta)), None)
    chunks = []
    for s in sections:
        kind = type(s)
        if kind is not RawSection:
            if kind in seen or (kind in (ImageRaw, ImageJpeg) and {ImageRaw, ImageJpeg} & seen):
                raise ValueError(f"a frame carries at most one {kind.__name__} and one image")
            seen.add(kind)
        if kind is Meta:
            if not 0 <= s.camera < icd.N_CAMERAS:
                raise ValueError(f"camera must be 0..{icd.N_CAMERAS - 1}, got {s.camera!r}")
            chunks.append(_section(icd.SECTION_META, icd.META.pack(
                s.seq & _U32, s.t_us, _to_f32_range(s.gain), _to_f32_range(s.exposure_us),
                s.width, s.height, s.camera)))
        elif kind is ImageRaw:
            pixels = np.ascontiguousarray(s.pixels, dtype=np.uint8)
            if meta is None or pixels.shape != (s.height, s.width) or (meta.height, meta.width) != pixels.shape:
                raise ValueError("IMAGE_RAW needs a META section of the same width and height")
            chunks.append(_section(icd.SECTION_IMAGE_RAW, pixels.tobytes()))
        elif kind is ImageJpeg:
            chunks.append(_section(icd.SECTION_IMAGE_JPEG, bytes(s.data)))
        elif kind is Flow:
            if not icd.FLOW_STRIDE_RANGE[0] <= s.stride <= icd.FLOW_STRIDE_RANGE[1]:
                raise ValueError(f"flow stride must be in {icd.FLOW_STRIDE_RANGE}, got {s.stride!r}")
            if np.shape(s.values) != (2, s.h, s.w):
                raise ValueError(f"flow values must have shape (2, {s.h}, {s.w})")
            if not (math.isfinite(s.scale) and s.scale > 0):
                raise ValueError(f"flow scale must be finite and > 0, got {s.scale!r}")
            chunks.append(_section(icd.SECTION_FLOW, icd.FLOW_HEADER.pack(s.stride, s.scale, s.h, s.w)
                                   + s.raw().tobytes()))
        elif kind is Cells:
            if len(s.dendrites) != icd.N_DENDRITES or len(s.axon) != icd.N_AXON:
                raise ValueError(f"CELLS carries {icd.N_DENDRITES} dendrites and {icd.N_AXON} axon values")
            values = (*s.dendrites, *s.axon, s.axis_deg, s.rate_dps)
            chunks.append(_section(icd.SECTION_CELLS, icd.UDP_CELLS.pack(*map(_to_f32_range, values))))
        elif kind is Translation:
            if len(s.v_over_d) != 3:
                raise ValueError("TRANSLATION carries 3 values (v/D x, y, z)")
            chunks.append(_section(icd.SECTION_TRANSLATION, icd.UDP_TRANSLATION.pack(*map(_to_f32_range, s.v_over_d))))
        elif kind is RawSection:
            chunks.append(_section(s.section_id, bytes(s.data)))
        else:
            raise ValueError(f"not a frame section: {s!r}")
    frame = b"".join(chunks)
    if len(frame) > icd.MAX_FRAME_LEN:
        raise ValueError(f"frame of {len(frame)} bytes exceeds {icd.MAX_FRAME_LEN}")
    return frame


#: receiver policy: more sections than this in one frame is treated as hostile
MAX_SECTIONS_PER_FRAME = 64
_KNOWN_SECTIONS = (icd.SECTION_META, icd.SECTION_IMAGE_RAW, icd.SECTION_IMAGE_JPEG,
                   icd.SECTION_FLOW, icd.SECTION_CELLS, icd.SECTION_TRANSLATION)


def decode_frame(frame_bytes: bytes, frame_id: int = 0, sender: Any = None) -> Frame:
    """Parse the sections of a frame; unknown ids are skipped and counted in `unknown_sections`.
    Every length is checked before use; raises FrameFormatError (a ValueError) and nothing else."""
    buf = frame_bytes if isinstance(frame_bytes, bytes) else bytes(frame_bytes)
    n = len(buf)
    if n > icd.MAX_FRAME_LEN:
        raise FrameFormatError(f"frame of {n} bytes exceeds {icd.MAX_FRAME_LEN}")
    header = icd.SECTION_HEADER
    found: dict[int, tuple[int, int]] = {}
    unknown = count = 0
    pos = 0
    while pos < n:
        count += 1
        if count > MAX_SECTIONS_PER_FRAME:
            raise FrameFormatError(f"more than {MAX_SECTIONS_PER_FRAME} sections")
        if n - pos < header.size:
            raise FrameFormatError("truncated section header")
        section_id, _, length = header.unpack_from(buf, pos)
        pos += header.size
        if length > n - pos:
            raise FrameFormatError(f"section {section_id} claims {length} bytes, {n - pos} left")
        if section_id in _KNOWN_SECTIONS:
            if section_id in found:
                raise FrameFormatError(f"section {section_id} appears twice")
            found[section_id] = (pos, length)
        else:
            unknown += 1
        pos += length

    meta = image = flow = cells = None
    if icd.SECTION_META in found:
        pos, length = found[icd.SECTION_META]
        if length != icd.META.size:
            raise FrameFormatError(f"META of {length} bytes, expected {icd.META.size}")
        meta = Meta(*icd.META.unpack_from(buf, pos))
        if meta.camera >= icd.N_CAMERAS:
            raise FrameFormatError(f"META camera {meta.camera} out of range")
    if icd.SECTION_IMAGE_RAW in found and icd.SECTION_IMAGE_JPEG in found:
        raise FrameFormatError("a frame carries one image, raw or JPEG")
    if icd.SECTION_IMAGE_RAW in found:
        pos, length = found[icd.SECTION_IMAGE_RAW]
        if meta is None:
            raise FrameFormatError("IMAGE_RAW without META: its shape is unknown")
        if length != meta.width * meta.height:
            raise FrameFormatError(f"IMAGE_RAW of {length} bytes for {meta.width}x{meta.height}")
        pixels = np.frombuffer(buf, np.uint8, length, pos).reshape(meta.height, meta.width)
        image = ImageRaw(meta.width, meta.height, pixels)   # read-only: a view of bytes
    elif icd.SECTION_IMAGE_JPEG in found:
        pos, length = found[icd.SECTION_IMAGE_JPEG]
        image = ImageJpeg(buf[pos:pos + length])
    if icd.SECTION_FLOW in found:
        pos, length = found[icd.SECTION_FLOW]
        if length < icd.FLOW_HEADER.size:
            raise FrameFormatError(f"FLOW of {length} bytes is shorter than its header")
        stride, scale, h, w = icd.FLOW_HEADER.unpack_from(buf, pos)
        samples = 2 * h * w
        if length != icd.FLOW_HEADER.size + samples * np.dtype(icd.FLOW_SAMPLE_DTYPE).itemsize:
            raise FrameFormatError(f"FLOW of {length} bytes for 2x{h}x{w} samples")
        if stride == 0 or not math.isfinite(scale):
            raise FrameFormatError(f"FLOW stride {stride}, scale {scale}")
        raw = np.frombuffer(buf, icd.FLOW_SAMPLE_DTYPE, samples, pos + icd.FLOW_HEADER.size)
        values = raw.astype(np.float32).reshape(2, h, w)
        values *= np.float32(scale)
        values.flags.writeable = False
        flow = Flow(stride, scale, h, w, values)
    if icd.SECTION_CELLS in found:
        pos, length = found[icd.SECTION_CELLS]
        if length != icd.UDP_CELLS.size:
            raise FrameFormatError(f"CELLS of {length} bytes, expected {icd.UDP_CELLS.size}")
        v = icd.UDP_CELLS.unpack_from(buf, pos)
        nd = icd.N_DENDRITES
        cells = Cells(v[:nd], v[nd:nd + icd.N_AXON], v[-2], v[-1])
    translation = None
    if icd.SECTION_TRANSLATION in found:
        pos, length = found[icd.SECTION_TRANSLATION]
        if length != icd.UDP_TRANSLATION.size:
            raise FrameFormatError(f"TRANSLATION of {length} bytes, expected {icd.UDP_TRANSLATION.size}")
        translation = Translation(icd.UDP_TRANSLATION.unpack_from(buf, pos))
    return Frame(frame_id, meta, image, flow, cells, unknown, sender, translation=translation)


# ============================================================================ 4.3 UDP control

class ControlError(ValueError):
    """A control command or JSON payload that breaks docs/icd.md's control rules; the message says why, in one sentence."""


@dataclass(frozen=True, slots=True)
class Subscribe:
    """Stream to this port of the sender; repeat every SUBSCRIBE_INTERVAL_S."""

    port: int = icd.GS_PORT


@dataclass(frozen=True, slots=True)
class SetStream:
    """Change stream settings; None leaves a setting unchanged (at least one must be given)."""

    stream_fps: float | None = None
    image: str | None = None
    jpeg_quality: int | None = None
    flow_stride: int | None = None
    fec: int | None = None                  # ICD v2: parity shards per 100 data shards (docs/icd.md 8.6)


@dataclass(frozen=True, slots=True)
class StatusRequest:
    """Ask the daemon for a status datagram."""


ControlCommand = Union[Subscribe, SetStream, StatusRequest]


def _reject_constant(name: str):
    raise ValueError(f"{name} is not JSON")


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    obj = dict(pairs)
    if len(obj) != len(pairs):
        raise ValueError("duplicate key in a JSON object")
    return obj


def _loads_object(payload: bytes) -> dict[str, Any]:
    """One JSON object from at most CONTROL_MAX_BYTES of UTF-8, with json.loads only."""
    if len(payload) > icd.CONTROL_MAX_BYTES:
        raise ControlError(f"a control datagram is at most {icd.CONTROL_MAX_BYTES} bytes, got {len(payload)}")
    try:
        text = bytes(payload).decode("utf-8")
        obj = json.loads(text, parse_constant=_reject_constant, object_pairs_hook=_unique_keys)
    except UnicodeDecodeError:
        raise ControlError("a control datagram must be UTF-8") from None
    except (ValueError, RecursionError) as exc:
        raise ControlError(f"not a valid JSON object: {exc}") from None
    if not isinstance(obj, dict):
        raise ControlError("a control datagram must hold one JSON object")
    return obj


def _check_int(obj: Mapping, key: str, bounds: tuple[int, int]) -> int:
    value = obj[key]
    if not isinstance(value, int) or isinstance(value, bool):
        raise ControlError(f'"{key}" must be an integer, got {value!r}')
    if not bounds[0] <= value <= bounds[1]:
        raise ControlError(f'"{key}" must be in {bounds[0]}..{bounds[1]}, got {value}')
    return value


def validate_command(obj: Mapping[str, Any]) -> ControlCommand:
    """The command a decoded JSON object stands for; raises ControlError for unknown commands,
    unknown keys, wrong types and out-of-range values."""
    if not isinstance(obj, Mapping):
        raise ControlError("a control command is a JSON object")
    cmd = obj.get("cmd")
    if not isinstance(cmd, str):
        raise ControlError('a control command needs "cmd" as a string')
    allowed = {icd.CMD_SUBSCRIBE: {"port"},
               icd.CMD_SET: set(icd.SET_STREAM_KEYS),
               icd.CMD_STATUS: set()}.get(cmd)
    if allowed is None:
        raise ControlError(f'unknown command "{cmd}"')
    extra = set(obj) - allowed - {"cmd"}
    if extra:
        raise ControlError(f'unknown key(s) for "{cmd}": {", ".join(sorted(map(str, extra)))}')
    if cmd == icd.CMD_SUBSCRIBE:
        if "port" not in obj:
            raise ControlError('"subscribe" needs a "port"')
        return Subscribe(_check_int(obj, "port", icd.PORT_RANGE))
    if cmd == icd.CMD_STATUS:
        return StatusRequest()
    if not set(obj) & allowed:
        raise ControlError('"set" needs at least one setting')
    fps = obj.get("stream_fps")
    if fps is not None:
        if not isinstance(fps, (int, float)) or isinstance(fps, bool) or not math.isfinite(fps):
            raise ControlError(f'"stream_fps" must be a number, got {fps!r}')
        if not 0 < fps <= icd.STREAM_FPS_MAX:
            raise ControlError(f'"stream_fps" must be in (0, {icd.STREAM_FPS_MAX:g}], got {fps}')
        fps = float(fps)
    image = obj.get("image")
    if image is not None and image not in icd.IMAGE_ENCODINGS:
        raise ControlError(f'"image" must be one of {", ".join(icd.IMAGE_ENCODINGS)}, got {image!r}')
    quality = _check_int(obj, "jpeg_quality", icd.JPEG_QUALITY_RANGE) if "jpeg_quality" in obj else None
    stride = _check_int(obj, "flow_stride", icd.FLOW_STRIDE_RANGE) if "flow_stride" in obj else None
    fec = _check_int(obj, "fec", icd.FEC_PERCENT_RANGE) if "fec" in obj else None
    if ("stream_fps" in obj and fps is None) or ("image" in obj and image is None):
        raise ControlError("a setting must not be null")
    return SetStream(fps, image, quality, stride, fec)


def decode_command(payload: bytes) -> ControlCommand:
    """Parse and validate one control datagram; raises ControlError (and nothing else)."""
    return validate_command(_loads_object(payload))


def encode_command(command: ControlCommand) -> bytes:
    """The JSON datagram of a command; raises ControlError if it would not validate."""
    if isinstance(command, Subscribe):
        obj: dict[str, Any] = {"cmd": icd.CMD_SUBSCRIBE, "port": command.port}
    elif isinstance(command, SetStream):
        obj = {"cmd": icd.CMD_SET}
        for key in icd.SET_STREAM_KEYS:
            value = getattr(command, key)
            if value is not None:
                obj[key] = value
    elif isinstance(command, StatusRequest):
        obj = {"cmd": icd.CMD_STATUS}
    else:
        raise ControlError(f"not a control command: {command!r}")
    validate_command(obj)
    payload = json.dumps(obj, separators=(",", ":")).encode("utf-8")
    if len(payload) > icd.CONTROL_MAX_BYTES:
        raise ControlError(f"a control datagram is at most {icd.CONTROL_MAX_BYTES} bytes")
    return payload


# ============================================================================ 4.4 CAN

def _can_layout(first_k: int, split: tuple[int, ...]) -> tuple:
    """(k, offset of the first mantissa in the frame, struct, index of its first sum) of each frame
    of a block of sums frames whose first frame starts with CAN_SUMS_HEAD."""
    return tuple((first_k + i, icd.CAN_SUMS_HEAD.size if i == 0 else 0, struct.Struct(f"<{n}h"), sum(split[:i]))
                 for i, n in enumerate(split))


_CAN_SUMS_LAYOUT = _can_layout(icd.CAN_SUMS_FIRST_K, icd.CAN_SUMS_SPLIT)
_CAN_TRANSLATION_LAYOUT = _can_layout(icd.CAN_TRANSLATION_FIRST_K, icd.CAN_TRANSLATION_SPLIT)


def encode_can_sums(camera: int, seq: int, sums) -> list[tuple[int, bytes]]:
    """The sums frames k = 7..9 of one camera frame (ICD v2, docs/icd.md section 9): the N_SUMS
    gradient sums in block floating point (`block_float`: one i8 exponent, i16 mantissas), the
    exponent and seq's low byte first; unused bytes of the last frame are 0. Sums must be finite;
    the ten of a sender without the noise sum send it as 0 (not known)."""
    if len(sums) == icd.N_SUMS_WITHOUT_NOISE:
        sums = (*sums, 0.0)
    if len(sums) != icd.N_SUMS:
        raise ValueError(f"a camera frame carries {icd.N_SUMS} gradient sums, got {len(sums)}")
    exp, mantissas = block_float(sums, "gradient sums")
    frames = []
    for k, offset, layout, first in _CAN_SUMS_LAYOUT:
        head = icd.CAN_SUMS_HEAD.pack(exp, seq & icd.CAN_SUMS_SEQ_MASK) if offset else b""
        data = head + layout.pack(*mantissas[first:first + layout.size // 2])
        frames.append((icd.can_id(camera, k), data + bytes(icd.CAN_DLC - len(data))))
    return frames


def encode_can_translation(camera: int, seq: int, translation) -> list[tuple[int, bytes]]:
    """The translation frames k = 10, 11 of one camera frame (docs/icd.md section 9.2): the frame's
    group of GROUP_SIZE translation sums, (group, sums), in block floating point of its own, the
    exponent and seq's low byte first, the group number after the last mantissa."""
    group, values = translation
    if not 0 <= int(group) < icd.TRANSLATION_GROUPS or len(values) != icd.GROUP_SIZE:
        raise ValueError(f"a translation group is (0..{icd.TRANSLATION_GROUPS - 1}, {icd.GROUP_SIZE} sums), "
                         f"got ({group!r}, {len(values)} sums)")
    exp, m = block_float(values, "translation sums")
    n = icd.CAN_TRANSLATION_SPLIT[0]
    head = icd.CAN_SUMS_HEAD.pack(exp, seq & icd.CAN_SUMS_SEQ_MASK) + _CAN_TRANSLATION_LAYOUT[0][2].pack(*m[:n])
    tail = icd.CAN_TRANSLATION_TAIL.pack(*m[n:], int(group), 0)
    return [(icd.can_id(camera, icd.CAN_TRANSLATION_FIRST_K), head), (icd.can_id(camera, icd.CAN_TRANSLATION_FIRST_K + 1), tail)]


@dataclass(frozen=True, slots=True)
class CanCellFrame:
    """The 13 dendritic cell values of one camera frame as the FPGA sends them on CAN, and (ICD v2)
    the frame's gradient sums (None: a version-1 FPGA, which sends none)."""

    camera: int
    seq: int
    dendrites: tuple[float, ...]    # VS1..VS10, HSN, HSE, HSS
    sums: tuple[float, ...] | None = None   # gradient.SUM_NAMES order
    #: the frame's translation group (group, GROUP_SIZE sums), None: a sender without them
    translation: tuple[int, tuple[float, ...]] | None = None

    def encode(self) -> list[tuple[int, bytes]]:
        """The (arbitration_id, 8-byte data) frames in the order they go on the bus: the 3 sums frames
        k = 7..9 if there are sums (`encode_can_sums`), the 2 translation frames k = 10, 11 if there
        is a translation group (`encode_can_translation`), then the 7 cell frames k = 0..6, raw =
        round(value * 128) saturated to i32, NaN -> 0, seq modulo 2**32."""
        if not 0 <= self.camera < icd.N_CAMERAS:
            raise ValueError(f"camera must be 0..{icd.N_CAMERAS - 1}, got {self.camera!r}")
        if len(self.dendrites) != icd.N_DENDRITES:
            raise ValueError(f"a CAN cell frame carries {icd.N_DENDRITES} values, got {len(self.dendrites)}")
        frames = [] if self.sums is None else encode_can_sums(self.camera, self.seq, self.sums)
        if self.translation is not None:
            frames += encode_can_translation(self.camera, self.seq, self.translation)
        raw = [_quantise(v, _INV_CELL_SCALE, _I32_MIN, _I32_MAX) for v in self.dendrites]
        frames.append((icd.can_id(self.camera, 0), icd.CAN_FIRST.pack(self.seq & _U32, raw[0])))
        pack = icd.CAN_PAIR.pack
        for k in range(1, icd.CAN_FRAMES_PER_CAMERA_FRAME):
            frames.append((icd.can_id(self.camera, k), pack(raw[2 * k - 1], raw[2 * k])))
        return frames


@dataclass(frozen=True, slots=True)
class CellsFromCan:
    """A camera frame reassembled from its CAN frames; received_at is `now` of the last one. `sums`:
    the N_SUMS gradient sums that came with it (ICD v2), None if the sender sends none or they were
    lost."""

    camera: int
    seq: int
    dendrites: tuple[float, ...]
    received_at: float
    sums: tuple[float, ...] | None = None
    #: the translation group that came with it (group, GROUP_SIZE sums), None if none or lost
    translation: tuple[int, tuple[float, ...]] | None = None


class _CanBlock:
    """A block of sums frames (the sums k = 7..9, or the translation group k = 10, 11) that came
    since the last k = 0, in the order the FPGA sends them."""

    __slots__ = ("layout", "full", "mask", "raw", "exp", "seq", "last_k", "last_data", "tail")

    def __init__(self, layout) -> None:
        self.layout = layout
        self.full = (1 << len(layout)) - 1
        self.mask = 0                   # 0: no block
        self.raw = [0] * sum(entry[2].size // 2 for entry in layout)
        self.exp = 0
        self.seq = 0                    # seq & 0xFF the block names
        self.last_k = 0
        self.last_data = b""
        self.tail = b""                 # the last frame's bytes after its mantissas

    def values(self, seq: int) -> tuple[float, ...] | None:
        """The block's sums if it is complete and names this seq (low byte), else None."""
        if self.mask == self.full and self.seq == seq & icd.CAN_SUMS_SEQ_MASK:
            return tuple(map(_POW2[self.exp].__mul__, self.raw))
        return None


class _CanSet:
    __slots__ = ("seq", "mask", "raw", "last_k", "last_data", "sums", "translation", "blocks", "sums_touched",
                 "expects_sums", "had_sums")

    def __init__(self) -> None:
        self.seq: int | None = None     # None: no set open
        self.mask = 0
        self.raw = [0] * icd.N_DENDRITES
        self.last_k = 0                 # the FPGA sends k = 0..6 in order, and CAN keeps the order
        self.last_data = b""
        self.sums: tuple[float, ...] | None = None   # the open set's sums, taken at its k = 0
        self.translation: tuple[int, tuple[float, ...]] | None = None      # ... and its translation group
        # the sums (k = 7..9) and the translation group (k = 10, 11) that came since the last k = 0
        self.blocks = (_CanBlock(_CAN_SUMS_LAYOUT), _CanBlock(_CAN_TRANSLATION_LAYOUT))
        self.sums_touched = False       # a sums frame arrived since the last k = 0
        self.expects_sums = False       # the open set should have had sums
        self.had_sums = False           # a set with sums was delivered: this camera's FPGA sends them


class CanDecoder:
    """Reassembles the CAN frames of a camera frame, per camera (docs/icd.md sections 5.4 and 9.3).

    k = 0 (seq, VS1) opens a set; k = 1..6 fill it; the set is delivered when all 7 are in. Another
    k = 0 while a set is open abandons it (`abandoned`) and opens a new one; a repeat of the set's newest frame
    (same k, same bytes) is a `duplicate_frames`; k > 0 with no open set is an `orphans`. The frames of
    a set arrive in k order, so a k at or below the newest one that is not such a repeat belongs to the
    next camera frame, whose k = 0 was lost: the open set is abandoned and that frame is an orphan,
    never mixed into the set (only a loss of 7 or more frames in a row can still go unseen).

    ICD v2: the gradient sums of a camera frame come in k = 7..9 just before its k = 0. A sums frame
    abandons an open set (its next camera frame has begun). k = 7 (exponent, seq & 0xFF) starts a
    group, k = 8, 9 fill it in order (out of order or without k = 7: `orphans`; a repeat:
    `duplicate_frames`). The next k = 0 takes the group if it is complete and names that k = 0's
    seq & 0xFF; anything else drops it, as does a k = 1..6 (its k = 0 was lost). So a set carries its
    own sums or none (`sums` None), never another frame's. A set delivered without sums from a camera
    that sends them (it delivered sums before, or a sums frame came for this set) counts `sums_lost`.
    A version-1 sender (k = 0..6 only) decodes as before, with sums None and no count.

    Accounting: frames = accepted_frames + ignored (not our identifiers) + malformed (DLC != 8) +
    orphans + duplicate_frames. lost / duplicates / reordered come from the seq of delivered sets per camera.
    """

    COUNTERS = ("frames", "bytes", "messages", "accepted_frames", "ignored", "malformed", "orphans",
                "duplicate_frames", "abandoned", "sums_lost", "lost", "duplicates", "reordered", "restarts")

    def __init__(self) -> None:
        self.frames = self.bytes = self.messages = self.accepted_frames = 0
        self.ignored = self.malformed = self.orphans = self.duplicate_frames = self.abandoned = 0
        self.sums_lost = 0
        self._sets = tuple(_CanSet() for _ in range(icd.N_CAMERAS))
        self.trackers = tuple(SequenceTracker() for _ in range(icd.N_CAMERAS))
        self._full = (1 << icd.CAN_FRAMES_PER_CAMERA_FRAME) - 1

    lost = property(lambda self: sum(t.lost for t in self.trackers))
    duplicates = property(lambda self: sum(t.duplicates for t in self.trackers))
    reordered = property(lambda self: sum(t.reordered for t in self.trackers))
    restarts = property(lambda self: sum(t.restarts for t in self.trackers))

    @property
    def open_sets(self) -> int:
        return sum(s.seq is not None for s in self._sets)

    def counters(self) -> dict[str, int]:
        return {name: getattr(self, name) for name in self.COUNTERS}

    def feed(self, arbitration_id: int, data: bytes, now: float) -> list[CellsFromCan]:
        self.frames += 1
        self.bytes += len(data)
        camera, k = divmod(arbitration_id - icd.CAN_BASE_ID, icd.CAN_CAMERA_STRIDE)
        if not (0 <= camera < icd.N_CAMERAS and k < icd.CAN_FRAMES_WITH_TRANSLATION):
            self.ignored += 1
            return []
        if len(data) != icd.CAN_DLC:
            self.malformed += 1
            return []
        s = self._sets[camera]
        if k >= icd.CAN_SUMS_FIRST_K:
            self._sums_frame(s, k, data)
            return []
        if k == 0:
            seq, first = icd.CAN_FIRST.unpack(data)
            if s.seq is not None:
                if s.last_k == 0 and data == s.last_data:
                    self.duplicate_frames += 1
                    return []
                self.abandoned += 1
            s.seq, s.mask = seq, 1
            s.raw[0] = first
            # this camera frame's sums came just before its k = 0, or not at all
            sums, translation = s.blocks
            s.sums = sums.values(seq)
            values = translation.values(seq)
            s.translation = None
            if values is not None and translation.tail[0] < icd.TRANSLATION_GROUPS:
                s.translation = (translation.tail[0], values)
            s.expects_sums = s.had_sums or s.sums_touched
            sums.mask = translation.mask = 0
            s.sums_touched = False
        else:
            for block in s.blocks:                  # sums before this frame: their k = 0 was lost
                block.mask = 0
            if s.seq is None:
                self.orphans += 1
                return []
            if k <= s.last_k:
                if k == s.last_k and data == s.last_data:
                    self.duplicate_frames += 1
                    return []
                s.seq = None                        # the next camera frame, its k = 0 lost
                self.abandoned += 1
                self.orphans += 1
                return []
            s.mask |= 1 << k
            s.raw[2 * k - 1], s.raw[2 * k] = icd.CAN_PAIR.unpack(data)
        s.last_k, s.last_data = k, data
        self.accepted_frames += 1
        if s.mask != self._full:
            return []
        seq, s.seq = s.seq, None
        self.messages += 1
        self.trackers[camera].update(seq)
        if s.sums is not None:
            s.had_sums = True
        elif s.expects_sums:
            self.sums_lost += 1
        return [CellsFromCan(camera, seq, tuple(map(_INV_CELL_SCALE.__mul__, s.raw)), now, s.sums, s.translation)]

    def _sums_frame(self, s: _CanSet, k: int, data: bytes) -> None:
        if k < icd.CAN_TRANSLATION_FIRST_K:
            s.sums_touched = True
        if s.seq is not None:                       # the open set's last frames were lost: the next began
            s.seq = None
            self.abandoned += 1
        b = s.blocks[k >= icd.CAN_TRANSLATION_FIRST_K]
        _, offset, layout, first = b.layout[k - b.layout[0][0]]
        if b.mask and k == b.last_k and data == b.last_data:
            self.duplicate_frames += 1
            return
        if offset:                                  # a block's first frame starts it (one still open is dropped)
            b.exp, b.seq = icd.CAN_SUMS_HEAD.unpack_from(data)
            b.mask = 1
        elif not b.mask or k <= b.last_k:           # no first frame before it, or out of order
            b.mask = 0
            self.orphans += 1
            return
        else:
            b.mask |= 1 << (k - b.layout[0][0])
        b.raw[first:first + layout.size // 2] = layout.unpack_from(data, offset)
        b.tail = data[offset + layout.size:]
        b.last_k, b.last_data = k, data
        self.accepted_frames += 1
