"""Sessions longer than 72 minutes (issue 19): the serial link's u32 t_us wraps every 71.6 minutes and
the sensor may reboot; the station unwraps each camera's clock once (`transports.sensor_time`) and
everything downstream (the hub's rows, the recorder's publish_time and JSON, `info`, replay and
export) reads one time line that never runs backwards, across a wrap, a wrap inside a burst of lost
records, a reboot, and two cameras whose clocks wrap apart. Files of an earlier release, whose JSON
has no unwrapped time, are unwrapped the same way when they are read.

Wraps are made in seconds: the records start just below 2³² µs (the stand-in's `--start-t-us`)."""

import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from groundstation import topics
from groundstation.recording import export
from groundstation.recording.commands import summarise
from groundstation.recording.replay import Recording, ReplaySource
from groundstation.streams.hub import DataHub
from support import wait_for
from test_replay import FakeWall, record
from transports import icd
from transports.codecs import CellsRecord, EstimateRecord, StatusRecord
from transports.sensor_time import LATE_US, REBOOT, WRAP, SensorClock, SensorClocks

M = 2**32
RATE_HZ = 350
PERIOD_US = 1e6 / RATE_HZ
ROOT = Path(__file__).resolve().parents[1]


def cells(seq: int, t_us: int, camera: int = 0) -> CellsRecord:
    return CellsRecord(seq % M, t_us % M, camera, 3, (float(seq % 100),) * icd.N_DENDRITES, (0.0,) * icd.N_AXON,
                       10.0, 20.0)


# --- the clock ---------------------------------------------------------------------------------

def test_a_wrap_continues_the_time_line_and_is_counted_once():
    clock = SensorClock()
    start = M - 1_000_000                                 # 1 s before the wrap
    got = [clock.stamp(start + round(k * PERIOD_US), k, k / RATE_HZ) for k in range(700)]     # 2 s
    t = [g.t_us for g in got]
    assert t == [start + round(k * PERIOD_US) for k in range(700)]       # exactly the sensor's time, unwrapped
    assert [g.event for g in got].count(WRAP) == 1 and clock.wraps == 1 and clock.reboots == 0
    assert {g.epoch for g in got} == {0}


def test_a_wrap_inside_a_burst_of_lost_records_is_a_wrap_not_a_reboot():
    clock = SensorClock()
    clock.stamp(M - 500_000, 10, 100.0)
    st = clock.stamp(2_500_000, 1060, 103.0)            # 3 s of records lost, the wrap among them
    assert (st.t_us, st.event, st.epoch) == (M + 2_500_000, WRAP, 0)
    assert st.seq == 1060


def test_a_reboot_starts_a_new_epoch_after_the_previous_one_and_never_runs_back():
    clock = SensorClock()
    for k in range(350):                                 # 1 s of the first boot, 10 s into it
        last = clock.stamp(10_000_000 + round(k * PERIOD_US), 3500 + k, 50.0 + k / RATE_HZ)
    st = clock.stamp(0, 0, last_rx := 50.0 + 350 / RATE_HZ + 4.0)      # 4 s later: the new boot's first record
    assert st.event == REBOOT and st.epoch == 1 and clock.reboots == 1
    assert st.t_us == pytest.approx(last.t_us + 4.0e6 + PERIOD_US, abs=2)  # placed by the station's clock
    nxt = clock.stamp(round(PERIOD_US), 1, last_rx + 1 / RATE_HZ)
    assert nxt.t_us - st.t_us == round(PERIOD_US) and nxt.epoch == 1 and nxt.seq == st.seq + 1
    # a reboot that lands "ahead" of the old boot's clock by far more than the station waited
    clock2 = SensorClock()
    clock2.stamp(3_000_000_000, 5, 1.0)
    assert clock2.stamp(1000, 0, 1.003).event == REBOOT


def test_a_late_record_keeps_its_own_time_and_the_newest_stays():
    clock = SensorClock()
    clock.stamp(M - 1000, 1, 1.0)
    clock.stamp(2000, 2, 1.003)                          # after the wrap
    late = clock.stamp(M - 500, 1, 1.004)                # a STATUS of a frame from before the wrap
    assert late.t_us == M - 500 and late.event == "" and clock.reboots == 0
    assert clock.stamp(4857, 3, 1.006).t_us == M + 4857
    assert LATE_US < 1_000_000                           # a reboot after a second is never taken for one


def test_seq_unwraps_too():
    clock = SensorClock()
    clock.stamp(0, M - 2, 0.0)
    assert [clock.stamp(round(k * PERIOD_US), (M - 2 + k) % M, k / RATE_HZ).seq for k in (1, 2, 3)] == [M - 1, M, M + 1]


# --- the hub and the recorder --------------------------------------------------------------------

def two_cameras_across_the_wrap(seconds: float = 3.0, lost=range(0), t0: float = 1000.0):
    """Offers of two cameras' CELLS (their clocks 0.5 s apart, so they wrap 0.5 s apart), STATUS once a
    second and the fused ESTIMATE, over a wrap of camera 0's clock at 1 s; the `lost` seqs never arrive."""
    starts = {0: M - 1_000_000, 1: M - 1_500_000}
    out = []
    for k in range(round(seconds * RATE_HZ)):
        t = t0 + k / RATE_HZ
        if k in lost:
            continue
        for camera, start in starts.items():
            out.append((t, cells(k, start + round(k * PERIOD_US), camera)))
        out.append((t + 1e-4, EstimateRecord(k, (starts[0] + round(k * PERIOD_US)) % M, 3, 3, 2, 1.0, 2.0)))
        if k % RATE_HZ == 100:
            for camera, start in starts.items():
                out.append((t + 2e-4, StatusRecord(k, (start + round(k * PERIOD_US)) % M, 1.0, 2850, 100, 0, k // 350,
                                                   camera)))
    return out, starts


def test_the_hub_keeps_each_cameras_rows_on_one_time_line():
    hub = DataHub(clock=lambda: 0.0)
    offers, starts = two_cameras_across_the_wrap()
    for t, m in offers:
        hub.publish(topics.topic_of(m), m, t)
    for camera, start in starts.items():
        rows = hub.history(topics.SERIAL_CELLS, math.inf, key=camera)
        assert rows["t_us"].tolist() == [start + round(k * PERIOD_US) for k in range(rows.size)]
        assert rows["t_us"][-1] > M
    assert hub.newest(topics.SERIAL_CELLS, key=0).t_us < 3_000_000           # the record keeps its wire value
    once = {"wraps": 1, "reboots": 0}
    assert hub.sensor_clocks.counts() == {0: once, 1: once, "estimate": once, "status 0": once, "status 1": once}


@pytest.fixture(scope="module")
def wrapped(tmp_path_factory):
    """Two cameras over the wrap, recorded by the real Recorder (which stamps what it is offered as
    the hub does), with a burst of 1 s of records lost across camera 1's wrap."""
    offers, starts = two_cameras_across_the_wrap(lost=range(300, 650))
    return record(tmp_path_factory.mktemp("wrap") / "wrap.mcap", offers), starts


def _messages(path, *wanted):
    with open(path, "rb") as f:
        return [(c.topic, m, json.loads(m.data)) for _, c, m in make_reader(f).iter_messages(topics=list(wanted))]


def test_a_recording_across_the_wrap_has_publish_times_that_never_decrease(wrapped):
    path, starts = wrapped
    got = _messages(path, topics.SERIAL_CELLS, topics.SERIAL_ESTIMATE, topics.SERIAL_STATUS)
    schema = topics.schema("vs.SerialCells")
    import jsonschema
    for topic in (topics.SERIAL_CELLS, topics.SERIAL_STATUS, topics.SERIAL_ESTIMATE):
        for camera in (0, 1) if topic != topics.SERIAL_ESTIMATE else (None,):
            mine = [(m, d) for t, m, d in got if t == topic and d.get("camera") == camera]
            publish = [m.publish_time for m, _ in mine]
            assert publish == sorted(publish) and len(mine) > 1
            assert all(m.publish_time == d["t_us_unwrapped"] * 1000 and d["t_us"] == d["t_us_unwrapped"] % M
                       and d["epoch"] == 0 for m, d in mine)
            assert max(d["t_us"] for _, d in mine) > M - 2_000_000 and min(d["t_us"] for _, d in mine) < 2_000_000
    for _, _, d in got[:20]:
        if "flags" in d and "dendrites" in d:
            jsonschema.validate(d, schema)
    events = [d for _, _, d in _messages(path, topics.RECORDER_EVENTS) if d["event"] == "sensor_clock_wrap"]
    assert sorted(e["clock"] for e in events) == ["0", "1", "estimate", "status 0", "status 1"]
    assert all(e["t_us_unwrapped"] == M + e["t_us"] for e in events)
    once = {"wraps": 1, "reboots": 0}
    assert summarise(path)["sensor_clock"] == {"0": once, "1": once, "estimate": once, "status 0": once,
                                               "status 1": once}


def played_to_the_end(path):
    """(hub, source): the recording replayed to its end (the caller stops the source)."""
    hub, wall = DataHub(), FakeWall()
    source = ReplaySource(hub, Recording.load(path), wall_clock=wall, open_on_first_frame=False)
    source.play()
    wall.t += 1000.0
    wait_for(lambda: source.at_end, what="the end")
    return hub, source


def test_replay_across_the_wrap_shows_one_time_line(wrapped):
    path, starts = wrapped
    hub, source = played_to_the_end(path)
    try:
        for camera, start in starts.items():
            rows = hub.history(topics.SERIAL_CELLS, math.inf, key=camera)
            assert (np.diff(rows["t_us"].astype(np.int64)) > 0).all() and rows["t_us"][-1] > M
            assert rows["t_us"].tolist() == [start + round(k * PERIOD_US) for k in rows["seq"].tolist()]
        source.seek(2.5)                                 # a history rebuilt after the wrap
        rows = hub.history(topics.SERIAL_CELLS, math.inf, key=0)
        assert rows["t_us"][-1] == starts[0] + round(rows["seq"][-1] * PERIOD_US) > M
    finally:
        source.stop()


def test_export_across_the_wrap_has_unwrapped_time_columns(wrapped, tmp_path):
    path, starts = wrapped
    export.export(path, "csv", tmp_path / "w.csv")
    with open(tmp_path / "w.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    cam0 = [r for r in rows if r["camera"] == "0"]
    publish = [float(r["publish_time [s]"]) for r in cam0]
    assert publish == sorted(publish) and publish[-1] > M / 1e6
    assert all(int(r["t_us_unwrapped [us]"]) % M == int(r["t_us [us]"]) and r["epoch"] == "0" for r in cam0)
    export.export(path, "npz", tmp_path / "w.npz")
    with np.load(tmp_path / "w.npz") as z:
        cam = z["serial_cells_camera"] == 1
        t = z["serial_cells_t_us_unwrapped"][cam]
        assert (np.diff(t) > 0).all() and t[-1] > M
        assert (z["serial_cells_publish_time"][cam] == t * 1000).all()


def test_a_file_of_an_earlier_release_is_unwrapped_when_it_is_read(tmp_path):
    """A recording whose JSON has no unwrapped time and whose publish_time folded at the wrap (what
    the previous release wrote): info, export and replay unwrap it from the receive times."""
    path = tmp_path / "old.mcap"
    start = M - 700_000
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("vs.SerialCells", "jsonschema", topics.schema_bytes("vs.SerialCells"))
        cid = w.register_channel(topics.SERIAL_CELLS, "json", sid)
        for k in range(700):
            t_us = (start + round(k * PERIOD_US)) % M
            d = json.loads(topics.encode_serial_cells(cells(k, t_us)))
            assert "t_us_unwrapped" not in d
            w.add_message(cid, log_time=10**18 + round(k * 1e9 / RATE_HZ), publish_time=t_us * 1000,
                          data=json.dumps(d).encode(), sequence=k)
        w.finish()
    assert summarise(path)["sensor_clock"] == {"0": {"wraps": 1, "reboots": 0}}
    export.export(path, "npz", tmp_path / "old.npz")
    with np.load(tmp_path / "old.npz") as z:
        assert z["serial_cells_t_us_unwrapped"].tolist() == [start + round(k * PERIOD_US) for k in range(700)]
        assert (np.diff(z["serial_cells_publish_time"]) > 0).all()
    hub, source = played_to_the_end(path)
    try:
        rows = hub.history(topics.SERIAL_CELLS, math.inf, key=0)
        assert rows["t_us"].tolist() == [start + round(k * PERIOD_US) for k in range(700)]
    finally:
        source.stop()


# --- the simulated sensor ------------------------------------------------------------------------

@pytest.mark.process
def test_the_simulated_sensor_wraps_and_reboots_on_demand_and_the_recording_holds_one_time_line(tmp_path):
    """`record --simulate --start-t-us N --reboot-after S`: the serial link's t_us wraps 0.7 s in and
    the sensor reboots at 2 s; every topic's publish_time never decreases, the file marks the wrap
    and the reboot, and until the reboot the serial and the UDP link's sensor times agree exactly
    (the UDP META's t_us is a u64)."""
    path = tmp_path / "sim.mcap"
    done = subprocess.run([sys.executable, "-m", "groundstation.cli", "record", "--simulate", "--start-t-us",
                           str(M - 700_000), "--reboot-after", "2", "--duration", "4", "-o", str(path)],
                          cwd=ROOT, capture_output=True, text=True, timeout=180)
    assert done.returncode == 0, done.stderr
    publish, serial, frames, events = {}, {}, {}, []
    with open(path, "rb") as f:
        for _, c, m in make_reader(f).iter_messages():
            if c.topic == topics.RECORDER_EVENTS:
                events.append(json.loads(m.data))
                continue
            if c.topic in (topics.LINK_STATS, topics.SIM_TRUTH) or c.topic.startswith(topics.MAVLINK_PREFIX):
                continue
            publish.setdefault(c.topic, []).append(m.publish_time)
            if c.topic == topics.SERIAL_CELLS:
                d = json.loads(m.data)
                serial[d["epoch"], d["seq"]] = d["t_us_unwrapped"]
            elif c.topic == topics.camera_topic(0, "cells"):
                d = json.loads(m.data)
                frames[d["epoch"], d["seq"]] = d["t_us_unwrapped"]
    for topic, times in publish.items():
        assert times == sorted(times), topic
    kinds = {(e["event"], e["clock"]) for e in events if e["event"] != "dropped"}
    assert {("sensor_clock_wrap", "0"), ("sensor_reboot", "0"), ("sensor_reboot", "frames 0")} <= kinds
    first_boot = [key for key in frames if key[0] == 0 and key in serial]
    assert len(first_boot) > 20 and all(frames[k] == serial[k] for k in first_boot)
    assert max(serial[k] for k in serial if k[0] == 0) > M                 # the wrap came before the reboot
    assert any(k[0] == 1 for k in serial)
    info = subprocess.run([sys.executable, "-m", "groundstation.cli", "info", str(path)], cwd=ROOT,
                          capture_output=True, text=True, timeout=60)
    assert "camera 0 1 wraps, 1 reboots" in info.stdout, info.stdout


@pytest.mark.process
def test_the_clock_options_are_checked():
    for argv, said in ((["--start-t-us", str(M)], "the sensor clock is a u32"),
                       (["--reboot-after", "0.5"], "a simulated reboot comes at least 1 s after the start")):
        done = subprocess.run([sys.executable, "-m", "groundstation.cli", "record", "--simulate", *argv, "-o", "x.mcap"],
                              cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and said in done.stderr, done.stderr
