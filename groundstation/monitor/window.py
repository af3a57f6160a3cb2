"""The desktop monitor: live camera image with the flow overlaid, VS responses with the
zero-crossing, axis and rate strip charts, the axis dial, link health, stream controls.

Two estimators: the dial and the strip charts show the estimate the sensor sent (named: "gradient
(sensor)" or "paper (sensor)", whichever its records carry) and, in violet beside it, the other
estimator as the station recomputed it from the same records ("paper (recomputed)"; "no sums" when
the records carry no gradient sums). The recomputation is the hub's (`streams.station_arm`), on the links'
threads; a redraw only reads its newest rows.

Threads: the links' workers receive and decode into the DataHub; this window redraws from a
60 Hz QTimer with the newest data and never receives one signal per record.

What to draw is decided by the window's `MonitorModel` (`monitor.model`, no Qt): the estimate and its
names, the profiles' zero-crossings, the frames decoded with their flow field, the inertial line,
the link rows and problems, the fields. This window lays the views out, binds the controls and
hands the model's answers to the views.

Two cameras: the window starts with one camera's layout and switches to two as soon as the hub
has seen camera 1 (its CELLS or its frames), for the rest of the source: both images side by
side, both VS profiles on one axis of body azimuth, per-camera rows in the link panel; the dial
and the strip charts show the ARM's fused estimate (`/serial/estimate`) when the sender has one, and
the other estimator fused by the station (the gradient's: both cameras' low-passed sums in one fit).
A one-camera source (live, simulated or a recording) looks as it did before two cameras.
"""

from __future__ import annotations

import sys
import time
from collections import deque
from pathlib import Path

from PySide6 import QtCore, QtGui, QtWidgets

from sensor_core import flowfield
from transports import icd

import groundstation
from groundstation.streams.station_arm import shipped_config
from groundstation.streams.hub import HISTORY_S, KEPT_S, DataHub, percentile
from groundstation.monitor.model import (CAMERA_NAMES, IMAGE_TOPICS, LINK_PANEL_PERIOD_S, TIME_AXES,  # noqa: F401
                                         FieldRef, MonitorModel, camera_settings_text, estimate_names,
                                         skipped_text)
from groundstation.monitor.views import AxisDial, CameraView, LinkPanel, ProfilePlot, StripCharts
from groundstation.monitor.views.fields import FieldChooser

REDRAW_INTERVAL_MS = 16              # ~60 Hz
SETTINGS_ORG, SETTINGS_APP = "vs-groundstation", "monitor"
DEFAULT_SIZE = (1280, 800)
LAYOUT_VERSION = 2                   # 2: links beside the charts, the timeline a toolbar, the fields dock
FIELDS_PERIOD_S = 1.0                # the field list looks for new topics this often
NOTICE_SHOWN_MS = 20_000             # a source's notice (a first run compiling) stays this long in the status bar
STRIPS_HEIGHT = 290                  # the axis and rate charts at 1280x800: two plots of ~120 px
LATENCY_SAMPLES = 3_600              # the last minute of redraws


class MonitorWindow(QtWidgets.QMainWindow):
    def __init__(self, hub: DataHub, source=None, settings: QtCore.QSettings | None = None,
                 restore_layout: bool = True, foxglove=None):
        """`foxglove`: a `bridge.FoxgloveBridge` serving the window's hub (it follows a new source)."""
        super().__init__()
        self.model = MonitorModel(hub, source)         # what to draw; this window lays it out and binds it
        self.model.prepare_frames()                     # frames decoded and their fields computed off this thread
        self.foxglove = foxglove
        self.settings = settings if settings is not None else QtCore.QSettings(SETTINGS_ORG, SETTINGS_APP)
        self.setWindowTitle("VS ego-rotation ground station")
        self.setObjectName("MonitorWindow")
        self.paused = False
        self.started = time.monotonic()
        self.thread_cpu_start = time.thread_time()     # CPU time of the GUI thread alone
        self.redraws = 0
        self.redraw_seconds = 0.0
        # the newest latencies for --stats: bounded, so a monitor left running for hours does not
        # grow (unbounded lists grew the station by 5.4-5.6 KB/s in 10-minute soaks)
        self.latencies_ms: deque[float] = deque(maxlen=LATENCY_SAMPLES)
        self.frame_latencies_ms: deque[float] = deque(maxlen=LATENCY_SAMPLES)
        self.frames_shown = 0
        self.first_frame_s: float | None = None     # seconds from the process's start to the first frame shown
        self.frames_shown_per_camera = [0] * icd.N_CAMERAS
        self._last_links = 0.0
        self._pending_rx: float | None = None          # receive time of the newest record drawn, not yet painted
        self.timeline = None
        self.timeline_dock = None
        self._build()
        self._attach_timeline()
        self.strips.viewport().installEventFilter(self)
        if restore_layout:
            self._restore()
        self.timer = QtCore.QTimer(self)
        self.timer.setTimerType(QtCore.Qt.TimerType.PreciseTimer)
        self.timer.timeout.connect(self.redraw)
        self.timer.start(REDRAW_INTERVAL_MS)

    # --- the model's state, under the names the window has always had -------------------------------
    @property
    def hub(self) -> DataHub:
        return self.model.hub

    @property
    def source(self):
        return self.model.source

    @property
    def n_cameras(self) -> int:
        return self.model.n_cameras

    @property
    def camera_rows(self):
        return self.model.camera_rows

    @property
    def link_history(self) -> dict:
        return self.model.link_history

    @property
    def _last_estimate(self):
        return self.model._drawn.record

    @_last_estimate.setter
    def _last_estimate(self, value) -> None:
        if value is None:                               # draw the estimate afresh at the next redraw
            self.model.redraw_estimate()

    # --- layout ------------------------------------------------------------------------------
    def _dock(self, title: str, widget: QtWidgets.QWidget, area, orientation=None) -> QtWidgets.QDockWidget:
        dock = QtWidgets.QDockWidget(title, self)
        dock.setObjectName(title.replace(" ", "_"))
        dock.setWidget(widget)
        if orientation is None:
            self.addDockWidget(area, dock)
        else:
            self.addDockWidget(area, dock, orientation)
        return dock

    def _build(self) -> None:
        Right, Bottom, Left = (QtCore.Qt.DockWidgetArea.RightDockWidgetArea, QtCore.Qt.DockWidgetArea.BottomDockWidgetArea,
                               QtCore.Qt.DockWidgetArea.LeftDockWidgetArea)
        self.camera_views = [CameraView() for _ in range(icd.N_CAMERAS)]
        self.camera = self.camera_views[0]
        self.setCentralWidget(self._build_cameras())
        self.profile = ProfilePlot(full_scale=shipped_config().calibration.full_scale_response)
        self.strips = StripCharts()
        self.dial = AxisDial()
        self.links = LinkPanel()
        self.controls = self._build_controls()
        # the controls take the left edge from top to bottom; the strip charts and the links share
        # the bottom row under the cameras and the profile, with the height of readable charts
        self.setCorner(QtCore.Qt.Corner.TopLeftCorner, Left)
        self.setCorner(QtCore.Qt.Corner.BottomLeftCorner, Left)
        self.profile_dock = self._dock("VS responses", self.profile, Right)
        # under the dial, the simulator's translation: what a sensor that senses rotation must not read
        self.truth_label = QtWidgets.QLabel()
        self.truth_label.setToolTip("the simulator's truth: the vehicle's speed, its velocity in body axes "
                                    "(forward, right, up) and camera 0's v/D, the speed over the median depth it sees")
        self.truth_label.setVisible(False)
        # ... and what the sensor makes of it: camera 0's v/D from the gradient estimator's joint fit
        self.v_over_d_label = QtWidgets.QLabel()
        self.v_over_d_label.setToolTip("the sensor's translation over depth, v/D, from camera 0's joint fit of rotation "
                                       "and translation (one inverse depth): its size and its components (forward, "
                                       "right, up), rad/s; a reading it moves beyond the rotation's accuracy is "
                                       "withheld as \"translation dominant\"")
        self.v_over_d_label.setVisible(False)
        dial_box = QtWidgets.QWidget()
        dial_layout = QtWidgets.QVBoxLayout(dial_box)
        dial_layout.setContentsMargins(0, 0, 0, 0)
        dial_layout.setSpacing(0)
        dial_layout.addWidget(self.dial, 1)
        dial_layout.addWidget(self.truth_label)
        dial_layout.addWidget(self.v_over_d_label)
        self.dial_dock = self._dock("Axis dial", dial_box, Right)
        self.strips_dock = self._dock("Axis and rate", self.strips, Bottom)
        self.links_dock = self._dock("Links", self.links, Bottom)
        self.splitDockWidget(self.strips_dock, self.links_dock, QtCore.Qt.Orientation.Horizontal)
        self.controls_dock = self._dock("Controls", self._scrolling(self.controls), Left)
        self.field_chooser = FieldChooser()
        self.field_chooser.changed.connect(self._fields_changed)
        self.fields_dock = self._dock("Plot fields", self.field_chooser, Left)
        self.tabifyDockWidget(self.controls_dock, self.fields_dock)
        self.controls_dock.raise_()
        self._last_fields = 0.0
        self._fields: list[FieldRef] = []
        self.resize(*DEFAULT_SIZE)
        self.resizeDocks([self.strips_dock], [STRIPS_HEIGHT], QtCore.Qt.Orientation.Vertical)
        self._laid_out = False                          # the default layout's last step waits for the first show
        self.clock_label = QtWidgets.QLabel()
        self.source_label = QtWidgets.QLabel(self.source.describe() if self.source else "no source")
        self.fps_label = QtWidgets.QLabel()
        self.inertial_label = QtWidgets.QLabel()       # the visual estimate against the flight controller's gyro
        self.inertial_label.setToolTip("the visual estimate against the flight controller's gyro over the last "
                                       "10 s: axis RMS difference, rate RMS difference of the gyro-calibrated rate, "
                                       "the rate gain calibrated online, the delay of the visual estimate behind "
                                       "the gyro (cross-correlation)")
        bar = self.statusBar()
        bar.addWidget(self.clock_label)
        bar.addWidget(self.source_label, 1)
        self.problems_label = QtWidgets.QLabel()       # links that cannot open, senders refused by --allow
        self.problems_label.setStyleSheet("QLabel { color: #c0392b; font-weight: bold; }")
        bar.addWidget(self.problems_label, 2)
        bar.addPermanentWidget(self.inertial_label)
        self.foxglove_label = QtWidgets.QLabel()
        self.foxglove_label.setToolTip("the live topics served to Foxglove (Open connection, Foxglove WebSocket, "
                                       "this address); clients: those subscribed to a topic")
        self.foxglove_label.setVisible(self.foxglove is not None)
        bar.addPermanentWidget(self.foxglove_label)
        bar.addPermanentWidget(self.fps_label)
        self._build_menu()

    @staticmethod
    def _scrolling(widget: QtWidgets.QWidget) -> QtWidgets.QScrollArea:
        """`widget` in a scroll area without a frame: a dock shorter than it scrolls, never squeezes it."""
        area = QtWidgets.QScrollArea()
        area.setWidget(widget)
        area.setWidgetResizable(True)
        area.setFrameShape(QtWidgets.QFrame.Shape.NoFrame)
        area.setHorizontalScrollBarPolicy(QtCore.Qt.ScrollBarPolicy.ScrollBarAlwaysOff)
        area.setMinimumWidth(widget.sizeHint().width() + area.verticalScrollBar().sizeHint().width())
        return area

    def _build_cameras(self) -> QtWidgets.QWidget:
        """The camera views side by side, each under a title in its camera's colour; with one
        camera only camera 0's view, without a title (the first release's layout)."""
        w = QtWidgets.QWidget()
        w.setObjectName("Cameras")
        row = QtWidgets.QHBoxLayout(w)
        row.setContentsMargins(0, 0, 0, 0)
        row.setSpacing(2)
        self.camera_titles, self._camera_columns = [], []
        for i, view in enumerate(self.camera_views):
            column = QtWidgets.QWidget()
            box = QtWidgets.QVBoxLayout(column)
            box.setContentsMargins(0, 0, 0, 0)
            box.setSpacing(0)
            title = QtWidgets.QLabel(CAMERA_NAMES[i])
            title.setAlignment(QtCore.Qt.AlignmentFlag.AlignCenter)
            r, g, b = ProfilePlot.CAMERA_COLOURS[i]
            title.setStyleSheet(f"QLabel {{ background: black; color: rgb({r}, {g}, {b}); font-weight: bold;"
                                f" padding: 2px; }}")
            title.setVisible(False)
            box.addWidget(title)
            box.addWidget(view, 1)
            column.setVisible(i == 0)
            row.addWidget(column, 1)
            self.camera_titles.append(title)
            self._camera_columns.append(column)
        return w

    def set_cameras(self, n: int) -> None:
        """The layout for `n` cameras (1 or 2): camera views, profile axis, link rows, labels."""
        if self.model.set_cameras(n):
            self._lay_out_cameras()

    def _lay_out_cameras(self) -> None:
        n = self.model.n_cameras
        for i, column in enumerate(self._camera_columns):
            column.setVisible(i < n)
            self.camera_titles[i].setVisible(n > 1)
        self.profile.cameras = n

    def _set_views(self, name: str, value) -> None:
        for view in self.camera_views:
            setattr(view, name, value)

    def _build_controls(self) -> QtWidgets.QWidget:
        w = QtWidgets.QWidget()
        form = QtWidgets.QFormLayout(w)
        self.stream_fps = QtWidgets.QDoubleSpinBox(minimum=0.5, maximum=icd.STREAM_FPS_MAX, value=30.0, decimals=1)
        self.image_mode = QtWidgets.QComboBox()
        self.image_mode.addItems(["raw", "jpeg"])
        self.flow_stride = QtWidgets.QSpinBox(minimum=1, maximum=32, value=4)
        self.fec = QtWidgets.QSpinBox(minimum=icd.FEC_PERCENT_RANGE[0], maximum=icd.FEC_PERCENT_RANGE[1],
                                      value=icd.DEFAULT_FEC_PERCENT, suffix=" %")
        self.fec.setToolTip("UDP v2 error correction: parity fragments per 100 data fragments (0: none). "
                            "Sent only to a daemon that reports the setting.")
        apply = QtWidgets.QPushButton("Send to camera")
        apply.clicked.connect(self.send_stream_settings)
        self.send_button = apply
        self.live_controls = (self.stream_fps, self.image_mode, self.flow_stride, self.fec, apply)
        self.raw_detectors = QtWidgets.QCheckBox("raw detectors (every EMD)")
        self.raw_detectors.setToolTip("arrows of every detector's local motion (noisy by nature) instead of the "
                                      "block mean of the flow, in which the rotation shows (R)")
        self.raw_detectors.toggled.connect(self._set_arrow_mode)
        self.block_px = QtWidgets.QSpinBox(minimum=8, maximum=120, value=flowfield.DEFAULT_BLOCK_PX, singleStep=4,
                                           suffix=" px")
        self.block_px.setToolTip("the size of the blocks whose mean flow each arrow shows")
        self.block_px.valueChanged.connect(self._set_block_px)
        self.arrow_stride = QtWidgets.QSpinBox(minimum=1, maximum=16, value=1)
        self.arrow_stride.setToolTip("raw detectors: every n-th flow sample in both directions")
        self.arrow_stride.setEnabled(False)
        self.arrow_stride.valueChanged.connect(lambda v: self._set_views("arrow_stride", v))
        self.arrow_scale = QtWidgets.QDoubleSpinBox(minimum=0.0, maximum=1e6, value=0.0, decimals=3)
        self.arrow_scale.setSpecialValueText("auto")
        self.arrow_scale.setToolTip("image pixels per flow unit; auto: the longest arrows (95th percentile) span "
                                    "one block (raw detectors: two sample spacings)")
        self.arrow_scale.valueChanged.connect(self._set_arrow_scale)
        self.colour = QtWidgets.QCheckBox("colour by magnitude")
        self.colour.setToolTip("arrows coloured by length: blue < 1/2, cyan < 1, yellow < 1.5 blocks, red longer (C)")
        self.colour.toggled.connect(self._set_colour)
        self.colour.setChecked(True)
        self.fields = QtWidgets.QCheckBox("receptive fields")
        self.fields.toggled.connect(lambda on: self._set_views("show_fields", on))
        self.dendrites = QtWidgets.QCheckBox("dendrites instead of axons")
        self.dendrites.toggled.connect(lambda on: setattr(self.profile, "mode", "dendrites" if on else "axon"))
        self.chart_window = QtWidgets.QDoubleSpinBox(minimum=1.0, maximum=KEPT_S, value=HISTORY_S, decimals=0,
                                                     suffix=" s")
        self.chart_window.setToolTip(f"the seconds the strip charts show live; paused, drag and wheel over the "
                                     f"last {KEPT_S / 60:.0f} minutes")
        self.chart_window.valueChanged.connect(lambda v: setattr(self.strips, "window_s", v))
        self.time_axis = QtWidgets.QComboBox()
        self.time_axis.addItems(["received", "sensor time"])
        self.time_axis.setToolTip("the strip charts' time axis: when the station received each record, or "
                                  "the sensor's own clock (t_us of its records)")
        self.time_axis.currentIndexChanged.connect(self._time_axis_changed)
        self.pause_button = QtWidgets.QPushButton("Pause (Space)")
        self.pause_button.setCheckable(True)
        self.pause_button.toggled.connect(self.set_paused)
        self.record_button = QtWidgets.QPushButton("Record (Ctrl+R)")
        self.record_button.setCheckable(True)
        self.record_button.toggled.connect(self.set_recording)
        self.record_label = QtWidgets.QLabel("not recording")
        self.recorder = None
        snap = QtWidgets.QPushButton("Snapshot PNG (Ctrl+S)")
        snap.clicked.connect(lambda: self.snapshot())
        self.camera_settings = QtWidgets.QLabel("camera: no settings reported yet")
        self.camera_settings.setWordWrap(True)
        self.camera_settings.setToolTip("what the camera daemon last reported it streams (its answer to the "
                                        "station's subscription, once a second)")
        self._stream_edited = False                     # the operator changed a stream control, not sent yet
        for signal_ in (self.stream_fps.valueChanged, self.image_mode.currentTextChanged, self.flow_stride.valueChanged,
                        self.fec.valueChanged):
            signal_.connect(lambda *_: setattr(self, "_stream_edited", True))
        form.addRow(QtWidgets.QLabel("<b>Camera stream</b>"))
        form.addRow(self.camera_settings)
        form.addRow("frames/s", self.stream_fps)
        form.addRow("image", self.image_mode)
        form.addRow("flow stride", self.flow_stride)
        form.addRow("parity", self.fec)
        form.addRow(apply)
        form.addRow(QtWidgets.QLabel("<b>Display</b>"))
        form.addRow("block", self.block_px)
        form.addRow("arrow scale", self.arrow_scale)
        form.addRow(self.raw_detectors)
        form.addRow("detector stride", self.arrow_stride)
        form.addRow(self.colour)
        form.addRow(self.fields)
        form.addRow(self.dendrites)
        form.addRow("chart window", self.chart_window)
        form.addRow("time axis", self.time_axis)
        form.addRow(self.pause_button)
        form.addRow(snap)
        form.addRow(QtWidgets.QLabel("<b>Recording</b>"))
        form.addRow(self.record_button)
        form.addRow(self.record_label)
        return w

    def _build_menu(self) -> None:
        source_menu = self.menuBar().addMenu("&Source")
        choose = source_menu.addAction("Choose source...")
        choose.setShortcut(QtGui.QKeySequence("Ctrl+O"))
        choose.triggered.connect(self.choose_source)
        open_recording = source_menu.addAction("Open recording...")
        open_recording.triggered.connect(self.open_recording)
        menu = self.menuBar().addMenu("&View")
        for dock in (self.profile_dock, self.dial_dock, self.strips_dock, self.links_dock, self.controls_dock,
                     self.fields_dock):
            menu.addAction(dock.toggleViewAction())
        shortcuts = [("Space", lambda: self.pause_button.toggle()), ("Ctrl+S", lambda: self.snapshot()),
                     ("Ctrl+R", lambda: self.record_button.toggle()),
                     ("F", lambda: self.fields.toggle()), ("C", lambda: self.colour.toggle()),
                     ("R", lambda: self.raw_detectors.toggle()),
                     ("D", lambda: self.dendrites.toggle()), ("Ctrl+Q", self.close)]
        for key, slot in shortcuts:
            action = QtGui.QAction(self)
            action.setShortcut(QtGui.QKeySequence(key))
            action.triggered.connect(slot)
            self.addAction(action)

    def _set_block_px(self, block_px: int) -> None:
        self.model.block_px = int(block_px)            # the flow field the model computes from now on
        self._set_views("block_px", block_px)

    def _set_arrow_mode(self, raw: bool) -> None:
        self.model.flow_field = not raw
        self._set_views("mode", "detectors" if raw else "field")
        self.arrow_stride.setEnabled(raw)
        self.block_px.setEnabled(not raw)

    def _set_live_controls(self) -> None:
        """The camera stream's controls only where there is a camera daemon to send them to."""
        live = getattr(self.source, "kind", "") != "replay"
        for w in self.live_controls:
            w.setEnabled(live)
        self.send_button.setToolTip("" if live else "a replay has no camera to send settings to")
        self.model.forget_camera_ack()
        self.camera_settings.setText("camera: no settings reported yet" if live else "a replay: no camera")

    def _set_arrow_scale(self, value: float) -> None:
        for view in self.camera_views:
            view.auto_scale = value == 0.0
            if value:
                view.arrow_scale = value
        self.model.arrow_style = self.camera_views[0].arrow_style     # the arrows the model makes from now on

    def _set_colour(self, on: bool) -> None:
        self._set_views("colour_by_magnitude", on)
        self.model.arrow_style = self.camera_views[0].arrow_style

    def _restore(self) -> None:
        geometry = self.settings.value("geometry")
        state = self.settings.value("state")
        if geometry is not None:
            self.restoreGeometry(geometry)
        if state is not None and self.restoreState(state, LAYOUT_VERSION):   # an older release's: the default one
            self._laid_out = True                           # the operator's own layout
        fields = self.settings.value("fields")
        if fields:
            self.field_chooser.choose([fields] if isinstance(fields, str) else list(fields))

    def showEvent(self, event) -> None:
        super().showEvent(event)
        if not self._laid_out:
            self._laid_out = True
            # the link panel as wide as its ten columns (LinkPanel.width_needed), the strip charts the
            # rest: asked for before the window is shown, the docks' sizes are not settled yet
            QtCore.QTimer.singleShot(0, self, self._fit_links)      # not after the window is gone

    def _fit_links(self, tries: int = 6) -> None:
        """Widen the links dock until the panel has the width its columns need (resizeDocks shares
        a request out with the dock beside it: each step gets about half of what it asks)."""
        short = self.links.width_needed() - self.links.width()
        if short > 0 and tries > 0:
            self.resizeDocks([self.links_dock], [self.links_dock.width() + 2 * short], QtCore.Qt.Orientation.Horizontal)
            QtCore.QTimer.singleShot(0, self, lambda: self._fit_links(tries - 1))

    def closeEvent(self, event) -> None:
        self.timer.stop()
        self.model.stop()
        self.set_recording(False)
        if self.foxglove is not None:
            self.foxglove.stop()
        self.settings.setValue("geometry", self.saveGeometry())
        self.settings.setValue("state", self.saveState(LAYOUT_VERSION))
        self.settings.setValue("fields", self.field_chooser.chosen())
        super().closeEvent(event)

    # --- actions -------------------------------------------------------------------------------
    def choose_source(self) -> None:
        from sensor_core.scenes import SCENE_NAMES

        from groundstation.monitor.source_dialog import SourceDialog
        # the dialog opens on the running source (its scene, its ports, its file)
        current = getattr(self.source, "config", None)
        if getattr(self.source, "kind", "") == "replay":
            from groundstation.recording.replay import ReplayConfig
            current = ReplayConfig(str(self.source.recording.path))
        dialog = SourceDialog(self, SCENE_NAMES, current=current)
        if dialog.exec() == QtWidgets.QDialog.DialogCode.Accepted and dialog.config is not None:
            self.switch_source(dialog.config)

    def open_recording(self) -> None:
        from groundstation.recording.replay import ReplayConfig
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Open recording", str(Path.cwd()), "MCAP (*.mcap)")
        if path:
            self.switch_source(ReplayConfig(path))

    def _attach_timeline(self) -> None:
        """A replay gets the timeline (play/pause, speed, steps, scrubbing); other sources none."""
        is_replay = getattr(self.source, "kind", "") == "replay"
        if is_replay and self.timeline is None:
            from groundstation.monitor.timeline import TimelineBar
            self.timeline = TimelineBar()
            # its own thin row over the status bar, the window's whole width: as a dock beside or under
            # the strip charts it took their height
            bar = QtWidgets.QToolBar("Timeline", self)
            bar.setObjectName("Timeline")
            bar.setMovable(False)
            bar.addWidget(self.timeline)
            self.addToolBar(QtCore.Qt.ToolBarArea.BottomToolBarArea, bar)
            self.timeline_dock = bar
        if self.timeline is not None:
            self.timeline.attach(self.source if is_replay else None)
            self.timeline_dock.setVisible(is_replay)
        self._set_live_controls()

    def switch_source(self, config) -> bool:
        """Stop the current source and start another on a fresh hub; False (and a message) if it
        cannot be opened, in which case the old source keeps running."""
        from groundstation.sources import open_source
        hub = DataHub()
        self.statusBar().showMessage("opening the source…")
        self.statusBar().repaint()
        QtWidgets.QApplication.setOverrideCursor(QtCore.Qt.CursorShape.WaitCursor)   # a simulated one takes seconds
        try:
            source = open_source(hub, config)
        except ValueError as exc:
            self.statusBar().showMessage(f"cannot open the source: {exc}", 8000)
            return False
        finally:
            QtWidgets.QApplication.restoreOverrideCursor()
        self.statusBar().clearMessage()
        if self.source is not None:
            self.source.stop()
        self.set_recording(False)
        self.model.attach(hub, source.start())      # one camera until the new source shows a second
        self._lay_out_cameras()
        if self.foxglove is not None:
            self.foxglove.attach(hub)
        self.source_label.setText(source.describe())
        self._attach_timeline()
        return True

    def set_recording(self, on: bool, path: str | Path | None = None) -> None:
        """Start or stop recording everything the links deliver (fed by the link workers, not here)."""
        from groundstation.recording.recorder import Recorder
        if on and self.recorder is None:
            path = Path(path) if path else Path.cwd() / time.strftime("groundstation-%Y%m%d-%H%M%S.mcap")
            try:
                self.recorder = Recorder(path, self.hub, session={"source": self.source.describe() if self.source else ""})
            except ValueError as exc:
                self.statusBar().showMessage(str(exc), 8000)
                self.record_button.setChecked(False)
                return
            self.statusBar().showMessage(f"recording to {path}", 4000)
        elif not on and self.recorder is not None:
            recorder, self.recorder = self.recorder, None
            error = recorder.stop()
            self.record_label.setText(f"saved {recorder.path.name}" if not error else error)
            if self.record_button.isChecked():
                self.record_button.setChecked(False)

    def _update_record_label(self) -> None:
        r = self.recorder
        if r is None:
            return
        if not r.running:                       # disk full or unwritable: stop cleanly, keep monitoring
            self.statusBar().showMessage(r.error or "recording stopped", 10000)
            self.set_recording(False)
            return
        self.record_label.setText(f"● {r.elapsed_s:6.1f} s  {r.bytes_written / 1e6:6.1f} MB  drops {r.dropped}")

    def set_paused(self, paused: bool) -> None:
        """Paused, the strip charts hold the whole kept history (KEPT_S) and the mouse pans and zooms
        it; resumed, they follow the live window again."""
        self.paused = paused
        self.strips.browse(paused)                      # first: browsing, the charts take every point
        if paused:
            self.model.redraw_estimate()
            self._draw_cells(self.hub.clock(), KEPT_S)
            self._draw_fields(self.hub.clock(), KEPT_S)

    def _time_axis_changed(self, index: int) -> None:
        self.model.time_axis = TIME_AXES[index]
        self.strips.set_time_label("time (sensor)" if TIME_AXES[index] == "sensor" else "time")
        self.model.redraw_estimate()                    # redraw at once in the new axis
        if self.paused:
            self.set_paused(True)
        elif TIME_AXES[index] == "received":
            self.strips.x_end = 0.0

    # --- any numeric field, on the strip charts' third plot ------------------------------------------
    def _fields_changed(self, ids: list[str]) -> None:
        self._fields = [FieldRef.parse(i) for i in ids]
        self._draw_fields(self.hub.clock(), KEPT_S if self.paused else self.strips.window_s)

    def field_catalogue(self) -> list:
        """Every series topic the hub has (per camera where keyed) with its numeric fields, and the links'."""
        return self.model.field_catalogue()

    def _sample_links(self, snapshots) -> None:
        self.model.sample_links(snapshots)

    def _draw_fields(self, now: float, seconds: float) -> None:
        self.strips.show_fields(self.model.field_series(self._fields, now, seconds))

    def send_stream_settings(self) -> None:
        control = getattr(self.source, "control", None)
        if control is None:
            self.statusBar().showMessage("no camera daemon to send settings to", 3000)
            return
        try:
            # a daemon of the first release rejects a command with "fec" whole: send it only to one
            # whose acks carry the setting
            ack = control.last_ack
            fec = int(self.fec.value()) if ack is not None and "fec" in ack.settings else None
            control.set_stream(stream_fps=float(self.stream_fps.value()), image=self.image_mode.currentText(),
                               flow_stride=int(self.flow_stride.value()), fec=fec)
            self._stream_edited = False                 # from now on the controls follow the daemon's answers
            self.statusBar().showMessage("stream settings sent", 2000)
        except (ValueError, OSError) as exc:
            self.statusBar().showMessage(f"stream settings not sent: {exc}", 5000)

    def snapshot(self, path: str | Path | None = None) -> Path | None:
        if path is None:
            path = Path.cwd() / time.strftime("groundstation-%Y%m%d-%H%M%S.png")
        path = Path(path)
        ok = self.grab().save(str(path))
        self.statusBar().showMessage(f"saved {path}" if ok else f"could not save {path}", 4000)
        return path if ok else None

    # --- the redraw loop ------------------------------------------------------------------------
    def redraw(self) -> None:
        t0 = time.perf_counter()
        now = self.hub.clock()
        if self.model.follow_cameras():
            self._lay_out_cameras()
        if not self.paused:
            self._draw_frames()
            self._draw_cells(now, self.strips.window_s)
            if self._fields:
                self._draw_fields(now, self.strips.window_s)
        if self.timeline is not None and self.timeline_dock.isVisible():
            self.timeline.refresh()
        wall = time.monotonic()
        if wall - self._last_links >= LINK_PANEL_PERIOD_S:
            self._last_links = wall
            rows = self.link_rows()
            self.links.show(rows)
            self._show_problems()
            self._show_camera_settings()
            self._sample_links(rows)
            if wall - self._last_fields >= FIELDS_PERIOD_S:
                self._last_fields = wall
                self.field_chooser.refresh(self.field_catalogue())
            self._update_record_label()
            if self.source is not None and self.source_label.text() != (text := self.source.describe()):
                self.source_label.setText(text)         # e.g. the simulated sensor's process ended
            for text in self.source.notices() if self.source is not None else ():
                self.statusBar().showMessage(text, NOTICE_SHOWN_MS)     # e.g. a first run compiling
            elapsed = wall - self.started           # wall time, also during a replay
            self.clock_label.setText(f"session {int(elapsed // 3600):02d}:{int(elapsed % 3600 // 60):02d}:{elapsed % 60:04.1f}")
            fps = self.redraws / max(time.monotonic() - self.started, 1e-6) if self.redraws else 0.0
            self.fps_label.setText(f"{fps:4.0f} redraws/s · {skipped_text(self.model.skipped_frames())}")
            if self.foxglove is not None:
                self.foxglove_label.setText(self.foxglove.describe())
        self.redraws += 1
        self.redraw_seconds += time.perf_counter() - t0

    def link_problems(self) -> list[str]:
        """One sentence per link that cannot do its job now (`MonitorModel.link_problems`)."""
        return self.model.link_problems()

    def _show_problems(self) -> None:
        """The links' problems on screen at once and, when one is new or changes, on stderr."""
        problems = self.link_problems()
        text = " · ".join(problems)
        if self.problems_label.text() != text:
            self.problems_label.setText(text)
            self.problems_label.setToolTip(text.replace(" · ", "\n"))
        for line in self.model.new_problems(problems):
            print(f"groundstation: {line}", file=sys.stderr, flush=True)

    def _show_camera_settings(self) -> None:
        """What the camera daemon reports it streams (its newest ack), in the stream controls and
        their label, until the operator changes a control: the controls then show what was asked."""
        ack = self.model.new_camera_ack()
        if ack is None:
            return
        st = ack.settings
        for widget, key, setter in ((self.stream_fps, "stream_fps", lambda w, v: w.setValue(float(v))),
                                    (self.image_mode, "image", lambda w, v: w.setCurrentText(str(v))),
                                    (self.flow_stride, "flow_stride", lambda w, v: w.setValue(int(v))),
                                    (self.fec, "fec", lambda w, v: w.setValue(int(v)))):
            if key in st and not self._stream_edited:
                widget.blockSignals(True)
                setter(widget, st[key])
                widget.blockSignals(False)
        self.camera_settings.setText(camera_settings_text(st))

    def link_rows(self) -> list:
        """The link panel's rows (`MonitorModel.link_rows`)."""
        return self.model.link_rows()

    def _draw_frames(self) -> None:
        for shown in self.model.frames():
            camera = shown.camera
            self.camera_views[camera].show(shown.image, shown.flow, shown.stride, shown.missing_rows, field=shown.field,
                                           arrows=shown.arrows)
            if shown.v_over_d_text is not None:
                self._set_label(self.v_over_d_label, shown.v_over_d_text)
            if not self.frames_shown:
                self.first_frame_s = time.monotonic() - groundstation.STARTED
            self.frames_shown += 1
            self.frames_shown_per_camera[camera] += 1
            self.frame_latencies_ms.append(1000.0 * (self.hub.clock() - shown.t_rx))

    def _draw_cells(self, now: float, seconds: float = HISTORY_S) -> None:
        """The profile, the dial and the strip charts from the newest records; the charts over the
        last `seconds` (the live window, or the whole kept history when paused)."""
        for p in self.model.profiles():
            self.profile.show(p.axon, p.dendrites, p.crossing_deg, p.axis_deg, p.rate_dps, p.reason, camera=p.camera)
        shown = self.model.estimate(now, seconds)
        if shown is None:
            return
        strips, dial = shown.strips, shown.dial
        self._show_inertial(shown.inertial)
        if strips.x_end is not None:
            self.strips.x_end = strips.x_end
        truth = strips.truth or (None, None, None)
        self.strips.show(strips.t, strips.axis, strips.rate, *truth, other=strips.other, gyro=strips.gyro)
        if shown.truth_text is not None:
            self._set_label(self.truth_label, shown.truth_text)
        self.strips.estimate_name = strips.estimate_name
        if strips.other_name is not None:
            self.strips.other_name = strips.other_name
        colours = ProfilePlot.CAMERA_COLOURS
        self.dial.show(dial.axis_deg, dial.rate_dps, dial.valid, dial.truth_axis_deg, label=dial.label,
                       camera_axes=[(a, colours[i]) for i, a in enumerate(dial.camera_axes)], note=dial.note,
                       other=dial.other, gyro_axis_deg=dial.gyro_axis_deg)
        self._pending_rx = shown.newest_rx

    @staticmethod
    def _set_label(label: QtWidgets.QLabel, text: str) -> None:
        """A label under the dial: its text, shown only when there is one."""
        if text != label.text():
            label.setText(text)
            label.setVisible(bool(text))

    def _show_inertial(self, summary) -> None:
        """The status bar's line on the visual estimate against the gyro (empty without a gyro)."""
        if self.inertial_label.text() != summary.text:
            self.inertial_label.setText(summary.text)
            if summary.tooltip is not None:
                self.inertial_label.setToolTip(summary.tooltip)

    def eventFilter(self, watched, event) -> bool:
        # receive -> paint: measured when Qt paints the strip chart that shows the newest record
        if event.type() == QtCore.QEvent.Type.Paint and self._pending_rx is not None:
            self.latencies_ms.append(1000.0 * (self.hub.clock() - self._pending_rx))
            self._pending_rx = None
        return super().eventFilter(watched, event)

    # --- figures for --stats and the benchmark -----------------------------------------------------
    def stats(self) -> dict:
        elapsed = max(time.monotonic() - self.started, 1e-6)
        lat = list(self.latencies_ms)
        lat = lat[20:] if len(lat) > 20 and len(lat) < LATENCY_SAMPLES else lat     # not the start-up's
        model = self.model
        return {"redraw_fps": self.redraws / elapsed, "redraw_ms_mean": 1000 * self.redraw_seconds / max(self.redraws, 1),
                "gui_busy_fraction": self.redraw_seconds / elapsed,
                "gui_thread_cpu_fraction": (time.thread_time() - self.thread_cpu_start) / elapsed,
                "links": model.link_stats(),
                "latency_ms": {"median": percentile(lat, 50), "p95": percentile(lat, 95),
                               "frame_median": percentile(self.frame_latencies_ms, 50)},
                "frames_shown": self.frames_shown, "first_frame_s": self.first_frame_s,
                "dropped_display_frames": model.skipped_frames(),
                "cameras": self.n_cameras, "frames_shown_per_camera": self.frames_shown_per_camera[:self.n_cameras],
                "camera_rows": model.camera_row_stats(), "elapsed_s": elapsed, "estimators": model.estimators(),
                "bus_check": model.bus_check()}


__all__ = ["MonitorWindow", "estimate_names"]
