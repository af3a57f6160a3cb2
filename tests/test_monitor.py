"""The monitor window on the simulated sensor, offscreen: it starts, fills its views from the real
receive path, follows the axis, shows link loss, staleness and errors (amber), takes a non-blank
screenshot, obeys its keyboard shortcuts, sends stream settings the camera daemon applies, and
survives a recording that fails; fed with records of the real pipeline (live or replayed), it shows
the estimate the sensor sent and the other estimator, recomputed, side by side. pytest-qt fails any
test in which an exception reaches the event loop. Every wait is a qtbot.waitUntil with a generous deadline (the simulated sensor is a child
process that takes seconds to start on a busy machine), never a fixed sleep followed by a count."""

import errno
import json
import math
import os
import re
import statistics
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
from PySide6 import QtCore, QtGui, QtWidgets

from groundstation import topics
from groundstation.monitor.window import MonitorWindow
from groundstation.streams.station_arm import NOT_RECOMPUTED, VERIFY_EVERY
from groundstation.streams.hub import DataHub
from groundstation.streams.simulated import SimulatedConfig, SimulatedSource
from sensor_core.simulator import AxisSteps
import monitor_records
from monitor_records import AXIS, FRAMES, RATE
from monitor_records import cells_record as _cells
from monitor_records import no_v_over_d as _no_v_over_d
from monitor_records import paper_of as _paper_of
from monitor_records import reading as _reading
from support import DEADLINE_MS, colour_name
from transports import icd
from transports.codecs import ControlAck, Frame, ImageJpeg, ImageRaw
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
    qtbot.waitUntil(lambda: window.frames_shown > 0 and window.hub.count(topics.SERIAL_CELLS) > 100, timeout=DEADLINE_MS)
    qtbot.waitUntil(lambda: np.isfinite(window.profile.marker_x), timeout=DEADLINE_MS)
    qtbot.waitUntil(lambda: window.camera.arrow_count > 0, timeout=DEADLINE_MS)   # the first frame has no flow
    qtbot.waitUntil(lambda: window.redraws > 10, timeout=DEADLINE_MS)     # and it keeps redrawing (60 Hz timer)
    # one camera: one camera view without a title, the profile against cell index, no per-camera rows
    assert window.n_cameras == 1 and window.hub.cameras() == [0]
    assert window.camera_views[0].isVisible() and not window.camera_views[1].isVisible()
    assert not any(t.isVisible() for t in window.camera_titles)
    assert window.frames_shown_per_camera[1] == 0
    assert window.profile.cameras == 1 and not window.profile.curves[1].isVisible()
    assert window.profile.plot.getViewBox().viewRange()[0] == pytest.approx([0.5, 10.5])
    qtbot.waitUntil(lambda: window.links.rowCount() >= 3, timeout=DEADLINE_MS)
    names = [window.links.item(r, 0).text() for r in range(window.links.rowCount())]
    assert "serial" in names and not any(" cam" in n for n in names)
    # the dial and the strips name the estimator the sensor sent, and show the other one recomputed
    qtbot.waitUntil(lambda: re.match(r"(paper|gradient) \(sensor\)  axis ", window.dial.text) is not None, timeout=DEADLINE_MS)
    sent = window.dial.text.split(" ")[0]
    other = "gradient" if sent == "paper" else "paper"
    assert window.strips.estimate_name == f"{sent} (sensor)" and window.dial.other_text.startswith(f"{other} (recomputed)")
    # the stand-in's ARM sends the gradient estimate and the ten sums (ICD v2), all recomputed here
    assert window.stats()["estimators"] == {"sent": "gradient", "sums": True, "station_errors": 0}


def _wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0


def test_two_cameras_fill_both_views_and_profiles_and_the_dial_shows_the_fused_axis(monitor, qtbot):
    from sensor_core.simulator import ConstantRotation
    axis = -30.0
    window, _ = monitor(SimulatedConfig(scene="B", cameras=2, motion=ConstantRotation(axis, 60.0)))
    # both camera views fill with their own camera's frames (images and flow arrows), side by side;
    # the first frame has no flow yet (no frame before it), and under load the stand-in's daemon can
    # send that one several times over (issue 29), so the arrows are waited for, not counted on
    qtbot.waitUntil(lambda: window.n_cameras == 2 and min(window.frames_shown_per_camera) > 3
                    and all(view.arrow_count > 0 for view in window.camera_views), timeout=DEADLINE_MS)
    for i, view in enumerate(window.camera_views):
        assert view.isVisible() and window.camera_titles[i].isVisible(), i
        assert view.image_item.image is not None and view.image_item.image.std() > 10, i
    # ... each its own camera's: a view's image matches that camera's newest frame (a frame or two
    # later the scene has turned a little) far better than the other camera's, which looks the other way
    def corr(a, b):
        return float(np.corrcoef(a.ravel().astype(np.float64), b.ravel().astype(np.float64))[0, 1])

    def each_view_shows_its_camera():
        newest = [window.hub.newest(topics.camera_topic(i, "image")).image.pixels for i in (0, 1)]
        shown = [view.image_item.image for view in window.camera_views]
        return all(corr(shown[i], newest[i]) > corr(shown[i], newest[1 - i]) + 0.3 for i in (0, 1))

    qtbot.waitUntil(each_view_shows_its_camera, timeout=DEADLINE_MS)
    # both profiles on one axis of body azimuth: camera 0's crossing at the axis, camera 1's at the
    # axis + 180 deg (it looks backward), i.e. on the other half of the plot
    profile = window.profile
    assert profile.cameras == 2 and all(c.isVisible() for c in profile.curves)
    x0, _ = profile.curves[0].getData()
    x1, _ = profile.curves[1].getData()
    assert x0.max() < 90.0 < x1.min() and x1.max() < 272.5

    def crossings_near_the_axis():
        c0, c1 = profile.crossing_body_deg(0), profile.crossing_body_deg(1)
        return abs(_wrap180(c0 - axis)) < 10.0 and abs(_wrap180(c1 - (axis + 180.0))) < 10.0

    qtbot.waitUntil(crossings_near_the_axis, timeout=DEADLINE_MS)
    assert all(m.isVisible() for m in profile.markers) and 90.0 < profile.marker_xs[1] < 272.5
    # ... with the opposite slope: for a positive rate camera 0's profile rises, camera 1's falls
    # (the same crossing azimuth in each camera's frame, so only the slope tells their data apart)
    (x0, y0), (x1, y1) = profile.curves[0].getData(), profile.curves[1].getData()
    assert np.corrcoef(x0, y0)[0, 1] > 0.5 and np.corrcoef(x1, y1)[0, 1] < -0.5
    # the dial and the strips show the ARM's fused estimate: the dial's axis is one of the fused
    # estimates to which both cameras contributed, not camera 0's own
    def dial_on_a_fused_estimate():
        fused = window.hub.history(topics.SERIAL_ESTIMATE, 2.0)
        cells0 = window.hub.history(topics.SERIAL_CELLS, 2.0, key=0)
        shown = np.float32(window.dial.axis_deg)
        both = fused[(fused["axis"] == shown) & (fused["cameras"] == 0b11)]
        return (re.match(r"fused (paper|gradient) \(sensor\)  axis ", window.dial.text) is not None and both.size > 0
                and not np.isin(both["seq"], cells0["seq"][cells0["axis"] == shown]).any())

    qtbot.waitUntil(dial_on_a_fused_estimate, timeout=DEADLINE_MS)
    assert abs(window.dial.axis_deg - axis) < 5.0
    assert [a is not None for a, _ in window.dial.camera_axes] == [True, True]     # each camera's own axis too
    assert window.strips.estimate_name == window.dial.text.split("  axis")[0] and window.strips.points > 0
    assert window.dial.other_text.startswith("fused ") and window.strips.other_points > 0
    # a link row per camera for the serial, UDP and CAN links, each with that camera's share
    def camera_rows_ok():
        rows = {r.name: r for r in window.link_rows()}
        return all(window.links.row_state(f"{link} cam{i}") == "ok" and rows[f"{link} cam{i}"].messages_per_s > 10
                   for link in ("serial", "udp", "can") for i in (0, 1))

    qtbot.waitUntil(camera_rows_ok, timeout=DEADLINE_MS)        # a second of data: the rates are over the last second
    rows = {r.name: r for r in window.link_rows()}
    for i in (0, 1):
        assert math.isnan(rows[f"udp cam{i}"].loss_percent) and rows[f"serial cam{i}"].loss_percent < 1.0
    assert rows["serial"].messages_per_s > rows["serial cam0"].messages_per_s + rows["serial cam1"].messages_per_s
    stats = window.stats()
    assert stats["cameras"] == 2 and set(stats["camera_rows"]) >= {"serial cam0", "serial cam1"}


def test_zero_crossing_marker_follows_the_axis_when_it_steps(monitor, qtbot):
    window, _ = monitor(SimulatedConfig(scene="B", motion=AxisSteps((-45.0, 45.0), 1.5, 60.0)))
    centre = 5.5                                    # cell index of the forward direction
    def truth_axis():
        t = window.hub.newest(topics.SIM_TRUTH)
        return t.axis_deg if t is not None else None
    # the steps last 1.5 s of simulated time; the simulated sensor (a child process) can fall
    # behind real time on a loaded machine, so the waits allow two whole cycles at half speed
    qtbot.waitUntil(lambda: truth_axis() == -45.0 and window.profile.marker_x < centre - 1.5, timeout=DEADLINE_MS)
    qtbot.waitUntil(lambda: truth_axis() == 45.0 and window.profile.marker_x > centre + 1.5, timeout=DEADLINE_MS)


def _udp_row(window) -> dict:
    panel = window.links
    row = next(r for r in range(panel.rowCount()) if panel.item(r, 0).text() == "udp")
    return {panel.COLUMNS[c]: panel.item(row, c).text() for c in range(panel.columnCount())}


def test_link_panel_shows_repaired_loss_and_staleness(monitor, qtbot):
    window, source = monitor(SimulatedConfig(scene="B", faults=Faults(udp_loss_percent=2.0, seed=1)))
    # 2 % of the datagrams lost: the error correction rebuilds them, the row turns amber, no frame is lost
    qtbot.waitUntil(lambda: window.links.row_state("udp") == "warn" and window.links.row_state("serial") == "ok",
                    timeout=DEADLINE_MS)
    row = _udp_row(window)
    assert int(row["rebuilt"]) > 0 and 15 <= float(row["FEC %"]) <= 25 and row["loss %"] == "0.00"
    source.stop()                                   # the sensor goes quiet
    qtbot.waitUntil(lambda: window.links.row_state("serial") == "bad", timeout=DEADLINE_MS)


def test_a_simulated_sensor_that_dies_is_reported_and_the_window_lives_on(monitor, qtbot):
    import os
    import signal
    window, source = monitor(SimulatedConfig(scene="B"))
    qtbot.waitUntil(lambda: window.links.row_state("serial") == "ok", timeout=DEADLINE_MS)
    os.kill(source.standin._proc.pid, signal.SIGKILL)              # the sensor's process crashes
    qtbot.waitUntil(lambda: "ended (killed by signal 9)" in window.source_label.text(), timeout=DEADLINE_MS)
    qtbot.waitUntil(lambda: window.links.row_state("serial") == "bad", timeout=DEADLINE_MS)
    assert window.isVisible() and window.redraws > 0


def test_screenshot_is_not_blank(monitor, qtbot, tmp_path):
    window, _ = monitor(SimulatedConfig(scene="A"))
    qtbot.waitUntil(lambda: window.frames_shown > 2, timeout=DEADLINE_MS)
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
    from groundstation.monitor.source_dialog import SourceDialog
    from groundstation.streams.live import LiveConfig
    window, _ = monitor(SimulatedConfig(scene="B", cameras=2))
    qtbot.waitUntil(lambda: window.hub.count(topics.SERIAL_CELLS) > 50 and window.n_cameras == 2, timeout=DEADLINE_MS)
    dialog = SourceDialog(window, ["A", "B"])
    qtbot.addWidget(dialog)
    dialog.cameras.setCurrentText("2")
    assert dialog.build_config().cameras == 2                                  # the simulated sensor, two cameras
    dialog.live.setChecked(True)
    dialog.udp.setText("127.0.0.1:notaport")
    with pytest.raises(ValueError, match="port"):
        dialog.build_config()
    old_hub = window.hub
    assert not window.switch_source(LiveConfig.of("udp:203.0.113.1:5005"))     # not an address of ours
    assert window.hub is old_hub and window.n_cameras == 2
    old_source = window.source
    # scene B again (another seed), one camera: building scene A's panorama takes seconds longer,
    # which only slows this test down; what matters is that a new source feeds a new hub, and
    # that the window goes back to one camera's layout
    assert window.switch_source(SimulatedConfig(scene="B", seed=1))
    assert window.source is not old_source and not old_source.standin.alive
    assert window.n_cameras == 1 and not window.camera_views[1].isVisible()
    qtbot.waitUntil(lambda: window.hub is not old_hub and window.hub.count(topics.SERIAL_CELLS) > 50
                    and window.frames_shown_per_camera[0] > 0, timeout=DEADLINE_MS)
    qtbot.waitUntil(lambda: window.links.rowCount() >= 3, timeout=DEADLINE_MS)
    assert window.n_cameras == 1 and window.profile.cameras == 1 and not window.camera_titles[0].isVisible()
    assert not any(" cam" in window.links.item(r, 0).text() for r in range(window.links.rowCount()))
    window.source.stop()


def test_record_button_records_while_the_monitor_runs(monitor, qtbot, tmp_path):
    from groundstation.recording.mcap_io import scan
    window, _ = monitor(SimulatedConfig(scene="B"))
    qtbot.waitUntil(lambda: window.hub.count(topics.SERIAL_CELLS) > 50, timeout=DEADLINE_MS)
    window.set_recording(True, tmp_path / "gui.mcap")
    window.record_button.setChecked(True)
    qtbot.waitUntil(lambda: "MB" in window.record_label.text(), timeout=DEADLINE_MS)
    qtbot.waitUntil(lambda: window.recorder.records > 200, timeout=DEADLINE_MS)    # not a fixed wait, then a count
    window.record_button.setChecked(False)
    assert window.recorder is None and "saved" in window.record_label.text()
    cells = [m for m in scan(tmp_path / "gui.mcap") if m.topic == "/serial/cells"]
    # every record from the first to the last one recorded, none lost (the simulated sensor's rate
    # depends on how busy the machine is, so no fixed count)
    seqs = [json.loads(m.data)["seq"] for m in cells]
    assert len(seqs) > 50 and seqs == list(range(seqs[0], seqs[0] + len(seqs))), seqs[:5]


def test_replay_in_the_monitor_plays_a_recording_with_the_timeline(qtbot, tmp_path):
    from groundstation.recording.recorder import Recorder
    from groundstation.recording.replay import ReplayConfig
    hub = DataHub()
    source = SimulatedSource(hub, SimulatedConfig(scene="B")).start()
    recorder = Recorder(tmp_path / "r.mcap", hub)
    # about two seconds of data, however long the simulated sensor takes to start on a busy machine
    # (a fixed 2 s wait recorded too little under load, and at 2x a short recording can end before a
    # starved GUI thread has redrawn 4 times)
    qtbot.waitUntil(lambda: recorder.frames >= 60 and recorder.records >= 700, timeout=30000)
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
    qtbot.waitUntil(lambda: window.frames_shown > 3 and np.isfinite(window.profile.marker_x), timeout=DEADLINE_MS)
    window.source.pause()
    window.source.seek(0.5)
    qtbot.waitUntil(lambda: abs(window.source.position_s - 0.5) < 0.05, timeout=DEADLINE_MS)
    window.close()
    window.source.stop()


# --- both estimators, from records of the real pipeline ---------------------------------------------
@pytest.fixture(scope="module")
def pipeline_run():
    """150 frames of the real pipeline on two cameras (`monitor_records`)."""
    return monitor_records.pipeline_run()


def _fed_window(qtbot, tmp_path, messages):
    """A monitor on a hub into which `messages` [(t_rx, message)] were published, redrawn once."""
    now = [0.0]
    hub = DataHub(clock=lambda: now[0])
    settings = QtCore.QSettings(str(tmp_path / "fed.ini"), QtCore.QSettings.Format.IniFormat)
    window = MonitorWindow(hub, None, settings, restore_layout=False)
    qtbot.addWidget(window)
    window.show()
    for t_rx, message in messages:
        now[0] = t_rx
        hub.publish(topics.topic_of(message), message, t_rx)
    window.redraw()
    return window


def _violet_pixels(widget) -> int:
    image = widget.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
    w, h, bpl = image.width(), image.height(), image.bytesPerLine()
    pixels = np.frombuffer(image.constBits(), np.uint8, count=h * bpl).reshape(h, bpl)[:, :3 * w].reshape(h, w, 3)
    return int((np.abs(pixels.astype(int) - np.array([190, 140, 255])).sum(axis=2) < 60).sum())


@pytest.mark.parametrize("carries", ["gradient", "paper"])
def test_the_dial_and_the_strips_show_the_sensors_estimate_and_the_other_one_recomputed(qtbot, tmp_path,
                                                                                      pipeline_run, carries):
    _, steps = pipeline_run
    records = [_cells(k, 0, results[0], carries) for k, results in enumerate(steps)]
    window = _fed_window(qtbot, tmp_path, [(k / 350, r) for k, r in enumerate(records)])
    last, result = records[-1], steps[-1][0]
    paper = _paper_of(last)
    assert paper == result.paper                       # the record's dendrites give the pipeline's own estimate
    # the station's low-pass saw every frame the pipeline did; the translation sums do not travel on
    # serial, so its recomputation has no v/D
    gradient = _no_v_over_d(result.gradient)
    other = "paper" if carries == "gradient" else "gradient"
    shown = {"gradient": gradient, "paper": paper}
    # the big line: the estimate the record carries, named; under it the other, recomputed
    assert window.dial.text == f"{carries} (sensor)  axis {_reading(last.axis_deg, last.rate_dps)}"
    assert window.dial.other_text == f"{other} (recomputed) {_reading(shown[other].axis_deg, shown[other].rate_dps)}"
    # the gradient estimate is right within 10 % (rate) and a few degrees (axis); the paper's reads
    # differently (2-3 times too fast on this artificial scene): the two are not mixed up
    assert abs(gradient.rate_dps - RATE) < 0.1 * RATE and abs(gradient.axis_deg - AXIS) < 3.0
    assert abs(paper.rate_dps - RATE) > 0.5 * RATE
    station = window.hub.newest(topics.STATION_CELLS, key=0)
    assert station.primary == carries and station.estimate(other) == shown[other]
    # the record's own estimator is recomputed on every 16th frame (to tell which it is) and then it
    # is the pipeline's own too; in between it is not recomputed
    assert station.seq % VERIFY_EVERY and station.estimate(carries) is NOT_RECOMPUTED
    rows = window.hub.history(topics.STATION_CELLS, math.inf, key=0)
    verified = rows["seq"] % VERIFY_EVERY == 0
    own = np.array([getattr(steps[k][0], carries).rate_dps for k in rows["seq"][verified]], np.float32)
    assert verified.sum() == 10 and np.array_equal(rows[f"{carries}_rate"][verified], own, equal_nan=True)
    assert np.isnan(rows[f"{carries}_rate"][~verified][5:]).all()          # (the first frames, until the vote)
    # the strips: the sensor's curves and the other estimator's, each named in the legends
    strips = window.strips
    assert strips.estimate_name == f"{carries} (sensor)" and strips.other_name == f"{other} (recomputed)"
    assert strips.legend_text(strips.other_rate_curve) == f"{other} (recomputed)"
    assert strips.points == strips.other_points == FRAMES
    assert strips.other_rate_curve.getData()[1][-1] == np.float32(shown[other].rate_dps)
    assert strips.rate_curve.getData()[1][-1] == np.float32(last.rate_dps)
    assert _violet_pixels(window.dial) > 40 and _violet_pixels(window.strips) > 40
    assert window.hub.arm.errors == 0


def test_the_sensors_curve_goes_on_when_the_stations_recomputation_raises(qtbot, tmp_path, pipeline_run, monkeypatch):
    """Issue 28: the strips redrew only when the station made a new row, so a recomputation that
    raised froze the sensor's own curve (the model's tests check the same without Qt)."""
    from groundstation.streams.station_arm import StationArm
    _, steps = pipeline_run
    records = [_cells(k, 0, results[0], "gradient") for k, results in enumerate(steps)]
    window = _fed_window(qtbot, tmp_path, [(k / 350, r) for k, r in enumerate(records[:80])])
    assert window.strips.points == 80 and window.strips.other_points == 80

    def feed(self, topic, message):
        raise RuntimeError("a bug in the station's recomputation")

    monkeypatch.setattr(StationArm, "feed", feed)
    window.hub.clock = lambda: (FRAMES - 1) / 350                # the charts end at the newest record
    for k in range(80, FRAMES):
        window.hub.publish(topics.SERIAL_CELLS, records[k], k / 350)
    window.redraw()
    assert window.hub.arm.errors == FRAMES - 80
    last = records[-1]
    assert window.strips.points == FRAMES and window.strips.rate_curve.getData()[1][-1] == np.float32(last.rate_dps)
    assert window.dial.text == f"gradient (sensor)  axis {_reading(last.axis_deg, last.rate_dps)}"
    assert window.strips.other_points == 80                     # the station's rows end where it failed
    assert window.dial.other_text == "paper (recomputed): not recomputed"     # 70 frames behind: not now
    window.close()


def test_a_replay_of_such_records_shows_both_and_a_seek_starts_the_gradient_low_pass_afresh(qtbot, tmp_path,
                                                                                          pipeline_run):
    from groundstation.recording.recorder import Recorder
    from groundstation.recording.replay import ReplayConfig
    _, steps = pipeline_run
    records = [_cells(k, 0, results[0], "gradient") for k, results in enumerate(steps)]
    recorder = Recorder(tmp_path / "both.mcap", None)
    for k, r in enumerate(records):
        recorder.offer(topics.SERIAL_CELLS, r, 100.0 + k / 350)
        recorder.offer(topics.SIM_TRUTH, topics.TruthSample(k, AXIS, RATE), 100.0 + k / 350)
    assert recorder.stop() is None
    settings = QtCore.QSettings(str(tmp_path / "replay.ini"), QtCore.QSettings.Format.IniFormat)
    window = MonitorWindow(DataHub(), None, settings, restore_layout=False)
    qtbot.addWidget(window)
    window.show()
    old_arm = window.hub.arm
    assert window.switch_source(ReplayConfig(str(tmp_path / "both.mcap")))
    assert window.hub.arm is not old_arm                                         # a new source: new estimators
    source = window.source
    source.seek(source.recording.duration_s)                                     # the end: every record delivered
    window.redraw()
    paper, gradient = _paper_of(records[-1]), steps[-1][0].gradient
    assert window.dial.text == f"gradient (sensor)  axis {_reading(gradient.axis_deg, gradient.rate_dps)}"
    assert window.dial.other_text == f"paper (recomputed) {_reading(paper.axis_deg, paper.rate_dps)}"
    assert abs(window.dial.rate_dps - RATE) < 0.1 * RATE
    assert window.strips.other_points == FRAMES
    # a seek back: the history is rebuilt with new estimators, which saw the frames from the first on,
    # so the gradient estimate at the position is the pipeline's at that frame, and a step goes on from it
    arm = window.hub.arm
    source.seek(96.5 / 350)                     # between frames 96 and 97 (96: a frame that verifies the gradient)
    assert window.hub.arm is not arm
    station = window.hub.newest(topics.STATION_CELLS, key=0)
    assert station.seq == 96 and station.gradient == _no_v_over_d(steps[96][0].gradient) and station.paper == steps[96][0].paper
    source.step(16)
    station = window.hub.newest(topics.STATION_CELLS, key=0)
    assert station.seq == 112 and station.gradient == _no_v_over_d(steps[112][0].gradient) and station.paper == steps[112][0].paper
    window.redraw()
    g = steps[112][0].gradient
    assert window.dial.text == f"gradient (sensor)  axis {_reading(g.axis_deg, g.rate_dps)}"
    source.stop()
    window.close()


# --- helpers for the tests below -------------------------------------------------------------------
def _focus(qtbot, window) -> None:
    """Make the window the active one with the camera view focused (what a user has after a click
    on the image), so that its shortcuts receive the keys; offscreen this works without a WM."""
    window.activateWindow()
    window.camera.setFocus()
    qtbot.waitUntil(lambda: window.isActiveWindow() and QtWidgets.QApplication.focusWidget() is window.camera,
                    timeout=DEADLINE_MS)


def _row_colour(panel, name: str) -> str:
    """The rendered background of the link's row: the most common colour in its first cell."""
    names = [panel.item(r, 0).text() for r in range(panel.rowCount())]
    if name not in names:
        return "absent"
    rect = panel.visualItemRect(panel.item(names.index(name), 0)).adjusted(1, 1, -1, -1)
    image = panel.viewport().grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
    w, h, bpl = image.width(), image.height(), image.bytesPerLine()
    pixels = np.frombuffer(image.constBits(), np.uint8, count=h * bpl).reshape(h, bpl)[:, :3 * w].reshape(h, w, 3)
    block = pixels[rect.top():rect.bottom() + 1, rect.left():rect.right() + 1].reshape(-1, 3)
    if not len(block):
        return "hidden"
    values, counts = np.unique(block, axis=0, return_counts=True)
    return colour_name(values[counts.argmax()])


def _panel_row(panel, name: str) -> dict:
    names = [panel.item(r, 0).text() for r in range(panel.rowCount())]
    r = names.index(name)
    return {panel.COLUMNS[c]: panel.item(r, c).text() for c in range(panel.columnCount())}


# --- amber in the live monitor ---------------------------------------------------------------------
def test_serial_noise_turns_the_serial_row_amber_without_loss_over_1_percent(monitor, qtbot):
    # serial_noise_percent replaces that share of the serial bytes by random ones. A CELLS record is
    # about 110 bytes on the wire, so 0.003 % of the bytes hits about 0.33 % of the records (about one
    # a second at 350 records/s): each one fails its CRC and shows up as a sequence gap, i.e. about
    # 0.3 % loss (under the 1 % red limit) while the CRC/malformed counters keep growing (amber for
    # 2 s after each growth).
    window, _ = monitor(SimulatedConfig(scene="B", faults=Faults(serial_noise_percent=0.003, seed=3)))
    panel = window.links

    def amber_and_not_lossy():
        if panel.row_state("serial") != "warn" or _row_colour(panel, "serial") != "amber":
            return False
        row = _panel_row(panel, "serial")
        return float(row["loss %"]) <= 1.0 and int(row["CRC err"]) + int(row["malformed"]) > 0

    qtbot.waitUntil(amber_and_not_lossy, timeout=DEADLINE_MS)
    row = _panel_row(panel, "serial")
    assert row["state"] == "open" and int(row["msg/s"]) > 50
    assert _panel_row(panel, "udp")["CRC err"] == "0"              # the noise is on the serial link only


# --- keyboard shortcuts ------------------------------------------------------------------------------
def test_keyboard_shortcuts(monitor, qtbot, tmp_path, monkeypatch):
    from groundstation.recording.mcap_io import scan
    monkeypatch.chdir(tmp_path)                                    # Ctrl+S and Ctrl+R write into the cwd
    window, _ = monitor(SimulatedConfig(scene="B"))
    hub = window.hub
    qtbot.waitUntil(lambda: window.frames_shown > 2 and hub.count(topics.SERIAL_CELLS) > 100
                    and window.profile.curve.getData()[1] is not None, timeout=DEADLINE_MS)
    _focus(qtbot, window)
    Ctrl = QtCore.Qt.KeyboardModifier.ControlModifier
    K = QtCore.Qt.Key

    # Space: the views freeze while data keeps arriving in the hub ...
    qtbot.keyClick(window, K.Key_Space)
    assert window.paused and window.pause_button.isChecked()
    shown = window.frames_shown
    image = window.camera.image_item.image.copy()
    profile = window.profile.curve.getData()[1].copy()
    dial = window.dial.text
    image_topic = topics.camera_topic(0, "image")
    cells, frames, redraws = hub.count(topics.SERIAL_CELLS), hub.count(image_topic), window.redraws
    qtbot.waitUntil(lambda: hub.count(topics.SERIAL_CELLS) > cells + 350 and hub.count(image_topic) > frames + 10
                    and window.redraws > redraws + 30, timeout=DEADLINE_MS)
    assert window.frames_shown == shown
    assert np.array_equal(window.camera.image_item.image, image)
    assert np.array_equal(window.profile.curve.getData()[1], profile)
    assert window.dial.text == dial
    # ... and Space again lets them move on
    qtbot.keyClick(window, K.Key_Space)
    assert not window.paused and not window.pause_button.isChecked()
    qtbot.waitUntil(lambda: window.frames_shown > shown
                    and not np.array_equal(window.camera.image_item.image, image)
                    and not np.array_equal(window.profile.curve.getData()[1], profile), timeout=DEADLINE_MS)

    # Ctrl+S: a PNG of the window in the current directory
    qtbot.keyClick(window, K.Key_S, Ctrl)
    shots = list(tmp_path.glob("groundstation-*.png"))
    assert len(shots) == 1, shots
    assert shots[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shots[0].stat().st_size > 10_000
    png = QtGui.QImage(str(shots[0]))
    assert (png.width(), png.height()) == (window.width(), window.height())
    assert window.statusBar().currentMessage() == f"saved {Path.cwd() / shots[0].name}"

    # F, C, D, R toggle the fields overlay, colour by magnitude (on from the start), dendrites and the
    # raw detectors, and back
    assert window.colour.isChecked() and window.camera.colour_by_magnitude and window.camera.mode == "field"
    for key in (K.Key_F, K.Key_C, K.Key_D, K.Key_R):
        qtbot.keyClick(window, key)
    assert window.fields.isChecked() and window.camera.show_fields and window.camera._field_lines.isVisible()
    assert not window.colour.isChecked() and not window.camera.colour_by_magnitude
    assert window.dendrites.isChecked() and window.profile.mode == "dendrites"
    assert window.profile.plot.getAxis("left").labelText == "VS dendrites (full scale)"
    assert window.raw_detectors.isChecked() and window.camera.mode == "detectors" and window.arrow_stride.isEnabled()
    for key in (K.Key_F, K.Key_C, K.Key_D, K.Key_R):
        qtbot.keyClick(window, key)
    assert not window.camera.show_fields and not window.camera._field_lines.isVisible()
    assert window.camera.colour_by_magnitude and window.profile.mode == "axon" and window.camera.mode == "field"

    # Ctrl+R starts a recording in the current directory, Ctrl+R again stops it
    qtbot.keyClick(window, K.Key_R, Ctrl)
    assert window.recorder is not None and window.record_button.isChecked()
    path = window.recorder.path
    assert path.parent == Path.cwd() and path.suffix == ".mcap"
    qtbot.waitUntil(lambda: window.recorder.records > 50 and "MB" in window.record_label.text(), timeout=DEADLINE_MS)
    qtbot.keyClick(window, K.Key_R, Ctrl)
    assert window.recorder is None and not window.record_button.isChecked()
    assert window.record_label.text() == f"saved {path.name}"
    assert len([m for m in scan(path) if m.topic == "/serial/cells"]) > 50

    # Ctrl+Q closes the window (and with it the redraw timer)
    qtbot.keyClick(window, K.Key_Q, Ctrl)
    assert not window.isVisible() and not window.timer.isActive()


# --- stream settings -----------------------------------------------------------------------------------
def test_stream_settings_from_the_controls_reach_the_camera_daemon(monitor, qtbot):
    window, _ = monitor(SimulatedConfig(scene="B"))               # starts raw images, flow stride 4, 30 frames/s
    seen: list = []                                                # the frames and acks the UDP links deliver, as received
    udp_topics = {topics.camera_topic(0, "image"), topics.CONTROL_ACK}

    def tap(topic, message, t_rx):
        if topic in udp_topics:
            seen.append((t_rx, message))

    window.hub.add_sink(tap)
    qtbot.waitUntil(lambda: any(isinstance(m, Frame) for _, m in list(seen)), timeout=DEADLINE_MS)
    first = next(m for _, m in list(seen) if isinstance(m, Frame))
    assert isinstance(first.image, ImageRaw) and first.flow.stride == 4
    # the controls show what the daemon reports it streams (its answers to the subscription)
    window.stream_fps.blockSignals(True)
    window.stream_fps.setValue(12.0)                               # as if the window had guessed wrong
    window.stream_fps.blockSignals(False)
    qtbot.waitUntil(lambda: window.camera_settings.text().startswith("camera streams 30 frames/s raw, stride 4"),
                    timeout=DEADLINE_MS)
    qtbot.waitUntil(lambda: window.stream_fps.value() == 30.0, timeout=DEADLINE_MS)

    window.stream_fps.setValue(4.0)
    window.image_mode.setCurrentText("jpeg")
    window.flow_stride.setValue(8)
    window.fec.setValue(35)
    send = [b for b in window.controls.findChildren(QtWidgets.QPushButton) if b.text() == "Send to camera"]
    assert len(send) == 1
    qtbot.waitUntil(lambda: window.source.control.last_ack is not None, timeout=DEADLINE_MS)   # a v2 daemon: "fec" known
    start = len(seen)
    qtbot.mouseClick(send[0], QtCore.Qt.MouseButton.LeftButton)
    wanted = {"stream_fps": 4.0, "image": "jpeg", "flow_stride": 8, "fec": 35}

    def acked():                                                   # the daemon's answer to the set command
        return any(isinstance(m, ControlAck) and m.cmd == icd.CMD_SET and m.ok
                   and {k: m.settings.get(k) for k in wanted} == wanted for _, m in seen[start:])

    qtbot.waitUntil(acked, timeout=DEADLINE_MS)

    def jpeg_frames():
        return [(t, m) for t, m in seen[start:] if isinstance(m, Frame) and isinstance(m.image, ImageJpeg)]

    qtbot.waitUntil(lambda: len(jpeg_frames()) >= 7, timeout=DEADLINE_MS)
    frames = jpeg_frames()
    for _, f in frames:                                            # JPEG images, flow every 8th pixel
        assert f.flow.stride == 8 and f.flow.values.shape == (2, 30, 30)
    image = cv2.imdecode(np.frombuffer(frames[-1][1].image.data, np.uint8), cv2.IMREAD_GRAYSCALE)
    assert image is not None and image.shape == (240, 240)
    # 4 frames/s: the frames arrive about 0.25 s apart (at the previous 30 frames/s, 0.033 s). The
    # median gap is robust to a few frames bunched by a busy machine.
    assert statistics.median(np.diff([t for t, _ in frames])) > 0.125
    # the daemon's own once-a-second status says so too, and the window shows the JPEG frames
    def daemon_status():
        return window.hub.newest(topics.DAEMON_STATUS)

    qtbot.waitUntil(lambda: daemon_status() is not None and daemon_status().fields.get("stream_fps") == 4.0
                    and daemon_status().fields.get("image") == "jpeg", timeout=DEADLINE_MS)
    shown = window.frames_shown
    qtbot.waitUntil(lambda: window.frames_shown > shown + 1, timeout=DEADLINE_MS)
    assert window.camera.image_item.image.shape == (240, 240)
    window.hub.remove_sink(tap)


# --- a recorder failing inside the GUI ----------------------------------------------------------------
class _Disk:
    """A file that fills up like a disk after `fail_after` bytes (ENOSPC), or writes slowly (every
    write call takes `delay_s`) while the event `slow` is set."""

    def __init__(self, path, mode, fail_after=None, slow=None, delay_s=0.0):
        self._f = open(path, mode)
        self.fail_after, self.slow, self.delay_s = fail_after, slow, delay_s
        self.written = 0

    def write(self, data) -> int:
        if self.slow is not None and self.slow.is_set():
            time.sleep(self.delay_s)
        if self.fail_after is not None and self.written + len(data) > self.fail_after:
            room = self.fail_after - self.written
            self._f.write(bytes(data[:room]))
            self.written += room
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.written += len(data)
        return self._f.write(data)

    def tell(self) -> int:
        return self._f.tell()

    def flush(self) -> None:
        self._f.flush()

    def fileno(self) -> int:
        return self._f.fileno()

    def close(self) -> None:
        self._f.close()


def test_a_disk_full_from_the_first_byte_refuses_the_recording_with_a_message(qtbot, tmp_path, monkeypatch):
    import groundstation.recording.recorder as recorder_module
    real_recorder = recorder_module.Recorder

    class FullDiskRecorder(real_recorder):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, opener=lambda path, mode: _Disk(path, mode, fail_after=0), **kwargs)

    monkeypatch.setattr(recorder_module, "Recorder", FullDiskRecorder)
    settings = QtCore.QSettings(str(tmp_path / "full.ini"), QtCore.QSettings.Format.IniFormat)
    window = MonitorWindow(DataHub(), None, settings)
    qtbot.addWidget(window)
    window.show()
    window.set_recording(True, tmp_path / "never.mcap")
    assert window.recorder is None and not window.record_button.isChecked()
    assert window.statusBar().currentMessage() == f"cannot record to {tmp_path / 'never.mcap'}: No space left on device"
    window.close()


def test_a_failing_recording_stops_with_a_message_and_the_monitor_runs_on(monitor, qtbot, tmp_path, monkeypatch):
    import groundstation.recording.recorder as recorder_module
    real_recorder = recorder_module.Recorder
    disks: list[_Disk] = []

    def recorder_on(**disk):
        """The GUI's next Recorder writes through a _Disk (the window imports Recorder at call time)."""
        def opener(path, mode):
            disks.append(_Disk(path, mode, **disk))
            return disks[-1]

        class DiskRecorder(real_recorder):
            def __init__(self, *args, **kwargs):
                super().__init__(*args, opener=opener, **kwargs)

        monkeypatch.setattr(recorder_module, "Recorder", DiskRecorder)

    window, _ = monitor(SimulatedConfig(scene="B"))
    qtbot.waitUntil(lambda: window.frames_shown > 2 and window.hub.count(topics.SERIAL_CELLS) > 100, timeout=DEADLINE_MS)

    # 1. the disk fills up after 1 MB (about a second of recording): one sentence in the status bar,
    # the record button pops out, the monitor keeps redrawing
    recorder_on(fail_after=1_000_000)
    path = tmp_path / "full.mcap"
    window.set_recording(True, path)
    window.record_button.setChecked(True)
    assert window.recorder is not None
    qtbot.waitUntil(lambda: window.recorder is None, timeout=DEADLINE_MS)
    message = f"recording stopped: cannot write {path}: No space left on device"
    assert window.statusBar().currentMessage() == message
    assert not window.record_button.isChecked() and window.record_label.text() == message
    assert disks[-1].written == 1_000_000                          # it failed part-way, not at the start
    shown, redraws = window.frames_shown, window.redraws
    qtbot.waitUntil(lambda: window.frames_shown > shown + 3 and window.redraws > redraws + 30, timeout=DEADLINE_MS)
    assert window.isVisible()

    # 2. a disk too slow for the stream, with a small queue: messages are dropped and the record
    # label counts them
    monkeypatch.setattr(recorder_module, "QUEUE_CAPACITY", 8)
    slow = threading.Event()
    slow.set()
    recorder_on(slow=slow, delay_s=0.2)
    window.set_recording(True, tmp_path / "slow.mcap")
    window.record_button.setChecked(True)

    def drops_shown() -> int:
        m = re.search(r"drops (\d+)", window.record_label.text())
        return int(m.group(1)) if m else 0

    qtbot.waitUntil(lambda: drops_shown() > 0, timeout=DEADLINE_MS)
    assert window.recorder.dropped >= drops_shown() and window.recorder.running
    slow.clear()                                                   # the disk catches up: a clean stop
    window.record_button.setChecked(False)
    assert window.recorder is None and window.record_label.text() == "saved slow.mcap"


def test_the_simulated_flight_controllers_gyro_is_shown_beside_the_visual_estimate(monitor, qtbot):
    window, source = monitor(SimulatedConfig(scene="B"))
    qtbot.waitUntil(lambda: window.strips.gyro_points > 100 and "vs gyro" in window.inertial_label.text(),
                    timeout=DEADLINE_MS)
    assert window.links.row_state("mavlink") == "ok"
    assert window.dial.gyro_axis_deg is not None and math.isfinite(window.dial.gyro_axis_deg)
    gyro = window.hub.history(topics.STATION_GYRO, 0.2)
    # the gyro's axis is one of the simulator's steps (SimulatedConfig: -45, -15, 15, 45 deg at 60 deg/s)
    axis = float(np.median(gyro["axis"][-10:]))
    assert min(abs(axis - a) for a in source.config.motion.axes_deg) < 2.0
    assert abs(abs(float(np.median(gyro["rate"][-10:]))) - 60.0) < 2.0
    assert window.hub.count(topics.FUSION_ESTIMATE) > 0
