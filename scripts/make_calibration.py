#!/usr/bin/env python3
"""Generate the sensor calibration from the simulator and write resources/calibration.json.

Runs the uncalibrated pipeline (raw zero-crossing, slope in axon units per degree) on a set of
calibration scenes that never includes an evaluation scene, and builds the monotone maps of
sensor_core.calibration. The default set is broad: the dedicated calibration generators
(cal-dots, cal-pink, cal-mix) at seeds 0 and 1, plus the artificial and naturalistic generators
at seed 100, i.e. other panoramas of the same kinds (the evaluation uses seed 0). `--strict` uses
the dedicated calibration generators only; docs/accuracy-and-speed.md says where the accuracy of both is.

1. axis: for axes -70..70 deg and rates 30..100 deg/s, the median raw crossing of each trial;
   averaged per axis over scenes and rates, it is the crossing -> axis table;
2. gain: the slope at 60 deg/s as a function of the axis, relative to the mean over axes;
3. rate: for the roll axis and rates 10..1000 deg/s, the normalised slope; the table runs from 0
   to the velocity optimum (the peak of the bell curve). The profile's steepness |slope| / RMS,
   which does not depend on contrast, at twice the optimum is the saturation threshold;
4. min_motion: the RMS axon response of a static camera looking at each calibration scene, times
   a safety factor, so that sensor noise alone never gives an estimate.
5. gradient (the default estimator, sensor_core.egomotion), on the dedicated calibration
   generators cal-dots, cal-pink, cal-mix (seeds 0 and 1) only, whatever --strict says:
   - rate_gain: 1 / the median estimate/true over rolls and 45-degree turns at 10..200 deg/s;
   - min_snr: NOISE_SAFETY x the largest signal-to-noise ratio a static camera shows in 1.5 s;
   - max_residual: halfway between the largest unexplained share rho of the rotations the model
     follows (200..800 deg/s) and the smallest of those it cannot (1300..2000 deg/s), checked from
     GRADIENT_CHECK_DPS on (below, rho is camera noise).

    python scripts/make_calibration.py [--jobs 2] [--strict] [-o resources/calibration.json]
    python scripts/make_calibration.py --gradient-only     # refit section 5, keep the rest of the file
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

import dataclasses

from sensor_core import Calibration, PipelineConfig
from sensor_core.calibration import (AXIS_SWEEP_DEG, AXIS_SWEEP_RATES_DPS, GradientCalibration, crossing_table,
                                     monotone_table)
from sensor_core.simulator import ConstantRotation, SimulatedSensor
from sensor_core.trials import renderer_for
from sensor_core.scenes import ARTIFICIAL, CALIBRATION, NATURALISTIC
from sensor_core.trials import run_trial

DEFAULT_OUT = Path(__file__).resolve().parents[1] / "resources" / "calibration.json"
AXES = np.array(AXIS_SWEEP_DEG)
AXIS_RATES = AXIS_SWEEP_RATES_DPS
GAIN_RATE = 60.0
CURVE_RATES = np.round(np.geomspace(10.0, 1000.0, 25), 1)
NOISE_SAFETY = 3.0
SATURATION_FACTOR = 2.0     # flag "beyond the optimum" once the shape says twice the optimum rate
GRADIENT_RATES = (10.0, 20.0, 50.0, 100.0, 200.0, 400.0, 600.0, 800.0, 1300.0, 1600.0, 2000.0)
GRADIENT_AXES = (0.0, 45.0)
GRADIENT_FOLLOWED_DPS = (200.0, 800.0)     # the model follows these rotations (within 15 %)
GRADIENT_LOST_DPS = 1300.0                 # and aliases from here on
GRADIENT_CHECK_DPS = 150.0
GRADIENT_SETTLE_FRAMES = 70
GRADIENT_FRAMES = 175


def _gradient_trial(args):
    """Per-frame (snr, rho, rate) of the uncalibrated gradient estimate after the settling frames."""
    scene, axis, rate, seed = args
    base = Calibration.load()
    cfg = PipelineConfig(calibration=dataclasses.replace(base, gradient=GradientCalibration()))
    sensor = SimulatedSensor(scene, ConstantRotation(axis, rate), seed, config=cfg, renderer=renderer_for(scene, seed))
    out = []
    for k in range(GRADIENT_SETTLE_FRAMES + (2 * GRADIENT_FRAMES if rate == 0 else GRADIENT_FRAMES)):
        g = sensor.step()[0].gradient
        if k >= GRADIENT_SETTLE_FRAMES:
            out.append((g.snr, g.residual, g.rate_dps))
    return np.array(out)


def fit_gradient(jobs: int) -> tuple[GradientCalibration, dict]:
    scenes = [(s, seed) for s in CALIBRATION for seed in (0, 1)]
    static_jobs = [(s, 0.0, 0.0, seed) for s, seed in scenes]
    moving_jobs = [(s, a, r, seed) for s, seed in scenes for a in GRADIENT_AXES for r in GRADIENT_RATES]
    with ProcessPoolExecutor(jobs) as pool:
        static = list(pool.map(_gradient_trial, static_jobs))
        moving = list(pool.map(_gradient_trial, moving_jobs, chunksize=2))
    static_snr = max(float(np.nanmax(o[:, 0])) for o in static)
    ratios = [float(np.nanmedian(o[:, 2])) / r for (_, _, r, _), o in zip(moving_jobs, moving) if r <= 200.0]
    rate_gain = 1.0 / float(np.median(ratios))
    lo, hi = GRADIENT_FOLLOWED_DPS
    followed = [float(np.nanmax(o[:, 1])) for (_, _, r, _), o in zip(moving_jobs, moving) if lo <= r <= hi]
    lost = [float(np.nanmin(o[:, 1])) for (_, _, r, _), o in zip(moving_jobs, moving) if r >= GRADIENT_LOST_DPS]
    if max(followed) >= min(lost):
        raise SystemExit(f"make_calibration: the residual does not separate followed ({max(followed):.3f}) from "
                         f"aliased ({min(lost):.3f}) rotations; cannot calibrate the range flag")
    cal = GradientCalibration(rate_gain=rate_gain, min_snr=NOISE_SAFETY * static_snr,
                              max_residual=(max(followed) + min(lost)) / 2, residual_check_dps=GRADIENT_CHECK_DPS)
    diag = {"scenes": [f"{s}:{seed}" for s, seed in scenes], "static_snr_max": round(static_snr, 3),
            "ratio_median_10_200": round(1.0 / rate_gain, 5), "residual_followed_max": round(max(followed), 4),
            "residual_aliased_min": round(min(lost), 4), "rates_dps": list(GRADIENT_RATES)}
    return cal, diag


def _raw_trial(args):
    scene, axis, rate, seed = args
    cfg = PipelineConfig(calibration=Calibration.identity())
    return run_trial(scene, axis, rate, seed=seed, config=cfg)


def _static_motion(args):
    scene, seed = args
    cfg = PipelineConfig(calibration=Calibration.identity())
    r = run_trial(scene, 0.0, 0.0, seed=seed, duration_s=2.0, window_s=1.5, config=cfg)
    return r.motion_max


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--strict", action="store_true", help="dedicated calibration generators only")
    ap.add_argument("-o", "--out", type=Path, default=DEFAULT_OUT)
    ap.add_argument("--gradient-only", action="store_true",
                    help="refit only the gradient estimator's constants in an existing file")
    args = ap.parse_args(argv)
    if args.jobs < 1:
        print("make_calibration: --jobs must be >= 1", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    gradient, gradient_diag = fit_gradient(args.jobs)
    if args.gradient_only:
        try:
            doc = json.loads(args.out.read_text())
        except (OSError, ValueError) as exc:
            print(f"make_calibration: cannot read {args.out}: {exc}", file=sys.stderr)
            return 1
        doc["gradient"] = gradient.to_dict()
        doc.setdefault("diagnostics", {})["gradient"] = gradient_diag
        args.out.write_text(json.dumps(doc, indent=1) + "\n")
        print(f"wrote the gradient section of {args.out} in {time.perf_counter() - t0:.0f} s: {gradient}")
        return 0
    scenes = [(s, seed) for s in CALIBRATION for seed in (0, 1)]
    if not args.strict:
        scenes += [(s, 100) for s in ARTIFICIAL + NATURALISTIC]
    with ProcessPoolExecutor(args.jobs) as pool:
        axis_jobs = [(s, a, r, seed) for s, seed in scenes for a in AXES for r in AXIS_RATES]
        gain_jobs = [(s, a, GAIN_RATE, seed) for s, seed in scenes for a in AXES]
        curve_jobs = [(s, 0.0, r, seed) for s, seed in scenes for r in CURVE_RATES]
        axis_res = list(pool.map(_raw_trial, axis_jobs, chunksize=4))
        gain_res = list(pool.map(_raw_trial, gain_jobs, chunksize=4))
        curve_res = list(pool.map(_raw_trial, curve_jobs, chunksize=2))
        static = list(pool.map(_static_motion, scenes))

    crossings = np.array([[r.crossing_deg for r in axis_res if r.axis_true_deg == a] for a in AXES])
    found = np.isfinite(crossings).mean(axis=1)
    if np.any(found < 0.5):
        bad = ", ".join(f"{a:+.0f}" for a in AXES[found < 0.5])
        print(f"make_calibration: most trials at axis {bad} deg gave no single crossing; cannot calibrate",
              file=sys.stderr)
        return 1
    mean_crossing = np.nanmean(crossings, axis=1)
    cross_x, axis_y = crossing_table(AXES, crossings)

    gain_slopes = np.array([np.nanmean([r.slope for r in gain_res if r.axis_true_deg == a]) for a in AXES])
    gain = gain_slopes / gain_slopes.mean()

    curve = np.array([np.nanmean([r.slope for r in curve_res if r.rate_true_dps == rate]) for rate in CURVE_RATES])
    curve = curve / float(np.interp(0.0, AXES, gain))            # normalise to the roll axis' gain
    peak = int(np.argmax(curve))
    slope_x, rate_y = monotone_table(np.concatenate([[0.0], curve[:peak + 1]]),
                                          np.concatenate([[0.0], CURVE_RATES[:peak + 1]]))
    min_motion = NOISE_SAFETY * max(static)
    steep = np.array([np.nanmedian([r.steepness for r in curve_res if r.rate_true_dps == rate]) for rate in CURVE_RATES])
    k_sat = int(np.argmin(np.abs(CURVE_RATES - SATURATION_FACTOR * CURVE_RATES[peak])))
    saturation_steepness = float(steep[k_sat])

    cal = Calibration(crossing_deg=cross_x, axis_deg=axis_y, gain_axis_deg=AXES, gain=gain,
                      slope=slope_x, rate_dps=rate_y, min_motion=min_motion,
                      saturation_steepness=saturation_steepness, gradient=gradient, source="make_calibration")
    doc = {"description": "Sensor calibration generated by scripts/make_calibration.py from the simulator "
                          "on the calibration scenes only",
           "scenes": [f"{s}:{seed}" for s, seed in scenes], "strict": args.strict,
           "arithmetic": "float", **cal.to_dict(),
           "diagnostics": {"crossing_spread_deg": np.nanstd(crossings, axis=1).round(3).tolist(),
                           "trials_with_crossing": found.round(3).tolist(),
                           "curve_rates_dps": CURVE_RATES.tolist(), "curve_slope": curve.round(6).tolist(),
                           "peak_rate_dps": float(CURVE_RATES[peak]),
                           "curve_steepness": steep.round(6).tolist(), "static_motion": [round(m, 4) for m in static],
                           "noise_safety": NOISE_SAFETY, "gradient": gradient_diag,
                           "seconds": round(time.perf_counter() - t0, 1)}}
    args.out.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.out} in {time.perf_counter() - t0:.0f} s: velocity optimum {CURVE_RATES[peak]:.0f} deg/s, "
          f"motion floor {min_motion:.3g}, crossing bias at +-60 deg: "
          f"{np.interp(60, AXES, mean_crossing) - 60:+.1f} / {np.interp(-60, AXES, mean_crossing) + 60:+.1f} deg")
    return 0


if __name__ == "__main__":
    sys.exit(main())
