#!/usr/bin/env python3
"""The monitor under load, as an operator runs it: the stand-in in its own process (as the real
sensor is) streams 350 Hz CELLS over a pty and 30 full frames/s over loopback UDP; the monitor
(offscreen) ingests both and redraws from its 60 Hz timer. Prints redraws/s, receive-to-paint
latency, GUI-thread CPU and dropped display frames, from the monitor's own --stats.

    python benchmarks/bench_gui.py [--seconds 10] [--stream-fps 30]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--stream-fps", type=float, default=30.0)
    args = ap.parse_args(argv)
    port = free_udp_port()
    standin = subprocess.Popen([sys.executable, "-m", "transports.standin.cli", "--serial", "pty", "--quiet",
                                "--control-port", "0", "--udp-target", f"127.0.0.1:{port}",
                                "--stream-fps", str(args.stream_fps), "--profile", "steps", "--scene", "A"],
                               stdout=subprocess.PIPE, text=True)
    try:
        line = standin.stdout.readline().strip()
        if not line.startswith("serial: "):
            print(f"bench_gui: the stand-in did not start ({line!r})", file=sys.stderr)
            return 1
        pty = line.split(": ", 1)[1]
        with tempfile.TemporaryDirectory() as tmp:
            stats_path = os.path.join(tmp, "stats.json")
            env = {**os.environ, "QT_QPA_PLATFORM": "offscreen"}
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "groundstation.cli", "--udp", f"127.0.0.1:{port}", "--serial", pty,
                            "--quit-after", str(args.seconds), "--stats", stats_path], env=env, check=True)
            wall = time.perf_counter() - t0
            stats = json.load(open(stats_path))
    finally:
        standin.terminate()
        standin.wait(10)
    links = stats["links"]
    print(f"monitor offscreen, 1280x800, {args.seconds:.0f} s, stand-in in another process "
          f"(350 Hz CELLS on a pty, {args.stream_fps:.0f} UDP frames/s), process ran {wall:.1f} s:")
    print(f"  redraws: {stats['redraw_fps']:.1f}/s (goal >= 50), mean redraw {stats['redraw_ms_mean']:.2f} ms")
    print(f"  serial {links['serial']['messages_per_s']:.0f} records/s, UDP {links['udp']['messages_per_s']:.1f} messages/s "
          f"(frames + 1 status/s), frames shown {stats['frames_shown']}, dropped display frames "
          f"{stats['dropped_display_frames']}")
    print(f"  latency receive -> paint: median {stats['latency_ms']['median']:.1f} ms, p95 {stats['latency_ms']['p95']:.1f} ms "
          f"(goal median <= 30); UDP frames median {stats['latency_ms']['frame_median']:.1f} ms")
    print(f"  GUI thread CPU: {100 * stats['gui_thread_cpu_fraction']:.0f} % of one core (goal <= 50 %)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
