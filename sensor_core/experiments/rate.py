"""Rotation-rate response (paper 4.4, Fig. 10) and the rate estimate's error, for both estimators.

The camera rolls (rotation about the rostro-caudal axis, axis 0 deg) at rates from 10 to 2000
deg/s (the paper's 10..1000 on a log grid, and three more steps to 2000, where the gradient
estimator's range flag must fire). Trials differ in the scene's panorama (generator seeds 0..3 of
each scene; the calibration uses seed 100), so the spread covers texture, like the paper's repeated
trials. Per rate: the slope at the zero-crossing (the paper's raw rate signal, bell-shaped) and the
paper's calibrated rate, whose map covers the lower branch of the bell only; beyond it the estimate
is flagged saturated. Every trial also gives the gradient estimator's rate (sensor_core.egomotion,
the pipeline's default; the same frames): its raw least-squares rate, flagged or not, and the rate
it reports. The same rolls with two cameras (sensor_core.simulator.SimulatedRig, camera 1 looking
backward): the paper's fused body-frame rate of each rule of sensor_core.trials.FUSION_RULES and the
gradient's fused fit (egomotion.fuse_sums), beside camera 0 alone (the one-camera trial) and
camera 1 alone.

Goals of the comparison (GOALS): the median relative error over 10..200 deg/s at most 20 % on
every scene; the response monotone to at least 500 deg/s, and beyond that monotone or flagged.
`monotone_to_dps` of a panorama's series is the rate up to which its reported (unflagged) readings
rise with the true rate, every one above all readings at lower rates (a withheld reading does not
break it); `unflagged_beyond` counts the readings past that point that are not withheld, i.e. that
a slower rotation could have given. A scene meets the goal if on every panorama monotone_to_dps >=
500 and nothing is unflagged beyond it.
"""

from __future__ import annotations

import math

import numpy as np

from .tasks import Task
from .velocity import log_peak

NAME = "rate"
SCENES = ("A", "B", "C", "D", "E", "F")
PAPER = {"peak_range_dps": (100.0, 251.0), "trials": 22}
ERROR_RANGE_DPS = (10.0, 200.0)
FAST_DPS = 400.0          # well beyond every scene's optimum: the paper's estimate should be flagged there
ESTIMATORS = ("paper", "gradient")
#: the comparison's goals: median |relative error| over ERROR_RANGE_DPS, and the rate up to which
#: the response must be monotone (beyond it: monotone or flagged)
GOALS = {"median_abs_rel_error": 0.20, "monotone_to_dps": 500.0, "max_valid_error": 0.20}


def sweep(quick: bool) -> dict:
    if quick:
        return {"scenes": ["A", "D"], "rates": [10.0, 50.0, 150.0, 400.0, 600.0, 1000.0, 2000.0], "seeds": [0, 1]}
    # the paper's grid (10^(1 + k/10), 10..1000) and on to 2000 in three steps of the same size
    rates = np.round(np.geomspace(10.0, 1000.0, 21), 1).tolist() + np.round(np.geomspace(1000.0, 2000.0, 4)[1:], 1).tolist()
    return {"scenes": list(SCENES), "rates": rates, "seeds": [0, 1, 2, 3]}


def _task(scene, rate, seed, cameras=1) -> Task:
    return Task.make("trial", scene=scene, axis=0.0, rate=rate, seed=seed, arithmetic="float",
                     coupling="shipped", noise=1.0, cameras=cameras)


def plan(quick: bool) -> list[Task]:
    s = sweep(quick)
    return [_task(sc, r, seed, cameras) for cameras in (1, 2)
            for sc in s["scenes"] for seed in s["seeds"] for r in s["rates"]]


def monotone_range(est: np.ndarray, rates: np.ndarray) -> dict:
    """How far the reported rate rises with the true rate: est (rates x panoramas), NaN where withheld.

    Per panorama, walking up the rates over the readings that are not withheld: monotone_to is the
    rate of the last reading above every earlier one before the first that is not (a reading a
    slower rotation gave too); every reading from that first one on counts as unflagged beyond the
    monotone range. Returns the worst panorama's monotone_to_dps (0 if a panorama reads nothing),
    each panorama's, the count of unflagged readings beyond, and flagged_from_dps: the lowest rate
    from which on every panorama's reading is withheld (NaN if some reading at the last rate is not)."""
    per, beyond = [], 0
    for j in range(est.shape[1]):
        top, reach, broken = -math.inf, 0.0, False
        for rate, e in zip(rates, est[:, j]):
            if not math.isfinite(e):
                continue
            if broken or e <= top:
                broken = True
                beyond += 1
                continue
            top, reach = e, float(rate)
        per.append(reach)
    withheld = ~np.isfinite(est).any(axis=1)
    flagged_from = math.nan
    for i in range(len(rates) - 1, -1, -1):
        if not withheld[i]:
            break
        flagged_from = float(rates[i])
    return {"monotone_to_dps": float(min(per)) if per else math.nan, "monotone_to_per_panorama_dps": per,
            "unflagged_beyond": int(beyond), "flagged_from_dps": flagged_from}


def _rate_stats(est: np.ndarray, rates: np.ndarray) -> dict:
    """The rate estimate against the truth: est (rates x trials), body frame, NaN where withheld;
    with the comparison's goals judged."""
    lo, hi = ERROR_RANGE_DPS
    in_range = (rates >= lo) & (rates <= hi)
    rel = (est[in_range] / rates[in_range, None]) - 1.0
    finite = rel[np.isfinite(rel)]
    fast = rates >= FAST_DPS
    out = {"median_ratio": float(np.median(finite + 1.0)) if finite.size else math.nan,
           "median_abs_rel_error": float(np.median(np.abs(finite))) if finite.size else math.nan,
           "rate_valid": float(np.isfinite(est[in_range]).mean()) if in_range.any() else math.nan,
           "flagged_fast": float((~np.isfinite(est[fast])).mean()) if np.any(fast) else math.nan,
           "abs_rel_errors": np.abs(finite).tolist(), **monotone_range(est, rates)}
    every = np.abs(est / rates[:, None] - 1.0)           # every reading not withheld, at every rate
    every = every[np.isfinite(every)]
    out["max_valid_error"] = float(every.max()) if every.size else math.nan
    return _judge(out)


def _judge(stats: dict) -> dict:
    """The comparison's goals on one estimate's stats: meets_error, meets_monotone."""
    e = stats["median_abs_rel_error"]
    stats["meets_error"] = bool(math.isfinite(e) and e <= GOALS["median_abs_rel_error"])
    stats["meets_monotone"] = bool(stats["monotone_to_dps"] >= GOALS["monotone_to_dps"] and stats["unflagged_beyond"] == 0)
    worst = stats.get("max_valid_error", math.nan)
    stats["meets_valid_error"] = bool(math.isfinite(worst) and worst <= GOALS["max_valid_error"])
    return stats


def _two_cameras(results: dict, s: dict, sc: str) -> dict:
    """The paper's estimate on the rig: camera 0, camera 1 and each fusion rule."""
    rates = np.array(s["rates"])
    rig = [[results[_task(sc, r, seed, 2)] for seed in s["seeds"]] for r in rates]
    # camera 1 alone, in the body frame: its own-frame rate negated
    per = {"camera0": np.array([[t["cameras"][0]["rate_dps"] for t in row] for row in rig]),
           "camera1": np.array([[-t["cameras"][1]["rate_dps"] for t in row] for row in rig])}
    for rule in rig[0][0]["rules"]:
        per[f"fused-{rule}"] = np.array([[t["rules"][rule]["rate_dps"] for t in row] for row in rig])
    out = {name: _rate_stats(est, rates) for name, est in per.items()}
    m, sd = _nan_stats(per["fused-shipped"])
    out["fused_rate_mean"], out["fused_rate_std"] = m, sd
    return out


def _two_cameras_gradient(results: dict, s: dict, sc: str) -> dict:
    """The gradient estimator on the rig: camera 0, camera 1 (body frame) and the fused fit."""
    rates = np.array(s["rates"])
    rig = [[results[_task(sc, r, seed, 2)] for seed in s["seeds"]] for r in rates]
    per = {"camera0": np.array([[t["cameras"][0]["gradient"]["rate_dps"] for t in row] for row in rig]),
           "camera1": np.array([[-t["cameras"][1]["gradient"]["rate_dps"] for t in row] for row in rig]),
           "fused": np.array([[t["gradient"]["rate_dps"] for t in row] for row in rig])}
    out = {name: _rate_stats(est, rates) for name, est in per.items()}
    out["fused_rate_mean"], out["fused_rate_std"] = _nan_stats(per["fused"])
    return out


def _nan_stats(a: np.ndarray) -> tuple[list, list]:
    mean, std = [], []
    for row in a:
        v = row[np.isfinite(row)]
        mean.append(float(v.mean()) if v.size else None)
        std.append(float(v.std()) if v.size else None)
    return mean, std


def _gradient_scene(results: dict, s: dict, sc: str) -> dict:
    """One camera's gradient estimate on one scene: the reported rate, the raw fit, the flags."""
    rates = np.array(s["rates"])
    g = [[results[_task(sc, r, seed)]["gradient"] for seed in s["seeds"]] for r in rates]
    est = np.array([[t["rate_dps"] for t in row] for row in g])
    raw = np.array([[t["raw_rate_dps"] for t in row] for row in g])
    out = _rate_stats(est, rates)
    out["rate_mean"], out["rate_std"] = _nan_stats(est)
    out["raw_rate_mean"], out["raw_rate_std"] = _nan_stats(raw)
    out["withheld"] = [float(np.mean(~np.isfinite(row))) for row in est]     # share of panoramas, per rate
    out["beyond_fraction"] = [float(np.mean([t["beyond_fraction"] for t in row])) for row in g]   # of frames
    out["snr_median"] = [float(np.nanmedian([t["snr"] for t in row])) for row in g]
    out["residual_median"] = [float(np.nanmedian([t["residual"] for t in row])) for row in g]
    lo, hi = ERROR_RANGE_DPS             # the yaw a roll leaves at 0, where the fit follows the rotation
    out["abs_yaw_max_dps"] = float(np.nanmax(np.abs([[t["yaw_dps"] for t in row] for r, row in zip(rates, g)
                                                     if lo <= r <= hi] or [[math.nan]])))
    return out


def summarise(results: dict, quick: bool) -> dict:
    s = sweep(quick)
    rates = np.array(s["rates"])
    lo, hi = ERROR_RANGE_DPS
    in_range = (rates >= lo) & (rates <= hi)
    per_scene, all_rel = {}, []
    for sc in s["scenes"]:
        slope = np.array([[abs(results[_task(sc, r, seed)]["slope"]) for seed in s["seeds"]] for r in rates])
        est = np.array([[results[_task(sc, r, seed)]["rate_dps"] for seed in s["seeds"]] for r in rates])
        s_mean, s_std = _nan_stats(slope)
        e_mean, e_std = _nan_stats(est)
        peaks = [log_peak(rates, slope[:, j]) for j in range(slope.shape[1]) if np.all(np.isfinite(slope[:, j]))]
        rel = (est[in_range] / rates[in_range, None]) - 1.0
        finite = rel[np.isfinite(rel)]
        all_rel.extend(finite.tolist())
        every = np.abs(est / rates[:, None] - 1.0)
        every = every[np.isfinite(every)]
        paper = _judge({"median_abs_rel_error": float(np.median(np.abs(finite))) if finite.size else math.nan,
                        "max_valid_error": float(every.max()) if every.size else math.nan,
                        **monotone_range(est, rates)})
        per_scene[sc] = {
            "slope_mean": s_mean, "slope_std": s_std, "rate_mean": e_mean, "rate_std": e_std,
            "peak_dps": float(np.median(peaks)) if peaks else math.nan,
            "peak_range_dps": [float(min(peaks)), float(max(peaks))] if peaks else [math.nan, math.nan],
            "rate_valid": float(np.isfinite(est[in_range]).mean()),
            "flagged_fast": float((~np.isfinite(est[rates >= FAST_DPS])).mean()) if np.any(rates >= FAST_DPS) else math.nan,
            "median_ratio": float(np.median(finite + 1.0)) if finite.size else math.nan,
            "median_abs_rel_error": paper["median_abs_rel_error"],
            "monotone_to_dps": paper["monotone_to_dps"], "monotone_to_per_panorama_dps": paper["monotone_to_per_panorama_dps"],
            "unflagged_beyond": paper["unflagged_beyond"], "flagged_from_dps": paper["flagged_from_dps"],
            "meets_error": paper["meets_error"], "meets_monotone": paper["meets_monotone"],
            "max_valid_error": paper["max_valid_error"], "meets_valid_error": paper["meets_valid_error"],
            "two_cameras": _two_cameras(results, s, sc),
            "gradient": _gradient_scene(results, s, sc),
            "two_cameras_gradient": _two_cameras_gradient(results, s, sc),
        }
    a = np.abs(np.array(all_rel))
    g_all = np.array([x for v in per_scene.values() for x in v["gradient"]["abs_rel_errors"]])
    two = _pooled(per_scene, "two_cameras")
    two_g = _pooled(per_scene, "two_cameras_gradient")
    for v in per_scene.values():
        v["gradient"].pop("abs_rel_errors", None)
        for key in ("two_cameras", "two_cameras_gradient"):
            for stats in v[key].values():
                if isinstance(stats, dict):
                    stats.pop("abs_rel_errors", None)
    return {"sweep": s, "scenes": per_scene, "error_range_dps": list(ERROR_RANGE_DPS), "fast_dps": FAST_DPS,
            "overall": _pooled_stats(a), "gradient_overall": _pooled_stats(g_all),
            "two_cameras": two, "two_cameras_gradient": two_g,
            "comparison": _comparison(per_scene),
            "goals": dict(GOALS),
            "paper": {"peak_range_dps": list(PAPER["peak_range_dps"]), "trials": PAPER["trials"]}}


def _pooled_stats(e: np.ndarray) -> dict:
    return {"median_abs_rel_error": float(np.median(e)) if e.size else math.nan,
            "p90_abs_rel_error": float(np.percentile(e, 90)) if e.size else math.nan, "estimates": int(e.size)}


def _pooled(per_scene: dict, key: str) -> dict:
    """Every scene's errors of each estimate of per_scene[sc][key], pooled."""
    first = next(iter(per_scene.values()), None)
    if first is None:
        return {}
    return {name: _pooled_stats(np.array([x for v in per_scene.values() for x in v[key][name]["abs_rel_errors"]]))
            for name in first[key] if not name.startswith("fused_rate")}


#: the estimates the comparison judges: (estimator, cameras) -> where its stats are in a scene's summary
COMPARED = {("paper", 1): lambda v: v, ("gradient", 1): lambda v: v["gradient"],
            ("paper", 2): lambda v: v["two_cameras"]["fused-shipped"],
            ("gradient", 2): lambda v: v["two_cameras_gradient"]["fused"]}


def _comparison(per_scene: dict) -> dict:
    """Paper vs gradient, one camera and two (fused), against GOALS, per scene and over all scenes."""
    out = {}
    for (estimator, cameras), where in COMPARED.items():
        rows = {}
        for sc, v in per_scene.items():
            st = where(v)
            rows[sc] = {k: st[k] for k in ("median_ratio", "median_abs_rel_error", "rate_valid", "flagged_fast",
                                           "monotone_to_dps", "unflagged_beyond", "flagged_from_dps",
                                           "max_valid_error", "meets_error", "meets_monotone",
                                           "meets_valid_error") if k in st}
        out[f"{estimator}-{cameras}"] = {
            "estimator": estimator, "cameras": cameras, "scenes": rows,
            "meets_error": bool(rows) and all(r["meets_error"] for r in rows.values()),
            "meets_monotone": bool(rows) and all(r["meets_monotone"] for r in rows.values()),
            "meets_valid_error": bool(rows) and all(r.get("meets_valid_error", False) for r in rows.values()),
            "missed_valid_error": {sc: r.get("max_valid_error", math.nan) for sc, r in rows.items()
                                   if not r.get("meets_valid_error", False)},
            "missed_error": {sc: r["median_abs_rel_error"] for sc, r in rows.items() if not r["meets_error"]},
            "missed_monotone": {sc: {"monotone_to_dps": r["monotone_to_dps"], "unflagged_beyond": r["unflagged_beyond"]}
                                for sc, r in rows.items() if not r["meets_monotone"]}}
    return out


def _pct(v) -> str:
    return f"{100 * v:4.0f}%" if isinstance(v, float) and math.isfinite(v) else "   –"


def text(summary: dict) -> str:
    lo, hi = summary["error_range_dps"]
    lines = [f"Rate response (roll, {len(summary['sweep']['seeds'])} panoramas per scene); "
             f"paper peaks {summary['paper']['peak_range_dps'][0]:.0f}..{summary['paper']['peak_range_dps'][1]:.0f} °/s",
             f"scene  slope peak (range over trials)   estimate/true over {lo:.0f}..{hi:.0f} °/s: median ratio, "
             f"median |error|, valid; flagged saturated at >= {summary['fast_dps']:.0f} °/s"]
    for sc, v in summary["scenes"].items():
        lines.append(f"{sc:5}  {v['peak_dps']:6.0f} °/s ({v['peak_range_dps'][0]:.0f}..{v['peak_range_dps'][1]:.0f})"
                     f"            {v['median_ratio']:5.2f}  {100 * v['median_abs_rel_error']:5.0f} %  "
                     f"{100 * v['rate_valid']:4.0f} %   {100 * v['flagged_fast']:4.0f} %")
    o = summary["overall"]
    lines.append(f"all scenes: median |error| {100 * o['median_abs_rel_error']:.0f} %, "
                 f"90th percentile {100 * o['p90_abs_rel_error']:.0f} % ({o['estimates']} estimates)")
    two = summary.get("two_cameras", {})
    if two:
        lines.append(f"Two cameras (body-frame rate over {lo:.0f}..{hi:.0f} °/s: median ratio / median |error| per scene; "
                     f"withheld at >= {summary['fast_dps']:.0f} °/s)")
        for name, o2 in two.items():
            lines.append(f"  {name:16} " + "  ".join(
                f"{sc} {v['two_cameras'][name]['median_ratio']:4.2f}/{100 * v['two_cameras'][name]['median_abs_rel_error']:3.0f}%"
                f"/{100 * v['two_cameras'][name]['flagged_fast']:3.0f}%" for sc, v in summary["scenes"].items())
                + f"   all: {100 * o2['median_abs_rel_error']:.0f} % (p90 {100 * o2['p90_abs_rel_error']:.0f} %)")
    comp = summary.get("comparison", {})
    if comp:
        goals = summary["goals"]
        lines.append(f"Paper vs gradient estimator: median ratio, median |error| over {lo:.0f}..{hi:.0f} °/s "
                     f"(goal <= {100 * goals['median_abs_rel_error']:.0f} %), valid there, withheld at >= "
                     f"{summary['fast_dps']:.0f} °/s, monotone to (goal >= {goals['monotone_to_dps']:.0f} °/s, "
                     "worst panorama) / unflagged readings beyond it, withheld from (every panorama)")
        for c in comp.values():
            lines.append(f"  {c['estimator']:8} {c['cameras']} camera{'s' if c['cameras'] > 1 else ' '}"
                         f"  error {'ok    ' if c['meets_error'] else 'MISSED'}  monotone "
                         f"{'ok' if c['meets_monotone'] else 'MISSED'}")
            for sc, r in c["scenes"].items():
                ff = r["flagged_from_dps"]
                lines.append(f"    {sc}  {r['median_ratio']:5.2f}  {_pct(r['median_abs_rel_error'])} "
                             f"{'ok' if r['meets_error'] else '--'}  valid {_pct(r['rate_valid'])}  withheld "
                             f"{_pct(r['flagged_fast'])}  monotone to {r['monotone_to_dps']:5.0f} °/s / "
                             f"{r['unflagged_beyond']:2d} beyond {'ok' if r['meets_monotone'] else '--'}  withheld from "
                             + (f"{ff:.0f} °/s" if math.isfinite(ff) else "–"))
        og = summary["gradient_overall"]
        lines.append(f"  gradient, all scenes, one camera: median |error| {100 * og['median_abs_rel_error']:.0f} %, "
                     f"90th percentile {100 * og['p90_abs_rel_error']:.0f} % ({og['estimates']} estimates)")
    return "\n".join(lines)
