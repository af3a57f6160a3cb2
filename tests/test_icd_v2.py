"""ICD version 2 on the serial link (docs/icd.md, "Version 2"): CELLS v2 with block floating point,
STATUS v2 with a camera, the fused ESTIMATE; version 1 still decodes, and the budget numbers hold.

Expected values are written out as numbers worked by hand from the ICD's rules, not computed
with the codec's own helpers."""

import binascii
import math
import random
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from transports import fec, icd
from transports.codecs import (
    SERIAL_MAX_PACKET, CellsRecord, EstimateRecord, SerialDecoder, StatusRecord, cobs_decode, cobs_encode,
    decode_frame, encode_cells, encode_estimate, encode_frame, encode_status,
)
from transports.udp_frames import FrameAssembler, frame_datagrams, frame_layout

ICD_MD = Path(__file__).resolve().parents[1] / "docs" / "icd.md"
VALID = icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID
# The v2 CELLS payload as the ICD page lists it (n_extra = 0), independent of icd.py
CELLS_V2 = struct.Struct("<IIBBBBBbbb13h10hhh")


def body_of(packet: bytes) -> bytes:
    assert packet.endswith(b"\x00") and packet.count(0) == 1
    return cobs_decode(packet[:-1])


def raw_packet(kind: int, version: int, payload: bytes) -> bytes:
    """A packet with a correct CRC around any payload, as a hostile or buggy sender could make."""
    body = bytes([kind, version]) + payload
    return cobs_encode(body + binascii.crc_hqx(body, 0xFFFF).to_bytes(2, "little")) + b"\x00"


def decode_all(stream: bytes):
    decoder = SerialDecoder()
    return decoder.feed(stream), decoder


def decode_one(packet: bytes):
    (message,), decoder = decode_all(packet)
    assert decoder.malformed == decoder.crc_errors == 0
    return message


def cells(dendrites, axon=(0.0,) * 10, extra=(), seq=1, camera=0, flags=VALID, axis=12.34, rate=-56.7):
    return CellsRecord(seq, seq * 2857, camera, flags, tuple(dendrites), tuple(axon), axis, rate, tuple(extra))


def exponents(packet: bytes) -> tuple[int, int, int]:
    """exp_dendrites, exp_axon, exp_extra from the bytes (payload offsets 13, 14, 15)."""
    body = body_of(packet)
    return struct.unpack_from("<bbb", body, 2 + 13)


# ============================================================================ CELLS v2 layout

def test_cells_v2_bytes_follow_the_icd_table():
    dendrites = [k / 128 for k in (-32767, -5, 0, 1, 2, 3, 100, 1000, 10000, 20000, 30000, 32767, -7)]
    axon = [float(k) for k in range(-5, 5)]
    record = cells(dendrites, axon, seq=2**32 + 174, camera=1, axis=21.6359, rate=-207.456)
    packet = encode_cells(record)
    body = body_of(packet)
    assert len(packet) == 72 and len(body) == 70                  # 66-byte payload, COBS + 1, delimiter
    assert body[:2] == b"\x01\x02"
    assert body[-2:] == binascii.crc_hqx(body[:-2], 0xFFFF).to_bytes(2, "little")
    v = CELLS_V2.unpack_from(body, 2)
    # dendrites: peak 32767/128, exponent -7; axon: peak 5, 5 * 2**12 = 20480 fits, * 2**13 does not
    assert v[:10] == (174, (2**32 + 174) * 2857 % 2**32, 1, VALID, 13, 10, 0, -7, -12, 0)
    assert list(v[10:23]) == [-32767, -5, 0, 1, 2, 3, 100, 1000, 10000, 20000, 30000, 32767, -7]
    assert list(v[23:33]) == [4096 * k for k in range(-5, 5)]
    assert v[33:] == (2164, -2075)
    decoded = decode_one(packet)
    assert decoded.dendrites == tuple(dendrites) and decoded.axon == tuple(axon) and decoded.extra == ()
    assert (decoded.seq, decoded.camera, decoded.axis_deg, decoded.rate_dps) == (174, 1, 21.64, -207.5)


@pytest.mark.parametrize("n_extra", [0, 1, 5, icd.SERIAL_MAX_EXTRA])
def test_extra_sums_travel_after_the_rate(n_extra):
    extra = [(-1) ** k * (k + 0.25) for k in range(n_extra)]
    packet = encode_cells(cells([1.0] * 13, extra=extra))
    body = body_of(packet)
    assert len(body) == 70 + 2 * n_extra and len(packet) == 72 + 2 * n_extra
    assert body[2 + 12] == n_extra
    if n_extra:
        mantissas = struct.unpack_from(f"<{n_extra}h", body, 2 + 66)
        exp = struct.unpack_from("<b", body, 2 + 15)[0]
        assert [m * 2.0**exp for m in mantissas] == extra            # quarters are exact here
    assert decode_one(packet).extra == tuple(extra)


def test_too_many_extra_sums_and_extras_in_version_1_are_refused():
    with pytest.raises(ValueError, match="extra"):
        encode_cells(cells([0.0] * 13, extra=[1.0] * (icd.SERIAL_MAX_EXTRA + 1)))
    with pytest.raises(ValueError, match="extra"):
        encode_cells(cells([0.0] * 13, extra=[1.0]), version=1)
    with pytest.raises(ValueError):
        encode_cells(cells([0.0] * 13), version=3)


# ============================================================================ block floating point

@pytest.mark.parametrize("e", [-128, -20, -7, 0, 5, 100, 127])
def test_exponent_edges(e):
    step = 2.0**e
    exact = 32767 * step                                   # fits: exponent e, mantissa 32767
    packet = encode_cells(cells([exact, -exact] + [step] * 11))
    assert exponents(packet)[0] == e
    assert decode_one(packet).dendrites[:3] == (exact, -exact, step)
    if e < 127:
        # 32767.5 rounds (to even) to 32768: one exponent up, mantissa 16384, error half a step
        over = 32767.5 * step
        packet = encode_cells(cells([over, -over, 3 * step] + [0.0] * 10))
        assert exponents(packet)[0] == e + 1
        got = decode_one(packet).dendrites
        assert got[:3] == (32768 * step, -32768 * step, 4 * step)   # 1.5 steps of 2**(e+1) round to 2
        # just below the tie stays at e
        under = 32767.25 * step
        assert exponents(encode_cells(cells([under] + [0.0] * 12)))[0] == e


def test_all_zeros_and_an_empty_group_use_exponent_zero():
    packet = encode_cells(cells([0.0] * 13, [-0.0] * 10))
    assert exponents(packet) == (0, 0, 0)
    v = CELLS_V2.unpack_from(body_of(packet), 2)
    assert not any(v[10:33])
    assert decode_one(packet).dendrites == (0.0,) * 13


def test_tiny_values_bottom_out_at_exponent_minus_128():
    tiny = [3 * 2.0**-130, 2.0**-140, 5e-324, -2.0**-129, 0.0] + [0.0] * 8
    packet = encode_cells(cells(tiny))
    assert exponents(packet)[0] == -128
    got = decode_one(packet).dendrites
    # mantissas round(0.75) = 1, round(2**-12) = 0, 0, round(-0.5) = 0 (ties to even)
    assert got[:5] == (2.0**-128, 0.0, 0.0, 0.0, 0.0)
    assert all(abs(g - s) <= 2.0**-129 for g, s in zip(got, tiny))


def test_huge_values_near_the_v1_i32_range_and_beyond():
    top, bottom = (2**31 - 1) / 128, -(2**31) / 128          # v1's extremes: 16777215.99..., -16777216
    packet = encode_cells(cells([top, bottom, 1000.0] + [0.0] * 10))
    assert exponents(packet)[0] == 10                         # 2**24 / 2**9 = 32768 does not fit
    got = decode_one(packet).dendrites
    assert got[:3] == (16777216.0, -16777216.0, 1024.0)      # mantissas 16384, -16384, round(0.977) = 1
    assert all(abs(g - s) <= 512 for g, s in zip(got, (top, bottom, 1000.0)))
    # beyond 32767.5 * 2**127 no exponent fits: 127, and the mantissas saturate at +-32767 (never -32768)
    packet = encode_cells(cells([1e300, -1e300, 2.0**127] + [0.0] * 10))
    assert exponents(packet)[0] == 127
    v = CELLS_V2.unpack_from(body_of(packet), 2)
    assert v[10:13] == (32767, -32767, 1)


def test_mantissas_round_half_to_even():
    packet = encode_cells(cells([32767.0, 2.5, 3.5, -2.5, -3.5, 0.5, 1.5] + [0.0] * 6))
    assert exponents(packet)[0] == 0
    assert CELLS_V2.unpack_from(body_of(packet), 2)[10:17] == (32767, 2, 4, -2, -4, 0, 2)


def test_multiples_of_1_128_below_256_are_exact_and_256_is_not():
    rng = random.Random(5)
    for _ in range(200):
        raw = [rng.randint(-32767, 32767) for _ in range(23)]
        raw[rng.randrange(23)] = rng.choice([32767, -32767])
        values = [r / 128 for r in raw]
        got = decode_one(encode_cells(cells(values[:13], values[13:])))
        assert got.dendrites + got.axon == tuple(values)
    # a peak of exactly 256 (raw 32768) needs exponent -6: 1/128 is then half a step and rounds to 0
    packet = encode_cells(cells([256.0, 1 / 128, 3 / 128] + [0.0] * 10))
    assert exponents(packet)[0] == -6
    assert decode_one(packet).dendrites[:3] == (256.0, 0.0, 4 / 128)


@pytest.mark.parametrize("peak, exp", [(1000.0, -5), (160866.40625, 3), (0.3, -16), (32767.0, 0)])
def test_other_values_land_within_half_a_step(peak, exp):
    # worked by hand: 1000 * 2**5 = 32000 fits, * 2**6 does not; 160866.4 / 8 = 20108.3 fits, / 4 does
    # not; 0.3 * 2**16 = 19660.8 fits, * 2**17 does not; 32767 is itself the largest mantissa
    rng = random.Random(int(peak))
    for _ in range(50):
        values = [peak] + [rng.uniform(-peak, peak) for _ in range(12)]
        packet = encode_cells(cells(values, [v / 3 for v in values[:10]]))
        assert exponents(packet)[0] == exp
        got = decode_one(packet)
        for g, s in zip(got.dendrites, values):
            assert abs(g - s) <= 2.0**exp / 2
            assert (g / 2.0**exp).is_integer()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("group", ["dendrites", "axon", "extra"])
def test_nan_and_infinity_in_any_group_are_a_value_error(bad, group):
    d, a, x = [1.0] * 13, [1.0] * 10, [1.0] * 3
    {"dendrites": d, "axon": a, "extra": x}[group][1] = bad
    with pytest.raises(ValueError, match="finite"):
        encode_cells(cells(d, a, x))
    if group != "extra":
        assert encode_cells(cells(d, a), version=1)           # version 1 still sends NaN as 0, inf saturated


# ============================================================================ receiver rules

def good_v2_payload(n_extra=0, camera=0) -> bytearray:
    return bytearray(body_of(encode_cells(cells([1.5] * 13, extra=[2.0] * n_extra, camera=camera)))[2:-2])


def counts_payload(n_dendrites, n_axon, n_extra) -> bytes:
    """A CELLS v2 payload whose length is what its counts say."""
    head = struct.pack("<IIBBBBBbbb", 9, 9, 0, 3, n_dendrites, n_axon, n_extra, 0, 0, 0)
    return head + struct.pack(f"<{n_dendrites + n_axon + 2 + n_extra}h", *range(n_dendrites + n_axon + 2 + n_extra))


def test_malformed_cells_v2_are_counted_and_the_stream_goes_on():
    good = good_v2_payload()
    with_two = good_v2_payload(n_extra=2)
    bad_camera = good_v2_payload()
    bad_camera[8] = 2
    lies_more = bytearray(good)
    lies_more[12] = 1                                   # says one extra sum, carries none
    lies_less = bytearray(with_two)
    lies_less[12] = 1                                   # says one, carries two
    hostile = bytearray(good)
    hostile[12] = 255                                   # a count far beyond the packet
    bads = [good[:-1], good + b"\x00", lies_more, lies_less, hostile, bad_camera,
            counts_payload(12, 10, 0), counts_payload(14, 10, 0), counts_payload(13, 9, 0),
            counts_payload(13, 11, 0), counts_payload(13, 10, icd.SERIAL_MAX_EXTRA + 1),
            counts_payload(12, 11, 0), counts_payload(14, 9, 0)]    # 66 bytes as their counts say, other layout
    stream = b"".join(raw_packet(0x01, 2, bytes(p)) for p in bads)
    stream += raw_packet(0x01, 2, counts_payload(13, 10, 3))       # consistent: decodes
    got, decoder = decode_all(stream + encode_cells(cells([1.0] * 13, seq=10)))
    assert decoder.malformed == len(bads) and decoder.crc_errors == 0
    assert [m.seq for m in got] == [9, 10]
    assert got[0].dendrites == tuple(range(13)) and got[0].extra == (25.0, 26.0, 27.0)


def test_status_v2_bytes_camera_and_malformed():
    record = StatusRecord(174, 497143, 1.0, 2850, 129, 7, 12, 1)
    body = body_of(encode_status(record))
    assert body[:2] == b"\x02\x02" and len(body) == 24 and len(encode_status(record)) == 26
    assert struct.unpack_from("<IIBHHBHI", body, 2) == (174, 497143, 1, 256, 2850, 129, 7, 12)
    assert decode_one(encode_status(record)) == record
    payload = bytearray(body[2:-2])
    payload[8] = 2
    got, decoder = decode_all(raw_packet(0x02, 2, bytes(payload)) + raw_packet(0x02, 2, bytes(payload[:-1])))
    assert got == [] and decoder.malformed == 2
    with pytest.raises(ValueError, match="camera"):
        encode_status(record, version=1)                  # version 1 has no camera field
    with pytest.raises(ValueError, match="camera"):
        encode_status(StatusRecord(1, 1, 1.0, 1, 1, 1, 1, 2))
    assert decode_one(encode_status(StatusRecord(1, 2, 1.0, 3, 4, 5, 6), version=1)).camera == 0


# ============================================================================ ESTIMATE

def test_estimate_bytes_and_round_trip():
    record = EstimateRecord(2**32 + 174, 497143, VALID | icd.FLAG_GAIN_AT_LIMIT, 0b11, 2, 20.126, -60.04)
    packet = encode_estimate(record)
    body = body_of(packet)
    assert len(packet) == 22 and len(body) == 20 and body[:2] == b"\x03\x02"
    assert struct.unpack_from("<IIBBBBhh", body, 2) == (174, 497143, 0x0B, 3, 2, 0, 2013, -600)
    got = decode_one(packet)
    assert got == EstimateRecord(174, 497143, 0x0B, 3, 2, 20.13, -60.0)
    assert got.axis_valid and got.rate_valid


def test_estimate_invalid_fields_are_nan_and_zero_on_the_wire():
    packet = encode_estimate(EstimateRecord(5, 6, VALID | icd.FLAG_RATE_SATURATED, 0b01, 1, 45.0, math.nan))
    assert struct.unpack_from("<BBBBhh", body_of(packet), 2 + 8) == (0x05, 1, 1, 0, 4500, 0)
    got = decode_one(packet)
    assert got.axis_deg == 45.0 and math.isnan(got.rate_dps) and not got.rate_valid
    # a valid bit the sender cleared: NaN on decoding even if the field is not 0
    payload = bytearray(body_of(packet)[2:-2])
    payload[8] = 0
    payload[12:16] = struct.pack("<hh", 100, 200)
    got = decode_one(raw_packet(0x03, 2, bytes(payload)))
    assert math.isnan(got.axis_deg) and math.isnan(got.rate_dps) and got.flags == 0


def test_estimate_axis_at_minus_90_is_sent_as_plus_90_with_the_rate_negated():
    for axis in (-90.0, -89.996):
        got = decode_one(encode_estimate(EstimateRecord(1, 1, VALID, 1, 1, axis, 30.0)))
        assert (got.axis_deg, got.rate_dps) == (90.0, -30.0)
    got = decode_one(encode_estimate(EstimateRecord(1, 1, VALID, 1, 1, -89.994, 30.0)))
    assert (got.axis_deg, got.rate_dps) == (-89.99, 30.0)


def test_estimate_encoder_refuses_what_the_arm_cannot_mean():
    for bad in (EstimateRecord(1, 1, VALID, 1, 1, 90.5, 1.0), EstimateRecord(1, 1, VALID, 1, 1, math.inf, 1.0),
                EstimateRecord(1, 1, VALID, 0b10, 1, 1.0, 1.0), EstimateRecord(1, 1, VALID, 0b100, 2, 1.0, 1.0),
                EstimateRecord(1, 1, VALID, 1, 0, 1.0, 1.0), EstimateRecord(1, 1, VALID, 1, 3, 1.0, 1.0),
                EstimateRecord(1, 1, 256, 1, 1, 1.0, 1.0)):
        with pytest.raises(ValueError):
            encode_estimate(bad)
    # an invalid axis is not looked at
    assert math.isnan(decode_one(encode_estimate(EstimateRecord(1, 1, 0, 0, 2, 500.0, 1.0))).axis_deg)


def test_malformed_estimates_and_the_reserved_byte():
    good = bytearray(body_of(encode_estimate(EstimateRecord(7, 8, VALID, 0b11, 2, 10.0, 20.0)))[2:-2])
    variants = []
    for offset, value in ((10, 0), (10, 3), (9, 0b100), (9, 0b11)):     # n_cameras 0, 3; camera 2; 2 of 1
        p = bytearray(good)
        p[offset] = value
        if (offset, value) == (9, 0b11):
            p[10] = 1
        variants.append(bytes(p))
    bads = variants + [bytes(good[:-1]), bytes(good) + b"\x01"]
    reserved = bytearray(good)
    reserved[11] = 0xA5
    stream = b"".join(raw_packet(0x03, 2, p) for p in bads) + raw_packet(0x03, 2, bytes(reserved))
    stream += raw_packet(0x03, 1, bytes(good))                        # ESTIMATE has no version 1
    got, decoder = decode_all(stream)
    assert decoder.malformed == len(bads) + 1
    assert got == [EstimateRecord(7, 8, VALID, 3, 2, 10.0, 20.0)]      # reserved is ignored


# ============================================================================ mixed streams

def test_mixed_v1_v2_and_estimate_stream_with_separate_sequence_accounting():
    messages, expected = [], []
    for seq in range(1, 9):
        for camera in (0, 1):
            version = 1 if seq <= 3 else 2                 # the sender switches versions mid-stream
            r = cells([seq / 128] * 13, [-seq / 64] * 10, seq=seq, camera=camera)
            if not (camera == 1 and seq == 6):             # one CELLS of camera 1 lost
                messages.append(encode_cells(r, version=version))
                expected.append(("C", camera, seq))
        if seq not in (4, 5):                              # two estimates lost
            messages.append(encode_estimate(EstimateRecord(seq, seq * 2857, VALID, 0b11, 2, seq * 1.5, -seq)))
            expected.append(("E", seq))
        if seq % 4 == 0:
            messages.append(encode_status(StatusRecord(seq, seq, 1.0, 1, 2, 3, 4, 0), version=1 if seq == 4 else 2))
            messages.append(encode_status(StatusRecord(seq, seq, 2.0, 1, 2, 3, 4, 1)))
            expected += [("S", seq, 0), ("S", seq, 1)]
    stream = b"".join(messages)
    for chunk in (1, 13, len(stream)):
        decoder = SerialDecoder()
        got = [m for i in range(0, len(stream), chunk) for m in decoder.feed(stream[i:i + chunk])]
        kinds = []
        for m in got:
            if isinstance(m, CellsRecord):
                kinds.append(("C", m.camera, m.seq))
                assert m.dendrites == (m.seq / 128,) * 13 and m.axon == (-m.seq / 64,) * 10
            elif isinstance(m, EstimateRecord):
                kinds.append(("E", m.seq))
                assert (m.axis_deg, m.rate_dps, m.cameras) == (m.seq * 1.5, -m.seq, 3)
            else:
                kinds.append(("S", m.seq, m.camera))
        assert kinds == expected
        assert decoder.messages == len(messages) and decoder.malformed == decoder.crc_errors == 0
        assert [t.lost for t in decoder.trackers] == [0, 1]
        assert decoder.estimate_tracker.lost == 2
        assert decoder.lost == 3                           # every seq-carrying record that never came


def test_v1_receiver_view_unchanged_v2_packets_are_never_longer_than_v1():
    assert SERIAL_MAX_PACKET == 111                        # v1 CELLS stays the longest packet
    longest = encode_cells(cells([1.0] * 13, extra=[1.0] * icd.SERIAL_MAX_EXTRA))
    assert len(longest) - 1 <= SERIAL_MAX_PACKET


# ============================================================================ budget

def test_bandwidth_budget_numbers():
    # bytes on the wire: body (2 + payload + 2) + 1 COBS code byte (bodies below 254 bytes) + 0x00
    wire = {"cells_v1": 106 + 6, "status_v1": 19 + 6, "cells_v2": 66 + 6, "status_v2": 20 + 6, "estimate": 16 + 6,
            "cells_v2_sums": 66 + 2 * 10 + 6}
    assert wire == {"cells_v1": 112, "status_v1": 25, "cells_v2": 72, "status_v2": 26, "estimate": 22,
                    "cells_v2_sums": 92}
    samples = {"cells_v1": encode_cells(cells([1.0] * 13), version=1),
               "status_v1": encode_status(StatusRecord(1, 1, 1.0, 1, 1, 1, 1), version=1),
               "cells_v2": encode_cells(cells([1.0] * 13)), "status_v2": encode_status(StatusRecord(1, 1, 1.0, 1, 1, 1, 1)),
               "estimate": encode_estimate(EstimateRecord(1, 1, VALID, 1, 1, 1.0, 1.0)),
               "cells_v2_sums": encode_cells(cells([1.0] * 13, extra=[3.0] * 10))}
    assert {k: len(v) for k, v in samples.items()} == wire
    assert icd.SERIAL_BUDGET_BYTES_S == 73728                      # 0.8 * 921600 / 10
    two = 350 * (2 * 72 + 22) + 2 * 26
    one = 350 * (72 + 22) + 26
    assert (two, one) == (58152, 32926)
    assert icd.serial_v2_bytes_per_s(2, n_extra=0) == two and icd.serial_v2_bytes_per_s(1, n_extra=0) == one
    # the ten gradient sums and the noise sum as extra values: 73,552 bytes/s = 79.8 % with two cameras
    assert icd.SERIAL_N_EXTRA == 11
    two_sums, one_sums = 350 * (2 * 94 + 22) + 2 * 26, 350 * (94 + 22) + 26
    assert (two_sums, one_sums) == (73552, 40626) and two_sums <= 73728
    assert icd.serial_v2_bytes_per_s(2) == two_sums and icd.serial_v2_bytes_per_s(1) == one_sums
    assert (round(100 * two_sums / 92160, 1), round(100 * one_sums / 92160, 1)) == (79.8, 44.1)
    # the first v2 senders' ten sums: 72,152 bytes/s, 78.3 %
    assert round(100 * icd.serial_v2_bytes_per_s(2, n_extra=10) / 92160, 1) == 78.3
    fits = [n for n in range(100) if 350 * (2 * (72 + 2 * n) + 22) + 2 * 26 <= 73728]
    assert max(fits) == icd.SERIAL_MAX_EXTRA == 11
    # two cameras with the v1 records would not have fitted: 2 x 112 bytes at 350 Hz
    assert 350 * 2 * 112 > 73728


def test_can_bus_load_numbers():
    # standard frame, 8 data bytes: 111 bits without stuffing, at most 24 stuff bits
    assert icd.CAN_FRAME_BITS_WORST == 135
    bits = icd.CAN_FRAME_BITS_WORST * 350
    assert (7 * bits, 10 * bits, 12 * bits, 13 * bits) == (330750, 472500, 567000, 614250)   # 60 %: 600,000
    assert 100 * 10 * bits / 1e6 == 47.25                                    # the page rounds it to 47.3 %
    assert icd.CAN_MAX_FRAMES_PER_CAMERA_FRAME == 12
    assert icd.CAN_FRAMES_PER_CAMERA_FRAME_V2 == 10 and list(icd.CAN_SUMS_K) == [7, 8, 9]
    assert icd.CAN_SUMS_SPLIT == (3, 4, 4) and list(icd.CAN_RESERVED_K) == list(range(12, 16))
    assert icd.N_SUMS == 11 and icd.SUM_NAMES[-1] == "n_ll"      # the noise sum takes k = 9's last two bytes
    # the translation group: k = 10, 11, twelve frames a camera frame, 56.7 % of the bus
    assert icd.CAN_FRAMES_WITH_TRANSLATION == 12 and icd.CAN_TRANSLATION_FIRST_K == 10
    assert round(100 * 12 * bits / 1e6, 1) == 56.7


# ============================================================================ the page's examples

def doc_blocks(heading: str) -> list[bytes]:
    """The hex dumps (lines "0000  01 02 ...") of each code block under a heading of docs/icd.md."""
    text = ICD_MD.read_text(encoding="utf-8")
    start = text.index(heading)
    end = text.find("\n### ", start + len(heading))
    section = text[start:end if end > 0 else None]
    out = []
    for block in re.findall(r"```\n(.*?)```", section, re.S):
        data = bytearray()
        for line in block.splitlines():
            m = re.match(r"^[0-9A-F]{4}  ((?:[0-9A-F]{2} ?)+)$", line.strip())
            if m:
                data += bytes.fromhex(m.group(1))
        if data:
            out.append(bytes(data))
    return out


def test_the_pages_worked_examples_decode_and_re_encode():
    body, packet = doc_blocks("### 2.7 Worked example")[:2]                  # version 1
    assert cobs_encode(body) + b"\x00" == packet
    v1 = decode_one(packet)
    assert (v1.seq, v1.t_us, v1.dendrites[0], v1.axis_deg, v1.rate_dps) == (174, 497143, -25109.0234375, 21.64, 207.5)
    assert encode_cells(v1, version=1) == packet
    cells_body, cells_packet, est_body, est_packet, sums_body, sums_packet = doc_blocks("### 7.7 Worked example")
    assert cobs_encode(cells_body) + b"\x00" == cells_packet and cobs_encode(est_body) + b"\x00" == est_packet
    v2 = decode_one(cells_packet)
    assert (v2.seq, v2.camera, v2.axis_deg, v2.rate_dps) == (174, 0, 21.64, 207.5)
    for got, sent in zip(v2.dendrites + v2.axon, v1.dendrites + v1.axon):
        assert abs(got - sent) <= 4                          # exponent 3 for both groups: half a step is 4
    assert encode_cells(CellsRecord(*[getattr(v1, f) for f in CellsRecord.__slots__])) == cells_packet
    estimate = decode_one(est_packet)
    assert isinstance(estimate, EstimateRecord) and estimate.seq == 174
    assert encode_estimate(estimate) == est_packet
    # the record with the ten gradient sums: the same cells, the gradient estimate, the CAN sums
    assert len(sums_body) == 90 and len(sums_packet) == 92 and cobs_encode(sums_body) + b"\x00" == sums_packet
    with_sums = decode_one(sums_packet)
    assert (with_sums.dendrites, with_sums.axon) == (v2.dendrites, v2.axon)
    assert (with_sums.flags, with_sums.axis_deg) == (VALID, 19.98) and with_sums.rate_dps == pytest.approx(59.9)
    assert with_sums.extra == SUMS_SENT
    k7, k8, k9 = CAN_SUMS_FRAMES                 # exp_extra and the mantissas are those of the CAN frames
    assert sums_body[2 + 15] == k7[0] == 4 and sums_body[2 + 66:-2] == k7[2:] + k8 + k9[:6]
    assert encode_cells(with_sums) == sums_packet


# the sums of sections 9.4 and 7.9, written out: as the FPGA computed them, and as they travel (e = 4)
SUMS_FPGA = (353678.8930053711, 289911.9227294922, 275267.77978515625, 10110.695007324219, -9373.97021484375,
             -1451.294189453125, -58769.06036376953, -19516.50958251953, 1323.5520629882812, 23880.06524658203)
SUMS_SENT = (353680.0, 289904.0, 275264.0, 10112.0, -9376.0, -1456.0, -58768.0, -19520.0, 1328.0, 23888.0)
CAN_SUMS_FRAMES = [bytes.fromhex("04 AE 59 56 C7 46 34 43"), bytes.fromhex("78 02 B6 FD A5 FF A7 F1"),
                   bytes.fromhex("3C FB 53 00 D5 05 00 00")]


def doc_can_frames(heading: str) -> list[tuple[int, bytes]]:
    """The CAN frames ("0x107  04 AE ...  contents") of the code blocks under a heading of docs/icd.md."""
    text = ICD_MD.read_text(encoding="utf-8")
    start = text.index(heading)
    section = text[start:text.find("\n### ", start + len(heading))]
    return [(int(m.group(1), 16), bytes.fromhex(m.group(2)))
            for m in re.finditer(r"^(0x1[0-9A-F]{2})  ((?:[0-9A-F]{2} ){7}[0-9A-F]{2})", section, re.M)]


def test_the_pages_can_example_with_sums_is_what_the_encoder_sends():
    from sensor_core.gradient import SUM_NAMES
    from transports.codecs import CanCellFrame, CanDecoder
    frames = doc_can_frames("### 9.4 Worked example")
    assert [i for i, _ in frames] == [0x107, 0x108, 0x109] + list(range(0x100, 0x107))
    assert [d for _, d in frames[:3]] == CAN_SUMS_FRAMES
    assert frames[3:] == doc_can_frames("### 5.5 Worked example")         # the cells of version 1, unchanged
    # worked by hand: peak 353,678.89: / 8 = 44,209.9 does not fit, / 16 = 22,104.93 does: exponent 4
    decoder = CanDecoder()
    (got,) = [m for i, d in frames for m in decoder.feed(i, d, 0.0)]
    assert got.seq == 174 and got.sums == SUMS_SENT + (0.0,)   # a sender without the noise sum: 0, not known
    assert [round(s / 16) for s in SUMS_FPGA] == [22105, 18119, 17204, 632, -586, -91, -3673, -1220, 83, 1493]
    assert all(abs(a - b) <= 8 for a, b in zip(SUMS_FPGA, SUMS_SENT))
    # the page's "largest errors", from its table
    errors = sorted(((abs(a - b), name) for a, b, name in zip(SUMS_FPGA, SUMS_SENT, SUM_NAMES)), reverse=True)
    largest = ", ".join(f"{e:.2f} ({name})" for e, name in errors[:2])
    assert largest == "7.93 (e_tt), 7.92 (m_yy)"
    section = ICD_MD.read_text(encoding="utf-8").split("### 9.4 Worked example")[1].split("\n### ")[0]
    assert "The largest errors are 7.93 (e_tt:" in section and "and 7.92 (m_yy:" in section
    number = lambda s: float(s.replace(",", "").replace("−", "-"))      # noqa: E731
    table = {m.group(1): (number(m.group(2)), number(m.group(3)))
             for m in re.finditer(r"^\| (\w+) \| (−?[\d,.]+) \| [^|]+ \| [^|]+ \| (−?[\d,]+) \|$", section, re.M)}
    assert len(table) == 10 and all(table[n] == (f, s) for n, f, s in zip(SUM_NAMES, SUMS_FPGA, SUMS_SENT))
    assert all((v * 2**14).is_integer() for v in SUMS_FPGA)                 # fixed point: multiples of 2**-14
    assert CanCellFrame(0, 174, got.dendrites, SUMS_FPGA).encode() == frames
    assert CanCellFrame(0, 174, got.dendrites, SUMS_FPGA + (0.0,)).encode() == frames


def test_the_pages_rotation_example_is_what_the_estimator_computes():
    from sensor_core import PipelineConfig
    from sensor_core.egomotion import GradientEstimator, smoothing_alpha, solve
    from sensor_core.gradient import SUM_NAMES, sampled_pixels
    config = PipelineConfig()
    cal = config.calibration.gradient
    assert SUM_NAMES == ("m_xx", "m_yy", "m_zz", "m_xy", "m_xz", "m_yz", "b_x", "b_y", "b_z", "e_tt", "n_ll")
    assert sampled_pixels() == 20430
    assert round(smoothing_alpha(config.fps, config.tau_sums), 7) == 0.1331221
    assert (cal.rate_gain, cal.min_snr, cal.max_residual, cal.residual_check_dps) == (
        0.9831024604685598, 10.77953984687536, 0.49663338189666123, 150.0)
    # the page's numbers, by its recipe, in plain Python
    mxx, myy, mzz, mxy, mxz, myz, bx, by, bz, e = SUMS_SENT
    det = mxx * (myy * mzz - myz**2) - mxy * (mxy * mzz - myz * mxz) + mxz * (mxy * myz - myy * mxz)
    i_xx, i_yy = (myy * mzz - myz**2) / det, (mxx * mzz - mxz**2) / det
    i_xy, i_xz, i_yz = (mxz * myz - mxy * mzz) / det, (mxy * myz - mxz * myy) / det, (mxy * mxz - mxx * myz) / det
    i_zz = (mxx * myy - mxy**2) / det
    w = [-(i_xx * bx + i_xy * by + i_xz * bz), -(i_xy * bx + i_yy * by + i_yz * bz), -(i_xz * bx + i_yz * by + i_zz * bz)]
    r = e + bx * w[0] + by * w[1] + bz * w[2]
    var = r / 20430 * (i_xx + i_yy)
    k = 350 * cal.rate_gain
    axis, rate = math.degrees(math.atan2(w[1], w[0])), math.hypot(w[0], w[1]) * k
    snr = rate / (math.sqrt(var) * k)
    assert f"{det:.6e}" == "2.816961e+16" and (f"{i_xx:.6e}", f"{i_yy:.6e}") == ("2.832770e-06", "3.452922e-06")
    assert [round(x, 7) for x in w] == [0.1644294, 0.0616028, 0.0011022]
    assert (round(r, 2), round(r / e, 6), f"{var:.6e}") == (13023.79, 0.545202, "4.007025e-06")
    assert (round(axis, 5), round(rate, 5), round(snr, 3)) == (20.53825, 60.41813, 87.718)
    est = solve(SUMS_SENT, cal, config.fps, 1.0)
    assert est.flags == VALID and est.axis_deg == pytest.approx(axis, abs=1e-9) and est.rate_dps == pytest.approx(rate)
    assert est.snr == pytest.approx(snr) and est.residual == pytest.approx(r / e)
    # a receiver's first set is taken as it is, with noise factor 1
    stage = GradientEstimator(cal, config.fps, config.tau_sums)
    assert stage.estimate(SUMS_SENT) == est and stage.noise_scale == 1.0
    for _ in range(500):
        stage.update(SUMS_SENT)
    assert round(stage.noise_scale, 4) == 0.2670


def test_the_udp_v2_worked_examples_are_what_the_code_sends():
    v1_datagram = doc_blocks("### 3.8 Worked example")[0]
    frame = v1_datagram[icd.UDP_HEADER_SIZE:]
    decoded = decode_frame(frame)
    head = encode_frame([decoded.meta, decoded.cells])
    head0, data0, parity0 = doc_blocks("### 8.7 Worked example")
    sent = frame_datagrams(41, frame, head, 20)
    assert sent[:3] == [head0, data0, parity0] and len(sent) == 4
    # copy 1 differs from copy 0 in the shard number and the datagram CRC, as the page says
    assert sent[3][6:8] == b"\x01\x00" and sent[3][26:30] == bytes.fromhex("36 F7 E2 29")
    assert sent[3][:6] + sent[3][8:26] + sent[3][30:] == head0[:6] + head0[8:26] + head0[30:]
    assert parity0[30:] == bytes(fec.MUL[0x1B][np.frombuffer(frame, np.uint8)])
    # either shard alone rebuilds the frame
    for shard in (data0, parity0):
        (f,) = FrameAssembler().feed(shard, 0.0)
        assert f.complete and encode_frame(f.sections()) == frame


def test_the_udp_v2_code_example_of_the_page():
    data = np.array([[0x01, 0x02, 0x03, 0x04], [0x10, 0x20, 0x30, 0x40], [0xFF, 0x00, 0x80, 0x7F]], np.uint8)
    assert fec.cauchy(2, 3).tolist() == [[0x1B, 0x54, 0xA1], [0x54, 0x1B, 0x1D]]
    parity = fec.encode(data, 2)
    assert parity.tolist() == [[0x39, 0x64, 0x08, 0x9D], [0x3D, 0xEF, 0x30, 0x21]]
    assert fec.invert(np.array([[0x1B, 0xA1], [0x54, 0x1D]])).tolist() == [[0xA0, 0x67], [0xAE, 0x6A]]
    assert fec.mul(0x02, 0x80) == 0x1D and fec.mul(0x80, 0x1B) == 0x01
    assert np.array_equal(fec.recover(3, 2, {1: data[1], 3: parity[0], 4: parity[1]}), data)
    # and the bandwidth of section 8.4: 73,409 bytes a frame in version 1, 89,785 in version 2
    n_data, n_parity, blocks = frame_layout(72_161, 20)
    assert (n_data, n_parity, blocks) == (52, 11, 1)
    assert 72_161 + 52 * 24 == 73_409 and 72_161 + 11 * 1400 + 2 * 137 + 65 * 30 == 89_785
    assert frame_layout(288_161, 20) == (206, 42, 4)


def test_the_pages_noise_sum_example_is_what_the_code_sends_and_computes():
    """Section 7.10: the record of 7.7 with the noise sum, byte for byte; its CAN frame k = 9; and
    the rotation the ARM computes from it, the noise taken out."""
    from sensor_core import PipelineConfig
    from sensor_core.egomotion import denoised, solve
    body, packet = doc_blocks("### 7.10 Worked example")
    assert len(body) == 92 and len(packet) == 94 and cobs_encode(body) + b"\x00" == packet
    record = decode_one(packet)
    assert record.extra == SUMS_SENT + (20976.0,)
    before = decode_one(doc_blocks("### 7.7 Worked example")[5])
    assert (record.dendrites, record.axon, record.flags, record.axis_deg) == (
        before.dendrites, before.axon, before.flags, before.axis_deg)
    assert encode_cells(record) == packet
    (k9,) = doc_can_frames("### 7.10 Worked example")
    assert k9 == (0x109, CAN_SUMS_FRAMES[2][:6] + bytes.fromhex("1F 05"))
    from transports.codecs import CanCellFrame
    assert CanCellFrame(0, 174, before.dendrites, SUMS_FPGA + (20975.25,)).encode()[2] == k9
    # the rotation, as the page's table gives it
    cal = PipelineConfig().calibration.gradient
    clean, e_n, n_t = denoised(record.extra)
    assert [round(clean[i] - SUMS_SENT[i], 4) for i in (0, 1, 2, 4)] == [-613.0342, -360.711, -360.711, -0.0132]
    assert (round(e_n, 3), round(clean[9], 2), round(n_t, 3)) == (3136.67, 20751.33, 973.745)
    est = solve(record.extra, cal, 350.0, 1.0)
    assert (round(est.axis_deg, 5), round(est.rate_dps, 5), round(est.residual, 6), round(est.snr, 3)) == (
        20.52621, 60.51768, 0.475591, 87.859)
    assert est.flags == VALID and est.residual < cal.max_residual


# the translation group of section 9.7, as the FPGA computed it (totals over frames 172-174, group 0)
TRANSLATION_FPGA = (893040.2868041992, 968791.2951049805, 884474.0140380859, 50209.65850830078,
                    -14815.509338378906, -43671.50012207031)


def test_the_pages_translation_example_is_what_the_encoder_sends_and_the_decoder_reads():
    from transports.codecs import CanCellFrame, CanDecoder
    frames = doc_can_frames("#### Worked example: a translation group")
    assert [i for i, _ in frames] == [0x10A, 0x10B]
    cells = doc_can_frames("### 9.4 Worked example")
    assert CanCellFrame(0, 174, tuple([0.0] * 13), SUMS_FPGA, (174 % 3, TRANSLATION_FPGA)).encode()[3:5] == frames
    # worked by hand: peak 968,791.30 / 16 = 60,549 does not fit, / 32 = 30,274.7 does: exponent 5
    assert [round(v / 32) for v in TRANSLATION_FPGA] == [27908, 30275, 27640, 1569, -463, -1365]
    assert all((v * 2**14).is_integer() for v in TRANSLATION_FPGA)
    decoder = CanDecoder()
    (got,) = [m for i, d in cells[:3] + frames + cells[3:] for m in decoder.feed(i, d, 0.0)]
    assert got.translation == (0, (893056.0, 968800.0, 884480.0, 50208.0, -14816.0, -43680.0))
    assert got.sums == SUMS_SENT + (0.0,) and got.seq == 174


@pytest.mark.slow
def test_udp_and_serial_cells_of_a_frame_differ_by_the_can_quantisation_and_the_serial_rounding():
    """docs/icd.md 3.5: the UDP CELLS carry the camera's estimate from its exact sums, the serial
    CELLS the ARM's from the sums as they crossed CAN, rounded to 0.01 deg and 0.1 deg/s: within
    0.005 deg and 0.005 deg/s before the rounding, within 0.01 deg and 0.06 deg/s after it."""
    from sensor_core import PipelineConfig
    from sensor_core.egomotion import GradientEstimator
    from sensor_core.simulator import ConstantRotation, SimulatedSensor
    from transports.codecs import CanCellFrame, CanDecoder
    config = PipelineConfig()
    sensor = SimulatedSensor("B", ConstantRotation(20.0, 60.0))
    arm = GradientEstimator(config.calibration.gradient, config.fps, config.tau_sums)
    decoder = CanDecoder()
    before, after = [], []
    for seq in range(150):
        camera, _ = sensor.step()
        frames = CanCellFrame(0, seq, tuple(camera.dendrites.tolist()), tuple(camera.sums.tolist())).encode()
        (on_can,) = [m for i, d in frames for m in decoder.feed(i, d, 0.0)]
        ours = arm.estimate(on_can.sums)
        udp_axis, udp_rate = float(np.float32(camera.axis_deg)), float(np.float32(camera.rate_dps))
        if math.isnan(udp_axis) or math.isnan(ours.axis_deg):
            assert math.isnan(udp_axis) == math.isnan(ours.axis_deg) or seq < 20
            continue
        before.append((abs(ours.axis_deg - udp_axis), abs(ours.rate_dps - udp_rate)))
        serial = decode_one(encode_cells(CellsRecord(seq, 0, 0, icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID,
                                                     tuple(camera.dendrites.tolist()), tuple(camera.axon.tolist()),
                                                     ours.axis_deg, ours.rate_dps, on_can.sums)))
        after.append((abs(serial.axis_deg - udp_axis), abs(serial.rate_dps - udp_rate)))
    assert len(after) > 100
    assert max(a for a, _ in before) <= 0.005 and max(r for _, r in before) <= 0.005
    assert max(a for a, _ in after) <= 0.01 and max(r for _, r in after) <= 0.06
    assert max(a for a, _ in before) > 0                  # the quantisation is there, not a copy


def test_the_pages_version_2_overview_says_what_version_2_holds():
    """docs/icd.md section 6: its introduction names every part of version 2 as defined (UDP's error
    correction is section 8), and 6.1's table holds every record the ARM sends, STATUS v2 included."""
    text = ICD_MD.read_text(encoding="utf-8")
    intro = text.split("# Version 2\n")[1].split("## 6. Rules of version 2")[0]
    assert "not yet defined" not in intro and "(section 8)" in intro and "(section 9)" in intro
    table = text.split("### 6.1 What the ARM sends in version 2")[1].split("\n\n")[1].splitlines()
    assert [row.split("|")[1].strip() for row in table[2:]] == ["CELLS v2", "ESTIMATE", "STATUS v2"]
    assert all(row.startswith("|") for row in table)
