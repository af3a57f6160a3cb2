"""Recording: the file holds the documented JSON and times, every message the recorder was offered is
in it in order or counted as dropped (and the count is in the file and in `info`), a killed recorder
loses only what came after its last flush and `recover` completes the file, a full disk stops
recording cleanly, the JSON messages validate against their registered schemas, and mcap's own
reader opens the complete files.

Most files here are written by the real `Recorder` fed directly with `offer(link, message, t_rx)`
and message objects from transports.codecs (what the link workers hand it), so the values, receive
times and timing are the test's own. One session records the simulated sensor end to end."""

import errno
import io
import json
import math
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from groundstation import topics
from groundstation.cli import main as cli_main
from groundstation.recording.export import export
from groundstation.streams.hub import DataHub
from groundstation.recording.recorder import FLUSH_PERIOD_S, Recorder
from groundstation.recording.commands import info, recover
from groundstation.streams.simulated import SimulatedConfig, SimulatedSource
from support import wait_for
from transports import icd
from transports.codecs import Cells, CellsRecord, Flow, Frame, ImageJpeg, ImageRaw, Meta, StatusRecord

ROOT = Path(__file__).resolve().parents[1]
MCAP_MAGIC = b"\x89MCAP0\r\n"
T_RX0 = 4096.0          # receive times (monotonic s) of the directly fed sessions: multiples of 1/4 s are
DT = 0.25               # exact in ns, so log_time = t_rx * 1e9 + one offset can be checked to the nanosecond


def messages(path, log_time_order=False):
    """Every message of a complete file, read with mcap's own reader (file order by default)."""
    with open(path, "rb") as fh:
        return [(channel, message, schema) for schema, channel, message
                in make_reader(fh).iter_messages(log_time_order=log_time_order)]


def of_topic(path, topic):
    return [m for ch, m, _ in messages(path) if ch.topic == topic]


def cells(seq: int, **kw) -> CellsRecord:
    fields = dict(t_us=seq * 2857, camera=0, flags=3, dendrites=(0.5,) * icd.N_DENDRITES, axon=(-0.25,) * icd.N_AXON,
                  axis_deg=1.0, rate_dps=2.0)
    fields.update(kw)
    return CellsRecord(seq, **fields)


class WallOffset:
    """Brackets the recorder's one wall-minus-monotonic offset (log_time = t_rx in ns + offset) by
    sampling both clocks before and after the Recorder is built."""

    def __enter__(self):
        self.wall0, self.mono0 = time.time_ns(), time.monotonic_ns()
        return self

    def __exit__(self, *exc):
        self.wall1, self.mono1 = time.time_ns(), time.monotonic_ns()

    def check(self, offset: int) -> int:
        assert self.wall0 - self.mono1 <= offset <= self.wall1 - self.mono0
        return offset


# --- the file format, literally ---------------------------------------------------------------

DENDRITES = tuple(k + 0.5 for k in range(icd.N_DENDRITES))           # 0.5 .. 12.5
AXON = tuple(-(k + 1) / 4 for k in range(icd.N_AXON))                # -0.25 .. -2.5
TINY_JPEG = b"\xff\xd8\xff\xd9"         # the recorder stores JPEG bytes as received; it never decodes them
SESSION_OFFERS = [
    ("truth", (1000, 20.0, 60.0)),
    ("serial", CellsRecord(1000, 2857, 0, 3, DENDRITES, AXON, math.nan, 60.5)),
    ("serial", StatusRecord(7, 1_000_000, 1.5, 2000, 128, 3, 1)),
    ("udp", Frame(5, Meta(500, 10_000, 1.0, 2000.0, 4, 2, 0),
                  ImageRaw(4, 2, np.arange(8, dtype=np.uint8).reshape(2, 4)),
                  Flow(2, 0.25, 1, 2, np.array([[[1.0, -0.5]], [[0.25, 2.0]]], np.float32)),
                  Cells(DENDRITES, AXON, 10.0, math.nan))),
    ("serial", CellsRecord(1001, 5714, 1, 1, AXON + (0.0, 1.0, 2.0), DENDRITES[:10], 12.25, math.nan)),
    ("udp", Frame(6, Meta(501, 93_333, 1.0, 2000.0, 0, 0, 0), ImageJpeg(TINY_JPEG), None,
                  Cells(DENDRITES, AXON, -3.5, 7.0))),
    ("serial", CellsRecord(1007, 20_000, 0, 3, DENDRITES, AXON, 45.0, -60.0)),        # 1002..1006 lost on the link
    ("udp", Frame(8, Meta(503, 176_666, 1.0, 2000.0, 4, 2, 0),
                  ImageRaw(4, 2, np.full((2, 4), 9, np.uint8)), None, Cells(DENDRITES, AXON, 0.0, 0.0))),
    ("truth", (1007, 21.0, 60.0)),
]


WALL_AT_START_NS = 1_700_000_000_000_000_000       # the clocks the recorder reads once, when it starts
MONO_AT_START_NS = 4_000_000_000_000                # (so log_time = t_rx in ns + 1_699_996_000_000_000_000)


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """SESSION_OFFERS offered to the real recorder at t_rx = T_RX0 + DT * i, by a recorder that read
    WALL_AT_START_NS and MONO_AT_START_NS as it started; returns the path."""
    path = tmp_path_factory.mktemp("session") / "session.mcap"
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(time, "time_ns", lambda: WALL_AT_START_NS)
        mp.setattr(time, "monotonic_ns", lambda: MONO_AT_START_NS)
        recorder = Recorder(path, session={"scene": "B", "note": "ünïcode"})
    for i, (link, message) in enumerate(SESSION_OFFERS):
        recorder.offer(link, message, T_RX0 + DT * i)
    assert recorder.stop() is None and recorder.dropped == 0
    assert (recorder.records, recorder.frames, recorder.written) == (3, 3, 13)
    return path


def test_the_recorders_clock_offset_is_taken_from_the_clocks_as_it_starts(tmp_path):
    """Without patched clocks: log_time - t_rx lies between the clock offsets read around the start."""
    with WallOffset() as clocks:
        recorder = Recorder(tmp_path / "offset.mcap")
    recorder.offer("serial", cells(0), T_RX0)
    assert recorder.stop() is None
    clocks.check(messages(tmp_path / "offset.mcap")[0][1].log_time - int(T_RX0 * 1e9))


def test_the_file_holds_the_documented_json_bytes_and_times(session):
    path = session
    D = "[0.5,1.5,2.5,3.5,4.5,5.5,6.5,7.5,8.5,9.5,10.5,11.5,12.5]"
    A = "[-0.25,-0.5,-0.75,-1.0,-1.25,-1.5,-1.75,-2.0,-2.25,-2.5]"
    expected = [   # (offer index, topic, schema, data, publish_time, sequence), in file order
        (0, "/sim/truth", "vs.SimTruth", b'{"seq":1000,"axis_deg":20.0,"rate_dps":60.0}', 0, 1000),
        (1, "/serial/cells", "vs.SerialCells",
         ('{"seq":1000,"t_us":2857,"camera":0,"flags":3,"dendrites":%s,"axon":%s,"axis_deg":null,"rate_dps":60.5}'
          % (D, A)).encode(), 2_857_000, 1000),
        (2, "/serial/status", "vs.SerialStatus",
         b'{"seq":7,"t_us":1000000,"gain":1.5,"exposure_us":2000,"mean_pixel":128,"can_errors":3,"uptime_s":1}',
         1_000_000_000, 7),
        (3, "/camera/image", "foxglove.RawImage",
         b'{"timestamp":{"sec":0,"nsec":10000000},"frame_id":"fisheye","width":4,"height":2,"encoding":"mono8",'
         b'"step":4,"data":"AAECAwQFBgc="}', 10_000_000, 5),
        # the FLOW section as on the wire: stride 2, 3 pad bytes, scale 0.25 (f32), h 1, w 2, then i16 raw
        (3, "/camera/flow", "", b"\x02\x00\x00\x00\x00\x00\x80\x3e\x01\x00\x02\x00\x04\x00\xfe\xff\x01\x00\x08\x00",
         10_000_000, 5),
        (3, "/camera/cells", "vs.CameraCells",
         ('{"frame_id":5,"seq":500,"t_us":10000,"dendrites":%s,"axon":%s,"axis_deg":10.0,"rate_dps":null}'
          % (D, A)).encode(), 10_000_000, 5),
        (4, "/serial/cells", "vs.SerialCells",
         b'{"seq":1001,"t_us":5714,"camera":1,"flags":1,"dendrites":[-0.25,-0.5,-0.75,-1.0,-1.25,-1.5,-1.75,-2.0,'
         b'-2.25,-2.5,0.0,1.0,2.0],"axon":[0.5,1.5,2.5,3.5,4.5,5.5,6.5,7.5,8.5,9.5],"axis_deg":12.25,"rate_dps":null}',
         5_714_000, 1001),
        (5, "/camera/image", "foxglove.CompressedImage",
         b'{"timestamp":{"sec":0,"nsec":93333000},"frame_id":"fisheye","format":"jpeg","data":"/9j/2Q=="}',
         93_333_000, 6),
        (5, "/camera/cells", "vs.CameraCells",
         ('{"frame_id":6,"seq":501,"t_us":93333,"dendrites":%s,"axon":%s,"axis_deg":-3.5,"rate_dps":7.0}'
          % (D, A)).encode(), 93_333_000, 6),
        (6, "/serial/cells", "vs.SerialCells",
         ('{"seq":1007,"t_us":20000,"camera":0,"flags":3,"dendrites":%s,"axon":%s,"axis_deg":45.0,"rate_dps":-60.0}'
          % (D, A)).encode(), 20_000_000, 1007),
        (7, "/camera/image", "foxglove.RawImage",
         b'{"timestamp":{"sec":0,"nsec":176666000},"frame_id":"fisheye","width":4,"height":2,"encoding":"mono8",'
         b'"step":4,"data":"CQkJCQkJCQk="}', 176_666_000, 8),
        (7, "/camera/cells", "vs.CameraCells",
         ('{"frame_id":8,"seq":503,"t_us":176666,"dendrites":%s,"axon":%s,"axis_deg":0.0,"rate_dps":0.0}'
          % (D, A)).encode(), 176_666_000, 8),
        (8, "/sim/truth", "vs.SimTruth", b'{"seq":1007,"axis_deg":21.0,"rate_dps":60.0}', 0, 1007),
    ]
    got = [(ch.topic, schema.name if schema else "", m.data, m.publish_time, m.sequence, m.log_time)
           for ch, m, schema in messages(path)]
    # log_time: the receive time on the wall clock, 1_700_000_096 s for t_rx = 4096 s, a message every 0.25 s
    assert got == [(topic, schema, data, publish, seq, 1_700_000_096_000_000_000 + i * 250_000_000)
                   for i, topic, schema, data, publish, seq in expected]
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    channels = {(ch.topic, summary.schemas[ch.schema_id].name if ch.schema_id else ""): ch
                for ch in summary.channels.values()}
    flow = channels[("/camera/flow", "")]
    assert flow.message_encoding == "vscd.flow" and flow.metadata == {"layout": topics.FLOW_LAYOUT}
    assert all(ch.message_encoding == "json" for key, ch in channels.items() if key[0] != "/camera/flow")
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
    assert set(metadata) == {"session"}
    assert set(metadata["session"]) == {"start_time_utc", "host", "python", "settings", "versions"}
    assert json.loads(metadata["session"]["settings"]) == {"scene": "B", "note": "ünïcode"}
    assert metadata["session"]["host"] == socket.gethostname()
    assert "mcap" in json.loads(metadata["session"]["versions"])


def validate_json_messages(path) -> set[str]:
    """Validate every JSON message against the jsonschema registered in the file; returns the schema names seen."""
    validators = {}
    n = 0
    for channel, message, schema in messages(path):
        if channel.message_encoding != "json":
            continue
        assert schema is not None and schema.encoding == "jsonschema"
        if schema.name not in validators:
            assert json.loads(schema.data) == topics.SCHEMAS[schema.name]
            validators[schema.name] = jsonschema.Draft202012Validator(json.loads(schema.data))
        validators[schema.name].validate(json.loads(message.data))
        n += 1
    assert n > 0
    return set(validators)


def test_json_messages_validate_against_their_registered_schemas(session):
    assert validate_json_messages(session) == {"vs.SimTruth", "vs.SerialCells", "vs.SerialStatus", "foxglove.RawImage",
                                                  "vs.CameraCells", "foxglove.CompressedImage"}
    # vs.LinkStats: the simulated session below; vs.RecorderEvent: the drop test


# --- info ---------------------------------------------------------------------------------------

def test_info_reports_channels_counts_rates_duration_gaps_and_drops(session, capsys):
    path = session
    out = io.StringIO()
    assert info(str(path), True, out) == 0
    summary = json.loads(out.getvalue())
    session_meta = summary.pop("metadata")["session"]
    assert summary == {
        "file": str(path), "complete": True, "stopped_by": "", "messages": 13, "duration_s": 2.0,
        "channels": {"/camera/cells": {"messages": 3, "schema": "vs.CameraCells", "rate_hz": 3.0},
                     "/camera/flow": {"messages": 1, "schema": "", "rate_hz": 0.0},
                     "/camera/image": {"messages": 3, "schema": "foxglove.RawImage", "rate_hz": 3.0},
                     "/serial/cells": {"messages": 3, "schema": "vs.SerialCells", "rate_hz": 2.4},
                     "/serial/status": {"messages": 1, "schema": "vs.SerialStatus", "rate_hz": 0.0},
                     "/sim/truth": {"messages": 2, "schema": "vs.SimTruth", "rate_hz": 1.0}},
        "sequence_gaps": {"serial_seq": 5, "camera_frame_id": 1}, "recorder_dropped": 0}
    assert json.loads(session_meta["settings"]) == {"scene": "B", "note": "ünïcode"}

    out = io.StringIO()
    assert info(str(path), False, out) == 0
    lines = [line.rstrip() for line in out.getvalue().splitlines()]
    assert lines[:8] == [
        f"{path}: complete",
        "  13 messages over 2.00 s; sequence gaps: serial 5, camera 1; dropped by the recorder: 0",
        "  /camera/cells           3 messages      3.0 Hz  vs.CameraCells",
        "  /camera/flow            1 messages      0.0 Hz",
        "  /camera/image           3 messages      3.0 Hz  foxglove.RawImage",
        "  /serial/cells           3 messages      2.4 Hz  vs.SerialCells",
        "  /serial/status          1 messages      0.0 Hz  vs.SerialStatus",
        "  /sim/truth              2 messages      1.0 Hz  vs.SimTruth"]
    assert re.fullmatch(r"  session: started \d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ on " + re.escape(socket.gethostname()),
                        lines[8]) and len(lines) == 9

    assert cli_main(["info", str(path), "--json"]) == 0               # the command line prints the same
    assert json.loads(capsys.readouterr().out)["sequence_gaps"] == {"serial_seq": 5, "camera_frame_id": 1}


# --- back pressure: a full queue drops, counts, and says so in the file ----------------------------

class StuckDisk:
    """An opener whose files, once `stick()` is called, hang in every write until `release()`: the
    recorder thread then hangs in its next flush and takes nothing from its queue."""

    def __init__(self):
        self._stuck = False
        self.hanging = threading.Event()
        self._released = threading.Event()

    def __call__(self, path, mode):
        disk = self

        class File:
            def __init__(self):
                self._fh = open(path, mode)

            def _wait(self):
                if disk._stuck and not disk._released.is_set():
                    disk.hanging.set()
                    assert disk._released.wait(60), "the test never released the disk"

            def write(self, data):
                self._wait()
                return self._fh.write(data)

            def flush(self):
                self._wait()
                return self._fh.flush()

            def __getattr__(self, name):
                return getattr(self._fh, name)

        return File()

    def stick(self):
        self._stuck = True

    def release(self):
        self._released.set()


def _frame(frame_id: int) -> Frame:
    return Frame(frame_id, Meta(frame_id, 1000 * frame_id, 1.0, 900.0, 4, 4, 0),
                 ImageRaw(4, 4, np.full((4, 4), frame_id, np.uint8)),
                 Flow(4, 0.5, 1, 1, np.ones((2, 1, 1), np.float32)),
                 Cells((0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, 5.0, 6.0))


def test_a_full_queue_drops_counts_and_the_count_is_in_the_file_and_in_info(tmp_path, capsys):
    capacity, extra = 16, 7
    path = tmp_path / "drops.mcap"
    disk = StuckDisk()
    recorder = Recorder(path, queue_capacity=capacity, opener=disk)
    disk.stick()
    assert disk.hanging.wait(30)            # the recorder thread hangs in its first flush (FLUSH_PERIOD_S after start)
    offered = []
    for i in range(capacity + extra):       # the first `capacity` fill the queue, the last `extra` are dropped
        link, message = ("serial", StatusRecord(i, i, 1.0, 900, 100, 0, i)) if i == 3 else \
            ("udp", _frame(i)) if i == 5 else ("serial", cells(i))
        recorder.offer(link, message, T_RX0 + DT * i)
        offered.append(message)
    assert recorder.dropped == extra
    disk.release()
    assert recorder.stop() is None
    assert recorder.dropped == extra and recorder.records == capacity - 2 and recorder.frames == 1

    in_file = [(ch.topic, m.sequence) for ch, m, _ in messages(path) if ch.topic != topics.RECORDER_EVENTS]
    expected = []
    for message in offered[:capacity]:                       # what was not dropped, in the order offered
        if isinstance(message, Frame):
            expected += [(t, message.frame_id) for t in (topics.CAMERA_IMAGE, topics.CAMERA_FLOW, topics.CAMERA_CELLS)]
        else:
            expected.append((topics.SERIAL_STATUS if isinstance(message, StatusRecord) else topics.SERIAL_CELLS,
                             message.seq))
    assert in_file == expected
    events = of_topic(path, topics.RECORDER_EVENTS)
    assert [m.data for m in events] == [b'{"event":"dropped","dropped":7}']    # even when stopped within 1 s
    assert "vs.RecorderEvent" in validate_json_messages(path)

    out = io.StringIO()
    assert info(str(path), True, out) == 0 and json.loads(out.getvalue())["recorder_dropped"] == extra
    out = io.StringIO()
    assert info(str(path), False, out) == 0 and "dropped by the recorder: 7\n" in out.getvalue()
    assert cli_main(["info", str(path)]) == 0 and "dropped by the recorder: 7" in capsys.readouterr().out
    with np.load(export(path, "npz", tmp_path / "drops.npz")) as z:          # and the export carries the event
        assert z["recorder_events_json"].tolist() == ['{"event":"dropped","dropped":7}']


def test_every_message_offered_is_in_the_file_or_counted_as_dropped(tmp_path):
    """Two link threads flood a small queue while every write of the file takes 20 ms: whatever the
    machine's speed, what is not in the file is counted, and what is in it kept each link's order."""

    class SlowDisk:
        def __init__(self, path, mode):
            self._fh = open(path, mode)

        def write(self, data):
            time.sleep(0.02)
            return self._fh.write(data)

        def __getattr__(self, name):
            return getattr(self._fh, name)

    path = tmp_path / "flood.mcap"
    recorder = Recorder(path, queue_capacity=64, opener=SlowDisk)
    n = 3000

    def link(camera):
        for k in range(n):
            recorder.offer("serial", cells(k, camera=camera), time.monotonic())

    threads = [threading.Thread(target=link, args=(camera,)) for camera in (0, 1)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert recorder.stop() is None
    records = [json.loads(m.data) for m in of_topic(path, topics.SERIAL_CELLS)]
    assert recorder.dropped > 0 and len(records) + recorder.dropped == 2 * n
    for camera in (0, 1):
        seqs = [r["seq"] for r in records if r["camera"] == camera]
        assert seqs == sorted(set(seqs))
    dropped_events = [json.loads(m.data)["dropped"] for m in of_topic(path, topics.RECORDER_EVENTS)]
    assert dropped_events[-1] == recorder.dropped and dropped_events == sorted(dropped_events)


# --- crash safety and recover ---------------------------------------------------------------------

class CountingFlushes:
    """An opener counting the recorder's flushes (mcap's Writer.flush ends with the file's flush())."""

    def __init__(self):
        self.flushes = 0

    def __call__(self, path, mode):
        owner = self

        class File:
            def __init__(self):
                self._fh = open(path, mode)

            def flush(self):
                self._fh.flush()
                owner.flushes += 1

            def __getattr__(self, name):
                return getattr(self._fh, name)

        return File()


def test_recover_completes_a_file_left_by_a_writer_that_stopped_after_a_flush(tmp_path, capsys):
    """The bytes on disk after a flush are what a kill -9 leaves: copy them while the recorder runs."""
    path, cut, out = tmp_path / "live.mcap", tmp_path / "cut.mcap", tmp_path / "whole.mcap"
    disk = CountingFlushes()
    recorder = Recorder(path, session={"scene": "A"}, opener=disk)
    before = [("serial", cells(k)) for k in range(40)] + [("udp", _frame(1)), ("truth", (39, 10.0, 60.0))]
    for i, (link, message) in enumerate(before):
        recorder.offer(link, message, T_RX0 + DT * i)
    wait_for(lambda: recorder.written == 40 + 3 + 1, what="the recorder to take every message")
    flushes = disk.flushes
    wait_for(lambda: disk.flushes > flushes, what="a flush after the last message")
    shutil.copy(path, cut)
    for k in range(40, 60):                                   # after the "kill": never in the cut file
        recorder.offer("serial", cells(k), T_RX0 + DT * (k + 2))
    assert recorder.stop() is None
    assert cut.read_bytes()[-8:] != MCAP_MAGIC                # no footer: mcap's reader would need the summary

    out_text = io.StringIO()
    assert info(str(cut), False, out_text) == 0 and "TRUNCATED" in out_text.getvalue().splitlines()[0]
    out_text = io.StringIO()
    assert info(str(cut), True, out_text) == 0
    truncated = json.loads(out_text.getvalue())
    assert truncated["complete"] is False and truncated["stopped_by"] and truncated["messages"] == 44

    capsys.readouterr()
    assert recover(str(cut), str(out)) == 0
    assert capsys.readouterr().out.startswith(f"recovered 44 messages from {cut} into {out}")
    got = messages(out)                                        # mcap's own reader, which needs a complete file
    assert [json.loads(m.data)["seq"] for ch, m, _ in got if ch.topic == topics.SERIAL_CELLS] == list(range(40))
    assert [(ch.topic, m.sequence) for ch, m, _ in got if ch.topic.startswith("/camera")] == \
        [(topics.CAMERA_IMAGE, 1), (topics.CAMERA_FLOW, 1), (topics.CAMERA_CELLS, 1)]
    assert [m.data for ch, m, _ in got if ch.topic == topics.SIM_TRUTH] == \
        [b'{"seq":39,"axis_deg":10.0,"rate_dps":60.0}']
    original = {(ch.topic, m.log_time, m.publish_time, m.sequence, m.data) for ch, m, _ in messages(path)}
    assert {(ch.topic, m.log_time, m.publish_time, m.sequence, m.data) for ch, m, _ in got} <= original
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert summary.statistics.message_count == 44
    flow = next(ch for ch in summary.channels.values() if ch.topic == topics.CAMERA_FLOW)
    assert flow.message_encoding == topics.FLOW_ENCODING and flow.metadata == {"layout": topics.FLOW_LAYOUT}
    assert json.loads(metadata["session"]["settings"]) == {"scene": "A"}
    assert metadata["recovered"]["from"] == str(cut) and metadata["recovered"]["stopped_by"] != "complete"


def _one_sentence(err: str, prefix: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(prefix), err
    return lines[0]


def test_recover_refuses_the_same_file_and_a_missing_input(session, tmp_path, capsys):
    path = session
    copy = tmp_path / "rec.mcap"
    shutil.copy(path, copy)
    data = copy.read_bytes()
    capsys.readouterr()
    for same in (str(copy), str(tmp_path / "." / "sub" / ".." / "rec.mcap")):
        assert recover(str(copy), same) == 2
        assert "another file" in _one_sentence(capsys.readouterr().err, "groundstation recover: ")
        assert cli_main(["recover", str(copy), "-o", same]) == 2
        _one_sentence(capsys.readouterr().err, "groundstation recover: ")
    assert copy.read_bytes() == data                           # untouched

    missing, out = tmp_path / "missing.mcap", tmp_path / "out.mcap"
    assert recover(str(missing), str(out)) == 2
    assert "no such file" in _one_sentence(capsys.readouterr().err, "groundstation recover: ")
    assert cli_main(["recover", str(missing), "-o", str(out)]) == 2
    _one_sentence(capsys.readouterr().err, "groundstation recover: ")
    assert not out.exists()                                    # nothing written for a missing input


KILLED_CHILD = r"""
import sys, time
from groundstation.recording.recorder import Recorder
from transports.codecs import CellsRecord

t_rx = []                          # the receive time (ns) of every record offered, by seq


class ReportingFile:
    # the recorder's file, reporting each completed flush: mcap's Writer.flush() ends with flush(),
    # after the chunk's bytes were written; the recorder's `records` are then all in the file
    def __init__(self, path, mode):
        self._fh = open(path, mode)

    def flush(self):
        self._fh.flush()
        n = recorder.records if recorder is not None else 0
        print("flushed", time.monotonic_ns(), n, t_rx[n - 1] if n else 0, flush=True)

    def __getattr__(self, name):
        return getattr(self._fh, name)


recorder = None
recorder = Recorder(sys.argv[1], opener=ReportingFile)
t0 = time.monotonic()
k = 0
while True:                        # a serial link at 350 records/s
    now = time.monotonic_ns()
    t_rx.append(now)
    recorder.offer("serial", CellsRecord(k, k * 2857, 0, 3, (0.5,) * 13, (0.25,) * 10, 1.0, 2.0), now / 1e9)
    k += 1
    time.sleep(max(0.0, t0 + k / 350 - time.monotonic()))
"""


def test_a_killed_recorder_loses_only_what_followed_its_last_flush_and_recover_completes_it(tmp_path):
    """The claim: what the recorder had written before its last flush survives kill -9 and `recover`.
    The loss in receive time is then the time since that flush (FLUSH_PERIOD_S, 0.5 s, when the
    recorder thread is scheduled on time) plus how far the recorder was behind at it (its backlog:
    records received but not yet taken from its queue). On an idle machine that is < 0.5 s + a few
    ms; on a loaded one neither term has a bound the test could honestly assert, so the test checks
    the exact form, which no timing can break: the child reports each completed flush with the
    number of records the recorder had taken, and every one of them is in the recovered file, in
    order and without gaps."""
    path, out = tmp_path / "killed.mcap", tmp_path / "recovered.mcap"
    proc = subprocess.Popen([sys.executable, "-c", KILLED_CHILD, str(path)], cwd=ROOT, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    reports = []

    def read_reports():
        for line in proc.stdout:
            reports.append(line.split())

    reader = threading.Thread(target=read_reports, daemon=True)
    reader.start()
    try:
        wait_for(lambda: sum(1 for r in list(reports) if len(r) == 4 and int(r[2]) > 0) >= 2 or proc.poll() is not None,
                 timeout=60, what="two flushes holding records")
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(FLUSH_PERIOD_S * 0.6)        # kill between two flushes (any moment would do for the claim)
        killed_at = time.monotonic_ns()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait(10)
    reader.join(10)
    flushes = [(int(t), int(n), int(t_newest)) for word, t, n, t_newest in (r for r in reports if len(r) == 4)]
    assert len(flushes) >= 2
    t_flush, flushed, t_newest_flushed = flushes[-1]
    assert path.read_bytes()[-8:] != MCAP_MAGIC               # killed: no footer

    assert recover(str(path), str(out)) == 0
    seqs = [json.loads(m.data)["seq"] for ch, m, _ in messages(out) if ch.topic == topics.SERIAL_CELLS]
    since_flush, backlog = (killed_at - t_flush) / 1e9, (t_flush - t_newest_flushed) / 1e9
    assert seqs == list(range(len(seqs))) and len(seqs) >= flushed, (
        f"{len(seqs)} records recovered, {flushed} were flushed {since_flush:.3f} s before the kill "
        f"(the recorder {backlog:.3f} s behind then)")


class FullDisk:
    """An opener whose file accepts `limit` bytes, then fails like a full disk; counts flushes."""

    def __init__(self, limit):
        self.limit = limit
        self.flushes = 0

    def __call__(self, path, mode):
        owner = self
        left = [self.limit]

        class File:
            def __init__(self):
                self._fh = open(path, mode)

            def write(self, data):
                if len(data) > left[0]:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
                left[0] -= len(data)
                return self._fh.write(data)

            def flush(self):
                self._fh.flush()
                owner.flushes += 1

            def __getattr__(self, name):
                return getattr(self._fh, name)

        return File()


def test_full_disk_stops_recording_cleanly_and_the_links_keep_running(tmp_path):
    path = tmp_path / "full.mcap"
    hub = DataHub()
    disk = FullDisk(limit=1_000_000)
    recorder = Recorder(path, hub, opener=disk)
    rng = np.random.default_rng(0)
    for k in range(100):                           # the links' workers call the hub, the hub the recorder
        hub.on_serial(cells(k))
    wait_for(lambda: recorder.records == 100, what="the recorder to take the first records")
    flushes = disk.flushes
    wait_for(lambda: disk.flushes > flushes, what="a flush holding the first records")
    k = 100
    deadline = time.monotonic() + 30
    while recorder.running and time.monotonic() < deadline:      # noisy images fill the disk in a few flushes
        pixels = rng.integers(0, 256, (240, 240), dtype=np.uint8)
        hub.on_udp(Frame(k, Meta(k, k, 1.0, 900.0, 240, 240, 0), ImageRaw(240, 240, pixels)))
        hub.on_serial(cells(k))
        k += 1
        time.sleep(0.002)
    assert not recorder.running and "No space left" in recorder.error and recorder.error.count("\n") == 0
    count = hub.cells.count
    hub.on_serial(cells(k))                        # offering to a stopped recorder neither raises nor blocks
    assert hub.cells.count == count + 1
    assert recorder.stop() == recorder.error

    out = tmp_path / "full-recovered.mcap"
    assert recover(str(path), str(out)) == 0
    seqs = [json.loads(m.data)["seq"] for m in of_topic(out, topics.SERIAL_CELLS)]
    assert seqs == list(range(len(seqs))) and len(seqs) >= 100         # complete up to the last flush


def test_bad_paths_give_one_sentence(tmp_path, capsys):
    with pytest.raises(ValueError, match="cannot record to") as exc:
        Recorder(tmp_path / "no" / "such" / "dir.mcap")
    assert str(exc.value).count("\n") == 0
    assert info(str(tmp_path / "missing.mcap"), False) == 2
    assert "no such file" in _one_sentence(capsys.readouterr().err, "groundstation info: ")
    assert cli_main(["info", str(tmp_path / "missing.mcap"), "--json"]) == 2
    _one_sentence(capsys.readouterr().err, "groundstation info: ")


# --- the simulated sensor, end to end -------------------------------------------------------------

@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """The simulated sensor (the stand-in in its own process, 350 records/s over a pty, frames over
    UDP) recorded until the file holds 700 records, 20 frames and a /link/stats message."""
    path = tmp_path_factory.mktemp("rec") / "simulated.mcap"
    hub = DataHub()
    received = []
    hub.recorders.append(lambda link, m, t: received.append(m.seq) if isinstance(m, CellsRecord) else None)
    source = SimulatedSource(hub, SimulatedConfig(scene="B"))
    recorder = Recorder(path, hub, session={"test": "simulated"})
    source.start()
    try:
        wait_for(lambda: recorder.records >= 700 and recorder.frames >= 20 and recorder.elapsed_s > 1.5
                 or not recorder.running, timeout=60, what="700 records and 20 frames")
    finally:
        source.stop()
        error = recorder.stop()
    return path, received, source, recorder, error


def test_a_simulated_session_holds_every_record_in_order(simulated):
    path, received, source, recorder, error = simulated
    assert error is None and recorder.dropped == 0
    seqs = [json.loads(m.data)["seq"] for m in of_topic(path, topics.SERIAL_CELLS)]
    assert len(seqs) >= 700 and len(seqs) == recorder.records
    assert seqs == received                                      # every record that arrived, in order
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))     # and nothing was lost on the way
    sent = source.standin.counters                               # ... of what the ARM stage sent:
    assert sent["serial_write_errors"] == 0 and len(seqs) == sent["cells_records"]   # stopping drains first


def test_a_simulated_session_opens_with_the_standard_reader(simulated):
    path, _, _, recorder, _ = simulated
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        counts = {}
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert summary.statistics.message_count == sum(counts.values()) == recorder.written
    assert {topics.SERIAL_CELLS, topics.SERIAL_STATUS, topics.CAMERA_CELLS, topics.CAMERA_IMAGE, topics.CAMERA_FLOW,
            topics.LINK_STATS, topics.SIM_TRUTH} <= set(counts)
    assert counts[topics.SERIAL_CELLS] == recorder.records and counts[topics.CAMERA_IMAGE] == recorder.frames
    flow_channel = next(ch for ch in summary.channels.values() if ch.topic == topics.CAMERA_FLOW)
    assert flow_channel.message_encoding == topics.FLOW_ENCODING and "stride" in flow_channel.metadata["layout"]
    assert json.loads(metadata["session"]["settings"]) == {"test": "simulated"}
    assert {"vs.SerialCells", "foxglove.RawImage", "vs.CameraCells", "vs.LinkStats", "vs.SimTruth"} <= \
        validate_json_messages(path)
    stats = [json.loads(m.data) for m in of_topic(path, topics.LINK_STATS)]
    assert stats and all(s["recorder_dropped"] == 0 and {"udp", "serial"} <= set(s["links"]) for s in stats)


def test_a_message_the_recorder_cannot_encode_is_counted_as_dropped_and_the_rest_is_kept(tmp_path):
    path = tmp_path / "nan-truth.mcap"
    recorder = Recorder(path)
    recorder.offer("truth", (1, math.nan, 60.0), 1.0)        # the JSON has no NaN: not encodable
    recorder.offer("truth", (2, 20.0, 60.0), 1.1)
    assert recorder.stop() is None and recorder.dropped == 1
    kept = [json.loads(m.data) for ch, m, _ in messages(path) if ch.topic in (topics.SIM_TRUTH, topics.RECORDER_EVENTS)]
    assert kept == [{"seq": 2, "axis_deg": 20.0, "rate_dps": 60.0}, {"event": "dropped", "dropped": 1}]
