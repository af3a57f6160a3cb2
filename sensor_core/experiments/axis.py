"""Rotation-axis accuracy (paper 4.3, Table 1 and Fig. 9) and what changes it.

Table 1: per scene, 1-s rotations about equatorial axes -60..60 deg in 15 deg steps at 30..100
deg/s in 5 deg/s steps; each trial's estimate is the median of the valid axis estimates over its
last 0.5 s (sensor_core.trials); RMSD over the trials, float and fixed-point arithmetic, the raw
zero-crossing (what the paper reports) and our calibrated axis. Scenes are seed 0, which the
calibration never sees. Fig. 9: the estimate against the rate, 10..100 deg/s, for the paper's
seven real-world axes. Effects, on a coarser grid (rates 30, 50, 75, 100 deg/s): the coupling matrix
(raw crossing, and each matrix recalibrated on the calibration generators alone, the strict
set of scripts/make_calibration.py), sensor noise (none, 4x),
negative rates, controls (D without its sky, E without its trunks, sensor_core.scenes.CONTROLS)
and illumination changes during a rotation. Table 1 is repeated on two other panoramas of each
scene (seeds 1 and 2), to show how much of a scene's RMSD belongs to one panorama.

Two cameras (docs/conventions.md section 9): Table 1's sweep and Fig. 9's once more with the rig
of sensor_core.simulator.SimulatedRig (camera 1 looking backward), float arithmetic. Each trial
gives camera 0 alone (the one-camera trial, bit for bit), camera 1 alone and the fused body-frame
estimate of every rule of sensor_core.trials.FUSION_RULES, fused frame by frame and then reduced
over the window like a one-camera trial.

Paper vs gradient estimator: every trial gives both estimators from the same frames (the paper's
VS zero-crossing and this project's gradient least squares, sensor_core.egomotion), so each table
has the gradient's rows beside the paper's at no extra cost; with two cameras the gradient's fused
estimate is one fit of both cameras' sums (egomotion.fuse_sums). `summary["comparison"]` judges
both against COMPARISON_GOAL_RMSD (one camera, float and fixed; two cameras fused) and
FIXED_FLOAT_TOLERANCE_DEG. The coupling rows are the paper's alone: the gradient sums do not pass
through the VS network.
"""

from __future__ import annotations

import math

import numpy as np

from ..calibration import AXIS_SWEEP_DEG, AXIS_SWEEP_RATES_DPS, crossing_table
from ..scenes import ARTIFICIAL, CALIBRATION, CONTROLS, NATURALISTIC
from .tasks import COUPLINGS, ILLUMINATIONS, Task

NAME = "axis"
SCENES = ARTIFICIAL + NATURALISTIC
PAPER_RMSD = {"A": 3.00, "B": 3.65, "C": 4.59, "D": 9.01, "E": 14.44, "F": 18.42}
PAPER_CONTRAST = {"A": (1.39, 0.28, 0.19), "B": (1.36, 0.26, 0.17), "C": (1.38, 0.31, 0.16),
                  "D": (1.70, 0.17, 0.06), "E": (1.39, 0.20, 0.04), "F": (1.42, 0.20, 0.07)}
GOAL_RMSD = {**{s: 2.0 for s in ARTIFICIAL}, **{s: 4.0 for s in NATURALISTIC}}
FIG9_AXES = (-60.0, -30.0, -15.0, 0.0, 15.0, 30.0, 60.0)      # the paper's real-world axes
NOISE_LEVELS = (0.0, 4.0)                                     # x the paper's camera noise
ILLUMINATION_RATE = 60.0
ARITHMETICS = ("float", "fixed")
ESTIMATORS = ("paper", "gradient")
#: the goals of the comparison of the two estimators (the paper's issue-6 goals are GOAL_RMSD)
COMPARISON_GOAL_RMSD = {**{s: 1.5 for s in ARTIFICIAL}, **{s: 3.0 for s in NATURALISTIC}}
FIXED_FLOAT_TOLERANCE_DEG = 0.2           # |RMSD fixed - RMSD float| per scene


def sweep(quick: bool) -> dict:
    if quick:
        return {"scenes": ["A", "D"], "axes": [-60.0, 0.0, 45.0], "rates": [30.0, 100.0],
                "fig9_rates": [10.0, 30.0, 100.0], "fig9_axes": [-60.0, 0.0],
                "effect_axes": [0.0, 45.0], "effect_rates": [100.0], "illumination_scenes": ["A"],
                "illumination_axes": [0.0], "illuminations": list(ILLUMINATIONS)[:2],
                "other_seeds": [], "controls": ["D-no-sky"], "cal_scenes": ["cal-pink"], "cal_seeds": [0],
                "cal_axes": [-70.0, -35.0, 0.0, 35.0, 70.0], "cal_rates": [100.0]}
    return {"scenes": list(SCENES), "axes": np.arange(-60.0, 60.1, 15.0).tolist(),
            "rates": np.arange(30.0, 100.1, 5.0).tolist(), "fig9_rates": np.arange(10.0, 100.1, 5.0).tolist(),
            "fig9_axes": list(FIG9_AXES), "effect_axes": np.arange(-60.0, 60.1, 15.0).tolist(),
            "effect_rates": [30.0, 50.0, 75.0, 100.0], "illumination_scenes": list(SCENES),
            "illumination_axes": [-30.0, 0.0, 30.0], "illuminations": list(ILLUMINATIONS),
            "other_seeds": [1, 2], "controls": list(CONTROLS), "cal_scenes": list(CALIBRATION), "cal_seeds": [0, 1],
            "cal_axes": list(AXIS_SWEEP_DEG), "cal_rates": list(AXIS_SWEEP_RATES_DPS)}


def _trial(scene, axis, rate, arithmetic="float", coupling="shipped", noise=1.0, seed=0, cameras=1) -> Task:
    """Every variant parameter is spelled out, so equal trials of different groups are one task
    (cameras=1 drops out of the task: a one-camera trial is the trial it always was)."""
    return Task.make("trial", scene=scene, axis=axis, rate=rate, seed=seed, arithmetic=arithmetic,
                     coupling=coupling, noise=float(noise), cameras=cameras)


def _groups(s: dict) -> dict[str, list[Task]]:
    g = {"contrast": [Task.make("scene_contrast", scene=sc, seed=0) for sc in s["scenes"]]}
    for ar in ARITHMETICS:
        g[f"table-{ar}"] = [_trial(sc, a, r, arithmetic=ar) for sc in s["scenes"] for a in s["axes"] for r in s["rates"]]
    g["fig9"] = [_trial(sc, a, r) for sc in s["scenes"] for a in s["fig9_axes"] for r in s["fig9_rates"]]
    # two cameras, on the grids of Table 1 (float) and Fig. 9 (which share most of their trials)
    g["table-2cam"] = [_trial(sc, a, r, cameras=2) for sc in s["scenes"] for a in s["axes"] for r in s["rates"]]
    g["fig9-2cam"] = [_trial(sc, a, r, cameras=2) for sc in s["scenes"] for a in s["fig9_axes"] for r in s["fig9_rates"]]
    effect = [(sc, a, r) for sc in s["scenes"] for a in s["effect_axes"] for r in s["effect_rates"]]
    for c in COUPLINGS:
        g[f"coupling-{c}"] = [_trial(*x, coupling=c) for x in effect]
    for c in COUPLINGS:                  # each matrix gets its own crossing -> axis table (strict set)
        g[f"calibrate-{c}"] = [Task.make("trial", scene=sc, axis=a, rate=r, seed=seed, arithmetic="float",
                                         coupling=c, noise=1.0)
                               for sc in s["cal_scenes"] for seed in s["cal_seeds"] for a in s["cal_axes"]
                               for r in s["cal_rates"]]
    for n in (1.0, *NOISE_LEVELS):
        g[f"noise-{n:g}"] = [_trial(*x, noise=n) for x in effect]
    for seed in s["other_seeds"]:
        g[f"seed-{seed}"] = [_trial(sc, a, r, seed=seed) for sc in s["scenes"] for a in s["axes"] for r in s["rates"]]
        # the fusion rules on other panoramas too (coarser grid): a rule must not be chosen on seed 0 alone
        g[f"seed-{seed}-2cam"] = [_trial(*x, seed=seed, cameras=2) for x in effect]
    g["negative-rates"] = [_trial(sc, a, -r) for sc, a, r in effect]
    g["controls"] = [_trial(c, a, r) for c in s["controls"] for a in s["effect_axes"] for r in s["effect_rates"]]
    g["illumination"] = [Task.make("illumination", scene=sc, axis=a, rate=ILLUMINATION_RATE, change=ch, seed=0)
                         for sc in s["illumination_scenes"] for a in s["illumination_axes"] for ch in s["illuminations"]]
    return g


def plan(quick: bool) -> list[Task]:
    seen: dict[Task, None] = {}
    for tasks in _groups(sweep(quick)).values():
        seen.update(dict.fromkeys(tasks))
    return list(seen)


def rmsd(errors) -> float:
    e = np.asarray(errors, dtype=np.float64)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e ** 2))) if e.size else math.nan


def _scene_stats(results: dict, tasks: list[Task], scene: str, estimator: str = "paper") -> dict:
    """RMSD and the worst trial of one scene's trials; the paper's estimate (with its raw crossing)
    or the gradient's (a trial result's "gradient")."""
    rs = [(t.args, results[t] if estimator == "paper" else results[t]["gradient"]) for t in tasks
          if t.args["scene"] == scene]
    cal = [r["axis_deg"] - a["axis"] for a, r in rs]
    finite = [(abs(e), a) for e, (a, _) in zip(cal, rs) if math.isfinite(e)]
    worst = max(finite, key=lambda x: x[0]) if finite else (math.nan, {"axis": math.nan, "rate": math.nan})
    out = {"rmsd_deg": rmsd(cal), "trials": len(rs),
           "missing": int(sum(not math.isfinite(e) for e in cal)),
           "valid_frames": float(np.mean([r["valid_fraction"] for _, r in rs])) if rs else math.nan,
           "worst": {"axis": worst[1]["axis"], "rate": worst[1]["rate"], "abs_error_deg": worst[0]}}
    if estimator == "paper":
        out["raw_rmsd_deg"] = rmsd([r["crossing_deg"] - a["axis"] for a, r in rs])
    else:
        out["mean_error_deg"] = float(np.mean([e for e in cal if math.isfinite(e)])) if finite else math.nan
        out["abs_yaw_median_dps"] = float(np.nanmedian([abs(r["yaw_dps"]) for _, r in rs])) if rs else math.nan
    return out


def _same(a: dict, b: dict) -> bool:
    """Equal result dicts (nested ones too), NaN equal to NaN."""
    return a.keys() == b.keys() and all(
        (_same(x, y) if isinstance(x, dict) and isinstance(y, dict) else
         x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y)))
        for x, y in ((a[k], b[k]) for k in a))


def _two_camera_gradient_stats(results: dict, tasks: list[Task], scene: str) -> dict:
    """The gradient estimator on one scene's two-camera trials: camera 0, camera 1, the fused fit."""
    rs = [(t.args, results[t]) for t in tasks if t.args["scene"] == scene]
    truth = np.array([a["axis"] for a, _ in rs])
    e0 = np.array([r["cameras"][0]["gradient"]["axis_deg"] for _, r in rs]) - truth
    e1 = np.array([r["cameras"][1]["gradient"]["axis_deg"] for _, r in rs]) - truth
    ef = np.array([r["gradient"]["axis_deg"] for _, r in rs]) - truth
    both, finite = np.isfinite(e0) & np.isfinite(e1), np.isfinite(ef) & np.isfinite(e0)

    def cam(e):
        return {"rmsd_deg": rmsd(e), "mean_error_deg": float(np.nanmean(e)) if np.isfinite(e).any() else math.nan,
                "missing": int(np.sum(~np.isfinite(e)))}

    return {"trials": len(rs), "camera0": cam(e0), "camera1": cam(e1), "fused": cam(ef),
            "error_correlation": float(np.corrcoef(e0[both], e1[both])[0, 1]) if both.sum() > 2 else math.nan,
            "fused_better_than_camera0": float(np.mean(np.abs(ef[finite]) < np.abs(e0[finite]))) if finite.any() else math.nan,
            "both_fraction": float(np.mean([r["gradient"]["both_fraction"] for _, r in rs])) if rs else math.nan,
            "valid_frames": float(np.mean([r["gradient"]["valid_fraction"] for _, r in rs])) if rs else math.nan}


def _two_camera_stats(results: dict, tasks: list[Task], scene: str) -> dict:
    """Camera 0 alone, camera 1 alone and every fusion rule on one scene's two-camera trials."""
    rs = [(t.args, results[t]) for t in tasks if t.args["scene"] == scene]
    truth = np.array([a["axis"] for a, _ in rs])
    cams = [np.array([r["cameras"][i]["axis_deg"] for _, r in rs]) - truth for i in (0, 1)]
    rules = list(rs[0][1]["rules"]) if rs else []
    fused = {rule: np.array([r["rules"][rule]["axis_deg"] for _, r in rs]) - truth for rule in rules}
    e0, e1, ef = cams[0], cams[1], fused.get("shipped", np.array([]))
    both = np.isfinite(e0) & np.isfinite(e1)
    finite = np.isfinite(ef) & np.isfinite(e0)
    worst = int(np.nanargmax(np.abs(ef))) if np.isfinite(ef).any() else None
    slopes = [abs(r["cameras"][1]["slope"] / r["cameras"][0]["slope"]) for _, r in rs
              if r["cameras"][0]["slope"] and math.isfinite(r["cameras"][0]["slope"] * r["cameras"][1]["slope"])]
    def scale(e):                        # least-squares k in error = k * axis: a scale of the axis map
        ok = np.isfinite(e) & (truth != 0)
        return float(np.sum(e[ok] * truth[ok]) / np.sum(truth[ok] ** 2)) if ok.any() else math.nan

    identical = all(_same(r["cameras"][0], results[_trial(scene, a["axis"], a["rate"], seed=a["seed"])])
                    for a, r in rs if _trial(scene, a["axis"], a["rate"], seed=a["seed"]) in results)
    return {"trials": len(rs),
            "camera0": {"rmsd_deg": rmsd(e0), "mean_error_deg": float(np.nanmean(e0)) if both.any() else math.nan,
                        "scale_error": scale(e0), "missing": int(np.sum(~np.isfinite(e0)))},
            "camera1": {"rmsd_deg": rmsd(e1), "mean_error_deg": float(np.nanmean(e1)) if both.any() else math.nan,
                        "scale_error": scale(e1),
                        "raw_rmsd_deg": rmsd([r["cameras"][1]["crossing_deg"] - a["axis"] for a, r in rs]),
                        "missing": int(np.sum(~np.isfinite(e1)))},
            "fused": {rule: {"rmsd_deg": rmsd(e), "missing": int(np.sum(~np.isfinite(e)))} for rule, e in fused.items()},
            "error_correlation": float(np.corrcoef(e0[both], e1[both])[0, 1]) if both.sum() > 2 else math.nan,
            "fused_better_than_camera0": float(np.mean(np.abs(ef[finite]) < np.abs(e0[finite]))) if finite.any() else math.nan,
            "slope_ratio_1_to_0": float(np.median(slopes)) if slopes else math.nan,
            "both_fraction": float(np.mean([r["both_fraction"] for _, r in rs])) if rs else math.nan,
            "valid_frames": float(np.mean([r["valid_fraction"] for _, r in rs])) if rs else math.nan,
            "worst": ({"axis": rs[worst][0]["axis"], "rate": rs[worst][0]["rate"], "abs_error_deg": float(abs(ef[worst]))}
                      if worst is not None else {"axis": math.nan, "rate": math.nan, "abs_error_deg": math.nan}),
            "camera0_identical_to_one_camera": bool(identical)}


def summarise(results: dict, quick: bool) -> dict:
    s = sweep(quick)
    g = _groups(s)
    table = []
    for sc in s["scenes"]:
        contrast = results[Task.make("scene_contrast", scene=sc, seed=0)]
        row = {"scene": sc, "kind": "artificial" if sc in ARTIFICIAL else "naturalistic",
               "C_RMS": contrast["C_RMS"], "C_MAD": contrast["C_MAD"], "C_RAPS": contrast["C_RAPS"],
               "paper_contrast": PAPER_CONTRAST[sc], "paper_rmsd_deg": PAPER_RMSD[sc], "goal_deg": GOAL_RMSD[sc]}
        for ar in ARITHMETICS:
            row[ar] = _scene_stats(results, g[f"table-{ar}"], sc)
        row["meets_goal"] = bool(row["float"]["missing"] == 0 and row["float"]["rmsd_deg"] <= GOAL_RMSD[sc]
                                 and row["fixed"]["rmsd_deg"] <= GOAL_RMSD[sc])
        two = _two_camera_stats(results, g["table-2cam"], sc)
        two["meets_goal"] = bool(two["fused"]["shipped"]["missing"] == 0
                                 and two["fused"]["shipped"]["rmsd_deg"] <= GOAL_RMSD[sc])
        row["two_cameras"] = two
        row["gradient"] = {ar: _scene_stats(results, g[f"table-{ar}"], sc, "gradient") for ar in ARITHMETICS}
        row["gradient"]["two_cameras"] = _two_camera_gradient_stats(results, g["table-2cam"], sc)
        table.append(row)

    def fig9_of(cameras: int, estimator: str) -> dict:
        def axis_of(res):
            return res["axis_deg"] if estimator == "paper" else res["gradient"]["axis_deg"]
        return {sc: {f"{a:g}": [axis_of(results[_trial(sc, a, r, cameras=cameras)]) for r in s["fig9_rates"]]
                     for a in s["fig9_axes"]} for sc in s["scenes"]}

    fig9, fig9_fused = fig9_of(1, "paper"), fig9_of(2, "paper")
    fig9_gradient, fig9_gradient_fused = fig9_of(1, "gradient"), fig9_of(2, "gradient")
    effects = {}
    for name in [f"coupling-{c}" for c in COUPLINGS] + [f"noise-{n:g}" for n in (1.0, *NOISE_LEVELS)] + ["negative-rates"]:
        effects[name] = {sc: _scene_stats(results, g[name], sc) for sc in s["scenes"]}
    # the gradient sums do not pass through the VS network: of the effects, noise and the rate's sign
    gradient_effects = {name: {sc: _scene_stats(results, g[name], sc, "gradient") for sc in s["scenes"]}
                        for name in [f"noise-{n:g}" for n in (1.0, *NOISE_LEVELS)] + ["negative-rates"]}
    recalibrated = {}
    for c in COUPLINGS:
        trials = [(t.args, results[t]) for t in g[f"calibrate-{c}"]]
        crossings = [[r["crossing_deg"] for a, r in trials if a["axis"] == axis] for axis in s["cal_axes"]]
        cross_x, axis_y = crossing_table(s["cal_axes"], crossings)
        recal = {}
        for sc in s["scenes"]:
            errs = [float(np.interp(results[t]["crossing_deg"], cross_x, axis_y)) - t.args["axis"]
                    if math.isfinite(results[t]["crossing_deg"]) else math.nan
                    for t in g[f"coupling-{c}"] if t.args["scene"] == sc]
            recal[sc] = rmsd(errs)
        recalibrated[c] = recal
    for row in table:
        row["other_seeds"] = {str(seed): _scene_stats(results, g[f"seed-{seed}"], row["scene"])["rmsd_deg"]
                              for seed in s["other_seeds"]}
        row["two_cameras"]["other_seeds"] = {str(seed): _two_camera_stats(results, g[f"seed-{seed}-2cam"], row["scene"])
                                             for seed in s["other_seeds"]}
        row["gradient"]["other_seeds"] = {
            str(seed): {"rmsd_deg": _scene_stats(results, g[f"seed-{seed}"], row["scene"], "gradient")["rmsd_deg"],
                        "two_cameras": _two_camera_gradient_stats(results, g[f"seed-{seed}-2cam"], row["scene"])}
            for seed in s["other_seeds"]}
    controls = {c: {"base": CONTROLS[c], **_scene_stats(results, g["controls"], c),
                    "gradient": _scene_stats(results, g["controls"], c, "gradient")} for c in s["controls"]}
    illum = {}
    for ch in s["illuminations"]:
        if ch == "constant":
            continue
        pairs = [(t.args, results[t], results[Task.make("illumination", **{**t.args, "change": "constant"})])
                 for t in g["illumination"] if t.args["change"] == ch]
        illum[ch] = {"trials": len(pairs)}
        illum[ch].update(_illumination_windows(pairs, lambda r: r))
        illum[ch]["gradient"] = _illumination_windows(pairs, lambda r: r["gradient"])
    return {"sweep": s, "table": table, "fig9": fig9, "fig9_fused": fig9_fused,
            "fig9_gradient": fig9_gradient, "fig9_gradient_fused": fig9_gradient_fused,
            "effects": effects, "gradient_effects": gradient_effects, "illumination": illum, "controls": controls,
            "recalibrated": recalibrated, "comparison": _comparison(table),
            "paper": {"rmsd_deg": PAPER_RMSD, "contrast": PAPER_CONTRAST}, "goal_deg": GOAL_RMSD}


def _illumination_windows(pairs, estimate) -> dict:
    """Per window, the axis shift against constant light and the valid shares; `estimate` picks the
    estimator's windows of an illumination result (the paper's: the result itself)."""
    out = {}
    for w in ("before", "transient", "after"):
        shift = [abs(estimate(r)[w]["axis_deg"] - estimate(c)[w]["axis_deg"]) for _, r, c in pairs]
        err = [abs(estimate(r)[w]["axis_deg"] - a["axis"]) for a, r, _ in pairs]
        out[w] = {"valid_fraction": float(np.mean([estimate(r)[w]["valid_fraction"] for _, r, _ in pairs])),
                  "constant_valid_fraction": float(np.mean([estimate(c)[w]["valid_fraction"] for _, _, c in pairs])),
                  "median_shift_deg": float(np.nanmedian(shift)) if np.isfinite(shift).any() else math.nan,
                  "max_shift_deg": float(np.nanmax(shift)) if np.isfinite(shift).any() else math.nan,
                  "median_abs_error_deg": float(np.nanmedian(err)) if np.isfinite(err).any() else math.nan}
    return out


def _comparison(table: list[dict]) -> dict:
    """Paper vs gradient on Table 1's sweep against COMPARISON_GOAL_RMSD and FIXED_FLOAT_TOLERANCE_DEG:
    per scene and estimator the RMSD (float, fixed, two cameras fused), whether each goal is met, and,
    over all scenes, which goals each estimator meets and the measured figure where it misses."""
    scenes, met = {}, {}
    for estimator in ESTIMATORS:
        for r in table:
            sc, goal = r["scene"], COMPARISON_GOAL_RMSD[r["scene"]]
            st = r if estimator == "paper" else r["gradient"]
            two = (r["two_cameras"]["fused"]["shipped"] if estimator == "paper" else r["gradient"]["two_cameras"]["fused"])
            fl, fx = st["float"], st["fixed"]
            diff = fx["rmsd_deg"] - fl["rmsd_deg"]
            scenes.setdefault(sc, {"goal_deg": goal})[estimator] = {
                "float_deg": fl["rmsd_deg"], "fixed_deg": fx["rmsd_deg"], "two_cameras_deg": two["rmsd_deg"],
                "missing": {"float": fl["missing"], "fixed": fx["missing"], "two_cameras": two["missing"]},
                "fixed_minus_float_deg": diff,
                "meets_goal": bool(fl["missing"] == 0 and fx["missing"] == 0 and fl["rmsd_deg"] <= goal
                                   and fx["rmsd_deg"] <= goal),
                "meets_goal_two_cameras": bool(two["missing"] == 0 and two["rmsd_deg"] <= goal),
                "meets_fixed_float": bool(math.isfinite(diff) and abs(diff) <= FIXED_FLOAT_TOLERANCE_DEG)}
        mine = {sc: v[estimator] for sc, v in scenes.items()}
        met[estimator] = {
            "one_camera": all(v["meets_goal"] for v in mine.values()),
            "two_cameras": all(v["meets_goal_two_cameras"] for v in mine.values()),
            "fixed_float": all(v["meets_fixed_float"] for v in mine.values()),
            "missed_one_camera": {sc: max(v["float_deg"], v["fixed_deg"]) for sc, v in mine.items() if not v["meets_goal"]},
            "missed_two_cameras": {sc: v["two_cameras_deg"] for sc, v in mine.items() if not v["meets_goal_two_cameras"]},
            "missed_fixed_float": {sc: v["fixed_minus_float_deg"] for sc, v in mine.items() if not v["meets_fixed_float"]}}
    return {"goal_deg": dict(COMPARISON_GOAL_RMSD), "fixed_float_tolerance_deg": FIXED_FLOAT_TOLERANCE_DEG,
            "scenes": scenes, "met": met}


def text(summary: dict) -> str:
    lines = ["Axis accuracy (RMSD over the Table 1 sweep; raw = the paper's uncalibrated zero-crossing)",
             "scene kind          C_RMS C_MAD C_RAPS | raw    float  fixed  | paper  goal  "]
    for r in summary["table"]:
        lines.append(f"{r['scene']:5} {r['kind']:12}  {r['C_RMS']:5.2f} {r['C_MAD']:5.2f} {r['C_RAPS']:5.3f} | "
                     f"{r['float']['raw_rmsd_deg']:5.2f}° {r['float']['rmsd_deg']:5.2f}° {r['fixed']['rmsd_deg']:5.2f}° | "
                     f"{r['paper_rmsd_deg']:5.2f}° {r['goal_deg']:4.1f}°  {'ok' if r['meets_goal'] else 'MISSED'}")
    rules = list(summary["table"][0]["two_cameras"]["fused"]) if summary["table"] else []
    lines.append("Two cameras (float, the Table 1 sweep): RMSD of camera 0 alone, camera 1 alone, fused by each rule; "
                 "r = correlation of the cameras' errors")
    lines.append("scene  camera 0  camera 1 | " + " ".join(f"{rule:>9}" for rule in rules) + " |  r     both  goal")
    for r in summary["table"]:
        t = r["two_cameras"]
        lines.append(f"{r['scene']:5}  {t['camera0']['rmsd_deg']:6.2f}°  {t['camera1']['rmsd_deg']:6.2f}°  | "
                     + " ".join(f"{t['fused'][rule]['rmsd_deg']:8.2f}°" for rule in rules)
                     + f" | {t['error_correlation']:+5.2f} {100 * t['both_fraction']:4.0f}%  "
                     + ("ok" if t["meets_goal"] else "MISSED")
                     + ("" if t["camera0_identical_to_one_camera"] else "  camera 0 DIFFERS from the one-camera trial"))
    lines.append("Two cameras, gradient estimator: RMSD of camera 0 alone, camera 1 alone, one fit of both cameras' sums")
    for r in summary["table"]:
        t = r["gradient"]["two_cameras"]
        lines.append(f"{r['scene']:5}  {t['camera0']['rmsd_deg']:6.2f}°  {t['camera1']['rmsd_deg']:6.2f}°  | "
                     f"fused {t['fused']['rmsd_deg']:6.2f}° | r {t['error_correlation']:+5.2f}  both "
                     f"{100 * t['both_fraction']:4.0f}%  fused better than camera 0 in "
                     f"{100 * t['fused_better_than_camera0']:3.0f}% of trials")
    comp = summary.get("comparison")
    if comp:
        lines.append(f"Paper vs gradient estimator (RMSD over the Table 1 sweep; goals A-C <= "
                     f"{COMPARISON_GOAL_RMSD['A']:.1f}°, D-F <= {COMPARISON_GOAL_RMSD['D']:.1f}°, "
                     f"|fixed - float| <= {comp['fixed_float_tolerance_deg']:.1f}°)")
        lines.append("scene  goal  | paper: float  fixed  2 cams  | gradient: float  fixed  2 cams  |fixed-float| paper/gradient")
        for sc, v in comp["scenes"].items():
            p, q = v["paper"], v["gradient"]

            def mark(ok):
                return " " if ok else "!"
            lines.append(f"{sc:5} {v['goal_deg']:4.1f}° |  {p['float_deg']:6.2f}°{mark(p['meets_goal'])}"
                         f"{p['fixed_deg']:6.2f}° {p['two_cameras_deg']:6.2f}°{mark(p['meets_goal_two_cameras'])} |"
                         f"   {q['float_deg']:6.2f}°{mark(q['meets_goal'])}{q['fixed_deg']:6.2f}° "
                         f"{q['two_cameras_deg']:6.2f}°{mark(q['meets_goal_two_cameras'])} |"
                         f"  {abs(p['fixed_minus_float_deg']):4.2f}°{mark(p['meets_fixed_float'])} "
                         f"{abs(q['fixed_minus_float_deg']):4.2f}°{mark(q['meets_fixed_float'])}")
        for est, m in comp["met"].items():
            lines.append(f"  {est:8}: one camera {'met' if m['one_camera'] else 'MISSED'}, two cameras "
                         f"{'met' if m['two_cameras'] else 'MISSED'}, fixed vs float {'met' if m['fixed_float'] else 'MISSED'}"
                         "  (! marks a miss)")
    lines.append("effects (raw crossing RMSD / calibrated RMSD, coarser rate grid):")
    for name, per in summary["effects"].items():
        lines.append(f"  {name:18} " + "  ".join(f"{sc} {v['raw_rmsd_deg']:5.2f}/{v['rmsd_deg']:5.2f}" for sc, v in per.items()))
    for c, per in summary["recalibrated"].items():
        lines.append(f"  coupling-{c:9} recalibrated on the calibration generators: "
                     + "  ".join(f"{sc} {v:5.2f}" for sc, v in per.items()))
    for name, per in summary.get("gradient_effects", {}).items():
        lines.append(f"  gradient {name:9} " + "  ".join(f"{sc} {v['rmsd_deg']:5.2f}" for sc, v in per.items()))
    for c, v in summary["controls"].items():
        base = summary["effects"]["coupling-shipped"].get(v["base"], {}).get("rmsd_deg", math.nan)
        gbase = summary.get("gradient_effects", {}).get("noise-1", {}).get(v["base"], {}).get("rmsd_deg", math.nan)
        lines.append(f"  control {c:12} {v['rmsd_deg']:5.2f}° (with the feature: {base:5.2f}°); gradient "
                     f"{v['gradient']['rmsd_deg']:5.2f}° (with the feature: {gbase:5.2f}°)")
    for r in summary["table"]:
        if r["other_seeds"]:
            lines.append(f"  scene {r['scene']} on other panoramas: " + ", ".join(
                f"seed {k} {v:5.2f}°" for k, v in r["other_seeds"].items()) + "; gradient " + ", ".join(
                f"seed {k} {v['rmsd_deg']:5.2f}° (2 cams {v['two_cameras']['fused']['rmsd_deg']:5.2f}°)"
                for k, v in r["gradient"]["other_seeds"].items()))
    lines.append("illumination changes (axis shift against constant light, median/max, and valid share: "
                 "before / 0.25 s after / 2.5-3 s after):")
    for ch, v in summary["illumination"].items():
        for label, windows in (("paper", v), ("gradient", v.get("gradient"))):
            if windows is None:
                continue
            lines.append(f"  {ch:18} {label:8} " + "  ".join(
                f"{w} {windows[w]['median_shift_deg']:4.1f}/{windows[w]['max_shift_deg']:4.1f}° "
                f"{100 * windows[w]['valid_fraction']:3.0f}%" for w in ("before", "transient", "after")))
    return "\n".join(lines)
