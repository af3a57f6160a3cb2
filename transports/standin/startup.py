"""How long the simulated sensor took to start here, remembered for the next start's announcement.

Starting it is its process and one process per camera importing numpy, numba and OpenCV, reading
(or, the first time, painting) the scene and the renderer's maps, and the first frames; a first run
also compiles its kernels (`kernels`). The station says so before it waits, with the time the last
start on this machine took, and afterwards how long this one took. The times are kept beside the
scene cache (`scene_cache.cache_dir()`), per number of cameras; a folder that cannot be written
only loses the estimate.
"""

from __future__ import annotations

import json

from .scene_cache import cache_dir, write_whole


def _path():
    return cache_dir().parent / "startup.json"


def last_start_s(cameras: int) -> float | None:
    """Seconds from the start to the first record the last time `cameras` cameras started here."""
    try:
        value = json.loads(_path().read_text()).get(f"cameras {int(cameras)}")
    except (OSError, ValueError, AttributeError):
        return None
    return float(value) if isinstance(value, (int, float)) and value > 0 else None


def remember_start(cameras: int, seconds: float) -> None:
    path = _path()
    try:
        kept = json.loads(path.read_text())
        kept = kept if isinstance(kept, dict) else {}
    except (OSError, ValueError):
        kept = {}
    kept[f"cameras {int(cameras)}"] = round(float(seconds), 2)
    write_whole(path, lambda fh: fh.write(json.dumps(kept).encode()))
