"""The simulated sensor's scenes kept on disk between runs.

Building a scene's panorama is Python painting tens of thousands of shapes: scene A (the default)
takes 2.6 s, in every camera process, before the first frame, on every start. The panorama depends
only on the scene's name, its seed, its height, the code that paints it (sensor_core/scenes.py)
and numpy's random streams, so it is built once and read back afterwards (8 MB, milliseconds).

The cache lives in `$GS_SCENE_CACHE`, else `$XDG_CACHE_HOME/vs-groundstation/scenes`, else
`~/.cache/vs-groundstation/scenes`. A file that cannot be read is built again; a folder that
cannot be written only costs the build. `make` fills it for the default scene with the kernels'
warm-up (`python -m transports.standin.kernels`).
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np

from sensor_core import scenes
from sensor_core.scenes import DEFAULT_HEIGHT, Scene, make_scene


def cache_dir() -> Path:
    explicit = os.environ.get("GS_SCENE_CACHE")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "vs-groundstation" / "scenes"


@lru_cache(maxsize=1)
def _code_key() -> str:
    """What the panoramas depend on besides their arguments: the painting code and numpy's version."""
    h = hashlib.sha256(Path(scenes.__file__).read_bytes())
    h.update(np.__version__.encode())
    return h.hexdigest()[:16]


def path_of(name: str, seed: int, height: int = DEFAULT_HEIGHT) -> Path:
    return cache_dir() / f"{name}-{int(seed)}-{int(height)}-{_code_key()}.npz"


def scene(name: str, seed: int, height: int = DEFAULT_HEIGHT) -> Scene:
    """`scenes.make_scene(name, seed, height)`, read from the cache when it was built before (the
    same arrays, bit for bit), else built and kept there."""
    path = path_of(name, seed, height)
    try:
        with np.load(path) as kept:
            panorama, frame, kind = kept["panorama"], kept["frame"], str(kept["kind"])
        panorama.setflags(write=False)
        return Scene(name=name, seed=int(seed), kind=kind, panorama=panorama, frame=frame)
    except (OSError, ValueError, KeyError, EOFError):
        pass                                        # not built yet, or unreadable: build it
    built = make_scene(name, seed, height)
    write_whole(path, lambda fh: np.savez(fh, panorama=built.panorama, frame=built.frame, kind=np.array(built.kind)))
    return built


def write_whole(path: Path, write) -> None:
    """`write(binary file)` into `path`, whole or not at all (another process may be reading it); a
    folder that cannot be written is left as it is: what was to be kept is made again next time."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as fh:
                write(fh)
            os.replace(tmp, path)
        except BaseException:
            os.unlink(tmp)
            raise
    except OSError:
        pass
