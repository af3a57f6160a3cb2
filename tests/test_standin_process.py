"""The simulated sensor in its own process: the options cross as JSON, the ground station's links
read its pty, UDP stream and CAN tap, a child that cannot start says why, and a child never
outlives the ground station. The CAN tap's slcan text parses back to the very frames sent, and a
garbled line is counted, not fatal."""

import os
import subprocess
import sys
import textwrap
import time

import can
import numpy as np
import pytest

from groundstation.streams.hub import DataHub
from groundstation.topics import SERIAL_ESTIMATE, SIM_TRUTH, camera_topic, can_cells_topic
from groundstation.streams.simulated import SimulatedConfig, SimulatedSource
from sensor_core.config import FPS
from sensor_core.simulator import AxisSteps, ConstantRotation, SinusoidalRate
from support import can_frames, wait_until
from transports import icd
from transports.codecs import CanCellFrame, CellsRecord
from transports.links import CanReader, SerialReader
from transports.links.slcan_stream import parse_slcan_line, slcan_line
from transports.standin import StandInOptions
from transports.standin.daemon import StreamSettings
from transports.standin.faults import Faults
from transports.standin.process import StandInProcess, options_from_json, options_to_json


@pytest.mark.parametrize("motion", [None, ConstantRotation(20.0, -60.0), AxisSteps((-45.0, 0.0, 45.0), 1.5, 80.0),
                                    SinusoidalRate(10.0, 100.0, 4.0, 5.0)])
def test_options_cross_to_the_child_as_json(motion):
    options = StandInOptions(scene="D", seed=3, motion=motion, udp_targets=[("127.0.0.1", 5005)], control_port=0,
                             stream=StreamSettings(30.0, "jpeg", 70, 2), faults=Faults(1.0, 0.5, 0.25, 0.1, 7),
                             arithmetic="fixed", can_tap="pty", estimator="paper")
    assert options_from_json(options_to_json(options)) == options


def _run_simulated(records: int):
    """Runs the simulated sensor until `records` CELLS records arrived; returns the source (stopped,
    so its counters say what the child sent) and the (seq, receive time) of every record."""
    hub = DataHub()
    received = []
    hub.add_sink(lambda topic, m, t: received.append((m.seq, t)) if isinstance(m, CellsRecord) else None)
    source = SimulatedSource(hub, SimulatedConfig(scene="A")).start()
    assert source.standin.alive and source.standin._proc.pid != os.getpid()
    assert wait_until(lambda: len(received) >= records, 120)
    source.stop()
    return source, hub, received


@pytest.mark.process
def test_the_simulated_sensor_runs_in_its_own_process_at_full_rate():
    source, hub, received = _run_simulated(5 * int(FPS))
    sent = source.standin.counters
    assert not source.standin.alive                                  # the child is reaped
    seqs = [s for s, _ in received]
    # every CELLS record the ARM stage wrote arrived, in order, from the first frame on, and no write
    # ever found the pty full: the station's reading never made the sensor wait or drop a record
    assert sent["drained"] and sent["cells_records"] == len(seqs) and seqs == list(range(len(seqs)))
    assert sent["serial_write_errors"] == 0
    # How fast the sensor runs beside the station, against its rate alone, is a figure of the machine
    # and of what else it is doing (CI: 350/s alone, 227/s beside the station): benchmarks/
    # bench_standin.py prints it. What cannot depend on the machine: the sensor is paced, never faster.
    produced = sent["frame_rate_hz"]
    assert produced <= 1.02 * FPS
    # ... and the station takes the records as fast as they come: records per second of its own clock
    # over the second half of the run, no slower than the child's average production (which counts its
    # slow start: 312/s against 348/s steady once) and no faster than the pace (a backlog caught up;
    # the first second is left out: in a fresh clone's full suite the child's start-up ran past it)
    t = np.array([t for _, t in received])
    steady = t[len(t) // 2:]
    received_hz = (steady.size - 1) / (steady[-1] - steady[0])
    assert 0.9 * produced < received_hz < 1.1 * FPS, f"{received_hz:.0f} records/s received, {produced:.0f} produced"
    can_snap = hub.links["can"].stats.snapshot()                     # the CAN bus through the tap
    assert sent["can_tap_frames"] == sent["can_frames_sent"] == can_frames(sent["cells_records"], 1)
    assert can_snap.messages == sent["cells_records"] and can_snap.counters.get("malformed", 0) == 0
    assert hub.newest(can_cells_topic(0)).sums is not None and can_snap.counters.get("sums_lost", 0) == 0
    assert hub.count(SIM_TRUTH) == sent["frames"]                    # the simulator's truth, every frame
    assert hub.links["udp"].stats.snapshot().messages > 10


@pytest.mark.process
def test_two_simulated_cameras_reach_the_station_over_pty_udp_and_the_can_tap():
    hub = DataHub()
    cells = {0: [], 1: []}
    hub.add_sink(lambda topic, m, t: cells[m.camera].append(m.seq) if isinstance(m, CellsRecord) else None)
    source = SimulatedSource(hub, SimulatedConfig(scene="B", cameras=2, motion=ConstantRotation(-30.0, 60.0))).start()
    assert wait_until(lambda: min(len(c) for c in cells.values()) >= 2 * FPS, 120)
    source.stop()
    sent = source.standin.counters
    for seqs in cells.values():                                      # each camera: every record, in order
        assert seqs == list(range(len(seqs)))
    assert len(cells[0]) + len(cells[1]) == sent["cells_records"]
    assert hub.count(SERIAL_ESTIMATE) == sent["estimates"] == len(cells[1])
    # the CAN tap carries both cameras' buses: their cell sets reach the station's CAN link
    assert hub.count(can_cells_topic(0)) == hub.count(can_cells_topic(1)) == len(cells[0])
    assert sent["can_tap_frames"] == sent["can_frames_sent"] == can_frames(sent["cells_records"], 2)
    for camera in (0, 1):                                            # both cameras' frames over UDP
        assert hub.count(camera_topic(camera, "image")) > 10
        assert hub.newest(camera_topic(camera, "image")).meta.camera == camera
    fused = hub.history(SERIAL_ESTIMATE, 1e9)
    late = fused[fused["seq"] > FPS]                                 # after the first second
    valid = late[(late["flags"] & 1) == 1]
    assert valid.size > 0.9 * late.size and np.all(valid["cameras"][-100:] > 0)
    assert abs(float(np.median(valid["axis"])) + 30.0) < 5.0         # the body's axis, from both ends


@pytest.mark.process
def test_a_serial_port_opened_late_loses_no_record(monkeypatch):
    # pyserial's open() discards what the pty holds: a reader that opens after the sensor started
    # would silently lose the first records. The source starts the sensor only once its links are open.
    original = SerialReader._open

    def late_open(self):
        time.sleep(0.5)
        return original(self)

    monkeypatch.setattr(SerialReader, "_open", late_open)
    source, _, received = _run_simulated(FPS)
    seqs = [s for s, _ in received]
    assert seqs == list(range(len(seqs))) and len(seqs) == source.standin.counters["cells_records"]


@pytest.mark.process
def test_a_child_that_cannot_start_says_why():
    with pytest.raises(ValueError, match="scene"):
        StandInProcess(StandInOptions(scene="no-such-scene", control_port=0))


@pytest.mark.process
def test_the_child_does_not_outlive_a_killed_ground_station():
    script = textwrap.dedent("""
        import os, sys
        from transports.standin import StandInOptions
        from transports.standin.process import StandInProcess
        p = StandInProcess(StandInOptions(scene="A", control_port=0)).start()
        print(p._proc.pid, flush=True)
        os._exit(0)                      # no clean-up, as if killed
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    pid = int(out.stdout.split()[0])
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return
        # a zombie (reaped by init later) has left: check its state (it may vanish meanwhile)
        try:
            with open(f"/proc/{pid}/stat") as fh:
                if fh.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return
        except FileNotFoundError:
            return
        time.sleep(0.1)
    os.kill(pid, 9)
    pytest.fail("the stand-in process kept running after its parent died")


@pytest.mark.parametrize("arbitration_id, extended, data", [(0x123, False, b"\xde\xad\xbe\xef\x00\x11\x22\x33"),
                                                          (0x7FF, False, b""), (0x1ABCDE12, True, b"\x01\x02\x03")])
def test_slcan_lines_parse_back_to_the_frame(arbitration_id, extended, data):
    msg = can.Message(arbitration_id=arbitration_id, is_extended_id=extended, data=data)
    back = parse_slcan_line(slcan_line(msg).rstrip(b"\r"))
    assert (back.arbitration_id, back.is_extended_id, bytes(back.data)) == (arbitration_id, extended, data)


@pytest.mark.parametrize("line", [b"t12", b"t1238DEAD", b"t123XZZ", b"x", b"t1239" + b"00" * 9, b"T123"])
def test_malformed_slcan_lines_are_refused(line):
    with pytest.raises(ValueError, match="malformed slcan line"):
        parse_slcan_line(line)


def test_can_link_on_an_slcan_stream_counts_a_garbled_line_and_keeps_reading():
    import tty
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    link = CanReader(interface="slcan-stream", channel=os.ttyname(slave))
    got = []
    link.subscribe(got.append)
    link.start()
    frames = [can.Message(arbitration_id=i, data=d, is_extended_id=False)
              for seq in (10, 11) for i, d in CanCellFrame(0, seq, tuple(float(k) for k in range(13))).encode()]
    lines = [slcan_line(m) for m in frames]
    os.write(master, b"".join(lines[:7]) + b"t1Q\r" + b"".join(lines[7:]))
    deadline = time.monotonic() + 3
    while len(got) < 2 and time.monotonic() < deadline:
        time.sleep(0.02)
    snap = link.stats.snapshot()
    link.stop()
    os.close(master)
    os.close(slave)
    assert [c.seq for c in got] == [10, 11] and got[1].dendrites == tuple(float(k) for k in range(13))
    assert snap.counters.get("malformed") == 1


def test_an_slcan_streams_batch_holds_the_frames_recv_gives_one_by_one_and_counts_the_garbled_line():
    """The CAN link reads an slcan stream in batches (`recv_frames`, no can.Message per frame): the
    same frames as python-can's `recv` of the same text, the garbled line counted once."""
    import tty
    from transports.links.slcan_stream import SlcanStreamBus
    frames = [can.Message(arbitration_id=i, data=d, is_extended_id=False)
              for seq in (10, 11) for i, d in CanCellFrame(1, seq, tuple(k / 8 for k in range(13)), tuple(range(11)),
                                                           (2, tuple(range(6)))).encode()]
    text = b"".join(slcan_line(m) for m in frames[:5]) + b"t12\r" + b"".join(slcan_line(m) for m in frames[5:])
    got = {}
    for way in ("batch", "one by one"):
        master, slave = os.openpty()
        tty.setraw(master)
        tty.setraw(slave)
        bus = SlcanStreamBus(os.ttyname(slave))
        os.read(master, 16)                             # the bus opened the adapter ("O\r")
        os.write(master, text)
        out, bad = [], 0
        deadline = time.monotonic() + 3
        while len(out) < len(frames) and time.monotonic() < deadline:
            if way == "batch":
                batch, garbled = bus.recv_frames(0.05)
                out += batch
                bad += garbled
            else:
                try:
                    m = bus.recv(0.05)
                except ValueError:
                    bad += 1
                    continue
                if m is not None:
                    out.append((m.arbitration_id, bytes(m.data)))
        bus.shutdown()
        os.close(master)
        os.close(slave)
        got[way] = (out, bad)
    assert got["batch"] == got["one by one"] == ([(m.arbitration_id, bytes(m.data)) for m in frames], 1)
