"""The ARM stage on its own: each camera's CAN set becomes a CELLS record, both cameras' sets of a
frame a fused ESTIMATE; a camera whose set never comes is fused without, a few frames later, and
the estimate says which cameras it used. Both estimators: the paper's from the dendrites, the
gradient one from the sums (ICD v2: CAN k = 7..9, CELLS' extra values), which is the default."""

import math

import can
import numpy as np
import pytest

from sensor_core import PipelineConfig
from sensor_core.geometry import VS_CENTRES_DEG
from transports import icd
from transports.codecs import CanCellFrame, CanDecoder, CellsRecord, EstimateRecord, SerialDecoder
from transports.standin.arm_board import PENDING_FRAMES, ArmStage

CONFIG = PipelineConfig()
GRADIENT = CONFIG.calibration.gradient


def _profile(crossing_deg: float, slope: float) -> tuple[float, ...]:
    """13 dendrites whose network input is a line through zero at `crossing_deg` (a clean crossing)."""
    vs = slope * (VS_CENTRES_DEG - crossing_deg) * 20.0
    return tuple(float(round(v * 128) / 128) for v in vs) + (0.0, 0.0, 0.0)


def _sums(axis_deg: float, rate_dps: float, camera: int = 0, unexplained: float = 0.2, scale: float = 3e5):
    """Gradient sums whose least-squares rotation is (axis_deg, rate_dps) of the body, as camera
    `camera` sees it (camera 1: X and Y reversed), with `unexplained` of e_tt left as residual; the
    noise sum 0 (not known)."""
    a = math.radians(axis_deg)
    w = np.array([math.cos(a), math.sin(a), 0.0]) * rate_dps / (CONFIG.fps * GRADIENT.rate_gain)   # deg/frame
    if camera == 1:
        w[:2] = -w[:2]
    m = scale * np.array([[1.0, 0.03, -0.02], [0.03, 0.8, 0.01], [-0.02, 0.01, 0.75]]) * (1 + 0.1 * camera)
    b = -m @ w
    e = float(w @ m @ w) / (1 - unexplained)
    return (m[0, 0], m[1, 1], m[2, 2], m[0, 1], m[0, 2], m[1, 2], *b, e, 0.0)


class Rig:
    def __init__(self, cameras=2, estimator="gradient", version=2):
        self.fpga = [can.Bus(interface="virtual", channel=f"arm-test-{id(self)}-{i}") for i in range(cameras)]
        self.arm_buses = [can.Bus(interface="virtual", channel=f"arm-test-{id(self)}-{i}") for i in range(cameras)]
        self.out = bytearray()
        states = [{"gain": 1.0, "exposure_us": 2850, "mean_pixel": 120, "gain_at_limit": False}] * cameras
        self.arm = ArmStage(self.arm_buses, self.out.extend, PipelineConfig(estimator=estimator), lambda: states,
                            cameras=cameras, version=version)

    def send(self, camera, seq, dendrites, sums=None, translation=None):
        for i, data in CanCellFrame(camera, seq, dendrites, sums, translation).encode():
            self.fpga[camera].send(can.Message(arbitration_id=i, data=data, is_extended_id=False))

    def send_turn(self, seq, dendrites, cameras=(0, 1), axis_deg=-35.0, rate_dps=120.0):
        """Each camera's set of frame `seq` with the sums of one body rotation, as that camera sees it."""
        for camera in cameras:
            self.send(camera, seq, dendrites, _sums(axis_deg, rate_dps, camera=camera))

    def records(self):
        got = SerialDecoder().feed(bytes(self.out))
        return [m for m in got if isinstance(m, CellsRecord)], [m for m in got if isinstance(m, EstimateRecord)]

    def close(self):
        for bus in self.fpga + self.arm_buses:
            bus.shutdown()


def test_both_cameras_sets_of_a_frame_give_one_fused_estimate():
    rig = Rig(estimator="paper")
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
    rig = Rig(estimator="paper")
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
    rig = Rig(estimator="paper")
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


# ============================================================================ the gradient estimator

def test_the_gradient_estimate_comes_from_the_sums_on_the_wire_and_travels_as_extra_values():
    rig = Rig(cameras=1)
    sums = _sums(25.0, 80.0)
    flat = tuple([5.0] * 10 + [0.0] * 3)                             # the paper's estimator: no crossing
    try:
        rig.send(0, 0, flat, (0.0,) * icd.N_SUMS)                     # the first frame: no frame pair yet
        for seq in range(1, 4):
            rig.send(0, seq, flat, sums)
        rig.arm.poll()
        cells, estimates = rig.records()
    finally:
        rig.close()
    assert [c.seq for c in cells] == [0, 1, 2, 3] and [e.seq for e in estimates] == [0, 1, 2, 3]
    assert cells[0].flags == 0 and cells[0].extra == (0.0,) * icd.N_SUMS
    decoder = CanDecoder()
    (on_can,) = [m.sums for i, d in CanCellFrame(0, 1, flat, sums).encode() for m in decoder.feed(i, d, 0.0)]
    for c, e in zip(cells[1:], estimates[1:]):
        # the sums crossed CAN in block floating point: what the record carries is what the ARM used
        assert c.extra == on_can
        np.testing.assert_allclose(c.extra, sums, rtol=0, atol=max(map(abs, sums)) / 32767)
        assert c.flags == icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID
        assert c.axis_deg == pytest.approx(25.0, abs=0.01) and c.rate_dps == pytest.approx(80.0, abs=0.1)
        assert (e.flags, e.cameras, e.axis_deg, e.rate_dps) == (c.flags, 1, c.axis_deg, c.rate_dps)


def test_two_cameras_gradient_sums_are_fused_in_the_body_frame():
    rig = Rig()
    flat = tuple([5.0] * 10 + [0.0] * 3)
    try:
        for seq in range(3):
            rig.send_turn(seq, flat)
        rig.arm.poll()
        cells, estimates = rig.records()
    finally:
        rig.close()
    by_camera = {camera: [c for c in cells if c.camera == camera] for camera in (0, 1)}
    # each camera in its own frame: camera 1 reads the same line with the opposite rate (conventions 9)
    assert all(c.axis_deg == pytest.approx(-35.0, abs=0.01) for c in cells)
    assert all(c.rate_dps == pytest.approx(120.0, abs=0.1) for c in by_camera[0])
    assert all(c.rate_dps == pytest.approx(-120.0, abs=0.1) for c in by_camera[1])
    assert len(estimates) == 3
    for e in estimates:
        assert (e.cameras, e.n_cameras, e.flags) == (0b11, 2, icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID)
        assert e.axis_deg == pytest.approx(-35.0, abs=0.01) and e.rate_dps == pytest.approx(120.0, abs=0.1)


def test_the_gradient_estimate_fuses_the_cameras_whose_sets_came_with_or_without_sums():
    """docs/icd.md 7.9, "Two cameras": a camera whose set of a frame never came is left out of that
    frame's ESTIMATE, although its low-pass holds an s-bar; a camera whose set came without its sums
    frames is fused with its held s-bar."""
    rig = Rig()
    flat = tuple([5.0] * 10 + [0.0] * 3)
    try:
        for seq in range(3):
            rig.send_turn(seq, flat)
        rig.send_turn(3, flat, cameras=(0,))
        rig.send(1, 3, flat)                                         # camera 1: its set, without sums
        for seq in range(4, 5 + PENDING_FRAMES):                      # camera 1's sets from seq 4 on never come
            rig.send_turn(seq, flat, cameras=(0,))
            rig.arm.poll()
        cells, estimates = rig.records()
    finally:
        rig.close()
    by_seq = {e.seq: e for e in estimates}
    assert [len(c.extra) for c in cells if c.camera == 1 and c.seq == 3] == [0]
    assert by_seq[3].cameras == 0b11                                  # held s-bar: fused
    assert sorted(by_seq) == [0, 1, 2, 3, 4]                          # seq 4 once 9 frames waited
    assert by_seq[4].cameras == 0b01                                  # no set: left out
    for e in by_seq.values():
        assert e.axis_deg == pytest.approx(-35.0, abs=0.01) and e.rate_dps == pytest.approx(120.0, abs=0.1)


def test_a_frame_whose_sums_were_lost_holds_the_gradient_low_pass_and_carries_no_sums():
    rig = Rig(cameras=1)
    flat = tuple([5.0] * 10 + [0.0] * 3)
    try:
        for seq in range(3):
            rig.send(0, seq, flat, _sums(10.0 * seq, 60.0))
        rig.send(0, 3, flat)                                          # no sums frames for seq 3
        frames = CanCellFrame(0, 4, flat, _sums(40.0, 60.0)).encode()
        for i, data in frames[1:]:                                    # k = 7 of seq 4 lost
            rig.fpga[0].send(can.Message(arbitration_id=i, data=data, is_extended_id=False))
        rig.arm.poll()
        cells, estimates = rig.records()
        assert rig.arm.decoders[0].sums_lost == 2
    finally:
        rig.close()
    assert [len(c.extra) for c in cells] == [icd.N_SUMS] * 3 + [0, 0]
    assert cells[3].axis_deg == cells[4].axis_deg == cells[2].axis_deg     # the held state's estimate
    assert cells[3].flags == cells[2].flags and estimates[3].axis_deg == cells[2].axis_deg


def test_version_1_records_carry_the_configured_estimate_without_sums():
    for estimator in ("gradient", "paper"):
        rig = Rig(cameras=1, estimator=estimator, version=1)
        try:
            rig.send(0, 0, _profile(20.0, 1.0), _sums(-50.0, 30.0))
            rig.arm.poll()
            cells, estimates = rig.records()
        finally:
            rig.close()
        assert not estimates and len(cells) == 1 and cells[0].extra == ()
        if estimator == "gradient":
            assert cells[0].axis_deg == pytest.approx(-50.0, abs=0.05)     # b to 1 / 32767 of m_xx
        else:                                   # the crossing at 20 deg, through the shipped calibration
            assert 10.0 < cells[0].axis_deg < 25.0


@pytest.mark.slow
def test_a_climb_past_walls_comes_over_can_and_leaves_the_arm_flagged_translation():
    """The FPGA's translation groups (k = 10, 11) of a climb at v/D 0.5 in the room, with two
    cameras: the ARM withholds camera 0's reading (flags bit 4, no axis, no rate), as the pipeline
    does; without the groups on the wire (an FPGA of the first senders) it cannot tell."""
    from sensor_core.experiments.flight import flight_rig
    sim = flight_rig("room", "B", 0.0, 0.0, "vertical", 0.5)
    results = [sim.step()[0] for _ in range(120)]
    with_groups, without = Rig(cameras=2), Rig(cameras=2)
    try:
        for seq, frame in enumerate(results):
            for camera, r in enumerate(frame):
                with_groups.send(camera, seq, tuple(r.dendrites), tuple(r.sums),
                                 None if r.translation is None else (r.translation[0], tuple(r.translation[1])))
                without.send(camera, seq, tuple(r.dendrites), tuple(r.sums))
            with_groups.arm.poll()
            without.arm.poll()
        cells, _ = with_groups.records()
        plain, _ = without.records()
    finally:
        with_groups.close()
        without.close()
    late = [c for c in cells if c.camera == 0 and c.seq >= 60]
    assert np.mean([bool(c.flags & icd.FLAG_TRANSLATION) for c in late]) >= 0.9
    assert all(math.isnan(c.axis_deg) and not c.flags & icd.FLAG_AXIS_VALID for c in late if c.flags & icd.FLAG_TRANSLATION)
    pipeline = [bool(frame[0].flags & icd.FLAG_TRANSLATION) for frame in results[60:]]
    assert np.mean(pipeline) >= 0.9
    assert not any(c.flags & icd.FLAG_TRANSLATION for c in plain)


def test_status_stays_at_one_a_second_after_a_stall_instead_of_catching_up_in_a_burst(monkeypatch):
    """The frame loop starts seconds after the ARM stage is made (the station opens its links first),
    and a loaded machine can hold it: STATUS stays one per camera per second, as documented."""
    from transports.codecs import StatusRecord
    from transports.standin import arm_board
    clock = [1000.0]
    monkeypatch.setattr(arm_board.time, "monotonic", lambda: clock[0])
    rig = Rig(cameras=2)
    try:
        clock[0] += 5.0                                   # 5 s before the first poll
        for _ in range(350):                              # then 1 s of polls at 350 Hz
            rig.arm.poll()
            clock[0] += 1.0 / 350
        statuses = [m for m in SerialDecoder().feed(bytes(rig.out)) if isinstance(m, StatusRecord)]
    finally:
        rig.close()
    assert sorted(s.camera for s in statuses) == [0, 1]   # one each for that second, not six


def test_a_frame_whose_other_set_was_lost_alone_gets_its_estimate_nine_frames_later():
    """docs/icd.md 7.9: camera 1's set of frame 3 is lost, every other frame completes: frame 3's
    ESTIMATE (camera 0 alone) comes once a set PENDING_FRAMES newer has come, not never."""
    rig = Rig()
    flat = tuple([5.0] * 10 + [0.0] * 3)
    try:
        for seq in range(3):
            rig.send_turn(seq, flat)
        rig.send_turn(3, flat, cameras=(0,))
        for seq in range(4, 4 + PENDING_FRAMES):
            rig.send_turn(seq, flat)
            rig.arm.poll()
        _, before = rig.records()
        rig.send_turn(4 + PENDING_FRAMES, flat)
        rig.arm.poll()
        _, estimates = rig.records()
    finally:
        rig.close()
    assert 3 not in {e.seq for e in before}                           # 8 newer frames: still waiting
    late = [e for e in estimates if e.seq == 3]
    assert len(late) == 1 and late[0].cameras == 0b01                 # then written, camera 0 alone
    assert sorted(e.seq for e in estimates) == list(range(5 + PENDING_FRAMES))
