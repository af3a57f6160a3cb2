"""Camera model of the stand-in: radiance -> 8-bit pixels.

pixel = clip(round(255 * gain * illumination * radiance + noise), 0, 255) inside the image circle,
drawn afresh every frame from the camera's own seeded generator; outside the circle the sensor is
dark (0). Two noise models (`NOISE_MODELS`):

- "fixed" (the default, the first releases' model): temporal noise N(0, sigma), sigma = 2.2 % of
  the 8-bit range (paper 3.4), whatever the gain and the light.
- "sensor": the noise of a real image sensor. A pixel collects lambda = radiance * illumination *
  FULL_SCALE_E photo-electrons (FULL_SCALE_E electrons reach full scale at gain 1), with shot noise
  (Poisson, variance lambda, drawn as its Gaussian approximation: lambda is hundreds of electrons
  at mid-range) and read noise READ_NOISE_E electrons; the gain multiplies both, so
  sigma_DN = gain * (255 / FULL_SCALE_E) * sqrt(lambda + READ_NOISE_E^2). FULL_SCALE_E is derived
  so that at gain 1 and mid-range (GAIN_TARGET) sigma is the paper's 2.2 %: the two models agree
  where the paper measured. In dim light the automatic gain goes up and the noise with it (light
  x0.1 at gain 8: sigma 4.5x the paper's at the same mean pixel), as a real camera's does; the
  fixed model does not grow.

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

from .config import GAIN_TARGET, NOISE_FRACTION, NOISE_MODELS
from .geometry import IMAGE_SIZE, circle_mask

FULL_SCALE = 255.0
#: the sensor model's read noise, electrons rms: a CMOS image sensor of the paper's generation
READ_NOISE_E = 10.0
#: electrons at full scale at gain 1, such that sigma is the paper's 2.2 % at mid-range at gain 1:
#: (K read)^2 + K GAIN_TARGET = sigma^2 with K = FULL_SCALE / FULL_SCALE_E (about 1,208 e-)
_SIGMA_DN = NOISE_FRACTION * FULL_SCALE
_K_DN_PER_E = (-GAIN_TARGET + np.sqrt(GAIN_TARGET ** 2 + 4.0 * READ_NOISE_E ** 2 * _SIGMA_DN ** 2)) / (2.0 * READ_NOISE_E ** 2)
FULL_SCALE_E = float(FULL_SCALE / _K_DN_PER_E)
_NOISE_LEVELS = 1 << 16
_WORDS_64 = IMAGE_SIZE * IMAGE_SIZE // 4        # a frame's 16-bit noise words in 64-bit draws
assert IMAGE_SIZE * IMAGE_SIZE % 4 == 0


def sigma_dn(mean_dn, gain: float, noise_model: str = "fixed", noise_fraction: float = NOISE_FRACTION):
    """The temporal noise (DN rms, before rounding and clipping) of a pixel whose mean is mean_dn
    (a number or an array) at the given gain, in either noise model (module docstring): the
    camera's noise as its calibration knows it, which the ARM's noise table is made of."""
    if noise_model not in NOISE_MODELS:
        raise ValueError(f"noise_model must be one of {', '.join(NOISE_MODELS)}, got {noise_model!r}")
    mean = np.maximum(np.asarray(mean_dn, np.float64), 0.0)
    if noise_model == "fixed":
        return np.full_like(mean, noise_fraction * FULL_SCALE)
    k = float(gain) * FULL_SCALE / FULL_SCALE_E
    return (noise_fraction / NOISE_FRACTION) * k * np.sqrt(mean / k + READ_NOISE_E ** 2)


@lru_cache(maxsize=1)
def gaussian_table() -> np.ndarray:
    """Standard normal quantiles at the centres of 65,536 equal-probability bins, float32."""
    nd = NormalDist()
    return np.array([nd.inv_cdf((i + 0.5) / _NOISE_LEVELS) for i in range(_NOISE_LEVELS)], np.float32)


@njit(cache=True, nogil=True, inline="always")
def _pixel(x):
    """A float32 exposure as the 8-bit pixel: rounded to nearest (ties to even), clipped to 0..255."""
    x = np.rint(x)
    if x < np.float32(0.0):
        x = np.float32(0.0)
    elif x > np.float32(FULL_SCALE):
        x = np.float32(FULL_SCALE)
    return np.uint8(x)


@njit(cache=True, nogil=True)
def _expose(radiance, scale, table, words, noisy, inside, out):
    """out = clip(rint(float32(radiance * scale) + table[words]), 0, 255) inside the circle, else 0.
    radiance float32 or float64 (H, W); scale the float32 gain as float64 (a float32 product is
    exact in float64, so rounding it once is numpy's float32 multiply); words uint16 (H, W)."""
    for v in range(radiance.shape[0]):
        for u in range(radiance.shape[1]):
            if not inside[v, u]:
                out[v, u] = 0
                continue
            x = np.float32(radiance[v, u] * scale)
            if noisy:
                x = np.float32(x + table[words[v, u]])
            out[v, u] = _pixel(x)


@njit(cache=True, nogil=True)
def _expose_sensor(radiance, scale, dn_per_e, electrons_per_unit, read_var, unit_table, words, inside, out):
    """The "sensor" model: out = clip(rint(radiance * scale + sigma * table[words]), 0, 255) inside
    the circle, sigma = dn_per_e * sqrt(radiance * electrons_per_unit + read_var) per pixel (shot and
    read noise, both through the gain: dn_per_e includes it), else 0. unit_table: N(0, 1) quantiles."""
    for v in range(radiance.shape[0]):
        for u in range(radiance.shape[1]):
            if not inside[v, u]:
                out[v, u] = 0
                continue
            r = radiance[v, u]
            electrons = max(r * electrons_per_unit, 0.0)
            sigma = dn_per_e * np.sqrt(electrons + read_var)
            out[v, u] = _pixel(np.float32(r * scale + sigma * unit_table[words[v, u]]))


class CameraModel:
    """Exposes a radiance image with the current gain; `gain` is set by the automatic gain loop.

    noise_model "fixed": sigma = noise_fraction of full scale (the paper's 2.2 % by default);
    "sensor": shot and read noise through the gain (module docstring), scaled by
    noise_fraction / NOISE_FRACTION (1 for the paper's camera)."""

    def __init__(self, seed: int = 0, noise_fraction: float = NOISE_FRACTION, gain: float = 1.0,
                 noise_model: str = "fixed"):
        if noise_fraction < 0:
            raise ValueError(f"CameraModel noise_fraction must be >= 0, got {noise_fraction!r}")
        if noise_model not in NOISE_MODELS:
            raise ValueError(f"CameraModel noise_model must be one of {', '.join(NOISE_MODELS)}, got {noise_model!r}")
        self.noise_model = noise_model
        self.noise_sigma = float(noise_fraction * FULL_SCALE)
        self.noise_scale = float(noise_fraction / NOISE_FRACTION)
        self.gain = float(gain)
        self._rng = np.random.default_rng(seed)
        self._inside = circle_mask()
        self._table = gaussian_table() * np.float32(self.noise_sigma)
        self._unit_table = gaussian_table()
        self._no_words = np.zeros((IMAGE_SIZE, IMAGE_SIZE), np.uint16)

    def sigma_dn(self, mean_dn: float, gain: float | None = None) -> float:
        """The temporal noise (DN rms, before rounding and clipping) of a pixel whose mean is
        mean_dn at the given gain (default: the current one)."""
        return float(sigma_dn(mean_dn, self.gain if gain is None else gain, self.noise_model,
                              self.noise_sigma / FULL_SCALE))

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
        radiance = radiance if radiance.dtype in (np.float32, np.float64) else radiance.astype(np.float64)
        if self.noise_model == "sensor" and noisy:
            dn_per_e = self.noise_scale * self.gain * FULL_SCALE / FULL_SCALE_E
            _expose_sensor(radiance, scale, dn_per_e, FULL_SCALE_E * float(illumination), READ_NOISE_E ** 2,
                           self._unit_table, words, self._inside, frame)
        else:
            _expose(radiance, scale, self._table, words, noisy, self._inside, frame)
        return frame
