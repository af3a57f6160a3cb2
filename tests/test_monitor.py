"""The monitor window on the simulated sensor, offscreen: it starts, fills its views from the real
receive path, follows the axis, shows link loss and staleness, and takes a non-blank screenshot.
pytest-qt fails any test in which an exception reaches the event loop."""

import json

import numpy as np
import pytest
from PySide6 import QtCore

from groundstation.app import MonitorWindow
from groundstation.hub import DataHub
from groundstation.sources import SimulatedConfig, SimulatedSource
from sensor_core.simulator import AxisSteps
from transports.standin.faults import Faults


@pytest.fixture
def monitor(qtbot, tmp_path):
    made = []

    def make(config: SimulatedConfig):
        hub = DataHub()
        source = SimulatedSource(hub, config).start()
        settings = QtCore.QSettings(str(tmp_path / "monitor.ini"), QtCore.QSettings.Format.IniFormat)
        window = MonitorWindow(hub, source, settings)
        qtbot.addWidget(window)
        window.show()
        made.append((window, source))
        return window, source

    yield make
    for window, source in made:
        window.close()
        source.stop()


def test_window_fills_from_the_simulated_sensor_within_3_s(monitor, qtbot):
    window, _ = monitor(SimulatedConfig(scene="B"))
    qtbot.waitUntil(lambda: window.frames_shown > 0 and window.hub.cells.count > 100, timeout=3000)
    qtbot.waitUntil(lambda: np.isfinite(window.profile.marker_x), timeout=3000)
    assert window.camera.arrow_count > 0
    qtbot.waitUntil(lambda: window.redraws > 10, timeout=1000)     # and it keeps redrawing (60 Hz timer)


def test_zero_crossing_marker_follows_the_axis_when_it_steps(monitor, qtbot):
    window, _ = monitor(SimulatedConfig(scene="B", motion=AxisSteps((-45.0, 45.0), 1.5, 60.0)))
    centre = 5.5                                    # cell index of the forward direction
    def truth_axis():
        t = window.hub.truth.last(1)
        return float(t["axis"][0]) if t.size else None
    # the steps last 1.5 s of simulated time; the in-process simulator runs slower than real time
    # on a loaded machine, so the waits allow two whole cycles at half speed
    qtbot.waitUntil(lambda: truth_axis() == -45.0 and window.profile.marker_x < centre - 1.5, timeout=12000)
    qtbot.waitUntil(lambda: truth_axis() == 45.0 and window.profile.marker_x > centre + 1.5, timeout=12000)


def test_link_panel_shows_loss_and_staleness(monitor, qtbot):
    window, source = monitor(SimulatedConfig(scene="B", faults=Faults(udp_loss_percent=2.0, seed=1)))
    qtbot.waitUntil(lambda: window.links.row_state("udp") == "bad" and window.links.row_state("serial") == "ok",
                    timeout=4000)
    source.stop()                                   # the sensor goes quiet
    qtbot.waitUntil(lambda: window.links.row_state("serial") == "bad", timeout=3000)


def test_a_simulated_sensor_that_dies_is_reported_and_the_window_lives_on(monitor, qtbot):
    import os
    import signal
    window, source = monitor(SimulatedConfig(scene="B"))
    qtbot.waitUntil(lambda: window.links.row_state("serial") == "ok", timeout=4000)
    os.kill(source.standin._proc.pid, signal.SIGKILL)              # the sensor's process crashes
    qtbot.waitUntil(lambda: "ended (killed by signal 9)" in window.source_label.text(), timeout=3000)
    qtbot.waitUntil(lambda: window.links.row_state("serial") == "bad", timeout=4000)
    assert window.isVisible() and window.redraws > 0


def test_screenshot_is_not_blank(monitor, qtbot, tmp_path):
    window, _ = monitor(SimulatedConfig(scene="A"))
    qtbot.waitUntil(lambda: window.frames_shown > 2, timeout=3000)
    path = window.snapshot(tmp_path / "shot.png")
    assert path is not None and path.stat().st_size > 10_000
    image = window.grab().toImage()
    values = np.array([image.pixelColor(x, y).value() for x in range(0, image.width(), 17)
                       for y in range(0, image.height(), 17)])
    assert values.std() > 10 and len(set(values.tolist())) > 20


def test_layout_is_saved_and_restored(qtbot, tmp_path):
    settings = QtCore.QSettings(str(tmp_path / "layout.ini"), QtCore.QSettings.Format.IniFormat)
    hub = DataHub()
    w = MonitorWindow(hub, None, settings)
    qtbot.addWidget(w)
    w.show()
    w.links_dock.hide()
    w.close()
    w2 = MonitorWindow(hub, None, settings)
    qtbot.addWidget(w2)
    w2.show()
    assert not w2.links_dock.isVisible() and w2.profile_dock.isVisible()
    w2.close()


def test_source_can_be_switched_and_a_bad_one_is_refused(monitor, qtbot):
    from groundstation.source_dialog import SourceDialog
    from groundstation.sources import LiveConfig
    window, _ = monitor(SimulatedConfig(scene="B"))
    qtbot.waitUntil(lambda: window.hub.cells.count > 50, timeout=3000)
    dialog = SourceDialog(window, ["A", "B"])
    qtbot.addWidget(dialog)
    dialog.live.setChecked(True)
    dialog.udp.setText("127.0.0.1:notaport")
    with pytest.raises(ValueError, match="port"):
        dialog.build_config()
    old_hub = window.hub
    assert not window.switch_source(LiveConfig(udp=("203.0.113.1", 5005)))     # not an address of ours
    assert window.hub is old_hub
    assert window.switch_source(SimulatedConfig(scene="A"))
    qtbot.waitUntil(lambda: window.hub is not old_hub and window.hub.cells.count > 50, timeout=3000)
    window.source.stop()


def test_record_button_records_while_the_monitor_runs(monitor, qtbot, tmp_path):
    from groundstation.mcap_io import scan
    window, _ = monitor(SimulatedConfig(scene="B"))
    qtbot.waitUntil(lambda: window.hub.cells.count > 50, timeout=3000)
    window.set_recording(True, tmp_path / "gui.mcap")
    window.record_button.setChecked(True)
    qtbot.waitUntil(lambda: "MB" in window.record_label.text(), timeout=3000)
    qtbot.wait(1000)
    window.record_button.setChecked(False)
    assert window.recorder is None and "saved" in window.record_label.text()
    cells = [m for m in scan(tmp_path / "gui.mcap") if m.topic == "/serial/cells"]
    # every record from the first to the last one recorded, none lost (the in-process simulator's
    # rate depends on the machine: 140-350 records/s here, so no fixed count)
    seqs = [json.loads(m.data)["seq"] for m in cells]
    assert len(seqs) > 50 and seqs == list(range(seqs[0], seqs[0] + len(seqs))), seqs[:5]


def test_replay_in_the_monitor_plays_a_recording_with_the_timeline(qtbot, tmp_path):
    from groundstation.recorder import Recorder
    from groundstation.sources import ReplayConfig
    hub = DataHub()
    source = SimulatedSource(hub, SimulatedConfig(scene="B")).start()
    recorder = Recorder(tmp_path / "r.mcap", hub)
    qtbot.wait(2000)
    source.stop()
    assert recorder.stop() is None
    settings = QtCore.QSettings(str(tmp_path / "replay.ini"), QtCore.QSettings.Format.IniFormat)
    window = MonitorWindow(DataHub(), None, settings)
    qtbot.addWidget(window)
    window.show()
    assert window.switch_source(ReplayConfig(str(tmp_path / "r.mcap")))
    assert window.timeline is not None and window.timeline_dock.isVisible()
    window.source.speed = 2.0
    window.source.play()
    qtbot.waitUntil(lambda: window.frames_shown > 3 and np.isfinite(window.profile.marker_x), timeout=4000)
    window.source.pause()
    window.source.seek(0.5)
    qtbot.waitUntil(lambda: abs(window.source.position_s - 0.5) < 0.05, timeout=2000)
    window.close()
    window.source.stop()
