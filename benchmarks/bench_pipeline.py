#!/usr/bin/env python3
"""Speed and memory of Pipeline.step on one core, against a straightforward numpy implementation
of the same stages run in the same process on the same frames, and what the simulated camera of
the stand-in costs a frame.

    python benchmarks/bench_pipeline.py [--frames 3000] [--repeats 3] [--camera-frames 300]

Prints frames/s for float and fixed-point arithmetic and the goals judged in the same run: the
ratio to the probe (the first release's naive numpy stages, NumpyPipeline(gradient=False), measured
in the same run: float >= 5x, fixed >= 3.5x) and the absolute goals (10,000 float, 6,000 fixed
frames/s on an idle core) scaled by how fast the machine runs today (the probe against its quiet
rate); the numpy baselines (every stage, the gradient sums included:
sensor_core.gradient.reference_sums), the speed-up, the largest difference between the two
implementations' dendrites and gradient sums (they compute the same thing), what the gradient
stage alone costs, and the memory one pipeline holds. Then the simulated camera's step
(SimulatedSensor.step, as a stand-in's camera process runs it, then camera_frame) split into
render, expose, pipeline and camera_frame, in us a frame, for the scene A and E panoramas and the
world the kernel warm-up flies (field, circle). Every time is on the process's CPU clock, so that a
busy machine's other processes do not count.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
import tracemalloc

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np

from sensor_core import Pipeline, PipelineConfig
from sensor_core import fixedpoint as fx
from sensor_core.camera import CameraModel, sigma_dn
from sensor_core.gradient import N_SUMS, GradientSums, noise_table, reference_sums
from sensor_core.geometry import VS_CENTRES_DEG, VS_SPACING_DEG, circle_mask, rotation_matrix, axis_vector
from sensor_core.preprocess import log_lut
from sensor_core.render import FisheyeRenderer
from sensor_core.scenes import make_scene


#: the paper's stages alone in numpy (NumpyPipeline(gradient=False)), frames/s on this machine when
#: it was quiet (docs/figures.md, `python benchmarks/bench_pipeline.py`): a probe of how fast the machine runs today, so that
#: the absolute goals can be judged on a busy machine (goal x probe now / probe then)
PROBE_REFERENCE = {"float": 2318.0, "fixed": 846.0}
#: the goals (the issue's): frames/s on an idle core, and at least this many times the probe's rate in the same run
GOALS = {"float": (10_000, 5.0), "fixed": (6_000, 3.5)}
#: the simulated cameras the camera line measures: (label, world, scene, trajectory, camera)
CAMERA_RUNS = (("panorama A, camera 0", "panorama", "A", None, 0), ("panorama E, camera 1", "panorama", "E", None, 1),
               ("field circle, camera 0", "field", "A", "circle", 0))


class NumpyPipeline:
    """The same computation written the obvious way with whole-array numpy expressions; without the
    gradient stage (gradient=False) it is the first release's baseline, the machine probe."""

    def __init__(self, config: PipelineConfig, gradient: bool = True):
        self.c = config
        self.gradient = gradient
        self.fixed = config.arithmetic == "fixed"
        self.a_hp = -math.expm1(-1 / (config.fps * config.tau_hp))
        self.a_lp = -math.expm1(-1 / (config.fps * config.tau_lp))
        self.lut = log_lut(config.log_scale)
        self.mask = circle_mask()
        self.mean = self.lp = None
        self.gain_lp = None
        self.log_prev = None
        if self.fixed:
            self.lut = fx.quantise(self.lut).astype(np.int64)
            self.a_hp, self.a_lp = fx.quantise_alpha(self.a_hp), fx.quantise_alpha(self.a_lp)
        # the camera's fixed noise does not depend on the gain: one noise table
        self.noise = noise_table(self.lut, lambda mu: sigma_dn(mu, 1.0, config.noise_model, config.noise_fraction),
                                 self.fixed)

    def step(self, frame):
        m = frame[self.mask].mean()                                   # automatic gain
        self.gain_lp = m if self.gain_lp is None else self.gain_lp + (m - self.gain_lp) / self.c.fps
        x = self.lut[frame]
        if self.fixed:
            g = fx.STATE_GUARD_BITS
            if self.mean is None:
                self.mean, self.lp = x << g, np.zeros_like(x)
            self.mean = self.mean + ((self.a_hp * ((x << g) - self.mean) + 64) >> 7)
            hp = np.clip(x - ((self.mean + (1 << (g - 1))) >> g), fx.Q_MIN, fx.Q_MAX)
            self.lp = self.lp + ((self.a_lp * ((hp << g) - self.lp) + 64) >> 7)
            lp = np.clip((self.lp + (1 << (g - 1))) >> g, fx.Q_MIN, fx.Q_MAX)

            def corr(la, a, lb, b):
                p1 = np.clip((la * b + 64) >> 7, fx.Q_MIN, fx.Q_MAX)
                p2 = np.clip((a * lb + 64) >> 7, fx.Q_MIN, fx.Q_MAX)
                return np.clip(p1 - p2, fx.Q_MIN, fx.Q_MAX)
        else:
            if self.mean is None:
                self.mean, self.lp = x.copy(), np.zeros_like(x)
            self.mean = self.mean + self.a_hp * (x - self.mean)
            hp = x - self.mean
            self.lp = self.lp + self.a_lp * (hp - self.lp)
            lp = self.lp

            def corr(la, a, lb, b):
                return la * b - a * lb
        # the gradient sums, with the noise sum indexed by the high-pass's state after this frame
        sums = (reference_sums(self.log_prev, x, self.c.arithmetic, self.mean, self.noise)
                if self.gradient and self.log_prev is not None else np.zeros(N_SUMS))
        self.log_prev = x
        flow = np.zeros((2,) + frame.shape, hp.dtype)
        flow[0, :, 1:] = corr(lp[:, :-1], hp[:, :-1], lp[:, 1:], hp[:, 1:])
        flow[1, 1:, :] = corr(lp[:-1, :], hp[:-1, :], lp[1:, :], hp[1:, :])
        masked = flow * self.mask
        vs = masked[1].sum(axis=0).reshape(10, 24).sum(axis=1)
        hs = masked[0].sum(axis=1).reshape(3, 80).sum(axis=1)
        d = np.concatenate([vs, hs]).astype(np.float64)
        if self.fixed:
            d = np.clip(d, fx.ACC_MIN, fx.ACC_MAX) / fx.ONE
        x10 = d[:10].copy()
        x10[9] += d[10]
        axon = self.c.coupling @ x10
        s = np.signbit(axon)
        k = np.nonzero(s[:-1] != s[1:])[0]
        if k.size != 1:                      # no crossing, or several: no estimate
            return d, math.nan, sums
        crossing = VS_CENTRES_DEG[k[0]] + VS_SPACING_DEG * axon[k[0]] / (axon[k[0]] - axon[k[0] + 1])
        return d, crossing, sums


def frames_for(n_unique: int) -> list[np.ndarray]:
    renderer = FisheyeRenderer(make_scene("A", 0))
    cam = CameraModel(seed=0)
    step = rotation_matrix(axis_vector(20.0), math.radians(60.0) / 350.0)
    orientation, frames = np.eye(3), []
    for _ in range(n_unique):
        frames.append(cam.expose(renderer.render(orientation)))
        orientation = orientation @ step
    return frames


def rate(step, frames, n: int, repeats: int) -> float:
    """Frames/s of step, the best of `repeats` runs of n frames, on the process's CPU clock: on a
    shared machine the time other processes take the core does not count (idle, it is the wall clock)."""
    for f in frames[:8]:
        step(f)
    best = 0.0
    for _ in range(repeats):
        t0 = time.process_time()
        for i in range(n):
            step(frames[i % len(frames)])
        best = max(best, n / max(time.process_time() - t0, 1e-9))
    return best


class _Timed:
    """Calls `call` and adds the CPU time it took to `totals[name]`: a stopwatch around a real part."""

    def __init__(self, call, totals: dict, name: str):
        self.call, self.totals, self.name = call, totals, name

    def __call__(self, *a, **k):
        t0 = time.process_time()
        try:
            return self.call(*a, **k)
        finally:
            self.totals[self.name] += time.process_time() - t0


def camera_split(world: str, scene: str, trajectory: str | None, camera: int, frames: int, repeats: int) -> dict:
    """us a frame of a stand-in camera's step (transports.standin.camera_process: build_sensor's
    SimulatedSensor.step, then camera_frame, every frame with its image as at images_every 1 and
    flow stride 4): render (the step less the exposure and the pipeline: the trajectory and the
    truth are in it), expose, pipeline, camera_frame. The best of `repeats` runs of `frames`."""
    from sensor_core.simulator import CameraOptions
    from transports.standin.camera_process import build_sensor, camera_frame
    from transports.standin.runner import StandInOptions, resolve_motion
    motion = resolve_motion(StandInOptions(world=world, scene=scene, trajectory=trajectory, serial=None,
                                           control_port=None))
    sensor = build_sensor((world, scene, 0), motion, 0, PipelineConfig(), camera, CameraOptions())
    totals = {"step": 0.0, "expose": 0.0, "pipeline": 0.0, "camera_frame": 0.0}
    sensor.camera.expose = _Timed(sensor.camera.expose, totals, "expose")
    sensor.pipeline.step = _Timed(sensor.pipeline.step, totals, "pipeline")
    step, framed = _Timed(sensor.step, totals, "step"), _Timed(camera_frame, totals, "camera_frame")
    best = None
    for repeat in range(repeats + 1):                     # the first run warms up
        for k in totals:
            totals[k] = 0.0
        for _ in range(frames):
            result, truth = step()
            framed(result, sensor.last_frame, True, 4, truth.median_depth_m)
        split = {"render": totals["step"] - totals["expose"] - totals["pipeline"], "expose": totals["expose"],
                 "pipeline": totals["pipeline"], "camera_frame": totals["camera_frame"]}
        if repeat and (best is None or sum(split.values()) < sum(best.values())):
            best = split
    return {k: v / frames * 1e6 for k, v in best.items()}


def pipeline_bytes(config: PipelineConfig) -> int:
    tracemalloc.start()
    p = Pipeline(config)
    p.step(np.zeros((240, 240), np.uint8))
    size = tracemalloc.get_traced_memory()[0]
    tracemalloc.stop()
    del p
    return size


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--camera-frames", type=int, default=300)
    args = ap.parse_args(argv)
    if args.frames < 10 or args.repeats < 1 or args.camera_frames < 10:
        print("bench_pipeline: --frames and --camera-frames must be >= 10 and --repeats >= 1", file=sys.stderr)
        return 2
    frames = frames_for(64)
    print(f"Pipeline.step on one core, 240x240, {args.frames} frames (best of {args.repeats}), scene A rotating")
    for arithmetic, (goal, times) in GOALS.items():
        cfg = PipelineConfig(arithmetic=arithmetic)
        ours = Pipeline(cfg)
        base = NumpyPipeline(cfg)
        r_ours = rate(ours.step, frames, args.frames, args.repeats)
        r_base = rate(base.step, frames, max(args.frames // 10, 10), args.repeats)
        r_probe = rate(NumpyPipeline(cfg, gradient=False).step, frames, max(args.frames // 5, 10), args.repeats)
        machine = r_probe / PROBE_REFERENCE[arithmetic]
        a, b = Pipeline(cfg), NumpyPipeline(cfg)
        diffs, scale, diff_x, diff_s = [], 0.0, 0.0, 0.0
        for f in frames:
            ra, (db, xb, sb) = a.step(f), b.step(f)
            diffs.append(float(np.max(np.abs(ra.dendrites - db))))
            scale = max(scale, float(np.max(np.abs(db))))
            if np.any(sb):
                diff_s = max(diff_s, float(np.max(np.abs(ra.sums - sb)) / np.max(np.abs(sb))))
            if math.isfinite(xb) and math.isfinite(ra.paper.axis_deg):
                diff_x = max(diff_x, abs(ra.crossing_deg - xb))
        diff = max(diffs) / scale
        stage = GradientSums(arithmetic, float(np.max(np.abs(ours.preprocessor.lut))))
        logs = [ours.preprocessor.lut[f] for f in frames]
        r_stage = rate(stage.step, logs, args.frames, args.repeats)
        scaled = goal * min(machine, 1.0)
        ratio = r_ours / r_probe
        print(f"{arithmetic:5}: {r_ours:7.0f} frames/s ({1e6 / r_ours:5.1f} us/frame); "
              f"{ratio:4.2f}x the probe ({r_probe:.0f} frames/s), goal >= {times}x: {'met' if ratio >= times else 'MISSED'}; "
              f"goal >= {goal} frames/s on an idle core: the machine runs at {machine:.2f} of its quiet speed "
              f"today, so >= {scaled:.0f}: {'met' if r_ours >= scaled else 'MISSED'}; numpy baseline {r_base:6.0f} "
              f"frames/s; speed-up {r_ours / r_base:4.1f}x; largest dendrite difference / largest dendrite {diff:.1e}, "
              f"gradient sums {diff_s:.1e}, crossing difference {diff_x:.1e} deg")
        print(f"       the gradient stage alone: {1e6 / r_stage:5.1f} us/frame")
        print(f"       memory held by one pipeline: {pipeline_bytes(cfg) / 2**20:.2f} MiB "
              f"(plus {2 * 240 * 240 * 4 / 2**20:.2f} MiB for each StepResult's flow)")
    print(f"the simulated camera's step, {args.camera_frames} frames (best of {args.repeats}), us a frame "
          f"(CPU time), default options, float:")
    for label, world, scene, trajectory, camera in CAMERA_RUNS:
        split = camera_split(world, scene, trajectory, camera, args.camera_frames, args.repeats)
        print(f"       {label:24}: render {split['render']:6.0f}, expose {split['expose']:5.0f}, "
              f"pipeline {split['pipeline']:5.0f}, camera_frame {split['camera_frame']:4.0f}; "
              f"total {sum(split.values()):6.0f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
