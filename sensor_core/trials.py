"""One rotation trial in simulation, as the accuracy evaluation and the calibration run it.

A trial rotates the camera about a fixed equatorial axis at a constant rate for `duration_s`, and
takes the median of the valid estimates over the last `window_s` (default: the last 0.5 s of a 1 s
rotation), so the filters have settled and single noisy frames do not count.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from .config import NOISE_FRACTION, PipelineConfig
from .render import FisheyeRenderer
from .scenes import make_scene
from .simulator import ConstantRotation, SimulatedSensor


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


def run_trial(scene: str, axis_deg: float, rate_dps: float, seed: int = 0, duration_s: float = 1.0,
              window_s: float = 0.5, config: PipelineConfig | None = None,
              noise_fraction: float = NOISE_FRACTION, noise_seed: int | None = None) -> TrialResult:
    sensor = SimulatedSensor(scene, ConstantRotation(axis_deg, rate_dps), seed=seed if noise_seed is None else noise_seed,
                             config=config, noise_fraction=noise_fraction, renderer=renderer_for(scene, seed))
    n = int(round(duration_s * sensor.fps))
    first = n - int(round(window_s * sensor.fps))
    axes, rates, crossings, slopes, motions, steep = [], [], [], [], [], []
    for k in range(n):
        r, _ = sensor.step()
        if k < first:
            continue
        axes.append(r.axis_deg)
        rates.append(r.rate_dps)
        single = math.isfinite(r.crossing_deg)
        crossings.append(r.crossing_deg if single else math.nan)
        slopes.append(r.slope if single else math.nan)
        motion = float(np.sqrt(np.mean(r.axon ** 2)))
        motions.append(motion)
        steep.append(abs(r.slope) / motion if single and motion > 0 else math.nan)
    valid = np.isfinite(np.asarray(axes, dtype=np.float64))
    return TrialResult(scene, seed, float(axis_deg), float(rate_dps), _median(axes), _median(rates),
                       _median(crossings), _median(slopes), _median(motions), float(np.max(motions)),
                       _median(steep), float(valid.mean()))
