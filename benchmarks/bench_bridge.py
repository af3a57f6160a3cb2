"""Benchmark: `groundstation bridge --simulate` served to a Foxglove WebSocket client.

Runs the bridge on the simulated sensor (one camera: 350 CELLS/s, 30 raw frames/s with flow) in
its own process, connects a client written from the protocol (tests/foxglove_client.py,
subprotocol foxglove.sdk.v1) and measures over a window after a warm-up:
  - what the client receives per topic (messages/s, kB/s), and /sim/truth, one message per frame
    the simulated sensor made, as the reference of what there was to send;
  - the CPU of the station's process (the bridge; not the simulated sensor's child processes),
    from /proc/PID/stat, with the client subscribed to every topic and, in a second run, to none
    (the cost of the receive path alone: with nobody subscribed nothing is encoded).

Then the same at the issue's rate whatever this machine's simulated sensor can make: a child
process publishes 350 CELLS records/s and 30 frames/s (a real simulated frame: raw image, flow at
stride 4, cells) into a hub served by the bridge, paced by the wall clock, and its CPU is measured
the same two ways.

    python benchmarks/bench_bridge.py [--seconds 10] [--warmup 5]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from foxglove_client import FoxgloveClient  # noqa: E402

TICKS = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """utime + stime of the process itself (its threads; not its children), seconds."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def run(subscribe_all: bool, seconds: float, warmup: float, extra: list[str]) -> dict:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "bridge", "--simulate", "--foxglove",
                             f"127.0.0.1:{port}", "--duration", str(seconds + warmup + 60), *extra],
                            cwd=ROOT, stderr=subprocess.DEVNULL)
    try:
        client = None
        deadline = time.monotonic() + 60
        while client is None and time.monotonic() < deadline:
            try:
                client = FoxgloveClient(f"ws://127.0.0.1:{port}", keep=0,
                                        want=(lambda t: True) if subscribe_all else (lambda t: t == "/sim/truth"))
            except OSError:
                time.sleep(0.2)
        if client is None:
            raise SystemExit("the bridge never listened")
        with client:
            time.sleep(warmup)
            client.reset_counts()
            c0, t0 = cpu_s(proc.pid), time.monotonic()
            time.sleep(seconds)
            c1, t1 = cpu_s(proc.pid), time.monotonic()
            got = {t: (d.count / (t1 - t0), d.bytes / (t1 - t0) / 1e3) for t, d in client.data.items()}
        return {"cpu_percent": 100 * (c1 - c0) / (t1 - t0), "topics": got}
    finally:
        proc.terminate()
        proc.wait(30)


def serve_synthetic(port: int, seconds: float) -> None:
    """The child of the paced run: a hub and a bridge on `port`, fed 350 records/s and 30 frames/s."""
    import numpy as np

    from groundstation import topics
    from groundstation.bridge import FoxgloveBridge
    from groundstation.streams.hub import DataHub
    from sensor_core.simulator import ConstantRotation, SimulatedSensor
    from transports import icd
    from transports.codecs import Cells, CellsRecord, Flow, Frame, ImageRaw, Meta

    sensor = SimulatedSensor("B", ConstantRotation(20.0, 60.0))
    for _ in range(60):
        result, _ = sensor.step()
    flow = Flow.from_values(result.flow[:, ::4, ::4], 4)
    image = ImageRaw(240, 240, np.ascontiguousarray(sensor.last_frame))
    cells = Cells(tuple(float(v) for v in result.dendrites), tuple(float(v) for v in result.axon), 20.0, 60.0)
    hub = DataHub()
    bridge = FoxgloveBridge(hub, port=port)
    t0 = time.monotonic()
    k = 0
    while time.monotonic() - t0 < seconds:
        due = t0 + k / 350.0
        if due > time.monotonic():
            time.sleep(due - time.monotonic())
        hub.publish(topics.SERIAL_CELLS, CellsRecord(k, k * 2857, 0, 3, cells.dendrites, cells.axon, 20.0, 60.0))
        if k % 12 == 0:                                     # 350 / 12 = 29.2 frames/s
            hub.publish(topics.camera_topic(0, "image"),
                        Frame(k // 12, Meta(k, k * 2857, 1.0, 2000.0, 240, 240, 0), image, flow, cells))
        k += 1
    bridge.stop()


def run_synthetic(subscribe_all: bool, seconds: float, warmup: float) -> dict:
    port = free_port()
    proc = subprocess.Popen([sys.executable, str(Path(__file__).resolve()), "--serve-synthetic", str(port),
                             "--seconds", str(seconds + warmup + 30)], cwd=ROOT)
    try:
        client = None
        deadline = time.monotonic() + 60
        while client is None and time.monotonic() < deadline:
            try:
                client = FoxgloveClient(f"ws://127.0.0.1:{port}", keep=0,
                                        want=(lambda t: True) if subscribe_all else (lambda t: False))
            except OSError:
                time.sleep(0.2)
        if client is None:
            raise SystemExit("the synthetic bridge never listened")
        with client:
            time.sleep(warmup)
            client.reset_counts()
            c0, t0 = cpu_s(proc.pid), time.monotonic()
            time.sleep(seconds)
            c1, t1 = cpu_s(proc.pid), time.monotonic()
            got = {t: (d.count / (t1 - t0), d.bytes / (t1 - t0) / 1e3) for t, d in client.data.items()}
        return {"cpu_percent": 100 * (c1 - c0) / (t1 - t0), "topics": got}
    finally:
        proc.terminate()
        proc.wait(30)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--warmup", type=float, default=5.0)
    ap.add_argument("--scene", default="B")
    ap.add_argument("--serve-synthetic", type=int, metavar="PORT", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.serve_synthetic is not None:
        serve_synthetic(args.serve_synthetic, args.seconds)
        return 0
    extra = ["--scene", args.scene]
    print(f"groundstation bridge --simulate --scene {args.scene}: {args.seconds:g} s after {args.warmup:g} s of "
          f"warm-up; {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} at the start")
    full = run(True, args.seconds, args.warmup, extra)
    print("\nclient subscribed to every topic:")
    print(f"  {'topic':28} {'messages/s':>10} {'kB/s':>9}")
    for topic, (rate, kbs) in sorted(full["topics"].items()):
        print(f"  {topic:28} {rate:10.1f} {kbs:9.1f}")
    none = run(False, args.seconds, args.warmup, extra)
    made = none["topics"].get("/sim/truth", (0.0, 0.0))[0]
    print(f"\nthe station's process (receive path + bridge), CPU of one core:")
    print(f"  every topic subscribed: {full['cpu_percent']:5.1f} %   "
          f"(sensor frames made: {full['topics'].get('/sim/truth', (0, 0))[0]:.0f}/s)")
    print(f"  only /sim/truth:        {none['cpu_percent']:5.1f} %   (sensor frames made: {made:.0f}/s)")
    print(f"  serving everything costs {full['cpu_percent'] - none['cpu_percent']:.1f} % of a core")

    full = run_synthetic(True, args.seconds, args.warmup)
    none = run_synthetic(False, args.seconds, args.warmup)
    print("\npaced at the issue's rate (a hub fed 350 records/s + 29 frames/s in a child, no links):")
    for topic in ("/serial/cells", "/camera/0/image", "/camera/0/annotations"):
        rate, kbs = full["topics"].get(topic, (0.0, 0.0))
        print(f"  {topic:28} {rate:10.1f} {kbs:9.1f}")
    print(f"  the child's CPU, every topic subscribed: {full['cpu_percent']:5.1f} % of a core; "
          f"nobody subscribed: {none['cpu_percent']:5.1f} %; the bridge's serving: "
          f"{full['cpu_percent'] - none['cpu_percent']:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
