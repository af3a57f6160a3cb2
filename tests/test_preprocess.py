import numpy as np
import pytest

from sensor_core import fixedpoint as fx
from sensor_core.config import LOG_SCALE, TAU_HP, FPS
from sensor_core.preprocess import Preprocessor, log_lut


def textured(seed=0, lo=40, hi=200):
    return np.random.default_rng(seed).integers(lo, hi, (240, 240), dtype=np.uint8)


def test_log_lut_is_monotone_and_logarithmic():
    lut = log_lut(LOG_SCALE)
    assert lut.shape == (256,) and lut.dtype == np.float32
    assert np.all(np.diff(lut) > 0)
    # doubling the intensity adds the same amount anywhere in the upper range
    assert lut[200] - lut[100] == pytest.approx(lut[100] - lut[50], rel=0.02)


@pytest.mark.parametrize("arithmetic", ["float", "fixed"])
def test_static_scene_gives_zero_after_start(arithmetic):
    pre = Preprocessor(TAU_HP, FPS, LOG_SCALE, arithmetic)
    f = textured()
    for _ in range(5):
        out = pre.step(f)
    assert np.abs(out).max() <= (1 if arithmetic == "fixed" else 1e-5)


# alpha = 1 - exp(-dt / tau_hp) with dt = 1/350 s, tau_hp = 33 ms, written out as a number:
#   1 - exp(-1 / (350 * 0.033)) = 1 - exp(-0.086580086...) = 0.0829378985237612...
ALPHA_HP = 0.08293789852376121
#   Q10.7: 128 * 0.0829379 = 10.62 -> 11, alpha 11/128; tau = -dt / ln(1 - 11/128) = 31.80 ms
#   (docs/pipeline.md: "high-pass 11/128 -> tau = 31.8 ms")
ALPHA_HP_Q = 11
TAU_HP_Q = 0.0317968


def test_coefficients_are_the_exact_pole_and_its_q10_7_rounding():
    assert Preprocessor(0.033, 350.0, 16.0).alpha == pytest.approx(ALPHA_HP, rel=1e-12)
    fixed = Preprocessor(0.033, 350.0, 16.0, "fixed")
    assert fixed.alpha_q == ALPHA_HP_Q
    assert fixed.tau_effective == pytest.approx(TAU_HP_Q, rel=1e-5)


def test_highpass_decays_with_tau_hp():
    pre = Preprocessor(0.033, 350.0, 16.0)
    pre.step(np.full((240, 240), 100, np.uint8))
    step = 16.0 * (np.log(151.0) - np.log(101.0))            # the log table 16 ln(1 + p) at 150 and 100
    frames = [pre.step(np.full((240, 240), 150, np.uint8))[120, 120] for _ in range(35)]
    # m_n = m_(n-1) + alpha (x_n - m_(n-1)), y_n = x_n - m_n: y_n = step (1 - alpha)^(n+1), n = 0, 1, ...
    np.testing.assert_allclose(frames, step * (1 - ALPHA_HP) ** np.arange(1, len(frames) + 1), rtol=1e-4)
    # 0.033 s * 350 = 11.55 frames: 12 frames after the step (frame index 11) it is near 1/e
    assert frames[11] / step == pytest.approx(np.exp(-12 / 11.55), abs=0.002)


def test_fixed_point_highpass_decays_with_11_of_128():
    pre = Preprocessor(0.033, 350.0, 16.0, "fixed")
    pre.step(np.full((240, 240), 100, np.uint8))
    raw = [int(pre.step(np.full((240, 240), 150, np.uint8))[120, 120]) for _ in range(35)]
    # Q10.7 table entries round(128 * 16 ln(1 + p)): 10275 at 150, 9452 at 100, a step of 823 LSB (6.43)
    step = 823
    expected = step * (1 - 11 / 128) ** np.arange(1, 36)
    assert np.all(np.abs(np.array(raw) - expected) <= 1.0), (raw, expected.round(1))


def test_illumination_step_is_the_same_offset_everywhere_and_decays():
    """log turns the illumination factor into one additive offset; the high-pass removes it."""
    pre = Preprocessor(TAU_HP, FPS, LOG_SCALE)
    f = textured(1, 20, 120)
    for _ in range(3):
        pre.step(f)
    brighter = np.clip(f.astype(np.float64) * 2.0, 0, 255).astype(np.uint8)
    first = pre.step(brighter).copy()
    inside = first[(f > 40)]                    # avoid the lowest levels, where log(1 + x) bends
    assert inside.std() < 0.05 * inside.mean()  # nearly uniform: no spatial structure leaks in
    for _ in range(int(5 * FPS * TAU_HP)):
        out = pre.step(brighter)
    assert np.abs(out).max() < 0.01 * np.abs(first).max()


def test_fixed_point_tracks_float_and_does_not_stick():
    fl = Preprocessor(TAU_HP, FPS, LOG_SCALE, "float")
    fi = Preprocessor(TAU_HP, FPS, LOG_SCALE, "fixed")
    rng = np.random.default_rng(3)
    for n in range(200):
        f = rng.integers(30, 220, (240, 240), dtype=np.uint8) if n < 100 else np.full((240, 240), 90, np.uint8)
        a, b = fl.step(f), fi.step(f)
    # after the input freezes the fixed-point high-pass returns to zero like the float one
    assert np.abs(b).max() <= 2                       # within 2 LSB of zero
    assert np.abs(fx.to_real(b) - a).max() < 0.05
    assert fi.alpha_q == 11 and fi.tau_effective == pytest.approx(0.0318, abs=5e-4)
