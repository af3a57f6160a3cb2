#!/usr/bin/env python3
"""The visual estimate against a flight controller's gyro, simulated on scenes A-F, both estimators.

    python benchmarks/bench_inertial.py [--scenes A,B,C,D,E,F] [--seconds 20] [--calibrate-s 10]
                                        [--estimators gradient,paper]

Per scene, one run of the simulated camera and pipeline (sensor_core.simulator.SimulatedSensor,
350 frames/s, scene seed 0, the shipped calibration) over the motion below; the pipeline makes both
estimates every frame (StepResult.gradient and StepResult.paper), so one run gives both. An
estimate's axis counts where its flags have FLAG_AXIS_VALID, its rate where they have
FLAG_RATE_VALID (docs/conventions.md sections 8 and 13); NaN otherwise.

Motion (a MotionProfile, seeded per scene from the scene's name): the rate is
A(t) sin(phi(t)) with phi' = 2 pi f(t), the amplitude A(t) wandering smoothly in [110, 150] deg/s
and the frequency f(t) in [0.3, 0.8] Hz (each a sum of three slow random sines, 0.02-0.1 Hz), so
the rate sweeps -150..+150 deg/s and crosses 0 quickly (at most about 0.2 s below 20 deg/s);
the axis steps every 2.5 s to a new azimuth drawn in [-55, 55] deg (at least 20 deg from the
last). The rate is held over each frame period, as the simulator applies it.

Gyro: the stand-in's simulated flight controller (transports.standin.autopilot): the true FRD
rates of the motion (`TrueMotion.rates`, `frd_rates` of the held profile: the camera's own truth)
at 250 Hz (HIGHRES_IMU's default), through `ImuModel.gyro` (MPU-6000-class white noise, turn-on
bias, bias walk; its own seeded stream, as the autopilot seeds it), turned into the project's
rotation vector by `sensor_core.inertial.gyro_rotation_vector`.

1. Delay: `estimate_delay` of the visual rate (350 Hz, valid samples) behind the gyro's rate
   projected on the true axis (250 Hz), over the whole run, +-0.2 s, 1 ms steps; the delay in ms
   and the peak correlation r. (estimate_delay drops the invalid samples and interpolates across
   them: where the rate is withheld for long stretches, r falls and the delay is less sure.)
2. Axis RMSD: the visual axis against the gyro's axis (`gyro_axis_rate` of the gyro vector delayed
   by the measured delay onto the visual times, `delayed`), modulo 180 deg, over the valid samples
   of the whole run where the true rate (delayed likewise) is at least 20 deg/s. "settled" leaves
   out the 0.3 s after each axis step (the estimate's filters turning to the new axis).
3. Alignment and rate: the station's `AlignmentCalibrator` (350 Hz, tau 10 s: the 2 x 2 map of the
   visual equatorial rotation onto the gyro's) fed every visual sample of the first --calibrate-s
   seconds with the gyro delayed by the measured delay, valid when the rate is; then it is frozen.
   Over the remaining samples with a valid rate and a true rate (delayed by the measured delay) of
   at least 20 deg/s: the median of |aligned - true| / |true| (fused; the aligned rotation about
   the visual axis) and of |visual - true| / |true| (raw). Goal: fused <= 5 %. The settled axis
   RMSD of those seconds before and after the alignment, the angle it turns an axis by, and its
   scale about the median visual axis ("gain").
   Beside it, how many calibration samples the RLS accepted, and "best one gain": the lowest
   median error any single gain gives on the evaluated samples (a search over the gain, knowing
   the truth), the floor of a gain-only correction: where it is far above 5 %, the estimate is not
   proportional to the true rate; where the RLS's error is far above it, the RLS did not get there.

Prints the profile, one table (scene x estimator) and the wall time; no asserts, exit status 0.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from sensor_core import PipelineConfig
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_RATE_VALID
from sensor_core.inertial import (GAIN_TAU_S, AlignmentCalibrator, axis_difference_deg, delayed, estimate_delay,
                                  gyro_axis_rate, gyro_rotation_vector, rate_on_axis)
from sensor_core.scenes import ARTIFICIAL, NATURALISTIC
from sensor_core.config import FPS
from sensor_core.simulator import SimulatedSensor
from sensor_core.trajectory import GimbalTrajectory
from sensor_core.trials import renderer_for
from transports.standin.autopilot import HIGHRES_IMU_INTERVAL_S, SEED_SALT, ImuModel, TrueMotion

SCENES = ARTIFICIAL + NATURALISTIC
ESTIMATORS = ("gradient", "paper")
SCENE_SEED = 0                      # the panoramas of accuracy.py and docs/results.md
GYRO_RATE_HZ = 1.0 / HIGHRES_IMU_INTERVAL_S
MAX_LAG_S = 0.2
LAG_STEP_S = 0.001
MIN_TRUE_RATE_DPS = 20.0
GOAL_FUSED_ERROR = 0.05
SETTLE_S = 0.3                      # "settled" axis RMSD: skip this long after each axis step
# the motion
AMPLITUDE_DPS = (110.0, 150.0)
FREQUENCY_HZ = (0.3, 0.8)
WANDER_HZ = (0.02, 0.1)
AXIS_DWELL_S = 2.5
AXIS_RANGE_DEG = 55.0
AXIS_MIN_STEP_DEG = 20.0


def motion_seed(scene: str) -> int:
    return zlib.crc32(f"bench_inertial {scene}".encode())


class _Wander:
    """A smooth random function in [lo, hi]: mid + half * (sum of three sines) / (sum of their amplitudes)."""

    def __init__(self, rng: np.random.Generator, lo: float, hi: float):
        self.mid, self.half = 0.5 * (lo + hi), 0.5 * (hi - lo)
        self.nu = rng.uniform(*WANDER_HZ, 3)
        self.psi = rng.uniform(0.0, 2 * math.pi, 3)
        c = rng.uniform(0.5, 1.0, 3)
        self.c = c / c.sum()

    def __call__(self, t):
        return self.mid + self.half * np.sum(self.c * np.sin(2 * math.pi * self.nu * t + self.psi))

    def integral(self, t):
        """The integral of the function from 0 to t (analytic)."""
        w = 2 * math.pi * self.nu
        return self.mid * t - self.half * np.sum(self.c / w * (np.cos(w * t + self.psi) - np.cos(self.psi)))


@dataclass(frozen=True, eq=False)
class SweptRate(GimbalTrajectory):
    """rate = A(t) sin(phi(t)), phi' = 2 pi f(t), about an axis that steps every dwell_s seconds."""

    seed: int
    axes_deg: tuple[float, ...]
    amplitude: _Wander
    frequency: _Wander
    phase0: float
    dwell_s: float = AXIS_DWELL_S
    fps: float = field(default=FPS, kw_only=True)

    @classmethod
    def draw(cls, seed: int, seconds: float) -> SweptRate:
        rng = np.random.default_rng(seed)
        axes = [float(rng.uniform(-AXIS_RANGE_DEG, AXIS_RANGE_DEG))]
        while len(axes) * AXIS_DWELL_S < seconds:
            a = float(rng.uniform(-AXIS_RANGE_DEG, AXIS_RANGE_DEG))
            if abs(a - axes[-1]) >= AXIS_MIN_STEP_DEG:
                axes.append(a)
        return cls(seed, tuple(axes), _Wander(rng, *AMPLITUDE_DPS), _Wander(rng, *FREQUENCY_HZ),
                   float(rng.uniform(0.0, 2 * math.pi)))

    def axis(self, t_s: float) -> float:
        return self.axes_deg[min(int(t_s // self.dwell_s), len(self.axes_deg) - 1)]

    def rate(self, t_s: float) -> float:
        return float(self.amplitude(t_s) * math.sin(self.phase0 + 2 * math.pi * self.frequency.integral(t_s)))

    def at(self, t_s: float) -> tuple[float, float]:
        return self.axis(t_s), self.rate(t_s)


def held(motion: SweptRate, t, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """(axis, rate) the camera turns at, at times t: the profile at the start of the frame period
    (the simulator's and TrueMotion's rule); NaN before 0."""
    t = np.atleast_1d(np.asarray(t, dtype=np.float64))
    axis, rate = np.full(t.shape, np.nan), np.full(t.shape, np.nan)
    for i, ti in enumerate(t):
        if math.isfinite(ti) and ti >= 0:
            axis[i], rate[i] = motion.at(math.floor(ti * fps + 1e-9) / fps)
    return axis, rate


@dataclass
class Run:
    scene: str
    motion: SweptRate
    fps: float
    t: np.ndarray                   # frame times, s
    estimates: dict                 # estimator -> (axis_deg, rate_dps, flags) arrays
    t_gyro: np.ndarray
    gyro: np.ndarray                # (n, 3) project rotation vectors, deg/s
    gyro_true_axis: np.ndarray      # the true axis at the gyro's times
    seconds: float                  # wall time of the run


def run_scene(scene: str, seconds: float) -> Run:
    t0 = time.perf_counter()
    motion = SweptRate.draw(motion_seed(scene), seconds)
    sensor = SimulatedSensor(scene, motion, seed=SCENE_SEED, config=PipelineConfig(),
                             renderer=renderer_for(scene, SCENE_SEED))
    n = round(seconds * sensor.fps)
    t = np.empty(n)
    est = {e: (np.empty(n), np.empty(n), np.empty(n, dtype=np.int64)) for e in ESTIMATORS}
    for k in range(n):
        r, truth = sensor.step()           # the StepResult (and its flow) is dropped: 0.44 MiB a frame
        t[k] = truth.t_s
        for name, e in (("gradient", r.gradient), ("paper", r.paper)):
            a, w, f = est[name]
            a[k], w[k], f[k] = e.axis_deg, e.rate_dps, e.flags
    # the flight controller's gyro on the same truth
    truth = TrueMotion(motion)
    imu = ImuModel(np.random.default_rng((motion.seed, SEED_SALT)))
    t_gyro = np.arange(math.floor(seconds * GYRO_RATE_HZ) + 1) / GYRO_RATE_HZ
    frd = np.array([imu.gyro(truth.rates(tg), tg, GYRO_RATE_HZ) for tg in t_gyro])
    gyro = gyro_rotation_vector(frd[:, 0], frd[:, 1], frd[:, 2])
    true_axis, _ = held(motion, t_gyro, sensor.fps)
    return Run(scene, motion, sensor.fps, t, est, t_gyro, gyro, true_axis, time.perf_counter() - t0)


def _median(x: np.ndarray) -> float:
    return float(np.median(x)) if x.size else math.nan


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(x ** 2))) if x.size else math.nan


def best_gain(visual: np.ndarray, truth: np.ndarray) -> tuple[float, float]:
    """(gain, median error) of the single gain with the smallest median |gain * visual - truth| / |truth|
    (an oracle: it knows the truth of the samples it is judged on), by a search over log(gain)."""
    if not visual.size:
        return math.nan, math.nan
    ratio = visual / truth

    def errors(g):
        return np.median(np.abs(g[:, None] * ratio[None, :] - 1.0), axis=1)

    grid = np.geomspace(1e-3, 1e3, 601)
    i = int(np.argmin(errors(grid)))
    fine = np.geomspace(grid[max(i - 1, 0)], grid[min(i + 1, grid.size - 1)], 201)
    e = errors(fine)
    j = int(np.argmin(e))
    return float(fine[j]), float(e[j])


def analyse(run: Run, estimator: str, calibrate_s: float) -> dict:
    axis_v, rate_v, flags = run.estimates[estimator]
    axis_ok = ((flags & FLAG_AXIS_VALID) != 0) & np.isfinite(axis_v)
    rate_ok = ((flags & FLAG_RATE_VALID) != 0) & np.isfinite(rate_v) & axis_ok
    rate_valid = np.where(rate_ok, rate_v, np.nan)
    # 1. delay of the visual rate behind the gyro's rate about the true axis
    gyro_on_true = rate_on_axis(run.gyro, run.gyro_true_axis)
    delay_s, peak = estimate_delay(run.t_gyro, gyro_on_true, run.t, rate_valid, MAX_LAG_S, LAG_STEP_S)
    d = delay_s if math.isfinite(delay_s) else 0.0
    # the gyro and the truth, delayed onto the visual samples
    gyro_d = delayed(run.t, run.t_gyro, run.gyro, d)
    _, true_rate_d = held(run.motion, run.t - d, run.fps)
    moving = np.abs(true_rate_d) >= MIN_TRUE_RATE_DPS          # NaN compares false
    # 2. axis RMSD against the gyro's axis
    gyro_axis, _ = gyro_axis_rate(gyro_d)
    diff = axis_difference_deg(axis_v, gyro_axis)
    use = axis_ok & moving & np.isfinite(diff)
    since_step = np.mod(run.t - d, run.motion.dwell_s)
    settled = use & (since_step >= SETTLE_S)
    # 3. the station's alignment against the gyro over the first calibrate_s, frozen after
    cal = AlignmentCalibrator(run.fps, GAIN_TAU_S)
    theta = np.radians(axis_v)
    visual_xy = np.stack([rate_v * np.cos(theta), rate_v * np.sin(theta)], axis=1)
    for i in np.flatnonzero(run.t < calibrate_s):
        cal.update(visual_xy[i], gyro_d[i, :2], bool(rate_ok[i]))
    a = cal.matrix
    aligned_xy = visual_xy @ a.T
    # the aligned rotation about the visual axis (signed as the visual rate) and its own axis
    aligned_rate = aligned_xy[:, 0] * np.cos(theta) + aligned_xy[:, 1] * np.sin(theta)
    aligned_axis = np.degrees(np.arctan2(aligned_xy[:, 1], aligned_xy[:, 0]))
    ev = (run.t >= calibrate_s) & rate_ok & moving
    truth = true_rate_d[ev]
    raw = np.abs(rate_v[ev] - truth) / np.abs(truth)
    fused = np.abs(aligned_rate[ev] - truth) / np.abs(truth)
    oracle_gain, oracle = best_gain(rate_v[ev], truth)
    after = run.t >= calibrate_s
    diff_aligned = axis_difference_deg(aligned_axis, gyro_axis)
    both = settled & after & np.isfinite(diff_aligned)          # the aligned axis needs the rate too
    return {"axis_rmsd": _rms(diff[use]), "axis_rmsd_settled": _rms(diff[settled]), "axis_samples": int(use.sum()),
            "axis_rmsd_aligned": _rms(diff_aligned[both]), "axis_rmsd_before": _rms(diff[both]),
            "delay_ms": 1e3 * delay_s, "peak": peak, "gain": cal.scale_on_axis(float(np.nanmedian(axis_v[ev])))
            if ev.any() else math.nan, "turn": cal.axis_offset_deg, "updates": cal.updates,
            "raw": _median(raw), "fused": _median(fused), "fused_p90": float(np.percentile(fused, 90)) if fused.size else math.nan,
            "rate_samples": int(ev.sum()), "oracle_gain": oracle_gain, "oracle": oracle,
            "axis_valid": float(np.mean(axis_ok[after])), "rate_valid": float(np.mean(rate_ok[after]))}


class _Parser(argparse.ArgumentParser):
    def error(self, message):                   # one sentence on stderr, exit 2
        print(f"bench_inertial: {message}.", file=sys.stderr)
        sys.exit(2)


def _fail(message: str) -> int:
    print(f"bench_inertial: {message}.", file=sys.stderr)
    return 2


def main(argv=None) -> int:
    ap = _Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", default=",".join(SCENES), help="comma-separated, of A-F (default all)")
    ap.add_argument("--seconds", type=float, default=20.0, help="length of each scene's run, s (default 20)")
    ap.add_argument("--calibrate-s", type=float, default=10.0, help="online gain calibration time, s (default 10)")
    ap.add_argument("--estimators", default=",".join(ESTIMATORS), help="comma-separated: gradient, paper")
    args = ap.parse_args(argv)
    scenes = [s.strip() for s in args.scenes.split(",") if s.strip()]
    estimators = [e.strip() for e in args.estimators.split(",") if e.strip()]
    if not scenes or any(s not in SCENES for s in scenes) or len(set(scenes)) != len(scenes):
        return _fail(f"--scenes must be distinct names out of {', '.join(SCENES)}, got {args.scenes!r}")
    if not estimators or any(e not in ESTIMATORS for e in estimators) or len(set(estimators)) != len(estimators):
        return _fail(f"--estimators must be gradient, paper or both, comma-separated, got {args.estimators!r}")
    if not (math.isfinite(args.calibrate_s) and args.calibrate_s > 0):
        return _fail(f"--calibrate-s must be a positive number of seconds, got {args.calibrate_s!r}")
    if not (math.isfinite(args.seconds) and args.calibrate_s + 1.0 <= args.seconds <= 3600.0):
        return _fail(f"--seconds must be at least --calibrate-s + 1 s ({args.calibrate_s + 1.0:g}) "
                     f"and at most 3600, got {args.seconds!r}")

    t_start = time.perf_counter()
    print(f"visual vs gyro, simulated: {args.seconds:g} s per scene at 350 frames/s (scene seed {SCENE_SEED}), "
          f"gyro {GYRO_RATE_HZ:.0f} Hz (stand-in autopilot's ImuModel on the camera's truth); delay by "
          f"cross-correlation (+-{MAX_LAG_S * 1e3:.0f} ms, {LAG_STEP_S * 1e3:g} ms steps) of the valid visual rate "
          f"with the gyro on the true axis; axis RMSD vs the delayed gyro's axis, mod 180, valid samples with "
          f"|true| >= {MIN_TRUE_RATE_DPS:g} deg/s; the station's 2 x 2 alignment by RLS (tau {GAIN_TAU_S:g} s, 350 Hz, "
          f"gyro delayed) over the first {args.calibrate_s:g} s, frozen, then median "
          f"|rate - true| / |true| of the rest (valid, |true| >= {MIN_TRUE_RATE_DPS:g} deg/s, truth delayed)")
    print(f"motion: rate = A(t) sin(phi), phi' = 2 pi f(t), A in [{AMPLITUDE_DPS[0]:g}, {AMPLITUDE_DPS[1]:g}] "
          f"deg/s, f in [{FREQUENCY_HZ[0]:g}, {FREQUENCY_HZ[1]:g}] Hz (smooth random, {WANDER_HZ[0]:g}-"
          f"{WANDER_HZ[1]:g} Hz); the axis steps every {AXIS_DWELL_S:g} s in [-{AXIS_RANGE_DEG:g}, "
          f"{AXIS_RANGE_DEG:g}] deg:")
    runs = []
    for s in scenes:
        run = run_scene(s, args.seconds)
        runs.append(run)
        _, rate = held(run.motion, run.t, run.fps)
        slow = np.abs(rate) < MIN_TRUE_RATE_DPS
        # the longest stretch below MIN_TRUE_RATE_DPS
        edges = np.diff(np.concatenate([[0], slow.astype(np.int8), [0]]))
        longest = float(np.max(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1))) / run.fps if slow.any() else 0.0
        print(f"  {s}: seed {run.motion.seed:>10}, axes " + " ".join(f"{a:+.0f}" for a in run.motion.axes_deg)
              + f" deg; rate {np.min(rate):+.0f}..{np.max(rate):+.0f} deg/s, |rate| < {MIN_TRUE_RATE_DPS:g} "
              f"{100 * np.mean(slow):.0f} % of the time (longest {longest:.2f} s); "
              f"{run.t.size} frames in {run.seconds:.1f} s")

    print()
    print("scene  estimator  axis RMSD  (settled)  after: raw -> aligned  turn    delay ms (peak r)  raw rate err  "
          "fused rate err  (p90)     gain (RLS samples)  best one gain  valid axis/rate  goal <= 5 %")
    missed = []
    for run in runs:
        for e in estimators:
            r = analyse(run, e, args.calibrate_s)
            ok = math.isfinite(r["fused"]) and r["fused"] <= GOAL_FUSED_ERROR
            if not ok:
                missed.append(f"{run.scene}/{e}")
            print(f"{run.scene:5}  {e:9}  {r['axis_rmsd']:7.2f}°  ({r['axis_rmsd_settled']:5.2f}°)  "
                  f"{r['axis_rmsd_before']:8.2f}° -> {r['axis_rmsd_aligned']:5.2f}°  {r['turn']:+5.2f}°  "
                  f"{r['delay_ms']:7.1f} ({r['peak']:.3f})    {100 * r['raw']:8.1f} %    {100 * r['fused']:8.1f} %   "
                  f"({100 * r['fused_p90']:5.1f} %)  {r['gain']:6.3f} ({r['updates']:5d})    "
                  f"{100 * r['oracle']:5.1f} % @ {r['oracle_gain']:<6.3g}  "
                  f"{100 * r['axis_valid']:5.1f}/{100 * r['rate_valid']:5.1f} %"
                  f"   {'ok' if ok else 'MISSED'}")
    print("(settled: without the 0.3 s after each axis step; p90: 90th percentile of the fused error; RLS samples: "
          f"the calibration samples the RLS accepted, of {round(args.calibrate_s * 350)} frames; best one gain: "
          "the lowest median error any single gain gives on the evaluated samples, and that gain (an oracle: the "
          "floor of a gain-only correction); valid: share of the frames after the calibration with a valid axis / "
          "rate)")
    print(f"fused rate error <= 5 %: {'met on every row' if not missed else 'missed by ' + ', '.join(missed)}")
    wall = time.perf_counter() - t_start
    frames = sum(r.t.size for r in runs)
    print(f"wall time {wall:.1f} s ({frames} frames, {frames / wall:.0f} frames/s including the analysis)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
