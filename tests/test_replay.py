"""Replay: a recording plays into a DataHub with the live message types and timing, at any speed;
pause, step and seek do what a user expects of a player, the hub's 10 s history follows the
position, a truncated file still plays, and the timeline bar drives it all."""

import json
import math
import time

import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from groundstation import topics
from groundstation.hub import HISTORY_S, DataHub
from groundstation.replay import SPEED_MAX, SPEED_MIN, Recording, ReplaySource
from transports import icd
from transports.codecs import Cells, CellsRecord, Flow, Frame, ImageRaw, Meta, StatusRecord

RATE_HZ = 350
FPS = 12
T0_NS = 1_700_000_000 * 10**9           # wall-clock log_time of the first record
IMAGE_SIZE = 48
FLOW_SHAPE = (2, 12, 12)


def axis_at(t: float) -> float:
    """The recorded axis estimate: a known function of the time since the start."""
    return -45.0 + 20.0 * t


def rate_at(t: float) -> float:
    return 100.0 * math.sin(t)


def _ns(t: float) -> int:
    return T0_NS + round(t * 1e9)


def write_recording(path, seconds: float = 3.0, chunk_size: int = 64 * 1024, flow_stride: int = 4):
    """`seconds` of 350 Hz serial cells (seq k at t = k/350, the axis a function of t), 12 frames/s of
    raw image + flow + camera cells (frame f at t = f/12 + 1 ms, every pixel = f), truth with every
    record, 1 Hz status, link stats: as the recorder writes them (groundstation/recorder.py)."""
    with open(path, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(profile="", library="test_replay")
        schema_ids = {name: w.register_schema(name, "jsonschema", json.dumps(schema).encode())
                      for name, schema in topics.SCHEMAS.items()}

        def channel(topic, schema):
            return w.register_channel(topic, "json", schema_ids[schema])

        cells_ch = channel(topics.SERIAL_CELLS, "vs.SerialCells")
        status_ch = channel(topics.SERIAL_STATUS, "vs.SerialStatus")
        truth_ch = channel(topics.SIM_TRUTH, "vs.SimTruth")
        image_ch = channel(topics.CAMERA_IMAGE, "foxglove.RawImage")
        camcells_ch = channel(topics.CAMERA_CELLS, "vs.CameraCells")
        stats_ch = channel(topics.LINK_STATS, "vs.LinkStats")
        flow_ch = w.register_channel(topics.CAMERA_FLOW, topics.FLOW_ENCODING, 0, {"layout": topics.FLOW_LAYOUT})
        w.add_metadata("session", {"test": "replay"})

        events = []                                     # (t, order, writer call)
        n = round(seconds * RATE_HZ)
        for k in range(n):
            t = k / RATE_HZ
            t_us = round(t * 1e6)
            rec = CellsRecord(k, t_us, 0, icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID,
                              tuple(float(np.sin(k / 50 + i)) for i in range(icd.N_DENDRITES)),
                              tuple(float(np.cos(k / 50 + i)) for i in range(icd.N_AXON)), axis_at(t), rate_at(t))
            events.append((t, 0, lambda rec=rec, t=t, t_us=t_us: w.add_message(
                cells_ch, _ns(t), topics.encode_serial_cells(rec), t_us * 1000, rec.seq)))
            truth = topics.dumps({"seq": k, "axis_deg": axis_at(t) + 1.0, "rate_dps": rate_at(t)})
            events.append((t, 1, lambda t=t, k=k, truth=truth: w.add_message(truth_ch, _ns(t), truth, 0, k)))
        for s in range(int(seconds)):
            t = s + 0.5
            status = StatusRecord(s, round(t * 1e6), 1.5 + s, 800, 120 + s, 0, s)
            events.append((t, 2, lambda t=t, status=status: w.add_message(
                status_ch, _ns(t), topics.encode_serial_status(status), status.t_us * 1000, status.seq)))
        for f in range(int(seconds * FPS)):
            t = f / FPS + 0.001
            t_us = round(t * 1e6)
            pixels = np.full((IMAGE_SIZE, IMAGE_SIZE), f, np.uint8)
            flow = Flow.from_values(np.full(FLOW_SHAPE, 0.1 * (f + 1), np.float32), flow_stride)
            frame = Frame(f, Meta(f, t_us, 1.0, 900.0, IMAGE_SIZE, IMAGE_SIZE, 0), ImageRaw(IMAGE_SIZE, IMAGE_SIZE, pixels),
                          flow, Cells(tuple([0.5] * icd.N_DENDRITES), tuple([0.25] * icd.N_AXON), axis_at(t), rate_at(t)))
            publish = t_us * 1000

            def write_frame(t=t, frame=frame, publish=publish, flow=flow):
                w.add_message(image_ch, _ns(t), topics.encode_image(frame, publish)[1], publish, frame.frame_id)
                w.add_message(flow_ch, _ns(t), topics.encode_flow(flow), publish, frame.frame_id)
                w.add_message(camcells_ch, _ns(t), topics.encode_camera_cells(frame), publish, frame.frame_id)
            events.append((t, 3, write_frame))
        for s in range(int(seconds)):                 # not played, only counted
            events.append((s + 0.0002, 4, lambda s=s: w.add_message(stats_ch, _ns(s + 0.0002),
                                                                     topics.dumps({"links": {}}), 0)))
        for _, _, write in sorted(events, key=lambda e: (e[0], e[1])):
            write()
        w.finish()
    return path


@pytest.fixture(scope="module")
def recording_path(tmp_path_factory):
    return write_recording(tmp_path_factory.mktemp("replay") / "three.mcap")


@pytest.fixture(scope="module")
def recording(recording_path):
    return Recording.load(recording_path)


@pytest.fixture
def replay(recording):
    sources = []

    def make(**kwargs):
        hub = DataHub()
        source = ReplaySource(hub, recording, **kwargs)
        sources.append(source)
        return hub, source

    yield make
    for source in sources:
        source.stop()


class FakeWall:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def delivered(hub) -> list:
    """What the hub passed on, in order, as the recorder sees it: (link, message, t_rx)."""
    seen = []
    hub.recorders.append(lambda link, message, t_rx: seen.append((link, message, t_rx)))
    return seen


def seqs(hub) -> list[int]:
    return hub.cells.last()["seq"].tolist()


# --- loading --------------------------------------------------------------------------------

def test_load_reports_duration_counts_and_completeness(recording):
    assert recording.complete and recording.stopped_by == ""
    assert recording.duration_s == pytest.approx(1049 / RATE_HZ, abs=1e-6)
    assert recording.start_ns == T0_NS
    assert recording.counts[topics.SERIAL_CELLS] == 1050 and recording.counts[topics.SIM_TRUTH] == 1050
    assert recording.counts[topics.CAMERA_IMAGE] == recording.counts[topics.CAMERA_FLOW] == 36
    assert recording.counts[topics.CAMERA_CELLS] == 36 and recording.counts[topics.SERIAL_STATUS] == 3
    assert len(recording.frames) == 36 and recording.metadata["session"] == {"test": "replay"}
    times = [m.log_time for m in recording.messages]
    assert times == sorted(times)


def test_missing_empty_and_foreign_files_give_one_sentence(tmp_path):
    for path, setup in ((tmp_path / "missing.mcap", None), (tmp_path / "empty.mcap", b""),
                        (tmp_path / "text.mcap", b"not a recording\n" * 100)):
        if setup is not None:
            path.write_bytes(setup)
        with pytest.raises(ValueError) as info:
            Recording.load(path)
        message = str(info.value)
        assert str(path) in message and message.count("\n") == 0


def test_a_recording_without_messages_is_refused(tmp_path):
    path = tmp_path / "nothing.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        w.finish()
    with pytest.raises(ValueError, match="no messages"):
        Recording.load(path)


def test_a_file_cut_in_half_still_loads_and_plays(recording_path, tmp_path):
    data = recording_path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:len(data) // 2])
    r = Recording.load(cut)
    assert not r.complete and r.stopped_by
    n = r.counts[topics.SERIAL_CELLS]
    assert 100 < n < 1050
    hub = DataHub()
    source = ReplaySource(hub, r)
    try:
        source.speed = 10.0
        source.play()
        deadline = time.monotonic() + 3.0
        while not source.at_end and time.monotonic() < deadline:
            time.sleep(0.01)
        assert source.at_end and seqs(hub) == list(range(n))
        assert "truncated" in source.describe()
    finally:
        source.stop()


# --- playing ----------------------------------------------------------------------------------

def test_playing_at_10x_delivers_every_record_in_order_with_the_recorded_timing(replay):
    hub, source = replay()
    seen = delivered(hub)
    source.speed = 10.0
    t0 = time.monotonic()
    source.play()
    while not source.at_end and time.monotonic() - t0 < 5.0:
        time.sleep(0.005)
    elapsed = time.monotonic() - t0
    assert source.at_end and not source.playing
    # 3 s of recording at 10x: never faster than 0.3 s; well under the 3 s of 1x even on a busy
    # machine (0.65 s seen on a loaded 2-core runner, so no tighter upper bound)
    assert 0.25 < elapsed < 1.5
    cells = [m for link, m, _ in seen if isinstance(m, CellsRecord)]
    assert [c.seq for c in cells] == list(range(1050))
    assert [c.axis_deg for c in cells] == pytest.approx([axis_at(k / RATE_HZ) for k in range(1050)])
    rows = hub.history()                            # "now" is the end of the recording: all within 10 s
    assert rows["seq"].tolist() == list(range(1050))
    assert np.diff(rows["t_rx"]) == pytest.approx(1 / RATE_HZ, abs=1e-6)   # receive times as recorded
    assert hub.clock() == pytest.approx(rows["t_rx"][-1])
    truth = hub.truth_history()
    assert truth.size == 1050 and truth["axis"][-1] == pytest.approx(axis_at(1049 / RATE_HZ) + 1.0)
    assert isinstance(hub.status, StatusRecord) and hub.status.seq == 2


def test_at_1x_half_a_second_delivers_about_175_records(replay):
    hub, source = replay()
    t0 = time.monotonic()
    source.play()
    time.sleep(0.5)
    source.pause()                                  # delivers what is due up to the position
    elapsed = time.monotonic() - t0
    # the position followed the wall clock (at least the 0.5 s slept, at most the time that passed)
    assert 0.5 <= source.position_s <= elapsed
    # and every record up to it arrived: t = 0, 1/350, ... <= position (~175 records)
    assert hub.cells.count == 1 + math.floor(source.position_s * RATE_HZ + 1e-9)


def test_the_replay_clock_advances_with_wall_time_times_speed(replay):
    wall = FakeWall()
    hub, source = replay(wall_clock=wall)
    source.start()
    assert seqs(hub) == [0]                          # paused at 0, the first instant delivered
    source.play()
    wall.t += 0.5
    deadline = time.monotonic() + 2.0
    while hub.cells.count < 176 and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(0.03)
    assert seqs(hub) == list(range(176))             # t = 0 .. 0.5 s inclusive
    source.speed = 2.0
    wall.t += 0.25                                   # 0.5 s more of the recording
    deadline = time.monotonic() + 2.0
    while hub.cells.count < 351 and time.monotonic() < deadline:
        time.sleep(0.005)
    time.sleep(0.03)
    assert hub.cells.count == 351 and source.position_s == pytest.approx(1.0)


def test_pause_stops_delivery_and_the_clock(replay):
    hub, source = replay()
    source.play()
    time.sleep(0.2)
    source.pause()
    n, position, now = hub.cells.count, source.position_s, hub.clock()
    time.sleep(0.2)
    assert not source.playing and n > 20
    assert hub.cells.count == n and source.position_s == position and hub.clock() == now
    assert seqs(hub)[-1] == math.floor(position * RATE_HZ + 1e-9)     # everything up to the position
    source.play()
    time.sleep(0.1)
    assert hub.cells.count > n and seqs(hub) == list(range(hub.cells.count))   # resumes without a gap


def test_speed_is_limited_to_a_tenth_to_ten_times(replay):
    _, source = replay()
    for ok in (SPEED_MIN, 0.25, 1, SPEED_MAX):
        source.speed = ok
        assert source.speed == ok
    for bad in (0.05, 0, -1, 10.5, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="speed"):
            source.speed = bad
    assert source.speed == SPEED_MAX


# --- step and seek ----------------------------------------------------------------------------

def test_step_moves_exactly_one_record(replay):
    hub, source = replay()
    source.start()
    source.step()
    assert seqs(hub) == [0, 1] and source.position_s == pytest.approx(1 / RATE_HZ)
    source.step(5)
    assert seqs(hub) == list(range(7))
    source.step(-1)
    assert seqs(hub) == list(range(6)) and source.position_s == pytest.approx(5 / RATE_HZ)
    assert hub.history()["seq"].tolist() == list(range(6))
    source.step(-100)                                 # clamped at the first record
    assert seqs(hub) == [0] and source.position_s == 0.0
    source.step(-1)
    assert seqs(hub) == [0]


def test_step_pauses_a_playing_replay(replay):
    hub, source = replay()
    source.play()
    time.sleep(0.1)
    source.step()
    newest = seqs(hub)[-1]
    time.sleep(0.1)
    assert not source.playing and seqs(hub)[-1] == newest
    assert seqs(hub) == list(range(newest + 1))


def test_seek_puts_the_newest_record_at_the_position_and_rebuilds_the_history(replay):
    hub, source = replay()
    source.start()
    source.seek(2.0)
    rows = hub.history()
    assert rows["seq"][-1] == 700 and source.position_s == pytest.approx(2.0)
    assert rows["seq"].tolist() == list(range(701))           # everything in the 10 s before 2 s
    assert hub.clock() == pytest.approx(rows["t_rx"][-1])
    last_second = hub.history(1.0)["seq"]
    assert abs(last_second[0] - 350) <= 1 and last_second[-1] == 700      # [1, 2] s
    assert hub.last_record.seq == 700 and hub.status.seq == 1              # the status of t = 1.5 s
    assert hub.truth_history()["axis"][-1] == pytest.approx(axis_at(2.0) + 1.0)

    source.seek(2.9)
    source.seek(1.0)                                          # back: nothing newer stays behind
    rows = hub.history()
    assert rows["seq"].tolist() == list(range(351)) and hub.status.seq == 0
    assert np.diff(rows["t_rx"]) == pytest.approx(1 / RATE_HZ, abs=1e-6)
    source.seek(-5)
    assert seqs(hub) == [0] and source.position_s == 0
    source.seek(99)
    assert source.at_end and seqs(hub)[-1] == 1049


def test_the_hub_clock_never_goes_backwards(replay):
    hub, source = replay()
    source.start()
    readings = [hub.clock()]
    for t in (2.0, 0.5, 2.5, 0.0, 1.0):
        source.seek(t)
        readings.append(hub.clock())
    source.step(-1)
    readings.append(hub.clock())
    assert all(b > a for a, b in zip(readings, readings[1:]))


def test_seek_in_a_long_recording_shows_the_ten_seconds_before(tmp_path):
    r = Recording.load(write_recording(tmp_path / "twelve.mcap", seconds=12.0, chunk_size=256 * 1024))
    hub = DataHub()
    source = ReplaySource(hub, r)
    try:
        source.seek(11.0)
        rows = hub.history()
        now = hub.clock()
        assert rows["seq"][-1] == 11 * RATE_HZ
        assert abs(rows["seq"][0] - RATE_HZ) <= 1                 # from t = 1 s
        assert now - rows["t_rx"][0] <= HISTORY_S and rows.size == pytest.approx(HISTORY_S * RATE_HZ, abs=2)
        assert np.all(np.diff(rows["seq"]) == 1)
        source.seek(10.5)
        rows = hub.history()
        assert rows["seq"][-1] == round(10.5 * RATE_HZ) and abs(rows["seq"][0] - RATE_HZ // 2) <= 1
    finally:
        source.stop()


def test_playing_after_a_seek_continues_without_gaps_or_repeats(replay):
    hub, source = replay()
    seen = delivered(hub)
    source.seek(2.0)
    source.speed = 10.0
    source.play()
    deadline = time.monotonic() + 2.0
    while not source.at_end and time.monotonic() < deadline:
        time.sleep(0.005)
    assert [m.seq for _, m, _ in seen if isinstance(m, CellsRecord)] == list(range(701, 1050))
    assert seqs(hub) == list(range(1050))
    frame_ids = [m.frame_id for _, m, _ in seen if isinstance(m, Frame)]
    assert frame_ids == list(range(24, 36))                   # frame 24 (t = 2.001 s) shown at the seek, once


def test_play_at_the_end_starts_again(replay):
    hub, source = replay()
    source.seek(99)
    source.play()
    time.sleep(0.05)
    assert source.playing and source.position_s < 0.2
    assert seqs(hub)[0] == 0 and seqs(hub)[-1] < 100


# --- frames and links -------------------------------------------------------------------------

def test_frames_arrive_as_frame_objects_with_image_flow_and_cells(replay):
    hub, source = replay()
    seen = delivered(hub)
    source.speed = 10.0
    source.play()
    deadline = time.monotonic() + 2.0
    while not source.at_end and time.monotonic() < deadline:
        time.sleep(0.005)
    frames = [(m, t) for link, m, t in seen if link == "udp"]
    assert [f.frame_id for f, _ in frames] == list(range(36))
    for f, t_rx in frames:
        assert isinstance(f, Frame) and isinstance(f.image, ImageRaw) and isinstance(f.flow, Flow)
        assert f.image.pixels.shape == (IMAGE_SIZE, IMAGE_SIZE) and np.all(f.image.pixels == f.frame_id)
        assert not f.image.pixels.flags.writeable and not f.flow.values.flags.writeable
        assert f.flow.values.shape == FLOW_SHAPE and f.flow.stride == 4
        assert f.flow.values == pytest.approx(np.full(FLOW_SHAPE, 0.1 * (f.frame_id + 1)), rel=1e-3)
        assert f.cells.axon == (0.25,) * icd.N_AXON
        t = f.frame_id / FPS + 0.001
        assert f.cells.axis_deg == pytest.approx(axis_at(t)) and f.meta.t_us == round(t * 1e6)
        assert (f.meta.width, f.meta.height) == (IMAGE_SIZE, IMAGE_SIZE)
        assert t_rx - seen[0][2] == pytest.approx(t, abs=1e-6)     # stamped at its recorded receive time
    assert hub.frames.take().frame.frame_id == 35


def test_seek_and_step_show_the_frame_nearest_in_time(replay):
    hub, source = replay()
    source.seek(1.0)
    assert hub.frames.take().frame.frame_id == 12             # 1.001 s is nearer than 0.918 s
    source.seek(1.04)
    assert hub.frames.take().frame.frame_id == 12
    source.seek(1.05)                                         # 1.05 - 1.001 > 1.0843 - 1.05
    assert hub.frames.take().frame.frame_id == 13
    source.step(-1)
    received = hub.frames.take()
    assert received.frame.frame_id == 13
    for _ in range(30):                                       # stepping through 1.08 s: frame 13 is not repeated
        source.step()
        received = hub.frames.take()
        assert received is None or received.frame.frame_id == 14


def test_link_panel_shows_the_recorded_rates_on_pseudo_links(replay):
    hub, source = replay()
    source.start()
    source.speed = 5.0
    source.play()
    time.sleep(0.4)
    source.pause()
    snaps = {s.name: s for s in hub.link_snapshots()}
    assert set(snaps) == {"serial", "udp"}
    serial, udp = snaps["serial"], snaps["udp"]
    assert serial.connected and udp.connected and "paused" in serial.status
    assert serial.messages_per_s == pytest.approx(RATE_HZ, abs=5)       # the recording's rate, at 5x
    assert serial.loss_percent == 0 and serial.last_seen_age_s < 0.01 and serial.bytes_per_s > RATE_HZ * 100
    assert udp.messages_per_s >= FPS - 1 and udp.last_seen_age_s < 1 / FPS + 0.01
    time.sleep(0.3)
    assert not hub.link_snapshots()[0].stale()               # paused is not a dead link
    source.seek(2.0)                                          # rates are right straight after a seek
    snaps = {s.name: s for s in hub.link_snapshots()}
    assert snaps["serial"].messages_per_s == pytest.approx(RATE_HZ, abs=2)
    assert snaps["udp"].messages_per_s >= FPS - 1


def test_a_gap_in_the_recording_counts_as_lost(tmp_path):
    path = tmp_path / "gap.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("vs.SerialCells", "jsonschema", json.dumps(topics.SCHEMAS["vs.SerialCells"]).encode())
        ch = w.register_channel(topics.SERIAL_CELLS, "json", sid)
        for k in list(range(50)) + list(range(60, 100)):
            rec = CellsRecord(k, k * 2857, 0, 3, (0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, 1.0, 2.0)
            w.add_message(ch, _ns(k / RATE_HZ), topics.encode_serial_cells(rec), k * 2857000, k)
        w.add_message(ch, _ns(0.3), b"{not json", 0, 0)
        w.finish()
    hub = DataHub()
    source = ReplaySource(hub, Recording.load(path))
    try:
        source.seek(1.0)
        serial = hub.link_snapshots()[0]
        assert serial.lost == 10 and serial.counters["malformed"] == 1 and hub.cells.count == 90
    finally:
        source.stop()


# --- the timeline bar -------------------------------------------------------------------------

@pytest.fixture
def bar(qtbot, replay):
    from groundstation.timeline import TimelineBar
    hub, source = replay()
    source.start()
    widget = TimelineBar()
    qtbot.addWidget(widget)
    widget.attach(source)
    widget.show()
    qtbot.waitExposed(widget)
    return widget, hub, source


def test_timeline_bar_shows_duration_and_position(bar):
    widget, hub, source = bar
    assert widget.slider.minimum() == 0 and widget.slider.maximum() == round(source.recording.duration_s * 1000)
    assert widget.time_label.text() == "0.0 / 3.0 s"
    assert [widget.speed_combo.itemText(i) for i in range(widget.speed_combo.count())] == \
        ["0.1x", "0.25x", "0.5x", "1x", "2x", "5x", "10x"]
    assert widget.speed_combo.currentText() == "1x"
    source.seek(1.26)
    widget.refresh()
    assert widget.slider.value() == 1260 and widget.time_label.text() == "1.3 / 3.0 s"


def test_timeline_bar_buttons_drive_the_replay(qtbot, bar):
    from PySide6 import QtCore
    widget, hub, source = bar
    left = QtCore.Qt.MouseButton.LeftButton
    widget.speed_combo.setCurrentIndex(widget.speed_combo.findText("2x"))
    assert source.speed == 2.0
    qtbot.mouseClick(widget.play_button, left)
    assert source.playing
    qtbot.waitUntil(lambda: source.position_s > 0.2, timeout=2000)
    widget.refresh()
    assert widget.slider.value() >= 200 and widget.play_button.text() == "Pause"     # ms, position > 0.2 s
    qtbot.mouseClick(widget.play_button, left)
    assert not source.playing
    widget.refresh()
    assert widget.play_button.text() == "Play"
    newest = seqs(hub)[-1]
    qtbot.mouseClick(widget.step_forward_button, left)
    assert seqs(hub)[-1] == newest + 1
    qtbot.mouseClick(widget.step_back_button, left)
    qtbot.mouseClick(widget.step_back_button, left)
    assert seqs(hub)[-1] == newest - 1
    assert widget.slider.value() == round(source.position_s * 1000)


def test_timeline_bar_keyboard_and_scrubbing(qtbot, bar):
    from PySide6 import QtCore
    widget, hub, source = bar
    Key = QtCore.Qt.Key
    widget.slider.setFocus()
    qtbot.keyClick(widget.slider, Key.Key_End)
    assert source.at_end and seqs(hub)[-1] == 1049
    qtbot.keyClick(widget.slider, Key.Key_Home)
    assert source.position_s == 0
    qtbot.keyClick(widget.slider, Key.Key_Right)               # 0.1 s per arrow key
    assert source.position_s == pytest.approx(0.1) and seqs(hub)[-1] == 35
    qtbot.keyClick(widget, Key.Key_Period)                     # one record forward
    assert seqs(hub)[-1] == 36
    qtbot.keyClick(widget, Key.Key_Comma)
    assert seqs(hub)[-1] == 35
    qtbot.keyClick(widget, Key.Key_BracketRight)
    assert source.speed == 2.0 and widget.speed_combo.currentText() == "2x"
    qtbot.keyClick(widget, Key.Key_BracketLeft)
    qtbot.keyClick(widget, Key.Key_BracketLeft)
    assert source.speed == 0.5
    qtbot.keyClick(widget, Key.Key_K)
    assert source.playing
    qtbot.keyClick(widget, Key.Key_K)
    assert not source.playing

    # a drag: the replay follows (coalesced), refresh() does not pull the handle back, release seeks
    widget.slider.setSliderDown(True)
    widget.slider.setSliderPosition(2000)
    qtbot.waitUntil(lambda: source.position_s == pytest.approx(2.0), timeout=1000)
    assert widget.time_label.text() == "2.0 / 3.0 s"
    widget.slider.setSliderPosition(2500)
    source.seek(0.5)                                          # e.g. the replay moving on meanwhile
    widget.refresh()
    assert widget.slider.value() == 2500
    widget.slider.setSliderDown(False)
    assert source.position_s == pytest.approx(2.5) and seqs(hub)[-1] == 875


def test_timeline_bar_without_a_replay_is_disabled(qtbot):
    from groundstation.timeline import TimelineBar
    widget = TimelineBar()
    qtbot.addWidget(widget)
    widget.refresh()
    assert not widget.play_button.isEnabled() and not widget.slider.isEnabled()
    assert widget.time_label.text() == "0.0 / 0.0 s"


# --- against the real recorder ----------------------------------------------------------------

def test_a_session_recorded_by_the_recorder_replays_what_arrived_live(tmp_path):
    from groundstation.recorder import Recorder
    from groundstation.sources import SimulatedConfig, SimulatedSource
    path = tmp_path / "live.mcap"
    hub = DataHub()
    live = delivered(hub)
    source = SimulatedSource(hub, SimulatedConfig(scene="B"))
    recorder = Recorder(path, hub)
    source.start()
    time.sleep(2.0)
    source.stop()
    assert recorder.stop() is None

    replay_hub = DataHub()
    replayed = delivered(replay_hub)
    replay = ReplaySource(replay_hub, Recording.load(path))
    try:
        replay.speed = 10.0
        replay.play()
        deadline = time.monotonic() + 5.0
        while not replay.at_end and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        replay.stop()

    def of(kind, seen):
        return [(m, t) for _, m, t in seen if isinstance(m, kind)]

    live_cells, replay_cells = of(CellsRecord, live), of(CellsRecord, replayed)
    assert len(live_cells) > 100 and [m.seq for m, _ in replay_cells] == [m.seq for m, _ in live_cells]
    assert all(a.dendrites == b.dendrites and a.axon == b.axon for (a, _), (b, _) in zip(live_cells, replay_cells))
    t_live = np.array([t for _, t in live_cells])
    t_replay = np.array([t for _, t in replay_cells])
    assert (t_replay - t_replay[0]) == pytest.approx(t_live - t_live[0], abs=1e-6)   # the receive timing
    live_frames, replay_frames = of(Frame, live), of(Frame, replayed)
    assert len(live_frames) > 10 and [f.frame_id for f, _ in replay_frames] == [f.frame_id for f, _ in live_frames]
    for (a, _), (b, _) in zip(live_frames, replay_frames):
        assert np.array_equal(a.image.pixels, b.image.pixels) and np.array_equal(a.flow.values, b.flow.values)
        assert (a.flow.stride, a.flow.scale) == (b.flow.stride, b.flow.scale)
        assert np.array_equal(np.array(a.cells.dendrites + a.cells.axon), np.array(b.cells.dendrites + b.cells.axon))
        assert (a.meta.seq, a.meta.t_us, a.meta.width, a.meta.height) == (b.meta.seq, b.meta.t_us, b.meta.width,
                                                                         b.meta.height)
    assert len(of(StatusRecord, replayed)) == len(of(StatusRecord, live))
    assert replay_hub.truth.count == hub.truth.count > 100
