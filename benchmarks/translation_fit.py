"""What a joint fit of rotation and translation would give, against the shipped rotation-only fit,
on the translation experiment's flights (docs/conventions.md section 13.3).

The shipped sums assume that all flow is rotation: L_t + G . w = 0. Translation at body velocity v
past surfaces at depth Z adds the flow of v / Z; with one inverse depth for the whole view
(tau = v / Z) the constraint becomes L_t + G . w + H . tau = 0, with H_j = grad L . S_j and S_j
the image motion of a point at unit depth when the camera moves along its axis j. Its least
squares needs the 6 x 6 normal equations: the shipped ten sums plus 18 (H H^T, G H^T, H L_t). The
translation marginalised out (the Schur complement) leaves a 3 x 3 rotation system per camera,
which two cameras add as they add the shipped ones (each camera keeps its own tau).

This script computes both fits in float from each camera's log image, with the brightness term
(sums about their means), the estimator's low-pass on the sums and its rate gain, and prints per
condition:
  rotation only: axis RMSD / the rate's median |relative error| over the rotating trials, and
    the rotation reported under pure translation (median |w|), for camera 0 and two cameras fused;
  joint: the same with the constant-inverse-depth model;
  |tau|: the joint fit's v/D (rad/s, camera 0, median), against the flight's.
Every sum of every frame is used and no noise sum is read: the ideal of either fit at the trials'
own camera noise, not the shipped schedule (a third of the translation sums a frame, noise taken out)
nor its flag, whose figures are the flight experiment's (docs/results.md).

    python benchmarks/translation_fit.py [--quick] [--jobs 2]
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from functools import lru_cache
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sensor_core import gradient as G  # noqa: E402
from sensor_core.config import PipelineConfig  # noqa: E402
from sensor_core.egomotion import equatorial, smoothing_alpha  # noqa: E402
from sensor_core.geometry import CAMERA_MOUNTS, IMAGE_SIZE  # noqa: E402
from sensor_core.experiments.flight import FIRST, FRAMES, flight_rig  # noqa: E402
from sensor_core.trials import FLIGHT_DIRECTIONS  # noqa: E402


@lru_cache(maxsize=1)
def _templates():
    rows = np.zeros(IMAGE_SIZE, bool)
    rows[G.FIRST_SAMPLED_ROW:IMAGE_SIZE - 2:2] = True
    take = G.gradient_mask() & rows[:, None]
    # the lens's rotation and translation templates, in float (not the ROM's Q0.17 integers)
    return (take, G.rotation_flow()[:, :, take] / G.DERIVATIVE_GAIN,
            G.translation_flow()[:, :, take] / G.DERIVATIVE_GAIN)


def _blur(x):
    k = np.array([1.0, 4.0, 6.0, 4.0, 1.0]) / 16.0
    p = np.pad(x.astype(np.float64), 2)
    h = sum(k[i] * p[:, i:i + IMAGE_SIZE] for i in range(5))
    return sum(k[i] * h[i:i + IMAGE_SIZE, :] for i in range(5))


def normal_equations(log_prev, log_now) -> np.ndarray:
    """The 7 x 7 sums about their means of (G_x, G_y, G_z, H_x, H_y, H_z, L_t) for one frame pair."""
    take, t, s = _templates()
    now, prev = _blur(log_now), _blur(log_prev)
    a = np.pad(now + prev, 2)
    c, n = slice(2, 2 + IMAGE_SIZE), IMAGE_SIZE
    du = (a[c, 0:n] - a[c, 4:4 + n]) + 8 * (a[c, 3:3 + n] - a[c, 1:1 + n])
    dv = (a[0:n, c] - a[4:4 + n, c]) + 8 * (a[3:3 + n, c] - a[1:1 + n, c])
    du, dv, lt = du[take], dv[take], (now - prev)[take]
    f = np.vstack([du * t[:, 0] + dv * t[:, 1], du * s[:, 0] + dv * s[:, 1], lt[None]])
    f -= f.mean(axis=1, keepdims=True)
    return f @ f.T


def rotation_only(a):
    return a[:3, :3], a[:3, 6]


def marginalised(a):
    """The rotation system with the translation (one inverse depth) solved out."""
    k = a[:3, 3:6] @ np.linalg.inv(a[3:6, 3:6])
    return a[:3, :3] - k @ a[3:6, :3], a[:3, 6] - k @ a[3:6, 6]


def _body(systems):
    m = sum(r @ mm @ r.T for (mm, _), r in zip(systems, CAMERA_MOUNTS))
    b = sum(r @ bb for (_, bb), r in zip(systems, CAMERA_MOUNTS))
    return -np.linalg.solve(m, b)


def trial(args) -> dict:
    world, scene, axis, rate, direction, v_over_d = args
    rig = flight_rig(world, scene, axis, rate, direction, v_over_d, cameras=2)
    config = PipelineConfig()
    alpha = smoothing_alpha(350.0, config.tau_sums)
    gain = 350.0 * config.calibration.gradient.rate_gain       # deg/frame to the calibrated deg/s
    prev, smooth = [None, None], [None, None]
    est = {k: [] for k in ("one", "one_joint", "fused", "fused_joint")}
    tau = []
    truth_dps = None
    for k in range(FRAMES):
        _, truth = rig.step()
        for i, sensor in enumerate(rig.sensors):
            log = sensor.pipeline.preprocessor.log.copy()
            if prev[i] is not None:
                a = normal_equations(prev[i], log)
                smooth[i] = a if smooth[i] is None else smooth[i] + alpha * (a - smooth[i])
            prev[i] = log
        if k < FIRST:
            continue
        r0 = CAMERA_MOUNTS[0]
        one = r0 @ -np.linalg.solve(*rotation_only(smooth[0])) * gain
        one_j = r0 @ -np.linalg.solve(*marginalised(smooth[0])) * gain
        fused = _body([rotation_only(s) for s in smooth]) * gain
        fused_j = _body([marginalised(s) for s in smooth]) * gain
        for key, value in zip(est, (one, one_j, fused, fused_j)):
            est[key].append(value)
        x = -np.linalg.solve(smooth[0][:6, :6], smooth[0][:6, 6])
        tau.append(float(np.linalg.norm(x[3:])) * 350.0 * math.pi / 180)
        # the camera turns by the body rate; the image (and the estimate) by its opposite
        truth_dps = -np.asarray(truth.state.body_rates_frd) * 180.0 / math.pi
    out = {"tau": float(np.median(tau))}
    for key, values in est.items():
        wv = np.median(values, axis=0)
        if rate:
            ax, r = equatorial(wv[0], wv[1])
            ax_t, r_t = equatorial(truth_dps[0], truth_dps[1])
            out[key] = (abs(((ax - ax_t) + 90.0) % 180.0 - 90.0), abs(r - r_t) / abs(r_t))
        else:
            out[key] = (math.nan, float(np.linalg.norm(wv)))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="one world, scene, direction and rotation set")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    if args.jobs < 1:
        ap.error("--jobs must be at least 1")
    worlds, scenes = (("room",), ("B",)) if args.quick else (("room", "field"), ("B", "E"))
    directions = ("vertical",) if args.quick else tuple(FLIGHT_DIRECTIONS)
    speeds = (0.5,) if args.quick else (0.25, 0.5)
    rotations = [(45.0, 100.0), (0.0, 0.0)] if args.quick else (
        [(a, r) for a in (-60.0, -30.0, 0.0, 30.0, 60.0) for r in (30.0, 100.0)] + [(0.0, 0.0)])
    conditions = [(w, s, None, 0.0) for w in worlds for s in scenes] + [
        (w, s, d, v) for v in speeds for d in directions for w in worlds for s in scenes]
    jobs = [(w, s, a, r, d, v) for (w, s, d, v) in conditions for (a, r) in rotations if d or r]
    start = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        results = dict(zip(jobs, pool.map(trial, jobs)))
    print(f"{len(jobs)} trials in {time.perf_counter() - start:.0f} s on {args.jobs} processes. Per condition: "
          "axis RMSD / rate median error over the rotating trials, [rotation reported under pure translation]; "
          "|tau| is camera 0's v/D (rad/s)")
    print(f"{'flight':<14} {'world':<6} sc | {'rotation only, cam 0':<22} {'joint, cam 0':<22} "
          f"{'rotation only, fused':<22} {'joint, fused':<22} | |tau|")

    def cell(rows, key):
        turning = [r[key] for a, r in rows if a[3]]
        pure = [r[key][1] for a, r in rows if not a[3]]
        text = ""
        if turning:
            ax = np.array([t[0] for t in turning])
            text = f"{math.sqrt(np.mean(ax ** 2)):5.2f}° {100 * np.median([t[1] for t in turning]):5.1f} %"
        if pure:
            text += f" [{pure[0]:4.1f}°/s]"
        return f"{text:<22}"
    for (w, s, d, v) in conditions:
        rows = [(a, r) for a, r in results.items() if a[0] == w and a[1] == s and a[4] == d and a[5] == v]
        print(f"{(d or 'none') + f' {v:g}':<14} {w:<6} {s}  | " + " ".join(cell(rows, k) for k in
              ("one", "one_joint", "fused", "fused_joint")) + f" | {np.median([r['tau'] for _, r in rows]):4.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
