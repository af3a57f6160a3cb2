"""The gradient estimator off the ideal camera: the noise sum that takes the camera's noise out of
the fit (errors in variables), the brightness term that takes mains flicker out, and the residual
test that catches a rotation so fast that its reading folds back to a slow one."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sensor_core.config import NOISE_FRACTION, PipelineConfig
from sensor_core.egomotion import GradientEstimator, complete_sums, denoised
from sensor_core.gradient import N_SUMS_WITHOUT_NOISE, NOISE_SUM, expected_noise, noise_table, reference_sums
from sensor_core.estimator import FLAG_RATE_VALID
from sensor_core.simulator import CameraOptions, SimulatedSensor
from sensor_core.trajectory import ConstantRotation
from sensor_core.trials import renderer_for


def run(scene, axis, rate, frames, keep, arithmetic="float", options=None, noise_fraction=NOISE_FRACTION, gain=None):
    sensor = SimulatedSensor(scene, ConstantRotation(axis, rate), seed=0, config=PipelineConfig(arithmetic=arithmetic),
                             noise_fraction=noise_fraction, options=options)
    if gain is not None:                    # started where the automatic gain settles in that light
        sensor.camera.gain = sensor.pipeline.agc.gain = gain
    return sensor, [sensor.step()[0] for _ in range(frames)][-keep:]


@pytest.mark.slow
@pytest.mark.parametrize("arithmetic", ["fixed", "float"])
def test_the_sums_with_the_noise_sum_and_the_brightness_term_are_the_references(arithmetic):
    """Bit for bit in fixed point (the noise table indexed by the high-pass's state, the centring in
    exact integers), to float64 rounding in floating point, under flicker and camera noise."""
    sensor = SimulatedSensor("D", ConstantRotation(30.0, 100.0), seed=0, config=PipelineConfig(arithmetic=arithmetic),
                             options=CameraOptions(flicker_hz=100.0, flicker_depth=0.2))
    p, prev = sensor.pipeline, None
    for _ in range(6):
        r, _ = sensor.step()
        log = p.preprocessor.log.copy()
        if prev is not None:
            want = reference_sums(prev, log, arithmetic, p.preprocessor.level, p.noise_table(p.agc.gain))
            if arithmetic == "fixed":
                assert np.array_equal(r.sums, want)
            else:
                np.testing.assert_allclose(r.sums, want, rtol=0, atol=1e-6 * np.abs(want).max())
        prev = log
    assert r.sums[NOISE_SUM] > 0 and r.sums[9] > 0


@pytest.mark.slow
@pytest.mark.parametrize("scene,noise", [("B", 1.0), ("E", 1.0), ("E", 4.0)])
def test_the_noise_sum_predicts_what_the_noise_adds_to_the_temporal_energy(scene, noise):
    """A camera that does not move: all of e_tt is noise, and the noise sum says how much (within
    5 %), from the camera's noise through the log table at each pixel's level."""
    _, results = run(scene, 0.0, 0.0, 60, 50, noise_fraction=NOISE_FRACTION * noise)
    e = np.mean([r.sums[9] for r in results])
    predicted = np.mean([expected_noise(r.sums[NOISE_SUM])[1] for r in results])
    assert predicted > 0 and abs(e / predicted - 1) < 0.05, (e, predicted)


def test_noise_table_entries_grow_in_the_dark_and_with_the_noise():
    lut = 16.0 * np.log1p(np.arange(256.0))
    low, high = noise_table(lut, lambda mu: np.full_like(mu, 5.6)), noise_table(lut, lambda mu: np.full_like(mu, 11.2))
    # brighter: a flatter log table, less variance (in the very dark, clipping at 0 takes some back)
    assert np.all(np.diff(low[50:175]) < 0) and low[50] > 1000 * low[175]
    assert np.allclose(high[130:168] / low[130:168], 4.0, rtol=0.05)   # sigma x2: variance x4 where the table is straight
    assert np.all(noise_table(lut, lambda mu: np.zeros_like(mu)) == 0)


@pytest.mark.slow
def test_in_dim_light_the_rate_no_longer_reads_low():
    """Light x0.1, the sensor's noise through the gain at its limit (8): without the noise sum the
    fit's rate reads ~40 % low (the noise inflates M); with it, within 10 %."""
    sensor, results = run("E", 45.0, 100.0, 200, 100, options=CameraOptions(noise="sensor", light=0.1), gain=8.0)
    plain = GradientEstimator(sensor.pipeline.config.calibration.gradient, 350.0)
    without = [plain.estimate(r.sums[:N_SUMS_WITHOUT_NOISE]).rate_dps for r in results]
    with_noise = [r.gradient.rate_dps for r in results]
    assert np.nanmedian(without) < 0.75 * 100.0
    assert abs(np.nanmedian(with_noise) / 100.0 - 1) <= 0.10
    assert np.mean(np.isfinite(with_noise)) >= 0.9


@pytest.mark.slow
@pytest.mark.parametrize("hz,depth", [(100.0, 0.2), (100.0, 0.5), (120.0, 0.2)])
def test_mains_flicker_leaves_the_estimate_as_in_steady_light(hz, depth):
    steady = run("E", 45.0, 30.0, 250, 150)[1]
    flicker = run("E", 45.0, 30.0, 250, 150, options=CameraOptions(flicker_hz=hz, flicker_depth=depth))[1]

    def errors(results):
        axis = np.array([r.gradient.axis_deg for r in results])
        rate = np.array([r.gradient.rate_dps for r in results])
        return math.sqrt(np.nanmean((axis - 45.0) ** 2)), abs(np.nanmedian(rate) / 30.0 - 1), np.mean(np.isfinite(rate))

    (a0, r0, v0), (a1, r1, v1) = errors(steady), errors(flicker)
    assert v0 == v1 == 1.0
    assert a1 <= a0 + 0.1 and a1 <= 0.6 and r1 <= 0.03


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1])
def test_a_rotation_so_fast_that_its_reading_folds_back_is_flagged(seed):
    """C at 1587 deg/s: the fit's reading folds down to a few tens of deg/s, where the reading alone
    says nothing is wrong; its residual, judged because the image's change stands far out of the
    camera's noise, withholds the rate. At 400 deg/s, and slowly (30 deg/s, where the residual
    holds the noise's remnant), the rate stays valid."""
    def on(rate, frames, keep):
        sensor = SimulatedSensor("C", ConstantRotation(0.0, rate), seed=seed, renderer=renderer_for("C", seed))
        return [sensor.step()[0] for _ in range(frames)][-keep:]

    fast = on(1587.0, 200, 80)
    assert not any(r.flags & FLAG_RATE_VALID for r in fast)
    assert all(r.gradient.residual > 0.9 for r in fast)
    assert all(r.flags & FLAG_RATE_VALID for r in on(400.0, 150, 50) + on(30.0, 200, 50))


def test_sums_without_the_noise_sum_read_as_before():
    """A record of ten sums (the first ICD v2 senders) is one whose noise sum is 0: nothing is taken
    out of it; any other count is refused."""
    sums = (3e5, 2.4e5, 2.25e5, 9e3, -6e3, 3e3, -6.4e4, -2.5e4, 960.0, 2e4)
    assert complete_sums(sums).tolist() == [*sums, 0.0]
    cleaned, energy, texture = denoised(complete_sums(sums))
    assert cleaned.tolist() == list(sums) and energy == texture == 0.0
    cal = PipelineConfig().calibration.gradient
    assert GradientEstimator(cal, 350.0).estimate(sums) == GradientEstimator(cal, 350.0).estimate([*sums, 0.0])
    with pytest.raises(ValueError, match="gradient sums"):
        complete_sums(sums[:9])
