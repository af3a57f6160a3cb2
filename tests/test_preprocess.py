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


def test_highpass_decays_with_tau_hp():
    pre = Preprocessor(TAU_HP, FPS, LOG_SCALE)
    pre.step(np.full((240, 240), 100, np.uint8))
    step = log_lut(LOG_SCALE)[150] - log_lut(LOG_SCALE)[100]
    frames = [pre.step(np.full((240, 240), 150, np.uint8))[120, 120] for _ in range(int(FPS * TAU_HP * 3))]
    alpha = pre.alpha
    # y_n = step (1 - alpha)^(n+1): drops to 1/e after tau_hp
    np.testing.assert_allclose(frames, step * (1 - alpha) ** np.arange(1, len(frames) + 1), rtol=1e-4)
    n_tau = int(round(FPS * TAU_HP))
    assert frames[n_tau - 1] / step == pytest.approx(np.exp(-1), abs=0.02)   # frame n is (n+1) dt after the step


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
