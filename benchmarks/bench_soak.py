#!/usr/bin/env python3
"""The simulated sensor and the monitor together for minutes, as `make run` runs them: does the
sensor hold real time with one or two cameras beside the station on this machine, steadily, and
does memory stay flat?

The monitor runs offscreen at 1280x800 on `SimulatedSource` (the stand-in in its own process).
Every second it samples each camera's serial rate as the station saw it (CELLS records received in
that second), the fused estimates received, the sensor process's late frames, and CPU and resident
memory of the station and of the sensor (its process and, with two cameras, camera 1's process
together); every minute it prints a line; at the end the whole run.

    python benchmarks/bench_soak.py [--cameras 2] [--seconds 600] [--scene A]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")

from PySide6 import QtCore, QtWidgets  # noqa: E402

from groundstation import topics  # noqa: E402
from groundstation.monitor.window import MonitorWindow  # noqa: E402
from groundstation.streams.hub import DataHub  # noqa: E402
from groundstation.streams.simulated import SimulatedConfig, SimulatedSource  # noqa: E402

TICK = os.sysconf("SC_CLK_TCK")
PAGE = os.sysconf("SC_PAGE_SIZE")
RATE_BAND = (340, 360)                  # records/s per camera, each second: the goal


def cpu_rss(pid: int) -> tuple[float, float]:
    """(CPU seconds, resident MB) of a process."""
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    with open(f"/proc/{pid}/statm") as fh:
        rss_pages = int(fh.read().split()[1])
    return (int(fields[11]) + int(fields[12])) / TICK, rss_pages * PAGE / 1e6


def with_children(pid: int) -> list[int]:
    """The process and its children (the sensor's camera processes)."""
    kids = []
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{task}/children") as fh:
                kids += [int(k) for k in fh.read().split()]
        except OSError:
            pass
    return [pid] + kids


def sensor_cpu_rss(pid: int) -> tuple[float, float]:
    """CPU seconds and resident MB of the sensor process and its camera processes together."""
    total_cpu = total_rss = 0.0
    for p in with_children(pid):
        try:
            cpu, rss = cpu_rss(p)
        except OSError:
            continue
        total_cpu, total_rss = total_cpu + cpu, total_rss + rss
    return total_cpu, total_rss


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cameras", type=int, choices=(1, 2), default=2)
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--scene", default="A")
    ap.add_argument("--warmup", type=float, default=10.0, help="seconds before sampling starts")
    args = ap.parse_args(argv)

    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication(sys.argv[:1])
    hub = DataHub()
    source = SimulatedSource(hub, SimulatedConfig(scene=args.scene, cameras=args.cameras)).start()
    settings = QtCore.QSettings(QtCore.QSettings.Format.IniFormat, QtCore.QSettings.Scope.UserScope, "vs-bench", "soak")
    window = MonitorWindow(hub, source, settings, restore_layout=False)
    window.resize(1280, 800)
    window.show()
    child = source.standin._proc.pid
    me = os.getpid()
    samples: list[dict] = []
    started = time.monotonic()
    last = {"t": None}

    def sample() -> None:
        now = time.monotonic()
        if now - started < args.warmup:
            return
        c_cpu, c_rss = sensor_cpu_rss(child)
        s_cpu, s_rss = cpu_rss(me)
        counters = source.standin.counters
        row = {"t": now - started, "child_cpu": c_cpu, "child_rss": c_rss, "station_cpu": s_cpu, "station_rss": s_rss,
               "late": counters.get("late_frames", 0), "frames": counters.get("frames", 0),
               "estimates": hub.history(topics.SERIAL_ESTIMATE, 1.0).size, "redraws": window.redraws}
        for camera in range(args.cameras):
            row[f"rate{camera}"] = hub.history(topics.SERIAL_CELLS, 1.0, key=camera).size
        samples.append(row)
        if len(samples) > 1 and int(row["t"]) // 60 != int(samples[-2]["t"]) // 60:
            minute = [s for s in samples if s["t"] > row["t"] - 60]
            print(line(minute, args.cameras), flush=True)
        if now - started >= args.seconds + args.warmup:
            app.quit()

    timer = QtCore.QTimer()
    timer.timeout.connect(sample)
    timer.start(1000)
    try:
        app.exec()
    finally:
        window.close()
        source.stop()
    print(f"two-camera soak" if args.cameras == 2 else "one-camera soak", f"scene {args.scene},",
          f"{len(samples)} s sampled after {args.warmup:.0f} s of warm-up:")
    print("  whole run:", line(samples, args.cameras))
    for camera in range(args.cameras):
        rates = np.array([s[f"rate{camera}"] for s in samples])
        inside = np.mean((rates >= RATE_BAND[0]) & (rates <= RATE_BAND[1]))
        print(f"  camera {camera}: 1-s serial rate min {rates.min()}, median {np.median(rates):.0f}, max {rates.max()}; "
              f"{100 * inside:.1f} % of the seconds within {RATE_BAND[0]}-{RATE_BAND[1]} records/s")
    print(f"  resident memory: sensor {samples[0]['child_rss']:.1f} -> {samples[-1]['child_rss']:.1f} MB, "
          f"station {samples[0]['station_rss']:.1f} -> {samples[-1]['station_rss']:.1f} MB "
          f"({1e3 * (samples[-1]['child_rss'] - samples[0]['child_rss']) / max(samples[-1]['t'] - samples[0]['t'], 1):+.1f} "
          f"and {1e3 * (samples[-1]['station_rss'] - samples[0]['station_rss']) / max(samples[-1]['t'] - samples[0]['t'], 1):+.1f} KB/s)")
    return 0


def line(rows: list[dict], cameras: int) -> str:
    """One summary line of a stretch of samples."""
    if len(rows) < 2:
        return "(too short)"
    a, b = rows[0], rows[-1]
    dt = max(b["t"] - a["t"], 1e-9)
    rates = " ".join(f"cam{c} {min(r[f'rate{c}'] for r in rows)}-{max(r[f'rate{c}'] for r in rows)}/s"
                     for c in range(cameras))
    return (f"t {b['t']:6.0f} s  {rates}  estimates {np.median([r['estimates'] for r in rows]):.0f}/s  "
            f"late frames +{b['late'] - a['late']} of {b['frames'] - a['frames']}  "
            f"CPU sensor {100 * (b['child_cpu'] - a['child_cpu']) / dt:.0f} % station "
            f"{100 * (b['station_cpu'] - a['station_cpu']) / dt:.0f} %  "
            f"RSS sensor {b['child_rss']:.0f} MB station {b['station_rss']:.0f} MB  "
            f"redraws {(b['redraws'] - a['redraws']) / dt:.0f}/s")


if __name__ == "__main__":
    sys.exit(main())
