"""Terminal monitor of the simulated sensor: runs the pipeline in real time and prints the live
axis and rate estimates twice a second. No Qt: it works over ssh and in CI logs."""

from __future__ import annotations

import math
import sys
import time
from collections import deque

import numpy as np

from sensor_core.simulator import AxisSteps, ConstantRotation, SimulatedSensor


def _fmt(x: float, width: int = 6, digits: int = 1) -> str:
    return f"{x:{width}.{digits}f}" if math.isfinite(x) else " " * (width - 3) + "---"


def run_console(scene: str, seed: int, axis_deg: float, rate_dps: float, step_axes: bool,
                duration_s: float | None, out=sys.stdout) -> int:
    motion = (AxisSteps((-60.0, -30.0, 0.0, 30.0, 60.0), 2.0, rate_dps) if step_axes
              else ConstantRotation(axis_deg, rate_dps))
    sensor = SimulatedSensor(scene, motion, seed=seed)
    fps = sensor.fps
    window = deque(maxlen=int(fps / 2))        # the last 0.5 s of estimates
    print(f"simulated sensor: scene {scene} (seed {seed}), {fps:.0f} frames/s; Ctrl-C stops", file=out)
    print("   time   true axis  rate |  est axis   rate  valid  | late frames", file=out)
    next_print = 0.5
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
                next_print += 0.5
                axes = np.array([a for a, _ in window])
                rates = np.array([r for _, r in window])
                ok = np.isfinite(axes)
                est_axis = float(np.median(axes[ok])) if ok.any() else math.nan
                est_rate = float(np.median(rates[np.isfinite(rates)])) if np.isfinite(rates).any() else math.nan
                print(f"{truth.t_s:7.1f}s  {_fmt(truth.axis_deg)}  {_fmt(truth.rate_dps)} | "
                      f"{_fmt(est_axis)}  {_fmt(est_rate)}  {100 * ok.mean():4.0f} % | {late}", file=out, flush=True)
    except KeyboardInterrupt:
        print("stopped", file=out)
    return 0
