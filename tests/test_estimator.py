import json
import math

import numpy as np
import pytest

from sensor_core.calibration import Calibration
from sensor_core.estimator import (FLAG_AXIS_VALID, FLAG_RATE_SATURATED, FLAG_RATE_VALID, REASON_LITTLE_MOTION,
                                   REASON_NO_CROSSING, REASON_SEVERAL_CROSSINGS, RotationEstimator, zero_crossing)
from sensor_core.geometry import VS_CENTRES_DEG


def sine_profile(axis_deg, amplitude=1.0):
    return amplitude * np.sin(np.deg2rad(VS_CENTRES_DEG - axis_deg))


@pytest.mark.parametrize("axis", [-60, -37.5, 0, 12.3, 60])
def test_crossing_of_a_sine_profile_is_near_its_zero(axis):
    c = zero_crossing(sine_profile(axis))
    assert c.count == 1
    assert c.azimuth_deg == pytest.approx(axis, abs=1.0)       # linear interpolation of a sine
    assert c.slope > 0


def test_linear_profile_is_exact_and_slope_sign_follows_direction():
    x = (VS_CENTRES_DEG - 20.0) * 0.5
    c = zero_crossing(x)
    assert c.azimuth_deg == pytest.approx(20.0) and c.slope == pytest.approx(0.5)
    c = zero_crossing(-x)
    assert c.azimuth_deg == pytest.approx(20.0) and c.slope == pytest.approx(-0.5)


def test_profile_touching_zero_crosses_once():
    x = VS_CENTRES_DEG - VS_CENTRES_DEG[4]      # exactly zero at VS5
    c = zero_crossing(x)
    assert c.count == 1 and c.azimuth_deg == pytest.approx(VS_CENTRES_DEG[4])


def test_flags_and_reasons():
    est = RotationEstimator(Calibration.identity())
    e = est.estimate(sine_profile(10))
    assert e.flags == FLAG_AXIS_VALID | FLAG_RATE_VALID and e.rate_dps > 0
    e = est.estimate(np.ones(10))
    assert e.flags == 0 and e.reason == REASON_NO_CROSSING and math.isnan(e.axis_deg)
    e = est.estimate(np.array([1, -1, 1, -1, 1, 1, 1, 1, 1, 1.0]))
    assert e.flags == 0 and e.reason == REASON_SEVERAL_CROSSINGS
    cal = Calibration(crossing_deg=[-90, 90], axis_deg=[-90, 90], gain_axis_deg=[-90, 90], gain=[1, 1],
                      slope=[0, 0.01], rate_dps=[0, 200], min_motion=0.5, saturation_steepness=0.03)
    est = RotationEstimator(cal)
    e = est.estimate(sine_profile(0, 0.1))
    assert e.flags == 0 and e.reason == REASON_LITTLE_MOTION
    # a sine profile has |slope| / RMS = (pi / 180) / 0.74 = 0.024 per degree: not saturated at any
    # amplitude, however steep (a high-contrast scene is not a fast rotation)
    e = est.estimate(sine_profile(0, 5.0))
    assert e.flags == FLAG_AXIS_VALID | FLAG_RATE_VALID and e.rate_dps > 200
    # a profile flattened away from the crossing (distal cells past their optimum) is saturated
    flat = np.clip(sine_profile(0, 5.0), -0.8, 0.8)         # RMS 0.8, slope 0.086: ratio 0.11
    e = est.estimate(flat)
    assert e.flags == FLAG_AXIS_VALID | FLAG_RATE_SATURATED and math.isnan(e.rate_dps)
    e = est.estimate(sine_profile(0, 0.4) * 1.5)      # RMS 0.42 < 0.5: too little motion
    assert e.reason == REASON_LITTLE_MOTION
    est = RotationEstimator(Calibration(crossing_deg=[-90, 90], axis_deg=[-90, 90], gain_axis_deg=[-90, 90],
                                        gain=[1, 1], slope=[0, 0.01], rate_dps=[0, 200], min_motion=0.1))
    amplitude = 0.005 / (np.pi / 180)                  # slope 0.005 per degree at the crossing
    e = est.estimate(-sine_profile(0, amplitude))
    assert e.reason == "ok" and e.rate_dps == pytest.approx(-100.0, rel=0.01) and e.axis_deg == pytest.approx(0, abs=0.5)


def test_calibration_maps_axis_and_rate_monotonically():
    cal = Calibration(crossing_deg=[-80, 0, 80], axis_deg=[-70, 0, 70], gain_axis_deg=[-90, 90], gain=[2, 2],
                      slope=[0, 1, 2], rate_dps=[0, 100, 150], min_motion=0)
    assert cal.axis(40) == pytest.approx(35)
    assert cal.axis(-90) == pytest.approx(-70 - 10 * 70 / 80)      # linear extrapolation
    rate, sat = cal.rate(-2.0, 0.0)                                   # normalised slope 1
    assert rate == pytest.approx(-100) and not sat
    rate, sat = cal.rate(4.0, 0.0)                                    # beyond the table: in proportion
    assert rate == pytest.approx(150 * 2 / 2) and not sat
    rate, sat = cal.rate(1.0, 0.0, steepness=1.0)                     # default: never saturated
    assert not sat
    sat_cal = Calibration(crossing_deg=[-1, 1], axis_deg=[-1, 1], gain_axis_deg=[-1, 1], gain=[1, 1],
                          slope=[0, 1], rate_dps=[0, 1], min_motion=0, saturation_steepness=0.05)
    rate, sat = sat_cal.rate(0.5, 0.0, steepness=0.06)
    assert sat and math.isnan(rate)
    assert cal.peak_rate_dps == 150


@pytest.mark.parametrize("field,values,message", [
    ("crossing_deg", [0, -1, 2], "crossing_deg is not strictly increasing"),
    ("slope", [0, 2, 1], "slope is not strictly increasing"),
    ("rate_dps", [0, 1, float("nan")], "NaN"),
    ("gain", [1, -1], "gain must be positive"),
])
def test_non_monotone_or_bad_calibration_raises(field, values, message):
    kw = dict(crossing_deg=[-1, 0, 1], axis_deg=[-1, 0, 1], gain_axis_deg=[-1, 1], gain=[1, 1],
              slope=[0, 1, 2], rate_dps=[0, 1, 2], min_motion=0)
    kw[field] = values
    with pytest.raises(ValueError, match=message):
        Calibration(**kw)


def test_calibration_file_round_trip_and_errors(tmp_path):
    cal = Calibration(crossing_deg=[-80, 80], axis_deg=[-75, 75], gain_axis_deg=[-90, 90], gain=[1, 1.5],
                      slope=[0, 1], rate_dps=[0, 250], min_motion=0.1)
    p = tmp_path / "cal.json"
    p.write_text(json.dumps(cal.to_dict()))
    back = Calibration.load(p)
    assert back.to_dict() == cal.to_dict()
    with pytest.raises(ValueError, match="does not exist"):
        Calibration.load(tmp_path / "missing.json")
    p.write_text('{"axis": {}}')
    with pytest.raises(ValueError, match="missing entry"):
        Calibration.load(p)
    doc = cal.to_dict()
    doc["axis"]["crossing_deg"] = [80, -80]
    p.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match="non-monotone"):
        Calibration.load(p)
