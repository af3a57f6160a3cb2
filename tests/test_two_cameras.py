"""Two cameras on one body: camera 1 looks backward (its frame camera 0's turned 180 deg about Z).
A body rotation shows on camera 1 as a crossing at the same azimuth with the opposite slope sign;
the fused estimate turns camera 1's rate back into the body frame and copes with one camera without
an estimate, with saturation and with axes either side of +-90 deg."""

import math

import numpy as np
import pytest

from sensor_core.estimator import (FLAG_AXIS_VALID, FLAG_GAIN_AT_LIMIT, FLAG_RATE_SATURATED, FLAG_RATE_VALID,
                                   Estimate, zero_crossing)
from sensor_core.fusion import FusedEstimate, fuse
from sensor_core.geometry import CAMERA_MOUNTS, body_azimuth
from sensor_core.simulator import ConstantRotation, SimulatedRig, SimulatedSensor

VALID = FLAG_AXIS_VALID | FLAG_RATE_VALID


def _estimate(axis, rate, slope=1.0, flags=VALID):
    return Estimate(axis, slope, axis, rate, flags, "ok", 1.0)


def test_camera_1_is_camera_0_turned_half_round_about_up():
    m = CAMERA_MOUNTS[1]
    np.testing.assert_array_equal(m @ [1, 0, 0], [-1, 0, 0])       # looks backward
    np.testing.assert_array_equal(m @ [0, 1, 0], [0, -1, 0])       # its right is the body's left
    np.testing.assert_array_equal(m @ [0, 0, 1], [0, 0, 1])        # the same up
    assert np.linalg.det(m) == 1.0
    assert body_azimuth(1, 0.0) == -180.0 and body_azimuth(1, 30.0) == -150.0 and body_azimuth(0, 30.0) == 30.0


@pytest.mark.slow
@pytest.mark.parametrize("axis_deg", [0.0, 30.0, -45.0])
def test_a_body_rotation_crosses_at_the_same_azimuth_with_opposite_slopes(axis_deg):
    rig = SimulatedRig("B", ConstantRotation(axis_deg, 80.0), cameras=2)
    crossings = [[], []]
    for k in range(280):                                           # 0.8 s; the filters settle in the first 0.3
        results, truth = rig.step()
        if k >= 105:
            for camera, r in enumerate(results):
                crossings[camera].append(zero_crossing(r.axon))
    for camera, sign in ((0, 1.0), (1, -1.0)):
        c = [x for x in crossings[camera] if x.count == 1]
        assert len(c) > 0.9 * len(crossings[camera])
        azimuth = float(np.median([x.azimuth_deg for x in c]))
        assert abs(azimuth - axis_deg) < 12.0, (camera, azimuth)   # the raw crossing (no calibration)
        assert np.mean([np.sign(x.slope) == sign for x in c]) > 0.95, camera


@pytest.mark.slow
def test_camera_0_of_a_rig_is_the_single_camera_sensor():
    alone = SimulatedSensor("C", ConstantRotation(20.0, 60.0))
    rig = SimulatedRig("C", ConstantRotation(20.0, 60.0), cameras=2)
    for _ in range(20):
        a, _ = alone.step()
        (r0, r1), truth = rig.step()
        np.testing.assert_array_equal(a.dendrites, r0.dendrites)
    assert rig.frame_index == 20 and truth.axis_deg == 20.0
    assert not np.allclose(r0.dendrites, r1.dendrites)             # the other camera sees another half
    with pytest.raises(ValueError, match="1 or 2 cameras"):
        SimulatedRig("C", ConstantRotation(0.0, 1.0), cameras=3)


def test_fusion_takes_camera_1_back_to_the_body_frame():
    f = fuse([_estimate(20.0, 60.0), _estimate(22.0, -64.0)])
    assert f == FusedEstimate(pytest.approx(21.0, abs=1e-9), pytest.approx(62.0), VALID, 0b11)


def test_fusion_weights_the_steeper_crossing():
    f = fuse([_estimate(10.0, 50.0, slope=3.0), _estimate(30.0, -70.0, slope=-1.0)])
    assert f.axis_deg == pytest.approx(15.0, abs=0.25)             # 3:1 (as lines: 14.84 for axes 20 deg apart)
    assert f.rate_dps == pytest.approx((3 * 50 + 70) / 4)


def test_fusion_with_one_camera_without_an_estimate():
    no_axis = Estimate(math.nan, math.nan, math.nan, math.nan, 0, "no crossing", 0.1)
    assert fuse([no_axis, _estimate(-40.0, -30.0)]) == FusedEstimate(-40.0, 30.0, VALID, 0b10)
    assert fuse([_estimate(-40.0, 30.0), None]) == FusedEstimate(-40.0, 30.0, VALID, 0b01)
    assert fuse([_estimate(-40.0, 30.0)]) == FusedEstimate(-40.0, 30.0, VALID, 0b01)   # a one-camera sensor
    nothing = fuse([no_axis, None])
    assert math.isnan(nothing.axis_deg) and math.isnan(nothing.rate_dps) and nothing.flags == 0 and nothing.cameras == 0


def test_fusion_of_axes_either_side_of_90_degrees():
    # 89 deg and -89 deg are lines 2 deg apart across the Y axis; their directions are opposite
    f = fuse([_estimate(89.0, 40.0), _estimate(-89.0, 40.0)])      # camera 1: body rate -40 about -89
    assert f.axis_deg == pytest.approx(90.0) and f.rate_dps == pytest.approx(40.0)


def test_a_saturated_camera_makes_the_fused_rate_invalid_but_keeps_the_axis():
    saturated = Estimate(5.0, 2.0, 5.0, math.nan, FLAG_AXIS_VALID | FLAG_RATE_SATURATED, "rate beyond", 1.0)
    f = fuse([saturated, _estimate(7.0, -300.0)])
    assert f.flags == FLAG_AXIS_VALID | FLAG_RATE_SATURATED and math.isnan(f.rate_dps)
    assert f.axis_deg == pytest.approx(5.0 + 2.0 / 3.0, abs=0.01) and f.cameras == 0b11
    axis_only = Estimate(5.0, 2.0, 5.0, math.nan, FLAG_AXIS_VALID, "ok", 1.0)
    assert fuse([axis_only, None]).flags == FLAG_AXIS_VALID


def test_gain_at_limit_on_any_camera_is_flagged():
    assert fuse([_estimate(0.0, 10.0), _estimate(0.0, -10.0)], gain_at_limit=(False, True)).flags == \
        VALID | FLAG_GAIN_AT_LIMIT


@pytest.mark.process
def test_the_stand_in_s_camera_process_is_the_rig_s_camera_1_in_lock_step():
    """The stand-in runs camera 1 in a process of its own, ahead on credit: frame for frame it
    gives what the rig's camera 1 gives (dendrites bit for bit, in order), and the image and the
    flow (at the stride asked for) only on every images_every-th frame."""
    from transports.standin.camera_process import LEAD_FRAMES, CameraProcess
    from sensor_core import PipelineConfig
    motion, config = ConstantRotation(-30.0, 90.0), PipelineConfig()
    rig = SimulatedRig("D", motion, cameras=2, seed=3, config=config)
    worker = CameraProcess(("panorama", "D", 3), motion, 3, config, camera=1)
    try:
        for k in range(LEAD_FRAMES + 12):
            (_, expected), _ = rig.step()
            got = worker.take(images_every=4, flow_stride=4)
            assert got.frame_index == k
            assert got.dendrites == tuple(expected.dendrites.tolist())
            assert got.axon == tuple(expected.axon.tolist()) and got.flags == expected.flags
            if k % 4 == 0:
                np.testing.assert_array_equal(got.image, rig.sensors[1].last_frame)
                np.testing.assert_array_equal(got.flow, expected.flow[:, ::4, ::4])
            else:
                assert got.image is None and got.flow is None
    finally:
        worker.stop()
    worker.stop()                                                  # twice is harmless
    with pytest.raises(RuntimeError, match="camera 1's process ended"):
        worker.take(4, 4)


@pytest.mark.process
def test_a_camera_process_that_dies_is_one_sentence_in_the_frame_loop():
    import os
    import signal
    from transports.standin.camera_process import LEAD_FRAMES
    from transports.standin.runner import StandIn, StandInOptions
    standin = StandIn(StandInOptions(cameras=2, realtime=False, serial=None, control_port=None))
    try:
        standin.run_frames(3)
        os.kill(standin._cameras[1].pid, signal.SIGKILL)
        with pytest.raises(RuntimeError, match=r"camera 1's process ended \(exit code -9\)"):
            standin.run_frames(LEAD_FRAMES + 1)         # what it made before it died is still in the pipe
    finally:
        standin.stop()
