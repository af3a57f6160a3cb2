"""Source selection: the simulated sensor, or the live sensor's UDP address, serial port and CAN."""

from __future__ import annotations

from PySide6 import QtWidgets
from serial.tools import list_ports

from transports import icd
from transports.links.can_link import parse_can
from transports.links.udp import parse_host_port

from groundstation.streams.live import LIVE_BIND, LiveConfig
from groundstation.streams.simulated import SimulatedConfig


def present_serial_ports() -> list[str]:
    return sorted(p.device for p in list_ports.comports())


class SourceDialog(QtWidgets.QDialog):
    def __init__(self, parent=None, scene_names=()):
        super().__init__(parent)
        self.setWindowTitle("Choose the source")
        self.simulated = QtWidgets.QRadioButton("Simulated sensor (stand-in on loopback UDP and a pty)")
        self.live = QtWidgets.QRadioButton("Live sensor")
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
        self.error = QtWidgets.QLabel()
        self.error.setStyleSheet("color: #c0392b")
        form = QtWidgets.QFormLayout()
        form.addRow(self.simulated)
        form.addRow("scene", self.scene)
        form.addRow("cameras", self.cameras)
        form.addRow(self.live)
        form.addRow("UDP bind", self.udp)
        form.addRow("serial", self.serial)
        form.addRow("CAN", self.can)
        form.addRow("daemon", self.daemon)
        buttons = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.StandardButton.Ok
                                             | QtWidgets.QDialogButtonBox.StandardButton.Cancel)
        buttons.accepted.connect(self._accept)
        buttons.rejected.connect(self.reject)
        layout = QtWidgets.QVBoxLayout(self)
        layout.addLayout(form)
        layout.addWidget(self.error)
        layout.addWidget(buttons)
        self.config = None

    def build_config(self):
        """The chosen configuration; ValueError with a sentence for a bad entry."""
        if self.simulated.isChecked():
            return SimulatedConfig(scene=self.scene.currentText() or "A", cameras=int(self.cameras.currentText()))
        udp = self.udp.text().strip()
        serial = self.serial.currentText().strip()
        can = self.can.text().strip()
        daemon = self.daemon.text().strip()
        if not (udp or serial or can):
            raise ValueError("give at least one of UDP, serial or CAN")
        return LiveConfig(udp=parse_host_port(udp, default_host=LIVE_BIND, default_port=icd.GS_PORT) if udp else None,
                          serial=serial or None, can=parse_can(can) if can else None,
                          daemon=parse_host_port(daemon, default_port=icd.DAEMON_PORT) if daemon else None)

    def _accept(self) -> None:
        try:
            self.config = self.build_config()
        except ValueError as exc:
            self.error.setText(str(exc))
            return
        self.accept()
