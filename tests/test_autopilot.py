"""The simulated flight controller (transports/standin/autopilot.py), heard through pymavlink on UDP
loopback: its rates, its gyro against the simulator's truth, its attitude against camera 0's
orientation, SET_MESSAGE_INTERVAL, COMMAND_ACK, TIMESYNC, and garbage on its port. Rates are
counted with generous bounds: the machine is shared."""

from __future__ import annotations

import math
import socket
import time

import numpy as np
import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from sensor_core.geometry import axis_vector, rotation_matrix
from sensor_core.trajectory import AxisSteps, ConstantRotation, FlightVolume, make_trajectory
from transports.standin import cli as standin_cli
from transports.standin.autopilot import (GYRO_BIAS_WALK_DPS_RTS, GYRO_NOISE_DENSITY_DPS_RTHZ, GYRO_TURN_ON_BIAS_DPS,
                                          HIGHRES_IMU_FIELDS, MAX_BACKLOG_S, SimulatedAutopilot, TrueMotion, frd_rates)
from transports.standin.process import options_from_json, options_to_json
from transports.standin.runner import StandInOptions

from support import wait_for

FLIP_Z = np.diag([1.0, 1.0, -1.0])          # camera-0 components (Z up) <-> FRD / NED components (z down)
GCS_SYSTEM, GCS_COMPONENT = 255, 190


def receiver() -> mavutil.mavfile:
    """A ground station's end: udpin on a free loopback port, MAVLink 2 from the first byte (without
    the process-wide MAVLINK20 switch that mavutil would otherwise set on hearing MAVLink 2)."""
    rx = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=GCS_SYSTEM, source_component=GCS_COMPONENT)
    rx.mav = mavlink2.MAVLink(rx, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
    rx.mav.robust_parsing = True
    rx.WIRE_PROTOCOL_VERSION = mavlink2.WIRE_PROTOCOL_VERSION
    rx.first_byte = False
    return rx


@pytest.fixture
def link():
    """(receiver, start(motion, **kw) -> a started autopilot sending to it); both closed afterwards."""
    rx = receiver()
    started = []

    def start(motion=None, **kwargs) -> SimulatedAutopilot:
        ap = SimulatedAutopilot(f"udpout:127.0.0.1:{rx.port.getsockname()[1]}", motion or ConstantRotation(30.0, 60.0),
                                **kwargs).start()
        started.append(ap)
        return ap

    yield rx, start
    for ap in started:
        ap.stop()
    rx.close()


def collect(rx, seconds: float, types=None) -> list:
    deadline = time.monotonic() + seconds
    out = []
    while (left := deadline - time.monotonic()) > 0:
        m = rx.recv_match(type=types, blocking=True, timeout=min(left, 0.2))
        if m is not None and m.get_type() != "BAD_DATA":
            out.append(m)
    return out


def command(rx, cmd: int, *params: float, target=(1, 1)):
    params = (list(params) + [0.0] * 7)[:7]
    rx.mav.command_long_send(*target, cmd, 0, *params)
    return rx.recv_match(type="COMMAND_ACK", blocking=True, timeout=5.0)


def euler_dcm(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Body (FRD) to NED, ZYX intrinsic: Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    return rz @ ry @ rx


# -- the conversion and the truth, without a link --------------------------------------------------------

def test_frd_rates_follow_the_conventions_on_exact_values():
    # a roll to the right (p > 0, right wing down) lowers the camera's right side: a negative project rate about +X
    assert frd_rates(0.0, -10.0) == pytest.approx((math.radians(10.0), 0.0, 0.0))
    assert frd_rates(0.0, 10.0)[0] < 0
    assert frd_rates(90.0, 10.0) == pytest.approx((0.0, -math.radians(10.0), 0.0), abs=1e-15)   # +Y: nose down
    p, q, r = frd_rates(30.0, 60.0)
    assert (p, q, r) == pytest.approx((-math.radians(60.0) * math.cos(math.radians(30.0)),
                                       -math.radians(60.0) * math.sin(math.radians(30.0)), 0.0))
    # the project's vector (-p, -q, r) is ω a
    assert np.allclose([-p, -q, r], math.radians(60.0) * axis_vector(30.0))


def test_the_attitude_is_camera_0s_orientation_at_every_frame():
    """The simulator's recurrence R_{n+1} = R_n Rot(a(t_n), ω(t_n)/fps), in NED / FRD components."""
    fps = 350.0
    motion = AxisSteps((-60.0, 0.0, 45.0), dwell_s=0.2, rate_dps=-120.0)
    truth = TrueMotion(motion)
    orientation = np.eye(3)
    for n in range(1, 260):
        axis, rate = motion.at((n - 1) / fps)
        part = orientation @ rotation_matrix(axis_vector(axis), math.radians(rate) * 0.6 / fps)
        assert np.allclose(truth.state(n / fps - 0.4 / fps).attitude, FLIP_Z @ part @ FLIP_Z, atol=1e-9), n
        orientation = orientation @ rotation_matrix(axis_vector(axis), math.radians(rate) / fps)
        assert np.allclose(truth.state(n / fps).attitude, FLIP_Z @ orientation @ FLIP_Z, atol=1e-9), n
    state = truth.state(259 / fps)
    assert np.allclose(euler_dcm(*state.euler()), state.attitude, atol=1e-9)


def test_a_roll_to_the_right_gives_a_positive_roll_angle():
    truth = TrueMotion(ConstantRotation(0.0, -20.0))
    assert truth.state(1.0).euler() == pytest.approx((math.radians(20.0), 0.0, 0.0), abs=1e-9)
    assert truth.rates(None) == (0.0, 0.0, 0.0) and truth.rates(-1.0) == (0.0, 0.0, 0.0)    # before the origin: at rest


def test_the_accelerometer_feels_gravity_turn_with_the_vehicle_and_a_banked_turn():
    """The specific force C^T (a - g): level at rest (0, 0, -g); rolled 90 deg right wing down, gravity
    along body +y; in a steady circle along body -z, of size sqrt(g^2 + (v^2/r)^2)."""
    assert np.allclose(TrueMotion(ConstantRotation(0.0, 0.0)).state(1.0).specific_force_frd(), [0, 0, -9.80665])
    rolled = TrueMotion(ConstantRotation(0.0, -90.0)).state(1.0)           # p = +90 deg/s for 1 s: right wing down
    assert rolled.euler()[0] == pytest.approx(math.pi / 2, abs=1e-9)
    assert np.allclose(rolled.specific_force_frd(), [0.0, -9.80665, 0.0], atol=1e-9)
    circle = make_trajectory("circle", FlightVolume((0.0, 0.0, -1.5), (3.0, 3.0, 0.5)), speed=2.0)
    f = TrueMotion(circle).state(40.0).specific_force_frd()
    centripetal = 2.0 ** 2 / circle.radius_m
    assert abs(f[0]) < 1e-6 and abs(f[1]) < 1e-6
    assert -f[2] == pytest.approx(math.hypot(9.80665, centripetal), rel=1e-6)


def test_a_bad_connection_string_is_one_sentence():
    for bad in ("udpout:127.0.0.1:abc", "udpout:nohost", "udpout:127.0.0.1:99999", "udpout:no.such.host.invalid:14550",
                "/dev/no-such-port"):
        with pytest.raises(ValueError, match="cannot open the MAVLink connection"):
            SimulatedAutopilot(bad, ConstantRotation(0.0, 0.0))


@pytest.mark.process
def test_sensor_standin_ends_with_exit_2_on_a_bad_connection(capsys):
    status = standin_cli.main(["--mavlink", "udpout:127.0.0.1:abc", "--serial", "none", "--control-port", "0", "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert err[-1].startswith("sensor-standin: cannot open the MAVLink connection 'udpout:127.0.0.1:abc'")


def test_the_option_travels_to_a_stand_in_process():
    options = StandInOptions(mavlink="udpout:127.0.0.1:14550", motion=ConstantRotation(10.0, 20.0))
    assert options_from_json(options_to_json(options)).mavlink == "udpout:127.0.0.1:14550"
    assert standin_cli.build_parser().parse_args(["--mavlink", "udpin:0.0.0.0:14550"]).mavlink == "udpin:0.0.0.0:14550"


# -- on the link -----------------------------------------------------------------------------------------

@pytest.mark.slow
def test_rates_gyro_and_attitude_over_a_constant_rotation(link):
    rx, start = link
    axis, rate = 30.0, 60.0
    ap = start(ConstantRotation(axis, rate), seed=3)
    messages = collect(rx, 2.0)
    kinds = [m.get_type() for m in messages]
    imu = [m for m in messages if m.get_type() == "HIGHRES_IMU"]
    attitude = [m for m in messages if m.get_type() == "ATTITUDE"]
    assert 300 <= len(imu) <= 600, len(imu)                     # 250 Hz over 2 s, generously
    assert 60 <= len(attitude) <= 125, len(attitude)            # 50 Hz
    assert 1 <= kinds.count("HEARTBEAT") <= 4                   # 1 Hz
    assert "SCALED_IMU" not in kinds                            # off by default

    first = messages[0]
    assert first.get_msgbuf()[0] == mavlink2.PROTOCOL_MARKER_V2 and (first.get_srcSystem(), first.get_srcComponent()) == (1, 1)
    beat = next(m for m in messages if m.get_type() == "HEARTBEAT")
    assert (beat.type, beat.autopilot, beat.system_status) == (mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_GENERIC,
                                                               mavlink2.MAV_STATE_ACTIVE)

    # samples at their scheduled instants: µs since boot, 4 ms apart
    stamps = np.array([m.time_usec for m in imu])
    assert np.all(np.diff(stamps) > 0) and np.median(np.diff(stamps)) == 4000
    assert all(m.fields_updated == HIGHRES_IMU_FIELDS for m in imu)

    # the mean gyro is the truth within the turn-on bias, its walk and the noise of the mean
    expected = np.degrees(frd_rates(axis, rate))
    gyro = np.degrees([[m.xgyro, m.ygyro, m.zgyro] for m in imu])
    sigma = GYRO_NOISE_DENSITY_DPS_RTHZ * math.sqrt(250.0 / 2)
    bound = GYRO_TURN_ON_BIAS_DPS + 4 * GYRO_BIAS_WALK_DPS_RTS * math.sqrt(3.0) + 5 * sigma / math.sqrt(len(imu))
    assert np.all(np.abs(gyro.mean(axis=0) - expected) < bound), (gyro.mean(axis=0), expected)
    assert np.all((0.5 * sigma < gyro.std(axis=0)) & (gyro.std(axis=0) < 2 * sigma)), gyro.std(axis=0)
    # the accelerometer: gravity turning with the vehicle (the time origin is the boot)
    acc = np.array([[m.xacc, m.yacc, m.zacc] for m in imu])
    motion = ConstantRotation(axis, rate)
    expected_acc = np.array([motion.state(m.time_usec * 1e-6).specific_force_frd() for m in imu])
    assert np.abs((acc - expected_acc).mean(axis=0)).max() < 0.05
    assert np.abs(acc - expected_acc).max() < 0.2              # white noise only
    assert np.ptp(expected_acc[:, 2]) > 1.0                    # it did turn: the check is not of a constant

    # ATTITUDE: the true rates without noise, the attitude camera 0's (the time origin is the boot)
    for m in attitude:
        assert (m.rollspeed, m.pitchspeed, m.yawspeed) == pytest.approx(frd_rates(axis, rate), abs=1e-6)
    late = attitude[-1]
    camera = rotation_matrix(axis_vector(axis), math.radians(rate) * late.time_boot_ms / 1000)
    assert np.allclose(euler_dcm(late.roll, late.pitch, late.yaw), FLIP_Z @ camera @ FLIP_Z, atol=5e-3)
    assert ap.sent["HIGHRES_IMU"] >= len(imu) and ap.send_errors == 0


@pytest.mark.slow
def test_set_message_interval_and_command_ack(link):
    rx, start = link
    ap = start()
    assert rx.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0) is not None     # the link is up

    ack = command(rx, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, 20_000)
    assert ack is not None and ack.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    assert (ack.target_system, ack.target_component) == (GCS_SYSTEM, GCS_COMPONENT)
    imu = collect(rx, 1.0, "HIGHRES_IMU")
    assert 25 <= len(imu) <= 80, len(imu)                       # 50 Hz now
    assert np.median(np.diff([m.time_usec for m in imu])) == 20_000

    ack = command(rx, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_SCALED_IMU, 100_000)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    scaled = rx.recv_match(type="SCALED_IMU", blocking=True, timeout=5.0)
    assert scaled is not None
    assert np.allclose([scaled.xgyro, scaled.ygyro, scaled.zgyro], np.array(frd_rates(30.0, 60.0)) * 1e3, atol=10)
    assert math.sqrt(scaled.xacc ** 2 + scaled.yacc ** 2 + scaled.zacc ** 2) == pytest.approx(1000, abs=30)   # 1 g in mG

    ack = command(rx, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, -1)
    assert ack.result == mavlink2.MAV_RESULT_ACCEPTED
    collect(rx, 0.2)                                            # what was on its way
    assert "HIGHRES_IMU" not in {m.get_type() for m in collect(rx, 0.5)}
    assert command(rx, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU, 0).result \
        == mavlink2.MAV_RESULT_ACCEPTED
    assert rx.recv_match(type="HIGHRES_IMU", blocking=True, timeout=5.0) is not None    # back at its default

    unsupported = command(rx, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, 100_000)
    assert unsupported.result == mavlink2.MAV_RESULT_UNSUPPORTED
    other = command(rx, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert other.command == mavlink2.MAV_CMD_COMPONENT_ARM_DISARM and other.result == mavlink2.MAV_RESULT_UNSUPPORTED
    too_fast = command(rx, mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink2.MAVLINK_MSG_ID_ATTITUDE, 10)
    assert too_fast.result == mavlink2.MAV_RESULT_DENIED
    assert ap.commands_received == 7


@pytest.mark.slow
def test_a_flight_sends_its_position_and_the_specific_force(link):
    """LOCAL_POSITION_NED follows the trajectory; the accelerometer reads its specific force."""
    rx, start = link
    volume = FlightVolume((1.0, -2.0, -1.5), (2.0, 1.5, 0.4))
    flight = make_trajectory("figure8", volume)
    start(flight, seed=5)
    messages = collect(rx, 2.5, ["LOCAL_POSITION_NED", "HIGHRES_IMU"])
    positions = [m for m in messages if m.get_type() == "LOCAL_POSITION_NED"]
    assert 60 <= len(positions) <= 150, len(positions)                      # 50 Hz
    for m in positions:
        s = flight.state(m.time_boot_ms * 1e-3)
        assert np.allclose([m.x, m.y, m.z], s.position_ned, atol=1e-3 + 3e-3)      # 1 ms stamps, at <= 3 m/s
        assert np.allclose([m.vx, m.vy, m.vz], s.velocity_ned, atol=1e-2)
    assert np.ptp([m.x for m in positions]) > 0.2 or np.ptp([m.y for m in positions]) > 0.2     # it moves
    imu = [m for m in messages if m.get_type() == "HIGHRES_IMU"]
    acc = np.array([[m.xacc, m.yacc, m.zacc] for m in imu])
    expected = np.array([flight.state(m.time_usec * 1e-6).specific_force_frd() for m in imu])
    assert np.abs((acc - expected).mean(axis=0)).max() < 0.05


def test_timesync_mirrors_the_requesters_ts1(link):
    rx, start = link
    ap = start()
    assert rx.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0) is not None
    ts1 = 1_234_567_890_123
    rx.mav.timesync_send(0, ts1)
    reply = rx.recv_match(type="TIMESYNC", blocking=True, timeout=5.0)
    now_ns = (time.perf_counter() - ap.boot_s) * 1e9
    assert reply is not None and reply.ts1 == ts1
    assert 0 < reply.tc1 <= now_ns and now_ns - reply.tc1 < 5e9     # its own clock since boot, in ns
    rx.mav.timesync_send(5, ts1)                                    # a reply, not a request: no answer
    assert rx.recv_match(type="TIMESYNC", blocking=True, timeout=0.5) is None
    assert ap.timesyncs_answered == 1


def test_garbage_on_its_port_does_not_stop_it(link):
    rx, start = link
    ap = start()
    assert rx.recv_match(type="HEARTBEAT", blocking=True, timeout=5.0) is not None
    (address,) = rx.clients                         # the autopilot's own port: garbage goes straight to it
    rng = np.random.default_rng(7)
    valid = mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT).timesync_encode(0, 42)
    frame = valid.pack(mavlink2.MAVLink(None, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT))
    bad_crc = frame[:-1] + bytes([frame[-1] ^ 0xFF])
    junk = [rng.integers(0, 256, int(n), dtype=np.uint8).tobytes() for n in rng.integers(1, 300, 40)]
    junk += [b"\xfd\xff\x00\x00\x00\xff\xbe", b"\xfe\xff", frame[:7], bad_crc, b"\xfd" * 50, bytes(1000)]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        for datagram in junk:
            sock.sendto(datagram, address)
    wait_for(lambda: ap.bad_input > 0, 10.0, "the autopilot to see the garbage")
    # still sending, and a request after the forged header is still answered
    before = ap.sent["HIGHRES_IMU"]
    collect(rx, 0.3)
    assert rx.recv_match(type="HIGHRES_IMU", blocking=True, timeout=5.0) is not None
    rx.mav.timesync_send(0, 99)
    reply = rx.recv_match(type="TIMESYNC", condition="TIMESYNC.ts1 == 99", blocking=True, timeout=5.0)
    assert reply is not None and reply.ts1 == 99
    assert ap._thread.is_alive() and ap.sent["HIGHRES_IMU"] > before


def test_a_stall_never_bursts_more_than_the_backlog_bound(link):
    rx, _ = link
    ap = SimulatedAutopilot(f"udpout:127.0.0.1:{rx.port.getsockname()[1]}", ConstantRotation(0.0, 10.0))
    try:
        ap.boot_s = now = time.perf_counter()           # booted, but its thread never ran: a 1 s stall
        for stream in ap.streams.values():
            stream.next_due = now
        ap._send_due(now + 1.0)
        imu = ap.streams[mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU]
        assert ap.sent["HIGHRES_IMU"] <= MAX_BACKLOG_S * 250 + 2
        assert ap.sent["HIGHRES_IMU"] + imu.skipped == pytest.approx(251, abs=1)
        assert imu.next_due > now + 1.0
    finally:
        ap.stop()


def test_a_udpin_autopilot_waits_for_a_peer_and_then_answers_it():
    ap = SimulatedAutopilot("udpin:127.0.0.1:0", ConstantRotation(0.0, 10.0)).start()
    try:
        wait_for(lambda: ap.no_peer > 0, 10.0, "a message with nobody to send it to")
        assert not ap.sent
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{ap.conn.port.getsockname()[1]}",
                                         source_system=GCS_SYSTEM, source_component=GCS_COMPONENT)
        gcs.mav = mavlink2.MAVLink(gcs, srcSystem=GCS_SYSTEM, srcComponent=GCS_COMPONENT)
        gcs.first_byte = False
        try:
            gcs.mav.timesync_send(0, 7)             # the first packet makes it a peer
            reply = gcs.recv_match(type="TIMESYNC", blocking=True, timeout=5.0)
            assert reply is not None and reply.ts1 == 7
            assert gcs.recv_match(type="HIGHRES_IMU", blocking=True, timeout=5.0) is not None
        finally:
            gcs.close()
    finally:
        ap.stop()
