import numpy as np
import pytest

from sensor_core import Calibration, Pipeline, PipelineConfig
from sensor_core.agc import AutoGain
from sensor_core.camera import CameraModel
from sensor_core.config import FPS, NOISE_FRACTION, TAU_GAIN
from sensor_core.estimator import FLAG_GAIN_AT_LIMIT
from sensor_core.geometry import circle_mask


def test_defaults_are_the_papers():
    c = PipelineConfig()
    assert (c.tau_lp, c.tau_hp, c.tau_gain, c.fps, c.arithmetic) == (0.045, 0.033, 1.0, 350.0, "float")
    assert c.coupling.shape == (10, 10) and isinstance(c.calibration, Calibration)


@pytest.mark.parametrize("kw,message", [
    ({"tau_lp": 0}, "tau_lp"), ({"tau_hp": -1}, "tau_hp"), ({"tau_gain": 0.0}, "tau_gain"),
    ({"fps": float("nan")}, "fps"), ({"arithmetic": "double"}, "arithmetic"),
    ({"coupling": np.eye(3)}, "10x10"), ({"calibration": "/nonexistent/cal.json"}, "does not exist"),
])
def test_bad_configuration_raises_one_value_error(kw, message):
    with pytest.raises(ValueError, match=message):
        PipelineConfig(**kw)


@pytest.mark.parametrize("frame", [np.zeros((240, 240), np.float32), np.zeros((240, 241), np.uint8),
                                   np.zeros((240, 240, 3), np.uint8), [[0] * 240] * 240])
def test_bad_frame_raises_one_value_error(frame):
    p = Pipeline()
    with pytest.raises(ValueError, match="uint8 array of shape"):
        p.step(frame)


@pytest.mark.parametrize("arithmetic", ["float", "fixed"])
def test_result_is_frozen_and_read_only(arithmetic):
    p = Pipeline(PipelineConfig(arithmetic=arithmetic))
    rng = np.random.default_rng(0)
    r = p.step(rng.integers(0, 255, (240, 240), dtype=np.uint8))
    r = p.step(rng.integers(0, 255, (240, 240), dtype=np.uint8))
    assert r.flow.dtype == np.float32 and r.flow.shape == (2, 240, 240)
    assert r.dendrites.shape == (13,) and r.axon.shape == (10,)
    with pytest.raises(ValueError):
        r.flow[0, 0, 0] = 1.0
    with pytest.raises(AttributeError):
        r.axis_deg = 3.0
    assert r.frame_index == 1


def test_camera_quantises_saturates_and_adds_the_papers_noise():
    cam = CameraModel(seed=1)
    inside = circle_mask()
    f = cam.expose(np.full((240, 240), 0.5, np.float32))
    assert f.dtype == np.uint8 and np.all(f[~inside] == 0)
    assert f[inside].std() == pytest.approx(NOISE_FRACTION * 255, rel=0.05)       # 2.2 % of range
    assert f[inside].mean() == pytest.approx(127.5, abs=0.3)
    cam.gain = 4.0
    assert np.all(cam.expose(np.full((240, 240), 0.5, np.float32))[inside] == 255)  # saturates
    quiet = CameraModel(seed=1, noise_fraction=0.0)
    g = quiet.expose(np.full((240, 240), 0.3, np.float32))
    assert np.all(g[inside] == round(0.3 * 255))                                  # 8-bit rounding


def _expose_in_numpy(radiance, gain, illumination, sigma, rng):
    """The camera model's formula as whole-array numpy (what CameraModel.expose computed before
    its compiled kernel): float32 signal, table noise, rint, clip, uint8, dark outside."""
    from sensor_core.camera import gaussian_table
    signal = np.empty((240, 240), np.float32)
    np.multiply(radiance, np.float32(255.0 * gain * illumination), out=signal)
    if sigma > 0:
        words = np.frombuffer(rng.bytes(2 * signal.size), np.uint16)
        signal += np.take(gaussian_table() * np.float32(sigma), words).reshape(signal.shape)
    np.rint(signal, out=signal)
    np.clip(signal, 0.0, 255.0, out=signal)
    frame = signal.astype(np.uint8)
    frame[~circle_mask()] = 0
    return frame


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("noise", [NOISE_FRACTION, 0.0, 0.1])
def test_the_compiled_exposure_is_the_numpy_formula_bit_for_bit(dtype, noise):
    rng = np.random.default_rng(5)
    radiance = rng.uniform(-0.05, 1.1, (240, 240)).astype(dtype)       # below 0 and above 1 clip
    radiance[::7, ::5] = 0.5 / 255.0                                    # ties of the rounding
    for gain, illumination in ((1.0, 1.0), (2.7, 0.61), (0.35, 1.9), (7.99, 1.0)):
        cam = CameraModel(seed=9, noise_fraction=noise, gain=gain)
        reference = np.random.default_rng(9 if noise else 0)
        for _ in range(2):                                              # the noise stream goes on
            np.testing.assert_array_equal(cam.expose(radiance, illumination),
                                          _expose_in_numpy(radiance, gain, illumination, noise * 255.0, reference))


@pytest.mark.slow
def test_automatic_gain_brings_a_dark_scene_to_mid_range_without_overshoot():
    cam = CameraModel(seed=2)
    agc = AutoGain(TAU_GAIN, FPS, 128, 0.25, 0.25, 8.0)
    radiance = np.full((240, 240), 0.2, np.float32)              # mean pixel 51 at gain 1
    means = []
    for n in range(int(20 * FPS)):
        f = cam.expose(radiance)
        cam.gain = agc.update(f)
        means.append(agc.mean_pixel)
    means = np.array(means)
    assert means[-1] == pytest.approx(128, abs=3)
    assert means.max() < 128 * 1.05                                 # critically damped
    assert agc.gain == pytest.approx(128 / 51, rel=0.05)


@pytest.mark.slow
def test_gain_at_limit_is_flagged():
    p = Pipeline()
    dark = np.zeros((240, 240), np.uint8)
    dark[circle_mask()] = 5
    flags = [p.step(dark).flags for _ in range(int(16 * FPS))]    # gain 1 -> 8 takes ~9 s
    assert flags[-1] & FLAG_GAIN_AT_LIMIT and p.agc.gain == p.config.gain_max
    assert not flags[0] & FLAG_GAIN_AT_LIMIT
