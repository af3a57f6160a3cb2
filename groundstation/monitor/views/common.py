"""What the monitor's views share: pyqtgraph's options, fixed plot ranges, the cell-index axis."""

from __future__ import annotations

import math

import pyqtgraph as pg
from PySide6 import QtWidgets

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


def full_viewport_updates(view: QtWidgets.QGraphicsView) -> None:
    """Repaint the whole viewport on every update. pyqtgraph's default (minimal updates) clips the
    painter to the union of the changed items' rectangles; with several items changing per call
    that region is complex and the raster engine's drawLines gets 2-3x slower than a full repaint."""
    view.setViewportUpdateMode(QtWidgets.QGraphicsView.ViewportUpdateMode.FullViewportUpdate)


def finite_or_none(value, digits: int = 1):
    """Quantised value for change detection; None for None/NaN/inf."""
    if value is None:
        return None
    value = float(value)
    return round(value, digits) if math.isfinite(value) else None
