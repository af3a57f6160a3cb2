"""The flight controller's MAVLink link: an independent pymavlink sender into a real recording, what the
link sends (and never sends), TIMESYNC on loopback, and garbage, silence and a vanishing port."""

import json
import os
import socket
import struct
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

from groundstation.recording.mcap_io import scan  # noqa: E402
from support import start_mavlink_recorder, wait_until  # noqa: E402
from transports.links.udp import free_udp_port  # noqa: E402
from transports.links.mavlink_link import (SENT_COMMANDS, SENT_MESSAGE_IDS, MavlinkLink, MavlinkMessage,  # noqa: E402
                                           parse_connection)

F32 = struct.Struct("<f")


def f32(x: float) -> float:
    return F32.unpack(F32.pack(x))[0]


class Vehicle:
    """A fake autopilot on a UDP socket, with pymavlink's own encoder and parser (no project code)."""

    def __init__(self, system=1, component=1):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=component)
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.received = []                     # every message the station sent
        self.raw = bytearray()                 # ... and every byte

    def send(self, message, to) -> None:
        self.sock.sendto(message.pack(self.mav), to)

    def poll(self, seconds: float, answer=None):
        """Receive for `seconds`; answer(message, sender) is called at once for each message."""
        deadline = time.monotonic() + seconds
        sender = None
        while time.monotonic() < deadline:
            try:
                data, sender = self.sock.recvfrom(4096)
            except socket.timeout:
                continue
            self.raw += data
            for m in self.parser.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    self.received.append(m)
                    if answer is not None:
                        answer(m, sender)
        return sender


def test_connection_strings():
    assert parse_connection("udpin:0.0.0.0:14550") == ("udpin:0.0.0.0:14550", {})
    assert parse_connection("/dev/ttyACM1,921600") == ("/dev/ttyACM1", {"baud": 921600})
    for bad in ("", "/dev/ttyACM1,fast", "/dev/ttyACM1,0"):
        with pytest.raises(ValueError):
            parse_connection(bad)


@pytest.mark.process
def test_an_independent_sender_is_recorded_exactly(tmp_path):
    """pymavlink's own encoder streams HIGHRES_IMU at 200 Hz and HEARTBEAT at 1 Hz into `groundstation
    record --mavlink`: at least 99 % of the messages are in /mavlink/HIGHRES_IMU, the values exact."""
    out = tmp_path / "fc.mcap"
    recorder, port = start_mavlink_recorder(out)
    try:
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sent = []
        time.sleep(0.5)                          # the worker opens its connection after the bind
        t0 = time.perf_counter()
        for i in range(600):                     # 3 s at 200 Hz
            if i % 200 == 0:
                sock.sendto(mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0,
                                                 mavlink2.MAV_STATE_ACTIVE).pack(mav), ("127.0.0.1", port))
            fields = (1_000_000 + 5000 * i, 0.1 * i, -0.2, -9.81, 0.001 * i, -0.002 * i, 0.5, 0.2, 0.0, 0.4,
                      1013.25, 0.0, 100.0, 25.0, 0x3F)
            sock.sendto(mav.highres_imu_encode(*fields).pack(mav), ("127.0.0.1", port))
            sent.append(fields)
            pause = t0 + (i + 1) / 200 - time.perf_counter()
            if pause > 0:
                time.sleep(pause)
        time.sleep(1.0)
    finally:
        recorder.terminate()
        _, err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, err
    messages = [m for m in scan(out) if m.topic.startswith("/mavlink/")]
    imu = [json.loads(m.data) for m in messages if m.topic == "/mavlink/HIGHRES_IMU"]
    assert len(imu) >= 0.99 * len(sent)
    # the summary counts what the file holds, by family: a MAVLink-only session wrote its messages
    # (it said "0 records" before)
    summary = err.strip().splitlines()[-1]
    assert f"/mavlink {len(messages):,}" in summary and ": 0 serial records, 0 camera frames" in summary, summary
    by_time = {d["time_usec"]: d for d in imu}
    names = ("time_usec", "xacc", "yacc", "zacc", "xgyro", "ygyro", "zgyro")
    for fields in sent:
        got = by_time.get(fields[0])
        if got is not None:
            assert [got[n] for n in names[1:]] == [f32(v) for v in fields[1:7]]
    beats = [json.loads(m.data) for m in messages if m.topic == "/mavlink/HEARTBEAT"]
    assert len(beats) >= 2 and all(b["autopilot"] == mavlink2.MAV_AUTOPILOT_PX4 for b in beats)
    assert any(m.schema == "mavlink.HIGHRES_IMU" for m in messages)


def started_link(connection: str) -> tuple[MavlinkLink, list]:
    """A running MavlinkLink and the list its messages are appended to."""
    link = MavlinkLink(connection)
    got: list = []
    link.subscribe(got.append)
    link.start()
    return link, got


@pytest.mark.slow
def test_the_link_asks_for_rates_keeps_time_and_sends_nothing_else():
    vehicle = Vehicle()
    link, got = started_link(f"udpout:127.0.0.1:{vehicle.port}")
    try:
        station = vehicle.poll(1.5)              # its heartbeat reaches the vehicle
        assert station is not None
        offset_ns = 5_000_000_000                # the vehicle's clock is 5 s ahead
        deadline = time.monotonic() + 8
        def answer(m, sender):                   # a TIMESYNC request is answered at once, as an autopilot does
            if m.get_type() == "TIMESYNC" and m.tc1 == 0:
                vehicle.send(mavlink2.MAVLink_timesync_message(time.monotonic_ns() + offset_ns, m.ts1), sender)

        while time.monotonic() < deadline and link.clock.exchanges < 3:
            vehicle.send(mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                            0, 0, mavlink2.MAV_STATE_ACTIVE, 3), station)
            vehicle.poll(0.3, answer)
        assert link.clock.exchanges >= 3
        assert abs(link.clock.offset_ns - offset_ns) < 1e6           # within 1 ms on loopback
    finally:
        link.stop()
    assert vehicle.raw[0] == mavlink2.PROTOCOL_MARKER_V2                  # MAVLink 2 framing
    ids = {m.get_msgId() for m in vehicle.received}
    assert ids <= SENT_MESSAGE_IDS and mavlink2.MAVLINK_MSG_ID_HEARTBEAT in ids
    commands = [m for m in vehicle.received if m.get_type() == "COMMAND_LONG"]
    assert commands and {c.command for c in commands} <= SENT_COMMANDS
    asked = {int(c.param1): c.param2 for c in commands}
    assert asked == {mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU: 4000.0, mavlink2.MAVLINK_MSG_ID_ATTITUDE: 20000.0}
    assert all(c.target_system == 1 and c.target_component == 1 for c in commands)
    # every byte the station sent parses as one of those messages: nothing else went out
    parser = mavlink2.MAVLink(None)
    parser.robust_parsing = True
    parsed = parser.parse_buffer(bytes(vehicle.raw)) or []
    assert all(m.get_type() != "BAD_DATA" and m.get_msgId() in SENT_MESSAGE_IDS for m in parsed)
    assert sum(len(m.get_msgbuf()) for m in parsed) == len(vehicle.raw)
    assert any(isinstance(m, MavlinkMessage) and m.name == "HEARTBEAT" for m in got)


@pytest.mark.slow
def test_an_autopilot_that_never_answers_is_reported_not_fatal():
    port = free_udp_port()                       # nobody there
    link = MavlinkLink(f"udpout:127.0.0.1:{port}")
    link.start()
    try:
        time.sleep(1.5)
        snap = link.stats.snapshot()
        assert link.running and snap.messages == 0 and snap.stale() and link.vehicle is None
        assert snap.counters.get("sent_COMMAND_LONG", 0) == 0     # no vehicle heard: nothing asked of it
    finally:
        link.stop()


@pytest.mark.slow
def test_a_port_that_cannot_be_opened_is_retried():
    link = MavlinkLink("/dev/no-such-autopilot,57600")
    link.start()
    try:
        assert wait_until(lambda: link.events["open_failures"] >= 2, 5)
        assert link.running and "cannot open" in link.stats.status and not link.stats.connected
    finally:
        link.stop()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                  HealthCheck.function_scoped_fixture])
@given(st.lists(st.binary(min_size=1, max_size=300), min_size=1, max_size=8), st.integers(0, 40))
def test_garbage_and_truncated_frames_are_counted_and_the_link_goes_on(link_and_port, junk, cut):
    link, port, got = link_and_port
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    good = mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 4).pack(mav)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for blob in junk:
        sock.sendto(blob, ("127.0.0.1", port))
        sock.sendto(b"\xfd" + blob[:cut], ("127.0.0.1", port))          # a MAVLink 2 start, then truncated
    before = len(got)
    sock.sendto(good, ("127.0.0.1", port))
    assert wait_until(lambda: len(got) > before, 5)                     # still alive, still parsing
    assert link.running
    assert all(isinstance(m, MavlinkMessage) for m in got)


@pytest.fixture(scope="module")
def link_and_port():
    port = free_udp_port()
    link, got = started_link(f"udpin:127.0.0.1:{port}")
    assert link.wait_ready(5)
    time.sleep(0.3)
    yield link, port, got
    counters = link.stats.snapshot().counters
    link.stop()
    assert counters.get("bad_data", 0) + counters.get("crc_errors", 0) > 0     # the garbage was seen


@pytest.mark.slow
def test_the_simulated_autopilot_through_the_real_link():
    """The stand-in's flight controller into the station's link on loopback: its gyro arrives in the
    sensor's axes with the rotation's axis and rate, its clock is found by TIMESYNC, and the rates the
    link asks for are what it sends."""
    import math

    from groundstation import topics
    from groundstation.streams.hub import DataHub
    from sensor_core.simulator import ConstantRotation
    from transports.standin.autopilot import SimulatedAutopilot

    port = free_udp_port()
    link = MavlinkLink(f"udpin:127.0.0.1:{port}", rates={"HIGHRES_IMU": 100.0, "ATTITUDE": 50.0})
    hub = DataHub()
    link.subscribe(hub.receive)
    link.start()
    assert link.wait_ready(5)
    autopilot = SimulatedAutopilot(f"udpout:127.0.0.1:{port}", ConstantRotation(30.0, 60.0), seed=1,
                                   time_origin=time.perf_counter())
    autopilot.start()
    try:
        assert wait_until(lambda: link.clock.exchanges >= 2, 10)
        time.sleep(1.0)
        first = hub.count(topics.mavlink_topic("HIGHRES_IMU"))
        time.sleep(2.0)
        imu_rate = (hub.count(topics.mavlink_topic("HIGHRES_IMU")) - first) / 2.0
        per_type = link.stats.snapshot().counters
    finally:
        autopilot.stop()
        link.stop()
    assert 60 <= imu_rate <= 130                            # asked for 100 Hz instead of its default 250
    assert 60 <= per_type["hz_HIGHRES_IMU"] <= 130 and 20 <= per_type["hz_ATTITUDE"] <= 70
    gyro = hub.history(topics.STATION_GYRO, 2.0)
    assert gyro.size > 50
    assert abs(float(np.median(gyro["axis"])) - 30.0) < 1.0 and abs(float(np.median(gyro["rate"])) - 60.0) < 1.0
    # the autopilot's clock counts from its boot; the offset to ours is found, and is stable
    assert math.isfinite(link.clock.offset_ns) and link.clock.rtt_ms < 50


@pytest.mark.slow
def test_a_serial_port_that_vanishes_is_reported_and_reopened():
    import tty
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    link, got = started_link(f"{os.ttyname(slave)},57600")
    try:
        assert link.wait_ready(5)
        time.sleep(0.3)
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        os.write(master, mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4, 0, 0, 4).pack(mav))
        assert wait_until(lambda: len(got) == 1, 5)
        os.close(master)                                 # the autopilot's USB cable is pulled
        os.close(slave)
        assert wait_until(lambda: link.events["open_failures"] >= 1, 10)
        assert link.running and "retrying" in link.stats.status and not link.stats.connected
    finally:
        link.stop()


@pytest.mark.slow
def test_an_autopilot_without_highres_imu_is_asked_for_scaled_imu():
    vehicle = Vehicle()
    link = MavlinkLink(f"udpout:127.0.0.1:{vehicle.port}", request_retry_s=0.2, request_tries=2)
    link.start()
    try:
        station = vehicle.poll(1.5)
        assert station is not None
        deadline = time.monotonic() + 6
        while time.monotonic() < deadline:
            vehicle.send(mavlink2.MAVLink_heartbeat_message(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                                            0, 0, mavlink2.MAV_STATE_ACTIVE, 3), station)
            vehicle.poll(0.2)
            asked = [int(m.param1) for m in vehicle.received if m.get_type() == "COMMAND_LONG"]
            if mavlink2.MAVLINK_MSG_ID_SCALED_IMU in asked:
                break
    finally:
        link.stop()
    asked = [int(m.param1) for m in vehicle.received if m.get_type() == "COMMAND_LONG"]
    assert asked.count(mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU) == 2            # tried twice, never came ...
    assert mavlink2.MAVLINK_MSG_ID_SCALED_IMU in asked                       # ... so SCALED_IMU instead


def test_a_message_whose_own_time_does_not_fit_an_mcap_time_is_recorded_at_time_0(tmp_path):
    """A HIGHRES_IMU with time_usec = 2**60 (a u64 on the wire, 1000 times too many ns for MCAP's u64
    publish_time) stopped the whole recording ("recorder stopped by an error"): it is recorded with
    publish_time 0 (no own time), and the recording goes on."""
    from groundstation import topics
    from groundstation.recording.recorder import Recorder
    fields = {"time_usec": 2**60, "xgyro": 0.5}
    odd = MavlinkMessage("HIGHRES_IMU", 105, fields, 1, 1, 0)
    assert odd.time_ns == 0
    assert MavlinkMessage("HIGHRES_IMU", 105, {"time_usec": 5, "xgyro": 0.5}, 1, 1, 1).time_ns == 5000
    path = tmp_path / "odd.mcap"
    recorder = Recorder(path)
    recorder.offer(topics.mavlink_topic("HIGHRES_IMU"), odd, 1.0)
    recorder.offer(topics.mavlink_topic("HIGHRES_IMU"), MavlinkMessage("HIGHRES_IMU", 105, fields, 1, 1, 1), 1.1)
    assert recorder.stop() is None
    times = [m.publish_time for m in scan(path) if m.topic == "/mavlink/HIGHRES_IMU"]
    assert times == [0, 0]
