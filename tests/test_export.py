"""Export of recordings to CSV, HDF5, npz and MP4: what the recorder was given comes back out, a
cut-short recording still exports what it holds, the MP4 shows the time, axis and rate legibly,
the `groundstation export` command works, and bad inputs get one clear sentence.

The recordings are written by the real `groundstation.recording.recorder.Recorder`, offered message objects
with known values at known receive times under their hub topics, so an encode/decode pair that
agreed on a mistake (NaN, swapped fields, times) would show. Two-camera recordings export both
cameras (and the fused estimates); a first-release recording's export is tested in
tests/test_recording.py with the other commands on that file. Only `write_undecodable` builds a
file by hand: the recorder cannot write messages that do not decode, and export must skip those."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import shutil
import time

import cv2
import h5py
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from groundstation.recording import recorder as recorder_module
from groundstation import topics
from groundstation.cli import main as cli_main
from groundstation.annotations import LENGTH_BIN_COLOURS, LENGTH_BIN_EDGES
from groundstation.recording.export import (CAMERA_CSV_COLUMNS, ESTIMATE_CSV_COLUMNS, FORMATS, SERIAL_CSV_COLUMNS,
                                           _flow_field, export, text_progress)
from groundstation.recording.video import (BAND_PX, TEXT_SCALE, TRUTH_MAX_SEQ_GAP, _arrow_lines, _fit_text,
                                          _nearest_truth, camera_text, fused_text)
from groundstation.streams.hub import DataHub
from groundstation.recording.mcap_io import scan
from groundstation.recording.recorder import Recorder
from groundstation.topics.messages import TruthSample
from sensor_core.flowfield import DEFAULT_BLOCK_PX, block_mean_field
from sensor_core.geometry import CELL_NAMES
from transports import icd
from transports.codecs import Cells, CellsRecord, EstimateRecord, Flow, Frame, ImageJpeg, ImageRaw, Meta, StatusRecord

T_RX0 = 4096.0                  # receive times, s (monotonic); all steps below are powers of two, so
CELL_DT = 1 / 256               # t_rx * 1e9 is exact and log_time = t_rx in ns + one offset, to the ns
FRAME_DT = 1 / 16
FRAME_US = 62_500               # 16 frames/s of sensor time
FLOW_SCALE = 1 / 16             # flow values are multiples of it: exact through the i16 wire format
N_CELLS, N_RAW, N_TRUTH = 200, 10, 3
SIZE, STRIDE = 240, 8
SESSION = {"scene": "A", "operator": "test", "note": "ünïcode"}
LINK_STATS_JSON = '{"links":{},"recorder_dropped":0}'      # a hub without links
IMAGE, FLOW, CAMERA_CELLS = (topics.camera_topic(0, part) for part in ("image", "flow", "cells"))


def _serial_record(i: int) -> CellsRecord:
    dendrites = tuple(k + i / 128 for k in range(icd.N_DENDRITES))
    axon = tuple(-k - i / 64 for k in range(icd.N_AXON))
    axis = math.nan if i % 7 == 3 else -45 + i * 0.25
    rate = math.nan if i % 11 == 5 else 60.5 - i * 0.125
    return CellsRecord(1000 + i, 2857 * i, i % 2, 0b11 if i % 7 != 3 else 0, dendrites, axon, axis, rate)


def _camera_cells(k: int) -> Cells:
    return Cells(tuple(0.5 * k + j for j in range(icd.N_DENDRITES)), tuple(-0.25 * k - j for j in range(icd.N_AXON)),
                 math.nan if k == 2 else 10.0 + k, 30.0 - k)


def _flow(rng, stride: int) -> Flow:
    raw = rng.integers(-800, 800, (2, SIZE // stride, SIZE // stride))
    return Flow(stride, FLOW_SCALE, SIZE // stride, SIZE // stride, (raw * FLOW_SCALE).astype(np.float32))


def record_session(path, *, n_cells=N_CELLS, n_raw=N_RAW, jpeg=True, n_truth=N_TRUTH, stride_of=lambda k: STRIDE,
                   chunk_size=None, link_stats=False):
    """A recording made by the real Recorder: camera 0's frames (raw image, flow, camera cells) among
    serial cells every 1/256 s, one JPEG frame (cells, no flow), truth and a status record, offered
    in receive-time order under their hub topics as the hub hands them to its sinks.
    Returns what was offered, as an export should give it back, with the log_time of each."""
    rng = np.random.default_rng(1)
    offers = []                                   # (t_rx, message)
    expected = {"serial": [], "serial_log": [], "frames": [], "truth": [], "status": []}
    for i in range(n_cells):
        offers.append((T_RX0 + i * CELL_DT, _serial_record(i)))
    for k in range(n_raw + (1 if jpeg else 0)):
        t_us = 10_000 + k * FRAME_US
        meta = Meta(500 + k, t_us, 1.0, 2000.0, SIZE, SIZE, 0)
        if k < n_raw:
            pixels = rng.integers(0, 256, (SIZE, SIZE), dtype=np.uint8)
            flow = _flow(rng, stride_of(k))
            frame = Frame(k, meta, ImageRaw(SIZE, SIZE, pixels), flow, _camera_cells(k))
        else:
            yy, xx = np.mgrid[0:SIZE, 0:SIZE]
            ok, buf = cv2.imencode(".jpg", ((xx + yy) % 256).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 80])
            assert ok
            frame = Frame(k, meta, ImageJpeg(buf.tobytes()), None, _camera_cells(k))
            pixels, flow = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE), None
        t_rx = T_RX0 + k * FRAME_DT + 1 / 512
        offers.append((t_rx, frame))
        expected["frames"].append({"t_rx": t_rx, "pub": t_us * 1000, "t_us": t_us, "pixels": pixels,
                                   "flow": flow, "cells": frame.cells, "jpeg": k >= n_raw})
    for j in range(n_truth):
        offers.append((T_RX0 + j * 0.5 + 1 / 1024, TruthSample(1000 + j, 20.0 + j, 60.0)))
    status = StatusRecord(7, 1_000_000, 1.5, 2000, 128, 3, 1)
    offers.append((T_RX0 + 1 / 2048, status))
    offers.sort(key=lambda o: o[0])

    with contextlib.ExitStack() as stack:
        if chunk_size is not None:              # the recorder's chunks are closed by size, not only by its flush
            stack.enter_context(pytest.MonkeyPatch.context()).setattr(recorder_module, "CHUNK_SIZE", chunk_size)
        wall0, mono0 = time.time_ns(), time.monotonic_ns()
        recorder = Recorder(path, DataHub() if link_stats else None, session=SESSION)
        wall1, mono1 = time.time_ns(), time.monotonic_ns()
    for t_rx, message in offers:
        recorder.offer(topics.topic_of(message), message, t_rx)
    n = sum(len(topics.to_record(m)) for _, m in offers)
    if link_stats:                              # the 1 Hz /link/stats message, once
        deadline = time.monotonic() + 30
        while recorder.written <= n and time.monotonic() < deadline:
            time.sleep(0.01)
    assert recorder.stop() is None and recorder.dropped == 0
    assert recorder.written >= n

    with open(path, "rb") as fh:                # the offset of log_time from t_rx, bracketed by the clocks
        first = next(m for _, _, m in make_reader(fh).iter_messages(log_time_order=False))
    offset = first.log_time - int(offers[0][0] * 1e9)
    assert wall0 - mono1 <= offset <= wall1 - mono0

    def log(t_rx):
        return int(t_rx * 1e9) + offset

    for t_rx, message in offers:
        if isinstance(message, CellsRecord):
            expected["serial"].append(message)
            expected["serial_log"].append(log(t_rx))
        elif isinstance(message, TruthSample):
            expected["truth"].append((log(t_rx), message))
    for f in expected["frames"]:
        f["log"] = log(f["t_rx"])
    expected["status"] = [(log(T_RX0 + 1 / 2048), status)]
    return expected


def write_undecodable(path):
    """What the real recorder cannot write: a serial record and a flow that do not decode, between
    good ones (made with the recorder's encoders; the layout is the recorder's)."""
    with open(path, "wb") as fh:
        w = Writer(fh, compression=CompressionType.ZSTD)
        w.start(profile="", library="test_export")
        sid = w.register_schema("vs.SerialCells", "jsonschema", json.dumps(topics.SCHEMAS["vs.SerialCells"]).encode())
        cells_ch = w.register_channel(topics.SERIAL_CELLS, "json", sid)
        flow_ch = w.register_channel(FLOW, topics.FLOW_ENCODING, 0, {"layout": topics.FLOW_LAYOUT})
        good_flow = topics.encode_flow(Flow(4, 0.5, 2, 2, np.ones((2, 2, 2), np.float32)))
        for k, data in enumerate([topics.encode_serial_cells(_serial_record(0)), b'{"seq": 1, "t_us": ',
                                  topics.encode_serial_cells(_serial_record(2))]):
            w.add_message(cells_ch, log_time=k, data=data, publish_time=k, sequence=k)
        for k, data in enumerate([good_flow, b"\x04\x00\x00\x00"]):
            w.add_message(flow_ch, log_time=k, data=data, publish_time=k, sequence=k)
        w.finish()


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "session.mcap"
    return path, record_session(path, link_stats=True)


def _float_or_nan(text: str) -> float:
    return math.nan if text == "" else float(text)


def _same(a, b) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


# --- CSV --------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_csv_has_one_row_per_serial_cells_message_with_the_values_offered(recording, tmp_path):
    path, expected = recording
    out = export(path, "csv", tmp_path / "cells.csv")
    assert out == tmp_path / "cells.csv"
    header, rows = _read_csv(out)
    assert header == list(SERIAL_CSV_COLUMNS)
    assert header[10:23] == [f"{n} [cell unit]" for n in CELL_NAMES]
    assert header[23:33] == [f"axon_VS{k} [cell unit]" for k in range(1, 11)]
    assert len(rows) == N_CELLS
    for row, r, log in zip(rows, expected["serial"], expected["serial_log"]):
        assert row[0] == f"{log // 10**9}.{log % 10**9:09d}"                       # receive time, wall clock
        assert row[1] == f"{r.t_us // 10**6}.{r.t_us % 10**6:06d}000"              # sensor time
        # the wire's t_us, the same time unwrapped (no wrap here) and the sensor's first boot
        assert [int(v) for v in row[2:8]] == [r.seq, r.t_us, r.t_us, 0, r.camera, r.flags]
        assert (row[8] == "") == math.isnan(r.axis_deg) and (row[9] == "") == math.isnan(r.rate_dps)
        assert _same(_float_or_nan(row[8]), r.axis_deg) and _same(_float_or_nan(row[9]), r.rate_dps)
        assert [float(v) for v in row[10:23]] == list(r.dendrites)
        assert [float(v) for v in row[23:33]] == list(r.axon)
    assert sum(row[8] == "" for row in rows) == sum(math.isnan(r.axis_deg) for r in expected["serial"]) > 0
    assert sum(row[9] == "" for row in rows) == sum(math.isnan(r.rate_dps) for r in expected["serial"]) > 0


def test_csv_writes_camera_cells_beside_the_main_file(recording, tmp_path):
    path, expected = recording
    copy = tmp_path / "rec.mcap"
    shutil.copy(path, copy)
    out = export(copy, "csv")                              # default name: the input's, with .csv
    assert out == tmp_path / "rec.csv" and out.is_file()
    assert sorted(p.name for p in tmp_path.glob("rec.*.csv")) == ["rec.camera0.csv"]    # no estimates, one camera
    header, rows = _read_csv(tmp_path / "rec.camera0.csv")
    assert header == list(CAMERA_CSV_COLUMNS)
    assert len(rows) == len(expected["frames"])
    for k, (row, f) in enumerate(zip(rows, expected["frames"])):
        c = f["cells"]
        assert row[0] == f"{f['log'] // 10**9}.{f['log'] % 10**9:09d}"
        assert [int(v) for v in row[2:5]] == [k, 500 + k, f["t_us"]]
        assert _same(_float_or_nan(row[5]), c.axis_deg) and _same(_float_or_nan(row[6]), c.rate_dps)
        assert [float(v) for v in row[7:20]] == list(c.dendrites) and [float(v) for v in row[20:]] == list(c.axon)
    assert rows[2][5] == "" and rows[2][6] == "28.0"                       # frame 2 has no axis estimate
    assert not list(tmp_path.glob(".*partial*"))


# --- npz and HDF5 -------------------------------------------------------------------------------

def _check_arrays(get, expected):
    """`get(topic, name)` reads one exported array; compare everything against what was offered."""
    serial = expected["serial"]
    n = len(serial)
    assert get(topics.SERIAL_CELLS, "axis_deg").dtype == np.float64
    assert get(topics.SERIAL_CELLS, "log_time").dtype == np.int64
    assert get(topics.SERIAL_CELLS, "dendrites").shape == (n, 13) and get(topics.SERIAL_CELLS, "axon").shape == (n, 10)
    assert get(topics.SERIAL_CELLS, "log_time").tolist() == expected["serial_log"]
    assert get(topics.SERIAL_CELLS, "publish_time").tolist() == [r.t_us * 1000 for r in serial]
    for name in ("seq", "t_us", "camera", "flags"):
        assert get(topics.SERIAL_CELLS, name).tolist() == [getattr(r, name) for r in serial], name
    np.testing.assert_array_equal(get(topics.SERIAL_CELLS, "axis_deg"), [r.axis_deg for r in serial])
    np.testing.assert_array_equal(get(topics.SERIAL_CELLS, "rate_dps"), [r.rate_dps for r in serial])
    np.testing.assert_array_equal(get(topics.SERIAL_CELLS, "dendrites"), [r.dendrites for r in serial])
    np.testing.assert_array_equal(get(topics.SERIAL_CELLS, "axon"), [r.axon for r in serial])

    frames = expected["frames"]
    pixels = get(IMAGE, "pixels")
    assert pixels.dtype == np.uint8 and pixels.shape == (len(frames), SIZE, SIZE)
    for exported, f in zip(pixels, frames):
        np.testing.assert_array_equal(exported, f["pixels"])
    assert get(IMAGE, "jpeg").tolist() == [f["jpeg"] for f in frames]
    assert get(IMAGE, "publish_time").tolist() == [f["pub"] for f in frames]
    assert get(IMAGE, "log_time").tolist() == [f["log"] for f in frames]
    assert get(IMAGE, "width").tolist() == [SIZE] * len(frames)

    flows = [f for f in frames if f["flow"] is not None]
    values = get(FLOW, "values")
    assert values.dtype == np.float32 and values.shape == (len(flows), 2, SIZE // STRIDE, SIZE // STRIDE)
    np.testing.assert_array_equal(values, np.stack([f["flow"].values for f in flows]))
    assert get(FLOW, "stride").tolist() == [STRIDE] * len(flows)
    assert get(FLOW, "scale").tolist() == [FLOW_SCALE] * len(flows)
    assert get(FLOW, "publish_time").tolist() == [f["pub"] for f in flows]
    assert get(FLOW, "log_time").tolist() == [f["log"] for f in flows]

    cells = [f["cells"] for f in frames]
    np.testing.assert_array_equal(get(CAMERA_CELLS, "axis_deg"), [c.axis_deg for c in cells])
    np.testing.assert_array_equal(get(CAMERA_CELLS, "rate_dps"), [c.rate_dps for c in cells])
    np.testing.assert_array_equal(get(CAMERA_CELLS, "dendrites"), [c.dendrites for c in cells])
    np.testing.assert_array_equal(get(CAMERA_CELLS, "axon"), [c.axon for c in cells])
    assert get(CAMERA_CELLS, "frame_id").tolist() == list(range(len(frames)))
    assert get(CAMERA_CELLS, "seq").tolist() == [500 + k for k in range(len(frames))]
    assert get(CAMERA_CELLS, "t_us").tolist() == [f["t_us"] for f in frames]

    truth = expected["truth"]
    assert get(topics.SIM_TRUTH, "log_time").tolist() == [log for log, _ in truth]
    assert get(topics.SIM_TRUTH, "publish_time").tolist() == [0] * len(truth)
    assert get(topics.SIM_TRUTH, "seq").tolist() == [t.seq for _, t in truth]
    assert get(topics.SIM_TRUTH, "axis_deg").tolist() == [t.axis_deg for _, t in truth]
    assert get(topics.SIM_TRUTH, "rate_dps").tolist() == [t.rate_dps for _, t in truth]

    (status_log, status), = expected["status"]
    assert get(topics.SERIAL_STATUS, "log_time").tolist() == [status_log]
    assert get(topics.SERIAL_STATUS, "publish_time").tolist() == [status.t_us * 1000]
    for name in ("seq", "t_us", "camera", "gain", "exposure_us", "mean_pixel", "can_errors", "uptime_s"):
        assert get(topics.SERIAL_STATUS, name).tolist() == [getattr(status, name)], name


def _check_session_metadata(metadata: dict):
    assert set(metadata) == {"session"}
    assert set(metadata["session"]) == {"start_time_utc", "host", "python", "settings", "versions"}
    assert json.loads(metadata["session"]["settings"]) == SESSION


def test_npz_holds_every_topic_as_flat_arrays(recording, tmp_path):
    path, expected = recording
    out = export(path, "npz", tmp_path / "x.npz")
    with np.load(out) as z:                                # no pickles: loads with allow_pickle=False
        data = {k: z[k] for k in z.files}
    _check_arrays(lambda topic, name: data[f"{topic.strip('/').replace('/', '_')}_{name}"], expected)
    _check_session_metadata(json.loads(str(data["metadata"])))
    units = json.loads(str(data["units"]))
    assert units["serial_cells_axis_deg"] == "deg" and units["serial_cells_log_time"] == "ns"
    assert units["serial_cells_rate_dps"] == "deg/s"
    assert data["cell_names"].tolist() == list(CELL_NAMES)
    # other JSON topics: their text, as UTF-8 bytes one after the other and their offsets
    assert data["link_stats_json_utf8"].tobytes().decode() == LINK_STATS_JSON
    assert data["link_stats_json_offsets"].tolist() == [0, len(LINK_STATS_JSON)]
    assert json.loads(str(data["info"])) == {"source": str(path), "complete": True, "stopped_by": "",
                                             "skipped_messages": 0}


def test_hdf5_has_a_group_per_topic_with_units_and_the_session_metadata(recording, tmp_path):
    path, expected = recording
    out = export(path, "hdf5", tmp_path / "x.h5")
    with h5py.File(out, "r") as f:
        _check_arrays(lambda topic, name: f[f"{topic}/{name}"][()], expected)
        assert f["/serial/cells/axis_deg"].attrs["units"] == "deg"
        assert f["/serial/cells/rate_dps"].attrs["units"] == "deg/s"
        assert f["/camera/0/image/publish_time"].attrs["units"] == "ns"
        assert f["/camera/0/image"].attrs["camera"] == 0 and f["/camera/0/image"].attrs["topic"] == IMAGE
        assert f["/serial/cells"].attrs["messages"] == N_CELLS
        assert list(f["/serial/cells/dendrites"].attrs["columns"]) == list(CELL_NAMES)
        _check_session_metadata(json.loads(f.attrs["metadata"]))
        assert bool(f.attrs["complete"]) is True
        assert {s.decode() for s in f["/link/stats/json"][()]} == {LINK_STATS_JSON}
    default = path.with_suffix(".h5")
    assert not default.exists()                       # the explicit out was used


def test_a_change_of_flow_stride_pads_the_coarser_flows(tmp_path):
    path = tmp_path / "stride.mcap"
    expected = record_session(path, n_cells=30, n_raw=4, jpeg=False, stride_of=lambda k: 8 if k < 2 else 4)
    with np.load(export(path, "npz")) as z:
        values, h, w = z["camera_0_flow_values"], z["camera_0_flow_h"], z["camera_0_flow_w"]
        assert values.shape == (4, 2, 60, 60)
        assert z["camera_0_flow_stride"].tolist() == [8, 8, 4, 4] and h.tolist() == [30, 30, 60, 60]
        for k, f in enumerate(expected["frames"]):
            np.testing.assert_array_equal(values[k, :, :h[k], :w[k]], f["flow"].values)
        assert np.isnan(values[0, :, 30:, :]).all() and np.isnan(values[0, :, :, 30:]).all()
        assert len(z["serial_cells_seq"]) == 30
        assert json.loads(str(z["info"]))["skipped_messages"] == 0
    _, rows = _read_csv(export(path, "csv"))
    assert len(rows) == 30
    cap = cv2.VideoCapture(str(export(path, "mp4")))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 4
    cap.release()


def test_messages_that_do_not_decode_are_skipped_and_counted(tmp_path):
    path = tmp_path / "bad.mcap"
    write_undecodable(path)
    with np.load(export(path, "npz")) as z:
        assert z["serial_cells_seq"].tolist() == [1000, 1002]
        assert z["camera_0_flow_values"].shape == (1, 2, 2, 2)
        assert json.loads(str(z["info"]))["skipped_messages"] == 2
    _, rows = _read_csv(export(path, "csv"))
    assert [int(r[2]) for r in rows] == [1000, 1002]


# --- MP4 ----------------------------------------------------------------------------------------

def _read_video(path):
    cap = cv2.VideoCapture(str(path))
    try:
        assert cap.isOpened()
        info = {"width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
                "fps": cap.get(cv2.CAP_PROP_FPS), "count": int(cap.get(cv2.CAP_PROP_FRAME_COUNT))}
        frames = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(frame)
    finally:
        cap.release()
    return info, frames


def test_mp4_has_one_upscaled_frame_per_camera_image(recording, tmp_path):
    path, expected = recording
    info, frames = _read_video(export(path, "mp4", tmp_path / "x.mp4"))
    assert info["width"] == 720 and info["height"] == 720
    assert info["fps"] == pytest.approx(1e6 / FRAME_US, rel=0.01)          # the sensor's frame rate
    assert info["count"] == len(frames) == len(expected["frames"])
    # the image is there (3x nearest upscale, lossy codec), and arrows colour the frames with flow
    first = cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY)[60:, :].astype(float)
    source = np.kron(expected["frames"][0]["pixels"], np.ones((3, 3)))[60:, :]
    assert np.corrcoef(first.ravel(), source.ravel())[0, 1] > 0.5
    hsv = [cv2.cvtColor(f, cv2.COLOR_BGR2HSV) for f in frames]
    coloured = [float(((h[..., 1] > 150) & (h[..., 2] > 100)).mean()) for h in hsv]
    assert min(coloured[:-1]) > 0.005 and coloured[-1] < 0.0005   # the JPEG frame has no flow: no arrows


OVERLAY_FRAMES = [                 # (axis_deg, rate_dps) of each frame's camera cells; None: no cells
    (20.0, 60.5), (math.nan, math.nan), (60.5, 20.0), (-7.25, math.nan), None]
OVERLAY_TEXT = [                   # what each frame must say (t is the sensor time, 10 ms + k / 16 s)
    ("t 0.010 s", "axis +20.0 deg", "rate +60.5 deg/s"),
    ("t 0.072 s", "axis -- deg", "rate -- deg/s"),
    ("t 0.135 s", "axis +60.5 deg", "rate +20.0 deg/s"),
    ("t 0.198 s", "axis -7.2 deg", "rate -- deg/s"),
    ("no camera cells for this frame",)]


def _text_template(text: str, scale: float = TEXT_SCALE) -> np.ndarray:
    """`text` as white-on-black pixels in the video's font, cropped to the ink plus a pixel."""
    canvas = np.zeros((40, 1440), np.uint8)
    cv2.putText(canvas, text, (4, 26), cv2.FONT_HERSHEY_SIMPLEX, scale, 255, 1, cv2.LINE_AA)
    rows, cols = np.flatnonzero(canvas.any(1)), np.flatnonzero(canvas.any(0))
    return canvas[rows[0] - 1:rows[-1] + 2, cols[0] - 1:cols[-1] + 2].astype(np.float32)


def test_mp4_frames_carry_the_time_axis_and_rate_legibly(tmp_path):
    path = tmp_path / "overlay.mcap"
    recorder = Recorder(path)
    for k, estimate in enumerate(OVERLAY_FRAMES):
        cells = None if estimate is None else Cells((0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, *estimate)
        frame = Frame(k, Meta(k, 10_000 + k * FRAME_US, 1.0, 900.0, SIZE, SIZE, 0),
                      ImageRaw(SIZE, SIZE, np.full((SIZE, SIZE), 200, np.uint8)), None, cells)
        recorder.offer(IMAGE, frame, T_RX0 + k * FRAME_DT)
    assert recorder.stop() is None
    _, frames = _read_video(export(path, "mp4", tmp_path / "overlay.mp4"))
    assert len(frames) == len(OVERLAY_FRAMES)
    cv2.imwrite(str(tmp_path / "overlay-0.png"), frames[0])          # to look at when this fails
    candidates = sorted({text for texts in OVERLAY_TEXT for text in texts})
    templates = {text: _text_template(text) for text in candidates}
    for k, (frame, texts) in enumerate(zip(frames, OVERLAY_TEXT)):
        band = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)[:32].astype(np.float32)       # the text line
        score = {text: float(cv2.matchTemplate(band, t, cv2.TM_CCOEFF_NORMED).max()) for text, t in templates.items()}
        for text in texts:
            # the expected text is there, and reads better than any other frame's text of its kind
            rivals = [c for c in candidates if c.split()[0] == text.split()[0] and c != text]
            assert score[text] > 0.7, (k, text, score)
            assert all(score[text] > score[r] + 0.04 for r in rivals), (k, text, score)
        # a dark outline one pixel round the white text, not a copy running ahead of it ("deg/ss")
        bright, dark = np.flatnonzero((band > 170).any(0)), np.flatnonzero((band < 40).any(0))
        assert bright.size and dark.size
        assert bright[0] - 3 <= dark[0] and dark[-1] <= bright[-1] + 3, (k, bright[[0, -1]], dark[[0, -1]])
    assert np.median(cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY)[:32]) == pytest.approx(100, abs=6)   # darkened
    assert np.median(cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY)[40:]) == pytest.approx(200, abs=6)
    # no /serial/estimate in this file: no fused line, the bottom band is the image's
    assert np.median(cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY)[-32:]) == pytest.approx(200, abs=6)


# --- two cameras ---------------------------------------------------------------------------------

SIZE_1, STRIDE_1 = 120, 4                # camera 1's images are smaller, its flow finer
N_TWO = 4                                # frames per camera
FUSED = {0: (20.4, 60.5), 1: (-33.25, math.nan), 3: (89.5, -120.0)}   # frame k's estimate (seq 1000 + 16 k); 2: none
CAMERA_AXIS = [(20.0, -70.5), (43.5, -8.25), (61.0, 15.5), (-37.0, 89.0)]   # frame k's cells axis, per camera


def record_two_cameras(path):
    """Two cameras as the v2 ARM and the daemon send them, offered to the real Recorder: per sensor
    frame i (seq 1000 + i, every 1/256 s) camera 0's and camera 1's cells; the fused estimate of
    each 16th frame (FUSED; frame 2's missing, an estimate of another seq just before it; the next
    frame's estimate received before frame 3's images); each
    camera's status; per camera frame k (seq 1000 + 16 k) camera 0's 240 px image with flow at
    stride 8, then camera 1's 120 px image with flow at stride 4 (frame_id 2k, 2k + 1). Returns what
    was offered, by kind."""
    rng = np.random.default_rng(2)
    offers, expected = [], {"serial": [], "estimates": [], "frames": {0: [], 1: []}, "status": []}
    for i in range(16 * N_TWO):
        for camera in (0, 1):
            r = CellsRecord(1000 + i, 2857 * i, camera, 3, tuple(float(k + camera) for k in range(icd.N_DENDRITES)),
                            tuple(float(-k) for k in range(icd.N_AXON)), -40.0 + i + camera, 10.0 * camera - i)
            offers.append((T_RX0 + i * CELL_DT + camera / 8192, r))
            expected["serial"].append(r)
    for k in range(N_TWO):
        t_rx = T_RX0 + 16 * k * CELL_DT + 1 / 4096
        if k in FUSED:
            e = EstimateRecord(1000 + 16 * k, 2857 * 16 * k, 3 if not math.isnan(FUSED[k][1]) else 1, 0b11, 2, *FUSED[k])
        else:                                    # not this frame's seq: the video shows it as the newest before
            e = EstimateRecord(999 + 16 * k, 2857 * (16 * k - 1), 3, 0b01, 2, 45.0, 30.0)
        offers.append((t_rx, e))
        expected["estimates"].append(e)
        if k == 3:                               # the next frame's, received before frame 3's images: not shown
            e = EstimateRecord(1001 + 16 * k, 2857 * (16 * k + 1), 3, 0b11, 2, -5.0, 5.0)
            offers.append((t_rx + 1 / 8192, e))
            expected["estimates"].append(e)
        for camera, size, stride in ((0, SIZE, STRIDE), (1, SIZE_1, STRIDE_1)):
            pixels = rng.integers(0, 256, (size, size), dtype=np.uint8)
            raw = rng.integers(-800, 800, (2, size // stride, size // stride))
            flow = Flow(stride, FLOW_SCALE, size // stride, size // stride, (raw * FLOW_SCALE).astype(np.float32))
            cells = Cells(tuple([0.5 * camera] * icd.N_DENDRITES), tuple([0.25] * icd.N_AXON), CAMERA_AXIS[k][camera],
                          -1.0)
            frame = Frame(2 * k + camera, Meta(1000 + 16 * k, 2857 * 16 * k, 1.0, 900.0, size, size, camera),
                          ImageRaw(size, size, pixels), flow, cells)
            offers.append((t_rx + (1 + camera) / 2048, frame))
            expected["frames"][camera].append(frame)
    for camera in (0, 1):
        status = StatusRecord(1000 + camera, 0, 1.0 + camera, 800, 120, camera, 1, camera=camera)
        offers.append((T_RX0 + 0.1 + camera / 1024, status))
        expected["status"].append(status)
    offers.sort(key=lambda o: o[0])
    recorder = Recorder(path)
    for t_rx, message in offers:
        recorder.offer(topics.topic_of(message), message, t_rx)
    assert recorder.stop() is None and recorder.dropped == 0
    expected["serial"].sort(key=lambda r: (r.seq, r.camera))        # the order received
    return expected


@pytest.fixture(scope="module")
def two_cameras(tmp_path_factory):
    path = tmp_path_factory.mktemp("two") / "two.mcap"
    return path, record_two_cameras(path)


def test_csv_of_two_cameras_has_both_cameras_rows_the_estimates_and_a_file_per_camera(two_cameras, tmp_path):
    path, expected = two_cameras
    out = export(path, "csv", tmp_path / "two.csv")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["two.camera0.csv", "two.camera1.csv", "two.csv",
                                                          "two.estimate.csv"]
    _, rows = _read_csv(out)
    assert [(int(r[2]), int(r[6])) for r in rows] == [(r.seq, r.camera) for r in expected["serial"]]
    assert [float(r[8]) for r in rows] == [r.axis_deg for r in expected["serial"]]
    header, rows = _read_csv(tmp_path / "two.estimate.csv")
    assert header == list(ESTIMATE_CSV_COLUMNS)
    assert [[int(v) for v in r[2:9]] for r in rows] == [[e.seq, e.t_us, e.t_us, 0, e.flags, e.cameras, e.n_cameras]
                                                        for e in expected["estimates"]]
    assert [(_float_or_nan(r[9]), r[10]) for r in rows[:2]] == [(20.4, "60.5"), (-33.25, "")]     # NaN: empty
    for camera in (0, 1):
        header, rows = _read_csv(tmp_path / f"two.camera{camera}.csv")
        assert header == list(CAMERA_CSV_COLUMNS)
        frames = expected["frames"][camera]
        assert [int(r[2]) for r in rows] == [f.frame_id for f in frames]
        assert [float(r[5]) for r in rows] == [f.cells.axis_deg for f in frames]
        assert [float(v) for v in rows[0][7:20]] == [0.5 * camera] * icd.N_DENDRITES


def _check_two_cameras(get, expected):
    for camera, size, stride in ((0, SIZE, STRIDE), (1, SIZE_1, STRIDE_1)):
        frames = expected["frames"][camera]
        pixels = get(f"/camera/{camera}/image", "pixels")
        assert pixels.shape == (N_TWO, size, size)               # each camera its own size: no padding
        np.testing.assert_array_equal(pixels, [f.image.pixels for f in frames])
        values = get(f"/camera/{camera}/flow", "values")
        assert values.shape == (N_TWO, 2, size // stride, size // stride)
        np.testing.assert_array_equal(values, [f.flow.values for f in frames])
        assert get(f"/camera/{camera}/flow", "stride").tolist() == [stride] * N_TWO
        assert get(f"/camera/{camera}/cells", "frame_id").tolist() == [f.frame_id for f in frames]
        np.testing.assert_array_equal(get(f"/camera/{camera}/cells", "axis_deg"), [f.cells.axis_deg for f in frames])
    assert get(topics.SERIAL_CELLS, "camera").tolist() == [r.camera for r in expected["serial"]]
    assert get(topics.SERIAL_CELLS, "seq").tolist() == [r.seq for r in expected["serial"]]
    estimates = expected["estimates"]
    for name in ("seq", "t_us", "flags", "cameras", "n_cameras"):
        assert get(topics.SERIAL_ESTIMATE, name).tolist() == [getattr(e, name) for e in estimates], name
    np.testing.assert_array_equal(get(topics.SERIAL_ESTIMATE, "axis_deg"), [e.axis_deg for e in estimates])
    np.testing.assert_array_equal(get(topics.SERIAL_ESTIMATE, "rate_dps"), [e.rate_dps for e in estimates])
    assert get(topics.SERIAL_STATUS, "camera").tolist() == [0, 1]
    assert get(topics.SERIAL_STATUS, "gain").tolist() == [1.0, 2.0]


def test_npz_and_hdf5_of_two_cameras_hold_each_cameras_topics_apart(two_cameras, tmp_path):
    path, expected = two_cameras
    with np.load(export(path, "npz", tmp_path / "two.npz")) as z:
        data = {k: z[k] for k in z.files}
    _check_two_cameras(lambda topic, name: data[f"{topic.strip('/').replace('/', '_')}_{name}"], expected)
    assert json.loads(str(data["units"]))["serial_estimate_axis_deg"] == "deg"
    with h5py.File(export(path, "hdf5", tmp_path / "two.h5"), "r") as f:
        _check_two_cameras(lambda topic, name: f[f"{topic}/{name}"][()], expected)
        assert [f[f"/camera/{c}/{part}"].attrs["camera"] for c in (0, 1) for part in ("image", "flow", "cells")] == \
            [0, 0, 0, 1, 1, 1]
        assert "camera" not in f["/serial/cells"].attrs and f["/serial/estimate"].attrs["messages"] == N_TWO + 1


def _correlation(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(a.astype(float).ravel(), b.astype(float).ravel())[0, 1])


def test_mp4_of_two_cameras_shows_them_side_by_side_with_the_fused_estimate(two_cameras, tmp_path):
    path, expected = two_cameras
    info, frames = _read_video(export(path, "mp4", tmp_path / "two.mp4"))
    assert (info["width"], info["height"]) == (2 * 720, 720) and info["count"] == len(frames) == N_TWO
    cv2.imwrite(str(tmp_path / "two-0.png"), frames[0])              # to look at when this fails
    for k, frame in enumerate(frames):
        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)[40:-40]
        left = np.kron(expected["frames"][0][k].image.pixels, np.ones((3, 3)))[40:-40]
        right = np.kron(cv2.resize(expected["frames"][1][k].image.pixels, (SIZE, SIZE), interpolation=cv2.INTER_AREA),
                        np.ones((3, 3)))[40:-40]
        assert _correlation(grey[:, :720], left) > 0.5 and _correlation(grey[:, 720:], right) > 0.5, k
        assert _correlation(grey[:, 720:], np.kron(expected["frames"][1][(k + 1) % N_TWO].image.pixels
                                                   .repeat(2, 0).repeat(2, 1), np.ones((3, 3)))[40:-40]) < 0.2
    # the fused line: by the frame's seq; frame 2's seq has none: the newest estimate before its image
    texts = [fused_text(FUSED.get(k, (45.0, 30.0))) for k in range(N_TWO)]
    templates = {text: _text_template(text) for text in texts}
    # each panel's own line: its camera, the frame's sensor time, that camera's own axis
    tokens = {(k, c): (f"cam {c}", f"t {2857 * 16 * k / 1e6:.3f} s", f"axis {CAMERA_AXIS[k][c]:+.1f} deg")
              for k in range(N_TWO) for c in (0, 1)}
    candidates = {token for line in tokens.values() for token in line}
    token_templates = {token: _text_template(token) for token in candidates}
    for k, frame in enumerate(frames):
        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).astype(np.float32)
        bottom = grey[-32:, :720]
        score = {text: float(cv2.matchTemplate(bottom, t, cv2.TM_CCOEFF_NORMED).max()) for text, t in templates.items()}
        assert score[texts[k]] > 0.7 and all(score[texts[k]] > v + 0.04 for t, v in score.items() if t != texts[k]), \
            (k, score)
        for c in (0, 1):
            top = grey[:32, 720 * c:720 * (c + 1)]
            score = {token: float(cv2.matchTemplate(top, t, cv2.TM_CCOEFF_NORMED).max())
                     for token, t in token_templates.items()}
            for token in tokens[k, c]:
                rivals = [r for r in candidates if r.split()[0] == token.split()[0] and r != token]
                assert score[token] > 0.7 and all(score[token] > score[r] + 0.04 for r in rivals), (k, c, token, score)


# --- MP4: the flow field, the lines of text, the truth ---------------------------------------------

UP = 3                                   # a 240 px image is upscaled 3x: a block is 72 video pixels
BLOCK_VIDEO_PX = DEFAULT_BLOCK_PX * UP
GREY = 128


def _record_frames(path, flows, *, size=SIZE, cells=None, extra=()):
    """Camera 0's frames with a uniform grey image (so colour in the video is an arrow's) and the given
    flows (None: no flow), offered to the real Recorder with `extra` (t_rx, message) pairs; frame k has
    seq and time from `cells[k]` = (seq, axis, rate) when given (its camera cells), else seq k."""
    offers = list(extra)
    for k, flow in enumerate(flows):
        seq, axis, rate = cells[k] if cells is not None else (k, None, None)
        c = None if cells is None else Cells((0.0,) * icd.N_DENDRITES, (0.0,) * icd.N_AXON, axis, rate)
        frame = Frame(k, Meta(seq, 2857 * seq, 1.0, 900.0, size, size, 0),
                      ImageRaw(size, size, np.full((size, size), GREY, np.uint8)), flow, c)
        offers.append((T_RX0 + k * FRAME_DT + 1 / 64, frame))
    offers.sort(key=lambda o: o[0])
    recorder = Recorder(path)
    for t_rx, message in offers:
        recorder.offer(topics.topic_of(message), message, t_rx)
    assert recorder.stop() is None and recorder.dropped == 0


def _coloured(frame: np.ndarray) -> np.ndarray:
    hsv = cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)
    return (hsv[..., 1] > 80) & (hsv[..., 2] > 80)


ONE_BLOCK = (2, 6)                       # the one block that moves (block row, column: samples 6-8, 18-20)
ARROW_FLOWS = [(1.0, 0.0), (2.0, 72.0), (3.5, 144.0), (5.0, 216.0), (6.0, 288.0)]   # frame k: magnitude, direction deg


def test_mp4_arrows_are_the_block_mean_at_one_scale_for_the_whole_video(tmp_path):
    """One moving block per frame, its flow growing from frame to frame: each frame shows one arrow,
    from that block's centre (the image pixel's centre in the upscaled frame) the flow's way, as long
    as its flow (one scale for the video: the 95th percentile spans a block, not each frame's own
    longest) and coloured by its length in blocks as the Foxglove annotations are."""
    n = SIZE // STRIDE
    flows, vectors = [], []
    for magnitude, direction in ARROW_FLOWS:
        u, v = (round(magnitude * f(math.radians(direction)) / FLOW_SCALE) * FLOW_SCALE for f in (math.cos, math.sin))
        values = np.zeros((2, n, n), np.float32)
        values[:, 3 * ONE_BLOCK[0]:3 * ONE_BLOCK[0] + 3, 3 * ONE_BLOCK[1]:3 * ONE_BLOCK[1] + 3] = \
            np.array([u, v], np.float32)[:, None, None]
        flows.append(Flow(STRIDE, FLOW_SCALE, n, n, values))
        vectors.append((u, v))
    path = tmp_path / "arrows.mcap"
    _record_frames(path, flows)
    _, frames = _read_video(export(path, "mp4", tmp_path / "arrows.mp4"))
    assert len(frames) == len(ARROW_FLOWS)
    cv2.imwrite(str(tmp_path / "arrows-4.png"), frames[4])           # to look at when this fails
    # the block's centre: its samples' pixels 144, 152, 160 (x), 48, 56, 64 (y), the centre of pixel
    # 152 (56) in the image, the centre video pixel of its 3 x 3 (OpenCV's coordinates)
    x0, y0 = 152 * UP + 1, 56 * UP + 1
    magnitudes = np.hypot(*np.array(vectors).T)
    span = np.percentile(magnitudes, 95)              # the flow that spans one block, over the whole video
    bgr = np.array([c[::-1] for c in LENGTH_BIN_COLOURS], float)
    for k, (frame, (u, v)) in enumerate(zip(frames, vectors)):
        ys, xs = np.nonzero(_coloured(frame))
        assert xs.size, k
        dist = np.hypot(xs - x0, ys - y0)
        expected_px = magnitudes[k] / span * BLOCK_VIDEO_PX
        assert dist.min() <= 2, (k, dist.min())                   # it starts at the block's centre ...
        tip = np.argmax(dist)
        assert dist[tip] == pytest.approx(expected_px + 1, abs=3), (k, dist[tip], expected_px)   # ... is as long
        angle = math.degrees(math.atan2(ys[tip] - y0, xs[tip] - x0) - math.atan2(v, u))
        within = math.degrees(math.atan2(3, dist[tip]))          # the stroke's width seen from the origin
        assert abs((angle + 180) % 360 - 180) < within, (k, angle)    # ... and points the flow's way (y down)
        blocks = magnitudes[k] / span
        core = _coloured(frame) & (cv2.cvtColor(frame, cv2.COLOR_BGR2HSV)[..., 1] > 150)
        colour = frame[core].astype(float).mean(0)
        assert np.argmin(np.linalg.norm(bgr - colour, axis=1)) == np.searchsorted(LENGTH_BIN_EDGES, blocks,
                                                                                  side="right"), (k, blocks, colour)
    # so the longest arrow spans about a block, and the others their share of it (not a block each)
    assert magnitudes[-1] / span == pytest.approx(1.0, abs=0.1) and magnitudes[0] / span < 0.2


def test_mp4_of_a_recording_without_motion_has_no_arrows(tmp_path):
    n = SIZE // STRIDE
    path = tmp_path / "still.mcap"
    _record_frames(path, [Flow(STRIDE, FLOW_SCALE, n, n, np.zeros((2, n, n), np.float32))] * 3)
    _, frames = _read_video(export(path, "mp4", tmp_path / "still.mp4"))
    assert len(frames) == 3 and not any(_coloured(f).any() for f in frames)


def _rotation_flow(rng, stride=4, noise=1.5):
    """A rotation about the optical axis as the detectors see it: unit speed along the circles round
    the image centre (counter-clockwise on screen: x right, y down), each sample with noise."""
    n = SIZE // stride
    y, x = np.mgrid[0:n, 0:n] * stride + 0.5 - SIZE / 2
    r = np.hypot(x, y) + 1e-9
    tangent = np.stack([y / r, -x / r])
    return tangent + rng.normal(0, noise, tangent.shape), tangent


def test_mp4_arrows_show_a_rotation_the_single_detectors_hide():
    """The video draws the block means (flowfield, as the annotations): on a noisy rotation each
    arrow lies along its circle, where most single detectors point elsewhere; the arrows' ends are
    the block means at the video's scale, their origins the blocks' centres in the upscaled frame."""
    values, tangent = _rotation_flow(np.random.default_rng(5))
    off = np.degrees(np.arccos(np.clip((values * tangent).sum(0) / np.hypot(*values), -1, 1)))
    assert np.median(off) > 40                        # a single detector: no better than a guess
    field = _flow_field(values, 4)
    reference = block_mean_field(values, 4)           # the annotations' field: the same blocks, circle and means
    assert len(field) == len(reference) >= 60
    seg, colour = _arrow_lines(field, 10.0, (UP, UP))
    np.testing.assert_allclose(seg[:, 0, 0], np.stack([reference.x, reference.y], 1) * UP - 0.5)
    np.testing.assert_allclose(seg[:, 0, 1] - seg[:, 0, 0], np.stack([reference.u, reference.v], 1) * 10.0 * UP)
    assert colour.min() >= 0 and colour.max() < len(LENGTH_BIN_COLOURS)
    x, y = reference.x - SIZE / 2, reference.y - SIZE / 2
    shaft = seg[:, 0, 1] - seg[:, 0, 0]
    along = (shaft[:, 0] * y - shaft[:, 1] * x) / (np.hypot(*shaft.T) * np.hypot(x, y))
    assert np.median(np.degrees(np.arccos(along))) < 15 and (along > math.cos(math.radians(40))).mean() > 0.9


def test_mp4_arrow_origins_are_the_image_pixels_centres_in_the_video():
    """One sample at image pixel (row 64, column 136): its arrow starts at the centre of that
    pixel's 3 x 3 video pixels (OpenCV: integer coordinates are pixel centres), and scaling the
    image by 2 in x only puts it at the centre of its 2 x 1."""
    values = np.full((2, 30, 30), np.nan, np.float32)
    values[:, 8, 17] = (1.0, -2.0)
    field = block_mean_field(values, STRIDE, min_fraction=0.0)        # one sample may make an arrow here
    assert (field.x.tolist(), field.y.tolist()) == ([136.5], [64.5])
    assert not len(_flow_field(values, STRIDE))                       # (the video wants a quarter block)
    seg, _ = _arrow_lines(field, 4.0, (UP, UP))
    assert seg[0, 0, 0].tolist() == [136 * UP + 1, 64 * UP + 1]
    assert seg[0, 0, 1].tolist() == [136 * UP + 1 + 1.0 * 4 * UP, 64 * UP + 1 - 2.0 * 4 * UP]
    seg, _ = _arrow_lines(field, 4.0, (2, 1))
    assert seg[0, 0, 0].tolist() == [136 * 2 + 0.5, 64]


# the truth session: frame k's sensor frame seq (one every 2857 us: 87.5 frames/s of sensor time)
TRUTH_FRAMES = [2000, 2004, 2008, 2040]
TRUTH_ABSENT = {2007, 2008}              # frame 2's truth is missing, its nearest is 2009's
ESTIMATE_SEQS = [2000, 2002, 2008, 2040]     # frame 1's own estimate is missing: 2002's is the newest before it
SHOWN_TRUTH = [2000, 2002, 2009, None]   # the truth beside each frame's fused estimate (None: none within the gap)


def _truth_of(seq: int) -> tuple[float, float]:
    return -60.0 + 7.5 * (seq - 2000), 30.0 + 11.0 * (seq - 2000)


def _estimate_of(seq: int) -> tuple[float, float]:
    return -45.0 + 0.5 * (seq - 2000), 61.0 - 0.25 * (seq - 2000)


def record_truth_session(path, *, estimates=True, truth=True, size=SIZE):
    """Camera 0's frames at the seqs TRUTH_FRAMES, with camera cells, the fused estimates of
    ESTIMATE_SEQS (each received before the frame of that seq or the next) and the simulator's truth
    of every seq from 1990 to 2030 but TRUTH_ABSENT, each at its sensor frame's time."""
    t0 = T_RX0 - 1
    extra = []
    if truth:
        extra += [(t0 + (seq - 1990) / 350, TruthSample(seq, *_truth_of(seq)))
                  for seq in range(1990, 2031) if seq not in TRUTH_ABSENT]
    if estimates:
        for k, seq in enumerate(ESTIMATE_SEQS):
            e = _estimate_of(seq)
            extra.append((T_RX0 + k * FRAME_DT, EstimateRecord(seq, 2857 * seq, 3, 1, 1, *e)))
    cells = [(seq, -44.0 - k, 59.0 + k) for k, seq in enumerate(TRUTH_FRAMES)]
    n = size // STRIDE
    flows = [Flow(STRIDE, FLOW_SCALE, n, n, np.zeros((2, n, n), np.float32))] * len(TRUTH_FRAMES)
    _record_frames(path, flows, size=size, cells=cells, extra=extra)
    return cells


def _truth_scores(band: np.ndarray, line: str, rival_truths, width: int) -> tuple[float, list[float]]:
    """How well the truth part of `line` matches the band, drawn as the video fits the whole line into
    `width`, and how well that part with each of `rival_truths` instead does."""
    fitted, scale = _fit_text((line,), width)

    def token(text):
        return text[text.index("truth"):]

    def score(text):
        return float(cv2.matchTemplate(band, _text_template(text, scale), cv2.TM_CCOEFF_NORMED).max())
    rivals = {token(fused_text(None, t)) for t in rival_truths} - {token(fitted)}
    return score(token(fitted)), [score(r) for r in sorted(rivals)]


def test_truth_text_beside_an_estimate_only_when_there_is_truth():
    e, t = (-45.4, 59.8), (-45.0, 60.0)
    assert fused_text(e, t) == \
        "fused (body)   axis -45.4 deg   rate +59.8 deg/s   truth axis -45.0 deg   rate +60.0 deg/s"
    assert fused_text(e) == "fused (body)   axis -45.4 deg   rate +59.8 deg/s" and "truth" not in fused_text(None)
    assert fused_text(e, (math.nan, math.nan)).endswith("truth axis -- deg   rate -- deg/s")
    assert fused_text(e, t, short=True) == "fused -45.4 deg +59.8 deg/s  truth -45.0 deg +60.0 deg/s"
    cells = {"t_us": 574_000, "seq": 7, "axis_deg": -45.4, "rate_dps": 59.8}
    assert camera_text(cells) == "t 0.574 s   axis -45.4 deg   rate +59.8 deg/s"
    assert camera_text(cells, t, "cam 0") == \
        "cam 0   t 0.574 s   axis -45.4 deg   rate +59.8 deg/s   truth axis -45.0 deg   rate +60.0 deg/s"
    assert "truth" not in camera_text(cells, label="cam 0", short=True) and "truth" not in camera_text(None)
    truths = {10: (1.0, 2.0), 13: (3.0, 4.0)}
    assert _nearest_truth(truths, 10) == (1.0, 2.0) and _nearest_truth(truths, 12) == (3.0, 4.0)
    assert _nearest_truth(truths, 13 + TRUTH_MAX_SEQ_GAP) == (3.0, 4.0)
    assert all(math.isnan(x) for x in _nearest_truth(truths, 14 + TRUTH_MAX_SEQ_GAP) + _nearest_truth(truths, None))


def test_mp4_shows_the_truth_beside_the_fused_estimate_nearest_its_seq(tmp_path):
    path = tmp_path / "truth.mcap"
    record_truth_session(path)
    info, frames = _read_video(export(path, "mp4", tmp_path / "truth.mp4"))
    # the frames at their sensor times (2857 us a seq): 4 frames over 40 seqs and the last one's median 4
    span_s = (TRUTH_FRAMES[-1] - TRUTH_FRAMES[0] + 4) * 2857e-6
    assert info["fps"] == pytest.approx(len(TRUTH_FRAMES) / span_s, rel=0.01) and len(frames) == len(TRUTH_FRAMES)
    cv2.imwrite(str(tmp_path / "truth-0.png"), frames[0])            # to look at when this fails
    candidates = sorted({s for s in range(1990, 2031) if s not in TRUTH_ABSENT} - set(SHOWN_TRUTH))
    for k, (frame, seq) in enumerate(zip(frames, SHOWN_TRUTH)):
        bottom = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)[-BAND_PX:].astype(np.float32)
        estimate = _estimate_of(ESTIMATE_SEQS[k])
        text = fused_text(estimate, (math.nan, math.nan) if seq is None else _truth_of(seq))
        rivals = [_truth_of(s) for s in candidates if abs(s - TRUTH_FRAMES[k]) <= 12] + [(math.nan, math.nan)]
        score, rival_scores = _truth_scores(bottom, text, rivals, frame.shape[1])
        assert score > 0.7 and all(score > r + 0.04 for r in rival_scores), (k, text, score, rival_scores)
        top = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)[:BAND_PX]
        assert not (top[:, 440:] > 170).any(), k          # the camera's line: no truth on it (it ends by 440 px)


def test_mp4_without_fused_estimates_shows_the_truth_on_the_cameras_line(tmp_path):
    path = tmp_path / "camera-truth.mcap"
    cells = record_truth_session(path, estimates=False)
    _, frames = _read_video(export(path, "mp4", tmp_path / "camera-truth.mp4"))
    nearest = [2000, 2004, 2009, None]                  # by the cells' seq
    for k, (frame, seq) in enumerate(zip(frames, nearest)):
        top = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)[:BAND_PX].astype(np.float32)
        c = {"t_us": 2857 * cells[k][0], "seq": cells[k][0], "axis_deg": cells[k][1], "rate_dps": cells[k][2]}
        text = camera_text(c, (math.nan, math.nan) if seq is None else _truth_of(seq))
        rivals = [_truth_of(s) for s in (2002, 2003, 2005, 2010)] + [(math.nan, math.nan)]
        score, rival_scores = _truth_scores(top, text, rivals, frame.shape[1])
        assert score > 0.7 and all(score > r + 0.04 for r in rival_scores), (k, text, score, rival_scores)
        assert np.median(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)[-BAND_PX:]) == pytest.approx(GREY, abs=6)  # no line


def test_mp4_without_truth_has_no_truth_text(tmp_path):
    path = tmp_path / "no-truth.mcap"
    record_truth_session(path, truth=False)
    _, frames = _read_video(export(path, "mp4", tmp_path / "no-truth.mp4"))
    for k, frame in enumerate(frames):
        text, scale = _fit_text((fused_text(_estimate_of(ESTIMATE_SEQS[k])),), frame.shape[1])
        assert "truth" not in text
        ink = np.flatnonzero((cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)[-BAND_PX:] > 170).any(0))
        width = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0]
        assert ink[-1] <= 8 + width + 2, (k, ink[-1], width)      # the line ends where the estimate does


def test_mp4_lines_fit_a_narrow_frame_and_do_not_overlap(tmp_path):
    """120 px images: a 360 px video, too narrow for the fused line with the truth at full size. Every
    line is drawn whole (shorter, smaller) inside the frame, each in its own band, and legible."""
    size = 120
    path = tmp_path / "narrow.mcap"
    cells = record_truth_session(path, size=size)
    info, frames = _read_video(export(path, "mp4", tmp_path / "narrow.mp4"))
    assert (info["width"], info["height"]) == (size * UP, size * UP)
    cv2.imwrite(str(tmp_path / "narrow-0.png"), frames[0])           # to look at when this fails
    for k, frame in enumerate(frames):
        grey = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        rows, cols = np.nonzero(grey > 170)
        assert rows.size and np.all((rows < BAND_PX) | (rows >= grey.shape[0] - BAND_PX)), k   # in the bands
        assert cols.min() >= 4 and cols.max() <= grey.shape[1] - 5, (k, cols.min(), cols.max())  # not cut off
        assert (rows < BAND_PX).any() and (rows >= grey.shape[0] - BAND_PX).any(), k              # both lines
        c = {"t_us": 2857 * cells[k][0], "seq": cells[k][0], "axis_deg": cells[k][1], "rate_dps": cells[k][2]}
        seq = SHOWN_TRUTH[k]
        truth = (math.nan, math.nan) if seq is None else _truth_of(seq)
        estimate = _estimate_of(ESTIMATE_SEQS[k])
        for band, lines in ((grey[:BAND_PX], [camera_text(c, short=s) for s in (False, True)]),
                            (grey[-BAND_PX:], [fused_text(estimate, truth, short=s) for s in (False, True)])):
            text, scale = _fit_text(tuple(lines), grey.shape[1])
            assert cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] <= grey.shape[1] - 16, (k, text)
            score = cv2.matchTemplate(band.astype(np.float32), _text_template(text, scale), cv2.TM_CCOEFF_NORMED)
            assert score.max() > 0.7, (k, text, scale, score.max())
    # the long form where it fits: a 720 px frame keeps the words
    long = fused_text((-45.4, 59.8), (-45.0, 60.0))
    assert _fit_text((long, fused_text((-45.4, 59.8), (-45.0, 60.0), short=True)), 720)[0] == long


# --- truncated recordings -----------------------------------------------------------------------

def test_a_recording_cut_in_the_middle_exports_what_it_holds(tmp_path):
    full = tmp_path / "full.mcap"
    expected = record_session(full, chunk_size=32 * 1024)
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    s = scan(cut)
    held = {}
    for msg in s:
        held[msg.topic] = held.get(msg.topic, 0) + 1
    assert not s.complete and 0 < held[topics.SERIAL_CELLS] < N_CELLS and 0 < held[IMAGE] < N_RAW

    _, rows = _read_csv(export(cut, "csv"))
    assert len(rows) == held[topics.SERIAL_CELLS]
    assert [int(r[2]) for r in rows] == [r.seq for r in expected["serial"][:len(rows)]]
    with np.load(export(cut, "npz")) as z:
        assert len(z["serial_cells_seq"]) == held[topics.SERIAL_CELLS]
        np.testing.assert_array_equal(z["camera_0_image_pixels"],
                                      [f["pixels"] for f in expected["frames"][:held[IMAGE]]])
        assert json.loads(str(z["info"]))["complete"] is False
    with h5py.File(export(cut, "hdf5"), "r") as f:
        assert f["/camera/0/image/pixels"].shape[0] == held[IMAGE]
        assert f["/camera/0/flow/values"].shape[0] == held[FLOW]
        assert bool(f.attrs["complete"]) is False
    cap = cv2.VideoCapture(str(export(cut, "mp4")))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == held[IMAGE]
    cap.release()


# --- errors and progress ------------------------------------------------------------------------

def test_bad_format_or_input_raise_one_clear_value_error(recording, tmp_path):
    path, _ = recording
    with pytest.raises(ValueError, match="unknown export format 'xls'; choose one of csv, hdf5, npz, parquet, mp4"):
        export(path, "xls")
    with pytest.raises(ValueError, match="no such recording"):
        export(tmp_path / "missing.mcap", "csv")
    with pytest.raises(ValueError, match="is a directory"):
        export(tmp_path, "npz")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(ValueError, match="not an? (readable )?MCAP recording"):
        export(junk, "hdf5")
    with pytest.raises(ValueError, match="does not exist"):
        export(path, "csv", tmp_path / "no" / "such" / "folder.csv")
    (tmp_path / "adir.npz").mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        export(path, "npz", tmp_path / "adir.npz")


def test_a_recording_without_the_needed_topic_is_refused(tmp_path):
    frames_only = tmp_path / "frames.mcap"
    record_session(frames_only, n_cells=0, n_raw=2, jpeg=False, n_truth=0)
    # no serial cells: the CSV export writes the camera's cells beside the name it was given (issue 29)
    assert export(frames_only, "csv") == tmp_path / "frames.camera0.csv" and not (tmp_path / "frames.csv").exists()
    cells_only = tmp_path / "cells.mcap"
    record_session(cells_only, n_cells=20, n_raw=0, jpeg=False)
    with pytest.raises(ValueError, match=r"no camera image \(/camera/<i>/image\) messages"):
        export(cells_only, "mp4")
    for fmt in ("npz", "hdf5"):
        assert export(frames_only, fmt).is_file()         # arrays export whatever topics there are
    assert not list(tmp_path.glob("*.mp4")) and not list(tmp_path.glob(".*partial*"))


@pytest.mark.parametrize("fmt", FORMATS)
def test_progress_reports_from_zero_to_the_total(recording, tmp_path, fmt):
    path, _ = recording
    calls = []
    export(path, fmt, tmp_path / f"p.{fmt}", progress=lambda done, total: calls.append((done, total)))
    total = calls[-1][1]
    assert calls[0] == (0, total) and calls[-1] == (total, total) and total > N_CELLS
    assert [d for d, _ in calls] == sorted(d for d, _ in calls)


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_text_progress_draws_a_throttled_bar_ending_in_a_newline(recording, tmp_path):
    clock = FakeClock()
    stream = io.StringIO()
    bar = text_progress(stream, clock=clock)
    for done in range(2001):                             # 2,000 steps over 1.95 s of the bar's clock
        clock.t = done / 1024
        bar(done, 2000)
    text = stream.getvalue()
    assert text.endswith("100 %\n") and text.count("\n") == 1
    assert text.count("\r") == 21                        # 10 redraws/s at most: 0, 103/1024 s, ... 1957/1024 s, the end
    assert "[" + "#" * 30 + "]" in text

    stream = io.StringIO()
    bar = text_progress(stream, clock=FakeClock())      # no time passes: the first and the last only
    for done in range(2001):
        bar(done, 2000)
    assert stream.getvalue().count("\r") == 2 and stream.getvalue().endswith("100 %\n")

    stream = io.StringIO()
    path, _ = recording
    export(path, "csv", tmp_path / "c.csv", progress=text_progress(stream))
    last = stream.getvalue().split("\r")[-1]
    assert last.startswith("export csv [###") and last.endswith("100 %\n")


# --- the command line ---------------------------------------------------------------------------

def run_cli(argv, capsys):
    """(exit status, stdout, stderr) of `groundstation ARGV`; argparse's errors exit 2 by SystemExit."""
    capsys.readouterr()
    try:
        code = cli_main(argv)
    except SystemExit as exc:
        code = exc.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("cli") / "small.mcap"
    return path, record_session(path, n_cells=20, n_raw=2, jpeg=False, n_truth=1)


@pytest.mark.parametrize("fmt", FORMATS)
def test_the_export_command_writes_the_file_and_says_so(small_recording, tmp_path, capsys, fmt):
    path, expected = small_recording
    out = tmp_path / f"out.{fmt}"
    code, stdout, stderr = run_cli(["export", str(path), "--to", fmt, "--out", str(out)], capsys)
    assert (code, stdout) == (0, f"wrote {out}\n") and (out.is_dir() if fmt in ("parquet", "rosbag2") else out.is_file())
    assert stderr.endswith("100 %\n") and f"export {fmt} [" in stderr       # the progress bar, on stderr
    if fmt == "npz":
        with np.load(out) as z:
            assert z["serial_cells_seq"].tolist() == [r.seq for r in expected["serial"]]
    copy = tmp_path / "copy.mcap"
    shutil.copy(path, copy)
    code, stdout, _ = run_cli(["export", str(copy), "--to", fmt], capsys)      # beside the input by default
    default = tmp_path / {"csv": "copy.csv", "hdf5": "copy.h5", "npz": "copy.npz", "parquet": "copy_parquet",
                          "mp4": "copy.mp4", "rosbag2": "copy.rosbag2"}[fmt]
    assert (code, stdout) == (0, f"wrote {default}\n") and default.exists()      # parquet and rosbag2: folders


def test_the_export_command_refuses_a_missing_file_or_format_with_status_2(small_recording, tmp_path, capsys):
    path, _ = small_recording
    missing = tmp_path / "missing.mcap"
    code, stdout, stderr = run_cli(["export", str(missing), "--to", "csv"], capsys)
    assert (code, stdout) == (2, "") and stderr == f"groundstation export: {missing}: no such recording.\n"
    code, stdout, stderr = run_cli(["export", str(path), "--to", "csv", "--out", str(tmp_path / "no" / "x.csv")],
                                   capsys)
    assert code == 2 and stderr.count("\n") == 1 and "does not exist" in stderr
    code, stdout, stderr = run_cli(["export", str(path), "--to", "xls"], capsys)
    assert (code, stdout) == (2, "") and "invalid choice: 'xls'" in stderr.splitlines()[-1]   # argparse's usage + error
    code, _, stderr = run_cli(["export", str(path)], capsys)
    assert code == 2 and "--to" in stderr.splitlines()[-1]
    assert not list(tmp_path.glob("*.csv")) and not list(tmp_path.glob(".*partial*"))


def test_the_flight_controllers_messages_export_with_their_units(tmp_path):
    import math as _math
    from types import MappingProxyType

    from groundstation.recording.export import export as export_file
    from transports.mavlink_io import MavlinkMessage
    recorder = Recorder(tmp_path / "fc.mcap", None)
    for k in range(20):
        t = 1.0 + k / 350
        recorder.offer(topics.SERIAL_CELLS, CellsRecord(k, k, 0, 3, (0.0,) * 13, (0.0,) * 10, 10.0, 20.0), t)
        fields = {"time_usec": 5000 * k, "xgyro": 0.01 * k, "ygyro": -0.02, "zgyro": float("nan"), "xacc": 0.0,
                  "yacc": 0.0, "zacc": -9.8, "xmag": 0.0, "ymag": 0.0, "zmag": 0.0, "abs_pressure": 1013.0,
                  "diff_pressure": 0.0, "pressure_alt": 0.0, "temperature": 20.0, "fields_updated": 63,
                  "id": 0}         # every field, as the link delivers it (a missing integer does not decode)
        m = MavlinkMessage("HIGHRES_IMU", 105, MappingProxyType(fields), 1, 1, k)
        recorder.offer(topics.topic_of(m), m, t + 0.001)
    assert recorder.stop() is None
    out = export_file(tmp_path / "fc.mcap", "csv", tmp_path / "fc.csv")
    with open(out.with_name("fc.mavlink.HIGHRES_IMU.csv"), newline="") as fh:
        rows = list(csv.reader(fh))
    header = rows[0]
    assert "xgyro [rad/s]" in header and "time_usec [us]" in header and "zacc [m/s/s]" in header
    body = [dict(zip(header, r)) for r in rows[1:]]
    assert len(body) == 20 and float(body[7]["xgyro [rad/s]"]) == pytest.approx(0.07, rel=1e-6)
    assert body[0]["zgyro [rad/s]"] == ""                                   # NaN (recorded as null): empty
    h5 = export_file(tmp_path / "fc.mcap", "hdf5", tmp_path / "fc.h5")
    with h5py.File(h5) as f:
        group = f["mavlink/HIGHRES_IMU"]
        assert group["xgyro"].attrs["units"] == "rad/s" and group["xgyro"].shape == (20,)
        assert group["xgyro"][3] == pytest.approx(0.03) and _math.isnan(group["zgyro"][0])
