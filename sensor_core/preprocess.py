"""Homomorphic pre-processing (paper 3.2.1): 256-entry log look-up table, then a first-order
temporal high-pass per pixel.

Discretisation: the high-pass is the input minus its first-order low-pass,
    m_n = m_{n-1} + alpha (x_n - m_{n-1}),  y_n = x_n - m_n,  alpha = 1 - exp(-dt / tau_hp),
i.e. H(z) = (1 - alpha)(1 - z^-1) / (1 - (1 - alpha) z^-1), the exact (impulse-invariant) pole of
the continuous filter. The state starts at the first frame, so a scene that is already there when
the sensor starts produces no start-up transient.

An illumination change multiplies every pixel by the same factor; after the log it is the same
additive offset everywhere and the high-pass removes it with time constant tau_hp.
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import njit

from . import fixedpoint as fx
from .geometry import IMAGE_SIZE


def log_lut(log_scale: float) -> np.ndarray:
    """The 256-entry log table: value = log_scale * ln(1 + pixel), float32."""
    return (log_scale * np.log1p(np.arange(256, dtype=np.float64))).astype(np.float32)


@njit(cache=True, nogil=True, fastmath=True)
def _highpass_float(x, mean, alpha, out):
    for v in range(x.shape[0]):
        xr, mr, yr = x[v], mean[v], out[v]
        for u in range(x.shape[1]):
            m = mr[u] + alpha * (xr[u] - mr[u])
            mr[u] = m
            yr[u] = xr[u] - m


@njit(cache=True, nogil=True, fastmath=True)
def _highpass_fixed(x, mean, alpha_q, guard, q_min, q_max, out):
    """The Q10.7 high-pass on integers held in float64: every value is an integer below 2^34, so
    each step is exact, `>> n` is floor(v / 2^n) and the loop vectorises (int64 products do not)."""
    scale = np.float64(1 << guard)
    inv_scale = 1.0 / scale
    half_guard = scale / 2
    inv_128 = 1.0 / 128.0
    n = np.uint64(x.shape[1])
    for v in range(x.shape[0]):
        xr, mr, yr = x[v], mean[v], out[v]
        for u in range(n):
            xv = np.float64(xr[u])
            m = mr[u] + np.floor((alpha_q * (xv * scale - mr[u]) + 64.0) * inv_128)
            mr[u] = m
            yr[u] = min(max(xv - np.floor((m + half_guard) * inv_scale), q_min), q_max)


class Preprocessor:
    """Log LUT + high-pass stage; `step(frame)` returns the high-passed log image."""

    def __init__(self, tau_hp: float, fps: float, log_scale: float, arithmetic: str = "float"):
        if tau_hp <= 0 or fps <= 0:
            raise ValueError(f"Preprocessor needs tau_hp > 0 and fps > 0, got {tau_hp!r}, {fps!r}")
        self.arithmetic = arithmetic
        self.alpha = float(-np.expm1(-1.0 / (fps * tau_hp)))
        lut = log_lut(log_scale)
        shape = (IMAGE_SIZE, IMAGE_SIZE)
        if arithmetic == "fixed":
            self.alpha_q = fx.quantise_alpha(self.alpha)
            self.tau_effective = fx.alpha_time_constant(self.alpha_q, fps)
            self.lut = fx.quantise(lut)
            self._mean = np.zeros(shape, np.float64)  # Q10.15 integers, exact in float64
            self._out = np.zeros(shape, np.float64)   # Q10.7 raw integers, exact in float64
        else:
            self.tau_effective = tau_hp
            self.lut = lut
            self._mean = np.zeros(shape, np.float32)
            self._out = np.zeros(shape, np.float32)
        self._primed = False
        self.log: np.ndarray | None = None

    def reset(self) -> None:
        self._primed = False

    @property
    def level(self) -> np.ndarray:
        """The low-pass of L per pixel (the high-pass's state: float32 L, or Q10.15 raw integers in
        float64 in fixed point): a denoised level, the noise table's index."""
        return self._mean

    def step(self, frame: np.ndarray) -> np.ndarray:
        """High-passed log image (float32 values, or Q10.7 raw integers held in float64 in fixed mode),
        reused buffer."""
        if not self._primed:
            start = self.lut[frame]
            self._mean[...] = start * float(1 << fx.STATE_GUARD_BITS) if self.arithmetic == "fixed" else start
            self._primed = True
        x = cv2.LUT(frame, self.lut)    # a vectorised table look-up, ~3x faster than a gather in the loop
        self.log = x                    # the log image, which the gradient stage takes too
        if self.arithmetic == "fixed":
            _highpass_fixed(x, self._mean, float(self.alpha_q), fx.STATE_GUARD_BITS,
                            float(fx.Q_MIN), float(fx.Q_MAX), self._out)
        else:
            _highpass_float(x, self._mean, np.float32(self.alpha), self._out)
        return self._out
