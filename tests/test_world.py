"""Worlds with depth (sensor_core.world): what a flying camera should see. The panorama world is
today's renderer bit for bit; distances are right; parallax is exact (a surface point seen from one
pose is where the geometry puts it from another, with its radiance); a translation's image motion
has the size v / D and the right sign; the field's horizon is at elevation 0 with the panorama
above it; the true lens moves what the pixels see; edges and textures do not alias (a brute-force
supersampled reference, and no popping under slow motion); the worlds are deterministic, keep
their flight volumes clear, and carry their scene's texture statistics."""

import json
import math

import cv2
import numpy as np
import pytest

from sensor_core import geometry, world
from sensor_core.optics import Lens
from sensor_core.render import FisheyeRenderer, prefilter_panorama
from sensor_core.scenes import make_scene
from sensor_core.trajectory import FRD_TO_CAMERA0, UNBOUNDED, VehicleState
from sensor_core.world import (WORLD_NAMES, GeometryWorld, PanoramaWorld, WorldRenderer, make_world,
                               sub_footprint)

MASK = geometry.circle_mask()
DEG_PER_PX = geometry.HALF_FOV_DEG / geometry.CIRCLE_RADIUS_PX
RAD_PER_PX = math.radians(DEG_PER_PX)
SKY, GROUND, NORTH_WALL, FLOOR, CEILING = world._SKY, world._GROUND, world._NORTH, world._FLOOR, world._CEILING


def attitude(yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Body (FRD) to NED, ZYX Euler angles: yaw from north to the east, pitch nose up, roll right wing down."""
    y, p, r = np.radians([yaw_deg, pitch_deg, roll_deg])
    rz = np.array([[np.cos(y), -np.sin(y), 0], [np.sin(y), np.cos(y), 0], [0, 0, 1]])
    ry = np.array([[np.cos(p), 0, np.sin(p)], [0, 1, 0], [-np.sin(p), 0, np.cos(p)]])
    rx = np.array([[1, 0, 0], [0, np.cos(r), -np.sin(r)], [0, np.sin(r), np.cos(r)]])
    return rz @ ry @ rx


def camera(yaw_deg: float = 0.0, pitch_deg: float = 0.0, roll_deg: float = 0.0) -> np.ndarray:
    """Camera 0's rotation to NED for a body attitude (trajectory.VehicleState.camera_to_ned)."""
    state = VehicleState(0.0, np.zeros(3), np.zeros(3), np.zeros(3), attitude(yaw_deg, pitch_deg, roll_deg),
                         np.zeros(3), math.nan, 0.0)
    return state.camera_to_ned(0)


def fibonacci_directions(n: int) -> np.ndarray:
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    phi = np.pi * (1 + 5 ** 0.5) * k
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)


def bilinear(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    u0, v0 = np.floor(u).astype(int), np.floor(v).astype(int)
    fu, fv = u - u0, v - v0
    a = image[v0, u0] * (1 - fu) + image[v0, u0 + 1] * fu
    b = image[v0 + 1, u0] * (1 - fu) + image[v0 + 1, u0 + 1] * fu
    return a * (1 - fv) + b * fv


def edge_pixels(renderer: WorldRenderer) -> np.ndarray:
    """bool (240, 240): the pixels the last render supersampled."""
    flagged = np.zeros(geometry.IMAGE_SIZE ** 2, bool)
    flagged[renderer._tpix[renderer._flagged[:renderer.last_supersampled]]] = True
    return flagged.reshape(geometry.IMAGE_SIZE, geometry.IMAGE_SIZE)


@pytest.fixture(scope="module")
def room():
    return make_world("room", "A", 0)


@pytest.fixture(scope="module")
def field():
    return make_world("field", "A", 0)


@pytest.fixture(scope="module")
def corridor():
    return make_world("corridor", "D", 0)


# --- the panorama world -------------------------------------------------------------------------


@pytest.mark.slow
def test_the_panorama_world_is_todays_renderer_bit_for_bit():
    w = make_world("panorama", "B", 3)
    assert isinstance(w, PanoramaWorld) and w.flight_volume == UNBOUNDED
    renderer = w.renderer()
    assert isinstance(renderer, FisheyeRenderer) and renderer.world is w
    today = FisheyeRenderer(make_scene("B", 3))
    rng = np.random.default_rng(5)
    for _ in range(4):
        q = rng.normal(size=3)
        r = geometry.rotation_matrix(q / np.linalg.norm(q), rng.uniform(0, 2 * np.pi))
        c = FRD_TO_CAMERA0 @ r @ FRD_TO_CAMERA0                 # the attitude of a rotation-only pose
        state = VehicleState(0.0, rng.normal(size=3), np.zeros(3), np.zeros(3), c, np.zeros(3), math.nan, 0.0)
        frame = renderer.render_pose(state.camera_to_ned(0), state.position_ned)
        assert np.array_equal(frame, today.render(r))
        assert renderer.median_depth() == math.inf
    assert renderer.sibling().median_depth() == math.inf


def test_a_scene_object_makes_a_panorama_world_of_it():
    scene = make_scene("C", 1, height=256)
    w = make_world("panorama", scene=scene, seed=1)
    assert w.scene is scene and w.describe()["scene"] == "C"


# --- names, determinism, the flight volumes ----------------------------------------------------


@pytest.mark.parametrize("args, choices", [(("cave",), WORLD_NAMES), (("room", "Z"), ("A", "F", "uniform")),
                                           (("field", 3), ("A", "F"))])
def test_unknown_worlds_and_scenes_are_refused_naming_the_choices(args, choices):
    with pytest.raises(ValueError) as info:
        make_world(*args)
    assert all(c in str(info.value) for c in choices)


def test_the_flight_volume_of_a_world_is_known_by_its_name():
    for name in WORLD_NAMES:
        assert world.flight_volume(name) == make_world(name, "uniform", 0).flight_volume
    with pytest.raises(ValueError, match="field"):
        world.flight_volume("cave")


def test_a_negative_seed_is_refused():
    with pytest.raises(ValueError, match="seed"):
        make_world("room", "A", -1)


@pytest.mark.slow
def test_the_same_name_scene_and_seed_build_the_same_world_and_frames(field):
    again = make_world("field", "A", 0)
    assert json.dumps(field.describe()) == json.dumps(again.describe())
    pose = (camera(40.0, 10.0, -5.0), np.array([1.0, -2.0, -1.2]))
    assert np.array_equal(field.renderer().render_pose(*pose), again.renderer().render_pose(*pose))
    other = make_world("field", "A", 1)
    assert other.describe()["dimensions"]["objects"] != field.describe()["dimensions"]["objects"]


@pytest.mark.parametrize("name", ["room", "corridor", "field"])
def test_nothing_solid_is_near_the_flight_volume(name):
    w = make_world(name, "A", 0)
    assert isinstance(w, GeometryWorld)
    json.dumps(w.describe())                                    # JSON-able
    assert set(w.describe()) >= {"name", "scene", "seed", "dimensions", "flight_volume"}
    vol = w.flight_volume
    renderer = w.renderer()
    directions = fibonacci_directions(4000)
    nearest = math.inf
    for corner in np.array(np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1])).reshape(3, -1).T:
        p = vol.centre + corner * vol.half_extent
        _, dist, sid = renderer.render_rays(np.diag([1.0, 1.0, 1.0]), p, directions)
        nearest = min(nearest, dist.min())
        if name == "field":                                     # the objects keep 1.5 m away
            assert dist[sid >= world._FIRST_OBJECT].min() > world.FIELD_CLEARANCE_M
    assert nearest > {"room": 0.9, "corridor": 0.65, "field": 0.65}[name]


def test_the_field_places_poles_trees_and_walls_as_described(field):
    objects = field.describe()["dimensions"]["objects"]
    kinds = [o["kind"] for o in objects]
    assert kinds.count("pole") == world.FIELD_POLES and kinds.count("tree") == world.FIELD_TREES
    assert 1 <= kinds.count("wall") <= 2
    for o in objects:
        if o["kind"] == "pole":
            assert 0.05 <= o["radius_m"] <= 0.1 and 3 <= o["height_m"] <= 10
        elif o["kind"] == "tree":
            assert 0.15 <= o["radius_m"] <= 0.35 and 3 <= o["height_m"] <= 10


# --- depth ---------------------------------------------------------------------------------------


def test_the_room_centre_sees_the_north_wall_at_2_5_m_on_the_optical_axis(room):
    renderer = room.renderer()
    p = np.array([0.0, 0.0, -1.3])
    _, dist, sid = renderer.render_rays(camera(), p, np.array([[1.0, 0.0, 0.0]]))
    assert dist[0] == pytest.approx(2.5, abs=1e-12) and sid[0] == NORTH_WALL
    renderer.render_pose(camera(), p)
    centre = renderer.depth_image()[119:121, 119:121]          # the four pixels around the axis, 0.38 deg off
    assert np.allclose(centre, 2.5 / np.cos(np.radians(0.5 * math.sqrt(2) * DEG_PER_PX)), rtol=1e-6)
    # looking down from 1.3 m the floor is 1.3 m away, looking up the ceiling 1.5 m
    renderer.render_pose(camera(pitch_deg=-90.0), p)
    assert renderer.depth_image()[119:121, 119:121] == pytest.approx(1.3, rel=1e-4)
    assert np.all(renderer.surface_image()[100:140, 100:140] == FLOOR)
    renderer.render_pose(camera(pitch_deg=90.0), p)
    assert renderer.depth_image()[119:121, 119:121] == pytest.approx(1.5, rel=1e-4)
    assert np.all(renderer.surface_image()[100:140, 100:140] == CEILING)


def test_the_median_depth_is_the_median_of_the_surfaces_seen(room, field):
    for w, pose in ((room, (camera(30.0, 10.0), np.array([0.5, 0.3, -1.2]))),
                    (field, (camera(0.0, -60.0), np.array([0.0, 0.0, -1.5]))),
                    (field, (camera(0.0, 0.0), np.array([0.0, 0.0, -1.5])))):
        renderer = w.renderer()
        renderer.render_pose(*pose)
        depth = renderer.depth_image()[MASK]
        surfaces = depth[np.isfinite(depth)]
        assert renderer.median_depth() == pytest.approx(np.median(surfaces), rel=0.02)
    # looking level in the field about half the circle is sky, which moves nothing by translation: left out
    assert np.isinf(depth).mean() > 0.3
    assert renderer.median_depth() < np.median(depth)


# --- parallax and flow -----------------------------------------------------------------------


def test_parallax_is_exact(room):
    renderer = room.renderer()
    pa, ma = np.array([0.2, -0.1, -1.3]), camera(25.0, 5.0, 2.0)
    pb, mb = pa + np.array([0.05, 0.1, -0.03]), camera(31.0, 2.0, -3.0)
    image_a = renderer.render_pose(ma, pa)
    depth_a = renderer.depth_image()
    image_b = renderer.render_pose(mb, pb)
    rng = np.random.default_rng(0)
    rows, cols = np.nonzero(MASK & (geometry.circle_mask() & (np.hypot(*np.mgrid[-119.5:120.5, -119.5:120.5]) < 80)))
    pick = rng.choice(rows.size, 600, replace=False)
    rows, cols = rows[pick], cols[pick]
    rays_a = geometry.pixel_rays()[rows, cols]
    points = pa + depth_a[rows, cols, None] * (rays_a @ ma.T)          # the surface points camera a saw
    rays_b = (points - pb) @ mb                                        # the same points from camera b
    value_a, _, sid_a = renderer.render_rays(ma, pa, rays_a)
    value_b, dist_b, sid_b = renderer.render_rays(mb, pb, rays_b)
    assert np.array_equal(sid_a, sid_b)
    assert np.allclose(dist_b, np.linalg.norm(points - pb, axis=1), rtol=1e-9)
    # the same radiance, within the texture filter's change with distance and incidence
    assert np.median(np.abs(value_b - value_a)) < 2e-3
    assert np.percentile(np.abs(value_b - value_a), 95) < 0.02
    # in the images: camera b's image at the projection of each point (bilinear between pixels)
    uv = geometry.ray_to_pixel(rays_b)
    ok = (uv.min(axis=1) > 1) & (uv.max(axis=1) < 238) & ~edge_pixels(renderer)[rows, cols]
    seen_b = bilinear(image_b, uv[ok, 0], uv[ok, 1])
    error = np.abs(seen_b - image_a[rows, cols][ok])
    # ... against the projection of a camera that only turned (the world at infinity)
    uv_far = geometry.ray_to_pixel((rays_a @ ma.T) @ mb)
    error_far = np.abs(bilinear(image_b, uv_far[ok, 0], uv_far[ok, 1]) - image_a[rows, cols][ok])
    assert np.median(error) < 0.02                              # scene A's edges: image interpolation
    assert np.median(error) < 0.2 * np.median(error_far)


def _lucas_kanade_shift(a: np.ndarray, b: np.ndarray, region) -> tuple[float, float]:
    """The image motion (du, dv) px from a to b over region: one Gauss-Newton step (small shifts)
    on both images blurred by 2 px, so that the central differences are the true gradients (on the
    textures' finest detail they read 15 % low, and the shift as much too high)."""
    a, b = cv2.GaussianBlur(a, (0, 0), 2.0), cv2.GaussianBlur(b, (0, 0), 2.0)
    gu = 0.5 * (np.roll(a, -1, 1) - np.roll(a, 1, 1))
    gv = 0.5 * (np.roll(a, -1, 0) - np.roll(a, 1, 0))
    gt = b - a
    g = np.array([[np.sum(gu[region] ** 2), np.sum(gu[region] * gv[region])],
                  [np.sum(gu[region] * gv[region]), np.sum(gv[region] ** 2)]])
    rhs = -np.array([np.sum(gu[region] * gt[region]), np.sum(gv[region] * gt[region])])
    du, dv = np.linalg.solve(g, rhs)
    return float(du), float(dv)


@pytest.mark.slow
def test_a_translation_moves_a_wall_by_v_over_d_the_other_way(corridor):
    # the corridor's east wall 1 m away, seen at 90 deg from the direction of travel: the camera
    # looks east and moves 1 cm north, to its left; the wall slides right (+u) by 0.01 / 1 rad
    renderer = corridor.renderer()
    p = np.array([0.0, 0.0, -1.3])
    before = renderer.render_pose(camera(yaw_deg=90.0), p).astype(np.float64)
    depth = renderer.depth_image()[119:121, 119:121].mean()
    assert depth == pytest.approx(1.0, rel=1e-3)
    after = renderer.render_pose(camera(yaw_deg=90.0), p + np.array([0.01, 0.0, 0.0])).astype(np.float64)
    region = np.zeros(MASK.shape, bool)
    region[105:135, 105:135] = True
    du, dv = _lucas_kanade_shift(before, after, region)
    assert du == pytest.approx(0.01 / depth / RAD_PER_PX, rel=0.05)          # 0.74 px
    assert abs(dv) < 0.05 * abs(du)


def test_moving_east_beside_the_room_wall_shifts_its_texture_west_by_v_over_d(room):
    renderer = room.renderer()
    p = np.array([0.0, 0.0, -1.3])
    before = renderer.render_pose(camera(), p).astype(np.float64)      # facing the north wall, 2.5 m
    after = renderer.render_pose(camera(), p + np.array([0.0, 0.01, 0.0])).astype(np.float64)
    region = np.zeros(MASK.shape, bool)
    region[100:140, 100:140] = True
    du, dv = _lucas_kanade_shift(before, after, region)
    # the texture moves left (west, -u) by 0.01 m / 2.5 m = 4 mrad = 0.30 px
    assert du == pytest.approx(-0.01 / 2.5 / RAD_PER_PX, rel=0.05)
    assert abs(dv) < 0.05 * abs(du)


# --- the field: horizon and sky ------------------------------------------------------------------


def test_the_fields_horizon_is_at_elevation_0_and_the_sky_above_is_the_panorama(field):
    renderer = field.renderer()
    m, p = camera(yaw_deg=15.0), np.array([0.0, 0.0, -1.5])
    image = renderer.render_pose(m, p)
    ids = renderer.surface_image()
    elevation = np.degrees(np.arcsin(-(geometry.pixel_rays() @ m.T)[..., 2]))      # NED: up is -z
    free = MASK & (ids < world._FIRST_OBJECT)
    assert np.all(ids[free & (elevation > 0.05)] == SKY)
    assert np.all(ids[free & (elevation < -0.05)] == GROUND)
    assert np.all(np.isinf(renderer.depth_image()[free & (elevation > 0.05)]))
    # the sky is the scene's panorama at infinity, as the panorama renderer draws it
    panorama = FisheyeRenderer(field.scene).render(FRD_TO_CAMERA0 @ m)
    sky = free & (elevation > 1.0) & ~edge_pixels(renderer)
    assert sky.sum() > 15000
    diff = np.abs(image - panorama)[sky]
    assert np.median(diff) < 1e-4 and np.percentile(diff, 99) < 0.01
    # and the ground under the camera is 1.5 m below it
    renderer.render_pose(camera(pitch_deg=-90.0), p)
    assert renderer.depth_image()[119:121, 119:121] == pytest.approx(1.5, rel=1e-4)


# --- the true lens in a world --------------------------------------------------------------------


def test_a_longer_angle_per_pixel_darkens_the_rim_and_sees_the_crease_at_the_true_angle(room):
    p = np.array([0.0, 0.0, -1.3])
    lens = Lens(focal_scale=1.02)
    nominal, wide = room.renderer(), room.renderer(lens)
    image = wide.render_pose(camera(), p)
    assert np.all(image[~lens.lit_mask()] == 0.0)
    assert np.all(image[MASK & (np.hypot(*np.mgrid[-119.5:120.5, -119.5:120.5]) > 120 / 1.02 + 0.01)] == 0.0)
    # the crease of the north wall and the ceiling, straight ahead and up: 1.5 m above the camera
    # 2.5 m away, 30.96 deg; the wide lens shows it at 30.96 / 1.02 deg of the nominal lens
    crease = math.degrees(math.atan2(1.5, 2.5))

    def crease_row(renderer):
        renderer.render_pose(camera(), p)
        column = renderer.surface_image()[:, 119]
        rows = np.flatnonzero(column == CEILING)
        return rows.max() + 0.5                                # between the last ceiling row and the wall

    assert (geometry.CENTRE_PX - crease_row(nominal)) * DEG_PER_PX == pytest.approx(crease, abs=DEG_PER_PX)
    assert (geometry.CENTRE_PX - crease_row(wide)) * DEG_PER_PX * 1.02 == pytest.approx(crease, abs=DEG_PER_PX)
    assert crease_row(wide) == crease_row(nominal) + 1.0       # 0.8 px nearer the centre: the next row


def test_a_centre_offset_of_one_pixel_shifts_the_world_one_pixel_right(field):
    m, p = camera(20.0, 10.0, 5.0), np.array([1.0, 1.0, -1.4])
    lens = Lens(centre_offset_px=(1.0, 0.0))
    nominal = field.renderer().render_pose(m, p)
    shifted = field.renderer(lens).render_pose(m, p)
    both = MASK[:, :-1] & lens.lit_mask()[:, 1:]
    diff = np.abs(shifted[:, 1:] - nominal[:, :-1])[both]
    assert np.percentile(diff, 99.9) < 1e-3 and diff.max() < 0.02
    assert np.abs(shifted[:, 1:] - nominal[:, 1:])[both].mean() > 0.02


# --- anti-aliasing ------------------------------------------------------------------------------


@pytest.mark.parametrize("name, pose", [
    ("room", (camera(35.0, 5.0, 3.0), np.array([0.3, 0.2, -1.2]))),
    ("field", (camera(20.0, 5.0, 3.0), np.array([2.0, 1.0, -1.5]))),
])
def test_a_render_is_close_to_a_brute_force_supersampled_reference(name, pose):
    w = make_world(name, "A", 0)
    fast, plain = w.renderer(), w.renderer(supersample=1)
    image = fast.render_pose(*pose).astype(np.float64)
    edges = edge_pixels(fast)
    unsmoothed = plain.render_pose(*pose).astype(np.float64)
    reference = fast.render_reference(*pose, n=4)

    def rms(a, where):
        return float(np.sqrt(np.mean((a - reference)[where] ** 2)))
    assert edges.sum() > 500                                   # creases, silhouettes, the horizon
    assert rms(image, MASK) < 0.015                            # over the whole image
    assert rms(image, edges) < 0.02                            # and at the edges as well,
    assert rms(unsmoothed, edges) > 1.7 * rms(image, edges)    # which alias without the supersampling


@pytest.mark.parametrize("name, start, step", [
    ("room", np.array([0.3, 0.2, -1.2]), np.array([0.0005, 0.0003, 0.0])),
    ("field", np.array([2.0, 1.0, -1.5]), np.array([0.0, 0.001, 0.0])),
])
def test_a_slow_translation_changes_the_image_smoothly(name, start, step):
    w = make_world(name, "A", 0)
    m = camera(20.0, 5.0, 3.0)
    frames = {}
    for n in (world.SUPERSAMPLE, 1):
        renderer = w.renderer(supersample=n)
        frames[n] = np.array([renderer.render_pose(m, start + k * step) for k in range(40)], np.float64)
    jumps = {n: np.abs(np.diff(f, axis=0)).max() for n, f in frames.items()}
    # an edge crossing one of the 9 sub-pixel samples changes a pixel by a ninth of its contrast,
    # two of them (at an angle, near their line) two ninths
    assert jumps[world.SUPERSAMPLE] < 0.25
    assert jumps[1] > 2.5 * jumps[world.SUPERSAMPLE]           # without: whole pixels flip
    # the textures glide: most pixels change by far less than a grey level a frame
    assert np.percentile(np.abs(np.diff(frames[world.SUPERSAMPLE], axis=0)), 99) < 0.02


def test_far_textures_do_not_shimmer_as_the_camera_moves():
    # looking down the corridor the walls recede from 1 m to 15 m. Moving slowly, far surfaces move
    # less in the image than near ones (v / D), and so do their pixels' values: the mip levels
    # blur the texture to the pixel's footprint. Sampled without them (footprint ~0: level 0
    # everywhere) the far walls alias, and their pixels flicker from texel to texel.
    w = make_world("corridor", "A", 0)
    renderer = w.renderer()
    m, start = camera(), np.array([-12.0, 0.0, -1.3])
    rays = geometry.pixel_rays()[MASK]
    filtered, unfiltered = [], []
    for k in range(8):
        p = start + k * np.array([0.002, 0.0005, 0.0])
        filtered.append(renderer.render_pose(m, p)[MASK].astype(np.float64))
        unfiltered.append(renderer.render_rays(m, p, rays, footprint=1e-9)[0])
    depth = renderer.depth_image()[MASK]
    change = np.abs(np.diff(filtered, axis=0)).mean(axis=0)
    flicker = np.abs(np.diff(unfiltered, axis=0)).mean(axis=0)
    near, far = depth < 2.0, (depth > 5.0) & (depth < 30.0)
    assert far.sum() > 1000
    assert change[far].mean() < 0.25 * change[near].mean()
    assert flicker[far].mean() > 10 * change[far].mean()


def test_the_sub_sample_footprint_keeps_the_blur_of_a_pixel():
    n = world.SUPERSAMPLE
    spread = (n ** 4 - 1) / (12 * n ** 4)
    ratio = world._BLUR_RATIO
    assert (ratio * sub_footprint(n)) ** 2 + spread == pytest.approx(ratio ** 2)
    offsets = world._sub_offsets(n)
    assert np.array_equal(offsets[0], [0.0, 0.0])               # the centre first (already drawn)
    assert len(set(offsets[:, 0])) == n * n and len(set(offsets[:, 1])) == n * n     # n-rooks
    assert np.var(offsets[:, 0]) == pytest.approx(spread)


# --- textures ------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["A", "E"])
def test_the_textures_carry_the_scenes_statistics(scene):
    w = make_world("room", scene, 0)
    tile = w.textures.tile(0).astype(np.float64)
    pano = prefilter_panorama(w.scene.panorama).astype(np.float64)
    lat = 90 - 180 * (np.arange(pano.shape[0]) + 0.5) / pano.shape[0]
    band = pano[np.abs(lat) < world.TEXTURE_BAND_DEG]
    weights = np.cos(np.radians(lat[np.abs(lat) < world.TEXTURE_BAND_DEG]))[:, None] * np.ones(band.shape[1])
    mean = np.average(band, weights=weights)
    std = math.sqrt(np.average((band - mean) ** 2, weights=weights))
    assert tile.mean() == pytest.approx(mean, abs=0.02)
    assert tile.std() == pytest.approx(std, rel=0.1)
    # and so do the walls in a render
    image = w.renderer().render_pose(camera(10.0), np.array([0.0, 0.0, -1.3]))
    assert image[MASK].mean() == pytest.approx(mean, abs=0.05)


def test_the_tile_wraps_without_a_step_and_the_walls_differ(room):
    tile = room.textures.tile(0).astype(np.float64)
    steps = np.abs(np.diff(tile, axis=1)).mean()
    assert np.abs(tile[:, 0] - tile[:, -1]).mean() < 1.5 * steps            # across the seam in s
    assert np.abs(tile[0] - tile[-1]).mean() < 1.5 * steps                  # across the fold in t
    renderer = room.renderer()
    north = renderer.render_pose(camera(0.0), np.array([0.0, 0.0, -1.3]))
    south = renderer.render_pose(camera(180.0), np.array([0.0, 0.0, -1.3]))
    assert np.abs(north - south)[MASK].mean() > 0.1


def test_a_uniform_scene_is_uniform_everywhere():
    renderer = make_world("field", "uniform", 0).renderer()
    image = renderer.render_pose(camera(30.0, 20.0), np.array([0.0, 0.0, -1.5]))
    assert np.allclose(image[MASK], 0.5, atol=1e-4) and np.all(image[~MASK] == 0.0)


# --- the renderer's interface ---------------------------------------------------------------------


def test_a_sibling_renders_the_same_frames_with_buffers_of_its_own(field):
    renderer = field.renderer()
    sibling = renderer.sibling()
    pose_a = (camera(10.0, 5.0), np.array([0.0, 1.0, -1.5]))
    pose_b = (camera(200.0, -10.0), np.array([-3.0, -1.0, -2.0]))
    a = renderer.render_pose(*pose_a)
    b = sibling.render_pose(*pose_b)
    assert renderer.median_depth() != sibling.median_depth()
    assert np.array_equal(renderer.render_pose(*pose_a), a)
    assert np.array_equal(field.renderer().render_pose(*pose_b), b)
    assert sibling.world is field and sibling.scene is field.scene


def test_render_pose_returns_radiance_in_0_1_and_0_outside_the_circle(room):
    image = room.renderer().render_pose(camera(123.0, 45.0, 67.0), np.array([1.0, -0.5, -1.0]))
    assert image.dtype == np.float32 and image.shape == (geometry.IMAGE_SIZE, geometry.IMAGE_SIZE)
    assert 0.0 <= image.min() and image.max() <= 1.0
    assert np.all(image[~MASK] == 0.0) and image[MASK].std() > 0.1
    with pytest.raises(ValueError, match="3x3"):
        room.renderer().render_pose(np.eye(2), np.zeros(3))
