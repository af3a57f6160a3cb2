"""Recording: every record that arrives is in the file, in order; a killed recorder loses at most
the last second and `recover` completes the file; a full disk stops recording cleanly; the JSON
messages validate against their registered schemas; standard readers open the files."""

import errno
import json
import os
import signal
import subprocess
import sys
import time

import jsonschema
import pytest
from mcap.reader import make_reader

from groundstation import topics
from groundstation.hub import DataHub
from groundstation.mcap_io import scan
from groundstation.recorder import Recorder
from groundstation.recording_cli import info, recover, summarise
from groundstation.sources import SimulatedConfig, SimulatedSource
from transports.codecs import CellsRecord


@pytest.fixture(scope="module")
def five_seconds(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "five.mcap"
    hub = DataHub()
    received = []
    hub.recorders.append(lambda link, m, t: received.append(m.seq) if isinstance(m, CellsRecord) else None)
    source = SimulatedSource(hub, SimulatedConfig(scene="B"))
    recorder = Recorder(path, hub, session={"test": "five seconds"})
    source.start()
    time.sleep(5.0)
    source.stop()
    error = recorder.stop()
    return path, received, source, recorder, error


def test_five_second_recording_holds_every_record_in_order(five_seconds):
    path, received, source, recorder, error = five_seconds
    assert error is None and recorder.dropped == 0
    seqs = [json.loads(m.data)["seq"] for m in scan(path) if m.topic == topics.SERIAL_CELLS]
    assert len(seqs) > 5 * 100          # the in-process simulator's rate depends on the machine (140-350/s)
    assert seqs == received                                      # every record that arrived, in order
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))     # and nothing was lost on the way
    sent = source.standin.counters                               # ... of what the ARM stage sent:
    assert sent["serial_write_errors"] == 0 and len(seqs) == sent["cells_records"]   # stopping drains first


def test_recording_is_complete_and_opens_with_the_standard_reader(five_seconds):
    path = five_seconds[0]
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        topics_seen = {ch.topic for ch in summary.channels.values()}
        n = sum(1 for _ in reader.iter_messages(topics=[topics.CAMERA_IMAGE]))
    assert {topics.SERIAL_CELLS, topics.SERIAL_STATUS, topics.CAMERA_CELLS, topics.CAMERA_IMAGE, topics.CAMERA_FLOW,
            topics.LINK_STATS, topics.SIM_TRUTH} <= topics_seen
    assert n > 100
    flow_channel = next(ch for ch in summary.channels.values() if ch.topic == topics.CAMERA_FLOW)
    assert flow_channel.message_encoding == topics.FLOW_ENCODING and "stride" in flow_channel.metadata["layout"]
    s = summarise(str(path))
    assert s["complete"] and s["sequence_gaps"]["serial_seq"] == 0 and "session" in s["metadata"]


def test_json_messages_validate_against_their_registered_schemas(five_seconds):
    path = five_seconds[0]
    validators = {}
    checked = 0
    s = scan(path)
    for m in s:
        if m.message_encoding != "json":
            continue
        if m.schema not in validators:
            schema = next(sc for sc in s.schemas.values() if sc.name == m.schema)
            assert schema.encoding == "jsonschema"
            validators[m.schema] = jsonschema.Draft202012Validator(json.loads(schema.data))
        validators[m.schema].validate(json.loads(m.data))
        checked += 1
    assert checked > 2000 and {"vs.SerialCells", "foxglove.RawImage", "vs.CameraCells"} <= set(validators)


def test_killed_recorder_loses_at_most_the_last_second_and_recover_completes_it(tmp_path):
    path, out = tmp_path / "killed.mcap", tmp_path / "recovered.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "record", "--simulate", "--scene", "B",
                             "-o", str(path), "--duration", "60"], stderr=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and (not path.exists() or path.stat().st_size < 2_000_000):
            time.sleep(0.1)
        time.sleep(2.0)
        killed_at_ns = time.time_ns()
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(10)
    s = summarise(str(path))
    assert not s["complete"]
    assert recover(str(path), str(out)) == 0
    recovered = [m for m in scan(out) if m.topic == topics.SERIAL_CELLS]
    assert summarise(str(out))["complete"]
    last_ns = recovered[-1].log_time
    assert killed_at_ns - last_ns < 1.0e9, f"lost {(killed_at_ns - last_ns) / 1e9:.2f} s"
    seqs = [json.loads(m.data)["seq"] for m in recovered]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))


class FullDisk:
    """A file that accepts `limit` bytes, then fails like a full disk."""

    def __init__(self, path, mode, limit=3_000_000):
        self._fh = open(path, mode)
        self.left = limit

    def write(self, data):
        if len(data) > self.left:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.left -= len(data)
        return self._fh.write(data)

    def __getattr__(self, name):
        return getattr(self._fh, name)


def test_full_disk_stops_recording_cleanly_and_the_rest_keeps_running(tmp_path):
    path = tmp_path / "full.mcap"
    hub = DataHub()
    source = SimulatedSource(hub, SimulatedConfig(scene="B")).start()
    recorder = Recorder(path, hub, opener=FullDisk)
    deadline = time.monotonic() + 10
    while recorder.running and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not recorder.running and "No space left" in recorder.error
    count = hub.cells.count
    time.sleep(0.3)
    assert hub.cells.count > count                     # the monitor's data keeps flowing
    source.stop()
    assert recorder.stop() == recorder.error
    held = [m for m in scan(path) if m.topic == topics.SERIAL_CELLS]
    assert len(held) > 100                               # complete up to the last flush
    assert recover(str(path), str(tmp_path / "full-recovered.mcap")) == 0


def test_bad_paths_give_one_sentence(tmp_path, capsys):
    with pytest.raises(ValueError, match="cannot record to"):
        Recorder(tmp_path / "no" / "such" / "dir.mcap")
    assert info(str(tmp_path / "missing.mcap"), False) == 2
    assert "no such file" in capsys.readouterr().err
