"""What the monitor's views share: pyqtgraph's options, fixed plot ranges, the cell-index axis."""

from __future__ import annotations

import math

import pyqtgraph as pg
from PySide6 import QtCore, QtWidgets

from sensor_core.geometry import CENTRE_PX, PIXEL_CENTRE, VS_CENTRES_DEG

pg.setConfigOptions(imageAxisOrder="row-major", antialias=False)

#: `show()` without arguments is QWidget.show(); with arguments it is the widget's data update
QT_SHOW = object()

VIEW_CENTRE = CENTRE_PX + PIXEL_CENTRE  # 120.0: the image circle's centre in view coordinates
VS_STEP_DEG = float(VS_CENTRES_DEG[1] - VS_CENTRES_DEG[0])


def crossing_to_index(crossing_deg: float) -> float:
    """Zero-crossing azimuth (deg) to the VS cell-index axis of `ProfilePlot` (VS1 = 1, forward = 5.5)."""
    return (crossing_deg - float(VS_CENTRES_DEG[0])) / VS_STEP_DEG + 1.0


def fixed_plot(plot: pg.PlotItem, x_range: tuple[float, float], y_range: tuple[float, float]) -> None:
    """Fixed ranges, no mouse, no menu, no auto-range button: the view never auto-ranges."""
    plot.setMenuEnabled(False)
    plot.setMouseEnabled(x=False, y=False)
    plot.hideButtons()
    plot.disableAutoRange()
    plot.setRange(xRange=x_range, yRange=y_range, padding=0.0)
    cache_axes(plot)


def cache_axes(plot: pg.PlotItem) -> None:
    """Each axis (its ticks, labels and grid) painted once into a pixmap and blitted afterwards,
    until its range, size or style changes (pyqtgraph then calls update()): a fixed axis no longer
    replays its tick picture in Python on every redraw of its plot (15 % of the GUI thread with two
    cameras)."""
    for name in ("left", "bottom", "right", "top"):
        plot.getAxis(name).setCacheMode(QtWidgets.QGraphicsItem.CacheMode.DeviceCoordinateCache)


def full_viewport_updates(view: QtWidgets.QGraphicsView) -> None:
    """Repaint the whole viewport on every update. pyqtgraph's default (minimal updates) clips the
    painter to the union of the changed items' rectangles; with several items changing per call
    that region is complex and the raster engine's drawLines gets 2-3x slower than a full repaint."""
    view.setViewportUpdateMode(QtWidgets.QGraphicsView.ViewportUpdateMode.FullViewportUpdate)


class ViewCurve(pg.PlotCurveItem):
    """A curve in a view whose ranges the monitor sets itself (no auto-range): its bounding rectangle
    is the visible part of the view, not its data's. pyqtgraph's own takes nanmin and nanmax of x and
    y and the pen's padding in pixels after every setData, for the scene's index, which the monitor
    never asks; at 60 redraws/s with two cameras that was 12 % of the GUI thread. The curve is drawn
    clipped to its view as before; only the view's moves and zooms change the rectangle."""

    _view_rect = None

    def boundingRect(self) -> QtCore.QRectF:
        rect = self._view_rect
        if rect is None:
            rect = self.viewRect()
            if rect is None:                         # not in a view yet
                return QtCore.QRectF()
            self._view_rect = rect
        return rect

    def viewTransformChanged(self) -> None:
        self._view_rect = None
        super().viewTransformChanged()


class ViewDataItem(pg.PlotDataItem):
    """A PlotDataItem (clipping and downsampling to the view) whose curve is a `ViewCurve`."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        plain = self.curve
        plain.sigClicked.disconnect(self.sigClicked)
        plain.setParentItem(None)
        self.curve = ViewCurve()
        self.curve.setParentItem(self)
        self.curve.sigClicked.connect(self.sigClicked)
        self.updateItems(styleUpdate=True)


def finite_or_none(value, digits: int = 1):
    """Quantised value for change detection; None for None/NaN/inf."""
    if value is None:
        return None
    value = float(value)
    return round(value, digits) if math.isfinite(value) else None
