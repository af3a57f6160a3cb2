"""The CAN bus as the station keeps it (issue 18): each camera's cell sets, as they crossed its bus,
are a topic of the hub (`/can/<i>/cells`), recorded at full rate, replayed, exported, and checked
against the ARM's serial dendrites of the same frames, which must agree to the serial record's
precision (1/128 of a cell unit in ICD v1, half the block floating point step in v2); a bus that
disagrees (another camera's frames on it, corrupted frames) shows in the link panel.

The recordings are written by the real Recorder from the frames the real CAN decoder reassembled
out of `CanCellFrame(...).encode()`, and the serial records went through the real v2 codec."""

import csv
import json
import math

import numpy as np
import pytest
from mcap.reader import make_reader

from groundstation import topics
from groundstation.monitor.camera_links import CameraLinkRows
from groundstation.recording import export
from groundstation.recording.commands import summarise
from groundstation.recording.replay import Recording, ReplaySource
from groundstation.streams.buscheck import KEEP, BusCheck, tolerance
from groundstation.streams.hub import DataHub
from support import wait_for
from test_replay import FakeWall, record
from transports import icd
from transports.codecs import CanCellFrame, CanDecoder, CellsFromCan, CellsRecord, SerialDecoder, encode_cells
from transports.stats import LinkStats

RATE_HZ = 350


def dendrites_of(seq: int, camera: int = 0) -> tuple[float, ...]:
    """A frame's dendrites as the FPGA computes them: Q10.7 values, large enough (peak ~1e5) that
    ICD v2 sends them with a step of 8 (exponent 3)."""
    rng = np.random.default_rng(1000 * camera + seq)
    return tuple(float(v) for v in np.round(rng.normal(0, 40_000, icd.N_DENDRITES) * 128) / 128)


def sums_of(seq: int) -> tuple[float, ...]:
    return tuple(float(seq + i) for i in range(icd.N_SUMS))


def over_the_bus(camera: int, seq: int, dendrites, sums=None, decoder=None):
    """The CellsFromCan the station's CAN decoder delivers for one frame."""
    decoder = decoder or CanDecoder()
    out = []
    for arbitration_id, data in CanCellFrame(camera, seq, dendrites, sums).encode():
        out += decoder.feed(arbitration_id, data, 0.0)
    assert len(out) == 1
    return out[0]


def over_the_serial(camera: int, seq: int, dendrites, version: int = 2) -> CellsRecord:
    """The CellsRecord the station's serial decoder delivers for the ARM's record of one frame."""
    sent = CellsRecord(seq, seq * 2857, camera, 3, tuple(dendrites), (0.0,) * icd.N_AXON, 10.0, 20.0)
    (got,) = SerialDecoder().feed(encode_cells(sent, version))
    return got


# --- the check ---------------------------------------------------------------------------------

def test_the_bus_and_the_serial_link_agree_to_the_serial_records_precision():
    check = BusCheck()
    for seq in range(100):
        d = dendrites_of(seq)
        bus = over_the_bus(0, seq, d)
        assert bus.dendrites == d                          # the bus is exact (Q10.7)
        serial = over_the_serial(0, seq, d)
        assert serial.dendrites != d                       # v2 rounds them (a step of 8 here) ...
        check.can(0, bus.seq, bus.dendrites, seq / RATE_HZ)
        check.serial(0, serial.seq, serial.dendrites, seq / RATE_HZ)
    a = check.summary(0, 100 / RATE_HZ)
    assert (a.compared, a.disagreed, a.compared_total) == (100, 0, 100)     # ... and still agree
    assert 0 < a.worst <= a.worst_tolerance and a.worst_tolerance in (2.0, 4.0, 8.0)       # steps of 4 to 16
    assert "agree: 100 of 100 frames" in a.describe()
    # version 1 sends raw / 128: exactly the bus's values
    v1 = over_the_serial(0, 5, dendrites_of(5), version=1)
    assert v1.dendrites == dendrites_of(5)
    assert tolerance([0.5] * icd.N_DENDRITES) == 1 / 128


def test_a_miswired_or_corrupting_bus_disagrees_whichever_link_comes_first():
    check = BusCheck()
    for seq in range(50):
        serial = over_the_serial(0, seq, dendrites_of(seq, camera=0))
        if seq % 2:
            check.serial(0, seq, serial.dendrites, seq / RATE_HZ)        # the serial record first
        bus = dendrites_of(seq, camera=1) if seq >= 40 else dendrites_of(seq)   # camera 1's frames from seq 40
        check.can(0, seq, bus, seq / RATE_HZ)
        if not seq % 2:
            check.serial(0, seq, serial.dendrites, seq / RATE_HZ)
    a = check.summary(0, 50 / RATE_HZ)
    assert (a.compared, a.disagreed, a.disagreed_total) == (50, 10, 10)
    assert a.worst > 1000 and "DISAGREE: 10 of 50 frames" in a.describe()
    # one raw unit off on one cell, where v1 sends exactly: a disagreement too
    small = dendrites_of(0, 0)[:12] + (0.5,)
    check.can(1, 7, tuple(v / 1000 for v in small), 1.0)
    check.serial(1, 7, tuple(v / 1000 for v in small[:12]) + (0.5 / 1000 + 1 / 64,), 1.0)
    assert check.summary(1, 1.0).disagreed == 1


def test_unpaired_records_are_forgotten_and_old_pairs_leave_the_window():
    check = BusCheck()
    for seq in range(KEEP + 10):                            # the serial link lost all these
        check.can(0, seq, dendrites_of(0), 0.0)
    assert len(check._cameras[0].can) == KEEP
    check.can(0, 99_999, dendrites_of(1), 1.0)
    check.serial(0, 99_999, dendrites_of(1), 1.0)
    assert check.summary(0, 5.0).compared == 1
    a = check.summary(0, 20.0)
    assert (a.compared, a.compared_total) == (0, 1) and "no frame on both links in the last 10 s" in a.describe()
    assert "no frame seen on both links yet" in check.summary(1, 0.0).describe()


def test_the_hub_keeps_the_bus_as_a_series_and_checks_it():
    hub = DataHub(clock=lambda: 1.0)
    for seq in range(20):
        d = dendrites_of(seq)
        hub.receive(over_the_bus(0, seq, d))
        hub.receive(over_the_serial(0, seq, d))
    rows = hub.history(topics.can_cells_topic(0), math.inf)
    assert rows["seq"].tolist() == list(range(20))
    assert np.allclose(rows["dendrites"][3], dendrites_of(3), rtol=1e-6)
    assert hub.bus_check.summary(0, 1.0).compared == 20


def test_the_can_row_of_the_link_panel_says_whether_the_bus_agrees():
    hub = DataHub(clock=lambda: 2.0)
    can = LinkStats("can", hub.clock)
    can.connected = True
    can.record(80, 2.0)
    for seq in range(10):
        d = dendrites_of(seq)
        hub.publish(topics.can_cells_topic(0), over_the_bus(0, seq, d), 1.9)
        hub.publish(topics.SERIAL_CELLS, over_the_serial(0, seq, d), 1.9)
    rows = CameraLinkRows().rows(hub, [0], [can.snapshot()])
    row = next(r for r in rows if r.name == "can cam0")
    assert "bus and serial agree: 10 of 10 frames" in row.status and row.counters["mismatched"] == 0
    hub.publish(topics.can_cells_topic(0), over_the_bus(0, 10, dendrites_of(10, camera=1)), 1.95)
    hub.publish(topics.SERIAL_CELLS, over_the_serial(0, 10, dendrites_of(10)), 1.95)
    row = next(r for r in CameraLinkRows().rows(hub, [0], [can.snapshot()]) if r.name == "can cam0")
    assert "DISAGREE: 1 of 11 frames" in row.status and row.counters["mismatched"] == 1


# --- recorded, replayed, exported ------------------------------------------------------------------

def offers(seconds: float = 2.0, cameras=(0, 1)):
    """A session's CAN sets and serial records of two cameras, the bus a little ahead of the ARM."""
    out = []
    decoders = {c: CanDecoder() for c in cameras}
    for seq in range(int(seconds * RATE_HZ)):
        t = seq / RATE_HZ
        for camera in cameras:
            d = dendrites_of(seq, camera)
            out.append((t, over_the_bus(camera, seq, d, sums_of(seq) if seq % 3 else None, decoders[camera])))
            out.append((t + 0.0004, over_the_serial(camera, seq, d)))
    out.sort(key=lambda o: o[0])
    return out


@pytest.fixture(scope="module")
def can_recording(tmp_path_factory):
    return record(tmp_path_factory.mktemp("can") / "can.mcap", offers())


def test_the_recording_holds_every_set_of_every_camera_valid_against_its_schema(can_recording):
    import jsonschema
    with open(can_recording, "rb") as f:
        reader = make_reader(f)
        got = {0: [], 1: []}
        schemas = {}
        for schema, channel, message in reader.iter_messages(topics=[topics.can_cells_topic(c) for c in (0, 1)]):
            schemas[channel.topic] = (schema.name, schema.encoding, json.loads(schema.data))
            d = json.loads(message.data)
            got[d["camera"]].append((message.sequence, message.publish_time, d))
    for camera in (0, 1):
        name, encoding, schema = schemas[topics.can_cells_topic(camera)]
        assert (name, encoding) == ("vs.CanCells", "jsonschema")
        seqs = [seq for seq, _, _ in got[camera]]
        assert seqs == list(range(2 * RATE_HZ))                       # every set, in order
        for seq, publish, d in got[camera][:50]:
            jsonschema.validate(d, schema)
            assert publish == 0 and tuple(d["dendrites"]) == dendrites_of(seq, camera)
            assert d["sums"] == (list(sums_of(seq)) if seq % 3 else None)
    summary = summarise(can_recording)
    assert summary["channels"][topics.can_cells_topic(1)]["messages"] == 2 * RATE_HZ


def test_replay_plays_the_bus_and_checks_it_again(can_recording):
    hub = DataHub()
    wall = FakeWall()
    source = ReplaySource(hub, Recording.load(can_recording), wall_clock=wall, open_on_first_frame=False)
    try:
        assert "can" in hub.links
        source.play()
        wall.t += 1.0
        wait_for(lambda: hub.count(topics.can_cells_topic(1)) > 300, what="a second of camera 1's bus")
        source.pause()
        newest = hub.newest(topics.can_cells_topic(1))
        assert newest.dendrites == dendrites_of(newest.seq, 1)
        a = hub.bus_check.summary(1, hub.clock())
        assert a.compared > 300 and a.disagreed == 0
        snap = hub.links["can"].stats.snapshot()
        assert snap.messages_per_s > 600                       # both cameras' sets, on the replay clock
        source.seek(1.8)                                       # the history of the new position, checked
        rows = hub.history(topics.can_cells_topic(0), math.inf)
        assert rows.size > 600 and rows["seq"][-1] == int(round(1.8 * RATE_HZ))
        assert hub.bus_check.summary(0, hub.clock()).compared > 600
    finally:
        source.stop()


def test_export_writes_the_bus_of_each_camera(can_recording, tmp_path):
    out = export.export(can_recording, "csv", tmp_path / "s.csv")
    with open(tmp_path / "s.can1.csv", newline="") as f:
        rows = list(csv.reader(f))
    assert tuple(rows[0]) == export.CAN_CSV_COLUMNS and len(rows) == 1 + 2 * RATE_HZ
    assert [float(v) for v in rows[4][3:3 + icd.N_DENDRITES]] == list(dendrites_of(3, 1))
    assert rows[1][-1] == "" and float(rows[2][-1]) == sums_of(1)[-1]       # seq 0 came without sums
    assert out.exists()
    export.export(can_recording, "npz", tmp_path / "s.npz")
    with np.load(tmp_path / "s.npz", allow_pickle=False) as z:
        assert z["can_0_cells_seq"].tolist() == list(range(2 * RATE_HZ))
        assert np.array_equal(z["can_0_cells_dendrites"][7], dendrites_of(7, 0))
        assert np.isnan(z["can_0_cells_sums"][0]).all() and z["can_0_cells_sums"][1, 0] == sums_of(1)[0]


def test_with_one_camera_the_can_rows_tooltip_and_colour_tell_a_disagreeing_bus(qtbot):
    from groundstation.monitor.views.links import LinkPanel
    now = [2.0]
    hub = DataHub(clock=lambda: now[0])
    can = LinkStats("can", hub.clock)
    can.connected, can.status = True, "slcan stream on /dev/pts/9"
    panel = LinkPanel(clock=lambda: now[0])
    qtbot.addWidget(panel)
    for seq in range(20):
        d = dendrites_of(seq)
        hub.publish(topics.can_cells_topic(0), over_the_bus(0, seq, d), now[0])
        hub.publish(topics.SERIAL_CELLS, over_the_serial(0, seq, d), now[0])
        can.record(80, now[0])
    panel.show(CameraLinkRows.with_bus_check(hub, [can.snapshot()]))
    row = panel.item(0, 0)
    assert panel.row_state("can") == "ok"
    assert row.toolTip().startswith("slcan stream on /dev/pts/9\nbus and serial agree: 20 of 20 frames")
    now[0] += 0.2                                   # a frame of camera 1 on camera 0's bus
    hub.publish(topics.can_cells_topic(0), over_the_bus(0, 20, dendrites_of(20, camera=1)), now[0])
    hub.publish(topics.SERIAL_CELLS, over_the_serial(0, 20, dendrites_of(20)), now[0])
    can.record(80, now[0])
    panel.show(CameraLinkRows.with_bus_check(hub, [can.snapshot()]))
    assert panel.row_state("can") == "warn" and "DISAGREE: 1 of 21 frames" in panel.item(0, 0).toolTip()


def test_a_recording_of_ten_sums_reads_and_exports_with_no_noise_sum():
    """A recording from a sender of the first ten sums (before the noise sum): decoded as it was,
    exported with the noise sum empty (NaN)."""
    from types import SimpleNamespace
    sent = CellsFromCan(0, 5, dendrites_of(5, 0), 0.0, sums_of(5)[:10])
    got = topics.decode_can_cells(topics.encode_can_cells(sent))
    assert got.sums == sums_of(5)[:10]
    row = topics.export_of(topics.can_cells_topic(0)).row(SimpleNamespace(data=topics.encode_can_cells(sent), log_time=1,
                                                                          publish_time=1))
    assert row[4][:10] == list(sums_of(5)[:10]) and math.isnan(row[4][10]) and len(row[4]) == icd.N_SUMS
