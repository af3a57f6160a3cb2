"""The ARM stage on its own: each camera's CAN set becomes a CELLS record, both cameras' sets of a
frame a fused ESTIMATE; a camera whose set never comes is fused without, a few frames later, and
the estimate says which cameras it used."""

import math

import can
import numpy as np

from sensor_core import PipelineConfig
from sensor_core.geometry import VS_CENTRES_DEG
from transports import icd
from transports.codecs import CanCellFrame, CellsRecord, EstimateRecord, SerialDecoder
from transports.standin.arm import PENDING_FRAMES, ArmStage


def _profile(crossing_deg: float, slope: float) -> tuple[float, ...]:
    """13 dendrites whose network input is a line through zero at `crossing_deg` (a clean crossing)."""
    vs = slope * (VS_CENTRES_DEG - crossing_deg) * 20.0
    return tuple(float(round(v * 128) / 128) for v in vs) + (0.0, 0.0, 0.0)


class Rig:
    def __init__(self, cameras=2):
        self.fpga = [can.Bus(interface="virtual", channel=f"arm-test-{id(self)}-{i}") for i in range(cameras)]
        self.arm_buses = [can.Bus(interface="virtual", channel=f"arm-test-{id(self)}-{i}") for i in range(cameras)]
        self.out = bytearray()
        states = [{"gain": 1.0, "exposure_us": 2850, "mean_pixel": 120, "gain_at_limit": False}] * cameras
        self.arm = ArmStage(self.arm_buses, self.out.extend, PipelineConfig(), lambda: states, cameras=cameras)

    def send(self, camera, seq, dendrites):
        for i, data in CanCellFrame(camera, seq, dendrites).encode():
            self.fpga[camera].send(can.Message(arbitration_id=i, data=data, is_extended_id=False))

    def records(self):
        got = SerialDecoder().feed(bytes(self.out))
        return [m for m in got if isinstance(m, CellsRecord)], [m for m in got if isinstance(m, EstimateRecord)]

    def close(self):
        for bus in self.fpga + self.arm_buses:
            bus.shutdown()


def test_both_cameras_sets_of_a_frame_give_one_fused_estimate():
    rig = Rig()
    try:
        rig.send(0, 7, _profile(20.0, 1.0))                         # camera 0: rising through 20 deg
        rig.send(1, 7, _profile(20.0, -1.0))                        # camera 1: the same line, falling
        rig.arm.poll()
        cells, estimates = rig.records()
    finally:
        rig.close()
    assert [(c.camera, c.seq) for c in cells] == [(0, 7), (1, 7)]
    assert cells[0].rate_dps > 0 > cells[1].rate_dps
    assert len(estimates) == 1
    e = estimates[0]
    assert (e.seq, e.cameras, e.n_cameras) == (7, 0b11, 2) and e.axis_valid and e.rate_valid
    assert abs(e.axis_deg - np.mean([c.axis_deg for c in cells])) < 0.02
    assert e.rate_dps > 0 and abs(e.rate_dps - np.mean([cells[0].rate_dps, -cells[1].rate_dps])) < 0.2


def test_a_camera_whose_sets_never_come_is_fused_without():
    rig = Rig()
    try:
        for seq in range(PENDING_FRAMES + 3):                        # camera 1's bus is silent
            rig.send(0, seq, _profile(-40.0, 1.0))
            rig.arm.poll()
        cells, estimates = rig.records()
    finally:
        rig.close()
    assert [c.camera for c in cells] == [0] * (PENDING_FRAMES + 3)
    assert [e.seq for e in estimates] == [0, 1, 2]                   # the oldest, once 8 frames wait behind them
    assert all(e.cameras == 0b01 and e.n_cameras == 2 for e in estimates)
    assert abs(estimates[0].axis_deg - cells[0].axis_deg) < 0.01


def test_no_crossing_on_either_camera_is_an_invalid_estimate():
    rig = Rig()
    flat = tuple([5.0] * 10 + [0.0] * 3)                             # all positive: no crossing
    try:
        rig.send(0, 3, flat)
        rig.send(1, 3, flat)
        rig.arm.poll()
        _, estimates = rig.records()
    finally:
        rig.close()
    e = estimates[0]
    assert e.flags & (icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID) == 0 and e.cameras == 0
    assert math.isnan(e.axis_deg) and math.isnan(e.rate_dps)
