"""Replay: a recording plays into a DataHub with the live message types and timing, at any speed;
pause, step and seek do what a user expects of a player, the hub's 10 s history follows the
position, a truncated file still plays, and the timeline bar drives it all. The hub's station stage
recomputes both rotation estimators beside every replayed record, and a seek recomputes them afresh.

The recordings are written by the real `groundstation.recording.recorder.Recorder`, offered message objects
at chosen receive times under their hub topics (as the hub hands them to its sinks), so what
replays is compared with what went in. Two-camera recordings replay both cameras (each its own
frames' topic and mailbox, its own rings of serial cells) and the fused estimates; a first-release
recording replays as camera 0 (tests/test_recording.py, with the other commands on that file). Files are built by hand only where the recorder cannot write them (a message that does not
decode). Timing: where a test needs the replay to be at a given position it drives the replay's
injectable wall clock (`FakeWall`); real-time tests bound only what a slow machine cannot break."""

import json
import math
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from groundstation.recording import recorder as recorder_module
from groundstation import topics
from groundstation.streams.hub import HISTORY_S, DataHub
from groundstation.recording.recorder import Recorder
from groundstation.recording.replay import SPEED_MAX, SPEED_MIN, Recording, ReplaySource
from groundstation.streams.station_arm import NOT_RECOMPUTED, VERIFY_EVERY
from groundstation.topics.messages import TruthSample
from support import wait_for
from transports import icd
from transports.codecs import Cells, CellsRecord, EstimateRecord, Flow, Frame, ImageJpeg, ImageRaw, Meta, StatusRecord

RATE_HZ = 350
FPS = 12
IMAGE_SIZE = 48
FLOW_SHAPE = (2, 12, 12)
IMAGE = [topics.camera_topic(c, "image") for c in (0, 1)]


def axis_at(t: float) -> float:
    """The recorded axis estimate: a known function of the time since the start."""
    return -45.0 + 20.0 * t


def rate_at(t: float) -> float:
    return 100.0 * math.sin(t)


def record(path, offers, chunk_size=None, session=None, link_stats=False):
    """Offer `offers` [(t_rx, message)] to the real Recorder in that order, each under its hub topic
    (as the hub's sink gets it); returns the path. With `link_stats`, the recorder has a hub and
    runs until it wrote its 1 Hz /link/stats once."""
    with pytest.MonkeyPatch.context() as mp:
        if chunk_size is not None:          # chunks closed by size too, so a cut file holds some whole ones
            mp.setattr(recorder_module, "CHUNK_SIZE", chunk_size)
        recorder = Recorder(path, DataHub() if link_stats else None, session=session)
    for t_rx, message in offers:
        recorder.offer(topics.topic_of(message), message, t_rx)
    if link_stats:                          # the messages offered (a frame is one per section but META) ...
        n = sum(len(topics.to_record(m)) for _, m in offers)
        wait_for(lambda: recorder.written > n, what="the recorder's /link/stats")        # ... and one more
    assert recorder.stop() is None and recorder.dropped == 0
    return path


def write_recording(path, seconds: float = 3.0, chunk_size: int = 64 * 1024, flow_stride: int = 4):
    """`seconds` of 350 Hz serial cells (seq k received at t = k/350 s, the axis a function of t), 12
    frames/s of raw image + flow + camera cells (frame f at t = f/12 + 1 ms, every pixel = f), truth
    with every record, 1 Hz status: offered to the recorder in receive-time order."""
    events = []                                     # (t, order among equal t, message)
    n = round(seconds * RATE_HZ)
    for k in range(n):
        t = k / RATE_HZ
        rec = CellsRecord(k, round(t * 1e6), 0, icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID,
                          tuple(float(np.sin(k / 50 + i)) for i in range(icd.N_DENDRITES)),
                          tuple(float(np.cos(k / 50 + i)) for i in range(icd.N_AXON)), axis_at(t), rate_at(t))
        events.append((t, 0, rec))
        events.append((t, 1, TruthSample(k, axis_at(t) + 1.0, rate_at(t))))
    for s in range(int(seconds)):
        t = s + 0.5
        events.append((t, 2, StatusRecord(s, round(t * 1e6), 1.5 + s, 800, 120 + s, 0, s)))
    for f in range(int(seconds * FPS)):
        t = f / FPS + 0.001
        t_us = round(t * 1e6)
        pixels = np.full((IMAGE_SIZE, IMAGE_SIZE), f, np.uint8)
        flow = Flow.from_values(np.full(FLOW_SHAPE, 0.1 * (f + 1), np.float32), flow_stride)
        frame = Frame(f, Meta(f, t_us, 1.0, 900.0, IMAGE_SIZE, IMAGE_SIZE, 0), ImageRaw(IMAGE_SIZE, IMAGE_SIZE, pixels),
                      flow, Cells(tuple([0.5] * icd.N_DENDRITES), tuple([0.25] * icd.N_AXON), axis_at(t), rate_at(t)))
        events.append((t, 3, frame))
    events.sort(key=lambda e: (e[0], e[1]))
    return record(path, [(t, message) for t, _, message in events], chunk_size, {"test": "replay"})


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
        kwargs.setdefault("open_on_first_frame", False)      # the clock's tests count from the start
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
    """What the hub passed on, in order, as its sinks (the recorder) see it: (topic, message, t_rx)."""
    seen = []
    hub.add_sink(lambda topic, message, t_rx: seen.append((topic, message, t_rx)))
    return seen


def seqs(hub, camera: int = 0) -> list[int]:
    """The seq of every serial record of `camera` the hub holds."""
    return hub.history(topics.SERIAL_CELLS, math.inf, key=camera)["seq"].tolist()


def n_cells(hub) -> int:
    return hub.count(topics.SERIAL_CELLS)


def cells_history(hub, seconds=HISTORY_S, camera=0):
    return hub.history(topics.SERIAL_CELLS, seconds, key=camera)


# --- loading --------------------------------------------------------------------------------

def test_load_reports_duration_counts_and_completeness(recording, recording_path):
    assert recording.complete and recording.stopped_by == ""
    assert recording.duration_s == pytest.approx(1049 / RATE_HZ, abs=1e-6)
    with open(recording_path, "rb") as fh:
        log_times = [m.log_time for _, _, m in make_reader(fh).iter_messages()]
    assert recording.start_ns == min(log_times) and recording.end_ns == max(log_times)
    assert recording.counts[topics.SERIAL_CELLS] == 1050 and recording.counts[topics.SIM_TRUTH] == 1050
    assert recording.counts["/camera/0/image"] == recording.counts["/camera/0/flow"] == 36
    assert recording.counts["/camera/0/cells"] == 36 and recording.counts[topics.SERIAL_STATUS] == 3
    assert len(recording.frames) == 36 and json.loads(recording.metadata["session"]["settings"]) == {"test": "replay"}
    assert recording.cameras == [0] and recording.legacy_topics == [] and not recording.has_estimate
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
    path = record(tmp_path / "nothing.mcap", [])               # started and stopped: session metadata only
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
        wait_for(lambda: source.at_end, what="the end of the cut file")
        assert seqs(hub) == list(range(n))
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
    wait_for(lambda: source.at_end, what="the end at 10x")
    elapsed = time.monotonic() - t0
    assert not source.playing
    # 2.997 s of recording at 10x is never played faster than 0.2997 s of the wall clock; a busy
    # machine can make it slower by any amount, so no upper bound here (the exact mapping of wall
    # time to position is the FakeWall test below)
    assert elapsed >= 1049 / RATE_HZ / 10
    cells = [m for topic, m, _ in seen if topic == topics.SERIAL_CELLS]
    assert [c.seq for c in cells] == list(range(1050)) and all(isinstance(c, CellsRecord) for c in cells)
    assert [c.axis_deg for c in cells] == pytest.approx([axis_at(k / RATE_HZ) for k in range(1050)])
    rows = cells_history(hub)                       # "now" is the end of the recording: all within 10 s
    assert rows["seq"].tolist() == list(range(1050))
    assert np.diff(rows["t_rx"]) == pytest.approx(1 / RATE_HZ, abs=1e-6)   # receive times as recorded
    assert hub.clock() == pytest.approx(rows["t_rx"][-1])
    truth = hub.history(topics.SIM_TRUTH)
    assert truth.size == 1050 and truth["axis"][-1] == pytest.approx(axis_at(1049 / RATE_HZ) + 1.0)
    assert truth["seq"].tolist() == list(range(1050))
    assert all(isinstance(m, TruthSample) for topic, m, _ in seen if topic == topics.SIM_TRUTH)
    status = hub.newest(topics.SERIAL_STATUS)
    assert isinstance(status, StatusRecord) and status.seq == 2 and status.camera == 0
    assert {topic for topic, _, _ in seen} == {topics.SERIAL_CELLS, topics.SIM_TRUTH, topics.SERIAL_STATUS, IMAGE[0]}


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
    assert n_cells(hub) == 1 + math.floor(source.position_s * RATE_HZ + 1e-9)


def test_the_replay_clock_advances_with_wall_time_times_speed(replay):
    wall = FakeWall()
    hub, source = replay(wall_clock=wall)
    source.start()
    assert seqs(hub) == [0]                          # paused at 0, the first instant delivered
    source.play()
    wall.t += 0.5
    wait_for(lambda: n_cells(hub) >= 176, what="the worker to play 0.5 s")     # the worker thread delivers
    assert source.position_s == pytest.approx(0.5)
    source.pause()                                   # the position stays at 0.5 s: nothing beyond it
    assert seqs(hub) == list(range(176))             # t = 0 .. 0.5 s inclusive
    source.speed = 2.0
    source.play()
    wall.t += 0.25                                   # 0.5 s more of the recording
    wait_for(lambda: n_cells(hub) >= 351, what="the worker to play 0.5 s at 2x")
    source.pause()
    assert n_cells(hub) == 351 and source.position_s == pytest.approx(1.0)
    wall.t += 0.5                                    # paused: the position stays
    source.speed = 10.0
    source.play()
    wall.t += 0.125                                  # 1.25 s of recording in 0.125 s of the wall clock
    wait_for(lambda: n_cells(hub) >= 788, what="the worker to play 1.25 s at 10x")
    assert source.position_s == 2.25
    source.pause()
    assert seqs(hub) == list(range(788))             # t <= 2.25 s
    source.play()
    wall.t += 0.0625                                 # 2.875 s: short of the end (2.997 s) ...
    assert source.position_s == 2.875 and not source.at_end
    wall.t += 0.015625                               # ... and past it: playing stops by itself at the end
    wait_for(lambda: source.at_end and not source.playing, what="the end")
    assert seqs(hub)[-1] == 1049 and source.position_s == pytest.approx(1049 / RATE_HZ)


def test_pause_stops_delivery_and_the_clock(replay):
    wall = FakeWall()
    hub, source = replay(wall_clock=wall)
    source.play()
    wall.t += 0.25
    source.pause()                                   # delivers everything up to the position, at once
    n, position, now = n_cells(hub), source.position_s, hub.clock()
    assert not source.playing and position == 0.25 and n == 1 + 87
    assert seqs(hub) == list(range(n))               # everything up to the position
    wall.t += 5.0                                    # time passes while paused: nothing moves
    time.sleep(0.05)                                 # (and the worker, were it running, would have had a turn)
    assert n_cells(hub) == n and source.position_s == position and hub.clock() == now
    source.play()
    wall.t += 0.125
    wait_for(lambda: n_cells(hub) >= n + 44, what="the worker to resume")
    source.pause()
    assert source.position_s == 0.375 and seqs(hub) == list(range(n + 44))   # no gap, no repeat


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
    assert cells_history(hub)["seq"].tolist() == list(range(6))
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
    rows = cells_history(hub)
    assert rows["seq"][-1] == 700 and source.position_s == pytest.approx(2.0)
    assert rows["seq"].tolist() == list(range(701))           # everything in the 10 s before 2 s
    assert hub.clock() == pytest.approx(rows["t_rx"][-1])
    last_second = cells_history(hub, 1.0)["seq"]
    assert abs(last_second[0] - 350) <= 1 and last_second[-1] == 700      # [1, 2] s
    assert hub.newest(topics.SERIAL_CELLS, 0).seq == 700
    assert hub.newest(topics.SERIAL_STATUS).seq == 1                       # the status of t = 1.5 s
    assert hub.history(topics.SIM_TRUTH)["axis"][-1] == pytest.approx(axis_at(2.0) + 1.0)

    source.seek(2.9)
    source.seek(1.0)                                          # back: nothing newer stays behind
    rows = cells_history(hub)
    assert rows["seq"].tolist() == list(range(351)) and hub.newest(topics.SERIAL_STATUS).seq == 0
    source.seek(0.25)                                         # before the first status: none
    assert hub.newest(topics.SERIAL_STATUS) is None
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


@pytest.mark.slow
def test_seek_in_a_long_recording_shows_the_ten_seconds_before(tmp_path):
    r = Recording.load(write_recording(tmp_path / "twelve.mcap", seconds=12.0, chunk_size=256 * 1024))
    hub = DataHub()
    source = ReplaySource(hub, r)
    try:
        source.seek(11.0)
        rows = cells_history(hub)
        now = hub.clock()
        assert rows["seq"][-1] == 11 * RATE_HZ
        assert abs(rows["seq"][0] - RATE_HZ) <= 1                 # from t = 1 s
        assert now - rows["t_rx"][0] <= HISTORY_S and rows.size == pytest.approx(HISTORY_S * RATE_HZ, abs=2)
        assert np.all(np.diff(rows["seq"]) == 1)
        assert hub.newest(topics.SERIAL_STATUS).seq == 10        # t = 10.5 s: in the window
        source.seek(10.5)
        rows = cells_history(hub)
        assert rows["seq"][-1] == round(10.5 * RATE_HZ) and abs(rows["seq"][0] - RATE_HZ // 2) <= 1
    finally:
        source.stop()


def test_playing_after_a_seek_continues_without_gaps_or_repeats(replay):
    hub, source = replay()
    seen = delivered(hub)
    source.seek(2.0)
    source.speed = 10.0
    source.play()
    wait_for(lambda: source.at_end, what="the end")
    assert [m.seq for _, m, _ in seen if isinstance(m, CellsRecord)] == list(range(701, 1050))
    assert seqs(hub) == list(range(1050))
    frame_ids = [m.frame_id for topic, m, _ in seen if topic == IMAGE[0]]
    assert frame_ids == list(range(24, 36))                   # frame 24 (t = 2.001 s) shown at the seek, once


def test_play_at_the_end_starts_again(replay):
    wall = FakeWall()
    hub, source = replay(wall_clock=wall)
    source.seek(99)
    assert source.at_end
    source.play()
    assert source.playing and source.position_s == 0.0
    wait_for(lambda: n_cells(hub) == 1, what="the first instant")
    wall.t += 0.125
    wait_for(lambda: n_cells(hub) >= 44, what="the worker to play 0.125 s")
    source.pause()
    assert seqs(hub) == list(range(44))               # from the start, t = 0 .. 0.125 s


# --- frames and links -------------------------------------------------------------------------

def test_a_replay_whose_camera_started_before_its_serial_link_opens_where_both_are(tmp_path):
    """On a busy machine the recorder may get camera frames before the serial link's first records,
    and the sensor's first records have no estimate yet: the replay opens on the first frame with
    motion at or after the first serial cells, estimate and valid axis, so the charts, the profile
    and the estimate are drawn with the picture, not an empty chart beside it."""
    offers = []
    for f in range(12):                                   # frames from 0 s, all with motion
        t = f / FPS
        pixels = np.full((IMAGE_SIZE, IMAGE_SIZE), f, np.uint8)
        flow = Flow.from_values(np.full(FLOW_SHAPE, 0.5, np.float32), 4)
        offers.append((t, Frame(f, Meta(f, round(t * 1e6), 1.0, 900.0, IMAGE_SIZE, IMAGE_SIZE, 0),
                                ImageRaw(IMAGE_SIZE, IMAGE_SIZE, pixels), flow, None)))
    for k in range(140, 350):          # the serial link from 0.4 s, its estimates from 0.45 s, valid from 0.6 s
        t = k / RATE_HZ
        offers.append((t, CellsRecord(k, round(t * 1e6), 0, 3 if t >= 0.6 else 0, (0.1,) * icd.N_DENDRITES,
                                      (0.2,) * icd.N_AXON, axis_at(t), rate_at(t))))
        if t >= 0.45:
            offers.append((t + 1e-4, EstimateRecord(k, round(t * 1e6), 3, 0b11, 2, 10.0, 20.0)))
    offers.sort(key=lambda o: o[0])
    recording = Recording.load(record(tmp_path / "camera-first.mcap", offers))
    opened = (recording.first_frame_ns - recording.start_ns) / 1e9
    assert opened == pytest.approx(8 / FPS, abs=1e-6)      # the first frame at or after 0.6 s
    hub = DataHub()
    source = ReplaySource(hub, recording).start()
    try:
        assert hub.count(topics.SERIAL_CELLS) > 0 and hub.count(topics.SERIAL_ESTIMATE) > 0
        assert hub.newest(IMAGE[0]).frame_id == 8 and hub.newest(topics.SERIAL_CELLS, key=0).axis_valid
    finally:
        source.stop()


def test_frames_arrive_as_frame_objects_with_image_flow_and_cells(replay):
    hub, source = replay()
    seen = delivered(hub)
    source.speed = 10.0
    source.play()
    wait_for(lambda: source.at_end, what="the end")
    frames = [(m, t) for topic, m, t in seen if topic == IMAGE[0]]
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
        assert (f.meta.width, f.meta.height, f.meta.camera) == (IMAGE_SIZE, IMAGE_SIZE, 0)
        assert t_rx - seen[0][2] == pytest.approx(t, abs=1e-6)     # stamped at its recorded receive time
    assert hub.take(IMAGE[0]).frame.frame_id == 35


def test_seek_and_step_show_the_frame_nearest_in_time(replay):
    hub, source = replay()
    source.seek(1.0)
    assert hub.take(IMAGE[0]).frame.frame_id == 12             # 1.001 s is nearer than 0.918 s
    source.seek(1.04)
    assert hub.take(IMAGE[0]).frame.frame_id == 12
    source.seek(1.05)                                         # 1.05 - 1.001 > 1.0843 - 1.05
    assert hub.take(IMAGE[0]).frame.frame_id == 13
    source.step(-1)
    received = hub.take(IMAGE[0])
    assert received.frame.frame_id == 13
    for _ in range(30):                                       # stepping through 1.08 s: frame 13 is not repeated
        source.step()
        received = hub.take(IMAGE[0])
        assert received is None or received.frame.frame_id == 14


def test_link_panel_shows_the_recorded_rates_on_pseudo_links(replay):
    wall = FakeWall()
    hub, source = replay(wall_clock=wall)
    source.start()
    source.speed = 5.0
    source.play()
    wall.t += 0.375                                           # 1.875 s of the recording
    wait_for(lambda: n_cells(hub) >= 657, what="the worker to play 1.875 s")
    source.pause()
    snaps = {s.name: s for s in hub.link_snapshots()}
    assert set(snaps) == {"serial", "udp"}
    serial, udp = snaps["serial"], snaps["udp"]
    assert serial.connected and udp.connected and "paused" in serial.status
    assert serial.messages_per_s == pytest.approx(RATE_HZ, abs=5)       # the recording's rate, at 5x
    assert serial.loss_percent == 0 and serial.last_seen_age_s < 0.01 and serial.bytes_per_s > RATE_HZ * 100
    assert udp.messages_per_s >= FPS - 1 and udp.last_seen_age_s < 1 / FPS + 0.01
    wall.t += 3.0
    time.sleep(0.05)
    assert not hub.link_snapshots()[0].stale()               # paused is not a dead link
    source.seek(2.0)                                          # rates are right straight after a seek
    snaps = {s.name: s for s in hub.link_snapshots()}
    assert snaps["serial"].messages_per_s == pytest.approx(RATE_HZ, abs=2)
    assert snaps["udp"].messages_per_s >= FPS - 1


def test_a_gap_in_the_recording_counts_as_lost(tmp_path):
    offers = [(k / RATE_HZ, CellsRecord(k, k * 2857, 0, 3, (0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, 1.0, 2.0))
              for k in list(range(50)) + list(range(60, 100))]
    source = ReplaySource(DataHub(), Recording.load(record(tmp_path / "gap.mcap", offers)))
    try:
        source.seek(1.0)
        serial = source.hub.link_snapshots()[0]
        assert serial.lost == 10 and serial.counters.get("malformed", 0) == 0 and n_cells(source.hub) == 90
    finally:
        source.stop()


def test_a_message_that_does_not_decode_counts_as_malformed(tmp_path):
    # written by hand: the recorder cannot write a message that does not decode
    path = tmp_path / "malformed.mcap"
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start()
        sid = w.register_schema("vs.SerialCells", "jsonschema", json.dumps(topics.SCHEMAS["vs.SerialCells"]).encode())
        ch = w.register_channel(topics.SERIAL_CELLS, "json", sid)
        for k in range(3):
            rec = CellsRecord(k, k * 2857, 0, 3, (0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, 1.0, 2.0)
            w.add_message(ch, 10**9 + k * 2_857_143, topics.encode_serial_cells(rec), k * 2857000, k)
        w.add_message(ch, 10**9 + 1_000_000, b"{not json", 0, 0)
        w.finish()
    source = ReplaySource(DataHub(), Recording.load(path))
    try:
        source.seek(1.0)
        serial = source.hub.link_snapshots()[0]
        assert serial.counters["malformed"] == 1 and serial.lost == 0 and n_cells(source.hub) == 3
    finally:
        source.stop()


# --- the timeline bar -------------------------------------------------------------------------

@pytest.fixture
def bar(qtbot, replay):
    from groundstation.monitor.timeline import TimelineBar
    wall = FakeWall()
    hub, source = replay(wall_clock=wall)
    source.start()
    widget = TimelineBar()
    qtbot.addWidget(widget)
    widget.attach(source)
    widget.show()
    qtbot.waitExposed(widget)
    return widget, hub, source, wall


def test_timeline_bar_shows_duration_and_position(bar):
    widget, hub, source, _ = bar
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
    widget, hub, source, wall = bar
    left = QtCore.Qt.MouseButton.LeftButton
    widget.speed_combo.setCurrentIndex(widget.speed_combo.findText("2x"))
    assert source.speed == 2.0
    qtbot.mouseClick(widget.play_button, left)
    assert source.playing
    wall.t += 0.125                                            # 0.25 s of the recording at 2x
    widget.refresh()
    assert widget.slider.value() == 250 and widget.play_button.text() == "Pause"     # ms
    qtbot.mouseClick(widget.play_button, left)
    assert not source.playing
    widget.refresh()
    assert widget.play_button.text() == "Play"
    newest = seqs(hub)[-1]
    assert newest == 87                                        # every record up to 0.25 s
    qtbot.mouseClick(widget.step_forward_button, left)
    assert seqs(hub)[-1] == newest + 1
    qtbot.mouseClick(widget.step_back_button, left)
    qtbot.mouseClick(widget.step_back_button, left)
    assert seqs(hub)[-1] == newest - 1
    assert widget.slider.value() == round(source.position_s * 1000)


def test_timeline_bar_keyboard_and_scrubbing(qtbot, bar):
    from PySide6 import QtCore
    widget, hub, source, _ = bar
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
    qtbot.waitUntil(lambda: source.position_s == pytest.approx(2.0), timeout=10_000)
    assert widget.time_label.text() == "2.0 / 3.0 s"
    widget.slider.setSliderPosition(2500)
    source.seek(0.5)                                          # e.g. the replay moving on meanwhile
    widget.refresh()
    assert widget.slider.value() == 2500
    widget.slider.setSliderDown(False)
    assert source.position_s == pytest.approx(2.5) and seqs(hub)[-1] == 875


def test_timeline_bar_without_a_replay_is_disabled(qtbot):
    from groundstation.monitor.timeline import TimelineBar
    widget = TimelineBar()
    qtbot.addWidget(widget)
    widget.refresh()
    assert not widget.play_button.isEnabled() and not widget.slider.isEnabled()
    assert widget.time_label.text() == "0.0 / 0.0 s"


# --- what the recorder was given, replayed -------------------------------------------------------

def _same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def _same_fields(a, b, names) -> bool:
    """Equal in these fields (the station's sensor-time stamp is not a field the sender sent)."""
    return all(_same(getattr(a, n), getattr(b, n)) for n in names if n != "sensor_time")


@pytest.mark.slow
def test_what_the_recorder_was_offered_replays_as_it_was_offered(tmp_path):
    """Serial cells of two cameras with and without estimates (NaN), fused estimates, both cameras'
    status, truth, raw and JPEG frames of both cameras with and without flow and cells, offered to
    the real recorder at known receive times: the replay hands the hub the same messages under the
    same topics, in the same order, with the same spacing in time."""
    import cv2
    rng = np.random.default_rng(7)
    offers = []
    t = time.monotonic()                 # receive times near the recorder's own clock, as its /link/stats use it
    for k in range(70):
        t += float(rng.uniform(0.001, 0.004))
        offers.append((t, CellsRecord(
            k, 2857 * k, k % 2, 0 if k % 5 == 0 else 3, tuple(rng.normal(size=icd.N_DENDRITES).tolist()),
            tuple(rng.normal(size=icd.N_AXON).tolist()), math.nan if k % 5 == 0 else float(rng.uniform(-90, 90)),
            math.nan if k % 7 == 0 else float(rng.uniform(-300, 300)))))
        if k % 2 == 1:
            t += 0.0002
            offers.append((t, EstimateRecord(k, 2857 * k, 0 if k % 9 == 0 else 3, 0b11 if k % 3 else 0b01, 2,
                                             math.nan if k % 9 == 0 else round(float(rng.uniform(-89, 89)), 2),
                                             math.nan if k % 9 == 0 else round(float(rng.uniform(-300, 300)), 1))))
        if k % 10 == 4:
            t += 0.0005
            offers.append((t, TruthSample(k, float(rng.uniform(-90, 90)), 60.0)))
        if k % 25 == 1:
            t += 0.0005
            offers.append((t, StatusRecord(k, 2857 * k, 1.25, 800 + k, 100 + k, k, k // 10, camera=k % 50 // 25)))
        if k % 10 == 9:
            f = k // 10
            t += 0.0005
            meta = Meta(100 + f, 2857 * k + 7, 1.0, 900.0, 32, 24, f % 2)
            cells = None if f == 3 else Cells(tuple(rng.normal(size=icd.N_DENDRITES).tolist()),
                                              tuple(rng.normal(size=icd.N_AXON).tolist()),
                                              math.nan if f == 1 else -12.5 * f, math.nan if f == 2 else 7.0 * f)
            if f == 4:
                ok, jpeg = cv2.imencode(".jpg", rng.integers(0, 256, (24, 32), dtype=np.uint8))
                image, flow = ImageJpeg(jpeg.tobytes()), None
            else:
                image = ImageRaw(32, 24, rng.integers(0, 256, (24, 32), dtype=np.uint8))
                flow = None if f == 5 else Flow(4, 0.125, 6, 8, (rng.integers(-500, 500, (2, 6, 8)) * 0.125)
                                                .astype(np.float32))
            offers.append((t, Frame(f, meta, image, flow, cells)))
    recording = Recording.load(record(tmp_path / "offered.mcap", offers, link_stats=True))
    assert recording.counts[topics.LINK_STATS] >= 1           # in the file, not played

    hub = DataHub()
    replayed = delivered(hub)
    wall = FakeWall()
    source = ReplaySource(hub, recording, wall_clock=wall)
    try:
        source.play()
        wall.t += 100.0                                       # past the end: the worker delivers it all
        wait_for(lambda: source.at_end, what="the end")
    finally:
        source.stop()

    assert [(topic, type(m)) for topic, m, _ in replayed] == [(topics.topic_of(m), type(m)) for _, m in offers]
    assert {topic for topic, _, _ in replayed} == {topics.SERIAL_CELLS, topics.SERIAL_ESTIMATE, topics.SERIAL_STATUS,
                                                   topics.SIM_TRUTH, IMAGE[0], IMAGE[1]}
    assert {m.camera for topic, m, _ in replayed if topic == topics.SERIAL_STATUS} == {0, 1}
    for (_, got, _), (_, sent) in zip(replayed, offers):
        if isinstance(sent, CellsRecord):
            assert _same_fields(got, sent, CellsRecord.__slots__), (got, sent)
        elif isinstance(sent, EstimateRecord):
            assert _same_fields(got, sent, EstimateRecord.__slots__), (got, sent)
        elif isinstance(sent, (StatusRecord, TruthSample)):
            assert got == sent
        else:
            assert got.frame_id == sent.frame_id and got.meta.t_us == sent.meta.t_us
            assert got.meta.camera == sent.meta.camera
            if sent.cells is None:
                assert got.cells is None
            else:
                assert _same_fields(got.cells, sent.cells, Cells.__slots__) and got.meta.seq == sent.meta.seq
            if isinstance(sent.image, ImageJpeg):
                assert isinstance(got.image, ImageJpeg) and got.image.data == sent.image.data
            else:
                assert np.array_equal(got.image.pixels, sent.image.pixels)
                assert (got.meta.width, got.meta.height) == (sent.image.width, sent.image.height)
            if sent.flow is None:
                assert got.flow is None
            else:
                assert (got.flow.stride, got.flow.scale, got.flow.h, got.flow.w) == (4, 0.125, 6, 8)
                assert np.array_equal(got.flow.values, sent.flow.values)
    assert sum(isinstance(m, Frame) and isinstance(m.image, ImageJpeg) for _, m, _ in replayed) == 1
    t_replayed = np.array([t_rx for _, _, t_rx in replayed])
    t_offered = np.array([t_rx for t_rx, _ in offers])
    assert t_replayed - t_replayed[0] == pytest.approx(t_offered - t_offered[0], abs=2e-9)     # the receive timing


def test_the_newest_status_stays_however_old_it_is(tmp_path):
    """A status older than the 10 s window a seek rebuilds is still the newest one the hub shows."""
    offers = [(k / 50, CellsRecord(k, k * 20_000, 0, 3, (0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, 1.0, 2.0))
              for k in range(600)]                                  # 12 s at 50 Hz
    offers.insert(26, (0.505, StatusRecord(25, 500_000, 1.5, 800, 120, 0, 0, camera=1)))
    source = ReplaySource(DataHub(), Recording.load(record(tmp_path / "one-status.mcap", offers)))
    try:
        source.seek(11.0)
        assert n_cells(source.hub) == 501                           # [1, 11] s
        assert source.hub.newest(topics.SERIAL_STATUS) == offers[26][1]
        source.seek(0.5)
        assert source.hub.newest(topics.SERIAL_STATUS) is None
    finally:
        source.stop()


# --- two cameras --------------------------------------------------------------------------------

LOST_CAMERA_1 = range(500, 505)         # camera 1's records the ARM never sent
LOST_ESTIMATES = range(700, 703)


def write_two_cameras(path, seconds: float = 3.0):
    """Two cameras as the v2 ARM and the daemon send them: per sensor frame k (t = k/350 s) camera 0's
    cells, camera 1's 20 us later and the fused estimate 20 us after that (but LOST_CAMERA_1 and
    LOST_ESTIMATES), truth with every frame, each camera's status once a second (camera 0 at s + 0.5,
    camera 1 at s + 0.6), 12 frames/s of each camera (camera 0's frame f at f/12 + 1 ms with every
    pixel f, camera 1's 1 ms later with every pixel 100 + f; frame_id one counter for both, 2f and
    2f + 1). Returns the offers [(t_rx, message)]."""
    events = []
    for k in range(round(seconds * RATE_HZ)):
        t = k / RATE_HZ
        for camera in (0, 1):
            if camera == 1 and k in LOST_CAMERA_1:
                continue
            events.append((t + 20e-6 * camera, CellsRecord(
                k, round(t * 1e6), camera, icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID, (0.5 * camera,) * icd.N_DENDRITES,
                (0.25,) * icd.N_AXON, axis_at(t) + 0.5 * camera, rate_at(t) * (-1) ** camera)))
        if k not in LOST_ESTIMATES:
            events.append((t + 40e-6, EstimateRecord(k, round(t * 1e6), 3, 0b11, 2, round(axis_at(t) + 0.25, 2),
                                                     round(rate_at(t), 1))))
        events.append((t + 50e-6, TruthSample(k, axis_at(t), rate_at(t))))
    for s in range(int(seconds)):
        for camera in (0, 1):
            t = s + 0.5 + 0.1 * camera
            events.append((t, StatusRecord(s, round(t * 1e6), 1.0 + camera, 800, 120 + s, 0, s, camera=camera)))
    for f in range(int(seconds * FPS)):
        for camera in (0, 1):
            t = f / FPS + 0.001 * (1 + camera)
            pixels = np.full((IMAGE_SIZE, IMAGE_SIZE), 100 * camera + f, np.uint8)
            flow = Flow.from_values(np.full(FLOW_SHAPE, 0.1 * (f + 1) * (1 + camera), np.float32), 4)
            events.append((t, Frame(2 * f + camera, Meta(f, round(t * 1e6), 1.0, 900.0, IMAGE_SIZE, IMAGE_SIZE, camera),
                                    ImageRaw(IMAGE_SIZE, IMAGE_SIZE, pixels), flow,
                                    Cells((0.5,) * icd.N_DENDRITES, (0.25,) * icd.N_AXON, axis_at(t) + camera, 1.0))))
    events.sort(key=lambda e: e[0])
    record(path, events, session={"test": "two cameras"})
    return events


@pytest.fixture(scope="module")
def two_cameras(tmp_path_factory):
    path = tmp_path_factory.mktemp("two") / "two.mcap"
    offers = write_two_cameras(path)
    return Recording.load(path), offers


def _expected_seqs(camera: int) -> list[int]:
    return [k for k in range(1050) if not (camera == 1 and k in LOST_CAMERA_1)]


def test_a_two_camera_recording_loads_with_both_cameras(two_cameras):
    recording, _ = two_cameras
    assert recording.cameras == [0, 1] and recording.has_estimate and recording.legacy_topics == []
    assert recording.counts[topics.SERIAL_CELLS] == 2 * 1050 - len(LOST_CAMERA_1)
    assert recording.counts[topics.SERIAL_ESTIMATE] == 1050 - len(LOST_ESTIMATES)
    for camera in (0, 1):
        frames = [f for f in recording.frames if f.camera == camera]
        assert [f.sequence for f in frames] == list(range(camera, 72, 2))
        assert all(f.image.topic == IMAGE[camera] and f.flow is not None and f.cells is not None for f in frames)


def test_playing_two_cameras_publishes_each_cameras_records_frames_and_status_and_the_estimates(two_cameras):
    recording, offers = two_cameras
    hub = DataHub()
    seen = delivered(hub)
    wall = FakeWall()
    source = ReplaySource(hub, recording, wall_clock=wall)
    try:
        source.play()
        wall.t += 100.0
        wait_for(lambda: source.at_end, what="the end")
    finally:
        source.stop()
    assert [(topic, m) for topic, m, _ in seen if not isinstance(m, Frame)] == \
        [(topics.topic_of(m), m) for _, m in offers if not isinstance(m, Frame)]
    for camera in (0, 1):
        cells = [m for topic, m, _ in seen if topic == topics.SERIAL_CELLS and m.camera == camera]
        assert [m.seq for m in cells] == _expected_seqs(camera) == seqs(hub, camera)
        assert hub.newest(topics.SERIAL_CELLS, camera).axis_deg == pytest.approx(axis_at(1049 / RATE_HZ) + 0.5 * camera)
        frames = [m for topic, m, _ in seen if topic == IMAGE[camera]]
        assert [f.frame_id for f in frames] == list(range(camera, 72, 2))
        assert all(f.meta.camera == camera and np.all(f.image.pixels == 100 * camera + f.meta.seq) for f in frames)
        assert frames[3].flow.values == pytest.approx(np.full(FLOW_SHAPE, 0.4 * (1 + camera)), rel=1e-3)
        assert hub.take(IMAGE[camera]).frame.frame_id == 70 + camera       # each camera its own mailbox
    assert hub.keys(topics.SERIAL_CELLS) == [0, 1] == hub.cameras()
    estimates = hub.history(topics.SERIAL_ESTIMATE)
    assert estimates["seq"].tolist() == [k for k in range(1050) if k not in LOST_ESTIMATES]
    assert estimates["cameras"][-1] == 0b11 and estimates["axis"][-1] == pytest.approx(axis_at(1049 / RATE_HZ) + 0.25,
                                                                                         abs=0.01)
    assert [m.camera for topic, m, _ in seen if topic == topics.SERIAL_STATUS] == [0, 1, 0, 1, 0, 1]
    serial = {s.name: s for s in hub.link_snapshots()}["serial"]
    assert serial.lost == len(LOST_CAMERA_1) + len(LOST_ESTIMATES)      # each camera's seq and the estimates'
    # the last second of the recording on the wire: per frame two CELLS v2 (72 bytes) and an ESTIMATE (22)
    assert serial.messages_per_s == pytest.approx(3 * RATE_HZ, abs=5)
    assert serial.bytes_per_s == pytest.approx(RATE_HZ * (2 * 72 + 22) + 2 * 26, rel=0.01)
    assert {s.name: s for s in hub.link_snapshots()}["udp"].lost == 0   # frame_id: one counter for both cameras
    assert "2 cameras" in source.describe()


def test_seek_in_two_cameras_rebuilds_each_cameras_history_and_shows_each_cameras_nearest_frame(two_cameras):
    recording, _ = two_cameras
    hub = DataHub()
    seen = delivered(hub)
    source = ReplaySource(hub, recording)
    try:
        source.seek(2.0)
        for camera in (0, 1):
            assert seqs(hub, camera) == [k for k in _expected_seqs(camera) if k <= 700 - camera]   # 1's 700: 20 us later
            assert cells_history(hub, camera=camera)["camera"].tolist() == [camera] * len(seqs(hub, camera))
        assert hub.history(topics.SERIAL_ESTIMATE)["seq"].tolist() == [k for k in range(700) if k not in LOST_ESTIMATES]
        assert hub.history(topics.SIM_TRUTH)["seq"][-1] == 699      # the truth of 700 comes 50 us after 2.0 s
        status = hub.newest(topics.SERIAL_STATUS)
        assert (status.camera, status.seq) == (1, 1)                 # camera 1's of t = 1.6 s, the newest
        assert hub.take(IMAGE[0]).frame.frame_id == 48 and hub.take(IMAGE[1]).frame.frame_id == 49   # t = 2.001, 2.002 s
        assert [topic for topic, _, _ in seen] == [IMAGE[0], IMAGE[1]]        # the sinks saw no history again
        serial = hub.link_snapshots()[0]
        assert serial.messages_per_s == pytest.approx(3 * RATE_HZ, abs=5)
        assert serial.lost == len(LOST_CAMERA_1)                    # camera 1's gap (1.43 s) lies in the window
        source.seek(1.48)                                           # back: frame 18 (1.501 s) is nearer than 17
        assert hub.take(IMAGE[0]).frame.frame_id == 36 and hub.take(IMAGE[1]).frame.frame_id == 37
        assert hub.newest(topics.SERIAL_STATUS).camera == 1 and hub.newest(topics.SERIAL_STATUS).seq == 0
        source.seek(1.401)                                          # before the gap
        assert hub.link_snapshots()[0].lost == 0 and seqs(hub, 1)[-1] == 490
    finally:
        source.stop()


def test_a_step_is_one_sensor_frame_of_both_cameras_and_the_estimate(two_cameras):
    recording, _ = two_cameras
    hub = DataHub()
    seen = delivered(hub)
    source = ReplaySource(hub, recording, open_on_first_frame=False)     # steps from the start
    try:
        source.start()
        assert seqs(hub, 0) == [0] and seqs(hub, 1) == []           # the first instant: camera 0's first record
        source.step()                                               # the rest of frame 0
        assert seqs(hub, 0) == [0] == seqs(hub, 1) and hub.history(topics.SERIAL_ESTIMATE)["seq"].tolist() == [0]
        source.step(2)
        assert seqs(hub, 0) == [0, 1, 2] == seqs(hub, 1)
        assert hub.history(topics.SERIAL_ESTIMATE)["seq"].tolist() == [0, 1, 2]
        assert source.position_s == pytest.approx(2 / RATE_HZ + 40e-6)       # the estimate of frame 2
        serial = [(topic, m.seq, getattr(m, "camera", None)) for topic, m, _ in seen
                  if topic in (topics.SERIAL_CELLS, topics.SERIAL_ESTIMATE)]
        assert serial[-3:] == [(topics.SERIAL_CELLS, 2, 0), (topics.SERIAL_CELLS, 2, 1), (topics.SERIAL_ESTIMATE, 2, None)]
        source.step(-1)
        assert seqs(hub, 0) == [0, 1] == seqs(hub, 1) and hub.history(topics.SERIAL_ESTIMATE)["seq"].tolist() == [0, 1]
        source.seek(1.43)                                           # camera 1's 500..504 are missing: 5 steps
        assert seqs(hub, 0)[-1] == 500 and seqs(hub, 1)[-1] == 499
        source.step(5)
        assert seqs(hub, 0)[-1] == 505 == seqs(hub, 1)[-1]
    finally:
        source.stop()


# --- the station's estimates --------------------------------------------------------------------------
def rotation_sums(axis_deg: float, rate_dps: float, rate_gain: float) -> tuple[float, ...]:
    """The ten gradient sums (gradient.SUM_NAMES order) of a camera turning at `rate_dps` about the
    equatorial axis at `axis_deg`, built by hand: a normal matrix M (a well-textured image), b = -M w
    for the rotation w in deg/frame (the estimator multiplies by fps and the rate gain), and a
    temporal energy 2 % above what the rotation explains."""
    w = np.array([math.cos(math.radians(axis_deg)), math.sin(math.radians(axis_deg)), 0.0]) * rate_dps / RATE_HZ / rate_gain
    m = np.array([[4e9, 1e8, 2e7], [1e8, 5e9, -3e7], [2e7, -3e7, 3e9]])
    b = -m @ w
    e = 1.02 * float(w @ m @ w)
    return (m[0, 0], m[1, 1], m[2, 2], m[0, 1], m[0, 2], m[1, 2], *b, e)


def station_recording(path, seconds: float):
    """`seconds` of 350 Hz CELLS of camera 0 carrying the gradient estimate of a known rotation
    (axis 30 deg, the rate ramping from 40 deg/s by 20 deg/s each second) and its ten sums; the
    dendrites a ramp across the cells whose one zero-crossing wanders (the paper's estimate)."""
    from sensor_core import PipelineConfig
    gain = PipelineConfig().calibration.gradient.rate_gain
    offers = []
    for k in range(round(seconds * RATE_HZ)):
        t = k / RATE_HZ
        rate = 40.0 + 20.0 * t
        offers.append((t, CellsRecord(k, round(t * 1e6), 0, icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID,
                                      tuple(1e4 * (i - 4.5 + float(np.sin(k / 50))) for i in range(icd.N_DENDRITES)),
                                      tuple([0.0] * icd.N_AXON), 30.0, rate, rotation_sums(30.0, rate, gain))))
    return record(path, offers)


def station_rows(hub) -> np.ndarray:
    return hub.history(topics.STATION_CELLS, math.inf, key=0)


def test_the_station_recomputes_the_other_estimator_of_every_replayed_record_and_verifies_its_own(tmp_path):
    from sensor_core import PipelineConfig
    from sensor_core.estimator import RotationEstimator
    from sensor_core.network import VSNetwork
    r = Recording.load(station_recording(tmp_path / "station.mcap", 1.0))
    hub = DataHub()
    source = ReplaySource(hub, r)
    try:
        source.seek(r.duration_s)
        rows, cells = station_rows(hub), cells_history(hub)
        assert rows["seq"].tolist() == cells["seq"].tolist() == list(range(350))
        assert np.array_equal(rows["t_rx"], cells["t_rx"])            # beside each record, at its receive time
        # the gradient estimate, which the records carry: recomputed on every 16th frame (and on the
        # first, until the records have shown which estimator they carry), it is the rotation the sums
        # were built from (the low-pass of a slow ramp lags by its time constant, 20 ms: 0.4 deg/s here)
        verified = rows[rows["seq"] % VERIFY_EVERY == 0]
        expected = 40.0 + 20.0 * verified["seq"] / RATE_HZ
        assert verified.size == 22 and np.all(np.abs(verified["gradient_rate"] - expected) < 0.5)
        assert np.allclose(verified["gradient_axis"], 30.0) and np.all(verified["gradient_flags"] & icd.FLAG_RATE_VALID)
        assert np.isnan(rows["gradient_rate"][rows["seq"] % VERIFY_EVERY != 0][1:]).all()
        assert np.all(rows["paper_flags"] & icd.FLAG_AXIS_VALID)             # the other one: every record
        # the paper's: the network and zero-crossing of each record's own dendrites
        config = PipelineConfig()
        network, estimator = VSNetwork(config.coupling, config.hsn_into_vs10), RotationEstimator(config.calibration)
        newest = hub.newest(topics.STATION_CELLS, key=0)
        assert newest.paper == estimator.estimate(network.couple(np.asarray(newest.record.dendrites)))
        assert newest.gradient is NOT_RECOMPUTED                           # frame 349: not one that verifies
        assert newest.primary == "gradient" and newest.sums and newest.record.seq == 349
    finally:
        source.stop()


def test_a_seek_recomputes_the_history_afresh_every_fourth_frame_but_in_the_last_second(tmp_path):
    from groundstation.recording.replay import SEEK_FULL_RATE_S, SEEK_THIN
    r = Recording.load(station_recording(tmp_path / "station.mcap", 3.0))
    straight = DataHub()                                    # every record delivered in order, as playing does
    source = ReplaySource(straight, r)
    source.start()
    source.step(len(r.step_events))
    source.stop()
    assert station_rows(straight)["seq"].tolist() == list(range(1050))
    hub = DataHub()
    source = ReplaySource(hub, r)
    try:
        source.start()
        arm = hub.arm
        source.seek(2.5)
        assert hub.arm is not arm and hub.arm.thin == 1                 # the history's own, then every frame
        rows, all_rows = station_rows(hub), station_rows(straight)
        newest = round(2.5 * RATE_HZ)
        full_from = newest - SEEK_FULL_RATE_S * RATE_HZ
        old, recent = rows[rows["seq"] < full_from], rows[rows["seq"] >= full_from]
        assert old.size > 100 and np.all(old["seq"] % SEEK_THIN == 0)
        assert recent["seq"].tolist() == list(range(int(full_from), newest + 1))
        verified = all_rows["seq"] % VERIFY_EVERY == 0
        assert np.all(all_rows["paper_flags"] & icd.FLAG_AXIS_VALID) and np.all(all_rows["gradient_flags"][verified])

        # the low-pass saw every frame of the history: each row is the one of a replay played straight
        def same_as_played_straight(rows):
            played = all_rows[np.searchsorted(all_rows["seq"], rows["seq"])]
            for name in topics.STATION_DTYPE.names[1:]:           # all but the receive time (the clock jumped)
                np.testing.assert_array_equal(rows[name], played[name], err_msg=name)

        same_as_played_straight(rows)
        source.step(3)                                                  # and on from there, every frame
        rows = station_rows(hub)
        assert rows["seq"].tolist()[-4:] == list(range(newest, newest + 4))
        same_as_played_straight(rows[-4:])
    finally:
        source.stop()


def test_a_recording_with_the_flight_controller_replays_its_mavlink_topics_and_the_fusion(tmp_path):
    """Gyro messages recorded beside the cells: the replay delivers /mavlink/HIGHRES_IMU as the link
    did, the station recomputes the gyro in the sensor's axes and the fused estimate from them."""
    import math
    from types import MappingProxyType

    from transports.mavlink_io import MavlinkMessage
    events = []
    for k in range(round(2.0 * RATE_HZ)):
        t = k / RATE_HZ
        events.append((t, CellsRecord(k, round(t * 1e6), 0, icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID,
                                      (0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, 30.0, 60.0)))
    for j in range(500):                                          # 250 Hz: a rotation of 60 deg/s about 30 deg
        t = j / 250 + 0.0005
        w = math.radians(60.0)
        fields = {"time_usec": 1000 + 4000 * j, "xgyro": -w * math.cos(math.radians(30.0)),
                  "ygyro": -w * math.sin(math.radians(30.0)), "zgyro": 0.0, "xacc": 0.0, "yacc": 0.0, "zacc": -9.8}
        events.append((t, MavlinkMessage("HIGHRES_IMU", 105, MappingProxyType(fields), 1, 1, j % 256)))
    events.sort(key=lambda e: e[0])
    path = record(tmp_path / "fc.mcap", events)
    hub = DataHub()
    source = ReplaySource(hub, Recording.load(path))
    try:
        seen = delivered(hub)
        source.speed = 10.0
        source.play()
        wait_for(lambda: source.at_end, what="the end")
    finally:
        source.stop()
    imu = [m for topic, m, _ in seen if topic == "/mavlink/HIGHRES_IMU"]
    assert len(imu) == 500 and imu[7].fields["time_usec"] == 1000 + 4000 * 7 and isinstance(imu[0], MavlinkMessage)
    gyro = hub.history(topics.STATION_GYRO, 10.0)
    assert gyro.size == 500 and np.allclose(gyro["axis"], 30.0, atol=1e-3) and np.allclose(gyro["rate"], 60.0, atol=1e-3)
    fused = hub.newest(topics.FUSION_ESTIMATE)
    assert fused is not None and fused.gyro_axis_deg == pytest.approx(30.0, abs=1e-3)
    assert "mavlink" in hub.links
