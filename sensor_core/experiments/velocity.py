"""Velocity and temporal-frequency tuning (paper 4.1, Fig. 5).

Sine gratings of 12, 24 and 48 deg wavelength drift downward over the whole field at temporal
frequencies from 0.5 to 40 Hz; VS7's mean dendritic response is normalised per wavelength. The
optimum comes from a parabola through the peak and its neighbours in log velocity.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import FPS, TAU_HP, TAU_LP
from ..emd import optimal_temporal_frequency, temporal_frequency_response
from .tasks import Task

NAME = "velocity-tuning"
WAVELENGTHS_DEG = (12.0, 24.0, 48.0)
PAPER = {"velocity_optima_dps": {12.0: 85.0, 24.0: 175.0, 48.0: 350.0}, "tf_optimum_hz": 7.3, "trials": 23}


def sweep(quick: bool) -> dict:
    if quick:
        return {"tf_hz": np.round(np.geomspace(1.5, 30.0, 7), 3).tolist(), "seeds": [0]}
    return {"tf_hz": np.round(np.geomspace(0.5, 40.0, 19), 3).tolist(), "seeds": [0, 1, 2]}


def plan(quick: bool) -> list[Task]:
    s = sweep(quick)
    return [Task.make("grating", wavelength=w, tf=f, seed=seed)
            for w in WAVELENGTHS_DEG for f in s["tf_hz"] for seed in s["seeds"]]


def log_peak(x, y) -> float:
    """Location of the maximum of y(x) from a parabola in log x through the largest sample and
    its neighbours; the sample itself at the ends of the range."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    k = int(np.nanargmax(y))
    if k == 0 or k == len(x) - 1:
        return float(x[k])
    a, b, _ = np.polyfit(np.log(x[k - 1:k + 2]), y[k - 1:k + 2], 2)
    return float(math.exp(-b / (2 * a))) if a < 0 else float(x[k])


def summarise(results: dict, quick: bool) -> dict:
    s = sweep(quick)
    tfs = np.array(s["tf_hz"])
    curves = {}
    for w in WAVELENGTHS_DEG:
        trials = np.array([[results[Task.make("grating", wavelength=w, tf=f, seed=seed)]["vs7"]
                            for seed in s["seeds"]] for f in tfs])
        mean, std = trials.mean(axis=1), trials.std(axis=1)
        peak = float(np.max(mean))
        tf_opt = log_peak(tfs, mean)
        curves[f"{w:g}"] = {
            "wavelength_deg": w, "tf_hz": tfs.tolist(), "velocity_dps": (tfs * w).tolist(),
            "response": (mean / peak).tolist(), "std": (std / peak).tolist(),
            "all_positive": bool(np.all(mean > 0)),
            "tf_optimum_hz": tf_opt, "velocity_optimum_dps": tf_opt * w,
            "paper_velocity_optimum_dps": PAPER["velocity_optima_dps"][w],
        }
    theory_f = np.geomspace(0.3, 60.0, 200)
    theory = temporal_frequency_response(theory_f, FPS, TAU_LP, TAU_HP)
    return {
        "sweep": {**s, "wavelengths_deg": list(WAVELENGTHS_DEG), "contrast": 0.3, "cell": "VS7"},
        "curves": curves,
        "theory": {"tf_hz": theory_f.tolist(), "response": (theory / theory.max()).tolist(),
                   "tf_optimum_hz": optimal_temporal_frequency(FPS, TAU_LP, TAU_HP)},
        "paper": {"velocity_optima_dps": {f"{k:g}": v for k, v in PAPER["velocity_optima_dps"].items()},
                  "tf_optimum_hz": PAPER["tf_optimum_hz"], "trials": PAPER["trials"]},
    }


def text(summary: dict) -> str:
    lines = ["Velocity tuning (VS7, sine gratings drifting downward, contrast 0.3)",
             "wavelength  velocity optimum  paper     temporal-frequency optimum",
             ]
    for c in summary["curves"].values():
        lines.append(f"{c['wavelength_deg']:6.0f}°    {c['velocity_optimum_dps']:7.1f} °/s     "
                     f"{c['paper_velocity_optimum_dps']:5.0f} °/s  {c['tf_optimum_hz']:5.2f} Hz")
    lines.append(f"theory (discrete filters): {summary['theory']['tf_optimum_hz']:.2f} Hz; "
                 f"paper: {summary['paper']['tf_optimum_hz']} Hz")
    return "\n".join(lines)
