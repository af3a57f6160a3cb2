"""One rotation trial in simulation, as the accuracy evaluation and the calibration run it.

A trial rotates the camera about a fixed equatorial axis at a constant rate for `duration_s`, and
takes the median of the valid estimates over the last `window_s` (default: the last 0.5 s of a 1 s
rotation), so the filters have settled and single noisy frames do not count.

`run_rig_trial` does the same with two cameras on one body (`simulator.SimulatedRig`, camera 1
looking backward): every frame the two cameras' estimates are fused (`fusion.fuse`, and the
alternative weightings of FUSION_RULES, which use only what the ARM has of each camera), and each
camera's estimates and each rule's fused estimates are reduced over the window like `run_trial`'s.
Camera 0 of a rig is the single-camera sensor, so its TrialResult is `run_trial`'s, bit for bit.

Both estimators run on the same frames (the pipeline makes both estimates every frame): a
TrialResult's own fields are the paper's estimate (`StepResult.paper`, VS zero-crossing and slope),
whichever estimator the pipeline's config chooses, and its `gradient` holds this project's
(`StepResult.gradient`, sensor_core.egomotion) reduced over the same window. The rig's fused paper
estimates fuse the cameras' paper estimates; its fused gradient estimate is one least-squares fit
of both cameras' low-passed sums in the body frame (`egomotion.fuse_sums`), as the ARM makes it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np

from .config import FPS, NOISE_FRACTION, PipelineConfig
from .egomotion import GradientEstimate, GradientEstimator, equatorial, fuse_sums
from .estimator import (
    FLAG_AXIS_VALID,
    FLAG_GAIN_AT_LIMIT,
    FLAG_RATE_SATURATED,
    FLAG_RATE_VALID,
)
from .fusion import FusedEstimate, fuse
from .geometry import CAMERA_MOUNTS, CAMERA_RATE_SIGN
from .pipeline import StepResult
from .render import FisheyeRenderer
from .scenes import make_scene
from .simulator import CameraOptions, ConstantRotation, SimulatedRig, SimulatedSensor, Truth


@dataclass(frozen=True, slots=True)
class GradientTrialResult:
    """The gradient estimator (sensor_core.egomotion) over a trial's window: one camera's, or the
    fused body-frame estimate of a rig (then `both_fraction` is the share of the window's frames
    whose fit took both cameras; NaN for one camera)."""

    axis_deg: float          # median axis over the window (frames with a valid axis); NaN if none
    rate_dps: float          # median rate over the window (frames with a valid rate); NaN if none
    raw_rate_dps: float      # median equatorial rate of the fit over every solved frame, flagged or not
    yaw_dps: float           # median rotation about the camera's Z (up) axis, which the VS cells cannot see
    snr: float               # median equatorial rate / its standard error
    residual: float          # median share of the temporal energy the fit leaves unexplained (rho)
    valid_fraction: float    # share of the window's frames with a valid axis
    rate_valid_fraction: float   # share of the window's frames with a valid rate
    beyond_fraction: float   # share of the window's frames whose rate is flagged beyond the linear range
    both_fraction: float = math.nan


@dataclass(frozen=True, slots=True)
class TrialResult:
    """A trial's window medians: the paper's estimate in the named fields, this project's in `gradient`."""

    scene: str
    seed: int
    axis_true_deg: float
    rate_true_dps: float
    axis_deg: float          # median calibrated axis over the window; NaN if no valid estimate
    rate_dps: float          # median calibrated rate over the window (valid rate estimates only)
    crossing_deg: float      # median raw crossing over the window (frames with one crossing)
    slope: float             # median slope at the crossing over the window
    motion: float            # median RMS axon response over the window
    motion_max: float        # largest RMS axon response over the window
    steepness: float         # median |slope| / RMS axon response (1/deg): the profile's shape
    valid_fraction: float    # share of frames in the window with a valid axis
    gradient: GradientTrialResult   # the gradient estimator over the same window


@lru_cache(maxsize=8)
def renderer_for(scene: str, seed: int) -> FisheyeRenderer:
    """Renderers are expensive to build (panorama + prefilter); a worker keeps the last few."""
    return FisheyeRenderer(make_scene(scene, seed))


def _median(values) -> float:
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else math.nan


class _GradientWindow:
    """Gradient estimates (one camera's or fused) over a trial's averaging window."""

    def __init__(self):
        self.estimates: list[GradientEstimate] = []
        self.both: list[bool] = []

    def add(self, g: GradientEstimate, both: bool | None = None) -> None:
        self.estimates.append(g)
        if both is not None:
            self.both.append(both)

    def result(self) -> GradientTrialResult:
        es = self.estimates
        raw = [equatorial(g.omega_dps[0], g.omega_dps[1])[1] if math.isfinite(g.omega_dps[0]) else math.nan
               for g in es]
        return GradientTrialResult(
            _median([g.axis_deg for g in es]), _median([g.rate_dps for g in es]), _median(raw),
            _median([g.omega_dps[2] for g in es]), _median([g.snr for g in es]), _median([g.residual for g in es]),
            float(np.mean([bool(g.flags & FLAG_AXIS_VALID) for g in es])),
            float(np.mean([bool(g.flags & FLAG_RATE_VALID) for g in es])),
            float(np.mean([bool(g.flags & FLAG_RATE_SATURATED) for g in es])),
            float(np.mean(self.both)) if self.both else math.nan)


class _Window:
    """One camera's estimates over a trial's averaging window, reduced to a TrialResult: the paper's
    from StepResult.paper (not the chosen estimator's axis_deg/rate_dps), the gradient's from
    StepResult.gradient."""

    def __init__(self):
        self.axes, self.rates, self.crossings, self.slopes, self.motions, self.steep = [], [], [], [], [], []
        self.gradient = _GradientWindow()

    def add(self, r: StepResult) -> None:
        paper = r.paper
        self.axes.append(paper.axis_deg)
        self.rates.append(paper.rate_dps)
        single = math.isfinite(paper.crossing_deg)
        self.crossings.append(paper.crossing_deg if single else math.nan)
        self.slopes.append(paper.slope if single else math.nan)
        motion = float(np.sqrt(np.mean(r.axon ** 2)))
        self.motions.append(motion)
        self.steep.append(abs(paper.slope) / motion if single and motion > 0 else math.nan)
        self.gradient.add(r.gradient)

    def result(self, scene: str, seed: int, axis_deg: float, rate_dps: float) -> TrialResult:
        valid = np.isfinite(np.asarray(self.axes, dtype=np.float64))
        return TrialResult(scene, seed, float(axis_deg), float(rate_dps), _median(self.axes), _median(self.rates),
                           _median(self.crossings), _median(self.slopes), _median(self.motions),
                           float(np.max(self.motions)), _median(self.steep), float(valid.mean()),
                           self.gradient.result())


def run_trial(scene: str, axis_deg: float, rate_dps: float, seed: int = 0, duration_s: float = 1.0,
              window_s: float = 0.5, config: PipelineConfig | None = None,
              noise_fraction: float = NOISE_FRACTION, noise_seed: int | None = None) -> TrialResult:
    sensor = SimulatedSensor(scene, ConstantRotation(axis_deg, rate_dps), seed=seed if noise_seed is None else noise_seed,
                             config=config, noise_fraction=noise_fraction, renderer=renderer_for(scene, seed))
    n = int(round(duration_s * sensor.fps))
    first = n - int(round(window_s * sensor.fps))
    window = _Window()
    for k in range(n):
        r, _ = sensor.step()
        if k >= first:
            window.add(r)
    return window.result(scene, seed, axis_deg, rate_dps)


# --------------------------------------------------------------------------------------------
# two cameras


@dataclass(frozen=True, slots=True)
class PaperView:
    """What a fusion rule reads of a camera's frame: the paper's estimate (StepResult.paper, whichever
    estimator the pipeline chose), its ICD flags as the ARM sends them, and the 10 axon values."""

    axis_deg: float
    rate_dps: float
    slope: float
    flags: int
    axon: np.ndarray

    @classmethod
    def of(cls, r: StepResult) -> PaperView:
        p = r.paper
        return cls(p.axis_deg, p.rate_dps, p.slope, p.flags | (r.flags & FLAG_GAIN_AT_LIMIT), r.axon)


@dataclass(frozen=True, slots=True)
class _Reweighted:
    """A camera's estimate with another weight in place of its slope (fuse weights by |slope|)."""

    axis_deg: float
    rate_dps: float
    slope: float
    flags: int


def _with_weights(results: Sequence[PaperView], weights: Sequence[float]) -> FusedEstimate:
    return fuse([_Reweighted(r.axis_deg, r.rate_dps, w, r.flags) for r, w in zip(results, weights)])


def _rms(r: PaperView) -> float:
    return float(np.sqrt(np.mean(r.axon ** 2)))


def _steeper(results: Sequence[PaperView]) -> FusedEstimate:
    valid = [i for i, r in enumerate(results) if r.flags & FLAG_AXIS_VALID and math.isfinite(r.slope)]
    best = max(valid, key=lambda i: abs(results[i].slope), default=None)
    return fuse([r if i == best else None for i, r in enumerate(results)])


#: per-frame fusions of the cameras' paper estimates (PaperView of each camera's StepResult); each
#: needs only what the ARM has of a camera (its axis, rate, slope, flags and 10 axon values).
#: "shipped" is fusion.fuse, whatever its rule; the others name theirs ("slope" is the rule fuse
#: ships today).
FUSION_RULES: dict[str, Callable[[Sequence[PaperView]], FusedEstimate]] = {
    "shipped": fuse,                                                          # fusion.fuse as it is
    "slope": lambda rs: _with_weights(rs, [r.slope for r in rs]),             # weight |slope|
    "equal": lambda rs: _with_weights(rs, [1.0] * len(rs)),                   # plain mean of the lines
    "slope2": lambda rs: _with_weights(rs, [r.slope ** 2 for r in rs]),       # inverse variance if sd ~ 1/|slope|
    "steepness": lambda rs: _with_weights(rs, [abs(r.slope) / m if (m := _rms(r)) > 0 else 0.0 for r in rs]),
    "steeper": _steeper,                                                      # the steeper camera alone
}


@dataclass(frozen=True, slots=True)
class FusedTrialResult:
    axis_deg: float          # median fused axis over the window; NaN if no frame had one
    rate_dps: float          # median fused body rate over the window (frames with a valid fused rate)
    valid_fraction: float    # share of frames in the window with a fused axis
    both_fraction: float     # share of frames in the window whose fused axis used both cameras


@dataclass(frozen=True, slots=True)
class RigTrialResult:
    """`cameras[i]`: camera i alone, in its own frame (rate_true_dps and rate_dps of camera 1 are
    the negated body rate, geometry.CAMERA_RATE_SIGN), both estimators; `fused[rule]`: the paper's
    body-frame estimate fused by each rule; `fused_gradient`: the gradient estimator's body-frame
    estimate of both cameras' sums (egomotion.fuse_sums)."""

    scene: str
    seed: int
    axis_true_deg: float
    rate_true_dps: float
    cameras: tuple[TrialResult, ...]
    fused: dict[str, FusedTrialResult]
    fused_gradient: GradientTrialResult


def _run_rig(rig: SimulatedRig, n: int, first: int, rules: Sequence[str], fuse: bool = True):
    """Steps a rig n frames; from frame `first` on, each camera's window, the paper's estimates fused
    by each rule and the gradient's fused fit (if `fuse`), and the truths."""
    cameras = len(rig.sensors)
    cfg = rig.sensors[0].pipeline.config         # the resolved config: the loaded calibration
    # the ARM's gradient stage of each camera, fed the sums the FPGA sends: their low-passed sums are
    # what fusion combines (the same filter as the pipeline's own, so camera i alone is its pipeline's)
    estimators = [GradientEstimator(cfg.calibration.gradient, cfg.fps, cfg.tau_sums) for _ in range(cameras)]
    windows = [_Window() for _ in range(cameras)]
    fused: dict[str, list[FusedEstimate]] = {name: [] for name in rules}
    fused_gradient = _GradientWindow()
    truths: list[Truth] = []
    both = (1 << cameras) - 1
    for k in range(n):
        results, truth = rig.step()
        if fuse:
            for est, r in zip(estimators, results):
                est.update(r.sums)
                if r.translation is not None:           # the frame's translation group, as the ARM takes it
                    est.update_translation(r.translation)
        if k < first:
            continue
        truths.append(truth)
        for w, r in zip(windows, results):
            w.add(r)
        if not fuse:
            continue
        views = [PaperView.of(r) for r in results]
        for name in rules:
            fused[name].append(FUSION_RULES[name](views))
        g, used = fuse_sums([est.smoothed for est in estimators], CAMERA_MOUNTS[:cameras], cfg.calibration.gradient,
                            cfg.fps, estimators[0].noise_scale, [bool(r.flags & FLAG_GAIN_AT_LIMIT) for r in results],
                            [est.translation for est in estimators])
        fused_gradient.add(g, used == both)
    return windows, fused, fused_gradient, truths


def _fused_result(fs: list[FusedEstimate], both: int) -> FusedTrialResult:
    return FusedTrialResult(_median([f.axis_deg for f in fs]), _median([f.rate_dps for f in fs]),
                            float(np.mean([math.isfinite(f.axis_deg) for f in fs])),
                            float(np.mean([f.cameras == both for f in fs])))


def run_rig_trial(scene: str, axis_deg: float, rate_dps: float, cameras: int = 2, seed: int = 0,
                  duration_s: float = 1.0, window_s: float = 0.5, config: PipelineConfig | None = None,
                  noise_fraction: float = NOISE_FRACTION, noise_seed: int | None = None,
                  rules: Sequence[str] = tuple(FUSION_RULES)) -> RigTrialResult:
    """`run_trial` with a rig of `cameras` cameras; the paper's estimates fused every frame by each
    rule, the gradient sums fused every frame by `egomotion.fuse_sums`."""
    rig = SimulatedRig(scene, ConstantRotation(axis_deg, rate_dps), cameras=cameras,
                       seed=seed if noise_seed is None else noise_seed, config=config,
                       noise_fraction=noise_fraction, renderer=renderer_for(scene, seed))
    n = int(round(duration_s * rig.fps))
    windows, fused, fused_gradient, _ = _run_rig(rig, n, n - int(round(window_s * rig.fps)), rules)
    both = (1 << cameras) - 1
    return RigTrialResult(
        scene, seed, float(axis_deg), float(rate_dps),
        tuple(w.result(scene, seed, axis_deg, CAMERA_RATE_SIGN[i] * rate_dps) for i, w in enumerate(windows)),
        {name: _fused_result(fs, both) for name, fs in fused.items()},
        fused_gradient.result())


# --------------------------------------------------------------------------------------------
# flight: a world with depth, translation, a real camera


#: body (FRD) directions of the translation experiment's flights: forward, to the right, up
FLIGHT_DIRECTIONS = {"forward": (1.0, 0.0, 0.0), "sideways": (0.0, 1.0, 0.0), "vertical": (0.0, 0.0, -1.0)}
#: a flight trial is shorter than a gimbal trial: at v/D = 1 rad/s the camera crosses its median
#: depth in a second, so a room's walls are near after 0.6 s. The filters settle in the first 0.3 s
#: (the EMD's low-pass 45 ms, the sums' 20 ms, the high-pass 33 ms); the window is the last 0.3 s,
#: and the camera passes the world's flight-volume centre in the middle of it.
FLIGHT_DURATION_S = 0.6
FLIGHT_WINDOW_S = 0.3


@lru_cache(maxsize=8)
def world_renderer_for(world: str, scene: str, seed: int, lens=None):
    """A world and its renderer (for the true lens), kept per worker like `renderer_for`."""
    from .optics import NOMINAL_LENS
    from .world import make_world
    w = make_world(world, scene, seed)
    return w, w.renderer(NOMINAL_LENS if lens is None else lens)


@dataclass(frozen=True, slots=True)
class FlightTrialResult:
    """A flight trial's window: the truth (camera 0's equatorial rotation, the translation), each
    camera alone (`cameras`, TrialResult: the paper's estimate and the gradient's, camera i in its own
    frame), and with two cameras the paper's fused estimate (`fusion.fuse`) and the gradient's fused
    fit. `reasons`: the share of the window's frames per reason the gradient estimate of camera 0 gave
    (and `fused_reasons` the fused fit's)."""

    world: str
    scene: str
    seed: int
    axis_true_deg: float
    rate_true_dps: float
    direction: str
    v_over_d_nominal: float
    v_over_d: float              # median over the window of camera 0's |v| / median depth, rad/s
    speed_mps: float
    median_depth_m: float        # camera 0's at the pass pose
    cameras: tuple[TrialResult, ...]
    fused: FusedTrialResult | None
    fused_gradient: GradientTrialResult | None
    reasons: dict
    fused_reasons: dict


def _shares(values) -> dict:
    values = list(values)
    return {k: values.count(k) / len(values) for k in sorted(set(values))} if values else {}


def run_flight_trial(world: str, scene: str, axis_deg: float, rate_dps: float, direction: str = "forward",
                     v_over_d: float = 0.0, seed: int = 0, cameras: int = 1, config: PipelineConfig | None = None,
                     options: CameraOptions | None = None, noise_fraction: float = NOISE_FRACTION,
                     duration_s: float = FLIGHT_DURATION_S, window_s: float = FLIGHT_WINDOW_S,
                     settled_gain: bool = False) -> FlightTrialResult:
    """A constant rotation (axis, rate) while flying at a constant body velocity in `direction`
    (FLIGHT_DIRECTIONS), its speed v_over_d times the median depth camera 0 sees where it passes the
    world's flight-volume centre, in the middle of the window. `settled_gain`: the automatic gain
    starts where it would settle (the scene's mean at the target) instead of at 1, as after a long
    time in that light."""
    from .trajectory import BodyFrameMotion
    options = options if options is not None else CameraOptions()
    if direction not in FLIGHT_DIRECTIONS:
        raise ValueError(f"unknown direction {direction!r}; choose one of {', '.join(FLIGHT_DIRECTIONS)}")
    w, renderer = world_renderer_for(world, scene, seed, options.lens)
    fps = config.fps if config is not None else FPS
    n = int(round(duration_s * fps))
    first = n - int(round(window_s * fps))
    pass_t = (first + (n - first) / 2.0) / fps
    centre = tuple(float(c) for c in w.flight_volume.centre)
    probe = BodyFrameMotion(axis_deg, rate_dps, (0.0, 0.0, 0.0), pass_t, centre)
    renderer.render_pose(probe.state(pass_t).camera_to_ned(0), np.asarray(centre))
    depth = renderer.median_depth()
    speed = float(v_over_d * depth) if v_over_d and math.isfinite(depth) else 0.0
    velocity = tuple(speed * c for c in FLIGHT_DIRECTIONS[direction])
    motion = BodyFrameMotion(axis_deg, rate_dps, velocity, pass_t, centre)
    rig = SimulatedRig(w, motion, cameras=cameras, seed=seed, config=config, noise_fraction=noise_fraction,
                       renderer=renderer, options=options)
    if settled_gain:
        _settle_gain(rig, options.light)
    windows, fused, fused_gradient, truths = _run_rig(rig, n, first, ("shipped",) if cameras > 1 else (),
                                                      fuse=cameras > 1)
    both = (1 << cameras) - 1
    grad0 = windows[0].gradient.estimates
    return FlightTrialResult(
        world, scene, seed, float(axis_deg), float(rate_dps), direction, float(v_over_d),
        _median([t.v_over_d for t in truths]), speed, float(depth),
        tuple(wi.result(scene, seed, axis_deg, CAMERA_RATE_SIGN[i] * rate_dps) for i, wi in enumerate(windows)),
        _fused_result(fused["shipped"], both) if cameras > 1 else None,
        fused_gradient.result() if cameras > 1 else None,
        _shares(g.reason for g in grad0), _shares(g.reason for g in fused_gradient.estimates))


def _settle_gain(rig: SimulatedRig, light: float) -> None:
    """Starts every camera's automatic gain where it would settle: target / (the first image's
    mean radiance x full scale x light), within the gain's limits."""
    for sensor in rig.sensors:
        state = sensor.motion.state(0.0)
        radiance = sensor._render(state)
        inside = sensor.camera._inside
        mean = float(radiance[inside].mean()) * 255.0 * light
        cfg = sensor.pipeline.config
        gain = min(max(cfg.gain_target / mean, cfg.gain_min), cfg.gain_max) if mean > 0 else cfg.gain_max
        sensor.camera.gain = gain
        sensor.pipeline.agc.gain = gain


# --------------------------------------------------------------------------------------------
# the camera's alignment against a gyro (the station's AlignmentCalibrator)

#: the alignment trial: turns at ALIGNMENT_RATE_DPS about each learning axis, then each held-out
#: axis, ALIGNMENT_DWELL_S each; the first ALIGNMENT_SETTLE_S after each change are left out
ALIGNMENT_LEARN_AXES = (-60.0, -30.0, 0.0, 30.0, 60.0)
ALIGNMENT_HELD_OUT_AXES = (-45.0, -15.0, 15.0, 45.0)
ALIGNMENT_DWELL_S = 1.2
ALIGNMENT_SETTLE_S = 0.4
ALIGNMENT_RATE_DPS = 100.0


def _errors(axis_err: list, rate_err: list) -> dict:
    a, r = np.asarray(axis_err, dtype=np.float64), np.asarray(rate_err, dtype=np.float64)
    return {"mean_deg": float(a.mean()) if a.size else math.nan,
            "rms_deg": float(np.sqrt(np.mean(a ** 2))) if a.size else math.nan,
            "rate_median_error": float(np.median(r)) if r.size else math.nan}


def run_alignment_trial(scene: str, seed: int = 0, options: CameraOptions | None = None,
                        config: PipelineConfig | None = None) -> dict:
    """The camera (with `options`: a lens or a mount off its nominal) turns about the learning axes,
    then about the held-out ones. For each estimator an AlignmentCalibrator learns from its valid
    estimates against the true body rate (a perfect gyro) on the learning axes and is then frozen.
    Per estimator: the held-out frames' axis error (mean and RMS, deg) and the rate's median
    relative error (signed), without the gyro and through the alignment; the alignment's turn
    (deg), residual (deg/s) and updates."""
    from .inertial import AlignmentCalibrator, axis_difference_deg, gyro_rotation_vector
    from .trajectory import AxisSteps
    axes = ALIGNMENT_LEARN_AXES + ALIGNMENT_HELD_OUT_AXES
    sensor = SimulatedSensor(scene, AxisSteps(axes, ALIGNMENT_DWELL_S, ALIGNMENT_RATE_DPS), seed=seed,
                             config=config, options=options)
    per_step, settle = int(round(ALIGNMENT_DWELL_S * sensor.fps)), int(round(ALIGNMENT_SETTLE_S * sensor.fps))
    learning_frames = len(ALIGNMENT_LEARN_AXES) * per_step
    names = ("gradient", "paper")
    calibrators = {name: AlignmentCalibrator(sensor.fps) for name in names}
    errors = {name: {"without": ([], []), "aligned": ([], [])} for name in names}
    for k in range(len(axes) * per_step):
        result, truth = sensor.step()
        if k % per_step < settle:
            continue
        gyro = gyro_rotation_vector(*truth.state.body_rates_frd)
        for name, est in (("gradient", result.gradient), ("paper", result.paper)):
            if (est.flags & (FLAG_AXIS_VALID | FLAG_RATE_VALID)) != (FLAG_AXIS_VALID | FLAG_RATE_VALID):
                continue
            cal = calibrators[name]
            if k < learning_frames:
                t = math.radians(est.axis_deg)
                cal.update((est.rate_dps * math.cos(t), est.rate_dps * math.sin(t)), gyro[:2])
                continue
            for key, (axis, rate) in (("without", (est.axis_deg, est.rate_dps)),
                                      ("aligned", cal.aligned(est.axis_deg, est.rate_dps))):
                errors[name][key][0].append(float(axis_difference_deg(axis, truth.axis_deg)))
                errors[name][key][1].append(abs(rate) / abs(truth.rate_dps) - 1.0)
    return {name: {"without": _errors(*errors[name]["without"]), "aligned": _errors(*errors[name]["aligned"]),
                   "frames": len(errors[name]["aligned"][0]), "axis_offset_deg": calibrators[name].axis_offset_deg,
                   "residual_dps": calibrators[name].residual_dps, "updates": calibrators[name].updates}
            for name in names}
