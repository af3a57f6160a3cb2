#!/usr/bin/env python3
"""Axis accuracy of the simulated sensor, as in the paper's Table 1, for both rotation estimators.

For every scene, the camera rotates for 1 s about each axis from -60 to 60 deg in 15 deg steps at
each rate from 30 to 100 deg/s in 5 deg/s steps; each trial's estimate is the median of the valid
axis estimates over its last 0.5 s. Prints the axis RMSD per scene, the worst trial and the number
of trials without any estimate. Scenes A-F are never used to build the calibration.

Every trial makes both estimates from the same frames (sensor_core.trials): the paper's (the VS
profile's zero-crossing, judged against its targets of sensor_core.experiments.axis.GOAL_RMSD) and
the gradient estimator's (sensor_core.egomotion, the pipeline's default, judged against the
comparison's goals of sensor_core.experiments.axis.COMPARISON_GOAL_RMSD). --estimator picks which
tables are printed; with "both" (the default) a table of the two side by side follows. The exit
status judges the gradient estimator whenever it is printed, the paper's with --estimator paper.

--cameras 2 runs every trial on the two-camera rig (camera 1 looking backward, docs/conventions.md
section 9) and prints the RMSD of camera 0 alone (the same trials as with one camera, bit for bit),
camera 1 alone and the fused body-frame estimate: the paper's by sensor_core.fusion.fuse (then the
RMSD of every fusion rule of sensor_core.trials.FUSION_RULES), the gradient's by one fit of both
cameras' sums (sensor_core.egomotion.fuse_sums); the exit status then judges the fused estimate.

    python benchmarks/accuracy.py [--scenes A,B,C,D,E,F] [--arithmetic float|fixed] [--jobs 2]
                                  [--rate-step 5] [--calibration FILE] [--cameras 1|2]
                                  [--estimator gradient|paper|both] [--json FILE]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from sensor_core import PipelineConfig
from sensor_core.experiments.axis import COMPARISON_GOAL_RMSD
from sensor_core.experiments.axis import GOAL_RMSD as TARGET
from sensor_core.experiments.axis import PAPER_RMSD
from sensor_core.scenes import ARTIFICIAL, NATURALISTIC, SCENE_NAMES
from sensor_core.trials import FUSION_RULES, run_rig_trial, run_trial

AXES = np.arange(-60.0, 60.1, 15.0)
ESTIMATORS = ("paper", "gradient")
#: each estimator's targets: the paper's issue-6 goals, the comparison's goals for the gradient
TARGETS = {"paper": TARGET, "gradient": COMPARISON_GOAL_RMSD}
LABEL = {"paper": "the paper's estimator (VS zero-crossing)", "gradient": "the gradient estimator (least squares)"}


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


def _axis(result, estimator: str) -> float:
    """A one-camera TrialResult's axis estimate of one estimator."""
    return result.axis_deg if estimator == "paper" else result.gradient.axis_deg


def _kind(s: str) -> str:
    return "artificial" if s in ARTIFICIAL else "naturalistic" if s in NATURALISTIC else "other"


def _one_camera(scenes, results, estimator: str) -> tuple[dict, bool]:
    """One estimator's table with one camera: RMSD, worst trial, trials without an estimate."""
    targets = TARGETS[estimator]
    print(f"{LABEL[estimator]}:")
    print("scene  kind          RMSD    target  paper   worst trial             no estimate  valid frames")
    summary, all_ok = {}, True
    for s in scenes:
        rs = [r for r in results if r.scene == s]
        err = np.array([_axis(r, estimator) - r.axis_true_deg for r in rs])
        missing = int(np.sum(~np.isfinite(err)))
        rmsd = _rmsd(err)
        worst = rs[int(np.nanargmax(np.abs(err)))] if missing < len(rs) else rs[0]
        target = targets.get(s, math.nan)
        ok = missing == 0 and (not math.isfinite(target) or rmsd <= target)
        all_ok &= ok
        valid = float(np.mean([r.valid_fraction if estimator == "paper" else r.gradient.valid_fraction for r in rs]))
        summary[s] = {"rmsd_deg": rmsd, "missing": missing, "trials": len(rs), "target_deg": target,
                      "paper_deg": PAPER_RMSD.get(s), "valid_frames": valid}
        print(f"{s:5}  {_kind(s):12}  {rmsd:5.2f}°  {target:5.1f}°  {PAPER_RMSD.get(s, math.nan):5.2f}°  "
              f"{worst.axis_true_deg:+5.0f}° @ {worst.rate_true_dps:3.0f}°/s -> {_axis(worst, estimator):+6.1f}°  "
              f"{missing:6d}       {100 * valid:5.1f} %  {'ok' if ok else 'MISSED'}")
    return summary, all_ok


def _two_cameras(scenes, results, estimator: str) -> tuple[dict, bool]:
    """One estimator's table with two cameras: camera 0, camera 1 and fused RMSD per scene (the
    paper's: then every fusion rule)."""
    targets = TARGETS[estimator]
    print(f"{LABEL[estimator]}, two cameras:")
    print("scene  kind          camera 0  camera 1  fused    target  paper   worst fused trial       no estimate  "
          "both cameras  fused better than camera 0")
    summary, all_ok = {}, True
    for s in scenes:
        rs = [r for r in results if r.scene == s]
        truth = np.array([r.axis_true_deg for r in rs])
        cams = [np.array([_axis(r.cameras[i], estimator) for r in rs]) - truth for i in (0, 1)]
        if estimator == "paper":
            rules = {name: np.array([r.fused[name].axis_deg for r in rs]) - truth for name in FUSION_RULES}
            fused = rules["shipped"]
            both = float(np.mean([r.fused["shipped"].both_fraction for r in rs]))
        else:
            rules = {}
            fused = np.array([r.fused_gradient.axis_deg for r in rs]) - truth
            both = float(np.mean([r.fused_gradient.both_fraction for r in rs]))
        missing = int(np.sum(~np.isfinite(fused)))
        worst = int(np.nanargmax(np.abs(fused))) if missing < len(rs) else 0
        target = targets.get(s, math.nan)
        rmsd = _rmsd(fused)
        ok = missing == 0 and (not math.isfinite(target) or rmsd <= target)
        all_ok &= ok
        fin = np.isfinite(fused) & np.isfinite(cams[0])
        better = float(np.mean(np.abs(fused[fin]) < np.abs(cams[0][fin]))) if fin.any() else math.nan
        summary[s] = {"camera0_rmsd_deg": _rmsd(cams[0]), "camera1_rmsd_deg": _rmsd(cams[1]), "fused_rmsd_deg": rmsd,
                      "missing": missing, "trials": len(rs), "target_deg": target, "paper_deg": PAPER_RMSD.get(s),
                      "both_fraction": both}
        if rules:
            summary[s]["rules_rmsd_deg"] = {name: _rmsd(e) for name, e in rules.items()}
        print(f"{s:5}  {_kind(s):12}  {_rmsd(cams[0]):6.2f}°  {_rmsd(cams[1]):6.2f}°  {rmsd:5.2f}°  {target:5.1f}°  "
              f"{PAPER_RMSD.get(s, math.nan):5.2f}°  {truth[worst]:+5.0f}° @ {rs[worst].rate_true_dps:3.0f}°/s -> "
              f"{truth[worst] + fused[worst]:+6.1f}°  {missing:6d}       {100 * both:5.1f} %      "
              f"{100 * better:5.1f} %  {'ok' if ok else 'MISSED'}")
    if estimator == "paper":
        print("fused RMSD by rule (shipped = sensor_core.fusion.fuse):")
        print("rule        " + "  ".join(f"{s:>6}" for s in scenes))
        for name in FUSION_RULES:
            print(f"{name:10}  " + "  ".join(f"{summary[s]['rules_rmsd_deg'][name]:5.2f}°" for s in scenes))
    return summary, all_ok


def _comparison(scenes, summaries: dict, cameras: int) -> None:
    """Both estimators side by side against the comparison's goals."""
    key = "rmsd_deg" if cameras == 1 else "fused_rmsd_deg"
    print(f"paper vs gradient ({'one camera' if cameras == 1 else 'two cameras, fused'}; goals of the comparison):")
    print("scene  goal    paper    gradient")
    for s in scenes:
        goal = COMPARISON_GOAL_RMSD.get(s, math.nan)
        cells = []
        for est in ESTIMATORS:
            v = summaries[est][s]
            ok = v["missing"] == 0 and v[key] <= goal
            cells.append(f"{v[key]:6.2f}°{' ' if ok else '!'}")
        print(f"{s:5}  {goal:4.1f}°  " + "  ".join(cells))
    print("(! : the goal is missed, or a trial had no estimate)")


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
    ap.add_argument("--estimator", default="both", choices=("gradient", "paper", "both"),
                    help="whose tables to print (both: each, then side by side; default both)")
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
    shown = ESTIMATORS if args.estimator == "both" else (args.estimator,)
    print(f"axis accuracy{' with two cameras' if args.cameras == 2 else ''}, {args.arithmetic} arithmetic, "
          f"calibration {args.calibration or 'shipped'}: {len(AXES)} axes x {len(rates)} rates per scene, 1 s trials, "
          f"median of the last 0.5 s{', fused frame by frame' if args.cameras == 2 else ''} "
          f"({len(jobs)} {'two-camera ' if args.cameras == 2 else ''}trials in {elapsed:.0f} s; both estimators "
          "from the same frames)")
    summaries, verdicts = {}, {}
    for est in shown:
        table = _one_camera if args.cameras == 1 else _two_cameras
        summaries[est], verdicts[est] = table(scenes, results, est)
    if len(shown) == 2:
        _comparison(scenes, summaries, args.cameras)
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"summary": summaries, "trials": [dataclasses.asdict(r) for r in results]}, fh, indent=1,
                      default=float)
    return 0 if verdicts.get("gradient", verdicts.get("paper")) else 1


if __name__ == "__main__":
    sys.exit(main())
