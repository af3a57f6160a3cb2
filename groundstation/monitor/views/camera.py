"""The camera image with the flow arrows and the receptive fields."""

from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui

from sensor_core.geometry import (CELL_NAMES, CENTRE_PX, CIRCLE_RADIUS_PX, HS_BAND_PX, IMAGE_SIZE, N_HS,
                                  N_VS, VS_BAND_PX)
from sensor_core import flowfield

from groundstation.annotations import LENGTH_BIN_COLOURS, MAX_FIELD_BLOCKS, ArrowStyle, field_arrows

from .common import QT_SHOW, PIXEL_CENTRE, VIEW_CENTRE, ViewCurve, full_viewport_updates


class CameraView(pg.GraphicsLayoutWidget):
    """The camera image, the local motion as arrows and (optionally) the receptive fields.

    `show(image, flow, stride, missing_rows)`: image (240, 240) uint8 (other shapes work too; None
    hides the image), flow (2, h, w) with component 0 rightward and 1 downward (OpenCV-like (h, w, 2)
    is also accepted; None removes the arrows), sample (i, j) being pixel (row i*stride, col j*stride).
    `missing_rows` (bool per row, a frame that arrived incomplete): those rows keep the previous
    frame's pixels (mid grey if there is none of that shape) and red ticks mark them at both edges.
    `field`: the flow's block-mean field (`flowfield.block_mean_field` of this stride and block size),
    computed by the caller off the paint path (the monitor's model); without it the view computes it.
    `arrows`: that field's arrows (`annotations.field_arrows`) made by the caller with the view's
    `arrow_style`; without them, or made with other settings, the view makes them.

    Arrows, `mode`:
      - "field" (the default): one arrow per `block_px` block, the mean of the detectors' local
        motion inside the image circle (`sensor_core.flowfield`, as in the Foxglove annotations and
        the mp4), from the mean pixel centre of the samples averaged; with `auto_scale` the
        95th-percentile arrow spans one block. The EMD's local output is noisy by nature; the
        rotation shows in the field. An arrow longer than MAX_FIELD_BLOCKS is drawn that long (its
        colour still says its length: red, beyond 1.5 blocks).
      - "detectors": every `arrow_stride`-th flow sample in both directions, inside the image circle,
        finite and at least `MIN_ARROW_PX` long; with `auto_scale` the 98th-percentile magnitude
        spans 2 display grid steps (grid step = stride * arrow_stride pixels).
    Without `auto_scale` the length is `arrow_scale` image pixels per flow unit (`effective_scale`
    is the scale of the last frame drawn). Each arrow is a shaft and two head segments, all drawn by
    one `PlotCurveItem(connect='pairs')` in segmented-line mode; `colour_by_magnitude` switches to
    four such curves, one per length bin (a field's bins: 0.5, 1, 1.5 blocks, the annotations'
    `LENGTH_BIN_EDGES`; the detectors': grid steps), so the number of items never changes.
    View coordinates are Foxglove's pixel convention: pixel (r, c) is centred on (c + 0.5, r + 0.5).
    """

    N_BINS = 4
    BIN_EDGES_GRID = (0.5, 1.0, 1.5)        # bin edges of the arrow length, in display grid steps
    BIN_COLOURS = LENGTH_BIN_COLOURS        # as in the Foxglove annotations and the mp4
    ARROW_COLOUR = (255, 210, 0)
    MISSING_COLOUR = (255, 40, 40)
    MISSING_TICK_PX = 10.0                  # the marks of rows that are the previous frame's, at both edges
    FIELD_COLOUR = (120, 255, 120, 150)
    HEAD_FRACTION = flowfield.HEAD_FRACTION  # head length / arrow length ...
    HEAD_MAX_GRID = 0.6                      # ... at most this many grid steps
    HEAD_ANGLE_DEG = flowfield.HEAD_ANGLE_DEG
    MIN_ARROW_PX = 0.5
    AUTO_SCALE_PERCENTILE = 98.0
    AUTO_SCALE_GRID = 2.0                    # the 98th-percentile arrow spans two grid steps
    MODES = ("field", "detectors")
    MAX_FIELD_BLOCKS = MAX_FIELD_BLOCKS      # a field's arrow is drawn at most this many blocks long

    def __init__(self, parent=None, *, mode: str = "field", block_px: int = flowfield.DEFAULT_BLOCK_PX,
                 arrow_stride: int = 1, arrow_scale: float = 1.0, auto_scale: bool = True,
                 colour_by_magnitude: bool = False, show_fields: bool = False):
        super().__init__(parent)
        full_viewport_updates(self)
        self.ci.layout.setContentsMargins(0, 0, 0, 0)
        self.view: pg.ViewBox = self.addViewBox(lockAspect=True, invertY=True, enableMenu=False)
        self.view.setMouseEnabled(x=True, y=True)        # zoom/pan allowed, auto-range never

        self.image_item = pg.ImageItem(axisOrder="row-major")
        # levels and LUT stay None: a uint8 frame goes straight to a Grayscale8 QImage (pyqtgraph
        # functions_qimage.try_make_qimage); fixed levels (0, 255) would take the Indexed8 path and
        # rebuild a 256-entry colour table in Python on every frame.
        self.image_item.setAutoDownsample(False)
        self.view.addItem(self.image_item)
        self._frame = np.zeros((IMAGE_SIZE, IMAGE_SIZE), np.uint8)
        self._has_image = False

        def arrow_curve(colour):
            c = ViewCurve(connect="pairs", skipFiniteCheck=True, antialias=False,
                                 pen=pg.mkPen(colour, width=1))
            c.setSegmentedLineMode("on")
            c.setZValue(10)
            self.view.addItem(c)
            return c

        self._single_curve = arrow_curve(self.ARROW_COLOUR)
        self._bin_curves = [arrow_curve(c) for c in self.BIN_COLOURS]
        self._curve_points = {id(c): 0 for c in [self._single_curve, *self._bin_curves]}

        # point buffers: one row of 6 x and 6 y per arrow (shaft, head 1, head 2 as pairs)
        self._capacity = 0
        self._xbuf = np.empty((0, 6))
        self._ybuf = np.empty((0, 6))
        self._grid_key = None
        self._grid_idx = self._grid_x0 = self._grid_y0 = None
        self._last_flow = None
        self._last_stride = 1
        self._last_field = None                # the block-mean field of _last_flow, computed by the caller
        self._last_arrows = None               # its arrows (annotations.field_arrows), made by the caller or here
        self._arrows_field = None              # the field they were made of
        self.arrow_count = 0                   # segments drawn (3 per arrow)
        self.effective_scale = math.nan        # image pixels per flow unit used for the last frame

        # the rows of an incomplete frame that are the previous frame's: red ticks at the image's edges
        self._missing_bar = ViewCurve(connect="pairs", skipFiniteCheck=True,
                                             pen=pg.mkPen(self.MISSING_COLOUR, width=1))
        self._missing_bar.setZValue(12)
        self.view.addItem(self._missing_bar)
        self.missing_rows = 0                  # rows of the shown image that are the previous frame's

        self._build_fields()

        if mode not in self.MODES:
            raise ValueError(f"arrow mode must be one of {self.MODES}, got {mode!r}")
        self._mode = mode
        self._block_px = max(1, int(block_px))
        self.field_arrows = 0                  # arrows of the last block-mean field drawn
        self._arrow_stride = max(1, int(arrow_stride))
        self._arrow_scale = float(arrow_scale)
        self._auto_scale = bool(auto_scale)
        self._colour_by_magnitude = bool(colour_by_magnitude)
        self._show_fields = False
        self.show_fields = show_fields

        self.view.setRange(xRange=(-2.0, IMAGE_SIZE + 2.0), yRange=(-14.0, IMAGE_SIZE + 2.0), padding=0.0)
        self.view.disableAutoRange()

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(480, 500)

    # --- the fields overlay (built once) ---------------------------------------------------------
    def _build_fields(self) -> None:
        c, r = VIEW_CENTRE, CIRCLE_RADIUS_PX
        xs, ys = [], []
        for k in range(1, N_VS):                      # VS band boundaries x = 24k, clipped to the circle
            x = float(k * VS_BAND_PX)
            h = math.sqrt(max(r * r - (x - c) ** 2, 0.0))
            xs += [x, x]
            ys += [c - h, c + h]
        for k in range(1, N_HS):                      # HS band boundaries y = 80, 160
            y = float(k * HS_BAND_PX)
            h = math.sqrt(max(r * r - (y - c) ** 2, 0.0))
            xs += [c - h, c + h]
            ys += [y, y]
        pen = pg.mkPen(self.FIELD_COLOUR, width=1)
        self._field_lines = pg.PlotCurveItem(np.array(xs), np.array(ys), connect="pairs", skipFiniteCheck=True,
                                             pen=pen)
        self._field_lines.setSegmentedLineMode("on")
        a = np.linspace(0.0, 2.0 * np.pi, 361)
        self._circle = ViewCurve(c + r * np.cos(a), c + r * np.sin(a), skipFiniteCheck=True, pen=pen)
        self._labels = []
        font = QtGui.QFont()
        font.setPointSize(7)
        for k in range(1, N_VS + 1):
            t = pg.TextItem(CELL_NAMES[k - 1], color=self.FIELD_COLOUR[:3], anchor=(0.5, 1.0))
            t.setFont(font)
            t.setPos((k - 0.5) * VS_BAND_PX, 0.0)
            self._labels.append(t)
        for item in (self._field_lines, self._circle, *self._labels):
            item.setZValue(5)
            self.view.addItem(item)

    # --- settings ------------------------------------------------------------------------------------
    @property
    def mode(self) -> str:
        return self._mode

    @mode.setter
    def mode(self, mode: str) -> None:
        if mode not in self.MODES:
            raise ValueError(f"arrow mode must be one of {self.MODES}, got {mode!r}")
        if mode != self._mode:
            self._mode = mode
            self._redraw_arrows()

    @property
    def block_px(self) -> int:
        return self._block_px

    @block_px.setter
    def block_px(self, n: int) -> None:
        n = max(1, int(n))
        if n != self._block_px:
            self._block_px = n
            self._redraw_arrows()

    @property
    def arrow_stride(self) -> int:
        return self._arrow_stride

    @arrow_stride.setter
    def arrow_stride(self, n: int) -> None:
        n = max(1, int(n))
        if n != self._arrow_stride:
            self._arrow_stride = n
            self._redraw_arrows()

    @property
    def arrow_scale(self) -> float:
        return self._arrow_scale

    @arrow_scale.setter
    def arrow_scale(self, scale: float) -> None:
        scale = float(scale)
        if not (math.isfinite(scale) and scale > 0.0):
            raise ValueError(f"arrow_scale must be a positive number, got {scale!r}")
        self._arrow_scale = scale
        self._redraw_arrows()

    @property
    def auto_scale(self) -> bool:
        return self._auto_scale

    @auto_scale.setter
    def auto_scale(self, on: bool) -> None:
        if bool(on) != self._auto_scale:
            self._auto_scale = bool(on)
            self._redraw_arrows()

    @property
    def colour_by_magnitude(self) -> bool:
        return self._colour_by_magnitude

    @colour_by_magnitude.setter
    def colour_by_magnitude(self, on: bool) -> None:
        if bool(on) != self._colour_by_magnitude:
            self._colour_by_magnitude = bool(on)
            self._redraw_arrows()

    @property
    def show_fields(self) -> bool:
        return self._show_fields

    @show_fields.setter
    def show_fields(self, on: bool) -> None:
        self._show_fields = bool(on)
        for item in (self._field_lines, self._circle, *self._labels):
            item.setVisible(self._show_fields)

    # --- data ------------------------------------------------------------------------------------------
    def show(self, image: np.ndarray | None = QT_SHOW, flow: np.ndarray | None = None, stride: int = 1,
             missing_rows: np.ndarray | None = None, *, field: flowfield.ArrowField | None = None,
             arrows=None) -> None:
        if image is QT_SHOW:
            return super().show()
        self._show_image(image, missing_rows)
        self._last_flow = None if flow is None else flow
        self._last_stride = max(1, int(stride))
        self._last_field = field
        self._last_arrows = arrows                 # annotations.FieldArrows of `field`, or None
        self._arrows_field = field
        self._redraw_arrows()

    def _show_image(self, image, missing_rows=None) -> None:
        if image is None:
            if self._has_image:
                self.image_item.clear()
                self._has_image = False
            self._mark_missing(None)
            return
        img = np.asarray(image)
        if img.dtype != np.uint8:
            img = np.clip(img, 0, 255).astype(np.uint8)
        missing = None
        if missing_rows is not None:
            missing = np.asarray(missing_rows, bool)
            if missing.shape != img.shape[:1] or not missing.any():
                missing = None
        keep_previous = missing is not None and self._has_image and img.shape == self._frame.shape
        if img.shape != self._frame.shape:
            self._frame = np.empty(img.shape, np.uint8)
        # our own C-contiguous copy: the caller may reuse its buffer while Qt still paints ours
        if missing is None:
            np.copyto(self._frame, img)
        else:
            np.copyto(self._frame, img, where=~missing[:, None])
            if not keep_previous:
                self._frame[missing] = 128
        self.image_item.setImage(self._frame, autoLevels=False)
        self._has_image = True
        self._mark_missing(missing)

    def _mark_missing(self, missing) -> None:
        count = 0 if missing is None else int(missing.sum())
        if count == 0 and self.missing_rows == 0:
            return
        self.missing_rows = count
        if count == 0:
            self._missing_bar.setData([], [])
            return
        # one horizontal tick per missing row at each edge of the image, MISSING_TICK_PX long
        rows = np.flatnonzero(missing).astype(float) + 0.5
        width = float(missing.shape[0] if self._frame.ndim < 2 else self._frame.shape[1])
        xs = np.tile([0.0, self.MISSING_TICK_PX, width - self.MISSING_TICK_PX, width], count)
        ys = np.repeat(rows, 4)
        self._missing_bar.setData(xs, ys)

    def _set_curve(self, curve: pg.PlotCurveItem, x: np.ndarray, y: np.ndarray) -> None:
        n = len(x)
        if n == 0 and self._curve_points[id(curve)] == 0:
            return                                            # already empty: nothing to do
        curve.setData(x, y)
        self._curve_points[id(curve)] = n

    def _clear_arrows(self) -> None:
        empty = self._xbuf[:0].ravel()
        for c in (self._single_curve, *self._bin_curves):
            self._set_curve(c, empty, empty)
        self.arrow_count = 0

    def _grid(self, h: int, w: int, stride: int, n: int):
        """Flat flow indices and view start points of the displayed samples inside the circle."""
        key = (h, w, stride, n)
        if key != self._grid_key:
            rows = np.arange(0, h, n)
            cols = np.arange(0, w, n)
            pr = (rows * stride).astype(np.float64)
            pc = (cols * stride).astype(np.float64)
            inside = ((np.hypot(pc[None, :] - CENTRE_PX, pr[:, None] - CENTRE_PX) <= CIRCLE_RADIUS_PX)
                      & (pr[:, None] < IMAGE_SIZE) & (pc[None, :] < IMAGE_SIZE))
            ii, jj = np.nonzero(inside)
            self._grid_idx = (rows[ii] * w + cols[jj]).astype(np.intp)
            self._grid_x0 = pc[jj] + PIXEL_CENTRE
            self._grid_y0 = pr[ii] + PIXEL_CENTRE
            self._grid_key = key
            if len(self._grid_idx) > self._capacity:
                self._capacity = len(self._grid_idx)
                self._xbuf = np.empty((self._capacity, 6))
                self._ybuf = np.empty((self._capacity, 6))
        return self._grid_idx, self._grid_x0, self._grid_y0

    def _redraw_arrows(self) -> None:
        flow = self._last_flow
        if flow is None:
            self._clear_arrows()
            return
        flow = np.asarray(flow)
        if flow.ndim == 3 and flow.shape[0] == 2:
            f0, f1 = flow[0], flow[1]
        elif flow.ndim == 3 and flow.shape[2] == 2:
            f0, f1 = flow[..., 0], flow[..., 1]
        else:
            raise ValueError(f"flow must have shape (2, h, w) or (h, w, 2), got {flow.shape}")
        if self._mode == "field":
            self._draw_field(flow if flow.shape[0] == 2 else np.stack([f0, f1]))
            return
        self.field_arrows = 0
        h, w = f0.shape
        stride, n = self._last_stride, self._arrow_stride
        idx, x0, y0 = self._grid(h, w, stride, n)
        fx = np.ravel(f0).take(idx).astype(np.float64)
        fy = np.ravel(f1).take(idx).astype(np.float64)
        mag = np.hypot(fx, fy)
        grid_px = float(stride * n)
        if self._auto_scale:
            finite = mag[np.isfinite(mag) & (mag > 0.0)]
            ref = float(np.percentile(finite, self.AUTO_SCALE_PERCENTILE)) if finite.size else 0.0
            if not (ref > 0.0 and math.isfinite(ref)):
                self.effective_scale = math.nan
                self._clear_arrows()
                return
            scale = self.AUTO_SCALE_GRID * grid_px / ref
        else:
            scale = self._arrow_scale
        self.effective_scale = scale
        length = mag * scale
        sel = np.flatnonzero(length >= self.MIN_ARROW_PX)         # NaN compares False: dropped
        if self._colour_by_magnitude:
            bins = np.searchsorted(np.asarray(self.BIN_EDGES_GRID) * grid_px, length[sel], side="right")
            order = np.argsort(bins, kind="stable")
            sel = sel[order]
            counts = np.bincount(bins, minlength=self.N_BINS)
        m = len(sel)
        if m == 0:
            self._clear_arrows()
            return
        dx = fx[sel] * scale
        dy = fy[sel] * scale
        L = length[sel]
        X = self._xbuf[:m]
        Y = self._ybuf[:m]
        X[:, 0] = x0[sel]
        Y[:, 0] = y0[sel]
        np.add(X[:, 0], dx, out=X[:, 1])
        np.add(Y[:, 0], dy, out=Y[:, 1])
        X[:, 2] = X[:, 1]
        Y[:, 2] = Y[:, 1]
        X[:, 4] = X[:, 1]
        Y[:, 4] = Y[:, 1]
        # head: the reversed shaft shortened to the head length and rotated by +-HEAD_ANGLE
        k = -np.minimum(self.HEAD_FRACTION * L, max(self.HEAD_MAX_GRID * grid_px, 3.0)) / L
        bx = dx * k
        by = dy * k
        ca = math.cos(math.radians(self.HEAD_ANGLE_DEG))
        sa = math.sin(math.radians(self.HEAD_ANGLE_DEG))
        cbx, cby, sbx, sby = ca * bx, ca * by, sa * bx, sa * by
        X[:, 3] = X[:, 1] + cbx - sby
        Y[:, 3] = Y[:, 1] + sbx + cby
        X[:, 5] = X[:, 1] + cbx + sby
        Y[:, 5] = Y[:, 1] - sbx + cby
        if self._colour_by_magnitude:
            self._set_curve(self._single_curve, X[:0].ravel(), Y[:0].ravel())
            start = 0
            for curve, count in zip(self._bin_curves, counts):
                self._set_curve(curve, X[start:start + count].ravel(), Y[start:start + count].ravel())
                start += count
        else:
            for curve in self._bin_curves:
                self._set_curve(curve, X[:0].ravel(), Y[:0].ravel())
            self._set_curve(self._single_curve, X.ravel(), Y.ravel())
        self.arrow_count = 3 * m

    def _field(self, flow: np.ndarray) -> flowfield.ArrowField:
        """The block-mean field of the flow shown: the one `show` was given (the monitor's model
        computes it off the paint path) while it is of this block size, else computed here (a
        caller without a model, or the block size changed since)."""
        field = self._last_field
        if field is not None and field.block_px == max(self._block_px, self._last_stride):
            return field
        field = self._last_field = flowfield.block_mean_field(flow, self._last_stride, self._block_px)
        return field

    @property
    def arrow_style(self) -> ArrowStyle:
        """The view's settings as `annotations.field_arrows` takes them."""
        return ArrowStyle(self._auto_scale, self._arrow_scale, self._colour_by_magnitude)

    def _draw_field(self, flow: np.ndarray) -> None:
        """The block-mean field's arrows (see the class docstring): the ones `show` was given
        (the monitor's model makes them off the paint path) while they are of this field and these
        settings, else made here."""
        field = self._field(flow)
        arrows = self._last_arrows
        if arrows is None or arrows.style != self.arrow_style or self._arrows_field is not field:
            arrows = self._last_arrows = field_arrows(field, self.arrow_style)
            self._arrows_field = field
        self.effective_scale = arrows.scale
        if not arrows.count:
            self.field_arrows = 0
            self._clear_arrows()
            return
        self.field_arrows = arrows.count
        self._set_curve(self._single_curve, *arrows.single)
        for curve, (x, y) in zip(self._bin_curves, arrows.bins):
            self._set_curve(curve, x, y)
        self.arrow_count = 3 * arrows.count

    def arrow_segments(self) -> np.ndarray:
        """The segments drawn, (n, 2, 2): (start, end) of (x, y) in image pixels, all curves."""
        parts = []
        for curve in self.arrow_curves():
            x, y = curve.getData()
            if x is not None and len(x):
                parts.append(np.stack([x, y], 1).reshape(-1, 2, 2))
        return np.concatenate(parts) if parts else np.zeros((0, 2, 2))

    def arrow_curves(self) -> list[pg.PlotCurveItem]:
        """The arrow items: [single-colour curve, bin 0..3 curves] (for tests and exporters)."""
        return [self._single_curve, *self._bin_curves]
