"""Pipeline parameters: the paper's values in one frozen dataclass, validated on construction.

This is the single source of truth for the paper's parameters (tau_lp, tau_hp, tau_gain, frame rate,
camera noise); the coupling matrix and the calibration are data in `resources/` and are loaded here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .calibration import Calibration
from .egomotion import TAU_SUMS
from .network import load_coupling, validate_coupling

FPS = 350.0                 # sensor frame rate, frames/s (paper)
TAU_LP = 0.045              # EMD low-pass time constant, s (paper)
TAU_HP = 0.033              # input high-pass time constant, s (paper)
TAU_GAIN = 1.0              # low-pass of the mean pixel value for the automatic gain, s (paper)
NOISE_FRACTION = 0.022      # camera temporal noise, fraction of the 8-bit range (paper)
EXPOSURE_S = 2.85e-3        # exposure time per frame, s (paper 3.4, dim indoor light)
GAIN_TARGET = 128.0         # mean pixel value the automatic gain aims for (mid-range)
LOG_SCALE = 16.0            # log LUT: value = LOG_SCALE * ln(1 + pixel); keeps EMD products in Q10.7
ARITHMETICS = ("float", "fixed")
#: the rotation estimators of the ARM: "gradient", this project's, from the gradient sums
#: (sensor_core.egomotion), and "paper", the VS profile's zero-crossing and slope (sensor_core.estimator)
ESTIMATORS = ("gradient", "paper")
#: the camera's noise models (sensor_core.camera)
NOISE_MODELS = ("fixed", "sensor")


@dataclass(frozen=True, eq=False)
class PipelineConfig:
    """Parameters of the embedded pipeline. Defaults are the paper's; arrays are read-only.

    coupling: 10x10 VS network matrix, a path to a coupling JSON, or None for resources/coupling.json.
    calibration: a Calibration, a path to a calibration JSON, or None for resources/calibration.json.
    """

    fps: float = FPS
    tau_lp: float = TAU_LP
    tau_hp: float = TAU_HP
    tau_gain: float = TAU_GAIN
    arithmetic: str = "float"
    log_scale: float = LOG_SCALE
    gain_target: float = GAIN_TARGET
    gain_rate: float = 0.25         # P controller: relative gain change per second per unit relative error
    gain_min: float = 0.25
    gain_max: float = 8.0
    coupling: np.ndarray | str | Path | None = None
    calibration: Calibration | str | Path | None = None
    hsn_into_vs10: bool = True      # the paper feeds VS10 + HSN into the network (Fig. 2)
    estimator: str = "gradient"     # which estimate fills axis, rate and flags: ESTIMATORS
    tau_sums: float = TAU_SUMS      # low-pass of the gradient sums on the ARM, s
    #: the camera's temporal noise as its calibration knows it (camera.sigma_dn), of which the ARM
    #: makes the noise table: noise model ("fixed" or "sensor") and noise fraction (paper: 2.2 %)
    noise_model: str = "fixed"
    noise_fraction: float = NOISE_FRACTION
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        for name in ("fps", "tau_lp", "tau_hp", "tau_gain", "log_scale", "gain_target", "gain_rate", "tau_sums"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"PipelineConfig.{name} must be a finite number > 0, got {value!r}")
        if not 0 < self.gain_min <= self.gain_max:
            raise ValueError(f"PipelineConfig gain limits must satisfy 0 < gain_min <= gain_max, "
                             f"got {self.gain_min!r}, {self.gain_max!r}")
        if self.noise_model not in NOISE_MODELS:
            raise ValueError(f"PipelineConfig.noise_model must be one of {NOISE_MODELS}, got {self.noise_model!r}")
        if not isinstance(self.noise_fraction, (int, float)) or not 0 <= self.noise_fraction < 1:
            raise ValueError(f"PipelineConfig.noise_fraction must be in [0, 1), got {self.noise_fraction!r}")
        if self.estimator not in ESTIMATORS:
            raise ValueError(f"PipelineConfig.estimator must be one of {ESTIMATORS}, got {self.estimator!r}")
        if self.arithmetic not in ARITHMETICS:
            raise ValueError(f"PipelineConfig.arithmetic must be one of {ARITHMETICS}, got {self.arithmetic!r}")
        if self.coupling is None or isinstance(self.coupling, (str, Path)):
            w = load_coupling(self.coupling)
        else:
            w = validate_coupling(self.coupling, "PipelineConfig.coupling")
        object.__setattr__(self, "coupling", w)
        cal = self.calibration
        if not isinstance(cal, Calibration):
            cal = Calibration.load(cal)
        object.__setattr__(self, "calibration", cal)

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    def alpha(self, tau: float) -> float:
        """Exact discretisation of a first-order filter: alpha = 1 - exp(-dt / tau)."""
        return -math.expm1(-self.dt / tau)
