"""Visual scenes for the simulator: spherical panoramas the fisheye renderer looks into.

A scene is an equirectangular panorama of radiance in [0, 1] (float32, H rows x 2H columns): column
x holds longitude lon = -180 + 360 (x + 0.5) / W, row y holds latitude lat = 90 - 180 (y + 0.5) / H
(row 0 at the top, north). Longitude is azimuth (from forward, positive right), latitude is
elevation, in the scene's panorama frame; ``Scene.frame`` rotates world directions into that frame
(identity except for gratings).

Scenes (``make_scene(name, seed, height)``, reproducible from (name, seed, height)):

- ``A``, ``B``, ``C``: artificial, high contrast, like the paper's Fig. 8 A-C ("artificially
  generated using random probability distributions"): A grey spherical rectangles, B grey discs,
  C four-grey random polygons from thresholded band-pass noise.
- ``D``, ``E``, ``F``: naturalistic, about 1/f amplitude spectrum, lower contrast: D open landscape
  with a horizon, E forest, F a rotation-asymmetric scene (one dense high-contrast sector).
- ``cal-dots``, ``cal-pink``, ``cal-mix``: calibration scenes from generators not used by A-F, for
  building the sensor calibration; accuracy is evaluated on A-F only.
- ``uniform``: plain grey 0.5, no texture.
- ``grating_scene(wavelength, axis)``: sine grating in longitude about a rotation axis.

Every texture is built in angular units on the sphere (shapes in tangent coordinates, noise as a
3-D random field sampled on the unit sphere), so it is isotropic on the sphere, not on the
panorama: the poles and the back of the sphere look like everywhere else.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Callable

import numpy as np

from . import geometry

ARTIFICIAL = ("A", "B", "C")
NATURALISTIC = ("D", "E", "F")
CALIBRATION = ("cal-dots", "cal-pink", "cal-mix")
UNIFORM = "uniform"
SCENE_NAMES: tuple[str, ...] = ARTIFICIAL + NATURALISTIC + CALIBRATION + (UNIFORM,)
#: Controls for the experiments (name -> base scene): a naturalistic scene with the one feature that
#: limits its axis accuracy removed, from the base scene's random draws (same seed: the rest of the
#: panorama is identical).
CONTROLS = {"D-no-sky": "D", "E-no-trunks": "E"}
KINDS = ("artificial", "naturalistic", "grating", "uniform", "calibration", "custom")

DEFAULT_HEIGHT = 1024
MIN_HEIGHT = 64

#: Scene F: the dense high-contrast sector is centred at this azimuth and this wide (degrees).
F_SECTOR_CENTRE_DEG = 60.0
F_SECTOR_WIDTH_DEG = 120.0

_BOX = 3.0            # side of the periodic 3-D noise box (sphere radius 1): keeps antipodes apart
_MAX_GRID = 256       # 3-D noise grid for height >= 768: voxel 3/256 rad = 0.67 deg
_SCENE_CACHE_SIZE = 12


def _kind_of(name: str) -> str:
    if name in ARTIFICIAL:
        return "artificial"
    if name in NATURALISTIC or name in CONTROLS:
        return "naturalistic"
    if name in CALIBRATION:
        return "calibration"
    return "uniform"


@dataclass(frozen=True, eq=False)
class Scene:
    """A spherical scene: equirectangular radiance panorama plus the world -> panorama rotation.

    ``panorama`` is float32 (H, 2H) in [0, 1] and read-only; ``frame`` (3x3 rotation) maps a world
    direction to the panorama frame: pano_dir = frame @ world_dir.
    """

    name: str
    seed: int
    kind: str
    panorama: np.ndarray
    frame: np.ndarray = field(default_factory=lambda: np.eye(3))

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"scene kind {self.kind!r} is not one of {', '.join(KINDS)}")
        pano = np.asarray(self.panorama)
        if pano.ndim != 2 or pano.shape[1] != 2 * pano.shape[0]:
            raise ValueError(f"panorama must be (H, 2H), got {pano.shape}")
        if pano.dtype != np.float32 or pano.flags.writeable or not pano.flags.c_contiguous:
            pano = np.array(pano, dtype=np.float32, order="C")   # own copy, then freeze it
        if pano.size and (float(pano.min()) < 0.0 or float(pano.max()) > 1.0):
            raise ValueError("panorama radiance must lie in [0, 1]")
        pano.flags.writeable = False
        frame = np.array(self.frame, dtype=np.float64)
        if frame.shape != (3, 3) or not np.allclose(frame @ frame.T, np.eye(3), atol=1e-9) \
                or np.linalg.det(frame) < 0:
            raise ValueError("frame must be a 3x3 rotation matrix")
        frame.flags.writeable = False
        object.__setattr__(self, "panorama", pano)
        object.__setattr__(self, "frame", frame)

    @property
    def height(self) -> int:
        return self.panorama.shape[0]

    @property
    def width(self) -> int:
        return self.panorama.shape[1]


# --------------------------------------------------------------------------------------------
# Panorama grid helpers


def panorama_lonlat(height: int) -> tuple[np.ndarray, np.ndarray]:
    """Longitude of every column (W,) and latitude of every row (H,), radians, float64."""
    width = 2 * height
    lon = np.deg2rad(-180.0 + 360.0 * (np.arange(width) + 0.5) / width)
    lat = np.deg2rad(90.0 - 180.0 * (np.arange(height) + 0.5) / height)
    return lon, lat


def panorama_weights(height: int) -> np.ndarray:
    """Solid-angle weight of every panorama pixel, (H, 2H) float64 summing to 1 (cos latitude)."""
    _, lat = panorama_lonlat(height)
    w = np.broadcast_to(np.cos(lat)[:, None], (height, 2 * height))
    return w / w.sum()


@lru_cache(maxsize=3)
def _panorama_directions(height: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit direction components (x, y, z) of every panorama pixel, each (H, 2H) float32."""
    lon, lat = panorama_lonlat(height)
    cl = np.cos(lat)[:, None]
    x = (cl * np.cos(lon)[None, :]).astype(np.float32)
    y = (cl * np.sin(lon)[None, :]).astype(np.float32)
    z = np.broadcast_to(np.sin(lat)[:, None], x.shape).astype(np.float32)
    for a in (x, y, z):
        a.flags.writeable = False
    return x, y, z


def _rng(name: str, seed: int) -> np.random.Generator:
    # A stable per-name offset (crc32, not hash(), which is salted per process).
    return np.random.default_rng([int(seed), zlib.crc32(name.encode("utf-8"))])


def _weighted_mean_std(values: np.ndarray, weights: np.ndarray) -> tuple[float, float]:
    mean = float(np.sum(values * weights))
    std = float(np.sqrt(np.sum((values - mean) ** 2 * weights)))
    return mean, std


def _normalise(values: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Zero mean, unit standard deviation over the sphere (solid-angle weighted), float32."""
    mean, std = _weighted_mean_std(values, weights)
    return ((values - mean) / max(std, 1e-12)).astype(np.float32)


def _smoothstep(x, edge0: float, edge1: float):
    t = np.clip((np.asarray(x, dtype=np.float32) - edge0) / (edge1 - edge0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


# --------------------------------------------------------------------------------------------
# Gaussian random fields on the sphere: a 3-D periodic field (FFT synthesis) sampled on the unit
# sphere is statistically rotation invariant there. A 3-D power spectrum k^-(2b+1) restricted to a
# surface gives a 2-D power spectrum ~f^-2b, i.e. amplitude ~f^-b.


def _grid_size(height: int) -> int:
    n = 16 * round(height / 48)       # about height / 3, a multiple of 16 for the FFT
    return int(min(_MAX_GRID, max(96, n)))


def _field_pair(rng: np.random.Generator, n: int,
                amplitude: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Two independent zero-mean Gaussian fields on an n^3 periodic grid of side _BOX.

    ``amplitude(k)`` is the 3-D amplitude spectrum, k in cycles per unit length (unit = sphere
    radius, so k cycles/unit = k * pi / 180 cycles/deg on the sphere). The spectrum is boosted by
    the inverse of the trilinear-interpolation transfer (capped at 4x) so that sampling does not
    blunt the fine scales. Each field is complex white noise on the half spectrum times the
    amplitude, transformed with irfftn.
    """
    h = _BOX / n
    f = np.fft.fftfreq(n, d=h).astype(np.float32)
    fz = np.fft.rfftfreq(n, d=h).astype(np.float32)
    k = np.sqrt(f[:, None, None] ** 2 + f[None, :, None] ** 2 + fz[None, None, :] ** 2)
    amp = np.asarray(amplitude(np.maximum(k, f[1])), dtype=np.float32)
    del k
    amp[0, 0, 0] = 0.0
    s = (np.sinc(f * h) ** 2).astype(np.float32)
    sz = (np.sinc(fz * h) ** 2).astype(np.float32)
    amp *= np.minimum(1.0 / (s[:, None, None] * s[None, :, None] * sz[None, None, :]), 4.0)
    fields = []
    for _ in range(2):
        spec = rng.standard_normal(amp.shape + (2,), dtype=np.float32).view(np.complex64)[..., 0]
        spec *= amp
        fields.append(np.ascontiguousarray(
            np.fft.irfftn(spec, s=(n, n, n), axes=(0, 1, 2)), dtype=np.float32))
    return fields[0], fields[1]


def _power_law(beta: float, k_min: float = 0.0) -> Callable[[np.ndarray], np.ndarray]:
    """3-D amplitude for a 2-D amplitude spectrum ~ f^-beta on the sphere (optional low cut)."""
    def amplitude(k: np.ndarray) -> np.ndarray:
        a = k ** np.float32(-(beta + 0.5))
        if k_min > 0:
            a = a * (1.0 - np.exp(-((k / np.float32(k_min)) ** 2)))
        return a
    return amplitude


def _band_pass(period_deg: float, octaves: float = 0.6) -> Callable[[np.ndarray], np.ndarray]:
    """3-D log-Gaussian shell around the spatial period ``period_deg`` on the sphere."""
    k0 = 1.0 / np.deg2rad(period_deg)
    sigma = octaves * np.log(2.0)

    def amplitude(k: np.ndarray) -> np.ndarray:
        return np.exp(-0.5 * (np.log(k / np.float32(k0)) / np.float32(sigma)) ** 2)
    return amplitude


def _sample_sphere(grid: np.ndarray, height: int) -> np.ndarray:
    """Trilinear sample of a 3-D grid field at every panorama direction, (H, 2H) float32."""
    n = grid.shape[0]
    scale = np.float32(n / _BOX)
    flat = grid.ravel()
    idx = None
    frac = []
    for axis, comp in enumerate(_panorama_directions(height)):
        g = (comp + np.float32(_BOX / 2.0)) * scale
        i0 = np.floor(g)
        frac.append((g - i0).astype(np.float32))
        i0 = i0.astype(np.intp)
        idx = i0 if idx is None else idx * n + i0
    tx, ty, tz = frac
    out = np.zeros(idx.shape, dtype=np.float32)
    for ox in (0, 1):
        wx = tx if ox else 1.0 - tx
        for oy in (0, 1):
            wxy = wx * (ty if oy else 1.0 - ty)
            for oz in (0, 1):
                w = wxy * (tz if oz else 1.0 - tz)
                out += w * flat[idx + ((ox * n + oy) * n + oz)]
    return out


def _sphere_fields(rng: np.random.Generator, height: int,
                   amplitude: Callable[[np.ndarray], np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """Two independent unit-variance Gaussian fields on the panorama, (H, 2H) float32 each."""
    weights = panorama_weights(height)
    pair = _field_pair(rng, _grid_size(height), amplitude)
    return tuple(_normalise(_sample_sphere(g, height), weights) for g in pair)  # type: ignore


# --------------------------------------------------------------------------------------------
# Shapes on the sphere, painted into the panorama inside their bounding boxes


def _random_directions(rng: np.random.Generator, count: int) -> np.ndarray:
    z = rng.uniform(-1.0, 1.0, count)
    lon = rng.uniform(-np.pi, np.pi, count)
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(lon), r * np.sin(lon), z], axis=-1)


def _bbox(centre: np.ndarray, radius: float, height: int):
    """Row range and column pieces of the panorama covering a cap of angular ``radius`` (rad)."""
    width = 2 * height
    lat0 = np.arcsin(np.clip(centre[2], -1.0, 1.0))
    lon0 = np.arctan2(centre[1], centre[0])
    rows_per_rad = height / np.pi
    y0 = max(0, int(np.floor((np.pi / 2 - lat0 - radius) * rows_per_rad - 0.5)) - 1)
    y1 = min(height, int(np.ceil((np.pi / 2 - lat0 + radius) * rows_per_rad - 0.5)) + 2)
    if lat0 + radius >= np.pi / 2 or lat0 - radius <= -np.pi / 2:
        return y0, y1, [(0, width)]
    s = np.sin(radius) / np.cos(lat0)
    if s >= 1.0:
        return y0, y1, [(0, width)]
    dlon = np.arcsin(s)
    cols_per_rad = width / (2 * np.pi)
    x0 = int(np.floor((lon0 - dlon + np.pi) * cols_per_rad - 0.5)) - 1
    x1 = int(np.ceil((lon0 + dlon + np.pi) * cols_per_rad - 0.5)) + 2
    if x1 - x0 >= width:
        return y0, y1, [(0, width)]
    if x0 < 0:
        return y0, y1, [(x0 + width, width), (0, x1)]
    if x1 > width:
        return y0, y1, [(x0, width), (0, x1 - width)]
    return y0, y1, [(x0, x1)]


class _Canvas:
    """Paints shapes defined by a per-pixel test on directions into a panorama.

    ``front_to_back=True`` is the dead-leaves model: a shape only fills pixels no earlier shape
    covered (equivalent to painting in reverse order), and ``uncovered`` counts what is left.
    """

    def __init__(self, base: np.ndarray, front_to_back: bool):
        self.pano = base
        self.height = base.shape[0]
        self.dirs = _panorama_directions(self.height)
        self.front_to_back = front_to_back
        self.covered = np.zeros(base.shape, dtype=bool) if front_to_back else None
        self.uncovered = base.size

    def paint(self, centre: np.ndarray, radius: float, inside, value) -> None:
        """Fill pixels where ``inside(x, y, z)`` holds with ``value``: a scalar or a callable
        (row slice, col slice) -> array."""
        y0, y1, pieces = _bbox(centre, radius, self.height)
        for x0, x1 in pieces:
            x, y, z = (d[y0:y1, x0:x1] for d in self.dirs)
            mask = inside(x, y, z)
            if self.front_to_back:
                cov = self.covered[y0:y1, x0:x1]
                mask &= ~cov
                cov |= mask
                self.uncovered -= int(np.count_nonzero(mask))
            block = self.pano[y0:y1, x0:x1]
            v = value(slice(y0, y1), slice(x0, x1)) if callable(value) else value
            np.copyto(block, v, where=mask)


def _rectangle_test(centre, e1, e2, half_a: float, half_b: float):
    """Spherical rectangle: gnomonic |u| <= tan(a), |v| <= tan(b); its edges are great circles."""
    ta, tb = np.float32(np.tan(half_a)), np.float32(np.tan(half_b))
    c, p, q = (np.asarray(v, dtype=np.float32) for v in (centre, e1, e2))

    def inside(x, y, z):
        dc = c[0] * x + c[1] * y + c[2] * z
        u = p[0] * x + p[1] * y + p[2] * z
        v = q[0] * x + q[1] * y + q[2] * z
        return (dc > 0) & (np.abs(u) <= ta * dc) & (np.abs(v) <= tb * dc)
    return inside


def _disc_test(centre, radius: float):
    cos_r = np.float32(np.cos(radius))
    c = np.asarray(centre, dtype=np.float32)

    def inside(x, y, z):
        return c[0] * x + c[1] * y + c[2] * z >= cos_r
    return inside


def _power_law_sizes(rng, count: int, lo: float, hi: float, exponent: float) -> np.ndarray:
    """Samples with density ~ s^-exponent on [lo, hi] (exponent != 1)."""
    a = 1.0 - exponent
    u = rng.uniform(0.0, 1.0, count)
    return (lo ** a + u * (hi ** a - lo ** a)) ** (1.0 / a)


def _tangent_bases(rng: np.random.Generator, centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Random-orientation orthonormal tangent vectors (e1, e2) at each of ``centres`` (K, 3)."""
    r = rng.standard_normal(centres.shape)
    e1 = r - np.sum(r * centres, axis=1, keepdims=True) * centres
    e1 /= np.maximum(np.linalg.norm(e1, axis=1, keepdims=True), 1e-12)
    return e1, np.cross(centres, e1)


def _dead_leaves(rng, height: int, make_shapes, stop_fraction: float = 2e-4,
                 batch: int = 512, max_shapes: int = 200_000) -> np.ndarray:
    """Dead-leaves panorama: shapes front to back until all but ``stop_fraction`` is covered.

    ``make_shapes(rng, centres) -> iterable of (bounding radius, inside test, grey)`` for a batch
    of uniformly random centres. Left-over specks (a few pixels in all) keep the mean grey 0.5.
    """
    canvas = _Canvas(np.full((height, 2 * height), 0.5, dtype=np.float32), front_to_back=True)
    goal = int(stop_fraction * canvas.pano.size)
    painted = 0
    while canvas.uncovered > goal and painted < max_shapes:
        centres = _random_directions(rng, batch)
        for centre, (radius, inside, grey) in zip(centres, make_shapes(rng, centres)):
            canvas.paint(centre, radius, inside, grey)
        painted += batch
    return canvas.pano


# --------------------------------------------------------------------------------------------
# The scene generators. Each takes (rng, height) and returns a float32 panorama in [0, 1].


def _scene_a(rng, height):
    """A: dead leaves of grey spherical rectangles.

    Long side 1.5-10 deg with density ~ s^-2 (many small, some large), aspect ratio log-uniform in
    [1, 4], random orientation, grey uniform in [0, 1]. Edges are great-circle arcs. The features
    are small next to a VS field (18.5 deg wide), so the texture is statistically homogeneous at
    the scale of the cells, as in the paper's random-distribution scenes.
    """
    def make(rng, centres):
        k = len(centres)
        side = np.deg2rad(_power_law_sizes(rng, k, 1.5, 10.0, 2.0))
        aspect = np.exp(rng.uniform(0.0, np.log(4.0), k))
        half_a, half_b = side / 2, side / (2 * aspect)
        greys = rng.uniform(0.0, 1.0, k).astype(np.float32)
        e1, e2 = _tangent_bases(rng, centres)
        for i in range(k):
            yield (np.hypot(half_a[i], half_b[i]) * 1.05,
                   _rectangle_test(centres[i], e1[i], e2[i], half_a[i], half_b[i]), greys[i])
    return _dead_leaves(rng, height, make)


def _scene_b(rng, height):
    """B: grey discs on grey: dead leaves of spherical caps.

    Diameter 1.5-10 deg with density ~ d^-2.2, grey from a bimodal mixture (half the discs dark,
    0.0-0.45, half light, 0.55-1.0) so neighbouring discs usually differ clearly.
    """
    def make(rng, centres):
        k = len(centres)
        radii = np.deg2rad(_power_law_sizes(rng, k, 1.5, 10.0, 2.2)) / 2
        greys = (rng.uniform(0.0, 0.45, k) + np.where(rng.random(k) < 0.5, 0.55, 0.0))
        for centre, radius, grey in zip(centres, radii, greys.astype(np.float32)):
            yield radius, _disc_test(centre, radius), grey
    return _dead_leaves(rng, height, make)


def _scene_c(rng, height):
    """C: random four-grey polygons: two independent band-pass fields (period ~6 deg, features
    about 1.5-12 deg) thresholded at zero; the four sign combinations map to greys 0.08, 0.36,
    0.64, 0.92 (assignment random per seed). Sharp, irregular, mostly convex blobs and bands.
    """
    f1, f2 = _sphere_fields(rng, height, _band_pass(6.0, octaves=0.8))
    greys = rng.permutation(np.array([0.08, 0.36, 0.64, 0.92], dtype=np.float32))
    label = (f1 > 0).astype(np.intp) * 2 + (f2 > 0)
    return greys[label]


def _horizon_profile(rng, height: int, std_deg: float, harmonics: int = 48) -> np.ndarray:
    """Horizon elevation (rad) per panorama column: periodic 1/f sum of sines, std ``std_deg``."""
    lon, _ = panorama_lonlat(height)
    m = np.arange(1, harmonics + 1)
    coef = rng.standard_normal((2, harmonics)) / m
    prof = coef[0] @ np.cos(np.outer(m, lon)) + coef[1] @ np.sin(np.outer(m, lon))
    prof *= np.deg2rad(std_deg) / prof.std()
    return prof.astype(np.float32)


def _lat_grid(height: int) -> np.ndarray:
    _, lat = panorama_lonlat(height)
    return np.broadcast_to(lat.astype(np.float32)[:, None], (height, 2 * height))


def _lon_grid(height: int) -> np.ndarray:
    lon, _ = panorama_lonlat(height)
    return np.broadcast_to(lon.astype(np.float32)[None, :], (height, 2 * height))


def _scene_d(rng, height, sky: bool = True):
    """D: open landscape. Wavy horizon (1/f profile, std 2.5 deg); sky above (0.62 at the horizon
    fading to 0.54 at the zenith) with faint soft clouds (+0.1 at most); ground below with
    log-normal 1/f texture (median 0.34, log-contrast 0.3). Power spectrum ~1/f^2.
    sky=False (control D-no-sky): the ground texture everywhere.
    """
    ground_f, cloud_f = _sphere_fields(rng, height, _power_law(1.0))
    lat = _lat_grid(height)
    horizon = _horizon_profile(rng, height, 2.5)[None, :]
    sky_values = 0.62 - 0.08 * np.sin(np.maximum(lat, 0)) + 0.10 * _smoothstep(cloud_f, 0.3, 1.8)
    ground = 0.34 * np.exp(0.30 * ground_f)
    return np.where(lat > horizon, sky_values, ground) if sky else ground


def _scene_e(rng, height, trunks: bool = True):
    """E: forest. Foliage background of log-normal 1/f texture (log-contrast 0.2) getting brighter
    upwards (canopy gaps) and darker towards the forest floor, with 28-40 dark vertical tree trunks
    (constant azimuth width 1.2-10 deg, from the nadir up to 5-75 deg elevation, textured bark),
    nearer (wider) trunks in front. trunks=False (control E-no-trunks): the foliage alone.
    """
    foliage_f, bark_f = _sphere_fields(rng, height, _power_law(1.0))
    lat = _lat_grid(height)
    lon, _ = panorama_lonlat(height)
    pano = 0.45 * np.exp(0.20 * foliage_f) + 0.08 * np.sin(lat)
    bark = 0.30 * np.exp(0.25 * bark_f)
    count = int(rng.integers(28, 41))
    half_widths = np.sort(np.exp(rng.uniform(np.log(0.6), np.log(5.0), count)))
    rows_per_deg = height / 180.0
    for hw in half_widths:                     # narrow (far) first, wide (near) painted over them
        lon0 = rng.uniform(-180.0, 180.0)
        top = rng.uniform(5.0, 75.0)
        shade = np.float32(rng.uniform(0.7, 1.3))
        y0 = int(round((90.0 - top) * rows_per_deg))
        cols = np.abs((np.rad2deg(lon) - lon0 + 180.0) % 360.0 - 180.0) <= hw
        if trunks:
            pano[y0:, cols] = np.clip(bark[y0:, cols] * shade, 0.0, 1.0)
    return pano


def _scene_f(rng, height):
    """F: strongly rotation-asymmetric. Low-contrast landscape everywhere (smooth sky, ground of
    log-contrast 0.19, horizon std 1.5 deg), except for a dense high-contrast "wall" (log-normal
    1/f, log-contrast 0.5, up to ~45 +- 8 deg elevation, down to -60 deg) over the 120 deg
    azimuth sector centred at F_SECTOR_CENTRE_DEG (raised-cosine edges 20 deg wide). Local
    contrast there is about 3.5x that elsewhere; no region is uniform.
    """
    smooth_f, dense_f = _sphere_fields(rng, height, _power_law(1.0))
    lat = _lat_grid(height)
    lon = _lon_grid(height)
    horizon = _horizon_profile(rng, height, 1.5)[None, :]
    sky = 0.62 - 0.06 * np.sin(np.maximum(lat, 0)) + 0.05 * smooth_f
    ground = 0.40 * np.exp(0.19 * smooth_f)
    calm = np.where(lat > horizon, sky, ground)
    dense = 0.40 * np.exp(0.50 * dense_f)
    dlon = np.abs((np.rad2deg(lon) - F_SECTOR_CENTRE_DEG + 180.0) % 360.0 - 180.0)
    half = F_SECTOR_WIDTH_DEG / 2
    w_lon = 1.0 - _smoothstep(dlon, half - 10.0, half + 10.0)
    top = np.deg2rad(45.0) + 3.2 * _horizon_profile(rng, height, 2.5)[None, :]
    lat_deg = np.rad2deg(lat)
    w_lat = (1.0 - _smoothstep(lat - top, 0.0, np.deg2rad(4.0))) \
        * _smoothstep(lat_deg, -64.0, -56.0)
    w = w_lon * w_lat
    return calm * (1.0 - w) + dense * w


def _scene_cal_dots(rng, height):
    """cal-dots: random dots. Faint 1/f background (0.5, std 0.03) with overlapping small discs
    (radius 0.6-4 deg, log-uniform, about 45 % of the sphere in total area), each either dark
    (0.02-0.2) or bright (0.8-0.98), painted back to front.
    """
    bg, _ = _sphere_fields(rng, height, _power_law(1.0))
    canvas = _Canvas(np.clip(0.5 + 0.03 * bg, 0, 1), front_to_back=False)
    lo, hi = np.deg2rad(0.6), np.deg2rad(4.0)
    mean_area = np.pi * (hi ** 2 - lo ** 2) / (2 * np.log(hi / lo))
    count = int(0.45 * 4 * np.pi / mean_area)
    radii = np.exp(rng.uniform(np.log(lo), np.log(hi), count))
    bright = rng.random(count) < 0.5
    greys = np.where(bright, rng.uniform(0.8, 0.98, count), rng.uniform(0.02, 0.2, count))
    for centre, radius, grey in zip(_random_directions(rng, count), radii, greys):
        canvas.paint(centre, radius * 1.02, _disc_test(centre, radius), np.float32(grey))
    return canvas.pano


def _scene_cal_pink(rng, height):
    """cal-pink: isotropic log-normal noise with a flatter spectrum than D-F (amplitude ~f^-0.8,
    more fine detail), mean ~0.5, log-contrast 0.4; no horizon, no shapes.
    """
    g, _ = _sphere_fields(rng, height, _power_law(0.8))
    return 0.48 * np.exp(0.40 * g)


def _scene_cal_mix(rng, height):
    """cal-mix: pink noise (amplitude ~f^-1.2) whose log-contrast varies smoothly over the sphere
    (0.1-0.6, from a second field), a tilted horizon (the upper half-space about a normal up to
    20 deg from the zenith is 1.3x brighter), and 700 thin bars (spherical rectangles 4-40 deg long,
    0.7-3 deg wide, random orientation, dark or light) painted over it.
    """
    g, m = _sphere_fields(rng, height, _power_law(1.2))
    contrast = 0.1 + 0.5 / (1.0 + np.exp(-1.5 * m))
    tilt = np.deg2rad(rng.uniform(0.0, 20.0))
    tilt_az = rng.uniform(-np.pi, np.pi)
    normal = np.array([np.sin(tilt) * np.cos(tilt_az), np.sin(tilt) * np.sin(tilt_az),
                       np.cos(tilt)])
    x, y, z = _panorama_directions(height)
    above = (normal[0] * x + normal[1] * y + normal[2] * z) > 0
    pano = 0.40 * np.exp(contrast * g) * np.where(above, 1.3, 1.0)
    canvas = _Canvas(np.clip(pano, 0, 1).astype(np.float32), front_to_back=False)
    centres = _random_directions(rng, 700)
    bases = _tangent_bases(rng, centres)
    for centre, e1, e2 in zip(centres, *bases):
        length = np.deg2rad(np.exp(rng.uniform(np.log(4.0), np.log(40.0))))
        thick = np.deg2rad(rng.uniform(0.7, 3.0))
        grey = rng.uniform(0.02, 0.25) if rng.random() < 0.5 else rng.uniform(0.7, 0.98)
        canvas.paint(centre, np.hypot(length, thick) / 2 * 1.05,
                     _rectangle_test(centre, e1, e2, length / 2, thick / 2), np.float32(grey))
    return canvas.pano


def _scene_uniform(rng, height):
    """uniform: plain grey 0.5 everywhere."""
    return np.full((height, 2 * height), 0.5, dtype=np.float32)


_GENERATORS = {
    "A": _scene_a, "B": _scene_b, "C": _scene_c,
    "D": _scene_d, "E": _scene_e, "F": _scene_f,
    "cal-dots": _scene_cal_dots, "cal-pink": _scene_cal_pink, "cal-mix": _scene_cal_mix,
    UNIFORM: _scene_uniform,
}
assert tuple(_GENERATORS) == SCENE_NAMES
# a control is generated from its base scene's random stream, so only the removed feature differs
_CONTROLS = {"D-no-sky": lambda rng, h: _scene_d(rng, h, sky=False),
             "E-no-trunks": lambda rng, h: _scene_e(rng, h, trunks=False)}
assert tuple(_CONTROLS) == tuple(CONTROLS)


@lru_cache(maxsize=_SCENE_CACHE_SIZE)
def _cached_scene(name: str, seed: int, height: int) -> Scene:
    generator = _CONTROLS.get(name) or _GENERATORS[name]
    pano = generator(_rng(CONTROLS.get(name, name), seed), height)
    pano = np.clip(np.asarray(pano, dtype=np.float32), 0.0, 1.0)
    return Scene(name=name, seed=seed, kind=_kind_of(name), panorama=pano)


def make_scene(name: str, seed: int = 0, height: int = DEFAULT_HEIGHT) -> Scene:
    """The scene ``name`` (one of SCENE_NAMES or CONTROLS) for ``seed``, as an (height, 2 height) panorama.

    Identical (name, seed, height) give identical panoramas; recent scenes are cached (they are
    read-only, so sharing them is safe). Building one at height 1024 takes about a second.
    """
    if name not in _GENERATORS and name not in _CONTROLS:
        raise ValueError(f"unknown scene {name!r}; valid names: {', '.join(SCENE_NAMES)}")
    if int(seed) != seed or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    if int(height) != height or height < MIN_HEIGHT:
        raise ValueError(f"height must be an integer >= {MIN_HEIGHT}, got {height!r}")
    return _cached_scene(name, int(seed), int(height))


def clear_scene_cache() -> None:
    """Forget cached scenes (frees their memory; the next make_scene builds afresh)."""
    _cached_scene.cache_clear()


# --------------------------------------------------------------------------------------------
# Gratings


def grating_frame(axis: np.ndarray) -> np.ndarray:
    """Rotation world -> panorama frame taking ``axis`` to +Z.

    The panorama's longitude 0 is the world forward direction (+X) projected perpendicular to the
    axis (the world up +Z when the axis is along X), so longitude +-180, the grating's seam when
    360 / wavelength is not whole, starts behind the camera.
    """
    e3 = np.asarray(axis, dtype=np.float64)
    e3 = e3 / np.linalg.norm(e3)
    ref = np.array([1.0, 0.0, 0.0])
    p = ref - (ref @ e3) * e3
    if np.linalg.norm(p) < 1e-6:
        ref = np.array([0.0, 0.0, 1.0])
        p = ref - (ref @ e3) * e3
    e1 = p / np.linalg.norm(p)
    e2 = np.cross(e3, e1)
    return np.stack([e1, e2, e3])


def grating_scene(wavelength_deg: float, axis: np.ndarray, contrast: float = 0.9,
                  height: int = DEFAULT_HEIGHT, whole_cycles: bool = False) -> Scene:
    """Sine grating about ``axis``: radiance 0.5 (1 + contrast sin(2 pi beta / wavelength_deg)).

    beta is the longitude about the axis (degrees, right-handed, 0 at the forward direction
    projected perpendicular to the axis; see grating_frame). A camera turning about ``axis`` at
    w deg/s sees the grating drift at w / wavelength_deg Hz at every pixel (its spatial wavelength
    at angular distance rho from the axis is wavelength_deg * sin(rho)). If 360 / wavelength_deg is
    not whole (48 deg: 7.5 cycles) the grating has a seam at beta = +-180, a half-plane through
    the axis, where the phase jumps; ``whole_cycles=True`` instead rounds the number of cycles
    half up (48 -> 8 cycles of 45 deg), seamless. The wavelength used is in the scene name,
    "grating-<wavelength>".
    """
    if wavelength_deg <= 0:
        raise ValueError(f"wavelength must be positive, got {wavelength_deg!r}")
    if not 0.0 <= contrast <= 1.0:
        raise ValueError(f"contrast must lie in [0, 1], got {contrast!r}")
    if int(height) != height or height < MIN_HEIGHT:
        raise ValueError(f"height must be an integer >= {MIN_HEIGHT}, got {height!r}")
    height = int(height)
    if whole_cycles:
        wavelength_deg = 360.0 / max(1, int(np.floor(360.0 / wavelength_deg + 0.5)))
    lon, _ = panorama_lonlat(height)
    row = 0.5 * (1.0 + contrast * np.sin(2.0 * np.pi * np.rad2deg(lon) / wavelength_deg))
    pano = np.ascontiguousarray(np.broadcast_to(row.astype(np.float32), (height, 2 * height)))
    return Scene(name=f"grating-{wavelength_deg:g}", seed=0, kind="grating",
                 panorama=np.clip(pano, 0.0, 1.0), frame=grating_frame(axis))


# --------------------------------------------------------------------------------------------
# Contrast metrics (paper, section 4.3 / Table 1)


def contrast_metrics(image: np.ndarray, weights: np.ndarray | None = None) -> dict[str, float]:
    """RMS and MAD contrast of pixel values (0..1 scale), as the paper defines them.

    C_RMS = std / mean, C_MAD = mean absolute deviation from the mean. ``weights`` (same shape) may
    be a boolean mask (e.g. geometry.circle_mask() for a fisheye image) or solid-angle weights
    (panorama_weights() for a panorama). The paper's third metric, C_RAPS, is not computed.
    Returns mean, std, C_RMS, C_MAD.
    """
    img = np.asarray(image, dtype=np.float64)
    w = np.ones_like(img) if weights is None else np.broadcast_to(
        np.asarray(weights, dtype=np.float64), img.shape)
    w = w / w.sum()
    mean = float(np.sum(img * w))
    std = float(np.sqrt(np.sum((img - mean) ** 2 * w)))
    mad = float(np.sum(np.abs(img - mean) * w))
    return {"mean": mean, "std": std, "C_RMS": std / mean if mean > 0 else 0.0, "C_MAD": mad}


def scene_contrast(scene: Scene) -> dict[str, float]:
    """contrast_metrics of a scene's panorama, weighted by solid angle."""
    return contrast_metrics(scene.panorama, panorama_weights(scene.height))


# --------------------------------------------------------------------------------------------
# Receptive-field mapping stimulus


def _lens_rays(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Camera-frame rays at (possibly fractional) pixel positions (col u, row v), the lens of
    geometry (equidistant, docs/conventions.md section 3); equals geometry.pixel_rays() at integer positions."""
    du, dv = u - geometry.CENTRE_PX, v - geometry.CENTRE_PX
    theta = np.deg2rad(np.hypot(du, dv) / geometry.CIRCLE_RADIUS_PX * geometry.HALF_FOV_DEG)
    psi = np.arctan2(dv, du)
    s = np.sin(theta)
    return np.stack([np.cos(theta), s * np.cos(psi), -s * np.sin(psi)], axis=-1)


def _ray_az_el_deg(rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    az = np.rad2deg(np.arctan2(rays[..., 1], rays[..., 0]))
    el = np.rad2deg(np.arcsin(np.clip(rays[..., 2], -1.0, 1.0)))
    return az, el


def _wrap_deg(a):
    return (a + 180.0) % 360.0 - 180.0


class SquareStimulus:
    """A small bright square on a dark background for receptive-field mapping (paper 4.2).

    The square is square in azimuth/elevation: a pixel is inside when |az - az0| <= size/2 and
    |el - el0| <= size/2 for its ray's azimuth atan2(y, x) and elevation asin(z). Edges are
    anti-aliased analytically: along each coordinate the coverage ramps linearly over the pixel's
    footprint in that coordinate (precomputed from the rays at the pixel's edges), which matches
    box-filtered supersampling closely (within a few per cent of the square's mass; it degrades
    within ~5 deg of the zenith and nadir, where azimuth is ill-defined). Outside the image circle
    the image is 0. ``render_supersampled`` is the slow brute-force reference.
    """

    def __init__(self, size_deg: float = 5.7, background: float = 0.05, foreground: float = 0.95):
        self.size_deg = float(size_deg)
        self.background = float(background)
        self.foreground = float(foreground)
        mask = geometry.circle_mask()
        self._index = np.flatnonzero(mask.ravel())
        v, u = np.nonzero(mask)
        u, v = u.astype(np.float64), v.astype(np.float64)
        az, el = _ray_az_el_deg(_lens_rays(u, v))
        width_az = np.zeros_like(az)
        width_el = np.zeros_like(el)
        for du, dv in ((0.5, 0.0), (0.0, 0.5)):
            az_a, el_a = _ray_az_el_deg(_lens_rays(u + du, v + dv))
            az_b, el_b = _ray_az_el_deg(_lens_rays(u - du, v - dv))
            width_az += np.abs(_wrap_deg(az_a - az_b))
            width_el += np.abs(el_a - el_b)
        self._az = az.astype(np.float32)
        self._el = el.astype(np.float32)
        self._inv_w_az = (1.0 / np.maximum(width_az, 1e-6)).astype(np.float32)
        self._inv_w_el = (1.0 / np.maximum(width_el, 1e-6)).astype(np.float32)
        n = self._az.size
        self._a = np.empty(n, np.float32)
        self._b = np.empty(n, np.float32)

    def render(self, az_deg: float, el_deg: float) -> np.ndarray:
        """Image (240, 240) float32 of the square centred at (az_deg, el_deg)."""
        half = np.float32(self.size_deg / 2)
        a, b = self._a, self._b
        # azimuth distance, wrapped to [0, 180]
        np.subtract(self._az, np.float32(_wrap_deg(float(az_deg))), out=a)
        np.abs(a, out=a)
        np.subtract(np.float32(360.0), a, out=b)
        np.minimum(a, b, out=a)
        np.subtract(half, a, out=a)
        np.multiply(a, self._inv_w_az, out=a)
        np.add(a, np.float32(0.5), out=a)
        np.clip(a, 0.0, 1.0, out=a)
        np.subtract(self._el, np.float32(el_deg), out=b)
        np.abs(b, out=b)
        np.subtract(half, b, out=b)
        np.multiply(b, self._inv_w_el, out=b)
        np.add(b, np.float32(0.5), out=b)
        np.clip(b, 0.0, 1.0, out=b)
        np.multiply(a, b, out=a)
        np.multiply(a, np.float32(self.foreground - self.background), out=a)
        np.add(a, np.float32(self.background), out=a)
        image = np.zeros(geometry.IMAGE_SIZE * geometry.IMAGE_SIZE, dtype=np.float32)
        image[self._index] = a
        return image.reshape(geometry.IMAGE_SIZE, geometry.IMAGE_SIZE)

    def render_supersampled(self, az_deg: float, el_deg: float, factor: int = 8) -> np.ndarray:
        """Slow reference: box-filtered factor x factor supersampling of the same square."""
        size = geometry.IMAGE_SIZE
        offs = (np.arange(factor) + 0.5) / factor - 0.5
        v, u = np.mgrid[0:size, 0:size].astype(np.float64)
        acc = np.zeros((size, size))
        half = self.size_deg / 2
        for ou in offs:
            for ov in offs:
                az, el = _ray_az_el_deg(_lens_rays(u + ou, v + ov))
                acc += (np.abs(_wrap_deg(az - az_deg)) <= half) & (np.abs(el - el_deg) <= half)
        image = self.background + (self.foreground - self.background) * acc / factor ** 2
        return np.where(geometry.circle_mask(), image, 0.0).astype(np.float32)


class DriftingGrating:
    """A sine grating in elevation drifting vertically, as in the paper's LED arena (4.1).

    Luminance 0.5 (1 + contrast sin(2 pi (el + shift) / wavelength)) for each pixel's ray elevation
    el = asin(z), with shift = speed * t: positive speeds move the stripes downward (the VS cells'
    preferred direction). Unlike a rotating panorama this has no seam for wavelengths that do not
    divide 360 deg (48 deg gives 7.5 cycles), and every pixel sees the same temporal frequency
    speed / wavelength. Sampled at the pixel centres: the sensor's 0.77 deg pixels resolve
    wavelengths down to a few degrees without aliasing. 0 outside the image circle.
    """

    def __init__(self, wavelength_deg: float, contrast: float = 0.3):
        if not wavelength_deg > 0 or not 0 <= contrast <= 1:
            raise ValueError("DriftingGrating needs wavelength_deg > 0 and 0 <= contrast <= 1")
        self.wavelength_deg = float(wavelength_deg)
        self.contrast = float(contrast)
        mask = geometry.circle_mask()
        self._index = np.flatnonzero(mask.ravel())
        el = np.rad2deg(np.arcsin(np.clip(geometry.pixel_rays()[..., 2][mask], -1.0, 1.0)))
        self._phase = (2 * np.pi * el / self.wavelength_deg).astype(np.float64)

    def render(self, shift_deg: float) -> np.ndarray:
        """Image (240, 240) float32 with the stripes moved down by shift_deg of elevation."""
        values = 0.5 * (1.0 + self.contrast * np.sin(self._phase + 2 * np.pi * shift_deg / self.wavelength_deg))
        image = np.zeros(geometry.IMAGE_SIZE * geometry.IMAGE_SIZE, dtype=np.float32)
        image[self._index] = values
        return image.reshape(geometry.IMAGE_SIZE, geometry.IMAGE_SIZE)
