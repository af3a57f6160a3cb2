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

Speed: per frame the rotation is one (3, 3) @ (3, N) float32 matmul over the ~45k inside-circle
rays (a single BLAS call, faster than both an (N, 3) @ (3, 3) matmul and nine scalar
multiply-adds in numpy), longitude/latitude come from float32 arctan2/arcsin (SIMD), the map is
written into preallocated arrays and resampled by cv2.remap; nothing is allocated per frame but
the output image.
"""

from __future__ import annotations

import copy

import cv2
import numpy as np

from . import geometry
from .scenes import Scene

PREFILTER_SIGMA_DEG = 0.35   # Gaussian prefilter of the panorama, degrees on the sphere
_POLE_PAD = 1                # rows added above the north and below the south pole for remap
_MAX_MAP_COLS = 32000        # cv2.remap needs map sides < SHRT_MAX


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
    """Renders a Scene through the sensor's fisheye lens (SPEC 2) for a camera orientation.

    Construction prefilters the panorama (``prefilter_sigma_deg``, 0 disables it) and precomputes
    the rays; render() reuses internal buffers, so use one renderer per thread.
    """

    def __init__(self, scene: Scene, prefilter_sigma_deg: float = PREFILTER_SIGMA_DEG):
        self.scene = scene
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

        inside = geometry.circle_mask().ravel()
        self._index = np.flatnonzero(inside)
        n = self._index.size
        self.n_inside = n
        n_rows = -(-n // _MAX_MAP_COLS)
        n_cols = -(-n // n_rows)
        self._n_padded = n_rows * n_cols
        rays = geometry.pixel_rays().reshape(-1, 3)[self._index]
        padded = np.zeros((3, self._n_padded), dtype=np.float32)
        padded[0] = 1.0                                 # padding entries look straight ahead
        padded[:, :n] = rays.T
        self._rays = padded                             # (3, N) camera-frame rays, C order
        self._rotated = np.empty_like(padded)           # (3, N) rays in the panorama frame
        self._m32 = np.empty((3, 3), np.float32)
        self._map_x = np.empty((n_rows, n_cols), np.float32)
        self._map_y = np.empty((n_rows, n_cols), np.float32)
        self._values = np.empty((n_rows, n_cols), np.float32)

    def sibling(self) -> "FisheyeRenderer":
        """A renderer of the same prefiltered panorama with buffers of its own (cheap: the
        panorama, maps and rays are shared, read-only), for a second camera on another thread."""
        other = copy.copy(self)
        other._m64 = np.empty_like(self._m64)
        other._m32 = np.empty_like(self._m32)
        other._rotated = np.empty_like(self._rotated)
        other._map_x = np.empty_like(self._map_x)
        other._map_y = np.empty_like(self._map_y)
        other._values = np.empty_like(self._values)
        return other

    def render(self, orientation: np.ndarray) -> np.ndarray:
        """Image (240, 240) float32 for ``orientation``, the camera-to-world rotation (3x3)."""
        # pano_dir = frame @ orientation @ ray for all rays at once: a (3,3) @ (3,N) float32 GEMM
        # (one BLAS call, ~20 us for 45k rays; the (N,3) @ (3,3) form is several times slower).
        np.matmul(self._frame, orientation, out=self._m64)
        self._m32[...] = self._m64
        np.matmul(self._m32, self._rays, out=self._rotated)
        px, py, pz = self._rotated
        map_x = self._map_x.reshape(-1)
        map_y = self._map_y.reshape(-1)
        np.arctan2(py, px, out=map_x)                   # longitude
        np.multiply(map_x, self._col_scale, out=map_x)
        np.add(map_x, self._col_offset, out=map_x)
        np.clip(pz, -1.0, 1.0, out=pz)
        np.arcsin(pz, out=map_y)                        # latitude
        np.multiply(map_y, self._row_scale, out=map_y)
        np.add(map_y, self._row_offset, out=map_y)
        cv2.remap(self._pano, self._map_x, self._map_y, cv2.INTER_LINEAR, dst=self._values,
                  borderMode=cv2.BORDER_WRAP)
        image = np.zeros(geometry.IMAGE_SIZE * geometry.IMAGE_SIZE, dtype=np.float32)
        image[self._index] = self._values.reshape(-1)[:self.n_inside]
        return image.reshape(geometry.IMAGE_SIZE, geometry.IMAGE_SIZE)

    def render_sequence(self, orientations) -> np.ndarray:
        """Images (T, 240, 240) float32 for a sequence of orientations."""
        return np.stack([self.render(r) for r in orientations]) if len(orientations) else \
            np.zeros((0, geometry.IMAGE_SIZE, geometry.IMAGE_SIZE), np.float32)
