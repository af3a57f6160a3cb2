"""Recording a simulated flight (issue: a sensor that flies): the command line's world, trajectory and
camera options, the truth and the pose it records, the flight controller flying the same path, a
trajectory from a file, and one sentence for every bad option."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from groundstation import topics
from sensor_core.trajectory import make_trajectory, quaternion_to_matrix
from sensor_core.world import flight_volume
from transports.trajectory_files import write_csv_trajectory

ROOT = Path(__file__).resolve().parents[1]
GS = [sys.executable, "-m", "groundstation.cli"]


def gs(*argv, timeout=180) -> subprocess.CompletedProcess:
    return subprocess.run([*GS, *map(str, argv)], capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def messages(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, []).append((message, schema))
    return out


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """A figure-8 through the room with the simulated flight controller (one camera)."""
    path = tmp_path_factory.mktemp("flight") / "f.mcap"
    done = gs("record", "--simulate", "--world", "room", "--trajectory", "figure8", "--duration", 6, "-o", path,
              "--require-data")
    assert done.returncode == 0, done.stderr
    return messages(path)


def _truth(recorded) -> tuple[np.ndarray, list]:
    samples = [(m.log_time / 1e9, topics.decode_truth(m.data)) for m, _ in recorded["/sim/truth"]]
    return np.array([t for t, _ in samples]), [s for _, s in samples]


@pytest.mark.process
def test_the_truth_flies_and_the_pose_is_a_valid_frame_transform(flight):
    t, truth = _truth(flight)
    assert len(truth) > 100
    positions = np.array([s.position_ned for s in truth])
    speeds = np.array([s.speed_mps for s in truth])
    volume = flight_volume("room")
    assert all(volume.contains(p) for p in positions)
    assert np.ptp(positions[:, 0]) > 0.1 or np.ptp(positions[:, 1]) > 0.1        # it flies
    assert speeds.max() > 0.2
    assert all(1.0 < s.median_depth_m[0] < 3.6 for s in truth)                   # walls 1-3 m away
    assert any(s.v_over_d > 0.05 for s in truth)
    # /sim/tf: Foxglove's FrameTransforms, the body's pose in NED, at every TF_EVERY-th frame
    tf = flight["/sim/tf"]
    assert len(tf) >= len(truth) // topics.TF_EVERY - 2
    schema = topics.schema("foxglove.FrameTransforms")
    by_seq = {s.seq: s for s in truth}
    for message, sch in tf:
        assert sch.name == "foxglove.FrameTransforms"
        doc = json.loads(message.data)
        jsonschema.validate(doc, schema)
        frames = {(x["parent_frame_id"], x["child_frame_id"]): x for x in doc["transforms"]}
        assert {("map", "ned"), ("ned", "body"), ("body", "camera0")} <= set(frames)
        body = frames[("ned", "body")]
        s = by_seq[message.sequence]
        assert [body["translation"][k] for k in "xyz"] == pytest.approx(list(s.position_ned))
        assert [body["rotation"][k] for k in "wxyz"] == pytest.approx(list(s.quaternion))
        assert message.publish_time == next(m.publish_time for m, _ in flight["/sim/truth"] if m.sequence == s.seq)


@pytest.mark.process
def test_the_flight_controller_flies_the_same_path(flight):
    """LOCAL_POSITION_NED and HIGHRES_IMU agree with the truth at the same receive time."""
    t, truth = _truth(flight)
    positions = np.array([s.position_ned for s in truth])
    rates = np.array([s.body_rates_frd for s in truth])
    local = [json.loads(m.data) | {"t": m.log_time / 1e9} for m, _ in flight["/mavlink/LOCAL_POSITION_NED"]]
    assert len(local) > 100
    inside = [d for d in local if t[0] + 0.2 < d["t"] < t[-1] - 0.2]
    errors = [np.linalg.norm([d["x"] - np.interp(d["t"], t, positions[:, 0]),
                              d["y"] - np.interp(d["t"], t, positions[:, 1]),
                              d["z"] - np.interp(d["t"], t, positions[:, 2])]) for d in inside]
    assert np.median(errors) < 0.03                 # 1 m/s and a few ms between the two links
    imu = [json.loads(m.data) | {"t": m.log_time / 1e9} for m, _ in flight["/mavlink/HIGHRES_IMU"]]
    gyro = np.array([[d["xgyro"], d["ygyro"], d["zgyro"]] for d in imu if t[0] + 0.2 < d["t"] < t[-1] - 0.2])
    expected = np.array([[np.interp(d["t"], t, rates[:, k]) for k in range(3)]
                         for d in imu if t[0] + 0.2 < d["t"] < t[-1] - 0.2])
    assert np.abs(np.median(gyro - expected, axis=0)).max() < math.radians(0.5)   # within the gyro's bias
    assert np.ptp(expected[:, 2]) > 0.2                                           # it turned: not a constant
    # a multirotor's accelerometer: the specific force along the thrust (body -z), more than 1 g in
    # the turns, whose centripetal acceleration the bank carries
    acc = np.array([[d["xacc"], d["yacc"], d["zacc"]] for d in imu])
    assert abs(acc[:, 0].mean()) < 0.05 and abs(acc[:, 1].mean()) < 0.05 and acc[:, 2].mean() < -9.8
    assert np.linalg.norm(acc, axis=1).mean() - 9.80665 > 0.02


@pytest.mark.process
def test_a_trajectory_from_a_csv_file_is_flown(tmp_path):
    path = tmp_path / "path.csv"
    volume = flight_volume("corridor")
    source = make_trajectory("forward", volume)
    t_s = np.arange(0.0, 8.0, 0.02)
    write_csv_trajectory(path, source, t_s)
    out = tmp_path / "csv.mcap"
    done = gs("record", "--simulate", "--world", "corridor", "--trajectory", path, "--duration", 4, "-o", out)
    assert done.returncode == 0, done.stderr
    _, truth = _truth(messages(out))
    assert len(truth) > 100
    positions = np.array([s.position_ned for s in truth])
    # the recorded path is the file's: every position lies on the source's curve
    curve = np.array([source.state(x).position_ned for x in np.arange(0.0, 8.0, 0.005)])
    gaps = [np.min(np.linalg.norm(curve - p, axis=1)) for p in positions]
    assert max(gaps) < 0.01
    assert np.ptp(positions[:, 0]) > 0.2
    c = quaternion_to_matrix(truth[-1].quaternion)
    assert np.allclose(c @ c.T, np.eye(3), atol=1e-9)


@pytest.mark.parametrize("argv, sentence", [
    (["--trajectory", "loop-the-loop"], "unknown trajectory 'loop-the-loop'; choose one of constant, steps"),
    (["--trajectory", "missing.csv"], "missing.csv"),
    (["--world", "moon"], "invalid choice: 'moon'"),
    (["--flicker", "100"], "--flicker takes HZ:DEPTH"),
    (["--focal-scale", "3"], "focal"),
    (["--lens-centre", "1"], "--lens-centre takes 2 numbers"),
    (["--trajectory", "circle", "--speed", "-1"], "--speed must be a number > 0"),
])
@pytest.mark.process
def test_a_bad_flight_option_ends_with_one_sentence(tmp_path, argv, sentence):
    done = gs("record", "--simulate", *argv, "--duration", 1, "-o", tmp_path / "x.mcap", timeout=60)
    assert done.returncode == 2
    assert sentence in done.stderr.strip().splitlines()[-1]
    assert "Traceback" not in done.stderr and not (tmp_path / "x.mcap").exists()
