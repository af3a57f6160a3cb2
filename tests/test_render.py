"""Fisheye renderer: features land where the lens geometry says, the seam and poles are clean,
the prefilter stops aliasing, and the fast path equals the straightforward math."""

import cv2
import numpy as np
import pytest

from sensor_core import geometry
from sensor_core.render import FisheyeRenderer, _pole_extension, prefilter_panorama
from sensor_core.scenes import (Scene, grating_scene, make_scene, panorama_lonlat,
                                _panorama_directions)

H = 512
DEG_PER_PX = geometry.HALF_FOV_DEG / geometry.CIRCLE_RADIUS_PX
MASK = geometry.circle_mask()


def spot_scene(az_deg: float, el_deg: float, sigma_deg: float = 1.0, height: int = H) -> Scene:
    """A Gaussian bright spot at (az, el) on black, Gaussian in true angle on the sphere."""
    x, y, z = _panorama_directions(height)
    d = geometry.direction(az_deg, el_deg)
    angle = np.rad2deg(np.arccos(np.clip(d[0] * x + d[1] * y + d[2] * z, -1.0, 1.0)))
    return Scene("spot", 0, "custom", np.exp(-0.5 * (angle / sigma_deg) ** 2).astype(np.float32))


def linear_scene(a: np.ndarray, height: int = H) -> Scene:
    """Radiance 0.5 + 0.4 (a . d): smooth everywhere on the sphere, poles and seam included."""
    x, y, z = _panorama_directions(height)
    radiance = 0.5 + 0.4 * (a[0] * x + a[1] * y + a[2] * z)
    return Scene("linear", 0, "custom", radiance.astype(np.float32))


def centroid(image: np.ndarray, threshold: float = 0.1) -> tuple[float, float]:
    """(col, row) of the bright blob."""
    w = np.where(image > threshold, image, 0.0)
    assert w.sum() > 0, "spot not in view"
    v, u = np.mgrid[0:geometry.IMAGE_SIZE, 0:geometry.IMAGE_SIZE]
    return float((w * u).sum() / w.sum()), float((w * v).sum() / w.sum())


def yaw(deg: float) -> np.ndarray:
    return geometry.rotation_matrix(np.array([0.0, 0.0, 1.0]), np.deg2rad(deg))


def test_spot_right_of_centre_lands_at_the_lens_column():
    image = FisheyeRenderer(spot_scene(30.0, 0.0)).render(np.eye(3))
    col, row = centroid(image)
    assert col == pytest.approx(geometry.CENTRE_PX + 30.0 / DEG_PER_PX, abs=0.3)   # 158.4
    assert row == pytest.approx(geometry.CENTRE_PX, abs=0.3)


def test_spot_above_horizon_appears_above_centre():
    image = FisheyeRenderer(spot_scene(0.0, 30.0)).render(np.eye(3))
    col, row = centroid(image)
    assert col == pytest.approx(geometry.CENTRE_PX, abs=0.3)
    assert row == pytest.approx(geometry.CENTRE_PX - 30.0 / DEG_PER_PX, abs=0.3)    # 80.6


def test_positive_yaw_turns_the_camera_right_so_the_world_moves_left():
    # orientation R = rotation_matrix(+Z, +20 deg) maps the camera's forward ray X to world
    # (cos 20, sin 20, 0), azimuth +20, i.e. to the right (the frame X fwd, Y right, Z up is
    # left-handed, so the right-hand rule about +Z turns forward towards +Y). A world spot at
    # azimuth +30 is then at camera ray R^T d, azimuth +10: 20 deg LEFT of where it was.
    renderer = FisheyeRenderer(spot_scene(30.0, 0.0))
    col0, _ = centroid(renderer.render(np.eye(3)))
    col1, row1 = centroid(renderer.render(yaw(20.0)))
    assert col1 < col0 - 20.0
    assert col1 == pytest.approx(geometry.CENTRE_PX + 10.0 / DEG_PER_PX, abs=0.3)   # 132.5
    assert row1 == pytest.approx(geometry.CENTRE_PX, abs=0.3)


@pytest.mark.parametrize("seed", range(4))
def test_spot_follows_world_to_camera_rotation(seed):
    rng = np.random.default_rng(seed)
    orientation = geometry.rotation_matrix(rng.standard_normal(3), rng.uniform(0, np.pi))
    # a world direction the camera sees 50 deg off-axis, anywhere around the centre
    psi = rng.uniform(-np.pi, np.pi)
    cam = np.array([np.cos(np.deg2rad(50)), np.sin(np.deg2rad(50)) * np.cos(psi),
                    np.sin(np.deg2rad(50)) * np.sin(psi)])
    world = orientation @ cam
    az = np.rad2deg(np.arctan2(world[1], world[0]))
    el = np.rad2deg(np.arcsin(world[2]))
    col, row = centroid(FisheyeRenderer(spot_scene(az, el)).render(orientation))
    expected = geometry.ray_to_pixel(orientation.T @ world)
    assert col == pytest.approx(expected[0], abs=0.4)
    assert row == pytest.approx(expected[1], abs=0.4)


def test_outside_the_image_circle_is_exactly_zero():
    scene = Scene("white", 0, "custom", np.ones((128, 256), np.float32))
    image = FisheyeRenderer(scene).render(yaw(37.0))
    assert image.dtype == np.float32 and image.shape == (geometry.IMAGE_SIZE, geometry.IMAGE_SIZE)
    assert np.all(image[~MASK] == 0.0)
    assert np.allclose(image[MASK], 1.0, atol=1e-5)


@pytest.mark.parametrize("orientation", [
    np.eye(3),
    yaw(180.0),                                                          # seam straight ahead
    geometry.rotation_matrix(np.array([0.0, 1.0, 0.0]), -np.pi / 2),     # looking at the zenith
    geometry.rotation_matrix(np.array([0.0, 1.0, 0.0]), np.pi / 2),      # looking at the nadir
    geometry.rotation_matrix(np.array([1.0, -2.0, 0.5]), 2.0),
], ids=["forward", "backward", "zenith", "nadir", "oblique"])
def test_smooth_scene_renders_to_its_analytic_value_across_seam_and_poles(orientation):
    a = np.array([0.4, -0.7, 0.59])
    a /= np.linalg.norm(a)
    image = FisheyeRenderer(linear_scene(a)).render(orientation)
    world = geometry.pixel_rays() @ orientation.T
    expected = 0.5 + 0.4 * world @ a
    assert np.abs(image - expected)[MASK].max() < 3e-3


@pytest.mark.slow
def test_longitude_seam_has_no_visible_discontinuity():
    # Looking backwards, the panorama's lon = +-180 seam runs down the middle of the image. The
    # same panorama rolled by half a turn, seen looking forwards, shows the same world without a
    # seam in view: the two images must agree at every pixel, the seam columns included.
    scene = make_scene("A", seed=3, height=H)
    rolled = Scene("A-rolled", 3, "custom", np.roll(scene.panorama, H, axis=1))
    across_seam = FisheyeRenderer(scene).render(yaw(180.0))
    no_seam = FisheyeRenderer(rolled).render(np.eye(3))
    diff = np.abs(across_seam - no_seam)
    assert diff.max() < 2e-3
    # the seam (world azimuth 180 = camera azimuth 0) lies between columns 119 and 120, where
    # the texture has real structure, so a broken wrap would show there
    assert np.abs(np.diff(no_seam[40:200, 119:121], axis=1)).mean() > 0.01


def test_rendering_is_deterministic():
    scene = make_scene("D", seed=1, height=256)
    r = geometry.rotation_matrix(np.array([0.2, 0.9, -0.3]), 1.1)
    first = FisheyeRenderer(scene).render(r)
    renderer = FisheyeRenderer(scene)
    assert np.array_equal(renderer.render(r), first)
    assert np.array_equal(renderer.render(r), first)


@pytest.mark.slow
def test_render_sequence_stacks_frames():
    renderer = FisheyeRenderer(make_scene("B", seed=0, height=256))
    rots = [yaw(k) for k in (0.0, 5.0, 10.0)]
    frames = renderer.render_sequence(rots)
    assert frames.shape == (3, geometry.IMAGE_SIZE, geometry.IMAGE_SIZE)
    assert np.array_equal(frames[2], renderer.render(rots[2]))


def reference_render(renderer: FisheyeRenderer, orientation: np.ndarray) -> np.ndarray:
    """The straightforward float64 math, on the renderer's own prefiltered panorama."""
    pano = renderer.prefiltered
    height, width = pano.shape
    d = geometry.pixel_rays() @ (renderer.scene.frame @ orientation).T
    lon = np.arctan2(d[..., 1], d[..., 0])
    lat = np.arcsin(np.clip(d[..., 2], -1, 1))
    map_x = ((lon + np.pi) / (2 * np.pi) * width - 0.5).astype(np.float32)
    map_y = np.clip((np.pi / 2 - lat) / np.pi * height - 0.5, 0, height - 1).astype(np.float32)
    image = cv2.remap(np.ascontiguousarray(pano), map_x, map_y, cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_WRAP)
    return np.where(MASK, image, 0.0)


def test_fast_path_matches_reference_including_scene_frame():
    # a grating has a non-identity frame: pano_dir = frame @ orientation @ ray
    scene = grating_scene(24.0, geometry.axis_vector(35.0), height=H)
    renderer = FisheyeRenderer(scene)
    for seed in range(3):
        rng = np.random.default_rng(seed)
        r = geometry.rotation_matrix(rng.standard_normal(3), rng.uniform(0, np.pi))
        diff = np.abs(renderer.render(r) - reference_render(renderer, r))
        # the reference clamps rows at the poles instead of continuing over them
        assert np.median(diff[MASK]) < 1e-4
        assert np.percentile(diff[MASK], 99.9) < 5e-3


# An independent reference for a handful of pixels: the lens of docs/conventions.md section 3 and the panorama layout of
# the scenes module's docstring written out here, and a bilinear look-up by hand (no pixel_rays, no
# cv2.remap, no prefiltered copy). The panorama is a sum of spherical harmonics, Re((d.e1 + i d.e2)^l)
# for orthonormal e1, e2 (harmonic polynomials, so each term is a pure degree-l harmonic); a Gaussian
# blur of sigma on the sphere scales a degree-l harmonic by exp(-l (l + 1) sigma^2 / 2), which is how
# much the renderer's 0.35 deg prefilter may change each term.
HARMONICS = [  # (amplitude, degree, e1, e2)
    (0.20, 12, (0.6, 0.0, 0.8), (0.0, 1.0, 0.0)),
    (0.15, 7, (0.0, 0.8, -0.6), (1.0, 0.0, 0.0)),
    (0.10, 3, (0.0, 0.0, 1.0), (0.6, -0.8, 0.0)),
]
PREFILTER_SIGMA_RAD = np.deg2rad(0.35)
LENS_PIXELS = [(119, 119), (120, 120), (150, 100), (200, 119), (60, 180), (90, 210), (200, 40), (10, 119),
               (119, 3), (2, 119), (237, 119), (119, 238), (35, 35)]      # (col, row); the last five > 90 deg


def harmonic_texture(d: np.ndarray, blur_sigma_rad: float = 0.0) -> np.ndarray:
    value = 0.5
    for amplitude, degree, e1, e2 in HARMONICS:
        gain = np.exp(-degree * (degree + 1) * blur_sigma_rad ** 2 / 2)
        value = value + gain * amplitude * np.real((d @ np.array(e1) + 1j * (d @ np.array(e2))) ** degree)
    return value


def spec_lens_ray(u: int, v: int) -> np.ndarray:
    """docs/conventions.md section 3: r = hypot(u - c, v - c) / 120, theta = r 92.5 deg, psi = atan2(v - c, u - c), c = 119.5."""
    r = np.hypot(u - 119.5, v - 119.5) / 120
    theta, psi = np.deg2rad(r * 92.5), np.arctan2(v - 119.5, u - 119.5)
    return np.array([np.cos(theta), np.sin(theta) * np.cos(psi), -np.sin(theta) * np.sin(psi)])


def bilinear_lookup(pano: np.ndarray, d: np.ndarray) -> float:
    """Column x holds longitude -180 + 360 (x + 1/2) / W, row y latitude 90 - 180 (y + 1/2) / H."""
    height, width = pano.shape
    lon, lat = np.arctan2(d[1], d[0]), np.arcsin(d[2])
    x = (lon + np.pi) / (2 * np.pi) * width - 0.5
    y = (np.pi / 2 - lat) / np.pi * height - 0.5
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    fx, fy = x - x0, y - y0
    assert 0 <= y0 < height - 1                       # the chosen pixels keep away from the poles
    p = lambda row, col: float(pano[row, col % width])    # noqa: E731  (longitude wraps)
    return ((1 - fy) * ((1 - fx) * p(y0, x0) + fx * p(y0, x0 + 1))
            + fy * ((1 - fx) * p(y0 + 1, x0) + fx * p(y0 + 1, x0 + 1)))


def quaternion_rotation(w, x, y, z) -> np.ndarray:
    w, x, y, z = np.array([w, x, y, z]) / np.linalg.norm([w, x, y, z])
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("orientation", [np.eye(3), quaternion_rotation(0.9, 0.2, -0.3, 0.25)],
                         ids=["forward", "oblique"])
def test_pixels_show_the_panorama_where_the_spec_lens_points(orientation):
    lon = np.deg2rad(-180 + 360 * (np.arange(2 * H) + 0.5) / (2 * H))
    lat = np.deg2rad(90 - 180 * (np.arange(H) + 0.5) / H)
    d = np.stack([np.cos(lat)[:, None] * np.cos(lon), np.cos(lat)[:, None] * np.sin(lon),
                  np.broadcast_to(np.sin(lat)[:, None], (H, 2 * H))], axis=-1)
    pano = harmonic_texture(d).astype(np.float32)
    image = FisheyeRenderer(Scene("harmonics", 0, "custom", pano)).render(orientation)
    # the most the prefilter may change a value (plus 1e-4 for bilinear interpolation on 0.35 deg
    # rows and float32)
    prefilter_bound = sum(a * (1 - np.exp(-l * (l + 1) * PREFILTER_SIGMA_RAD ** 2 / 2)) for a, l, _, _ in HARMONICS)
    assert 5e-4 < prefilter_bound < 1e-3                # 0.76e-3
    looked_up = []
    for u, v in LENS_PIXELS:
        world = orientation @ spec_lens_ray(u, v)          # orientation: camera to world
        looked_up.append(bilinear_lookup(pano, world))
        assert abs(image[v, u] - looked_up[-1]) <= prefilter_bound + 1e-4, (u, v)
        # with the prefilter's attenuation of each harmonic the analytic value is closer still
        assert abs(image[v, u] - harmonic_texture(world, PREFILTER_SIGMA_RAD)) <= 2e-4, (u, v)
    assert np.ptp(looked_up) > 0.3                      # the pixels sample real structure
    assert image[34, 34] == 0.0 and image[0, 0] == 0.0  # r = 1.007 and 1.41: outside the image circle


def test_prefilter_removes_texture_finer_than_the_pixels():
    # 0.6 deg stripes (finer than the 0.77 deg pixels) would alias into coarse moire patterns;
    # prefiltered they render as near-uniform grey, while 12 deg stripes keep their contrast.
    fine = grating_scene(0.6, np.array([0.0, 0.0, 1.0]), height=1024)
    coarse = grating_scene(12.0, np.array([0.0, 0.0, 1.0]), height=1024)
    view = geometry.rotation_matrix(np.array([0.0, 1.0, 0.0]), np.deg2rad(-20.0))
    band = MASK & (np.abs(np.arange(240) - geometry.CENTRE_PX)[:, None] < 60)
    fine_std = FisheyeRenderer(fine).render(view)[band].std()
    coarse_std = FisheyeRenderer(coarse).render(view)[band].std()
    unfiltered_std = FisheyeRenderer(fine, prefilter_sigma_deg=0.0).render(view)[band].std()
    assert coarse_std > 0.25
    assert fine_std < 0.03
    assert unfiltered_std > 0.1          # without the prefilter the fine grating aliases


def test_prefilter_blurs_by_the_same_angle_at_every_latitude():
    # a 2 deg spot blurred by 0.35 deg keeps its angular size at the equator and near the pole,
    # and over the pole (the rows beyond it are the rows half a turn away)
    sigma = 2.0
    expected_peak = sigma ** 2 / (sigma ** 2 + 0.35 ** 2)      # 2-D Gaussian convolution
    for el in (0.0, 70.0, 88.5):          # 88.5: the spot straddles the pole
        filtered = prefilter_panorama(spot_scene(0.0, el, sigma, height=1024).panorama)
        assert filtered.max() == pytest.approx(expected_peak, rel=0.03)
    lon, _ = panorama_lonlat(256)
    ring = np.broadcast_to(np.sin(3 * lon).astype(np.float32) * 0.4 + 0.5, (256, 512))
    filtered = prefilter_panorama(ring)
    assert np.allclose(filtered[128], ring[128], atol=1e-3)    # smooth in longitude: unchanged
    assert abs(filtered[0] - 0.5).max() < 0.05                 # the pole row goes to its mean


def test_rows_beyond_the_poles_continue_the_sphere():
    # the row k rows above the top is the panorama at latitude 90 + (k - 1/2) row heights, i.e.
    # latitude 90 - (k - 1/2) rows half a turn round: check against the analytic linear scene
    height, rows = 64, 8
    a = np.array([0.6, 0.3, 0.74])
    scene = linear_scene(a / np.linalg.norm(a), height=height)
    top, bottom = _pole_extension(scene.panorama, rows)
    lon, _ = panorama_lonlat(height)
    dlat = np.pi / height
    for block, lat in ((top, np.pi / 2 + dlat * (np.arange(rows, 0, -1) - 0.5)),
                       (bottom, -np.pi / 2 - dlat * (np.arange(1, rows + 1) - 0.5))):
        d = np.stack([np.cos(lat)[:, None] * np.cos(lon), np.cos(lat)[:, None] * np.sin(lon),
                      np.broadcast_to(np.sin(lat)[:, None], (rows, lon.size))], axis=-1)
        expected = 0.5 + 0.4 * d @ (a / np.linalg.norm(a))
        assert np.allclose(block, expected, atol=1e-5)


def test_the_renderers_atan2_is_within_its_stated_error_in_every_quadrant():
    """The polynomial atan2 the renderer uses instead of numpy's (slow without AVX-512): within
    2.7e-7 rad plus float32 rounding (6e-7 in all), on the axes, the diagonals and everywhere between."""
    from sensor_core.render import atan2_f32
    angles = np.concatenate([np.linspace(-np.pi, np.pi, 200_001), np.arange(-4, 5) * np.pi / 4])
    for radius in (1e-3, 1.0, 250.0):
        y = (radius * np.sin(angles)).astype(np.float32)
        x = (radius * np.cos(angles)).astype(np.float32)
        out = np.empty_like(x)
        atan2_f32(y, x, out)
        exact = np.arctan2(y.astype(np.float64), x.astype(np.float64))
        diff = np.abs(out - exact)
        diff = np.minimum(diff, 2 * np.pi - diff)              # +-pi are the same direction
        assert diff.max() < 6e-7, (radius, float(diff.max()))
    out = np.empty(1, np.float32)
    atan2_f32(np.zeros(1, np.float32), np.zeros(1, np.float32), out)
    assert out[0] == 0.0                                       # the origin: no NaN
