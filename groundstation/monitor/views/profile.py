"""The VS responses against cell index (one camera) or body azimuth (two), with the zero-crossings."""

from __future__ import annotations

import math
import time

import numpy as np
import pyqtgraph as pg
from PySide6 import QtCore, QtGui, QtWidgets

from sensor_core.geometry import CAMERA_RATE_SIGN, CAMERA_YAW_DEG, CELL_NAMES, HALF_FOV_DEG, N_HS, N_VS, VS_CENTRES_DEG
from .common import QT_SHOW, ViewCurve, crossing_to_index, fixed_plot, full_viewport_updates

MAX_CAMERAS = 2


class ProfilePlot(pg.GraphicsLayoutWidget):
    """VS responses with the zero-crossing marker, HS cells as bars.

    One camera (`cameras` = 1, the default): the ten VS values against cell index 1..10 (VS1..VS10).
    Two cameras: both cameras' VS values on one axis of body azimuth in degrees, camera 0's cells at
    their azimuths φ_k (-83° .. +83°, the left half), camera 1's at φ_k + 180° (97° .. 263°, the
    right half; 263° is -97°, body left), so the axis runs from -92.5° (left) through 0° (forward),
    +90° (right) and 180° (back) to 272.5° (= -87.5°, left again): one continuous horizon. A
    rotation about an axis on the equator then reads as one sine over the horizon, crossing zero
    rising at the axis in camera 0 and falling at the axis + 180° in camera 1 (conventions section
    9). The curves, HS bars and texts are in each camera's colour (`CAMERA_COLOURS`); the markers
    are red for both.

    `show(axon (10,), dendrites (13,), crossing_deg, axis_deg, rate_dps, reason="", camera=0)`, the
    crossing in the camera's own frame (what `estimator.zero_crossing` gives for its profile), axis
    and rate its record's estimate. With two cameras the text gives that camera's estimate in body
    terms (camera 1's rate negated). `mode` picks the plotted VS values: "axon" (network output,
    default) or "dendrites" (VS1..VS10 inputs). A marker sits at its crossing (`marker_xs`, in the
    plot's x units; `marker_x` is camera 0's) and is hidden when the crossing is NaN; it is drawn
    dashed grey when there is a crossing but no valid estimate (axis NaN). The y range of each plot
    is symmetric, shared by the cameras, and follows the peak |value| with a decay of `decay` per
    call.

    Units: every value is divided by `full_scale` (raw units) before it is drawn; the monitor passes
    the calibration's `full_scale_response`, so 1.0 reads "as strong as the strongest response the
    calibration tells apart" and the axis says "full scale". The raw values of the cells are in the
    widget's tooltip (`raw_text()`). `full_scale=1.0` plots raw units.
    """

    MODES = ("axon", "dendrites")
    CURVE_COLOUR = (255, 210, 0)
    MARKER_COLOUR = (255, 80, 80)
    HS_COLOUR = (90, 170, 255)
    CAMERA_COLOURS = (CURVE_COLOUR, (110, 200, 255))
    TEXT_COLOUR = (230, 230, 230)
    SEAM_COLOUR = (120, 120, 120)
    # two cameras: the x range in body azimuth (camera 0's field from its left edge to camera 1's right edge)
    BODY_RANGE = (-HALF_FOV_DEG - 2.0, 180.0 + HALF_FOV_DEG + 2.0)
    SPLIT_DEG = 90.0                            # where camera 0's half of the plot ends and camera 1's begins
    ONE_RANGE = (0.5, N_VS + 0.5)

    def __init__(self, parent=None, *, mode: str = "axon", decay: float = 0.98, cameras: int = 1,
                 full_scale: float = 1.0):
        super().__init__(parent)
        full_viewport_updates(self)
        self.decay = float(decay)
        if not (math.isfinite(full_scale) and full_scale > 0):
            raise ValueError(f"full_scale must be a positive number, got {full_scale!r}")
        self.full_scale = float(full_scale)
        self._unit = " (full scale)" if self.full_scale != 1.0 else " (raw)"
        self.plot: pg.PlotItem = self.addPlot(row=0, col=0)
        self.hs_plot: pg.PlotItem = self.addPlot(row=0, col=1)
        self.ci.layout.setColumnStretchFactor(0, 4)
        self.ci.layout.setColumnStretchFactor(1, 1)
        self.hs_plot.setMinimumWidth(120)

        self._axon = np.zeros((MAX_CAMERAS, N_VS))
        self._dendrites = np.zeros((MAX_CAMERAS, N_VS + N_HS))
        self._y = np.zeros((MAX_CAMERAS, N_VS))
        self._hs = np.zeros((MAX_CAMERAS, N_HS))
        self._x_of: dict[int, np.ndarray] = {}
        self._peak = 1e-6
        self._hs_peak = 1e-6
        self._y_half = 1.0
        self._hs_half = 1.0
        fixed_plot(self.plot, self.ONE_RANGE, (-1.0, 1.0))
        fixed_plot(self.hs_plot, (-0.6, N_HS - 0.4), (-1.0, 1.0))
        tick_font = QtGui.QFont()
        tick_font.setPointSize(8)
        for p in (self.plot, self.hs_plot):
            p.getAxis("bottom").setStyle(tickFont=tick_font)
        self.plot.getAxis("bottom").setStyle(hideOverlappingLabels=15)    # keep "VS10" at the edge
        for p in (self.plot, self.hs_plot):
            p.getAxis("left").enableAutoSIPrefix(False)

        zero_pen = pg.mkPen((150, 150, 150), width=1)
        self.plot.addItem(pg.InfiniteLine(pos=0.0, angle=0, pen=zero_pen))
        self.hs_plot.addItem(pg.InfiniteLine(pos=0.0, angle=0, pen=zero_pen))
        self.seam = pg.InfiniteLine(pos=self.SPLIT_DEG, angle=90, movable=False,
                                    pen=pg.mkPen(self.SEAM_COLOUR, width=1, style=QtCore.Qt.PenStyle.DotLine))
        self.plot.addItem(self.seam)
        self._marker_pen_valid = pg.mkPen(self.MARKER_COLOUR, width=2)
        self._marker_pen_invalid = pg.mkPen((160, 160, 160), width=2, style=QtCore.Qt.PenStyle.DashLine)
        self.curves, self.dots, self.markers, self.texts, self.hs_bars, self.camera_labels = [], [], [], [], [], []
        self._dot_x = np.empty((MAX_CAMERAS, 2 * N_VS))
        self._dot_y = np.empty((MAX_CAMERAS, 2 * N_VS))
        for c in range(MAX_CAMERAS):
            colour = self.CAMERA_COLOURS[c]
            curve = ViewCurve(np.arange(1, N_VS + 1, dtype=np.float64), np.zeros(N_VS), pen=pg.mkPen(colour, width=2))
            self.plot.addItem(curve)
            self.curves.append(curve)
            # the cells' dots: a round-capped 7 px pen on a very short segment per cell, drawn with
            # one drawLines; a scatter symbol per cell cost 3-4 times as much per update
            dot_pen = pg.mkPen(colour, width=7)
            dot_pen.setCapStyle(QtCore.Qt.PenCapStyle.RoundCap)
            dots = ViewCurve(connect="pairs", pen=dot_pen, antialias=True, skipFiniteCheck=False)
            dots.setSegmentedLineMode("on")
            self.plot.addItem(dots)
            self.dots.append(dots)
            marker = pg.InfiniteLine(pos=5.5, angle=90, movable=False, pen=self._marker_pen_valid)
            marker.setVisible(False)
            self.plot.addItem(marker)
            self.markers.append(marker)
            text = pg.TextItem("", color=self.TEXT_COLOUR, anchor=(0.0, 0.0))
            self.plot.addItem(text)
            self.texts.append(text)
            bars = pg.BarGraphItem(x=np.arange(N_HS, dtype=np.float64), height=np.zeros(N_HS), width=0.6,
                                   brush=pg.mkBrush(self.HS_COLOUR), pen=None)
            self.hs_plot.addItem(bars)
            self.hs_bars.append(bars)
            label = pg.TextItem(f"camera {c}", color=colour, anchor=(0.5, 1.0))
            self.plot.addItem(label)
            self.camera_labels.append(label)
        # camera 0's items under their one-camera names
        self.curve, self.marker, self.text, self.bars = self.curves[0], self.markers[0], self.texts[0], self.hs_bars[0]
        self.marker_xs = [math.nan] * MAX_CAMERAS
        self.crossings_deg = [math.nan] * MAX_CAMERAS        # each camera's crossing, in its own frame
        self._marker_valid = [True] * MAX_CAMERAS
        self._texts = [""] * MAX_CAMERAS
        self._text_at = [-math.inf] * MAX_CAMERAS       # when each text last changed (time.monotonic)
        self._text_valid = [True] * MAX_CAMERAS
        self.plot.getViewBox().sigResized.connect(lambda *_: self._place_texts())
        self._cameras = 0
        self.cameras = cameras
        self._mode = ""
        self.mode = mode

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(420, 240)

    # --- settings ----------------------------------------------------------------------------------
    @property
    def marker_x(self) -> float:
        """Camera 0's marker position in the plot's x units (cell index with one camera)."""
        return self.marker_xs[0]

    def crossing_body_deg(self, camera: int) -> float:
        """Camera `camera`'s crossing as a body azimuth in [-180, 180) (NaN when none)."""
        c = self.crossings_deg[camera]
        return (c + CAMERA_YAW_DEG[camera] + 180.0) % 360.0 - 180.0 if math.isfinite(c) else math.nan

    @property
    def cameras(self) -> int:
        return self._cameras

    @cameras.setter
    def cameras(self, n: int) -> None:
        n = int(n)
        if not 1 <= n <= MAX_CAMERAS:
            raise ValueError(f"cameras must be 1..{MAX_CAMERAS}, got {n}")
        if n == self._cameras:
            return
        self._cameras = n
        two = n > 1
        axis = self.plot.getAxis("bottom")
        self._place_hs(below=two)
        if two:
            self.plot.setXRange(*self.BODY_RANGE, padding=0.0)
            major = [(d, _azimuth_label(d)) for d in (-90, 0, 90, 180, 270)]
            minor = [(d, "") for d in (-45, 45, 135, 225)]
            axis.setTicks([major, minor])
            self.hs_plot.setXRange(-0.6, 2 * N_HS + 0.1, padding=0.0)
            self.hs_plot.getAxis("bottom").setTicks(
                [[(k + (N_HS + 0.5) * c, CELL_NAMES[N_VS + k]) for c in range(2) for k in range(N_HS)]])
        else:
            self.plot.setXRange(*self.ONE_RANGE, padding=0.0)
            # "VS1 2 3 ... 10": ten names of four letters ran together at the dock's width
            axis.setTicks([[(k, CELL_NAMES[k - 1] if k == 1 else str(k)) for k in range(1, N_VS + 1)]])
            axis.showLabel(False)
            self.hs_plot.setXRange(-0.6, N_HS - 0.4, padding=0.0)
            self.hs_plot.getAxis("bottom").setTicks([[(k, CELL_NAMES[N_VS + k]) for k in range(N_HS)]])
            self.hs_plot.getAxis("bottom").showLabel(False)
        for c in range(MAX_CAMERAS):
            x = VS_CENTRES_DEG + CAMERA_YAW_DEG[c] if two else np.arange(1, N_VS + 1, dtype=np.float64)
            self._x_of[c] = np.asarray(x, dtype=np.float64)
            hs_x = np.arange(N_HS, dtype=np.float64) + ((N_HS + 0.5) * c if two else 0.0)
            self.hs_bars[c].setOpts(x=hs_x, brush=pg.mkBrush(self.CAMERA_COLOURS[c] if two else self.HS_COLOUR))
            self.texts[c].setColor(pg.mkColor(self.CAMERA_COLOURS[c] if two else self.TEXT_COLOUR))
            # two cameras: the texts sit at fixed places, over the curves and markers, on a dark ground
            self.texts[c].fill = pg.mkBrush((0, 0, 0, 170) if two else None)
            self.texts[c].setZValue(20 if two else 0)
            active = c < n
            for item in (self.curves[c], self.dots[c], self.hs_bars[c]):
                item.setVisible(active)
            self.camera_labels[c].setVisible(two and active)
            if not active:
                self.markers[c].setVisible(False)
                self.texts[c].setVisible(False)
            self._y[c] = 0.0                        # a flat line at zero until the camera's first record
            self._set_curve(c)
            self.marker_xs[c] = math.nan
            self.crossings_deg[c] = math.nan
            self.markers[c].setVisible(False)
            self._texts[c] = None
            self._text_at[c] = -math.inf
        self.seam.setVisible(two)
        self._place_texts()

    def _place_hs(self, below: bool) -> None:
        """The HS plot right of the VS plot (one camera), or under it (two: the VS plot needs the
        whole width for 365 degrees)."""
        where = (1, 0) if below else (0, 1)
        if self.ci.items.get(self.hs_plot) == [where]:
            return
        self.ci.removeItem(self.hs_plot)
        self.ci.addItem(self.hs_plot, row=where[0], col=where[1])
        layout = self.ci.layout
        layout.setColumnStretchFactor(1, 0 if below else 1)
        layout.setRowStretchFactor(0, 3 if below else 1)
        layout.setRowStretchFactor(1, 1 if below else 0)
        self.hs_plot.setMaximumHeight(100 if below else 1e6)

    @property
    def mode(self) -> str:
        return self._mode

    @mode.setter
    def mode(self, mode: str) -> None:
        if mode not in self.MODES:
            raise ValueError(f"mode must be one of {self.MODES}, got {mode!r}")
        if mode != self._mode:
            self._mode = mode
            self.plot.setLabel("left", ("VS axon terminals" if mode == "axon" else "VS dendrites") + self._unit)
            for c in range(self._cameras):
                self._draw_profile(c)

    # --- data ----------------------------------------------------------------------------------------
    def show(self, axon: np.ndarray = QT_SHOW, dendrites: np.ndarray | None = None, crossing_deg: float = math.nan,
             axis_deg: float = math.nan, rate_dps: float = math.nan, reason: str = "", camera: int = 0) -> None:
        if axon is QT_SHOW:
            return super().show()
        if dendrites is None:
            raise TypeError("ProfilePlot.show() needs axon (10,) and dendrites (13,)")
        if not 0 <= camera < self._cameras:
            raise ValueError(f"camera {camera} is not shown (cameras = {self._cameras})")
        self._axon[camera] = np.asarray(axon, dtype=np.float64).reshape(-1)[:N_VS]
        self._dendrites[camera] = np.asarray(dendrites, dtype=np.float64).reshape(-1)[:N_VS + N_HS]
        self._draw_profile(camera)
        self._draw_hs(camera)
        self._draw_marker(camera, float(crossing_deg), float(axis_deg), float(rate_dps), reason)

    def raw_text(self) -> str:
        """The newest values in raw units, per camera shown: what the tooltip says."""
        lines = [f"1.0 = {self.full_scale:,.0f} raw units (the calibration's full-scale response)"
                 if self.full_scale != 1.0 else "raw units"]
        for c in range(self._cameras):
            head = f"camera {c}: " if self._cameras > 1 else ""
            axon = " ".join(f"{v:,.0f}" for v in self._axon[c])
            dendrites = " ".join(f"{v:,.0f}" for v in self._dendrites[c])
            lines += [f"{head}axon VS1..VS10: {axon}", f"{head}dendrites VS1..VS10, HSN, HSE, HSS: {dendrites}"]
        return "\n".join(lines)

    def event(self, event) -> bool:
        if event.type() == QtCore.QEvent.Type.ToolTip:          # built when asked, not on every record
            QtWidgets.QToolTip.showText(event.globalPos(), self.raw_text(), self)
            return True
        return super().event(event)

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
    TEXT_PERIOD_S = 0.1                         # the estimate's text changes at most 10 times a second
    RANGE_RESET = 1.25

    def _range(self, half: float, peak: float) -> float | None:
        lo, hi = self.RANGE_BAND
        return None if lo * peak <= half <= hi * peak else self.RANGE_RESET * peak

    def _draw_profile(self, camera: int) -> None:
        y = self._y[camera]
        y[:] = self._axon[camera] if self._mode == "axon" else self._dendrites[camera, :N_VS]
        y /= self.full_scale
        self._peak = self._follow(self._peak, self._y[:self._cameras], self.decay)
        half = self._range(self._y_half, self._peak)
        if half is not None:
            self._y_half = half
            self.plot.setYRange(-half, half, padding=0.0)
        self._set_curve(camera)
        self._place_texts()

    def _set_curve(self, camera: int) -> None:
        x, y = self._x_of[camera], self._y[camera]
        if np.isfinite(y).any():
            self.curves[camera].setData(x, y)
            eps = 1e-4 * (x[-1] - x[0])                        # a dot: a segment of a small fraction of a pixel
            dx, dy = self._dot_x[camera], self._dot_y[camera]
            dx[0::2], dx[1::2] = x - eps, x + eps
            dy[0::2], dy[1::2] = y, y
            self.dots[camera].setData(dx, dy)
        else:                       # all NaN: show nothing (pyqtgraph's bounds would warn every frame)
            self.curves[camera].setData(x[:0], y[:0])
            self.dots[camera].setData(x[:0], y[:0])

    def _draw_hs(self, camera: int) -> None:
        self._hs[camera] = self._dendrites[camera, N_VS:] / self.full_scale
        self._hs_peak = self._follow(self._hs_peak, self._hs[:self._cameras], self.decay)
        half = self._range(self._hs_half, self._hs_peak)
        if half is not None:
            self._hs_half = half
            self.hs_plot.setYRange(-half, half, padding=0.0)
        self.hs_bars[camera].setOpts(height=self._hs[camera])

    def _draw_marker(self, camera: int, crossing_deg: float, axis_deg: float, rate_dps: float, reason: str) -> None:
        two = self._cameras > 1
        self.crossings_deg[camera] = crossing_deg
        if not math.isfinite(crossing_deg):
            x = math.nan
        else:
            x = crossing_deg + CAMERA_YAW_DEG[camera] if two else crossing_to_index(crossing_deg)
        self.marker_xs[camera] = x
        marker = self.markers[camera]
        if math.isfinite(x):
            marker.setValue(x)
            if not marker.isVisible():
                marker.setVisible(True)
        elif marker.isVisible():
            marker.setVisible(False)
        valid = math.isfinite(axis_deg)
        if valid != self._marker_valid[camera]:
            self._marker_valid[camera] = valid
            marker.setPen(self._marker_pen_valid if valid else self._marker_pen_invalid)
        if two:                                     # in body terms: camera 1's rate is the opposite
            rate_dps = CAMERA_RATE_SIGN[camera] * rate_dps
        if valid:
            rate = f"{rate_dps:+.1f} °/s" if math.isfinite(rate_dps) else "---"
            text = f"axis {axis_deg:+.1f}°  rate {rate}" if not two else f"{axis_deg:+.1f}°  {rate}"
        else:
            text = f"no estimate: {reason}" if reason and not two else "no estimate"
        now = time.monotonic()
        # a number that changes 60 times a second cannot be read: the text follows at TEXT_PERIOD_S
        # (a change of validity at once); laying the text out again was a fifth of the profile's update
        if text != self._texts[camera] and (now - self._text_at[camera] >= self.TEXT_PERIOD_S
                                            or valid != self._text_valid[camera]):
            self._texts[camera], self._text_at[camera], self._text_valid[camera] = text, now, valid
            self.texts[camera].setText(text)
            if not self.texts[camera].isVisible():
                self.texts[camera].setVisible(True)
        self._place_texts()

    def _span(self, camera: int) -> tuple[float, float]:
        """The x range in which a camera's text is kept."""
        if self._cameras == 1:
            return self.ONE_RANGE
        lo, hi = self.BODY_RANGE
        return (lo, self.SPLIT_DEG) if camera == 0 else (self.SPLIT_DEG, hi)

    def _place_texts(self) -> None:
        """Top of the plot, beside each marker on its roomier side, kept inside the camera's span;
        with two cameras the camera names at the bottom of their halves."""
        px = self.plot.getViewBox().viewPixelSize()[0]            # view units per screen pixel
        for c in range(self._cameras):
            x_min, x_max = self._span(c)
            middle = 0.5 * (x_min + x_max)
            text = self.texts[c]
            width = text.boundingRect().width() * px if math.isfinite(px) else 0.0
            x = self.marker_xs[c]
            gap = 0.1 if self._cameras == 1 else 1.5               # view units: cell index or degrees
            if self._cameras > 1:                                 # two: the top left of the camera's half
                text.setPos(x_min + gap, 0.98 * self._y_half)
                self.camera_labels[c].setPos(middle, -0.98 * self._y_half)
                continue
            if math.isfinite(x) and x_min <= x <= x_max:
                right_side, left_side = x + gap, x - gap - width
                fits_right, fits_left = right_side + width <= x_max, left_side >= x_min
                if fits_right and (x <= middle or not fits_left):
                    left = right_side
                elif fits_left:
                    left = left_side
                else:                                             # fits nowhere: the roomier side
                    left = right_side if x <= middle else left_side
            else:
                left = x_min + gap
            left = max(x_min, min(left, x_max - width))
            text.setPos(left, 0.98 * self._y_half)


_DIRECTIONS = {0: "fwd", 90: "right", -180: "back"}      # -90 (left) is at both edges: the number only


def _azimuth_label(deg: float) -> str:
    """A body azimuth tick as it is named in [-180, 180) (270 reads -90), with its direction."""
    d = int((deg + 180.0) % 360.0 - 180.0)
    number = "0" if d == 0 else ("180" if d == -180 else f"{d:+d}")
    return f"{number} {_DIRECTIONS[d]}" if d in _DIRECTIONS else number
