"""The flow as Foxglove image annotations (`foxglove.ImageAnnotations`, JSON), drawn over the image.

One message per camera frame, on `/camera/<i>/annotations`: a single LINE_LIST `PointsAnnotation`
holding every arrow of the block-mean flow field (`sensor_core.flowfield`), its shaft and two head
strokes, one colour per segment by the arrow's length; pixel coordinates with Foxglove's origin
(the top-left corner of the top-left pixel); the `timestamp` is its image's to the nanosecond, so
the Image panel's "Sync annotations" pairs them. The message's `metadata` says how to read the
arrows: `pixels_per_flow_unit` (an arrow's end = its origin + that x the block's mean flow),
`block_px`, `arrows`, and `flow` (what was averaged). The raw detectors stay in `/camera/<i>/flow`.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math

import numpy as np

from sensor_core.flowfield import DEFAULT_BLOCK_PX, arrow_scale, arrow_segments, block_mean_field

SCHEMA_NAME = "foxglove.ImageAnnotations"
LINE_LIST = 4                               # foxglove.PointsAnnotationType
THICKNESS_PX = 1.5
#: colour of an arrow by its length in blocks (the longest arrows span about one block)
LENGTH_BIN_EDGES = (0.5, 1.0, 1.5)
LENGTH_BIN_COLOURS = ((70, 140, 255), (0, 220, 220), (255, 225, 0), (255, 60, 40))
_COLOURS = ['{"r":%.4g,"g":%.4g,"b":%.4g,"a":1}' % tuple(c / 255 for c in rgb) for rgb in LENGTH_BIN_COLOURS]
_NO_FILL = '{"r":0,"g":0,"b":0,"a":0}'


@functools.lru_cache(maxsize=64)
def _points_template(n: int) -> str:
    """The JSON of n points, to be filled with their x, y (1/100 pixel) by one % operation."""
    return ",".join(['{"x":%.2f,"y":%.2f}'] * n)


def length_bins(segments: np.ndarray, block_px: int) -> np.ndarray:
    """The colour bin (0..3, LENGTH_BIN_EDGES) of each arrow of `flowfield.arrow_segments`, by the
    length of its shaft in blocks: the annotations, the monitor and the mp4 colour alike."""
    shaft = segments[:, 0]
    blocks = np.hypot(shaft[:, 1, 0] - shaft[:, 0, 0], shaft[:, 1, 1] - shaft[:, 0, 1]) / block_px
    return np.searchsorted(LENGTH_BIN_EDGES, blocks, side="right")


#: a field's arrow is drawn at most this many blocks long (the monitor; its colour still says its length)
MAX_FIELD_BLOCKS = 1.5


@dataclasses.dataclass(frozen=True, slots=True)
class ArrowStyle:
    """How the monitor draws a field's arrows: auto-scaled (the 95th percentile spans a block) or
    `arrow_scale` image pixels per flow unit, in one colour or coloured by length."""

    auto_scale: bool = True
    arrow_scale: float = 1.0
    colour_by_magnitude: bool = False


@dataclasses.dataclass(frozen=True, slots=True)
class FieldArrows:
    """A field's arrows as the monitor's curves take them: (x, y) of the segment pairs of the
    single-colour curve and of each length bin's (all but one of them empty), the scale used and
    the number of arrows, made with `style` for a field of `block_px`."""

    style: ArrowStyle
    block_px: int
    scale: float
    single: tuple
    bins: tuple
    count: int


def field_arrows(field, style: ArrowStyle) -> FieldArrows:
    """The arrows of a block-mean field (`flowfield.ArrowField`) for the monitor's camera view, each
    drawn at most MAX_FIELD_BLOCKS long (the EMD's magnitude follows the local contrast: a block on a
    strong edge would cross half the image) and binned by its true length (LENGTH_BIN_EDGES)."""
    empty = (np.zeros(0), np.zeros(0))
    scale = arrow_scale(field) if style.auto_scale else float(style.arrow_scale)
    if not (math.isfinite(scale) and scale > 0.0) or not len(field):
        return FieldArrows(style, field.block_px, scale, empty, (empty,) * len(LENGTH_BIN_COLOURS), 0)
    cap = MAX_FIELD_BLOCKS * field.block_px / scale
    shrink = np.minimum(1.0, cap / np.maximum(field.magnitude, 1e-300))
    drawn = dataclasses.replace(field, u=field.u * shrink, v=field.v * shrink)
    seg = arrow_segments(drawn, scale)                          # (n, 3, 2, 2): arrow, stroke, end, x/y
    if style.colour_by_magnitude:
        bins = length_bins(arrow_segments(field, scale), field.block_px)
        binned = tuple((seg[bins == k][..., 0].ravel(), seg[bins == k][..., 1].ravel())
                       for k in range(len(LENGTH_BIN_COLOURS)))
        return FieldArrows(style, field.block_px, scale, empty, binned, len(seg))
    return FieldArrows(style, field.block_px, scale, (seg[..., 0].ravel(), seg[..., 1].ravel()),
                       (empty,) * len(LENGTH_BIN_COLOURS), len(seg))


def foxglove_time(ns: int) -> tuple[int, int]:
    """(sec, nsec) of a Foxglove `time` from nanoseconds: the images' and the annotations' stamps."""
    return divmod(int(ns), 1_000_000_000)


def _stamp(publish_ns: int) -> str:
    return '{"sec":%d,"nsec":%d}' % foxglove_time(publish_ns)


def flow_annotations(values: np.ndarray, stride: int, publish_ns: int, block_px: int = DEFAULT_BLOCK_PX) -> bytes:
    """The ImageAnnotations JSON of one frame's flow (2, h, w) at `stride`, stamped `publish_ns`
    (its image's timestamp). A frame without motion gives an empty LINE_LIST."""
    field = block_mean_field(values, stride, block_px)
    scale = arrow_scale(field)
    if np.isfinite(scale):
        seg = arrow_segments(field, scale)
        colour = length_bins(seg, field.block_px)
    else:
        seg, colour, scale = np.zeros((0, 3, 2, 2)), np.zeros(0, np.intp), 0.0
    points = _points_template(len(seg) * 6) % tuple(seg.ravel().tolist())
    colours = ",".join(_COLOURS[c] for c in np.repeat(colour, 3))
    stamp = _stamp(publish_ns)
    meta = [("pixels_per_flow_unit", repr(float(scale))), ("block_px", str(field.block_px)),
            ("arrows", str(len(seg))), ("flow", "block mean of the local motion detectors inside the image circle")]
    metadata = ",".join('{"key":%s,"value":%s}' % (json.dumps(k), json.dumps(v)) for k, v in meta)
    return ('{"timestamp":%s,"circles":[],"points":[{"timestamp":%s,"type":%d,"points":[%s],"outline_color":%s,'
            '"outline_colors":[%s],"fill_color":%s,"thickness":%r}],"texts":[],"metadata":[%s]}'
            % (stamp, stamp, LINE_LIST, points, _COLOURS[1], colours, _NO_FILL, THICKNESS_PX, metadata)).encode()
