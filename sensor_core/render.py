"""Fisheye renderer: what the 185 deg camera sees of a spherical scene in a given orientation.

Each pixel's viewing ray (geometry.pixel_rays) is rotated to the world (orientation, camera to
world) and then into the scene's panorama frame (scene.frame), converted to longitude/latitude and
looked up in the equirectangular panorama with bilinear interpolation (cv2.remap, longitude wrapped
at the +-180 deg seam). Pixels outside the image circle are exactly 0.

Anti-aliasing: the sensor samples about 0.77 deg per pixel radially (finer, down to 0.48 deg,
tangentially near the rim), much coarser than a 1024-row panorama (0.18 deg per row). The
panorama is therefore prefiltered once, at construction, with a Gaussian of PREFILTER_SIGMA_DEG
(0.35 deg) in angle on the sphere: in latitude by a separable Gaussian across rows (continued
over the poles, where the row above the top is the top row half a turn away), in longitude by a
per-row circular Gaussian of width sigma / cos(latitude) applied in the Fourier domain (exact,
wraps at the seam, goes to the row mean at the poles). That attenuates the sensor's Nyquist
frequency (0.65 cycles/deg) to 0.36 and anything that would alias to low frequencies (> 1.3
cycles/deg) below 0.02.

Speed: per frame one numba loop over the ~45k inside-circle rays rotates each ray and writes its
panorama column and row (longitude = atan2(y, x), latitude = atan2(z, hypot(x, y))) into
preallocated maps, then cv2.remap resamples. The angles come from a polynomial atan2 (`_atan2`,
within 6e-7 rad, 2e-4 of a panorama pixel) rather than numpy's arctan2/arcsin: on an AVX2 machine
without AVX-512 those took 1.8 ms a frame (28 and 10 ns an element) against 0.1 ms for the loop.
Nothing is allocated per frame but the output image.

The rays are kept in panorama tile order rather than in pixel order: `_tile_order` sorts them by
the tile of TILE_ROWS x TILE_COLS panorama pixels their lookup falls in, again every REORDER_FRAMES
renders as the camera turns, and `_scatter` puts each value at its pixel. The prefiltered panorama
is 8 MB and a frame's lookups touch about 2 MB of it; in pixel order they jump between panorama
rows 8 KB apart, and once the pipeline's stages had evicted the panorama from the caches remap took
0.8-1.1 ms a frame in the stand-in (0.18 ms with the panorama cached); in tile order 0.35-0.45 ms.
The last FIXED_TAIL rays keep their places: `_panorama_maps` is vectorised (fastmath), and a ray
computed in the loop's remainder can come out one float32 step away from the same ray computed in
the vector body, whose lanes all compute alike. With those rays where they were, every ray's map
entry is the one of pixel order, remap's value at a position depends on that position's entries
only, and the images are the same bit for bit (tests/test_standin_speed_equivalence.py).

Lens and pose: the renderer takes the true lens (sensor_core.optics.Lens; the nominal one keeps
geometry's rays and circle, the code path and the frames of the first releases) and draws 0 where
that lens lights nothing. `render_pose(camera_to_ned, position)` and `median_depth()` are the
interface it shares with the renderers of worlds with depth (sensor_core.world): the panorama is at
infinity, so the position is ignored and the depth is infinite.
"""

from __future__ import annotations

import copy
import math

import cv2
import numpy as np
from numba import njit

from . import geometry
from .optics import NOMINAL_LENS, Lens
from .scenes import Scene
from .trajectory import FRD_TO_CAMERA0

PREFILTER_SIGMA_DEG = 0.35   # Gaussian prefilter of the panorama, degrees on the sphere
_POLE_PAD = 1                # rows added above the north and below the south pole for remap
_MAX_MAP_COLS = 32000        # cv2.remap needs map sides < SHRT_MAX
TILE_ROWS, TILE_COLS = 8, 16  # the rays' lookup order: panorama tiles of 8 rows of 64 bytes (16 float32)
REORDER_FRAMES = 32          # renders between re-sorts of the rays (the camera turns < 6 deg in 32 frames)
FIXED_TAIL = 256             # rays at the end that keep their places: more than any remainder of a vector loop


# atan(t) ~ t * P(t^2) on [0, 1], P of degree 6: a near-minimax least-squares fit (iteratively
# reweighted, Chebyshev nodes); largest error 2.7e-7 rad, with float32 rounding 6e-7 (tests/test_render.py)
_ATAN_COEFFS = (0.9999966127717971, -0.3331826604308564, 0.19813002438920618, -0.13246958317527646,
                0.07980348478875277, -0.033720696673741876, 0.006841223186655157)
_A0, _A1, _A2, _A3, _A4, _A5, _A6 = (np.float32(c) for c in _ATAN_COEFFS)
_HALF_PI = np.float32(np.pi / 2)
_PI = np.float32(np.pi)


@njit(inline="always", fastmath=True)
def _atan2(y, x):
    """atan2 in float32 to 2.7e-7 rad: octant reduction to t in [0, 1], then the polynomial."""
    ax, ay = abs(x), abs(y)
    big, small = max(ax, ay), min(ax, ay)
    t = small / big if big > 0 else np.float32(0.0)
    s = t * t
    r = t * (_A0 + s * (_A1 + s * (_A2 + s * (_A3 + s * (_A4 + s * (_A5 + s * _A6))))))
    r = _HALF_PI - r if ay > ax else r
    r = _PI - r if x < 0 else r
    return -r if y < 0 else r


@njit(cache=True, fastmath=True, nogil=True)
def atan2_f32(y, x, out):
    """`_atan2` over arrays (for its test)."""
    for k in range(y.size):
        out[k] = _atan2(y[k], x[k])


@njit(cache=True, fastmath=True, nogil=True)
def _panorama_maps(m, rays, col_scale, col_offset, row_scale, row_offset, map_x, map_y):
    """map_x/map_y (flat) = the panorama column and row of each ray (3, N) rotated by m (3, 3)."""
    m00, m01, m02 = m[0, 0], m[0, 1], m[0, 2]
    m10, m11, m12 = m[1, 0], m[1, 1], m[1, 2]
    m20, m21, m22 = m[2, 0], m[2, 1], m[2, 2]
    for k in range(rays.shape[1]):
        rx, ry, rz = rays[0, k], rays[1, k], rays[2, k]
        x = m00 * rx + m01 * ry + m02 * rz
        y = m10 * rx + m11 * ry + m12 * rz
        z = m20 * rx + m21 * ry + m22 * rz
        map_x[k] = _atan2(y, x) * col_scale + col_offset                      # longitude
        map_y[k] = _atan2(z, np.sqrt(x * x + y * y)) * row_scale + row_offset   # latitude


@njit(cache=True, nogil=True)
def _tile_order(map_x, map_y, n, tile_rows, tile_cols, tiles_x, n_tiles):
    """The permutation that sorts the first n rays by the panorama tile their lookup falls in
    (map_x/map_y: their column and row), stable within a tile: a counting sort, O(n + tiles).
    Columns outside the panorama (remap wraps them) go to the nearest edge tile."""
    key = np.empty(n, np.int64)
    counts = np.zeros(n_tiles + 1, np.int64)
    for k in range(n):
        tx = min(max(int(map_x[k]) // tile_cols, 0), tiles_x - 1)
        ty = min(max(int(map_y[k]) // tile_rows, 0), n_tiles // tiles_x - 1)
        key[k] = ty * tiles_x + tx
        counts[key[k] + 1] += 1
    for t in range(n_tiles):
        counts[t + 1] += counts[t]
    order = np.empty(n, np.int64)
    for k in range(n):
        order[counts[key[k]]] = k
        counts[key[k]] += 1
    return order


@njit(cache=True, nogil=True)
def _scatter(values, index, out):
    """out (flat) = 0, then out[index[k]] = values[k] for the inside rays: the image of the rays'
    values in one pass (numpy's zeros and fancy assignment took 0.12 ms a frame)."""
    out[:] = 0.0
    for k in range(index.size):
        out[index[k]] = values[k]


def _pole_extension(pano: np.ndarray, rows: int) -> tuple[np.ndarray, np.ndarray]:
    """Rows beyond the north and south poles: row -1 - j is row j half a turn (W/2) away."""
    half = pano.shape[1] // 2
    top = np.roll(pano[:rows][::-1], half, axis=1)
    bottom = np.roll(pano[-rows:][::-1], half, axis=1)
    return top, bottom


def prefilter_panorama(panorama: np.ndarray, sigma_deg: float = PREFILTER_SIGMA_DEG) -> np.ndarray:
    """Gaussian blur of an equirectangular panorama by ``sigma_deg`` of angle on the sphere.

    Latitude: separable Gaussian across rows with the pole continuation of _pole_extension.
    Longitude: per row, circular Gaussian of sigma_deg / cos(latitude), via the row's FFT.
    Returns float32 of the same shape, clipped to [0, 1]. ``sigma_deg <= 0`` returns a copy.
    """
    pano = np.asarray(panorama, dtype=np.float32)
    height, width = pano.shape
    if sigma_deg <= 0:
        return pano.copy()
    deg_per_row = 180.0 / height
    sigma_rows = sigma_deg / deg_per_row
    radius = max(1, int(np.ceil(4.0 * sigma_rows)))
    if radius < height:
        top, bottom = _pole_extension(pano, radius)
        padded = np.vstack([top, pano, bottom])
        x = np.arange(-radius, radius + 1, dtype=np.float64)
        kernel = np.exp(-0.5 * (x / sigma_rows) ** 2)
        kernel = (kernel / kernel.sum()).astype(np.float32)
        blurred = cv2.sepFilter2D(padded, cv2.CV_32F, np.ones(1, np.float32), kernel,
                                  borderType=cv2.BORDER_REPLICATE)
        pano = blurred[radius:radius + height]
    lat = np.deg2rad(90.0 - 180.0 * (np.arange(height) + 0.5) / height)
    sigma_lon_deg = sigma_deg / np.maximum(np.cos(lat), 1e-9)           # per row
    cycles = np.arange(width // 2 + 1)                                    # cycles per 360 deg
    transfer = np.exp(-2.0 * np.pi ** 2 * (sigma_lon_deg[:, None] / 360.0) ** 2 * cycles ** 2)
    spectrum = np.fft.rfft(pano, axis=1)
    spectrum *= transfer.astype(np.float32)
    out = np.fft.irfft(spectrum, n=width, axis=1).astype(np.float32)
    return np.clip(out, 0.0, 1.0)


class FisheyeRenderer:
    """Renders a Scene through the sensor's fisheye lens (docs/conventions.md section 3) for a camera orientation.

    Construction prefilters the panorama (``prefilter_sigma_deg``, 0 disables it) and precomputes
    the rays; render() reuses internal buffers, so use one renderer per thread.

    ``lens`` is the true lens (sensor_core.optics; None or the nominal lens: geometry's, the frames
    of the first releases bit for bit): the rays are its pixel rays, and the pixels it does not
    light (``lens.lit_mask()``) are 0.
    """

    def __init__(self, scene: Scene, prefilter_sigma_deg: float = PREFILTER_SIGMA_DEG, lens: Lens | None = None):
        self.scene = scene
        self.lens = NOMINAL_LENS if lens is None else lens
        if not isinstance(self.lens, Lens):
            raise ValueError(f"the lens must be a sensor_core.optics.Lens, got {type(lens).__name__}")
        self.prefilter_sigma_deg = float(prefilter_sigma_deg)
        filtered = prefilter_panorama(scene.panorama, self.prefilter_sigma_deg)
        height, width = filtered.shape
        top, bottom = _pole_extension(filtered, _POLE_PAD)
        self._pano = np.ascontiguousarray(np.vstack([top, filtered, bottom]))
        self._pano.flags.writeable = False
        #: the prefiltered panorama (H, 2H), a read-only view without the pole rows
        self.prefiltered = self._pano[_POLE_PAD:_POLE_PAD + height]
        self._frame = np.asarray(scene.frame, dtype=np.float64)
        self._m64 = np.empty((3, 3), np.float64)

        # pano map coordinates: col = lon * W / 2pi + (W/2 - 1/2), row = -lat * H / pi + (H/2 - 1/2)
        # (+ the pole padding); remap wraps columns (BORDER_WRAP) and never leaves the rows.
        self._col_scale = np.float32(width / (2.0 * np.pi))
        self._col_offset = np.float32(width / 2.0 - 0.5)
        self._row_scale = np.float32(-height / np.pi)
        self._row_offset = np.float32(height / 2.0 - 0.5 + _POLE_PAD)

        nominal = self.lens.is_nominal
        inside = (geometry.circle_mask() if nominal else self.lens.lit_mask()).ravel()
        self._index = np.flatnonzero(inside)
        n = self._index.size
        self.n_inside = n
        n_rows = -(-n // _MAX_MAP_COLS)
        n_cols = -(-n // n_rows)
        self._n_padded = n_rows * n_cols
        rays = (geometry.pixel_rays() if nominal else self.lens.pixel_rays()).reshape(-1, 3)[self._index]
        padded = np.zeros((3, self._n_padded), dtype=np.float32)
        padded[0] = 1.0                                 # padding entries look straight ahead
        padded[:, :n] = rays.T
        self._rays = padded                             # (3, N) camera-frame rays, C order
        self._m32 = np.empty((3, 3), np.float32)
        self._map_x = np.empty((n_rows, n_cols), np.float32)
        self._map_y = np.empty((n_rows, n_cols), np.float32)
        self._values = np.empty((n_rows, n_cols), np.float32)
        self._tiles_x = -(-width // TILE_COLS)
        self._n_tiles = self._tiles_x * -(-self._pano.shape[0] // TILE_ROWS)
        self._renders = 0                               # renders since construction: when to re-sort

    def _reorder(self) -> None:
        """Sorts the rays but the last FIXED_TAIL by the panorama tile of this frame's lookups (module
        docstring). New arrays, not in place: a sibling shares the old ones."""
        n = max(0, self.n_inside - FIXED_TAIL)
        order = _tile_order(self._map_x.reshape(-1), self._map_y.reshape(-1), n, TILE_ROWS, TILE_COLS,
                            self._tiles_x, self._n_tiles)
        rays, index = self._rays.copy(), self._index.copy()
        rays[:, :n] = np.take(self._rays, order, axis=1)   # 7x faster than rays[:, order]
        index[:n] = self._index[order]
        self._rays, self._index = rays, index

    def sibling(self) -> "FisheyeRenderer":
        """A renderer of the same prefiltered panorama with buffers of its own (cheap: the
        panorama, maps and rays are shared, read-only), for a second camera on another thread."""
        other = copy.copy(self)
        other._m64 = np.empty_like(self._m64)
        other._m32 = np.empty_like(self._m32)
        other._map_x = np.empty_like(self._map_x)
        other._map_y = np.empty_like(self._map_y)
        other._values = np.empty_like(self._values)
        return other

    def render(self, orientation: np.ndarray) -> np.ndarray:
        """Image (240, 240) float32 for ``orientation``, the camera-to-world rotation (3x3)."""
        # pano_dir = frame @ orientation @ ray, and its panorama column and row, in one loop
        np.matmul(self._frame, orientation, out=self._m64)
        self._m32[...] = self._m64
        _panorama_maps(self._m32, self._rays, self._col_scale, self._col_offset, self._row_scale, self._row_offset,
                       self._map_x.reshape(-1), self._map_y.reshape(-1))
        cv2.remap(self._pano, self._map_x, self._map_y, cv2.INTER_LINEAR, dst=self._values,
                  borderMode=cv2.BORDER_WRAP)
        image = np.empty(geometry.IMAGE_SIZE * geometry.IMAGE_SIZE, dtype=np.float32)
        _scatter(self._values.reshape(-1), self._index, image)
        if self._renders % REORDER_FRAMES == 0:         # for the next frames: this one's image is made
            self._reorder()
        self._renders += 1
        return image.reshape(geometry.IMAGE_SIZE, geometry.IMAGE_SIZE)

    def render_pose(self, camera_to_ned: np.ndarray, position_ned: np.ndarray) -> np.ndarray:
        """Image (240, 240) float32 of a camera with rotation ``camera_to_ned`` (camera components to
        NED, trajectory.VehicleState.camera_to_ned) at ``position_ned``. The panorama is at infinity,
        so the position changes nothing; the orientation in the renderer's world (north, east, up in
        the project's components) is FRD_TO_CAMERA0 @ camera_to_ned, which for a rotation-only
        trajectory is the orientation R of docs/conventions.md section 1 exactly (sensor_core.trajectory),
        so these frames are render(R)'s bit for bit. The shared interface of the world renderers
        (sensor_core.world)."""
        return self.render(FRD_TO_CAMERA0 @ camera_to_ned)

    def median_depth(self) -> float:
        """The median distance of what the last render saw: a panorama is at infinity."""
        return math.inf

    def render_sequence(self, orientations) -> np.ndarray:
        """Images (T, 240, 240) float32 for a sequence of orientations."""
        return np.stack([self.render(r) for r in orientations]) if len(orientations) else \
            np.zeros((0, geometry.IMAGE_SIZE, geometry.IMAGE_SIZE), np.float32)
