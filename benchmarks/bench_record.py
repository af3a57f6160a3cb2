#!/usr/bin/env python3
"""Recording throughput: the stand-in in its own process streams 350 Hz CELLS over a pty and UDP
frames (raw image + flow at stride 4 + cells) at 12, 50 and 350 frames/s; this process receives
them with the live links and records everything to MCAP (zstd). Prints, per stream rate, records/s
and frames/s written, drops, MB/s on disk and this process's CPU (links + recorder).

    python benchmarks/bench_record.py [--seconds 8] [--rates 12,50,350]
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

from groundstation.streams.hub import DataHub
from groundstation.recording.recorder import Recorder
from groundstation.streams.live import LiveConfig, LiveSource


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def run(rate: float, seconds: float, tmp: Path) -> dict:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    standin = subprocess.Popen([sys.executable, "-m", "transports.standin.cli", "--serial", "pty", "--quiet",
                                "--control-port", "0", "--udp-target", f"127.0.0.1:{port}", "--stream-fps", str(rate),
                                "--scene", "B"], stdout=subprocess.PIPE, text=True)
    try:
        pty = standin.stdout.readline().strip().split(": ", 1)[1]
        hub = DataHub()
        source = LiveSource(hub, LiveConfig(udp=("127.0.0.1", port), serial=pty)).start()
        time.sleep(1.0)                                    # let the stand-in reach its pace
        path = tmp / f"bench-{rate:g}.mcap"
        recorder = Recorder(path, hub)
        c0, t0 = cpu_s(), time.perf_counter()
        time.sleep(seconds)
        error = recorder.stop()
        wall, cpu = time.perf_counter() - t0, cpu_s() - c0
        source.stop()
    finally:
        standin.terminate()
        standin.wait(10)
    return {"rate": rate, "records_per_s": recorder.records / wall, "frames_per_s": recorder.frames / wall,
            "dropped": recorder.dropped, "mb_per_s": path.stat().st_size / 1e6 / wall, "cpu": cpu / wall,
            "error": error}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--rates", default="12,50,350")
    args = ap.parse_args(argv)
    try:
        rates = [float(r) for r in args.rates.split(",")]
    except ValueError:
        print("bench_record: --rates must be numbers separated by commas", file=sys.stderr)
        return 2
    print(f"recording {args.seconds:.0f} s per stream rate, stand-in in another process, zstd chunks every 0.5 s:")
    with tempfile.TemporaryDirectory() as tmp:
        for rate in rates:
            r = run(rate, args.seconds, Path(tmp))
            print(f"  UDP {rate:5.0f} frames/s: wrote {r['records_per_s']:5.0f} records/s + {r['frames_per_s']:6.1f} frames/s, "
                  f"dropped {r['dropped']}, {r['mb_per_s']:6.2f} MB/s, CPU {100 * r['cpu']:4.0f} % of a core"
                  + (f", error: {r['error']}" if r["error"] else ""), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
