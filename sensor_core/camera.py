"""Camera model of the stand-in: radiance -> 8-bit pixels.

pixel = clip(round(255 * gain * illumination * radiance + noise), 0, 255) inside the image circle,
with temporal noise N(0, sigma), sigma = 2.2 % of the 8-bit range (paper 3.4), drawn afresh every
frame from the camera's own seeded generator; outside the circle the sensor is dark (0).

The Gaussian samples come from a 65,536-entry inverse-CDF table indexed by random 16-bit words:
four times faster than numpy's standard_normal (about 140 us instead of 540 us a frame here) and,
after rounding to 8 bits, indistinguishable from it (the table reaches +-4.3 sigma). Scaling,
noise, rounding, clipping and the dark outside go in one compiled pass (`_expose`), the same
float32 arithmetic as the numpy expression it replaced, bit for bit (tests/test_pipeline_api.py),
in a quarter of its time: the stand-in runs two of these per frame, 700 a second.
"""

from __future__ import annotations

from functools import lru_cache
from statistics import NormalDist

import numpy as np
from numba import njit

from .config import NOISE_FRACTION
from .geometry import IMAGE_SIZE, circle_mask

FULL_SCALE = 255.0
_NOISE_LEVELS = 1 << 16
_WORDS_64 = IMAGE_SIZE * IMAGE_SIZE // 4        # a frame's 16-bit noise words in 64-bit draws
assert IMAGE_SIZE * IMAGE_SIZE % 4 == 0


@lru_cache(maxsize=1)
def gaussian_table() -> np.ndarray:
    """Standard normal quantiles at the centres of 65,536 equal-probability bins, float32."""
    nd = NormalDist()
    return np.array([nd.inv_cdf((i + 0.5) / _NOISE_LEVELS) for i in range(_NOISE_LEVELS)], np.float32)


@njit(cache=True, nogil=True)
def _expose(radiance, scale, table, words, noisy, inside, out):
    """out = clip(rint(float32(radiance * scale) + table[words]), 0, 255) inside the circle, else 0.
    radiance float32 or float64 (H, W); scale the float32 gain as float64 (a float32 product is
    exact in float64, so rounding it once is numpy's float32 multiply); words uint16 (H, W)."""
    zero, full = np.float32(0.0), np.float32(FULL_SCALE)
    for v in range(radiance.shape[0]):
        for u in range(radiance.shape[1]):
            if not inside[v, u]:
                out[v, u] = 0
                continue
            x = np.float32(radiance[v, u] * scale)
            if noisy:
                x = np.float32(x + table[words[v, u]])
            x = np.rint(x)
            if x < zero:
                x = zero
            elif x > full:
                x = full
            out[v, u] = np.uint8(x)


class CameraModel:
    """Exposes a radiance image with the current gain; `gain` is set by the automatic gain loop."""

    def __init__(self, seed: int = 0, noise_fraction: float = NOISE_FRACTION, gain: float = 1.0):
        if noise_fraction < 0:
            raise ValueError(f"CameraModel noise_fraction must be >= 0, got {noise_fraction!r}")
        self.noise_sigma = float(noise_fraction * FULL_SCALE)
        self.gain = float(gain)
        self._rng = np.random.default_rng(seed)
        self._inside = circle_mask()
        self._table = gaussian_table() * np.float32(self.noise_sigma)
        self._no_words = np.zeros((IMAGE_SIZE, IMAGE_SIZE), np.uint16)

    def expose(self, radiance: np.ndarray, illumination: float = 1.0) -> np.ndarray:
        """A new uint8 (240, 240) frame from float radiance in [0, 1] under a global illumination."""
        if radiance.shape != (IMAGE_SIZE, IMAGE_SIZE):
            raise ValueError(f"radiance must be ({IMAGE_SIZE}, {IMAGE_SIZE}), got {radiance.shape}")
        scale = float(np.float32(FULL_SCALE * self.gain * illumination))
        noisy = self.noise_sigma > 0
        # the generator's raw 64-bit words as 16-bit ones: the same stream as rng.bytes (which
        # packs them little-endian) without its copies, 2.5x faster
        words = (self._rng.bit_generator.random_raw(_WORDS_64).view(np.uint16).reshape(radiance.shape) if noisy
                 else self._no_words)
        frame = np.empty((IMAGE_SIZE, IMAGE_SIZE), np.uint8)
        _expose(radiance if radiance.dtype in (np.float32, np.float64) else radiance.astype(np.float64),
                scale, self._table, words, noisy, self._inside, frame)
        return frame
