#!/usr/bin/env python3
"""The history's memory in a long two-camera session: the station's hub fed, as fast as it takes
them, with what two cameras send in `--minutes` minutes at 350 Hz (each camera's CELLS and the
fused ESTIMATE, through the hub's processors: the station's recomputed estimates and the sensor-time
stamps, as live), the resident memory sampled every sensor minute. The rings fill over their first
12.5 minutes (2^18 rows at 350 Hz) and the memory is flat from then on; it prints the curve and what
each topic's rings hold, and the history per camera.

    python benchmarks/bench_memory.py [--minutes 20] [--cameras 2]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation import topics  # noqa: E402
from groundstation.streams.hub import SERIES_CAPACITY, DataHub  # noqa: E402
from transports import icd  # noqa: E402
from transports.codecs import CellsRecord, EstimateRecord  # noqa: E402

RATE_HZ = 350.0


def resident_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return math.nan


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--cameras", type=int, choices=(1, 2), default=2)
    args = ap.parse_args(argv)
    if args.minutes <= 0:
        print("bench_memory: --minutes must be positive", file=sys.stderr)
        return 2
    hub = DataHub()
    base = resident_mb()
    azimuths = [(-83.25 + 18.5 * i) for i in range(icd.N_AXON)]
    n = int(args.minutes * 60 * RATE_HZ)
    t0 = time.monotonic() - n / RATE_HZ
    valid = icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID
    samples, started = [], time.perf_counter()
    per_minute = int(60 * RATE_HZ)
    for k in range(n):
        t_rx, t_us = t0 + k / RATE_HZ, (k * 1_000_000 // 350) & 0xFFFFFFFF
        amplitude = 60000.0 * (1.0 + 0.2 * math.sin(k / 700.0))
        for camera in range(args.cameras):
            axon = tuple(amplitude * math.sin(math.radians(a + 180.0 * camera)) for a in azimuths)
            hub.publish(topics.SERIAL_CELLS, CellsRecord(k, t_us, camera, valid, axon + (20000.0, 0.0, -20000.0),
                                                        axon, 0.0, 100.0), t_rx)
        if args.cameras > 1:
            hub.publish(topics.SERIAL_ESTIMATE, EstimateRecord(k, t_us, valid, 3, 2, 0.0, 100.0), t_rx)
        if k % per_minute == 0:
            samples.append((k / RATE_HZ / 60.0, resident_mb() - base))
    samples.append((n / RATE_HZ / 60.0, resident_mb() - base))
    print(f"the hub fed {args.minutes:g} minutes of {args.cameras} camera(s) at {RATE_HZ:.0f} Hz "
          f"({n:,} frames in {time.perf_counter() - started:.0f} s); resident memory above the start:")
    full_min = SERIES_CAPACITY / RATE_HZ / 60.0
    for minutes, mb in samples:
        print(f"  {minutes:5.1f} min  +{mb:6.1f} MB{'   (rings full)' if abs(minutes - full_min) < 0.5 else ''}")
    after = [mb for minutes, mb in samples if minutes >= full_min + 0.5]
    if after:
        print(f"after the rings filled ({full_min:.1f} min): {after[-1] - after[0]:+.1f} MB over "
              f"{samples[-1][0] - (full_min + 0.5):.1f} min")
    print("the rings, full:")
    total = 0
    for topic in hub.topics():
        rings = getattr(hub._streams[topic], "rings", None) or {}
        size = sum(r._data.nbytes for r in rings.values())
        if size:
            total += size
            print(f"  {topic:20s} {len(rings)} ring(s) {size / 1e6:6.1f} MB ({size / 1e6 / len(rings):.1f} MB each)")
    print(f"  together {total / 1e6:.1f} MB")
    return 0


if __name__ == "__main__":
    sys.exit(main())
