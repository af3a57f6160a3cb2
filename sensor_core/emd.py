"""Elementary motion detectors (paper 3.2.2, Fig. 1b): a first-order temporal low-pass per pixel,
then each pixel b is correlated with its left and its upper neighbour a:

    R = LP(a) * b - a * LP(b),

positive for motion from a towards b: component 0 for rightward, component 1 for downward motion.
Pixels in column 0 have no left neighbour and pixels in row 0 no upper one: their component is 0.

Discretisation: LP_n = LP_{n-1} + alpha (x_n - LP_{n-1}) with alpha = 1 - exp(-dt / tau_lp), and R
uses LP_n of the current frame. For a sine grating of temporal frequency f the mean response is
proportional to -Im H_lp(f) |H_hp(f)|^2 (see `temporal_frequency_response`), whose optimum is
7.2 Hz for the paper's tau_lp = 45 ms and tau_hp = 33 ms at 350 frames/s.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from . import fixedpoint as fx
from .geometry import IMAGE_SIZE, N_CELLS
from .integration import finish_columns, integrate_row


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def _emd_float_row(x, lp, alpha, flow, v):
    # Row by row, so the row above (already updated this frame) is still in cache.
    cols = x.shape[1]
    for u in range(cols):
        lp[v, u] += alpha * (x[v, u] - lp[v, u])
    flow[0, v, 0] = 0.0
    for u in range(1, cols):
        flow[0, v, u] = lp[v, u - 1] * x[v, u] - x[v, u - 1] * lp[v, u]
    if v > 0:
        for u in range(cols):
            flow[1, v, u] = lp[v - 1, u] * x[v, u] - x[v - 1, u] * lp[v, u]
    else:
        for u in range(cols):
            flow[1, v, u] = 0.0


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def _emd_fixed_row(x, lp_state, lp, alpha_q, guard, q_min, q_max, flow, v):
    """The Q10.7 EMD on integers held in float64 (every value below 2^35: exact; `>> n` is
    floor(v / 2^n), which vectorises where int64 products do not). Each correlation is
    sat(sat(round(LP(a) b)) - sat(round(a LP(b)))), rounded half-up; flow = raw / 128 in float32
    (exact: 18 < 24 bits)."""
    cols = x.shape[1]
    scale = np.float64(1 << guard)
    inv_scale, half_guard, inv_128 = 1.0 / scale, scale / 2, 1.0 / 128.0
    inv_one = np.float32(1.0 / fx.ONE)
    one, n = np.uint64(1), np.uint64(cols)
    xr, sr, lr = x[v], lp_state[v], lp[v]
    for u in range(n):
        s = sr[u] + np.floor((alpha_q * (xr[u] * scale - sr[u]) + 64.0) * inv_128)
        sr[u] = s
        lr[u] = min(max(np.floor((s + half_guard) * inv_scale), q_min), q_max)
    f0 = flow[0, v]
    f0[0] = 0.0
    for u in range(one, n):
        p1 = min(max(np.floor((lr[u - one] * xr[u] + 64.0) * inv_128), q_min), q_max)
        p2 = min(max(np.floor((xr[u - one] * lr[u] + 64.0) * inv_128), q_min), q_max)
        f0[u] = np.float32(min(max(p1 - p2, q_min), q_max)) * inv_one
    f1 = flow[1, v]
    if v > 0:
        xu, lu = x[v - 1], lp[v - 1]
        for u in range(n):
            p1 = min(max(np.floor((lu[u] * xr[u] + 64.0) * inv_128), q_min), q_max)
            p2 = min(max(np.floor((xu[u] * lr[u] + 64.0) * inv_128), q_min), q_max)
            f1[u] = np.float32(min(max(p1 - p2, q_min), q_max)) * inv_one
    else:
        for u in range(n):
            f1[u] = 0.0


@njit(cache=True, nogil=True, fastmath=True)
def _emd_float(x, lp, alpha, flow):
    for v in range(x.shape[0]):
        _emd_float_row(x, lp, alpha, flow, v)


@njit(cache=True, nogil=True, fastmath=True)
def _emd_fixed(x, lp_state, lp, alpha_q, guard, q_min, q_max, flow):
    for v in range(x.shape[0]):
        _emd_fixed_row(x, lp_state, lp, alpha_q, guard, q_min, q_max, flow, v)


@njit(cache=True, nogil=True, fastmath=True)
def _emd_float_integrated(x, lp, alpha, flow, weight, col_acc, cells):
    """`_emd_float`, and each row's wide-field sums while the row is in cache (integration._integrate)."""
    col_acc[:] = col_acc[0] * 0
    cells[:] = 0
    for v in range(x.shape[0]):
        _emd_float_row(x, lp, alpha, flow, v)
        integrate_row(flow, weight, col_acc, cells, v)
    finish_columns(col_acc, cells)


@njit(cache=True, nogil=True, fastmath=True)
def _emd_fixed_integrated(x, lp_state, lp, alpha_q, guard, q_min, q_max, flow, weight, col_acc, cells):
    """`_emd_fixed`, and each row's wide-field sums while the row is in cache."""
    col_acc[:] = col_acc[0] * 0
    cells[:] = 0
    for v in range(x.shape[0]):
        _emd_fixed_row(x, lp_state, lp, alpha_q, guard, q_min, q_max, flow, v)
        integrate_row(flow, weight, col_acc, cells, v)
    finish_columns(col_acc, cells)


class MotionDetector:
    """Low-pass + correlation stage; `step(x)` returns a new (2, 240, 240) flow array."""

    def __init__(self, tau_lp: float, fps: float, arithmetic: str = "float"):
        if tau_lp <= 0 or fps <= 0:
            raise ValueError(f"MotionDetector needs tau_lp > 0 and fps > 0, got {tau_lp!r}, {fps!r}")
        self.arithmetic = arithmetic
        self.alpha = float(-np.expm1(-1.0 / (fps * tau_lp)))
        shape = (IMAGE_SIZE, IMAGE_SIZE)
        if arithmetic == "fixed":
            self.alpha_q = fx.quantise_alpha(self.alpha)
            self.tau_effective = fx.alpha_time_constant(self.alpha_q, fps)
            self._state = np.zeros(shape, np.float64)     # Q10.15 integers, exact in float64
            self._lp = np.zeros(shape, np.float64)
        else:
            self.tau_effective = tau_lp
            self._lp = np.zeros(shape, np.float32)

    def step(self, x: np.ndarray) -> np.ndarray:
        """Local motion (2, 240, 240) float32 from the pre-processed image x (float32, or Q10.7 raw
        integers, float64 or int64, in fixed mode, where every flow value is an exact multiple of 1/128)."""
        flow = np.empty((2,) + x.shape, np.float32)
        if self.arithmetic == "fixed":
            if x.dtype != np.float64:
                x = x.astype(np.float64)                 # Q10.7 raw integers, exact in float64
            _emd_fixed(x, self._state, self._lp, float(self.alpha_q), fx.STATE_GUARD_BITS,
                       float(fx.Q_MIN), float(fx.Q_MAX), flow)
        else:
            _emd_float(x, self._lp, np.float32(self.alpha), flow)
        return flow

    def step_integrated(self, x: np.ndarray, integrator) -> tuple[np.ndarray, np.ndarray]:
        """(`step(x)`, integrator.integrate of it) in one pass: each row's wide-field sums are taken
        while the row is in cache, the same numbers (integration.WideFieldIntegrator)."""
        flow = np.empty((2,) + x.shape, np.float32)
        cells = np.empty(N_CELLS, np.float64)
        weight, col_acc = integrator._weight, integrator._col_acc
        if self.arithmetic == "fixed":
            if x.dtype != np.float64:
                x = x.astype(np.float64)
            _emd_fixed_integrated(x, self._state, self._lp, float(self.alpha_q), fx.STATE_GUARD_BITS,
                                  float(fx.Q_MIN), float(fx.Q_MAX), flow, weight, col_acc, cells)
        else:
            _emd_float_integrated(x, self._lp, np.float32(self.alpha), flow, weight, col_acc, cells)
        return flow, integrator.saturated(cells)


def filter_responses(f_hz, fps: float, tau_lp: float, tau_hp: float):
    """Complex frequency responses (H_lp, H_hp) of the discrete filters above at f_hz."""
    z_inv = np.exp(-2j * np.pi * np.asarray(f_hz, dtype=np.float64) / fps)
    a_lp = -np.expm1(-1.0 / (fps * tau_lp))
    a_hp = -np.expm1(-1.0 / (fps * tau_hp))
    h_lp = a_lp / (1.0 - (1.0 - a_lp) * z_inv)
    h_hp = (1.0 - a_hp) * (1.0 - z_inv) / (1.0 - (1.0 - a_hp) * z_inv)
    return h_lp, h_hp


def temporal_frequency_response(f_hz, fps: float, tau_lp: float, tau_hp: float) -> np.ndarray:
    """Mean EMD response to a sine grating of temporal frequency f_hz, up to the contrast and
    spatial factor sin(2 pi dphi / lambda): -Im H_lp |H_hp|^2 of the discrete filters."""
    h_lp, h_hp = filter_responses(f_hz, fps, tau_lp, tau_hp)
    return -np.imag(h_lp) * np.abs(h_hp) ** 2


def optimal_temporal_frequency(fps: float, tau_lp: float, tau_hp: float) -> float:
    """Temporal frequency (Hz) of the EMD's response optimum, by a fine grid search."""
    f = np.linspace(0.05, fps / 4, 200_000)
    return float(f[np.argmax(temporal_frequency_response(f, fps, tau_lp, tau_hp))])
