"""The gradient sums (FPGA): eleven image sums per frame from which the ARM reads the rotation,
whatever the scene's contrast, the light's flicker and the camera's noise. This is this project's estimator, beyond the paper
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

Two departures from the ideal camera are taken out here and by the ARM:
- Flicker and exposure steps change every pixel's L alike: L_t + G . w + c = 0 with a brightness
  change c per frame. Its least squares is that of the sums taken about their means over the
  pixels, M = sum (G - mean G)(G - mean G)^T and likewise b and e; so the FPGA also sums G_x, G_y,
  G_z and L_t (four adders) and, once a frame, takes S_a S_b / n from each product sum
  (`centred_fixed`). Those four sums do not travel.
- Camera noise inflates M (errors in variables: the rate reads low in dim light) and e_tt. The
  eleventh sum, n_ll, adds up a 256-entry noise table at each sampled pixel, indexed by the pixel's
  mean log value (the high-pass's own low-pass state, a denoised level): the camera's temporal
  variance of L there, which the ARM computes from the camera's noise at the current gain
  (`noise_table`) and which tells it what to take out (`expected_noise`).

Translation near surfaces adds flow the rotation does not explain and the fit reads partly as
rotation. With one inverse depth for the view, L_t + G . w + H . tau + c = 0, H_j = grad L . S_j the
translation's features (S: `translation_flow`); the FPGA also sums the eighteen products of
TRANSLATION_SUM_NAMES about their means and sends a third of them a frame (`GradientSums.translation`),
from which the ARM solves the joint fit and flags a reading that translation has moved
(sensor_core.egomotion.translation_check; docs/conventions.md section 13.3).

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
     dominate) on every second row: the ten products G_i G_j, G_i L_t, L_t^2, each exact
     (Q20.14), summed exactly in wide accumulators (at most 2^50: 51-bit registers), the first
     moments G_j, L_t, and the noise table's entries (integers in Q20.14).
  6. At the end of the frame each product sum P_ab loses round(S_a S_b / n), half up, in exact
     integers (n = 20,430): the sums about their means.
  7. Likewise H_j = (D_u S_uj + D_v S_vj) rounded and saturated, its first moments and the
     eighteen translation products (G H, H H, H L_t), centred alike; each goes out as the total over
     the last three frame pairs, a group of six a frame (the group: the frame's count mod 3).
Cost: 38 adders per pixel and, on the sampled rows, 16 multipliers (6 for G, 10 for the
products; 8 per pixel on average), 24 more for the translation (6 for H, 18 products), and the
noise table's look-up; once a frame ten products of
two first moments and a division by the constant n; one frame of B (57,600 x 18 bits) and
eight line buffers; a template ROM of 6 coefficients per sampled pixel (or 2 by the lens's
symmetries: roll is the pixel's own coordinates turned 90 deg, yaw is pitch transposed).
docs/conventions.md section 13 has the whole estimator.

Float arithmetic runs the same steps in float32 without the roundings (with the same Q0.17
template coefficients), with float64 row totals.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np
from numba import njit

from . import fixedpoint as fx
from .geometry import IMAGE_SIZE, pixel_polar, pixel_rays, ray_to_pixel, rotation_matrix

GRADIENT_RADIUS = 0.95          # the sums take pixels at r <= 0.95: 6 px clear of the image circle's rim
#: the sums, in the order the FPGA sends them (ICD v2 extra sums): the normal matrix M
#: (symmetric: xx, yy, zz, xy, xz, yz), the right-hand side b, the temporal energy, and the noise
#: sum: the camera's known temporal variance of L over the same pixels, from the noise table
SUM_NAMES = ("m_xx", "m_yy", "m_zz", "m_xy", "m_xz", "m_yz", "b_x", "b_y", "b_z", "e_tt", "n_ll")
N_SUMS = len(SUM_NAMES)
#: the unit of each sum of SUM_NAMES (docs/icd.md section 7.9); a log unit is one unit of the log
#: image (16 ln(1 + pixel)), deg the rotation about a camera axis, frame one sensor frame
SUM_UNITS = ("(log unit/deg)^2",) * 6 + ("log unit^2/(deg*frame)",) * 3 + ("(log unit/frame)^2", "log unit^2")
assert len(SUM_UNITS) == N_SUMS
#: the sums ICD v2 carried at first, without the noise sum: a sender of those leaves it 0 (unknown)
N_SUMS_WITHOUT_NOISE = 10
NOISE_SUM = SUM_NAMES.index("n_ll")
#: the counts of sums a sender may send: the first senders' ten, or with the noise sum
SUM_COUNTS = (N_SUMS_WITHOUT_NOISE, N_SUMS)
DERIVATIVE_GAIN = 24            # the five-point rule on the frame pair is 24 x the derivative
TEMPLATE_FRAC_BITS = 17         # T = F / 24 in Q0.17
_BLUR_SHIFT = 8                 # [1 4 6 4 1] twice: 256
#: the products are taken on every second row (the odd rows 3 .. 237): the blur correlates neighbouring
#: rows, so the estimate is as good (measured: docs/results.md), and the multipliers per pixel halve
FIRST_SAMPLED_ROW = 3
#: the first moments the FPGA sums beside the products, sum G_x, G_y, G_z and L_t, to centre them
#: (the brightness term, `centred_fixed`); they do not travel
N_MOMENTS = 4
#: per sum of SUM_NAMES[:10], the two first moments (G_x, G_y, G_z, L_t) whose product it centres by
_CENTRING = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2), (0, 3), (1, 3), (2, 3), (3, 3))
_TEMPLATE_EPS_DEG = 1e-3

#: the translation sums (docs/conventions.md section 13.3): with one inverse depth for the whole
#: view, translation adds H . tau to the constraint, L_t + G . w + H . tau = 0, where
#: H_j = grad L . S_j, S_j the image motion of a point when the camera moves along its axis j by
#: one degree's worth of its depth (tau = v / Z in deg/frame, like w). The joint least squares
#: needs H H^T (h), G H^T (c_ij = sum G_i H_j) and H L_t (d), all about their means: 18 sums, sent
#: six a frame in TRANSLATION_GROUPS groups (the group of a frame is its seq mod 3; ICD CAN k = 10, 11)
TRANSLATION_SUM_NAMES = ("h_xx", "h_yy", "h_zz", "h_xy", "h_xz", "h_yz",
                         "c_xx", "c_xy", "c_xz", "c_yx", "c_yy", "c_yz",
                         "c_zx", "c_zy", "c_zz", "d_x", "d_y", "d_z")
N_TRANSLATION_SUMS = len(TRANSLATION_SUM_NAMES)
TRANSLATION_GROUPS = 3
GROUP_SIZE = N_TRANSLATION_SUMS // TRANSLATION_GROUPS
#: per translation sum, its two factors among the features (G_x, G_y, G_z, H_x, H_y, H_z, L_t)
_TRANSLATION_PAIRS = ((3, 3), (4, 4), (5, 5), (3, 4), (3, 5), (4, 5), (0, 3), (0, 4), (0, 5), (1, 3), (1, 4), (1, 5),
                      (2, 3), (2, 4), (2, 5), (3, 6), (4, 6), (5, 6))
#: per feature, its first moment's place in the accumulators (after the products and the noise sum)
_FEATURE_MOMENT = (0, 1, 2, 4, 5, 6, 3)
N_FEATURES = 7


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
def translation_flow() -> np.ndarray:
    """S: (3, 2, 240, 240) float64, the image motion (du, dv) in pixels of a world point at depth Z
    when the camera moves along its X, Y, Z axis by Z x pi / 180 (one degree of v / Z), by central
    differences of the lens model. Read-only."""
    rays = pixel_rays()
    flow = np.empty((3, 2, IMAGE_SIZE, IMAGE_SIZE))
    eps = 1e-5
    for j in range(3):
        e = np.zeros(3)
        e[j] = eps
        ahead, behind = rays - e, rays + e            # the camera moved by +eps sees d at d - eps e_j
        ahead /= np.linalg.norm(ahead, axis=-1, keepdims=True)
        behind /= np.linalg.norm(behind, axis=-1, keepdims=True)
        flow[j] = np.moveaxis((ray_to_pixel(ahead) - ray_to_pixel(behind)) / (2 * eps) * (np.pi / 180.0), -1, 0)
    flow.setflags(write=False)
    return flow


@lru_cache(maxsize=1)
def gradient_mask() -> np.ndarray:
    """True for the pixels whose products enter the sums (r <= GRADIENT_RADIUS), (240, 240) bool."""
    r, _ = pixel_polar()
    mask = r <= GRADIENT_RADIUS
    mask.setflags(write=False)
    return mask


@lru_cache(maxsize=1)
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


def template_q(translation: bool = False) -> np.ndarray:
    """T = F / 24 in Q0.17 (18-bit signed), int64 (3, 2, 240, 240); with `translation`, the
    translation's templates S / 24 alike."""
    t = np.round((translation_flow() if translation else rotation_flow()) / DERIVATIVE_GAIN
                 * (1 << TEMPLATE_FRAC_BITS))
    assert np.abs(t).max() < 1 << TEMPLATE_FRAC_BITS
    return t.astype(np.int64)


# --- float ------------------------------------------------------------------------------------------

@njit(cache=True, nogil=True, fastmath=True, inline="always")
def _hrow(xr, hr, cols):
    """One row of the horizontal [1 4 6 4 1] pass (zero beyond the ends), float32."""
    one, two, three, four = np.uint64(1), np.uint64(2), np.uint64(3), np.uint64(4)
    c4, c6 = np.float32(4), np.float32(6)
    for u in range(np.uint64(cols - 4)):
        hr[u + two] = ((np.float32(xr[u]) + np.float32(xr[u + four]))
                       + c4 * (np.float32(xr[u + one]) + np.float32(xr[u + three])) + c6 * np.float32(xr[u + two]))
    x0, x1, x2, x3 = np.float32(xr[0]), np.float32(xr[1]), np.float32(xr[2]), np.float32(xr[3])
    hr[0] = c6 * x0 + c4 * x1 + x2
    hr[1] = c4 * x0 + c6 * x1 + c4 * x2 + x3
    y0, y1, y2, y3 = np.float32(xr[cols - 1]), np.float32(xr[cols - 2]), np.float32(xr[cols - 3]), np.float32(xr[cols - 4])
    hr[cols - 1] = c6 * y0 + c4 * y1 + y2
    hr[cols - 2] = c4 * y0 + c6 * y1 + c4 * y2 + y3


@njit(cache=True, nogil=True, fastmath=True, inline="always")
def _translation_row(a, up2, up1, dn1, dn2, nw, pv, tmpl, ttmpl, j, u0, u1, out):
    """One sampled row's translation part in float arithmetic, added to out[0:21]: the first
    moments of H_x, H_y, H_z, then the eighteen products of _TRANSLATION_PAIRS, float64. D and G
    are made again (cheaper than keeping them between the passes). Fixed point takes them in the
    row's one pass (`_frame`)."""
    one, two, eight = np.uint64(1), np.uint64(2), np.float32(8)
    sux, svx, suy, svy, suz, svz = ttmpl[0, j], ttmpl[1, j], ttmpl[2, j], ttmpl[3, j], ttmpl[4, j], ttmpl[5, j]
    tux, tvx, tuy, tvy, tuz, tvz = tmpl[0, j], tmpl[1, j], tmpl[2, j], tmpl[3, j], tmpl[4, j], tmpl[5, j]
    n0 = n1 = n2 = k0 = k1 = k2 = k3 = k4 = k5 = np.float32(0)
    e0 = e1 = e2 = e3 = e4 = e5 = e6 = e7 = e8 = f0 = f1 = f2 = np.float32(0)
    for u in range(u0, u1):
        du = (a[u - two] - a[u + two]) + eight * (a[u + one] - a[u - one])
        dv = (up2[u] - dn2[u]) + eight * (dn1[u] - up1[u])
        lt = nw[u] - pv[u]
        gx = du * np.float32(tux[u]) + dv * np.float32(tvx[u])
        gy = du * np.float32(tuy[u]) + dv * np.float32(tvy[u])
        gz = du * np.float32(tuz[u]) + dv * np.float32(tvz[u])
        hx = du * np.float32(sux[u]) + dv * np.float32(svx[u])
        hy = du * np.float32(suy[u]) + dv * np.float32(svy[u])
        hz = du * np.float32(suz[u]) + dv * np.float32(svz[u])
        n0 += hx
        n1 += hy
        n2 += hz
        k0 += hx * hx
        k1 += hy * hy
        k2 += hz * hz
        k3 += hx * hy
        k4 += hx * hz
        k5 += hy * hz
        e0 += gx * hx
        e1 += gx * hy
        e2 += gx * hz
        e3 += gy * hx
        e4 += gy * hy
        e5 += gy * hz
        e6 += gz * hx
        e7 += gz * hy
        e8 += gz * hz
        f0 += hx * lt
        f1 += hy * lt
        f2 += hz * lt
    m0, m1, m2, h0, h1, h2 = np.float64(n0), np.float64(n1), np.float64(n2), np.float64(k0), np.float64(k1), np.float64(k2)
    h3, h4, h5, c0, c1, c2 = np.float64(k3), np.float64(k4), np.float64(k5), np.float64(e0), np.float64(e1), np.float64(e2)
    c3, c4, c5, c6, c7, c8 = np.float64(e3), np.float64(e4), np.float64(e5), np.float64(e6), np.float64(e7), np.float64(e8)
    d0, d1, d2 = np.float64(f0), np.float64(f1), np.float64(f2)
    _add_translation(out, m0, m1, m2, h0, h1, h2, h3, h4, h5, c0, c1, c2, c3, c4, c5, c6, c7, c8, d0, d1, d2)


@njit(cache=True, nogil=True, inline="always")
def _add_translation(out, m0, m1, m2, h0, h1, h2, h3, h4, h5, c0, c1, c2, c3, c4, c5, c6, c7, c8, d0, d1, d2):
    """Adds one row's translation moments and products to out[0:21] (`_translation_row`'s order)."""
    out[0] += m0
    out[1] += m1
    out[2] += m2
    out[3] += h0
    out[4] += h1
    out[5] += h2
    out[6] += h3
    out[7] += h4
    out[8] += h5
    out[9] += c0
    out[10] += c1
    out[11] += c2
    out[12] += c3
    out[13] += c4
    out[14] += c5
    out[15] += c6
    out[16] += c7
    out[17] += c8
    out[18] += d0
    out[19] += d1
    out[20] += d2


@njit(cache=True, nogil=True, fastmath=True)
def _frame(x, level, inv_step, noise, prev, now, hring, pring, tmpl, ttmpl, spans, fixed, do_sums, q_min, q_max, out):
    """Blur, frame pair and sums in one pass down the image, a few rows in cache at a time:
    iteration v makes the horizontal pass of row v, the vertical pass (now) and the pair
    (now + prev) of row v - 2, and the products of row v - 4 when it is a sampled row, with the
    noise table's entries of that row's pixels (`level`: the high-pass's mean of L per pixel, the
    table's index floor(level * inv_step), at most NOISE_TABLE_SIZE - 1; `noise`, its entries).

    The translation's features H (templates `ttmpl`), their first moments and the eighteen
    translation products follow in a second pass over the row in float (`_translation_row`); in
    fixed point, where every sum is exact whatever its order, they and the noise table's entries
    are taken in the row's one pass.

    float32 holds the fixed-point blur and pair exactly (256 |x| < 2^24: GradientSums checks the
    table) and D (< 2^24); G and its products are float64 (G < 2^17, products < 2^34, sums < 2^51),
    so every fixed-point step is exact integer arithmetic and `>> n` is floor(v / 2^n)."""
    rows, cols = x.shape
    one, two = np.uint64(1), np.uint64(2)
    c4, c6, inv256, half256, eight = np.float32(4), np.float32(6), np.float32(1 / 256), np.float32(128), np.float32(8)
    half_t = np.float64(1 << (TEMPLATE_FRAC_BITS - 1))
    inv_t = np.float64(1.0 / (1 << TEMPLATE_FRAC_BITS))
    lo32, hi32 = np.float32(q_min), np.float32(q_max)
    n = np.uint64(cols)
    hring[:] = 0.0
    for k in range(out.shape[0]):
        out[k] = 0.0
    for v in range(rows + 4):
        if v < rows:
            _hrow(x[v], hring[v % 5], cols)
        else:
            hring[v % 5] = 0.0
        r = v - 2
        if 0 <= r < rows:
            h0, h1, h2, h3, h4 = hring[(r + 3) % 5], hring[(r + 4) % 5], hring[r % 5], hring[(r + 1) % 5], hring[(r + 2) % 5]
            o, p, q = now[r], prev[r], pring[r % 5]
            if fixed:
                for u in range(n):
                    o[u] = np.floor((((h0[u] + h4[u]) + c4 * (h1[u] + h3[u]) + c6 * h2[u]) + half256) * inv256)
            else:
                for u in range(n):
                    o[u] = ((h0[u] + h4[u]) + c4 * (h1[u] + h3[u]) + c6 * h2[u]) * inv256
            for u in range(n):
                q[u] = o[u] + p[u]
        s = v - 4
        if not do_sums or s < FIRST_SAMPLED_ROW or s >= rows - 2 or (s - FIRST_SAMPLED_ROW) % 2:
            continue
        u0, u1 = np.uint64(spans[s, 0]), np.uint64(spans[s, 1])   # unsigned: no wraparound test, so it vectorises
        a, up2, up1, dn1, dn2 = pring[s % 5], pring[(s + 3) % 5], pring[(s + 4) % 5], pring[(s + 1) % 5], pring[(s + 2) % 5]
        nw, pv = now[s], prev[s]
        j = (s - FIRST_SAMPLED_ROW) // 2
        tux, tvx, tuy, tvy, tuz, tvz = tmpl[0, j], tmpl[1, j], tmpl[2, j], tmpl[3, j], tmpl[4, j], tmpl[5, j]
        if fixed:
            # every value here is an integer held exactly (module docstring), so the sums do not
            # depend on their order: the translation's features and products, and the noise
            # table's entries (integers in fixed point), join this loop instead of passes of their own
            r0 = r1 = r2 = r3 = r4 = r5 = r6 = r7 = r8 = r9 = np.float64(0)
            t0 = t1 = t2 = t3 = np.float64(0)
            m0 = m1 = m2 = hh0 = hh1 = hh2 = hh3 = hh4 = hh5 = np.float64(0)
            gh0 = gh1 = gh2 = gh3 = gh4 = gh5 = gh6 = gh7 = gh8 = d0 = d1 = d2 = np.float64(0)
            r10 = np.float64(0)
            sux, svx, suy, svy, suz, svz = ttmpl[0, j], ttmpl[1, j], ttmpl[2, j], ttmpl[3, j], ttmpl[4, j], ttmpl[5, j]
            lv = level[s]
            for u in range(u0, u1):
                du = min(max((a[u - two] - a[u + two]) + eight * (a[u + one] - a[u - one]), lo32), hi32)
                dv = min(max((up2[u] - dn2[u]) + eight * (dn1[u] - up1[u]), lo32), hi32)
                lt = np.float64(nw[u] - pv[u])
                du64, dv64 = np.float64(du), np.float64(dv)
                gx = min(max(np.floor((du64 * np.float64(tux[u]) + dv64 * np.float64(tvx[u]) + half_t) * inv_t), q_min), q_max)
                gy = min(max(np.floor((du64 * np.float64(tuy[u]) + dv64 * np.float64(tvy[u]) + half_t) * inv_t), q_min), q_max)
                gz = min(max(np.floor((du64 * np.float64(tuz[u]) + dv64 * np.float64(tvz[u]) + half_t) * inv_t), q_min), q_max)
                hx = min(max(np.floor((du64 * np.float64(sux[u]) + dv64 * np.float64(svx[u]) + half_t) * inv_t), q_min), q_max)
                hy = min(max(np.floor((du64 * np.float64(suy[u]) + dv64 * np.float64(svy[u]) + half_t) * inv_t), q_min), q_max)
                hz = min(max(np.floor((du64 * np.float64(suz[u]) + dv64 * np.float64(svz[u]) + half_t) * inv_t), q_min), q_max)
                m0 += hx
                m1 += hy
                m2 += hz
                hh0 += hx * hx
                hh1 += hy * hy
                hh2 += hz * hz
                hh3 += hx * hy
                hh4 += hx * hz
                hh5 += hy * hz
                gh0 += gx * hx
                gh1 += gx * hy
                gh2 += gx * hz
                gh3 += gy * hx
                gh4 += gy * hy
                gh5 += gy * hz
                gh6 += gz * hx
                gh7 += gz * hy
                gh8 += gz * hz
                d0 += hx * lt
                d1 += hy * lt
                d2 += hz * lt
                r10 += noise[min(np.int64(np.floor(np.float64(lv[u]) * inv_step)), NOISE_TABLE_SIZE - 1)]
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
                t0 += gx
                t1 += gy
                t2 += gz
                t3 += lt
        else:
            s0 = s1 = s2 = s3 = s4 = s5 = s6 = s7 = s8 = s9 = np.float32(0)
            q0 = q1 = q2 = q3 = np.float32(0)
            for u in range(u0, u1):
                du = (a[u - two] - a[u + two]) + eight * (a[u + one] - a[u - one])
                dv = (up2[u] - dn2[u]) + eight * (dn1[u] - up1[u])
                lt = nw[u] - pv[u]
                gx = du * np.float32(tux[u]) + dv * np.float32(tvx[u])        # x 2^17, scaled at the end
                gy = du * np.float32(tuy[u]) + dv * np.float32(tvy[u])
                gz = du * np.float32(tuz[u]) + dv * np.float32(tvz[u])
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
                q0 += gx
                q1 += gy
                q2 += gz
                q3 += lt
            t0, t1, t2, t3 = np.float64(q0), np.float64(q1), np.float64(q2), np.float64(q3)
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
        out[11] += t0
        out[12] += t1
        out[13] += t2
        out[14] += t3
        if fixed:
            _add_translation(out[N_SUMS + N_MOMENTS:], m0, m1, m2, hh0, hh1, hh2, hh3, hh4, hh5, gh0, gh1, gh2, gh3, gh4, gh5, gh6,
                             gh7, gh8, d0, d1, d2)
            out[10] += r10
            continue
        _translation_row(a, up2, up1, dn1, dn2, nw, pv, tmpl, ttmpl, j, u0, u1, out[N_SUMS + N_MOMENTS:])
        lv = level[s]
        r10 = np.float64(0)
        for u in range(u0, u1):
            r10 += noise[min(np.int64(np.floor(np.float64(lv[u]) * inv_step)), NOISE_TABLE_SIZE - 1)]
        out[10] += r10


def centred_fixed(acc) -> np.ndarray:
    """The brightness term, in the FPGA's integers: acc holds the ten products' accumulators (Q20.14),
    the noise sum's, then the first moments (Q10.7); each product sum P_ab loses
    round(S_a S_b / n) (half up, exact integer division, n = sampled_pixels()), which makes it the
    sum about the means: the least squares of L_t + G . w + c = 0 with a brightness change c per
    frame that the fit takes out. Returns the N_SUMS sums / 2^14, float64."""
    n = sampled_pixels()
    first = [int(v) for v in acc[N_SUMS:N_SUMS + N_MOMENTS]]
    out = np.empty(N_SUMS)
    for k, (a, b) in enumerate(_CENTRING):
        out[k] = int(acc[k]) - (2 * first[a] * first[b] + n) // (2 * n)
    out[NOISE_SUM] = acc[NOISE_SUM]
    return out / (1 << (2 * fx.FRAC_BITS))


def centred_float(sums: np.ndarray, moments: np.ndarray) -> np.ndarray:
    """`centred_fixed` in floating point: sums (N_SUMS, real units) less S_a S_b / n."""
    n = float(sampled_pixels())
    m = [float(v) for v in moments] if not isinstance(moments, np.ndarray) else moments.astype(np.float64).tolist()
    out = [float(v) for v in sums] if not isinstance(sums, np.ndarray) else sums.astype(np.float64).tolist()
    for k, (a, b) in enumerate(_CENTRING):         # Python floats: numpy's float64 operations, one by one
        out[k] -= m[a] * m[b] / n
    return np.array(out)


def centred_translation_fixed(products, moments) -> np.ndarray:
    """The eighteen translation sums about their means, in the FPGA's integers as `centred_fixed`:
    products (their accumulators, Q20.14), moments (the seven features' first moments in
    _FEATURE_MOMENT order, Q10.7). Returns them / 2^14, float64."""
    n = sampled_pixels()
    first = [int(v) for v in moments]
    out = np.empty(N_TRANSLATION_SUMS)
    for k, (a, b) in enumerate(_TRANSLATION_PAIRS):
        sa, sb = first[_FEATURE_MOMENT[a]], first[_FEATURE_MOMENT[b]]
        out[k] = int(products[k]) - (2 * sa * sb + n) // (2 * n)
    return out / (1 << (2 * fx.FRAC_BITS))


def centred_translation_float(products: np.ndarray, moments: np.ndarray) -> np.ndarray:
    """`centred_translation_fixed` in floating point (real units)."""
    n = float(sampled_pixels())
    m = [float(v) for v in moments] if not isinstance(moments, np.ndarray) else moments.astype(np.float64).tolist()
    out = np.asarray(products, np.float64).tolist()
    for k, (a, b) in enumerate(_TRANSLATION_PAIRS):
        out[k] -= m[_FEATURE_MOMENT[a]] * m[_FEATURE_MOMENT[b]] / n
    return np.array(out)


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
        # only the sampled rows' coefficients, (6, rows, 240): u and v of X, Y, Z, as the Q0.17
        # integers of the ROM (|T| < 2^14: int16, a third of the cache float32 would take); float
        # arithmetic uses them too and scales its sums by 2^-17 per G at the end
        self._tmpl, self._ttmpl = (np.ascontiguousarray(
            template_q(t).reshape(6, IMAGE_SIZE, IMAGE_SIZE)[:, FIRST_SAMPLED_ROW:IMAGE_SIZE - 2:2].astype(np.int16))
            for t in (False, True))

        shape = (IMAGE_SIZE, IMAGE_SIZE)
        self._now = np.zeros(shape, np.float32)
        self._prev = np.zeros(shape, np.float32)
        self._hring = np.zeros((5, IMAGE_SIZE), np.float32)
        self._pring = np.zeros((5, IMAGE_SIZE), np.float32)
        # the eleven sums, the first moments (G, L_t, then H: for the centring), the group's six
        self._acc = np.zeros(N_SUMS + N_FEATURES + N_TRANSLATION_SUMS, np.float64)
        self._no_level: np.ndarray | None = None     # made when a frame comes without a level (not the pipeline's)
        self._inv_step = noise_index_scale(fixed)
        self._no_noise = np.zeros(NOISE_TABLE_SIZE, np.float64)
        # float: G = D T 2^-17, so M carries two of the factors, b one, e and the noise none (fixed
        # point scales its integers in `centred_fixed`)
        g = 2.0 ** -TEMPLATE_FRAC_BITS
        self._scale = np.array([g * g] * 6 + [g] * 3 + [1.0, 1.0])
        self._translation_scale = np.array([g ** sum(f < 6 for f in pair) for pair in _TRANSLATION_PAIRS])
        self._feature_scale = np.array([g] * 3 + [1.0] + [g] * 3)      # the moments, _FEATURE_MOMENT order
        # the last TRANSLATION_GROUPS frame pairs' translation sums: each group goes out as their total
        self._ring = np.zeros((TRANSLATION_GROUPS, N_TRANSLATION_SUMS))
        self._pairs = 0                 # frame pairs since the start (or the reset)
        self._count = 0
        #: this frame's translation sums as the FPGA sends them: (group, its six sums over the last
        #: three frame pairs), the group the frame's count mod TRANSLATION_GROUPS; None until three
        #: frame pairs have been summed
        self.translation: tuple[int, np.ndarray] | None = None
        self._primed = False

    def reset(self) -> None:
        self._primed = False
        self._pairs = 0

    def step(self, log_image: np.ndarray, level: np.ndarray | None = None, noise: np.ndarray | None = None) -> np.ndarray:
        """This frame's sums. level: the high-pass's mean of L per pixel (float32 L, or the Q10.15
        state in fixed point), and noise: the noise table (`noise_table`), for the noise sum;
        without them it is 0 (not known)."""
        self._now, self._prev = self._prev, self._now
        primed = self._primed
        if level is None or noise is None:
            if self._no_level is None:
                self._no_level = np.zeros((IMAGE_SIZE, IMAGE_SIZE), np.float64 if self.fixed else np.float32)
            level, noise = self._no_level, self._no_noise
        group = self._count % TRANSLATION_GROUPS
        self._count += 1
        _frame(log_image, level, self._inv_step, noise, self._prev, self._now, self._hring, self._pring, self._tmpl,
               self._ttmpl, self._spans, self.fixed, primed, float(fx.Q_MIN), float(fx.Q_MAX), self._acc)
        self._primed = True
        self.translation = None
        if not primed:
            return np.zeros(N_SUMS)
        acc, first = self._acc, N_SUMS + N_FEATURES
        if self.fixed:
            sums = centred_fixed(acc)
            self._ring[group] = centred_translation_fixed(acc[first:], acc[N_SUMS:first])
        else:
            moments = acc[N_SUMS:first] * self._feature_scale
            sums = centred_float(acc[:N_SUMS] * self._scale, moments[:N_MOMENTS])
            self._ring[group] = centred_translation_float(acc[first:] * self._translation_scale, moments)
        self._pairs += 1
        if self._pairs >= TRANSLATION_GROUPS:
            self.translation = (group, self._ring[:, group * GROUP_SIZE:(group + 1) * GROUP_SIZE].sum(axis=0))
        return sums


def _reference_features(log_prev: np.ndarray, log_now: np.ndarray, fixed: bool):
    """The features of one frame pair, written the obvious way: (G (3, 240, 240), H (3, 240, 240),
    L_t, the sampled pixels' mask)."""
    def blur(x):
        k = np.array([1, 4, 6, 4, 1], np.int64 if fixed else np.float64)
        p = np.pad(x.astype(np.int64 if fixed else np.float64), 2)
        h = sum(k[i] * p[:, i:i + IMAGE_SIZE] for i in range(5))
        s = sum(k[i] * h[i:i + IMAGE_SIZE, :] for i in range(5))
        return (s + (1 << (_BLUR_SHIFT - 1))) >> _BLUR_SHIFT if fixed else s / (1 << _BLUR_SHIFT)

    now, prev = blur(log_now), blur(log_prev)
    a = np.pad(now + prev, 2)
    c = slice(2, 2 + IMAGE_SIZE)
    du = (a[c, 0:IMAGE_SIZE] - a[c, 4:4 + IMAGE_SIZE]) + 8 * (a[c, 3:3 + IMAGE_SIZE] - a[c, 1:1 + IMAGE_SIZE])
    dv = (a[0:IMAGE_SIZE, c] - a[4:4 + IMAGE_SIZE, c]) + 8 * (a[3:3 + IMAGE_SIZE, c] - a[1:1 + IMAGE_SIZE, c])
    lt = now - prev
    if fixed:
        du, dv = np.clip(du, fx.Q_MIN, fx.Q_MAX), np.clip(dv, fx.Q_MIN, fx.Q_MAX)

    def project(t):
        if fixed:
            return np.clip((du * t[:, 0] + dv * t[:, 1] + (1 << (TEMPLATE_FRAC_BITS - 1))) >> TEMPLATE_FRAC_BITS,
                           fx.Q_MIN, fx.Q_MAX)
        t = t * 2.0 ** -TEMPLATE_FRAC_BITS          # both arithmetics use the ROM's coefficients
        return du * t[:, 0] + dv * t[:, 1]
    rows = np.zeros(IMAGE_SIZE, bool)
    rows[FIRST_SAMPLED_ROW:IMAGE_SIZE - 2:2] = True
    return project(template_q()), project(template_q(True)), lt, gradient_mask() & rows[:, None]


def reference_sums(log_prev: np.ndarray, log_now: np.ndarray, arithmetic: str = "float",
                   level: np.ndarray | None = None, noise: np.ndarray | None = None) -> np.ndarray:
    """The sums of one frame pair written the obvious way with whole-array numpy: the
    specification the kernels above are checked against (bit for bit in fixed point, where every
    step is int64 integer arithmetic with `>>` for the roundings) and the benchmark's baseline.
    level, noise: the high-pass's mean of L at the later frame and the noise table (the noise sum
    is 0 without them)."""
    fixed = arithmetic == "fixed"
    g, _, lt, take = _reference_features(log_prev, log_now, fixed)
    gx, gy, gz, lt = g[0][take], g[1][take], g[2][take], lt[take]
    if level is None or noise is None:
        variance = np.zeros(1, np.int64 if fixed else np.float64)
    else:
        if fixed:        # the Q10.15 state's top bits: floor(state / 2^(8 + 6))
            index = np.asarray(level).astype(np.int64) >> (fx.STATE_GUARD_BITS + NOISE_STEP_BITS)
        else:
            index = np.floor(np.asarray(level, np.float64) / NOISE_STEP_L).astype(np.int64)
        variance = np.asarray(noise)[np.minimum(index, NOISE_TABLE_SIZE - 1)][take]
        variance = variance.astype(np.int64) if fixed else variance
    pairs = (gx * gx, gy * gy, gz * gz, gx * gy, gx * gz, gy * gz, gx * lt, gy * lt, gz * lt, lt * lt, variance)
    moments = (gx, gy, gz, lt)
    if fixed:
        return centred_fixed([int(p.sum()) for p in pairs] + [int(m.sum()) for m in moments])
    return centred_float(np.array([float(p.sum()) for p in pairs]), np.array([float(m.sum()) for m in moments]))


def reference_translation_sums(log_prev: np.ndarray, log_now: np.ndarray, arithmetic: str = "float") -> np.ndarray:
    """The eighteen translation sums (TRANSLATION_SUM_NAMES) of one frame pair, the obvious way: the
    specification of the kernel's (bit for bit in fixed point). The FPGA sends each group as the
    total of the last TRANSLATION_GROUPS frame pairs' (`GradientSums.translation`)."""
    fixed = arithmetic == "fixed"
    g, h, lt, take = _reference_features(log_prev, log_now, fixed)
    features = [g[0][take], g[1][take], g[2][take], h[0][take], h[1][take], h[2][take], lt[take]]
    moments = [0] * N_FEATURES
    for f, m in zip(features, _FEATURE_MOMENT):
        moments[m] = int(f.sum()) if fixed else float(f.sum())
    products = [features[a] * features[b] for a, b in _TRANSLATION_PAIRS]
    if fixed:
        return centred_translation_fixed([int(p.sum()) for p in products], moments)
    return centred_translation_float(np.array([float(p.sum()) for p in products]), np.array(moments))


# --- the camera's noise ------------------------------------------------------------------------------

_W1 = np.array([1.0, 4.0, 6.0, 4.0, 1.0]) / 16.0       # the blur, one direction
_D5 = np.array([-1.0, 8.0, 0.0, -8.0, 1.0])              # the five-point rule, 24 x the derivative
#: white noise of variance s^2 in L leaves s^2 x BLUR_NOISE_GAIN in the blurred B, (70/256)^2
BLUR_NOISE_GAIN = float(np.sum(_W1 ** 2) ** 2)
#: ... and s^2 x DERIVATIVE_NOISE_GAIN in D of one blurred frame (the pair A doubles it)
DERIVATIVE_NOISE_GAIN = float(np.sum(np.convolve(_D5, _W1) ** 2) * np.sum(_W1 ** 2))


def _normal_cdf(x: np.ndarray) -> np.ndarray:
    """Phi(x) to 1.5e-7 (Abramowitz and Stegun 7.1.26), vectorised."""
    z = np.abs(x) / np.sqrt(2.0)
    t = 1.0 / (1.0 + 0.3275911 * z)
    erf = 1.0 - t * (0.254829592 + t * (-0.284496736 + t * (1.421413741 + t * (-1.453152027 + t * 1.061405429)))) \
        * np.exp(-z * z)
    return 0.5 * (1.0 + np.sign(x) * erf)


#: the noise table's index: the pixel's mean log value (the high-pass's low-pass state, a denoised
#: level) in steps of 0.5 (64 raw Q10.7: the state's top bits), 178 entries at LOG_SCALE 16
NOISE_STEP_BITS = 6
NOISE_STEP_L = (1 << NOISE_STEP_BITS) / fx.ONE
NOISE_TABLE_SIZE = 256


def noise_index_scale(fixed: bool) -> float:
    """The factor that turns the high-pass's state into the noise table's index (before floor)."""
    return 1.0 / (1 << (fx.STATE_GUARD_BITS + NOISE_STEP_BITS)) if fixed else 1.0 / NOISE_STEP_L


def noise_table(lut: np.ndarray, sigma_dn, fixed: bool = False) -> np.ndarray:
    """The noise table the ARM writes into the FPGA, float64 (256,): entry i is the temporal
    variance of L = lut[clip(rint(mu + n), 0, 255)], n ~ N(0, sigma_dn(mu)) (the camera's noise at
    the mean pixel mu and the current gain, DN), for the mu whose mean L is the middle of step i
    (NOISE_STEP_L). The index is the pixel's mean L, not its noisy value: in the dark the log
    table's slope makes a noisy pixel's variance (taken at its own value) several times the
    variance at its mean. In fixed point lut holds Q10.7 raw integers and the entries are rounded
    to integers (Q20.14, the units of the products' sums)."""
    lut = np.asarray(lut, np.float64)
    mu = np.arange(0.0, 255.0 + 1e-9, 0.25)
    sigma = np.broadcast_to(np.asarray(sigma_dn(mu), np.float64), mu.shape)
    reach = int(np.ceil(6.0 * max(float(sigma.max()), 0.0))) + 1
    k = np.arange(-reach, reach + 1, dtype=np.float64)
    centre = np.rint(mu)[:, None] + k                         # the pixel values around each mean
    s = np.maximum(sigma, 1e-9)[:, None]
    prob = _normal_cdf((centre + 0.5 - mu[:, None]) / s) - _normal_cdf((centre - 0.5 - mu[:, None]) / s)
    prob /= prob.sum(axis=1, keepdims=True)
    values = lut[np.clip(centre, 0, 255).astype(np.int64)]
    mean = (prob * values).sum(axis=1)
    variance = (prob * (values - mean[:, None]) ** 2).sum(axis=1)
    variance[sigma <= 0] = 0.0
    step = NOISE_STEP_L * (fx.ONE if fixed else 1.0)
    middles = (np.arange(NOISE_TABLE_SIZE) + 0.5) * step
    mean = np.maximum.accumulate(mean) + np.arange(mu.size) * 1e-12   # increasing, for interp
    table = np.interp(middles, mean, variance)
    return np.round(table) if fixed else table


@lru_cache(maxsize=1)
def template_gram() -> np.ndarray:
    """Q = sum over the sampled pixels of T_u T_u^T + T_v T_v^T (the ROM's templates, 3x3): white
    noise of variance s^2 in L adds 2 DERIVATIVE_NOISE_GAIN s^2 Q to M. Read-only."""
    rows = np.zeros(IMAGE_SIZE, bool)
    rows[FIRST_SAMPLED_ROW:IMAGE_SIZE - 2:2] = True
    take = gradient_mask() & rows[:, None]
    t = template_q() * 2.0 ** -TEMPLATE_FRAC_BITS
    tu, tv = t[:, 0][:, take], t[:, 1][:, take]             # (3, n)
    q = tu @ tu.T + tv @ tv.T
    q.setflags(write=False)
    return q


@lru_cache(maxsize=1)
def joint_template_gram() -> np.ndarray:
    """`template_gram` of the rotation's and the translation's templates together (6x6: T then S):
    what white noise adds to the joint normal matrix of G and H, per unit of
    2 DERIVATIVE_NOISE_GAIN s^2. Read-only."""
    rows = np.zeros(IMAGE_SIZE, bool)
    rows[FIRST_SAMPLED_ROW:IMAGE_SIZE - 2:2] = True
    take = gradient_mask() & rows[:, None]
    t = np.concatenate([template_q(), template_q(True)]) * 2.0 ** -TEMPLATE_FRAC_BITS
    tu, tv = t[:, 0][:, take], t[:, 1][:, take]             # (6, n)
    q = tu @ tu.T + tv @ tv.T
    q.setflags(write=False)
    return q


def expected_noise(noise_sum: float) -> tuple[np.ndarray, float]:
    """What the camera's noise adds, on average, to the sums of one frame pair whose noise sum is
    noise_sum (sum of sigma_L^2 over the sampled pixels, both frames taken alike): (to M 3x3, to
    e_tt). b gains nothing on average: the pair's sum and difference have uncorrelated noise."""
    mean_variance = noise_sum / sampled_pixels()
    return 2.0 * DERIVATIVE_NOISE_GAIN * mean_variance * template_gram(), 2.0 * BLUR_NOISE_GAIN * noise_sum
