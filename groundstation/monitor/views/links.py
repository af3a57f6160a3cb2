"""The link panel: one row of health figures per link."""

from __future__ import annotations

import math
import time

from PySide6 import QtCore, QtGui, QtWidgets

from transports import icd

from .common import QT_SHOW


DASH = "—"


def _number(value: float, digits: int) -> str:
    return f"{value:.{digits}f}" if math.isfinite(value) else DASH


class LinkPanel(QtWidgets.QTableWidget):
    """One row per link: name, state, messages/s, kB/s, loss %, CRC errors, malformed, fragments rebuilt by
    the UDP error correction, its overhead %, age.

    A value the row cannot know (NaN kB/s or loss, a CRC or malformed counter given as None: the
    per-camera rows of `camera_links`) shows as a dash and never turns the row red or amber.

    Row colour: red ("bad") when the link is stale (last seen more than `stale_s` ago, or never; a
    link with its own period, the control link, after STALE_PERIODS of it: `stale_after`),
    lossy (loss above `loss_limit_percent`) or disconnected; amber ("warn") when its CRC,
    malformed, rebuilt-fragment or mismatched (bus against serial) counters grew since the previous call (held for `warn_hold_s` so a one-call
    increase stays visible; 0 for exactly "since the last call"); green ("ok") otherwise. The
    link's `status` string is the row's tooltip. Rows are made when the set of link names changes;
    otherwise only cells whose text changed are touched. `clock` (seconds, monotonic) times the
    amber hold; tests pass a fake one.
    """

    COLUMNS = ("link", "state", "msg/s", "kB/s", "loss %", "CRC err", "malformed", "rebuilt", "FEC %", "age")
    #: the headers as shown: the long ones on two lines, so that all ten columns fit the dock's width
    #: at 1280x800 (on one line 'loss %', 'CRC err' and 'rebuilt' were cut)
    HEADERS = ("link", "state", "msg/s", "kB/s", "loss\n%", "CRC\nerr", "mal-\nformed", "re-\nbuilt", "FEC\n%", "age")
    HEADER_TIPS = ("the link, or one camera's part of it", "open: the link's port or socket is open; closed: it is not",
                   "messages a second (records, frames, CAN sets)", "kilobytes a second on the wire",
                   "messages lost since the start, from sequence gaps (UDP: frames not delivered complete, "
                   "after error correction)",
                   "records, frames or datagrams that failed their CRC", "malformed input, counted and dropped",
                   "UDP v2: fragments rebuilt from parity (a lossy link the error correction is repairing)",
                   "UDP v2: bytes of parity and head datagrams per 100 bytes of frame data",
                   "time since the last message")
    #: links with a period of their own (seconds between messages), stale after STALE_PERIODS of it
    PERIODS_S = {"control": icd.SUBSCRIBE_INTERVAL_S}
    STALE_PERIODS = 2.5
    BRUSHES = {"ok": QtGui.QColor(190, 235, 190), "warn": QtGui.QColor(255, 215, 120),
               "bad": QtGui.QColor(245, 150, 150)}

    def __init__(self, parent=None, *, stale_s: float = 1.0, loss_limit_percent: float = 1.0,
                 warn_hold_s: float = 2.0, clock=time.monotonic):
        super().__init__(0, len(self.COLUMNS), parent)
        self._clock = clock
        self.stale_s = float(stale_s)
        self.loss_limit_percent = float(loss_limit_percent)
        self.warn_hold_s = float(warn_hold_s)
        for c, (label, tip) in enumerate(zip(self.HEADERS, self.HEADER_TIPS)):
            item = QtWidgets.QTableWidgetItem(label)
            item.setToolTip(tip)
            self.setHorizontalHeaderItem(c, item)
        self.verticalHeader().hide()
        self.setEditTriggers(QtWidgets.QAbstractItemView.EditTrigger.NoEditTriggers)
        self.setSelectionMode(QtWidgets.QAbstractItemView.SelectionMode.NoSelection)
        self.setFocusPolicy(QtCore.Qt.FocusPolicy.NoFocus)
        self.setAlternatingRowColors(False)
        self.setWordWrap(False)
        header = self.horizontalHeader()
        # each column as wide as its header (the long ones on two lines) or its widest figure, set once:
        # ResizeToContents measured every cell again on every change (half the GUI thread's time)
        header.setSectionResizeMode(QtWidgets.QHeaderView.ResizeMode.Interactive)
        header.setStretchLastSection(False)
        self.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        header.setMinimumSectionSize(24)
        font = self.font()                            # a point smaller than the other docks' text
        font.setPointSizeF(max(font.pointSizeF() - 1.0, 7.0))
        self.setFont(font)
        header.setFont(font)
        self.setStyleSheet("QTableView::item { padding: 0px 3px; } QHeaderView::section { padding: 0px 3px; }")
        fm = self.fontMetrics()
        self.verticalHeader().setDefaultSectionSize(fm.height() + 6)
        for c, width in enumerate(self.column_widths()):
            header.resizeSection(c, width)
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
        return QtCore.QSize(self.width_needed(), 120)

    #: the widest figure each column shows in practice (a longer one is elided)
    WIDEST = ("serial cam0", "closed", "9999", "9999.9", "100.00", "9999", "9999", "9999", "99", "999 ms")

    def column_widths(self) -> list[int]:
        """Each column's width: its header's (two lines at most) or its widest figure's, with the margins."""
        header = self.horizontalHeader()
        fm = self.fontMetrics()
        # a cell's text is elided unless the column has room for its margins too: the style's focus
        # frame and the item's padding (3 px) on each side, and a few pixels over
        pad = 2 * (self.style().pixelMetric(QtWidgets.QStyle.PixelMetric.PM_FocusFrameHMargin) + 1 + 3) + 8
        return [max(header.sectionSizeHint(c), fm.horizontalAdvance(text) + pad) for c, text in enumerate(self.WIDEST)]

    def width_needed(self) -> int:
        """Pixels that show every column whole."""
        return sum(self.column_widths()) + 2 * self.frameWidth() + 4

    def stale_after(self, name: str) -> float:
        """The age at which a link's row turns red: `stale_s`, or STALE_PERIODS of its own period for
        a link that speaks only now and then (the control link answers once a second: at 1.0 s of
        age it is on time, not stale)."""
        period = self.PERIODS_S.get(name)
        return self.stale_s if period is None else max(self.stale_s, self.STALE_PERIODS * period)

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
                item.setFont(self.font())                 # the table's smaller font, which its widths are for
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

    def show(self, snapshots: list = QT_SHOW) -> None:
        if snapshots is QT_SHOW:
            return super().show()
        names = tuple(s.name for s in snapshots)
        if names != self._names:
            self._rebuild(names)
        now = self._clock()
        for r, s in enumerate(snapshots):
            counters = s.counters or {}
            crc_value, malformed_value = counters.get("crc_errors", 0), counters.get("malformed", 0)
            crc = int(crc_value or 0) + int(counters.get("datagram_crc_errors") or 0)
            malformed = int(malformed_value or 0)
            rebuilt = counters.get("recovered_fragments") if counters.get("data_bytes") else None   # UDP v2 frames
            overhead = counters.get("fec_overhead_percent")
            # amber also while the error correction is rebuilding fragments: the radio is losing
            # datagrams, and the frames still arrive
            # and while a camera's bus and serial dendrites disagree (camera_links: "mismatched")
            errors = crc + malformed + int(rebuilt or 0) + int(counters.get("mismatched") or 0)
            previous = self._errors.get(s.name)
            self._errors[s.name] = errors
            if previous is not None and errors > previous:
                self._warn_until[s.name] = now + self.warn_hold_s
                grew = True
            else:
                grew = now < self._warn_until.get(s.name, -math.inf)
            age = float(s.last_seen_age_s)
            stale = not (age <= self.stale_after(s.name))     # inf (never) and NaN are stale
            lossy = float(s.loss_percent) > self.loss_limit_percent
            state = "bad" if (stale or lossy or not s.connected) else ("warn" if grew else "ok")
            texts = (s.name, "open" if s.connected else "closed", f"{s.messages_per_s:.0f}",
                     _number(s.bytes_per_s / 1000.0, 1), _number(s.loss_percent, 2),
                     DASH if crc_value is None else str(crc), DASH if malformed_value is None else str(malformed),
                     DASH if rebuilt is None else str(int(rebuilt)),
                     DASH if overhead is None else _number(float(overhead), 0), self._age_text(age))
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
            if rebuilt is not None:
                status += (f"\nerror correction (UDP v2): {int(rebuilt)} fragments rebuilt in "
                           f"{int(counters.get('frames_recovered', 0))} frames; {s.lost} frames lost after it, "
                           f"{int(counters.get('frames_partial', 0))} of them shown incomplete; "
                           f"overhead {_number(float(overhead), 1)} %")
            if self._tooltips.get(s.name) != status:
                self._tooltips[s.name] = status
                for item in items:
                    item.setToolTip(status)

    def row_state(self, name: str) -> str:
        """"ok", "warn" or "bad" for the link's row. A link the panel has not shown (yet, or no longer)
        counts as never seen, i.e. "bad", so that polling this before the first update is safe."""
        return self._states.get(name, "bad")
