"""The simulated sensor: a scene, a motion profile, the camera model and the pipeline in a loop.

The camera rotates about an axis in the equatorial plane of its own frame (docs/conventions.md section 4): the body-frame
update R_{n+1} = R_n Rot(a, omega dt) keeps the axis fixed to the camera when it changes, and for
a constant axis gives R_n = Rot(a, omega n dt) exactly. The automatic gain closes the loop: the
gain the pipeline commands for frame n is applied to the exposure of frame n + 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Protocol

import numpy as np

from .camera import CameraModel
from .config import NOISE_FRACTION, PipelineConfig
from .geometry import CAMERA_MOUNTS, axis_vector, rotation_matrix
from .pipeline import Pipeline, StepResult
from .render import FisheyeRenderer
from .scenes import Scene, make_scene


@dataclass(frozen=True, slots=True)
class Truth:
    """The simulator's ground truth for one frame."""

    t_s: float
    axis_deg: float
    rate_dps: float


class MotionProfile(Protocol):
    def at(self, t_s: float) -> tuple[float, float]:
        """(axis azimuth deg, signed rate deg/s) at time t_s."""


@dataclass(frozen=True)
class ConstantRotation:
    axis_deg: float
    rate_dps: float

    def at(self, t_s: float) -> tuple[float, float]:
        return self.axis_deg, self.rate_dps


@dataclass(frozen=True)
class AxisSteps:
    """Steps through a list of axes, dwell_s seconds each, at a constant rate; repeats."""

    axes_deg: tuple[float, ...]
    dwell_s: float
    rate_dps: float

    def __post_init__(self):
        if not self.axes_deg or self.dwell_s <= 0:
            raise ValueError("AxisSteps needs at least one axis and dwell_s > 0")

    def at(self, t_s: float) -> tuple[float, float]:
        k = int(t_s // self.dwell_s) % len(self.axes_deg)
        return float(self.axes_deg[k]), self.rate_dps


@dataclass(frozen=True)
class SinusoidalRate:
    """Rate oscillating about a fixed axis: rate = mean + amplitude sin(2 pi t / period)."""

    axis_deg: float
    amplitude_dps: float
    period_s: float
    mean_dps: float = 0.0

    def __post_init__(self):
        if self.period_s <= 0:
            raise ValueError("SinusoidalRate needs period_s > 0")

    def at(self, t_s: float) -> tuple[float, float]:
        return self.axis_deg, self.mean_dps + self.amplitude_dps * math.sin(2 * math.pi * t_s / self.period_s)


def constant_illumination(t_s: float) -> float:
    return 1.0


def illumination_step(t_step_s: float, factor: float) -> Callable[[float], float]:
    """Global illumination multiplied by factor from t_step_s on."""
    return lambda t: factor if t >= t_step_s else 1.0


def illumination_flicker(depth: float, freq_hz: float) -> Callable[[float], float]:
    """Sinusoidal global flicker 1 + depth sin(2 pi f t), e.g. mains light."""
    return lambda t: 1.0 + depth * math.sin(2 * math.pi * freq_hz * t)


class SimulatedSensor:
    """Renders the scene from the moving camera, exposes it and runs the pipeline, frame by frame.

    `camera` is the camera's place on the body (`geometry.CAMERA_MOUNTS`: 0 forward, 1 backward);
    the motion profile and `orientation` are the body's, so two sensors with the same motion see
    the same rotation from their two ends (`SimulatedRig`)."""

    def __init__(self, scene: Scene | str, motion: MotionProfile, seed: int = 0,
                 config: PipelineConfig | None = None, noise_fraction: float = NOISE_FRACTION,
                 illumination: Callable[[float], float] = constant_illumination,
                 renderer: FisheyeRenderer | None = None, camera: int = 0):
        if renderer is None:
            scene = make_scene(scene, seed) if isinstance(scene, str) else scene
            renderer = FisheyeRenderer(scene)
        self.renderer = renderer
        self.scene = renderer.scene
        self.motion = motion
        self.camera_index = camera
        self.mount = CAMERA_MOUNTS[camera]
        self.pipeline = Pipeline(config)
        self.fps = self.pipeline.config.fps
        # each camera its own noise: the seeds of camera 0 are the single-camera sensor's
        self.camera = CameraModel(seed=seed + 7919 + 104_729 * camera, noise_fraction=noise_fraction)
        self.illumination = illumination
        self.orientation = np.eye(3)                # the body's (camera 0's) orientation
        self.frame_index = 0
        self.last_frame: np.ndarray | None = None

    @property
    def t_s(self) -> float:
        return self.frame_index / self.fps

    def step(self) -> tuple[StepResult, Truth]:
        t = self.t_s
        axis_deg, rate_dps = self.motion.at(t)
        view = self.orientation if self.camera_index == 0 else self.orientation @ self.mount
        frame = self.camera.expose(self.renderer.render(view), self.illumination(t))
        result = self.pipeline.step(frame)
        self.camera.gain = result.gain
        self.last_frame = frame
        # advance the camera to the next frame's orientation (body-frame rotation)
        self.orientation = self.orientation @ rotation_matrix(axis_vector(axis_deg),
                                                              math.radians(rate_dps) / self.fps)
        self.frame_index += 1
        return result, Truth(t, axis_deg, rate_dps)

    def run(self, n_frames: int) -> list[tuple[StepResult, Truth]]:
        return [self.step() for _ in range(n_frames)]


class SimulatedRig:
    """One or two cameras on one body, in lock-step: the same scene (one renderer), the same motion,
    each camera with its own noise and pipeline. `step()` gives every camera's result for one frame."""

    def __init__(self, scene: Scene | str, motion: MotionProfile, cameras: int = 2, seed: int = 0,
                 config: PipelineConfig | None = None, noise_fraction: float = NOISE_FRACTION,
                 illumination: Callable[[float], float] = constant_illumination,
                 renderer: FisheyeRenderer | None = None):
        if cameras not in (1, 2):
            raise ValueError(f"a rig has 1 or 2 cameras, got {cameras!r}")
        first = SimulatedSensor(scene, motion, seed, config, noise_fraction, illumination, renderer, camera=0)
        # one prefiltered panorama; each camera its own render buffers, so cameras may step on
        # threads of their own (the renderer's remap and the pipeline's kernels release the GIL)
        self.sensors = [first] + [SimulatedSensor(first.scene, motion, seed, config, noise_fraction, illumination,
                                                  first.renderer.sibling(), camera=i) for i in range(1, cameras)]
        self.fps = first.fps

    @property
    def frame_index(self) -> int:
        return self.sensors[0].frame_index

    def step(self) -> tuple[list[StepResult], Truth]:
        results = [sensor.step() for sensor in self.sensors]
        return [r for r, _ in results], results[0][1]
