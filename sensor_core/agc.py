"""Automatic gain (paper 3.2.1): the mean pixel value, low-passed with tau_g = 1 s, drives a
proportional controller that keeps it near mid-range.

The controller is proportional in the relative error e = (target - mean_lp) / target: every frame
the camera gain is multiplied by (1 + gain_rate * dt * e) and clamped to [gain_min, gain_max]. A
multiplicative step keeps the loop's behaviour the same at any illumination level. Linearised, the
loop with the low-pass is s^2 + s / tau_g + gain_rate / tau_g = 0: the default gain_rate of
0.25 /s with tau_g = 1 s is critically damped (double pole at -0.5 /s, no overshoot). The mean is taken over the image circle (the corners are dark by construction).
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from .geometry import circle_mask


class AutoGain:
    """Gain controller; `update(frame)` returns the gain to apply to the next exposure."""

    def __init__(self, tau_gain: float, fps: float, target: float, rate: float,
                 gain_min: float, gain_max: float, initial_gain: float = 1.0):
        if tau_gain <= 0 or fps <= 0:
            raise ValueError(f"AutoGain needs tau_gain > 0 and fps > 0, got {tau_gain!r}, {fps!r}")
        self.alpha = -math.expm1(-1.0 / (fps * tau_gain))
        self.step_gain = rate / fps
        self.target = float(target)
        self.gain_min, self.gain_max = float(gain_min), float(gain_max)
        self.gain = min(max(float(initial_gain), self.gain_min), self.gain_max)
        self.mean_lp: float | None = None
        self.mean_pixel = 0.0
        self._mask = circle_mask().astype(np.uint8)

    @property
    def at_limit(self) -> bool:
        """True while the controller wants to go past a clamp (ICD flag bit 3)."""
        if self.mean_lp is None:
            return False
        err = self.target - self.mean_lp
        return (self.gain >= self.gain_max and err > 0) or (self.gain <= self.gain_min and err < 0)

    def update(self, frame: np.ndarray) -> float:
        self.mean_pixel = float(cv2.mean(frame, self._mask)[0])
        if self.mean_lp is None:
            self.mean_lp = self.mean_pixel
        else:
            self.mean_lp += self.alpha * (self.mean_pixel - self.mean_lp)
        err = (self.target - self.mean_lp) / self.target
        self.gain = min(max(self.gain * (1.0 + self.step_gain * err), self.gain_min), self.gain_max)
        return self.gain
