"""Terminal monitor: the axis and rate estimates twice a second, of the live sensor read on a
serial link (`run_live_console`) or of the simulated sensor run here in real time (`run_console`).
No Qt: it works over ssh and in CI logs."""

from __future__ import annotations

import math
import signal
import sys
import time
from collections import deque

import numpy as np

ROW_PERIOD_S = 0.5                      # a row of the table every this many seconds, of the estimates in it


def _fmt(x: float, width: int = 6, digits: int = 1) -> str:
    return f"{x:{width}.{digits}f}" if math.isfinite(x) else " " * (width - 3) + "---"


def _estimate(axes, rates) -> tuple[float, float, float]:
    """(median axis, median rate, valid %) of a window of estimates; NaN marks an invalid one."""
    axes, rates = np.asarray(axes, float), np.asarray(rates, float)
    ok = np.isfinite(axes)
    axis = float(np.median(axes[ok])) if ok.any() else math.nan
    rate = float(np.median(rates[np.isfinite(rates)])) if np.isfinite(rates).any() else math.nan
    return axis, rate, 100.0 * ok.mean() if len(ok) else math.nan


def run_console(scene: str, seed: int, axis_deg: float, rate_dps: float, step_axes: bool,
                duration_s: float | None, out=None) -> int:
    out = out or sys.stdout                     # the stream of the moment, not of the import
    from sensor_core.simulator import AxisSteps, ConstantRotation, SimulatedSensor
    motion = (AxisSteps((-60.0, -30.0, 0.0, 30.0, 60.0), 2.0, rate_dps) if step_axes
              else ConstantRotation(axis_deg, rate_dps))
    sensor = SimulatedSensor(scene, motion, seed=seed)
    fps = sensor.fps
    window = deque(maxlen=int(fps * ROW_PERIOD_S))        # the last 0.5 s of estimates
    print(f"simulated sensor: scene {scene} (seed {seed}), {fps:.0f} frames/s; Ctrl-C stops", file=out)
    print("   time   true axis  rate |  est axis   rate  valid  | late frames", file=out)
    next_print = ROW_PERIOD_S
    late = 0
    start = None
    try:
        while duration_s is None or sensor.t_s < duration_s:
            result, truth = sensor.step()
            if start is None:           # the first frame loads the compiled kernels: start the clock after it
                start = time.perf_counter() - 1.0 / fps
            window.append((result.axis_deg, result.rate_dps))
            due = start + sensor.frame_index / fps
            lag = due - time.perf_counter()
            if lag > 0:
                time.sleep(lag)
            elif lag < -1.0 / fps:
                late += 1
            if truth.t_s >= next_print:
                next_print += ROW_PERIOD_S
                est_axis, est_rate, valid = _estimate(*zip(*window))
                print(f"{truth.t_s:7.1f}s  {_fmt(truth.axis_deg)}  {_fmt(truth.rate_dps)} | "
                      f"{_fmt(est_axis)}  {_fmt(est_rate)}  {valid:4.0f} % | {late}", file=out, flush=True)
    except KeyboardInterrupt:
        print("stopped", file=out)
    return 0


def run_live_console(config, duration_s: float | None, out=None, err=None) -> int:
    """The live sensor's estimates on the links of `config` (a LiveConfig: the serial link carries
    them), until `duration_s` passes or Ctrl-C: the fused estimate (ESTIMATE records) when the
    sensor sends it, else camera 0's (CELLS records of the first release). What is wrong with a link
    goes to `err` as it happens (a port that cannot open: at once, and the link keeps retrying).
    Returns 0, or 2 with a sentence if a link cannot be set up at all."""
    out, err = out or sys.stdout, err or sys.stderr
    from groundstation import topics
    from groundstation.recording.commands import WATCH_PERIOD_S, LinkWatch
    from groundstation.streams.hub import DataHub
    from groundstation.streams.live import LiveSource
    hub = DataHub()
    try:
        source = LiveSource(hub, config)
    except ValueError as exc:
        print(f"groundstation console: {exc}", file=err)
        return 2
    watch = LinkWatch(hub.links, "groundstation console")
    print(f"{source.describe()}; Ctrl-C stops", file=out)
    print("   time |  axis    rate  valid | records/s  estimate of", file=out, flush=True)
    try:
        source.start()
        watch.start()
        t0 = next_row = time.monotonic()
        while duration_s is None or time.monotonic() - t0 < duration_s:
            time.sleep(WATCH_PERIOD_S)
            for line in watch.check():
                print(line, file=err, flush=True)
            now = time.monotonic()
            if now - next_row >= ROW_PERIOD_S:
                next_row += ROW_PERIOD_S
                if hub.newest(topics.SERIAL_ESTIMATE) is not None:
                    rows, what = hub.history(topics.SERIAL_ESTIMATE, ROW_PERIOD_S), "the sensor (fused)"
                else:
                    camera = (hub.keys(topics.SERIAL_CELLS) or [0])[0]
                    rows, what = hub.history(topics.SERIAL_CELLS, ROW_PERIOD_S, key=camera), f"camera {camera}"
                axis, rate, valid = _estimate(rows["axis"], rows["rate"])
                print(f"{now - t0:6.1f}s | {_fmt(axis)}  {_fmt(rate, 6)}  {_fmt(valid, 4, 0)} % | "
                      f"{len(rows) / ROW_PERIOD_S:9.0f}  {what if len(rows) else '-'}", file=out, flush=True)
    except KeyboardInterrupt:
        signal.signal(signal.SIGINT, signal.SIG_IGN)        # a second Ctrl-C while the links close
        print("stopped", file=out)
    finally:
        source.stop()
    return 0
