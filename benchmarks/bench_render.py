"""Benchmark: fisheye rendering speed on one core, against a straightforward numpy baseline, and
the renderers of the worlds with depth (sensor_core.world) beside it in the same run.

Run:  python benchmarks/bench_render.py [--frames 3000] [--scene A] [--height 1024] [--world-frames 1000]

Prints plain lines, e.g. ``render: 2345 frames/s (0.43 ms/frame)``. The camera turns about an
oblique axis at 200 deg/s sampled at the sensor frame rate, so every frame looks somewhere new; in
the worlds it also flies at 1 m/s on a slow loop through the world's flight volume. Each world is
timed with the nominal lens and with a perturbed one (LENS_TOLERANCE); the worlds are timed one
after the other, each with its own textures warm in the cache, as the panorama renderer is.
"""

from __future__ import annotations

import os

# One core: pin the process and keep BLAS / OpenCV single-threaded (before numpy is imported).
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sensor_core import geometry  # noqa: E402
from sensor_core.optics import Lens  # noqa: E402
from sensor_core.render import FisheyeRenderer  # noqa: E402
from sensor_core.scenes import SCENE_NAMES, SquareStimulus, make_scene  # noqa: E402
from sensor_core.trajectory import FRD_TO_CAMERA0  # noqa: E402
from sensor_core.world import WORLD_NAMES, make_world  # noqa: E402

FRAME_RATE_HZ = 350.0
SPEED_MPS = 1.0                                   # the worlds' camera flies this fast
LENS_TOLERANCE = Lens(focal_scale=1.02, centre_offset_px=(1.0, -0.5))


class BaselineRenderer:
    """The obvious numpy implementation: all 57,600 rays, (N, 3) @ R.T in float64, float64 trig,
    maps rebuilt from scratch each frame, remap, then the circle mask applied."""

    def __init__(self, renderer: FisheyeRenderer):
        self.pano = renderer.prefiltered
        self.frame = renderer.scene.frame
        self.rays = geometry.pixel_rays().reshape(-1, 3)
        self.mask = geometry.circle_mask()

    def render(self, orientation: np.ndarray) -> np.ndarray:
        height, width = self.pano.shape
        d = self.rays @ (self.frame @ orientation).T
        lon = np.arctan2(d[:, 1], d[:, 0])
        lat = np.arcsin(np.clip(d[:, 2], -1.0, 1.0))
        map_x = ((lon + np.pi) / (2 * np.pi) * width - 0.5).astype(np.float32)
        map_y = ((np.pi / 2 - lat) / np.pi * height - 0.5).astype(np.float32)
        map_y = np.clip(map_y, 0, height - 1)
        size = geometry.IMAGE_SIZE
        image = cv2.remap(self.pano, map_x.reshape(size, size), map_y.reshape(size, size),
                          cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
        return np.where(self.mask, image, 0.0).astype(np.float32)


def orientations(frames: int) -> list[np.ndarray]:
    axis = np.array([0.3, -0.5, 0.8])
    step = np.deg2rad(200.0) / FRAME_RATE_HZ
    return [geometry.rotation_matrix(axis, step * k) for k in range(frames)]


def poses(world, frames: int) -> list[tuple[np.ndarray, np.ndarray]]:
    """(camera_to_ned, position) of a camera turning as `orientations` does and flying at SPEED_MPS
    round an ellipse inside the world's flight volume (a loop of its size)."""
    vol = world.flight_volume
    half = np.asarray(vol.half_extent_m) * 0.9
    circumference = 2 * np.pi * np.sqrt((half[0] ** 2 + half[1] ** 2) / 2)
    result = []
    for k, r in enumerate(orientations(frames)):
        phase = 2 * np.pi * SPEED_MPS * k / FRAME_RATE_HZ / max(circumference, 1e-9)
        offset = np.array([half[0] * np.cos(phase), half[1] * np.sin(phase), half[2] * np.sin(3 * phase)])
        result.append((FRD_TO_CAMERA0 @ r, vol.centre + offset))
    return result


def rate(fn, args_list, repeats: int = 3) -> float:
    """Best-of-``repeats`` frames per second of fn(*args) over args_list."""
    fn(*args_list[0])
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        for args in args_list:
            fn(*args)
        best = min(best, time.perf_counter() - t0)
    return len(args_list) / best


def line(label: str, fps: float) -> str:
    return f"{label}: {fps:.0f} frames/s ({1000.0 / fps:.3f} ms/frame)"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=3000, help="frames per timing run")
    parser.add_argument("--scene", default="A", choices=SCENE_NAMES, help="scene name")
    parser.add_argument("--height", type=int, default=1024, help="panorama height (rows)")
    parser.add_argument("--world-frames", type=int, default=1000, help="frames per timing run of each world")
    args = parser.parse_args(argv)
    if args.frames < 1 or args.world_frames < 1:
        parser.error("--frames and --world-frames must be at least 1")

    cv2.setNumThreads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})

    t0 = time.perf_counter()
    scene = make_scene(args.scene, seed=0, height=args.height)
    t_scene = time.perf_counter() - t0
    t0 = time.perf_counter()
    renderer = FisheyeRenderer(scene)
    t_init = time.perf_counter() - t0
    baseline = BaselineRenderer(renderer)
    rots = orientations(args.frames)

    diff = max(float(np.abs(renderer.render(r) - baseline.render(r)).max()) for r in rots[:20])
    fast = rate(renderer.render, [(r,) for r in rots])
    slow = rate(baseline.render, [(r,) for r in rots[: max(1, args.frames // 4)]], repeats=2)

    square = SquareStimulus()
    positions = [(-90.0 + 180.0 * k / args.frames, 30.0 * np.sin(k / 50.0))
                 for k in range(args.frames)]
    sq = rate(square.render, positions)

    mb = 1.0 / 2 ** 20
    print(f"scene: {args.scene} seed 0, panorama {scene.height}x{scene.width}, "
          f"built in {t_scene:.2f} s; renderer prefilter {t_init:.2f} s")
    print(f"panorama memory: scene {scene.panorama.nbytes * mb:.1f} MB, "
          f"renderer (prefiltered copy) {renderer._pano.nbytes * mb:.1f} MB")
    print(line("render", fast))
    print(line("baseline render (naive numpy)", slow))
    print(f"speed-up: {fast / slow:.1f}x (max |difference| {diff:.2e})")
    print(line("square stimulus render", sq))

    # the worlds with depth, in the same run; the same scene and seed
    for name in WORLD_NAMES:
        t0 = time.perf_counter()
        world = make_world(name, args.scene, 0)
        t_world = time.perf_counter() - t0
        path = poses(world, args.world_frames)
        figures = []
        for label, lens in (("nominal lens", None), ("lens 1.02, (1, -0.5) px", LENS_TOLERANCE)):
            t0 = time.perf_counter()
            renderer = world.renderer() if lens is None else world.renderer(lens)
            t_renderer = time.perf_counter() - t0
            supersampled = []

            def render(m, p, renderer=renderer, supersampled=supersampled):
                renderer.render_pose(m, p)
                supersampled.append(getattr(renderer, "last_supersampled", 0))
            fps = rate(render, path)
            figures.append(f"{label} {fps:.0f} frames/s ({1000.0 / fps:.3f} ms/frame, renderer {t_renderer:.2f} s, "
                           f"{np.mean(supersampled):.0f} px supersampled)")
        textures = getattr(world, "textures", None)
        memory = f", textures {textures.nbytes * mb:.1f} MB" if textures is not None else ""
        print(f"world {name}: " + "; ".join(figures) + f" [built in {t_world:.2f} s{memory}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
