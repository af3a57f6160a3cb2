"""Trajectory files (transports.trajectory_files): real CSV files and real ULog files that pyulog
parses, written here; a user's bad file is one sentence naming it, never a traceback."""

from __future__ import annotations

import json
import math
import struct

import numpy as np
import pytest

from sensor_core.trajectory import FlightVolume, SampledTrajectory, make_trajectory, trajectory_from_description
from transports.trajectory_files import (CSV_COLUMNS, read_csv_trajectory, read_trajectory, read_ulog_trajectory,
                                         write_csv_trajectory)

ROOM = FlightVolume((1.0, 0.5, -1.5), (2.0, 2.5, 1.0))


def one_sentence(exc: ValueError, path) -> str:
    message = str(exc)
    assert "\n" not in message and str(path) in message, message
    return message


def attitude_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle of a^T b, from its sine and cosine (acos alone loses half the digits near 0)."""
    r = a.T @ b
    sine = 0.5 * math.hypot(r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1])
    return math.degrees(math.atan2(sine, (np.trace(r) - 1.0) / 2.0))


# -- CSV -------------------------------------------------------------------------------------------

def test_a_written_csv_reads_back_to_the_same_samples(tmp_path):
    source = make_trajectory("figure8", ROOM)
    t = np.arange(0.0, 8.0, 0.01)
    path = tmp_path / "figure8.csv"
    write_csv_trajectory(path, source, t)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("#") and lines[1] == ",".join(CSV_COLUMNS) and len(lines) == 2 + t.size
    read = read_trajectory(path)
    assert isinstance(read, SampledTrajectory) and read.source == str(path)
    assert read.duration_s == pytest.approx(t[-1])
    for x in t[::37]:
        assert np.array_equal(read.state(x).position_ned, source.state(x).position_ned)      # through the samples
        assert attitude_error_deg(read.state(x).attitude, source.state(x).attitude) < 1e-10
    for x in t[:-1:41] + 0.005:                                                             # and between them
        assert np.linalg.norm(read.state(x).position_ned - source.state(x).position_ned) < 1e-3
    # a file-read trajectory carries its samples through JSON
    again = trajectory_from_description(json.loads(json.dumps(read.describe())))
    assert np.array_equal(again.state(3.21).attitude, read.state(3.21).attitude)
    assert again.describe()["source"] == str(path)


def test_a_csv_with_comments_extra_and_reordered_columns(tmp_path):
    path = tmp_path / "flight.CSV"
    path.write_text("# exported by a motion-capture system\n"
                    "\n"
                    "frame, qw, qx, qy, qz, t_s, x_m, y_m, z_m, marker_error\n"
                    "0, 1, 0, 0, 0, 10.0, 0, 0, -1, 0.001\n"
                    "  # a comment between samples\n"
                    "1, 0.9238795325112867, 0, 0, 0.3826834323650898, 10.5, 1, 0, -1, 0.002\n"
                    "2, 0.7071067811865476, 0, 0, 0.7071067811865476, 11.0, 2, 0, -1, 0.001\n")
    trajectory = read_trajectory(path)
    assert trajectory.duration_s == 1.0 and trajectory.t_offset_s == 10.0
    end = trajectory.state(1.0)
    assert np.allclose(end.position_ned, (2.0, 0.0, -1.0)) and end.euler()[2] == pytest.approx(math.pi / 2)
    assert np.allclose(trajectory.state(0.25).body_rates_frd, (0.0, 0.0, math.radians(45.0) / 0.5))
    assert np.allclose(trajectory.state(0.5).velocity_ned, (2.0, 0.0, 0.0))


@pytest.mark.parametrize("content, match", [
    ("t_s,x_m,y_m,z_m,qw,qx,qy\n0,0,0,0,1,0,0\n", "lacks the column qz"),
    ("time,x,y,z\n0,0,0,0\n", "lacks the columns t_s, x_m"),
    ("", "no header"),
    ("# only a comment\n", "no header"),
    (",".join(CSV_COLUMNS) + "\n0,0,0,0,1,0,0,0\n", "1 sample"),
    (",".join(CSV_COLUMNS) + "\n0,0,0,0,1,0,0,0\n1,0,zero,0,1,0,0,0\n", r"line 3: y_m is 'zero', not a number"),
    (",".join(CSV_COLUMNS) + "\n0,0,0,0,1,0,0,0\n1,0,nan,0,1,0,0,0\n", "line 3: y_m is nan"),
    (",".join(CSV_COLUMNS) + "\n0,0,0,0,1,0,0,0\n1,0,0\n", "line 3: 3 values"),
    (",".join(CSV_COLUMNS) + "\n0,0,0,0,1,0,0,0\n1,0,0,0,1,0,0,0\n1,0,0,0,1,0,0,0\n", "line 4: the time 1.0 s does not follow"),
    (",".join(CSV_COLUMNS) + "\n# c\n2,0,0,0,1,0,0,0\n1,0,0,0,1,0,0,0\n", "line 4: the time 1.0 s does not follow 2.0"),
    (",".join(CSV_COLUMNS) + "\n0,0,0,0,1,0,0,0\n1,0,0,0,0,0,0,0\n", "line 3: the quaternion is zero"),
])
def test_a_bad_csv_is_one_sentence_naming_the_file(tmp_path, content, match):
    path = tmp_path / "bad.csv"
    path.write_text(content)
    with pytest.raises(ValueError, match=match) as info:
        read_trajectory(path)
    one_sentence(info.value, path)


def test_missing_binary_and_unknown_files_are_one_sentence(tmp_path):
    cases = {tmp_path / "missing.csv": "does not exist", tmp_path / "missing.ulg": "does not exist",
             tmp_path / "notes.txt": "extension", tmp_path / "noextension": "extension",
             tmp_path / "image.csv": "not a text"}
    (tmp_path / "notes.txt").write_text("t_s\n")
    (tmp_path / "noextension").write_text("t_s\n")
    (tmp_path / "image.csv").write_bytes(bytes(range(256)) * 4)
    (tmp_path / "folder.csv").mkdir()
    cases[tmp_path / "folder.csv"] = "not a file"
    for path, match in cases.items():
        with pytest.raises(ValueError, match=match) as info:
            read_trajectory(path)
        one_sentence(info.value, path)


# -- ULog ------------------------------------------------------------------------------------------

ULOG_MAGIC = b"ULog\x01\x12\x35"


def _message(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


class ULogWriter:
    """A minimal valid ULog file (the public format pyulog reads): the 16-byte header, the flag bits
    'B', format 'F' and add-logged-message 'A' messages, then 'D' data messages in time order."""

    TYPES = {"uint64_t": "Q", "float": "f", "bool": "?", "uint8_t": "B", "int32_t": "i"}

    def __init__(self, start_us: int = 1_000_000):
        self.start_us = start_us
        self.formats: dict[str, list[tuple[str, str, int]]] = {}
        self.samples: list[tuple[int, bytes]] = []
        self.ids: dict[str, int] = {}

    def topic(self, name: str, fields: list[tuple[str, str, int]]) -> None:
        """fields: (type, name, array size or 0); the first must be uint64_t timestamp."""
        self.formats[name] = fields
        self.ids[name] = len(self.ids)

    def add(self, name: str, timestamp_us: int, values: dict) -> None:
        packed = b""
        for type_, field, size in self.formats[name]:
            code = self.TYPES[type_]
            value = timestamp_us if field == "timestamp" else values.get(field, 0)
            packed += struct.pack(f"<{size}{code}", *value) if size else struct.pack(f"<{code}", value)
        self.samples.append((timestamp_us, struct.pack("<H", self.ids[name]) + packed))

    def bytes(self) -> bytes:
        out = ULOG_MAGIC + b"\x01" + struct.pack("<Q", self.start_us)
        out += _message("B", bytes(8) + bytes(8) + struct.pack("<3Q", 0, 0, 0))
        for name, fields in self.formats.items():
            text = name + ":" + "".join(f"{t}[{n}] {f};" if n else f"{t} {f};" for t, f, n in fields)
            out += _message("F", text.encode())
        for name, msg_id in self.ids.items():
            out += _message("A", struct.pack("<BH", 0, msg_id) + name.encode())
        for _, data in sorted(self.samples, key=lambda s: s[0]):
            out += _message("D", data)
        return out


POSITION_FORMAT = [("uint64_t", "timestamp", 0), ("bool", "xy_valid", 0), ("bool", "z_valid", 0),
                   ("float", "x", 0), ("float", "y", 0), ("float", "z", 0), ("float", "vx", 0)]
ATTITUDE_FORMAT = [("uint64_t", "timestamp", 0), ("float", "q", 4), ("uint8_t", "quat_reset_counter", 0)]


def flight_log(source, duration_s: float = 10.0, position_hz: float = 50.0, attitude_hz: float = 200.0,
               invalid_until_s: float = 0.0) -> ULogWriter:
    """A log of `source` as PX4 logs it: both topics from boot time 5 s, each at its own rate and
    phase, float32 values; the position flagged invalid before invalid_until_s (and garbage there)."""
    log = ULogWriter()
    log.topic("vehicle_local_position", POSITION_FORMAT)
    log.topic("vehicle_attitude", ATTITUDE_FORMAT)
    log.topic("battery_status", [("uint64_t", "timestamp", 0), ("float", "voltage_v", 0)])
    boot_us = 5_000_000
    for t in np.arange(0.0, duration_s, 1.0 / position_hz) + 0.0013:
        p = source.state(t).position_ned
        valid = t >= invalid_until_s
        log.add("vehicle_local_position", boot_us + round(t * 1e6),
                {"xy_valid": valid, "z_valid": valid, "x": p[0] if valid else 1e4, "y": p[1], "z": p[2], "vx": 9.0})
    for t in np.arange(0.0, duration_s, 1.0 / attitude_hz) + 0.0007:
        log.add("vehicle_attitude", boot_us + round(t * 1e6), {"q": source.state(t).quaternion()})
    log.add("battery_status", boot_us, {"voltage_v": 16.0})
    return log


def test_a_ulog_flight_reads_back_with_the_position_on_the_attitudes_times(tmp_path):
    source = make_trajectory("circle", ROOM, speed=1.5)
    path = tmp_path / "flight.ulg"
    path.write_bytes(flight_log(source, invalid_until_s=0.5).bytes())
    trajectory = read_trajectory(path)
    assert trajectory.source == str(path)
    # the first attitude sample within the valid positions' span is t = 0; its boot time is the offset
    first_position = 0.0013 + 25 * 0.02             # 50 Hz samples: the first valid one, after 0.5 s
    first = 0.0007 + math.ceil((first_position - 0.0007) * 200 - 1e-9) / 200
    assert trajectory.t_offset_s == pytest.approx(5.0 + first, abs=2e-6)
    assert trajectory.t.size == pytest.approx((10.0 - first) * 200, abs=12)
    assert np.allclose(np.diff(trajectory.t), 0.005, atol=2e-6)
    for x in np.linspace(0.0, trajectory.duration_s, 300):
        truth = source.state(x + first)
        s = trajectory.state(x)
        assert np.linalg.norm(s.position_ned - truth.position_ned) < 1e-3
        assert attitude_error_deg(s.attitude, truth.attitude) < 0.01
    assert read_ulog_trajectory(path).describe() == trajectory.describe()


def _log_without(topic_or_field: str) -> bytes:
    log = ULogWriter()
    position = [f for f in POSITION_FORMAT if f[1] != topic_or_field]
    if topic_or_field != "vehicle_local_position":
        log.topic("vehicle_local_position", position)
    if topic_or_field != "vehicle_attitude":
        log.topic("vehicle_attitude", ATTITUDE_FORMAT)
    for k in range(20):
        if topic_or_field != "vehicle_local_position":
            log.add("vehicle_local_position", 1_000_000 + 10_000 * k, {"x": k, "xy_valid": True, "z_valid": True})
        if topic_or_field != "vehicle_attitude":
            log.add("vehicle_attitude", 1_000_000 + 10_000 * k + 3, {"q": (1.0, 0.0, 0.0, 0.0)})
    return log.bytes()


@pytest.mark.parametrize("content, match", [
    (_log_without("vehicle_attitude"), "has no vehicle_attitude topic"),
    (_log_without("vehicle_local_position"), "has no vehicle_local_position topic"),
    (_log_without("z"), "vehicle_local_position topic lacks the field z"),
    (b"ULog", "not a ULog file"),
    (b"\x89PNG\r\n\x1a\n" + bytes(100), "not a ULog file"),
    (bytes(range(256)) * 20, "not a ULog file"),
    (_log_without("nothing")[:60], "no vehicle_local_position topic"),
])
def test_a_bad_ulog_is_one_sentence_naming_the_file(tmp_path, content, match, capsys):
    path = tmp_path / "bad.ulg"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=match) as info:
        read_trajectory(path)
    one_sentence(info.value, path)
    assert capsys.readouterr().out == ""             # pyulog's own warnings are not printed


def test_a_truncated_ulog_gives_what_it_holds_and_garbage_in_the_middle_is_survived(tmp_path, capsys):
    source = make_trajectory("forward", ROOM)
    content = flight_log(source, duration_s=6.0).bytes()
    path = tmp_path / "cut.ulg"
    path.write_bytes(content[: len(content) // 2 + 7])           # cut in the middle of a message
    cut = read_trajectory(path)
    assert 1.0 < cut.duration_s < 5.0
    for x in np.linspace(0.0, cut.duration_s, 50):
        assert np.linalg.norm(cut.state(x).position_ned - source.state(x + cut.t_offset_s - 5.0).position_ned) < 1e-3
    # random bytes cut into the data section: whatever pyulog makes of it, a trajectory or one sentence
    rng = np.random.default_rng(0)
    for k in range(8):
        at = int(rng.integers(200, len(content) - 100))
        path.write_bytes(content[:at] + rng.bytes(int(rng.integers(1, 50))) + content[at:])
        try:
            read_trajectory(path)
        except ValueError as exc:
            one_sentence(exc, path)
    assert capsys.readouterr().out == ""


def test_ulog_times_that_do_not_increase_are_one_sentence(tmp_path):
    log = ULogWriter()
    log.topic("vehicle_local_position", POSITION_FORMAT)
    log.topic("vehicle_attitude", ATTITUDE_FORMAT)
    for k in range(10):
        log.add("vehicle_local_position", 1_000_000 + 20_000 * k, {"xy_valid": True, "z_valid": True})
    for k in range(30):
        log.samples.append((0, struct.pack("<H", 1) + struct.pack("<Q4fB", 1_000_000 + 5_000 * (k % 15), 1, 0, 0, 0, 0)))
    path = tmp_path / "repeat.ulg"
    path.write_bytes(log.bytes())
    with pytest.raises(ValueError, match="times of vehicle_attitude do not increase") as info:
        read_trajectory(path)
    one_sentence(info.value, path)


def test_a_ulog_whose_topics_do_not_overlap_is_one_sentence(tmp_path):
    log = ULogWriter()
    log.topic("vehicle_local_position", POSITION_FORMAT)
    log.topic("vehicle_attitude", ATTITUDE_FORMAT)
    for k in range(10):
        log.add("vehicle_local_position", 1_000_000 + 20_000 * k, {"xy_valid": True, "z_valid": True})
        log.add("vehicle_attitude", 9_000_000 + 20_000 * k, {"q": (1.0, 0.0, 0.0, 0.0)})
    path = tmp_path / "apart.ulg"
    path.write_bytes(log.bytes())
    with pytest.raises(ValueError, match="fall within") as info:
        read_trajectory(path)
    one_sentence(info.value, path)
