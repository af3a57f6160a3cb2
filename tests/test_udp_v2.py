"""UDP version 2: the erasure code, the datagrams a frame becomes, and what a receiver makes of them
when datagrams are lost, corrupted, late or forged (docs/icd.md section 8)."""

import itertools
import zlib
from pathlib import Path

import numpy as np
import pytest

from transports import fec, icd
from transports.codecs import (Cells, ControlError, Flow, ImageJpeg, ImageRaw, Meta, SetStream, decode_command,
                               decode_frame, encode_command, encode_frame)
from transports.udp_frames import (FrameAssembler, fragment_frame, frame_datagrams, frame_layout, parse_header,
                                   shard_block)

RNG = np.random.default_rng(12)
ICD_MD = Path(__file__).resolve().parents[1] / "docs" / "icd.md"


def sample_frame(seq=7, camera=0, stride=4):
    image = RNG.integers(0, 256, (240, 240), dtype=np.uint8)
    flow = RNG.standard_normal((2, 240 // stride, 240 // stride)).astype(np.float32)
    meta = Meta(seq, seq * 2857, 1.0, 2850.0, 240, 240, camera)
    cells = Cells(tuple(float(i) for i in range(13)), tuple(float(-i) for i in range(10)), 21.5, -60.25)
    frame = encode_frame([meta, ImageRaw(240, 240, image), Flow.from_values(flow, stride), cells])
    return frame, encode_frame([meta, cells]), image


def feed_all(assembler, datagrams, now=0.0, sender=("127.0.0.1", 5005)):
    out = []
    for d in datagrams:
        out += assembler.feed(d, now, sender)
    return out


# ---------------------------------------------------------------------------- the field and the code

def test_gf256_is_a_field():
    a = np.arange(256)
    assert np.array_equal(fec.MUL, fec.MUL.T)                                   # commutative
    assert np.all(fec.MUL[a[1:], fec.INV[a[1:]]] == 1)                         # every non-zero has an inverse
    x, y, z = RNG.integers(0, 256, (3, 2000))
    assert np.array_equal(fec.MUL[x, y ^ z], fec.MUL[x, y] ^ fec.MUL[x, z])     # distributive over XOR
    assert np.array_equal(fec.MUL[fec.MUL[x, y], z], fec.MUL[x, fec.MUL[y, z]])
    assert fec.mul(2, 0x80) == 0x1D                                             # x * x^7 = x^8 = 0x11D - 0x100


def test_every_erasure_pattern_up_to_m_is_repaired():
    for k, m in ((1, 1), (3, 2), (8, 4), (13, 3)):
        data = RNG.integers(0, 256, (k, 37), dtype=np.uint8)
        parity = fec.encode(data, m)
        shards = {i: data[i] for i in range(k)} | {k + j: parity[j] for j in range(m)}
        for lost in itertools.chain.from_iterable(itertools.combinations(range(k + m), e) for e in range(m + 1)):
            kept = {p: s for p, s in shards.items() if p not in lost}
            assert np.array_equal(fec.recover(k, m, kept), data), (k, m, lost)


def test_more_erasures_than_parity_is_an_error_not_garbage():
    data = RNG.integers(0, 256, (6, 10), dtype=np.uint8)
    parity = fec.encode(data, 2)
    kept = {0: data[0], 1: data[1], 2: data[2], 6: parity[0], 7: parity[1]}      # 5 of 8: one short
    with pytest.raises(ValueError, match="3 data shards missing"):
        fec.recover(6, 2, kept)


def test_parity_of_a_block_of_one_and_of_the_largest_block():
    one = RNG.integers(0, 256, (1, 20), dtype=np.uint8)
    assert np.array_equal(fec.recover(1, 1, {1: fec.encode(one, 1)[0]}), one)
    k = m = icd.FEC_MAX_BLOCK_DATA
    data = RNG.integers(0, 256, (k, 8), dtype=np.uint8)
    parity = fec.encode(data, m)
    kept = {k + j: parity[j] for j in range(m)}                                 # every data shard lost
    assert np.array_equal(fec.recover(k, m, kept), data)
    with pytest.raises(ValueError):
        fec.cauchy(1, k + 1)


# ---------------------------------------------------------------------------- the sender

def test_a_frame_becomes_head_data_parity_head():
    frame, head, _ = sample_frame()
    n_data, n_parity, blocks = frame_layout(len(frame), 20)
    assert (n_data, n_parity, blocks) == (52, 11, 1)                            # 72,161 bytes: 52 x 1,400 at most
    datagrams = frame_datagrams(9, frame, head, 20)
    assert len(datagrams) == n_data + n_parity + icd.UDP_HEAD_COPIES
    headers = [parse_header(d) for d in datagrams]
    assert [h.kind for h in headers] == [icd.UDP_KIND_HEAD] + [icd.UDP_KIND_FRAGMENT] * 63 + [icd.UDP_KIND_HEAD]
    assert [h.frag_index for h in headers[1:-1]] == list(range(63)) and headers[-1].frag_index == 1
    assert all(h.version == 2 and h.frame_id == 9 and h.frame_len == len(frame) and h.n_parity == 11
               and h.frame_crc32 == zlib.crc32(frame) for h in headers)
    assert max(map(len, datagrams)) == icd.UDP_V2_HEADER_SIZE + icd.UDP_MAX_PAYLOAD
    # the data shards are version 1's fragments, byte for byte, after their own header
    v1 = fragment_frame(9, frame)
    assert [d[icd.UDP_V2_HEADER_SIZE:] for d in datagrams[1:53]] == [d[icd.UDP_HEADER_SIZE:] for d in v1]
    assert decode_frame(datagrams[0][icd.UDP_V2_HEADER_SIZE:]).cells.axis_deg == 21.5
    # every datagram's CRC-32 covers its header and its payload
    for d in datagrams:
        assert zlib.crc32(d[30:], zlib.crc32(d[:26])) == int.from_bytes(d[26:30], "little")


def test_bandwidth_overhead_is_the_parity_and_the_heads():
    frame, head, _ = sample_frame()
    sent = sum(map(len, frame_datagrams(0, frame, head, 20)))
    plain = sum(map(len, fragment_frame(0, frame)))
    assert 1.20 < sent / plain < 1.225                       # 11/52 parity + 2 heads + 6 more header bytes each


def test_the_parity_share_of_section_8_4_counts_shards_and_bytes():
    """docs/icd.md 8.4: at fec 20 the parity of the raw frame is 21.2 % of its shards and 21.3 % of
    its bytes (a parity shard is a full 1,400 bytes, the last data shard is shorter)."""
    frame, head, _ = sample_frame()
    datagrams = frame_datagrams(0, frame, head, 20)
    headers = [parse_header(d) for d in datagrams]
    data = [d for d, h in zip(datagrams, headers) if h.kind == icd.UDP_KIND_FRAGMENT and h.frag_index < h.frag_count]
    parity = [d for d, h in zip(datagrams, headers) if h.kind == icd.UDP_KIND_FRAGMENT and h.frag_index >= h.frag_count]
    payload = lambda ds: sum(len(d) - icd.UDP_V2_HEADER_SIZE for d in ds)      # noqa: E731
    assert (len(frame), len(data), len(parity), len(data[-1]) - icd.UDP_V2_HEADER_SIZE) == (72161, 52, 11, 761)
    assert (payload(parity), sum(map(len, parity)), sum(map(len, data))) == (15400, 15730, 73721)
    shares = [f"{100 * len(parity) / len(data):.1f} %", f"{100 * payload(parity) / payload(data):.1f} %",
              f"{100 * sum(map(len, parity)) / sum(map(len, data)):.1f} %"]
    assert shares == ["21.2 %", "21.3 %", "21.3 %"]
    section = ICD_MD.read_text(encoding="utf-8").split("### 8.4 ")[1].split("\n### ")[0]
    flat = " ".join(section.split())
    assert ("11 shards for 52 data shards, 21.2 % of the shards" in flat
            and "15,400 parity bytes for the frame's 72,161, 21.3 %" in flat
            and "15,730 bytes of parity datagrams for 73,721 of data datagrams, 21.3 %" in flat)


def test_blocks_deal_the_shards_round_robin():
    n_data, n_parity, blocks = frame_layout(206 * 1400, 20)  # flow at stride 1: 206 data shards
    assert (n_data, n_parity, blocks) == (206, 42, 4)
    members = {}
    for shard in range(n_data + n_parity):
        b, pos = shard_block(shard, n_data, blocks)
        members.setdefault(b, []).append(pos)
    assert [sorted(p) for p in members.values()] == [list(range(len(p))) for p in members.values()]
    assert sorted(len(p) for p in members.values()) == [61, 61, 63, 63]    # 52 or 51 data + 11 or 10 parity


@pytest.mark.parametrize("bad", [-1, 101, 20.0, True])
def test_fec_out_of_range_is_refused(bad):
    with pytest.raises(ValueError, match="fec must be an integer"):
        frame_layout(1000, bad)


def test_the_fec_setting_on_the_control_channel():
    assert decode_command(b'{"cmd":"set","fec":35}') == SetStream(fec=35)
    assert encode_command(SetStream(fec=0)) == b'{"cmd":"set","fec":0}'
    for bad in (b'{"cmd":"set","fec":101}', b'{"cmd":"set","fec":2.5}', b'{"cmd":"set","fec":null}'):
        with pytest.raises(ControlError, match="fec"):
            decode_command(bad)


# ---------------------------------------------------------------------------- the receiver

def test_nothing_lost_delivers_the_frame_once_and_counts_the_rest_redundant():
    frame, head, _ = sample_frame()
    a = FrameAssembler()
    datagrams = frame_datagrams(3, frame, head, 20)
    out = feed_all(a, datagrams)
    assert len(out) == 1 and out[0].complete and encode_frame(out[0].sections()) == frame
    assert a.frames == 1 and a.recovered_fragments == 0
    assert a.redundant == 11 + 1                             # the parity after the data, the second head
    assert a.datagrams == a.fragments + a.heads + a.redundant
    assert a.overhead_percent == pytest.approx(100 * sum(map(len, datagrams[:1] + datagrams[53:])) /
                                               sum(map(len, datagrams[1:53])))


def test_lost_fragments_are_rebuilt_wherever_they_were():
    frame, head, _ = sample_frame()
    datagrams = frame_datagrams(3, frame, head, 20)
    # one block of 52 data and 11 parity shards: any 11 may be lost
    for lost in ([1], list(range(1, 12)), [52], list(range(43, 53)), [0, 53, 63], [2, 4, 6, 8, 10]):
        a = FrameAssembler()
        out = feed_all(a, [d for i, d in enumerate(datagrams) if i not in lost])
        assert [f.complete for f in out] == [True] and encode_frame(out[0].sections()) == frame, lost
        assert a.recovered_fragments == sum(1 <= i <= 52 for i in lost)


def test_a_corrupted_datagram_is_an_erasure_the_parity_repairs():
    frame, head, _ = sample_frame()
    datagrams = [bytearray(d) for d in frame_datagrams(3, frame, head, 20)]
    datagrams[5][700] ^= 0x10                                # payload
    datagrams[9][11] ^= 0x01                                 # header: frame_id
    a = FrameAssembler()
    out = feed_all(a, map(bytes, datagrams))
    assert len(out) == 1 and encode_frame(out[0].sections()) == frame
    assert a.datagram_crc_errors == 2 and a.recovered_fragments == 2


def test_a_frame_beyond_repair_still_delivers_its_cells_and_the_rows_that_came():
    frame, head, image = sample_frame()
    datagrams = frame_datagrams(3, frame, head, 0)           # no parity: one lost fragment is for good
    lost_shard = 10                                          # frame bytes 14,000..15,399: image rows 58..64
    a = FrameAssembler()
    out = feed_all(a, [d for d in datagrams if parse_header(d).frag_index != lost_shard
                       or parse_header(d).kind != icd.UDP_KIND_FRAGMENT])
    assert out == []                                         # waits: the frame may still complete
    out = a.expire(1.0)
    assert len(out) == 1 and a.timeouts == 1 and a.frames_partial == 1 and a.frames == 0
    f = out[0]
    assert not f.complete and f.cells.axis_deg == 21.5 and f.meta.seq == 7 and f.flow is not None
    start = 6 + 25 + 6                                       # META section, then the image's section header
    rows = np.arange(240)
    hit = ((start + rows * 240) // 1400 <= lost_shard) & ((start + rows * 240 + 239) // 1400 >= lost_shard)
    assert np.array_equal(f.image.missing_rows, hit) and 6 <= hit.sum() <= 8
    assert np.array_equal(f.image.pixels[~hit], image[~hit]) and not f.image.pixels[hit].any()


def test_a_newer_frame_gives_up_an_older_one_at_once_and_after_it_in_order():
    frame, head, _ = sample_frame()
    a = FrameAssembler()
    first = [d for d in frame_datagrams(3, frame, head, 0) if parse_header(d).frag_index != 5
             or parse_header(d).kind != icd.UDP_KIND_FRAGMENT]
    out = feed_all(a, first + frame_datagrams(4, frame, head, 0))
    assert [(f.frame_id, f.complete) for f in out] == [(3, False), (4, True)]
    assert a.superseded == 1 and a.lost_frames == 0        # no complete frame between 3 and 4 ... and 3 is older
    out = feed_all(a, frame_datagrams(6, frame, head, 0))
    assert a.lost_frames == 1                               # frame 5 never came: lost after error correction


def test_only_the_head_arrived():
    frame, head, _ = sample_frame()
    datagrams = frame_datagrams(3, frame, head, 20)
    a = FrameAssembler()
    assert feed_all(a, [datagrams[0], datagrams[-1]]) == []
    (f,) = a.expire(1.0)
    assert not f.complete and f.image is None and f.flow is None and f.cells.rate_dps == -60.25
    assert a.heads == 1 and a.redundant == 1


def test_a_jpeg_frame_beyond_repair_gives_its_cells_only():
    meta = Meta(1, 2, 1.0, 2.0, 240, 240, 1)
    cells = Cells((1.0,) * 13, (2.0,) * 10, 3.0, 4.0)
    frame = encode_frame([meta, ImageJpeg(bytes(RNG.integers(0, 256, 9000, dtype=np.uint8))), cells])
    datagrams = frame_datagrams(8, frame, encode_frame([meta, cells]), 0)
    a = FrameAssembler()
    feed_all(a, datagrams[:3] + datagrams[4:])
    (f,) = a.expire(1.0)
    assert f.image is None and f.cells == cells and f.meta.camera == 1


def test_version_1_and_version_2_in_one_stream():
    frame, head, _ = sample_frame()
    a = FrameAssembler()
    out = feed_all(a, fragment_frame(1, frame) + frame_datagrams(2, frame, head) + fragment_frame(3, frame))
    assert [f.frame_id for f in out] == [1, 2, 3] and all(encode_frame(f.sections()) == frame for f in out)


def test_parity_that_lies_about_the_frame_is_malformed_and_the_frame_goes_on():
    frame, head, _ = sample_frame()
    datagrams = frame_datagrams(3, frame, head, 20)
    from transports.udp_frames import FrameHeader
    forged = FrameHeader(icd.UDP_KIND_FRAGMENT, 52, 52, 3, len(frame), zlib.crc32(frame), 2, 0, 12, 1).pack(bytes(1400))
    a = FrameAssembler()
    out = feed_all(a, [forged] + datagrams[1:])                # the forgery's layout starts the frame ...
    # ... then every real datagram disagrees with it: the frame cannot complete, and nothing wrong is delivered
    assert all(encode_frame(f.sections()) == frame for f in out if f.complete)
    a = FrameAssembler()
    out = feed_all(a, datagrams[1:] + [forged])                 # after the real frame: a late lie
    assert len(out) == 1 and out[0].complete and a.malformed + a.stale_fragments + a.redundant >= 1


def test_the_recorder_writes_the_cells_of_an_incomplete_frame_and_never_its_partial_image():
    from groundstation import topics
    frame, head, _ = sample_frame()
    datagrams = frame_datagrams(3, frame, head, 0)
    a = FrameAssembler()
    feed_all(a, [d for d in datagrams if not (parse_header(d).kind == icd.UDP_KIND_FRAGMENT
                                               and parse_header(d).frag_index == 20)])
    (partial,) = a.expire(1.0)
    assert partial.image.missing_rows.any()
    written = {r.topic for r in topics.to_record(partial)}
    assert written == {topics.camera_topic(0, "flow"), topics.camera_topic(0, "cells")}
    (whole,) = feed_all(FrameAssembler(), datagrams)
    assert {r.topic for r in topics.to_record(whole)} == written | {topics.camera_topic(0, "image"),
                                                                    topics.annotations_topic(0)}


def test_giving_up_a_forged_four_mebibyte_frame_allocates_only_what_it_delivers():
    import tracemalloc
    from transports.udp_frames import FrameHeader
    n = icd.MAX_FRAME_LEN
    n_data = -(-n // 1400)
    blocks = -(-n_data // icd.FEC_MAX_BLOCK_DATA)

    def give_up(payload):
        forged = [FrameHeader(icd.UDP_KIND_FRAGMENT, s, n_data, 77, n, 0, 2, 0, 0, blocks).pack(payload)
                  for s in (0, 1)]                                             # two shards of 2,996 came
        a = FrameAssembler()
        tracemalloc.start()
        feed_all(a, forged)
        out = a.expire(1.0)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        return out, peak

    # a META and nothing else it can read: a few kilobytes, not a 4 MiB frame buffer
    (f,), peak = give_up(encode_frame([Meta(1, 2, 1.0, 2.0, 2000, 2000, 0)]).ljust(1400, b"\xff"))
    assert not f.complete and f.meta.width == 2000 and f.image is None and peak < 200_000
    # ... and a forged image section of 4 MB: the image it delivers (one row came) and no more
    meta = encode_frame([Meta(1, 2, 1.0, 2.0, 2000, 2000, 0)])
    payload = (meta + bytes([icd.SECTION_IMAGE_RAW, 0]) + (2000 * 2000).to_bytes(4, "little")).ljust(1400, b"\x01")
    (f,), peak = give_up(payload)
    assert f.image.missing_rows.sum() == 1999 and peak < 3 * 2000 * 2000
