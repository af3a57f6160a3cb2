"""End to end over real links: the stand-in writes CELLS to a pty and streams frames over loopback
UDP; the ground station's links read them. What is sent is received or counted as lost."""

import math
import time

import numpy as np
import pytest

from sensor_core.simulator import ConstantRotation
from transports import icd
from transports.codecs import CellsRecord, ControlAck, Frame, StatusRecord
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
    cells, status, frames, acks = [], [], [], []
    serial_link.subscribe(lambda m: (cells if isinstance(m, CellsRecord) else status).append(m))
    udp.subscribe(lambda m: frames.append(m) if isinstance(m, Frame) else None)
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
    standin._stop.set()
    standin._thread.join(5)
    time.sleep(0.5)                         # let the last records and datagrams drain
    standin.stop()
    for link in (serial_link, udp) + ((client,) if client else ()):
        link.stop()
    return standin, serial_link, udp, cells, status, frames, acks


def test_every_record_and_frame_arrives_and_matches():
    standin, serial_link, udp, cells, status, frames, _ = run_standin(2.5)
    assert standin.arm.records > 600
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
    f = frames[-1]
    assert f.image.pixels.shape == (240, 240) and f.flow.values.shape == (2, 60, 60)
    assert f.meta.seq in set(seqs)
    match = next(c for c in cells if c.seq == f.meta.seq)
    np.testing.assert_allclose(match.dendrites, f.cells.dendrites, atol=1 / 128 + 1e-3, rtol=1e-6)
    if math.isfinite(match.axis_deg) and math.isfinite(f.cells.axis_deg):
        assert abs(match.axis_deg - f.cells.axis_deg) < 0.05


def test_injected_loss_is_counted():
    standin, serial_link, udp, cells, _, frames, _ = run_standin(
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
    standin, _, udp, _, _, frames, acks = run_standin(2.0, stream_fps=10.0, control=True)
    assert any(isinstance(a, ControlAck) and a.ok and a.cmd == "subscribe" for a in acks)
    assert len(frames) >= 10                      # the daemon streamed to the subscriber only


def test_stale_serial_port_is_reopened(tmp_path):
    link = SerialReader(str(tmp_path / "no-such-port"))
    link.start()
    time.sleep(0.3)
    snap = link.stats.snapshot()
    link.stop()
    assert not snap.connected and "cannot open" in snap.status and snap.stale()
