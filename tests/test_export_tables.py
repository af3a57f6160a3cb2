"""The tabular exports as other tools read them (issue 29): every recording `record` writes exports,
the MAVLink-only one too; every numeric column has its unit in one style (the cells their full scale
too); integers stay integers; the flags come as named booleans; Parquet for pandas, polars, DuckDB;
the HDF5 file loads into pandas by the documented snippet; the annotations take their text's bytes."""

from __future__ import annotations

import csv
import json
import os
import re
import socket
import time
import zipfile
from pathlib import Path
from types import MappingProxyType

import h5py
import numpy as np
import pytest
from mcap.writer import Writer

from groundstation import topics
from groundstation.recording.export import export
from groundstation.recording.mcap_io import scan
from groundstation.recording.recorder import Recorder
from groundstation.topics import columns
from sensor_core import fixedpoint
from sensor_core.geometry import CELL_NAMES
from sensor_core.gradient import SUM_NAMES
from transports import codecs, icd
from transports.codecs import CellsRecord, EstimateRecord
from transports.mavlink_io import MavlinkMessage, mavlink_message_class

from support import start_mavlink_recorder
from test_export import record_session, run_cli

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink2  # noqa: E402

IMU = topics.mavlink_topic("HIGHRES_IMU")
BEAT = topics.mavlink_topic("HEARTBEAT")
BIG_USEC = 2**53 + 1                    # not a float64: an integer stored as a float loses its last bit
TABLE_FORMATS = ("csv", "npz", "hdf5", "parquet")


def _imu_fields(k: int) -> dict:
    return {"time_usec": BIG_USEC + 5000 * k, "xacc": 0.0, "yacc": 0.0, "zacc": -9.8, "xgyro": 0.01 * k,
            "ygyro": -0.02, "zgyro": float("nan"), "xmag": 0.0, "ymag": 0.0, "zmag": 0.0, "abs_pressure": 1013.0,
            "diff_pressure": 0.0, "pressure_alt": 10.0, "temperature": 25.0, "fields_updated": 0x3F + k, "id": 0}


def _beat_fields(k: int) -> dict:
    return {"type": 2, "autopilot": 12, "base_mode": 81, "custom_mode": 2**32 - 1 - k, "system_status": 4,
            "mavlink_version": 3}


def record_mavlink_only(path, n: int = 20, with_cells: bool = False) -> None:
    """What `record --mavlink` writes: the flight controller's messages and nothing of the sensor
    (`with_cells`: and one serial record, as `record --simulate --mavlink` writes)."""
    recorder = Recorder(path, None)
    if with_cells:
        recorder.offer(topics.SERIAL_CELLS, CellsRecord(1, 2, 0, 3, (0.0,) * 13, (0.0,) * 10, 1.0, 2.0), 0.5)
    for k in range(n):
        t = 1.0 + k / 100
        for name, msg_id, fields in (("HIGHRES_IMU", 105, _imu_fields(k)), ("HEARTBEAT", 0, _beat_fields(k))):
            m = MavlinkMessage(name, msg_id, MappingProxyType(fields), 1, 1, k)
            recorder.offer(topics.topic_of(m), m, t)
    assert recorder.stop() is None


@pytest.fixture(scope="module")
def mavlink_only(tmp_path_factory):
    path = tmp_path_factory.mktemp("fc") / "fc.mcap"
    record_mavlink_only(path)
    return path


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "session.mcap"
    return path, record_session(path, link_stats=True)


class _Exports(dict):
    """The session exported to a format when a test first asks for it: exported[fmt] is its path."""

    def __init__(self, path, folder):
        super().__init__()
        self.path, self.folder = path, folder

    def __missing__(self, fmt):
        name = {"csv": "s.csv", "npz": "s.npz", "hdf5": "s.h5", "parquet": "s_pq"}[fmt]
        self[fmt] = export(self.path, fmt, self.folder / name)
        return self[fmt]


@pytest.fixture(scope="module")
def exported(session, tmp_path_factory):
    return _Exports(session[0], tmp_path_factory.mktemp("out"))


def _read_csv(path) -> tuple[list[str], list[list[str]]]:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    return rows[0], rows[1:]


def _numeric(dtype) -> bool:
    return np.issubdtype(dtype, np.number)


# --- 1. every recording exports ---------------------------------------------------------------------

def test_a_mavlink_only_recording_exports_to_every_table_format(mavlink_only, tmp_path, capsys):
    out = export(mavlink_only, "csv", tmp_path / "fc.csv")
    # no serial cells: no fc.csv, the flight controller's files beside it, the first one returned
    assert not (tmp_path / "fc.csv").exists()
    assert sorted(p.name for p in tmp_path.glob("*.csv")) == ["fc.mavlink.HEARTBEAT.csv", "fc.mavlink.HIGHRES_IMU.csv"]
    assert out == tmp_path / "fc.mavlink.HEARTBEAT.csv" or out == tmp_path / "fc.mavlink.HIGHRES_IMU.csv"
    header, rows = _read_csv(tmp_path / "fc.mavlink.HIGHRES_IMU.csv")
    assert len(rows) == 20 and int(rows[3][header.index("time_usec [us]")]) == BIG_USEC + 15000
    with np.load(export(mavlink_only, "npz", tmp_path / "fc.npz")) as z:
        assert z["mavlink_HIGHRES_IMU_xgyro"][7] == pytest.approx(0.07)
        assert len(z["mavlink_HEARTBEAT_custom_mode"]) == 20
    with h5py.File(export(mavlink_only, "hdf5", tmp_path / "fc.h5")) as f:
        assert f[IMU].attrs["messages"] == 20 and f[BEAT]["type"][()].tolist() == [2] * 20
    pq = pytest.importorskip("pyarrow.parquet")
    folder = export(mavlink_only, "parquet", tmp_path / "fc_parquet")
    assert sorted(p.name for p in folder.iterdir()) == ["mavlink_HEARTBEAT.parquet", "mavlink_HIGHRES_IMU.parquet"]
    assert pq.read_table(folder / "mavlink_HIGHRES_IMU.parquet").num_rows == 20
    for fmt in TABLE_FORMATS:                       # and from the command line
        code, stdout, stderr = run_cli(["export", str(mavlink_only), "--to", fmt, "--out",
                                        str(tmp_path / f"cli.{fmt}")], capsys)
        assert code == 0 and stdout.startswith("wrote "), (fmt, stderr)


def _text_only(path) -> None:
    """A recording that holds JSON text only (the link stats): nothing a table export has columns for."""
    with open(path, "wb") as fh:
        w = Writer(fh)
        w.start(profile="", library="test_export_tables")
        sid = w.register_schema("vs.LinkStats", "jsonschema", b"{}")
        ch = w.register_channel(topics.LINK_STATS, "json", sid)
        w.add_message(ch, log_time=1, publish_time=1, data=b'{"links":{}}', sequence=0)
        w.finish()


def test_a_recording_with_nothing_to_tabulate_is_refused_with_one_sentence_and_status_2(tmp_path, capsys):
    path = tmp_path / "text.mcap"
    _text_only(path)
    for fmt in TABLE_FORMATS:
        code, stdout, stderr = run_cli(["export", str(path), "--to", fmt], capsys)
        assert (code, stdout) == (2, "") and stderr.count("\n") == 1 and "holds no" in stderr, (fmt, stderr)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["text.mcap"]      # nothing written, nothing left


# --- 2. units, in one style ---------------------------------------------------------------------------

def _all_specs() -> list[columns.ExportSpec]:
    specs = [s.export for s in topics.SPECS if isinstance(s.export, columns.ExportSpec)]
    names = sorted(cls.msgname for cls in mavlink2.mavlink_map.values())
    return specs + [k for k in map(columns.mavlink, names) if k is not None]


def test_every_numeric_column_of_every_table_has_a_unit():
    specs = _all_specs()
    assert len(specs) > 200                        # the sensor's tables and every MAVLink message's
    for spec in specs:
        for name, (dtype, tail, unit) in spec.columns.items():
            if _numeric(np.dtype(dtype)):
                units = unit if isinstance(unit, tuple) else (unit,)
                assert all(isinstance(u, str) and u for u in units) and len(units) in (1, tail[0] if tail else 1), \
                    name


def test_the_csv_headers_name_every_unit_one_way(exported, session):
    path, _ = session
    files = sorted(exported["csv"].parent.glob("s*.csv"))
    assert [p.name for p in files] == ["s.camera0.csv", "s.csv"]
    for p in files:
        header, _ = _read_csv(p)
        assert header[:2] == ["log_time [s]", "publish_time [s]"]
        assert "axis_deg [deg]" in header and "rate_dps [deg/s]" in header and "t_us [us]" in header
        assert "VS1 [cell unit]" in header and "axon_VS10 [cell unit]" in header
        assert not any(h.endswith("_s") for h in header)          # the old second style: log_time_s
    imu = topics.export_of(IMU).csv_header()
    assert "xgyro [rad/s]" in imu and "fields_updated" in imu      # a bit mask: unit 1, no brackets
    can = columns.CAN_CELLS.csv_header()
    assert can[-len(SUM_NAMES):][0] == "sum_m_xx [(log unit/deg)^2]" and can[-1] == "sum_n_ll [log unit^2]"


def test_every_numeric_dataset_and_array_has_its_unit_in_hdf5_npz_and_parquet(exported):
    with h5py.File(exported["hdf5"]) as f:
        datasets = []
        f.visititems(lambda name, obj: datasets.append((name, obj)) if isinstance(obj, h5py.Dataset) else None)
        numeric = [(name, d) for name, d in datasets if _numeric(d.dtype)]
        assert len(numeric) >= 60
        assert [name for name, d in numeric if "units" not in d.attrs] == []
        assert f["serial/cells/seq"].attrs["units"] == "1" and f["serial/cells/t_us"].attrs["units"] == "us"
        assert f["serial/status/mean_pixel"].attrs["units"] == "8-bit grey level"
    with np.load(exported["npz"]) as z:
        units = json.loads(str(z["units"]))
        arrays = [k for k in z.files if k not in ("metadata", "units", "attributes", "cell_names", "info")
                  and not k.endswith(("_utf8", "_offsets")) and _numeric(z[k].dtype)]
        assert [k for k in arrays if k not in units] == []
        assert units["serial_cells_dendrites"] == "cell unit" and units["serial_cells_seq"] == "1"
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq
    for p in sorted(exported["parquet"].iterdir()):
        schema = pq.read_schema(p)
        for fld in schema:
            if pa.types.is_integer(fld.type) or pa.types.is_floating(fld.type):
                assert fld.metadata and b"units" in fld.metadata, (p.name, fld.name)


def test_the_cell_values_carry_their_full_scale_which_the_wire_saturates_at(exported):
    low, high = fixedpoint.ACC_MIN / icd.CELL_SCALE, fixedpoint.ACC_MAX / icd.CELL_SCALE
    # a cell far beyond full scale crosses the fixed-point cell fields (serial CELLS v1, CAN) as the full scale
    huge = CellsRecord(1, 2, 0, 3, (1e12,) + (0.0,) * 12, (-1e12,) + (0.0,) * 9, 1.0, 2.0)
    decoded, = codecs.SerialDecoder().feed(codecs.encode_cells(huge, 1))
    assert (decoded.dendrites[0], decoded.axon[0]) == (high, low)
    can = codecs.CanDecoder()
    got = [c for aid, data in codecs.CanCellFrame(0, 1, huge.dendrites).encode() for c in can.feed(aid, data, 0.0)]
    assert got[0].dendrites[0] == high
    with h5py.File(exported["hdf5"]) as f:
        for name in ("serial/cells/dendrites", "serial/cells/axon", "camera/0/cells/dendrites"):
            assert f[name].attrs["units"] == "cell unit"
            assert f[name].attrs["full_scale"].tolist() == [low, high]
            assert f[name].attrs["resolution"] == 1 / icd.CELL_SCALE
    with np.load(exported["npz"]) as z:
        attributes = json.loads(str(z["attributes"]))
        assert attributes["serial_cells_axon"]["full_scale"] == [low, high]
        assert attributes["serial_cells_dendrites"]["columns"][10:] == ["HSN", "HSE", "HSS"]
    pq = pytest.importorskip("pyarrow.parquet")
    meta = pq.read_schema(exported["parquet"] / "serial_cells.parquet").field("HSE").metadata
    assert meta[b"units"] == b"cell unit" and json.loads(meta[b"full_scale"]) == [low, high]


def test_the_gradient_sums_carry_a_unit_each_and_their_resolution(tmp_path):
    from transports.codecs import CellsFromCan
    recorder = Recorder(tmp_path / "can.mcap", None)
    sums = tuple(float(k) / 2**14 for k in range(1, 12))
    m = CellsFromCan(1, 7, tuple(float(k) for k in range(13)), 1.0, sums)
    recorder.offer(topics.topic_of(m), m, 1.0)
    assert recorder.stop() is None
    with h5py.File(export(tmp_path / "can.mcap", "hdf5")) as f:
        d = f["can/1/cells/sums"]
        assert d[0].tolist() == list(sums)
        assert list(d.attrs["units"]) == ["(log unit/deg)^2"] * 6 + ["log unit^2/(deg*frame)"] * 3 + \
            ["(log unit/frame)^2", "log unit^2"]
        assert d.attrs["resolution"] == 2.0 ** -14 and list(d.attrs["columns"]) == list(SUM_NAMES)


# --- 3. integers stay integers ------------------------------------------------------------------------

def test_mavlink_integer_fields_stay_integers_in_every_format(tmp_path):
    mavlink_only = tmp_path / "fc.mcap"
    record_mavlink_only(mavlink_only, with_cells=True)
    cls = mavlink_message_class("HIGHRES_IMU")
    assert dict(zip(cls.fieldnames, cls.fieldtypes))["time_usec"] == "uint64_t"
    times = [BIG_USEC + 5000 * k for k in range(20)]
    with np.load(export(mavlink_only, "npz", tmp_path / "fc.npz")) as z:
        assert z["mavlink_HIGHRES_IMU_time_usec"].dtype == np.uint64
        assert z["mavlink_HIGHRES_IMU_time_usec"].tolist() == times
        assert z["mavlink_HIGHRES_IMU_fields_updated"].dtype == np.uint16
        assert z["mavlink_HEARTBEAT_custom_mode"].dtype == np.uint32
        assert z["mavlink_HEARTBEAT_custom_mode"][0] == 2**32 - 1
        assert z["mavlink_HIGHRES_IMU_xgyro"].dtype == np.float64
    with h5py.File(export(mavlink_only, "hdf5", tmp_path / "fc.h5")) as f:
        assert f[IMU]["time_usec"].dtype == np.uint64 and f[IMU]["time_usec"][()].tolist() == times
        assert f[BEAT]["mavlink_version"].dtype == np.uint8
    pq = pytest.importorskip("pyarrow.parquet")
    table = pq.read_table(export(mavlink_only, "parquet", tmp_path / "fc_parquet") / "mavlink_HIGHRES_IMU.parquet")
    assert str(table.schema.field("time_usec").type) == "uint64"
    assert table.column("time_usec").to_pylist() == times


# --- 4. the flags as named booleans -----------------------------------------------------------------

FLAG_NAMES = {"flag_axis_valid": icd.FLAG_AXIS_VALID, "flag_rate_valid": icd.FLAG_RATE_VALID,
              "flag_rate_saturated": icd.FLAG_RATE_SATURATED, "flag_gain_at_limit": icd.FLAG_GAIN_AT_LIMIT,
              "flag_translation": icd.FLAG_TRANSLATION}


def test_the_flags_are_also_named_boolean_columns(tmp_path):
    records = [CellsRecord(k, 100 * k, 0, k % 32, (0.0,) * 13, (0.0,) * 10, 1.0, 2.0) for k in range(32)]
    estimates = [EstimateRecord(k, 100 * k, k % 32, 0b01, 1, 3.0, 4.0) for k in range(32)]
    recorder = Recorder(tmp_path / "f.mcap", None)
    for k, (r, e) in enumerate(zip(records, estimates)):
        recorder.offer(topics.SERIAL_CELLS, r, 1.0 + k / 256)
        recorder.offer(topics.SERIAL_ESTIMATE, e, 1.0 + k / 256)
    assert recorder.stop() is None
    path = tmp_path / "f.mcap"
    header, rows = _read_csv(export(path, "csv"))
    assert header[-5:] == list(FLAG_NAMES) and header.index("flags") == 7     # the columns before stay put
    for row, r in zip(rows, records):
        assert [v == "True" for v in row[-5:]] == [bool(r.flags & bit) for bit in FLAG_NAMES.values()]
    est_header, est_rows = _read_csv(path.with_name("f.estimate.csv"))
    assert est_header[-5:] == list(FLAG_NAMES) and [r[-5] for r in est_rows[:2]] == ["False", "True"]
    with h5py.File(export(path, "hdf5")) as f:
        for name, bit in FLAG_NAMES.items():
            d = f["serial/cells"][name]
            assert d.dtype == np.bool_ and d.attrs["bit"] == bit and d.attrs["of"] == "flags"
            assert d[()].tolist() == [bool(r.flags & bit) for r in records]
    with np.load(export(path, "npz")) as z:
        assert z["serial_estimate_flag_translation"].tolist() == [bool(e.flags & 0x10) for e in estimates]


# --- 5. Parquet ----------------------------------------------------------------------------------------

def test_parquet_is_a_folder_of_a_file_per_topic_that_pandas_and_pyarrow_read(session, exported, tmp_path, capsys):
    pd = pytest.importorskip("pandas")
    path, expected = session
    folder = exported["parquet"]
    assert sorted(p.name for p in folder.iterdir()) == [
        "camera_0_annotations.parquet", "camera_0_cells.parquet", "camera_0_flow.parquet", "camera_0_image.parquet",
        "link_stats.parquet", "serial_cells.parquet", "serial_status.parquet", "sim_truth.parquet"]
    cells = pd.read_parquet(folder / "serial_cells.parquet")
    serial = expected["serial"]
    assert len(cells) == len(serial) and cells["seq"].tolist() == [r.seq for r in serial]
    assert cells["log_time"].tolist() == expected["serial_log"] and cells["seq"].dtype == np.int64
    np.testing.assert_array_equal(cells[list(CELL_NAMES)].to_numpy(), [r.dendrites for r in serial])
    np.testing.assert_array_equal(cells["axon_VS3"], [r.axon[2] for r in serial])
    np.testing.assert_array_equal(cells["axis_deg"], [r.axis_deg for r in serial])      # NaN where none
    assert cells["flag_axis_valid"].dtype == bool
    image = pd.read_parquet(folder / "camera_0_image.parquet")
    f0 = expected["frames"][0]
    pixels = np.frombuffer(image["pixels"][0], np.uint8).reshape(image["height"][0], image["width"][0])
    np.testing.assert_array_equal(pixels, f0["pixels"])
    flow = pd.read_parquet(folder / "camera_0_flow.parquet")
    values = np.frombuffer(flow["values"][0], "<f4").reshape(2, flow["h"][0], flow["w"][0])
    np.testing.assert_array_equal(values, f0["flow"].values)
    stats = pd.read_parquet(folder / "link_stats.parquet")
    assert [json.loads(t) for t in stats["json"]] == [{"links": {}, "recorder_dropped": 0}]

    import pyarrow.parquet as pq
    schema = pq.read_schema(folder / "serial_cells.parquet")
    assert schema.field("rate_dps").metadata[b"units"] == b"deg/s"
    assert schema.metadata[b"topic"] == topics.SERIAL_CELLS.encode()
    assert json.loads(schema.metadata[b"info"])["skipped_messages"] == 0

    code, stdout, _ = run_cli(["export", str(path), "--to", "parquet", "--out", str(folder)], capsys)
    assert (code, stdout) == (0, f"wrote {folder}\n")              # an earlier export's folder: replaced
    (tmp_path / "keep").mkdir()
    (tmp_path / "keep" / "notes.txt").write_text("mine")
    code, _, stderr = run_cli(["export", str(path), "--to", "parquet", "--out", str(tmp_path / "keep")], capsys)
    assert code == 2 and stderr.count("\n") == 1 and (tmp_path / "keep" / "notes.txt").read_text() == "mine"


def test_parquet_reads_in_duckdb_and_polars_where_they_are_installed(exported):
    folder = exported["parquet"]
    try:
        import duckdb
    except ImportError:
        duckdb = None
    try:
        import polars
    except ImportError:
        polars = None
    if duckdb is None and polars is None:
        pytest.skip("neither duckdb nor polars is installed (not dependencies of the project)")
    if duckdb is not None:
        n, = duckdb.sql(f"select count(*) from '{folder / 'serial_cells.parquet'}'").fetchone()
        assert n > 0
    if polars is not None:
        assert polars.read_parquet(folder / "serial_cells.parquet").height > 0


# --- 6. HDF5 into pandas ----------------------------------------------------------------------------

#: the page whose HDF5 section holds the snippet that loads a group into pandas
RECORDING_PAGE = Path(__file__).resolve().parents[1] / "docs" / "recording.md"


def _hdf5_snippet() -> str:
    """The python block of docs/recording.md that defines `hdf5_table`, as the page has it."""
    blocks = re.findall(r"^```python\n(.*?)^```$", RECORDING_PAGE.read_text(), flags=re.M | re.S)
    found = [block for block in blocks if "def hdf5_table(" in block]
    assert len(found) == 1, f"{RECORDING_PAGE.name} holds {len(found)} python blocks defining hdf5_table"
    return found[0]


def test_the_documented_snippet_loads_an_hdf5_group_into_pandas_where_read_hdf_cannot(exported, session, tmp_path,
                                                                                        monkeypatch):
    """docs/recording.md's snippet, run as the page writes it, in a folder where its `flight.h5` is
    this session's HDF5 export."""
    pd = pytest.importorskip("pandas")
    _, expected = session
    try:
        import tables  # noqa: F401  (PyTables: pandas' HDF5 layer, not a dependency of the project)
    except ImportError:
        with pytest.raises(ImportError):
            pd.read_hdf(exported["hdf5"], "/serial/cells")
    else:
        with pytest.raises((ValueError, TypeError, KeyError)):      # not the layout pandas' HDFStore writes
            pd.read_hdf(exported["hdf5"], "/serial/cells")
    snippet = _hdf5_snippet()
    assert 'hdf5_table("flight.h5", "/serial/cells")' in snippet
    (tmp_path / "flight.h5").symlink_to(exported["hdf5"])
    monkeypatch.chdir(tmp_path)
    scope = {}
    exec(compile(snippet, str(RECORDING_PAGE), "exec"), scope)
    cells = scope["cells"]
    serial = expected["serial"]
    assert len(cells) == len(serial) and cells["seq"].tolist() == [r.seq for r in serial]
    assert cells["dendrites_HSS"].tolist() == [r.dendrites[12] for r in serial]
    assert cells.attrs["units"]["axis_deg"] == "deg" and cells.attrs["units"]["axon_VS1"] == "cell unit"
    stats = scope["hdf5_table"](str(exported["hdf5"]), "/link/stats")
    assert json.loads(stats["json"][0]) == {"links": {}, "recorder_dropped": 0}


# --- 7. annotations, compactly ----------------------------------------------------------------------

def test_the_npz_holds_the_annotations_as_their_utf8_bytes_and_offsets(session, exported):
    path, _ = session
    texts = [m.data.decode() for m in scan(path, canonical=True) if m.topic == topics.annotations_topic(0)]
    assert len(texts) == 10 and len(set(map(len, texts))) > 1             # of different lengths
    with np.load(exported["npz"]) as z:
        data, offsets = z["camera_0_annotations_json_utf8"], z["camera_0_annotations_json_offsets"]
        assert data.dtype == np.uint8 and offsets.tolist()[0] == 0 and len(offsets) == len(texts) + 1
        assert [data[a:b].tobytes().decode() for a, b in zip(offsets[:-1], offsets[1:])] == texts
        # their bytes and nothing more: no padding to the longest, no 4 bytes a character
        assert data.nbytes == sum(len(t.encode()) for t in texts)
    with zipfile.ZipFile(exported["npz"]) as archive:      # and compressed in the archive, unlike the images
        member = archive.getinfo("camera_0_annotations_json_utf8.npy")
        assert member.compress_type == zipfile.ZIP_DEFLATED and member.compress_size < data.nbytes / 3
        assert archive.getinfo("camera_0_image_pixels.npy").compress_type == zipfile.ZIP_STORED


# --- a real `record --mavlink`, exported ----------------------------------------------------------

@pytest.mark.process
def test_what_record_mavlink_writes_exports_to_every_table_format(tmp_path):
    out = tmp_path / "fc.mcap"
    recorder, port = start_mavlink_recorder(out)
    try:
        time.sleep(0.5)                          # the worker opens its connection after the bind
        mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        for i in range(300):
            sock.sendto(mav.highres_imu_encode(BIG_USEC + i, 0.1 * i, 0, -9.81, 0, 0, 0, 0, 0, 0, 1013.0, 0, 0, 25.0,
                                               0x3F).pack(mav), ("127.0.0.1", port))
            time.sleep(0.005)
        time.sleep(1.0)
    finally:
        recorder.terminate()
        _, err = recorder.communicate(timeout=30)
    assert recorder.returncode == 0, err
    n = sum(1 for m in scan(out) if m.topic == IMU)
    assert n > 0 and not any(m.topic == topics.SERIAL_CELLS for m in scan(out))
    header, rows = _read_csv(export(out, "csv", tmp_path / "fc.csv"))
    assert len(rows) == n and "xgyro [rad/s]" in header
    with np.load(export(out, "npz")) as z:
        usec = z["mavlink_HIGHRES_IMU_time_usec"]
        assert usec.dtype == np.uint64 and usec[0] >= BIG_USEC
    with h5py.File(export(out, "hdf5")) as f:
        assert f[IMU]["time_usec"].shape == (n,)
    folder = export(out, "parquet")
    assert (folder / "mavlink_HIGHRES_IMU.parquet").is_file()
