"""Source selection: the simulated sensor, the live sensor's UDP address, serial port and CAN, or a
recording to replay (a file, or a split recording's folder)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

from PySide6 import QtWidgets
from serial.tools import list_ports

from transports import icd
from transports.links.can_link import parse_can
from transports.links.udp import parse_host_port

from groundstation.recording.replay import ReplayConfig
from groundstation.streams.live import LIVE_BIND, LiveConfig
from groundstation.streams.simulated import SimulatedConfig


def present_serial_ports() -> list[str]:
    return sorted(p.device for p in list_ports.comports())


def _host_port(address: tuple[str, int] | None) -> str:
    return f"{address[0]}:{address[1]}" if address else ""


class SourceDialog(QtWidgets.QDialog):
    """`current`: the running source's SimulatedConfig, LiveConfig or ReplayConfig, if any: its choice
    is preselected with its fields filled, and what the dialog does not show (a simulated source's
    seed, motion and faults; a live one's MAVLink connection and allowed senders) is kept when that
    choice is accepted."""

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
        self.udp = QtWidgets.QLineEdit(f"{LIVE_BIND}:{icd.GS_PORT}")
        self.serial = QtWidgets.QComboBox()
        self.serial.setEditable(True)
        self.serial.addItems([""] + present_serial_ports())
        self.serial.setToolTip("a present port, or any pyserial URL (socket://host:port, loop://)")
        self.can = QtWidgets.QLineEdit()
        self.can.setPlaceholderText("e.g. socketcan:can0 (empty: no CAN)")
        self.daemon = QtWidgets.QLineEdit()
        self.daemon.setPlaceholderText(f"camera daemon HOST:{icd.DAEMON_PORT} to subscribe (empty: fixed target)")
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
        form = QtWidgets.QFormLayout()
        form.addRow(self.simulated)
        form.addRow("scene", self.scene)
        form.addRow("cameras", self.cameras)
        form.addRow(self.live)
        form.addRow("UDP bind", self.udp)
        form.addRow("serial", self.serial)
        form.addRow("CAN", self.can)
        form.addRow("daemon", self.daemon)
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

    def _show(self, config) -> None:
        """Preselect the choice of `config` and fill its fields."""
        if isinstance(config, SimulatedConfig):
            self.simulated.setChecked(True)
            if self.scene.findText(config.scene) >= 0:
                self.scene.setCurrentText(config.scene)
            self.cameras.setCurrentText(str(config.cameras))
        elif isinstance(config, LiveConfig):
            self.live.setChecked(True)
            self.udp.setText(_host_port(config.udp))
            self.serial.setCurrentText(config.serial or "")
            self.can.setText(":".join(config.can) if config.can else "")
            self.daemon.setText(_host_port(config.daemon))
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
        udp = self.udp.text().strip()
        serial = self.serial.currentText().strip()
        can = self.can.text().strip()
        daemon = self.daemon.text().strip()
        if not (udp or serial or can):
            raise ValueError("give at least one of UDP, serial or CAN")
        chosen = {"udp": parse_host_port(udp, default_host=LIVE_BIND, default_port=icd.GS_PORT) if udp else None,
                  "serial": serial or None, "can": parse_can(can) if can else None,
                  "daemon": parse_host_port(daemon, default_port=icd.DAEMON_PORT) if daemon else None}
        if isinstance(self.current, LiveConfig):
            return dataclasses.replace(self.current, **chosen)
        return LiveConfig(**chosen)

    def _accept(self) -> None:
        try:
            self.config = self.build_config()
        except ValueError as exc:
            self.error.setText(str(exc))
            return
        self.accept()
