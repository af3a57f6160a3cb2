"""The true lens (sensor_core.optics) and the panorama renderer through it: the nominal lens is
today's bit for bit, a focal scale and a centre offset move what the pixels see the way the
tolerance means, and what the true lens does not light is dark."""

import math

import numpy as np
import pytest

from sensor_core import geometry
from sensor_core.optics import NOMINAL_LENS, Lens
from sensor_core.render import FisheyeRenderer
from sensor_core.scenes import Scene, _panorama_directions, make_scene
from sensor_core.trajectory import FRD_TO_CAMERA0

H = 512
DEG_PER_PX = geometry.HALF_FOV_DEG / geometry.CIRCLE_RADIUS_PX
V, U = np.mgrid[0:geometry.IMAGE_SIZE, 0:geometry.IMAGE_SIZE].astype(np.float64)
R_NOMINAL = np.hypot(U - geometry.CENTRE_PX, V - geometry.CENTRE_PX)      # px from the nominal centre


def spot_scene(az_deg: float, el_deg: float, sigma_deg: float = 1.0) -> Scene:
    x, y, z = _panorama_directions(H)
    d = geometry.direction(az_deg, el_deg)
    angle = np.rad2deg(np.arccos(np.clip(d[0] * x + d[1] * y + d[2] * z, -1.0, 1.0)))
    return Scene("spot", 0, "custom", np.exp(-0.5 * (angle / sigma_deg) ** 2).astype(np.float32))


def centroid(image: np.ndarray, threshold: float = 0.1) -> tuple[float, float]:
    w = np.where(image > threshold, image, 0.0)
    return float((w * U).sum() / w.sum()), float((w * V).sum() / w.sum())


def test_the_nominal_lens_is_geometrys_lens_exactly():
    assert NOMINAL_LENS == Lens() and NOMINAL_LENS.is_nominal
    assert np.array_equal(NOMINAL_LENS.pixel_rays(), geometry.pixel_rays())
    assert np.array_equal(NOMINAL_LENS.lit_mask(), geometry.circle_mask())
    # the fractional-position rays are the same lens: at integer positions they agree to rounding
    assert np.allclose(NOMINAL_LENS.rays_at(U, V), geometry.pixel_rays(), atol=1e-15)
    assert not Lens(1.0, (0.0, 0.5)).is_nominal and not Lens(1.001).is_nominal


@pytest.mark.parametrize("kwargs, words", [
    ({"focal_scale": float("nan")}, "focal scale"),
    ({"focal_scale": 0.5}, "focal scale"),
    ({"focal_scale": 1.3}, "focal scale"),
    ({"focal_scale": "1.0"}, "focal scale"),
    ({"centre_offset_px": (11.0, 0.0)}, "centre offset"),
    ({"centre_offset_px": (0.0, float("inf"))}, "centre offset"),
    ({"centre_offset_px": (1.0,)}, "centre offset"),
    ({"centre_offset_px": "ab"}, "centre offset"),
])
def test_a_lens_outside_its_tolerances_is_refused_with_a_sentence(kwargs, words):
    with pytest.raises(ValueError, match=words):
        Lens(**kwargs)


def test_a_longer_angle_per_pixel_darkens_the_rim_and_widens_every_angle():
    lens = Lens(focal_scale=1.02)
    lit = lens.lit_mask()
    rim = geometry.CIRCLE_RADIUS_PX / 1.02                    # 117.6 px: the true field's edge
    assert np.all(lit[R_NOMINAL <= rim - 0.01])
    assert not np.any(lit[R_NOMINAL > rim + 0.01])
    # every lit pixel sees 1.02 times its nominal off-axis angle, in the same direction
    rays, nominal = lens.pixel_rays()[lit], geometry.pixel_rays()[lit]
    true_angle = np.arccos(np.clip(rays[:, 0], -1, 1))
    nominal_angle = np.arccos(np.clip(nominal[:, 0], -1, 1))
    assert np.allclose(true_angle, 1.02 * nominal_angle, atol=1e-12)
    side = nominal[:, 1:] / np.maximum(np.linalg.norm(nominal[:, 1:], axis=1, keepdims=True), 1e-300)
    true_side = rays[:, 1:] / np.maximum(np.linalg.norm(rays[:, 1:], axis=1, keepdims=True), 1e-300)
    far = nominal_angle > 1e-3
    assert np.allclose(side[far], true_side[far], atol=1e-12)


def test_a_centre_offset_moves_the_rays_with_the_centre():
    lens = Lens(centre_offset_px=(1.0, -2.0))
    # pixel (u, v) of the offset lens looks where the nominal lens's (u - 1, v + 2) does
    assert np.allclose(lens.rays_at(U, V), NOMINAL_LENS.rays_at(U - 1.0, V + 2.0), atol=1e-15)
    lit = lens.lit_mask()
    r_true = np.hypot(U - (geometry.CENTRE_PX + 1.0), V - (geometry.CENTRE_PX - 2.0))
    assert np.array_equal(lit, geometry.circle_mask() & (r_true <= geometry.CIRCLE_RADIUS_PX))


# --- the panorama renderer through a lens -----------------------------------------------------------


@pytest.fixture(scope="module")
def scene_a():
    return make_scene("A", seed=2, height=H)


@pytest.mark.slow
def test_the_panorama_renderer_with_the_nominal_lens_is_todays_bit_for_bit(scene_a):
    r = geometry.rotation_matrix(np.array([0.3, -0.5, 0.8]), 0.7)
    today = FisheyeRenderer(scene_a)
    for lens in (None, NOMINAL_LENS, Lens(1.0, (0.0, 0.0))):
        renderer = FisheyeRenderer(scene_a, lens=lens)
        for k in range(3):
            assert np.array_equal(renderer.render(r), today.render(r))


@pytest.mark.slow
def test_render_pose_is_render_of_the_panorama_view_bit_for_bit(scene_a):
    # a rotation-only pose: the attitude C = D R D (sensor_core.trajectory), so camera_to_ned = C D = D R
    r = geometry.rotation_matrix(np.array([-0.2, 0.9, 0.4]), 1.3)
    camera_to_ned = FRD_TO_CAMERA0 @ r
    a, b = FisheyeRenderer(scene_a), FisheyeRenderer(scene_a)
    assert np.array_equal(a.render_pose(camera_to_ned, np.array([3.0, -1.0, -2.0])), b.render(r))
    assert a.median_depth() == math.inf


def test_the_panorama_renderer_darkens_what_the_true_lens_does_not_light():
    white = Scene("white", 0, "custom", np.ones((128, 256), np.float32))
    lens = Lens(focal_scale=1.02, centre_offset_px=(2.0, 0.0))
    image = FisheyeRenderer(white, lens=lens).render(np.eye(3))
    lit = lens.lit_mask()
    assert np.all(image[~lit] == 0.0)
    assert np.allclose(image[lit], 1.0, atol=1e-5)
    assert (~lit & geometry.circle_mask()).sum() > 500          # a crescent the nominal circle would light


def test_a_spot_is_seen_at_the_true_angle_through_a_longer_angle_per_pixel():
    scene = spot_scene(30.0, 0.0)
    nominal = centroid(FisheyeRenderer(scene).render(np.eye(3)))
    wide = centroid(FisheyeRenderer(scene, lens=Lens(focal_scale=1.02)).render(np.eye(3)))
    # the pipeline reads pixels with the nominal lens: it places the spot at 30 / 1.02 deg
    assert (nominal[0] - geometry.CENTRE_PX) * DEG_PER_PX == pytest.approx(30.0, abs=0.2)
    assert (wide[0] - geometry.CENTRE_PX) * DEG_PER_PX * 1.02 == pytest.approx(30.0, abs=0.2)
    assert wide[0] < nominal[0] - 0.6                           # 0.76 px nearer the centre


@pytest.mark.slow
def test_a_centre_offset_of_one_pixel_shifts_the_image_one_pixel_right(scene_a):
    r = geometry.rotation_matrix(np.array([0.1, 0.4, -0.9]), 2.1)
    nominal = FisheyeRenderer(scene_a).render(r)
    shifted = FisheyeRenderer(scene_a, lens=Lens(centre_offset_px=(1.0, 0.0))).render(r)
    both = geometry.circle_mask()[:, :-1] & Lens(centre_offset_px=(1.0, 0.0)).lit_mask()[:, 1:]
    diff = np.abs(shifted[:, 1:] - nominal[:, :-1])[both]
    assert diff.max() < 1e-5                                    # the same rays, one column on
    assert np.abs(shifted[:, 1:] - nominal[:, 1:])[both].mean() > 0.02    # and it did move
