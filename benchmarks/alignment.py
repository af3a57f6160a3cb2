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
import sys
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sensor_core.experiments.alignment import MOUNT_TURNS  # noqa: E402
from sensor_core.experiments.flight import LENSES  # noqa: E402
from sensor_core.optics import Lens  # noqa: E402
from sensor_core.simulator import CameraOptions  # noqa: E402
from sensor_core.trials import (ALIGNMENT_HELD_OUT_AXES, ALIGNMENT_LEARN_AXES, ALIGNMENT_RATE_DPS,  # noqa: E402
                                run_alignment_trial)

ESTIMATORS = ("gradient", "paper")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", default="B")
    ap.add_argument("--estimator", choices=ESTIMATORS, default="gradient")
    ap.add_argument("--json", type=Path, default=None, metavar="FILE")
    args = ap.parse_args(argv)
    conditions = [(label, CameraOptions(lens=Lens(focal, (du, dv)))) for label, (focal, du, dv) in LENSES.items()]
    conditions += [(label, CameraOptions(mount_error_deg=(0.0, 0.0, turn))) for label, turn in MOUNT_TURNS.items()]
    print(f"scene {args.scene}, {args.estimator} estimator, {ALIGNMENT_RATE_DPS:.0f} deg/s; learnt on axes "
          f"{', '.join(f'{a:g}' for a in ALIGNMENT_LEARN_AXES)}; held out "
          f"{', '.join(f'{a:g}' for a in ALIGNMENT_HELD_OUT_AXES)} deg")
    print(f"{'true lens':<30} {'without the gyro':>26} {'aligned against the gyro':>28}  alignment")
    print(f"{'':<30} {'mean':>8} {'rms':>8} {'rate':>8} {'mean':>9} {'rms':>8} {'rate':>8}  turn, residual")
    out = {}
    for label, options in conditions:
        r = out[label] = run_alignment_trial(args.scene, options=options)[args.estimator]
        w, a = r["without"], r["aligned"]
        print(f"{label:<30} {w['mean_deg']:+7.2f}° {w['rms_deg']:7.2f}° {100 * w['rate_median_error']:+7.1f}% "
              f"{a['mean_deg']:+8.2f}° {a['rms_deg']:7.2f}° {100 * a['rate_median_error']:+7.1f}%  "
              f"{r['axis_offset_deg']:+.2f}°, {r['residual_dps']:.1f} °/s", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"scene": args.scene, "estimator": args.estimator, "results": out}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
