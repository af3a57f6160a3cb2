"""One rotation trial in simulation, as the accuracy evaluation and the calibration run it.

A trial rotates the camera about a fixed equatorial axis at a constant rate for `duration_s`, and
takes the median of the valid estimates over the last `window_s` (default: the last 0.5 s of a 1 s
rotation), so the filters have settled and single noisy frames do not count.

`run_rig_trial` does the same with two cameras on one body (`simulator.SimulatedRig`, camera 1
looking backward): every frame the two cameras' estimates are fused (`fusion.fuse`, and the
alternative weightings of FUSION_RULES, which use only what the ARM has of each camera), and each
camera's estimates and each rule's fused estimates are reduced over the window like `run_trial`'s.
Camera 0 of a rig is the single-camera sensor, so its TrialResult is `run_trial`'s, bit for bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Callable, Sequence

import numpy as np

from .config import NOISE_FRACTION, PipelineConfig
from .estimator import FLAG_AXIS_VALID
from .fusion import FusedEstimate, fuse
from .geometry import CAMERA_RATE_SIGN
from .pipeline import StepResult
from .render import FisheyeRenderer
from .scenes import make_scene
from .simulator import ConstantRotation, SimulatedRig, SimulatedSensor


@dataclass(frozen=True, slots=True)
class TrialResult:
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


@lru_cache(maxsize=8)
def renderer_for(scene: str, seed: int) -> FisheyeRenderer:
    """Renderers are expensive to build (panorama + prefilter); a worker keeps the last few."""
    return FisheyeRenderer(make_scene(scene, seed))


def _median(values) -> float:
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    return float(np.median(a)) if a.size else math.nan


class _Window:
    """One camera's estimates over a trial's averaging window, reduced to a TrialResult."""

    def __init__(self):
        self.axes, self.rates, self.crossings, self.slopes, self.motions, self.steep = [], [], [], [], [], []

    def add(self, r: StepResult) -> None:
        self.axes.append(r.axis_deg)
        self.rates.append(r.rate_dps)
        single = math.isfinite(r.crossing_deg)
        self.crossings.append(r.crossing_deg if single else math.nan)
        self.slopes.append(r.slope if single else math.nan)
        motion = float(np.sqrt(np.mean(r.axon ** 2)))
        self.motions.append(motion)
        self.steep.append(abs(r.slope) / motion if single and motion > 0 else math.nan)

    def result(self, scene: str, seed: int, axis_deg: float, rate_dps: float) -> TrialResult:
        valid = np.isfinite(np.asarray(self.axes, dtype=np.float64))
        return TrialResult(scene, seed, float(axis_deg), float(rate_dps), _median(self.axes), _median(self.rates),
                           _median(self.crossings), _median(self.slopes), _median(self.motions),
                           float(np.max(self.motions)), _median(self.steep), float(valid.mean()))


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
class _Reweighted:
    """A camera's estimate with another weight in place of its slope (fuse weights by |slope|)."""

    axis_deg: float
    rate_dps: float
    slope: float
    flags: int


def _with_weights(results: Sequence[StepResult], weights: Sequence[float]) -> FusedEstimate:
    return fuse([_Reweighted(r.axis_deg, r.rate_dps, w, r.flags) for r, w in zip(results, weights)])


def _rms(r: StepResult) -> float:
    return float(np.sqrt(np.mean(r.axon ** 2)))


def _steeper(results: Sequence[StepResult]) -> FusedEstimate:
    valid = [i for i, r in enumerate(results) if r.flags & FLAG_AXIS_VALID and math.isfinite(r.slope)]
    best = max(valid, key=lambda i: abs(results[i].slope), default=None)
    return fuse([r if i == best else None for i, r in enumerate(results)])


#: per-frame fusions of the cameras' StepResults; each needs only what the ARM has of a camera
#: (its axis, rate, slope, flags and 10 axon values). "shipped" is fusion.fuse, whatever its rule;
#: the others name theirs ("slope" is the rule fuse ships today).
FUSION_RULES: dict[str, Callable[[Sequence[StepResult]], FusedEstimate]] = {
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
    the negated body rate, geometry.CAMERA_RATE_SIGN); `fused[rule]`: the body-frame estimate."""

    scene: str
    seed: int
    axis_true_deg: float
    rate_true_dps: float
    cameras: tuple[TrialResult, ...]
    fused: dict[str, FusedTrialResult]


def run_rig_trial(scene: str, axis_deg: float, rate_dps: float, cameras: int = 2, seed: int = 0,
                  duration_s: float = 1.0, window_s: float = 0.5, config: PipelineConfig | None = None,
                  noise_fraction: float = NOISE_FRACTION, noise_seed: int | None = None,
                  rules: Sequence[str] = tuple(FUSION_RULES)) -> RigTrialResult:
    """`run_trial` with a rig of `cameras` cameras; the estimates fused every frame by each rule."""
    rig = SimulatedRig(scene, ConstantRotation(axis_deg, rate_dps), cameras=cameras,
                       seed=seed if noise_seed is None else noise_seed, config=config,
                       noise_fraction=noise_fraction, renderer=renderer_for(scene, seed))
    n = int(round(duration_s * rig.fps))
    first = n - int(round(window_s * rig.fps))
    windows = [_Window() for _ in range(cameras)]
    fused: dict[str, list[FusedEstimate]] = {name: [] for name in rules}
    for k in range(n):
        results, _ = rig.step()
        if k < first:
            continue
        for w, r in zip(windows, results):
            w.add(r)
        for name in rules:
            fused[name].append(FUSION_RULES[name](results))
    both = (1 << cameras) - 1
    return RigTrialResult(
        scene, seed, float(axis_deg), float(rate_dps),
        tuple(w.result(scene, seed, axis_deg, CAMERA_RATE_SIGN[i] * rate_dps) for i, w in enumerate(windows)),
        {name: FusedTrialResult(_median([f.axis_deg for f in fs]), _median([f.rate_dps for f in fs]),
                                float(np.mean([math.isfinite(f.axis_deg) for f in fs])),
                                float(np.mean([f.cameras == both for f in fs])))
         for name, fs in fused.items()})
