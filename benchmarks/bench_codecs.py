"""Benchmark: the wire codecs in-process, one core (no sockets).

Run:  python benchmarks/bench_codecs.py [--records 200000] [--chunk 4096] [--frames 500] [--can 50000]

Prints plain lines, e.g. ``serial decode: 180000 records/s``:
- serial decode: a long byte stream of CELLS v2 records with the ten gradient sums (what the ARM
  sends, 92 bytes each) fed to SerialDecoder in chunks of --chunk bytes (the sensor sends 350
  records/s per camera);
- udp reassembly: full frames (240x240 raw image, full-resolution 240x240 flow at stride 1, cells;
  about 290 kB and 206 fragments each) fed datagram by datagram to FrameAssembler, decode included;
- can: camera frames of 10 CAN frames (ICD v2: the sums, then the cells) and of 7 (version 1, cells
  only), encode plus CanDecoder reassembly;
- station stages per record: the hub's sensor-time stamp of a serial record (transports.sensor_time,
  u32 t_us unwrapped) and its check of a CAN set against the serial record of the same frame
  (groundstation.streams.buscheck), with the share of a core they take at the sensor's rates.
"""

from __future__ import annotations

import argparse
import math
import random
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from transports import icd  # noqa: E402
from transports.codecs import (CanCellFrame, CanDecoder, Cells, CellsRecord, Flow, ImageRaw, Meta,  # noqa: E402
    SerialDecoder, encode_cells, encode_frame)
from transports.udp_frames import FrameAssembler, fragment_frame  # noqa: E402

SENSOR_SIZE = 240       # image and flow side, pixels (docs/conventions.md section 3)
SENSOR_FPS = 350.0


def bench_serial(n_records: int, chunk: int) -> None:
    rng = random.Random(0)
    flags = icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID
    distinct = [encode_cells(CellsRecord(
        seq, int(seq * 1e6 / SENSOR_FPS), 0, flags,
        tuple(rng.gauss(0, 200) for _ in range(icd.N_DENDRITES)),
        tuple(rng.gauss(0, 200) for _ in range(icd.N_AXON)), rng.uniform(-60, 60), rng.uniform(-300, 300),
        tuple(rng.gauss(0, 1e5) for _ in range(icd.SERIAL_N_EXTRA))))
        for seq in range(min(n_records, 5000))]
    stream = b"".join(distinct[i % len(distinct)] for i in range(n_records))
    decoder = SerialDecoder()
    decoded = 0
    t0 = time.perf_counter()
    for i in range(0, len(stream), chunk):
        decoded += len(decoder.feed(stream[i:i + chunk]))
    elapsed = time.perf_counter() - t0
    assert decoded == n_records, (decoded, decoder.counters())
    print(f"serial decode: {decoded / elapsed:.0f} records/s "
          f"({len(stream) / elapsed / 1e6:.1f} MB/s, {elapsed / decoded * 1e6:.2f} us/record of {len(distinct[0])} bytes, "
          f"chunks of {chunk} bytes, {decoder.crc_errors + decoder.malformed} errors)")
    t0 = time.perf_counter()
    for _ in range(2000):
        encode_cells(CellsRecord(1, 2, 0, flags, (1.5,) * icd.N_DENDRITES, (2.5,) * icd.N_AXON, 10.0, 20.0,
                                 (3.5,) * icd.SERIAL_N_EXTRA))
    print(f"serial encode: {2000 / (time.perf_counter() - t0):.0f} records/s")


def full_frame(frame_id: int, rng: np.random.Generator) -> bytes:
    image = rng.integers(0, 256, (SENSOR_SIZE, SENSOR_SIZE), dtype=np.uint8)
    flow = rng.normal(0, 2, (2, SENSOR_SIZE, SENSOR_SIZE)).astype(np.float32)
    return encode_frame([
        Meta(frame_id, frame_id * 2857, 1.0, 1000.0, SENSOR_SIZE, SENSOR_SIZE, 0),
        ImageRaw(SENSOR_SIZE, SENSOR_SIZE, image), Flow.from_values(flow, 1),
        Cells(tuple(range(icd.N_DENDRITES)), tuple(range(icd.N_AXON)), 12.5, math.nan)])


def bench_udp(n_frames: int) -> None:
    rng = np.random.default_rng(0)
    templates = [full_frame(i, rng) for i in range(4)]
    t0 = time.perf_counter()
    datagrams = [fragment_frame(fid, templates[fid % len(templates)]) for fid in range(n_frames)]
    fragment_s = time.perf_counter() - t0
    assembler = FrameAssembler()
    delivered = 0
    t0 = time.perf_counter()
    for fid, frame_datagrams in enumerate(datagrams):
        now = fid / 12.0
        for datagram in frame_datagrams:
            delivered += len(assembler.feed(datagram, now))
    elapsed = time.perf_counter() - t0
    assert delivered == n_frames, assembler.counters()
    per_frame = len(templates[0])
    print(f"udp reassembly: {delivered / elapsed:.0f} frames/s "
          f"({per_frame / 1e3:.0f} kB, {len(datagrams[0])} fragments per frame, "
          f"{delivered * per_frame / elapsed / 1e6:.0f} MB/s, decode included)")
    print(f"udp fragment: {n_frames / fragment_s:.0f} frames/s")


def bench_can(n_frames: int) -> None:
    rng = random.Random(0)
    values = [tuple(rng.gauss(0, 300) for _ in range(icd.N_DENDRITES)) for _ in range(64)]
    sums = [tuple(rng.gauss(0, 1e5) for _ in range(icd.N_SUMS)) for _ in range(64)]
    for label, per_set, with_sums in (("v2, cells and sums", icd.CAN_FRAMES_PER_CAMERA_FRAME_V2, True),
                                      ("v1, cells only", icd.CAN_FRAMES_PER_CAMERA_FRAME, False)):
        decoder = CanDecoder()
        delivered = 0
        t0 = time.perf_counter()
        for seq in range(n_frames):
            frame = CanCellFrame(seq & 1, seq, values[seq % 64], sums[seq % 64] if with_sums else None)
            for arbitration_id, data in frame.encode():
                delivered += len(decoder.feed(arbitration_id, data, 0.0))
        elapsed = time.perf_counter() - t0
        assert delivered == n_frames and decoder.sums_lost == 0, decoder.counters()
        print(f"can encode+decode ({label}): {n_frames * per_set / elapsed:.0f} CAN frames/s "
              f"({n_frames / elapsed:.0f} camera frames/s, {per_set} CAN frames each)")


def bench_station_stages(n: int) -> None:
    from groundstation.streams.buscheck import BusCheck
    from transports.sensor_time import SensorClocks
    rng = random.Random(0)
    dendrites = [tuple(rng.gauss(0, 4e4) for _ in range(icd.N_DENDRITES)) for _ in range(64)]
    records = [CellsRecord(k, (icd.SEQ_MODULUS - 1_000_000 + k * 2857) % icd.SEQ_MODULUS, 0, 3, dendrites[k % 64],
                           (0.0,) * icd.N_AXON, 1.0, 2.0) for k in range(n)]     # across a wrap of t_us
    clocks = SensorClocks()
    t0 = time.perf_counter()
    for k, r in enumerate(records):
        clocks.stamp(r, k / SENSOR_FPS)
    stamp_us = (time.perf_counter() - t0) / n * 1e6
    check = BusCheck()
    t0 = time.perf_counter()
    for k in range(n):
        check.can(0, k, dendrites[k % 64], k / SENSOR_FPS)
        check.serial(0, k, dendrites[k % 64], k / SENSOR_FPS)
    pair_us = (time.perf_counter() - t0) / n * 1e6
    assert check.summary(0, n / SENSOR_FPS).disagreed_total == 0
    # per camera at 350 Hz: CELLS, and ESTIMATE (stamped too); one CAN set and one CELLS per frame
    print(f"sensor-time stamp: {stamp_us:.1f} us a record ({2 * SENSOR_FPS * stamp_us / 1e4:.2f} % of a core "
          f"at 350 CELLS + 350 ESTIMATE/s)")
    print(f"bus check: {pair_us:.1f} us a frame (CAN set + CELLS; {SENSOR_FPS * pair_us / 1e4:.2f} % of a core "
          f"per camera at 350 frames/s)")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=200_000, help="serial CELLS records to decode")
    parser.add_argument("--chunk", type=int, default=4096, help="serial read size, bytes")
    parser.add_argument("--frames", type=int, default=500, help="full UDP frames to reassemble")
    parser.add_argument("--can", type=int, default=50_000, help="camera frames over CAN")
    args = parser.parse_args(argv)
    if min(args.records, args.chunk, args.frames, args.can) < 1:
        parser.error("every count must be at least 1")
    bench_serial(args.records, args.chunk)
    bench_udp(args.frames)
    bench_can(args.can)
    bench_station_stages(min(args.records, 50_000))
    return 0


if __name__ == "__main__":
    sys.exit(main())
