"""Display widgets of the desktop monitor: thin views that redraw from plain numpy arrays.

Every widget has a `show(...)` method that the monitor's 30-60 Hz redraw timer calls with the
newest data; no widget owns a thread, a socket or a timer. `show()` is cheap by construction:
all graphics items are made once in the constructor and only fed new data,
the point buffers handed to Qt are preallocated and reused, the arrow geometry is built with numpy
without a Python loop per arrow, the view ranges are fixed (never auto-range), pens and brushes are
made once, and the QPainter dial repaints only when what it shows has changed.

Coordinates in `CameraView` are those of `pg.ImageItem`: pixel (row r, col c) covers the square
[c, c+1) x [r, r+1), so a pixel's centre is at (x, y) = (c + 0.5, r + 0.5), the column bands of the
VS cells end exactly at x = 24k, the HS row bands at y = 80 and 160, and the image circle
(centre 119.5 in pixel indices, radius 120 px; docs/conventions.md section 3) is centred at
(120, 120) in the view. Flow samples are drawn from the centre of their pixel.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from sensor_core.geometry import (CELL_NAMES, CENTRE_PX, CIRCLE_RADIUS_PX, HS_BAND_PX, IMAGE_SIZE, N_HS,
                                  N_VS, VS_BAND_PX, VS_CENTRES_DEG)

pg.setConfigOptions(imageAxisOrder="row-major", antialias=False)

#: `show()` without arguments is QWidget.show(); with arguments it is the widget's data update
_QT_SHOW = object()

PIXEL_CENTRE = 0.5                      # view offset of a pixel's centre from its index
VIEW_CENTRE = CENTRE_PX + PIXEL_CENTRE  # 120.0: the image circle's centre in view coordinates
_VS_STEP_DEG = float(VS_CENTRES_DEG[1] - VS_CENTRES_DEG[0])


def crossing_to_index(crossing_deg: float) -> float:
    """Zero-crossing azimuth (deg) to the VS cell-index axis of `ProfilePlot` (VS1 = 1, forward = 5.5)."""
    return (crossing_deg - float(VS_CENTRES_DEG[0])) / _VS_STEP_DEG + 1.0


def _fixed_plot(plot: pg.PlotItem, x_range: tuple[float, float], y_range: tuple[float, float]) -> None:
    """Fixed ranges, no mouse, no menu, no auto-range button: the view never auto-ranges."""
    plot.setMenuEnabled(False)
    plot.setMouseEnabled(x=False, y=False)
    plot.hideButtons()
    plot.disableAutoRange()
    plot.setRange(xRange=x_range, yRange=y_range, padding=0.0)


def _full_viewport_updates(view: QtWidgets.QGraphicsView) -> None:
    """Repaint the whole viewport on every update. pyqtgraph's default (minimal updates) clips the
    painter to the union of the changed items' rectangles; with several items changing per call
    that region is complex and the raster engine's drawLines gets 2-3x slower than a full repaint."""
    view.setViewportUpdateMode(QtWidgets.QGraphicsView.ViewportUpdateMode.FullViewportUpdate)


def _finite_or_none(value, digits: int = 1):
    """Quantised value for change detection; None for None/NaN/inf."""
    if value is None:
        return None
    value = float(value)
    return round(value, digits) if math.isfinite(value) else None


# ----------------------------------------------------------------------------------------------
# 1. Camera image with the flow arrows and the receptive fields
# ----------------------------------------------------------------------------------------------
class CameraView(pg.GraphicsLayoutWidget):
    """The camera image, the local motion as arrows and (optionally) the receptive fields.

    `show(image, flow, stride)`: image (240, 240) uint8 (other shapes work too; None hides the
    image), flow (2, h, w) with component 0 rightward and 1 downward (OpenCV-like (h, w, 2) is also
    accepted; None removes the arrows), sample (i, j) being pixel (row i*stride, col j*stride).

    Arrows: every `arrow_stride`-th flow sample in both directions, drawn only inside the image
    circle and only when finite and at least `MIN_ARROW_PX` long on the image. The length is
    `arrow_scale` image pixels per flow unit, or, with `auto_scale`, normalised per frame so that the
    98th-percentile magnitude is 2 display grid steps (grid step = stride * arrow_stride pixels).
    Each arrow is a shaft and two head segments, all drawn by one `PlotCurveItem(connect='pairs')`
    in segmented-line mode; `colour_by_magnitude` switches to four such curves, one per length bin
    (below 0.5, 1, 1.5 and from 1.5 grid steps), so the number of items never changes.
    """

    N_BINS = 4
    BIN_EDGES_GRID = (0.5, 1.0, 1.5)        # bin edges of the arrow length, in display grid steps
    BIN_COLOURS = ((70, 140, 255), (0, 220, 220), (255, 225, 0), (255, 60, 40))
    ARROW_COLOUR = (255, 210, 0)
    FIELD_COLOUR = (120, 255, 120, 150)
    HEAD_FRACTION = 0.3                      # head length / arrow length ...
    HEAD_MAX_GRID = 0.6                      # ... at most this many grid steps
    HEAD_ANGLE_DEG = 25.0
    MIN_ARROW_PX = 0.5
    AUTO_SCALE_PERCENTILE = 98.0
    AUTO_SCALE_GRID = 2.0                    # the 98th-percentile arrow spans two grid steps

    def __init__(self, parent=None, *, arrow_stride: int = 1, arrow_scale: float = 1.0,
                 auto_scale: bool = True, colour_by_magnitude: bool = False, show_fields: bool = False):
        super().__init__(parent)
        _full_viewport_updates(self)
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
            c = pg.PlotCurveItem(connect="pairs", skipFiniteCheck=True, antialias=False,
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
        self.arrow_count = 0                   # segments drawn (3 per arrow)
        self.effective_scale = math.nan        # image pixels per flow unit used for the last frame

        self._build_fields()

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
        self._circle = pg.PlotCurveItem(c + r * np.cos(a), c + r * np.sin(a), skipFiniteCheck=True, pen=pen)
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
    def show(self, image: np.ndarray | None = _QT_SHOW, flow: np.ndarray | None = None, stride: int = 1) -> None:
        if image is _QT_SHOW:
            return super().show()
        self._show_image(image)
        self._last_flow = None if flow is None else flow
        self._last_stride = max(1, int(stride))
        self._redraw_arrows()

    def _show_image(self, image) -> None:
        if image is None:
            if self._has_image:
                self.image_item.clear()
                self._has_image = False
            return
        img = np.asarray(image)
        if img.dtype != np.uint8:
            img = np.clip(img, 0, 255).astype(np.uint8)
        if img.shape != self._frame.shape:
            self._frame = np.empty(img.shape, np.uint8)
        # our own C-contiguous copy: the caller may reuse its buffer while Qt still paints ours
        np.copyto(self._frame, img)
        self.image_item.setImage(self._frame, autoLevels=False)
        self._has_image = True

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

    def arrow_curves(self) -> list[pg.PlotCurveItem]:
        """The arrow items: [single-colour curve, bin 0..3 curves] (for tests and exporters)."""
        return [self._single_curve, *self._bin_curves]


# ----------------------------------------------------------------------------------------------
# 2. VS profile with the zero-crossing, and the HS cells
# ----------------------------------------------------------------------------------------------
class ProfilePlot(pg.GraphicsLayoutWidget):
    """VS responses against cell index 1..10 with the zero-crossing marker, HS cells as bars.

    `show(axon (10,), dendrites (13,), crossing_deg, axis_deg, rate_dps, reason="")`. `mode` picks
    the plotted VS values: "axon" (network output, default) or "dendrites" (VS1..VS10 inputs). The
    marker sits at the crossing in cell-index units and is hidden when the crossing is NaN; it is
    drawn dashed grey when there is a crossing but no valid estimate (axis NaN). The y range of
    each plot is symmetric and follows the peak |value| with a decay of `decay` per call.
    """

    MODES = ("axon", "dendrites")
    CURVE_COLOUR = (255, 210, 0)
    MARKER_COLOUR = (255, 80, 80)
    HS_COLOUR = (90, 170, 255)

    def __init__(self, parent=None, *, mode: str = "axon", decay: float = 0.98):
        super().__init__(parent)
        _full_viewport_updates(self)
        self.decay = float(decay)
        self.plot: pg.PlotItem = self.addPlot(row=0, col=0)
        self.hs_plot: pg.PlotItem = self.addPlot(row=0, col=1)
        self.ci.layout.setColumnStretchFactor(0, 4)
        self.ci.layout.setColumnStretchFactor(1, 1)
        self.hs_plot.setMinimumWidth(120)

        self._x = np.arange(1, N_VS + 1, dtype=np.float64)
        self._y = np.zeros(N_VS)
        self._axon = np.zeros(N_VS)
        self._dendrites = np.zeros(N_VS + N_HS)
        self._hs = np.zeros(N_HS)
        self._peak = 1e-6
        self._hs_peak = 1e-6
        self._y_half = 1.0
        self._hs_half = 1.0
        _fixed_plot(self.plot, (0.5, N_VS + 0.5), (-1.0, 1.0))
        _fixed_plot(self.hs_plot, (-0.6, N_HS - 0.4), (-1.0, 1.0))
        self.plot.getAxis("bottom").setTicks([[(k, CELL_NAMES[k - 1]) for k in range(1, N_VS + 1)]])
        tick_font = QtGui.QFont()
        tick_font.setPointSize(8)
        for p in (self.plot, self.hs_plot):
            p.getAxis("bottom").setStyle(tickFont=tick_font)
        self.plot.getAxis("bottom").setStyle(hideOverlappingLabels=15)    # keep "VS10" at the edge
        self.hs_plot.getAxis("bottom").setTicks([[(k, CELL_NAMES[N_VS + k]) for k in range(N_HS)]])
        for p in (self.plot, self.hs_plot):
            p.getAxis("left").enableAutoSIPrefix(False)

        zero_pen = pg.mkPen((150, 150, 150), width=1)
        self.plot.addItem(pg.InfiniteLine(pos=0.0, angle=0, pen=zero_pen))
        self.hs_plot.addItem(pg.InfiniteLine(pos=0.0, angle=0, pen=zero_pen))
        self.curve = self.plot.plot(self._x, self._y, pen=pg.mkPen(self.CURVE_COLOUR, width=2), symbol="o",
                                    symbolSize=7, symbolPen=None, symbolBrush=pg.mkBrush(self.CURVE_COLOUR))
        self._marker_pen_valid = pg.mkPen(self.MARKER_COLOUR, width=2)
        self._marker_pen_invalid = pg.mkPen((160, 160, 160), width=2, style=QtCore.Qt.PenStyle.DashLine)
        self.marker = pg.InfiniteLine(pos=5.5, angle=90, movable=False, pen=self._marker_pen_valid)
        self.marker.setVisible(False)
        self._marker_valid = True
        self.plot.addItem(self.marker)
        self.text = pg.TextItem("", color=(230, 230, 230), anchor=(0.0, 0.0))
        self._text = ""
        self.plot.addItem(self.text)
        self.plot.getViewBox().sigResized.connect(lambda *_: self._place_text())
        self.bars = pg.BarGraphItem(x=np.arange(N_HS, dtype=np.float64), height=self._hs, width=0.6,
                                    brush=pg.mkBrush(self.HS_COLOUR), pen=None)
        self.hs_plot.addItem(self.bars)
        self.marker_x = math.nan
        self._mode = ""
        self.mode = mode

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(420, 240)

    @property
    def mode(self) -> str:
        return self._mode

    @mode.setter
    def mode(self, mode: str) -> None:
        if mode not in self.MODES:
            raise ValueError(f"mode must be one of {self.MODES}, got {mode!r}")
        if mode != self._mode:
            self._mode = mode
            self.plot.setLabel("left", "VS axon terminals" if mode == "axon" else "VS dendrites")
            self._draw_profile()

    def show(self, axon: np.ndarray = _QT_SHOW, dendrites: np.ndarray | None = None, crossing_deg: float = math.nan,
             axis_deg: float = math.nan, rate_dps: float = math.nan, reason: str = "") -> None:
        if axon is _QT_SHOW:
            return super().show()
        if dendrites is None:
            raise TypeError("ProfilePlot.show() needs axon (10,) and dendrites (13,)")
        self._axon[:] = np.asarray(axon, dtype=np.float64).reshape(-1)[:N_VS]
        self._dendrites[:] = np.asarray(dendrites, dtype=np.float64).reshape(-1)[:N_VS + N_HS]
        self._draw_profile()
        self._draw_hs()
        self._draw_marker(float(crossing_deg), float(axis_deg), float(rate_dps), reason)

    @staticmethod
    def _follow(peak: float, values: np.ndarray, decay: float) -> float:
        a = np.abs(values)
        a = a[np.isfinite(a)]
        m = float(a.max()) if a.size else 0.0
        return max(m, peak * decay, 1e-6)

    # The half-height of the view is kept between 1.05 and 1.6 times the decaying peak and reset to
    # 1.25 times it when it leaves that band: the axes are re-laid out a few times per second at
    # most, not on every call (a range change re-renders the axis and re-processes the curve).
    RANGE_BAND = (1.05, 1.6)
    RANGE_RESET = 1.25

    def _range(self, half: float, peak: float) -> float | None:
        lo, hi = self.RANGE_BAND
        return None if lo * peak <= half <= hi * peak else self.RANGE_RESET * peak

    def _draw_profile(self) -> None:
        self._y[:] = self._axon if self._mode == "axon" else self._dendrites[:N_VS]
        self._peak = self._follow(self._peak, self._y, self.decay)
        half = self._range(self._y_half, self._peak)
        if half is not None:
            self._y_half = half
            self.plot.setYRange(-half, half, padding=0.0)
        if np.isfinite(self._y).any():
            self.curve.setData(self._x, self._y)
        else:                       # all NaN: show nothing (pyqtgraph's bounds would warn every frame)
            self.curve.setData(self._x[:0], self._y[:0])
        self._place_text()

    def _draw_hs(self) -> None:
        self._hs[:] = self._dendrites[N_VS:]
        self._hs_peak = self._follow(self._hs_peak, self._hs, self.decay)
        half = self._range(self._hs_half, self._hs_peak)
        if half is not None:
            self._hs_half = half
            self.hs_plot.setYRange(-half, half, padding=0.0)
        self.bars.setOpts(height=self._hs)

    def _draw_marker(self, crossing_deg: float, axis_deg: float, rate_dps: float, reason: str) -> None:
        x = crossing_to_index(crossing_deg) if math.isfinite(crossing_deg) else math.nan
        self.marker_x = x
        if math.isfinite(x):
            self.marker.setValue(x)
            if not self.marker.isVisible():
                self.marker.setVisible(True)
        elif self.marker.isVisible():
            self.marker.setVisible(False)
        valid = math.isfinite(axis_deg)
        if valid != self._marker_valid:
            self._marker_valid = valid
            self.marker.setPen(self._marker_pen_valid if valid else self._marker_pen_invalid)
        if valid:
            rate = f"{rate_dps:+.1f} °/s" if math.isfinite(rate_dps) else "---"
            text = f"axis {axis_deg:+.1f}°  rate {rate}"
        else:
            text = f"no estimate: {reason}" if reason else "no estimate"
        if text != self._text:
            self._text = text
            self.text.setText(text)
        self._place_text()

    def _place_text(self) -> None:
        """Top of the plot, beside the marker on its roomier side, kept inside the view."""
        x_min, x_max = 0.5, N_VS + 0.5
        px = self.plot.getViewBox().viewPixelSize()[0]            # view units per screen pixel
        width = self.text.boundingRect().width() * px if math.isfinite(px) else 0.0
        x = self.marker_x
        if math.isfinite(x) and x_min <= x <= x_max:
            right_side, left_side = x + 0.1, x - 0.1 - width
            fits_right, fits_left = right_side + width <= x_max, left_side >= x_min
            if fits_right and (x <= 5.5 or not fits_left):
                left = right_side
            elif fits_left:
                left = left_side
            else:                                                 # fits nowhere: the roomier side
                left = right_side if x <= 5.5 else left_side
        else:
            left = x_min + 0.1
        left = max(x_min, min(left, x_max - width))
        self.text.setPos(left, 0.98 * self._y_half)


# ----------------------------------------------------------------------------------------------
# 3. Axis and rate strip charts
# ----------------------------------------------------------------------------------------------
class StripCharts(pg.GraphicsLayoutWidget):
    """Axis (deg, -90..90) and rate (deg/s, +-rate_range) over the last `window_s` seconds.

    `show(t_s, axis, rate, truth_t=None, truth_axis=None, truth_rate=None)`, times in seconds
    relative to now (<= 0). NaN means "no estimate" and shows as a gap: the estimate curves use
    connect='finite' with the finite check on (pyqtgraph 0.14 masks non-finite points for
    'finite' in both its path and segment builders; the check only decides whether it may skip
    that work). Ground truth (dashed) is drawn when given and removed when not.
    """

    AXIS_COLOUR = (255, 210, 0)
    RATE_COLOUR = (0, 220, 220)
    TRUTH_COLOUR = (255, 110, 200)

    def __init__(self, parent=None, *, rate_range: float = 300.0, window_s: float = 10.0):
        super().__init__(parent)
        _full_viewport_updates(self)
        self._window_s = float(window_s)
        self._rate_range = float(rate_range)
        self.axis_plot: pg.PlotItem = self.addPlot(row=0, col=0)
        self.rate_plot: pg.PlotItem = self.addPlot(row=1, col=0)
        self.rate_plot.setXLink(self.axis_plot)
        _fixed_plot(self.axis_plot, (-self._window_s, 0.0), (-90.0, 90.0))
        _fixed_plot(self.rate_plot, (-self._window_s, 0.0), (-self._rate_range, self._rate_range))
        self.axis_plot.setLabel("left", "axis", units="°")
        self.rate_plot.setLabel("left", "rate", units="°/s")
        self.rate_plot.setLabel("bottom", "time", units="s")
        self.axis_plot.getAxis("bottom").setStyle(showValues=False)
        for p in (self.axis_plot, self.rate_plot):
            p.getAxis("left").enableAutoSIPrefix(False)
            p.getAxis("left").setWidth(55)
            p.showGrid(x=True, y=True, alpha=0.2)
            p.setClipToView(True)
            p.setDownsampling(auto=True, mode="peak")
            p.addItem(pg.InfiniteLine(pos=0.0, angle=0, pen=pg.mkPen((110, 110, 110), width=1)))
        self.axis_plot.addLegend(offset=(5, 5), labelTextSize="8pt")

        truth_pen = pg.mkPen(self.TRUTH_COLOUR, width=1, style=QtCore.Qt.PenStyle.DashLine)

        def curve(plot, pen, name, segmented):
            c = plot.plot(pen=pen, name=name, connect="finite", skipFiniteCheck=False)
            c.setClipToView(True)
            c.setDownsampling(auto=True, method="peak")
            # solid estimate curves: drawLines from a reused segment buffer (NaN gaps become
            # missing segments), faster than building a QPainterPath split at every gap; the
            # dashed truth must stay one path or the dash pattern restarts at every sub-pixel segment
            c.curve.setSegmentedLineMode("on" if segmented else "off")
            return c

        self.truth_axis_curve = curve(self.axis_plot, truth_pen, "truth", False)
        self.truth_rate_curve = curve(self.rate_plot, truth_pen, None, False)
        self.axis_curve = curve(self.axis_plot, pg.mkPen(self.AXIS_COLOUR, width=1), "estimate", True)
        self.rate_curve = curve(self.rate_plot, pg.mkPen(self.RATE_COLOUR, width=1), None, True)
        self._buf = np.empty((3, 0))                  # t, axis, rate (float64, contiguous)
        self._tbuf = np.empty((3, 0))                 # truth t, axis, rate
        self._truth_shown = False
        self.points = 0                               # estimate points last shown (for tests)
        self.truth_points = 0

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(700, 300)

    @property
    def rate_range(self) -> float:
        return self._rate_range

    @rate_range.setter
    def rate_range(self, value: float) -> None:
        value = float(value)
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"rate_range must be positive, got {value!r}")
        self._rate_range = value
        self.rate_plot.setYRange(-value, value, padding=0.0)

    @property
    def window_s(self) -> float:
        return self._window_s

    @window_s.setter
    def window_s(self, value: float) -> None:
        value = float(value)
        if not (math.isfinite(value) and value > 0.0):
            raise ValueError(f"window_s must be positive, got {value!r}")
        self._window_s = value
        self.axis_plot.setXRange(-value, 0.0, padding=0.0)

    @staticmethod
    def _fill(buf: np.ndarray, t, a, r) -> tuple[np.ndarray, int]:
        n = len(t)
        if not (len(a) == len(r) == n):
            raise ValueError(f"t, axis and rate differ in length: {n}, {len(a)}, {len(r)}")
        if n > buf.shape[1]:
            buf = np.empty((3, max(n, 2 * buf.shape[1], 4096)))
        np.copyto(buf[0, :n], t)
        np.copyto(buf[1, :n], a)
        np.copyto(buf[2, :n], r)
        return buf, n

    def show(self, t_s: np.ndarray = _QT_SHOW, axis: np.ndarray | None = None, rate: np.ndarray | None = None,
             truth_t=None, truth_axis=None, truth_rate=None) -> None:
        if t_s is _QT_SHOW:
            return super().show()
        if axis is None or rate is None:
            raise TypeError("StripCharts.show() needs t_s, axis and rate")
        self._buf, n = self._fill(self._buf, t_s, axis, rate)
        b = self._buf
        self.axis_curve.setData(b[0, :n], b[1, :n])
        self.rate_curve.setData(b[0, :n], b[2, :n])
        self.points = n
        if truth_t is not None and truth_axis is not None and truth_rate is not None:
            self._tbuf, m = self._fill(self._tbuf, truth_t, truth_axis, truth_rate)
            tb = self._tbuf
            self.truth_axis_curve.setData(tb[0, :m], tb[1, :m])
            self.truth_rate_curve.setData(tb[0, :m], tb[2, :m])
            self._truth_shown = True
            self.truth_points = m
        elif self._truth_shown:
            empty = self._tbuf[0, :0]
            self.truth_axis_curve.setData(empty, empty)
            self.truth_rate_curve.setData(empty, empty)
            self._truth_shown = False
            self.truth_points = 0


# ----------------------------------------------------------------------------------------------
# 4. Axis dial
# ----------------------------------------------------------------------------------------------
class AxisDial(QtWidgets.QWidget):
    """The horizon seen from above: forward (0°) up, -90° left, +90° right, ticks every 15°.

    The estimated axis is a needle whose length and width grow with |rate| (full at
    `rate_full_scale` °/s) and whose colour gives the sign (orange positive, blue negative); the
    simulator's truth is a thin dashed green needle. Invalid estimates are grey. The text under the
    pivot reads "axis +12.3° / +45.6 °/s". `show()` repaints only when the shown values change
    (at 0.1° and 0.1 °/s resolution).
    """

    BACKGROUND = QtGui.QColor(25, 25, 28)
    DIAL = QtGui.QColor(200, 200, 200)
    POSITIVE = QtGui.QColor(255, 150, 40)
    NEGATIVE = QtGui.QColor(60, 150, 255)
    NEUTRAL = QtGui.QColor(235, 235, 235)
    INVALID = QtGui.QColor(120, 120, 120)
    TRUTH = QtGui.QColor(90, 230, 120)

    def __init__(self, parent=None, *, rate_full_scale: float = 300.0):
        super().__init__(parent)
        self.rate_full_scale = float(rate_full_scale)
        self.setMinimumSize(160, 110)
        self.setSizePolicy(QtWidgets.QSizePolicy.Policy.Expanding, QtWidgets.QSizePolicy.Policy.Expanding)
        self._dial_pen = QtGui.QPen(self.DIAL, 1.5)
        self._tick_pen = QtGui.QPen(self.DIAL, 1.0)
        self._needle_pen = QtGui.QPen(self.POSITIVE, 3.0)
        self._needle_pen.setCapStyle(QtCore.Qt.PenCapStyle.RoundCap)
        self._truth_pen = QtGui.QPen(self.TRUTH, 1.5, QtCore.Qt.PenStyle.DashLine)
        self._text_pen = QtGui.QPen(self.NEUTRAL)
        self._invalid_text_pen = QtGui.QPen(self.INVALID)
        self._hub_brush = QtGui.QBrush(self.DIAL)
        self._font = QtGui.QFont()
        self._font.setPointSize(10)
        self._small_font = QtGui.QFont()
        self._small_font.setPointSize(7)
        self._geometry_size = None
        self._key = None
        self.axis_deg = math.nan
        self.rate_dps = math.nan
        self.valid = False
        self.truth_axis_deg: float | None = None
        self.text = "no estimate"
        self.repaints_requested = 0            # show() calls that changed something (for tests)

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(220, 160)

    def show(self, axis_deg: float = _QT_SHOW, rate_dps: float = math.nan, valid: bool = False,
             truth_axis_deg: float | None = None) -> None:
        if axis_deg is _QT_SHOW:
            return super().show()
        key = (_finite_or_none(axis_deg), _finite_or_none(rate_dps), bool(valid), _finite_or_none(truth_axis_deg))
        if key == self._key:
            return
        self._key = key
        self.axis_deg, self.rate_dps, self.valid = float(axis_deg), float(rate_dps), bool(valid)
        self.truth_axis_deg = None if truth_axis_deg is None else float(truth_axis_deg)
        if math.isfinite(self.axis_deg):
            rate = f"{self.rate_dps:+.1f} °/s" if math.isfinite(self.rate_dps) else "--- °/s"
            self.text = f"axis {self.axis_deg:+.1f}° / {rate}"
        else:
            self.text = "no estimate"
        self.repaints_requested += 1
        self.update()

    # geometry depends only on the size: computed once per resize
    def _layout(self) -> None:
        w, h = self.width(), self.height()
        if self._geometry_size == (w, h):
            return
        self._geometry_size = (w, h)
        fm = QtGui.QFontMetricsF(self._font)
        text_h = fm.height() * 1.4
        label = QtGui.QFontMetricsF(self._small_font).height() + 2.0
        margin = 4.0
        r = max(min((w - 2 * margin) / 2.0 - 2.0 * label, h - 2 * margin - label - text_h), 10.0)
        cx, cy = w / 2.0, margin + label + r
        self._cx, self._cy, self._r = cx, cy, r
        self._arc_rect = QtCore.QRectF(cx - r, cy - r, 2 * r, 2 * r)
        self._ticks = []
        self._tick_labels = []
        for deg in range(-90, 91, 15):
            s, c = math.sin(math.radians(deg)), math.cos(math.radians(deg))
            inner = r * (0.86 if deg % 45 == 0 else 0.92)
            self._ticks.append(QtCore.QLineF(cx + inner * s, cy - inner * c, cx + r * s, cy - r * c))
            if deg % 30 == 0:
                lr = r + label * 0.9
                self._tick_labels.append((QtCore.QPointF(cx + lr * s, cy - lr * c), f"{deg:+d}" if deg else "0"))
        self._text_rect = QtCore.QRectF(0.0, cy + 2.0, w, text_h)

    def _needle_end(self, deg: float, length: float) -> QtCore.QPointF:
        a = math.radians(max(-90.0, min(90.0, deg)))
        return QtCore.QPointF(self._cx + length * math.sin(a), self._cy - length * math.cos(a))

    def paintEvent(self, event) -> None:
        self._layout()
        p = QtGui.QPainter(self)
        try:
            p.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing, True)
            p.fillRect(self.rect(), self.BACKGROUND)
            centre = QtCore.QPointF(self._cx, self._cy)
            p.setPen(self._dial_pen)
            p.drawArc(self._arc_rect, 0, 180 * 16)
            p.drawLine(QtCore.QLineF(self._cx - self._r, self._cy, self._cx + self._r, self._cy))
            p.setPen(self._tick_pen)
            p.drawLines(self._ticks)
            p.setFont(self._small_font)
            fm = p.fontMetrics()
            for pt, label in self._tick_labels:
                tw = fm.horizontalAdvance(label)
                p.drawText(QtCore.QPointF(pt.x() - tw / 2.0, pt.y() + fm.ascent() / 2.0 - 1.0), label)
            if self.truth_axis_deg is not None and math.isfinite(self.truth_axis_deg):
                p.setPen(self._truth_pen)
                p.drawLine(centre, self._needle_end(self.truth_axis_deg, self._r))
            if math.isfinite(self.axis_deg):
                frac = min(abs(self.rate_dps) / self.rate_full_scale, 1.0) if math.isfinite(self.rate_dps) else 0.0
                if not self.valid:
                    colour = self.INVALID
                elif not math.isfinite(self.rate_dps) or self.rate_dps == 0.0:
                    colour = self.NEUTRAL
                else:
                    colour = self.POSITIVE if self.rate_dps > 0 else self.NEGATIVE
                self._needle_pen.setColor(colour)
                self._needle_pen.setWidthF(2.0 + 4.0 * frac)
                p.setPen(self._needle_pen)
                p.drawLine(centre, self._needle_end(self.axis_deg, self._r * (0.3 + 0.7 * frac)))
            p.setPen(QtCore.Qt.PenStyle.NoPen)
            p.setBrush(self._hub_brush)
            p.drawEllipse(centre, 3.0, 3.0)
            p.setFont(self._font)
            p.setPen(self._text_pen if self.valid else self._invalid_text_pen)
            p.drawText(self._text_rect, int(QtCore.Qt.AlignmentFlag.AlignHCenter | QtCore.Qt.AlignmentFlag.AlignTop),
                       self.text)
        finally:
            p.end()


# ----------------------------------------------------------------------------------------------
# 5. Link health
# ----------------------------------------------------------------------------------------------
class LinkPanel(QtWidgets.QTableWidget):
    """One row per link: name, state, messages/s, kB/s, loss %, CRC errors, malformed, age.

    Row colour: red ("bad") when the link is stale (last seen more than `stale_s` ago, or never),
    lossy (loss above `loss_limit_percent`) or disconnected; amber ("warn") when its CRC or
    malformed counters grew since the previous call (held for `warn_hold_s` so a one-call
    increase stays visible; 0 for exactly "since the last call"); green ("ok") otherwise. The
    link's `status` string is the row's tooltip. Rows are made when the set of link names changes;
    otherwise only cells whose text changed are touched. `clock` (seconds, monotonic) times the
    amber hold; tests pass a fake one.
    """

    COLUMNS = ("link", "state", "msg/s", "kB/s", "loss %", "CRC err", "malformed", "age")
    BRUSHES = {"ok": QtGui.QColor(190, 235, 190), "warn": QtGui.QColor(255, 215, 120),
               "bad": QtGui.QColor(245, 150, 150)}

    def __init__(self, parent=None, *, stale_s: float = 1.0, loss_limit_percent: float = 1.0,
                 warn_hold_s: float = 2.0, clock=time.monotonic):
        super().__init__(0, len(self.COLUMNS), parent)
        self._clock = clock
        self.stale_s = float(stale_s)
        self.loss_limit_percent = float(loss_limit_percent)
        self.warn_hold_s = float(warn_hold_s)
        self.setHorizontalHeaderLabels(self.COLUMNS)
        self.verticalHeader().hide()
        self.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.NoSelection)
        self.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
        self.setAlternatingRowColors(False)
        self.setWordWrap(False)
        header = self.horizontalHeader()
        # Stretch: widths follow the widget's size only, never the cell contents (no re-layout per call)
        header.setSectionResizeMode(QtWidgets.QHeaderView.ResizeMode.Stretch)
        header.setMinimumSectionSize(36)
        fm = self.fontMetrics()
        self.verticalHeader().setDefaultSectionSize(fm.height() + 6)
        self._brushes = {k: QtGui.QBrush(v) for k, v in self.BRUSHES.items()}
        self._fg = QtGui.QBrush(QtGui.QColor(0, 0, 0))
        self._names: tuple[str, ...] = ()
        self._items: list[list[QtWidgets.QTableWidgetItem]] = []
        self._texts: list[list[str]] = []
        self._states: dict[str, str] = {}
        self._tooltips: dict[str, str] = {}
        self._errors: dict[str, int] = {}
        self._warn_until: dict[str, float] = {}

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(620, 120)

    def _rebuild(self, names: tuple[str, ...]) -> None:
        self._names = names
        self.setRowCount(len(names))
        self._items, self._texts = [], []
        align_right = QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter
        for r in range(len(names)):
            row = []
            for c in range(len(self.COLUMNS)):
                item = QtWidgets.QTableWidgetItem("")
                item.setForeground(self._fg)
                if c >= 2:
                    item.setTextAlignment(align_right)
                self.setItem(r, c, item)
                row.append(item)
            self._items.append(row)
            self._texts.append([""] * len(self.COLUMNS))
        self._states = {}                             # new items: colour and tooltip set on this call
        self._tooltips = {}

    @staticmethod
    def _age_text(age: float) -> str:
        if not math.isfinite(age):
            return "never"
        return f"{age * 1000.0:.0f} ms" if age < 1.0 else f"{age:.1f} s"

    def show(self, snapshots: list = _QT_SHOW) -> None:
        if snapshots is _QT_SHOW:
            return super().show()
        names = tuple(s.name for s in snapshots)
        if names != self._names:
            self._rebuild(names)
        now = self._clock()
        for r, s in enumerate(snapshots):
            counters = s.counters or {}
            crc, malformed = int(counters.get("crc_errors", 0)), int(counters.get("malformed", 0))
            errors = crc + malformed
            previous = self._errors.get(s.name)
            self._errors[s.name] = errors
            if previous is not None and errors > previous:
                self._warn_until[s.name] = now + self.warn_hold_s
                grew = True
            else:
                grew = now < self._warn_until.get(s.name, -math.inf)
            age = float(s.last_seen_age_s)
            stale = not (age <= self.stale_s)                 # inf (never) and NaN are stale
            lossy = float(s.loss_percent) > self.loss_limit_percent
            state = "bad" if (stale or lossy or not s.connected) else ("warn" if grew else "ok")
            texts = (s.name, "connected" if s.connected else "disconnected", f"{s.messages_per_s:.0f}",
                     f"{s.bytes_per_s / 1000.0:.1f}", f"{s.loss_percent:.2f}", str(crc), str(malformed),
                     self._age_text(age))
            items, cached = self._items[r], self._texts[r]
            for c, text in enumerate(texts):
                if cached[c] != text:
                    cached[c] = text
                    items[c].setText(text)
            if self._states.get(s.name) != state:
                self._states[s.name] = state
                brush = self._brushes[state]
                for item in items:
                    item.setBackground(brush)
            status = str(getattr(s, "status", "") or "")
            if self._tooltips.get(s.name) != status:
                self._tooltips[s.name] = status
                for item in items:
                    item.setToolTip(status)

    def row_state(self, name: str) -> str:
        """"ok", "warn" or "bad" for the link's row. A link the panel has not shown (yet, or no longer)
        counts as never seen, i.e. "bad", so that polling this before the first update is safe."""
        return self._states.get(name, "bad")
