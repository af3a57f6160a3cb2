"""The camera as sensors are (noise through the gain, mains flicker over the exposure, motion blur,
the lens and the mount) and the simulator in a world with depth: what a user flying the simulated
sensor would notice, and the ideal options giving the first releases' frames."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sensor_core.camera import FULL_SCALE_E, READ_NOISE_E, CameraModel
from sensor_core.config import EXPOSURE_S, GAIN_TARGET, NOISE_FRACTION
from sensor_core.geometry import circle_mask
from sensor_core.optics import Lens
from sensor_core.simulator import CameraOptions, SimulatedRig, SimulatedSensor, illumination_flicker
from sensor_core.trajectory import AxisSteps, BodyFrameMotion, ConstantRotation, make_trajectory
from sensor_core.world import make_world

INSIDE = circle_mask()


def _frames(camera: CameraModel, radiance: float, illumination: float = 1.0, n: int = 12) -> np.ndarray:
    image = np.full((240, 240), radiance, np.float32)
    return np.stack([camera.expose(image, illumination) for _ in range(n)]).astype(np.float64)[:, INSIDE]


def test_the_sensor_noise_grows_with_the_gain_and_the_signal_as_shot_and_read_noise_do():
    # at gain 1 and mid-range both models give the paper's 2.2 %
    for model in ("fixed", "sensor"):
        frames = _frames(CameraModel(seed=1, noise_model=model), GAIN_TARGET / 255)
        assert frames.std() == pytest.approx(NOISE_FRACTION * 255, rel=0.02), model
    # dim light at gain 8: the same mean pixel, but the sensor's noise is the gain's times the
    # fewer electrons' (read noise 10 e-, shot noise of the electrons); the fixed model's stays 5.6 DN
    dim = _frames(CameraModel(seed=2, noise_model="sensor", gain=8.0), GAIN_TARGET / 255, illumination=1 / 8)
    k = 8.0 * 255 / FULL_SCALE_E
    expected = k * math.sqrt(GAIN_TARGET / k + READ_NOISE_E ** 2)
    assert dim.mean() == pytest.approx(GAIN_TARGET, abs=0.5)
    assert dim.std() == pytest.approx(expected, rel=0.03) and dim.std() > 3.5 * NOISE_FRACTION * 255
    fixed_dim = _frames(CameraModel(seed=2, noise_model="fixed", gain=8.0), GAIN_TARGET / 255, illumination=1 / 8)
    assert fixed_dim.std() == pytest.approx(NOISE_FRACTION * 255, rel=0.02)
    # shot noise: at gain 1 a brighter pixel is noisier (variance grows with the signal)
    dark = _frames(CameraModel(seed=3, noise_model="sensor"), 40 / 255).std()
    bright = _frames(CameraModel(seed=3, noise_model="sensor"), 200 / 255).std()
    assert bright > 1.5 * dark
    assert CameraModel(noise_model="sensor").sigma_dn(200.0) == pytest.approx(bright, rel=0.03)
    with pytest.raises(ValueError, match="noise_model must be one of fixed, sensor"):
        CameraModel(noise_model="poisson")


def test_mains_flicker_is_averaged_over_the_exposure():
    """1 + depth sin(2 pi f t) over an exposure T: the mean of the light, 1 + depth sinc(fT) sin(...)."""
    flicker = illumination_flicker(0.5, 100.0, EXPOSURE_S)
    t = np.linspace(0.0, 0.05, 2001)
    peak = max(abs(flicker(x) - 1.0) for x in t)
    x = math.pi * 100.0 * EXPOSURE_S
    assert peak == pytest.approx(0.5 * math.sin(x) / x, rel=1e-3)        # 0.437 for 2.85 ms
    sub = np.linspace(-EXPOSURE_S / 2, EXPOSURE_S / 2, 4001)              # the exposure's own mean, numerically
    for centre in (0.0013, 0.0071, 0.019):
        direct = np.mean(1.0 + 0.5 * np.sin(2 * math.pi * 100.0 * (centre + sub)))
        assert flicker(centre) == pytest.approx(direct, abs=2e-4)
    assert illumination_flicker(0.2, 7.0)(0.3) == 1.0 + 0.2 * math.sin(2 * math.pi * 7.0 * 0.3)   # instantaneous


@pytest.mark.slow
def test_the_ideal_options_are_the_first_releases_camera_and_other_options_change_the_frames():
    motion = AxisSteps((-60.0, 0.0, 45.0), 0.05, -120.0)
    ideal = SimulatedRig("B", motion, cameras=2, seed=3)
    explicit = SimulatedRig("B", motion, cameras=2, seed=3, options=CameraOptions())
    for _ in range(30):
        ideal.step(), explicit.step()
        for a, b in zip(ideal.sensors, explicit.sensors):
            assert np.array_equal(a.last_frame, b.last_frame)
    assert CameraOptions().is_ideal and not CameraOptions(blur=True).is_ideal
    base = SimulatedSensor("B", ConstantRotation(20.0, 60.0), seed=1)
    base.run(3)                             # (the flicker is 1 at t = 0)
    for options in (CameraOptions(flicker_depth=0.2), CameraOptions(light=0.5), CameraOptions(noise="sensor"),
                    CameraOptions(lens=Lens(1.02)), CameraOptions(mount_error_deg=(0.0, 0.0, 1.0))):
        other = SimulatedSensor("B", ConstantRotation(20.0, 60.0), seed=1, options=options)
        other.run(3)
        assert not np.array_equal(other.last_frame, base.last_frame), options


def test_options_describe_themselves_and_refuse_what_cannot_be():
    options = CameraOptions(noise="sensor", light=0.25, flicker_hz=120.0, flicker_depth=0.3, blur=True,
                            lens=Lens(0.98, (1.0, -0.5)), mount_error_deg=(0.1, -0.2, 0.3))
    assert CameraOptions.from_description(options.describe()) == options
    for bad, match in ((dict(noise="poisson"), "noise"), (dict(light=0.0), "light"), (dict(flicker_depth=1.0), "depth"),
                       (dict(flicker_hz=-100.0), "frequency"), (dict(mount_error_deg=(0.0, 20.0, 0.0)), "mount"),
                       (dict(exposure_s=0.5), "exposure")):
        with pytest.raises(ValueError, match=match):
            CameraOptions(**bad)


@pytest.mark.slow
def test_motion_blur_averages_the_exposure_and_leaves_a_still_camera_sharp():
    still = SimulatedSensor("B", ConstantRotation(0.0, 0.0), seed=1, noise_fraction=0.0)
    still_blur = SimulatedSensor("B", ConstantRotation(0.0, 0.0), seed=1, noise_fraction=0.0,
                                 options=CameraOptions(blur=True))
    still.step(), still_blur.step()
    assert np.array_equal(still.last_frame, still_blur.last_frame)         # nothing moves: one render
    fast = BodyFrameMotion(0.0, 800.0)                                      # 2.3 deg over the exposure
    sharp = SimulatedSensor("B", fast, seed=1, noise_fraction=0.0)
    blurred = SimulatedSensor("B", fast, seed=1, noise_fraction=0.0, options=CameraOptions(blur=True))
    for _ in range(5):
        sharp.step(), blurred.step()
    assert blurred._blur_renders(fast.state(blurred.t_s)) == 12             # one render per 0.25 px of motion
    # blur smooths along the motion: the image's fine contrast drops
    def detail(frame):
        f = frame.astype(np.float64)
        return np.abs(np.diff(f, axis=0))[INSIDE[1:] & INSIDE[:-1]].mean()
    assert detail(blurred.last_frame) < 0.9 * detail(sharp.last_frame)
    # and it is the mean of the renders across the exposure
    n = 12
    t = blurred.t_s - 1 / 350
    renders = [blurred._render(fast.state(t + ((k + 0.5) / n - 0.5) * EXPOSURE_S)) for k in range(n)]
    mean = np.mean(renders, axis=0)
    assert np.abs(blurred.last_frame.astype(np.float64) - np.rint(255 * blurred.camera.gain * mean)).max() <= 1.0 + 1e-9


@pytest.mark.slow
def test_a_flight_through_the_room_has_a_truth_that_moves_and_a_v_over_d():
    world = make_world("room", "B", 0)
    flight = make_trajectory("forward", world.flight_volume)
    sensor = SimulatedSensor(world, flight, seed=0)
    truths = [sensor.step()[1] for _ in range(700)]          # 2 s: accelerating to 1 m/s
    positions = np.array([t.state.position_ned for t in truths])
    assert np.ptp(positions[:, 0]) > 0.3                      # it flies north
    last = truths[-1]
    speed = float(np.linalg.norm(last.state.velocity_ned))
    assert 0.5 < speed <= 1.0 + 1e-9
    assert 1.0 < last.median_depth_m < 3.5                    # walls 1-3 m away
    assert last.v_over_d == pytest.approx(speed / last.median_depth_m)
    # the panorama's truth has no depth: nothing it sees moves by translation
    panorama = SimulatedSensor("B", ConstantRotation(20.0, 60.0))
    assert panorama.step()[1].median_depth_m == math.inf and panorama.step()[1].v_over_d == 0.0
