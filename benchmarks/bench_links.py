#!/usr/bin/env python3
"""Links on loopback and the stand-in's own cost.

    python benchmarks/bench_links.py [--seconds 3] [--rates 12,50,100,200,350,500,700]

1. UDP: a sender thread streams full frames (240x240 raw image + full-resolution flow at stride 1
   + cells, ~290 kB, ~206 datagrams each) at each rate to a UdpReceiver on 127.0.0.1; prints
   frames/s received and lost, and the highest rate with zero loss.
2. Serial: CELLS records written to a pty at full speed, read by a SerialReader: records/s.
3. The stand-in at 350 frames/s (sensor-standin --serial pty, UDP at 12 frames/s to a receiver in
   this process): CPU of the stand-in process as % of one core, late frames and pacing jitter.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import time

import numpy as np

from transports.codecs import Cells, CellsRecord, Flow, ImageRaw, Meta, encode_cells, encode_frame
from transports.udp_frames import fragment_frame
from transports.links import SerialReader, UdpReceiver


def full_frame(seq: int) -> bytes:
    rng = np.random.default_rng(seq)
    image = rng.integers(0, 256, (240, 240), dtype=np.uint8)
    flow = rng.standard_normal((2, 240, 240)).astype(np.float32)
    return encode_frame([Meta(seq, seq * 2857, 1.0, 2850.0, 240, 240, 0), ImageRaw(240, 240, image),
                         Flow.from_values(flow, 1), Cells(tuple([1.0] * 13), tuple([0.5] * 10), 3.0, 40.0)])


def udp_rate(rate: float, seconds: float) -> tuple[float, int, int]:
    import socket
    udp = UdpReceiver(("127.0.0.1", 0))
    got = [0]
    udp.subscribe(lambda m: got.__setitem__(0, got[0] + 1))
    udp.start()
    frame = full_frame(1)
    n = int(rate * seconds)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 8 * 1024 * 1024)
    t0 = time.perf_counter()
    for k in range(n):
        for d in fragment_frame(k, frame):
            sock.sendto(d, udp.address)
        due = t0 + (k + 1) / rate
        pause = due - time.perf_counter()
        if pause > 0:
            time.sleep(pause)
    elapsed = time.perf_counter() - t0
    time.sleep(0.7)
    udp.stop()
    sock.close()
    return n / elapsed, got[0], n


def serial_rate(n: int) -> float:
    m, s = os.openpty()
    import tty
    tty.setraw(s)
    tty.setraw(m)
    reader = SerialReader(os.ttyname(s))
    got = []
    reader.subscribe(lambda r: got.append(1))
    reader.start()
    time.sleep(0.3)
    packet = encode_cells(CellsRecord(0, 0, 0, 3, tuple([1.5] * 13), tuple([0.5] * 10), 10.0, 50.0))
    t0 = time.perf_counter()
    chunk = packet * 64
    for _ in range(n // 64):
        os.write(m, chunk)
    while len(got) < (n // 64) * 64 and time.perf_counter() - t0 < 30:
        time.sleep(0.01)
    elapsed = time.perf_counter() - t0
    reader.stop()
    os.close(m)
    os.close(s)
    return len(got) / elapsed


def standin_cpu(seconds: float) -> None:
    udp = UdpReceiver(("127.0.0.1", 0))
    udp.start()
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-m", "transports.standin.cli", "--duration", str(seconds), "--quiet",
                          "--serial", "pty", "--control-port", "0", "--udp-target", f"127.0.0.1:{udp.address[1]}"],
                         capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    udp.stop()
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    last = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else out.stderr.strip()
    print(f"stand-in at 350 frames/s for {seconds:.0f} s: {100 * cpu / wall:.0f} % of one core "
          f"(start-up included); {last}; UDP frames received {udp.stats.snapshot().messages}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--rates", default="12,50,100,200,350,500,700")
    args = ap.parse_args(argv)
    try:
        rates = [float(r) for r in args.rates.split(",")]
    except ValueError:
        print("bench_links: --rates must be numbers separated by commas", file=sys.stderr)
        return 2
    best = 0.0
    print(f"UDP loopback, full frames ({len(full_frame(1))} bytes, {len(fragment_frame(0, full_frame(1)))} datagrams):")
    for rate in rates:
        sent_rate, got, n = udp_rate(rate, args.seconds)
        lost = n - got
        print(f"  target {rate:5.0f} frames/s: sent {sent_rate:6.1f}/s, received {got}/{n}, lost {lost}")
        if lost == 0 and sent_rate >= 0.95 * rate:
            best = max(best, rate)
    print(f"  highest rate with zero loss: {best:.0f} frames/s")
    print(f"serial (pty): {serial_rate(50_000):.0f} CELLS records/s read and decoded")
    standin_cpu(max(args.seconds * 3, 10.0))
    return 0


if __name__ == "__main__":
    sys.exit(main())
