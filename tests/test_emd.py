import numpy as np
import pytest

from sensor_core import fixedpoint as fx
from sensor_core.config import FPS, TAU_HP, TAU_LP
from sensor_core.emd import MotionDetector, optimal_temporal_frequency, temporal_frequency_response


def moving_pattern(n_frames, dx=0.0, dy=0.0, period=16.0, amplitude=4.0):
    """A plaid of sines translating by (dx, dy) pixels per frame."""
    v, u = np.mgrid[0:240, 0:240].astype(np.float64)
    for n in range(n_frames):
        uu, vv = u - dx * n, v - dy * n
        yield (amplitude * (np.sin(2 * np.pi * uu / period) + np.sin(2 * np.pi * vv / period))).astype(np.float32)


@pytest.mark.parametrize("dx,dy,sign_x,sign_y", [(0.5, 0, 1, 0), (-0.5, 0, -1, 0), (0, 0.5, 0, 1), (0, -0.5, 0, -1)])
def test_flow_sign_follows_motion(dx, dy, sign_x, sign_y):
    emd = MotionDetector(TAU_LP, FPS)
    for x in moving_pattern(40, dx, dy):
        flow = emd.step(x)
    mx, my = flow[0, 1:, 1:].mean(), flow[1, 1:, 1:].mean()
    big = max(abs(mx), abs(my))
    assert np.sign(mx) == sign_x or (sign_x == 0 and abs(mx) < 1e-3 * big)
    assert np.sign(my) == sign_y or (sign_y == 0 and abs(my) < 1e-3 * big)
    assert big > 0


# Filter coefficients written out as numbers, so that a change of the discretisation, the frame
# rate or the time constant in the code cannot move the reference with it:
#   alpha = 1 - exp(-dt / tau), dt = 1/350 s, tau_lp = 45 ms:
#   1 - exp(-1 / (350 * 0.045)) = 1 - exp(-0.063492063...) = 0.0615184324624834...
ALPHA_LP = 0.06151843246248345
#   the FPGA holds alpha in units of 1/128: 128 * 0.0615184 = 7.874 -> 8, i.e. 8/128 = 0.0625,
#   which realises tau = -dt / ln(1 - 8/128) = 44.27 ms (docs/pipeline.md: "low-pass 8/128 -> tau = 44.3 ms")
ALPHA_LP_Q = 8
TAU_LP_Q = 0.0442703


def test_coefficients_are_the_exact_pole_and_its_q10_7_rounding():
    assert MotionDetector(0.045, 350.0).alpha == pytest.approx(ALPHA_LP, rel=1e-12)
    fixed = MotionDetector(0.045, 350.0, "fixed")
    assert fixed.alpha_q == ALPHA_LP_Q
    assert fixed.tau_effective == pytest.approx(TAU_LP_Q, rel=1e-5)


def test_kernel_matches_the_documented_difference_equations():
    # LP_n = LP_(n-1) + alpha (x_n - LP_(n-1)) from LP = 0, then R = LP(a) b - a LP(b) with a the left
    # (upper) neighbour and LP of the current frame; in float64 with the literal alpha
    emd = MotionDetector(0.045, 350.0)
    lp = np.zeros((240, 240))
    for x in moving_pattern(30, 0.3, 0.7):
        x = x.astype(np.float64)
        lp = lp + ALPHA_LP * (x - lp)
        flow = emd.step(x.astype(np.float32))
    ref_h = lp[:, :-1] * x[:, 1:] - x[:, :-1] * lp[:, 1:]
    ref_v = lp[:-1, :] * x[1:, :] - x[:-1, :] * lp[1:, :]
    np.testing.assert_allclose(flow[0, :, 1:], ref_h, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(flow[1, 1:, :], ref_v, rtol=1e-4, atol=1e-4)
    assert np.all(flow[0, :, 0] == 0) and np.all(flow[1, 0, :] == 0)


def test_fixed_point_kernel_filters_with_8_of_128():
    # the same difference equations with alpha = 8/128 on Q10.7 inputs, in float64. The kernel
    # rounds LP to Q10.7 (half an LSB, 1/256) before the products (+ the state's guard-bit rounding,
    # < 2**-11 after 30 frames) and each product to 1/128, so |R - ref| <= 1/128 + (|a| + |b|) *
    # (1/256 + 2**-11). With the exact alpha (0.0615) instead the reference is off by ~100 LSB here.
    emd = MotionDetector(0.045, 350.0, "fixed")
    lp = np.zeros((240, 240))
    for x in moving_pattern(30, 0.3, 0.7):
        q = fx.quantise(x).astype(np.int64)
        xr = q / 128.0
        lp = lp + (8 / 128) * (xr - lp)
        flow = emd.step(q)
    ref_h = lp[:, :-1] * xr[:, 1:] - xr[:, :-1] * lp[:, 1:]
    ref_v = lp[:-1, :] * xr[1:, :] - xr[:-1, :] * lp[1:, :]
    slack = 1 / 256 + 2.0 ** -11
    bound_h = 1 / 128 + slack * (np.abs(xr[:, :-1]) + np.abs(xr[:, 1:]))
    bound_v = 1 / 128 + slack * (np.abs(xr[:-1, :]) + np.abs(xr[1:, :]))
    assert np.all(np.abs(flow[0, :, 1:] - ref_h) <= bound_h)
    assert np.all(np.abs(flow[1, 1:, :] - ref_v) <= bound_v)
    assert np.abs(ref_v).max() > 2         # the pattern drives the detector far above the LSB


def test_each_step_returns_a_new_array():
    emd = MotionDetector(TAU_LP, FPS)
    frames = list(moving_pattern(3, 0.5))
    a = emd.step(frames[0])
    b = emd.step(frames[1])
    assert a is not b and not np.shares_memory(a, b)


def test_fixed_point_emd_tracks_float():
    fl, fi = MotionDetector(TAU_LP, FPS, "float"), MotionDetector(TAU_LP, FPS, "fixed")
    for x in moving_pattern(60, 0.4, 0.2):
        a = fl.step(x)
        b = fi.step(fx.quantise(x).astype(np.int64))
    assert np.all(b * fx.ONE == np.round(b * fx.ONE))          # every value a multiple of 1/128
    # the quantised coefficient (8/128, tau 44.3 ms) changes the gain slightly; shape must agree
    corr = np.corrcoef(a.ravel(), b.ravel())[0, 1]
    assert corr > 0.99
    assert b[1].mean() == pytest.approx(a[1].mean(), rel=0.05)


def test_theoretical_temporal_frequency_optimum_is_the_papers():
    f_opt = optimal_temporal_frequency(FPS, TAU_LP, TAU_HP)
    assert f_opt == pytest.approx(7.23, abs=0.05)          # NOTES: exact alpha gives 7.23 Hz
    assert temporal_frequency_response(f_opt, FPS, TAU_LP, TAU_HP) > 0
    assert temporal_frequency_response(f_opt, FPS, TAU_LP, TAU_HP) > temporal_frequency_response(2 * f_opt, FPS, TAU_LP, TAU_HP)


@pytest.mark.parametrize("tau", [0.0, -0.01])
def test_bad_time_constant(tau):
    with pytest.raises(ValueError, match="tau_lp"):
        MotionDetector(tau, FPS)
