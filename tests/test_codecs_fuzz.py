"""Hypothesis fuzzing of every decoder: random bytes, truncations, bit flips of valid encodings and
hostile length/count fields never raise, keep internal buffers bounded and account for the input."""

import binascii
import json
import math
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, example, given, settings
from hypothesis import strategies as st

from transports import icd
from transports.codecs import (SERIAL_MAX_PACKET, CanCellFrame, CanDecoder, Cells, CellsRecord, ControlError,
    EstimateRecord, FrameFormatError, ImageRaw, Meta, RawSection, SequenceTracker, SerialDecoder, SetStream,
    StatusRecord, StatusRequest, Subscribe, cobs_encode, decode_command, decode_frame, encode_cells,
    encode_command, encode_estimate, encode_frame, encode_status)
from transports.udp_frames import FrameAssembler, FrameHeader, fragment_frame, frame_datagrams

FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
U32 = icd.SEQ_MODULUS

cell_values = st.floats(allow_nan=True, allow_infinity=True, width=64)
records = st.builds(
    CellsRecord, st.integers(0, U32 - 1), st.integers(0, U32 - 1), st.integers(0, icd.N_CAMERAS - 1),
    st.integers(0, 255), st.tuples(*[cell_values] * icd.N_DENDRITES), st.tuples(*[cell_values] * icd.N_AXON),
    cell_values, cell_values)
status_records = st.builds(StatusRecord, st.integers(0, U32 - 1), st.integers(0, U32 - 1),
                           st.floats(0, 255, allow_nan=False), st.integers(0, 2**16 - 1), st.integers(0, 255),
                           st.integers(0, 2**16 - 1), st.integers(0, U32 - 1))
# ICD v2: cells are finite (the encoder refuses NaN and infinities), extra sums up to the cap,
# STATUS per camera, and the fused ESTIMATE (a valid axis lies in [-90, 90])
finite_values = st.floats(allow_nan=False, allow_infinity=False, width=64)
v2_records = st.builds(
    CellsRecord, st.integers(0, U32 - 1), st.integers(0, U32 - 1), st.integers(0, icd.N_CAMERAS - 1),
    st.integers(0, 255), st.tuples(*[finite_values] * icd.N_DENDRITES), st.tuples(*[finite_values] * icd.N_AXON),
    cell_values, cell_values, st.lists(finite_values, max_size=icd.SERIAL_MAX_EXTRA).map(tuple))
v2_status_records = st.builds(StatusRecord, st.integers(0, U32 - 1), st.integers(0, U32 - 1),
                              st.floats(0, 255, allow_nan=False), st.integers(0, 2**16 - 1), st.integers(0, 255),
                              st.integers(0, 2**16 - 1), st.integers(0, U32 - 1), st.integers(0, icd.N_CAMERAS - 1))
estimates = st.integers(1, icd.N_CAMERAS).flatmap(lambda n: st.builds(
    EstimateRecord, st.integers(0, U32 - 1), st.integers(0, U32 - 1), st.integers(0, 255),
    st.integers(0, 2**n - 1), st.just(n), st.one_of(st.floats(-90, 90), st.just(math.nan)), cell_values))
# (message, version) pairs of every serial (type, version) there is
wire_messages = st.one_of(records.map(lambda r: (r, 1)), v2_records.map(lambda r: (r, 2)),
                          status_records.map(lambda r: (r, 1)), v2_status_records.map(lambda r: (r, 2)),
                          estimates.map(lambda r: (r, 2)))


def encode_message(message, version: int) -> bytes:
    if isinstance(message, CellsRecord):
        return encode_cells(message, version=version)
    if isinstance(message, StatusRecord):
        return encode_status(message, version=version)
    return encode_estimate(message)


def feed_in_chunks(decoder, data, cuts):
    cuts = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    out = []
    for a, b in zip(cuts, cuts[1:]):
        out += decoder.feed(data[a:b])
        assert decoder.buffered <= SERIAL_MAX_PACKET
    return out


def expected_serial_outcomes(stream: bytes) -> int:
    """Packets a decoder must have classified after `stream`: complete non-empty ones, plus a
    trailing incomplete one already known to be oversize."""
    parts = stream.split(b"\x00")
    return sum(1 for p in parts[:-1] if p) + (len(parts[-1]) > SERIAL_MAX_PACKET)


def serial_outcomes(decoder: SerialDecoder) -> int:
    return decoder.messages + decoder.crc_errors + decoder.malformed + decoder.oversize


# ============================================================================ serial

@FUZZ
@given(st.binary(max_size=3000), st.lists(st.integers(0, 10**6), max_size=20))
def test_serial_random_bytes(data, cuts):
    decoder = SerialDecoder()
    feed_in_chunks(decoder, data, cuts)
    assert serial_outcomes(decoder) == expected_serial_outcomes(data)
    assert decoder.bytes == len(data)


def check_block_float(got, sent) -> None:
    """Within half a mantissa step of what was sent: the step is at most 2 peak / 32767.5 (the
    exponent is the smallest that fits) but not below 2**-128; a peak beyond 32767.5 * 2**127 saturates."""
    peak = max(map(abs, sent), default=0.0)
    if peak >= 32767.5 * 2.0**127:
        return
    for g, s in zip(got, sent):
        assert abs(g - s) <= max(peak / 32767.5, 2.0**-129)


@pytest.mark.slow
@FUZZ
@given(st.lists(wire_messages, min_size=1, max_size=20), st.data())
def test_serial_round_trip_truncation_and_bit_flips(pairs, data):
    """A stream of every serial (type, version) mixed: v1 and v2 CELLS of both cameras, STATUS v1 and
    v2, ESTIMATE."""
    messages = [m for m, _ in pairs]
    packets = [encode_message(m, v) for m, v in pairs]
    stream = b"".join(packets)
    decoder = SerialDecoder()
    decoded = feed_in_chunks(decoder, stream, data.draw(st.lists(st.integers(0, 10**6), max_size=10)))
    assert len(decoded) == len(messages) and decoder.messages == len(messages)
    for got, (sent, version) in zip(decoded, pairs):
        assert type(got) is type(sent)
        if isinstance(sent, CellsRecord) and version == 2:
            # what was decoded decodes to itself again (block floating point is idempotent on values)
            assert repr(SerialDecoder().feed(encode_message(got, 2))) == repr([got])
            for group in ("dendrites", "axon", "extra"):
                check_block_float(getattr(got, group), getattr(sent, group))
            assert len(got.extra) == len(sent.extra)
        else:
            assert encode_message(got, version) == encode_message(sent, version)   # equal after quantisation
        if isinstance(sent, CellsRecord) and version == 1:
            assert got.extra == ()
            for g, s in zip(got.dendrites, sent.dendrites):
                if math.isfinite(s) and abs(s) < 2**31 / icd.CELL_SCALE - 1:
                    assert abs(g - s) <= 0.5 / icd.CELL_SCALE
        if isinstance(sent, (CellsRecord, StatusRecord)):
            assert got.camera == (sent.camera if version == 2 or isinstance(sent, CellsRecord) else 0)

    cut = data.draw(st.integers(0, len(stream)))
    truncated = SerialDecoder()
    got = truncated.feed(stream[:cut])
    assert len(got) == stream[:cut].count(0) and truncated.malformed == truncated.crc_errors == 0

    flipped = bytearray(stream)
    bit = data.draw(st.integers(0, 8 * len(stream) - 1))
    flipped[bit // 8] ^= 1 << (bit % 8)
    noisy = SerialDecoder()
    got = feed_in_chunks(noisy, bytes(flipped), data.draw(st.lists(st.integers(0, 10**6), max_size=10)))
    assert serial_outcomes(noisy) == expected_serial_outcomes(bytes(flipped))
    assert len(got) >= len(messages) - 2             # a flipped delimiter costs at most two records
    originals = {repr(m) for m in decoded}
    for m in got:                                    # nothing corrupted gets through the CRC
        assert repr(m) in originals


@FUZZ
@given(st.lists(st.tuples(st.integers(0, 2000), st.integers(0, 255)), max_size=30))
def test_serial_hostile_packets_stay_bounded(runs):
    """Long runs without a delimiter, lone delimiters and valid records mixed."""
    decoder = SerialDecoder()
    valid = encode_cells(CellsRecord(1, 2, 0, 0, (1.0,) * icd.N_DENDRITES, (2.0,) * icd.N_AXON, 0.0, 0.0))
    stream = b""
    for length, byte in runs:
        piece = bytes([byte or 1]) * length + (b"\x00" if byte % 3 == 0 else b"") + (valid if byte % 5 == 0 else b"")
        stream += piece
        decoder.feed(piece)
        assert decoder.buffered <= SERIAL_MAX_PACKET
    assert serial_outcomes(decoder) == expected_serial_outcomes(stream)


def crc_packet(kind: int, version: int, payload: bytes) -> bytes:
    body = bytes([kind, version]) + payload
    return cobs_encode(body + (binascii.crc_hqx(body, icd.SERIAL_CRC_INIT)).to_bytes(2, "little")) + b"\x00"


@st.composite
def cells_v2_payloads(draw):
    """CELLS v2 payloads with hostile counts and exponents, and lengths that agree with them or not."""
    n_dendrites = draw(st.sampled_from([13, 13, 13, 12, 14, 0, 255]))
    n_axon = draw(st.sampled_from([10, 10, 10, 9, 11, 0, 255]))
    n_extra = draw(st.one_of(st.integers(0, icd.SERIAL_MAX_EXTRA + 2), st.just(255)))
    head = struct.pack("<IIBBBBBbbb", draw(st.integers(0, U32 - 1)), draw(st.integers(0, U32 - 1)),
                       draw(st.integers(0, 3)), draw(st.integers(0, 255)), n_dendrites, n_axon, n_extra,
                       *draw(st.tuples(*[st.integers(-128, 127)] * 3)))
    length = max(0, 2 * (n_dendrites + n_axon + 2 + n_extra) + draw(st.sampled_from([0, 0, 0, -2, -1, 1, 2])))
    return head + draw(st.binary(min_size=min(length, 200), max_size=min(length, 200)))


@FUZZ
@given(st.lists(st.one_of(
    st.tuples(st.sampled_from([icd.SERIAL_TYPE_CELLS, icd.SERIAL_TYPE_STATUS, icd.SERIAL_TYPE_ESTIMATE, 0, 4, 255]),
              st.sampled_from([0, 1, 2, 3, 255]), st.binary(max_size=120)),
    st.tuples(st.just(icd.SERIAL_TYPE_CELLS), st.just(2), cells_v2_payloads())), max_size=30))
def test_serial_packets_with_a_good_crc_and_hostile_contents(packets):
    """The CRC holds, so only the (type, version) and the contents decide: every packet is a message
    or malformed, and whatever is delivered is well-formed."""
    stream = b"".join(crc_packet(k, v, p) for k, v, p in packets)
    decoder = SerialDecoder()
    got = feed_in_chunks(decoder, stream, [])
    assert decoder.crc_errors == 0
    assert serial_outcomes(decoder) == expected_serial_outcomes(stream)
    assert decoder.messages == len(got)
    for m in got:
        if isinstance(m, CellsRecord):
            assert len(m.dendrites) == icd.N_DENDRITES and len(m.axon) == icd.N_AXON
            assert len(m.extra) <= icd.SERIAL_MAX_EXTRA and 0 <= m.camera < icd.N_CAMERAS
            assert all(math.isfinite(v) for v in m.dendrites + m.axon + m.extra)
        elif isinstance(m, StatusRecord):
            assert 0 <= m.camera < icd.N_CAMERAS
        else:
            assert isinstance(m, EstimateRecord) and 1 <= m.n_cameras <= icd.N_CAMERAS
            assert 0 <= m.cameras < 2**m.n_cameras


# ============================================================================ UDP

header_fields = st.tuples(st.sampled_from([icd.UDP_MAGIC, b"VSCX"]), st.sampled_from([icd.UDP_VERSION, 0, 255]),
                          st.integers(0, 255), st.integers(0, 2**16 - 1), st.integers(0, 2**16 - 1),
                          st.integers(0, U32 - 1),
                          st.one_of(st.integers(0, U32 - 1), st.sampled_from([U32 - 1, icd.MAX_FRAME_LEN,
                                                                                icd.MAX_FRAME_LEN + 1])),
                          st.integers(0, U32 - 1), st.integers(0, 2**16 - 1))


def assembler_invariants(a: FrameAssembler) -> None:
    assert a.datagrams == (a.fragments + a.heads + a.messages + a.malformed + a.datagram_crc_errors
                           + a.duplicate_fragments + a.stale_fragments + a.redundant)
    assert a.in_flight <= icd.REASSEMBLY_MAX_IN_FLIGHT
    # v2 frames hold their parity too: at most as many parity bytes as data bytes
    assert a.buffered_bytes <= min(a.bytes, 2 * icd.REASSEMBLY_MAX_IN_FLIGHT * icd.MAX_FRAME_LEN)
    assert len(a._finished) <= a.FINISHED_MEMORY + 2


@FUZZ
@given(st.lists(st.one_of(st.binary(max_size=1500),
                          st.tuples(header_fields, st.binary(max_size=1500)).map(
                              lambda t: icd.UDP_HEADER.pack(*t[0]) + t[1])), max_size=40))
def test_udp_random_and_hostile_datagrams(datagrams):
    assembler = FrameAssembler()
    now = 0.0
    for d in datagrams:
        assembler.feed(d, now)
        now += 0.05
        assembler_invariants(assembler)


@FUZZ
@given(st.integers(0, U32 - 1), st.integers(0, 2**16 - 1), st.binary(max_size=64))
def test_udp_lying_headers_allocate_nothing(frame_id, frag_count, payload):
    assembler = FrameAssembler()
    for frame_len in (U32 - 1, icd.MAX_FRAME_LEN + 1, icd.MAX_FRAME_LEN):
        header = FrameHeader(icd.UDP_KIND_FRAGMENT, frag_count - 1 if frag_count else 0, frag_count,
                             frame_id, frame_len, 0).pack()
        assembler.feed(header + payload, 0.0)
    assert assembler.in_flight == 0 and assembler.malformed == 3 and assembler.buffered_bytes == 0


@st.composite
def frames_with_sections(draw):
    """(the sections, their frame bytes) of a frame in a random section order."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    height, width = draw(st.integers(0, 40)), draw(st.integers(0, 40))
    sections = [Meta(draw(st.integers(0, U32 - 1)), draw(st.integers(0, 2**64 - 1)), 1.0, 2.0, width, height, 0),
                ImageRaw(width, height, rng.integers(0, 256, (height, width), dtype=np.uint8)),
                Cells((1.5,) * icd.N_DENDRITES, (-0.25,) * icd.N_AXON, math.nan, 3.0),
                RawSection(draw(st.integers(icd.SECTION_TRANSLATION + 1, 255)), draw(st.binary(max_size=4000)))]
    sections = draw(st.permutations(sections))
    return sections, encode_frame(sections)


def frames():
    return frames_with_sections().map(lambda pair: pair[1])


def mangle_datagrams(data, datagrams, ops: str):
    """Up to 8 random operations on the datagrams: d duplicates one (appended), x loses one (it becomes
    empty: the caller skips it), f flips one bit. Returns (the operations, the datagrams as bytearrays)."""
    operations = data.draw(st.lists(st.tuples(st.integers(0, len(datagrams) - 1), st.sampled_from(ops),
                                              st.integers(0, 8 * 1430)), max_size=8))
    datagrams = [bytearray(d) for d in datagrams]
    for index, op, bit in operations:
        target = datagrams[index]
        if op == "d":
            datagrams.append(bytearray(target))
        elif op == "x":
            target.clear()
        elif target:
            target[(bit // 8) % len(target)] ^= 1 << (bit % 8)
    return operations, datagrams


@pytest.mark.slow
@FUZZ
@given(st.lists(frames(), min_size=1, max_size=4), st.data())
def test_udp_shuffled_dropped_duplicated_and_flipped_fragments(frame_list, data):
    originals = {fid: fb for fid, fb in enumerate(frame_list)}
    datagrams = [d for fid, fb in originals.items() for d in fragment_frame(fid, fb)]
    datagrams = data.draw(st.permutations(datagrams))
    operations, datagrams = mangle_datagrams(data, datagrams, "ddf")
    assembler = FrameAssembler()
    delivered = []
    for i, d in enumerate(datagrams):
        delivered += assembler.feed(bytes(d), now=i * 1e-3)
        assembler_invariants(assembler)
    ids = [f.frame_id for f in delivered]
    assert len(ids) == len(set(ids))                             # each frame at most once
    # only intact frames (crc32); a flip in the header's frame_id (which no checksum of the ICD
    # covers, UDP's own does) can relabel a frame, never change its content
    contents = {encode_frame(decode_frame(fb).sections()) for fb in originals.values()}
    for frame in delivered:
        assert encode_frame(frame.sections()) in contents
    if not any(op == "f" for _, op, _ in operations):
        assert sorted(ids) == sorted(originals)
    assert assembler.frames == len(ids)


@FUZZ
@given(frames_with_sections(), st.data())
def test_decode_frame_raises_only_its_own_error(frame, data):
    sections, frame_bytes = frame
    # the undamaged frame decodes to what was encoded, field by field
    decoded = decode_frame(frame_bytes, frame_id=9)
    meta, image, cells, raw = (next(x for x in sections if isinstance(x, kind))
                               for kind in (Meta, ImageRaw, Cells, RawSection))
    assert decoded.frame_id == 9 and decoded.meta == meta
    assert (decoded.image.width, decoded.image.height) == (meta.width, meta.height)
    np.testing.assert_array_equal(decoded.image.pixels, image.pixels)
    assert decoded.image.pixels.shape == (meta.height, meta.width)
    assert decoded.cells.dendrites == (1.5,) * 13 and decoded.cells.axon == (-0.25,) * 10
    assert math.isnan(decoded.cells.axis_deg) and decoded.cells.rate_dps == 3.0
    assert decoded.flow is None and decoded.unknown_sections == 1       # the RawSection, skipped
    # the section layout on the wire (id u8, reserved u8, len u32, data): the raw section is
    # found where its length says and carries its bytes unchanged
    pos, found = 0, {}
    while pos < len(frame_bytes):
        section_id, _, length = icd.SECTION_HEADER.unpack_from(frame_bytes, pos)
        found[section_id] = frame_bytes[pos + 6:pos + 6 + length]
        pos += 6 + length
    assert pos == len(frame_bytes) and found[raw.section_id] == raw.data
    assert found[2] == image.pixels.tobytes()

    candidates = [frame_bytes[:data.draw(st.integers(0, len(frame_bytes)))], data.draw(st.binary(max_size=200))]
    flipped = bytearray(frame_bytes)
    if flipped:
        bit = data.draw(st.integers(0, 8 * len(flipped) - 1))
        flipped[bit // 8] ^= 1 << (bit % 8)
    candidates.append(bytes(flipped))
    section_id = data.draw(st.integers(0, 255))
    huge = data.draw(st.sampled_from([U32 - 1, icd.MAX_FRAME_LEN, 2**31]))
    candidates.append(icd.SECTION_HEADER.pack(section_id, 0, huge) + data.draw(st.binary(max_size=100)))
    h, w = data.draw(st.integers(0, 2**16 - 1)), data.draw(st.integers(0, 2**16 - 1))
    candidates.append(icd.SECTION_HEADER.pack(icd.SECTION_FLOW, 0, (12 + 4 * h * w) % U32)
                      + icd.FLOW_HEADER.pack(1, 1.0, h, w))
    candidates.append(icd.SECTION_HEADER.pack(icd.SECTION_META, 0, icd.META.size)
                      + icd.META.pack(0, 0, 1.0, 1.0, w, h, 0)
                      + icd.SECTION_HEADER.pack(icd.SECTION_IMAGE_RAW, 0, 16) + bytes(16))
    for candidate in candidates:
        try:
            frame = decode_frame(candidate)
        except FrameFormatError:
            continue
        if frame.image is not None and hasattr(frame.image, "pixels"):
            assert frame.image.pixels.size == frame.image.width * frame.image.height


# ============================================================================ UDP control

json_values = st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
                           lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                                          max_size=4),
                           max_leaves=10)


# docs/icd.md's control commands and ranges, as numbers: a UDP port, at most the sensor's 350 frames/s, raw or
# JPEG, a JPEG quality in percent, a stride that travels as u8
PORTS, MAX_STREAM_FPS, IMAGES, QUALITIES, STRIDES = (1, 65535), 350.0, ("raw", "jpeg"), (1, 100), (1, 255)


def check_decoded_command(command, obj: dict) -> None:
    """The command says what the JSON object said, within the ICD's ranges, and survives a round trip."""
    if isinstance(command, Subscribe):
        assert set(obj) == {"cmd", "port"} and obj["cmd"] == "subscribe"
        assert type(obj["port"]) is int and command.port == obj["port"] and PORTS[0] <= command.port <= PORTS[1]
    elif isinstance(command, StatusRequest):
        assert obj == {"cmd": "status"}
    else:
        assert isinstance(command, SetStream) and obj["cmd"] == "set"
        keys = set(obj) - {"cmd"}
        assert keys and keys <= {"stream_fps", "image", "jpeg_quality", "flow_stride"}
        for key in ("stream_fps", "image", "jpeg_quality", "flow_stride"):
            assert getattr(command, key) == obj.get(key)             # None where the JSON left it out
        if command.stream_fps is not None:
            assert 0 < command.stream_fps <= MAX_STREAM_FPS
        assert command.image in (None, *IMAGES)
        for value, (lo, hi) in ((command.jpeg_quality, QUALITIES), (command.flow_stride, STRIDES)):
            assert value is None or (type(value) is int and lo <= value <= hi)
    assert decode_command(encode_command(command)) == command


@FUZZ
@given(st.one_of(st.binary(max_size=1600),
                 st.dictionaries(st.sampled_from(["cmd", "port", "stream_fps", "image", "jpeg_quality",
                                                  "flow_stride", "x"]),
                                 st.one_of(json_values, st.sampled_from(["subscribe", "set", "status", "raw",
                                                                         "jpeg"]))).map(
                     lambda d: json.dumps(d).encode())))
def test_decode_command_raises_only_control_error(payload):
    try:
        command = decode_command(payload)
    except ControlError as exc:
        assert str(exc)
        return
    assert len(payload) <= 1400
    check_decoded_command(command, json.loads(payload.decode("utf-8")))


valid_commands = st.one_of(
    st.fixed_dictionaries({"cmd": st.just("subscribe"), "port": st.integers(*PORTS)}),
    st.just({"cmd": "status"}),
    st.fixed_dictionaries({"cmd": st.just("set")}, optional={
        "stream_fps": st.one_of(st.floats(0, MAX_STREAM_FPS, exclude_min=True), st.integers(1, 350)),
        "image": st.sampled_from(IMAGES), "jpeg_quality": st.integers(*QUALITIES),
        "flow_stride": st.integers(*STRIDES)}).filter(lambda d: len(d) > 1))


@FUZZ
@given(valid_commands)
def test_every_valid_command_decodes_to_what_it_says(obj):
    check_decoded_command(decode_command(json.dumps(obj).encode()), obj)


# ============================================================================ CAN

@FUZZ
@given(st.lists(st.tuples(st.one_of(st.integers(0, 2**29 - 1),
                                    st.integers(icd.CAN_BASE_ID, icd.CAN_BASE_ID + 0x20)),
                          st.binary(max_size=12)), max_size=60))
def test_can_random_frames(frames_in):
    decoder = CanDecoder()
    for arbitration_id, data in frames_in:
        decoder.feed(arbitration_id, data, 0.0)
        assert decoder.open_sets <= icd.N_CAMERAS
    assert decoder.frames == len(frames_in)
    assert decoder.frames == (decoder.accepted_frames + decoder.ignored + decoder.malformed + decoder.orphans
                              + decoder.duplicate_frames)
    assert decoder.accepted_frames >= icd.CAN_FRAMES_PER_CAMERA_FRAME * decoder.messages


sums_values = st.one_of(st.none(), st.tuples(*[finite_values] * icd.N_SUMS))
can_sets = st.lists(st.tuples(st.integers(0, icd.N_CAMERAS - 1), st.integers(0, U32 - 1),
                             st.tuples(*[cell_values] * icd.N_DENDRITES), sums_values), min_size=1, max_size=8,
                    unique_by=lambda t: (t[0], t[1]))


def mangle(wire, drops, dups):
    return [f for i, f in enumerate(wire) if i not in drops for f in ([f, f] if i in dups else [f])]


def decoded_alone(sent: CanCellFrame):
    decoder = CanDecoder()
    (m,) = [c for i, d in sent.encode() for c in decoder.feed(i, d, 1.0)]
    return m


def same_set(m, sent: CanCellFrame) -> bool:
    """A delivered set is, value for value, the one sent, with its own sums or with none."""
    alone = decoded_alone(sent)
    return m.dendrites == alone.dendrites and m.sums in (None, alone.sums)


@pytest.mark.slow
@FUZZ
@given(can_sets, st.data())
def test_can_round_trip_with_drops_and_duplicates(sets, data):
    """Version-1 sets (no sums) and version-2 sets (sums first) of both cameras, mixed."""
    frames_out = [CanCellFrame(*t) for t in sets]
    encoded = [f.encode() for f in frames_out]
    wire = [f for frames in encoded for f in frames]
    decoder = CanDecoder()
    got = [m for i, d in wire for m in decoder.feed(i, d, 1.0)]
    # a set without sums after one with sums from the same camera counts as sums lost
    with_sums_before = [any(f.sums is not None and f.camera == sent.camera for f in frames_out[:i])
                        for i, sent in enumerate(frames_out)]
    assert len(got) == len(frames_out)
    assert decoder.sums_lost == sum(f.sums is None and b for f, b in zip(frames_out, with_sums_before))
    for m, sent in zip(got, frames_out):
        assert (m.sums is None) == (sent.sums is None) and same_set(m, sent)
        if sent.sums is not None:
            check_block_float(m.sums, sent.sums)
    drops = data.draw(st.sets(st.integers(0, len(wire) - 1), max_size=6))
    dups = data.draw(st.sets(st.integers(0, len(wire) - 1), max_size=6))
    lossy = CanDecoder()
    got = [m for i, d in mangle(wire, drops, dups) for m in lossy.feed(i, d, 1.0)]
    assert len(got) <= len(frames_out)
    originals = {(f.camera, f.seq) for f in frames_out}
    for m in got:
        assert (m.camera, m.seq) in originals
    # a set none of whose 7 cell frames was dropped is always delivered, with its sums if none of its
    # sums frames was dropped either (duplicates are only repeats)
    starts = np.cumsum([0] + [len(e) for e in encoded])
    spans = [set(range(a, b)) for a, b in zip(starts, starts[1:])]
    cells_kept = [not set(sorted(span)[-icd.CAN_FRAMES_PER_CAMERA_FRAME:]) & drops for span in spans]
    delivered = {(m.camera, m.seq): m for m in got}
    for sent, kept, span in zip(frames_out, cells_kept, spans):
        if kept:
            m = delivered[(sent.camera, sent.seq)]
            assert (m.sums is not None) == (sent.sums is not None and not span & drops)
    assert lossy.frames == (lossy.accepted_frames + lossy.ignored + lossy.malformed + lossy.orphans
                            + lossy.duplicate_frames)


@FUZZ
@example(sets=[(0, 1, tuple(float(v) for v in range(13)), None), (0, 2, tuple(100.0 + v for v in range(13)), None)],
         drops={6, 7}, dups=set())
@example(sets=[(0, 1, tuple(float(v) for v in range(13)), tuple(float(v) for v in range(10))),
               (0, 257, tuple(100.0 + v for v in range(13)), None)],
         drops={3, 4, 5, 6}, dups=set())
@given(st.lists(st.tuples(st.integers(0, icd.N_CAMERAS - 1), st.integers(0, U32 - 1),
                          st.tuples(*[cell_values] * icd.N_DENDRITES), sums_values), min_size=1, max_size=8,
                unique_by=lambda t: (t[0], t[1])),      # a frame's k=0 is the only one with its seq:
       st.sets(st.integers(0, 79), max_size=6),         # two frames of one camera under one seq are
       st.sets(st.integers(0, 79), max_size=6))         # not told apart by any receiver
@pytest.mark.slow
def test_can_drops_and_duplicates_never_mix_two_camera_frames(sets, drops, dups):
    frames_out = [CanCellFrame(*t) for t in sets]
    wire = [f for frame in frames_out for f in frame.encode()]
    decoder = CanDecoder()
    got = [m for i, d in mangle(wire, drops, dups) for m in decoder.feed(i, d, 1.0)]
    sent = {(f.camera, f.seq): f for f in frames_out}
    for m in got:       # every delivered set is, value for value, the one sent under its (camera, seq),
        assert same_set(m, sent[(m.camera, m.seq)]), m      # and its sums are its own or absent


# ============================================================================ sequence tracker

@FUZZ
@given(st.integers(0, U32 - 1), st.lists(st.booleans(), min_size=1, max_size=300), st.randoms())
def test_sequence_tracker_lost_is_what_never_arrived(start, keep, rnd):
    assume(any(keep))
    received = [(start + i) % U32 for i, k in enumerate(keep) if k]
    order = received[:]
    for i in range(0, len(order), 8):                            # reorder within blocks of 8
        block = order[i:i + 8]
        rnd.shuffle(block)
        order[i:i + 8] = block
    tracker = SequenceTracker()
    for seq in order:
        tracker.update(seq)
    first_kept, last_kept = keep.index(True), len(keep) - 1 - keep[::-1].index(True)
    assert tracker.lost == (last_kept - first_kept + 1) - len(received)
    assert tracker.duplicates == 0 and tracker.restarts == 0


# ---------------------------------------------------------------------------- UDP version 2

def v2_datagram(kind, shard, n_data, frame_id, frame_len, crc, n_parity, blocks, payload, reserved=0):
    """A version-2 datagram with a correct datagram CRC: only the header's counts can lie."""
    return FrameHeader(kind, shard, n_data, frame_id, frame_len, crc, icd.UDP_VERSION_V2, reserved,
                       n_parity, blocks).pack(payload)


v2_header_fields = st.tuples(
    st.sampled_from([icd.UDP_KIND_FRAGMENT, icd.UDP_KIND_HEAD, icd.UDP_KIND_STATUS, icd.UDP_KIND_ACK, 0, 5, 255]),
    st.integers(0, 2**16 - 1), st.integers(0, 2**16 - 1), st.integers(0, U32 - 1),
    st.one_of(st.integers(0, U32 - 1), st.sampled_from([0, 1400, 1401, icd.MAX_FRAME_LEN, icd.MAX_FRAME_LEN + 1])),
    st.integers(0, U32 - 1), st.integers(0, 2**16 - 1), st.integers(0, 255))


@FUZZ
@given(st.lists(st.one_of(st.tuples(v2_header_fields, st.binary(max_size=1500)).map(
                              lambda t: v2_datagram(*t[0], t[1])),
                          st.binary(max_size=1500).map(lambda b: icd.UDP_MAGIC + bytes([icd.UDP_VERSION_V2]) + b)),
                max_size=40))
def test_udp_v2_random_and_hostile_datagrams(datagrams):
    assembler = FrameAssembler()
    now = 0.0
    for d in datagrams:
        for message in assembler.feed(d, now):
            assert not isinstance(message, bytes)
        now += 0.05
        assembler_invariants(assembler)


@FUZZ
@given(st.integers(0, U32 - 1), st.integers(0, 2**16 - 1), st.integers(0, 2**16 - 1), st.integers(0, 255),
       st.binary(max_size=64))
def test_udp_v2_lying_layouts_allocate_nothing(frame_id, n_data, n_parity, blocks, payload):
    assembler = FrameAssembler()
    for frame_len in (U32 - 1, icd.MAX_FRAME_LEN + 1):
        assembler.feed(v2_datagram(icd.UDP_KIND_FRAGMENT, 0, n_data, frame_id, frame_len, 0, n_parity, blocks,
                                   payload), 0.0)
    # more parity than data, or blocks the Cauchy code cannot hold (> 128 data or parity shards)
    for n_par, blk in ((2, 1), (1, 2), (0, 0)):
        assembler.feed(v2_datagram(icd.UDP_KIND_FRAGMENT, 0, 1, frame_id, 100, 0, n_par, blk, payload), 0.0)
    assembler.feed(v2_datagram(icd.UDP_KIND_FRAGMENT, 0, 129, frame_id, 129 * 1400, 0, 0, 1, payload), 0.0)
    assert assembler.in_flight == 0 and assembler.malformed == 6 and assembler.buffered_bytes == 0


def v2_frames_datagrams(frame_list, fec_percent):
    heads = {fid: encode_frame([s for s in decode_frame(fb).sections() if isinstance(s, (Meta, Cells))])
             for fid, fb in enumerate(frame_list)}
    return {fid: frame_datagrams(fid, fb, heads[fid], fec_percent) for fid, fb in enumerate(frame_list)}


@pytest.mark.slow
@FUZZ
@given(st.lists(frames(), min_size=1, max_size=4), st.sampled_from([0, 20, 50, 100]), st.data())
def test_udp_v2_shuffled_dropped_duplicated_and_flipped_datagrams(frame_list, fec_percent, data):
    per_frame = v2_frames_datagrams(frame_list, fec_percent)
    datagrams = data.draw(st.permutations([d for ds in per_frame.values() for d in ds]))
    operations, datagrams = mangle_datagrams(data, datagrams, "dxf")
    assembler = FrameAssembler()
    delivered = []
    for i, d in enumerate(datagrams):
        if d:
            delivered += assembler.feed(bytes(d), now=i * 1e-3)
            assembler_invariants(assembler)
    delivered += assembler.expire(10.0)
    assembler_invariants(assembler)
    ids = [f.frame_id for f in delivered]
    assert len(ids) == len(set(ids))                             # each frame at most once, complete or not
    # the datagram CRC covers the header too: a flipped bit never relabels or changes a frame
    for frame in delivered:
        original = decode_frame(frame_list[frame.frame_id], frame.frame_id)
        if frame.complete:
            assert encode_frame(frame.sections()) == encode_frame(original.sections())
        else:
            assert frame.meta in (None, original.meta)
            assert frame.cells is None or encode_frame([frame.cells]) == encode_frame([original.cells])
            if frame.image is not None:
                keep = ~frame.image.missing_rows
                assert np.array_equal(frame.image.pixels[keep], original.image.pixels[keep])
    if not any(op in "xf" for _, op, _ in operations):
        # nothing lost: every frame arrives; complete unless shuffled behind a newer frame that
        # completed first (the receiver then gives it up: a sender sends frames one after the other)
        # (a frame given up before its head or first shard came has nothing to show and stays away)
        assert (sorted(ids) == sorted(per_frame) and all(f.complete for f in delivered)) or assembler.superseded > 0
    assert assembler.frames == sum(f.complete for f in delivered)


@FUZZ
@given(st.lists(st.tuples(st.integers(0, U32 - 1), st.integers(1401, icd.MAX_FRAME_LEN)), min_size=20, max_size=60),
       st.integers(0, 2**32 - 1))
@pytest.mark.slow
def test_udp_v2_a_flood_of_one_datagram_frames_never_evicts_a_real_frame(fakes, seed):
    rng = np.random.default_rng(seed)
    frame_bytes = encode_frame([Meta(7, 8, 1.0, 2.0, 240, 240, 0),
                                ImageRaw(240, 240, rng.integers(0, 256, (240, 240), dtype=np.uint8)),
                                Cells((1.0,) * icd.N_DENDRITES, (2.0,) * icd.N_AXON, 3.0, 4.0)])
    real = frame_datagrams(5, frame_bytes, None, 20)
    flood = [v2_datagram(icd.UDP_KIND_FRAGMENT, 0, -(-n // 1400), (fid + i) % U32, n, 0, 0, -(-n // 1400 // 128), bytes(1400))
             for i, (fid, n) in enumerate(fakes)]    # frames of many fragments: they stay in flight
    assembler = FrameAssembler()
    delivered = []
    for i, d in enumerate(real):                               # each real datagram among a crowd of fakes
        for fake in flood[i::len(real)]:
            delivered += assembler.feed(fake, 0.0, sender=("10.0.0.9", 1))
        delivered += assembler.feed(d, 0.0, sender=("10.0.0.2", 5005))
        assembler_invariants(assembler)
    complete = [f for f in delivered if f.complete and f.frame_id == 5]
    assert len(complete) == 1 and encode_frame(complete[0].sections()) == frame_bytes
    assert assembler.evicted > 0                               # the fakes evicted each other
