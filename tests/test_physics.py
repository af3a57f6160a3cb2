"""Physics of the simulated sensor: signs, the zero-crossing, the velocity optimum, and what the
pre-processing suppresses. Each test drives the real pipeline, most of them through the real
renderer and camera model; the velocity optimum is also measured on frames built in this file and
compared with the filter theory written out here."""

import math

import numpy as np
import pytest

from sensor_core import Pipeline, PipelineConfig
from sensor_core.config import FPS
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_RATE_VALID
from sensor_core.experiments.tasks import grating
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


@pytest.mark.slow
def test_flow_signs_follow_the_image_convention():
    # The project's camera frame (docs/conventions.md section 1; X forward, Y right, Z up) is left-handed: Rot(+Z) takes X to Y, so the camera
    # turns right and the world moves left in the image.
    yaw = mean_flow_about([0, 0, 1])
    assert yaw[0, 60:180, 60:180].mean() < 0
    assert abs(yaw[1, 60:180, 60:180].mean()) < 0.2 * abs(yaw[0, 60:180, 60:180].mean())
    pitch_down = mean_flow_about([0, 1, 0])      # right-handed about right: nose goes down, world moves up
    assert pitch_down[1, 60:180, 60:180].mean() < 0
    roll = mean_flow_about([1, 0, 0])            # right side rises: world moves down on the right
    assert roll[1, 60:180, 150:220].mean() > 0 and roll[1, 60:180, 20:90].mean() < 0


@pytest.mark.slow
@pytest.mark.parametrize("rate", [60.0, -60.0])
def test_rate_sign_follows_the_right_hand_rule(rate):
    r = run_trial(TEST_SCENE, 20.0, rate)
    assert r.valid_fraction > 0.9
    assert math.copysign(1, r.slope) == math.copysign(1, rate)
    assert math.copysign(1, r.rate_dps) == math.copysign(1, rate)
    # positive rate: the profile rises from VS1 to VS10 through the crossing


@pytest.mark.slow
def test_profile_crosses_zero_at_the_true_axis():
    errors = []
    for axis in np.arange(-60.0, 60.1, 15.0):
        r = run_trial(TEST_SCENE, axis, 60.0, seed=0)
        assert r.valid_fraction > 0.8, f"axis {axis}: only {r.valid_fraction:.0%} valid"
        errors.append(r.axis_deg - axis)
    errors = np.array(errors)
    assert np.all(np.abs(errors) < 6.0), errors
    assert np.sqrt(np.mean(errors ** 2)) < 3.5, errors


# ------------------------------------------------------------------ velocity tuning (paper 4.1)
# Theory, written out here from the documented filters rather than taken from sensor_core.emd: an
# EMD with a first-order high-pass in its input lines responds to a sine grating of temporal
# frequency f in proportion to (-Im H_lp) |H_hp|^2.

TAU_LP_S, TAU_HP_S, DT_S = 0.045, 0.033, 1 / 350


def continuous_optimum_hz(tau_lp: float, tau_hp: float) -> float:
    """Maximum of w tau_lp / (1 + w^2 tau_lp^2) * w^2 tau_hp^2 / (1 + w^2 tau_hp^2), in closed form:
    d/dw log R = 0 gives, with x = w^2, 3 + x (tau_lp^2 + tau_hp^2) - x^2 tau_lp^2 tau_hp^2 = 0."""
    s, p = tau_lp ** 2 + tau_hp ** 2, tau_lp ** 2 * tau_hp ** 2
    x = (s + math.sqrt(s * s + 12 * p)) / (2 * p)
    return math.sqrt(x) / (2 * math.pi)


def discrete_response(f_hz, tau_lp: float = TAU_LP_S, tau_hp: float = TAU_HP_S, dt: float = DT_S):
    """(-Im H_lp) |H_hp|^2 of LP_n = LP_(n-1) + a (x_n - LP_(n-1)) and y_n = x_n - LP_n(x), with the
    exact pole a = 1 - exp(-dt / tau), at z = exp(i 2 pi f dt)."""
    z_inv = np.exp(-2j * np.pi * np.asarray(f_hz, float) * dt)
    a_lp, a_hp = 1 - math.exp(-dt / tau_lp), 1 - math.exp(-dt / tau_hp)
    h_lp = a_lp / (1 - (1 - a_lp) * z_inv)
    h_hp = 1 - a_hp / (1 - (1 - a_hp) * z_inv)
    return -h_lp.imag * np.abs(h_hp) ** 2


def discrete_optimum_hz() -> float:
    f = np.arange(1.0, 30.0, 1e-4)                  # 0.1 mHz grid
    return float(f[np.argmax(discrete_response(f))])


def test_the_theory_gives_the_notes_optima():
    assert continuous_optimum_hz(TAU_LP_S, TAU_HP_S) == pytest.approx(7.24, abs=0.005)   # continuous time
    assert discrete_optimum_hz() == pytest.approx(7.23, abs=0.005)                        # 350 frames/s


def log_parabola_peak(f_hz, response, points: int = 5) -> float:
    """Peak of a parabola in log frequency through the `points` samples around the largest one."""
    k = int(np.argmax(response))
    half = points // 2
    assert half <= k < len(f_hz) - half, ("the largest response is at the edge of the sweep", response)
    sel = slice(k - half, k + half + 1)
    a, b, _ = np.polyfit(np.log(f_hz[sel]), response[sel], 2)
    assert a < 0
    return math.exp(-b / (2 * a))


def image_grating_response(wavelength_px: float, tf_hz: float, seconds: float = 0.6, contrast: float = 0.3):
    """Mean VS1..VS10 response, and the largest |HSN|, |HSE|, |HSS|, to horizontal stripes drifting
    down the image.

    The frames are built here as pixel values, 127.5 (1 + c sin(2 pi (row - v t) / wavelength)) rounded,
    moving down (+row) at v = tf * wavelength px/s, and fed straight to the pipeline (no renderer,
    no camera model); the second half of the run is averaged (the filters settle in the first)."""
    pipe = Pipeline()
    rows = np.arange(240.0)
    speed = tf_hz * wavelength_px
    n = int(round(seconds * 350))
    vs, hs = [], []
    for k in range(n):
        column = np.rint(127.5 * (1 + contrast * np.sin(2 * np.pi * (rows - speed * k / 350) / wavelength_px)))
        frame = np.ascontiguousarray(np.broadcast_to(column.astype(np.uint8)[:, None], (240, 240)))
        r = pipe.step(frame)
        if k >= n // 2:
            vs.append(r.dendrites[:10].mean())
            hs.append(np.abs(r.dendrites[10:]).max())
    return float(np.mean(vs)), float(np.max(hs))


TFS_HZ = np.geomspace(3.0, 16.0, 15)


@pytest.mark.slow
@pytest.mark.parametrize("wavelength_px", [16.0, 31.0, 62.0])     # 12, 24, 48 deg at the 0.77 deg pixels
def test_velocity_optimum_is_at_a_temporal_frequency_of_7_3_hz(wavelength_px):
    measured = [image_grating_response(wavelength_px, f) for f in TFS_HZ]
    resp = np.array([vs for vs, _ in measured])
    assert np.all(resp > 0), resp                    # downward drift -> positive VS response
    assert max(hs for _, hs in measured) < 1e-6 * resp.min()      # and no horizontal motion at all
    f_peak = log_parabola_peak(TFS_HZ, resp)
    assert f_peak == pytest.approx(7.3, rel=0.10), (f_peak, resp)  # the paper's optimum
    # the theory's optimum 7.23 Hz; backward Euler (6.96 Hz), forward Euler (7.52 Hz) or the fixed-point
    # coefficients (7.43 Hz) would be 2.8-4 % away
    assert f_peak == pytest.approx(discrete_optimum_hz(), rel=0.015), f_peak
    # and the whole tuning curve has the theory's shape (up to the contrast and spatial factors)
    theory = discrete_response(TFS_HZ)
    np.testing.assert_allclose(resp / resp.max(), theory / theory.max(), atol=0.02)


@pytest.mark.slow
def test_the_papers_arena_grating_has_the_same_optimum():
    """The velocity experiment's own stimulus (stripes in elevation on the sphere, drifting down,
    through the camera model) at 24 deg, on the five sweep frequencies around the optimum."""
    tfs = TFS_HZ[5:10]                                             # 5.2 .. 9.9 Hz
    resp = np.array([grating(24.0, f, seed=3, duration=0.6)["vs7"] for f in tfs])
    assert np.all(resp > 0), resp
    assert 0 < int(np.argmax(resp)) < len(tfs) - 1, resp
    assert log_parabola_peak(tfs, resp) == pytest.approx(discrete_optimum_hz(), rel=0.015), resp


@pytest.mark.slow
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
