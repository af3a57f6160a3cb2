"""The flow field a person can read: block means of the local motion, as arrows in image pixels.

The EMD's local output is noisy by nature (each detector sees one pair of photoreceptors); the
rotation shows in the field, not in one detector. `block_mean_field` averages the flow samples of
square blocks of the image (only samples inside the lens's image circle, only finite ones) and
gives one arrow per block: its origin the mean pixel centre of the samples averaged, its vector
the mean flow. `arrow_scale` chooses image pixels per flow unit so that the longest arrows (a
high percentile, robust to one wild block) span about one block.

Coordinates: pixel (row r, column c) covers [c, c + 1) x [r, r + 1) with the origin at the top-left
corner of the top-left pixel (Foxglove's image convention), so its centre is (c + 0.5, r + 0.5); x
grows rightward, y downward, as the flow's components 0 and 1 do (docs/conventions.md). Flow sample
(i, j) at stride s is pixel (row i*s, column j*s) (docs/icd.md, FLOW).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import CENTRE_PX, CIRCLE_RADIUS_PX, PIXEL_CENTRE

DEFAULT_BLOCK_PX = 24               # 10 x 10 blocks over the 240-pixel image
SCALE_PERCENTILE = 95.0             # the "longest arrows" that span one block
MIN_SAMPLES_FRACTION = 0.25         # a block's arrow needs a quarter of a whole block's samples


@dataclass(frozen=True, slots=True)
class ArrowField:
    """One arrow per block with samples: origins `x`, `y` (pixels, Foxglove's convention), mean
    flow `u` (rightward), `v` (downward) in flow units, and how many samples each block averaged."""

    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    v: np.ndarray
    samples: np.ndarray
    block_px: int

    def __len__(self) -> int:
        return len(self.x)

    @property
    def magnitude(self) -> np.ndarray:
        return np.hypot(self.u, self.v)


def _inside_circle(rows_px: np.ndarray, cols_px: np.ndarray) -> np.ndarray:
    """Samples whose pixel lies in the image circle (pixel indices: the centre is CENTRE_PX)."""
    return np.hypot(cols_px[None, :] - CENTRE_PX, rows_px[:, None] - CENTRE_PX) <= CIRCLE_RADIUS_PX


def block_mean_field(values: np.ndarray, stride: int, block_px: int = DEFAULT_BLOCK_PX,
                     circle: bool = True, min_fraction: float = MIN_SAMPLES_FRACTION) -> ArrowField:
    """The block means of a flow (2, h, w) sampled every `stride` pixels: blocks of `block_px`
    pixels (at least one sample), over the samples inside the image circle (`circle`) that are
    finite in both components; a block with fewer such samples than `min_fraction` of a whole
    block's has no arrow (a sliver at the circle's rim averages a few noisy detectors into one
    long wild arrow)."""
    values = np.asarray(values)
    if values.ndim != 3 or values.shape[0] != 2:
        raise ValueError(f"flow must have shape (2, h, w), got {values.shape}")
    if stride < 1 or block_px < 1:
        raise ValueError("stride and block size must be at least 1 pixel")
    _, h, w = values.shape
    rows_px = np.arange(h) * stride
    cols_px = np.arange(w) * stride
    keep = np.isfinite(values[0]) & np.isfinite(values[1])
    if circle:
        keep &= _inside_circle(rows_px, cols_px)
    block = max(block_px, stride)
    bi = (rows_px // block).astype(np.intp)             # block row of each sample row
    bj = (cols_px // block).astype(np.intp)
    nbi, nbj = int(bi[-1]) + 1 if h else 0, int(bj[-1]) + 1 if w else 0
    label = (bi[:, None] * nbj + bj[None, :])[keep]
    n_blocks = nbi * nbj
    count = np.bincount(label, minlength=n_blocks).astype(np.float64)
    sums = [np.bincount(label, weights=a, minlength=n_blocks)
            for a in (values[0][keep].astype(np.float64), values[1][keep].astype(np.float64),
                      np.broadcast_to(cols_px[None, :] + PIXEL_CENTRE, (h, w))[keep].astype(np.float64),
                      np.broadcast_to(rows_px[:, None] + PIXEL_CENTRE, (h, w))[keep].astype(np.float64))]
    per_block = (-(-block // stride)) ** 2             # samples of a whole block
    has = (count > 0) & (count >= min_fraction * per_block)
    n = count[has]
    u, v, x, y = (s[has] / n for s in sums)
    return ArrowField(x, y, u, v, n.astype(np.int64), block)


def arrow_scale(field: ArrowField, span_px: float | None = None, percentile: float = SCALE_PERCENTILE) -> float:
    """Image pixels per flow unit so that the `percentile` of the arrows' magnitudes spans
    `span_px` (default: one block); NaN when the field has no motion."""
    span = float(field.block_px if span_px is None else span_px)
    mag = field.magnitude
    mag = mag[mag > 0]
    if not mag.size:
        return float("nan")
    ref = float(np.percentile(mag, percentile))
    return span / ref if ref > 0 and np.isfinite(ref) else float("nan")


HEAD_FRACTION = 0.3                 # head length / arrow length ...
HEAD_MAX_FRACTION_OF_BLOCK = 0.4    # ... at most this fraction of a block
HEAD_ANGLE_DEG = 25.0


def arrow_segments(field: ArrowField, scale: float) -> np.ndarray:
    """The arrows of `field` drawn at `scale` pixels per flow unit as line segments, shape
    (n, 3, 2, 2): per arrow its shaft (origin -> end), then the two head strokes (end -> a point
    back along the shaft turned by +-HEAD_ANGLE_DEG); each segment as (start, end) of (x, y).
    Arrows of zero length are left out."""
    dx, dy = field.u * scale, field.v * scale
    length = np.hypot(dx, dy)
    sel = np.isfinite(length) & (length > 0)
    x0, y0, dx, dy, length = field.x[sel], field.y[sel], dx[sel], dy[sel], length[sel]
    x1, y1 = x0 + dx, y0 + dy
    head = np.minimum(HEAD_FRACTION * length, HEAD_MAX_FRACTION_OF_BLOCK * field.block_px)
    bx, by = -dx / length * head, -dy / length * head           # back along the shaft, head long
    ca, sa = np.cos(np.radians(HEAD_ANGLE_DEG)), np.sin(np.radians(HEAD_ANGLE_DEG))
    out = np.empty((len(x0), 3, 2, 2))
    out[:, :, 0, 0], out[:, :, 0, 1] = x1[:, None], y1[:, None]   # heads start at the tip
    out[:, 0, 0] = np.stack([x0, y0], 1)                          # the shaft starts at the origin
    out[:, 0, 1] = np.stack([x1, y1], 1)
    out[:, 1, 1] = np.stack([x1 + ca * bx - sa * by, y1 + sa * bx + ca * by], 1)
    out[:, 2, 1] = np.stack([x1 + ca * bx + sa * by, y1 - sa * bx + ca * by], 1)
    return out
