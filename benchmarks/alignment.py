#!/usr/bin/env python3
"""The lens tolerance the axis needs, and what the online alignment against the gyro gives back.

The simulated camera's true lens (or mount) is off its nominal while the pipeline's templates keep
the nominal one (sensor_core.simulator.CameraOptions). The camera turns at 100 deg/s about a
sequence of equatorial axes, 1.2 s each:
  - learning: -60, -30, 0, 30 and 60 deg; the station's AlignmentCalibrator (sensor_core.inertial)
    learns from every valid estimate against the true body rate (a perfect gyro);
  - then the held-out axes -45, -15, 15 and 45 deg, with the alignment frozen: what it learnt must
    hold for axes it did not see.
The first 0.4 s after each change of axis are left out of both (the estimators' low-passes lag
the step). Printed per lens, for the estimator chosen: the held-out axis error without the gyro
(the estimate as the sensor makes it) and after the alignment, as mean and RMS over the frames,
and the rate's median error.

    python benchmarks/alignment.py [--scene B] [--estimator gradient|paper] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sensor_core import PipelineConfig  # noqa: E402
from sensor_core.config import ESTIMATORS, FPS  # noqa: E402
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_RATE_VALID  # noqa: E402
from sensor_core.experiments.flight import LENSES  # noqa: E402
from sensor_core.inertial import AlignmentCalibrator, axis_difference_deg, gyro_rotation_vector  # noqa: E402
from sensor_core.optics import Lens  # noqa: E402
from sensor_core.simulator import CameraOptions, SimulatedSensor  # noqa: E402
from sensor_core.trajectory import AxisSteps  # noqa: E402

LEARN_AXES = (-60.0, -30.0, 0.0, 30.0, 60.0)
HELD_OUT_AXES = (-45.0, -15.0, 15.0, 45.0)
DWELL_S = 1.2
SETTLE_S = 0.4
RATE_DPS = 100.0
VALID = FLAG_AXIS_VALID | FLAG_RATE_VALID
#: the lens and mount conditions: the flight experiments' lenses, and a camera turned 1 deg on its
#: mount about its optical axis
MOUNT_TURN = ("mount turned 1 deg", (1.0, 0.0, 0.0), (0.0, 0.0, 1.0))


def run(scene: str, estimator: str, focal: float, centre: tuple[float, float], mount=(0.0, 0.0, 0.0)) -> dict:
    options = CameraOptions(lens=Lens(focal, centre), mount_error_deg=mount)
    axes = LEARN_AXES + HELD_OUT_AXES
    sensor = SimulatedSensor(scene, AxisSteps(axes, DWELL_S, RATE_DPS), options=options,
                             config=PipelineConfig(estimator=estimator))
    cal = AlignmentCalibrator(FPS)
    per_step = int(round(DWELL_S * FPS))
    settle = int(round(SETTLE_S * FPS))
    raw, aligned, rate_raw, rate_aligned = [], [], [], []
    for k in range(len(axes) * per_step):
        result, truth = sensor.step()
        if k % per_step < settle or (result.flags & VALID) != VALID:
            continue
        gyro = gyro_rotation_vector(*truth.state.body_rates_frd)
        t = math.radians(result.axis_deg)
        visual = (result.rate_dps * math.cos(t), result.rate_dps * math.sin(t))
        learning = k < len(LEARN_AXES) * per_step
        if learning:
            cal.update(visual, gyro[:2])
            continue
        axis, rate = cal.aligned(result.axis_deg, result.rate_dps)
        raw.append(float(axis_difference_deg(result.axis_deg, truth.axis_deg)))
        aligned.append(float(axis_difference_deg(axis, truth.axis_deg)))
        rate_raw.append(abs(result.rate_dps) / abs(truth.rate_dps) - 1.0)
        rate_aligned.append(abs(rate) / abs(truth.rate_dps) - 1.0)
    raw, aligned = np.array(raw), np.array(aligned)
    return {"frames": int(raw.size), "updates": cal.updates, "axis_offset_deg": cal.axis_offset_deg,
            "residual_dps": cal.residual_dps,
            "without": {"mean_deg": float(raw.mean()), "rms_deg": float(np.sqrt(np.mean(raw ** 2))),
                        "rate_median_pct": 100 * float(np.median(rate_raw))},
            "aligned": {"mean_deg": float(aligned.mean()), "rms_deg": float(np.sqrt(np.mean(aligned ** 2))),
                        "rate_median_pct": 100 * float(np.median(rate_aligned))}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="B")
    ap.add_argument("--estimator", choices=ESTIMATORS, default="gradient")
    ap.add_argument("--json", type=Path, default=None, metavar="FILE")
    args = ap.parse_args(argv)
    conditions = [(label, focal, (du, dv), (0.0, 0.0, 0.0)) for label, (focal, du, dv) in LENSES.items()]
    conditions.append((MOUNT_TURN[0], 1.0, (0.0, 0.0), MOUNT_TURN[2]))
    print(f"scene {args.scene}, {args.estimator} estimator, {RATE_DPS:.0f} deg/s; learnt on axes "
          f"{', '.join(f'{a:g}' for a in LEARN_AXES)}; held out {', '.join(f'{a:g}' for a in HELD_OUT_AXES)} deg")
    print(f"{'true lens':<20} {'without the gyro':>26} {'aligned against the gyro':>28}  alignment")
    print(f"{'':<20} {'mean':>8} {'rms':>8} {'rate':>8} {'mean':>9} {'rms':>8} {'rate':>8}  turn, residual")
    out = {}
    for label, focal, centre, mount in conditions:
        r = out[label] = run(args.scene, args.estimator, focal, centre, mount)
        w, a = r["without"], r["aligned"]
        print(f"{label:<20} {w['mean_deg']:+7.2f}° {w['rms_deg']:7.2f}° {w['rate_median_pct']:+7.1f}% "
              f"{a['mean_deg']:+8.2f}° {a['rms_deg']:7.2f}° {a['rate_median_pct']:+7.1f}%  "
              f"{r['axis_offset_deg']:+.2f}°, {r['residual_dps']:.1f} °/s", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"scene": args.scene, "estimator": args.estimator, "results": out}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
