"""The simulated sensor: a world, a trajectory, the camera model and the pipeline in a loop.

Each frame n, at t = n / fps, the trajectory gives the vehicle's state (sensor_core.trajectory:
pose, body rates, velocity), the world's renderer draws what camera i sees from that pose
(sensor_core.world; a panorama at infinity is the first releases' world, sensor_core.render), the
camera model exposes it (sensor_core.camera) and the pipeline runs on the frame. The automatic
gain closes the loop: the gain the pipeline commands for frame n is applied to the exposure of
frame n + 1.

The gimbal trajectories (ConstantRotation, AxisSteps, SinusoidalRate) turn the camera about an
axis in the equatorial plane of its own frame (docs/conventions.md section 4), R_{n+1} =
R_n Rot(a, omega dt), exactly as the first releases did: in the panorama world with ideal camera
options their frames are the same bit for bit.

`CameraOptions` are the camera's departures from the ideal one: the sensor noise model, the light
level, mains flicker, motion blur over the exposure, and the true lens and mount (the pipeline's
templates keep the nominal ones). `CameraOptions()` is the ideal camera of the first releases.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .camera import NOISE_MODELS, CameraModel
from .config import EXPOSURE_S, NOISE_FRACTION, PipelineConfig
from .geometry import CIRCLE_RADIUS_PX, HALF_FOV_DEG, axis_vector, rotation_matrix
from .optics import NOMINAL_LENS, Lens
from .pipeline import Pipeline, StepResult
from .scenes import Scene, make_scene
from .trajectory import (AxisSteps, ConstantRotation, GimbalTrajectory, SinusoidalRate, Trajectory,
                         VehicleState)
from .world import World, make_world

#: the first releases' name for what drives the camera; any Trajectory does
MotionProfile = Trajectory
__all__ = ["AxisSteps", "CameraOptions", "ConstantRotation", "GimbalTrajectory", "MotionProfile", "SimulatedRig",
           "SimulatedSensor", "SinusoidalRate", "Trajectory", "Truth", "constant_illumination",
           "illumination_flicker", "illumination_step"]

MAINS_FLICKER_HZ = (100.0, 120.0)     # lights on 50 Hz and 60 Hz mains flicker at twice the mains frequency
RAD_PER_PX = math.radians(HALF_FOV_DEG) / CIRCLE_RADIUS_PX
BLUR_STEP_PX = 0.25                   # motion blur: one sub-exposure render per this much image motion ...
MAX_BLUR_RENDERS = 16                 # ... and at most this many a frame


@dataclass(frozen=True, slots=True)
class CameraOptions:
    """The camera's departures from the ideal one (the defaults are the ideal one, the first
    releases' camera, and reproduce their frames bit for bit).

    noise: camera.NOISE_MODELS ("fixed": 2.2 % of full scale whatever the gain; "sensor": shot and
    read noise through the gain). light: the scene's light level (x0.1 is dim; the automatic gain
    answers it). flicker_hz, flicker_depth: mains-powered light, 1 + depth sin(2 pi f t) averaged
    over the exposure. blur: render the exposure (exposure_s, centred on the frame's time) as the
    mean of several poses. lens: the true lens (the pipeline keeps the nominal one). mount_error_deg:
    the camera turned on its mount by this rotation vector (deg, camera components)."""

    noise: str = "fixed"
    light: float = 1.0
    flicker_hz: float = MAINS_FLICKER_HZ[0]
    flicker_depth: float = 0.0
    blur: bool = False
    exposure_s: float = EXPOSURE_S
    lens: Lens = NOMINAL_LENS
    mount_error_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self):
        if self.noise not in NOISE_MODELS:
            raise ValueError(f"camera noise must be one of {', '.join(NOISE_MODELS)}, got {self.noise!r}")
        if not (math.isfinite(self.light) and self.light > 0):
            raise ValueError(f"the light level must be a finite number > 0, got {self.light!r}")
        if not (math.isfinite(self.flicker_hz) and 0 < self.flicker_hz <= 1000):
            raise ValueError(f"the flicker frequency must be in (0, 1000] Hz, got {self.flicker_hz!r}")
        if not 0 <= self.flicker_depth < 1:
            raise ValueError(f"the flicker depth must be in [0, 1), got {self.flicker_depth!r}")
        if not (math.isfinite(self.exposure_s) and 0 < self.exposure_s <= 0.1):
            raise ValueError(f"the exposure must be in (0, 0.1] s, got {self.exposure_s!r}")
        if len(self.mount_error_deg) != 3 or not all(math.isfinite(v) and abs(v) <= 10 for v in self.mount_error_deg):
            raise ValueError(f"the mount error is a rotation vector of three angles within 10 deg, got {self.mount_error_deg!r}")
        object.__setattr__(self, "mount_error_deg", tuple(float(v) for v in self.mount_error_deg))

    @property
    def is_ideal(self) -> bool:
        return self == CameraOptions()

    def mount_error(self) -> np.ndarray | None:
        """The mount error as a rotation matrix in camera components (None: none)."""
        v = np.radians(np.asarray(self.mount_error_deg, dtype=np.float64))
        angle = float(np.linalg.norm(v))
        return None if angle == 0.0 else rotation_matrix(v / angle, angle)

    def flicker(self) -> Callable[[float], float] | None:
        """The flicker's factor on the illumination of a frame exposed around t (None: steady light)."""
        if self.flicker_depth == 0.0:
            return None
        return illumination_flicker(self.flicker_depth, self.flicker_hz, self.exposure_s)

    def describe(self) -> dict:
        return {"noise": self.noise, "light": self.light, "flicker_hz": self.flicker_hz,
                "flicker_depth": self.flicker_depth, "blur": self.blur, "exposure_s": self.exposure_s,
                "focal_scale": self.lens.focal_scale, "centre_offset_px": list(self.lens.centre_offset_px),
                "mount_error_deg": list(self.mount_error_deg)}

    @classmethod
    def from_description(cls, d: dict) -> "CameraOptions":
        d = dict(d)
        lens = Lens(float(d.pop("focal_scale", 1.0)), tuple(d.pop("centre_offset_px", (0.0, 0.0))))
        return cls(lens=lens, **{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


@dataclass(frozen=True, slots=True)
class Truth:
    """The simulator's ground truth for one frame: the body's (camera 0's) equatorial rotation, and
    the whole state of the vehicle with the median depth camera 0 saw (inf at infinity)."""

    t_s: float
    axis_deg: float
    rate_dps: float
    state: VehicleState | None = None
    median_depth_m: float = math.inf

    @property
    def v_over_d(self) -> float:
        """Translation speed over the median depth, rad/s (docs/conventions.md section 14)."""
        if self.state is None or not self.median_depth_m > 0:
            return 0.0
        return float(np.linalg.norm(self.state.velocity_ned)) / self.median_depth_m


def constant_illumination(t_s: float) -> float:
    return 1.0


def illumination_step(t_step_s: float, factor: float) -> Callable[[float], float]:
    """Global illumination multiplied by factor from t_step_s on."""
    return lambda t: factor if t >= t_step_s else 1.0


def illumination_flicker(depth: float, freq_hz: float, exposure_s: float = 0.0) -> Callable[[float], float]:
    """Sinusoidal global flicker 1 + depth sin(2 pi f t), e.g. mains light, as a frame exposed for
    exposure_s around t integrates it: the mean over the exposure is 1 + depth sinc(f T) sin(2 pi f t)
    (0: an instantaneous exposure)."""
    x = math.pi * freq_hz * exposure_s
    attenuation = math.sin(x) / x if x > 0 else 1.0
    amplitude = depth * attenuation
    return lambda t: 1.0 + amplitude * math.sin(2 * math.pi * freq_hz * t)


def _as_world(scene: Scene | str | World, seed: int) -> World:
    """A world: a World as it is; a scene (or a scene's name) as the panorama world of that scene."""
    if isinstance(scene, World):
        return scene
    if isinstance(scene, str):
        return make_world("panorama", scene, seed)
    return make_world("panorama", scene=scene, seed=seed)


class SimulatedSensor:
    """Renders the world from the moving camera, exposes it and runs the pipeline, frame by frame.

    `scene` is a World (sensor_core.world), or a Scene or a scene's name for the panorama at
    infinity. `motion` is the body's trajectory (sensor_core.trajectory); `camera` is the camera's
    place on the body (`geometry.CAMERA_MOUNTS`: 0 forward, 1 backward), so two sensors with the same
    trajectory see the same motion from their two ends (`SimulatedRig`). `options` are the
    camera's departures from the ideal one (`CameraOptions`)."""

    def __init__(self, scene: Scene | str | World, motion: Trajectory, seed: int = 0,
                 config: PipelineConfig | None = None, noise_fraction: float = NOISE_FRACTION,
                 illumination: Callable[[float], float] = constant_illumination,
                 renderer=None, camera: int = 0, options: CameraOptions | None = None):
        self.options = options = options if options is not None else CameraOptions()
        if renderer is None:
            self.world = _as_world(scene, seed)
            renderer = self.world.renderer(options.lens)
        else:
            self.world = getattr(renderer, "world", None)
        self.renderer = renderer
        self.scene = renderer.scene
        if not hasattr(motion, "state"):
            raise TypeError(f"the simulator takes a trajectory (sensor_core.trajectory), got {type(motion).__name__}")
        self.motion = motion
        self.camera_index = camera
        # the ARM's noise table is made from its camera's noise, as a calibration would know it
        config = config if config is not None else PipelineConfig()
        if (config.noise_model, config.noise_fraction) != (options.noise, noise_fraction):
            config = dataclasses.replace(config, noise_model=options.noise, noise_fraction=noise_fraction)
        self.pipeline = Pipeline(config)
        self.fps = self.pipeline.config.fps
        # each camera its own noise: the seeds of camera 0 are the single-camera sensor's
        self.camera = CameraModel(seed=seed + 7919 + 104_729 * camera, noise_fraction=noise_fraction,
                                  noise_model=options.noise)
        self.illumination = illumination
        self._flicker = options.flicker()
        self._mount_error = options.mount_error()
        self.frame_index = 0
        self.last_frame: np.ndarray | None = None
        self.last_state: VehicleState | None = None

    @property
    def t_s(self) -> float:
        return self.frame_index / self.fps

    @property
    def orientation(self) -> np.ndarray:
        """The body's (camera 0's) orientation of the next frame in the panorama's world
        (docs/conventions.md section 1)."""
        return self.motion.state(self.t_s).panorama_view(0)

    def _illumination(self, t: float) -> float:
        light = self.illumination(t)
        if self.options.light != 1.0:
            light *= self.options.light
        if self._flicker is not None:
            light *= self._flicker(t)
        return light

    def _render(self, state: VehicleState) -> np.ndarray:
        return self.renderer.render_pose(state.camera_to_ned(self.camera_index, self._mount_error), state.position_ned)

    def _blur_renders(self, state: VehicleState) -> int:
        """How many poses the exposure is drawn from: one per BLUR_STEP_PX of image motion during
        it (rotation, and translation against the last median depth), at most MAX_BLUR_RENDERS."""
        omega = float(np.linalg.norm(state.body_rates_frd))
        depth = self.renderer.median_depth()
        speed = float(np.linalg.norm(state.velocity_ned))
        translation = speed / depth if depth > 0 and math.isfinite(depth) else 0.0
        motion_px = (omega + translation) * self.options.exposure_s / RAD_PER_PX
        return int(min(max(math.ceil(motion_px / BLUR_STEP_PX), 1), MAX_BLUR_RENDERS))

    def _radiance(self, t: float, state: VehicleState) -> np.ndarray:
        if not self.options.blur:
            return self._render(state)
        n = self._blur_renders(state)
        if n == 1:
            return self._render(state)
        exposure = self.options.exposure_s
        total = None
        for k in range(n):                          # midpoints of n equal parts of the exposure around t
            sub = self.motion.state(max(0.0, t + ((k + 0.5) / n - 0.5) * exposure))
            image = self._render(sub)
            total = image.astype(np.float32, copy=True) if total is None else np.add(total, image, out=total)
        total *= np.float32(1.0 / n)
        return total

    def step(self) -> tuple[StepResult, Truth]:
        t = self.t_s
        state = self.motion.state(t)
        frame = self.camera.expose(self._radiance(t, state), self._illumination(t))
        result = self.pipeline.step(frame)
        self.camera.gain = result.gain
        self.last_frame = frame
        self.last_state = state
        self.frame_index += 1
        return result, Truth(t, state.axis_deg, state.rate_dps, state, self.renderer.median_depth())

    def run(self, n_frames: int) -> list[tuple[StepResult, Truth]]:
        return [self.step() for _ in range(n_frames)]


class SimulatedRig:
    """One or two cameras on one body, in lock-step: the same world (one renderer's textures), the
    same trajectory, each camera with its own noise and pipeline. `step()` gives every camera's
    result for one frame, and camera 0's truth."""

    def __init__(self, scene: Scene | str | World, motion: Trajectory, cameras: int = 2, seed: int = 0,
                 config: PipelineConfig | None = None, noise_fraction: float = NOISE_FRACTION,
                 illumination: Callable[[float], float] = constant_illumination,
                 renderer=None, options: CameraOptions | None = None):
        if cameras not in (1, 2):
            raise ValueError(f"a rig has 1 or 2 cameras, got {cameras!r}")
        first = SimulatedSensor(scene, motion, seed, config, noise_fraction, illumination, renderer, camera=0,
                                options=options)
        # one world's textures; each camera its own render buffers, so cameras may step on
        # threads of their own (the renderers and the pipeline's kernels release the GIL)
        self.sensors = [first] + [SimulatedSensor(first.world if first.world is not None else first.scene, motion, seed,
                                                  config, noise_fraction, illumination, first.renderer.sibling(),
                                                  camera=i, options=options) for i in range(1, cameras)]
        self.fps = first.fps

    @property
    def frame_index(self) -> int:
        return self.sensors[0].frame_index

    def step(self) -> tuple[list[StepResult], Truth]:
        results = [sensor.step() for sensor in self.sensors]
        return [r for r, _ in results], results[0][1]
