"""Benchmark: the simulated sensor's frame rate alone and while the ground station reads it.

The simulated sensor runs in its own process (render, FPGA and ARM stages, camera daemon, CAN tap)
and is paced at 350 frames/s. Measured here, one after the other in the same run:
  - alone: nobody reads its pty, UDP or tap (its baseline on this machine, now);
  - read: the station's links (serial pty, UDP frames, CAN tap) feed a data hub, as in the monitor
    without its window.
Both from the child's own pacing counters over `--frames` frames after a one-second warm-up.

    python benchmarks/bench_standin.py [--frames 1750] [--scene A]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.streams.hub import DataHub  # noqa: E402
from groundstation.streams.simulated import SimulatedConfig, SimulatedSource  # noqa: E402
from sensor_core.config import FPS  # noqa: E402
from transports.codecs import CellsRecord  # noqa: E402
from transports.standin import StandInOptions  # noqa: E402
from transports.standin.process import StandInProcess  # noqa: E402


def _wait(predicate, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.02)
    return True


def alone(frames: int, scene: str) -> dict:
    produced = []
    standin = StandInProcess(StandInOptions(scene=scene, serial=None, control_port=0),
                             on_truth=lambda row: produced.append(row.seq)).start()
    try:
        _wait(lambda: len(produced) >= frames + int(FPS), 300)
    finally:
        standin.stop()
    return standin.counters


def read(frames: int, scene: str) -> tuple[dict, int]:
    hub = DataHub()
    records = []
    hub.add_sink(lambda topic, m, t: records.append(m.seq) if isinstance(m, CellsRecord) else None)
    source = SimulatedSource(hub, SimulatedConfig(scene=scene)).start()
    try:
        _wait(lambda: len(records) >= frames + int(FPS), 300)
    finally:
        source.stop()
    return source.standin.counters, len(records)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5 * int(FPS), help="frames measured per run (default 1750)")
    parser.add_argument("--scene", default="A")
    args = parser.parse_args(argv)
    base = alone(args.frames, args.scene)
    counters, records = read(args.frames, args.scene)
    print(f"simulated sensor alone:            {base['frame_rate_hz']:6.1f} frames/s "
          f"(late frames {base['late_frames']}, max lateness {base['max_lateness_ms']:.0f} ms)")
    print(f"simulated sensor read by the station: {counters['frame_rate_hz']:6.1f} frames/s "
          f"(late frames {counters['late_frames']}, max lateness {counters['max_lateness_ms']:.0f} ms)")
    print(f"  ratio read/alone: {counters['frame_rate_hz'] / max(base['frame_rate_hz'], 1e-9):.2f}; "
          f"CELLS records received {records} of {counters['cells_records']} written, "
          f"serial write errors {counters['serial_write_errors']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
