"""The monitor's display widgets, offscreen: they build, take data through show(), draw what the data
says (arrow count and direction, marker position, gaps, row colours) and render non-blank.
Assertions are on content (colours present or absent, as a user would judge them), never on a
byte-exact screenshot: font rendering differs between machines."""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from PySide6 import QtCore, QtGui, QtWidgets

from groundstation.monitor.views import AxisDial, CameraView, LinkPanel, ProfilePlot, StripCharts, crossing_to_index
from sensor_core.geometry import IMAGE_SIZE, N_VS, VS_CENTRES_DEG
from support import colour_name


def _make(qtbot, cls, w=None, h=None, **kwargs):
    widget = cls(**kwargs)
    qtbot.addWidget(widget)
    if w is not None:
        widget.resize(w, h)
    widget.show()                      # no arguments: QWidget.show()
    qtbot.waitExposed(widget)
    return widget


def _colours(widget) -> np.ndarray:
    """(h, w, 3) uint8 RGB of the widget as rendered."""
    image = widget.grab().toImage().convertToFormat(QtGui.QImage.Format.Format_RGB888)
    w, h, bpl = image.width(), image.height(), image.bytesPerLine()
    return np.frombuffer(image.constBits(), np.uint8, count=h * bpl).reshape(h, bpl)[:, :3 * w].reshape(h, w, 3).copy()


def _colour_count(pixels: np.ndarray, rgb, tol=60) -> int:
    """Pixels within `tol` (sum of |dR| + |dG| + |dB|) of a colour."""
    return int((np.abs(pixels.astype(int) - np.array(rgb[:3])).sum(axis=2) < tol).sum())


def _uniform_flow(h=60, w=60, right=1.0, down=0.0):
    flow = np.zeros((2, h, w), np.float32)
    flow[0], flow[1] = right, down
    return flow


# Flow samples inside the image circle, counted by hand once (not with the widget's rule): sample
# (i, j) sits on pixel (row i*stride, col j*stride), and pixel (r, c) is inside the circle (centre
# 119.5, radius 120 px) iff (2r - 239)^2 + (2c - 239)^2 <= 240^2 = 57600, in integers (never equal:
# a sum of two odd squares is 2 mod 8, 57600 is 0 mod 8). Counting the (i, j) that pass, row by row:
#   60x60 flow, stride 4, every sample:    2,827 (rows of 5, 17, 22, 27, ... 60 ... 25, 21, 15);
#                                          cross-check: circle area pi*120^2 / 16 px per sample = 2,827.4
#   60x60 flow, stride 4, every 2nd:         707 (rows 3, 11, 15, 19, ... 30 ... 17, 15, 11); area / 64 = 706.9
#   60x60 flow, stride 4, every 3rd:         311 (rows 1, 9, 13, 15, ... 20 ... 16, 15, 11, 9); area / 144 = 314.2
#   30x30 flow, stride 8, every sample:      707 (the same pixels as every 2nd sample at stride 4)
SAMPLES_60_STRIDE4 = {1: 2827, 2: 707, 3: 311}
SAMPLES_30_STRIDE8 = 707


def _arrow_points(cam: CameraView):
    x, y = cam.arrow_curves()[0].getData()
    return x.reshape(-1, 6), y.reshape(-1, 6)


# --- CameraView ------------------------------------------------------------------------------------
@pytest.mark.parametrize("arrow_stride", [1, 2, 3])
def test_camera_draws_three_segments_per_sample_inside_the_circle(qtbot, arrow_stride):
    cam = _make(qtbot, CameraView, 400, 420, mode="detectors", arrow_stride=arrow_stride)
    cam.show(None, _uniform_flow(), 4)
    expected = SAMPLES_60_STRIDE4[arrow_stride]
    assert cam.arrow_count == 3 * expected
    x, _ = _arrow_points(cam)
    assert len(x) == expected
    starts = np.hypot(x[:, 0] - 0.5 - 119.5, _arrow_points(cam)[1][:, 0] - 0.5 - 119.5)
    assert starts.max() <= 120.0


def test_camera_arrows_point_along_the_flow(qtbot):
    cam = _make(qtbot, CameraView, 400, 420, mode="detectors", arrow_stride=2)
    cam.show(None, _uniform_flow(right=1.0), 4)
    x, y = _arrow_points(cam)
    assert np.all(x[:, 1] > x[:, 0]) and np.allclose(y[:, 1], y[:, 0])     # shaft to the right
    assert np.all(x[:, 3] < x[:, 1]) and np.all(x[:, 5] < x[:, 1])         # head behind the tip
    assert np.all(y[:, 3] != y[:, 5])                                      # ... on both sides
    assert np.all(x[:, 2] == x[:, 1]) and np.all(x[:, 4] == x[:, 1])       # head starts at the tip
    cam.show(None, _uniform_flow(right=0.0, down=2.0), 4)
    x, y = _arrow_points(cam)
    assert np.all(y[:, 1] > y[:, 0]) and np.allclose(x[:, 1], x[:, 0])     # downward = +row = +y


def test_camera_arrow_positions_and_scales(qtbot):
    cam = _make(qtbot, CameraView, 400, 420, mode="detectors", arrow_stride=2, auto_scale=False, arrow_scale=5.0)
    cam.show(None, _uniform_flow(right=1.5), 4)
    x, y = _arrow_points(cam)
    assert np.allclose(x[:, 1] - x[:, 0], 7.5)                            # 5 px per flow unit
    # sample (i, j) starts at the centre of pixel (row 4i, col 4j)
    assert np.allclose((x[:, 0] - 0.5) % 8, 0) and np.allclose((y[:, 0] - 0.5) % 8, 0)
    cam.auto_scale = True                                                  # redraws the last flow
    x, _ = _arrow_points(cam)
    assert np.allclose(x[:, 1] - x[:, 0], 2 * 4 * 2)                       # 98th pct = 2 display strides
    # tiny, NaN and zero vectors are skipped; no NaN reaches the curve
    flow = _uniform_flow(right=1.0)
    flow[:, 10:20] = np.nan
    flow[:, 30:40] = 0.0
    flow[0, 40:50] = 1e-9
    cam.show(None, flow, 4)
    x, y = _arrow_points(cam)
    assert np.isfinite(x).all() and np.isfinite(y).all()
    # of the 707 samples of every 2nd row and column inside the circle, flow rows 0-9 and 20-29 and
    # 50-59 stay (NaN rows 10-19, zero rows 30-39, tiny rows 40-49 go): sample rows 0, 2, 4, 6, 8
    # hold 3 + 11 + 15 + 19 + 21 = 69, rows 20-28 hold 29 + 29 + 29 + 29 + 30 = 146, rows 50-58 hold
    # 23 + 21 + 17 + 15 + 11 = 87: 302 arrows
    assert cam.arrow_count == 3 * 302
    cam.show(None, None, 4)
    assert cam.arrow_count == 0 and len(cam.arrow_curves()[0].getData()[0]) == 0
    cam.show(None, np.zeros((2, 60, 60)), 4)                              # all still: nothing, no error
    assert cam.arrow_count == 0


def test_camera_accepts_opencv_layout_and_other_strides(qtbot):
    cam = _make(qtbot, CameraView, 300, 320, mode="detectors", arrow_stride=1)
    flow = np.zeros((30, 30, 2), np.float32)
    flow[..., 1] = -1.0                                                    # upward
    cam.show(None, flow, 8)
    assert cam.arrow_count == 3 * SAMPLES_30_STRIDE8
    x, y = _arrow_points(cam)
    assert np.all(y[:, 1] < y[:, 0])


def test_camera_colour_by_magnitude_uses_a_fixed_set_of_items(qtbot):
    cam = _make(qtbot, CameraView, 400, 420, mode="detectors", arrow_stride=2, auto_scale=False, arrow_scale=1.0)
    n_items = len(cam.view.addedItems)
    flow = _uniform_flow(right=1.0)
    flow[0, :, 30:] = 12.0                                                 # long arrows on the right half
    cam.show(None, flow, 4)
    single = cam.arrow_count
    cam.colour_by_magnitude = True
    assert cam.arrow_count == single and len(cam.view.addedItems) == n_items
    counts = [len(c.getData()[0]) // 6 if c.getData()[0] is not None else 0 for c in cam.arrow_curves()]
    assert counts[0] == 0                                                  # single-colour curve emptied
    assert sum(counts) * 3 == single
    short, long_ = counts[1], counts[4]                                    # 1 px < 0.5 grid; 12 px >= 1.5 grid
    assert short > 0 and long_ > 0 and counts[2] == counts[3] == 0
    for _ in range(3):
        cam.show(None, flow, 4)
    assert len(cam.view.addedItems) == n_items


def _shafts(cam: CameraView) -> np.ndarray:
    """The arrows' shafts drawn, (n, 2, 2): every third segment is a shaft (then its two head strokes)."""
    return cam.arrow_segments()[0::3]


def test_camera_field_mode_draws_one_arrow_per_block_from_its_samples_centre(qtbot):
    cam = _make(qtbot, CameraView, 400, 420)                                # the default: the block-mean field
    assert cam.mode == "field" and cam.block_px == 24
    flow = _uniform_flow(right=0.0, down=1.0)
    flow[:, 30:, :] = np.nan                                               # lower half: no detector output
    cam.show(None, flow, 4)
    shafts = _shafts(cam)
    # 10 x 10 blocks of 6 x 6 samples; the upper five block rows have samples inside the circle
    rows_with_samples = {int(y // 24) for y in shafts[:, 0, 1]}
    assert rows_with_samples == {0, 1, 2, 3, 4} and cam.field_arrows == len(shafts)
    assert np.allclose(shafts[:, 1, 0], shafts[:, 0, 0]) and np.all(shafts[:, 1, 1] > shafts[:, 0, 1])
    assert np.allclose(shafts[:, 1, 1] - shafts[:, 0, 1], 24.0)            # uniform: every arrow one block
    # a block wholly inside the circle averages its 36 samples: origin at their mean pixel centre,
    # pixel (r, c) centred on (c + 0.5, r + 0.5): block (2, 4) holds rows and cols 48..68 step 4
    centre = (np.arange(48, 72, 4) + 0.5).mean()
    block = shafts[(np.abs(shafts[:, 0, 0] - (np.arange(96, 120, 4) + 0.5).mean()) < 1e-9)
                   & (np.abs(shafts[:, 0, 1] - centre) < 1e-9)]
    assert len(block) == 1
    cam.block_px = 48                                                      # bigger blocks: fewer, longer arrows
    assert 0 < cam.field_arrows < len(shafts) and np.allclose(np.diff(_shafts(cam)[0, :, 1]), 48.0)
    cam.auto_scale = False
    cam.arrow_scale = 5.0
    assert np.allclose(np.diff(_shafts(cam)[:, :, 1], axis=1), 5.0)        # 5 px per flow unit
    cam.mode = "detectors"                                                 # the raw detectors, one click away
    r, c = np.meshgrid(np.arange(30) * 4, np.arange(60) * 4, indexing="ij")   # the upper half's samples
    inside = int(((2 * r - 239) ** 2 + (2 * c - 239) ** 2 <= 57600).sum())    # the rule counted above
    assert cam.field_arrows == 0 and cam.arrow_count == 3 * inside
    cam.show(None, np.zeros((2, 60, 60)), 4)
    assert cam.arrow_count == 0


def test_camera_draws_the_field_it_is_given_and_computes_one_only_for_another_block_size(qtbot):
    """The monitor's model computes the block-mean field off the paint path and hands it over with
    the flow; the view draws that one, and computes its own only when its block size is another."""
    from sensor_core import flowfield
    cam = _make(qtbot, CameraView, 400, 420)
    flow = _uniform_flow(right=0.0, down=1.0)
    field = flowfield.block_mean_field(flow, 4, 24)
    one = flowfield.ArrowField(field.x[:1], field.y[:1], field.u[:1], field.v[:1], field.samples[:1], 24)
    cam.show(None, flow, 4, field=one)
    assert cam.field_arrows == 1                                           # the field given, not its own
    cam.block_px = 48                                                      # another block: computed here
    assert cam.field_arrows == len(flowfield.block_mean_field(flow, 4, 48)) > 1
    cam.show(None, flow, 4, field=field)                                   # a field of 24 px blocks: not this one's
    assert cam.field_arrows == len(flowfield.block_mean_field(flow, 4, 48))


def test_camera_draws_the_arrows_it_is_given_while_they_are_of_its_settings(qtbot):
    """The model also makes the field's arrows off the paint path (annotations.field_arrows with the
    view's arrow_style); the view draws those, and makes its own once its settings differ."""
    from groundstation.annotations import ArrowStyle, field_arrows
    from sensor_core import flowfield
    cam = _make(qtbot, CameraView, 400, 420)
    flow = _uniform_flow(right=0.0, down=1.0)
    field = flowfield.block_mean_field(flow, 4, 24)
    given = field_arrows(field, cam.arrow_style)
    cam.show(None, flow, 4, field=field, arrows=given)
    assert cam._last_arrows is given and cam.field_arrows == given.count == len(field)
    x, y = given.single
    drawn_x, drawn_y = cam.arrow_curves()[0].getData()
    assert np.array_equal(drawn_x, x) and np.array_equal(drawn_y, y)
    cam.colour_by_magnitude = True                                          # another style: made here
    assert cam._last_arrows is not given and cam._last_arrows.style == ArrowStyle(True, 1.0, True)
    assert cam.arrow_curves()[0].getData()[0] is None or len(cam.arrow_curves()[0].getData()[0]) == 0
    assert sum(len(c.getData()[0]) for c in cam.arrow_curves()[1:] if c.getData()[0] is not None) == len(x)
    cam.show(None, flow, 4, field=field, arrows=given)                     # given in the old style: remade
    assert cam._last_arrows is not given and cam.field_arrows == len(field)


def test_a_block_with_a_few_detectors_only_has_no_arrow(qtbot):
    """A sliver of a block (at the image circle's rim, or rows that did not arrive) would average a
    few noisy detectors into one wild arrow: a block needs a quarter of a whole block's samples."""
    cam = _make(qtbot, CameraView, 400, 420)
    flow = np.full((2, 60, 60), np.nan, np.float32)
    for (rows, cols), value in (((slice(30, 36), slice(30, 36)), (1.0, 0.5)),   # block (5, 5): all 36 samples
                                ((slice(6, 8), slice(6, 8)), (3.0, 0.0)),       # block (1, 1): 4 of 36
                                ((slice(12, 15), slice(42, 45)), (0.0, 2.0))):  # block (2, 7): 9, a quarter: kept
        flow[0, rows, cols], flow[1, rows, cols] = value
    cam.show(None, flow, 4)
    origins = sorted((int(x // 24), int(y // 24)) for x, y in _shafts(cam)[:, 0])
    assert origins == [(5, 5), (7, 2)]
    # an arrow far longer than the others (a block on a strong edge) is drawn 1.5 blocks long, in red
    cam.auto_scale = False
    cam.arrow_scale = 30.0                                # block (2, 7): 2 x 30 = 60 px = 2.5 blocks
    cam.colour_by_magnitude = True
    red = cam.arrow_curves()[4].getData()
    shaft = np.stack(red, 1).reshape(-1, 3, 2, 2)[:, 0]
    assert len(shaft) == 1 and np.hypot(*(shaft[0, 1] - shaft[0, 0])) == pytest.approx(1.5 * 24)


def test_a_roll_to_the_right_shows_downward_arrows_on_the_right_half(qtbot):
    """The simulated sensor's own flow under a positive roll (axis 0°: the right side moves down in
    the image, docs/conventions.md) drawn as the block-mean field: the arrows on the right half
    point down, on the left half up, i.e. the coherent rotation a user should see."""
    from sensor_core.simulator import ConstantRotation, SimulatedSensor
    sensor = SimulatedSensor("B", ConstantRotation(0.0, 150.0), seed=0)
    results = [sensor.step()[0] for _ in range(12)]
    flow = np.mean([r.flow[:, ::4, ::4] for r in results[4:]], axis=0)       # what the daemon sends at stride 4
    cam = _make(qtbot, CameraView, 400, 420)
    cam.show(None, flow, 4)
    shafts = _shafts(cam)
    x0, dy = shafts[:, 0, 0], shafts[:, 1, 1] - shafts[:, 0, 1]
    right, left = dy[x0 > 150], dy[x0 < 90]
    assert len(right) >= 10 and len(left) >= 10
    assert (right > 0).mean() > 0.8 and (left < 0).mean() > 0.8, (right, left)
    assert right.mean() > 0 > left.mean()


def test_camera_image_reaches_the_image_item_on_the_fast_path(qtbot):
    cam = _make(qtbot, CameraView, 400, 420)
    frame = (np.arange(IMAGE_SIZE * IMAGE_SIZE) % 251).astype(np.uint8).reshape(IMAGE_SIZE, IMAGE_SIZE)
    cam.show(frame, _uniform_flow(), 4)
    assert np.array_equal(cam.image_item.image, frame)
    assert cam.image_item.image is not frame                               # our copy: the caller may reuse its buffer
    frame[:] = 0
    assert cam.image_item.image.max() > 0
    pixels = _colours(cam)
    assert cam.image_item.levels is None
    assert cam.image_item.qimage.format() == QtGui.QImage.Format.Format_Grayscale8
    assert pixels.std() > 10
    cam.show(None, None, 4)
    assert cam.image_item.image is None


def test_camera_fills_the_missing_rows_of_an_incomplete_frame_from_the_previous_one_and_marks_them(qtbot):
    cam = _make(qtbot, CameraView, 400, 420)
    previous = np.full((IMAGE_SIZE, IMAGE_SIZE), 200, np.uint8)
    cam.show(previous, None, 4)
    partial = np.zeros((IMAGE_SIZE, IMAGE_SIZE), np.uint8)
    partial[:] = 30
    missing = np.zeros(IMAGE_SIZE, bool)
    missing[60:67] = True
    partial[missing] = 0                                                    # what the receiver leaves there
    cam.show(partial, None, 4, missing)
    shown = cam.image_item.image
    assert (shown[60:67] == 200).all() and (shown[~missing] == 30).all()   # previous rows kept, the rest new
    assert cam.missing_rows == 7
    xs, ys = cam._missing_bar.getData()
    assert len(ys) == 28 and ys.min() == 60.5 and ys.max() == 66.5                  # a tick per row, both edges
    assert xs.min() == 0 and xs.max() == IMAGE_SIZE
    cam.show(partial, None, 4)                                              # a whole frame: no more marks
    assert cam.missing_rows == 0 and len(cam._missing_bar.getData()[0]) == 0
    fresh = _make(qtbot, CameraView, 400, 420)
    fresh.show(partial, None, 4, missing)                                   # no previous frame: mid grey
    assert (fresh.image_item.image[60:67] == 128).all() and fresh.missing_rows == 7


def test_camera_fields_overlay_toggles(qtbot):
    cam = _make(qtbot, CameraView, 400, 420)
    assert not cam.show_fields and not cam._field_lines.isVisible()
    cam.show_fields = True
    assert cam._field_lines.isVisible() and cam._circle.isVisible()
    x, y = cam._field_lines.getData()
    assert len(x) == 2 * (9 + 2)                                           # 9 VS boundaries, 2 HS boundaries
    vs_x = x[:18:2]
    assert np.allclose(vs_x, 24 * np.arange(1, 10))
    r = np.hypot(x - 120.0, y - 120.0)
    assert np.allclose(r, 120.0)                                           # every end on the circle
    assert np.allclose(y[18:], [80, 80, 160, 160])
    assert _colours(cam).std() > 0


# --- ProfilePlot -----------------------------------------------------------------------------------
def test_profile_marker_at_the_crossing_and_hidden_without_one(qtbot):
    prof = _make(qtbot, ProfilePlot, 500, 260)
    axon = np.linspace(-4.5, 4.5, N_VS)                                   # zero between VS5 and VS6
    dendrites = np.r_[axon, 1.0, -2.0, 0.5]
    prof.show(axon, dendrites, 0.0, 0.0, 55.0)
    assert prof.marker_x == pytest.approx(5.5)
    assert prof.marker.isVisible() and prof.marker.value() == pytest.approx(5.5)
    assert prof.text.toPlainText() == "axis +0.0°  rate +55.0 °/s"
    assert np.allclose(prof.curve.getData()[1], axon)
    assert np.allclose(prof.bars.opts["height"], [1.0, -2.0, 0.5])
    prof.show(axon, dendrites, float(VS_CENTRES_DEG[2]), -40.0, -10.0)
    assert prof.marker_x == pytest.approx(3.0)
    assert crossing_to_index(float(VS_CENTRES_DEG[9])) == pytest.approx(10.0)
    prof.show(axon, dendrites, math.nan, math.nan, math.nan, "no crossing")
    assert math.isnan(prof.marker_x) and not prof.marker.isVisible()
    assert prof.text.toPlainText() == "no estimate: no crossing"
    drawn = _colours(prof)
    assert _colour_count(drawn, ProfilePlot.CURVE_COLOUR) > 0 and _colour_count(drawn, ProfilePlot.HS_COLOUR) > 0
    prof.show(axon, dendrites, 0.0, 0.0, 55.0)
    assert _colour_count(_colours(prof), ProfilePlot.MARKER_COLOUR) > 0
    prof.show(np.full(N_VS, np.nan), np.full(13, np.nan), math.nan, math.nan, math.nan)   # no data at all
    # what a user sees: "no estimate", no marker, and nothing in the data colours: no profile line or
    # points, no HS bars, no marker, i.e. nothing that looks like a value
    assert prof.text.toPlainText() == "no estimate" and prof.text.isVisible()
    assert math.isnan(prof.marker_x) and not prof.marker.isVisible()
    x, _ = prof.curve.getData()
    assert x is None or len(x) == 0
    empty = _colours(prof)
    assert _colour_count(empty, (230, 230, 230), tol=30) > 0                 # the text is painted
    for colour in (ProfilePlot.CURVE_COLOUR, ProfilePlot.MARKER_COLOUR, ProfilePlot.HS_COLOUR):
        assert _colour_count(empty, colour) == 0, colour
    assert empty.std() > 0                                                 # the axes are still drawn
    prof.show(axon, dendrites, math.nan, math.nan, math.nan, "no crossing")
    prof.mode = "dendrites"
    assert np.allclose(prof.curve.getData()[1], dendrites[:N_VS])
    with pytest.raises(ValueError):
        prof.mode = "soma"
    assert _colours(prof).std() > 0


def test_profile_of_two_cameras_on_one_axis_of_body_azimuth(qtbot):
    prof = _make(qtbot, ProfilePlot, 500, 300)
    assert prof.cameras == 1 and not prof.curves[1].isVisible() and not prof.seam.isVisible()
    with pytest.raises(ValueError):
        prof.show(np.zeros(N_VS), np.zeros(13), 0.0, 0.0, 0.0, camera=1)       # one camera shown
    prof.cameras = 2
    vb = prof.plot.getViewBox()
    assert vb.viewRange()[0] == pytest.approx([-94.5, 274.5]) and vb.autoRangeEnabled() == [False, False]
    # a rotation about the axis at -30 deg, positive rate: camera 0's profile rises through -30,
    # camera 1's (same crossing in its own frame, opposite slope) falls through -30 + 180 = 150
    rise = np.sin(np.radians(VS_CENTRES_DEG + 30.0)) * 100.0
    prof.show(rise, np.r_[rise, 1.0, 2.0, 3.0], -30.0, -29.0, 60.0, camera=0)
    prof.show(-rise, np.r_[-rise, -1.0, -2.0, -3.0], -30.0, -31.0, -58.0, camera=1)
    x0, y0 = prof.curves[0].getData()
    x1, y1 = prof.curves[1].getData()
    assert np.allclose(x0, VS_CENTRES_DEG) and np.allclose(x1, VS_CENTRES_DEG + 180.0)
    assert np.allclose(y0, rise) and np.allclose(y1, -rise)
    assert prof.marker_xs == pytest.approx([-30.0, 150.0]) and all(m.isVisible() for m in prof.markers)
    assert prof.crossing_body_deg(0) == pytest.approx(-30.0) and prof.crossing_body_deg(1) == pytest.approx(150.0)
    # each text in its camera's half, in body terms: camera 1's rate -58 about its axis is +58 in the body
    assert prof.texts[0].toPlainText() == "-29.0°  +60.0 °/s"
    assert prof.texts[1].toPlainText() == "-31.0°  +58.0 °/s"
    assert prof.texts[0].pos().x() < 90.0 < prof.texts[1].pos().x()
    assert np.allclose(prof.hs_bars[0].opts["height"], [1, 2, 3]) and np.allclose(prof.hs_bars[1].opts["height"], [-1, -2, -3])
    assert prof.hs_bars[0].opts["x"].max() < prof.hs_bars[1].opts["x"].min()   # the HS cells side by side
    ticks = dict(prof.plot.getAxis("bottom")._tickLevels[0])
    assert ticks[0] == "0 fwd" and ticks[180] == "180 back" and ticks[-90] == ticks[270] == "-90"
    drawn = _colours(prof)
    for colour in ProfilePlot.CAMERA_COLOURS + (ProfilePlot.MARKER_COLOUR,):
        assert _colour_count(drawn, colour) > 0, colour
    # camera 1 without a crossing: its marker goes, camera 0's stays
    prof.show(-rise, np.r_[-rise, 0, 0, 0], math.nan, math.nan, math.nan, "no crossing", camera=1)
    assert prof.markers[0].isVisible() and not prof.markers[1].isVisible()
    assert prof.texts[1].toPlainText() == "no estimate" and math.isnan(prof.crossing_body_deg(1))
    prof.cameras = 1                                                        # back to one camera's layout
    assert vb.viewRange()[0] == pytest.approx([0.5, 10.5]) and not prof.curves[1].isVisible()
    prof.show(rise, np.r_[rise, 1.0, 2.0, 3.0], -30.0, -29.0, 60.0)
    assert prof.marker_x == pytest.approx(crossing_to_index(-30.0))
    assert prof.text.toPlainText() == "axis -29.0°  rate +60.0 °/s"


def test_profile_range_is_symmetric_fixed_and_adapts_slowly(qtbot):
    prof = _make(qtbot, ProfilePlot, 500, 260)
    axon = np.linspace(-100.0, 100.0, N_VS)
    prof.show(axon, np.r_[axon, 0, 0, 0], 0.0, 0.0, 1.0)
    vb = prof.plot.getViewBox()
    assert vb.autoRangeEnabled() == [False, False]
    lo, hi = vb.viewRange()[1]
    assert lo == pytest.approx(-hi) and hi >= 100.0
    small = axon / 100.0
    prof.show(small, np.r_[small, 0, 0, 0], 0.0, 0.0, 1.0)
    assert vb.viewRange()[1][1] >= 0.9 * hi                                # not straight down
    for _ in range(400):
        prof.show(small, np.r_[small, 0, 0, 0], 0.0, 0.0, 1.0)
    assert 1.0 <= vb.viewRange()[1][1] < 2.0                               # ... but eventually
    assert vb.autoRangeEnabled() == [False, False]


# --- StripCharts -----------------------------------------------------------------------------------
def _column_has(pixels, x, colour, tol=40):
    col = pixels[:, x, :].astype(int)
    return bool((np.abs(col - np.array(colour)).sum(axis=1) < tol).any())


def test_strip_charts_show_nan_as_gaps_and_truth(qtbot):
    strips = _make(qtbot, StripCharts, 900, 360)
    t = np.linspace(-10.0, 0.0, 3500)
    axis = np.full(3500, 45.0, np.float32)
    rate = np.full(3500, 100.0, np.float32)
    gap = (t > -6.0) & (t < -4.0)
    axis[gap] = np.nan
    rate[gap] = np.nan
    strips.show(t, axis, rate)
    assert strips.points == 3500 and strips.truth_points == 0
    for c in (strips.axis_curve, strips.rate_curve):
        assert c.opts["connect"] == "finite" and not c.opts["skipFiniteCheck"]
    vb = strips.axis_plot.getViewBox()
    assert vb.autoRangeEnabled() == [False, False]
    assert vb.viewRange()[0] == pytest.approx([-10.0, 0.0])
    assert strips.rate_plot.getViewBox().viewRange()[1] == pytest.approx([-300.0, 300.0])
    pixels = _colours(strips)

    def column(t_s):
        scene = vb.mapViewToScene(QtCore.QPointF(t_s, 45.0))
        return int(round(strips.mapFromScene(scene).x()))

    assert _column_has(pixels, column(-8.3), StripCharts.AXIS_COLOUR)
    assert _column_has(pixels, column(-1.7), StripCharts.AXIS_COLOUR)
    assert not _column_has(pixels, column(-5.1), StripCharts.AXIS_COLOUR)   # the gap
    truth_t = np.linspace(-10.0, 0.0, 1000)
    strips.show(t, axis, rate, truth_t, np.full(1000, 30.0), np.full(1000, 90.0))
    assert strips.truth_points == 1000
    assert np.allclose(strips.truth_axis_curve.getData()[1], 30.0)
    assert _column_has(_colours(strips), column(-5.1), StripCharts.TRUTH_COLOUR)
    strips.show(t, axis, rate)                                             # truth gone: cleared
    cleared = strips.truth_axis_curve.getData()[0]
    assert strips.truth_points == 0 and (cleared is None or cleared.size == 0)
    assert not _column_has(_colours(strips), column(-5.1), StripCharts.TRUTH_COLOUR)
    assert strips.axis_plot.legend.getLabel(strips.axis_curve).text == "estimate"
    strips.estimate_name = "fused estimate"                                 # two cameras: the ARM's fused one
    assert strips.axis_plot.legend.getLabel(strips.axis_curve).text == "fused estimate"
    strips.rate_range = 500.0
    assert strips.rate_plot.getViewBox().viewRange()[1] == pytest.approx([-500.0, 500.0])
    strips.show(np.array([]), np.array([]), np.array([]))                  # empty history is fine
    assert strips.points == 0


def test_strip_charts_draw_the_gyro_beside_the_estimates_and_the_dial_its_axis(qtbot):
    strips = _make(qtbot, StripCharts, 900, 360)
    t = np.linspace(-10.0, 0.0, 3500)
    axis, rate = np.full(3500, 30.0, np.float32), np.full(3500, 60.0, np.float32)
    strips.show(t, axis, rate)
    assert strips.gyro_points == 0 and strips.legend_text(strips.gyro_rate_curve) is None
    strips.show(t, axis, rate, gyro=(t, np.full(3500, 28.0), np.full(3500, 120.0)))
    assert strips.gyro_points == 3500 and strips.legend_text(strips.gyro_rate_curve) == StripCharts.GYRO_NAME
    assert np.allclose(strips.gyro_rate_curve.getData()[1], 120.0) and np.allclose(strips.gyro_axis_curve.getData()[1], 28.0)
    rate_vb = strips.rate_plot.getViewBox()
    y = int(round(strips.mapFromScene(rate_vb.mapViewToScene(QtCore.QPointF(-3.0, 120.0))).y()))
    x = int(round(strips.mapFromScene(rate_vb.mapViewToScene(QtCore.QPointF(-3.0, 120.0))).x()))
    pixels = _colours(strips)
    assert _colour_count(pixels[max(0, y - 2):y + 3, x - 20:x + 20], StripCharts.GYRO_COLOUR, tol=40) > 10
    strips.show(t, axis, rate)                                                     # the gyro went away
    assert strips.gyro_points == 0 and strips.legend_text(strips.gyro_rate_curve) is None
    dial = _make(qtbot, AxisDial, 220, 160)
    dial.show(20.0, 150.0, True)
    n = dial.repaints_requested
    dial.show(20.0, 150.0, True, gyro_axis_deg=-40.0)
    assert dial.gyro_axis_deg == -40.0 and dial.repaints_requested == n + 1
    assert _colour_count(_colours(dial), (245, 245, 245), tol=20) > 20             # the white needle


def test_strip_charts_draw_the_other_estimate_in_violet_with_its_name_in_both_legends(qtbot):
    strips = _make(qtbot, StripCharts, 900, 360)
    t = np.linspace(-10.0, 0.0, 3500)
    axis, rate = np.full(3500, 30.0, np.float32), np.full(3500, 60.0, np.float32)
    strips.show(t, axis, rate)
    assert strips.other_points == 0 and _colour_count(_colours(strips), StripCharts.OTHER_COLOUR, tol=40) == 0
    assert strips.legend_text(strips.other_axis_curve) is None                # no other estimate: not in a legend
    strips.estimate_name, strips.other_name = "gradient (sensor)", "paper (recomputed)"
    # the other estimator reads the same axis and 2.5 times the rate (the paper's on a textured scene)
    other_t = t[::4]
    strips.show(t, axis, rate, other=(other_t, np.full(other_t.size, 26.0), np.full(other_t.size, 150.0)))
    assert strips.other_points == other_t.size
    assert np.allclose(strips.other_rate_curve.getData()[1], 150.0) and np.allclose(strips.other_axis_curve.getData()[1], 26.0)
    for curve in (strips.axis_curve, strips.rate_curve):
        assert strips.legend_text(curve) == "gradient (sensor)"
    for curve in (strips.other_axis_curve, strips.other_rate_curve):
        assert strips.legend_text(curve) == "paper (recomputed)"
    pixels = _colours(strips)
    rate_vb = strips.rate_plot.getViewBox()
    y_other = int(round(strips.mapFromScene(rate_vb.mapViewToScene(QtCore.QPointF(-3.0, 150.0))).y()))
    y_own = int(round(strips.mapFromScene(rate_vb.mapViewToScene(QtCore.QPointF(-3.0, 60.0))).y()))
    row = lambda y: pixels[y - 1:y + 2, 100:-20].reshape(-1, 3)          # noqa: E731  (a band of rows, inside the plot)
    assert _colour_count(row(y_other)[None], StripCharts.OTHER_COLOUR, tol=40) > 200     # violet at 150 deg/s ...
    assert _colour_count(row(y_own)[None], StripCharts.RATE_COLOUR, tol=40) > 200        # ... the sensor's at 60
    strips.other_name = "gradient (recomputed): no sums"                   # renamed while shown: both legends
    assert strips.legend_text(strips.other_rate_curve) == "gradient (recomputed): no sums"
    strips.show(t, axis, rate)                                             # none any more: cleared, out of the legends
    cleared = strips.other_rate_curve.getData()[0]
    assert strips.other_points == 0 and (cleared is None or cleared.size == 0)
    assert strips.legend_text(strips.other_axis_curve) is None
    assert _colour_count(_colours(strips), StripCharts.OTHER_COLOUR, tol=40) == 0


# --- AxisDial --------------------------------------------------------------------------------------
def _has_colour(pixels, colour: QtGui.QColor, tol=30) -> bool:
    ref = np.array([colour.red(), colour.green(), colour.blue()])
    return bool((np.abs(pixels.astype(int) - ref).sum(axis=2) < tol).any())


def test_axis_dial_renders_valid_invalid_and_truth(qtbot):
    dial = _make(qtbot, AxisDial)
    assert dial.sizeHint().width() == 220 and dial.sizeHint().height() == 160
    dial.resize(220, 160)
    dial.show(20.0, 150.0, True, 10.0)
    assert dial.text == "axis +20.0° / +150.0 °/s"
    pixels = _colours(dial)
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 10
    assert _has_colour(pixels, AxisDial.POSITIVE) and _has_colour(pixels, AxisDial.TRUTH)
    dial.show(-30.0, -80.0, True)
    pixels = _colours(dial)
    assert _has_colour(pixels, AxisDial.NEGATIVE) and not _has_colour(pixels, AxisDial.TRUTH)
    dial.show(-30.0, -80.0, False)
    pixels = _colours(dial)
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) > 5
    assert not _has_colour(pixels, AxisDial.NEGATIVE) and _has_colour(pixels, AxisDial.INVALID)
    dial.show(math.nan, math.nan, False)
    assert dial.text == "no estimate"
    assert _colours(dial).std() > 0
    dial.show(math.nan, math.nan, False, note="translation dominant")     # why, where the sensor says
    assert dial.text == "no estimate: translation dominant"


def test_axis_dial_shows_the_fused_label_and_each_cameras_axis(qtbot):
    dial = _make(qtbot, AxisDial, 220, 160)
    dial.show(20.0, 150.0, True)
    plain = _colours(dial)
    yellow, blue = (255, 210, 0), (110, 200, 255)
    assert _colour_count(plain, blue, tol=40) == 0
    n = dial.repaints_requested
    dial.show(20.0, 150.0, True, label="fused axis", camera_axes=[(-40.0, yellow), (60.0, blue)])
    assert dial.text == "fused axis +20.0° / +150.0 °/s" and dial.repaints_requested == n + 1
    dots = _colours(dial)
    assert _colour_count(dots, blue, tol=40) > 20 and _colour_count(dots, yellow, tol=40) > 20
    dial.show(20.0, 150.0, True, label="fused axis", camera_axes=[(-40.0, yellow), (math.nan, blue)])
    assert _colour_count(_colours(dial), blue, tol=40) == 0                # no axis from camera 1: no dot


def test_axis_dial_shows_the_other_estimate_as_a_violet_needle_and_line(qtbot):
    dial = _make(qtbot, AxisDial, 420, 160)
    dial.show(30.0, 60.0, True, label="gradient (sensor)  axis")
    assert dial.text == "gradient (sensor)  axis +30.0° / +60.0 °/s" and dial.other_text == ""
    assert not _has_colour(_colours(dial), AxisDial.OTHER, tol=40)
    n = dial.repaints_requested
    dial.show(30.0, 60.0, True, label="gradient (sensor)  axis",
              other=("paper (recomputed)", 27.2, 137.2, True, "ok"))
    assert dial.repaints_requested == n + 1
    assert dial.text == "gradient (sensor)  axis +30.0° / +60.0 °/s"
    assert dial.other_text == "paper (recomputed) +27.2° / +137.2 °/s"
    pixels = _colours(dial)
    violet = _colour_count(pixels, (190, 140, 255), tol=60)
    assert violet > 40 and _has_colour(pixels, AxisDial.POSITIVE)        # both needles, the text in violet
    # the other needle is where its axis is: violet pixels along the ray at 27 deg from the pivot,
    # beyond the main needle's tip (its rate, 137 of 300 deg/s, makes it the longer one)
    cx, cy, r = dial._cx, dial._cy, dial._r
    along = [(cx + k * r * math.sin(math.radians(27.2)), cy - k * r * math.cos(math.radians(27.2)))
             for k in np.linspace(0.5, 0.6, 6)]
    assert any(_colour_count(pixels[int(y) - 1:int(y) + 2, int(x) - 1:int(x) + 2], (190, 140, 255), tol=90) > 0
               for x, y in along)
    # no sums: the line says so, no needle
    dial.show(30.0, 137.2, True, label="paper (sensor)  axis",
              other=("gradient (recomputed)", math.nan, math.nan, False, "no sums"))
    assert dial.other_text == "gradient (recomputed): no sums"
    dial.show(30.0, 137.2, True, label="paper (sensor)  axis",
              other=("gradient (recomputed)", math.nan, math.nan, False, ""))
    assert dial.other_text == "gradient (recomputed): no estimate"
    n = dial.repaints_requested
    dial.show(30.0, 137.2, True, label="paper (sensor)  axis",
              other=("gradient (recomputed)", math.nan, math.nan, False, ""))
    assert dial.repaints_requested == n                                     # unchanged: no repaint


def test_axis_dial_requests_a_repaint_only_on_change(qtbot):
    dial = _make(qtbot, AxisDial)
    dial.show(12.3, 45.6, True)
    n = dial.repaints_requested
    dial.show(12.3, 45.6, True)
    dial.show(12.31, 45.61, True)                                          # below the display resolution
    assert dial.repaints_requested == n
    dial.show(12.3, 45.6, True, 0.0)
    dial.show(12.3, 45.6, False, 0.0)
    assert dial.repaints_requested == n + 2


# --- LinkPanel -------------------------------------------------------------------------------------
def _snap(name, age=0.01, loss=0.0, crc=0, malformed=0, connected=True, status=""):
    return SimpleNamespace(name=name, connected=connected, messages_per_s=350.0, bytes_per_s=40_000.0,
                           loss_percent=loss, last_seen_age_s=age, counters={"crc_errors": crc, "malformed": malformed},
                           status=status)


class _Clock:
    def __init__(self, t=100.0):
        self.t = t

    def __call__(self):
        return self.t


def _row_colours(panel: LinkPanel) -> list[str]:
    """The colour a user sees on each row, from the rendered pixels: the most common colour inside
    every cell of the row (the text covers a minority of a cell), and all cells must agree."""
    QtWidgets.QApplication.processEvents()
    pixels = _colours(panel.viewport())
    seen = []
    for r in range(panel.rowCount()):
        cells = set()
        for c in range(panel.columnCount()):
            rect = panel.visualItemRect(panel.item(r, c)).adjusted(1, 1, -1, -1)
            block = pixels[rect.top():rect.bottom() + 1, rect.left():rect.right() + 1].reshape(-1, 3)
            assert len(block) > 50, (r, c, rect)
            values, counts = np.unique(block, axis=0, return_counts=True)
            cells.add(colour_name(values[counts.argmax()]))
        assert len(cells) == 1, (r, cells)                                 # the whole row, one colour
        seen.append(cells.pop())
    return seen


def test_colour_name_classifies_plain_colours():
    assert colour_name((0, 200, 0)) == "green" and colour_name((255, 0, 0)) == "red"
    assert colour_name((255, 190, 0)) == "amber" and colour_name((255, 255, 255)) == "other"
    assert colour_name((0, 0, 255)) == "other" and colour_name((128, 128, 128)) == "other"


def test_every_link_panel_column_is_whole_in_the_default_window(qtbot, tmp_path):
    """At 1280x800 with two cameras' rows: no header or figure is cut ('loss %', 'CRC err' and
    'rebuilt' were), and no column hides beyond the panel's right edge."""
    from groundstation.monitor.window import MonitorWindow
    from groundstation.streams.hub import DataHub
    settings = QtCore.QSettings(str(tmp_path / "w.ini"), QtCore.QSettings.Format.IniFormat)
    window = MonitorWindow(DataHub(), None, settings, restore_layout=False)
    qtbot.addWidget(window)
    window.show()
    qtbot.waitExposed(window)
    qtbot.wait(100)                                         # the default layout's last step
    assert (window.width(), window.height()) == (1280, 800)
    panel = window.links
    counters = {"crc_errors": 0, "malformed": 0, "recovered_fragments": 1234, "data_bytes": 1,
                "fec_overhead_percent": 21.3}
    names = ("udp", "udp cam0", "udp cam1", "control", "serial", "serial cam0", "serial cam1", "can", "can cam0", "can cam1")
    window.links.show([SimpleNamespace(name=n, connected=True, messages_per_s=1.0, bytes_per_s=1.0, loss_percent=0.0,
                                       counters={}, last_seen_age_s=0.1, status="", lost=0) for n in names])
    qtbot.wait(100)                                         # the dock fits its columns again
    panel.show([SimpleNamespace(name=n, connected=False, messages_per_s=1350.0, bytes_per_s=123_400.0, loss_percent=12.34,
                                counters=dict(counters), last_seen_age_s=0.512, status="", lost=0) for n in names])
    qtbot.wait(50)
    header = panel.horizontalHeader()
    fm = QtGui.QFontMetrics(header.font())
    right = 0
    for c in range(panel.columnCount()):
        width = header.sectionSize(c)
        for line in panel.HEADERS[c].split("\n"):
            assert fm.horizontalAdvance(line) < width, (panel.HEADERS[c], width)
        for r in range(panel.rowCount()):
            text = panel.item(r, c).text()
            drawn_in = QtGui.QFontMetrics(panel.item(r, c).font())        # the font the cell is painted in
            assert drawn_in.horizontalAdvance(text) + 12 < width, (text, width)   # with its margins
        right = header.sectionViewportPosition(c) + width
    assert right <= panel.viewport().width()


def test_link_panel_colours_rows_by_health(qtbot):
    panel = _make(qtbot, LinkPanel, 640, 160, warn_hold_s=0.0)
    assert panel.row_state("serial") == "bad"                               # before the first update
    panel.show([_snap("serial", status="open /dev/ttyACM0"), _snap("udp", age=2.5), _snap("can", loss=3.0),
                _snap("never", age=math.inf)])
    assert panel.rowCount() == 4
    assert [panel.row_state(n) for n in ("serial", "udp", "can", "never")] == ["ok", "bad", "bad", "bad"]
    assert _row_colours(panel) == ["green", "red", "red", "red"]            # fine, stale, lossy, never seen
    assert panel.item(0, 0).toolTip() == "open /dev/ttyACM0"
    assert panel.item(0, 3).text() == "40.0" and panel.item(3, panel.COLUMNS.index("age")).text() == "never"
    assert panel.item(1, panel.COLUMNS.index("age")).text() == "2.5 s" and panel.item(2, 4).text() == "3.00"
    panel.show([_snap("serial", crc=2), _snap("udp"), _snap("can"), _snap("never", age=0.2)])
    assert panel.row_state("serial") == "warn"                              # errors grew
    assert _row_colours(panel) == ["amber", "green", "green", "green"]      # ... and the others recovered
    panel.show([_snap("serial", crc=2), _snap("udp"), _snap("can"), _snap("never", connected=False)])
    assert _row_colours(panel) == ["green", "green", "green", "red"]        # no growth, hold 0; disconnected
    assert panel.row_state("serial") == "ok" and panel.row_state("never") == "bad"
    panel.show([_snap("serial", malformed=1, crc=2)])                      # the set of links changed
    assert panel.rowCount() == 1 and panel.row_state("serial") == "warn"
    assert _row_colours(panel) == ["amber"]                                # malformed counts as an error too
    assert panel.row_state("udp") == "bad"                                  # no longer shown: never seen
    panel.show([_snap("serial", malformed=2, loss=5.0)])                   # errors grew, but lossy: red wins
    assert _row_colours(panel) == ["red"]


def test_link_panel_shows_the_error_correction_and_turns_amber_while_it_repairs(qtbot):
    panel = _make(qtbot, LinkPanel, 700, 120, warn_hold_s=0.0)
    rebuilt, overhead = panel.COLUMNS.index("rebuilt"), panel.COLUMNS.index("FEC %")

    def udp(recovered, lost=0.0):
        s = _snap("udp", loss=lost)
        s.lost = 0
        s.counters.update(recovered_fragments=recovered, fec_overhead_percent=21.4, data_bytes=10_000,
                          frames_recovered=recovered, frames_partial=0)
        return s

    panel.show([_snap("serial"), udp(0)])
    assert panel.item(1, rebuilt).text() == "0" and panel.item(1, overhead).text() == "21"
    assert panel.item(0, rebuilt).text() == "—" and panel.item(0, overhead).text() == "—"   # serial has none
    panel.show([_snap("serial"), udp(4)])
    assert panel.row_state("udp") == "warn" and panel.item(1, rebuilt).text() == "4"       # repairing
    assert "4 fragments rebuilt" in panel.item(1, 0).toolTip()
    panel.show([_snap("serial"), udp(4)])
    assert panel.row_state("udp") == "ok"                                                  # repaired, quiet
    panel.show([_snap("serial"), udp(9, lost=3.0)])
    assert panel.row_state("udp") == "bad"                                                 # frames lost after FEC
    assert panel.horizontalHeaderItem(rebuilt).toolTip().startswith("UDP v2")


def test_link_panel_boundaries_match_the_readme(qtbot):
    # docs/monitor.md: "red when the link is stale (> 1 s) or lossy (> 1 %)": exactly 1 s and exactly 1 %
    # are still green, anything above is red
    panel = _make(qtbot, LinkPanel, 640, 200)
    panel.show([_snap("loss 1.000", loss=1.0), _snap("loss 1.001", loss=1.001),
                _snap("age 1.000", age=1.0), _snap("age 1.001", age=1.001), _snap("age 0.999", age=0.999)])
    assert _row_colours(panel) == ["green", "red", "green", "red", "green"]
    assert [panel.row_state(s) for s in ("loss 1.000", "loss 1.001", "age 1.000", "age 1.001")] == \
        ["ok", "bad", "ok", "bad"]
    assert panel.item(0, 4).text() == "1.00" and panel.item(2, panel.COLUMNS.index("age")).text() == "1.0 s"
    assert panel.item(4, panel.COLUMNS.index("age")).text() == "999 ms"


def test_link_panel_amber_is_held_2_s_by_default_then_expires(qtbot):
    # docs/monitor.md: "amber when errors grew in the last 2 s"
    clock = _Clock(100.0)
    panel = _make(qtbot, LinkPanel, 640, 120, clock=clock)
    assert panel.warn_hold_s == 2.0                                         # the default
    panel.show([_snap("serial", crc=0), _snap("can")])
    assert _row_colours(panel) == ["green", "green"]
    clock.t = 100.5
    panel.show([_snap("serial", crc=3), _snap("can")])                     # CRC errors grew at t = 100.5
    assert _row_colours(panel) == ["amber", "green"]
    for t in (101.0, 102.0, 102.49):                                       # no further growth: still amber
        clock.t = t
        panel.show([_snap("serial", crc=3), _snap("can")])
        assert _row_colours(panel) == ["amber", "green"], t
    clock.t = 102.5                                                        # 2 s after the growth: over
    panel.show([_snap("serial", crc=3), _snap("can")])
    assert _row_colours(panel) == ["green", "green"] and panel.row_state("serial") == "ok"
    clock.t = 110.0
    panel.show([_snap("serial", crc=3, malformed=1), _snap("can")])        # grows again: amber again
    assert _row_colours(panel) == ["amber", "green"]
    clock.t = 111.9
    panel.show([_snap("serial", crc=3, malformed=1), _snap("can")])
    assert panel.row_state("serial") == "warn"
    clock.t = 112.1
    panel.show([_snap("serial", crc=3, malformed=1), _snap("can")])
    assert _row_colours(panel) == ["green", "green"]


def test_link_panel_shows_unknown_values_as_dashes(qtbot):
    from groundstation.monitor.camera_links import seq_loss
    panel = _make(qtbot, LinkPanel, 700, 160)
    camera_row = SimpleNamespace(name="serial cam1", connected=True, messages_per_s=350.0, bytes_per_s=math.nan,
                                 loss_percent=math.nan, last_seen_age_s=0.01,
                                 counters={"crc_errors": None, "malformed": None}, status="camera 1")
    panel.show([_snap("serial"), camera_row])
    row = [panel.item(1, c).text() for c in range(panel.columnCount())]
    assert row == ["serial cam1", "open", "350", "—", "—", "—", "—", "—", "—", "10 ms"]
    assert panel.row_state("serial cam1") == "ok" and _row_colours(panel) == ["green", "green"]
    assert panel.item(0, 3).text() == "40.0" and panel.item(0, 5).text() == "0"     # a link's row as before
    # the per-camera loss from sequence numbers: gaps, a late record, a restart, the u32 wrap
    assert seq_loss(np.array([], np.uint32)) == 0 and seq_loss(np.arange(5, dtype=np.uint32)) == 0
    assert seq_loss(np.array([1, 2, 5, 6, 9], np.uint32)) == 4
    assert seq_loss(np.array([1, 2, 4, 3, 5], np.uint32)) == 0                # reordered: nothing lost
    assert seq_loss(np.array([100, 101, 0, 1, 3], np.uint32)) == 1            # the sender restarted
    assert seq_loss(np.array([2**32 - 2, 2**32 - 1, 0, 2], np.uint32)) == 1   # across the wrap


def test_camera_link_rows_give_each_cameras_share_of_its_link(qtbot):
    from groundstation import topics
    from groundstation.monitor.camera_links import CameraLinkRows
    from groundstation.streams.hub import DataHub
    from transports.codecs import CellsFromCan, CellsRecord
    now = [100.0]
    hub = DataHub(clock=lambda: now[0])
    rows = CameraLinkRows()
    zeros13, zeros10 = (0.0,) * 13, (0.0,) * 10
    # 2 s at 350 records/s from each camera (camera 0 loses seq 100..104), 30 frames/s from each,
    # CAN sets from camera 0 only; then camera 1 goes quiet for 1.5 s while camera 0 goes on
    for i in range(1225):
        now[0] = 100.0 + i / 350.0
        for camera in (0, 1):
            if camera == 1 and i >= 700:
                continue
            if not (camera == 0 and 100 <= i < 105):
                hub.publish(topics.SERIAL_CELLS, CellsRecord(i, 0, camera, 1, zeros13, zeros10, 0.0, 0.0))
            if i % 12 == 0:
                hub.publish(topics.camera_topic(camera, "image"), object())
        if i % 12 == 0:
            hub.publish(topics.can_cells_topic(0), CellsFromCan(0, i // 12, zeros13, now[0]))
        rows.watch(hub, (0, 1))
    links = [_snap(n) for n in ("udp", "serial", "can", "control")]
    out = {r.name: r for r in rows.rows(hub, (0, 1), links)}
    assert list(out) == ["udp", "udp cam0", "udp cam1", "serial", "serial cam0", "serial cam1", "can", "can cam0",
                         "can cam1", "control"]
    assert out["serial cam0"].messages_per_s == pytest.approx(350, abs=2)
    assert out["serial cam0"].loss_percent == pytest.approx(100 * 5 / 1225, rel=1e-6)     # 5 of 1,225 seq
    assert out["serial cam1"].messages_per_s == 0 and out["serial cam1"].loss_percent == 0.0
    assert out["serial cam1"].last_seen_age_s == pytest.approx(1.5, abs=0.01)
    assert out["udp cam0"].messages_per_s == pytest.approx(29, abs=2) and math.isnan(out["udp cam0"].loss_percent)
    assert out["udp cam1"].messages_per_s == 0 and out["udp cam1"].last_seen_age_s > 1.4
    assert out["can cam0"].messages_per_s == pytest.approx(29, abs=2) and out["can cam0"].last_seen_age_s < 0.05
    assert out["can cam1"].last_seen_age_s == math.inf                      # never a set from camera 1
    assert math.isnan(out["can cam0"].loss_percent)                        # no CAN link, no tracker: unknown
    # what the panel makes of them: camera 0's serial share lossy (0.41 % is not: green), camera 1's stale
    panel = _make(qtbot, LinkPanel, 700, 300)
    panel.show(list(out.values()))
    assert panel.row_state("serial cam0") == "ok" and panel.row_state("serial cam1") == "bad"
    assert panel.row_state("udp cam1") == "bad" and panel.row_state("can cam1") == "bad"


def test_link_panel_holds_the_warning_for_a_while(qtbot):
    panel = _make(qtbot, LinkPanel, warn_hold_s=60.0)
    panel.show([_snap("serial")])
    panel.show([_snap("serial", crc=1)])
    panel.show([_snap("serial", crc=1)])
    assert panel.row_state("serial") == "warn"


def test_the_control_link_is_stale_after_its_own_period_not_after_a_second(qtbot):
    """The control link answers once a second: an age of 1.0-2.4 s is on time (it flashed red at
    every 1.0 s before); 2.5 periods without an answer is stale. Other links keep the 1 s rule."""
    panel = _make(qtbot, LinkPanel, 640, 160)
    panel.show([_snap("control", age=1.0), _snap("serial", age=1.2)])
    assert [panel.row_state(n) for n in ("control", "serial")] == ["ok", "bad"]
    panel.show([_snap("control", age=2.4), _snap("serial", age=0.1)])
    assert [panel.row_state(n) for n in ("control", "serial")] == ["ok", "ok"]
    panel.show([_snap("control", age=2.6), _snap("serial", age=0.1)])
    assert panel.row_state("control") == "bad" and panel.stale_after("control") == pytest.approx(2.5)


def test_the_vs_tick_labels_do_not_run_together(qtbot):
    profile = _make(qtbot, ProfilePlot, 420, 240)
    ticks = profile.plot.getAxis("bottom")._tickLevels[0]
    assert [label for _, label in ticks] == ["VS1", "2", "3", "4", "5", "6", "7", "8", "9", "10"]


def test_the_legend_says_truth_only_while_there_is_one(qtbot):
    strips = _make(qtbot, StripCharts, 700, 300)
    t = np.linspace(-9.9, 0.0, 100)
    strips.show(t, np.zeros(100), np.zeros(100))
    def labels(plot):
        return [label.text for _, label in plot.legend.items]
    for plot in (strips.axis_plot, strips.rate_plot):               # the rate chart names its truth too
        assert "truth" not in labels(plot)
    strips.show(t, np.zeros(100), np.zeros(100), t, np.ones(100), np.ones(100))
    strips.show(t, np.zeros(100), np.zeros(100), t, np.ones(100), np.ones(100))
    for plot in (strips.axis_plot, strips.rate_plot):
        assert labels(plot).count("truth") == 1
    strips.show(t, np.zeros(100), np.zeros(100))
    for plot in (strips.axis_plot, strips.rate_plot):
        assert "truth" not in labels(plot)


def test_the_rate_chart_draws_its_truth_dashed_over_the_estimate(qtbot):
    strips = _make(qtbot, StripCharts, 700, 300)
    t = np.linspace(-9.9, 0.0, 500)
    strips.rate_range = 300.0
    strips.show(t, np.zeros(500), np.full(500, 120.0), t, np.zeros(500), np.full(500, 120.0))
    qtbot.wait(50)
    top, bottom = strips.rate_plot.getViewBox().sceneBoundingRect().top(), strips.rate_plot.getViewBox().sceneBoundingRect().bottom()
    pixels = _colours(strips)[int(top):int(bottom)]
    # where the truth and the estimate coincide the truth's pink dashes show over the cyan
    assert _colour_count(pixels, StripCharts.TRUTH_COLOUR) > 50
    assert _colour_count(pixels, StripCharts.RATE_COLOUR) > 50


def test_no_legend_lies_over_its_charts_curves(qtbot):
    strips = _make(qtbot, StripCharts, 620, 260)
    t = np.linspace(-9.9, 0.0, 500)
    strips.other_name = "paper (recomputed)"
    strips.estimate_name = "fused gradient (sensor)"
    strips.show(t, np.zeros(500), np.full(500, 120.0), t, np.zeros(500), np.full(500, 120.0),
                other=(t, np.zeros(500), np.full(500, 120.0)), gyro=(t, np.zeros(500), np.full(500, 120.0)))
    qtbot.wait(50)
    for plot in (strips.axis_plot, strips.rate_plot):
        view = plot.getViewBox().sceneBoundingRect()
        legend = plot.legend.sceneBoundingRect()
        assert len(plot.legend.items) == 4                            # estimate, other, gyro, truth
        assert not legend.intersects(view), (plot, legend, view)
        assert legend.width() <= strips.width() and legend.height() <= 2 * StripCharts.LEGEND_HEIGHT_PX
