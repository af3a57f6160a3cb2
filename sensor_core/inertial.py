"""Visual-inertial comparison: the sensor's rotation estimate against a flight controller's gyro.

The sensor reports an axis azimuth theta_v (deg, in (-90, 90]) and a signed rate omega_v (deg/s)
in the project's sign convention, camera-0 (body) frame (docs/conventions.md sections 1, 4 and 9;
a camera-1 estimate is first turned into the body frame, `fusion.body_rate`). A flight controller
reports the angular velocity (p, q, r) in rad/s, FRD axes (x forward, y right, z down, right-handed).

Conventions (docs/conventions.md section 1, "Comparing with a gyroscope"): camera 0's frame
(X forward, Y right, Z up) is left-handed and a project rotation is the standard Rodrigues matrix
on those components, so a positive project rate about a is a negative physical (right-hand)
rotation about the same line. The gyro's (p, q, r) is the physical vector (p, q, -r) in camera-0
components, hence the project rotation vector (-p, -q, r):

| FRD gyro | what the vehicle does | project rotation vector | sensor reads (axis, rate) |
|---|---|---|---|
| p > 0 | rolls right wing down | (-p, 0, 0): negative about +X | (0 deg, -p) |
| q > 0 | pitches nose up | (0, -q, 0): negative about +Y | (90 deg, -q) |
| r > 0 | yaws to the right | (0, 0, r): positive about +Z | no equatorial part |

(+Y in the project pitches the nose down, +Z turns to the right: the table of section 1.)

What is here:
- `gyro_rotation_vector`, `frd_angular_velocity`: the gyro's rates as the project rotation vector
  in deg/s and back.
- `gyro_axis_rate`: the vector's equatorial part as the sensor reports it (axis, signed rate).
- `rate_on_axis`: the gyro's rotation projected on the visual axis, what a perfect visual rate
  would read about that axis.
- `axis_difference_deg`: the difference of two axes as lines (modulo 180 deg).
- `RateGainCalibrator`: recursive least squares with exponential forgetting of the visual rate's
  gain against the gyro.
- `AlignmentCalibrator`: the same for the 2 x 2 map from the visual equatorial rotation onto the
  gyro's: the camera-to-body alignment, a lens off its nominal and the rate gain at once.
- `estimate_delay`, `delayed`: the lag of one series behind another from their cross-correlation
  (the visual estimate lags the gyro by the EMD's low-pass, the sums' low-pass and the pipeline),
  and a series shifted by a delay onto other sample times, to align the two before comparing.
- `visual_inertial_residuals`: RMS axis and rate differences of aligned samples.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .egomotion import equatorial

#: axis azimuths are reported in (-AXIS_HALF_RANGE_DEG, AXIS_HALF_RANGE_DEG] (conventions section 4)
AXIS_HALF_RANGE_DEG = 90.0
#: an axis is a line: azimuths theta and theta + 180 deg name the same one
LINE_PERIOD_DEG = 180.0

#: default time constant of the gain calibrator's exponential forgetting
GAIN_TAU_S = 10.0
#: below this visual rate the calibrator does not update: too little excitation for a gain
MIN_EXCITATION_DPS = 5.0
#: the calibrator's regressor is the visual rate in units of this rate, so that its covariance
#: reads as information in "samples at this rate" whatever the rates are
REFERENCE_RATE_DPS = 100.0
#: covariance ceiling (and starting covariance): the fit always holds at least this many seconds
#: of samples at the reference rate, so one sample after a long freeze moves the gain only a little
MIN_INFORMATION_S = 0.1
#: covariance floor: at most this many time constants of samples at ten times the reference rate
#: (far above what forgetting leaves; it only keeps the fit from locking up)
MAX_INFORMATION_TAUS = 100.0
MAX_INFORMATION_RATE_FACTOR = 10.0

#: estimate_delay needs at least this many finite samples in each series ...
MIN_DELAY_SAMPLES = 8
#: ... and at least this many grid points overlapping at the largest lag searched
MIN_OVERLAP_POINTS = 16


# --- frames and signs --------------------------------------------------------------------------------

def gyro_rotation_vector(p, q, r) -> np.ndarray:
    """The project-convention rotation vector in camera-0 components, deg/s, of a flight
    controller's FRD angular velocity (p, q, r) in rad/s: (-p, -q, r) in deg/s
    (docs/conventions.md section 1, "Comparing with a gyroscope"). Broadcasts; shape (..., 3)."""
    p, q, r = np.broadcast_arrays(*(np.asarray(v, dtype=np.float64) for v in (p, q, r)))
    return np.degrees(np.stack([-p, -q, r], axis=-1))


def frd_angular_velocity(vector_dps) -> np.ndarray:
    """The inverse of `gyro_rotation_vector`: (..., 3) project rotation vectors in deg/s to the
    FRD angular velocity (p, q, r) in rad/s a gyro would measure, shape (..., 3)."""
    v = np.radians(np.asarray(vector_dps, dtype=np.float64))
    return np.stack([-v[..., 0], -v[..., 1], v[..., 2]], axis=-1)


def gyro_axis_rate(vector, min_rate_dps: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """(axis_deg, rate_dps) of the equatorial (X-Y) part of project rotation vectors (..., 3) in
    deg/s, as the sensor reports them (conventions section 4, `egomotion.equatorial`): the azimuth
    atan2(v_y, v_x) folded into (-90, 90] deg, and hypot(v_x, v_y) with the sign of the fold.

    Where the equatorial rate is at most `min_rate_dps` (0: only an exactly zero equatorial part,
    a pure yaw) the axis is NaN; the rate is still returned (0 for a pure yaw)."""
    v = np.asarray(vector, dtype=np.float64)
    x, y = v[..., 0], v[..., 1]
    axis = np.degrees(np.arctan2(y, x))                 # (-180, 180]
    rate = np.hypot(x, y)
    flip = (axis > AXIS_HALF_RANGE_DEG) | (axis <= -AXIS_HALF_RANGE_DEG)
    axis = np.where(axis > AXIS_HALF_RANGE_DEG, axis - LINE_PERIOD_DEG, axis)
    axis = np.where(axis <= -AXIS_HALF_RANGE_DEG, axis + LINE_PERIOD_DEG, axis)
    signed = np.where(flip & (rate > 0), -rate, rate)
    none = ~(rate > min_rate_dps)                       # also NaN components
    return np.where(none, np.nan, axis), signed


def rate_on_axis(vector, axis_deg) -> np.ndarray:
    """The rotation vectors (..., 3, deg/s) projected on the equatorial axes a = (cos theta,
    sin theta, 0) at azimuth axis_deg: the rate a perfect sensor reporting that axis would read,
    deg/s. Broadcasts vector[..., :] against axis_deg; NaN where the axis is NaN."""
    v = np.asarray(vector, dtype=np.float64)
    theta = np.radians(np.asarray(axis_deg, dtype=np.float64))
    return v[..., 0] * np.cos(theta) + v[..., 1] * np.sin(theta)


def axis_difference_deg(a_deg, b_deg) -> np.ndarray:
    """a - b of two axis azimuths as lines (modulo 180 deg), in (-90, 90] deg: 89 and -89 are
    -2 apart (89 is 2 deg short of -89 + 180). Broadcasts; NaN in, NaN out."""
    d = np.mod(np.asarray(a_deg, dtype=np.float64) - np.asarray(b_deg, dtype=np.float64), LINE_PERIOD_DEG)
    return np.where(d > AXIS_HALF_RANGE_DEG, d - LINE_PERIOD_DEG, d)


# --- gain calibration --------------------------------------------------------------------------------

def forgetting_factor(tau_s: float, update_rate_hz: float) -> float:
    """lambda = exp(-1 / (tau * rate)): the weight of a sample falls by e over tau seconds of updates."""
    if not (tau_s > 0 and update_rate_hz > 0):
        raise ValueError(f"forgetting needs tau_s > 0 and update_rate_hz > 0, got {tau_s!r}, {update_rate_hz!r}")
    return math.exp(-1.0 / (tau_s * update_rate_hz))


def _forgetting_fit(fit, update_rate_hz: float, tau_s: float, min_excitation_dps: float,
                    min_information_s: float, max_information_taus: float) -> None:
    """The settings both calibrators share: the forgetting per update, the excitation threshold and
    the covariance's ceiling and floor (RateGainCalibrator's docstring)."""
    fit.forgetting = forgetting_factor(tau_s, update_rate_hz)
    if not (min_information_s > 0 and max_information_taus > 0):
        raise ValueError("the covariance bounds need min_information_s > 0 and max_information_taus > 0")
    fit.tau_s = tau_s
    fit.update_rate_hz = update_rate_hz
    fit.min_excitation_dps = min_excitation_dps
    fit.covariance_ceiling = 1.0 / (min_information_s * update_rate_hz)
    fit.covariance_floor = 1.0 / (max_information_taus * tau_s * update_rate_hz * MAX_INFORMATION_RATE_FACTOR ** 2)
    if fit.covariance_floor >= fit.covariance_ceiling:
        raise ValueError("the covariance floor must lie below its ceiling")


class RateGainCalibrator:
    """Online gain of the visual rate against the gyro: omega_gyro_on_axis ~ gain * omega_visual
    (+ offset_dps with fit_offset), by recursive least squares with exponential forgetting.

    - Forgetting: lambda = exp(-1 / (tau_s * update_rate_hz)) per accepted update, so the fit
      averages over the last tau_s seconds of *valid* samples. Time frozen (below) is not counted:
      the memory is of samples, not of wall time.
    - Frozen (no update, nothing forgotten) when `valid` is false, either rate is not finite, or
      |visual| < min_excitation_dps (without motion there is no gain to see).
    - The regressor is the visual rate / REFERENCE_RATE_DPS, so the covariance P is the inverse of
      the information in "samples at 100 deg/s". P starts at its ceiling, min_information_s seconds
      of such samples (the start, gain 1, weighs that much), and its eigenvalues are kept between
      that ceiling and a floor (max_information_taus time constants at ten times the reference
      rate): a long spell of barely excited updates cannot let it grow without bound, and a single
      sample at the reference rate after it moves the gain by at most 1 / (1 + min_information_s *
      update_rate_hz) of its error (about 1/36 at 350 Hz).
    - No offset by default: the visual estimator is odd in the rate (a reversed motion reverses the
      estimate), a gyro's bias is a fraction of a deg/s against the excitation threshold, and the
      gated samples are often of one sign for seconds (a sustained turn), where gain and offset are
      nearly collinear and a two-parameter fit trades one for the other. fit_offset=True adds it.

    Feed aligned samples: the visual rate lags the gyro (`estimate_delay`); an unaligned pair biases
    the gain towards 0 by the correlation lost. Noise on the visual rate (the regressor) biases the
    gain towards 0 too, by var(noise) / var(visual), as for any least-squares fit with a noisy
    regressor: negligible while the noise is small against the motion.
    """

    def __init__(self, update_rate_hz: float, tau_s: float = GAIN_TAU_S, *,
                 min_excitation_dps: float = MIN_EXCITATION_DPS, fit_offset: bool = False,
                 min_information_s: float = MIN_INFORMATION_S, max_information_taus: float = MAX_INFORMATION_TAUS):
        _forgetting_fit(self, update_rate_hz, tau_s, min_excitation_dps, min_information_s, max_information_taus)
        self.fit_offset = fit_offset
        self.reset()

    def reset(self) -> None:
        """Back to gain 1 (offset 0), the starting covariance and no updates."""
        n = 2 if self.fit_offset else 1
        self._theta = np.zeros(n)
        self._theta[0] = 1.0
        self._p = np.eye(n) * self.covariance_ceiling
        self._updates = 0

    @property
    def gain(self) -> float:
        return float(self._theta[0])

    @property
    def offset_dps(self) -> float:
        """The fitted offset (deg/s on the gyro side); 0 without fit_offset."""
        return float(self._theta[1]) * REFERENCE_RATE_DPS if self.fit_offset else 0.0

    @property
    def updates(self) -> int:
        """The number of samples accepted so far."""
        return self._updates

    @property
    def covariance(self) -> np.ndarray:
        """P (a copy), in units of the normalised regressor (visual / REFERENCE_RATE_DPS, 1)."""
        return self._p.copy()

    def accepts(self, visual_rate: float, gyro_rate_on_axis: float, valid: bool = True) -> bool:
        """Whether `update` would use this sample."""
        return bool(valid) and math.isfinite(visual_rate) and math.isfinite(gyro_rate_on_axis) \
            and abs(visual_rate) >= self.min_excitation_dps

    def update(self, visual_rate: float, gyro_rate_on_axis: float, valid: bool = True) -> bool:
        """One sample (deg/s each). Returns whether it was used (see `accepts`)."""
        if not self.accepts(visual_rate, gyro_rate_on_axis, valid):
            return False
        u = visual_rate / REFERENCE_RATE_DPS
        y = gyro_rate_on_axis / REFERENCE_RATE_DPS
        phi = np.array([u, 1.0]) if self.fit_offset else np.array([u])
        lam = self.forgetting
        p_phi = self._p @ phi
        k = p_phi / (lam + phi @ p_phi)
        self._theta = self._theta + k * (y - phi @ self._theta)
        p = (self._p - np.outer(k, p_phi)) / lam
        self._p = self._bounded(0.5 * (p + p.T))
        self._updates += 1
        return True

    def fused_rate(self, visual_rate):
        """The visual rate corrected by the fitted gain (and offset): the gyro-scaled estimate."""
        return self.gain * visual_rate + self.offset_dps

    def _bounded(self, p: np.ndarray) -> np.ndarray:
        if p.shape == (1, 1):
            return np.clip(p, self.covariance_floor, self.covariance_ceiling)
        w, v = np.linalg.eigh(p)
        w = np.clip(w, self.covariance_floor, self.covariance_ceiling)
        return (v * w) @ v.T


class AlignmentCalibrator:
    """Online camera-to-gyro alignment of the visual estimate: the gyro's equatorial rotation g (the
    X and Y components of `gyro_rotation_vector`, deg/s) ~ A v, with v = rate (cos axis, sin axis)
    the visual estimate's equatorial vector and A a 2 x 2 matrix, fitted by recursive least squares
    with exponential forgetting (both rows share the regressor, hence one covariance). A = I is a
    nominal lens on a nominal mount.

    What A takes out: a lens whose angle per pixel is off scales the image motion of an oblique
    rotation unlike that of a roll or a pitch (the axis of a 45 deg rotation moves by ~0.7 deg for a
    2 % focal error); a centre off by a pixel, or a camera yawed on its mount (turned about its
    Z axis), turns every axis by the same angle; both scale the rate. The gain of `RateGainCalibrator`
    is A's scale along the one axis flown.

    - Forgetting, freezing (invalid samples, non-finite rates, |v| below min_excitation_dps) and the
      covariance's ceiling and floor are RateGainCalibrator's, with the same regressor scaling
      (v / REFERENCE_RATE_DPS). A direction never excited keeps A's start there (the identity):
      a flight that only ever rolls calibrates the roll and leaves the pitch nominal.
    - `residual_dps`: the RMS over the memory of the gyro's equatorial vector minus the aligned
      visual one (after each update): what the alignment does not explain (noise, a delay left,
      the estimator's own errors).
    """

    def __init__(self, update_rate_hz: float, tau_s: float = GAIN_TAU_S, *,
                 min_excitation_dps: float = MIN_EXCITATION_DPS,
                 min_information_s: float = MIN_INFORMATION_S, max_information_taus: float = MAX_INFORMATION_TAUS):
        _forgetting_fit(self, update_rate_hz, tau_s, min_excitation_dps, min_information_s, max_information_taus)
        self.reset()

    def reset(self) -> None:
        """Back to A = I, the starting covariance, no updates and no residual."""
        self._a = [1.0, 0.0, 0.0, 1.0]                  # a_xx, a_xy, a_yx, a_yy
        c = self.covariance_ceiling
        self._p = [c, 0.0, c]                           # p_xx, p_xy, p_yy (symmetric)
        self._updates = 0
        self._square = self._weight = 0.0

    @property
    def matrix(self) -> np.ndarray:
        """A (a copy), 2 x 2: aligned = A @ (v_x, v_y)."""
        return np.array(self._a).reshape(2, 2)

    @property
    def elements(self) -> tuple[float, float, float, float]:
        """A as (a_xx, a_xy, a_yx, a_yy), without building an array (the station's per-record use)."""
        return tuple(self._a)

    @property
    def updates(self) -> int:
        return self._updates

    @property
    def axis_offset_deg(self) -> float:
        """The angle A turns an axis by (its polar factor's rotation): + turns the visual axis up."""
        a_xx, a_xy, a_yx, a_yy = self._a
        return math.degrees(math.atan2(a_yx - a_xy, a_xx + a_yy))

    @property
    def residual_dps(self) -> float:
        """RMS |g - A v| over the memory, deg/s (NaN before the first update)."""
        return math.sqrt(self._square / self._weight) if self._weight > 0 else math.nan

    def accepts(self, visual_xy, gyro_xy, valid: bool = True) -> bool:
        """Whether `update` would use this sample."""
        if not valid:
            return False
        vx, vy = float(visual_xy[0]), float(visual_xy[1])
        gx, gy = float(gyro_xy[0]), float(gyro_xy[1])
        return all(map(math.isfinite, (vx, vy, gx, gy))) and math.hypot(vx, vy) >= self.min_excitation_dps

    def update(self, visual_xy, gyro_xy, valid: bool = True) -> bool:
        """One pair of equatorial vectors (deg/s): the visual estimate's and the gyro's, aligned in
        time. Returns whether it was used (see `accepts`)."""
        if not self.accepts(visual_xy, gyro_xy, valid):
            return False
        ux, uy = float(visual_xy[0]) / REFERENCE_RATE_DPS, float(visual_xy[1]) / REFERENCE_RATE_DPS
        yx, yy = float(gyro_xy[0]) / REFERENCE_RATE_DPS, float(gyro_xy[1]) / REFERENCE_RATE_DPS
        lam = self.forgetting
        p_xx, p_xy, p_yy = self._p
        px, py = p_xx * ux + p_xy * uy, p_xy * ux + p_yy * uy          # P u
        denominator = lam + ux * px + uy * py
        kx, ky = px / denominator, py / denominator
        a_xx, a_xy, a_yx, a_yy = self._a
        ex, ey = yx - (a_xx * ux + a_xy * uy), yy - (a_yx * ux + a_yy * uy)
        a_xx, a_xy, a_yx, a_yy = a_xx + ex * kx, a_xy + ex * ky, a_yx + ey * kx, a_yy + ey * ky
        self._a = [a_xx, a_xy, a_yx, a_yy]
        self._p = self._bounded((p_xx - kx * px) / lam, (p_xy - 0.5 * (kx * py + ky * px)) / lam,
                                (p_yy - ky * py) / lam)
        rx, ry = yx - (a_xx * ux + a_xy * uy), yy - (a_yx * ux + a_yy * uy)
        self._square = lam * self._square + (rx * rx + ry * ry) * REFERENCE_RATE_DPS ** 2
        self._weight = lam * self._weight + 1.0
        self._updates += 1
        return True

    def aligned(self, axis_deg: float, rate_dps: float) -> tuple[float, float]:
        """The visual (axis, rate) through A, folded as the sensor reports them (NaN in, NaN out)."""
        if not (math.isfinite(axis_deg) and math.isfinite(rate_dps)):
            return math.nan, math.nan
        t = math.radians(axis_deg)
        vx, vy = rate_dps * math.cos(t), rate_dps * math.sin(t)
        a_xx, a_xy, a_yx, a_yy = self._a
        return equatorial(a_xx * vx + a_xy * vy, a_yx * vx + a_yy * vy)

    def scale_on_axis(self, axis_deg: float) -> float:
        """|A n| for the unit vector n along the axis: how much the alignment scales a rate about it."""
        t = math.radians(axis_deg)
        c, s = math.cos(t), math.sin(t)
        a_xx, a_xy, a_yx, a_yy = self._a
        return math.hypot(a_xx * c + a_xy * s, a_yx * c + a_yy * s)

    def _bounded(self, p_xx: float, p_xy: float, p_yy: float) -> list[float]:
        """The symmetric 2 x 2 covariance with its eigenvalues clipped to [floor, ceiling]."""
        half_trace, half_difference = 0.5 * (p_xx + p_yy), 0.5 * (p_xx - p_yy)
        radius = math.hypot(half_difference, p_xy)
        big, small = half_trace + radius, half_trace - radius
        lo, hi = self.covariance_floor, self.covariance_ceiling
        if lo <= small and big <= hi:
            return [p_xx, p_xy, p_yy]
        big, small = min(max(big, lo), hi), min(max(small, lo), hi)
        if radius == 0.0:
            return [big, 0.0, big]
        c2, s2 = half_difference / radius, p_xy / radius                 # cos, sin of twice the angle
        mean, spread = 0.5 * (big + small), 0.5 * (big - small)
        return [mean + spread * c2, spread * s2, mean - spread * c2]


# --- delay -------------------------------------------------------------------------------------------

def _finite_sorted(t, x) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=np.float64).ravel()
    x = np.asarray(x, dtype=np.float64).ravel()
    if t.shape != x.shape:
        raise ValueError(f"times and values differ in length: {t.size} and {x.size}")
    keep = np.isfinite(t) & np.isfinite(x)
    t, x = t[keep], x[keep]
    if t.size > 1 and np.any(np.diff(t) < 0):
        order = np.argsort(t, kind="stable")
        t, x = t[order], x[order]
    return t, x


def _window_sums(c: np.ndarray, lags: np.ndarray, n: int, lead: bool) -> np.ndarray:
    """Sums over the window each lag k overlaps, from the cumulative sum c (c[0] = 0, length n + 1):
    for series a (lead) the window is [max(0, -k), n - max(0, k)), for b [max(0, k), n - max(0, -k))."""
    lo = np.maximum(0, -lags) if lead else np.maximum(0, lags)
    hi = n - (np.maximum(0, lags) if lead else np.maximum(0, -lags))
    return c[hi] - c[lo]


def estimate_delay(t_a, a, t_b, b, max_lag_s: float, step_s: float) -> tuple[float, float]:
    """How much series b lags series a: (delay_s, peak_correlation), b(t) ~ a(t - delay_s).

    Both series (times in s, any sampling, non-finite samples dropped) are interpolated linearly
    onto a common grid of step step_s over the time both cover. For every lag k steps within
    +-max_lag_s, the correlation coefficient of a[i] and b[i + k] over the samples that overlap at
    that lag (means removed, normalised by both windows' spread); the largest correlation is
    refined by a parabola through it and its neighbours. A peak on the edge of the search range is
    returned as that edge, unrefined (the true delay may lie beyond: widen max_lag_s).

    NaN, NaN when either series has fewer than MIN_DELAY_SAMPLES finite samples, the common span
    leaves fewer than MIN_OVERLAP_POINTS grid points at the largest lag, or a series has no variance.
    """
    if not (step_s > 0 and max_lag_s >= 0):
        raise ValueError(f"estimate_delay needs step_s > 0 and max_lag_s >= 0, got {step_s!r}, {max_lag_s!r}")
    nothing = (math.nan, math.nan)
    ta, xa = _finite_sorted(t_a, a)
    tb, xb = _finite_sorted(t_b, b)
    if ta.size < MIN_DELAY_SAMPLES or tb.size < MIN_DELAY_SAMPLES:
        return nothing
    start, stop = max(ta[0], tb[0]), min(ta[-1], tb[-1])
    if not stop > start:
        return nothing
    n = math.floor((stop - start) / step_s) + 1
    max_k = round(max_lag_s / step_s)
    if n - max_k < MIN_OVERLAP_POINTS:
        return nothing
    grid = start + step_s * np.arange(n)
    ga = np.interp(grid, ta, xa)
    gb = np.interp(grid, tb, xb)
    if not (np.ptp(ga) > 0 and np.ptp(gb) > 0):
        return nothing
    ga -= ga.mean()
    gb -= gb.mean()
    # r[k] = sum_i a[i] b[i + k] for every lag at once, by FFT (zero-padded: no wrap-around)
    size = 1 << math.ceil(math.log2(2 * n))
    r_full = np.fft.irfft(np.conj(np.fft.rfft(ga, size)) * np.fft.rfft(gb, size), size)
    lags = np.arange(-max_k, max_k + 1)
    cross = r_full[lags % size]
    m = (n - np.abs(lags)).astype(np.float64)
    ca = np.concatenate([[0.0], np.cumsum(ga)])
    cb = np.concatenate([[0.0], np.cumsum(gb)])
    ca2 = np.concatenate([[0.0], np.cumsum(ga * ga)])
    cb2 = np.concatenate([[0.0], np.cumsum(gb * gb)])
    sa, sb = _window_sums(ca, lags, n, True), _window_sums(cb, lags, n, False)
    var_a = _window_sums(ca2, lags, n, True) - sa * sa / m
    var_b = _window_sums(cb2, lags, n, False) - sb * sb / m
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = (cross - sa * sb / m) / np.sqrt(var_a * var_b)
    corr = np.where((var_a > 0) & (var_b > 0), corr, np.nan)
    if not np.any(np.isfinite(corr)):
        return nothing
    i = int(np.nanargmax(corr))
    peak, shift = float(corr[i]), 0.0
    if 0 < i < corr.size - 1 and np.isfinite(corr[i - 1]) and np.isfinite(corr[i + 1]):
        left, right = corr[i - 1], corr[i + 1]
        curvature = left - 2.0 * peak + right
        if curvature < 0:
            shift = 0.5 * (left - right) / curvature
            peak = peak - 0.25 * (left - right) * shift
    return float((lags[i] + shift) * step_s), min(float(peak), 1.0)


def delayed(t_out, t, values, delay_s: float = 0.0) -> np.ndarray:
    """The series (t, values) delayed by delay_s at the times t_out: values(t_out - delay_s), by
    linear interpolation, NaN outside the series' span. values may be (n,) or (n, k) (for example
    gyro rotation vectors, (n, 3)); the result is (len(t_out),) or (len(t_out), k). Use it to put
    the gyro onto the visual estimate's times, delayed by `estimate_delay`'s answer."""
    t = np.asarray(t, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    at = np.asarray(t_out, dtype=np.float64) - delay_s
    columns = v.reshape(v.shape[0], -1)
    out = np.stack([np.interp(at, t, c, left=np.nan, right=np.nan) for c in columns.T], axis=-1)
    return out.reshape(at.shape + v.shape[1:])


# --- residuals ---------------------------------------------------------------------------------------

@dataclass(frozen=True, slots=True)
class VisualInertialResiduals:
    """How far the visual estimate is from the gyro over a set of aligned samples.

    axis_rms_deg: RMS of axis_difference_deg(visual axis, gyro axis), over `axis_samples` samples;
    rate_rms_dps, rate_mean_dps: RMS and mean of visual rate - gyro rate on the visual axis, over
    `rate_samples` samples. NaN when no sample counts."""

    axis_rms_deg: float
    rate_rms_dps: float
    rate_mean_dps: float
    axis_samples: int
    rate_samples: int


def visual_inertial_residuals(visual_axis_deg, visual_rate_dps, gyro_vector_dps, valid=None,
                              min_gyro_rate_dps: float = 0.0) -> VisualInertialResiduals:
    """The residuals of aligned samples: visual axes and rates (n,), gyro project rotation vectors
    (n, 3) in deg/s (`gyro_rotation_vector`, then `delayed` to align), an optional mask `valid` (n,).

    A sample counts for the axis when it is valid, its visual axis is finite and the gyro's
    equatorial rate exceeds min_gyro_rate_dps (the axis of a near-zero rotation is noise; a pure
    yaw has none); for the rate when it is valid and its visual axis, visual rate and gyro vector
    are finite (a visual axis with a NaN rate, beyond range, counts only for the axis)."""
    axis_v = np.asarray(visual_axis_deg, dtype=np.float64).ravel()
    rate_v = np.asarray(visual_rate_dps, dtype=np.float64).ravel()
    gyro = np.asarray(gyro_vector_dps, dtype=np.float64).reshape(-1, 3)
    ok = np.ones(axis_v.shape, dtype=bool) if valid is None else np.asarray(valid, dtype=bool).ravel()
    if not (axis_v.shape == rate_v.shape == ok.shape == gyro.shape[:1]):
        raise ValueError("visual axes, visual rates, gyro vectors and valid must have one entry per sample")
    axis_g, _ = gyro_axis_rate(gyro, min_gyro_rate_dps)
    d_axis = axis_difference_deg(axis_v, axis_g)
    use_axis = ok & np.isfinite(d_axis)
    d_rate = rate_v - rate_on_axis(gyro, axis_v)
    use_rate = ok & np.isfinite(d_rate)
    n_axis, n_rate = int(use_axis.sum()), int(use_rate.sum())
    axis_rms = math.sqrt(float(np.mean(d_axis[use_axis] ** 2))) if n_axis else math.nan
    rate_rms = math.sqrt(float(np.mean(d_rate[use_rate] ** 2))) if n_rate else math.nan
    rate_mean = float(np.mean(d_rate[use_rate])) if n_rate else math.nan
    return VisualInertialResiduals(axis_rms, rate_rms, rate_mean, n_axis, n_rate)
