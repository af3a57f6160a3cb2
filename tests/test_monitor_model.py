"""The monitor's model without Qt: what it decides to show of a hub's records. The estimate of the
dial and the strips (fused or camera 0's, the sensor's and the station's), its names and notes, the
zero-crossing of each profile, the frames decoded with their flow field and v/D, the line on the
visual estimate against the gyro, the links' rows and problems, the fields. No widget is opened:
these run in `make test-fast` (but for three on the real pipeline's records, marked slow). The
window's own tests (`test_monitor*.py`) check that the views show what the model says."""

import dataclasses
import math

import cv2
import numpy as np
import pytest

import monitor_records
from monitor_records import AXIS, FRAMES, RATE, cells_record, paper_of, reading

from groundstation import topics
from groundstation.monitor.model import (CAMERA_NAMES, NOT_RECOMPUTED_NOTE, STATION_LAG_FRAMES, FieldRef,
                                         MonitorModel, decode_image, flow_field, inertial_summary)
from groundstation.streams.station_arm import VERIFY_EVERY, StationArm
from groundstation.streams.hub import DataHub
from sensor_core import flowfield
from sensor_core.egomotion import REASON_TRANSLATION
from sensor_core.estimator import FLAG_TRANSLATION, zero_crossing
from transports import icd
from transports.codecs import CellsRecord, EstimateRecord, Flow, Frame, ImageJpeg, ImageRaw, Meta, Translation

RATE_HZ = 350.0
VALID = icd.FLAG_AXIS_VALID | icd.FLAG_RATE_VALID
SUMS = tuple(float(v) for v in range(1, 11))          # ten finite gradient sums (their values do not matter here)


class Clock:
    def __init__(self, t=0.0):
        self.t = t

    def __call__(self):
        return self.t


def _hub():
    clock = Clock()
    return DataHub(clock=clock), clock


def _cells(k: int, camera: int = 0, axis: float = 10.0, rate: float = 50.0, flags: int = VALID, sums=SUMS,
           axon=None) -> CellsRecord:
    axon = axon if axon is not None else tuple(float(i - 4.5) for i in range(icd.N_AXON))
    return CellsRecord(k, 5_000_000 + round(k * 1e6 / RATE_HZ), camera, flags, (1.0,) * icd.N_DENDRITES, axon,
                       axis, rate, sums)


def _publish(hub, clock, messages) -> None:
    for t_rx, message in messages:
        clock.t = t_rx
        hub.publish(topics.topic_of(message), message, t_rx)


def _one_camera(hub, clock, frames: int, start: int = 0, **kw) -> None:
    _publish(hub, clock, [((start + k) / RATE_HZ, _cells(start + k, **kw)) for k in range(frames)])


# --- the bug of issue 28: the sensor's curve froze when the station's recomputation raised -------------
def _failing_arm(monkeypatch):
    def feed(self, topic, message):
        raise RuntimeError("a bug in the station's recomputation")
    monkeypatch.setattr(StationArm, "feed", feed)


def test_the_sensors_estimate_advances_when_the_stations_recomputation_raises(monkeypatch):
    _failing_arm(monkeypatch)
    hub, clock = _hub()
    model = MonitorModel(hub)
    _one_camera(hub, clock, 20, axis=10.0)
    assert hub.arm.errors == 20 and hub.count(topics.STATION_CELLS) == 0         # no station row at all
    shown = model.estimate(clock.t)
    assert shown is not None and shown.strips.axis.size == 20 and shown.strips.axis[-1] == np.float32(10.0)
    assert shown.dial.axis_deg == 10.0 and shown.dial.valid
    assert shown.strips.other is None and shown.dial.other is None                # nothing recomputed to show
    assert shown.strips.estimate_name == "estimate (sensor)" and shown.dial.label == "estimate (sensor)  axis"
    assert model.estimate(clock.t) is None                                        # nothing new: nothing to redraw
    _one_camera(hub, clock, 5, start=20, axis=-20.0)                              # the sensor goes on
    later = model.estimate(clock.t)
    assert later is not None and later.strips.axis.size == 25 and later.strips.axis[-1] == np.float32(-20.0)
    assert later.dial.axis_deg == -20.0 and later.newest_rx == pytest.approx(24 / RATE_HZ)


def test_the_sensors_estimate_advances_when_the_recomputation_starts_raising_later(monkeypatch):
    hub, clock = _hub()
    model = MonitorModel(hub)
    _one_camera(hub, clock, 20)
    first = model.estimate(clock.t)
    assert first.strips.estimate_name == "gradient (sensor)" and first.dial.other[0] == "paper (recomputed)"
    _failing_arm(monkeypatch)
    _one_camera(hub, clock, STATION_LAG_FRAMES + 10, start=20, axis=-30.0)
    shown = model.estimate(clock.t)
    assert shown is not None and shown.dial.axis_deg == -30.0 and shown.strips.axis[-1] == np.float32(-30.0)
    assert shown.strips.axis.size == 20 + STATION_LAG_FRAMES + 10
    # the station's rows stop where it stopped, and the dial does not show its old value as the present
    assert shown.strips.other[0].size == 20
    assert shown.dial.other == ("paper (recomputed)", pytest.approx(math.nan, nan_ok=True),
                                pytest.approx(math.nan, nan_ok=True), False, NOT_RECOMPUTED_NOTE)
    assert shown.strips.estimate_name == "gradient (sensor)"                      # its name is still known


# --- which estimate, and its names ------------------------------------------------------------------
@pytest.mark.parametrize("sums, sent, other", [(SUMS, "gradient", "paper"), ((), "paper", "gradient")])
def test_one_camera_shows_camera_0s_record_and_the_other_estimator_recomputed(sums, sent, other):
    hub, clock = _hub()
    model = MonitorModel(hub)
    _one_camera(hub, clock, 30, sums=sums)
    shown = model.estimate(clock.t)
    assert model.estimate_topics() == (topics.SERIAL_CELLS, topics.STATION_CELLS, 0)
    # until the records' votes tell, one with the sums carries the gradient's estimate, one without the paper's
    assert shown.strips.estimate_name == f"{sent} (sensor)" and shown.dial.label == f"{sent} (sensor)  axis"
    no_sums = ": no sums" if other == "gradient" else ""
    assert shown.strips.other_name == f"{other} (recomputed){no_sums}"
    assert shown.dial.other[0] == f"{other} (recomputed)"
    assert shown.dial.other[4] == ("no sums" if no_sums else shown.dial.other[4])
    assert shown.dial.camera_axes == () and shown.strips.other[0].size == 30
    station = hub.newest(topics.STATION_CELLS, key=0)
    assert shown.dial.other[1] == station.estimate(other).axis_deg or math.isnan(shown.dial.other[1])


def test_two_cameras_show_the_fused_estimate_when_the_sender_has_one_and_camera_0s_otherwise():
    hub, clock = _hub()
    model = MonitorModel(hub)
    messages = []
    for k in range(20):
        messages += [(k / RATE_HZ, _cells(k, 0, axis=10.0)), (k / RATE_HZ, _cells(k, 1, axis=12.0))]
    _publish(hub, clock, messages)
    assert model.follow_cameras() and model.n_cameras == 2
    model.profiles()                                                 # each camera's newest record drawn
    shown = model.estimate(clock.t)
    assert model.estimate_topics()[0] == topics.SERIAL_CELLS
    assert shown.strips.estimate_name == "camera 0 gradient (sensor)" and shown.dial.axis_deg == 10.0
    assert shown.dial.camera_axes == (10.0, 12.0)
    fused = [(k / RATE_HZ, EstimateRecord(k, 5_000_000 + k * 2857, VALID, 0b11, 2, 11.0, 55.0)) for k in range(20, 30)]
    _publish(hub, clock, fused)
    shown = model.estimate(clock.t)
    assert model.estimate_topics() == (topics.SERIAL_ESTIMATE, topics.STATION_ESTIMATE, None)
    assert shown.dial.axis_deg == 11.0 and shown.dial.label.startswith("fused ")
    assert shown.strips.estimate_name.startswith("fused ") and shown.strips.other_name.startswith("fused ")
    assert shown.strips.axis.size == 10
    assert CAMERA_NAMES == ("camera 0 · forward", "camera 1 · backward")


def test_a_camera_1_frame_alone_makes_the_layout_two_cameras():
    hub, clock = _hub()
    model = MonitorModel(hub)
    assert model.cameras_seen() == 1 and not model.follow_cameras()
    hub.publish(topics.camera_topic(1, "image"), Frame(1, meta=Meta(1, 0, 1.0, 100.0, 4, 4, 1)), 0.0)
    assert model.cameras_seen() == 2 and model.follow_cameras() and model.n_cameras == 2
    model.attach(DataHub(clock=clock), None)                          # a new source: one camera again
    assert model.n_cameras == 1


# --- the dial's notes ---------------------------------------------------------------------------------
def test_a_reading_withheld_for_translation_says_so_on_the_dial():
    hub, clock = _hub()
    model = MonitorModel(hub)
    _one_camera(hub, clock, 6, axis=math.nan, rate=math.nan, flags=FLAG_TRANSLATION)
    dial = model.estimate(clock.t).dial
    assert not dial.valid and math.isnan(dial.axis_deg) and dial.note == REASON_TRANSLATION == "translation dominant"
    _one_camera(hub, clock, 1, start=6)
    assert model.estimate(clock.t).dial.note == ""


def test_records_without_sums_say_no_sums_for_the_gradient():
    hub, clock = _hub()
    model = MonitorModel(hub)
    _one_camera(hub, clock, 10, sums=())
    shown = model.estimate(clock.t)
    assert shown.dial.other[0] == "gradient (recomputed)" and shown.dial.other[4] == "no sums"
    assert shown.strips.other_name == "gradient (recomputed): no sums"
    assert np.isnan(shown.strips.other[2]).all()


# --- the profiles and their zero-crossing ---------------------------------------------------------------
def test_each_new_record_gives_its_profile_with_the_zero_crossing_once():
    hub, clock = _hub()
    model = MonitorModel(hub)
    axon = tuple(float(i) - 6.25 for i in range(icd.N_AXON))         # crosses zero between VS6 and VS7
    _publish(hub, clock, [(0.0, _cells(0, axon=axon))])
    (shown,) = model.profiles()
    assert shown.camera == 0 and shown.crossing_deg == zero_crossing(np.asarray(axon)).azimuth_deg
    assert math.isfinite(shown.crossing_deg) and shown.reason == ""
    assert model.profiles() == []                                     # drawn: nothing new
    _publish(hub, clock, [(0.01, _cells(1, flags=0, axis=math.nan, rate=math.nan, axon=(1.0,) * icd.N_AXON))])
    (shown,) = model.profiles()
    assert math.isnan(shown.crossing_deg) and shown.reason == "no valid estimate"


# --- the frames: decoded, with their flow field, off the paint path ---------------------------------------
def _flow(h=30, w=30, right=1.0):
    values = np.zeros((2, h, w), np.float32)
    values[0] = right
    return Flow.from_values(values, 8)


def test_frames_are_decoded_with_their_flow_field_and_camera_0s_v_over_d():
    hub, clock = _hub()
    model = MonitorModel(hub)
    pixels = np.tile(np.arange(240, dtype=np.uint8), (240, 1))
    ok, jpeg = cv2.imencode(".jpg", pixels)
    frame = Frame(1, image=ImageJpeg(jpeg.tobytes()), flow=_flow(), translation=Translation((0.5, 0.0, 0.0)))
    hub.publish(topics.camera_topic(0, "image"), frame, 1.0)
    (shown,) = model.frames()
    assert shown.image.shape == (240, 240) and np.abs(shown.image.astype(int) - pixels).mean() < 3
    expected = flowfield.block_mean_field(frame.flow.values, 8, flowfield.DEFAULT_BLOCK_PX)
    assert len(shown.field) == len(expected) > 0 and np.array_equal(shown.field.u, expected.u)
    assert shown.v_over_d_text == topics.v_over_d_text((0.5, 0.0, 0.0)) != "" and shown.t_rx == 1.0
    assert shown.arrows is not None and shown.arrows.count == len(expected)    # and its arrows, made here too
    assert shown.arrows.style == model.arrow_style
    assert model.frames() == []                                       # taken
    model.block_px = 48                                               # the operator's block size
    hub.publish(topics.camera_topic(0, "image"), frame, 1.1)
    assert model.frames()[0].field.block_px == 48


def test_with_a_preparer_frames_are_decoded_on_its_thread_and_a_replaced_one_is_counted_skipped(monkeypatch):
    import threading
    import time

    from groundstation.monitor import model as model_module
    hub, clock = _hub()
    model = MonitorModel(hub)
    decoded_on = []
    plain = model_module.decode_image

    def decode(image):
        decoded_on.append(threading.current_thread().name)
        return plain(image)
    monkeypatch.setattr(model_module, "decode_image", decode)
    preparer = model.prepare_frames()
    try:
        pixels = np.full((240, 240), 77, np.uint8)
        frame = Frame(1, image=ImageRaw(240, 240, pixels), flow=_flow())
        hub.publish(topics.camera_topic(0, "image"), frame, 1.0)

        def ready(n):
            deadline = time.monotonic() + 10.0
            while len(decoded_on) < n and time.monotonic() < deadline:
                time.sleep(0.005)
            time.sleep(0.05)
        ready(1)
        (shown,) = model.frames()
        assert decoded_on == ["monitor frames"]                       # not the caller's (the GUI's) thread
        assert shown.image[0, 0] == 77 and len(shown.field) > 0 and model.skipped_frames() == 0
        assert model.frames() == []                                   # taken
        for seq in (2, 3):                                            # two frames before the window takes one
            hub.publish(topics.camera_topic(0, "image"), Frame(seq, image=ImageRaw(240, 240, pixels), flow=_flow()), 1.0 + seq)
            ready(seq)
        assert [f.t_rx for f in model.frames()] == [4.0]              # the newer one is drawn ...
        assert model.skipped_frames() == 1                            # ... the other one is counted
        new_hub, _ = _hub()
        model.attach(new_hub, None)                                   # a new source: its hub's frames
        new_hub.publish(topics.camera_topic(0, "image"), frame, 9.0)
        ready(4)
        assert [f.t_rx for f in model.frames()] == [9.0]
    finally:
        model.stop()
    assert not preparer._thread.is_alive()


def test_the_status_bar_says_what_skipped_frames_are():
    from groundstation.monitor.model import skipped_text
    assert skipped_text(0) == "every camera frame drawn"
    assert skipped_text(1) == "1 camera frame skipped (a newer one came before drawing)"
    assert skipped_text(1234) == "1,234 camera frames skipped (a newer one came before drawing)"


def test_a_frame_without_its_image_is_left_out_and_a_raw_one_keeps_its_missing_rows():
    hub, clock = _hub()
    model = MonitorModel(hub)
    hub.publish(topics.camera_topic(0, "image"), Frame(1, complete=False), 1.0)
    assert model.frames() == []                                       # the view keeps the previous picture
    missing = np.zeros(4, bool)
    missing[2] = True
    raw = ImageRaw(4, 4, np.zeros((4, 4), np.uint8), missing)
    hub.publish(topics.camera_topic(0, "image"), Frame(2, image=raw, complete=False), 1.1)
    (shown,) = model.frames()
    assert shown.missing_rows is missing and shown.flow is None and shown.field is None
    assert shown.v_over_d_text == ""                                  # no translation: no v/D line
    assert decode_image(ImageJpeg(b"not a jpeg")) == (None, None)
    assert flow_field(np.zeros((30, 30, 2)), 8, 24).block_px == 24    # OpenCV's layout too


# --- the visual estimate against the gyro -----------------------------------------------------------------
def _fusion_rows(n: int, axis_error: float, rate_error: float) -> np.ndarray:
    rows = np.zeros(n, topics.stream_spec(topics.FUSION_ESTIMATE).dtype)
    for name in rows.dtype.names:
        if rows.dtype[name].kind == "f":
            rows[name] = 0.0
    rows["gyro_axis"], rows["gyro_rate"] = 20.0, 60.0
    rows["axis"], rows["visual_axis"], rows["rate"] = 20.0 + axis_error, 20.0 + 2 * axis_error, 60.0 + rate_error
    rows["delay_ms"], rows["residual"], rows["axis_offset"], rows["gain"] = 12.0, 1.5, -0.25, 1.02
    return rows


def test_the_inertial_line_gives_the_rms_against_the_gyro():
    summary = inertial_summary(_fusion_rows(50, 2.0, -3.0))
    assert summary.text == ("aligned +57.0 °/s · vs gyro: axis 2.00° rms (raw 4.00°), rate 3.0 °/s · "
                            "turn -0.25°, residual 1.5 °/s, delay 12 ms")
    assert "scales the rate about this axis by 1.020" in summary.tooltip
    rows = _fusion_rows(3, 0.0, 0.0)
    rows["gyro_axis"] = math.nan                                      # no gyro: no line
    assert inertial_summary(rows).text == "" and inertial_summary(rows[:0]).text == ""
    rows = _fusion_rows(3, 0.0, 0.0)
    rows["axis"], rows["delay_ms"] = math.nan, math.nan               # a gyro, no visual estimate yet
    assert "axis nan° rms" in inertial_summary(rows).text and "delay —" in inertial_summary(rows).text


# --- the links ------------------------------------------------------------------------------------------
class _Stats:
    def __init__(self, connected=True, status="", not_allowed=0):
        self.connected, self.status, self._n = connected, status, not_allowed

    def snapshot(self):
        return type("Snap", (), {"counters": {"not_allowed": self._n}})()


class _Link:
    def __init__(self, name, url, **kw):
        self.name, self.url, self.stats = name, url, _Stats(**kw)


def test_the_links_problems_are_one_line_each_and_stderr_is_told_once():
    hub, _ = _hub()
    model = MonitorModel(hub)
    hub.links["serial"] = _Link("serial", "/dev/nothing", connected=False,
                                status="cannot open /dev/nothing: [Errno 2] No such file or directory")
    hub.links["udp"] = _Link("udp", "0.0.0.0:5005", not_allowed=20)
    hub.links["udp"].refused_from = "10.0.0.9"
    problems = model.link_problems()
    assert len(problems) == 2 and problems[0].startswith("serial /dev/nothing: cannot open")
    assert problems[1].endswith(": 20 datagrams refused from 10.0.0.9 (not in --allow)")
    assert model.new_problems(problems) == problems and model.new_problems(problems) == []
    hub.links["udp"].stats._n = 40                                    # more refused: the same trouble
    assert model.new_problems(model.link_problems()) == []
    model.source = type("Replay", (), {"kind": "replay"})()           # a replay's links have none
    assert model.link_problems() == []


def test_the_link_rows_of_a_replay_are_the_recorded_ones_and_their_figures_are_fields():
    hub, clock = _hub()
    snapshot = type("Snap", (), {"name": "serial", "messages_per_s": 350.0, "bytes_per_s": 33_000.0,
                                 "loss_percent": 0.5, "last_seen_age_s": 0.01, "counters": {}})()
    source = type("Replay", (), {"kind": "replay", "recorded_links": lambda self: [snapshot]})()
    model = MonitorModel(hub, source)
    assert model.link_rows() == [snapshot]
    model.sample_links(model.link_rows())
    refs = {ref.id for _, _, refs in model.field_catalogue() for ref in refs}
    assert "/link/serial||messages_per_s|" in refs
    ((label, x, y),) = model.field_series([FieldRef.parse("/link/serial||kB_per_s|")], clock.t, 10.0)
    assert label == "/link/serial · kB_per_s" and y.tolist() == [pytest.approx(33.0)]


def test_a_field_of_a_topic_and_the_sensor_clock_axis():
    hub, clock = _hub()
    model = MonitorModel(hub)
    _one_camera(hub, clock, 35)
    vs10 = FieldRef.parse("/serial/cells|0|axon|9")
    assert vs10.id in {ref.id for _, _, refs in model.field_catalogue() for ref in refs}
    ((label, x, y),) = model.field_series([vs10, FieldRef.parse("/serial/cells|0|no_such|")], clock.t, 10.0)
    assert label == "/serial/cells cam 0 · axon VS10" and y.size == 35 and x[-1] == 0.0
    model.time_axis = "sensor"
    shown = model.estimate(clock.t)
    newest = hub.newest(topics.SERIAL_CELLS, key=0)
    assert shown.strips.t[-1] == pytest.approx(newest.t_us / 1e6) and shown.strips.x_end == shown.strips.t[-1]
    assert shown.strips.other[0][-1] == pytest.approx(newest.t_us / 1e6)     # the station's rows by their seq


def test_the_estimators_for_stats():
    hub, clock = _hub()
    model = MonitorModel(hub)
    assert model.estimators() == {"sent": None, "sums": None, "station_errors": 0}
    _one_camera(hub, clock, 3)
    assert model.estimators() == {"sent": "gradient", "sums": True, "station_errors": 0}
    assert model.bus_check()["0"]["compared"] == 0                    # serial only: nothing to compare with


# --- records of the real pipeline (moved here from test_monitor.py: they test decisions, not widgets) ---
def _fed(messages) -> tuple[DataHub, MonitorModel]:
    """A model of a hub into which `messages` [(t_rx, message)] were published."""
    hub, clock = _hub()
    _publish(hub, clock, messages)
    model = MonitorModel(hub)
    model.follow_cameras()
    model.profiles()
    return hub, model


@pytest.mark.slow                       # the pipeline's 150 frames: seconds on a loaded machine
def test_records_without_the_sums_say_no_sums_for_the_gradient_and_nothing_raises():
    _, steps = monitor_records.pipeline_run()
    records = [cells_record(k, 0, results[0], "paper", sums=False) for k, results in enumerate(steps)]
    hub, model = _fed([(k / 350, r) for k, r in enumerate(records)])
    paper = paper_of(records[-1])
    shown = model.estimate(hub.clock())
    assert shown.dial.label == "paper (sensor)  axis" and (shown.dial.axis_deg, shown.dial.rate_dps) == (
        paper.axis_deg, paper.rate_dps)
    assert shown.dial.other[0] == "gradient (recomputed)" and shown.dial.other[4] == "no sums"
    assert not math.isfinite(shown.dial.other[1])                    # the dial: "gradient (recomputed): no sums"
    assert shown.strips.other_name == "gradient (recomputed): no sums"
    assert np.isnan(shown.strips.other[2]).all()
    # sums of another count, or not finite, are no sums either; and nothing raised
    t = FRAMES / 350
    for k, extra in enumerate([(1.0, 2.0, 3.0), (math.nan,) * 10, (math.inf,) + (1.0,) * 9, tuple(range(12))]):
        record = cells_record(FRAMES + k, 0, steps[-1][0], "paper", sums=False)
        hub.publish(topics.SERIAL_CELLS, dataclasses.replace(record, extra=extra), t + k / 350)
        other = model.estimate(hub.clock()).dial.other
        assert other[4] == "no sums" and not math.isfinite(other[1]), extra
    assert hub.arm.errors == 0 and hub.newest(topics.STATION_CELLS, key=0).sums is False


@pytest.mark.slow
@pytest.mark.parametrize("cells_carry", ["paper", "gradient"])
def test_two_cameras_show_the_arms_fused_estimate_and_the_fused_gradient_of_both_cameras_sums(cells_carry):
    from sensor_core.egomotion import fuse_sums
    from sensor_core.fusion import fuse
    from sensor_core.geometry import CAMERA_MOUNTS
    rig, steps = monitor_records.pipeline_run()
    messages = []
    # the ESTIMATE records carry the paper's estimates fused; the CELLS records the paper's too, or
    # the gradient's: the fused readout is named by what the ESTIMATE records carry
    for k, results in enumerate(steps):
        messages += [(k / 350, cells_record(k, camera, r, cells_carry)) for camera, r in enumerate(results)]
        fused = fuse([r.paper for r in results])
        messages.append((k / 350, EstimateRecord(k, round(k * 1e6 / 350), fused.flags, fused.cameras, 2,
                                                 fused.axis_deg, fused.rate_dps)))
    hub, model = _fed(messages)
    assert model.n_cameras == 2
    sent = messages[-1][1]
    pipelines = [sensor.pipeline.egomotion for sensor in rig.sensors]
    expected, used = fuse_sums([p.smoothed for p in pipelines], CAMERA_MOUNTS[:2],
                               rig.sensors[0].pipeline.config.calibration.gradient, 350.0,
                               max(p.noise_scale for p in pipelines))
    assert used == 0b11 and abs(expected.rate_dps - RATE) < 0.1 * RATE and abs(expected.axis_deg - AXIS) < 3.0
    shown = model.estimate(hub.clock())
    dial = shown.dial
    assert dial.label == "fused paper (sensor)  axis" and (dial.axis_deg, dial.rate_dps) == (sent.axis_deg, sent.rate_dps)
    assert dial.other[0] == "fused gradient (recomputed)"
    assert reading(dial.other[1], dial.other[2]) == reading(expected.axis_deg, expected.rate_dps)
    assert len(dial.camera_axes) == 2                                 # each camera's own axis beside it
    station = hub.newest(topics.STATION_ESTIMATE)
    assert station.gradient.rate_dps == pytest.approx(expected.rate_dps, rel=1e-9)
    # the ARM's own fused estimate, recomputed on the frames that verify it, is the one it sent
    rows = hub.history(topics.STATION_ESTIMATE, math.inf)
    verified = rows[rows["seq"] % VERIFY_EVERY == 0]
    sent_rates = {m.seq: m.rate_dps for _, m in messages if isinstance(m, EstimateRecord)}
    assert verified.size == 10 and np.array_equal(verified["paper_rate"],
                                                  np.array([sent_rates[k] for k in verified["seq"]], np.float32),
                                                  equal_nan=True)
    assert shown.strips.estimate_name == "fused paper (sensor)" and shown.strips.other_name == "fused gradient (recomputed)"
    assert shown.strips.other[0].size == FRAMES
    assert hub.newest(topics.STATION_CELLS, key=1).primary == cells_carry


def test_datagrams_refused_by_allow_are_a_problem_line_with_their_sender():
    """(moved here from test_monitor_messages.py: the line is the model's; the window's label and
    stderr are checked there with a serial port that cannot open)"""
    import socket

    from groundstation.sources import open_source
    from groundstation.streams.live import LiveConfig
    from support import wait_for
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    hub = DataHub()
    source = open_source(hub, LiveConfig.of(f"udp:127.0.0.1:{port}?allow=10.9.9.9")).start()
    try:
        model = MonitorModel(hub, source)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            for _ in range(20):
                s.sendto(b"not from the sensor", ("127.0.0.1", port))
        line = f"udp 127.0.0.1:{port}: 20 datagrams refused from 127.0.0.1 (not in --allow)"
        wait_for(lambda: line in model.link_problems(), what=line)
        assert model.new_problems(model.link_problems()) == [line]
    finally:
        source.stop()


def test_a_new_layout_or_source_draws_everything_afresh():
    hub, clock = _hub()
    model = MonitorModel(hub)
    _one_camera(hub, clock, 5)
    assert model.profiles() and model.estimate(clock.t) is not None
    assert model.profiles() == [] and model.estimate(clock.t) is None
    model.redraw_estimate()                                           # a pause, a new time axis
    assert model.profiles() == [] and model.estimate(clock.t) is not None
    assert model.set_cameras(2) and not model.set_cameras(2)          # a new layout: everything again
    assert len(model.profiles()) == 1 and model.estimate(clock.t) is not None
    model.attach(DataHub(clock=clock), None)                          # a new source: nothing drawn yet
    assert model.profiles() == [] and model.estimate(clock.t) is None and model.link_rows() == []


def test_the_truth_line_and_the_link_rows_on_the_sensors_clock():
    hub, clock = _hub()
    model = MonitorModel(hub)
    _one_camera(hub, clock, 10)
    truth = topics.TruthSample(9, 10.0, 50.0)
    hub.publish(topics.SIM_TRUTH, truth, clock.t)
    shown = model.estimate(clock.t)
    assert shown.truth_text == truth.translation_text() and shown.dial.truth_axis_deg == 10.0
    assert shown.strips.truth[1][-1] == np.float32(10.0)
    model.time_axis = "sensor"
    model.redraw_estimate()
    model.estimate(clock.t)                                           # the newest rows: the time reference
    rows = np.zeros(1, [("t_rx", "f8"), ("value", "f4")])
    rows["t_rx"] = 5 / RATE_HZ                                        # a link's row: by its receive time
    newest = hub.history(topics.SERIAL_CELLS, 10.0, key=0)
    assert model.x_of(rows, clock.t)[0] == pytest.approx(newest["t_us"][5] / 1e6)
    rows["t_rx"] = 100.0                                              # after the newest record: unknown
    assert math.isnan(model.x_of(rows, clock.t)[0])


def test_the_camera_daemons_settings_are_handed_out_once_and_the_stats_per_camera():
    from groundstation.monitor.model import camera_settings_text
    hub, clock = _hub()
    ack = type("Ack", (), {"settings": {"stream_fps": 30.0, "image": "raw", "flow_stride": 4, "fec": 20}})()
    source = type("Live", (), {"kind": "live", "control": type("Control", (), {"last_ack": ack})()})()
    model = MonitorModel(hub, source)
    assert model.new_camera_ack() is ack and model.new_camera_ack() is None
    model.forget_camera_ack()                                         # the controls were reset
    assert model.new_camera_ack() is ack
    assert camera_settings_text(ack.settings) == "camera streams 30 frames/s raw, stride 4, parity 20 %"
    assert camera_settings_text({"stream_fps": 15.0}) == "camera streams 15 frames/s ?, stride ?"
    assert model.camera_row_stats() == {} and model.link_stats() == {}
