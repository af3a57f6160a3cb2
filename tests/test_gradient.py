"""The gradient estimator (sensor_core.gradient on the FPGA, sensor_core.egomotion on the ARM):
bit-exact fixed point, the lens templates, and the physics a user sees: the rate and the axis of
a rotation whatever the scene's contrast, signs, yaw, the range flag, two cameras."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from sensor_core import Pipeline, PipelineConfig
from sensor_core import fixedpoint as fx
from sensor_core.camera import CameraModel
from sensor_core.egomotion import GradientEstimator, fuse_sums, normal_equations, pack_sums, rotate_sums
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_RATE_SATURATED, FLAG_RATE_VALID
from sensor_core.geometry import CAMERA_MOUNTS, CENTRE_PX, rotation_matrix
from sensor_core.gradient import GradientSums, reference_sums, rotation_flow
from sensor_core.preprocess import log_lut
from sensor_core.render import FisheyeRenderer
from sensor_core.scenes import Scene, make_scene
from sensor_core.simulator import ConstantRotation, SimulatedRig, SimulatedSensor
from sensor_core.trials import renderer_for

FPS = 350.0


def _frames(scene: str, axis: float, rate: float, n: int, seed: int = 0):
    sensor = SimulatedSensor(scene, ConstantRotation(axis, rate), seed, renderer=renderer_for(scene, seed))
    out = []
    for _ in range(n):
        sensor.step()
        out.append(sensor.last_frame)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("scene,rate", [("C", 300.0), ("D", 60.0)])
def test_fixed_point_sums_are_bit_exact_against_the_integer_reference(scene, rate):
    lut = fx.quantise(log_lut(16.0))
    stage = GradientSums("fixed", float(lut.max()))
    frames = _frames(scene, 30.0, rate, 5)
    logs = [cv2.LUT(f, lut) for f in frames]
    assert np.all(stage.step(logs[0]) == 0)                  # no frame pair yet
    for prev, now in zip(logs, logs[1:]):
        got = stage.step(now)
        want = reference_sums(prev, now, "fixed")
        assert np.array_equal(got, want)
        assert np.all(got * (1 << 14) == np.round(got * (1 << 14)))     # exact multiples of 2^-14
    assert abs(got[6]) > 100 and got[9] > 100                 # a moving scene drives the sums far above the LSB


@pytest.mark.slow
def test_float_sums_follow_the_reference_and_fixed_point_follows_float():
    lut_f = log_lut(16.0)
    lut_q = fx.quantise(lut_f)
    sf, sq = GradientSums("float"), GradientSums("fixed", float(lut_q.max()))
    frames = _frames("A", -45.0, 100.0, 4)
    for i, frame in enumerate(frames):
        a, b = sf.step(cv2.LUT(frame, lut_f)), sq.step(cv2.LUT(frame, lut_q))
        if i:
            want = reference_sums(cv2.LUT(frames[i - 1], lut_f), cv2.LUT(frame, lut_f))
            np.testing.assert_allclose(a, want, rtol=1e-5, atol=1e-6 * np.abs(want).max())
            np.testing.assert_allclose(b, a, rtol=2e-3, atol=2e-3 * np.abs(a).max())


def test_the_templates_are_the_lens_turning():
    f = rotation_flow()
    v, u = np.mgrid[0:240, 0:240].astype(float)
    k = math.pi / 180
    # rolling about the optical axis turns the image rigidly about its centre: (du, dv) = k (-(v - c), u - c)
    np.testing.assert_allclose(f[0, 0], -k * (v - CENTRE_PX), atol=1e-6)
    np.testing.assert_allclose(f[0, 1], k * (u - CENTRE_PX), atol=1e-6)
    # yaw is pitch transposed: the ROM needs pitch's two coefficients only (docstring of gradient)
    np.testing.assert_allclose(f[2, 0], f[1, 1].T, atol=1e-6)
    np.testing.assert_allclose(f[2, 1], f[1, 0].T, atol=1e-6)
    # pitching (camera turns right-handed about Y, i.e. nose down) moves the centre of the image up
    assert f[1, 1, 120, 120] < -1.0


def _low_contrast(scene: Scene, factor: float) -> Scene:
    p = scene.panorama
    mean = float(p.mean())
    return Scene(f"{scene.name}-x{factor}", scene.seed, "custom", (mean + factor * (p - mean)).astype(np.float32))


def _median_estimates(sensor, n: int, settle: int = 60):
    rates, axes, paper = [], [], []
    for i in range(settle + n):
        r = sensor.step()[0]
        if i >= settle:
            rates.append(r.gradient.rate_dps)
            axes.append(r.gradient.axis_deg)
            paper.append(abs(r.slope))
    return float(np.nanmedian(rates)), float(np.nanmedian(axes)), float(np.nanmedian(paper))


@pytest.mark.slow
def test_the_rate_and_axis_do_not_depend_on_the_scenes_contrast_the_papers_slope_does():
    base = make_scene("A", 0)
    results = {}
    for factor in (1.0, 0.3):
        scene = base if factor == 1.0 else _low_contrast(base, factor)
        sensor = SimulatedSensor(scene, ConstantRotation(30.0, 60.0), seed=0)
        results[factor] = _median_estimates(sensor, 100)
    (rate_hi, axis_hi, slope_hi), (rate_lo, axis_lo, slope_lo) = results[1.0], results[0.3]
    assert rate_hi == pytest.approx(60.0, rel=0.05) and rate_lo == pytest.approx(60.0, rel=0.08)
    assert axis_hi == pytest.approx(30.0, abs=1.0) and axis_lo == pytest.approx(30.0, abs=1.5)
    assert slope_hi / slope_lo > 5.0                        # the EMD's slope falls with the contrast squared


@pytest.mark.slow
@pytest.mark.parametrize("axis,rate", [(-60.0, 100.0), (0.0, -80.0), (45.0, 30.0)])
def test_signs_and_axes_follow_the_right_hand_rule(axis, rate):
    sensor = SimulatedSensor("E", ConstantRotation(axis, rate), seed=0, renderer=renderer_for("E", 0))
    got_rate, got_axis, _ = _median_estimates(sensor, 80)
    assert got_axis == pytest.approx(axis, abs=1.5)
    assert got_rate == pytest.approx(rate, rel=0.1)


@pytest.mark.slow
def test_yaw_which_the_vs_cells_cannot_see_is_estimated_too():
    renderer = FisheyeRenderer(make_scene("B", 0))
    camera = CameraModel(seed=3)
    pipeline = Pipeline(PipelineConfig())
    step = rotation_matrix(np.array([0.0, 0.0, 1.0]), math.radians(90.0) / FPS)     # yaw left, 90 deg/s
    orientation, omegas = np.eye(3), []
    for i in range(120):
        r = pipeline.step(camera.expose(renderer.render(orientation)))
        orientation = orientation @ step
        if i >= 60:
            omegas.append(r.gradient.omega_dps)
    wx, wy, wz = np.median(np.array(omegas), axis=0)
    assert wz == pytest.approx(90.0, rel=0.08)
    assert abs(wx) < 3.0 and abs(wy) < 3.0


@pytest.mark.slow
def test_response_is_monotone_past_500_dps_and_flagged_where_the_model_fails():
    readings = {}
    for rate in (200.0, 500.0, 2000.0):
        sensor = SimulatedSensor("A", ConstantRotation(0.0, rate), seed=0, renderer=renderer_for("A", 0))
        flags, rates = [], []
        for i in range(100):
            r = sensor.step()[0]
            if i >= 60:
                flags.append(r.flags)
                rates.append(r.rate_dps)
        readings[rate] = (flags, rates)
    assert all(f & FLAG_RATE_VALID for f in readings[200.0][0] + readings[500.0][0])
    assert np.nanmedian(readings[500.0][1]) > np.nanmedian(readings[200.0][1]) * 2.2
    fast_flags, fast_rates = readings[2000.0]
    assert all(f & FLAG_RATE_SATURATED and not f & FLAG_RATE_VALID for f in fast_flags)
    assert all(math.isnan(v) for v in fast_rates)


def test_a_scene_without_texture_gives_no_estimate():
    sensor = SimulatedSensor("uniform", ConstantRotation(0.0, 100.0), seed=0)
    assert not any(sensor.step()[0].flags & (FLAG_AXIS_VALID | FLAG_RATE_VALID) for _ in range(120))


@pytest.mark.slow
def test_the_paper_estimator_is_unchanged_by_the_choice():
    frames = _frames("D", 20.0, 60.0, 40)
    ours, papers = Pipeline(PipelineConfig()), Pipeline(PipelineConfig(estimator="paper"))
    for frame in frames:
        a, b = ours.step(frame), papers.step(frame)
        assert a.paper == b.paper and np.array_equal(a.dendrites, b.dendrites)
        assert (b.axis_deg, b.rate_dps, b.flags, b.reason) == pytest.approx(
            (b.paper.axis_deg, b.paper.rate_dps, b.paper.flags, b.paper.reason), nan_ok=True)
    assert b.paper.flags & FLAG_AXIS_VALID and a.gradient.flags & FLAG_AXIS_VALID
    with pytest.raises(ValueError, match="estimator"):
        PipelineConfig(estimator="fancy")


@pytest.mark.slow
def test_sums_turn_into_the_body_frame_and_two_cameras_fuse():
    m, b, e = normal_equations(np.arange(1.0, 11.0))
    assert np.array_equal(pack_sums(m, b, e), np.arange(1.0, 11.0))
    r = CAMERA_MOUNTS[1]
    mb, bb, eb = normal_equations(rotate_sums(np.arange(1.0, 11.0), r))
    np.testing.assert_allclose(mb, r @ m @ r.T)
    np.testing.assert_allclose(bb, r @ b)
    rig = SimulatedRig("D", ConstantRotation(-40.0, 70.0), cameras=2, seed=0, renderer=renderer_for("D", 0))
    cal = PipelineConfig().calibration.gradient
    estimators = [GradientEstimator(cal, FPS), GradientEstimator(cal, FPS)]
    fused, alone = [], []
    for i in range(110):
        results, _ = rig.step()
        for est, res in zip(estimators, results):
            est.update(res.sums)
        if i >= 60:
            f, used = fuse_sums([e.smoothed for e in estimators], CAMERA_MOUNTS, cal, FPS, estimators[0].noise_scale)
            assert used == 0b11
            fused.append((f.axis_deg, f.rate_dps))
            alone.append((results[1].gradient.axis_deg, results[1].gradient.rate_dps))
    axis, rate = np.median(np.array(fused), axis=0)
    assert axis == pytest.approx(-40.0, abs=1.0) and rate == pytest.approx(70.0, rel=0.06)
    # camera 1 alone names the same line with the opposite sign in its own frame
    a1, r1 = np.median(np.array(alone), axis=0)
    assert a1 == pytest.approx(-40.0, abs=1.5) and r1 == pytest.approx(-70.0, rel=0.08)
    f, used = fuse_sums([estimators[0].smoothed, None], CAMERA_MOUNTS, cal, FPS, estimators[0].noise_scale)
    assert used == 0b01 and f.axis_deg == pytest.approx(-40.0, abs=2.0)
