"""The simulated sensor's compiled kernels: which of them a first run still has to compile, and a
warm-up that compiles them all into numba's on-disk cache (`make` runs it at install, so that the
first window does not wait for the compiler).

`python -m transports.standin.kernels` warms the cache and says how long it took;
`--check` only lists the kernels not cached yet (exit status 1 if there are any)."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time

#: the sensor_core modules whose kernels are compiled with numba's cache (cache=True)
KERNEL_MODULES = ("camera", "emd", "gradient", "integration", "preprocess", "render", "world")
TEST_ONLY = {"render.atan2_f32"}           # compiled by its test, never by the sensor

#: what the warm-up takes on a fresh clone of the 2-core reference machine (`make` in the clone: 55 s,
#: docs/figures.md)
COLD_COMPILE_S = 60


def _dispatchers():
    for name in KERNEL_MODULES:
        module = importlib.import_module(f"sensor_core.{name}")
        for attr, value in sorted(vars(module).items()):
            cache = getattr(value, "_cache", None)
            inlined = getattr(value, "targetoptions", {}).get("inline") == "always"   # compiled into its callers
            if cache is not None and hasattr(cache, "_cache_file") and not inlined and f"{name}.{attr}" not in TEST_ONLY:
                yield f"{name}.{attr}", cache


def uncached() -> list[str]:
    """The cached kernels with no entry in numba's cache yet: a process that runs them compiles them
    first (seconds each on the reference machine)."""
    return [name for name, cache in _dispatchers() if not os.path.exists(cache._cache_file._index_path)]


def warm() -> None:
    """Runs a few frames of the simulated sensor as the station starts it (both cameras, the
    panorama and a world with objects, the sensor's noise, the float and the fixed-point pipeline): numba compiles each kernel once and keeps
    it in its cache. No port is opened and nothing is sent."""
    from sensor_core.simulator import CameraOptions

    from .runner import StandIn, StandInOptions

    for world, cameras, noise, arithmetic in (("panorama", 1, "fixed", "float"), ("panorama", 1, "fixed", "fixed"),
                                              ("field", 2, "sensor", "float")):
        standin = StandIn(StandInOptions(world=world, trajectory="circle" if world != "panorama" else None,
                                         serial=None, control_port=None, cameras=cameras, realtime=False,
                                         camera=CameraOptions(noise=noise), arithmetic=arithmetic))
        try:
            standin.run_frames(3)
        finally:
            standin.stop()
    _warm_stages()


def _warm_stages() -> None:
    """The stages' kernels of their own that the pipeline fuses (it calls the motion detector and
    the wide-field sums in one pass): compiled for whoever calls the stages alone."""
    import numpy as np

    from sensor_core.config import PipelineConfig
    from sensor_core.emd import MotionDetector
    from sensor_core.geometry import IMAGE_SIZE
    from sensor_core.integration import WideFieldIntegrator

    config = PipelineConfig()
    for arithmetic in ("float", "fixed"):
        x = np.zeros((IMAGE_SIZE, IMAGE_SIZE), np.float64 if arithmetic == "fixed" else np.float32)
        WideFieldIntegrator(arithmetic).integrate(MotionDetector(config.tau_lp, config.fps, arithmetic).step(x))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m transports.standin.kernels", description=__doc__.split("\n\n")[0])
    parser.add_argument("--check", action="store_true", help="only list the kernels not cached yet")
    args = parser.parse_args(argv)
    missing = uncached()
    if args.check:
        for name in missing:
            print(name)
        return 1 if missing else 0
    if not missing:
        print("the simulated sensor's kernels are compiled and cached")
        return 0
    print(f"compiling the simulated sensor's {len(missing)} kernels into the cache "
          f"(once after install; about {COLD_COMPILE_S} s on a 2-core machine) ...", flush=True)
    t0 = time.monotonic()
    warm()
    left = uncached()
    print(f"compiled in {time.monotonic() - t0:.0f} s" + (f"; not cached: {', '.join(left)}" if left else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
