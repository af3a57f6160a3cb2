"""The visual-inertial comparison: the gyro's signs in the project's convention (derived from
docs/conventions.md section 1 and checked against the project's own rotation matrices), the axis
and rate a perfect sensor would read, the online gain calibration, and the delay of one series
behind another."""

import math

import numpy as np
import pytest

from sensor_core.egomotion import equatorial
from sensor_core.geometry import direction, rotation_matrix
from sensor_core.inertial import (AlignmentCalibrator, RateGainCalibrator, axis_difference_deg, delayed, estimate_delay,
                                  forgetting_factor, frd_angular_velocity, gyro_axis_rate, gyro_rotation_vector,
                                  rate_on_axis, visual_inertial_residuals)

DEG = 180.0 / math.pi


def axis_vectors(theta_deg):
    """a = (cos theta, sin theta, 0) of each axis azimuth (conventions section 4), (n, 3)."""
    theta_deg = np.asarray(theta_deg, dtype=np.float64)
    return direction(theta_deg, np.zeros_like(theta_deg))


def band_limited(rng, f_lo_hz, f_hi_hz, rms, components=24):
    """A random band-limited signal s(t) (a sum of sines with random frequencies and phases in the
    band), evaluable at any times, scaled to the given RMS."""
    f = rng.uniform(f_lo_hz, f_hi_hz, components)
    phase = rng.uniform(0.0, 2 * np.pi, components)
    amp = rms * math.sqrt(2.0 / components)

    def s(t):
        t = np.asarray(t, dtype=np.float64)
        return amp * np.sin(2 * np.pi * f * t[..., None] + phase).sum(axis=-1)
    return s


# --- signs ---------------------------------------------------------------------------------------------

def test_roll_right_wing_down_is_a_negative_rate_about_forward():
    # FRD p > 0: right wing down, the camera's right side goes down. Section 1's table: Rot(+X, +beta)
    # *raises* the right side, so this is a negative project rate about +X; the sensor reads axis 0,
    # rate -p (deg/s).
    p = 0.8
    v = gyro_rotation_vector(p, 0.0, 0.0)
    np.testing.assert_allclose(v, [-p * DEG, 0.0, 0.0])
    axis, rate = gyro_axis_rate(v)
    assert axis == 0.0 and rate == pytest.approx(-p * DEG)


def test_pitch_nose_down_is_a_positive_rate_about_right():
    # FRD q > 0 is nose *up* (right-hand rule about y = right, z = down: x goes towards -z, up).
    # Section 1's table: Rot(+Y, +beta) moves +X towards -Z, the nose down. So nose down (q < 0) is a
    # positive project rate about +Y: axis +90 deg (in (-90, 90]), rate -q > 0.
    q = -0.5
    axis, rate = gyro_axis_rate(gyro_rotation_vector(0.0, q, 0.0))
    assert axis == 90.0 and rate == pytest.approx(-q * DEG) and rate > 0
    # nose up: the vector points along -Y, azimuth -90, folded to +90 with the sign in the rate
    axis, rate = gyro_axis_rate(gyro_rotation_vector(0.0, 0.5, 0.0))
    assert axis == 90.0 and rate == pytest.approx(-0.5 * DEG)


def test_yaw_has_no_equatorial_part():
    # FRD r > 0 turns the nose right; section 1's table: Rot(+Z, +beta) turns the camera to the right,
    # so it is +r about +Z, which the VS cells (equatorial axes) cannot see: no axis, zero rate.
    v = gyro_rotation_vector(0.0, 0.0, 1.2)
    np.testing.assert_allclose(v, [0.0, 0.0, 1.2 * DEG])
    axis, rate = gyro_axis_rate(v)
    assert math.isnan(axis) and rate == 0.0
    assert rate_on_axis(v, 30.0) == 0.0


def _frd_rates_of_motion(orientation, omega_vector_dps, dt=1e-6):
    """What an FRD gyro measures while the camera's orientation (camera to world, project components)
    evolves as R(t) = R0 Rot(a, |w| t) (the simulator's update, axis fixed in the camera): map camera
    and world components to right-handed ones (flip Z: FRD and north-east-down), then the body rate
    is the skew matrix R^T dR/dt with the usual right-handed formula."""
    w = np.radians(np.asarray(omega_vector_dps, dtype=np.float64))
    angle = np.linalg.norm(w)
    flip = np.diag([1.0, 1.0, -1.0])

    def frd(t):
        return flip @ orientation @ rotation_matrix(w / angle, angle * t) @ flip

    skew = frd(0.0).T @ (frd(dt) - frd(-dt)) / (2 * dt)
    return np.array([skew[2, 1], skew[0, 2], skew[1, 0]])        # (p, q, r)


@pytest.mark.parametrize("vector", [(50.0, 0.0, 0.0), (0.0, 50.0, 0.0), (0.0, 0.0, 50.0), (30.0, -40.0, 20.0)])
def test_the_gyro_conversion_matches_the_projects_rotation_matrices(vector):
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=3), rng.uniform(0, np.pi)
    orientation = rotation_matrix(a / np.linalg.norm(a), b)       # any attitude: the rates are body rates
    pqr = _frd_rates_of_motion(orientation, vector)
    np.testing.assert_allclose(gyro_rotation_vector(*pqr), vector, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(frd_angular_velocity(vector), pqr, rtol=1e-6, atol=1e-9)


# --- round trip, projection, axes as lines -------------------------------------------------------------

def test_axis_and_rate_survive_the_round_trip_through_frd():
    rng = np.random.default_rng(1)
    theta = rng.uniform(-89.9, 89.9, 500)
    omega = rng.uniform(5.0, 800.0, 500) * rng.choice([-1.0, 1.0], 500)
    w = np.radians(omega)
    p, q = -w * np.cos(np.radians(theta)), -w * np.sin(np.radians(theta))    # project a*omega in FRD
    axis, rate = gyro_axis_rate(gyro_rotation_vector(p, q, 0.0))
    np.testing.assert_allclose(axis, theta, atol=1e-9)
    np.testing.assert_allclose(rate, omega, rtol=1e-12)
    # a yaw on top changes nothing in the equatorial part
    axis2, rate2 = gyro_axis_rate(gyro_rotation_vector(p, q, rng.normal(size=500)))
    np.testing.assert_allclose(axis2, theta, atol=1e-9)
    np.testing.assert_allclose(rate2, omega, rtol=1e-12)
    np.testing.assert_allclose(frd_angular_velocity(gyro_rotation_vector(p, q, 0.3)), np.stack(
        [p, q, np.full_like(p, 0.3)], axis=-1), atol=1e-15)


def test_the_fold_is_the_estimators():
    rng = np.random.default_rng(2)
    v = rng.normal(size=(300, 3)) * 100
    v[:4, :2] = [[0, 1], [0, -1], [-1, 0], [-1, -0.0]]               # the fold's edges
    axis, rate = gyro_axis_rate(v)
    expected = np.array([equatorial(x, y) for x, y in v[:, :2]])
    np.testing.assert_allclose(axis, expected[:, 0], atol=1e-12)
    np.testing.assert_allclose(rate, expected[:, 1], atol=1e-12)
    assert np.all((axis > -90) & (axis <= 90))
    # a small equatorial part can be declared axis-less
    axis, _ = gyro_axis_rate([[0.5, 0.5, 100.0], [3.0, 0.0, 0.0]], min_rate_dps=1.0)
    assert math.isnan(axis[0]) and axis[1] == 0.0


def test_rate_on_axis_is_the_rate_on_the_true_axis_and_falls_as_the_cosine_off_it():
    rng = np.random.default_rng(4)
    theta = rng.uniform(-89, 89, 200)
    omega = rng.uniform(-500, 500, 200)
    v = omega[:, None] * axis_vectors(theta) + [0.0, 0.0, 77.0]      # plus a yaw the projection ignores
    np.testing.assert_allclose(rate_on_axis(v, theta), omega, rtol=1e-12, atol=1e-9)
    for off in (5.0, -20.0, 60.0):
        np.testing.assert_allclose(rate_on_axis(v, theta + off), omega * math.cos(math.radians(off)), atol=1e-9)
    # the same line named from its other end reads the opposite rate
    np.testing.assert_allclose(rate_on_axis(v, theta + 180.0), -omega, atol=1e-9)
    assert math.isnan(rate_on_axis([10.0, 0.0, 0.0], math.nan))


def test_axis_difference_treats_axes_as_lines():
    assert axis_difference_deg(89.0, -89.0) == pytest.approx(-2.0)
    assert axis_difference_deg(-89.0, 89.0) == pytest.approx(2.0)
    assert axis_difference_deg(10.0, 190.0) == pytest.approx(0.0)
    assert axis_difference_deg(30.0, -60.0) == 90.0 and axis_difference_deg(-60.0, 30.0) == 90.0
    np.testing.assert_allclose(axis_difference_deg([0.0, 45.0, -80.0], [1.0, 40.0, 80.0]), [-1.0, 5.0, 20.0])
    assert math.isnan(axis_difference_deg(math.nan, 3.0))


# --- gain calibration -----------------------------------------------------------------------------------

def _feed(cal, true, factor, rng, visual_noise=2.0, gyro_noise=1.5):
    """Feed visual = factor * true + noise, gyro = true + noise; returns the fused rates."""
    visual = factor * true + rng.normal(0.0, visual_noise, true.size)
    gyro = true + rng.normal(0.0, gyro_noise, true.size)
    fused = np.empty_like(true)
    for i, (x, y) in enumerate(zip(visual, gyro)):
        cal.update(x, y, True)
        fused[i] = cal.fused_rate(x)
    return fused


@pytest.mark.parametrize("rate_hz", [50.0, 350.0])
def test_the_gain_converges_to_the_inverse_of_the_visual_factor(rate_hz):
    rng = np.random.default_rng(int(rate_hz))
    signal = band_limited(rng, 0.1, 2.0, rms=100.0)
    t = np.arange(0.0, 10.0, 1.0 / rate_hz)
    true = signal(t)
    cal = RateGainCalibrator(rate_hz, tau_s=10.0)
    assert cal.gain == 1.0
    fused = _feed(cal, true, 0.7, rng)
    assert cal.gain == pytest.approx(1 / 0.7, rel=0.02)
    assert 0 < cal.updates <= t.size
    last = (t >= 8.0) & (np.abs(true) >= 20.0)
    assert np.median(np.abs(fused[last] - true[last]) / np.abs(true[last])) < 0.05
    raw = 0.7 * true[last]
    assert np.median(np.abs(raw - true[last]) / np.abs(true[last])) > 0.25       # what it corrects


def test_a_freeze_leaves_the_gain_alone_and_a_sample_after_it_moves_it_only_a_little():
    rate_hz = 350.0
    rng = np.random.default_rng(7)
    t = np.arange(0.0, 5.0, 1.0 / rate_hz)
    cal = RateGainCalibrator(rate_hz, tau_s=10.0)
    _feed(cal, band_limited(rng, 0.1, 2.0, 100.0)(t), 0.7, rng)
    gain, p, n = cal.gain, cal.covariance, cal.updates
    for _ in range(5000):                                      # invalid, non-finite, no excitation
        assert not cal.update(50.0, 400.0, False)
        assert not cal.update(math.nan, 70.0, True)
        assert not cal.update(50.0, math.inf, True)
        assert not cal.update(0.5 * cal.min_excitation_dps, 300.0, True)
    assert cal.gain == gain and cal.updates == n
    np.testing.assert_array_equal(cal.covariance, p)
    # a long spell of barely excited samples (whose gyro says nothing useful) grows the covariance,
    # but not past its ceiling ...
    for _ in range(int(60 * rate_hz)):
        cal.update(1.2 * cal.min_excitation_dps, 1.2 * cal.min_excitation_dps * cal.gain, True)
    assert cal.covariance[0, 0] <= cal.covariance_ceiling
    # ... so one wild sample at 100 deg/s moves the gain by at most 1 / (1 + 0.1 s * rate) of its error
    before = cal.gain
    cal.update(100.0, 2 * 100.0 * before, True)
    assert abs(cal.gain - before) <= before / (1 + 0.1 * rate_hz) * 1.001
    assert abs(cal.gain - before) / before < 0.03


def test_a_change_of_the_visual_factor_is_tracked_with_the_time_constant():
    rate_hz, tau = 100.0, 10.0
    rng = np.random.default_rng(11)
    signal = band_limited(rng, 0.1, 2.0, rms=100.0)
    cal = RateGainCalibrator(rate_hz, tau_s=tau)
    assert forgetting_factor(tau, rate_hz) ** (tau * rate_hz) == pytest.approx(math.exp(-1.0))
    t0 = np.arange(0.0, 20.0, 1.0 / rate_hz)
    _feed(cal, signal(t0), 0.7, rng)
    old, new = cal.gain, 1.0
    assert old == pytest.approx(1 / 0.7, rel=0.02)
    remaining = {}
    for k, span in enumerate((0.5 * tau, 2.5 * tau)):               # to 0.5 tau, then on to 3 tau
        t = 20.0 + sum((0.5 * tau, 2.5 * tau)[:k]) + np.arange(0.0, span, 1.0 / rate_hz)
        _feed(cal, signal(t), 1 / new, rng)
        remaining[k] = (cal.gain - new) / (old - new)
    # exponential forgetting: old samples keep e^(-t/tau) of their weight (times 0.49, their smaller
    # visual rates), so about 43 % of the step remains after tau/2 and 2.5 % after 3 tau
    assert 0.25 < remaining[0] < 0.7
    assert abs(remaining[1]) < 0.08
    assert cal.gain == pytest.approx(new, rel=0.03)


def test_the_offset_term_when_asked_for():
    rate_hz = 200.0
    rng = np.random.default_rng(5)
    t = np.arange(0.0, 20.0, 1.0 / rate_hz)
    true = band_limited(rng, 0.1, 2.0, rms=100.0)(t)
    cal = RateGainCalibrator(rate_hz, tau_s=10.0, fit_offset=True)
    visual = 0.8 * true + rng.normal(0.0, 2.0, t.size)
    gyro = true + 3.0 + rng.normal(0.0, 1.5, t.size)                 # a 3 deg/s bias on the gyro side
    for x, y in zip(visual, gyro):
        cal.update(x, y, True)
    assert cal.gain == pytest.approx(1 / 0.8, rel=0.01)
    assert cal.offset_dps == pytest.approx(3.0, abs=0.5)
    assert cal.fused_rate(80.0) == pytest.approx(100.0 + 3.0, abs=1.0)
    assert np.all(np.linalg.eigvalsh(cal.covariance) >= cal.covariance_floor * (1 - 1e-9))
    assert RateGainCalibrator(rate_hz).offset_dps == 0.0


# --- the 2 x 2 alignment --------------------------------------------------------------------------------

def _turn_and_stretch(turn_deg, stretch, along_deg):
    """A lens-like map: a stretch by `stretch` along the axis `along_deg`, then a turn."""
    t, a = math.radians(turn_deg), math.radians(along_deg)
    rot = np.array([[math.cos(t), -math.sin(t)], [math.sin(t), math.cos(t)]])
    n = np.array([math.cos(a), math.sin(a)])
    return rot @ (np.eye(2) + (stretch - 1.0) * np.outer(n, n))


def _axis_sweep(rate_hz, seconds, rng):
    """Equatorial gyro vectors of a rotation whose axis sweeps slowly through every azimuth while its
    rate varies: what a flight's turns give the calibrator."""
    t = np.arange(0.0, seconds, 1.0 / rate_hz)
    axis = np.radians(37.0 * t)
    rate = 60.0 + 50.0 * np.sin(2 * math.pi * t / 2.3) + rng.normal(0.0, 1.0, t.size)
    return np.stack([rate * np.cos(axis), rate * np.sin(axis)], axis=1)


def test_the_alignment_learns_a_turned_and_stretched_lens_and_corrects_axes_it_never_saw_alone():
    """The visual estimate sees g through a lens map L (turned 0.8 deg, stretched 2 % along 45 deg):
    v = L^-1 g. After 20 s of turns A = L, every axis comes out right, and the residual is the noise."""
    rate_hz, rng = 350.0, np.random.default_rng(2)
    lens = _turn_and_stretch(0.8, 1.02, 45.0)
    gyro = _axis_sweep(rate_hz, 20.0, rng)
    noise = 0.5
    visual = gyro @ np.linalg.inv(lens).T + rng.normal(0.0, noise, gyro.shape)
    cal = AlignmentCalibrator(rate_hz)
    assert all(cal.update(v, g) for v, g in zip(visual, gyro))
    assert np.allclose(cal.matrix, lens, atol=2e-3)
    assert cal.axis_offset_deg == pytest.approx(0.8, abs=0.05)
    assert cal.residual_dps == pytest.approx(noise * math.sqrt(2), rel=0.15)
    for axis in (-75.0, -45.0, 10.0, 45.0, 89.0):
        g = 100.0 * np.array([math.cos(math.radians(axis)), math.sin(math.radians(axis))])
        v = np.linalg.inv(lens) @ g
        seen_axis, seen_rate = equatorial(*v)
        aligned_axis, aligned_rate = cal.aligned(seen_axis, seen_rate)
        assert abs(axis_difference_deg(seen_axis, axis)) > 0.2                     # off without it
        assert abs(axis_difference_deg(aligned_axis, axis)) < 0.05
        assert aligned_rate == pytest.approx(100.0, rel=2e-3)


def test_one_axis_flown_calibrates_that_axis_and_leaves_the_other_nominal():
    """Rolling about 30 deg only, the visual rate 0.8 x the gyro's: the rate about 30 deg is scaled by
    1 / 0.8, the perpendicular axis keeps its scale of 1, and the covariance stays bounded there."""
    rate_hz, rng = 350.0, np.random.default_rng(4)
    n = np.array([math.cos(math.radians(30.0)), math.sin(math.radians(30.0))])
    rates = 100.0 * np.sin(2 * math.pi * np.arange(0.0, 30.0, 1 / rate_hz) / 2.3)
    cal = AlignmentCalibrator(rate_hz)
    for r in rates:
        cal.update(0.8 * r * n + rng.normal(0.0, 0.2, 2), r * n)
    assert cal.scale_on_axis(30.0) == pytest.approx(1 / 0.8, rel=5e-3)
    assert cal.scale_on_axis(120.0) == pytest.approx(1.0, abs=0.01)
    axis, rate = cal.aligned(30.0, 80.0)
    assert axis == pytest.approx(30.0, abs=0.05) and rate == pytest.approx(100.0, rel=5e-3)
    p = cal._p
    eig = np.linalg.eigvalsh(np.array([[p[0], p[1]], [p[1], p[2]]]))
    assert cal.covariance_floor * (1 - 1e-9) <= eig.min() and eig.max() <= cal.covariance_ceiling * (1 + 1e-9)


def test_the_alignment_freezes_on_invalid_or_slow_samples():
    cal = AlignmentCalibrator(350.0)
    assert not cal.update((80.0, 0.0), (100.0, 0.0), valid=False)
    assert not cal.update((3.0, 0.0), (4.0, 0.0))                      # below the excitation threshold
    assert not cal.update((math.nan, 0.0), (100.0, 0.0))
    assert cal.updates == 0 and np.array_equal(cal.matrix, np.eye(2)) and math.isnan(cal.residual_dps)
    assert all(math.isnan(x) for x in cal.aligned(math.nan, 10.0))
    assert cal.update((80.0, 0.0), (100.0, 0.0)) and cal.updates == 1
    assert 1.0 < cal.matrix[0, 0] < 1.25                              # one sample moves A only part of the way


# --- delay ----------------------------------------------------------------------------------------------

def _gyro_and_visual(delay_s, seed=0, duration_s=20.0):
    rng = np.random.default_rng(seed)
    s = band_limited(rng, 0.2, 6.0, rms=100.0, components=40)
    t_a = np.arange(0.0, duration_s, 1 / 350.0)
    t_a += rng.uniform(0, 2e-4, t_a.size)                                        # a little jitter
    t_b = 0.0013 + np.arange(0.0, duration_s, 1 / 250.0)
    a = s(t_a) + rng.normal(0.0, 3.0, t_a.size)
    b = s(t_b - delay_s) + rng.normal(0.0, 5.0, t_b.size)
    return t_a, a, t_b, b


def test_the_delay_of_a_copy_is_found_within_3_ms():
    t_a, a, t_b, b = _gyro_and_visual(0.037)
    delay, peak = estimate_delay(t_a, a, t_b, b, max_lag_s=0.2, step_s=0.001)
    assert delay == pytest.approx(0.037, abs=0.003)
    assert 0.95 < peak <= 1.0
    # the other way round, the lag is negative
    delay, _ = estimate_delay(t_b, b, t_a, a, max_lag_s=0.2, step_s=0.001)
    assert delay == pytest.approx(-0.037, abs=0.003)
    # gaps (invalid visual samples are NaN) and a coarser grid change little
    b_gappy = b.copy()
    b_gappy[200:260] = np.nan
    b_gappy[::7] = np.nan
    delay, _ = estimate_delay(t_a, a, t_b, b_gappy, max_lag_s=0.2, step_s=0.004)
    assert delay == pytest.approx(0.037, abs=0.003)
    # shifting the gyro by the delay onto the visual's times lines the two up
    aligned = delayed(t_b, t_a, a, 0.037)
    ok = np.isfinite(aligned)
    assert ok.sum() > 0.99 * t_b.size
    assert np.sqrt(np.mean((aligned[ok] - b[ok]) ** 2)) < 10.0                     # about the noise alone
    vectors = delayed(t_b, t_a, np.stack([a, -a, 0 * a], axis=-1), 0.037)
    assert vectors.shape == (t_b.size, 3)
    np.testing.assert_array_equal(vectors[:, 0], aligned)


def test_no_variance_or_too_little_data_gives_nan():
    t_a, a, t_b, b = _gyro_and_visual(0.037, duration_s=2.0)
    assert all(map(math.isnan, estimate_delay(t_a, a, t_b, np.full_like(b, 4.0), 0.2, 0.001)))
    assert all(map(math.isnan, estimate_delay(t_a, a, t_b[:5], b[:5], 0.2, 0.001)))
    assert all(map(math.isnan, estimate_delay(t_a, a, t_b + 10.0, b, 0.2, 0.001)))      # no common span
    short = t_b < 0.2                                                                  # shorter than the lags
    assert all(map(math.isnan, estimate_delay(t_a, a, t_b[short], b[short], 0.2, 0.001)))
    b_dead = np.full_like(b, np.nan)
    assert all(map(math.isnan, estimate_delay(t_a, a, t_b, b_dead, 0.2, 0.001)))


# --- residuals ------------------------------------------------------------------------------------------

def test_residuals_of_aligned_samples():
    rng = np.random.default_rng(9)
    n = 400
    theta = rng.uniform(-89, 89, n)
    theta[:2] = 88.5                                                 # an axis across +-90 deg
    omega = rng.uniform(20, 300, n) * rng.choice([-1.0, 1.0], n)
    gyro = omega[:, None] * axis_vectors(theta)
    err_axis = np.where(np.arange(n) % 2 == 0, 3.0, -3.0)
    visual_axis = theta + err_axis
    visual_axis[:2] = -88.5                                          # 88.5 + 3 = 91.5, reported as -88.5
    along = np.where(np.arange(n) < 2, -1.0, 1.0)                    # the other end of the line
    visual_rate = along * (omega * math.cos(math.radians(3.0)) + np.where(np.arange(n) % 4 < 2, 1.5, -1.5))
    valid = np.ones(n, dtype=bool)
    valid[10:20] = False                                             # garbage, flagged invalid
    visual_axis[10:20], visual_rate[10:20] = 40.0, 1e4
    visual_rate[30] = np.nan                                         # axis valid, rate beyond range
    gyro[40] = [0.0, 0.0, 100.0]                                     # a pure yaw: no gyro axis
    res = visual_inertial_residuals(visual_axis, visual_rate, gyro, valid)
    assert res.axis_samples == n - 10 - 1 and res.rate_samples == n - 10 - 1
    assert res.axis_rms_deg == pytest.approx(3.0, rel=1e-9)
    rate_diff = visual_rate - rate_on_axis(gyro, visual_axis)
    use = valid & np.isfinite(rate_diff)
    assert res.rate_rms_dps == pytest.approx(np.sqrt(np.mean(rate_diff[use] ** 2)))
    use[40] = False
    assert np.sqrt(np.mean(rate_diff[use] ** 2)) == pytest.approx(1.5, rel=1e-9)
    empty = visual_inertial_residuals(visual_axis, visual_rate, gyro, np.zeros(n, dtype=bool))
    assert empty.axis_samples == empty.rate_samples == 0 and math.isnan(empty.axis_rms_deg)
