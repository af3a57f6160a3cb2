"""Physics of the simulated sensor: signs, the zero-crossing, the velocity optimum, and what the
pre-processing suppresses. Each test drives the real renderer, camera model and pipeline."""

import math

import numpy as np
import pytest

from sensor_core import Pipeline, PipelineConfig
from sensor_core.config import FPS
from sensor_core.emd import optimal_temporal_frequency
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_RATE_VALID
from sensor_core.experiments.tasks import grating
from sensor_core.experiments.velocity import log_peak
from sensor_core.geometry import rotation_matrix
from sensor_core.simulator import ConstantRotation, SimulatedSensor, illumination_step
from sensor_core.trials import renderer_for, run_trial

TEST_SCENE = "A"


def mean_flow_about(axis, rate_dps=60.0, frames=60):
    """Mean flow field while the camera turns about an arbitrary body axis."""
    renderer = renderer_for(TEST_SCENE, 0)
    pipe = Pipeline()
    from sensor_core.camera import CameraModel
    cam = CameraModel(seed=1)
    orientation = np.eye(3)
    step = rotation_matrix(np.asarray(axis, float), math.radians(rate_dps) / FPS)
    acc = np.zeros((2, 240, 240))
    for n in range(frames):
        r = pipe.step(cam.expose(renderer.render(orientation)))
        orientation = orientation @ step
        if n >= frames // 2:
            acc += r.flow
    return acc


def test_flow_signs_follow_the_image_convention():
    # The SPEC frame (X forward, Y right, Z up) is left-handed: Rot(+Z) takes X to Y, so the camera
    # turns right and the world moves left in the image.
    yaw = mean_flow_about([0, 0, 1])
    assert yaw[0, 60:180, 60:180].mean() < 0
    assert abs(yaw[1, 60:180, 60:180].mean()) < 0.2 * abs(yaw[0, 60:180, 60:180].mean())
    pitch_down = mean_flow_about([0, 1, 0])      # right-handed about right: nose goes down, world moves up
    assert pitch_down[1, 60:180, 60:180].mean() < 0
    roll = mean_flow_about([1, 0, 0])            # right side rises: world moves down on the right
    assert roll[1, 60:180, 150:220].mean() > 0 and roll[1, 60:180, 20:90].mean() < 0


@pytest.mark.parametrize("rate", [60.0, -60.0])
def test_rate_sign_follows_the_right_hand_rule(rate):
    r = run_trial(TEST_SCENE, 20.0, rate)
    assert r.valid_fraction > 0.9
    assert math.copysign(1, r.slope) == math.copysign(1, rate)
    assert math.copysign(1, r.rate_dps) == math.copysign(1, rate)
    # positive rate: the profile rises from VS1 to VS10 through the crossing


def test_profile_crosses_zero_at_the_true_axis():
    errors = []
    for axis in np.arange(-60.0, 60.1, 15.0):
        r = run_trial(TEST_SCENE, axis, 60.0, seed=0)
        assert r.valid_fraction > 0.8, f"axis {axis}: only {r.valid_fraction:.0%} valid"
        errors.append(r.axis_deg - axis)
    errors = np.array(errors)
    assert np.all(np.abs(errors) < 6.0), errors
    assert np.sqrt(np.mean(errors ** 2)) < 3.5, errors


def grating_response(wavelength_deg, tf_hz, seconds=0.6):
    """VS7's mean response to a grating drifting downward at tf_hz (the paper's arena, 4.1)."""
    return grating(wavelength_deg, tf_hz, seed=3, duration=seconds)["vs7"]


@pytest.mark.parametrize("wavelength", [12.0, 24.0, 48.0])
def test_velocity_optimum_is_at_a_temporal_frequency_of_7_3_hz(wavelength):
    tfs = np.geomspace(2.0, 25.0, 11)
    resp = np.array([grating_response(wavelength, f) for f in tfs])
    assert np.all(resp > 0), resp                    # downward drift -> positive VS response
    k = int(np.argmax(resp))
    assert 0 < k < len(tfs) - 1, resp
    f_peak = log_peak(tfs, resp)                     # parabola through the peak in log frequency
    assert f_peak == pytest.approx(7.3, rel=0.10), (f_peak, resp)
    # the discrete filters' theory agrees
    assert optimal_temporal_frequency(FPS, 0.045, 0.033) == pytest.approx(f_peak, rel=0.10)


def test_static_scene_gives_no_valid_estimate():
    for scene in ("A", "D"):
        sensor = SimulatedSensor(scene, ConstantRotation(0.0, 0.0), seed=4, renderer=renderer_for(scene, 0))
        flags = [sensor.step()[0].flags for _ in range(int(FPS))]
        assert not any(f & (FLAG_AXIS_VALID | FLAG_RATE_VALID) for f in flags), scene


def test_illumination_step_is_suppressed_by_log_and_high_pass():
    """A doubling of the light on a static scene never looks like motion, and during a rotation it
    leaves the axis estimate where it was."""
    sensor = SimulatedSensor(TEST_SCENE, ConstantRotation(0.0, 0.0), seed=5, renderer=renderer_for(TEST_SCENE, 0),
                             illumination=illumination_step(0.3, 1.6))
    steps = [sensor.step()[0] for _ in range(int(0.8 * FPS))]
    assert not any(r.flags & FLAG_AXIS_VALID for r in steps)
    static_peak = max(float(np.sqrt(np.mean(r.axon ** 2))) for r in steps)
    moving = run_trial(TEST_SCENE, 15.0, 40.0)
    assert static_peak < 0.05 * moving.motion        # the step's transient is tiny next to real motion

    sensor = SimulatedSensor(TEST_SCENE, ConstantRotation(15.0, 40.0), seed=6, renderer=renderer_for(TEST_SCENE, 0),
                             illumination=illumination_step(0.5, 1.6))
    axes = np.array([sensor.step()[0].axis_deg for _ in range(int(1.0 * FPS))])
    before, after = axes[int(0.25 * FPS):int(0.5 * FPS)], axes[int(0.5 * FPS):int(0.6 * FPS)]
    assert np.isfinite(after).mean() > 0.9
    assert abs(np.nanmedian(after) - np.nanmedian(before)) < 2.0


def test_fixed_point_tracks_float():
    """Same frames through both arithmetics: dendrites agree closely, axis estimates within 1 deg."""
    renderer = renderer_for(TEST_SCENE, 0)
    from sensor_core.camera import CameraModel
    cam = CameraModel(seed=8)
    fl, fi = Pipeline(PipelineConfig()), Pipeline(PipelineConfig(arithmetic="fixed"))
    step = rotation_matrix(np.array([math.cos(0.5), math.sin(0.5), 0.0]), math.radians(50) / FPS)
    orientation, d_fl, d_fi, ax_fl, ax_fi = np.eye(3), [], [], [], []
    for n in range(int(0.8 * FPS)):
        frame = cam.expose(renderer.render(orientation))
        a, b = fl.step(frame), fi.step(frame)
        orientation = orientation @ step
        if n > FPS // 4:
            d_fl.append(a.dendrites)
            d_fi.append(b.dendrites)
            ax_fl.append(a.axis_deg)
            ax_fi.append(b.axis_deg)
    d_fl, d_fi = np.array(d_fl), np.array(d_fi)
    corr = np.corrcoef(d_fl.ravel(), d_fi.ravel())[0, 1]
    assert corr > 0.99
    gain = np.sum(d_fl * d_fi) / np.sum(d_fl * d_fl)           # quantised alphas change the gain a little
    assert gain == pytest.approx(1.0, abs=0.15)
    assert abs(np.nanmedian(ax_fl) - np.nanmedian(ax_fi)) < 1.0
