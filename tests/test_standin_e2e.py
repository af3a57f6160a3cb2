"""End to end over real links: the stand-in writes CELLS to a pty and streams frames over loopback
UDP; the ground station's links read them. What is sent is received or counted as lost.

Nothing here sleeps for a fixed time and then counts: a test runs the stand-in until it has sent
enough, then waits (with a generous deadline) until the receiver has what the sender says it sent,
so a busy machine makes the tests slower, not red."""

import json
import math
import os
import socket
import time
import tty
from importlib import resources
from types import SimpleNamespace

import can
import cantools
import numpy as np
import pytest

from sensor_core import PipelineConfig
from sensor_core.egomotion import GradientEstimator, fuse_sums
from sensor_core.geometry import CAMERA_MOUNTS, CELL_NAMES, N_VS
from sensor_core.gradient import N_SUMS, SUM_NAMES
from sensor_core.simulator import ConstantRotation, SimulatedRig
from support import DEADLINE_S, can_frames, wait_until
from transports import icd
from transports.codecs import (Cells, CellsRecord, ControlAck, DaemonStatus, EstimateRecord, Frame,
    StatusRecord, encode_cells, encode_frame)
from transports.udp_frames import fragment_frame
from transports.links import CanReader, SerialReader, UdpControlClient, UdpReceiver
from transports.standin import StandIn, StandInOptions
from transports.standin.daemon import StreamSettings
from transports.standin.faults import Faults



def run_standin(records, faults=Faults(), stream_fps=20.0, control=False, cameras=1, serial_version=2, udp_version=2):
    """Runs the stand-in until its ARM stage has written `records` CELLS records, then stops it and
    waits until the links have taken everything it sent. Returns what each link received."""
    udp = UdpReceiver(("127.0.0.1", 0))
    target = [] if control else [udp.address]
    options = StandInOptions(scene="B", motion=ConstantRotation(30.0, 60.0), serial="pty", udp_targets=target,
                             control_port=0, stream=StreamSettings(stream_fps, "raw", 80, 4), faults=faults,
                             cameras=cameras, serial_version=serial_version, udp_version=udp_version)
    standin = StandIn(options)
    serial_link = SerialReader(standin.serial_path)
    got = SimpleNamespace(standin=standin, serial_link=serial_link, udp=udp, cells=[], status=[], estimates=[],
                          frames=[], acks=[], statuses=[])
    kinds = {CellsRecord: got.cells, StatusRecord: got.status, EstimateRecord: got.estimates}
    serial_link.subscribe(lambda m: kinds[type(m)].append(m))
    udp.subscribe(lambda m: (got.frames if isinstance(m, Frame) else got.statuses).append(m))
    client = None
    if control:
        client = UdpControlClient(standin.daemon.control_address, subscribe_port=udp.address[1])
        client.subscribe(got.acks.append)
        client.start()
    serial_link.start()
    udp.start()
    assert serial_link.wait_ready(DEADLINE_S)   # the pty is open: nothing written from now on is discarded
    standin.start()
    assert wait_until(lambda: standin.arm.records >= records, DEADLINE_S * 2)
    standin.halt()                              # stop producing (the daemon re-sends its latest frame until stopped)
    assert standin.drain()                      # the reader has every byte written to the pty ...
    assert wait_until(lambda: serial_link.decoder.bytes == standin.arm.bytes_written, DEADLINE_S)   # ... decoded
    assert wait_until(lambda: sum(map(len, kinds.values())) == serial_link.decoder.messages, DEADLINE_S)  # ... delivered
    assert wait_until(lambda: udp.assembler.datagrams == standin.daemon.datagrams_sent, DEADLINE_S)
    standin.stop()
    for link in (serial_link, udp) + ((client,) if client else ()):
        link.stop()
    return got


def shipped_coupling() -> np.ndarray:
    """W as the resource file holds it (not through the code under test)."""
    return np.array(json.loads((resources.files("resources") / "coupling.json").read_text())["matrix"])


def _check_network(cells) -> None:
    """The ARM recomputed the network from the CAN values: axon = W d with d10 = VS10 + HSN, to one
    mantissa step of the serial v2 groups (max |value| / 32767, shared by a record's values)."""
    w = shipped_coupling()
    d = np.array([c.dendrites for c in cells])
    axon = np.array([c.axon for c in cells])
    network_input = d[:, :N_VS].copy()
    network_input[:, N_VS - 1] += d[:, N_VS]
    step_d = np.abs(d).max(axis=1, keepdims=True) / 32767
    step_a = np.abs(axon).max(axis=1, keepdims=True) / 32767
    tolerance = step_a + np.abs(w).sum(axis=1).max() * step_d + 1e-9
    assert np.all(np.abs(axon - network_input @ w.T) <= tolerance)


@pytest.mark.process
def test_every_record_and_frame_arrives_and_matches():
    got = run_standin(700)
    standin, cells, frames = got.standin, got.cells, got.frames
    assert len(cells) == standin.arm.records >= 700                # nothing lost on a clean pty
    seqs = [c.seq for c in cells]
    assert seqs == list(range(len(seqs)))                          # from the very first frame, in order
    assert got.serial_link.stats.snapshot().counters.get("crc_errors", 0) == 0
    assert len(got.status) >= 1 and all(s.camera == 0 for s in got.status)
    # the ARM's estimate follows the simulated rotation (axis 30 deg)
    axes = np.array([c.axis_deg for c in cells[-300:]])
    assert np.isfinite(axes).mean() > 0.9 and abs(np.nanmedian(axes) - 30.0) < 5.0
    _check_network(cells)
    # with one camera, the fused ESTIMATE of every frame is that camera's estimate
    assert [e.seq for e in got.estimates] == seqs
    for e, c in zip(got.estimates, cells):
        assert e.n_cameras == 1 and e.cameras == (1 if c.axis_valid else 0) and e.flags == c.flags
        assert (e.axis_deg == pytest.approx(c.axis_deg, abs=0.006)) if c.axis_valid else math.isnan(e.axis_deg)
        assert (e.rate_dps == pytest.approx(c.rate_dps, abs=0.06)) if c.rate_valid else math.isnan(e.rate_dps)
    # every frame the daemon sent arrived, and its cells are the pipeline's for that seq
    assert len(frames) == standin.daemon.frames_sent > 0
    assert got.statuses and all(isinstance(m, DaemonStatus) for m in got.statuses)     # kind 2, once a second
    assert got.statuses[-1].fields["stream_fps"] == 20.0
    f = frames[-1]
    assert f.image.pixels.shape == (240, 240) and f.flow.values.shape == (2, 60, 60)
    by_seq = {c.seq: c for c in cells}
    matched = [(by_seq[f.meta.seq], f) for f in frames if f.meta.seq in by_seq]
    assert len(matched) >= len(frames) - 2                          # a frame may repeat the last seq after halt
    for record, frame in matched:
        scale = np.abs(frame.cells.dendrites).max() / 32767         # the serial record's mantissa step
        np.testing.assert_allclose(record.dendrites, frame.cells.dendrites, atol=1 / 256 + scale + 1e-3, rtol=1e-6)
    both = [(r.axis_deg, f.cells.axis_deg) for r, f in matched if math.isfinite(r.axis_deg) and math.isfinite(f.cells.axis_deg)]
    assert len(both) > 0.8 * len(matched)
    assert max(abs(a - b) for a, b in both) < 0.5                   # the ARM's estimate = the pipeline's
    _check_against_the_pipeline(cells, camera=0)


def _check_against_the_pipeline(cells, camera: int, cameras: int = 1) -> None:
    """Every record against the pipeline of the same camera run here, frame by frame: its extra
    values are the FPGA's gradient sums to within their block-floating-point step (the largest sum
    / 32767.5, docs/icd.md section 7.3), and the ARM's estimate from them is the pipeline's."""
    records = [c for c in cells if c.camera == camera]
    rig = SimulatedRig("B", ConstantRotation(30.0, 60.0), cameras=cameras)
    results = [rig.step()[0][camera] for _ in range(len(records))]
    axis_diff, rate_diff, flags_differ = [], [], 0
    for record, result in zip(records, results):
        assert len(record.extra) == N_SUMS
        step = np.abs(result.sums).max() / 32767.5
        assert np.all(np.abs(np.array(record.extra) - result.sums) <= step + 1e-12), record.seq
        flags_differ += record.flags != result.flags
        if record.axis_valid and math.isfinite(result.axis_deg):
            axis_diff.append(abs(record.axis_deg - result.axis_deg))
        if record.rate_valid and math.isfinite(result.rate_dps):
            rate_diff.append(abs(record.rate_dps - result.rate_dps))
    # measured: 0.009 deg and 0.05 deg/s at most, mostly the wire's own 0.01 deg / 0.1 deg/s steps
    assert flags_differ == 0 and max(axis_diff) < 0.05 and max(rate_diff) < 0.2


@pytest.mark.process
def test_two_cameras_in_lock_step_each_record_and_the_fused_estimate_arrive():
    got = run_standin(1400, cameras=2)
    standin = got.standin
    assert len(got.cells) == standin.arm.records >= 1400
    per_camera = [[c for c in got.cells if c.camera == i] for i in (0, 1)]
    for records in per_camera:                                     # each camera's records: every frame, in order
        assert [c.seq for c in records] == list(range(len(records)))
    assert abs(len(per_camera[0]) - len(per_camera[1])) <= 1       # the same frames (lock-step)
    assert [e.seq for e in got.estimates] == [c.seq for c in per_camera[1]]   # one estimate a frame, both in
    assert {s.camera for s in got.status} == {0, 1}
    _check_network(got.cells)
    # a rotation about 30 deg at +60 deg/s: both cameras cross near 30 deg, camera 1 with the
    # opposite slope sign (its rate reads negative); the fused estimate is the body's
    late = [e for e in got.estimates[-300:] if e.axis_valid]
    assert len(late) > 270 and all(e.n_cameras == 2 for e in got.estimates)
    assert sum(e.cameras == 0b11 for e in late) > 0.9 * len(late)
    assert abs(np.median([e.axis_deg for e in late]) - 30.0) < 5.0
    rates = [np.nanmedian([c.rate_dps for c in records[-300:]]) for records in per_camera]
    assert rates[0] > 0 > rates[1]
    assert np.nanmedian([e.rate_dps for e in late]) > 0
    # the ESTIMATE is the two cameras' gradient sums fused in the body frame: recomputed here from the
    # extra values of the CELLS records (what the ARM received over CAN, docs/icd.md section 7.9)
    config = PipelineConfig()
    stages = [GradientEstimator(config.calibration.gradient, config.fps, config.tau_sums) for _ in (0, 1)]
    by_frame = {(c.camera, c.seq): c for c in got.cells}
    for e in got.estimates:
        smoothed = []
        for camera, stage in enumerate(stages):
            stage.update(by_frame[(camera, e.seq)].extra)
            smoothed.append(None if stage.smoothed is None else stage.smoothed.copy())
        limits = [bool(by_frame[(camera, e.seq)].flags & icd.FLAG_GAIN_AT_LIMIT) for camera in (0, 1)]
        fused, cameras = fuse_sums(smoothed, CAMERA_MOUNTS, config.calibration.gradient, config.fps,
                                   max(stage.noise_scale for stage in stages), limits)
        assert (e.flags, e.cameras) == (fused.flags, cameras), e
        assert (e.axis_deg == pytest.approx(fused.axis_deg, abs=0.006)) if e.axis_valid else math.isnan(fused.axis_deg)
        assert (e.rate_dps == pytest.approx(fused.rate_dps, abs=0.06)) if e.rate_valid else math.isnan(fused.rate_dps)
    for camera in (0, 1):
        _check_against_the_pipeline(got.cells, camera, cameras=2)
    # both cameras' frames come over UDP, each with its camera in META and the seq of its serial record
    cameras = {f.meta.camera for f in got.frames}
    assert cameras == {0, 1} and len(got.frames) == standin.daemon.frames_sent
    by_key = {(c.camera, c.seq): c for c in got.cells}
    for f in got.frames:
        record = by_key.get((f.meta.camera, f.meta.seq))
        if record is not None:
            scale = np.abs(f.cells.dendrites).max() / 32767
            np.testing.assert_allclose(record.dendrites, f.cells.dendrites, atol=1 / 256 + scale + 1e-3, rtol=1e-6)


@pytest.mark.process
def test_a_first_release_receiver_still_reads_the_serial_icd_version_1():
    got = run_standin(350, serial_version=1)
    assert len(got.cells) == got.standin.arm.records >= 350 and not got.estimates
    assert all(c.extra == () for c in got.cells)                   # v1 has no room for the sums
    d = np.array([c.dendrites for c in got.cells])
    assert np.all(d * 128 == np.round(d * 128))                    # v1 carries the CAN values exactly
    _check_network(got.cells)


@pytest.mark.process
def test_injected_loss_is_counted_and_version_1_loses_the_frames():
    got = run_standin(700, Faults(udp_loss_percent=0.5, serial_noise_percent=0.05, seed=3), udp_version=1)
    standin, serial_link, udp, cells, frames = got.standin, got.serial_link, got.udp, got.cells, got.frames
    snap_udp = udp.stats.snapshot()
    sent = standin.daemon.frames_sent
    # version 1: a frame that lost one of its ~52 fragments never completes; it shows as a frame_id gap
    assert standin.faults.dropped > 0
    assert 0 < len(frames) < sent
    ids = [f.frame_id for f in frames]
    assert len(frames) + snap_udp.lost == ids[-1] - ids[0] + 1
    assert snap_udp.lost > 0 and snap_udp.loss_percent > 0
    assert snap_udp.counters["recovered_fragments"] == 0
    snap_serial = serial_link.stats.snapshot()
    corrupted = snap_serial.counters.get("crc_errors", 0) + snap_serial.counters.get("malformed", 0)
    assert corrupted > 0
    # CELLS received + lost (seq gaps per camera) accounts for every CELLS record the ARM wrote (a
    # noisy last record may go uncounted); estimates have a tracker of their own
    cells_lost = sum(t.lost for t in serial_link.decoder.trackers)
    assert abs(len(cells) + cells_lost - standin.arm.records) <= 2
    assert abs(len(got.estimates) + serial_link.decoder.estimate_tracker.lost - standin.arm.estimates) <= 2
    assert snap_serial.lost == cells_lost + serial_link.decoder.estimate_tracker.lost


@pytest.mark.process
def test_version_2_rebuilds_the_lost_fragments_of_every_frame():
    got = run_standin(700, Faults(udp_loss_percent=1.0, seed=3))
    standin, udp, frames = got.standin, got.udp, got.frames
    counters = udp.stats.snapshot().counters
    assert standin.faults.dropped > 20                              # about 1 in 100 of ~2,400 datagrams
    assert counters["recovered_fragments"] > 0 and counters["frames_recovered"] > 0
    complete = [f for f in frames if f.complete]
    assert len(complete) == standin.daemon.frames_sent              # none lost: 1 % is well within 20 % parity
    assert [f.frame_id for f in complete] == list(range(len(complete)))
    assert all(f.image.pixels.shape == (240, 240) and f.image.missing_rows is None for f in complete)
    assert counters["lost_frames"] == 0
    assert 15 < udp.assembler.overhead_percent < 25                 # 20 % parity and the heads, as received


@pytest.mark.process
@pytest.mark.parametrize("udp_version", [1, 2])
def test_corrupted_and_reordered_datagrams_never_deliver_a_wrong_frame(udp_version):
    got = run_standin(700, Faults(udp_corrupt_percent=0.5, udp_reorder_percent=3.0, seed=5), udp_version=udp_version)
    standin, udp, cells, frames = got.standin, got.udp, got.cells, got.frames
    counters = udp.stats.snapshot().counters
    if udp_version == 1:
        assert counters["crc_errors"] + counters["malformed"] > 0      # the flipped bits were seen ...
        assert 0 < len(frames) < standin.daemon.frames_sent            # ... and those frames dropped
    else:
        assert counters["datagram_crc_errors"] > 0                     # each flipped datagram was caught ...
        assert len(frames) == standin.daemon.frames_sent               # ... and rebuilt from the parity
        assert counters["recovered_fragments"] > 0 and all(f.complete for f in frames)
    ids = [f.frame_id for f in frames]
    assert ids == sorted(set(ids))                                 # once each, in order
    by_seq = {c.seq: c for c in cells}
    matched = [(by_seq[f.meta.seq], f) for f in frames if f.meta.seq in by_seq]
    # (a record can be missing only if the pty write failed: on a machine loaded enough to stall
    # the reader for the writer's whole 0.5 s grace; the every-record test above watches that)
    assert len(matched) >= len(frames) - max(2, standin.arm.write_errors)
    for record, f in matched:                                      # every delivered frame is intact
        assert f.image.pixels.shape == (240, 240)
        scale = np.abs(f.cells.dendrites).max() / 32767
        np.testing.assert_allclose(record.dendrites, f.cells.dendrites, atol=1 / 256 + scale + 1e-3, rtol=1e-6)


@pytest.mark.process
def test_subscription_and_stream_settings_over_the_control_channel():
    got = run_standin(700, stream_fps=10.0, control=True)
    assert any(isinstance(a, ControlAck) and a.ok and a.cmd == "subscribe" for a in got.acks)
    # the daemon streamed to the subscriber only (no fixed target), and every frame it sent arrived
    assert len(got.frames) == got.standin.daemon.frames_sent >= 5


@pytest.mark.slow
def test_a_serial_port_that_cannot_be_opened_is_reported_and_retried(tmp_path):
    link = SerialReader(str(tmp_path / "no-such-port"))
    link.start()
    assert wait_until(lambda: link.failed_opens >= 2, DEADLINE_S)   # retried every second
    snap = link.stats.snapshot()
    link.stop()
    assert not snap.connected and "cannot open" in snap.status and "retrying" in snap.status and snap.stale()
    assert not link.wait_ready(0)


def test_allow_list_drops_and_counts_other_senders():
    udp = UdpReceiver(("127.0.0.1", 0), allow={"127.0.0.2"})
    got = []
    udp.subscribe(got.append)
    udp.start()
    datagrams = fragment_frame(1, encode_frame([Cells(tuple([1.0] * 13), tuple([2.0] * 10), 5.0, 6.0)]))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in datagrams * 3:
            s.sendto(d, udp.address)                # from 127.0.0.1: not on the list
    counted = wait_until(lambda: udp.stats.snapshot().counters.get("not_allowed", 0) >= 3 * len(datagrams), DEADLINE_S)
    udp.stop()
    assert counted and got == [] and udp.stats.snapshot().counters["not_allowed"] == 3 * len(datagrams)


@pytest.mark.process
def test_can_traffic_of_the_standin_decodes_with_the_dbc_and_the_can_link():
    db = cantools.database.load_file(str(resources.files("resources") / "vs_sensor.dbc"))
    options = StandInOptions(scene="B", motion=ConstantRotation(0.0, 40.0), serial=None, control_port=0)
    standin = StandIn(options)
    sniffer = can.Bus(interface="virtual", channel=standin.can_channel)
    reader = CanReader(interface="virtual", channel=standin.can_channel)
    cells = []
    reader.subscribe(cells.append)
    reader.start()
    standin.start()
    assert wait_until(lambda: len(cells) >= 200, DEADLINE_S * 2)
    standin.halt()
    sent = standin.can_frames_sent
    assert wait_until(lambda: reader.stats.snapshot().counters.get("frames", 0) == sent, DEADLINE_S)
    standin.stop()
    frames = []
    while (msg := sniffer.recv(0)) is not None:
        frames.append(msg)
    sniffer.shutdown()
    reader.stop()
    # every frame the FPGA stage sent is on the bus: 12 per camera frame, the sums (0x107..0x109) and
    # the translation group (0x10A, 0x10B) before the cells (0x100..0x106); 10 for the first three
    # camera frames, before three frame pairs have been summed
    assert len(frames) == sent == can_frames(len(cells))
    sets, start = [], 0
    for i, m in enumerate(frames):
        if m.arbitration_id == icd.CAN_BASE_ID + 6:
            sets.append(frames[start:i + 1])
            start = i + 1
    cells_ids = [icd.CAN_BASE_ID + k for k in range(7)]
    assert len(sets) == len(cells) and start == len(frames)
    assert all([m.arbitration_id for m in f] == [0x107, 0x108, 0x109] + cells_ids for f in sets[:3])
    assert all([m.arbitration_id for m in f] == [0x107, 0x108, 0x109, 0x10A, 0x10B] + cells_ids for f in sets[3:])
    by_seq = {c.seq: c for c in cells}
    for one in (sets[0], sets[len(sets) // 2], sets[-1]):          # first, middle and last cell set
        decoded = {}
        for m in one:
            decoded.update(db.decode_message(m.arbitration_id, m.data))
        c = by_seq[decoded.pop("SEQ")]
        assert decoded.pop("SUMS_SEQ8") == c.seq & 0xFF
        exp = decoded.pop("SUMS_EXP")
        assert [decoded.pop(name.upper()) * 2.0**exp for name in SUM_NAMES] == list(c.sums)
        if "TR_EXP" in decoded:                                    # the translation group of seq mod 3
            assert decoded.pop("TR_SEQ8") == c.seq & 0xFF and decoded.pop("TR_GROUP") == c.translation[0] == c.seq % 3
            exp = decoded.pop("TR_EXP")
            assert [decoded.pop(f"TR_M{i}") * 2.0**exp for i in range(icd.GROUP_SIZE)] == list(c.translation[1])
        assert sorted(decoded) == sorted(CELL_NAMES)
        for cell, name in enumerate(CELL_NAMES):
            assert decoded[name] == pytest.approx(c.dendrites[cell], abs=1 / 256)
    snap = reader.stats.snapshot()
    assert snap.messages == len(cells) and snap.counters.get("malformed", 0) == 0
    assert all(c.sums is not None for c in cells) and reader.decoder.sums_lost == 0


@pytest.mark.process
def test_stream_settings_are_obeyed_and_acknowledged():
    options = StandInOptions(scene="B", serial=None, control_port=0, stream=StreamSettings(5.0, "raw", 80, 4))
    standin = StandIn(options)
    client = UdpControlClient(standin.daemon.control_address)
    acks = []
    client.subscribe(acks.append)
    client.start()
    standin.start()
    client.set_stream(stream_fps=30.0, image="jpeg", flow_stride=8)
    client.request_status()
    answered = wait_until(lambda: len(acks) >= 2, DEADLINE_S)
    standin.stop()
    client.stop()
    assert answered and standin.daemon.settings == StreamSettings(30.0, "jpeg", 80, 8)
    assert [a.cmd for a in acks][:2] == ["set", "status"] and all(a.ok for a in acks)
    assert acks[1].settings["flow_stride"] == 8 and acks[1].settings["image"] == "jpeg"
    with pytest.raises(ValueError):
        client.set_stream(stream_fps=-1)                        # refused before it is sent


def _cells_packet(seq: int) -> bytes:
    return encode_cells(CellsRecord(seq, seq * 2857, 0, 0, tuple([0.5] * 13), tuple([0.25] * 10), math.nan, math.nan))


def _pty():
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    return master, slave


@pytest.mark.slow
def test_a_serial_port_that_vanishes_is_reported_and_read_again_when_it_comes_back(tmp_path):
    # a stable name for a device that comes and goes, as udev's /dev/serial/by-id/... links are
    port = tmp_path / "ttyVS"
    master, slave = _pty()
    port.symlink_to(os.ttyname(slave))
    link = SerialReader(str(port))
    got = []
    link.subscribe(lambda m: got.append(m.seq))
    link.start()
    assert link.wait_ready(DEADLINE_S) and link.stats.snapshot().connected
    os.write(master, b"".join(_cells_packet(s) for s in range(5)))
    assert wait_until(lambda: len(got) == 5, DEADLINE_S)
    os.close(master)                                            # the device goes away
    os.close(slave)
    assert wait_until(lambda: not link.stats.snapshot().connected, DEADLINE_S)
    snap = link.stats.snapshot()
    assert snap.counters.get("port_lost", 0) == 1 and ("vanished" in snap.status or "cannot open" in snap.status)
    master, slave = _pty()                                      # ... and is plugged in again
    port.unlink()
    port.symlink_to(os.ttyname(slave))
    assert wait_until(lambda: link.opens == 2, DEADLINE_S)
    os.write(master, b"".join(_cells_packet(s) for s in range(5, 10)))
    assert wait_until(lambda: len(got) == 10, DEADLINE_S)
    snap = link.stats.snapshot()
    link.stop()
    os.close(master)
    os.close(slave)
    assert got == list(range(10)) and snap.connected and "open again" in snap.status


def test_nothing_from_a_wire_is_evaluated_or_unpickled():
    from pathlib import Path
    import transports
    for path in Path(transports.__file__).parent.rglob("*.py"):
        text = path.read_text()
        for bad in ("eval(", "exec(", "pickle", "marshal", "yaml.load("):
            assert bad not in text, f"{path.name} uses {bad}"


def test_a_frame_taken_before_a_change_of_stride_goes_out_at_the_new_stride_or_waits():
    """A camera process runs a few frames ahead: just after the operator asks for flow every 8th pixel,
    the daemon still holds frames whose flow was taken every 4th. It sends them subsampled to the new
    stride (the very values a frame taken at 8 holds), and holds back one taken coarser than asked."""
    from transports.codecs import decode_frame
    from transports.standin.daemon import CameraDaemon, Snapshot
    from transports.standin.faults import FaultInjector
    daemon = CameraDaemon(StreamSettings(30.0, "raw", 80, 8), [], None, FaultInjector(Faults()))
    try:
        full = np.random.default_rng(3).normal(size=(2, 240, 240)).astype(np.float32)
        image = np.zeros((240, 240), np.uint8)

        def snapshot(stride):
            return Snapshot(7, 20_000, 1.0, 2850.0, image, np.ascontiguousarray(full[:, ::stride, ::stride]),
                            (0.0,) * 13, (0.0,) * 10, 0.0, 0.0, 0, stride)

        sent = decode_frame(daemon.encode(snapshot(4))[0]).flow
        assert daemon.sendable(snapshot(4)) and sent.stride == 8 and sent.values.shape == (2, 30, 30)
        assert np.allclose(sent.values, decode_frame(daemon.encode(snapshot(8))[0]).flow.values)
        assert not daemon.sendable(snapshot(16))
    finally:
        daemon.sock.close()


def test_the_daemon_sends_each_camera_frame_once_when_the_camera_is_slower_than_the_stream():
    """On a loaded machine the camera makes fewer frames than the stream rate asks for: the daemon
    sends each frame once (a recording and its video hold no frame twice), not the newest every tick."""
    from transports.standin.daemon import CameraDaemon, Snapshot
    from transports.standin.faults import FaultInjector
    receiver = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    receiver.bind(("127.0.0.1", 0))
    receiver.settimeout(0.5)
    daemon = CameraDaemon(StreamSettings(100.0, "raw", 80, 8), [receiver.getsockname()], None,
                          FaultInjector(Faults()), udp_version=icd.UDP_VERSION)
    image = np.zeros((240, 240), np.uint8)
    flow = np.zeros((2, 30, 30), np.float32)
    try:
        daemon.start()
        for seq in (1, 2):
            daemon.offer(Snapshot(seq, 1000 * seq, 1.0, 2850.0, image, flow, (0.0,) * 13, (0.0,) * 10, 0.0, 0.0,
                                  0, 8))
            assert wait_until(lambda: daemon.frames_sent >= seq, DEADLINE_S)
            time.sleep(0.3)                               # 30 ticks of the 100 Hz stream without a new frame
        assert daemon.frames_sent == 2
        assert daemon.frames_late >= 2 * 15                # each tick without a new frame is counted
    finally:
        daemon.stop()
        receiver.close()
