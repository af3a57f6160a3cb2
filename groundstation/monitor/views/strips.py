"""Axis and rate strip charts of the last seconds, a third plot of any fields, and a history to browse."""

from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from .common import QT_SHOW, ViewCurve, ViewDataItem, fixed_plot, full_viewport_updates


class StripCharts(pg.GraphicsLayoutWidget):
    """Axis (deg, -90..90) and rate (deg/s, +-rate_range) over the last `window_s` seconds.

    `show(t_s, axis, rate, truth_t=None, truth_axis=None, truth_rate=None)`, times in seconds
    relative to now (<= 0). NaN means "no estimate" and shows as a gap: the estimate curves use
    connect='finite' with the finite check on (pyqtgraph 0.14 masks non-finite points for
    'finite' in both its path and segment builders; the check only decides whether it may skip
    that work). Ground truth (dashed) is drawn when given and removed when not. `estimate_name` is
    the estimate's name in the legend ("estimate"; the monitor says "fused estimate" for two cameras,
    and names the estimator).

    `other=(t_s, axis, rate)` is a second estimate of the same rotation, drawn in violet on both
    plots (the monitor: the estimator the sensor did not send, recomputed), named `other_name` in
    the legends; None removes it. `gyro=(t_s, axis, rate)` likewise draws the flight controller's
    gyro (its axis, and its rate on the estimate's axis) in white. Each plot has a legend in one row
    above it (never over a curve): the axis plot's names the truth and the axis curves, the rate
    plot's the truth and the rate curves. The truth is drawn dashed over the estimates.

    `show_fields([(label, t, y), ...])`: the chosen fields (`views.fields`), each a curve in its own
    colour on a third plot under the rate (auto-ranged in y; hidden while nothing is chosen).

    Time: `x_end` is where the live view ends (0 for times relative to now; the newest sensor time
    when the x axis is sensor time, `time_label`); the view shows [x_end - window_s, x_end].
    `browse(True)` (the monitor, paused) lets the mouse pan and zoom the time axis over whatever the
    curves hold (the whole kept history: the monitor gives it on pausing); `browse(False)` returns
    to the live window.
    """

    AXIS_COLOUR = (255, 210, 0)
    RATE_COLOUR = (0, 220, 220)
    TRUTH_COLOUR = (255, 110, 200)
    OTHER_COLOUR = (190, 140, 255)
    GYRO_COLOUR = (235, 235, 235)
    GYRO_NAME = "gyro (flight controller)"
    FIELD_COLOURS = ((255, 150, 60), (120, 230, 120), (255, 120, 160), (140, 180, 255), (230, 230, 120),
                     (200, 140, 255), (120, 230, 230), (250, 250, 250))

    def __init__(self, parent=None, *, rate_range: float = 300.0, window_s: float = 10.0):
        super().__init__(parent)
        full_viewport_updates(self)
        self._window_s = float(window_s)
        self._rate_range = float(rate_range)
        # each plot's legend in a row of its own above it, never over its curves (inside the view it
        # sat on the rate chart's 120 deg/s line)
        self.axis_legend = self._legend_row(0)
        self.axis_plot: pg.PlotItem = self.addPlot(row=1, col=0)
        self.rate_legend = self._legend_row(2)
        self.rate_plot: pg.PlotItem = self.addPlot(row=3, col=0)
        self.rate_plot.setXLink(self.axis_plot)
        fixed_plot(self.axis_plot, (-self._window_s, 0.0), (-90.0, 90.0))
        fixed_plot(self.rate_plot, (-self._window_s, 0.0), (-self._rate_range, self._rate_range))
        self.fields_plot: pg.PlotItem = self.addPlot(row=self.FIELDS_ROW, col=0)
        self.fields_plot.setXLink(self.axis_plot)
        fixed_plot(self.fields_plot, (-self._window_s, 0.0), (-1.0, 1.0))
        self.fields_plot.setLabel("left", "fields")
        self.fields_plot.getAxis("left").setWidth(55)
        self.fields_plot.showGrid(x=True, y=True, alpha=0.2)
        self.fields_plot.addLegend(offset=(5, 2), labelTextSize="8pt", colCount=2, verSpacing=-6, horSpacing=12)
        self._field_curves: dict[str, pg.PlotCurveItem] = {}
        self._fields_shown = True
        self._show_fields_plot(False)
        self.axis_plot.setLabel("left", "axis", units="°")
        self.rate_plot.setLabel("left", "rate", units="°/s")
        self.rate_plot.setLabel("bottom", "time", units="s")
        self.axis_plot.getAxis("bottom").setStyle(showValues=False)
        self._x_end = 0.0
        self.browsing = False
        for p in (self.axis_plot, self.rate_plot):
            p.getAxis("left").enableAutoSIPrefix(False)
            p.getAxis("left").setWidth(55)
            p.showGrid(x=True, y=True, alpha=0.2)
            p.setClipToView(True)
            p.setDownsampling(auto=True, mode="peak")
            p.addItem(pg.InfiniteLine(pos=0.0, angle=0, pen=pg.mkPen((110, 110, 110), width=1)))
        self.axis_plot.legend, self.rate_plot.legend = self.axis_legend, self.rate_legend

        truth_pen = pg.mkPen(self.TRUTH_COLOUR, width=1, style=QtCore.Qt.PenStyle.DashLine)

        def curve(plot, pen, name, segmented):
            c = ViewDataItem(pen=pen, name=name, connect="finite", skipFiniteCheck=False)
            plot.addItem(c)
            c.setClipToView(True)
            c.setDownsampling(auto=True, method="peak")
            # solid estimate curves: drawLines from a reused segment buffer (NaN gaps become
            # missing segments), faster than building a QPainterPath split at every gap; the
            # dashed truth must stay one path or the dash pattern restarts at every sub-pixel segment
            c.curve.setSegmentedLineMode("on" if segmented else "off")
            return c

        self.truth_axis_curve = curve(self.axis_plot, truth_pen, None, False)   # in the legends while shown
        self.truth_rate_curve = curve(self.rate_plot, truth_pen, None, False)
        for c in (self.truth_axis_curve, self.truth_rate_curve):
            c.setZValue(2)                            # dashed over the estimates: it shows where they hide it
        self.axis_curve = curve(self.axis_plot, pg.mkPen(self.AXIS_COLOUR, width=1), "estimate", True)
        self.rate_curve = curve(self.rate_plot, pg.mkPen(self.RATE_COLOUR, width=1), "estimate", True)
        self._other = _Overlay(self, self.OTHER_COLOUR, "other")
        self._gyro = _Overlay(self, self.GYRO_COLOUR, self.GYRO_NAME)
        self.other_axis_curve, self.other_rate_curve = self._other.axis_curve, self._other.rate_curve
        self.gyro_axis_curve, self.gyro_rate_curve = self._gyro.axis_curve, self._gyro.rate_curve
        self._buf = np.empty((3, 0))                  # t, axis, rate (float64, contiguous)
        self._tbuf = np.empty((3, 0))                 # truth t, axis, rate
        self._truth_shown = False
        self.points = 0                               # estimate points last shown (for tests)
        self.truth_points = 0
        self._estimate_name = "estimate"
        self._cache_legends()

    LEGEND_HEIGHT_PX = 16
    FIELDS_ROW = 4                                    # rows: axis legend, axis, rate legend, rate, fields

    def _legend_row(self, row: int) -> pg.LegendItem:
        legend = pg.LegendItem(offset=None, labelTextSize="8pt", colCount=4, verSpacing=-6, horSpacing=12)
        self.addItem(legend, row=row, col=0)
        self.ci.layout.setRowStretchFactor(row, 0)
        legend.setSizePolicy(QtWidgets.QSizePolicy.Policy.Preferred, QtWidgets.QSizePolicy.Policy.Fixed)
        legend.layout.setContentsMargins(0, 0, 0, 0)
        legend.setMaximumHeight(self.LEGEND_HEIGHT_PX)
        self.ci.layout.setRowMaximumHeight(row, self.LEGEND_HEIGHT_PX)
        return legend

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(700, 300)

    @property
    def estimate_name(self) -> str:
        return self._estimate_name

    @estimate_name.setter
    def estimate_name(self, name: str) -> None:
        if name != self._estimate_name:
            self._estimate_name = name
            self._rename(self.axis_curve, self.rate_curve, name)

    @property
    def other_name(self) -> str:
        return self._other.name

    @other_name.setter
    def other_name(self, name: str) -> None:
        if name != self._other.name:
            self._other.name = name
            self._rename(self.other_axis_curve, self.other_rate_curve, name)

    @property
    def other_points(self) -> int:
        return self._other.points

    @property
    def gyro_points(self) -> int:
        return self._gyro.points

    def legend_text(self, curve) -> str | None:
        """The legend's name of a curve (None: not in a legend)."""
        for plot in (self.axis_plot, self.rate_plot):
            label = plot.legend.getLabel(curve)
            if label is not None:
                return label.text
        return None

    def _rename(self, axis_curve, rate_curve, name: str) -> None:
        for plot, curve in ((self.axis_plot, axis_curve), (self.rate_plot, rate_curve)):
            label = plot.legend.getLabel(curve)
            if label is not None:
                label.setText(name)

    def _cache_legends(self) -> None:
        """Legend entries painted once into a cache, not on every redraw (a label's text document
        cost more to paint than a curve of 3500 points); a rename repaints them."""
        cache = QtWidgets.QGraphicsItem.CacheMode.DeviceCoordinateCache
        for plot in (self.axis_plot, self.rate_plot, self.fields_plot):
            if plot.legend is None:
                continue
            for sample, label in plot.legend.items:
                sample.setCacheMode(cache)
                label.item.setCacheMode(cache)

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
        if not self.browsing:
            self.axis_plot.setXRange(self._x_end - value, self._x_end, padding=0.0)

    @property
    def x_end(self) -> float:
        return self._x_end

    @x_end.setter
    def x_end(self, value: float) -> None:
        """The live view's right edge (a change moves the view unless browsing)."""
        value = float(value)
        if value != self._x_end and math.isfinite(value):
            self._x_end = value
            if not self.browsing:
                self.axis_plot.setXRange(value - self._window_s, value, padding=0.0)

    def set_time_label(self, text: str) -> None:
        self.rate_plot.setLabel("bottom", text, units="s")

    def x_range(self) -> tuple[float, float]:
        """The time range on screen."""
        lo, hi = self.axis_plot.getViewBox().viewRange()[0]
        return float(lo), float(hi)

    def browse(self, on: bool) -> None:
        """Pan and zoom in time with the mouse (on), or follow the live window (off)."""
        on = bool(on)
        if on == self.browsing:
            return
        self.browsing = on
        for p in (self.axis_plot, self.rate_plot, self.fields_plot):
            p.setMouseEnabled(x=on, y=False)
        if not on:
            self.axis_plot.setXRange(self._x_end - self._window_s, self._x_end, padding=0.0)

    def pan(self, seconds: float) -> None:
        """Move the view by `seconds` (negative: back in time), as a drag does."""
        lo, hi = self.x_range()
        self.axis_plot.setXRange(lo + seconds, hi + seconds, padding=0.0)

    def zoom(self, factor: float) -> None:
        """Zoom the time axis about the view's centre (factor > 1 shows more time), as the wheel does."""
        lo, hi = self.x_range()
        mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * float(factor)
        self.axis_plot.setXRange(mid - half, mid + half, padding=0.0)

    # --- the fields plot ------------------------------------------------------------------------
    def _show_fields_plot(self, on: bool) -> None:
        if on == self._fields_shown:
            return
        self._fields_shown = on
        self.fields_plot.setVisible(on)
        self.ci.layout.setRowStretchFactor(self.FIELDS_ROW, 1 if on else 0)
        self.fields_plot.setMaximumHeight(1e6 if on else 0)
        self.rate_plot.getAxis("bottom").setStyle(showValues=not on)
        self.rate_plot.showLabel("bottom", not on)
        self.fields_plot.showAxis("bottom", on)

    @property
    def field_labels(self) -> list[str]:
        """The fields plotted, in the order chosen."""
        return list(self._field_curves)

    def field_points(self, label: str) -> int:
        x, _ = self._field_curves[label].getData()
        return 0 if x is None else len(x)

    def show_fields(self, series) -> None:
        """Plot these fields [(label, t, y)], in this order; fields not given are removed. Live, each
        is thinned to two points a pixel column (as the overlays); browsing, every point. The y range
        follows the data with some slack, re-laid out only when the data leave it or fill less than
        a third of it (an axis re-layout per redraw cost more than the curves)."""
        labels = [label for label, _, _ in series]
        added = False
        for label in list(self._field_curves):
            if label not in labels:
                curve = self._field_curves.pop(label)
                self.fields_plot.removeItem(curve)
                self.fields_plot.legend.removeItem(curve)
        columns = int(self.fields_plot.getViewBox().width())
        lo, hi = math.inf, -math.inf
        for label, t, y in series:
            curve = self._field_curves.get(label)
            if curve is None:
                colour = self.FIELD_COLOURS[len(self._field_curves) % len(self.FIELD_COLOURS)]
                curve = ViewCurve(pen=pg.mkPen(colour, width=1), connect="finite", skipFiniteCheck=False)
                curve.setSegmentedLineMode("on")
                self.fields_plot.addItem(curve)
                self.fields_plot.legend.addItem(curve, label)
                self._field_curves[label] = curve
                added = True
            t, y = np.asarray(t, np.float64), np.asarray(y, np.float64)
            if not self.browsing and len(t):
                rows = np.stack([t, y, y])
                t, y, _ = _peaks(rows, columns)
            curve.setData(t, y)
            finite = y[np.isfinite(y)]
            if finite.size:
                lo, hi = min(lo, float(finite.min())), max(hi, float(finite.max()))
        self._show_fields_plot(bool(series))
        if added:
            self._cache_legends()
        if math.isfinite(lo):
            self._fields_y_range(lo, hi)

    def _fields_y_range(self, lo: float, hi: float) -> None:
        shown_lo, shown_hi = self.fields_plot.getViewBox().viewRange()[1]
        span = max(hi - lo, 1e-9 * max(abs(lo), abs(hi), 1.0))
        inside = shown_lo <= lo and hi <= shown_hi
        if inside and span * 3.0 >= shown_hi - shown_lo:
            return
        margin = 0.15 * span if span > 0 else 1.0
        self.fields_plot.setYRange(lo - margin, hi + margin, padding=0.0)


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

    def show(self, t_s: np.ndarray = QT_SHOW, axis: np.ndarray | None = None, rate: np.ndarray | None = None,
             truth_t=None, truth_axis=None, truth_rate=None, other=None, gyro=None) -> None:
        if t_s is QT_SHOW:
            return super().show()
        if axis is None or rate is None:
            raise TypeError("StripCharts.show() needs t_s, axis and rate")
        self._buf, n = self._fill(self._buf, t_s, axis, rate)
        b = self._buf
        self.axis_curve.setData(b[0, :n], b[1, :n])
        self.rate_curve.setData(b[0, :n], b[2, :n])
        self.points = n
        self._other.show(other)
        self._gyro.show(gyro)
        if truth_t is not None and truth_axis is not None and truth_rate is not None:
            self._tbuf, m = self._fill(self._tbuf, truth_t, truth_axis, truth_rate)
            tb = self._tbuf
            self.truth_axis_curve.setData(tb[0, :m], tb[1, :m])
            self.truth_rate_curve.setData(tb[0, :m], tb[2, :m])
            if not self._truth_shown:
                self.axis_plot.legend.addItem(self.truth_axis_curve, "truth")
                self.rate_plot.legend.addItem(self.truth_rate_curve, "truth")
                self._cache_legends()
            self._truth_shown = True
            self.truth_points = m
        elif self._truth_shown:
            empty = self._tbuf[0, :0]
            self.truth_axis_curve.setData(empty, empty)
            self.truth_rate_curve.setData(empty, empty)
            self.axis_plot.legend.removeItem(self.truth_axis_curve)
            self.rate_plot.legend.removeItem(self.truth_rate_curve)
            self._truth_shown = False
            self.truth_points = 0


def _peaks(rows: np.ndarray, columns: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t, axis, rate) with at most two points per pixel column: each column's lowest and highest
    value (a column with a NaN is a gap), the picture of all points for a fraction of the segments
    to draw (10 s of 350 Hz noisy values in a 600 px plot painted each column six times over)."""
    n = rows.shape[1]
    size = n // max(columns, 1)
    if size < 3:
        return rows[0], rows[1], rows[2]
    m = n // size * size
    start = n - m                                  # whole bins ending at the newest point
    t = rows[0, start:].reshape(-1, size)
    out_t = np.repeat(t[:, 0], 2)
    out = []
    for values in (rows[1, start:], rows[2, start:]):
        v = values.reshape(-1, size)
        pair = np.empty((v.shape[0], 2))
        pair[:, 0], pair[:, 1] = v.min(axis=1), v.max(axis=1)
        out.append(pair.reshape(-1))
    return out_t, out[0], out[1]


class _Overlay:
    """A second pair of curves (axis, rate) drawn thin under the estimate, in both legends while
    shown: PlotCurveItems without PlotDataItem's display pipeline (clipping and downsampling find
    nothing to do on 10 s of 350 Hz in a ~600 px plot; they cost about a third of a curve's update),
    thinned to two points per pixel column."""

    def __init__(self, charts: StripCharts, colour, name: str):
        self.charts, self.name = charts, name
        pen = pg.mkPen(colour, width=1)

        def bare_curve(plot):
            c = ViewCurve(pen=pen, connect="finite", skipFiniteCheck=False, name=name)
            c.setSegmentedLineMode("on")
            c.setZValue(-1)                           # under the sensor's estimate
            plot.addItem(c)
            return c

        self.axis_curve, self.rate_curve = bare_curve(charts.axis_plot), bare_curve(charts.rate_plot)
        self._buf = np.empty((3, 0))
        self.shown = False
        self.points = 0
        self._in_legend(False)

    def _in_legend(self, on: bool) -> None:
        charts = self.charts
        for plot, curve in ((charts.axis_plot, self.axis_curve), (charts.rate_plot, self.rate_curve)):
            if on:
                plot.legend.addItem(curve, self.name)
            else:
                plot.legend.removeItem(curve)
        charts._cache_legends()

    def show(self, data) -> None:
        if data is not None:
            self._buf, m = StripCharts._fill(self._buf, *data)
            if self.charts.browsing:                  # zoomable: every point (pyqtgraph clips to the view)
                t, a, r = self._buf[0, :m], self._buf[1, :m], self._buf[2, :m]
            else:
                t, a, r = _peaks(self._buf[:, :m], int(self.charts.rate_plot.getViewBox().width()))
            self.axis_curve.setData(t, a)
            self.rate_curve.setData(t, r)
            if not self.shown:
                self.shown = True
                self._in_legend(True)
            self.points = m
        elif self.shown:
            empty = self._buf[0, :0]
            self.axis_curve.setData(empty, empty)
            self.rate_curve.setData(empty, empty)
            self.shown = False
            self._in_legend(False)
            self.points = 0
