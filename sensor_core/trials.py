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

from .config import NOISE_FRACTION, PipelineConfig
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
from .simulator import ConstantRotation, SimulatedRig, SimulatedSensor


@dataclass(frozen=True, slots=True)
class GradientTrialResult:
    """The gradient estimator (sensor_core.egomotion) over a trial's window: one camera's, or the
    fused body-frame estimate of a rig (then `both_fraction` is the share of the window's frames
    whose fit took both cameras; NaN for one camera)."""

    axis_deg: float          # median axis over the window (frames with a valid axis); NaN if none
    rate_dps: float          # median rate over the window (frames with a valid rate); NaN if none
    raw_rate_dps: float      # median equatorial rate of the fit over every solved frame, flagged or not
    yaw_dps: float           # median rotation about the optical axis (Z), which the VS cells cannot see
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


def run_rig_trial(scene: str, axis_deg: float, rate_dps: float, cameras: int = 2, seed: int = 0,
                  duration_s: float = 1.0, window_s: float = 0.5, config: PipelineConfig | None = None,
                  noise_fraction: float = NOISE_FRACTION, noise_seed: int | None = None,
                  rules: Sequence[str] = tuple(FUSION_RULES)) -> RigTrialResult:
    """`run_trial` with a rig of `cameras` cameras; the paper's estimates fused every frame by each
    rule, the gradient sums fused every frame by `egomotion.fuse_sums`."""
    rig = SimulatedRig(scene, ConstantRotation(axis_deg, rate_dps), cameras=cameras,
                       seed=seed if noise_seed is None else noise_seed, config=config,
                       noise_fraction=noise_fraction, renderer=renderer_for(scene, seed))
    cfg = rig.sensors[0].pipeline.config         # the resolved config: the loaded calibration
    # the ARM's gradient stage of each camera, fed the sums the FPGA sends: their low-passed sums are
    # what fusion combines (the same filter as the pipeline's own, so camera i alone is its pipeline's)
    estimators = [GradientEstimator(cfg.calibration.gradient, cfg.fps, cfg.tau_sums) for _ in range(cameras)]
    n = int(round(duration_s * rig.fps))
    first = n - int(round(window_s * rig.fps))
    windows = [_Window() for _ in range(cameras)]
    fused: dict[str, list[FusedEstimate]] = {name: [] for name in rules}
    fused_gradient = _GradientWindow()
    both = (1 << cameras) - 1
    for k in range(n):
        results, _ = rig.step()
        for est, r in zip(estimators, results):
            est.update(r.sums)
        if k < first:
            continue
        for w, r in zip(windows, results):
            w.add(r)
        views = [PaperView.of(r) for r in results]
        for name in rules:
            fused[name].append(FUSION_RULES[name](views))
        g, used = fuse_sums([est.smoothed for est in estimators], CAMERA_MOUNTS[:cameras], cfg.calibration.gradient,
                            cfg.fps, estimators[0].noise_scale, [bool(r.flags & FLAG_GAIN_AT_LIMIT) for r in results])
        fused_gradient.add(g, used == both)
    return RigTrialResult(
        scene, seed, float(axis_deg), float(rate_dps),
        tuple(w.result(scene, seed, axis_deg, CAMERA_RATE_SIGN[i] * rate_dps) for i, w in enumerate(windows)),
        {name: FusedTrialResult(_median([f.axis_deg for f in fs]), _median([f.rate_dps for f in fs]),
                                float(np.mean([math.isfinite(f.axis_deg) for f in fs])),
                                float(np.mean([f.cameras == both for f in fs])))
         for name, fs in fused.items()},
        fused_gradient.result())
