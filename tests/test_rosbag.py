"""The ROS 2 bag export (groundstation.recording.rosbag): a bag written from a recording is read back
with rosbags' own reader, as `ros2 bag play` would read it, and every message deserializes as its
ROS type with the recording's values at the sensor's times.

The recording is written by the real Recorder from messages with known values: two cameras' CELLS
records, the ARM's estimates, the gyro aligned estimate, frames (raw and JPEG images with their
cells) and a flight controller's HIGHRES_IMU on a clock of its own, 250 ms behind the sensor's."""

from __future__ import annotations

import io
import math
from contextlib import redirect_stderr, redirect_stdout
from types import MappingProxyType

import cv2
import numpy as np
import pytest
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore

from groundstation import topics
from groundstation.cli import main as cli_main
from groundstation.recording.export import export
from groundstation.recording.recorder import Recorder
from groundstation.recording.rosbag import IMU_TOPIC
from groundstation.topics import FusionEstimate
from transports import icd
from transports.codecs import Cells, CellsRecord, EstimateRecord, Frame, ImageJpeg, ImageRaw, Meta, StatusRecord
from transports.mavlink_io import MavlinkMessage

T_RX0 = 4096.0               # receive times, s; the steps are powers of two, so t_rx * 1e9 is exact
STEP_US = 15_625             # 1/64 s of sensor time between records
LATENCY = 1 / 512            # the least delay of every link, s
FC_BEHIND_US = 250_000       # the autopilot's clock reads this much less than the sensor's
N = 40
SIZE = 64
STORE = get_typestore(Stores.ROS2_JAZZY)


def _axis_rate(k: int, camera: int = 0) -> tuple[float, float]:
    return (math.nan, math.nan) if k == 5 else (-60.0 + 3.0 * k + camera, 90.0 - 7.0 * k)


def _gyro(k: int) -> tuple[float, float, float]:
    return 0.01 * k, -0.02 * k, 0.5 - 0.001 * k


def _rx(k: int, extra: float = 0.0) -> float:
    return T_RX0 + k * STEP_US / 1e6 + LATENCY + extra


def _record(path, *, gyro_from: int = 16, fc_offset_us: int = -FC_BEHIND_US):
    """The recording (see the module); the gyro from record k = gyro_from on (before the sensor's
    first when negative), its clock fc_offset_us ahead of the sensor's."""
    recorder = Recorder(path)
    rng = np.random.default_rng(5)
    offers, expected = [], {"pixels": []}
    for k in range(min(0, gyro_from), N):
        t_us = k * STEP_US
        if k >= gyro_from:
            x, y, z = _gyro(k)
            fields = {"time_usec": t_us + fc_offset_us, "xgyro": x, "ygyro": y, "zgyro": z, "xacc": 0.5,
                      "yacc": 0.0, "zacc": -9.75, "fields_updated": 63}
            jitter = 3 / 512 if k % 3 else 0.0              # some come late: their own time places them
            offers.append((_rx(k, jitter), MavlinkMessage("HIGHRES_IMU", 105, MappingProxyType(fields), 1, 1, k % 256)))
        if k < 0:
            continue
        for camera in (0, 1):
            axis, rate = _axis_rate(k, camera)
            offers.append((_rx(k), CellsRecord(k, t_us, camera, 3, (0.0,) * 13, (0.0,) * 10, axis, rate)))
        axis, rate = _axis_rate(k)
        offers.append((_rx(k, 1 / 1024), EstimateRecord(k, t_us, 3, 3, 2, axis, rate)))
        offers.append((_rx(k, 1 / 1024), FusionEstimate(k, t_us, axis + 1.0, rate * 0.5, rate, 1.0, math.nan,
                                                        math.nan, math.nan, 0)))
        if k % 4 == 0:
            camera = (k // 4) % 2
            pixels = rng.integers(0, 256, (SIZE, SIZE), dtype=np.uint8)
            if k % 8 == 4:                              # every other camera-1 image as recorded, a JPEG
                ok, buf = cv2.imencode(".jpg", pixels)
                image = ImageJpeg(buf.tobytes())
                pixels = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
            else:
                image = ImageRaw(SIZE, SIZE, pixels)
            axis, rate = _axis_rate(k, camera)
            cells = Cells((0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, axis, rate)
            frame = Frame(k, Meta(k, t_us, 1.0, 900.0, SIZE, SIZE, camera), image, None, cells)
            offers.append((_rx(k, 1 / 256), frame))
            expected["pixels"].append((camera, t_us, pixels))
    offers.sort(key=lambda o: o[0])
    for t_rx, message in offers:
        recorder.offer(topics.topic_of(message) if not isinstance(message, FusionEstimate) else topics.FUSION_ESTIMATE,
                       message, t_rx)
    assert recorder.stop() is None and recorder.dropped == 0
    return expected


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bag")
    expected = _record(folder / "session.mcap")
    out = export(folder / "session.mcap", "rosbag2", folder / "session_bag")
    messages: dict[str, list] = {}
    with Reader(out) as reader:
        assert reader.connections and {c.msgtype for c in reader.connections} == {
            "sensor_msgs/msg/Image", "sensor_msgs/msg/Imu", "geometry_msgs/msg/Vector3Stamped"}
        for connection, timestamp, raw in reader.messages():
            msg = STORE.deserialize_cdr(raw, connection.msgtype)
            messages.setdefault(connection.topic, []).append((timestamp, msg))
    return out, expected, messages


def _stamp_ns(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def test_the_bag_is_an_mcap_rosbag2_folder_with_a_topic_per_stream(bag):
    out, _, messages = bag
    assert sorted(p.name for p in out.iterdir()) == ["metadata.yaml", "session_bag.mcap"]
    metadata = (out / "metadata.yaml").read_text()
    assert "storage_identifier: mcap" in metadata and "  version: 8\n" in metadata      # Iron's: Jazzy reads it too
    assert {t: len(m) for t, m in messages.items()} == {
        "/serial/camera0/rotation": N, "/serial/camera1/rotation": N, "/serial/estimate/rotation": N,
        "/fusion/estimate/rotation": N, IMU_TOPIC: N - 16, "/camera0/image": N // 8, "/camera1/image": N // 8,
        "/camera0/rotation": N // 8, "/camera1/rotation": N // 8}
    for topic, got in messages.items():
        stamps = [_stamp_ns(m) for _, m in got]
        assert stamps == sorted(stamps) and [t for t, _ in got] == stamps, topic    # monotone; the bag's time too


@pytest.mark.parametrize("topic, camera", [("/serial/camera0/rotation", 0), ("/serial/camera1/rotation", 1),
                                           ("/serial/estimate/rotation", 0)])
def test_a_rotation_is_the_recorded_rate_about_the_recorded_axis_in_the_cameras_frame(bag, topic, camera):
    _, _, messages = bag
    for k, (_, msg) in enumerate(messages[topic]):
        assert _stamp_ns(msg) == k * STEP_US * 1000                               # the sensor time
        assert msg.header.frame_id == f"vs_camera{camera}"
        axis, rate = _axis_rate(k, 0 if topic == "/serial/estimate/rotation" else camera)
        v = np.array([msg.vector.x, msg.vector.y, msg.vector.z])
        if math.isnan(rate):
            assert np.isnan(v).all()                                          # no estimate: NaN
            continue
        assert np.linalg.norm(v) == pytest.approx(abs(math.radians(rate)), rel=1e-12)
        direction = v / math.radians(rate)                                    # the signed rate's axis
        a = math.radians(axis)
        assert direction == pytest.approx([math.cos(a), math.sin(a), 0.0], abs=1e-12)


def test_the_aligned_estimate_and_the_cameras_cells_are_rotations_too(bag):
    _, _, messages = bag
    for k, (_, msg) in enumerate(messages["/fusion/estimate/rotation"]):
        axis, rate = _axis_rate(k)
        if not math.isnan(rate):
            a, w = math.radians(axis + 1.0), math.radians(rate * 0.5)
            assert [msg.vector.x, msg.vector.y] == pytest.approx([w * math.cos(a), w * math.sin(a)], abs=1e-12)
    for camera in (0, 1):
        got = messages[f"/camera{camera}/rotation"]
        ks = [k for k in range(0, N, 4) if (k // 4) % 2 == camera]
        assert [_stamp_ns(m) for _, m in got] == [k * STEP_US * 1000 for k in ks]
        for k, (_, msg) in zip(ks, got):
            axis, rate = _axis_rate(k, camera)
            assert math.hypot(msg.vector.x, msg.vector.y) == pytest.approx(abs(math.radians(rate)), rel=1e-12)


def test_the_imu_is_the_recorded_gyro_at_its_time_on_the_sensors_line(bag):
    _, _, messages = bag
    for k, (_, msg) in zip(range(16, N), messages[IMU_TOPIC]):
        # its own clock 250 ms behind, shifted by the least delays of both links: the sensor's time
        assert _stamp_ns(msg) == k * STEP_US * 1000
        assert [msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z] == list(_gyro(k))   # rad/s
        assert [msg.linear_acceleration.x, msg.linear_acceleration.z] == [0.5, -9.75]
        assert msg.orientation_covariance[0] == -1 and msg.header.frame_id == "body"         # REP 145: none


def test_the_images_are_mono8_as_recorded(bag):
    _, expected, messages = bag
    got = {(c, _stamp_ns(m)): m for c in (0, 1) for _, m in messages[f"/camera{c}/image"]}
    for camera, t_us, pixels in expected["pixels"]:
        msg = got[(camera, t_us * 1000)]
        assert (msg.encoding, msg.height, msg.width, msg.step) == ("mono8", SIZE, SIZE, SIZE)
        assert msg.header.frame_id == f"camera{camera}"
        np.testing.assert_array_equal(msg.data.reshape(SIZE, SIZE), pixels)


def test_gyro_from_before_the_sensors_clock_is_left_out_and_said(tmp_path):
    path = tmp_path / "early.mcap"
    _record(path, gyro_from=-8, fc_offset_us=500_000)      # 8 gyro messages before the sensor's first record
    stdout, stderr = io.StringIO(), io.StringIO()
    with redirect_stdout(stdout), redirect_stderr(stderr):
        code = cli_main(["export", str(path), "--to", "rosbag2"])
    assert code == 0 and stdout.getvalue() == f"wrote {tmp_path / 'early.rosbag2'}\n"      # beside it by default
    assert ("export rosbag2: 8 HIGHRES_IMU messages from before the sensor's first record (on its time line) are "
            "left out of /imu.") in stderr.getvalue().splitlines()
    with Reader(tmp_path / "early.rosbag2") as reader:
        assert {c.topic: c.msgcount for c in reader.connections}[IMU_TOPIC] == N
        imu = [STORE.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages() if c.topic == IMU_TOPIC]
    assert [_stamp_ns(m) for m in imu] == [k * STEP_US * 1000 for k in range(N)]


def test_bad_outputs_and_a_recording_without_what_a_bag_holds_exit_2_with_one_sentence(tmp_path):
    path = tmp_path / "s.mcap"
    _record(path)
    existing = tmp_path / "existing"
    existing.mkdir()
    (existing / "keep.txt").write_text("mine")
    status_only = tmp_path / "status.mcap"
    recorder = Recorder(status_only)
    recorder.offer(topics.SERIAL_STATUS, StatusRecord(7, 1_000_000, 1.5, 2000, 128, 3, 1), T_RX0)
    assert recorder.stop() is None
    cases = [([str(path), "--out", str(existing)], "it exists, and a ROS 2 bag is written as a new folder"),
             ([str(path), "--out", str(tmp_path / "no" / "bag")], "does not exist"),
             ([str(status_only)], "holds no camera image, gyro (MAVLink HIGHRES_IMU, SCALED_IMU, RAW_IMU) or "
                                  "rotation estimate messages to export.")]
    for args, words in cases:
        stdout, stderr = io.StringIO(), io.StringIO()
        with redirect_stdout(stdout), redirect_stderr(stderr):
            code = cli_main(["export", args[0], "--to", "rosbag2", *args[1:]])
        lines = [line for line in stderr.getvalue().splitlines() if line.startswith("groundstation export:")]
        assert code == 2 and stdout.getvalue() == "" and len(lines) == 1 and words in lines[0], stderr.getvalue()
    assert (existing / "keep.txt").read_text() == "mine" and sorted(p.name for p in existing.iterdir()) == ["keep.txt"]
    assert not (tmp_path / "status.rosbag2").exists() and not list(tmp_path.glob(".*partial*"))


def test_a_flight_controller_only_recording_keeps_the_autopilots_own_time(tmp_path):
    path = tmp_path / "fc.mcap"
    recorder = Recorder(path)
    for k in range(10):
        fields = {"time_usec": 7_000_000 + 4000 * k, "xgyro": 0.1 * k, "ygyro": 0.0, "zgyro": -0.1, "fields_updated": 63}
        message = MavlinkMessage("HIGHRES_IMU", 105, MappingProxyType(fields), 1, 1, k)
        recorder.offer(topics.topic_of(message), message, T_RX0 + k / 256)
    assert recorder.stop() is None
    with Reader(export(path, "rosbag2")) as reader:
        imu = [STORE.deserialize_cdr(raw, c.msgtype) for c, _, raw in reader.messages()]
    assert [_stamp_ns(m) for m in imu] == [(7_000_000 + 4000 * k) * 1000 for k in range(10)]
    assert [m.angular_velocity.x for m in imu] == [0.1 * k for k in range(10)]
    assert all(m.linear_acceleration_covariance[0] == -1 for m in imu)    # no xacc ... sent: no acceleration
