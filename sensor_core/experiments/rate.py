"""Rotation-rate response (paper 4.4, Fig. 10) and the rate estimate's error.

The camera rolls (rotation about the rostro-caudal axis, axis 0 deg) at rates from 10 to 1000
deg/s. Trials differ in the scene's panorama (generator seeds 0..3 of each scene; the calibration
uses seed 100), so the spread covers texture, like the paper's repeated trials. Per rate: the
slope at the zero-crossing (the paper's raw rate signal, bell-shaped) and our calibrated rate,
whose map covers the lower branch of the bell only; beyond it the estimate is flagged saturated.
The same rolls with two cameras (sensor_core.simulator.SimulatedRig, camera 1 looking backward):
the fused body-frame rate of each rule of sensor_core.trials.FUSION_RULES beside camera 0 alone
(the one-camera trial) and camera 1 alone.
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
FAST_DPS = 400.0          # well beyond every scene's optimum: the estimate should be flagged there


def sweep(quick: bool) -> dict:
    if quick:
        return {"scenes": ["A", "D"], "rates": [10.0, 50.0, 150.0, 400.0, 1000.0], "seeds": [0, 1]}
    return {"scenes": list(SCENES), "rates": np.round(np.geomspace(10.0, 1000.0, 21), 1).tolist(),
            "seeds": [0, 1, 2, 3]}


def _task(scene, rate, seed, cameras=1) -> Task:
    return Task.make("trial", scene=scene, axis=0.0, rate=rate, seed=seed, arithmetic="float",
                     coupling="shipped", noise=1.0, cameras=cameras)


def plan(quick: bool) -> list[Task]:
    s = sweep(quick)
    return [_task(sc, r, seed, cameras) for cameras in (1, 2)
            for sc in s["scenes"] for seed in s["seeds"] for r in s["rates"]]


def _rate_stats(est: np.ndarray, rates: np.ndarray) -> dict:
    """The rate estimate against the truth: est (rates x trials), body frame, NaN where withheld."""
    lo, hi = ERROR_RANGE_DPS
    in_range = (rates >= lo) & (rates <= hi)
    rel = (est[in_range] / rates[in_range, None]) - 1.0
    finite = rel[np.isfinite(rel)]
    fast = rates >= FAST_DPS
    return {"median_ratio": float(np.median(finite + 1.0)) if finite.size else math.nan,
            "median_abs_rel_error": float(np.median(np.abs(finite))) if finite.size else math.nan,
            "rate_valid": float(np.isfinite(est[in_range]).mean()),
            "flagged_fast": float((~np.isfinite(est[fast])).mean()) if np.any(fast) else math.nan,
            "abs_rel_errors": np.abs(finite).tolist()}


def _two_cameras(results: dict, s: dict, sc: str) -> dict:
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


def _nan_stats(a: np.ndarray) -> tuple[list, list]:
    mean, std = [], []
    for row in a:
        v = row[np.isfinite(row)]
        mean.append(float(v.mean()) if v.size else None)
        std.append(float(v.std()) if v.size else None)
    return mean, std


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
        per_scene[sc] = {
            "slope_mean": s_mean, "slope_std": s_std, "rate_mean": e_mean, "rate_std": e_std,
            "peak_dps": float(np.median(peaks)) if peaks else math.nan,
            "peak_range_dps": [float(min(peaks)), float(max(peaks))] if peaks else [math.nan, math.nan],
            "rate_valid": float(np.isfinite(est[in_range]).mean()),
            "flagged_fast": float((~np.isfinite(est[rates >= FAST_DPS])).mean()) if np.any(rates >= FAST_DPS) else math.nan,
            "median_ratio": float(np.median(finite + 1.0)) if finite.size else math.nan,
            "median_abs_rel_error": float(np.median(np.abs(finite))) if finite.size else math.nan,
            "two_cameras": _two_cameras(results, s, sc),
        }
    a = np.abs(np.array(all_rel))
    two = {}
    for name in per_scene[s["scenes"][0]]["two_cameras"] if s["scenes"] else ():
        if name.startswith("fused_rate"):
            continue
        e = np.array([x for v in per_scene.values() for x in v["two_cameras"][name]["abs_rel_errors"]])
        two[name] = {"median_abs_rel_error": float(np.median(e)) if e.size else math.nan,
                     "p90_abs_rel_error": float(np.percentile(e, 90)) if e.size else math.nan, "estimates": int(e.size)}
    for v in per_scene.values():
        for stats in v["two_cameras"].values():
            if isinstance(stats, dict):
                stats.pop("abs_rel_errors", None)
    return {"sweep": s, "scenes": per_scene, "error_range_dps": list(ERROR_RANGE_DPS), "fast_dps": FAST_DPS,
            "overall": {"median_abs_rel_error": float(np.median(a)) if a.size else math.nan,
                        "p90_abs_rel_error": float(np.percentile(a, 90)) if a.size else math.nan,
                        "estimates": int(a.size)},
            "two_cameras": two,
            "paper": {"peak_range_dps": list(PAPER["peak_range_dps"]), "trials": PAPER["trials"]}}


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
    return "\n".join(lines)
