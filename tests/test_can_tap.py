"""The stand-in's CAN tap is an slcan adapter a host can use: it answers the Lawicel commands, sends
frames only while open at the bus's bitrate, and never cuts a line however slowly the host reads
(it drops whole frames instead and says so). python-can's own slcan client and the station's
receive-only reader both read it."""

import logging
import os
import select
import threading
import time
from importlib import resources

import can
import cantools
import pytest

from support import DEADLINE_S, wait_for, wait_until
from transports import icd
from transports.codecs import CanCellFrame
from transports.links import CanReader
from transports.links.slcan_stream import SlcanStreamBus, parse_slcan_line, slcan_line
from transports.standin import StandIn, StandInOptions
from transports.standin.can_tap import (ACK, ADAPTER_SERIAL, ADAPTER_VERSION, BELL, COMMAND_MAX, SLCAN_BITRATES,
                                        TAP_QUEUE_FRAMES, LawicelAdapter, SlcanTap)
from transports.standin.runner import SerialOut

CAMERA_FRAME_S = 1.0 / icd.SENSOR_FPS


def record(seq: int, camera: int = 0) -> list[can.Message]:
    """One camera frame's CAN frames, as the FPGA stage sends them."""
    sums = tuple(float(k) for k in range(1, 1 + len(icd.SUM_NAMES)))
    return [can.Message(arbitration_id=i, data=d, is_extended_id=False)
            for i, d in CanCellFrame(camera, seq, tuple(float(k) for k in range(icd.N_DENDRITES)), sums).encode()]


class FakeOut:
    """A port without a pty: takes `take` bytes per write (None: all), hands over what the host wrote."""
    path = "fake"

    def __init__(self, take=None):
        self.take = take
        self.written = bytearray()
        self.host = bytearray()

    def write_some(self, data) -> int:
        n = len(data) if self.take is None else min(self.take, len(data))
        self.written += bytes(data[:n])
        return n

    def read_available(self) -> bytes:
        data, self.host = bytes(self.host), bytearray()
        return data

    def unread(self) -> int:
        return 0

    def close(self) -> None:
        pass


# --- the adapter's commands, without a port --------------------------------------------------------

@pytest.mark.parametrize("commands, replies", [
    (b"\r", [ACK]),
    (b"V\r", [b"V" + ADAPTER_VERSION.encode() + ACK]),
    (b"N\r", [b"N" + ADAPTER_SERIAL.encode() + ACK]),
    (b"O\rO\rL\rC\rC\r", [ACK, BELL, BELL, ACK, ACK]),         # open once; close also when closed
    (b"L\rO\rC\rO\r", [ACK, BELL, ACK, ACK]),
    (b"S0\rS8\rS9\rS\rSX\rS10\r", [ACK, ACK, BELL, BELL, BELL, BELL]),
    (b"O\rS8\rC\rS8\r", [ACK, BELL, ACK, ACK]),                # no bitrate while open
    (b"F\rO\rF\r", [BELL, ACK, b"F00\r"]),                     # status only while open
    (b"Z1\rZ0\rO\rZ1\r", [ACK, ACK, ACK, BELL]),
    (b"O\rt1230\rT1234567800\rr1230\rR123456780\r", [ACK, BELL, BELL, BELL, BELL]),   # it only listens
    (b"X\r\xff\x00garbage\rv\rs011C\r", [BELL, BELL, BELL, BELL]),
])
def test_each_command_gets_a_lawicel_reply(commands, replies):
    assert LawicelAdapter().feed(commands) == replies


def test_the_version_and_serial_replies_are_what_python_can_parses():
    version = LawicelAdapter().command(b"V").decode()
    serial = LawicelAdapter().command(b"N").decode()
    assert len(version) == 6 and (int(version[1:3]), int(version[3:5])) == (1, 1)
    assert len(serial) == 6 and serial[1:-1].isalnum() and serial[1:-1] == ADAPTER_SERIAL


def test_bitrate_commands_follow_the_lawicel_table():
    assert list(SLCAN_BITRATES.values())[:7] == [10_000, 20_000, 50_000, 100_000, 125_000, 250_000, 500_000]
    assert SLCAN_BITRATES[b"S8"] == icd.CAN_BITRATE
    adapter = LawicelAdapter()
    assert adapter.bitrate == icd.CAN_BITRATE                   # no S command: the bus's
    for command, rate in SLCAN_BITRATES.items():
        assert adapter.command(command) == ACK and adapter.bitrate == rate


def test_commands_split_across_reads_and_garbage_are_answered_without_raising():
    adapter = LawicelAdapter()
    assert adapter.feed(b"V") == [] and adapter.feed(b"\r") == [b"V" + ADAPTER_VERSION.encode() + ACK]
    # an overlong unterminated command: discarded, one BELL, and its tail up to "\r" is skipped
    assert adapter.feed(b"A" * (COMMAND_MAX + 1)) == [BELL]
    assert adapter.feed(bytes(range(256)).replace(b"\r", b"") * 40) == []
    assert adapter.feed(b"tail\rO\r") == [ACK] and adapter.is_open


def test_no_frames_before_open_none_after_close():
    out = FakeOut()
    tap = SlcanTap(out)
    tap.send(record(0))
    assert out.written == b"" and tap.frames == tap.dropped == 0
    assert tap.status() == "CAN tap 0 frames, 0 dropped (reader slow), closed (waiting for O)"
    out.host += b"O\r"
    tap.send(record(1))
    assert out.written == ACK + b"".join(slcan_line(m) for m in record(1))
    assert tap.frames == icd.CAN_FRAMES_PER_CAMERA_FRAME_V2 and tap.status().endswith(", open")
    out.host += b"C\r"
    tap.send(record(2))
    assert out.written.endswith(slcan_line(record(1)[-1]) + ACK) and tap.frames == icd.CAN_FRAMES_PER_CAMERA_FRAME_V2


def test_a_host_at_another_bitrate_gets_no_frames_and_one_warning(caplog):
    out = FakeOut()
    tap = SlcanTap(out)
    out.host += b"C\rS6\rO\r"
    with caplog.at_level(logging.WARNING, logger="transports.standin.can_tap"):
        for seq in range(5):
            tap.send(record(seq))
    assert out.written == ACK * 3 and tap.frames == tap.dropped == 0
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "500 kbit/s" in warnings[0] and "1000 kbit/s" in warnings[0]
    assert "open at 500 kbit/s" in tap.status()
    out.host += b"C\rS8\rO\r"                                   # the right one: frames flow
    tap.send(record(5))
    assert tap.frames == icd.CAN_FRAMES_PER_CAMERA_FRAME_V2


def test_frames_that_find_the_queue_full_are_dropped_whole_and_flagged_by_F():
    out = FakeOut(take=0)                                       # nobody reads
    tap = SlcanTap(out)
    out.host += b"O\r"
    n = icd.CAN_FRAMES_PER_CAMERA_FRAME_V2
    sets = TAP_QUEUE_FRAMES // n + 3
    for seq in range(sets):
        tap.send(record(seq))
    assert tap.frames == 0 and tap.dropped == sets * n - TAP_QUEUE_FRAMES
    out.host += b"F\rV\r"                                       # replies wait behind the queue, never dropped
    tap.send(record(sets))
    assert tap.dropped == (sets + 1) * n - TAP_QUEUE_FRAMES
    out.take = None                                             # the reader catches up
    assert tap.unread() == 0
    lines = out.written.split(b"\r")
    assert lines[0] == b"" and lines[-1] == b""
    frames = [parse_slcan_line(line) for line in lines[1:TAP_QUEUE_FRAMES + 1]]
    assert len(frames) == tap.frames == TAP_QUEUE_FRAMES
    assert lines[TAP_QUEUE_FRAMES + 1:-1] == [b"F09", b"V" + ADAPTER_VERSION.encode()]   # overrun + queue full
    out.host += b"F\rF\r"                                       # the last record's drops, then none
    tap.send([])
    assert out.written.endswith(b"F08\rF00\r")


def test_a_port_that_takes_part_of_a_line_gets_the_rest_next_time():
    out = FakeOut(take=7)                                       # cuts every line
    tap = SlcanTap(out)
    out.host += b"O\r"
    expected = ACK
    for seq in range(40):
        tap.send(record(seq))
        expected += b"".join(slcan_line(m) for m in record(seq))
    assert 0 < tap.frames < 40 * icd.CAN_FRAMES_PER_CAMERA_FRAME_V2
    out.take = None
    assert tap.unread() == 0
    assert out.written == expected and tap.frames == 40 * icd.CAN_FRAMES_PER_CAMERA_FRAME_V2 and tap.dropped == 0


def test_z1_frames_carry_the_milliseconds_of_the_minute():
    now = [100.0]
    out = FakeOut()
    tap = SlcanTap(out, clock=lambda: now[0])
    out.host += b"Z1\rO\r"
    now[0] = 100.0 + 61.2345                                    # 61,234 ms after power-up: 1,234 in the minute
    tap.send(record(0)[:1])
    line = out.written.split(b"\r")[2]
    assert line == slcan_line(record(0)[0])[:-1] + b"04D2"
    assert parse_slcan_line(line).data == record(0)[0].data    # the station's parser takes it
    now[0] = 100.0 + 59.9999
    tap.send(record(0)[:1])
    assert out.written.split(b"\r")[3].endswith(b"EA5F")        # 59,999: the last of the minute


@pytest.mark.parametrize("line", [b"t1232AABBEA5", b"t1232AABBEA5G", b"t1232AABB EA5", b"t1232AABBEA5F0",
                                  b"t1238DEAD0000", b"t1232 AABBEA5F"])
def test_only_the_four_timestamp_digits_may_follow_the_data(line):
    with pytest.raises(ValueError, match="malformed slcan line"):
        parse_slcan_line(line)


def is_open(tap: SlcanTap) -> bool:
    """Whether the host's O has reached the tap (`unread` polls its commands, as a sent record does)."""
    tap.unread()
    return tap.adapter.is_open


def read_all(fd: int, chunks: list, tap: SlcanTap) -> bool:
    """Reads what `fd` (non-blocking) holds; True once the tap's queue is empty and every frame it
    wrote has arrived (a pty hands bytes over a moment after they were written), after the ACK of O."""
    try:
        while True:
            chunks.append(os.read(fd, 65536))
    except BlockingIOError:
        pass
    return tap.unread() == 0 and sum(c.count(b"\r") for c in chunks) >= tap.frames + 1


# --- over a real pty --------------------------------------------------------------------------------

@pytest.mark.slow
def test_a_slow_reader_gets_only_whole_lines_and_the_tap_counts_the_drops():
    tap = SlcanTap(SerialOut("pty"))
    fd = os.open(tap.path, os.O_RDWR | os.O_NOCTTY)
    chunks, stop = [], threading.Event()

    def slow_reader():
        while not stop.is_set():
            if select.select([fd], [], [], 0.05)[0]:
                chunks.append(os.read(fd, 64))
            time.sleep(0.005)                                   # ~12 KB/s at most: far below 3,500 frames/s

    try:
        os.write(fd, b"O\r")
        wait_for(lambda: is_open(tap), DEADLINE_S, "the tap to take O")
        reader = threading.Thread(target=slow_reader, daemon=True)
        reader.start()
        sets = int(3.0 * icd.SENSOR_FPS)                        # 3 s of one camera's bus: 3,500 frames/s
        start = time.monotonic()
        for seq in range(sets):
            tap.send(record(seq))
            delay = start + (seq + 1) * CAMERA_FRAME_S - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        stop.set()
        reader.join(5)
        os.set_blocking(fd, False)

        wait_for(lambda: read_all(fd, chunks, tap), DEADLINE_S, "the reader to take the rest")   # fast now
    finally:
        os.close(fd)
        tap.close()
    stream = b"".join(chunks)
    assert stream.startswith(ACK) and stream.endswith(b"\r")    # the ACK of O first; no cut line at the end
    lines = stream[1:].split(b"\r")[:-1]
    frames = [parse_slcan_line(line) for line in lines]         # every line whole and well formed
    assert len(frames) == tap.frames and tap.dropped > 0
    assert tap.frames + tap.dropped == sets * icd.CAN_FRAMES_PER_CAMERA_FRAME_V2
    print(f"slow reader: {tap.frames} frames whole, {tap.dropped} dropped")


def test_on_a_real_port_the_tap_writes_whole_lines_only_and_drops_when_it_is_full():
    import tty
    host, device = os.openpty()                                 # the port's far end is the host
    tty.setraw(host)
    tty.setraw(device)
    tap = SlcanTap(SerialOut(os.ttyname(device)))               # pyserial on the port, as for /dev/ttyUSB0
    try:
        os.write(host, b"O\r")
        wait_for(lambda: is_open(tap), DEADLINE_S, "the tap to take O")
        sets = 300                                              # 3,000 frames, ~66 KB: more than the port holds
        for seq in range(sets):
            tap.send(record(seq))
        assert tap.dropped > 0
        os.set_blocking(host, False)
        chunks = []
        wait_for(lambda: read_all(host, chunks, tap), DEADLINE_S, "the host to read the port")
    finally:
        tap.close()
        os.close(host)
        os.close(device)
    stream = b"".join(chunks)
    assert stream.startswith(ACK) and stream.endswith(b"\r")
    frames = [parse_slcan_line(line) for line in stream[1:].split(b"\r")[:-1]]
    assert len(frames) == tap.frames and tap.frames + tap.dropped == sets * icd.CAN_FRAMES_PER_CAMERA_FRAME_V2


def test_the_station_reader_opens_the_adapter_and_closes_it_at_shutdown():
    import tty
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    try:
        bus = SlcanStreamBus(os.ttyname(slave))
        assert os.read(master, 100) == b"O\r"
        os.write(master, ACK + slcan_line(record(3)[0]) + BELL + ACK)   # replies are skipped
        msg = bus.recv(2.0)
        assert msg is not None and msg.arbitration_id == record(3)[0].arbitration_id and bus.recv(0.1) is None
        bus.shutdown()
        assert os.read(master, 100) == b"C\r"
        gone = SlcanStreamBus(os.ttyname(slave))
    finally:
        os.close(master)                                        # the port goes away: C is given up quietly
    gone.shutdown()
    os.close(slave)


def _standin_with_tap() -> StandIn:
    return StandIn(StandInOptions(can_tap="pty", serial=None, control_port=None, realtime=True))


@pytest.mark.process
def test_python_cans_slcan_client_reads_the_tap():
    db = cantools.database.load_file(str(resources.files("resources") / "vs_sensor.dbc"))
    standin = _standin_with_tap().start()
    bus = None
    try:
        bus = can.Bus(interface="slcan", channel=standin.can_tap_path, sleep_after_open=0, bitrate=icd.CAN_BITRATE)
        assert bus.get_version(5) == (int(ADAPTER_VERSION[:2]), int(ADAPTER_VERSION[2:]))
        assert bus.get_serial_number(5) == ADAPTER_SERIAL
        got, undecoded = 0, 0
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline:
            msg = bus.recv(0.1)                                 # a cut line would raise here
            if msg is None:
                continue
            got += 1
            try:
                db.decode_message(msg.arbitration_id, msg.data)
            except (KeyError, ValueError, cantools.database.errors.DecodeError):
                undecoded += 1
        assert bus.get_version(5) == (int(ADAPTER_VERSION[:2]), int(ADAPTER_VERSION[2:]))   # answered behind the frames queued
    finally:
        if bus is not None:
            bus.shutdown()
        standin.stop()
    tap = standin.can_tap
    print(f"python-can slcan: {got} frames in 10 s; the tap wrote {tap.frames}, dropped {tap.dropped}")
    assert got >= 1000 and undecoded == 0


@pytest.mark.process
def test_the_station_can_reader_receives_cell_sets_from_the_tap():
    standin = _standin_with_tap()
    reader = CanReader(interface="slcan-stream", channel=standin.can_tap_path)   # opens it before the start
    cells = []
    reader.subscribe(cells.append)
    reader.start()
    wait_for(lambda: is_open(standin.can_tap), DEADLINE_S, "the tap to take O")
    standin.start()
    try:
        assert wait_until(lambda: len(cells) >= 100, DEADLINE_S * 2)
        standin.halt()
        assert standin.drain()
        snap = reader.stats.snapshot()
        reader.stop()                                           # sends C
        wait_for(lambda: not is_open(standin.can_tap), DEADLINE_S, "the tap to be closed")
    finally:
        reader.stop()
        standin.stop()
    tap = standin.can_tap
    # every frame sent after the reader's O was written whole or dropped whole: none was cut
    assert tap.frames + tap.dropped == standin.can_frames_sent and tap.frames >= 100 * icd.CAN_FRAMES_PER_CAMERA_FRAME_V2
    assert snap.counters.get("malformed", 0) == 0 and all(c.sums is not None for c in cells)
    assert all(a.seq < b.seq for a, b in zip(cells, cells[1:]))


@pytest.mark.process
def test_with_two_cameras_one_tap_carries_both_buses_from_an_open_without_a_bitrate():
    """docs/icd.md 9.8: before any S the tap runs at the bus's 1 Mbit/s, so an O alone starts the
    frames; with two cameras the one tap carries both cameras' buses, told apart by identifier."""
    standin = StandIn(StandInOptions(cameras=2, can_tap="pty", serial=None, control_port=None, realtime=False))
    fd = os.open(standin.can_tap_path, os.O_RDWR | os.O_NOCTTY)
    try:
        assert standin.can_tap.adapter.bitrate == icd.CAN_BITRATE
        os.write(fd, b"O\r")
        wait_for(lambda: is_open(standin.can_tap), DEADLINE_S, "the tap to take O")
        standin.run_frames(3)
        text = b""
        while text.count(b"\r") < 1 + 3 * 2 * icd.CAN_FRAMES_PER_CAMERA_FRAME_V2:
            ready, _, _ = select.select([fd], [], [], DEADLINE_S)
            assert ready, text
            text += os.read(fd, 65536)
    finally:
        os.close(fd)
        standin.stop()
    lines = text.split(b"\r")
    assert lines[0] == b""                                       # the ACK of O
    frames = [parse_slcan_line(line) for line in lines[1:1 + 3 * 2 * icd.CAN_FRAMES_PER_CAMERA_FRAME_V2]]
    cameras = [(m.arbitration_id - icd.CAN_BASE_ID) // icd.CAN_CAMERA_STRIDE for m in frames]
    assert cameras.count(0) == cameras.count(1) == 3 * icd.CAN_FRAMES_PER_CAMERA_FRAME_V2


def test_the_arms_records_on_a_real_port_are_never_cut_when_it_fills():
    """The ARM's serial output to a real port (pyserial, as for /dev/ttyUSB0) that its reader leaves
    full: each write goes out whole or not at all (pyserial's own non-blocking write spun while the
    port was full, then returned a partial count: a cut record)."""
    import tty
    from transports.codecs import CellsRecord, SerialDecoder, encode_cells
    host, device = os.openpty()
    tty.setraw(host)
    tty.setraw(device)
    out = SerialOut(os.ttyname(device), lag_grace_s=0.02)
    records = [encode_cells(CellsRecord(k, k * 2857, 0, 3, (k / 128,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON,
                                        1.0, 2.0)) for k in range(3000)]       # ~200 KB: more than the port holds
    written = failed = 0
    try:
        for packet in records:
            try:
                out.write(packet)
                written += 1
            except OSError:
                failed += 1
        os.set_blocking(host, False)
        data = bytearray()
        while True:
            try:
                chunk = os.read(host, 65536)
            except BlockingIOError:
                break
            if not chunk:
                break
            data += chunk
    finally:
        out.close()
        os.close(host)
        os.close(device)
    decoder = SerialDecoder()
    got = decoder.feed(bytes(data))
    assert failed > 0 and written > 0                             # the port did fill
    assert len(got) == written and decoder.crc_errors == 0 and decoder.malformed == 0
