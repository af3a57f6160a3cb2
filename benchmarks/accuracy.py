#!/usr/bin/env python3
"""Axis accuracy of the simulated sensor, as in the paper's Table 1.

For every scene, the camera rotates for 1 s about each axis from -60 to 60 deg in 15 deg steps at
each rate from 30 to 100 deg/s in 5 deg/s steps; each trial's estimate is the median of the valid
axis estimates over its last 0.5 s. Prints the axis RMSD per scene, the worst trial and the number
of trials without any estimate. Scenes A-F are never used to build the calibration.

--cameras 2 runs every trial on the two-camera rig (camera 1 looking backward, docs/conventions.md
section 9) and prints the RMSD of camera 0 alone (the same trials as with one camera, bit for bit),
camera 1 alone and the fused body-frame estimate (sensor_core.fusion.fuse), then the RMSD of every
fusion rule of sensor_core.trials.FUSION_RULES; the exit status then judges the fused estimate.

    python benchmarks/accuracy.py [--scenes A,B,C,D,E,F] [--arithmetic float|fixed] [--jobs 2]
                                  [--rate-step 5] [--calibration FILE] [--cameras 1|2] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from sensor_core import PipelineConfig
from sensor_core.experiments.axis import GOAL_RMSD as TARGET
from sensor_core.experiments.axis import PAPER_RMSD
from sensor_core.scenes import ARTIFICIAL, NATURALISTIC, SCENE_NAMES
from sensor_core.trials import FUSION_RULES, run_rig_trial, run_trial

AXES = np.arange(-60.0, 60.1, 15.0)


def _trial(args):
    scene, axis, rate, arithmetic, seed, calibration = args
    return run_trial(scene, axis, rate, seed=seed,
                     config=PipelineConfig(arithmetic=arithmetic, calibration=calibration))


def _rig_trial(args):
    scene, axis, rate, arithmetic, seed, calibration = args
    return run_rig_trial(scene, axis, rate, cameras=2, seed=seed,
                         config=PipelineConfig(arithmetic=arithmetic, calibration=calibration))


def _rmsd(err: np.ndarray) -> float:
    return float(np.sqrt(np.nanmean(err ** 2))) if np.isfinite(err).any() else math.nan


def _two_cameras(scenes, results, elapsed, args, n_rates) -> int:
    """The table for --cameras 2: camera 0, camera 1 and fused RMSD per scene, then every rule."""
    print(f"axis accuracy with two cameras, {args.arithmetic} arithmetic, calibration {args.calibration or 'shipped'}: "
          f"{len(AXES)} axes x {n_rates} rates per scene, 1 s trials, median of the last 0.5 s, fused frame by frame "
          f"({len(results)} two-camera trials in {elapsed:.0f} s)")
    print("scene  kind          camera 0  camera 1  fused    target  paper   worst fused trial       no estimate  "
          "both cameras  fused better than camera 0")
    summary, all_ok = {}, True
    for s in scenes:
        rs = [r for r in results if r.scene == s]
        truth = np.array([r.axis_true_deg for r in rs])
        cams = [np.array([r.cameras[i].axis_deg for r in rs]) - truth for i in (0, 1)]
        rules = {name: np.array([r.fused[name].axis_deg for r in rs]) - truth for name in FUSION_RULES}
        fused = rules["shipped"]
        missing = int(np.sum(~np.isfinite(fused)))
        worst = int(np.nanargmax(np.abs(fused))) if missing < len(rs) else 0
        target = TARGET.get(s, math.nan)
        rmsd = _rmsd(fused)
        ok = missing == 0 and (not math.isfinite(target) or rmsd <= target)
        all_ok &= ok
        both = float(np.mean([r.fused["shipped"].both_fraction for r in rs]))
        fin = np.isfinite(fused) & np.isfinite(cams[0])
        better = float(np.mean(np.abs(fused[fin]) < np.abs(cams[0][fin]))) if fin.any() else math.nan
        kind = "artificial" if s in ARTIFICIAL else "naturalistic" if s in NATURALISTIC else "other"
        summary[s] = {"camera0_rmsd_deg": _rmsd(cams[0]), "camera1_rmsd_deg": _rmsd(cams[1]),
                      "fused_rmsd_deg": {name: _rmsd(e) for name, e in rules.items()}, "missing": missing,
                      "trials": len(rs), "target_deg": target, "paper_deg": PAPER_RMSD.get(s), "both_fraction": both}
        print(f"{s:5}  {kind:12}  {_rmsd(cams[0]):6.2f}°  {_rmsd(cams[1]):6.2f}°  {rmsd:5.2f}°  {target:5.1f}°  "
              f"{PAPER_RMSD.get(s, math.nan):5.2f}°  {truth[worst]:+5.0f}° @ {rs[worst].rate_true_dps:3.0f}°/s -> "
              f"{truth[worst] + fused[worst]:+6.1f}°  {missing:6d}       {100 * both:5.1f} %      "
              f"{100 * better:5.1f} %  {'ok' if ok else 'MISSED'}")
    print("fused RMSD by rule (shipped = sensor_core.fusion.fuse):")
    print("rule        " + "  ".join(f"{s:>6}" for s in scenes))
    for name in FUSION_RULES:
        print(f"{name:10}  " + "  ".join(f"{summary[s]['fused_rmsd_deg'][name]:5.2f}°" for s in scenes))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"summary": summary, "trials": [
                {"scene": r.scene, "seed": r.seed, "axis_true_deg": r.axis_true_deg, "rate_true_dps": r.rate_true_dps,
                 "cameras": [{k: getattr(c, k) for k in c.__slots__} for c in r.cameras],
                 "fused": {name: {k: getattr(f, k) for k in f.__slots__} for name, f in r.fused.items()}}
                for r in results]}, fh, indent=1)
    return 0 if all_ok else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(ARTIFICIAL + NATURALISTIC))
    ap.add_argument("--arithmetic", default="float", choices=("float", "fixed"))
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--rate-step", type=float, default=5.0, help="rate step in deg/s (default 5)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--calibration", default=None, help="calibration JSON (default: the shipped one)")
    ap.add_argument("--cameras", type=int, default=1, choices=(1, 2),
                    help="2: the two-camera rig, camera 0, camera 1 and fused (default 1)")
    ap.add_argument("--json", default=None, help="also write the trials to this JSON file")
    args = ap.parse_args(argv)
    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    bad = [s for s in scenes if s not in SCENE_NAMES]
    if bad or args.jobs < 1 or args.rate_step <= 0:
        print(f"accuracy: unknown scene(s) {bad}; choose from {', '.join(SCENE_NAMES)}" if bad
              else "accuracy: --jobs and --rate-step must be positive", file=sys.stderr)
        return 2
    try:
        PipelineConfig(calibration=args.calibration)
    except ValueError as exc:
        print(f"accuracy: {exc}", file=sys.stderr)
        return 2
    rates = np.arange(30.0, 100.0 + 1e-9, args.rate_step)
    jobs = [(s, a, r, args.arithmetic, args.seed, args.calibration) for s in scenes for a in AXES for r in rates]
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        results = list(pool.map(_trial if args.cameras == 1 else _rig_trial, jobs, chunksize=3))
    elapsed = time.perf_counter() - t0
    if args.cameras == 2:
        return _two_cameras(scenes, results, elapsed, args, len(rates))
    print(f"axis accuracy, {args.arithmetic} arithmetic, calibration {args.calibration or 'shipped'}: {len(AXES)} axes x {len(rates)} rates per scene, "
          f"1 s trials, median of the last 0.5 s ({len(jobs)} trials in {elapsed:.0f} s)")
    print("scene  kind          RMSD    target  paper   worst trial             no estimate  valid frames")
    summary, all_ok = {}, True
    for s in scenes:
        rs = [r for r in results if r.scene == s]
        err = np.array([r.axis_deg - r.axis_true_deg for r in rs])
        missing = int(np.sum(~np.isfinite(err)))
        rmsd = float(np.sqrt(np.nanmean(err ** 2))) if missing < len(rs) else math.nan
        worst = max(rs, key=lambda r: abs(r.axis_deg - r.axis_true_deg) if math.isfinite(r.axis_deg) else 1e9)
        kind = "artificial" if s in ARTIFICIAL else "naturalistic" if s in NATURALISTIC else "other"
        target = TARGET.get(s, math.nan)
        ok = missing == 0 and (not math.isfinite(target) or rmsd <= target)
        all_ok &= ok
        summary[s] = {"rmsd_deg": rmsd, "missing": missing, "trials": len(rs), "target_deg": target,
                      "paper_deg": PAPER_RMSD.get(s), "valid_frames": float(np.mean([r.valid_fraction for r in rs]))}
        print(f"{s:5}  {kind:12}  {rmsd:5.2f}°  {target:5.1f}°  {PAPER_RMSD.get(s, math.nan):5.2f}°  "
              f"{worst.axis_true_deg:+5.0f}° @ {worst.rate_true_dps:3.0f}°/s -> {worst.axis_deg:+6.1f}°  "
              f"{missing:6d}       {100 * summary[s]['valid_frames']:5.1f} %  {'ok' if ok else 'MISSED'}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"summary": summary, "trials": [{k: getattr(r, k) for k in r.__slots__} for r in results]},
                      fh, indent=1)
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
