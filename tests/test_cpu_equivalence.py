"""The CPU work taken out of the stand-in's frame loop and the station's link threads changed no
byte and no number: block floating point and its exponent alone (the bus check's) against the
straightforward code of the first release (kept here),
the slcan text of the CAN tap against python-can's format written out, and the ARM's serial output
written once a frame against the records encoded one by one."""

import math
import random

import can
import pytest

from transports.codecs import (CellsRecord, EstimateRecord, SerialDecoder, StatusRecord, block_float,
                               block_float_exponent, encode_cells, encode_estimate, encode_status)
from transports.links.slcan_stream import parse_slcan_frame, slcan_line


def reference_block_float(values, what="values"):
    """block_float as it was written first, in one function."""
    values = [float(v) for v in values]
    peak = 0.0
    for v in values:
        a = abs(v)
        if not a <= float.fromhex("0x1.fffffffffffffp+1023"):
            raise ValueError(f"{what} must be finite in ICD v2, got {v!r}")
        peak = max(peak, a)
    if peak == 0.0:
        return 0, [0] * len(values)
    _, x = math.frexp(peak)
    e = x - 15
    if round(math.ldexp(peak, -e)) > 32767:
        e += 1
    e = min(max(e, -128), 127)
    return e, [min(max(round(math.ldexp(v, -e)), -32767), 32767) for v in values]


def _groups():
    rng = random.Random(7)
    yield []
    yield [0.0] * 13
    yield [-0.0, 0.0, 5e-324]
    yield [32767.5, -32767.5, 1.0]                    # ties at the top
    yield [1e308, -1e308, 3.0]                        # the exponent at its top, mantissas clipped
    yield [2.0 ** -140, -(2.0 ** -150)]              # the exponent at its bottom, subnormal quotients
    yield [2.0 ** -128 * 3, 1.5 * 2.0 ** -129]
    for _ in range(3000):
        scale = 2.0 ** rng.randint(-160, 140)
        n = rng.choice((3, 6, 10, 11, 13))
        yield [rng.choice((rng.gauss(0, 1), rng.randint(-40000, 40000) / 2, 0.0)) * scale for _ in range(n)]


def test_block_float_and_its_exponent_alone_equal_the_first_releases_code_on_every_group():
    for values in _groups():
        expected = reference_block_float(values)
        assert block_float(values) == expected, values
        assert block_float_exponent(values) == expected[0], values


@pytest.mark.parametrize("bad", [[1.0, math.nan], [math.inf], [-math.inf, 0.0]])
def test_block_float_still_refuses_what_is_not_finite_with_a_sentence(bad):
    with pytest.raises(ValueError, match="must be finite"):
        block_float(bad, "dendrites")
    with pytest.raises(ValueError, match="must be finite"):
        block_float_exponent(bad, "dendrites")


def test_slcan_lines_are_python_cans_format_and_parse_back():
    rng = random.Random(3)
    for _ in range(2000):
        extended = rng.random() < 0.3
        arbitration_id = rng.randrange(1 << 29 if extended else 1 << 11)
        data = bytes(rng.randrange(256) for _ in range(rng.randint(0, 8)))
        message = can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=extended)
        head = f"T{arbitration_id:08X}{len(data)}" if extended else f"t{arbitration_id:03X}{len(data)}"
        line = slcan_line(message)
        assert line == head.encode() + data.hex().upper().encode() + b"\r"
        assert parse_slcan_frame(line[:-1]) == (arbitration_id, data, extended)


def test_the_arms_records_written_once_a_frame_are_the_records_encoded_one_by_one():
    from sensor_core import PipelineConfig
    from transports.codecs import CanCellFrame
    from transports.standin.arm_board import ArmStage
    from transports.standin.runner import _can_message

    def run(out):
        buses = [can.Bus(interface="virtual", channel=f"cpu-eq-{id(out)}-{c}") for c in range(2)]
        arm_buses = [can.Bus(interface="virtual", channel=f"cpu-eq-{id(out)}-{c}") for c in range(2)]
        state = [{"gain": 1.0, "mean_pixel": 10.0, "exposure_us": 2850, "gain_at_limit": False}] * 2
        arm = ArmStage(arm_buses, out, PipelineConfig(), lambda: state, cameras=2)
        rng = random.Random(5)
        writes = 0
        for seq in range(40):
            for camera in range(2):
                d = tuple(rng.gauss(0, 3) for _ in range(13))
                sums = tuple(abs(rng.gauss(100, 10)) for _ in range(11))
                for i, data in CanCellFrame(camera, seq, d, sums).encode():
                    buses[camera].send(_can_message(i, data))
            arm.poll()
            writes += 1
        for bus in buses + arm_buses:
            bus.shutdown()
        return arm

    chunks = []
    arm = run(chunks.append)
    stream = b"".join(chunks)
    assert len(chunks) == 40                              # one write a frame (its STATUS with the first)
    assert arm.records == 80 and arm.estimates == 40 and arm.bytes_written == len(stream)
    packets = [p + b"\x00" for p in stream.split(b"\x00")[:-1]]
    records = [SerialDecoder().feed(p) for p in packets]
    assert all(len(r) == 1 for r in records)              # whole records, none cut by a write
    encoders = {CellsRecord: encode_cells, EstimateRecord: encode_estimate, StatusRecord: encode_status}
    # each record's bytes are what its encoder makes of it alone, in the order the ARM made them
    assert [encoders[type(r[0])](r[0]) for r in records] == packets
    kinds = [type(r[0]) for r in records]
    assert kinds.count(CellsRecord) == 80 and kinds.count(EstimateRecord) == 40


def test_a_frames_records_that_find_the_port_full_each_count_as_a_write_error():
    from sensor_core import PipelineConfig
    from transports.codecs import CanCellFrame
    from transports.standin.arm_board import ArmStage
    from transports.standin.runner import _can_message

    def full(data):
        raise OSError("port full: nobody is reading")

    buses = [can.Bus(interface="virtual", channel=f"cpu-full-{c}") for c in range(2)]
    arm_buses = [can.Bus(interface="virtual", channel=f"cpu-full-{c}") for c in range(2)]
    state = [{"gain": 1.0, "mean_pixel": 10.0, "exposure_us": 2850, "gain_at_limit": False}] * 2
    arm = ArmStage(arm_buses, full, PipelineConfig(), lambda: state, cameras=2)
    arm._next_status = math.inf                           # no STATUS in this frame: two CELLS and the ESTIMATE
    for camera in range(2):
        for i, data in CanCellFrame(camera, 3, tuple(float(k) for k in range(13)), tuple(range(1, 12))).encode():
            buses[camera].send(_can_message(i, data))
    arm.poll()
    for bus in buses + arm_buses:
        bus.shutdown()
    assert (arm.records, arm.estimates, arm.write_errors, arm.bytes_written) == (2, 1, 3, 0)


def test_a_stamped_record_equals_what_dataclasses_replace_made_of_it_field_by_field():
    import dataclasses

    from transports.codecs import Cells, Frame, Meta, StatusRecord
    from transports.sensor_time import SensorClocks
    records = [CellsRecord(5, 1000, 1, 3, tuple(float(k) for k in range(13)), tuple(float(k) for k in range(10)),
                           1.5, -2.0, (1.0, 2.0)),
               EstimateRecord(5, 1000, 3, 3, 2, 10.0, 20.0), StatusRecord(5, 1000, 1.5, 2850, 40, 0, 3, 1),
               Frame(7, Meta(5, 10_000, 1.0, 2850.0, 4, 4, 1), None, None, Cells((0.0,) * 13, (0.0,) * 10, 1.0, 2.0))]
    fast, slow = SensorClocks(), SensorClocks()
    for record in records:
        got = fast.stamp(record, 1.0)
        expected = slow.stamp(record, 1.0)                 # the same clocks' arithmetic, a second set
        assert type(got) is type(record) and got.sensor_time == expected.sensor_time is not None
        for f in dataclasses.fields(record):               # everything else is the record's own
            if f.name != "sensor_time":
                assert getattr(got, f.name) is getattr(record, f.name), f.name
        assert record.sensor_time is None                  # the record itself is left as it came


def test_the_udp_receiver_read_without_blocking_takes_every_datagram_and_still_gives_up_a_frame_left_incomplete():
    """UdpReceiver reads its socket without blocking and waits on it only when it is empty: a burst
    of frames arrives whole, and a frame missing a datagram is still delivered incomplete once the
    reassembly's timeout has passed in silence."""
    import socket
    import time

    import numpy as np

    from transports.codecs import Cells, Flow, ImageRaw, Meta, encode_frame
    from transports.links import UdpReceiver
    from transports.udp_frames import frame_datagrams

    receiver = UdpReceiver(("127.0.0.1", 0))
    got = []
    receiver.subscribe(got.append)
    receiver.start()
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rng = np.random.default_rng(1)
    frames = []
    for frame_id in range(5):
        meta = Meta(frame_id, 1000 * frame_id, 1.0, 2850.0, 120, 120, 0)
        cells = Cells(tuple(float(k) for k in range(13)), (0.5,) * 10, 1.0, 2.0)
        body = encode_frame([meta, ImageRaw(120, 120, rng.integers(0, 256, (120, 120), dtype=np.uint8)),
                             Flow.from_values(rng.normal(size=(2, 30, 30)).astype(np.float32), 4), cells])
        frames.append(frame_datagrams(frame_id, body, encode_frame([meta, cells]), 0))
    try:
        for datagrams in frames[:4]:
            for d in datagrams:
                sender.sendto(d, receiver.address)
        for d in frames[4][:1] + frames[4][2:]:          # the last frame without its first data shard
            sender.sendto(d, receiver.address)
        deadline = time.monotonic() + 5
        while len(got) < 5 and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        started = time.monotonic()
        receiver.stop()
        stopped_in = time.monotonic() - started
        sender.close()
    assert [(f.frame_id, f.complete) for f in got] == [(0, True), (1, True), (2, True), (3, True), (4, False)]
    assert got[4].meta.seq == 4 and got[4].cells is not None          # its head came
    assert receiver.assembler.frames == 4 and receiver.assembler.frames_partial == 1
    assert stopped_in < 1.0


def test_what_a_bus_node_receives_of_an_fpga_frame_is_the_message_python_cans_own_copy_makes():
    import copy

    from transports.standin.runner import _can_message
    sent = _can_message(0x12B, bytes(range(8)))
    mine = copy.deepcopy(sent)
    theirs = can.Message.__deepcopy__(sent, {})            # python-can's own copy of the same message
    assert type(mine) is can.Message is type(theirs)
    for name in can.Message.__slots__:
        if name != "__weakref__":
            assert getattr(mine, name) == getattr(theirs, name), name
            assert type(getattr(mine, name)) is type(getattr(theirs, name)), name
    assert mine.data is not sent.data and isinstance(mine.data, bytearray)
    mine.data[0] = 99                                      # a receiver's copy is its own
    assert sent.data == bytes(range(8))
    a, b = can.Bus(interface="virtual", channel="cpu-eq-copy"), can.Bus(interface="virtual", channel="cpu-eq-copy")
    try:
        a.send(sent)
        got = b.recv(1.0)
    finally:
        a.shutdown()
        b.shutdown()
    assert type(got) is can.Message and (got.arbitration_id, bytes(got.data), got.is_rx) == (0x12B, bytes(range(8)), True)
