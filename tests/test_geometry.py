import numpy as np
import pytest

from sensor_core import geometry as g


def test_optical_axis_and_directions():
    rays = g.pixel_rays()
    c = int(g.CENTRE_PX)
    # the four pixels around the centre look almost straight ahead
    assert rays[c, c, 0] > 0.9999
    # a pixel right of centre looks right (+Y), one above looks up (+Z)
    assert rays[c, 200, 1] > 0.5 and abs(rays[c, 200, 2]) < 0.01
    assert rays[30, c, 2] > 0.5 and abs(rays[30, c, 1]) < 0.01
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-12)


def test_rim_is_92_5_degrees_off_axis():
    ray = g.direction(92.5, 0.0)          # azimuth 92.5 deg on the horizon
    u, v = g.ray_to_pixel(ray)
    assert u == pytest.approx(g.CENTRE_PX + g.CIRCLE_RADIUS_PX, abs=1e-9)
    assert v == pytest.approx(g.CENTRE_PX, abs=1e-9)


def test_ray_to_pixel_inverts_the_lens():
    rays = g.pixel_rays()
    inside = g.circle_mask()
    uv = g.ray_to_pixel(rays[inside])
    v, u = np.nonzero(inside)
    np.testing.assert_allclose(uv[:, 0], u, atol=1e-9)
    np.testing.assert_allclose(uv[:, 1], v, atol=1e-9)


def test_cell_layout():
    assert g.VS_CENTRES_DEG[0] == pytest.approx(-83.25)
    assert g.VS_CENTRES_DEG[-1] == pytest.approx(83.25)
    vs, hs = g.receptive_field_index()
    assert vs[120, 0] == 0 and vs[120, 239] == 9 and vs[120, 24] == 1
    assert hs[0, 120] == 0 and hs[120, 120] == 1 and hs[239, 120] == 2
    assert vs[0, 0] == -1 and hs[239, 239] == -1          # corners are outside the circle
    # every pixel inside the circle is in exactly one VS and one HS field
    inside = g.circle_mask()
    assert np.all((vs >= 0) == inside) and np.all((hs >= 0) == inside)


def test_rotation_is_right_handed():
    r = g.rotation_matrix(np.array([0.0, 0.0, 1.0]), np.pi / 2)
    np.testing.assert_allclose(r @ [1, 0, 0], [0, 1, 0], atol=1e-12)   # X -> Y about Z
    r = g.rotation_matrix(g.axis_vector(0.0), np.pi / 2)
    np.testing.assert_allclose(r @ [0, 1, 0], [0, 0, 1], atol=1e-12)   # roll: right side goes up
