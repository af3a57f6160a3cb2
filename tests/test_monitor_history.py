"""The monitor as its users meet it (issue 15), offscreen with pytest-qt: a replay opens on a picture
with everything drawn and a seek redraws at once; a replay has no camera controls; the strip
charts hold minutes of history that can be scrolled and zoomed when paused, on the receive or the
sensor's clock; any numeric field of any topic can be added to a chart and stays with the layout;
the VS profile reads in the calibration's full-scale unit, the raw values in its tooltip."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from PySide6 import QtCore

from support import DEADLINE_MS

from groundstation import topics
from groundstation.monitor.window import MonitorWindow
from groundstation.recording.replay import Recording, ReplayConfig
from groundstation.sources import open_source
from groundstation.streams.station_arm import shipped_config
from groundstation.streams.hub import DataHub
from transports import icd
from transports.codecs import CellsRecord

RATE_HZ = 350.0


@pytest.fixture(scope="module")
def roll_recording(tmp_path_factory):
    """A simulated recording of a roll at 120 deg/s (scene B), with its /link/stats."""
    path = tmp_path_factory.mktemp("history") / "roll.mcap"
    done = subprocess.run([sys.executable, "-m", "groundstation.cli", "record", "--simulate", "--scene", "B",
                           "--axis", "0", "--rate", "120", "--duration", "5", "-o", str(path)],
                          capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    return path


def _settings(tmp_path, name="monitor.ini"):
    return QtCore.QSettings(str(tmp_path / name), QtCore.QSettings.Format.IniFormat)


@pytest.fixture
def replay_window(qtbot, tmp_path, roll_recording):
    made = []

    def make():
        hub = DataHub()
        source = open_source(hub, ReplayConfig(str(roll_recording))).start()
        window = MonitorWindow(hub, source, _settings(tmp_path))
        qtbot.addWidget(window)
        window.show()
        made.append(window)
        return window, source

    yield make
    for window in made:
        window.close()
        window.source.stop()


def _image(window):
    image = window.camera.image_item.image
    return None if image is None else image.copy()


def test_a_replay_opens_on_its_first_frame_with_everything_drawn_without_play(replay_window, qtbot):
    window, source = replay_window()
    recording = source.recording
    assert not source.playing
    assert source.position_s == pytest.approx((recording.first_frame_ns - recording.start_ns) / 1e9)
    # the image (not blank), the flow field, the profile, the dial and the charts, without Play
    # (a fresh clone compiles the station's kernels on their first use: seconds)
    qtbot.waitUntil(lambda: _image(window) is not None and window.strips.points > 0, timeout=60000)
    assert _image(window).std() > 10
    assert window.camera.field_arrows > 10
    assert np.isfinite(window.profile.curves[0].getData()[1]).all()
    # the dial names the estimator of the recording (its first frame's estimate may not be valid yet:
    # the sensor had only just started)
    assert window.dial.label.endswith("(sensor)  axis")
    # the link panel: the rows of the file's newest /link/stats at the first frame, "never" seen where
    # that message says so (under load the stand-in's first frame or record can come after it); without
    # one, the rates of what the replay delivered, where the UDP link brought the first frame
    qtbot.waitUntil(lambda: window.links.rowCount() >= 2, timeout=DEADLINE_MS)
    column = window.links.COLUMNS.index("age")
    ages = {r.name: window.links.item(k, column).text() for k, r in enumerate(window.link_rows())}
    assert {"serial", "udp"} <= set(ages)
    i = int(np.searchsorted(recording.link_stats_ns, recording.first_frame_ns, "right")) - 1
    if i >= 0:
        recorded = json.loads(recording.link_stats[i].data)["links"]
        assert set(ages) == set(recorded)
        assert {n for n, age in ages.items() if age == "never"} == \
            {n for n, v in recorded.items() if v.get("last_seen_age_s") is None}
    else:
        assert ages["udp"] != "never"
    # a replay has no camera daemon: its stream controls are disabled, the display's are not
    assert not window.send_button.isEnabled() and not window.stream_fps.isEnabled()
    assert window.block_px.isEnabled() and window.raw_detectors.isEnabled()
    assert window.timeline_dock.isVisible() and window.timeline_dock.height() < 60   # a thin row of its own


def _flowing(recording) -> int:
    """The index of a /link/stats message at which both the serial and the UDP link were delivering,
    with a second of serial records before it: where a seek shows full charts and live rows (a
    recording made on a busy machine starts its sensor seconds into the file, so no fixed time is)."""
    serial_ns = np.array([m.log_time for m in recording.by_topic[topics.SERIAL_CELLS]], np.int64)
    for k, message in enumerate(recording.link_stats):
        links = json.loads(message.data)["links"]
        if all(links.get(name, {}).get("messages_per_s", 0) > 0 for name in ("serial", "udp")) and \
                np.searchsorted(serial_ns, recording.link_stats_ns[k]) > RATE_HZ:
            return k
    raise AssertionError("the recording never had both links delivering with a second of records")


def test_a_seek_redraws_at_once_and_the_links_are_the_recorded_ones(replay_window, qtbot):
    window, source = replay_window()
    qtbot.waitUntil(lambda: _image(window) is not None, timeout=DEADLINE_MS)
    before = _image(window)
    recording = source.recording
    i = _flowing(recording)
    at = (int(recording.link_stats_ns[i]) - recording.start_ns) / 1e9 + 0.25
    source.seek(at)
    # at once: the frame of the new position, the charts filled up to it, the recorded link rows
    # (a seek while paused: nothing but the seek can redraw, so a generous deadline still tests that)
    qtbot.waitUntil(lambda: not np.array_equal(_image(window), before) and window.strips.points > RATE_HZ,
                    timeout=DEADLINE_MS)
    assert not source.playing and source.position_s == pytest.approx(at)
    qtbot.waitUntil(lambda: window.link_rows() and window.link_rows()[0].status.startswith("recorded at"),
                    timeout=DEADLINE_MS)
    # what the operator saw there: the rows of the file's newest /link/stats before it, as recorded
    assert int(np.searchsorted(recording.link_stats_ns, recording.start_ns + round(at * 1e9), "right")) - 1 == i
    stats = json.loads(recording.link_stats[i].data)["links"]
    rows = {row.name: row for row in window.link_rows()}
    assert {"serial", "udp"} <= set(rows) == set(stats)
    since = at - (int(recording.link_stats_ns[i]) - recording.start_ns) / 1e9
    for name in ("serial", "udp"):
        assert stats[name]["messages_per_s"] > 0
        assert rows[name].messages_per_s == pytest.approx(stats[name]["messages_per_s"])
        assert rows[name].last_seen_age_s == pytest.approx(stats[name]["last_seen_age_s"] + since, abs=1e-6)


def test_the_charts_of_a_roll_and_its_arrows_read_as_a_roll(replay_window, qtbot):
    """A positive roll: the right side of the image moves down, so the block-mean arrows on the right
    half point down and those on the left half up, in the very replay a user opens."""
    window, source = replay_window()
    source.seek(3.0)
    qtbot.waitUntil(lambda: window.camera.field_arrows > 20, timeout=DEADLINE_MS)
    shafts = window.camera.arrow_segments()[0::3]
    x0, dy = shafts[:, 0, 0], shafts[:, 1, 1] - shafts[:, 0, 1]
    assert (dy[x0 > 150] > 0).mean() > 0.7 and (dy[x0 < 90] < 0).mean() > 0.7


# --- history, fields, time axes: a hub filled with records at known times --------------------------
class FakeClock:
    def __init__(self, t=0.0):
        self.t = t

    def __call__(self):
        return self.t


def _filled_hub(seconds: float) -> tuple[DataHub, FakeClock]:
    """`seconds` of camera-0 CELLS records at 350 Hz received at t = seq / 350 s (sensor clock
    t_us = 5 s + the same), their axon VS10 = seq (a field with a known value at every time)."""
    clock = FakeClock()
    hub = DataHub(clock=clock)
    for k in range(int(seconds * RATE_HZ)):
        clock.t = k / RATE_HZ
        axon = (0.0,) * (icd.N_AXON - 1) + (float(k),)
        hub.publish(topics.SERIAL_CELLS, CellsRecord(k, 5_000_000 + round(k * 1e6 / RATE_HZ), 0,
                                                     icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID,
                                                     (1.0,) * icd.N_DENDRITES, axon, 10.0, 50.0), clock.t)
    return hub, clock


@pytest.fixture(scope="module")
def hub_40s():
    return _filled_hub(40.0)


def _window(qtbot, hub, settings):
    window = MonitorWindow(hub, None, settings)
    qtbot.addWidget(window)
    window.show()
    window.timer.stop()                              # redraws by hand: the hub does not move
    window.redraw()
    return window


def test_paused_the_charts_scroll_and_zoom_back_over_the_whole_history(qtbot, tmp_path, hub_40s):
    hub, clock = hub_40s
    window = _window(qtbot, hub, _settings(tmp_path))
    live = window.strips.points
    assert live == pytest.approx(10 * RATE_HZ, abs=2)                 # the last 10 s, live
    assert window.strips.x_range() == pytest.approx((-10.0, 0.0))
    window.pause_button.toggle()                                      # Space
    assert window.paused and window.strips.browsing
    assert window.strips.points == pytest.approx(40 * RATE_HZ, abs=2)  # everything kept: 40 s
    window.strips.pan(-25.0)                                          # drag back in time
    assert window.strips.x_range() == pytest.approx((-35.0, -25.0))
    window.strips.zoom(3.0)                                           # wheel out: 30 s in view
    lo, hi = window.strips.x_range()
    assert hi - lo == pytest.approx(30.0) and lo < -39.0
    curve_t = window.strips.axis_curve.xData
    assert curve_t[0] == pytest.approx(-clock.t, abs=1e-9)            # the first record is on the chart
    window.pause_button.toggle()                                      # resumed: the live window again
    window.redraw()
    assert not window.strips.browsing and window.strips.x_range() == pytest.approx((-10.0, 0.0))
    window.chart_window.setValue(30)                                  # a longer live window
    window._last_estimate = None
    window.redraw()
    assert window.strips.points == pytest.approx(30 * RATE_HZ, abs=2)
    window.close()


def test_the_time_axis_can_be_the_sensors_clock(qtbot, tmp_path, hub_40s):
    hub, clock = hub_40s
    window = _window(qtbot, hub, _settings(tmp_path))
    window.time_axis.setCurrentIndex(1)                               # sensor time
    window.redraw()
    newest = hub.newest(topics.SERIAL_CELLS, key=0)
    t = window.strips.axis_curve.getData()[0]
    assert t[-1] == pytest.approx(newest.t_us / 1e6)                  # the record's own clock
    assert window.strips.x_range() == pytest.approx((newest.t_us / 1e6 - 10.0, newest.t_us / 1e6))
    # the station's recomputed estimate sits on the same clock, by seq
    other = window.strips.other_axis_curve.getData()[0]
    assert other[-1] == pytest.approx(newest.t_us / 1e6, abs=0.05)          # (thinned to two points a pixel)
    window.close()


def test_a_field_from_the_list_is_plotted_and_kept_with_the_layout(qtbot, tmp_path, hub_40s):
    hub, clock = hub_40s
    settings = _settings(tmp_path, "fields.ini")
    window = _window(qtbot, hub, settings)
    listed = {ref.id for _, _, refs in window.field_catalogue() for ref in refs}
    vs10 = "/serial/cells|0|axon|9"
    assert {vs10, "/serial/cells|0|dendrites|10", "/station/cells|0|paper_rate|"} <= listed
    assert not window.strips.fields_plot.isVisible()                  # nothing chosen: no third plot
    window.field_chooser.set_checked(vs10, True)                      # a click on its box
    label = "/serial/cells cam 0 · axon VS10"
    assert window.strips.field_labels == [label] and window.strips.fields_plot.isVisible()
    x, y = window.strips._field_curves[label].getData()
    rows = hub.history(topics.SERIAL_CELLS, 10.0, key=0)
    values = rows["axon"][:, 9].astype(np.float64)
    # live: thinned to two points a pixel column (whole columns, ending at the newest), the extremes kept
    column = len(values) // int(window.strips.fields_plot.getViewBox().width())
    assert y.max() == values.max() and values.min() <= y.min() <= values.min() + column
    assert 0 < len(y) < len(values) and x[-1] > -0.1
    window.pause_button.toggle()                                      # paused: every value of the history
    x, y = window.strips._field_curves[label].getData()
    everything = hub.history(topics.SERIAL_CELLS, 600.0, key=0)
    assert np.array_equal(y, everything["axon"][:, 9].astype(np.float64))
    assert np.array_equal(x, everything["t_rx"] - clock.t)            # ... at their times
    window.pause_button.toggle()
    window.redraw()
    window.field_chooser.set_checked("/serial/cells|0|dendrites|10", True)
    assert window.strips.field_labels == [label, "/serial/cells cam 0 · dendrites HSN"]
    window.close()                                                    # the choice goes with the layout
    again = _window(qtbot, hub, _settings(tmp_path, "fields.ini"))
    assert again.field_chooser.chosen() == [vs10, "/serial/cells|0|dendrites|10"]
    assert again.strips.field_labels == [label, "/serial/cells cam 0 · dendrites HSN"]
    again.field_chooser.set_checked(vs10, False)
    assert again.strips.field_labels == ["/serial/cells cam 0 · dendrites HSN"]
    again.close()


def test_the_link_figures_are_fields_too(qtbot, tmp_path, hub_40s):
    hub, clock = hub_40s
    window = _window(qtbot, hub, _settings(tmp_path))
    snapshot = type("Snap", (), {"name": "serial", "messages_per_s": 350.0, "bytes_per_s": 33_000.0,
                                 "loss_percent": 0.5, "last_seen_age_s": 0.01})()
    window._sample_links([snapshot])
    refs = {ref.id for _, _, refs in window.field_catalogue() for ref in refs}
    assert "/link/serial||messages_per_s|" in refs
    window.field_chooser.refresh(window.field_catalogue())
    window.field_chooser.set_checked("/link/serial||kB_per_s|", True)
    _, y = window.strips._field_curves["/link/serial · kB_per_s"].getData()
    assert y.tolist() == [pytest.approx(33.0)]
    window.close()


def test_the_profile_reads_in_the_calibrations_full_scale_and_gives_raw_values_in_its_tooltip(qtbot, tmp_path, hub_40s):
    hub, clock = hub_40s
    window = _window(qtbot, hub, _settings(tmp_path))
    full = shipped_config().calibration.full_scale_response
    assert 10_000 < full < 1_000_000                                  # raw units of a cell
    newest = hub.newest(topics.SERIAL_CELLS, key=0)
    y = window.profile.curves[0].getData()[1]
    assert y[-1] == pytest.approx(newest.axon[-1] / full)             # VS10 in full-scale units
    assert "full scale" in window.profile.plot.getAxis("left").labelText
    text = window.profile.raw_text()
    assert f"{full:,.0f} raw units" in text and f"{newest.axon[-1]:,.0f}" in text
    window.close()


def test_ctrl_o_opens_the_source_dialog_on_the_running_source(replay_window, qtbot, monkeypatch, roll_recording):
    from PySide6 import QtWidgets

    from groundstation.monitor.source_dialog import SourceDialog
    window, source = replay_window()
    shown = []

    def look(dialog):
        shown.append((dialog.recording.isChecked(), dialog.path.text()))
        return QtWidgets.QDialog.DialogCode.Rejected

    monkeypatch.setattr(SourceDialog, "exec", look)
    window.choose_source()
    assert shown == [(True, str(roll_recording))] and window.source is source    # nothing switched
