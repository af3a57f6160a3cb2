"""The axis dial: the estimated axis on the equator seen from above."""

from __future__ import annotations

import math

from PySide6 import QtCore, QtGui, QtWidgets

from .common import QT_SHOW, finite_or_none


class AxisDial(QtWidgets.QWidget):
    """The horizon seen from above: forward (0°) up, -90° left, +90° right, ticks every 15°.

    The estimated axis is a needle whose length and width grow with |rate| (full at
    `rate_full_scale` °/s) and whose colour gives the sign (orange positive, blue negative); the
    simulator's truth is a thin dashed green needle. Invalid estimates are grey. The text under the
    pivot reads "axis +12.3° / +45.6 °/s" (`label` replaces "axis": "fused axis" for the estimate
    of two cameras; the monitor names the estimator in it, "gradient axis"). `camera_axes`,
    (axis_deg, colour) pairs, puts each camera's own axis as a dot in its colour on the rim (NaN:
    none), so that a disagreement of the cameras shows.

    `other`, (label, axis_deg, rate_dps, valid, note), is a second estimate of the same rotation
    (the monitor: the estimator the sensor did not send, recomputed): a thin violet needle (its
    length by its rate, as the main one's) with a ring at its tip, and a smaller violet line under
    the text, "paper, recomputed +27.2° / +137.2 °/s", or "label: note" without an axis ("gradient,
    recomputed: no sums"); `other_text` holds it. `show()` repaints only when the shown values
    change (at 0.1° and 0.1 °/s resolution). `gyro_axis_deg` (None or NaN: none) is the flight
    controller's gyro: its rotation vector's azimuth in the equatorial plane, a thin white needle
    to the rim with a square at its tip.
    """

    BACKGROUND = QtGui.QColor(25, 25, 28)
    DIAL = QtGui.QColor(200, 200, 200)
    POSITIVE = QtGui.QColor(255, 150, 40)
    NEGATIVE = QtGui.QColor(60, 150, 255)
    NEUTRAL = QtGui.QColor(235, 235, 235)
    GYRO = QtGui.QColor(245, 245, 245)
    INVALID = QtGui.QColor(120, 120, 120)
    TRUTH = QtGui.QColor(90, 230, 120)
    OTHER = QtGui.QColor(190, 140, 255)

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
        self._gyro_pen = QtGui.QPen(self.GYRO, 1.5)
        self.gyro_axis_deg: float | None = None
        self._text_pen = QtGui.QPen(self.NEUTRAL)
        self._invalid_text_pen = QtGui.QPen(self.INVALID)
        self._hub_brush = QtGui.QBrush(self.DIAL)
        self._font = QtGui.QFont()
        self._font.setPointSize(10)
        self._small_font = QtGui.QFont()
        self._small_font.setPointSize(7)
        self._other_font = QtGui.QFont()
        self._other_font.setPointSize(9)
        self._other_pen = QtGui.QPen(self.OTHER, 1.5)
        self._other_pen.setCapStyle(QtCore.Qt.PenCapStyle.RoundCap)
        self._other_dim_pen = QtGui.QPen(self.OTHER.darker(170), 1.5)
        self._geometry_size = None
        self._key = None
        self.axis_deg = math.nan
        self.rate_dps = math.nan
        self.valid = False
        self.truth_axis_deg: float | None = None
        self.text = "no estimate"
        self.label = "axis"
        self.camera_axes: tuple = ()
        self.other: tuple | None = None        # (label, axis_deg, rate_dps, valid, note)
        self.other_text = ""
        self._dot_brush = QtGui.QBrush(self.DIAL)
        self._dot_pen = QtGui.QPen(self.BACKGROUND, 1.0)
        self.repaints_requested = 0            # show() calls that changed something (for tests)

    def sizeHint(self) -> QtCore.QSize:
        return QtCore.QSize(220, 160)

    def show(self, axis_deg: float = QT_SHOW, rate_dps: float = math.nan, valid: bool = False,
             truth_axis_deg: float | None = None, *, label: str = "axis", camera_axes=(), other=None,
             gyro_axis_deg: float | None = None, note: str = "") -> None:
        if axis_deg is QT_SHOW:
            return super().show()
        camera_axes = tuple((finite_or_none(a), tuple(c)) for a, c in camera_axes)
        if other is not None:
            name, o_axis, o_rate, o_valid, note = other
            other = (str(name), float(o_axis), float(o_rate), bool(o_valid), str(note or ""))
            other_key = (other[0], finite_or_none(o_axis), finite_or_none(o_rate), other[3], other[4])
        else:
            other_key = None
        gyro = finite_or_none(gyro_axis_deg) if gyro_axis_deg is not None else None
        key = (finite_or_none(axis_deg), finite_or_none(rate_dps), bool(valid), finite_or_none(truth_axis_deg),
               label, camera_axes, other_key, gyro, note)
        if key == self._key:
            return
        self._key = key
        self.axis_deg, self.rate_dps, self.valid = float(axis_deg), float(rate_dps), bool(valid)
        self.truth_axis_deg = None if truth_axis_deg is None else float(truth_axis_deg)
        self.gyro_axis_deg = None if gyro_axis_deg is None else float(gyro_axis_deg)
        self.label, self.camera_axes = label, camera_axes
        self.text = (f"{label} {_reading(self.axis_deg, self.rate_dps)}" if math.isfinite(self.axis_deg)
                     else f"no estimate: {note}" if note else "no estimate")
        self.other = other
        if other is None:
            self.other_text = ""
        elif math.isfinite(other[1]):
            self.other_text = f"{other[0]} {_reading(other[1], other[2])}"
        else:
            self.other_text = f"{other[0]}: {other[4] or 'no estimate'}"
        self.repaints_requested += 1
        self.update()

    # geometry (and the static picture) depends only on the size: made once per resize
    def _layout(self) -> None:
        w, h = self.width(), self.height()
        key = (w, h, self.other is not None, self.devicePixelRatioF())
        if self._geometry_size == key:
            return
        self._geometry_size = key
        two_lines = key[2]
        fm = QtGui.QFontMetricsF(self._font)
        line_h = fm.height() * 1.15
        other_h = QtGui.QFontMetricsF(self._other_font).height() * 1.15 if two_lines else 0.0
        text_h = line_h + other_h + fm.height() * 0.25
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
        self._text_rect = QtCore.QRectF(0.0, cy + 2.0, w, line_h)
        self._other_rect = QtCore.QRectF(0.0, cy + 2.0 + line_h, w, max(other_h, 1.0))
        self._static = self._paint_static(w, h)

    def _paint_static(self, w: int, h: int) -> QtGui.QPixmap:
        """What does not change with the estimate (the ground, the arc, the ticks and their labels),
        painted once per size: a repaint copies it and draws the needles and the text."""
        ratio = self.devicePixelRatioF()
        pixmap = QtGui.QPixmap(max(1, round(w * ratio)), max(1, round(h * ratio)))
        pixmap.setDevicePixelRatio(ratio)
        pixmap.fill(self.BACKGROUND)
        p = QtGui.QPainter(pixmap)
        try:
            p.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing, True)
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
        finally:
            p.end()
        return pixmap

    def _needle_end(self, deg: float, length: float) -> QtCore.QPointF:
        a = math.radians(max(-90.0, min(90.0, deg)))
        return QtCore.QPointF(self._cx + length * math.sin(a), self._cy - length * math.cos(a))

    def paintEvent(self, event) -> None:
        self._layout()
        p = QtGui.QPainter(self)
        try:
            p.drawPixmap(0, 0, self._static)
            p.setRenderHint(QtGui.QPainter.RenderHint.Antialiasing, True)
            centre = QtCore.QPointF(self._cx, self._cy)
            if self.truth_axis_deg is not None and math.isfinite(self.truth_axis_deg):
                p.setPen(self._truth_pen)
                p.drawLine(centre, self._needle_end(self.truth_axis_deg, self._r))
            if self.gyro_axis_deg is not None and math.isfinite(self.gyro_axis_deg):
                end = self._needle_end(self.gyro_axis_deg, self._r)
                p.setPen(self._gyro_pen)
                p.setBrush(QtCore.Qt.BrushStyle.NoBrush)
                p.drawLine(centre, end)
                p.drawRect(QtCore.QRectF(end.x() - 3.5, end.y() - 3.5, 7.0, 7.0))
            other = self.other
            if other is not None and math.isfinite(other[1]):        # under the main needle
                frac = min(abs(other[2]) / self.rate_full_scale, 1.0) if math.isfinite(other[2]) else 0.0
                end = self._needle_end(other[1], self._r * (0.3 + 0.7 * frac))
                p.setPen(self._other_pen if other[3] else self._other_dim_pen)
                p.setBrush(QtCore.Qt.BrushStyle.NoBrush)
                p.drawLine(centre, end)
                p.drawEllipse(end, 4.0, 4.0)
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
            p.setPen(self._dot_pen)
            for axis, colour in self.camera_axes:
                if axis is not None:
                    self._dot_brush.setColor(QtGui.QColor(*colour))
                    p.setBrush(self._dot_brush)
                    p.drawEllipse(self._needle_end(axis, self._r * 0.93), 4.5, 4.5)
            p.setPen(QtCore.Qt.PenStyle.NoPen)
            p.setBrush(self._hub_brush)
            p.drawEllipse(centre, 3.0, 3.0)
            p.setFont(self._font)
            p.setPen(self._text_pen if self.valid else self._invalid_text_pen)
            top_centre = int(QtCore.Qt.AlignmentFlag.AlignHCenter | QtCore.Qt.AlignmentFlag.AlignTop)
            p.drawText(self._text_rect, top_centre, self.text)
            if other is not None:
                p.setFont(self._other_font)
                p.setPen(self._other_pen if other[3] else self._other_dim_pen)
                p.drawText(self._other_rect, top_centre, self.other_text)
        finally:
            p.end()


def _reading(axis_deg: float, rate_dps: float) -> str:
    rate = f"{rate_dps:+.1f} °/s" if math.isfinite(rate_dps) else "--- °/s"
    return f"{axis_deg:+.1f}° / {rate}"
