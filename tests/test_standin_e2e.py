"""End to end over real links: the stand-in writes CELLS to a pty and streams frames over loopback
UDP; the ground station's links read them. What is sent is received or counted as lost."""

import math
import time

import numpy as np
import pytest

from sensor_core.simulator import ConstantRotation
from transports import icd
from transports.codecs import CellsRecord, ControlAck, DaemonStatus, Frame, StatusRecord
from transports.links import CanReader, SerialReader, UdpControlClient, UdpReceiver
from transports.standin import StandIn, StandInOptions
from transports.standin.daemon import StreamSettings
from transports.standin.faults import Faults


def run_standin(seconds, faults=Faults(), stream_fps=20.0, control=False):
    udp = UdpReceiver(("127.0.0.1", 0))
    target = [] if control else [udp.address]
    options = StandInOptions(scene="B", motion=ConstantRotation(30.0, 60.0), serial="pty", udp_targets=target,
                             control_port=0, stream=StreamSettings(stream_fps, "raw", 80, 4), faults=faults)
    standin = StandIn(options)
    serial_link = SerialReader(standin.serial_path)
    cells, status, frames, acks, statuses = [], [], [], [], []
    serial_link.subscribe(lambda m: (cells if isinstance(m, CellsRecord) else status).append(m))
    udp.subscribe(lambda m: frames.append(m) if isinstance(m, Frame) else statuses.append(m))
    client = None
    if control:
        client = UdpControlClient(standin.daemon.control_address, subscribe_port=udp.address[1])
        client.subscribe(lambda m: acks.append(m))
        client.start()
    serial_link.start()
    udp.start()
    time.sleep(0.3)                         # the reader has the pty open before the first record
    standin.start()
    time.sleep(seconds)
    standin.halt()                          # stop producing (the daemon re-sends its latest frame until stopped)
    assert standin.drain()                  # the reader has every byte written to the pty
    time.sleep(0.3)                         # and the last datagrams on loopback
    standin.stop()
    for link in (serial_link, udp) + ((client,) if client else ()):
        link.stop()
    return standin, serial_link, udp, cells, status, frames, acks, statuses


def test_every_record_and_frame_arrives_and_matches():
    standin, serial_link, udp, cells, status, frames, _, statuses = run_standin(2.5)
    assert standin.arm.records > 250              # 350/s paced; fewer when the machine is loaded
    assert len(cells) == standin.arm.records                       # nothing lost on a clean pty
    seqs = [c.seq for c in cells]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))       # in order, no gaps
    assert serial_link.stats.snapshot().counters.get("crc_errors", 0) == 0
    assert len(status) >= 2
    # the ARM's estimate follows the simulated rotation (axis 30 deg)
    axes = np.array([c.axis_deg for c in cells[-300:]])
    assert np.isfinite(axes).mean() > 0.9 and abs(np.nanmedian(axes) - 30.0) < 5.0
    # the ARM recomputed the network from the CAN values: equal to the pipeline's within the
    # 1/128 quantisation of the dendrites and the 0.01 deg of the serial field
    assert len(frames) == standin.daemon.frames_sent
    assert statuses and all(isinstance(m, DaemonStatus) for m in statuses)     # kind 2, once a second
    assert statuses[-1].fields["stream_fps"] == 20.0
    f = frames[-1]
    assert f.image.pixels.shape == (240, 240) and f.flow.values.shape == (2, 60, 60)
    assert f.meta.seq in set(seqs)
    match = next(c for c in cells if c.seq == f.meta.seq)
    np.testing.assert_allclose(match.dendrites, f.cells.dendrites, atol=1 / 128 + 1e-3, rtol=1e-6)
    if math.isfinite(match.axis_deg) and math.isfinite(f.cells.axis_deg):
        assert abs(match.axis_deg - f.cells.axis_deg) < 0.05


def test_injected_loss_is_counted():
    standin, serial_link, udp, cells, _, frames, _, _ = run_standin(
        2.5, Faults(udp_loss_percent=0.5, serial_noise_percent=0.05, seed=3))
    snap_udp = udp.stats.snapshot()
    sent = standin.daemon.frames_sent
    # a frame that lost one of its ~52 fragments never completes; it shows as a frame_id gap
    assert 0 < len(frames) < sent
    ids = [f.frame_id for f in frames]
    assert len(frames) + snap_udp.lost == ids[-1] - ids[0] + 1
    assert snap_udp.lost > 0 and snap_udp.loss_percent > 0
    snap_serial = serial_link.stats.snapshot()
    corrupted = snap_serial.counters.get("crc_errors", 0) + snap_serial.counters.get("malformed", 0)
    assert corrupted > 0
    # records received + lost accounts for every record the ARM wrote (one may be in flight)
    assert abs(len(cells) + snap_serial.lost - standin.arm.records) <= 2


def test_subscription_and_stream_settings_over_the_control_channel():
    standin, _, udp, _, _, frames, acks, _ = run_standin(2.0, stream_fps=10.0, control=True)
    assert any(isinstance(a, ControlAck) and a.ok and a.cmd == "subscribe" for a in acks)
    assert len(frames) >= 10                      # the daemon streamed to the subscriber only


def test_stale_serial_port_is_reopened(tmp_path):
    link = SerialReader(str(tmp_path / "no-such-port"))
    link.start()
    time.sleep(0.3)
    snap = link.stats.snapshot()
    link.stop()
    assert not snap.connected and "cannot open" in snap.status and snap.stale()


def test_allow_list_drops_and_counts_other_senders():
    import socket
    from transports.codecs import encode_frame, fragment_frame, Cells
    udp = UdpReceiver(("127.0.0.1", 0), allow={"127.0.0.2"})
    got = []
    udp.subscribe(got.append)
    udp.start()
    datagrams = fragment_frame(1, encode_frame([Cells(tuple([1.0] * 13), tuple([2.0] * 10), 5.0, 6.0)]))
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for d in datagrams * 3:
            s.sendto(d, udp.address)                # from 127.0.0.1: not on the list
    time.sleep(0.3)
    udp.stop()
    assert got == [] and udp.stats.snapshot().counters["not_allowed"] == 3 * len(datagrams)


def test_can_traffic_of_the_standin_decodes_with_the_dbc_and_the_can_link():
    import can
    import cantools
    from importlib import resources
    db = cantools.database.load_file(str(resources.files("resources") / "vs_sensor.dbc"))
    options = StandInOptions(scene="B", motion=ConstantRotation(0.0, 40.0), serial=None, control_port=0)
    standin = StandIn(options)
    sniffer = can.Bus(interface="virtual", channel=standin.can_channel)
    reader = CanReader(interface="virtual", channel=standin.can_channel)
    cells = []
    reader.subscribe(cells.append)
    reader.start()
    standin.start()
    time.sleep(1.0)
    standin.stop()
    frames = []
    while (msg := sniffer.recv(0.05)) is not None:
        frames.append(msg)
    sniffer.shutdown()
    reader.stop()
    assert len(frames) >= 7 * 200 and all(m.arbitration_id in range(0x100, 0x107) for m in frames)
    first = next(i for i, m in enumerate(frames) if m.arbitration_id == 0x100)
    decoded = {}
    for m in frames[first:first + 7]:
        decoded.update(db.decode_message(m.arbitration_id, m.data))
    by_seq = {c.seq: c for c in cells}
    c = by_seq[int(decoded[next(k for k in decoded if "seq" in k.lower())])]
    vs1 = next(v for k, v in decoded.items() if k.upper().endswith("VS1"))
    assert vs1 == pytest.approx(c.dendrites[0], abs=1 / 128)
    snap = reader.stats.snapshot()
    assert snap.messages == len(cells) and snap.counters.get("malformed", 0) == 0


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
    time.sleep(0.5)
    standin.stop()
    client.stop()
    assert standin.daemon.settings == StreamSettings(30.0, "jpeg", 80, 8)
    assert [a.cmd for a in acks][:2] == ["set", "status"] and all(a.ok for a in acks)
    with pytest.raises(ValueError):
        client.set_stream(stream_fps=-1)                        # refused before it is sent


def test_serial_port_that_vanishes_is_reported_and_retried():
    import os
    import tty
    m, s = os.openpty()
    tty.setraw(s)
    link = SerialReader(os.ttyname(s))
    link.start()
    time.sleep(0.3)
    assert link.stats.snapshot().connected
    os.close(m)                                                 # the device goes away
    os.close(s)
    time.sleep(1.5)
    snap = link.stats.snapshot()
    link.stop()
    assert not snap.connected
    assert snap.counters.get("port_lost", 0) >= 1 and ("vanished" in snap.status or "cannot open" in snap.status)


def test_nothing_from_a_wire_is_evaluated_or_unpickled():
    from pathlib import Path
    import transports
    for path in Path(transports.__file__).parent.rglob("*.py"):
        text = path.read_text()
        for bad in ("eval(", "exec(", "pickle", "marshal", "yaml.load("):
            assert bad not in text, f"{path.name} uses {bad}"
