"""Scenes: reproducible, in range, statistically what their docstrings promise, isotropic on the
sphere; gratings drift at w / wavelength; the receptive-field square is where and how big it
should be."""

import cv2
import numpy as np
import pytest

from sensor_core import geometry
from sensor_core import scenes
from sensor_core.render import FisheyeRenderer
from sensor_core.scenes import (ARTIFICIAL, CALIBRATION, NATURALISTIC, SCENE_NAMES, Scene,
                                SquareStimulus, contrast_metrics, grating_scene, make_scene,
                                scene_contrast)

FPS = 350.0
MASK = geometry.circle_mask()


# ---------------------------------------------------------------------------------- identity


@pytest.mark.slow
@pytest.mark.parametrize("name", SCENE_NAMES)
def test_scene_is_a_read_only_float32_panorama_in_range(name):
    scene = make_scene(name, seed=0, height=128)
    pano = scene.panorama
    assert pano.shape == (128, 256) and pano.dtype == np.float32
    assert 0.0 <= pano.min() and pano.max() <= 1.0
    assert not pano.flags.writeable
    assert scene.name == name and scene.seed == 0
    assert np.array_equal(scene.frame, np.eye(3))
    with pytest.raises(ValueError):
        pano[0, 0] = 0.0


@pytest.mark.slow
@pytest.mark.parametrize("name", [n for n in SCENE_NAMES if n != "uniform"])
def test_same_seed_same_scene_other_seed_other_scene(name):
    first = make_scene(name, seed=5, height=128).panorama.copy()
    scenes.clear_scene_cache()                         # rebuild from scratch, not from the cache
    again = make_scene(name, seed=5, height=128).panorama
    other = make_scene(name, seed=6, height=128).panorama
    assert np.array_equal(first, again)
    assert np.mean(np.abs(first - other)) > 0.02


@pytest.mark.slow
def test_scene_does_not_depend_on_global_random_state():
    scenes.clear_scene_cache()
    np.random.seed(1)
    a = make_scene("B", seed=2, height=128).panorama.copy()
    scenes.clear_scene_cache()
    np.random.seed(99)
    np.random.random(1000)
    b = make_scene("B", seed=2, height=128).panorama
    assert np.array_equal(a, b)


@pytest.mark.slow
def test_kinds_and_groups():
    assert set(ARTIFICIAL) | set(NATURALISTIC) | set(CALIBRATION) | {"uniform"} == set(SCENE_NAMES)
    assert len(SCENE_NAMES) == len(set(SCENE_NAMES))
    for group, kind in ((ARTIFICIAL, "artificial"), (NATURALISTIC, "naturalistic"),
                        (CALIBRATION, "calibration"), (("uniform",), "uniform")):
        for name in group:
            assert make_scene(name, height=64).kind == kind


def test_unknown_scene_name_is_rejected_with_the_valid_names():
    with pytest.raises(ValueError) as err:
        make_scene("Q-nonsense")
    message = str(err.value)
    assert "Q-nonsense" in message
    for name in SCENE_NAMES:
        assert name in message


def test_bad_seed_and_height_are_rejected():
    with pytest.raises(ValueError):
        make_scene("A", seed=-1)
    with pytest.raises(ValueError):
        make_scene("A", height=10)


@pytest.mark.slow
def test_calibration_scenes_are_not_copies_of_evaluation_scenes():
    evaluation = [make_scene(n, seed=0, height=128).panorama.ravel()
                  for n in ARTIFICIAL + NATURALISTIC]
    for name in CALIBRATION:
        cal = make_scene(name, seed=0, height=128).panorama.ravel()
        for pano in evaluation:
            assert abs(np.corrcoef(cal, pano)[0, 1]) < 0.3


def test_uniform_scene_is_plain_grey():
    scene = make_scene("uniform", height=64)
    assert np.all(scene.panorama == 0.5)
    assert scene_contrast(scene)["C_RMS"] == 0.0


def test_scene_validates_its_panorama():
    with pytest.raises(ValueError):
        Scene("bad", 0, "custom", np.full((8, 16), 1.5, np.float32))
    with pytest.raises(ValueError):
        Scene("bad", 0, "custom", np.zeros((8, 8), np.float32))
    source = np.zeros((8, 16), np.float32)
    scene = Scene("copy", 0, "custom", source)
    source[0, 0] = 1.0                                  # the caller's array stays theirs ...
    assert source.flags.writeable
    assert scene.panorama[0, 0] == 0.0 and np.all(scene.panorama == 0.0)   # ... and the scene keeps its own
    assert not np.shares_memory(scene.panorama, source)
    assert not scene.panorama.flags.writeable


# ---------------------------------------------------------------------------------- statistics


def test_contrast_metrics_follow_the_paper_definitions():
    image = np.array([[0.2, 0.2, 0.6, 0.6]])
    m = contrast_metrics(image)
    assert m["mean"] == pytest.approx(0.4)
    assert m["C_RMS"] == pytest.approx(0.2 / 0.4)
    assert m["C_MAD"] == pytest.approx(0.2)
    masked = contrast_metrics(np.array([[0.2, 0.6, 9.0]]), np.array([[True, True, False]]))
    assert masked["C_MAD"] == pytest.approx(0.2)


@pytest.fixture(scope="module")
def contrasts():
    return {n: scene_contrast(make_scene(n, seed=0, height=256))
            for n in ARTIFICIAL + NATURALISTIC + CALIBRATION}


@pytest.mark.slow
def test_artificial_scenes_have_more_contrast_than_naturalistic(contrasts):
    art = [contrasts[n]["C_RMS"] for n in ARTIFICIAL]
    nat = [contrasts[n]["C_RMS"] for n in NATURALISTIC]
    assert min(art) > max(nat) + 0.1
    assert all(0.4 <= c <= 0.7 for c in art), art
    assert all(0.2 <= c <= 0.36 for c in nat), nat
    for name in NATURALISTIC:
        assert 0.3 <= contrasts[name]["mean"] <= 0.6             # mid-range mean luminance


def local_std(pano: np.ndarray, window_deg: float = 4.0) -> np.ndarray:
    k = max(3, int(round(window_deg * pano.shape[0] / 180.0))) | 1
    m = cv2.blur(pano, (k, k), borderType=cv2.BORDER_REFLECT)
    m2 = cv2.blur(pano * pano, (k, k), borderType=cv2.BORDER_REFLECT)
    return np.sqrt(np.maximum(m2 - m * m, 0.0))


@pytest.mark.parametrize("seed", [0, 1])
def test_scene_f_contrast_depends_strongly_on_azimuth_but_is_nowhere_uniform(seed):
    pano = make_scene("F", seed=seed, height=256).panorama
    ls = local_std(pano)
    lon, lat = scenes.panorama_lonlat(256)
    lon, lat = np.rad2deg(lon), np.rad2deg(lat)
    rows = np.abs(lat) < 40
    sectors = np.array([ls[rows][:, (lon >= s) & (lon < s + 30)].mean()
                        for s in range(-180, 180, 30)])
    assert sectors.max() >= 2.5 * sectors.min()
    strongest = -180 + 30 * np.argmax(sectors) + 15
    assert abs(strongest - scenes.F_SECTOR_CENTRE_DEG) <= 60
    # no region is uniform: every 10 x 10 deg patch away from the poles has some texture
    k = 256 // 18
    for y in range(k * 2, 256 - k * 2, k):
        for x in range(0, 512, k):
            assert pano[y:y + k, x:x + k].std() > 0.004


def spectral_slope(pano: np.ndarray, f_lo: float = 0.02, f_hi: float = 0.3) -> float:
    """Slope of log amplitude vs log spatial frequency (cycles/deg), radially averaged, over
    the |latitude| < 30 deg band of the panorama (where the map is nearly isotropic)."""
    height, width = pano.shape
    deg_per_px = 180.0 / height
    lat = 90.0 - 180.0 * (np.arange(height) + 0.5) / height
    strip = pano[np.abs(lat) < 30].astype(np.float64)
    strip = (strip - strip.mean()) * np.hanning(strip.shape[0])[:, None]
    amp = np.abs(np.fft.fft2(strip))
    fy = np.fft.fftfreq(strip.shape[0], d=deg_per_px)
    fx = np.fft.fftfreq(width, d=deg_per_px)
    fr = np.hypot(fy[:, None], fx[None, :])
    edges = np.geomspace(f_lo, f_hi, 12)
    centres = np.sqrt(edges[:-1] * edges[1:])
    means = [amp[(fr >= a) & (fr < b)].mean() for a, b in zip(edges[:-1], edges[1:])]
    return float(np.polyfit(np.log(centres), np.log(means), 1)[0])


@pytest.mark.parametrize("name", NATURALISTIC)
def test_naturalistic_amplitude_spectrum_falls_as_one_over_f(name):
    slope = spectral_slope(make_scene(name, seed=0, height=512).panorama)
    assert -1.5 <= slope <= -0.7, slope


def test_white_noise_would_fail_the_spectrum_check():
    rng = np.random.default_rng(0)
    assert spectral_slope(rng.random((512, 1024)).astype(np.float32)) > -0.3


def gradient_stats(image: np.ndarray, r_max: float = 0.4) -> tuple[float, float]:
    """Mean gradient magnitude and tangential / radial gradient energy near the image centre."""
    gy, gx = np.gradient(image.astype(np.float64))
    r, psi = geometry.pixel_polar()
    near = (r > 0.02) & (r < r_max)
    g_rad = gx * np.cos(psi) + gy * np.sin(psi)
    g_tan = -gx * np.sin(psi) + gy * np.cos(psi)
    return (float(np.hypot(gx, gy)[near].mean()),
            float((g_tan[near] ** 2).mean() / (g_rad[near] ** 2).mean()))


UP = geometry.rotation_matrix(np.array([0.0, 1.0, 0.0]), -np.pi / 2)      # camera looks at zenith
DOWN = geometry.rotation_matrix(np.array([0.0, 1.0, 0.0]), np.pi / 2)
BACK = geometry.rotation_matrix(np.array([0.0, 0.0, 1.0]), np.pi)


@pytest.mark.slow
@pytest.mark.parametrize("name", ARTIFICIAL + ("cal-dots", "cal-pink"))
def test_texture_is_isotropic_on_the_sphere(name):
    # looking at the zenith, the nadir or backwards the camera sees as much structure as looking
    # forward, and no radial streaks: the texture is made on the sphere, not on the panorama
    renderer = FisheyeRenderer(make_scene(name, seed=0, height=512))
    forward, _ = gradient_stats(renderer.render(np.eye(3)), r_max=0.7)
    for view in (UP, DOWN, BACK):
        image = renderer.render(view)
        strength, _ = gradient_stats(image, r_max=0.7)      # within 65 deg of the view centre
        _, anisotropy = gradient_stats(image, r_max=0.4)    # within 37 deg: around the pole
        assert 0.67 < strength / forward < 1.5
        assert 0.67 < anisotropy < 1.5


def test_naive_panorama_texture_would_fail_the_isotropy_check():
    # control: noise made on the equirectangular grid is streaked at the poles
    rng = np.random.default_rng(0)
    pano = cv2.GaussianBlur(rng.random((512, 1024)).astype(np.float32), (0, 0), 8)
    pano = np.clip((pano - pano.mean()) / pano.std() * 0.15 + 0.5, 0, 1)
    renderer = FisheyeRenderer(Scene("naive", 0, "custom", pano))
    _, anisotropy = gradient_stats(renderer.render(UP))
    assert not 0.67 < anisotropy < 1.5


# ---------------------------------------------------------------------------------- gratings


def test_grating_frame_takes_the_axis_to_the_pole():
    for axis in (geometry.axis_vector(30.0), np.array([1.0, 0, 0]), np.array([0, 0, -1.0])):
        frame = grating_scene(24.0, axis, height=64).frame
        assert np.allclose(frame @ axis, [0, 0, 1])
        assert np.allclose(frame @ frame.T, np.eye(3)) and np.linalg.det(frame) > 0


def test_grating_radiance_follows_the_formula():
    scene = grating_scene(12.0, np.array([0.0, 0.0, 1.0]), contrast=0.5, height=256)
    lon, _ = scenes.panorama_lonlat(256)
    expected = 0.5 * (1 + 0.5 * np.sin(2 * np.pi * np.rad2deg(lon) / 12.0))
    assert np.allclose(scene.panorama, expected[None, :], atol=1e-6)
    assert scene.kind == "grating" and scene.name == "grating-12"


def test_grating_whole_cycles_removes_the_seam():
    exact = grating_scene(48.0, np.array([0.0, 0.0, 1.0]), height=128)
    whole = grating_scene(48.0, np.array([0.0, 0.0, 1.0]), height=128, whole_cycles=True)
    def seam_over_steepest_step(scene):
        row = scene.panorama[0].astype(np.float64)
        return abs(row[0] - row[-1]) / np.abs(np.diff(row)).max()
    assert seam_over_steepest_step(exact) > 5.0               # 7.5 cycles: half-cycle jump
    assert seam_over_steepest_step(whole) <= 1.0
    assert whole.name == "grating-45"                         # 8 whole cycles


def dominant_frequency(series: np.ndarray) -> tuple[float, float]:
    """Frequency (Hz) of the largest non-DC FFT bin, and its power over the next largest
    bin outside its neighbours."""
    power = np.abs(np.fft.rfft(series - series.mean())) ** 2
    freqs = np.fft.rfftfreq(series.size, d=1.0 / FPS)
    k = int(np.argmax(power[1:]) + 1)
    others = np.delete(power, [0, k - 1, k, k + 1] if k + 1 < power.size else [0, k - 1, k])
    return float(freqs[k]), float(power[k] / others.max())


@pytest.mark.parametrize("wavelength, whole, rate_dps, axis_deg, pixel, min_dominance", [
    (24.0, False, 180.0, None, (119, 119), 20.0),    # yaw about +Z, frontal pixel: 7.5 Hz
    (12.0, False, 90.0, 30.0, (119, 119), 20.0),     # equatorial axis at 30 deg: 7.5 Hz
    (45.0, False, 300.0, -45.0, (150, 60), 20.0),    # 6.67 Hz at an off-centre pixel
    # 48 deg is 7.5 cycles round the axis: the phase jumps at the seam, which crosses the
    # pixel during the 600 deg turned here, so the line is less clean but in the same place
    (48.0, False, 300.0, -45.0, (150, 60), 4.0),     # 6.25 Hz
    (48.0, True, 300.0, -45.0, (150, 60), 20.0),     # whole cycles: 45 deg, 6.67 Hz
])
def test_rotating_about_the_grating_axis_gives_temporal_frequency_w_over_wavelength(
        wavelength, whole, rate_dps, axis_deg, pixel, min_dominance):
    axis = np.array([0.0, 0.0, 1.0]) if axis_deg is None else geometry.axis_vector(axis_deg)
    scene = grating_scene(wavelength, axis, height=512, whole_cycles=whole)
    used = float(scene.name.split("-", 1)[1])
    renderer = FisheyeRenderer(scene)
    frames = 700                                                       # 2 s: 0.5 Hz bins
    step = np.deg2rad(rate_dps) / FPS
    series = np.array([renderer.render(geometry.rotation_matrix(axis, step * k))[pixel]
                       for k in range(frames)])
    freq, dominance = dominant_frequency(series)
    assert freq == pytest.approx(rate_dps / used, abs=0.26)
    assert dominance > min_dominance
    assert series.max() - series.min() > 0.5                           # the grating is visible


# ---------------------------------------------------------------------------------- square


def test_lens_rays_match_geometry_at_pixel_centres():
    v, u = np.mgrid[0:geometry.IMAGE_SIZE, 0:geometry.IMAGE_SIZE].astype(np.float64)
    assert np.allclose(scenes._lens_rays(u, v), geometry.pixel_rays(), atol=1e-12)


@pytest.mark.parametrize("az, el", [(0.0, 0.0), (40.0, -20.0), (-70.0, 35.0)])
def test_square_is_centred_where_the_lens_puts_its_direction(az, el):
    stim = SquareStimulus()
    image = stim.render(az, el)
    w = image - stim.background
    w[~MASK] = 0.0
    v, u = np.mgrid[0:geometry.IMAGE_SIZE, 0:geometry.IMAGE_SIZE]
    col, row = (w * u).sum() / w.sum(), (w * v).sum() / w.sum()
    expected = geometry.ray_to_pixel(geometry.direction(az, el))
    assert col == pytest.approx(expected[0], abs=0.5)
    assert row == pytest.approx(expected[1], abs=0.5)


def test_square_size_background_and_outside():
    stim = SquareStimulus(size_deg=5.7, background=0.05, foreground=0.95)
    image = stim.render(0.0, 0.0)
    assert image.dtype == np.float32 and image.shape == (240, 240)
    assert np.all(image[~MASK] == 0.0)
    assert np.isclose(np.median(image[MASK]), 0.05)
    assert image.max() == pytest.approx(0.95, abs=1e-6)
    # at the image centre one pixel is 0.77 deg: the square covers (5.7 / 0.77)^2 ~ 55 pixels
    area = (image[MASK] - 0.05).sum() / 0.9
    px_deg = geometry.HALF_FOV_DEG / geometry.CIRCLE_RADIUS_PX
    assert area == pytest.approx((5.7 / px_deg) ** 2, rel=0.05)


@pytest.mark.parametrize("az, el", [(0.3, 0.2), (33.3, -12.1), (-80.0, 50.0), (10.0, 75.0)])
def test_square_soft_edges_match_supersampling(az, el):
    stim = SquareStimulus()
    fast = stim.render(az, el)
    reference = stim.render_supersampled(az, el, factor=8)
    diff = np.abs(fast - reference)
    mass = (reference - stim.background)[MASK].sum()
    assert diff.max() < 0.15                            # a hard-edged square would be off by ~0.5
    assert diff.sum() < 0.08 * mass
    assert abs((fast - stim.background)[MASK].sum() - mass) < 0.02 * mass


def test_square_moves_smoothly_between_pixels():
    # anti-aliasing: a sub-pixel step changes the image a little, not by whole pixels
    stim = SquareStimulus()
    a, b = stim.render(10.0, 0.0), stim.render(10.2, 0.0)
    assert 0 < np.abs(a - b).max() < 0.4
