"""The replay timeline bar: play/pause, speed, single-record steps and a scrub slider.

A thin view over a `ReplaySource` (groundstation/replay.py, no Qt): the buttons call it, and the
window's redraw timer calls `refresh()`, which moves the slider to the replay position unless the
user is holding it. A drag seeks as it goes, coalesced to one seek per SCRUB_COALESCE_MS (a seek
rebuilds the 10 s history), and once more where the handle is released.

Keys: the slider takes Left/Right (0.1 s), PageUp/PageDown (1 s), Home/End. Anywhere in the
window: K play/pause, comma / period one record back / forward, [ and ] slower / faster.
"""

from __future__ import annotations

from PySide6 import QtCore, QtGui, QtWidgets

SPEEDS = (0.1, 0.25, 0.5, 1.0, 2.0, 5.0, 10.0)
SCRUB_COALESCE_MS = 40
SLIDER_STEP_MS = 100
SLIDER_PAGE_MS = 1000


class TimelineBar(QtWidgets.QWidget):
    def __init__(self, parent: QtWidgets.QWidget | None = None, *, auto_refresh_ms: int = 0):
        """`auto_refresh_ms` > 0 runs an own timer calling refresh(), for use without a redraw loop."""
        super().__init__(parent)
        self.setObjectName("TimelineBar")
        self.replay = None
        style = self.style()
        icon = lambda name: style.standardIcon(getattr(QtWidgets.QStyle.StandardPixmap, name))  # noqa: E731
        self._play_icon, self._pause_icon = icon("SP_MediaPlay"), icon("SP_MediaPause")

        self.step_back_button = self._button(icon("SP_MediaSeekBackward"), "", "One record back (,)",
                                             lambda: self.step(-1), repeat=True)
        self.play_button = self._button(self._play_icon, "Play", "Play / pause (K)", self.toggle_play)
        self.step_forward_button = self._button(icon("SP_MediaSeekForward"), "", "One record forward (.)",
                                                lambda: self.step(1), repeat=True)
        self.step_back_button.setAccessibleName("One record back")
        self.step_forward_button.setAccessibleName("One record forward")

        self.speed_combo = QtWidgets.QComboBox()
        for speed in SPEEDS:
            self.speed_combo.addItem(f"{speed:g}x", speed)
        self.speed_combo.setCurrentIndex(SPEEDS.index(1.0))
        self.speed_combo.setToolTip("Replay speed ([ slower, ] faster)")
        self.speed_combo.setAccessibleName("Replay speed")
        self.speed_combo.currentIndexChanged.connect(self._speed_chosen)

        self.slider = QtWidgets.QSlider(QtCore.Qt.Orientation.Horizontal)
        self.slider.setRange(0, 0)
        self.slider.setSingleStep(SLIDER_STEP_MS)
        self.slider.setPageStep(SLIDER_PAGE_MS)
        self.slider.setFocusPolicy(QtCore.Qt.FocusPolicy.StrongFocus)
        self.slider.setMinimumWidth(160)
        self.slider.setToolTip("Position: drag to scrub; Left/Right 0.1 s, PageUp/PageDown 1 s, Home/End")
        self.slider.setAccessibleName("Replay position")
        self.slider.valueChanged.connect(self._slider_changed)
        self.slider.sliderReleased.connect(self._slider_released)
        self._scrub_timer = QtCore.QTimer(self)
        self._scrub_timer.setSingleShot(True)
        self._scrub_timer.setInterval(SCRUB_COALESCE_MS)
        self._scrub_timer.timeout.connect(self._seek_to_slider)

        self.time_label = QtWidgets.QLabel()
        self.time_label.setAlignment(QtCore.Qt.AlignmentFlag.AlignRight | QtCore.Qt.AlignmentFlag.AlignVCenter)
        self.time_label.setMinimumWidth(self.time_label.fontMetrics().horizontalAdvance("0000.0 / 0000.0 s") + 8)
        self.time_label.setAccessibleName("Replay time")

        self.setSizePolicy(QtWidgets.QSizePolicy.Policy.Preferred, QtWidgets.QSizePolicy.Policy.Fixed)
        layout = QtWidgets.QHBoxLayout(self)
        layout.setContentsMargins(4, 2, 4, 2)
        for w in (self.step_back_button, self.play_button, self.step_forward_button, self.speed_combo):
            layout.addWidget(w)
        layout.addWidget(self.slider, 1)
        layout.addWidget(self.time_label)

        for key, slot in (("K", self.toggle_play), (",", lambda: self.step(-1)), (".", lambda: self.step(1)),
                          ("[", lambda: self.change_speed(-1)), ("]", lambda: self.change_speed(1))):
            shortcut = QtGui.QShortcut(QtGui.QKeySequence(key), self)
            shortcut.setContext(QtCore.Qt.ShortcutContext.WindowShortcut)
            shortcut.activated.connect(slot)

        self._shown_playing: bool | None = None
        self._label_text = ""
        self._timer = None
        if auto_refresh_ms > 0:
            self._timer = QtCore.QTimer(self)
            self._timer.timeout.connect(self.refresh)
            self._timer.start(auto_refresh_ms)
        self.attach(None)

    def _button(self, icon, text: str, tip: str, slot, repeat: bool = False) -> QtWidgets.QPushButton:
        button = QtWidgets.QPushButton(icon, text)
        button.setToolTip(tip)
        button.setAccessibleName(tip.split(" (")[0])
        button.setAutoDefault(False)
        button.setAutoRepeat(repeat)            # hold a step button to walk record by record
        button.clicked.connect(slot)
        return button

    # --- the model --------------------------------------------------------------------------------
    def attach(self, replay) -> None:
        """Show and control `replay` (a ReplaySource), or nothing (None: the bar is disabled)."""
        self.replay = replay
        self._scrub_timer.stop()
        enabled = replay is not None
        for w in (self.play_button, self.step_back_button, self.step_forward_button, self.speed_combo, self.slider):
            w.setEnabled(enabled)
        duration_ms = round(replay.recording.duration_s * 1000) if enabled else 0
        self.slider.blockSignals(True)
        self.slider.setRange(0, duration_ms)
        self.slider.blockSignals(False)
        if enabled:
            self._show_speed(replay.speed)
        self._shown_playing = None
        self.refresh()

    def refresh(self) -> None:
        """Follow the replay: slider (unless the user holds it), time label, play/pause button."""
        replay = self.replay
        if replay is None:
            self._set_label(0.0, 0.0)
            self._show_playing(False)
            return
        if not self.slider.isSliderDown():
            position = replay.position_s
            value = self._slider_value(position)
            if self.slider.value() != value:
                self.slider.blockSignals(True)
                self.slider.setValue(value)
                self.slider.blockSignals(False)
            self._set_label(position, replay.recording.duration_s)
        self._show_playing(replay.playing)

    # --- actions ------------------------------------------------------------------------------------
    def toggle_play(self) -> None:
        if self.replay is None:
            return
        if self.replay.playing:
            self.replay.pause()
        else:
            self.replay.play()
        self.refresh()

    def step(self, n: int) -> None:
        if self.replay is not None:
            self.replay.step(n)
            self.refresh()

    def change_speed(self, direction: int) -> None:
        """One entry of the speed list up (direction > 0) or down."""
        if self.replay is None:
            return
        index = min(max(self.speed_combo.currentIndex() + (1 if direction > 0 else -1), 0), len(SPEEDS) - 1)
        self.speed_combo.setCurrentIndex(index)

    def _speed_chosen(self, index: int) -> None:
        if self.replay is not None and index >= 0:
            self.replay.speed = self.speed_combo.itemData(index)

    def _show_speed(self, speed: float) -> None:
        nearest = min(range(len(SPEEDS)), key=lambda i: abs(SPEEDS[i] - speed))
        self.speed_combo.blockSignals(True)
        self.speed_combo.setCurrentIndex(nearest)
        self.speed_combo.blockSignals(False)

    # --- the slider ---------------------------------------------------------------------------------
    def _slider_value(self, position_s: float) -> int:
        return min(max(round(position_s * 1000), 0), self.slider.maximum())

    def _slider_seconds(self, value: int) -> float:
        if self.replay is not None and value >= self.slider.maximum():
            return self.replay.recording.duration_s      # the last whole ms is short of the end
        return value / 1000.0

    def _slider_changed(self, value: int) -> None:
        """The user moved the slider (programmatic moves block signals)."""
        if self.replay is None:
            return
        if self.slider.isSliderDown():
            self._set_label(self._slider_seconds(value), self.replay.recording.duration_s)
            if not self._scrub_timer.isActive():
                self._scrub_timer.start()
        else:
            self._seek_to_slider()

    def _slider_released(self) -> None:
        self._scrub_timer.stop()
        self._seek_to_slider()

    def _seek_to_slider(self) -> None:
        if self.replay is not None:
            self.replay.seek(self._slider_seconds(self.slider.value()))
            if not self.slider.isSliderDown():
                self.refresh()

    # --- display --------------------------------------------------------------------------------------
    def _set_label(self, position_s: float, duration_s: float) -> None:
        text = f"{position_s:.1f} / {duration_s:.1f} s"
        if text != self._label_text:
            self._label_text = text
            self.time_label.setText(text)

    def _show_playing(self, playing: bool) -> None:
        if playing == self._shown_playing:
            return
        self._shown_playing = playing
        self.play_button.setText("Pause" if playing else "Play")
        self.play_button.setIcon(self._pause_icon if playing else self._play_icon)
