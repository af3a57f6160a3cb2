"""Export of recordings to CSV, HDF5, npz and MP4: what is written comes back out, a cut-short
recording still exports what it holds, and bad inputs get one clear ValueError."""

from __future__ import annotations

import csv
import io
import json
import math
import shutil

import cv2
import h5py
import numpy as np
import pytest
from mcap.writer import CompressionType, Writer

from groundstation import topics
from groundstation.export import CAMERA_CSV_COLUMNS, FORMATS, SERIAL_CSV_COLUMNS, export, text_progress
from groundstation.mcap_io import scan
from sensor_core.geometry import CELL_NAMES
from transports import icd
from transports.codecs import Cells, CellsRecord, Flow, Frame, ImageJpeg, ImageRaw, Meta, StatusRecord

T0_NS = 1_700_000_000_123_456_789
FRAME_US = 83_333                         # 12 fps
N_CELLS, N_RAW, N_TRUTH = 200, 10, 3
SIZE, STRIDE = 240, 8
SESSION = {"scene": "A", "operator": "test", "note": "ünïcode"}


def _serial_record(i: int) -> CellsRecord:
    dendrites = tuple(k + i / 128 for k in range(icd.N_DENDRITES))
    axon = tuple(-k - i / 64 for k in range(icd.N_AXON))
    axis = math.nan if i % 7 == 3 else -45 + i * 0.25
    rate = math.nan if i % 11 == 5 else 60.5 - i * 0.125
    return CellsRecord(1000 + i, 2857 * i, i % 2, 0b11 if i % 7 != 3 else 0, dendrites, axon, axis, rate)


def _camera_cells(k: int) -> Cells:
    return Cells(tuple(0.5 * k + j for j in range(icd.N_DENDRITES)), tuple(-0.25 * k - j for j in range(icd.N_AXON)),
                 math.nan if k == 2 else 10.0 + k, 30.0 - k)


def write_recording(path, *, n_cells=N_CELLS, n_raw=N_RAW, jpeg=True, n_truth=N_TRUTH, chunk_size=1 << 20,
                    finish=True, stride_of=lambda k: STRIDE, corrupt=False):
    """A small recording like the recorder's: frames (image, flow, camera cells) interleaved with
    350 Hz serial cells, one JPEG frame (with cells, without flow), truth, status and link stats.
    Returns what was written, decoded as an export should give it back."""
    rng = np.random.default_rng(1)
    fh = open(path, "wb")
    w = Writer(fh, chunk_size=chunk_size, compression=CompressionType.ZSTD)
    w.start(profile="", library="test_export")
    schema = {name: w.register_schema(name, "jsonschema", json.dumps(body).encode())
              for name, body in topics.SCHEMAS.items()}
    channel = {topic: w.register_channel(topic, "json", schema[name]) for topic, name in topics.TOPIC_SCHEMA.items()}
    raw_channel = w.register_channel(topics.CAMERA_IMAGE, "json", schema["foxglove.RawImage"])
    jpeg_channel = w.register_channel(topics.CAMERA_IMAGE, "json", schema["foxglove.CompressedImage"])
    flow_channel = w.register_channel(topics.CAMERA_FLOW, topics.FLOW_ENCODING, 0, {"layout": topics.FLOW_LAYOUT})
    w.add_metadata("session", SESSION)
    expected = {"serial": [], "serial_log": [], "frames": [], "truth": [], "status": []}
    cells_per_frame = max(1, n_cells // (n_raw + 1))
    serial_i = 0

    def add(ch, log, pub, data, seq=0):
        w.add_message(ch, log_time=log, data=data, publish_time=pub, sequence=seq)

    def serial_burst(count):
        nonlocal serial_i
        for _ in range(count):
            if serial_i >= n_cells:
                return
            r = _serial_record(serial_i)
            log = T0_NS + serial_i * 2_857_143
            add(channel[topics.SERIAL_CELLS], log, r.t_us * 1000, topics.encode_serial_cells(r), r.seq)
            expected["serial"].append(r)
            expected["serial_log"].append(log)
            serial_i += 1

    for k in range(n_raw + (1 if jpeg else 0)):
        t_us = 10_000 + k * FRAME_US
        pub, log = t_us * 1000, T0_NS + k * FRAME_US * 1000 + 5_000_000
        meta = Meta(500 + k, t_us, 1.0, 2000.0, SIZE, SIZE, 0)
        if k < n_raw:
            pixels = rng.integers(0, 256, (SIZE, SIZE), dtype=np.uint8)
            frame = Frame(k, meta=meta, image=ImageRaw(SIZE, SIZE, pixels), cells=_camera_cells(k))
            name, data = topics.encode_image(frame, pub)
            add(raw_channel, log, pub, data, k)
            stride = stride_of(k)
            flow = Flow.from_values(rng.normal(0, 3, (2, SIZE // stride, SIZE // stride)), stride)
            flow_bytes = topics.encode_flow(flow)
            add(flow_channel, log, pub, flow_bytes, k)
            flow_values = topics.decode_flow(flow_bytes)[2]
        else:
            yy, xx = np.mgrid[0:SIZE, 0:SIZE]
            ok, buf = cv2.imencode(".jpg", ((xx + yy) % 256).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 80])
            assert ok
            frame = Frame(k, meta=meta, image=ImageJpeg(buf.tobytes()), cells=_camera_cells(k))
            name, data = topics.encode_image(frame, pub)
            add(jpeg_channel, log, pub, data, k)
            pixels = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
            flow_values = None
        add(channel[topics.CAMERA_CELLS], log, pub, topics.encode_camera_cells(frame), k)
        expected["frames"].append({"log": log, "pub": pub, "t_us": t_us, "pixels": pixels, "flow": flow_values,
                                   "cells": frame.cells, "jpeg": k >= n_raw})
        serial_burst(cells_per_frame)
    serial_burst(n_cells)
    for j in range(n_truth):
        log = T0_NS + j * 1_000_000_000
        truth = {"seq": 1000 + j, "axis_deg": 20.0 + j, "rate_dps": 60.0}
        add(channel[topics.SIM_TRUTH], log, log, topics.dumps(truth))
        expected["truth"].append((log, truth))
    status = StatusRecord(7, 1_000_000, 1.5, 2000, 128, 3, 1)
    add(channel[topics.SERIAL_STATUS], T0_NS, 1_000_000_000, topics.encode_serial_status(status))
    expected["status"].append(status)
    add(channel[topics.LINK_STATS], T0_NS, T0_NS, topics.dumps({"links": {"udp": {"frames": 11}}}))
    if corrupt:                 # messages that do not decode: skipped, the rest still exports
        add(channel[topics.SERIAL_CELLS], T0_NS, 0, b'{"seq": 1, "t_us": ')
        add(flow_channel, T0_NS, 0, b"\x04\x00\x00\x00")
    if finish:
        w.finish()
    fh.close()
    return expected


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "session.mcap"
    return path, write_recording(path)


def _float_or_nan(text: str) -> float:
    return math.nan if text == "" else float(text)


def _same(a, b) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def _read_csv(path):
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


# --- CSV --------------------------------------------------------------------------------------------

def test_csv_has_one_row_per_serial_cells_message_with_the_values_written(recording, tmp_path):
    path, expected = recording
    out = export(path, "csv", tmp_path / "cells.csv")
    assert out == tmp_path / "cells.csv"
    header, rows = _read_csv(out)
    assert header == list(SERIAL_CSV_COLUMNS)
    assert header[8:21] == list(CELL_NAMES) and header[21:] == [f"axon_VS{k}" for k in range(1, 11)]
    assert len(rows) == N_CELLS
    for row, r, log in zip(rows, expected["serial"], expected["serial_log"]):
        assert row[0] == f"{log // 10**9}.{log % 10**9:09d}"
        assert int(row[1].replace(".", "")) == r.t_us * 1000
        assert [int(v) for v in row[2:6]] == [r.seq, r.t_us, r.camera, r.flags]
        assert (row[6] == "") == math.isnan(r.axis_deg) and (row[7] == "") == math.isnan(r.rate_dps)
        assert _same(_float_or_nan(row[6]), r.axis_deg) and _same(_float_or_nan(row[7]), r.rate_dps)
        assert [float(v) for v in row[8:21]] == list(r.dendrites)
        assert [float(v) for v in row[21:31]] == list(r.axon)
    assert sum(row[6] == "" for row in rows) == sum(math.isnan(r.axis_deg) for r in expected["serial"]) > 0


def test_csv_writes_camera_cells_beside_the_main_file(recording, tmp_path):
    path, expected = recording
    copy = tmp_path / "rec.mcap"
    shutil.copy(path, copy)
    out = export(copy, "csv")                              # default name: the input's, with .csv
    assert out == tmp_path / "rec.csv" and out.is_file()
    header, rows = _read_csv(tmp_path / "rec.camera.csv")
    assert header == list(CAMERA_CSV_COLUMNS)
    assert len(rows) == len(expected["frames"])
    for k, (row, f) in enumerate(zip(rows, expected["frames"])):
        c = f["cells"]
        assert [int(v) for v in row[2:5]] == [k, 500 + k, f["t_us"]]
        assert _same(_float_or_nan(row[5]), c.axis_deg) and _same(_float_or_nan(row[6]), c.rate_dps)
        assert [float(v) for v in row[7:20]] == list(c.dendrites) and [float(v) for v in row[20:]] == list(c.axon)
    assert not list(tmp_path.glob(".*partial*"))


# --- npz and HDF5 -------------------------------------------------------------------------------

def _check_arrays(get, expected):
    """`get(topic, name)` reads one exported array; compare everything against what was written."""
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
    pixels = get(topics.CAMERA_IMAGE, "pixels")
    assert pixels.dtype == np.uint8 and pixels.shape == (len(frames), SIZE, SIZE)
    for exported, f in zip(pixels, frames):
        np.testing.assert_array_equal(exported, f["pixels"])
    assert get(topics.CAMERA_IMAGE, "jpeg").tolist() == [f["jpeg"] for f in frames]
    assert get(topics.CAMERA_IMAGE, "publish_time").tolist() == [f["pub"] for f in frames]
    assert get(topics.CAMERA_IMAGE, "log_time").tolist() == [f["log"] for f in frames]

    flows = [f for f in frames if f["flow"] is not None]
    values = get(topics.CAMERA_FLOW, "values")
    assert values.dtype == np.float32 and values.shape == (len(flows), 2, SIZE // STRIDE, SIZE // STRIDE)
    np.testing.assert_array_equal(values, np.stack([f["flow"] for f in flows]))
    assert get(topics.CAMERA_FLOW, "stride").tolist() == [STRIDE] * len(flows)
    assert get(topics.CAMERA_FLOW, "publish_time").tolist() == [f["pub"] for f in flows]

    np.testing.assert_array_equal(get(topics.CAMERA_CELLS, "axis_deg"), [f["cells"].axis_deg for f in frames])
    np.testing.assert_array_equal(get(topics.CAMERA_CELLS, "dendrites"), [f["cells"].dendrites for f in frames])
    assert get(topics.CAMERA_CELLS, "frame_id").tolist() == list(range(len(frames)))

    assert get(topics.SIM_TRUTH, "log_time").tolist() == [log for log, _ in expected["truth"]]
    assert get(topics.SIM_TRUTH, "axis_deg").tolist() == [t["axis_deg"] for _, t in expected["truth"]]
    assert get(topics.SIM_TRUTH, "seq").tolist() == [t["seq"] for _, t in expected["truth"]]
    assert get(topics.SERIAL_STATUS, "gain").tolist() == [1.5]
    assert get(topics.SERIAL_STATUS, "uptime_s").tolist() == [1]


def test_npz_holds_every_topic_as_flat_arrays(recording, tmp_path):
    path, expected = recording
    out = export(path, "npz", tmp_path / "x.npz")
    with np.load(out) as z:                                # no pickles: loads with allow_pickle=False
        data = {k: z[k] for k in z.files}
    _check_arrays(lambda topic, name: data[f"{topic.strip('/').replace('/', '_')}_{name}"], expected)
    assert "serial_cells_axis_deg" in data and "camera_flow_values" in data
    assert json.loads(str(data["metadata"])) == {"session": SESSION}
    units = json.loads(str(data["units"]))
    assert units["serial_cells_axis_deg"] == "deg" and units["serial_cells_log_time"] == "ns"
    assert data["cell_names"].tolist() == list(CELL_NAMES)
    assert json.loads(str(data["link_stats_json"][0])) == {"links": {"udp": {"frames": 11}}}
    assert json.loads(str(data["info"]))["complete"] is True


def test_hdf5_has_a_group_per_topic_with_units_and_the_session_metadata(recording, tmp_path):
    path, expected = recording
    out = export(path, "hdf5", tmp_path / "x.h5")
    with h5py.File(out, "r") as f:
        _check_arrays(lambda topic, name: f[f"{topic}/{name}"][()], expected)
        assert f["/serial/cells/axis_deg"].attrs["units"] == "deg"
        assert f["/serial/cells/rate_dps"].attrs["units"] == "deg/s"
        assert f["/camera/image/publish_time"].attrs["units"] == "ns"
        assert list(f["/serial/cells/dendrites"].attrs["columns"]) == list(CELL_NAMES)
        assert json.loads(f.attrs["metadata"]) == {"session": SESSION}
        assert bool(f.attrs["complete"]) is True
        assert json.loads(f["/link/stats/json"][0].decode()) == {"links": {"udp": {"frames": 11}}}
    default = path.with_suffix(".h5")
    assert not default.exists()                       # the explicit out was used


def test_a_change_of_flow_stride_pads_the_coarser_flows_and_bad_messages_are_skipped(tmp_path):
    path = tmp_path / "stride.mcap"
    expected = write_recording(path, n_cells=30, n_raw=4, jpeg=False, stride_of=lambda k: 8 if k < 2 else 4,
                               corrupt=True)
    with np.load(export(path, "npz")) as z:
        values, h, w = z["camera_flow_values"], z["camera_flow_h"], z["camera_flow_w"]
        assert values.shape == (4, 2, 60, 60)
        assert z["camera_flow_stride"].tolist() == [8, 8, 4, 4] and h.tolist() == [30, 30, 60, 60]
        for k, f in enumerate(expected["frames"]):
            np.testing.assert_array_equal(values[k, :, :h[k], :w[k]], f["flow"])
        assert np.isnan(values[0, :, 30:, :]).all() and np.isnan(values[0, :, :, 30:]).all()
        assert len(z["serial_cells_seq"]) == 30
        assert json.loads(str(z["info"]))["skipped_messages"] == 2
    _, rows = _read_csv(export(path, "csv"))
    assert len(rows) == 30
    cap = cv2.VideoCapture(str(export(path, "mp4")))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 4
    cap.release()


# --- MP4 ----------------------------------------------------------------------------------------

def test_mp4_has_one_upscaled_frame_per_camera_image(recording, tmp_path):
    path, expected = recording
    out = export(path, "mp4", tmp_path / "x.mp4")
    cap = cv2.VideoCapture(str(out))
    try:
        assert cap.isOpened()
        assert int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)) == 720 and int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)) == 720
        assert cap.get(cv2.CAP_PROP_FPS) == pytest.approx(1e6 / FRAME_US, rel=0.01)
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == len(expected["frames"])
        frames = []
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            frames.append(frame)
    finally:
        cap.release()
    assert len(frames) == len(expected["frames"])
    # the image is there (3x nearest upscale, lossy codec), and arrows colour the frames with flow
    first = cv2.cvtColor(frames[0], cv2.COLOR_BGR2GRAY)[60:, :].astype(float)
    source = np.kron(expected["frames"][0]["pixels"], np.ones((3, 3)))[60:, :]
    assert np.corrcoef(first.ravel(), source.ravel())[0, 1] > 0.5
    hsv = [cv2.cvtColor(f, cv2.COLOR_BGR2HSV) for f in frames]
    coloured = [float(((h[..., 1] > 150) & (h[..., 2] > 100)).mean()) for h in hsv]
    assert min(coloured[:-1]) > 0.005 and coloured[-1] < 0.0005   # the JPEG frame has no flow: no arrows


# --- truncated recordings -----------------------------------------------------------------------

def test_a_recording_cut_in_the_middle_exports_what_it_holds(tmp_path):
    full = tmp_path / "full.mcap"
    expected = write_recording(full, chunk_size=32 * 1024, finish=False)
    cut = tmp_path / "cut.mcap"
    data = full.read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    s = scan(cut)
    held = {}
    for msg in s:
        held[msg.topic] = held.get(msg.topic, 0) + 1
    assert not s.complete and 0 < held[topics.SERIAL_CELLS] < N_CELLS and 0 < held[topics.CAMERA_IMAGE] < N_RAW

    _, rows = _read_csv(export(cut, "csv"))
    assert len(rows) == held[topics.SERIAL_CELLS]
    assert [int(r[2]) for r in rows] == [r.seq for r in expected["serial"][:len(rows)]]
    with np.load(export(cut, "npz")) as z:
        assert len(z["serial_cells_seq"]) == held[topics.SERIAL_CELLS]
        np.testing.assert_array_equal(z["camera_image_pixels"],
                                      [f["pixels"] for f in expected["frames"][:held[topics.CAMERA_IMAGE]]])
        assert json.loads(str(z["info"]))["complete"] is False
    with h5py.File(export(cut, "hdf5"), "r") as f:
        assert f["/camera/image/pixels"].shape[0] == held[topics.CAMERA_IMAGE]
        assert f["/camera/flow/values"].shape[0] == held[topics.CAMERA_FLOW]
        assert bool(f.attrs["complete"]) is False
    cap = cv2.VideoCapture(str(export(cut, "mp4")))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == held[topics.CAMERA_IMAGE]
    cap.release()


# --- errors and progress ------------------------------------------------------------------------

def test_bad_format_or_input_raise_one_clear_value_error(recording, tmp_path):
    path, _ = recording
    with pytest.raises(ValueError, match="unknown export format 'xls'; choose one of csv, hdf5, npz, mp4"):
        export(path, "xls")
    with pytest.raises(ValueError, match="no such recording"):
        export(tmp_path / "missing.mcap", "csv")
    with pytest.raises(ValueError, match="is a directory"):
        export(tmp_path, "npz")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file at all" * 10)
    with pytest.raises(ValueError, match="not a readable MCAP recording"):
        export(junk, "hdf5")
    with pytest.raises(ValueError, match="does not exist"):
        export(path, "csv", tmp_path / "no" / "such" / "folder.csv")
    (tmp_path / "adir.npz").mkdir()
    with pytest.raises(ValueError, match="is a directory"):
        export(path, "npz", tmp_path / "adir.npz")


def test_a_recording_without_the_needed_topic_is_refused(tmp_path):
    frames_only = tmp_path / "frames.mcap"
    write_recording(frames_only, n_cells=0, n_raw=2, jpeg=False, n_truth=0)
    with pytest.raises(ValueError, match="no /serial/cells messages"):
        export(frames_only, "csv")
    cells_only = tmp_path / "cells.mcap"
    write_recording(cells_only, n_cells=20, n_raw=0, jpeg=False)
    with pytest.raises(ValueError, match="no /camera/image messages"):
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


def test_text_progress_draws_a_throttled_bar_ending_in_a_newline(recording, tmp_path):
    stream = io.StringIO()
    bar = text_progress(stream)
    for done in range(2001):
        bar(done, 2000)
    text = stream.getvalue()
    assert text.endswith("100 %\n") and text.count("\n") == 1
    assert 2 <= text.count("\r") <= 5                    # 10 updates/s at most, not 2,000
    assert "[" + "#" * 30 + "]" in text

    stream = io.StringIO()
    path, _ = recording
    export(path, "csv", tmp_path / "c.csv", progress=text_progress(stream))
    last = stream.getvalue().split("\r")[-1]
    assert last.startswith("export csv [###") and last.endswith("100 %\n")
