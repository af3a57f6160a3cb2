"""The gradient sums (FPGA): ten image sums per frame from which the ARM reads the rotation,
whatever the scene's contrast. This is this project's estimator, beyond the paper
(docs/conventions.md section 13 and docs/results.md).

The camera turns; a world point's image moves by the flow of the rotation, which for the rigid
lens is known at every pixel: F_j(u, v), the image motion (pixels) per degree of rotation about
camera axis j (X, Y, Z). Brightness constancy of the log image L says, at every pixel,

    L_t + grad L . (F_x w_x + F_y w_y + F_z w_z) = 0,     w in deg/frame,

so with G_j = grad L . F_j the least-squares rotation over the image solves M w = -b with
M_ij = sum G_i G_j and b_i = sum G_i L_t. Both sums grow with the square of the contrast, so the
rate and the axis do not depend on it (unlike the EMD's slope); pixels without texture (a sky)
have G = 0 and simply do not take part; an edge seen through the aperture constrains only the
motion across it, which is what G measures. The tenth sum, sum L_t^2, gives the residual of the
fit, hence the estimate's noise and whether the linear model still holds (sensor_core.egomotion).

Per pixel, in the FPGA's Q10.7 arithmetic (`fixedpoint`), on the log image the pre-processing
already makes (the same 256-entry table):
  1. B = binomial 5x5 blur of L: [1 4 6 4 1] across, then down, one rounding (/256, half up).
     Outside the 240x240 array the image is 0, as outside the image circle.
  2. The frame pair: A = B_n + B_(n-1) (twice their mean), L_t = B_n - B_(n-1).
  3. D_u, D_v: the five-point derivative of A, -A[+2] + 8 A[+1] - 8 A[-1] + A[-2], which is 24 times
     the derivative of the mean frame; saturated to 18 bits. (The central difference overstates
     the motion of fine texture by k / sin k; the five-point rule keeps it within 1-3 %.)
  4. G_j = (D_u T_uj + D_v T_vj) rounded to Q10.7 and saturated, with the template T = F / 24 held
     in 18-bit Q0.17 (`template_q`).
  5. Over the pixels at r <= GRADIENT_RADIUS (clear of the dark rim, whose static edge would
     dominate): the ten products G_i G_j, G_i L_t, L_t^2, each exact (Q20.14), summed exactly in
     wide accumulators (at most 2^50: 51-bit registers).
Cost per pixel: 34 adders, 16 multipliers (6 for G, 10 for the products), no new table look-up;
one frame of B (57,600 x 18 bits) and eight line buffers; a template ROM of 6 coefficients per
pixel (or 2, for one quadrant, by the lens's symmetries: roll is the pixel's own coordinates
turned 90 deg, yaw is pitch transposed).

Float arithmetic runs the same steps in float32 without the roundings, with float64 sums.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

from . import fixedpoint as fx
from .geometry import IMAGE_SIZE, pixel_polar, pixel_rays, ray_to_pixel, rotation_matrix

GRADIENT_RADIUS = 0.95          # the sums take pixels at r <= 0.95: 6 px clear of the image circle's rim
#: the ten sums, in the order the FPGA sends them (ICD v2 extra sums): the normal matrix M
#: (symmetric: xx, yy, zz, xy, xz, yz), the right-hand side b and the temporal energy
SUM_NAMES = ("m_xx", "m_yy", "m_zz", "m_xy", "m_xz", "m_yz", "b_x", "b_y", "b_z", "e_tt")
N_SUMS = len(SUM_NAMES)
DERIVATIVE_GAIN = 24            # the five-point rule on the frame pair is 24 x the derivative
TEMPLATE_FRAC_BITS = 17         # T = F / 24 in Q0.17
_BLUR_SHIFT = 8                 # [1 4 6 4 1] twice: 256
#: the products are taken on every second row (the odd rows 3 .. 237): the blur correlates neighbouring
#: rows, so the estimate is as good (measured: docs/results.md), and the multipliers per pixel halve
FIRST_SAMPLED_ROW = 3
_TEMPLATE_EPS_DEG = 1e-3


@lru_cache(maxsize=1)
def rotation_flow() -> np.ndarray:
    """F: (3, 2, 240, 240) float64, the image motion (du, dv) in pixels of a world point when the
    camera turns by one degree about its X, Y, Z axis (right-hand rule), by central differences
    of the lens model. Read-only."""
    rays = pixel_rays()
    flow = np.empty((3, 2, IMAGE_SIZE, IMAGE_SIZE))
    for j in range(3):
        e = np.zeros(3)
        e[j] = 1.0
        # the camera turned by +eps sees a fixed direction d at Rot(e, -eps) d
        ahead = ray_to_pixel(rays @ rotation_matrix(e, -np.radians(_TEMPLATE_EPS_DEG)).T)
        behind = ray_to_pixel(rays @ rotation_matrix(e, np.radians(_TEMPLATE_EPS_DEG)).T)
        flow[j] = np.moveaxis((ahead - behind) / (2 * _TEMPLATE_EPS_DEG), -1, 0)
    flow.setflags(write=False)
    return flow


@lru_cache(maxsize=1)
def gradient_mask() -> np.ndarray:
    """True for the pixels whose products enter the sums (r <= GRADIENT_RADIUS), (240, 240) bool."""
    r, _ = pixel_polar()
    mask = r <= GRADIENT_RADIUS
    mask.setflags(write=False)
    return mask


def sampled_pixels() -> int:
    """How many pixels the sums run over: the mask's pixels on the sampled rows."""
    return int(gradient_mask()[FIRST_SAMPLED_ROW:IMAGE_SIZE - 2:2].sum())


def _row_spans(mask: np.ndarray) -> np.ndarray:
    """Per row, [first, last + 1) of its mask pixels (each row's set is one run), (240, 2) int64."""
    spans = np.zeros((IMAGE_SIZE, 2), np.int64)
    for v in range(IMAGE_SIZE):
        cols = np.flatnonzero(mask[v])
        if cols.size:
            assert cols[-1] - cols[0] + 1 == cols.size
            spans[v] = cols[0], cols[-1] + 1
    return spans


def template_float() -> np.ndarray:
    """T = F / 24 as float32 (3, 2, 240, 240): the derivative's gain folded into the template."""
    return (rotation_flow() / DERIVATIVE_GAIN).astype(np.float32)


def template_q() -> np.ndarray:
    """T = F / 24 in Q0.17 (18-bit signed), int64 (3, 2, 240, 240)."""
    t = np.round(rotation_flow() / DERIVATIVE_GAIN * (1 << TEMPLATE_FRAC_BITS))
    assert np.abs(t).max() < 1 << TEMPLATE_FRAC_BITS
    return t.astype(np.int64)


# --- float ------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True, fastmath=True)
def _blur(x, h, prev, now, pair, fixed):
    """now = [1 4 6 4 1] across, then down, of x, / 256 (fixed: rounded half up, on exact integers),
    zero outside; pair = now + prev. h: (rows + 4, cols) scratch whose first and last two rows stay 0.
    float32 holds the fixed sums exactly: 256 x |x| < 2^24 (GradientSums checks the table).
    Unsigned indices and one output per loop let every loop vectorise."""
    rows, cols = x.shape
    one, two, three, four = np.uint64(1), np.uint64(2), np.uint64(3), np.uint64(4)
    c4, c6, inv, half = np.float32(4), np.float32(6), np.float32(1 / 256), np.float32(128)
    inner = np.uint64(cols - 4)
    for v in range(rows):
        xr, hr = x[v], h[v + 2]
        for u in range(inner):
            hr[u + two] = ((np.float32(xr[u]) + np.float32(xr[u + four]))
                           + c4 * (np.float32(xr[u + one]) + np.float32(xr[u + three])) + c6 * np.float32(xr[u + two]))
        x0, x1, x2, x3 = np.float32(xr[0]), np.float32(xr[1]), np.float32(xr[2]), np.float32(xr[3])
        hr[0] = c6 * x0 + c4 * x1 + x2
        hr[1] = c4 * x0 + c6 * x1 + c4 * x2 + x3
        y0, y1, y2, y3 = (np.float32(xr[cols - 1]), np.float32(xr[cols - 2]), np.float32(xr[cols - 3]),
                          np.float32(xr[cols - 4]))
        hr[cols - 1] = c6 * y0 + c4 * y1 + y2
        hr[cols - 2] = c4 * y0 + c6 * y1 + c4 * y2 + y3
    n = np.uint64(cols)
    for v in range(rows):
        h0, h1, h2, h3, h4, o = h[v], h[v + 1], h[v + 2], h[v + 3], h[v + 4], now[v]
        if fixed:
            for u in range(n):
                o[u] = np.floor((((h0[u] + h4[u]) + c4 * (h1[u] + h3[u]) + c6 * h2[u]) + half) * inv)
        else:
            for u in range(n):
                o[u] = ((h0[u] + h4[u]) + c4 * (h1[u] + h3[u]) + c6 * h2[u]) * inv
    for v in range(rows):
        o, p, q = now[v], prev[v], pair[v]
        for u in range(n):
            q[u] = o[u] + p[u]


@njit(cache=True, nogil=True, fastmath=True)
def _sums(now, prev, pair, tmpl, spans, fixed, q_min, q_max, out):
    """The ten sums over the sampled rows (SAMPLED_ROWS) inside the mask. Float: float32 products,
    float64 row totals. Fixed: D in float32 (exact, < 2^24), G and its products in float64 (exact:
    G < 2^17, products < 2^34, sums < 2^51), G = D . T rounded half up to Q10.7 and saturated."""
    rows = now.shape[0]
    one, two = np.uint64(1), np.uint64(2)
    eight = np.float32(8)
    half_t = np.float64(1 << (TEMPLATE_FRAC_BITS - 1))
    inv_t = np.float64(1.0 / (1 << TEMPLATE_FRAC_BITS))
    lo32, hi32 = np.float32(q_min), np.float32(q_max)
    for k in range(N_SUMS):
        out[k] = 0.0
    for v in range(FIRST_SAMPLED_ROW, rows - 2, 2):
        u0, u1 = np.uint64(spans[v, 0]), np.uint64(spans[v, 1])   # unsigned: no wraparound test, so it vectorises
        a, up2, up1, dn1, dn2, nw, pv = pair[v], pair[v - 2], pair[v - 1], pair[v + 1], pair[v + 2], now[v], prev[v]
        tux, tvx, tuy, tvy, tuz, tvz = tmpl[0, 0, v], tmpl[0, 1, v], tmpl[1, 0, v], tmpl[1, 1, v], tmpl[2, 0, v], tmpl[2, 1, v]
        if fixed:
            r0 = r1 = r2 = r3 = r4 = r5 = r6 = r7 = r8 = r9 = np.float64(0)
            for u in range(u0, u1):
                du = min(max((a[u - two] - a[u + two]) + eight * (a[u + one] - a[u - one]), lo32), hi32)
                dv = min(max((up2[u] - dn2[u]) + eight * (dn1[u] - up1[u]), lo32), hi32)
                lt = np.float64(nw[u] - pv[u])
                du64, dv64 = np.float64(du), np.float64(dv)
                gx = min(max(np.floor((du64 * tux[u] + dv64 * tvx[u] + half_t) * inv_t), q_min), q_max)
                gy = min(max(np.floor((du64 * tuy[u] + dv64 * tvy[u] + half_t) * inv_t), q_min), q_max)
                gz = min(max(np.floor((du64 * tuz[u] + dv64 * tvz[u] + half_t) * inv_t), q_min), q_max)
                r0 += gx * gx
                r1 += gy * gy
                r2 += gz * gz
                r3 += gx * gy
                r4 += gx * gz
                r5 += gy * gz
                r6 += gx * lt
                r7 += gy * lt
                r8 += gz * lt
                r9 += lt * lt
        else:
            s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = np.float32(0)
            for u in range(u0, u1):
                du = (a[u - two] - a[u + two]) + eight * (a[u + one] - a[u - one])
                dv = (up2[u] - dn2[u]) + eight * (dn1[u] - up1[u])
                lt = nw[u] - pv[u]
                gx = du * tux[u] + dv * tvx[u]
                gy = du * tuy[u] + dv * tvy[u]
                gz = du * tuz[u] + dv * tvz[u]
                s0 += gx * gx
                s1 += gy * gy
                s2 += gz * gz
                s3 += gx * gy
                s4 += gx * gz
                s5 += gy * gz
                s6 += gx * lt
                s7 += gy * lt
                s8 += gz * lt
                s9 += lt * lt
            r0, r1, r2, r3, r4 = np.float64(s0), np.float64(s1), np.float64(s2), np.float64(s3), np.float64(s4)
            r5, r6, r7, r8, r9 = np.float64(s5), np.float64(s6), np.float64(s7), np.float64(s8), np.float64(s9)
        out[0] += r0
        out[1] += r1
        out[2] += r2
        out[3] += r3
        out[4] += r4
        out[5] += r5
        out[6] += r6
        out[7] += r7
        out[8] += r8
        out[9] += r9


class GradientSums:
    """The FPGA's gradient stage of one camera. `step(log_image)` takes this frame's log image (the
    pre-processing's table output: float32 values, or Q10.7 raw integers in fixed mode) and returns
    the ten sums of SUM_NAMES, float64 (in fixed mode the exact accumulators / 2^14). The first
    frame has no predecessor: its sums are all 0."""

    def __init__(self, arithmetic: str = "float", log_peak: float = 0.0):
        self.arithmetic = arithmetic
        self.fixed = fixed = arithmetic == "fixed"
        if fixed and log_peak * (1 << _BLUR_SHIFT) >= 1 << 24:
            raise ValueError(f"the fixed-point gradient stage needs log values below {2 ** 16} raw "
                             f"(a log_scale below 92), got a table peak of {log_peak:.0f} raw")
        self._spans = _row_spans(gradient_mask())
        self._tmpl = template_q().astype(np.float64) if fixed else template_float()
        shape = (IMAGE_SIZE, IMAGE_SIZE)
        self._h = np.zeros((IMAGE_SIZE + 4, IMAGE_SIZE), np.float32)
        self._now = np.zeros(shape, np.float32)
        self._prev = np.zeros(shape, np.float32)
        self._pair = np.zeros(shape, np.float32)
        self._acc = np.zeros(N_SUMS, np.float64)
        self._scale = 1.0 / (1 << (2 * fx.FRAC_BITS)) if fixed else 1.0
        self._primed = False

    def reset(self) -> None:
        self._primed = False

    def step(self, log_image: np.ndarray) -> np.ndarray:
        self._now, self._prev = self._prev, self._now
        _blur(log_image, self._h, self._prev, self._now, self._pair, self.fixed)
        if not self._primed:
            self._primed = True
            return np.zeros(N_SUMS)
        _sums(self._now, self._prev, self._pair, self._tmpl, self._spans, self.fixed,
              float(fx.Q_MIN), float(fx.Q_MAX), self._acc)
        return self._acc * self._scale
