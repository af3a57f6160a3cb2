#!/usr/bin/env python3
"""Recording throughput: the stand-in in its own process streams 350 Hz CELLS (per camera, and the
fused ESTIMATE) over a pty and UDP frames (raw image + flow at stride 4 + cells, per camera) at 12,
50 and 350 frames/s; this process receives them with the live links into a DataHub whose sink is the
recorder, writing everything to MCAP (zstd). Prints, per stream rate, the records/s of each camera,
estimates/s and frames/s of each camera written, drops, MB/s on disk and this process's CPU (links +
hub + recorder).

    python benchmarks/bench_record.py [--seconds 8] [--rates 12,50,350] [--cameras 1|2]
"""

from __future__ import annotations

import argparse
import resource
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from collections import Counter

from groundstation import topics
from groundstation.recording.recorder import Recorder
from groundstation.streams.hub import DataHub
from groundstation.streams.live import LiveConfig, LiveSource


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run(rate: float, seconds: float, tmp: Path, cameras: int = 1) -> dict:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    standin = subprocess.Popen([sys.executable, "-m", "transports.standin.cli", "--serial", "pty", "--quiet",
                                "--control-port", "0", "--udp-target", f"127.0.0.1:{port}", "--stream-fps", str(rate),
                                "--scene", "B", "--cameras", str(cameras)], stdout=subprocess.PIPE, text=True)
    try:
        pty = standin.stdout.readline().strip().split(": ", 1)[1]
        hub = DataHub()
        source = LiveSource(hub, LiveConfig.of(f"udp:127.0.0.1:{port}", f"serial:{pty}")).start()
        time.sleep(1.0)                                    # let the stand-in reach its pace
        path = tmp / f"bench-{rate:g}.mcap"
        recorder = Recorder(path, hub)
        counts: Counter = Counter()             # what the recorder was offered: (topic, camera)

        def count(topic, message, t_rx):
            counts[topic, getattr(message, "camera", None) if topic == topics.SERIAL_CELLS else None] += 1

        hub.add_sink(count)
        c0, t0 = cpu_s(), time.perf_counter()
        time.sleep(seconds)                        # a benchmark's fixed span: rates are counted over it
        hub.remove_sink(count)
        error = recorder.stop()
        wall, cpu = time.perf_counter() - t0, cpu_s() - c0
        source.stop()
    finally:
        standin.terminate()
        standin.wait(10)
    return {"rate": rate, "records_per_s": [counts[topics.SERIAL_CELLS, c] / wall for c in range(cameras)],
            "estimates_per_s": counts[topics.SERIAL_ESTIMATE, None] / wall,
            "frames_per_s": [counts[topics.camera_topic(c, "image"), None] / wall for c in range(cameras)],
            "written_records": recorder.records, "written_frames": recorder.frames,
            "dropped": recorder.dropped, "mb_per_s": path.stat().st_size / 1e6 / wall, "cpu": cpu / wall,
            "error": error}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--rates", default="12,50,350")
    ap.add_argument("--cameras", type=int, choices=(1, 2), default=1)
    args = ap.parse_args(argv)
    try:
        rates = [float(r) for r in args.rates.split(",")]
    except ValueError:
        print("bench_record: --rates must be numbers separated by commas", file=sys.stderr)
        return 2
    print(f"recording {args.seconds:.0f} s per stream rate, {args.cameras} camera(s), stand-in in another process, "
          f"zstd chunks every 0.5 s:")
    with tempfile.TemporaryDirectory() as tmp:
        for rate in rates:
            r = run(rate, args.seconds, Path(tmp), args.cameras)
            records = " + ".join(f"{v:.0f}" for v in r["records_per_s"])
            frames = " + ".join(f"{v:.1f}" for v in r["frames_per_s"])
            print(f"  UDP {rate:5.0f} frames/s per camera: {records} records/s, {r['estimates_per_s']:.0f} estimates/s, "
                  f"{frames} frames/s; dropped {r['dropped']}, {r['mb_per_s']:6.2f} MB/s, "
                  f"CPU {100 * r['cpu']:4.0f} % of a core" + (f", error: {r['error']}" if r["error"] else ""), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
