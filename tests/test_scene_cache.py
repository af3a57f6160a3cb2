"""The stand-in's scene cache: a scene read back is the scene built, bit for bit; a file that
cannot be read is built again; a folder that cannot be written costs only the build."""

import os

import numpy as np
import pytest

from sensor_core.scenes import make_scene
from transports.standin import scene_cache

pytestmark = pytest.mark.slow          # painting three scenes takes seconds

HEIGHT = 128                                # small scenes: the cache does not depend on the size


@pytest.fixture()
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("GS_SCENE_CACHE", str(tmp_path / "scenes"))
    return tmp_path / "scenes"


def test_a_scene_read_back_is_the_scene_built_bit_for_bit(cache, monkeypatch):
    built = scene_cache.scene("A", 3, HEIGHT)
    want = make_scene("A", 3, HEIGHT)
    assert np.array_equal(built.panorama, want.panorama) and built.kind == want.kind
    (path,) = cache.glob("A-3-128-*.npz")
    painted = []
    real = scene_cache.make_scene
    monkeypatch.setattr(scene_cache, "make_scene", lambda *a: painted.append(a) or real(*a))
    again = scene_cache.scene("A", 3, HEIGHT)                        # read, not painted
    assert painted == [] and again.panorama.tobytes() == want.panorama.tobytes()
    assert np.array_equal(again.frame, want.frame) and (again.name, again.seed, again.kind) == ("A", 3, want.kind)
    assert not again.panorama.flags.writeable
    other = scene_cache.scene("E", 3, HEIGHT)                        # another scene: painted, its own file
    assert painted == [("E", 3, HEIGHT)] and len(list(cache.glob("*.npz"))) == 2
    assert np.array_equal(other.panorama, make_scene("E", 3, HEIGHT).panorama)


def test_a_damaged_file_is_built_again_and_an_unwritable_folder_costs_only_the_build(cache, tmp_path, monkeypatch):
    scene_cache.scene("A", 4, HEIGHT)
    (path,) = cache.glob("A-4-*.npz")
    path.write_bytes(b"not a scene")
    assert np.array_equal(scene_cache.scene("A", 4, HEIGHT).panorama, make_scene("A", 4, HEIGHT).panorama)
    assert path.stat().st_size > 1000                               # rebuilt and kept again
    blocked = tmp_path / "file"
    blocked.write_text("a file where the folder would be")
    monkeypatch.setenv("GS_SCENE_CACHE", str(blocked / "scenes"))
    assert np.array_equal(scene_cache.scene("A", 5, HEIGHT).panorama, make_scene("A", 5, HEIGHT).panorama)


def test_the_start_is_announced_with_the_last_start_here(cache):
    from groundstation.streams.simulated import SimulatedConfig, starting_text
    from transports.standin.startup import last_start_s, remember_start
    config = SimulatedConfig(cameras=2)
    assert last_start_s(2) is None
    assert starting_text(config) == ("starting the simulated sensor: its process and 2 camera processes import numpy, "
                                     "numba and OpenCV and build the panorama world (a first start here also paints "
                                     "its scene, a few seconds more)")
    remember_start(2, 3.14159)
    remember_start(1, 2.0)
    assert last_start_s(2) == 3.14 and starting_text(config).endswith("(the last start here took 3.1 s)")
    (cache.parent / "startup.json").write_text("{not json")
    assert last_start_s(1) is None
    os.chmod(cache.parent, 0o500)
    try:
        remember_start(1, 2.0)                                      # cannot write: no error
    finally:
        os.chmod(cache.parent, 0o700)
