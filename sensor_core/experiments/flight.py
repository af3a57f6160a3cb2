"""Off the gimbal: the estimators in a world with depth, under translation, flicker, low light, a
lens off its nominal and motion blur (docs/results.md, "Flight").

Every trial is `sensor_core.trials.run_flight_trial` with two cameras: a constant rotation about an
equatorial axis of camera 0 while the vehicle flies at a constant body velocity, passing the
world's flight-volume centre in the middle of the window. Camera 0 of the rig is the one-camera
sensor bit for bit, so one task gives camera 0 alone and both cameras fused, for the paper's
estimator (VS zero-crossing, `fusion.fuse`) and the gradient estimator (`egomotion.fuse_sums`),
from the same frames.

- translation: worlds room and field, scenes B and E (seed 0), flights forward, sideways and
  vertical (up) at v/D 0.1, 0.25, 0.5 and 1 rad/s (v/D: the speed over the median depth camera 0
  sees at the pass point), combined with rotations about axes -60..60 deg in 30 deg steps at 30, 60
  and 100 deg/s (Table 1's range), and pure translation (rate 0).
- flicker: mains-powered light, 100 and 120 Hz at depths 10, 20 and 50 %, averaged over the
  exposure (panorama world).
- noise: the sensor noise model (shot and read noise through the gain) at light x1, x0.5, x0.25 and
  x0.1, the automatic gain started where it settles; beside the fixed 2.2 % model.
- lens: the true lens's angle per pixel x0.98 and x1.02, its centre 1 px off in u and in v; the
  pipeline's templates keep the nominal lens.
- blur: the exposure (2.85 ms) rendered as the mean of poses across it, at 100, 300 and 800 deg/s.

Each reports, per estimator and per camera set, the axis RMSD over the rotating trials, the rate's
median relative error, the share of frames flagged (axis not valid), and for pure translation the
rotation reported where none is (median |rate| of the unflagged readings) and the share of those
frames left unflagged.
"""

from __future__ import annotations

import math

import numpy as np

from ..inertial import axis_difference_deg
from ..trials import FLIGHT_DIRECTIONS, FLIGHT_DURATION_S, FLIGHT_WINDOW_S, FPS
from .tasks import Task

#: a flight trial's frames and the first of its window (the last FLIGHT_WINDOW_S)
FRAMES = int(round(FLIGHT_DURATION_S * FPS))
FIRST = FRAMES - int(round(FLIGHT_WINDOW_S * FPS))

SCENES = ("B", "E")
ESTIMATORS = ("gradient", "paper")
CAMERA_SETS = ("one", "fused")                 # camera 0 alone, both cameras fused
V_OVER_D = (0.1, 0.25, 0.5, 1.0)
ROTATION_AXES = (-60.0, -30.0, 0.0, 30.0, 60.0)
ROTATION_RATES = (30.0, 60.0, 100.0)
FLICKERS = ((100.0, 0.1), (100.0, 0.2), (100.0, 0.5), (120.0, 0.2))
LIGHTS = (1.0, 0.5, 0.25, 0.1)
#: the goals these experiments judge (the gradient estimator, one camera and fused, every scene):
#: under 100 Hz flicker of 20 % depth the axis RMSD, the rate's median error and the share of
#: frames valid; in light x0.1 with the sensor's noise through the gain, the rate's median error
FLICKER_GOAL = {"condition": "100 Hz 20 %", "axis_rmsd_deg": 0.5, "rate_median_error": 0.03, "valid_fraction": 0.9}
NOISE_GOAL = {"condition": "sensor x0.1", "rate_median_error": 0.10}
#: the translation goals, per world and scene: up to SLOW_V_OVER_D in every direction the rotation
#: within the limits per camera set with at most `flagged_fraction` of the frames flagged; at
#: FAST_V_OVER_D the same, or the frames flagged (at least 1 - flagged_fraction of them); under pure
#: translation at FAST_V_OVER_D a reported rotation of at most `phantom_dps`, or flagged
TRANSLATION_GOAL = {"slow_v_over_d": 0.25, "fast_v_over_d": 0.5, "flagged_fraction": 0.10, "phantom_dps": 2.0,
                    "one": {"axis_rmsd_deg": 2.0, "rate_median_error": 0.05},
                    "fused": {"axis_rmsd_deg": 1.0, "rate_median_error": 0.03}}
LENSES = {"nominal": (1.0, 0.0, 0.0), "focal x0.98": (0.98, 0.0, 0.0), "focal x1.02": (1.02, 0.0, 0.0),
          "centre u+1 px": (1.0, 1.0, 0.0), "centre u-1 px": (1.0, -1.0, 0.0), "centre v+1 px": (1.0, 0.0, 1.0),
          "centre v-1 px": (1.0, 0.0, -1.0)}
BLUR_RATES = (100.0, 300.0, 800.0)
#: the rotations of the camera-condition experiments (flicker, noise, lens, blur)
CONDITION_AXES = (-45.0, 0.0, 45.0)
CONDITION_RATES = (30.0, 100.0)


def flight_rig(world: str, scene: str, axis: float, rate: float, direction: str | None = None,
               v_over_d: float = 0.0, cameras: int = 2):
    """The simulated rig of a flight trial (`trials.run_flight_trial`'s, ideal camera, seed 0), to step
    frame by frame: the rotation (axis, rate) while flying in `direction` at v_over_d times the median
    depth camera 0 sees where it passes the world's centre, in the middle of the window."""
    from ..simulator import SimulatedRig
    from ..trajectory import BodyFrameMotion
    from ..trials import world_renderer_for
    w, renderer = world_renderer_for(world, scene, 0)
    pass_t = (FIRST + (FRAMES - FIRST) / 2) / FPS
    centre = tuple(float(c) for c in w.flight_volume.centre)
    probe = BodyFrameMotion(axis, rate, (0.0, 0.0, 0.0), pass_t, centre)
    renderer.render_pose(probe.state(pass_t).camera_to_ned(0), np.asarray(centre))
    speed = v_over_d * renderer.median_depth() if direction and v_over_d else 0.0
    v = tuple(speed * c for c in FLIGHT_DIRECTIONS[direction]) if speed else (0.0, 0.0, 0.0)
    return SimulatedRig(w, BodyFrameMotion(axis, rate, v, pass_t, centre), cameras=cameras, seed=0, renderer=renderer)


def flight_task(world: str = "panorama", scene: str = "B", axis: float = 0.0, rate: float = 0.0,
                direction: str = "forward", v_over_d: float = 0.0, **options) -> Task:
    """A two-camera flight trial; options as tasks.flight_trial's (defaults left out of the task)."""
    return Task.make("flight_trial", world=world, scene=scene, axis=float(axis), rate=float(rate),
                     direction=direction, v_over_d=float(v_over_d), **options)


# -------------------------------------------------------------------------------------------------
# reading a trial's result


def estimate_of(result: dict, estimator: str, cameras: str) -> dict:
    """The window's estimate of one estimator and camera set: axis_deg, rate_dps, valid_fraction
    (axis valid), rate_valid_fraction (where the estimator has one)."""
    if cameras == "one":
        r = result["cameras"][0]
        return r["gradient"] if estimator == "gradient" else r
    return result["fused_gradient"] if estimator == "gradient" else result["fused"]


def condition_stats(rows: list[tuple[dict, dict]], estimator: str, cameras: str) -> dict:
    """Axis RMSD (deg), the rate's median |relative error|, the share of frames flagged, over the
    rotating trials; the phantom rotation and its unflagged share over the pure translations."""
    axis_err, rate_err, flagged, phantom, phantom_unflagged = [], [], [], [], []
    for args, result in rows:
        e = estimate_of(result, estimator, cameras)
        if args["rate"] == 0.0:
            rate = e["rate_dps"]
            phantom_unflagged.append(e.get("rate_valid_fraction", e["valid_fraction"]))
            if math.isfinite(rate):
                phantom.append(abs(rate))
            continue
        flagged.append(1.0 - e["valid_fraction"])
        axis_err.append(float(axis_difference_deg(e["axis_deg"], args["axis"])))
        rate_err.append(abs(e["rate_dps"] - args["rate"]) / abs(args["rate"]))
    a = np.asarray(axis_err, dtype=np.float64)
    r = np.asarray(rate_err, dtype=np.float64)
    fa, fr = a[np.isfinite(a)], r[np.isfinite(r)]
    return {"axis_rmsd_deg": float(np.sqrt(np.mean(fa ** 2))) if fa.size else math.nan,
            "axis_missing": int(a.size - fa.size), "trials": int(a.size),
            "rate_median_error": float(np.median(fr)) if fr.size else math.nan,
            "rate_missing": int(r.size - fr.size),
            "flagged_fraction": float(np.mean(flagged)) if flagged else math.nan,
            "phantom_dps": float(np.median(phantom)) if phantom else math.nan,
            "phantom_unflagged_fraction": float(np.mean(phantom_unflagged)) if phantom_unflagged else math.nan,
            "phantom_trials": len(phantom_unflagged)}


def signed_errors(args: dict, result: dict, estimator: str, cameras: str) -> dict:
    """One trial's signed window errors: axis (deg, estimate - truth), rate (relative), the share
    of frames valid; under pure translation the rotation reported (deg/s)."""
    e = estimate_of(result, estimator, cameras)
    out = {"valid_fraction": e["valid_fraction"], "rate_dps": e["rate_dps"],
           "rate_valid_fraction": e.get("rate_valid_fraction", e["valid_fraction"])}
    if args["rate"] != 0.0:
        out["axis_error_deg"] = float(axis_difference_deg(e["axis_deg"], args["axis"]))
        out["rate_error"] = (e["rate_dps"] - args["rate"]) / args["rate"]
    return out


def _table(rows: list[tuple[dict, dict]]) -> dict:
    return {est: {cams: condition_stats(rows, est, cams) for cams in CAMERA_SETS} for est in ESTIMATORS}


def _rows(results: dict, **match) -> list[tuple[dict, dict]]:
    return [(t.args, r) for t, r in results.items() if all(t.args.get(k) == v for k, v in match.items())]


def _reasons(rows: list[tuple[dict, dict]], key: str = "reasons") -> dict:
    """Mean share of frames per reason of the gradient estimate over the trials."""
    total: dict[str, float] = {}
    for _, r in rows:
        for reason, share in r[key].items():
            total[reason] = total.get(reason, 0.0) + share / len(rows)
    return dict(sorted(total.items(), key=lambda kv: -kv[1]))


class FlightExperiment:
    """One experiment of this module, with the interface of the others (NAME, plan, summarise, text)."""

    def __init__(self, name: str, sweep, conditions, doc: str):
        self.NAME = name
        self._sweep = sweep
        self._conditions = conditions           # sweep -> [(label, {task options})]
        self.__doc__ = doc

    def sweep(self, quick: bool) -> dict:
        return self._sweep(quick)

    def _tasks(self, s: dict, rotations: list | None = None) -> list[tuple[str, Task]]:
        out = []
        for label, opts in self._conditions(s):
            for world in s["worlds"]:
                for scene in s["scenes"]:
                    for axis, rate in (s["rotations"] if rotations is None else rotations):
                        out.append((label, flight_task(world, scene, axis, rate, **opts)))
        return out

    def _reference_tasks(self, s: dict) -> list[tuple[str, Task]]:
        """The single trials reported one by one beside earlier measurements: the sweep's
        "reference" rotations (axis, rate), planned outside the tables' grid where they are not in it."""
        return self._tasks(s, [tuple(r) for r in s.get("reference", ())])

    def plan(self, quick: bool) -> list[Task]:
        s = self.sweep(quick)
        return list(dict.fromkeys(t for _, t in self._tasks(s) + self._reference_tasks(s)))

    def summarise(self, results: dict, quick: bool) -> dict:
        s = self.sweep(quick)
        labelled = self._tasks(s)
        groups: dict[tuple, list] = {}
        for label, task in labelled:
            a = task.args
            groups.setdefault((label, a["world"], a["scene"]), []).append((a, results[task]))
        trials = [{"condition": label, **{k: task.args[k] for k in ("world", "scene", "axis", "rate")},
                   **{f"{est}|{cams}": signed_errors(task.args, results[task], est, cams)
                      for est in ESTIMATORS for cams in CAMERA_SETS}}
                  for label, task in self._reference_tasks(s)]
        table = {f"{label}|{world}|{scene}": {**_table(rows), "reasons": _reasons(rows),
                                              "fused_reasons": _reasons(rows, "fused_reasons"),
                                              "v_over_d": float(np.nanmedian([r["v_over_d"] for _, r in rows])),
                                              "speed_mps": float(np.nanmedian([r["speed_mps"] for _, r in rows]))}
                 for (label, world, scene), rows in groups.items()}
        return {"sweep": s, "conditions": [label for label, _ in self._conditions(s)], "table": table,
                "trials": trials}

    def text(self, summary: dict) -> str:
        lines = [f"{self.NAME}: axis RMSD / rate median error / flagged, gradient one camera | fused; "
                 "paper one camera | fused"]
        for key, t in summary["table"].items():
            cells = []
            for est in ESTIMATORS:
                for cams in CAMERA_SETS:
                    x = t[est][cams]
                    cells.append(f"{x['axis_rmsd_deg']:.2f}° {100 * x['rate_median_error']:.1f}% "
                                 f"{100 * x['flagged_fraction']:.0f}%")
            lines.append(f"  {key:<34} " + " | ".join(cells))
        return "\n".join(lines)


# -------------------------------------------------------------------------------------------------
# the five experiments


def _rotations(axes, rates, pure: bool) -> list[tuple[float, float]]:
    return [(a, r) for a in axes for r in rates] + ([(0.0, 0.0)] if pure else [])


def _translation_sweep(quick: bool) -> dict:
    if quick:
        return {"worlds": ["room"], "scenes": ["B"], "directions": ["vertical"], "v_over_d": [0.5],
                "rotations": _rotations((0.0, 45.0), (100.0,), True), "reference": [(45.0, 100.0), (0.0, 0.0)]}
    return {"worlds": ["room", "field"], "scenes": list(SCENES), "directions": list(FLIGHT_DIRECTIONS),
            "v_over_d": list(V_OVER_D), "rotations": _rotations(ROTATION_AXES, ROTATION_RATES, True),
            "reference": [(45.0, 100.0), (0.0, 0.0)]}


def _translation_conditions(s: dict) -> list[tuple[str, dict]]:
    return [("none 0", {})] + [(f"{d} {v:g}", {"direction": d, "v_over_d": v})
                               for d in s["directions"] for v in s["v_over_d"]]


def _conditions_sweep(quick: bool, **extra) -> dict:
    if quick:
        return {"worlds": ["panorama"], "scenes": ["E"], "rotations": _rotations((45.0,), (30.0,), False),
                "reference": [(45.0, 30.0)], **extra}
    return {"worlds": ["panorama"], "scenes": list(SCENES),
            "rotations": _rotations(CONDITION_AXES, CONDITION_RATES, False),
            "reference": [(45.0, 100.0), (45.0, 30.0)], **extra}


def _flicker_conditions(s: dict) -> list[tuple[str, dict]]:
    return [("steady", {})] + [(f"{f:g} Hz {100 * d:g} %", {"flicker_hz": f, "flicker_depth": d})
                               for f, d in s["flickers"]]


def _noise_conditions(s: dict) -> list[tuple[str, dict]]:
    return [("fixed x1", {"settled": True}), ("fixed x4", {"settled": True, "noise": 4.0})] + [(f"sensor x{light:g}", {"noise_model": "sensor", "light": light,
                                                                        "settled": True})
                                                for light in s["lights"]]


def _lens_conditions(s: dict) -> list[tuple[str, dict]]:
    out = []
    for label in s["lenses"]:
        focal, du, dv = LENSES[label]
        opts = {k: v for k, v in (("focal_scale", focal), ("centre_du", du), ("centre_dv", dv))
                if v != (1.0 if k == "focal_scale" else 0.0)}
        out.append((label, opts))
    return out


def _blur_conditions(s: dict) -> list[tuple[str, dict]]:
    return [("sharp", {}), ("blur", {"blur": True})]


TRANSLATION = FlightExperiment("translation", _translation_sweep, _translation_conditions, __doc__)
FLICKER = FlightExperiment(
    "flicker", lambda q: _conditions_sweep(q, flickers=[(100.0, 0.2)] if q else list(FLICKERS)), _flicker_conditions,
    __doc__)
NOISE = FlightExperiment(
    "noise", lambda q: _conditions_sweep(q, lights=[0.1] if q else list(LIGHTS)), _noise_conditions, __doc__)
LENS = FlightExperiment(
    "lens", lambda q: _conditions_sweep(q, lenses=["nominal", "focal x1.02"] if q else list(LENSES)), _lens_conditions,
    __doc__)
BLUR = FlightExperiment(
    "blur", lambda q: {**_conditions_sweep(q), "rotations": _rotations((0.0, 45.0), BLUR_RATES[:1] if q else BLUR_RATES,
                                                                        False), "reference": []},
    _blur_conditions, __doc__)

EXPERIMENTS = (TRANSLATION, FLICKER, NOISE, LENS, BLUR)
