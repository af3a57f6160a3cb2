"""The station's visual-inertial stage: gyro messages and visual estimates in, the gyro in the
sensor's axes, the delay and the calibrated rate out, recorded as /fusion/estimate."""

import json
import math
from types import MappingProxyType

import numpy as np
import pytest

from groundstation import topics
from groundstation.streams.hub import DataHub
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_RATE_VALID
from transports.codecs import CellsRecord
from transports.mavlink_io import MavlinkMessage


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def imu(p, q, r, t_us):
    fields = {"time_usec": t_us, "xgyro": p, "ygyro": q, "zgyro": r, "xacc": 0.0, "yacc": 0.0, "zacc": -9.8}
    return MavlinkMessage("HIGHRES_IMU", 105, MappingProxyType(fields), 1, 1, t_us % 256)


def test_the_gyro_calibrates_the_visual_rate_and_the_delay_is_measured():
    """A rotation about axis 30 deg whose rate varies; the visual estimate reads 0.8 x the rate, 40 ms
    late. The gyro (FRD, rad/s) sees it on time. After 12 s the gain is 1/0.8, the delay 40 ms."""
    clock = Clock()
    hub = DataHub(clock=clock)
    recorded = []
    hub.add_sink(lambda topic, message, t: recorded.append(topic))
    axis = 30.0
    rate = lambda t: 100.0 * math.sin(2 * math.pi * t / 2.3) + 40.0 * math.sin(2 * math.pi * t / 0.7)  # noqa: E731
    t0, seq = clock.t, 0
    events = [(t0 + k / 250.0, "gyro") for k in range(250 * 12)] + [(t0 + k / 350.0, "cells") for k in range(350 * 12)]
    for t, kind in sorted(events):
        clock.t = t
        s = t - t0
        if kind == "gyro":
            w = math.radians(rate(s))
            hub.publish(topics.mavlink_topic("HIGHRES_IMU"),
                        imu(-w * math.cos(math.radians(axis)), -w * math.sin(math.radians(axis)), 0.0, int(s * 1e6)), t)
        else:
            seq += 1
            visual = 0.8 * rate(s - 0.040)
            hub.publish(topics.SERIAL_CELLS, CellsRecord(seq, int(s * 1e6) % 2**32, 0, FLAG_AXIS_VALID | FLAG_RATE_VALID,
                                                         (0.0,) * 13, (0.0,) * 10, axis, visual), t)
    fused = hub.newest(topics.FUSION_ESTIMATE)
    assert abs(fused.delay_ms - 40.0) < 3.0
    assert abs(fused.gain - 1 / 0.8) < 0.02
    gyro = hub.history(topics.STATION_GYRO, 1.0)
    assert np.allclose(gyro["axis"][np.abs(gyro["rate"]) > 10], axis, atol=1e-3)      # the gyro's axis is the rotation's
    rows = hub.history(topics.FUSION_ESTIMATE, 2.0)
    ok = np.abs(rows["gyro_rate"]) > 20
    assert np.median(np.abs(rows["rate"][ok] - rows["gyro_rate"][ok]) / np.abs(rows["gyro_rate"][ok])) < 0.05
    assert topics.FUSION_ESTIMATE in recorded and topics.STATION_GYRO not in recorded
    (rec,) = topics.to_record(fused)
    assert rec.topic == topics.FUSION_ESTIMATE and rec.schema == "vs.FusionEstimate"
    assert hub.inertial.errors == 0


@pytest.mark.slow
def test_a_camera_turned_on_its_mount_is_aligned_against_the_gyro_and_the_monitor_can_say_by_how_much():
    """The visual axis reads 0.8 deg too low on every axis (a camera turned about its optical axis, or
    its lens centre a pixel off) while the vehicle turns about axes from -60 to 60 deg. After 20 s
    the aligned axis agrees with the gyro's to 0.1 deg, the alignment names the 0.8 deg, and the
    recorded message carries the matrix."""
    clock = Clock()
    hub = DataHub(clock=clock)
    t0, seq = clock.t, 0
    axes = (-60.0, -20.0, 25.0, 60.0)
    rate = lambda t: 80.0 + 40.0 * math.sin(2 * math.pi * t / 1.7)  # noqa: E731
    axis_at = lambda t: axes[int(t // 1.5) % len(axes)]             # noqa: E731
    events = [(t0 + k / 250.0, "gyro") for k in range(250 * 20)] + [(t0 + k / 350.0, "cells") for k in range(350 * 20)]
    for t, kind in sorted(events):
        clock.t = t
        s = t - t0
        if kind == "gyro":
            w, a = math.radians(rate(s)), math.radians(axis_at(s))
            hub.publish(topics.mavlink_topic("HIGHRES_IMU"), imu(-w * math.cos(a), -w * math.sin(a), 0.0, int(s * 1e6)), t)
        else:
            seq += 1
            hub.publish(topics.SERIAL_CELLS, CellsRecord(seq, int(s * 1e6) % 2**32, 0, FLAG_AXIS_VALID | FLAG_RATE_VALID,
                                                         (0.0,) * 13, (0.0,) * 10, axis_at(s) - 0.8, rate(s)), t)
    rows = hub.history(topics.FUSION_ESTIMATE, 3.0)
    steady = np.isfinite(rows["axis"]) & np.isfinite(rows["gyro_axis"])
    steady[1:] &= rows["gyro_axis"][1:] == rows["gyro_axis"][:-1]             # not across an axis step
    aligned = np.abs(rows["axis"][steady] - rows["gyro_axis"][steady])
    unaligned = np.abs(rows["visual_axis"][steady] - rows["gyro_axis"][steady])
    assert np.median(unaligned) == pytest.approx(0.8, abs=0.02) and np.median(aligned) < 0.1
    fused = hub.newest(topics.FUSION_ESTIMATE)
    assert fused.axis_offset_deg == pytest.approx(0.8, abs=0.1) and math.isfinite(fused.residual_dps)
    assert abs(fused.delay_ms) < 3.0                        # the axis steps do not fool the delay measurement
    doc = json.loads(topics.to_record(fused)[0].data)
    assert doc["axis_offset_deg"] == pytest.approx(fused.axis_offset_deg) and len(doc["alignment"]) == 4
    assert doc["alignment"][2] > 0 > doc["alignment"][1]                    # a turn: a_yx > 0 > a_xy
    assert hub.inertial.errors == 0


def test_without_a_gyro_there_is_no_fused_estimate():
    clock = Clock()
    hub = DataHub(clock=clock)
    for k in range(100):
        clock.t += 1 / 350
        hub.publish(topics.SERIAL_CELLS, CellsRecord(k, k, 0, FLAG_AXIS_VALID | FLAG_RATE_VALID, (0.0,) * 13,
                                                     (0.0,) * 10, 10.0, 50.0))
    assert hub.newest(topics.FUSION_ESTIMATE) is None and hub.count(topics.FUSION_ESTIMATE) == 0
