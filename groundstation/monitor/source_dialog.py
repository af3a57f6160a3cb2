"""Source selection: the simulated sensor, the live sensor on any kinds of link (one field per kind
of `transports.links.registry`, and one per option of a kind), or a recording to replay (a file,
or a split recording's folder)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from PySide6 import QtWidgets

from transports.links.registry import LINK_KINDS, links_from_fields

from groundstation.recording.replay import ReplayConfig
from groundstation.streams.live import LiveConfig
from groundstation.streams.simulated import SimulatedConfig


class SourceDialog(QtWidgets.QDialog):
    """`current`: the running source's SimulatedConfig, LiveConfig or ReplayConfig, if any: its choice
    is preselected with its fields filled, and what the dialog does not show (a simulated source's
    seed, motion and faults) is kept when that choice is accepted.

    `fields`: the live sensor's field of each kind of link and of each option (`fields["udp"]`,
    `fields["daemon"]`), also attributes of the dialog (`dialog.serial`)."""

    def __init__(self, parent=None, scene_names=(), current=None):
        super().__init__(parent)
        self.setWindowTitle("Choose the source")
        self.current = current
        self.simulated = QtWidgets.QRadioButton("Simulated sensor (stand-in on loopback UDP and a pty)")
        self.live = QtWidgets.QRadioButton("Live sensor")
        self.recording = QtWidgets.QRadioButton("Recording (replay a file or a split recording's folder)")
        self.choice = QtWidgets.QButtonGroup(self)
        for button in (self.simulated, self.live, self.recording):
            self.choice.addButton(button)
        self.simulated.setChecked(True)
        self.scene = QtWidgets.QComboBox()
        self.scene.addItems(list(scene_names))
        self.cameras = QtWidgets.QComboBox()
        self.cameras.addItems(["1", "2"])
        self.cameras.setToolTip("2: a second camera looking backward, its own CAN bus, the ARM's fused estimate")
        form = QtWidgets.QFormLayout()
        form.addRow(self.simulated)
        form.addRow("scene", self.scene)
        form.addRow("cameras", self.cameras)
        form.addRow(self.live)
        self.fields: dict[str, QtWidgets.QWidget] = {}
        default = LiveConfig().links
        for kind in LINK_KINDS.values():
            self._field(form, kind.name, kind.title, kind.help, kind.example, kind.suggestions())
            for option in kind.options:
                self._field(form, option.name, f"  {option.name}", option.help, f"{option.metavar} (with {kind.title})")
        for spec in default:
            self._set(spec.kind, spec.target)
        self.path = QtWidgets.QLineEdit()
        self.path.setPlaceholderText("an .mcap file, or the folder of a split recording (type or paste it)")
        self.path.textEdited.connect(lambda _text: self.recording.setChecked(True))
        self.browse = QtWidgets.QPushButton("Browse…")
        self.browse.clicked.connect(self._browse)
        path_row = QtWidgets.QHBoxLayout()
        path_row.addWidget(self.path, 1)
        path_row.addWidget(self.browse)
        self.error = QtWidgets.QLabel()
        self.error.setStyleSheet("color: #c0392b")
        self.error.setWordWrap(True)
        form.addRow(self.recording)
        form.addRow("file or folder", path_row)
        buttons = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.StandardButton.Ok
                                             | QtWidgets.QDialogButtonBox.StandardButton.Cancel)
        buttons.accepted.connect(self._accept)
        buttons.rejected.connect(self.reject)
        layout = QtWidgets.QVBoxLayout(self)
        layout.addLayout(form)
        layout.addWidget(self.error)
        layout.addWidget(buttons)
        self.config = None
        if current is not None:
            self._show(current)

    def _field(self, form, name: str, label: str, tip: str, placeholder: str, suggestions=()) -> None:
        if suggestions:                                       # e.g. the serial ports present
            widget = QtWidgets.QComboBox()
            widget.setEditable(True)
            widget.addItems([""] + list(suggestions))
            widget.lineEdit().setPlaceholderText(placeholder)
        else:
            widget = QtWidgets.QLineEdit()
            widget.setPlaceholderText(placeholder)
        widget.setToolTip(tip)
        form.addRow(label, widget)
        self.fields[name] = widget
        setattr(self, name, widget)

    def _text(self, name: str) -> str:
        widget = self.fields[name]
        return (widget.currentText() if isinstance(widget, QtWidgets.QComboBox) else widget.text()).strip()

    def _set(self, name: str, text: str) -> None:
        widget = self.fields[name]
        if isinstance(widget, QtWidgets.QComboBox):
            widget.setCurrentText(text)
        else:
            widget.setText(text)

    def _show(self, config) -> None:
        """Preselect the choice of `config` and fill its fields."""
        if isinstance(config, SimulatedConfig):
            self.simulated.setChecked(True)
            if self.scene.findText(config.scene) >= 0:
                self.scene.setCurrentText(config.scene)
            self.cameras.setCurrentText(str(config.cameras))
        elif isinstance(config, LiveConfig):
            self.live.setChecked(True)
            for name in self.fields:
                self._set(name, "")
            for spec in config.links:
                self._set(spec.kind, spec.target)
                for name, value in spec.options:
                    self._set(name, value)
        elif isinstance(config, ReplayConfig):
            self.recording.setChecked(True)
            path = config.path
            if not isinstance(path, (str, Path)):             # a split recording's parts: their folder
                folders = {Path(part).parent for part in path}
                path = folders.pop() if len(folders) == 1 else ""
            self.path.setText(str(path))

    def _browse(self) -> None:
        text = self.path.text().strip()
        folder = Path(text).expanduser().parent if text else Path.cwd()
        path, _ = QtWidgets.QFileDialog.getOpenFileName(self, "Open recording", str(folder), "MCAP (*.mcap)")
        if path:
            self.path.setText(path)
            self.recording.setChecked(True)

    def build_config(self):
        """The chosen configuration; ValueError with a sentence for a bad entry."""
        if self.simulated.isChecked():
            chosen = {"scene": self.scene.currentText() or "A", "cameras": int(self.cameras.currentText())}
            if isinstance(self.current, SimulatedConfig):
                return dataclasses.replace(self.current, **chosen)
            return SimulatedConfig(**chosen)
        if self.recording.isChecked():
            text = self.path.text().strip().strip("\"'")          # a pasted path may come quoted
            if not text:
                raise ValueError("give the recording's .mcap file or the folder of a split recording")
            path = Path(text).expanduser()
            if not path.exists():
                raise ValueError(f"{path}: no such file or folder")
            return ReplayConfig(str(path))
        links = links_from_fields({name: self._text(name) for name in self.fields})
        if not links:
            raise ValueError(f"give at least one of {', '.join(k.title for k in LINK_KINDS.values())}")
        return LiveConfig.of(*links)

    def _accept(self) -> None:
        try:
            self.config = self.build_config()
        except ValueError as exc:
            self.error.setText(str(exc))
            return
        self.accept()
