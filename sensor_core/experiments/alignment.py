"""The camera's alignment against the gyro: a lens or a mount off its nominal, without and with the
station's online alignment (docs/results.md, "The lens, aligned against the gyro").

Every trial is `sensor_core.trials.run_alignment_trial`: the camera turns at 100 deg/s about the
axes -60..60 deg in 30 deg steps (1.2 s each) while an AlignmentCalibrator learns from each
estimator's valid estimates against the true body rate (a perfect gyro), then about the held-out
axes -45, -15, 15 and 45 deg with the alignment frozen. The first 0.4 s after each change of axis
are left out. Reported per condition, scene and estimator: the held-out axis error's RMS and mean
without the gyro and aligned, the rate's median error, the alignment's turn and residual.

Conditions: the lens experiment's (the true lens's angle per pixel x0.98 and x1.02, its centre 1 px
off in u and in v) and the camera yawed 1 deg on its mount; the templates keep the nominal lens.
Goal (issue 27): the gradient estimator's axis within 0.5 deg after the alignment, for a lens +-2 %
and +-1 px; the figure without the gyro is stated beside it.
"""

from __future__ import annotations

import math

from .flight import LENSES, SCENES
from .tasks import Task

NAME = "alignment"
MOUNT_TURNS = {"camera yawed 1° on its mount": 1.0}
GOAL_ALIGNED_RMS_DEG = 0.5
ESTIMATORS = ("gradient", "paper")


def _conditions(labels: list[str]) -> list[tuple[str, dict]]:
    out = []
    for label in labels:
        if label in MOUNT_TURNS:
            out.append((label, {"mount_turn_deg": MOUNT_TURNS[label]}))
            continue
        focal, du, dv = LENSES[label]
        out.append((label, {"focal_scale": focal, "centre_du": du, "centre_dv": dv}))
    return out


def sweep(quick: bool) -> dict:
    if quick:
        return {"scenes": ["E"], "conditions": ["nominal", "centre u+1 px"]}
    return {"scenes": list(SCENES), "conditions": [*LENSES, *MOUNT_TURNS]}


def _tasks(s: dict) -> list[tuple[str, str, Task]]:
    return [(label, scene, Task.make("alignment_trial", scene=scene, **opts))
            for label, opts in _conditions(s["conditions"]) for scene in s["scenes"]]


def plan(quick: bool) -> list[Task]:
    return [t for _, _, t in _tasks(sweep(quick))]


def summarise(results: dict, quick: bool) -> dict:
    s = sweep(quick)
    table = {}
    for label, scene, task in _tasks(s):
        table.setdefault(label, {})[scene] = results[task]
    lens_rows = [label for label in s["conditions"] if label not in MOUNT_TURNS]
    worst = max((table[label][scene]["gradient"]["aligned"]["rms_deg"] for label in lens_rows for scene in s["scenes"]),
                default=math.nan)
    worst_without = max((table[label][scene]["gradient"]["without"]["rms_deg"] for label in lens_rows
                         for scene in s["scenes"]), default=math.nan)
    return {"sweep": s, "table": table, "goal_deg": GOAL_ALIGNED_RMS_DEG,
            "gradient_worst_aligned_rms_deg": worst, "gradient_worst_without_rms_deg": worst_without,
            "meets_goal": bool(worst <= GOAL_ALIGNED_RMS_DEG)}


def text(summary: dict) -> str:
    lines = ["alignment: held-out axis RMS without the gyro -> aligned, rate median error, per scene "
             "(gradient | paper)"]
    for label, scenes in summary["table"].items():
        cells = []
        for scene, r in scenes.items():
            g, p = r["gradient"], r["paper"]
            cells.append(f"{scene} {g['without']['rms_deg']:.2f}° -> {g['aligned']['rms_deg']:.2f}° | "
                         f"{p['without']['rms_deg']:.2f}° -> {p['aligned']['rms_deg']:.2f}°")
        lines.append(f"  {label:<30} " + "; ".join(cells))
    lines.append(f"  gradient, worst aligned RMS over the lenses {summary['gradient_worst_aligned_rms_deg']:.2f}° "
                 f"(goal <= {summary['goal_deg']:g}°: {'met' if summary['meets_goal'] else 'MISSED'}); "
                 f"without the gyro {summary['gradient_worst_without_rms_deg']:.2f}°")
    return "\n".join(lines)
