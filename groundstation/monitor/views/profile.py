"""The VS responses against cell index, with the zero-crossing."""

from __future__ import annotations

import math

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui

from sensor_core.geometry import (CELL_NAMES, N_HS,
                                  N_VS)
from .common import QT_SHOW, crossing_to_index, fixed_plot, full_viewport_updates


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
        full_viewport_updates(self)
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
        fixed_plot(self.plot, (0.5, N_VS + 0.5), (-1.0, 1.0))
        fixed_plot(self.hs_plot, (-0.6, N_HS - 0.4), (-1.0, 1.0))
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

    def show(self, axon: np.ndarray = QT_SHOW, dendrites: np.ndarray | None = None, crossing_deg: float = math.nan,
             axis_deg: float = math.nan, rate_dps: float = math.nan, reason: str = "") -> None:
        if axon is QT_SHOW:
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
