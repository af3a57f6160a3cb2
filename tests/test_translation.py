"""Translation (docs/conventions.md section 13.3): the FPGA's eighteen translation sums, bit for bit
against their reference, the lens's translation templates, and what a user sees: a climb past the
walls of a room is flagged "translation dominant" with its v/D, a pure rotation is not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sensor_core import PipelineConfig
from sensor_core.egomotion import REASON_TRANSLATION, GradientEstimator
from sensor_core.estimator import FLAG_AXIS_VALID, FLAG_TRANSLATION
from sensor_core.geometry import CENTRE_PX
from sensor_core.gradient import (GROUP_SIZE, N_TRANSLATION_SUMS, TRANSLATION_GROUPS, reference_translation_sums,
                                  rotation_flow, translation_flow)
from sensor_core.experiments.flight import FIRST, FRAMES, flight_rig
from sensor_core.simulator import ConstantRotation, SimulatedSensor


@pytest.mark.parametrize("arithmetic", ["fixed", "float"])
def test_each_group_is_the_total_of_the_last_three_frame_pairs_of_the_reference(arithmetic):
    sensor = SimulatedSensor("B", ConstantRotation(30.0, 100.0), seed=0, config=PipelineConfig(arithmetic=arithmetic))
    p, prev, pairs, groups = sensor.pipeline, None, [], []
    for k in range(9):
        result = sensor.step()[0]
        log = p.preprocessor.log.copy()
        if prev is not None:
            pairs.append(reference_translation_sums(prev, log, arithmetic))
        prev = log
        if len(pairs) < TRANSLATION_GROUPS:
            assert result.translation is None          # not three frame pairs yet
            continue
        group, got = result.translation
        groups.append(group)
        want = sum(pairs[-TRANSLATION_GROUPS:])[group * GROUP_SIZE:(group + 1) * GROUP_SIZE]
        if arithmetic == "fixed":
            assert np.array_equal(got, want)
            assert np.all(got * (1 << 14) == np.round(got * (1 << 14)))
        else:
            np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6 * np.abs(want).max())
    assert groups == [k % TRANSLATION_GROUPS for k in range(3, 9)]     # the frame's seq mod 3


def test_the_translation_templates_are_the_lens_moving():
    s = translation_flow()
    v, u = np.mgrid[0:240, 0:240].astype(float)
    r = np.hypot(u - CENTRE_PX, v - CENTRE_PX)
    inner = (r > 10) & (r < 100)
    # forward (+X, the optical axis): the image expands from its centre
    radial = (s[0, 0] * (u - CENTRE_PX) + s[0, 1] * (v - CENTRE_PX)) / np.maximum(r, 1e-9)
    assert np.all(radial[inner] > 0)
    # right (+Y): the world straight ahead moves left, as under a turn to the right; up (+Z): down
    c = int(CENTRE_PX)
    assert s[1, 0, c, c] < 0 and abs(s[1, 1, c, c]) < 1e-3 * abs(s[1, 0, c, c])
    assert s[2, 1, c, c] > 0 and abs(s[2, 0, c, c]) < 1e-3 * s[2, 1, c, c]
    # a point 90 deg from the motion moves by one degree per degree of v / Z: straight ahead, moving
    # right moves it as turning right by one degree does
    assert s[1, 0, c, c] == pytest.approx(rotation_flow()[2, 0, c, c], rel=1e-4)


def test_the_arm_takes_the_groups_and_refuses_what_the_icd_does_not_have():
    est = GradientEstimator(PipelineConfig().calibration.gradient, 350.0)
    for group in range(TRANSLATION_GROUPS - 1):
        est.update_translation((group, np.ones(GROUP_SIZE)))
        assert est.translation is None                 # until every group came
    est.update_translation((TRANSLATION_GROUPS - 1, np.ones(GROUP_SIZE)))
    assert est.translation is not None and est.translation.shape == (N_TRANSLATION_SUMS,)
    assert np.allclose(est.translation, 1.0 / TRANSLATION_GROUPS)     # the mean per frame pair
    with pytest.raises(ValueError, match="translation group"):
        est.update_translation((3, np.ones(GROUP_SIZE)))
    with pytest.raises(ValueError, match="translation group"):
        est.update_translation((0, np.ones(GROUP_SIZE + 1)))
    est.reset()
    assert est.translation is None


def _flight(axis, rate, direction, v_over_d):
    """Camera 0's gradient estimates over the flight experiment's window (the room, scene B)."""
    rig = flight_rig("room", "B", axis, rate, direction, v_over_d, cameras=1)
    return [rig.step()[0][0].gradient for _ in range(FRAMES)][FIRST:]


@pytest.mark.slow
def test_a_climb_past_the_walls_is_flagged_with_its_v_over_d_and_a_pure_rotation_is_not():
    # climbing at v/D 0.5 with no rotation: the shipped fit alone reads ~22 deg/s of phantom rotation
    climb = _flight(0.0, 0.0, "vertical", 0.5)
    assert np.mean([g.reason == REASON_TRANSLATION for g in climb]) >= 0.9
    assert all(not g.flags & FLAG_AXIS_VALID for g in climb if g.flags & FLAG_TRANSLATION)
    assert all(math.isnan(g.axis_deg) and math.isnan(g.rate_dps) for g in climb if g.reason == REASON_TRANSLATION)
    tau = np.median([g.translation for g in climb], axis=0)          # camera frame: X forward, Y right, Z up
    assert 0.4 <= tau[2] <= 0.6 and abs(tau[0]) < 0.1 and abs(tau[1]) < 0.1
    # the same room, rotating without translation: nothing flagged, v/D about 0
    still = _flight(45.0, 100.0, None, 0.0)
    assert all(g.flags & FLAG_AXIS_VALID for g in still)
    assert np.linalg.norm(np.median([g.translation for g in still], axis=0)) < 0.05


def test_the_stations_camera_cells_carry_the_sensors_v_over_d_valid_against_their_schema():
    import json

    import jsonschema

    from groundstation import topics
    from transports.codecs import Cells, Frame, Meta, Translation
    cells = Cells((1.0,) * 13, (0.5,) * 10, math.nan, math.nan)
    frame = Frame(7, Meta(700, 2000, 1.0, 900.0, 240, 240, 0), cells=cells, translation=Translation((0.01, -0.02, 0.47)))
    data = topics.encode_camera_cells(frame)
    validator = jsonschema.Draft202012Validator(topics.SCHEMAS["vs.CameraCells"])
    validator.validate(json.loads(data))
    *_, translation = topics.decode_camera_cells(data)
    assert translation.v_over_d == pytest.approx((0.01, -0.02, 0.47))
    assert topics.v_over_d_text(translation.v_over_d) == "sensor: v/D 0.47 rad/s  fwd +0.01 right -0.02 up +0.47"
    # not known yet (NaN): null on the wire, nothing shown; a frame without the section: no field
    unknown = topics.encode_camera_cells(Frame(8, frame.meta, cells=cells, translation=Translation((math.nan,) * 3)))
    validator.validate(json.loads(unknown))
    assert json.loads(unknown)["v_over_d"] == [None] * 3 and topics.v_over_d_text(
        topics.decode_camera_cells(unknown)[-1].v_over_d) == ""
    older = topics.encode_camera_cells(Frame(9, frame.meta, cells=cells))
    assert "v_over_d" not in json.loads(older) and topics.decode_camera_cells(older)[-1] is None
