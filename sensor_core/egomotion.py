"""The rotation from the gradient sums (ARM): this project's estimator, beside the paper's.

The FPGA sends, per camera and frame, the eleven sums of `gradient.SUM_NAMES`: the normal matrix
M = sum G G^T (3x3, symmetric), b = sum G L_t and e = sum L_t^2, all about their means (a
brightness change per frame taken out), and the noise sum. The ARM first takes out of M and e what
the camera's noise adds to them on average (`denoised`, errors in variables; a frame whose texture
does not stand out of the noise is "too little texture"). The ARM low-passes them (time
constant `tau_sums`: a least-squares fit over the last few frames, as the EMD's low-pass integrates
over 45 ms) and solves

    w = -M^-1 b                          deg/frame about the camera's X, Y, Z axes,

then w x fps x rate_gain is the rotation in deg/s. Contrast scales M and b alike and cancels.

Axis and rate: the rotation's equatorial part (X, Y) names the axis azimuth atan2(w_y, w_x), folded
into (-90, 90] deg with the rate's sign (right-hand rule about the axis), as the paper's estimator
reports them; w_z, the yaw the VS cells cannot see, is estimated too (`omega_dps`).

Validity:
- too little motion or texture: the equatorial rate is below `min_snr` times its own standard
  error. The error comes from the fit's residual r = e + b.w (the energy of L_t the rotation does
  not explain, per sampled pixel r / n, with the noise's share put back: the noise is what scatters
  w), as s^2 M^-1 for a least-squares fit, reduced by the low-pass. A static camera, a textureless
  scene or a dark one fail it.
- beyond range: the linear model holds while a frame moves the image by less than the blur's
  width; faster, the estimate first overshoots, then falls (temporal aliasing). The share of L_t
  the fit leaves unexplained, rho = r / e, says so: it is small for a fast rotation the model
  follows, large once it no longer does. rho is judged where it means something: with the reading
  at or above `residual_check_dps`, or, with a noise sum, wherever the temporal energy is
  SIGNAL_OVER_NOISE times the noise's share of e_tt or more; there rho at or above `max_residual`
  flags the rate as beyond range (NaN). The second condition catches a rotation so fast that its
  reading has folded back to a slow one (C at 1587 deg/s reads ~50 deg/s); without a noise sum,
  below residual_check_dps, rho is dominated by camera noise and is not judged.
- translation dominant: with the FPGA's translation sums (a group of six a frame,
  `GradientEstimator.update_translation`), the joint fit of rotation and translation with one
  inverse depth (`joint_system`) gives the camera's v / D (`GradientEstimate.translation`, rad/s);
  where its equatorial rotation differs from the rotation's own fit by more than the stated accuracy
  (TRANSLATION_DPS + TRANSLATION_FRACTION x rate, beyond TRANSLATION_Z standard errors of the
  difference) the reading is withheld (FLAG_TRANSLATION). docs/conventions.md section 13.3.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import numpy as np

from .calibration import GradientCalibration
from .estimator import (FLAG_AXIS_VALID, FLAG_GAIN_AT_LIMIT, FLAG_RATE_SATURATED, FLAG_RATE_VALID, FLAG_TRANSLATION,
                        REASON_OK, REASON_RATE_SATURATED)
from numpy.linalg import LinAlgError, _umath_linalg

from .gradient import (BLUR_NOISE_GAIN, DERIVATIVE_NOISE_GAIN, GROUP_SIZE, N_SUMS, N_SUMS_WITHOUT_NOISE,
                       N_TRANSLATION_SUMS, NOISE_SUM, SUM_COUNTS, TRANSLATION_GROUPS, expected_noise,
                       joint_template_gram, sampled_pixels, template_gram)

REASON_NO_SIGNAL = "too little motion or texture"
REASON_NO_TEXTURE = "too little texture"
REASON_NO_SUMS = "no gradient sums"
REASON_BEYOND_RANGE = "rate beyond the linear range"
REASON_TRANSLATION = "translation dominant"
#: the translation check: a reading is withheld when the joint fit of rotation and translation (one
#: inverse depth) moves the rotation by more than TRANSLATION_DPS + TRANSLATION_FRACTION x its rate,
#: the rotation's stated accuracy (2 deg/s of phantom rotation, 3 % of rate; 3 % across the axis is
#: 1.7 deg of axis)
TRANSLATION_DPS = 2.0
TRANSLATION_FRACTION = 0.03
#: ... by that much beyond this many standard errors of the difference: the joint fit has three more
#: unknowns, so it scatters more than the rotation alone; the difference of two nested least-squares
#: fits has the covariance s^2 (M'^-1 - M^-1) (M' the rotation's system with the translation solved out)
TRANSLATION_Z = 3.0
#: the time constant over which the ARM low-passes the sums (PipelineConfig.tau_sums)
TAU_SUMS = 0.02
#: the residual is judged at any reading once the temporal energy (noise out) is this many times the
#: camera noise's share of e_tt: a fold-back beyond the linear range has 500-800 times (scene C at
#: 1260-2000 deg/s), a rotation at 100 deg/s 5 (scene A), one at 30 deg/s 0.06-1 (every panorama)
SIGNAL_OVER_NOISE = 20.0
#: the image must hold at least this much gradient energy (M's equatorial trace, noise removed) per
#: unit of what the noise alone adds to it, or the frame has too little texture to be read
TEXTURE_OVER_NOISE = 1.0


@dataclass(frozen=True, slots=True)
class GradientEstimate:
    """One rotation estimate from gradient sums: camera (or body) frame.

    omega_dps: (x, y, z) deg/s, NaN when the fit has no signal; axis_deg, rate_dps: the equatorial
    rotation as the ICD reports it (NaN when not valid); flags as the ICD's; snr: equatorial rate /
    its standard error; residual: rho, the share of the temporal energy the fit leaves unexplained;
    translation: the joint fit's v / D (camera frame, rad/s; NaN without the translation sums, or
    for fused cameras)."""

    omega_dps: tuple[float, float, float]
    axis_deg: float
    rate_dps: float
    flags: int
    reason: str
    snr: float
    residual: float
    translation: tuple[float, float, float] = (math.nan, math.nan, math.nan)


NO_ESTIMATE = GradientEstimate((math.nan,) * 3, math.nan, math.nan, 0, REASON_NO_SUMS, 0.0, math.nan)


def normal_equations(sums) -> tuple[np.ndarray, np.ndarray, float]:
    """(M 3x3, b 3, e) from the first ten sums in SUM_NAMES order."""
    s = np.asarray(sums, dtype=np.float64)
    m = np.array([[s[0], s[3], s[4]], [s[3], s[1], s[5]], [s[4], s[5], s[2]]])
    return m, s[6:9].copy(), float(s[9])


def pack_sums(m: np.ndarray, b: np.ndarray, e: float) -> np.ndarray:
    """The ten sums of (M, b, e), the inverse of normal_equations."""
    return np.array([m[0, 0], m[1, 1], m[2, 2], m[0, 1], m[0, 2], m[1, 2], b[0], b[1], b[2], e])


def rotate_sums(sums, rotation: np.ndarray) -> np.ndarray:
    """The (ten) sums of a camera whose frame is turned by `rotation` (camera to body) into the body
    frame: the camera's w is R^T w_body, so M_body = R M R^T and b_body = R b."""
    m, b, e = normal_equations(sums)
    return pack_sums(rotation @ m @ rotation.T, rotation @ b, e)


def complete_sums(sums) -> np.ndarray:
    """The sums as N_SUMS float64 values: the ten of a sender without the noise sum get it as 0
    (not known), so recordings and senders of either length read alike. ValueError otherwise."""
    s = np.asarray(sums, dtype=np.float64)
    if s.ndim != 1 or s.size not in SUM_COUNTS:
        raise ValueError(f"expected {N_SUMS} (or {N_SUMS_WITHOUT_NOISE}) gradient sums, got shape {s.shape}")
    return s if s.size == N_SUMS else np.append(s, 0.0)


def denoised(sums) -> tuple[np.ndarray, float, float]:
    """(the ten sums with the camera's noise taken out, the noise's share of e_tt, its share of
    M's equatorial trace M_xx + M_yy): errors in variables. The noise inflates M by what it adds
    to the gradients (so the rate reads low in dim light) and e_tt by what it adds to L_t; its
    expectation follows from the noise sum (gradient.expected_noise). Without a noise sum (0) the
    sums are returned as they are."""
    noise = float(sums[NOISE_SUM]) if len(sums) > NOISE_SUM else 0.0
    if not noise > 0.0:
        return np.array(sums[:N_SUMS_WITHOUT_NOISE], dtype=np.float64), 0.0, 0.0
    m, b, e = normal_equations(sums)
    dm, de = expected_noise(noise)
    return pack_sums(m - dm, b, e - de), de, float(dm[0, 0] + dm[1, 1])


@lru_cache(maxsize=1)
def _gram_factors() -> tuple:
    """template_gram's packed entries (xx, yy, zz, xy, xz, yz) as Python floats, and the joint
    gram's translation blocks (h: 3x3 of S, c: 3x3 of T with S) flattened, for `_denoised_floats`
    and `_joint`."""
    q, j = template_gram(), joint_template_gram()
    packed = tuple(float(q[a, b]) for a, b in _PACKED)
    return packed, np.ascontiguousarray(j[3:, 3:]).reshape(-1), np.ascontiguousarray(j[:3, 3:]).reshape(-1)


#: the packed order of a symmetric 3x3 (SUM_NAMES' first six)
_PACKED = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def _denoised_floats(sums) -> tuple[list, float, float]:
    """`denoised` as Python floats: (the ten sums, the noise's share of e_tt, of M's equatorial
    trace), the same numbers (each one the same float64 operations as numpy's elementwise ones)
    without the arrays, whose per-call cost is what the ARM's tiny algebra pays for in Python."""
    s = np.asarray(sums, dtype=np.float64).tolist() if isinstance(sums, np.ndarray) else [float(v) for v in sums]
    noise = float(s[NOISE_SUM]) if len(s) > NOISE_SUM else 0.0
    if not noise > 0.0:
        return s[:N_SUMS_WITHOUT_NOISE], 0.0, 0.0
    (qxx, qyy, qzz, qxy, qxz, qyz), _, _ = _gram_factors()
    f = 2.0 * DERIVATIVE_NOISE_GAIN * (noise / sampled_pixels())      # expected_noise's factor of Q
    dxx, dyy = f * qxx, f * qyy
    clean = [s[0] - dxx, s[1] - dyy, s[2] - f * qzz, s[3] - f * qxy, s[4] - f * qxz, s[5] - f * qyz,
             s[6], s[7], s[8], s[9] - 2.0 * BLUR_NOISE_GAIN * noise]
    return clean, 2.0 * BLUR_NOISE_GAIN * noise, float(dxx + dyy)


def equatorial(omega_x: float, omega_y: float) -> tuple[float, float]:
    """(axis azimuth in (-90, 90] deg, signed rate) of the equatorial rotation (omega_x, omega_y)."""
    axis = math.degrees(math.atan2(omega_y, omega_x))
    rate = math.hypot(omega_x, omega_y)
    if axis > 90.0:
        axis, rate = axis - 180.0, -rate
    elif axis <= -90.0:
        axis, rate = axis + 180.0, -rate
    return axis, rate


def _inverse(sums) -> tuple | None:
    """The inverse of the symmetric M of the sums as (i_xx, i_yy, i_zz, i_xy, i_xz, i_yz), by
    cofactors in Python floats (a numpy 3x3 inverse costs ten times as much); None if singular."""
    a, d, f, b, c, e = sums[0], sums[1], sums[2], sums[3], sums[4], sums[5]
    c00, c11, c22 = d * f - e * e, a * f - c * c, a * d - b * b
    c01, c02, c12 = c * e - b * f, b * e - c * d, b * c - a * e
    det = a * c00 + b * c01 + c * c02
    if not (det > 0.0 and math.isfinite(det)):
        return None
    return c00 / det, c11 / det, c22 / det, c01 / det, c02 / det, c12 / det


def solve(sums, calibration: GradientCalibration, fps: float, noise_scale: float = 1.0,
          pixels: int | None = None, noise_energy: float = 0.0, noise_texture: float = 0.0) -> GradientEstimate:
    """The estimate of one set of (low-passed) sums. noise_scale: how much the low-pass reduces the
    single-frame standard error; pixels: the number of sampled pixels the sums run over (default
    one camera's, `sampled_pixels()`; fused sums of two cameras run over twice as many). Sums with
    a noise sum are `denoised` first; sums already denoised (fused ones) come with the noise's
    share of e_tt and of M's equatorial trace that were taken out, `noise_energy`, `noise_texture`."""
    if len(sums) > NOISE_SUM:
        s, noise_energy, noise_texture = _denoised_floats(sums)
    else:
        s = [float(v) for v in sums]
    return _solve(s, calibration, fps, noise_scale, pixels, noise_energy, noise_texture)


def _solve(s: list, calibration: GradientCalibration, fps: float, noise_scale: float, pixels: int | None,
           noise_energy: float, noise_texture: float) -> GradientEstimate:
    """`solve` of the ten sums s (Python floats) with the noise already taken out."""
    e = s[9]
    if noise_texture > 0.0 and s[0] + s[1] < TEXTURE_OVER_NOISE * noise_texture:
        return GradientEstimate((math.nan,) * 3, math.nan, math.nan, 0, REASON_NO_TEXTURE, 0.0, math.nan)
    inv = _inverse(s) if e > 0.0 and all(map(math.isfinite, s)) else None
    if inv is None:                      # M is positive definite for any textured image
        return GradientEstimate((math.nan,) * 3, math.nan, math.nan, 0, REASON_NO_SIGNAL, 0.0, math.nan)
    i_xx, i_yy, i_zz, i_xy, i_xz, i_yz = inv
    bx, by, bz = s[6], s[7], s[8]
    w = (-(i_xx * bx + i_xy * by + i_xz * bz), -(i_xy * bx + i_yy * by + i_yz * bz),
         -(i_xz * bx + i_yz * by + i_zz * bz))                                  # deg/frame
    residual = max(e + bx * w[0] + by * w[1] + bz * w[2], 0.0)
    rho = residual / e
    n = pixels if pixels is not None else sampled_pixels()
    var = (residual + noise_energy) / n * (i_xx + i_yy) * noise_scale ** 2     # the noise is what scatters w
    k = fps * calibration.rate_gain
    omega = (w[0] * k, w[1] * k, w[2] * k)
    axis, rate = equatorial(omega[0], omega[1])
    se = math.sqrt(var) * k if var > 0 else 0.0
    snr = abs(rate) / se if se > 0 else math.inf
    if snr < calibration.min_snr:
        return GradientEstimate(omega, math.nan, math.nan, 0, REASON_NO_SIGNAL, snr, rho)
    # rho says whether the model holds where the image's change stands out of the noise: at a high
    # reading, or where the temporal energy is far above the noise's (known from the noise sum)
    judged = abs(rate) >= calibration.residual_check_dps or (
        noise_energy > 0.0 and e >= SIGNAL_OVER_NOISE * noise_energy)
    if judged and rho >= calibration.max_residual:
        return GradientEstimate(omega, axis, math.nan, FLAG_AXIS_VALID | FLAG_RATE_SATURATED, REASON_BEYOND_RANGE,
                                snr, rho)
    return GradientEstimate(omega, axis, rate, FLAG_AXIS_VALID | FLAG_RATE_VALID, REASON_OK, snr, rho)


def joint_system(sums, translation) -> tuple[np.ndarray, np.ndarray]:
    """The joint normal equations of rotation and translation, A x = -r with x = (w, tau), 6x6 and
    6, from a camera's (low-passed) sums and its eighteen translation sums
    (gradient.TRANSLATION_SUM_NAMES), with the camera's noise taken out of every block."""
    clean, _, _ = _denoised_floats(sums)
    return _joint(sums, clean, translation)


#: where the joint matrix's entries come from (`_joint`): flat places in the 6x6 of the M block,
#: from the packed clean sums; of the h block and of c (and c transposed) from the translation blocks
_M_PLACES = np.array([0, 1, 2, 6, 7, 8, 12, 13, 14])
_M_FROM = np.array([0, 3, 4, 3, 1, 5, 4, 5, 2])
_H_PLACES = np.array([21, 22, 23, 27, 28, 29, 33, 34, 35])
_H_FROM = np.array([0, 3, 4, 3, 1, 5, 4, 5, 2])
_C_PLACES = np.array([3, 4, 5, 9, 10, 11, 15, 16, 17])
_CT_PLACES = np.array([18, 24, 30, 19, 25, 31, 20, 26, 32])


def _joint(sums, clean: list, translation) -> tuple[np.ndarray, np.ndarray]:
    """`joint_system` of the sums whose denoised ten are `clean` (`_denoised_floats`): the same
    entries as np.block of the blocks (each the same float64 operations), filled in place."""
    t = np.asarray(translation, dtype=np.float64)
    h = t[_H_FROM]
    c = t[6:15]                                      # c[i, j] = sum G_i H_j, row by row
    noise = float(sums[NOISE_SUM]) if len(sums) > NOISE_SUM else 0.0
    if noise > 0.0:
        _, qh, qc = _gram_factors()
        g = 2.0 * DERIVATIVE_NOISE_GAIN * noise / sampled_pixels()
        h, c = h - g * qh, c - g * qc
    a = np.empty((6, 6))
    flat = a.reshape(-1)
    flat[_M_PLACES] = np.array(clean[:6])[_M_FROM]
    flat[_C_PLACES] = c
    flat[_CT_PLACES] = c
    flat[_H_PLACES] = h
    r = np.empty(6)
    r[:3] = clean[6:9]
    r[3:] = t[15:18]
    return a, r


def marginalised(sums, translation) -> tuple[np.ndarray, np.ndarray] | None:
    """The rotation's normal equations with the translation solved out (the Schur complement of
    the joint system): (M' 3x3, b' 3), M' w = -b'; None where the translation block is singular."""
    a, r = joint_system(sums, translation)
    try:
        k = a[:3, 3:] @ np.linalg.inv(a[3:, 3:])
    except LinAlgError:
        return None
    return a[:3, :3] - k @ a[3:, :3], r[:3] - k @ r[3:]


def _difference_error(m: np.ndarray, reduced: np.ndarray, sums, omega_dps, k: float, pixels: int,
                      noise_energy: float, noise_scale: float) -> float:
    """The standard error (deg/s) of the difference between the equatorial rotation alone (normal
    matrix m) and that of the joint fit (`reduced`, the rotation's system with the translation
    solved out), from the residual of the rotation's fit as `solve` takes it (sums: the denoised ten)."""
    b = np.array(sums[6:9], dtype=np.float64)
    e = float(sums[9])
    w = np.asarray(omega_dps) / k
    residual = max(e + float(b @ w), 0.0)
    try:
        d = np.linalg.inv(reduced) - np.linalg.inv(m)
    except LinAlgError:
        return math.inf
    var = (residual + noise_energy) / pixels * max(float(d[0, 0] + d[1, 1]), 0.0) * noise_scale ** 2
    return math.sqrt(var) * k


def _norm(v: np.ndarray) -> float:
    """np.linalg.norm of a vector, as it computes it (sqrt of v . v), without its checks."""
    return math.sqrt(float(v.dot(v)))


def _checked(estimate: GradientEstimate, omega_joint: np.ndarray, translation, se_dps: float) -> GradientEstimate:
    """The estimate withheld ("translation dominant") if the joint fit's equatorial rotation (what the
    reading reports: axis and rate) differs from the estimate's by more than the stated accuracy
    beyond the difference's own scatter (TRANSLATION_Z x se_dps); a reading that is not fully valid
    is left as it is, with the translation beside it (a climb without rotation has too little
    rotation to read, and its v / D all the same). The yaw is not judged: the joint fit's yaw is the part that lateral translation
    and the noise correction disturb most (light x0.1 on scene E: 4-11 deg/s of yaw apart where the
    equatorial parts agree to 2-4)."""
    if estimate.reason != REASON_OK or not all(map(math.isfinite, omega_joint.tolist())):
        return _with_translation(estimate, translation)
    omega = np.array(estimate.omega_dps[:2])              # the reading: the equatorial rotation
    limit = TRANSLATION_DPS + TRANSLATION_FRACTION * _norm(omega) + TRANSLATION_Z * se_dps
    if _norm(omega - omega_joint[:2]) > limit:
        return GradientEstimate(estimate.omega_dps, math.nan, math.nan, FLAG_TRANSLATION, REASON_TRANSLATION,
                                estimate.snr, estimate.residual, translation)
    return _with_translation(estimate, translation)


def _with_translation(e: GradientEstimate, translation) -> GradientEstimate:
    """dataclasses.replace(e, translation=translation), without its cost."""
    return GradientEstimate(e.omega_dps, e.axis_deg, e.rate_dps, e.flags, e.reason, e.snr, e.residual, translation)


def translation_check(estimate: GradientEstimate, sums, translation, calibration: GradientCalibration,
                      fps: float, noise_scale: float = 1.0) -> GradientEstimate:
    """One camera's estimate with the joint fit beside it: its v / D filled in, and the reading
    withheld where translation moves the rotation beyond its accuracy (`_checked`). translation:
    the camera's eighteen low-passed translation sums, or None (not known: the estimate as it is)."""
    if translation is None:
        return estimate
    clean, energy, _ = _denoised_floats(sums)
    return _translation_check(estimate, sums, clean, energy, translation, calibration, fps, noise_scale)


def _translation_check(estimate: GradientEstimate, sums, clean: list, energy: float, translation,
                       calibration: GradientCalibration, fps: float, noise_scale: float) -> GradientEstimate:
    """`translation_check` of sums whose denoised ten and noise energy are known (`_denoised_floats`).

    numpy's solve and inv cost several times their LAPACK work in checks and error-state handling on
    these sizes: their own kernels (numpy.linalg._umath_linalg, what np.linalg.solve and inv call)
    are called directly, under one error state, and give the same numbers. Where any of them comes
    out not finite (a singular system) the check is made again through np.linalg, which raises
    LinAlgError as it always did (`_translation_check_numpy`)."""
    a, r = _joint(sums, clean, translation)
    m = a[:3, :3]
    with np.errstate(all="ignore"):
        x = _umath_linalg.solve1(a, r, signature="dd->d")
        reduced = m - a[:3, 3:] @ _umath_linalg.solve(a[3:, 3:], a[3:, :3], signature="dd->d")
        d = _umath_linalg.inv(reduced, signature="d->d") - _umath_linalg.inv(m, signature="d->d")
    if not all(map(math.isfinite, x.tolist() + d.reshape(-1).tolist() + reduced.reshape(-1).tolist())):
        return _translation_check_numpy(estimate, a, r, clean, energy, calibration, fps, noise_scale)
    x = -x
    k = fps * calibration.rate_gain
    w = np.asarray(estimate.omega_dps) / k
    residual = max(clean[9] + float(np.array(clean[6:9]) @ w), 0.0)
    var = (residual + energy) / sampled_pixels() * max(float(d[0, 0] + d[1, 1]), 0.0) * noise_scale ** 2
    return _checked(estimate, x[:3] * k, tuple(np.radians(x[3:] * k).tolist()), math.sqrt(var) * k)


def _translation_check_numpy(estimate: GradientEstimate, a: np.ndarray, r: np.ndarray, clean: list, energy: float,
                             calibration: GradientCalibration, fps: float, noise_scale: float) -> GradientEstimate:
    """`_translation_check` through np.linalg: where a system is singular."""
    try:
        x = -np.linalg.solve(a, r)
        reduced = a[:3, :3] - a[:3, 3:] @ np.linalg.solve(a[3:, 3:], a[3:, :3])
    except LinAlgError:
        return estimate
    k = fps * calibration.rate_gain
    se = _difference_error(a[:3, :3], reduced, clean, estimate.omega_dps, k, sampled_pixels(), energy, noise_scale)
    return _checked(estimate, x[:3] * k, tuple(np.radians(x[3:] * k).tolist()), se)


def smoothing_alpha(fps: float, tau_s: float) -> float:
    return -math.expm1(-1.0 / (fps * tau_s))


class GradientEstimator:
    """The ARM's gradient stage of one camera: low-passes the sums, solves, flags.

    `estimate(sums)` takes one frame's sums and returns its GradientEstimate; `smoothed` holds the
    low-passed sums (what fusion combines). The first frame's sums (all zero: no frame pair yet)
    leave the state unset."""

    def __init__(self, calibration: GradientCalibration, fps: float, tau_s: float = TAU_SUMS):
        if fps <= 0 or tau_s <= 0:
            raise ValueError(f"GradientEstimator needs fps > 0 and tau_s > 0, got {fps!r}, {tau_s!r}")
        self.calibration = calibration
        self.fps = fps
        self.alpha = smoothing_alpha(fps, tau_s)
        self.smoothed: np.ndarray | None = None
        self._variance = 1.0
        # the translation sums arrive a group a frame: each group is low-passed at its own pace
        self._group_alpha = -math.expm1(TRANSLATION_GROUPS * math.log1p(-self.alpha))
        self._translation = np.zeros(N_TRANSLATION_SUMS)
        self._groups = 0

    @property
    def noise_scale(self) -> float:
        """The low-passed estimate's standard error relative to one frame's: the exponential
        average's variance, from 1 at its first frame down to alpha / (2 - alpha)."""
        return math.sqrt(self._variance)

    def reset(self) -> None:
        self.smoothed = None
        self._variance = 1.0
        self._groups = 0

    @property
    def translation(self) -> np.ndarray | None:
        """The eighteen low-passed translation sums, once every group has come (else None)."""
        return self._translation if self._groups == (1 << TRANSLATION_GROUPS) - 1 else None

    def update_translation(self, translation) -> None:
        """Low-pass one frame's translation group: (group, its GROUP_SIZE sums over the last
        TRANSLATION_GROUPS frame pairs) as the FPGA sends it; their mean per frame pair is what
        joins the other sums. ValueError for a group or a count that the ICD does not have."""
        group, values = translation
        v = np.asarray(values, dtype=np.float64) / TRANSLATION_GROUPS
        if not 0 <= int(group) < TRANSLATION_GROUPS or v.shape != (GROUP_SIZE,):
            raise ValueError(f"a translation group is (0..{TRANSLATION_GROUPS - 1}, {GROUP_SIZE} sums), "
                             f"got ({group!r}, shape {v.shape})")
        part = self._translation[int(group) * GROUP_SIZE:(int(group) + 1) * GROUP_SIZE]
        if self._groups & (1 << int(group)):
            part += self._group_alpha * (v - part)
        else:
            part[:] = v
            self._groups |= 1 << int(group)

    def update(self, sums) -> np.ndarray | None:
        s = complete_sums(sums)
        if s[9] == 0.0 and s[0] == 0.0:
            return self.smoothed                    # no frame pair yet (or a black frame): nothing to add
        if self.smoothed is None:
            self.smoothed = s.copy()
            self._variance = 1.0
        else:
            self.smoothed += self.alpha * (s - self.smoothed)
            self._variance = (1.0 - self.alpha) ** 2 * self._variance + self.alpha ** 2
        return self.smoothed

    def estimate(self, sums, translation=None) -> GradientEstimate:
        """This frame's estimate from its sums and, where the FPGA sends them, its translation
        group (group, six sums): then the joint fit checks the reading (`translation_check`)."""
        smoothed = self.update(sums)
        if translation is not None:
            self.update_translation(translation)
        if smoothed is None:
            return NO_ESTIMATE
        return estimate_of(smoothed, self.translation, self.calibration, self.fps, self.noise_scale)

    def advance(self, sums, translation=None) -> tuple | None:
        """`estimate`'s low-passes without the solve: the state moves on exactly as `estimate` moves
        it, and what the solve would take is returned (a copy: later frames do not change it), so
        that `estimate_later(...)` of it, at any later time, is this frame's `estimate`."""
        smoothed = self.update(sums)
        if translation is not None:
            self.update_translation(translation)
        if smoothed is None:
            return None
        t = self.translation
        return (smoothed.copy(), None if t is None else t.copy(), self.calibration, self.fps, self.noise_scale)


def estimate_later(state: tuple | None) -> GradientEstimate:
    """The estimate of a frame whose state `GradientEstimator.advance` returned."""
    return NO_ESTIMATE if state is None else estimate_of(*state)


def estimate_of(smoothed: np.ndarray, translation: np.ndarray | None, calibration: GradientCalibration, fps: float,
                noise_scale: float) -> GradientEstimate:
    """One camera's estimate of its low-passed sums and translation sums (None: not known yet):
    `solve`, then `translation_check`, with the noise taken out once for both."""
    clean, energy, texture = _denoised_floats(smoothed)
    estimate = _solve(clean, calibration, fps, noise_scale, None, energy, texture)
    if translation is None:
        return estimate
    return _translation_check(estimate, smoothed, clean, energy, translation, calibration, fps, noise_scale)


def fuse_sums(smoothed: Sequence[np.ndarray | None], mounts: Sequence[np.ndarray], calibration: GradientCalibration,
              fps: float, noise_scale: float, gain_at_limit: Sequence[bool] = (),
              translations: Sequence[np.ndarray | None] = ()) -> tuple[GradientEstimate, int]:
    """The body-frame estimate of several cameras' low-passed sums (None: no sums from that camera):
    each camera's normal equations turned into the body frame (`rotate_sums`) and added, one
    least-squares fit over every camera's pixels. With every used camera's translation sums
    (`translations`, GradientEstimator.translation), the reading is checked against the joint fit in
    which each camera keeps its own translation (their rotation systems with it solved out,
    `marginalised`, added in the body frame). Returns (estimate, bit mask of the cameras used)."""
    total, used, count, noise_energy, noise_texture = np.zeros(N_SUMS_WITHOUT_NOISE), 0, 0, 0.0, 0.0
    for camera, (s, mount) in enumerate(zip(smoothed, mounts)):
        if s is None:
            continue
        clean, energy, texture = denoised(s)
        total += rotate_sums(clean, mount)
        noise_energy += energy
        noise_texture += texture
        used |= 1 << camera
        count += 1
    if not used:
        est = NO_ESTIMATE
    else:
        est = solve(total, calibration, fps, noise_scale, pixels=count * sampled_pixels(), noise_energy=noise_energy,
                    noise_texture=noise_texture)
        est = _fused_check(est, total, smoothed, mounts, translations, fps * calibration.rate_gain,
                           count * sampled_pixels(), noise_energy, noise_scale)
    if any(gain_at_limit):
        est = GradientEstimate(est.omega_dps, est.axis_deg, est.rate_dps, est.flags | FLAG_GAIN_AT_LIMIT,
                               est.reason, est.snr, est.residual)
    return est, used if est.flags & FLAG_AXIS_VALID else 0


def _fused_check(est: GradientEstimate, total, smoothed, mounts, translations, k: float, pixels: int,
                 noise_energy: float, noise_scale: float) -> GradientEstimate:
    """`fuse_sums`' translation check: the fused reading (of the body-frame sums `total`) against the
    cameras' joint fits."""
    m, b = np.zeros((3, 3)), np.zeros(3)
    for s, mount, t in zip(smoothed, mounts, list(translations) + [None] * len(smoothed)):
        if s is None:
            continue
        reduced = marginalised(s, t) if t is not None else None
        if reduced is None:
            return est                   # a camera without its translation sums: not checked
        m += mount @ reduced[0] @ mount.T
        b += mount @ reduced[1]
    try:
        omega = -np.linalg.solve(m, b) * k
    except np.linalg.LinAlgError:
        return est
    se = _difference_error(normal_equations(total)[0], m, total, est.omega_dps, k, pixels, noise_energy, noise_scale)
    return _checked(est, omega, est.translation, se)
