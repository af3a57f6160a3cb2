"""Wire codecs (docs/icd.md): round trips exact up to the quantisation the ICD defines, framing edge
cases, resynchronisation, sequence accounting, UDP reassembly and the CAN DBC."""

import binascii
import json
import math
import random
import zlib
from pathlib import Path

import cantools
import numpy as np
import pytest

import resources
from transports import icd
from transports.codecs import (SERIAL_MAX_PACKET, CanCellFrame, CanDecoder, Cells, CellsRecord, ControlAck,
    ControlError, DaemonStatus, Flow, FrameFormatError, ImageJpeg, ImageRaw, Meta, RawSection,
    SequenceTracker, SerialDecoder, SetStream, StatusRecord, StatusRequest, Subscribe, cobs_decode,
    cobs_encode, decode_command, decode_frame, encode_cells, encode_command, encode_frame, encode_status,
    validate_command)
from transports.udp_frames import FrameAssembler, FrameHeader, encode_control_ack, encode_daemon_status, fragment_frame

U32 = icd.SEQ_MODULUS
CELL_LSB = 1 / icd.CELL_SCALE
I32_MAX, I16_MAX = 2**31 - 1, 2**15 - 1
DBC_PATH = Path(resources.__file__).parent / "vs_sensor.dbc"


def cells_record(seq=7, camera=0, flags=icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID, scale=300.0,
                 axis=12.345, rate=-87.65, rng=None):
    rng = rng or random.Random(seq)
    return CellsRecord(seq, seq * 2857, camera, flags,
                       tuple(rng.uniform(-scale, scale) for _ in range(icd.N_DENDRITES)),
                       tuple(rng.uniform(-scale, scale) for _ in range(icd.N_AXON)), axis, rate)


def decode_one(packet: bytes):
    decoder = SerialDecoder()
    (message,) = decoder.feed(packet)
    return message


# ============================================================================ serial

def test_v1_cells_round_trip_is_exact_up_to_quantisation():
    for seq in range(50):
        record = cells_record(seq, camera=seq % icd.N_CAMERAS)
        packet = encode_cells(record, version=1)
        decoded = decode_one(packet)
        assert (decoded.seq, decoded.t_us, decoded.camera, decoded.flags) == \
               (record.seq, record.t_us, record.camera, record.flags)
        for got, sent in zip(decoded.dendrites + decoded.axon, record.dendrites + record.axon):
            assert (got * icd.CELL_SCALE).is_integer()           # a multiple of 1/128 ...
            assert abs(got - sent) <= CELL_LSB / 2               # ... the nearest one
        assert abs(decoded.axis_deg - record.axis_deg) <= icd.AXIS_SCALE_DEG / 2 + 1e-12
        assert abs(decoded.rate_dps - record.rate_dps) <= icd.RATE_SCALE_DPS / 2 + 1e-12
        assert encode_cells(decoded, version=1) == packet        # quantisation is idempotent


def test_v1_cells_saturate_and_nan_clears_the_valid_flags():
    record = CellsRecord(U32 + 5, U32 + 9, 1, 0xFF, (1e12, -1e12, math.inf, -math.inf, math.nan) + (0.0,) * 8,
                         (0.0,) * icd.N_AXON, 1e9, math.nan)
    decoded = decode_one(encode_cells(record, version=1))
    assert (decoded.seq, decoded.t_us) == (5, 9)                 # u32 counters wrap
    assert decoded.dendrites[:5] == (I32_MAX * CELL_LSB, -(I32_MAX + 1) * CELL_LSB,
                                     I32_MAX * CELL_LSB, -(I32_MAX + 1) * CELL_LSB, 0.0)
    assert decoded.axis_deg == pytest.approx(I16_MAX * icd.AXIS_SCALE_DEG)
    assert math.isnan(decoded.rate_dps) and not decoded.rate_valid
    assert decoded.flags == 0xFF & ~icd.FLAG_RATE_VALID          # the other flag bits travel as they are


@pytest.mark.parametrize("version", [1, 2])
def test_invalid_flags_decode_as_nan_even_with_a_finite_value(version):
    record = cells_record(flags=icd.FLAG_GAIN_AT_LIMIT, axis=10.0, rate=20.0)
    decoded = decode_one(encode_cells(record, version=version))
    assert math.isnan(decoded.axis_deg) and math.isnan(decoded.rate_dps)
    assert decoded.flags == icd.FLAG_GAIN_AT_LIMIT


@pytest.mark.parametrize("version", [1, 2])
def test_encode_rejects_what_the_wire_cannot_carry(version):
    with pytest.raises(ValueError):
        encode_cells(cells_record(camera=icd.N_CAMERAS), version=version)
    bad = cells_record()
    with pytest.raises(ValueError):
        encode_cells(CellsRecord(1, 1, 0, 0, bad.dendrites[:-1], bad.axon, 0.0, 0.0), version=version)


@pytest.mark.parametrize("version, camera", [(1, 0), (2, 0), (2, 1)])
def test_status_round_trip_and_saturation(version, camera):
    record = StatusRecord(U32 - 1, 123456, 2.71828, 1500, 131, 3, 86400, camera)
    decoded = decode_one(encode_status(record, version=version))
    assert (decoded.seq, decoded.t_us, decoded.exposure_us, decoded.mean_pixel, decoded.can_errors,
            decoded.uptime_s, decoded.camera) == (U32 - 1, 123456, 1500, 131, 3, 86400, camera)
    assert abs(decoded.gain - record.gain) <= 1 / icd.GAIN_SCALE / 2
    assert (decoded.gain * icd.GAIN_SCALE).is_integer()
    huge = decode_one(encode_status(StatusRecord(0, 0, 1e9, 10**6, 999, -4, 2**40, camera), version=version))
    assert (huge.gain, huge.exposure_us, huge.mean_pixel, huge.can_errors, huge.uptime_s) == \
           ((2**16 - 1) / icd.GAIN_SCALE, 2**16 - 1, 255, 0, U32 - 1)


def test_packet_is_cobs_of_body_with_little_endian_ccitt_false_crc():
    assert binascii.crc_hqx(b"123456789", icd.SERIAL_CRC_INIT) == 0x29B1   # the CRC-16/CCITT-FALSE check value
    record = CellsRecord(0, 0, 0, 0, (0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, 0.0, 0.0)
    packet = encode_cells(record, version=1)
    assert packet.count(0) == 1 and packet.endswith(icd.SERIAL_DELIMITER)  # an all-zero payload is stuffed
    body = cobs_decode(packet[:-1])
    assert body[:2] == bytes([icd.SERIAL_TYPE_CELLS, icd.SERIAL_VERSION_CELLS])
    assert len(body) == 2 + icd.SERIAL_CELLS_PAYLOAD_SIZE + 2
    assert body[-2:] == binascii.crc_hqx(body[:-2], icd.SERIAL_CRC_INIT).to_bytes(2, "little")
    assert len(packet) - 1 <= SERIAL_MAX_PACKET


# Reference vectors of the COBS paper / Wikipedia, including the 254-byte-run cases.
COBS_VECTORS = [
    (b"", b"\x01"),
    (b"\x00", b"\x01\x01"),
    (b"\x00\x00", b"\x01\x01\x01"),
    (b"\x00\x11\x00", b"\x01\x02\x11\x01"),
    (b"\x11\x22\x00\x33", b"\x03\x11\x22\x02\x33"),
    (b"\x11\x22\x33\x44", b"\x05\x11\x22\x33\x44"),
    (b"\x11\x00\x00\x00", b"\x02\x11\x01\x01\x01"),
    (bytes(range(1, 255)), b"\xff" + bytes(range(1, 255))),
    (b"\x00" + bytes(range(1, 255)), b"\x01\xff" + bytes(range(1, 255))),
    (bytes(range(1, 256)), b"\xff" + bytes(range(1, 255)) + b"\x02\xff"),
    (bytes(range(2, 256)) + b"\x00", b"\xff" + bytes(range(2, 256)) + b"\x01\x01"),
    (bytes(range(3, 256)) + b"\x00\x01", b"\xfe" + bytes(range(3, 256)) + b"\x02\x01"),
]


@pytest.mark.parametrize("data, encoded", COBS_VECTORS)
def test_cobs_reference_vectors(data, encoded):
    assert cobs_encode(data) == encoded
    assert cobs_decode(encoded) == data


def test_cobs_long_runs_and_invalid_packets():
    for n in (253, 254, 255, 508, 509, 1000):
        for data in (b"\x07" * n, b"\x07" * n + b"\x00", b"\x00" + b"\x07" * n + b"\x00\x07"):
            encoded = cobs_encode(data)
            assert 0 not in encoded and len(encoded) <= len(data) + 1 + len(data) // 254
            assert cobs_decode(encoded) == data
    with pytest.raises(ValueError):
        cobs_decode(b"\x05\x11\x22")            # block runs past the end
    with pytest.raises(ValueError):
        cobs_decode(b"\x03\x11\x00")            # a zero inside


def test_resync_after_garbage_recovers_every_intact_record():
    records = [cells_record(seq) for seq in range(10)]
    packets = [encode_cells(r) for r in records]
    rng = random.Random(1)
    garbage = bytes(rng.randrange(256) for _ in range(300))        # contains zeros: several fake packets
    corrupted = bytearray(packets[4])
    corrupted[50:50] = b"\x55\xaa\x13"                             # noise inside record 4, no delimiter
    stream = b"".join(packets[:4]) + bytes(corrupted) + garbage + b"\x00" + b"".join(packets[5:])
    for chunk in (1, 7, 4096, len(stream)):
        decoder = SerialDecoder()
        got = []
        for i in range(0, len(stream), chunk):
            got += decoder.feed(stream[i:i + chunk])
        assert [m.seq for m in got] == [0, 1, 2, 3, 5, 6, 7, 8, 9]
        assert decoder.crc_errors + decoder.malformed >= 1
        assert decoder.lost == 1


@pytest.mark.parametrize("chunk", [7, 112, 333, 10**6])
def test_oversize_packet_is_dropped_without_buffering_it(chunk):
    """docs/icd.md 2.6: a run of more than 111 bytes without a 0x00 counts `oversize` once, however
    long it is and however the reads split it, and costs nothing but itself."""
    decoder = SerialDecoder()
    run = b"\x42" * 100_000 + b"\x00"
    stream = encode_cells(cells_record(1)) + run + encode_cells(cells_record(2)) + run[-113:] + encode_cells(cells_record(3))
    got = []
    for i in range(0, len(stream), chunk):
        got += decoder.feed(stream[i:i + chunk])
        assert decoder.buffered <= SERIAL_MAX_PACKET
    assert [m.seq for m in got] == [1, 2, 3]
    assert decoder.oversize == 2 and decoder.malformed == 0 and decoder.crc_errors == 0


def test_wrong_length_unknown_type_version_and_camera_are_malformed():
    def packet(kind, version, payload):
        body = bytes([kind, version]) + payload
        return cobs_encode(body + binascii.crc_hqx(body, icd.SERIAL_CRC_INIT).to_bytes(2, "little")) + b"\x00"

    good = cobs_decode(encode_cells(cells_record(), version=1)[:-1])[2:-2]
    bad_camera = bytearray(good)
    bad_camera[8] = icd.N_CAMERAS
    decoder = SerialDecoder()
    assert decoder.feed(packet(icd.SERIAL_TYPE_CELLS, icd.SERIAL_VERSION_CELLS, good[:-1])
                        + packet(icd.SERIAL_TYPE_CELLS, icd.SERIAL_VERSION_CELLS + 1, good)
                        + packet(0x7F, 1, good)
                        + packet(icd.SERIAL_TYPE_STATUS, icd.SERIAL_VERSION_STATUS, good)
                        + packet(icd.SERIAL_TYPE_CELLS, icd.SERIAL_VERSION_CELLS, bytes(bad_camera))
                        + b"\x01\x00\x00") == []                 # two idle delimiters are not packets
    assert decoder.malformed == 6 and decoder.crc_errors == 0 and decoder.messages == 0


def test_crc_error_is_counted():
    packet = bytearray(encode_cells(cells_record()))
    packet[40] ^= 0x10 if packet[40] != 0x10 else 0x20
    decoder = SerialDecoder()
    assert decoder.feed(bytes(packet)) == []
    assert decoder.crc_errors + decoder.malformed == 1


def test_sequence_gaps_duplicates_and_reordering_with_u32_wrap():
    seqs = [U32 - 2, U32 - 1, 0, 1, 3, 3, 2, 10, 11]
    decoder = SerialDecoder()
    stream = b"".join(encode_cells(cells_record(s, camera=0)) for s in seqs)
    # camera 1 has its own counter: interleaved records in order add nothing
    stream += b"".join(encode_cells(cells_record(s, camera=1)) for s in (U32 - 1, 0, 1))
    got = decoder.feed(stream)
    assert len(got) == len(seqs) + 3                              # duplicates and late ones are delivered
    assert (decoder.lost, decoder.duplicates, decoder.reordered) == (6, 1, 1)   # 4..9 lost, 2 late


def test_sequence_tracker_counts_what_is_missing():
    rng = random.Random(3)
    start = U32 - 20
    received = [(start + i) % U32 for i in range(100) if rng.random() > 0.2]
    shuffled = received[:]
    for i in range(0, len(shuffled) - 4, 5):                      # local reordering, within the window
        shuffled[i:i + 5] = rng.sample(shuffled[i:i + 5], 5)
    tracker = SequenceTracker()
    for seq in shuffled + received[-30:-27]:
        tracker.update(seq)
    span = (max((s - start) % U32 for s in received) - min((s - start) % U32 for s in received)) + 1
    expected_lost = span - len(received)
    assert tracker.lost == expected_lost
    assert tracker.duplicates == 3 and tracker.restarts == 0


def test_sequence_restart_reanchors_but_one_stray_late_value_does_not():
    tracker = SequenceTracker()
    for seq in (1000, 1001, 0, 1, 2):
        tracker.update(seq)
    assert (tracker.restarts, tracker.lost, tracker.reordered, tracker.duplicates) == (1, 0, 0, 0)
    for seq in (3, 4, 1, 5, 6):                 # 1 is a very late duplicate from before the restart
        tracker.update(seq)
    assert (tracker.restarts, tracker.lost, tracker.duplicates) == (1, 0, 1)
    for seq in range(7, 200):
        tracker.update(seq)
    tracker.update(20)                          # far behind the window
    for seq in range(200, 210):
        tracker.update(seq)
    assert (tracker.restarts, tracker.lost, tracker.reordered) == (1, 0, 1)


# ============================================================================ UDP frames

def full_frame_sections(rng, stride=1, height=240, width=240):
    image = rng.integers(0, 256, (height, width), dtype=np.uint8)
    flow_values = rng.normal(0, 3, (2, -(-height // stride), -(-width // stride))).astype(np.float32)
    return [Meta(123, 2**40 + 5, 1.75, 2500.0, width, height, 1), ImageRaw(width, height, image),
            Flow.from_values(flow_values, stride),
            Cells(tuple(float(np.float32(i / 7)) for i in range(icd.N_DENDRITES)),
                  tuple(float(np.float32(-i / 3)) for i in range(icd.N_AXON)), 4.25, math.nan)]


def test_frame_round_trip():
    rng = np.random.default_rng(0)
    sections = full_frame_sections(rng, stride=4)
    meta, image, flow, cells = sections
    frame = decode_frame(encode_frame(sections), frame_id=9)
    assert frame.frame_id == 9 and frame.meta == meta and frame.unknown_sections == 0
    np.testing.assert_array_equal(frame.image.pixels, image.pixels)
    assert not frame.image.pixels.flags.writeable
    assert (frame.flow.stride, frame.flow.h, frame.flow.w) == (4, 60, 60)
    assert frame.flow.values.dtype == np.float32 and frame.flow.values.shape == (2, 60, 60)
    assert np.float32(frame.flow.scale) == np.float32(flow.scale)
    # half a quantisation step, plus the float32 rounding of raw * scale on decoding
    error = np.abs(frame.flow.values.astype(np.float64) - flow.values)
    assert np.all(error <= flow.scale / 2 + np.abs(flow.values) * 2.0**-24)
    np.testing.assert_array_equal(Flow(4, frame.flow.scale, 60, 60, frame.flow.values).raw(), flow.raw())
    assert frame.cells.dendrites == cells.dendrites and frame.cells.axon == cells.axon
    assert frame.cells.axis_deg == 4.25 and math.isnan(frame.cells.rate_dps)
    assert encode_frame(frame.sections()) == encode_frame(sections)


def test_flow_scale_uses_the_whole_i16_range():
    values = np.array([[[0.5, -3.0], [2.0, 1e-3]], [[0.0, 2.9999], [np.nan, np.inf]]], np.float32)
    flow = Flow.from_values(values, 2)
    raw = flow.raw()
    assert np.abs(raw).max() == icd.FLOW_RAW_MAX and raw[0, 0, 1] == -icd.FLOW_RAW_MAX
    assert raw[1, 1, 0] == 0 and raw[1, 1, 1] == icd.FLOW_RAW_MAX          # NaN -> 0, inf saturates
    assert np.array_equal(raw[0, 0, 0], np.rint(0.5 / np.float32(flow.scale)))
    zero = Flow.from_values(np.zeros((2, 3, 3), np.float32), 1)
    assert zero.scale > 0 and not zero.raw().any()


def test_jpeg_and_unknown_sections():
    sections = [Meta(1, 2, 1.0, 100.0, 240, 240, 0), RawSection(200, b"future"), ImageJpeg(b"\xff\xd8jpeg\xff\xd9"),
                RawSection(77, b"")]
    frame = decode_frame(encode_frame(sections))
    assert frame.image == ImageJpeg(b"\xff\xd8jpeg\xff\xd9") and frame.unknown_sections == 2
    assert frame.flow is None and frame.cells is None


def test_the_translation_section_carries_the_sensors_v_over_d_and_is_checked():
    from transports.codecs import Translation
    sections = [Meta(1, 2, 1.0, 100.0, 240, 240, 0), Translation((0.015, -0.02, 0.48))]
    data = encode_frame(sections)
    assert data[-18:-12] == icd.SECTION_HEADER.pack(icd.SECTION_TRANSLATION, 0, 12)
    frame = decode_frame(data)
    assert frame.translation.v_over_d == pytest.approx((0.015, -0.02, 0.48), rel=1e-6)
    assert frame.unknown_sections == 0 and frame.sections()[-1] == frame.translation
    unknown = decode_frame(encode_frame([Translation((math.nan,) * 3)]))      # not known: NaN travels
    assert all(math.isnan(v) for v in unknown.translation.v_over_d)
    with pytest.raises(FrameFormatError, match="TRANSLATION"):
        decode_frame(encode_frame([RawSection(icd.SECTION_TRANSLATION, bytes(8))]))
    with pytest.raises(ValueError, match="3 values"):
        encode_frame([Translation((1.0, 2.0))])


def test_decode_frame_checks_every_length():
    good = encode_frame(full_frame_sections(np.random.default_rng(1), stride=8))
    for bad in (good[:-1], good + b"\x01", good[:3]):
        with pytest.raises(FrameFormatError):
            decode_frame(bad)
    huge = icd.SECTION_HEADER.pack(icd.SECTION_FLOW, 0, 2**32 - 1) + b"\x00" * 20
    with pytest.raises(FrameFormatError):
        decode_frame(huge)
    flow_lies = icd.SECTION_HEADER.pack(icd.SECTION_FLOW, 0, 12) + icd.FLOW_HEADER.pack(1, 1.0, 65535, 65535)
    with pytest.raises(FrameFormatError):
        decode_frame(flow_lies)
    image_without_meta = icd.SECTION_HEADER.pack(icd.SECTION_IMAGE_RAW, 0, 4) + b"abcd"
    with pytest.raises(FrameFormatError):
        decode_frame(image_without_meta)
    with pytest.raises(ValueError):
        encode_frame([Meta(1, 2, 1.0, 1.0, 10, 10, 0)] * 2)


def test_fragments_follow_the_icd():
    frame_bytes = encode_frame(full_frame_sections(np.random.default_rng(2)))
    datagrams = fragment_frame(U32 + 3, frame_bytes)
    assert len(datagrams) == -(-len(frame_bytes) // icd.UDP_MAX_PAYLOAD)
    for i, d in enumerate(datagrams):
        magic, version, kind, index, count, frame_id, frame_len, crc, reserved = icd.UDP_HEADER.unpack_from(d)
        assert (magic, version, kind, index, count, frame_id, frame_len, crc, reserved) == \
               (icd.UDP_MAGIC, icd.UDP_VERSION, icd.UDP_KIND_FRAGMENT, i, len(datagrams), 3,
                len(frame_bytes), zlib.crc32(frame_bytes), 0)
        assert d[icd.UDP_HEADER_SIZE:] == frame_bytes[i * icd.UDP_MAX_PAYLOAD:(i + 1) * icd.UDP_MAX_PAYLOAD]
        assert len(d) <= icd.UDP_HEADER_SIZE + icd.UDP_MAX_PAYLOAD


def test_shuffled_and_duplicated_fragments_deliver_each_frame_once():
    rng = np.random.default_rng(3)
    frames = {fid: encode_frame(full_frame_sections(rng, stride=2)) for fid in (U32 - 1, 0, 1)}
    datagrams = [d for fid, fb in frames.items() for d in fragment_frame(fid, fb)]
    duplicated = datagrams + datagrams[::3]
    random.Random(4).shuffle(duplicated)
    assembler = FrameAssembler(max_in_flight=len(frames))
    got = [f for d in duplicated for f in assembler.feed(d, now=0.1, sender=("10.0.0.2", 6000))]
    got += [f for d in datagrams[:5] for f in assembler.feed(d, now=0.2)]   # another sender: new frame
    assert sorted(f.frame_id for f in got if f.sender) == sorted(frames)
    assert assembler.frames == 3
    assert assembler.duplicate_fragments == len(datagrams[::3])
    assert assembler.datagrams == (assembler.fragments + assembler.duplicate_fragments + assembler.malformed
                                   + assembler.messages + assembler.stale_fragments)
    for frame in got:
        if frame.sender:
            np.testing.assert_array_equal(frame.image.pixels,
                                          decode_frame(frames[frame.frame_id]).image.pixels)
    assert assembler.lost_frames == 0 and assembler.crc_errors == 0


def test_timeout_eviction_and_stale_fragments():
    frame_bytes = encode_frame([RawSection(99, bytes(5000))])
    assembler = FrameAssembler()
    first = fragment_frame(1, frame_bytes)
    assembler.feed(first[0], now=10.0)
    assembler.feed(first[1], now=10.0 + icd.REASSEMBLY_TIMEOUT_S / 2)
    assert assembler.in_flight == 1
    assembler.expire(10.0 + icd.REASSEMBLY_TIMEOUT_S * 1.01)
    assert assembler.timeouts == 1 and assembler.in_flight == 0
    assert assembler.feed(first[2], now=10.6) == [] and assembler.stale_fragments == 1
    now = 11.0
    for fid in range(100, 100 + icd.REASSEMBLY_MAX_IN_FLIGHT + 3):
        assembler.feed(fragment_frame(fid, frame_bytes)[0], now)
    assert assembler.evicted == 3 and assembler.in_flight == icd.REASSEMBLY_MAX_IN_FLIGHT
    # the newest frames can still complete; the evicted ones cannot restart
    got = [f for d in fragment_frame(100 + icd.REASSEMBLY_MAX_IN_FLIGHT + 2, frame_bytes)[1:]
           for f in assembler.feed(d, now)]
    assert len(got) == 1 and got[0].unknown_sections == 1
    assert assembler.feed(fragment_frame(100, frame_bytes)[1], now) == []
    assert assembler.stale_fragments == 2


def test_four_mib_cap():
    assembler = FrameAssembler()
    payload = bytes(icd.UDP_MAX_PAYLOAD)
    too_big = icd.MAX_FRAME_LEN + 1
    count = -(-too_big // icd.UDP_MAX_PAYLOAD)
    header = FrameHeader(icd.UDP_KIND_FRAGMENT, 0, count, 1, too_big, 0).pack()
    assert assembler.feed(header + payload, 0.0) == [] and assembler.malformed == 1
    assert assembler.in_flight == 0
    with pytest.raises(ValueError):
        encode_frame([RawSection(9, bytes(icd.MAX_FRAME_LEN))])
    biggest = encode_frame([RawSection(9, bytes(icd.MAX_FRAME_LEN - icd.SECTION_HEADER.size))])
    got = [f for d in fragment_frame(2, biggest) for f in assembler.feed(d, 0.0)]
    assert len(got) == 1 and len(biggest) == icd.MAX_FRAME_LEN


def test_inconsistent_and_corrupt_fragments():
    frame_bytes = encode_frame([RawSection(99, bytes(range(256)) * 20)])
    datagrams = fragment_frame(5, frame_bytes)
    count = len(datagrams)
    assembler = FrameAssembler()
    assembler.feed(datagrams[0], 0.0)

    def variant(index=1, frag_count=count, frame_len=len(frame_bytes), crc=zlib.crc32(frame_bytes), size=None):
        data = datagrams[min(index, count - 1)][icd.UDP_HEADER_SIZE:]
        return FrameHeader(icd.UDP_KIND_FRAGMENT, index, frag_count, 5, frame_len, crc).pack() + data[:size]

    bad = [variant(frag_count=count + 1), variant(frame_len=len(frame_bytes) - 1), variant(index=count),
           variant(size=100), variant(crc=1), b"VSCX" + datagrams[1][4:], datagrams[1][:10],
           datagrams[1] + b"\x00" * icd.UDP_MAX_PAYLOAD, datagrams[1][:4] + b"\x03" + datagrams[1][5:],
           FrameHeader(9, 0, 1, 0, 0, 0).pack()]
    for d in bad:
        assert assembler.feed(d, 0.0) == []
    assert assembler.malformed == len(bad)
    assert len([f for d in datagrams[1:] for f in assembler.feed(d, 0.0)]) == 1   # the good frame survives

    corrupt = [bytearray(d) for d in fragment_frame(6, frame_bytes)]
    corrupt[1][-1] ^= 1
    assert [f for d in corrupt for f in assembler.feed(bytes(d), 0.0)] == []
    assert assembler.crc_errors == 1
    assert assembler.feed(bytes(corrupt[0]), 0.0) == [] and assembler.stale_fragments == 1


def test_frame_with_a_valid_crc_but_bad_sections_is_counted_not_delivered():
    bad = icd.SECTION_HEADER.pack(icd.SECTION_CELLS, 0, 3) + b"abc"
    assembler = FrameAssembler()
    assert [f for d in fragment_frame(1, bad) for f in assembler.feed(d, 0.0)] == []
    assert assembler.malformed_frames == 1 and assembler.frames == 0 and assembler.malformed == 0


def test_lost_and_reordered_frames_with_wrap():
    frame_bytes = encode_frame([RawSection(99, b"x")])
    assembler = FrameAssembler()
    for fid in (U32 - 2, U32 - 1, 1, 0, 5):          # 0 late, 2..4 lost
        assert len(assembler.feed(fragment_frame(fid, frame_bytes)[0], 0.0)) == 1
    assert (assembler.lost_frames, assembler.reordered_frames) == (3, 1)


def test_status_and_ack_datagrams():
    assembler = FrameAssembler()
    status = DaemonStatus({"uptime_s": 12, "subscribers": 1, "stream_fps": 12.0})
    ack = ControlAck("set", False, "jpeg_quality out of range", {"image": "raw"})
    (s,) = assembler.feed(encode_daemon_status(status), 0.0, sender="daemon")
    (a,) = assembler.feed(encode_control_ack(ack), 0.0)
    assert dict(s.fields) == dict(status.fields) and s.sender == "daemon"
    assert (a.cmd, a.ok, a.error, dict(a.settings)) == ("set", False, "jpeg_quality out of range", {"image": "raw"})
    header = FrameHeader(icd.UDP_KIND_STATUS, 0, 1, 0, 0, 0).pack()
    for payload in (b"[1, 2]", b"{bad json", b"\xff\xfe", b'{"a": NaN}', b'{"a": 1, "a": 2}', b"[" * 1000):
        assert assembler.feed(header + payload, 0.0) == []
    ack_header = FrameHeader(icd.UDP_KIND_ACK, 0, 1, 0, 0, 0).pack()
    assert assembler.feed(ack_header + b'{"cmd": "set", "ok": "yes"}', 0.0) == []
    assert assembler.messages == 2 and assembler.malformed == 7


# ============================================================================ UDP control

def test_commands_round_trip():
    for command in (Subscribe(icd.GS_PORT), Subscribe(65535), StatusRequest(),
                    SetStream(stream_fps=icd.DEFAULT_STREAM_FPS, image="jpeg",
                              jpeg_quality=icd.DEFAULT_JPEG_QUALITY, flow_stride=icd.DEFAULT_FLOW_STRIDE),
                    SetStream(image="raw"), SetStream(stream_fps=0.5)):
        payload = encode_command(command)
        assert len(payload) <= icd.CONTROL_MAX_BYTES
        assert decode_command(payload) == command
    assert json.loads(encode_command(Subscribe(5005))) == {"cmd": "subscribe", "port": 5005}


@pytest.mark.parametrize("obj", [
    {"cmd": "reboot"}, {"cmd": 1}, {}, {"port": 5005},
    {"cmd": "subscribe"}, {"cmd": "subscribe", "port": "5005"}, {"cmd": "subscribe", "port": True},
    {"cmd": "subscribe", "port": 0}, {"cmd": "subscribe", "port": 65536}, {"cmd": "subscribe", "port": 5005.0},
    {"cmd": "subscribe", "port": 5005, "host": "x"},
    {"cmd": "set"}, {"cmd": "set", "stream_fps": "12"}, {"cmd": "set", "stream_fps": 0},
    {"cmd": "set", "stream_fps": icd.STREAM_FPS_MAX + 1}, {"cmd": "set", "stream_fps": None},
    {"cmd": "set", "stream_fps": True}, {"cmd": "set", "image": "png"}, {"cmd": "set", "image": None},
    {"cmd": "set", "jpeg_quality": 0}, {"cmd": "set", "jpeg_quality": 101}, {"cmd": "set", "jpeg_quality": 80.0},
    {"cmd": "set", "flow_stride": 0}, {"cmd": "set", "flow_stride": 256}, {"cmd": "set", "fps": 12},
    {"cmd": "status", "verbose": True},
])
def test_invalid_commands_are_rejected_with_a_reason(obj):
    with pytest.raises(ControlError, match=r"\w"):
        decode_command(json.dumps(obj).encode())
    with pytest.raises(ControlError):
        validate_command(obj)


@pytest.mark.parametrize("payload", [
    b"", b"null", b"[]", b'"subscribe"', b"\xff", b'{"cmd": "status"} trailing', b"[" * 1400,
    b'{"cmd": "set", "stream_fps": NaN}', b'{"cmd": "set", "stream_fps": Infinity}',
    b'{"cmd": "status", "cmd": "status"}', b'{"cmd": "subscribe", "port": 5005, "pad": "' + b"x" * 1400 + b'"}',
])
def test_control_payloads_that_are_not_one_valid_object(payload):
    with pytest.raises(ControlError):
        decode_command(payload)


def test_encode_command_refuses_invalid_settings():
    with pytest.raises(ControlError):
        encode_command(SetStream(jpeg_quality=0))
    with pytest.raises(ControlError):
        encode_command(SetStream())


# ============================================================================ CAN

def can_frame(seq=42, camera=0, rng=None):
    rng = rng or random.Random(seq)
    return CanCellFrame(camera, seq, tuple(rng.uniform(-1000, 1000) for _ in range(icd.N_DENDRITES)))


def test_can_frames_follow_the_icd_and_round_trip():
    frame = can_frame(seq=U32 + 1, camera=1)
    frames = frame.encode()
    assert [i for i, _ in frames] == [icd.can_id(1, k) for k in range(icd.CAN_FRAMES_PER_CAMERA_FRAME)]
    assert all(len(d) == icd.CAN_DLC for _, d in frames)
    assert frames[0][1][:4] == (1).to_bytes(4, "little")
    decoder = CanDecoder()
    got = [m for i, d in frames for m in decoder.feed(i, d, now=3.5)]
    assert len(got) == 1 and (got[0].camera, got[0].seq, got[0].received_at) == (1, 1, 3.5)
    for value, sent in zip(got[0].dendrites, frame.dendrites):
        assert (value * icd.CELL_SCALE).is_integer() and abs(value - sent) <= CELL_LSB / 2


def test_can_frames_decode_with_the_dbc():
    db = cantools.database.load_file(str(DBC_PATH))
    names = [f"VS{i}" for i in range(1, icd.N_VS + 1)] + ["HSN", "HSE", "HSS"]
    assert sorted(m.frame_id for m in db.messages) == sorted(
        icd.can_id(c, k) for c in range(icd.N_CAMERAS) for k in range(icd.CAN_FRAMES_WITH_TRANSLATION))
    for camera in range(icd.N_CAMERAS):
        sums = tuple(rng_sums(camera))
        group = (camera + 1, tuple(rng_sums(camera + 7, 1e9)[:icd.GROUP_SIZE]))
        frame = CanCellFrame(camera, U32 - 3, (1e12, -1e12) + can_frame(camera).dendrites[2:], sums, group)
        decoder = CanDecoder()
        decoded = {}
        for arbitration_id, data in frame.encode():
            decoded.update(db.decode_message(arbitration_id, data))
            got = decoder.feed(arbitration_id, data, 0.0)
        assert decoded.pop("SEQ") == got[0].seq == U32 - 3
        assert [decoded.pop(n) for n in names] == list(got[0].dendrites)
        # the sums: mantissas of one exponent (a factor the DBC cannot hold), seq's low byte
        exp, seq8 = decoded.pop("SUMS_EXP"), decoded.pop("SUMS_SEQ8")
        assert seq8 == (U32 - 3) & 0xFF
        assert [decoded.pop(n.upper()) * 2.0**exp for n in icd.SUM_NAMES] == list(got[0].sums)
        # the translation group: its own exponent, the group number after the mantissas
        exp, seq8 = decoded.pop("TR_EXP"), decoded.pop("TR_SEQ8")
        assert seq8 == (U32 - 3) & 0xFF and decoded.pop("TR_GROUP") == got[0].translation[0] == camera + 1
        assert [decoded.pop(f"TR_M{i}") * 2.0**exp for i in range(icd.GROUP_SIZE)] == list(got[0].translation[1])
        for sent, value in zip(group[1], got[0].translation[1]):
            assert abs(sent - value) <= 2.0 ** exp / 2
        assert decoded == {}
    cells = [m for m in db.messages if m.frame_id % icd.CAN_CAMERA_STRIDE < icd.CAN_FRAMES_PER_CAMERA_FRAME]
    assert all(not s.is_float and s.length == 32 and s.byte_order == "little_endian" for m in cells for s in m.signals)
    assert {s.scale for m in cells for s in m.signals if s.name != "SEQ"} == {CELL_LSB}
    sums_frames = [m for m in db.messages if m not in cells]
    assert all(s.byte_order == "little_endian" and s.scale == 1
               and s.is_signed == (s.name not in ("SUMS_SEQ8", "TR_SEQ8", "TR_GROUP"))
               for m in sums_frames for s in m.signals)


def rng_sums(seed, scale=1e6):
    rng = random.Random(seed)
    return [rng.uniform(-scale, scale) for _ in range(icd.N_SUMS)]


def test_can_sums_frames_follow_the_icd_and_go_before_the_cells():
    # worked by hand: peak 40,000.5 -> / 2 = 20,000.25 fits, / 1 = 40,000 does not: exponent 1
    sums = (40000.5, -3.0, 2.0, 1.25, -1.5, 0.0, 17.0, -1000.0, 5.0, 12345.75)
    frames = CanCellFrame(1, 0x1234_56AB, tuple([0.0] * 13), sums).encode()
    assert [i for i, _ in frames] == [0x117, 0x118, 0x119] + [0x110 + k for k in range(7)]
    assert frames[0][1] == bytes([0x01, 0xAB]) + (20000).to_bytes(2, "little", signed=True) + \
        (-2).to_bytes(2, "little", signed=True) + (1).to_bytes(2, "little", signed=True)
    assert frames[1][1] == b"".join(v.to_bytes(2, "little", signed=True) for v in (1, -1, 0, 8))   # ties to even
    assert frames[2][1] == b"".join(v.to_bytes(2, "little", signed=True) for v in (-500, 2, 6173, 0))
    decoder = CanDecoder()
    (got,) = [m for i, d in frames for m in decoder.feed(i, d, 0.0)]
    assert got.sums == (40000.0, -4.0, 2.0, 2.0, -2.0, 0.0, 16.0, -1000.0, 4.0, 12346.0, 0.0)   # no noise sum: 0
    assert decoder.sums_lost == 0 and decoder.accepted_frames == 10
    # with the noise sum: k = 9's last two bytes, the same exponent
    frames = CanCellFrame(1, 0x1234_56AB, tuple([0.0] * 13), sums + (300.25,)).encode()
    assert frames[2][1] == b"".join(v.to_bytes(2, "little", signed=True) for v in (-500, 2, 6173, 150))
    (got,) = [m for i, d in frames for m in decoder.feed(i, d, 0.0)]
    assert got.sums[-1] == 300.0
    with pytest.raises(ValueError, match="finite"):
        CanCellFrame(0, 1, tuple([0.0] * 13), (math.nan,) + sums[1:]).encode()
    with pytest.raises(ValueError, match="gradient sums"):
        CanCellFrame(0, 1, tuple([0.0] * 13), sums[:-2]).encode()


def test_can_version_1_sender_decodes_without_sums_and_no_loss_is_counted():
    decoder = CanDecoder()
    got = [m for seq in range(3) for i, d in can_frame(seq).encode() for m in decoder.feed(i, d, 0.0)]
    assert [m.sums for m in got] == [None] * 3 and decoder.sums_lost == 0 and decoder.ignored == 0


def test_can_a_lost_sums_frame_loses_only_that_sets_sums():
    sets = [CanCellFrame(0, seq, can_frame(seq).dendrites, tuple(rng_sums(seq))) for seq in range(250, 262)]
    wire = [f.encode() for f in sets]
    wire[1] = wire[1][1:]                            # k = 7 lost: k = 8, 9 are orphans
    wire[2] = wire[2][:1] + wire[2][2:]              # k = 8 lost: the group is incomplete
    wire[3] = wire[3][:2] + wire[3][3:]              # k = 9 lost
    wire[4] = wire[4][3:]                            # all three lost
    wire[5] = wire[5][:3] + wire[5][4:]              # k = 0 lost: cells and sums of 255 gone ...
    wire[6] = wire[6][3:]                            # ... and 256's sums too: 255's never reach 256 (seq & 0xFF)
    wire[7] = wire[7][:9]                            # k = 6 lost: 257 abandoned by 258's k = 7
    wire[8] = wire[8][:1] + wire[8][1:2] * 2 + wire[8][2:]   # k = 8 repeated: a duplicate, harmless
    decoder = CanDecoder()
    got = [m for frames in wire for i, d in frames for m in decoder.feed(i, d, 0.0)]
    assert [m.seq for m in got] == [250, 251, 252, 253, 254, 256, 258, 259, 260, 261]
    with_sums = {m.seq for m in got if m.sums is not None}
    assert with_sums == {250, 258, 259, 260, 261}
    for m in got:
        sent = sets[m.seq - 250]
        assert CanCellFrame(0, m.seq, m.dendrites, m.sums).encode() == \
            CanCellFrame(0, m.seq, sent.dendrites, sent.sums if m.sums is not None else None).encode()
    assert decoder.sums_lost == 5                    # 251, 252, 253, 254, 256
    assert (decoder.orphans, decoder.duplicate_frames, decoder.abandoned) == (2 + 6, 1, 1)
    assert decoder.lost == 2
    assert decoder.frames == (decoder.accepted_frames + decoder.ignored + decoder.malformed + decoder.orphans
                              + decoder.duplicate_frames)


def test_can_translation_frames_go_after_the_sums_and_are_lost_alone():
    """k = 10, 11 carry a frame's translation group between its sums and its cells; a lost or
    reordered translation frame loses that frame's group only, never its sums or its cells, and a
    decoder reads senders without them (translation None) as before."""
    def frame(seq):
        return CanCellFrame(0, seq, can_frame(seq).dendrites, tuple(rng_sums(seq)),
                            (seq % icd.TRANSLATION_GROUPS, tuple(rng_sums(seq + 50)[:icd.GROUP_SIZE])))
    sets = [frame(seq) for seq in range(10, 16)]
    wire = [f.encode() for f in sets]
    assert [i - icd.CAN_BASE_ID for i, _ in wire[0]] == [7, 8, 9, 10, 11, 0, 1, 2, 3, 4, 5, 6]
    wire[1] = wire[1][:3] + wire[1][4:]              # k = 10 lost: k = 11 is an orphan
    wire[2] = wire[2][:4] + wire[2][5:]              # k = 11 lost: the group is incomplete
    wire[3] = wire[3][:3] + wire[3][4:5] + wire[3][3:4] + wire[3][5:]     # 11 before 10: dropped
    wire[4] = wire[4][:3] + wire[4][5:]              # a sender without them (or both lost)
    decoder = CanDecoder()
    got = [m for frames in wire for i, d in frames for m in decoder.feed(i, d, 0.0)]
    assert [m.seq for m in got] == list(range(10, 16)) and all(m.sums is not None for m in got)
    assert [m.translation is not None for m in got] == [True, False, False, False, False, True]
    assert got[5].translation[0] == 15 % 3 and decoder.sums_lost == 0 and decoder.lost == 0
    for m in (got[0], got[5]):
        sent = sets[m.seq - 10].translation[1]
        assert all(abs(a - b) <= 1e-4 * max(map(abs, sent)) for a, b in zip(sent, m.translation[1]))
    assert decoder.frames == (decoder.accepted_frames + decoder.ignored + decoder.malformed + decoder.orphans
                              + decoder.duplicate_frames)
    with pytest.raises(ValueError, match="translation group"):
        CanCellFrame(0, 1, can_frame(1).dendrites, None, (3, (0.0,) * icd.GROUP_SIZE)).encode()


def test_can_sums_of_an_older_frame_are_never_taken():
    decoder = CanDecoder()
    old, new = (CanCellFrame(0, seq, can_frame(seq).dendrites, tuple(rng_sums(seq))).encode() for seq in (3, 4))
    # 3's sums arrive, its k = 0..6 and 4's sums are lost: 4's k = 0 finds a group naming seq 3
    got = [m for i, d in old[:3] + new[3:] for m in decoder.feed(i, d, 0.0)]
    assert [(m.seq, m.sums) for m in got] == [(4, None)] and decoder.sums_lost == 1
    # the same group followed by a k = 1..6 (its own k = 0 lost): dropped, even if the seq would match
    decoder = CanDecoder()
    same = CanCellFrame(0, 3 + 256, can_frame(3).dendrites, tuple(rng_sums(3))).encode()
    got = [m for i, d in old[:3] + old[4:] + same[3:] for m in decoder.feed(i, d, 0.0)]
    assert [(m.seq, m.sums) for m in got] == [(3 + 256, None)]


def test_can_a_sums_group_dropped_by_a_later_frame_shows_only_through_what_its_set_lost():
    """docs/icd.md 9.3: no counter counts a sums group that a later frame drops; it shows as
    `sums_lost` when its k = 0 drops it, and as the set's seq in `lost` when a k = 1..6 (its k = 0
    lost; those frames `orphans`) or the next camera frame's k = 7 (its whole set lost) drops it."""
    def run(wire):
        decoder = CanDecoder()
        got = [m for i, d in wire for m in decoder.feed(i, d, 0.0)]
        counts = {name: decoder.counters()[name] for name in ("sums_lost", "lost", "orphans", "abandoned")}
        return [(m.seq, m.sums is not None) for m in got], counts
    f = [CanCellFrame(0, seq, can_frame(seq).dendrites, tuple(rng_sums(seq))).encode() for seq in range(5)]
    # dropped by its k = 0: 1's group is incomplete (k = 9 lost)
    assert run(f[0] + f[1][:2] + f[1][3:] + f[2]) == (
        [(0, True), (1, False), (2, True)], {"sums_lost": 1, "lost": 0, "orphans": 0, "abandoned": 0})
    # dropped by a k = 1..6: 1's k = 0 lost
    assert run(f[0] + f[1][:3] + f[1][4:] + f[2]) == (
        [(0, True), (2, True)], {"sums_lost": 0, "lost": 1, "orphans": 6, "abandoned": 0})
    # dropped by the next camera frame's k = 7: 1's k = 0..6 all lost
    assert run(f[0] + f[1][:3] + f[2]) == (
        [(0, True), (2, True)], {"sums_lost": 0, "lost": 1, "orphans": 0, "abandoned": 0})


def test_can_abandoned_orphan_duplicate_and_foreign_frames():
    decoder = CanDecoder()
    first, second = can_frame(1).encode(), can_frame(2).encode()
    feed = lambda frames: [m for i, d in frames for m in decoder.feed(i, d, 0.0)]   # noqa: E731
    assert feed(first[:4]) == []
    assert feed(second[:1] + second[:1] + second[1:3] + second[2:3]) == []   # 2 abandons 1; k=0 and k=2 repeated
    assert feed(second[3:])[0].seq == 2                                      # ... and the set completes
    third, fourth = can_frame(3).encode(), can_frame(4).encode()
    assert feed(third[:3] + third[4:] + [third[3]]) == []          # a k after the newest one: the next frame's
    assert feed(fourth[1:]) == []                                  # k = 0 of 4 lost: its k = 1..6 are orphans
    assert feed([second[5], (0x123, bytes(8)), (0x7FF, bytes(8)), (icd.can_id(0, 1), bytes(7))]) == []
    assert (decoder.abandoned, decoder.duplicate_frames, decoder.orphans, decoder.ignored,
            decoder.malformed, decoder.messages) == (2, 2, 8, 2, 1, 1)
    assert decoder.frames == (decoder.accepted_frames + decoder.ignored + decoder.malformed + decoder.orphans
                              + decoder.duplicate_frames)


def test_can_cameras_are_independent_and_gaps_are_counted():
    decoder = CanDecoder()
    frames0 = [can_frame(s, 0).encode() for s in (U32 - 1, 0, 3)]
    frames1 = [can_frame(s, 1).encode() for s in (7, 8, 9)]
    interleaved = [f for a, b in zip(frames0, frames1) for pair in zip(a, b) for f in pair]
    got = [m for i, d in interleaved for m in decoder.feed(i, d, 0.0)]
    assert [(m.camera, m.seq) for m in got] == [(0, U32 - 1), (1, 7), (0, 0), (1, 8), (0, 3), (1, 9)]
    assert decoder.lost == 2 and decoder.abandoned == 0
