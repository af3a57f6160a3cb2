#!/usr/bin/env python3
"""The monitor under load, as an operator runs it: the stand-in in its own process (as the real
sensor is) streams 350 Hz CELLS over a pty and 30 full frames/s over loopback UDP; the monitor
(offscreen) ingests both and redraws from its 60 Hz timer. Prints redraws/s, receive-to-paint
latency, GUI-thread CPU and dropped display frames, from the monitor's own --stats, and which
estimator the records carry (the station recomputes the other one beside it, on the serial link's
thread).

With --simulate the monitor runs as `make run` starts it (`groundstation --simulate`: the built-in
simulated sensor, 30 UDP frames/s, plus its CAN tap) instead of talking to a stand-in started here.
--cameras 2 runs two cameras (the second looks backward): 350 Hz CELLS of each and the fused
ESTIMATE on the serial link, both cameras' frames over UDP, both CAN buses through the tap; the
monitor then shows both cameras, and the figures per camera are printed too.

With --replay the monitor replays a recording of the simulated sensor (made first, in this run, by
`groundstation record --simulate` with as many cameras) and plays it at 1x: the sensor costs
nothing then, so the figures are the monitor's own. --all runs the four cases one after the other
(live and replayed, one camera and two) and prints them with the goals in one table.

With --history the monitor runs in this process, twice in the same run: as it starts, and with the
strip charts' hub holding 10 minutes of full-rate history (filled before the window opens: camera 0's
CELLS at 350 Hz, with the station's estimates recomputed) and four extra fields plotted (two axon
terminals, an HS dendrite and the recomputed paper rate); it prints both and the memory the history
took (resident set before and after filling it).

    python benchmarks/bench_gui.py [--seconds 10] [--stream-fps 30] [--simulate | --replay | --all] [--cameras 2] [--history]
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


def run_monitor(source_args: list[str], seconds: float) -> tuple[dict, float]:
    with tempfile.TemporaryDirectory() as tmp:
        stats_path = os.path.join(tmp, "stats.json")
        env = {**os.environ, "QT_QPA_PLATFORM": "offscreen"}
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "groundstation.cli", *source_args, "--quit-after", str(seconds),
                        "--stats", stats_path], env=env, check=True)
        wall = time.perf_counter() - t0
        with open(stats_path) as fh:
            return json.load(fh), wall


#: the goals (redraws/s, latency median and p95 ms, GUI thread share, records/s per camera), by cameras
GOALS = {1: {"redraw_fps": 60.0, "median_ms": 17.0, "p95_ms": None, "gui": 0.5, "records_per_s": 330.0},
         2: {"redraw_fps": 55.0, "median_ms": 20.0, "p95_ms": 40.0, "gui": 0.5, "records_per_s": 330.0}}


def report(stats: dict) -> None:
    links = stats["links"]
    goal = GOALS[stats.get("cameras", 1) if stats.get("cameras") in GOALS else 1]
    p95_goal = "" if goal["p95_ms"] is None else f", p95 <= {goal['p95_ms']:.0f}"
    print(f"  redraws: {stats['redraw_fps']:.1f}/s (goal >= {goal['redraw_fps']:.0f}), mean redraw {stats['redraw_ms_mean']:.2f} ms")
    print(f"  serial {links['serial']['messages_per_s']:.0f} records/s in the last second, UDP "
          f"{links['udp']['messages_per_s']:.1f} messages/s (frames + 1 status/s), frames shown {stats['frames_shown']}, "
          f"dropped display frames {stats['dropped_display_frames']}")
    print(f"  latency receive -> paint: median {stats['latency_ms']['median']:.1f} ms, p95 {stats['latency_ms']['p95']:.1f} ms "
          f"(goal median <= {goal['median_ms']:.0f}{p95_goal}); UDP frames median {stats['latency_ms']['frame_median']:.1f} ms")
    print(f"  GUI thread CPU: {100 * stats['gui_thread_cpu_fraction']:.0f} % of one core (goal <= 50 %)")
    estimators = stats.get("estimators") or {}
    if estimators.get("sent"):
        other = "paper" if estimators["sent"] == "gradient" else "gradient"
        print(f"  estimators: the records carry the {estimators['sent']} estimate (gradient sums in them: "
              f"{'yes' if estimators['sums'] else 'no'}), the station recomputed the {other} one beside it "
              f"({estimators['station_errors']} records it could not)")
    rows = stats.get("camera_rows") or {}
    if rows:
        shown = stats.get("frames_shown_per_camera", [])
        print("  per camera (last second): " + ", ".join(f"{name} {row['messages_per_s']:.0f}/s" for name, row in rows.items())
              + f"; frames shown per camera {shown}")


def simulated(seconds: float, cameras: int) -> int:
    stats, wall = run_monitor(["--simulate", "--scene", "A", "--cameras", str(cameras)], seconds)
    links = stats["links"]
    print(f"monitor offscreen on its simulated sensor (groundstation --simulate --cameras {cameras}, as make run), "
          f"{seconds:.0f} s, process ran {wall:.1f} s:")
    report(stats)
    elapsed = stats["elapsed_s"]
    print(f"  whole run: {links['serial']['messages']} serial records (CELLS + ESTIMATE + STATUS) in {elapsed:.1f} s "
          f"({links['serial']['messages'] / elapsed:.0f}/s), {links['can']['messages']} cell sets over the CAN tap, "
          f"{links['can']['counters'].get('malformed', 0)} malformed slcan lines")
    return 0


def records_per_camera(stats: dict) -> list[float]:
    """CELLS records/s each camera's link delivered in the run's last second (the station's view)."""
    rows = stats.get("camera_rows") or {}
    per = [row["messages_per_s"] for name, row in sorted(rows.items()) if name.startswith("serial cam")]
    if per:
        return per
    # one camera: its frames' cell sets on the CAN tap (the serial link also carries its ESTIMATE records)
    return [stats["links"]["can"]["messages_per_s"]]


def replayed(seconds: float, cameras: int, quiet: bool = False) -> dict:
    """The monitor replaying (at 1x) a recording of the simulated sensor made first in this run."""
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "bench.mcap")
        subprocess.run([sys.executable, "-m", "groundstation.cli", "record", "--simulate", "--scene", "A",
                        "--cameras", str(cameras), "--duration", str(seconds + 3.0), "-o", path],
                       check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        stats, wall = run_monitor(["replay", path, "--play", "--start", "1"], seconds)
    if not quiet:
        print(f"monitor offscreen replaying a {seconds + 3:.0f} s recording of the simulated sensor with {cameras} "
              f"camera(s) at 1x (groundstation replay --play), {seconds:.0f} s, process ran {wall:.1f} s:")
        report(stats)
    return stats


def live(seconds: float, cameras: int) -> dict:
    stats, _ = run_monitor(["--simulate", "--scene", "A", "--cameras", str(cameras)], seconds)
    return stats


def every_case(seconds: float) -> int:
    """The four cases, one after the other, in one table with the goals."""
    rows = []
    for cameras in (1, 2):
        rows.append((f"live, {cameras} camera{'s' if cameras > 1 else ''}", cameras, live(seconds, cameras)))
        rows.append((f"replay, {cameras} camera{'s' if cameras > 1 else ''}", cameras, replayed(seconds, cameras, True)))
    print(f"the monitor offscreen at 1280x800, {seconds:.0f} s each; live: groundstation --simulate (make run), "
          "replay: groundstation replay --play of a recording made first")
    print(f"{'case':18} {'redraws/s':>10} {'median ms':>10} {'p95 ms':>8} {'GUI thread':>11} {'records/s per camera':>22}")
    print(f"{'':18} {'':>10} {'':>10} {'':>8} {'':>11} {'(last second)':>22}")
    for name, cameras, st in rows:
        goal = GOALS[cameras]
        lat = st["latency_ms"]
        per = "/".join(f"{r:.0f}" for r in records_per_camera(st))
        print(f"{name:18} {st['redraw_fps']:10.1f} {lat['median']:10.1f} {lat['p95']:8.1f} "
              f"{100 * st['gui_thread_cpu_fraction']:10.0f}% {per:>22}")
        if name.startswith("live"):
            print(f"{'  goal':18} {'>= ' + format(goal['redraw_fps'], '.0f'):>10} {'<= ' + format(goal['median_ms'], '.0f'):>10} "
                  f"{'' if goal['p95_ms'] is None else '<= ' + format(goal['p95_ms'], '.0f'):>8} {'<= 50%':>11} "
                  f"{'>= ' + format(goal['records_per_s'], '.0f'):>22}")
    return 0


def start_standin(port: int, stream_fps: float, cameras: int):
    """The stand-in in its own process streaming to `port`: (the process, its pty), (None, None)
    with a message if it did not start."""
    standin = subprocess.Popen([sys.executable, "-m", "transports.standin.cli", "--serial", "pty", "--quiet",
                                "--control-port", "0", "--udp-target", f"127.0.0.1:{port}",
                                "--stream-fps", str(stream_fps), "--profile", "steps", "--scene", "A",
                                "--cameras", str(cameras)],
                               stdout=subprocess.PIPE, text=True)
    line = standin.stdout.readline().strip()
    if not line.startswith("serial: "):
        print(f"bench_gui: the stand-in did not start ({line!r})", file=sys.stderr)
        standin.terminate()
        return None, None
    return standin, line.split(": ", 1)[1]


HISTORY_FIELDS = ("/serial/cells|0|axon|0", "/serial/cells|0|axon|9", "/serial/cells|0|dendrites|10",
                  "/station/cells|0|paper_rate|")


def _resident_mb() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _fill_history(hub, seconds: float) -> None:
    """`seconds` of camera-0 CELLS records at 350 Hz ending now, through hub.publish (so the station
    recomputes its estimates as for live records): a roll whose profile is a sine over the cells."""
    import math
    import time as _time

    from groundstation import topics
    from transports import icd
    from transports.codecs import CellsRecord
    n = int(seconds * 350)
    start = _time.monotonic() - seconds
    azimuths = [(-83.25 + 18.5 * i) for i in range(icd.N_AXON)]
    for k in range(n):
        amplitude = 60000.0 * (1.0 + 0.2 * math.sin(k / 700.0))
        axon = tuple(amplitude * math.sin(math.radians(a)) for a in azimuths)
        dendrites = axon + (20000.0, 0.0, -20000.0)
        hub.publish(topics.SERIAL_CELLS, CellsRecord(k, (k * 1_000_000 // 350) & 0xFFFFFFFF, 0,
                                                     icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID, dendrites, axon,
                                                     0.0, 100.0), start + k / 350.0)


def in_process(seconds: float, udp_port: int, pty: str, history_s: float, fields) -> tuple[dict, float, float]:
    """The monitor in this process on the stand-in's links, after filling `history_s` of history and
    choosing `fields`; (its stats, resident MB before filling, after)."""
    os.environ.setdefault("QT_QPA_PLATFORM", "offscreen")
    from PySide6 import QtCore, QtWidgets

    from groundstation.monitor.window import MonitorWindow
    from groundstation.sources import open_source
    from groundstation.streams.hub import DataHub
    from groundstation.streams.live import LiveConfig
    app = QtWidgets.QApplication.instance() or QtWidgets.QApplication([])
    hub = DataHub()
    before = _resident_mb()
    if history_s:
        _fill_history(hub, history_s)
    after = _resident_mb()
    source = open_source(hub, LiveConfig.of(f"udp:127.0.0.1:{udp_port}", f"serial:{pty}")).start()
    with tempfile.TemporaryDirectory() as tmp:
        settings = QtCore.QSettings(os.path.join(tmp, "bench.ini"), QtCore.QSettings.Format.IniFormat)
        window = MonitorWindow(hub, source, settings, restore_layout=False)
        window.show()
        window.field_chooser.refresh(window.field_catalogue())
        window.field_chooser.choose(list(fields))
        QtCore.QTimer.singleShot(int(seconds * 1000), app.quit)
        app.exec()
        stats = window.stats()
        stats["fields_plotted"] = len(window.strips.field_labels)
        window.close()
    source.stop()
    return stats, before, after


def history(seconds: float, stream_fps: float) -> int:
    port = free_udp_port()
    standin, pty = start_standin(port, stream_fps, 1)
    if standin is None:
        return 1
    try:
        plain, _, _ = in_process(seconds, port, pty, 0.0, ())
        t0 = time.perf_counter()
        held, before, after = in_process(seconds, port, pty, 600.0, HISTORY_FIELDS)
        fill_s = time.perf_counter() - t0 - held["elapsed_s"]
    finally:
        standin.terminate()
        standin.wait(10)
    print(f"monitor in this process, offscreen 1280x800, {seconds:.0f} s each, stand-in in another process "
          f"(350 Hz CELLS on a pty, {stream_fps:.0f} UDP frames/s):")
    print("as it starts (no history, no extra fields):")
    report(plain)
    print(f"with 10 minutes of history held (filled in {fill_s:.0f} s; resident {before:.0f} MB before, "
          f"{after:.0f} MB after: {after - before:.0f} MB) and {held['fields_plotted']} extra fields plotted:")
    report(held)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--stream-fps", type=float, default=30.0)
    ap.add_argument("--simulate", action="store_true", help="the monitor's own simulated sensor (make run)")
    ap.add_argument("--cameras", type=int, choices=(1, 2), default=1, help="1, or 2 cameras (default 1)")
    ap.add_argument("--replay", action="store_true", help="replay a recording of the simulated sensor made first")
    ap.add_argument("--all", action="store_true", help="live and replayed, 1 and 2 cameras, in one table")
    ap.add_argument("--history", action="store_true",
                    help="in this process: as it starts, then with 10 minutes of history and 4 extra fields")
    args = ap.parse_args(argv)
    if args.all:
        return every_case(args.seconds)
    if args.replay:
        replayed(args.seconds, args.cameras)
        return 0
    if args.history:
        return history(args.seconds, args.stream_fps)
    if args.simulate:
        return simulated(args.seconds, args.cameras)
    port = free_udp_port()
    standin, pty = start_standin(port, args.stream_fps, args.cameras)
    if standin is None:
        return 1
    try:
        stats, wall = run_monitor(["--udp", f"127.0.0.1:{port}", "--serial", pty], args.seconds)
    finally:
        standin.terminate()
        standin.wait(10)
    print(f"monitor offscreen, 1280x800, {args.seconds:.0f} s, stand-in in another process, {args.cameras} camera(s) "
          f"(350 Hz CELLS each on a pty, {args.stream_fps:.0f} UDP frames/s each), process ran {wall:.1f} s:")
    report(stats)
    return 0


if __name__ == "__main__":
    sys.exit(main())
