"""How a recorded topic comes out of `groundstation.recording.export`: its columns, in row order, each
with its dtype, trailing shape and units, and the function that makes a row of a recorded message.
A topic's `TopicSpec.export` holds one `ExportSpec`; the exporters (CSV, HDF5, npz) read nothing
else. No Qt, no I/O: a row is made of a recorded message's `data`, `log_time` and `publish_time`.

Units, in one style for every format: each numeric column has one (`UNIT_ONE`, "1", for the
dimensionless: counts, indices, bit fields, ratios), or one per element (the gradient sums). The CSV
header names it after the column, `name [unit]` (none for "1"); HDF5 datasets carry it as the
attribute `units`, the npz in its `units` JSON, Parquet as the field metadata `units`. The cell
values (dendrites, axon terminals) are in cell units (raw / CELL_SCALE) and carry their full scale
(`CELL_FULL_SCALE`: the ICD's fixed-point cell value, i32 raw / CELL_SCALE, where the FPGA saturates
the dendrites; the ARM's axon terminals are clipped to it by serial CELLS v1 only) and resolution;
the gradient sums their resolution (they never saturate). `attributes(name)` gives what a format writes beside a column.
The flags are also given as named boolean columns, one per bit (`FLAG_BITS`, from the ICD's names).

The serial records are stamped on the session's time line (`stamped`): their row takes the
exporter's `SensorClocks`, which unwraps the u32 t_us of a file of an earlier release the way the
station does (`transports.sensor_time`); this release's files carry the stamp.
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import dataclass
from typing import Callable, Mapping

import numpy as np

from sensor_core import fixedpoint
from sensor_core.geometry import CELL_NAMES
from sensor_core.gradient import SUM_NAMES, SUM_UNITS
from transports import icd
from transports.mavlink_io import mavlink_message_class
from transports.sensor_time import SensorClocks

from .codec import (_nan, decode_can_cells, decode_serial_cells, decode_serial_estimate, decode_serial_status,
                    decode_truth)

#: a column: (dtype, trailing shape, units: a str, a tuple of one per element, or None for the
#: non-numeric: booleans and text)
Column = tuple[object, tuple, "str | tuple[str, ...] | None"]

#: the unit of the dimensionless: counts, indices, bit fields, ratios (UDUNITS' "1")
UNIT_ONE = "1"
#: the cells' unit (docs/icd.md 1.2): a cell value is the wire's raw / CELL_SCALE
CELL_UNIT = "cell unit"
#: the cell values' full scale, in cell units: the range of the ICD's fixed-point cell value (i32 raw / 128,
#: serial CELLS v1 and CAN), where the FPGA saturates its dendrites (sensor_core.integration)
CELL_FULL_SCALE = (fixedpoint.ACC_MIN / icd.CELL_SCALE, fixedpoint.ACC_MAX / icd.CELL_SCALE)
CELL_RESOLUTION = 1 / icd.CELL_SCALE
#: the gradient sums add products of two Q10.7 values exactly: multiples of this, in wide accumulators
SUM_RESOLUTION = CELL_RESOLUTION ** 2
#: the bits of a CELLS or ESTIMATE record's flags (docs/icd.md 2.3, 7.2, 7.5): a boolean column each, named
#: after its constant (FLAG_AXIS_VALID -> flag_axis_valid)
FLAG_BITS = dict(sorted(((name.lower(), bit) for name, bit in vars(icd).items() if name.startswith("FLAG_")),
                        key=lambda item: item[1]))

AXON_NAMES = tuple(f"axon_{name}" for name in CELL_NAMES[:icd.N_AXON])
#: the CSV's names of the array columns' elements (others: "<column>[i]")
CSV_ELEMENT_NAMES = {"dendrites": CELL_NAMES, "axon": AXON_NAMES, "sums": tuple(f"sum_{n}" for n in SUM_NAMES)}
#: the CSV's time columns are in seconds
CSV_SECONDS = ("log_time", "publish_time")
#: what a format writes beside a column, besides its units
_CELL_ATTRIBUTES = {"full_scale": list(CELL_FULL_SCALE), "resolution": CELL_RESOLUTION}
COLUMN_ATTRIBUTES = {"dendrites": {**_CELL_ATTRIBUTES, "columns": list(CELL_NAMES[:icd.N_DENDRITES])},
                     "axon": {**_CELL_ATTRIBUTES, "columns": list(CELL_NAMES[:icd.N_AXON])},
                     "sums": {"resolution": SUM_RESOLUTION, "full_scale": None, "columns": list(SUM_NAMES)},
                     **{name: {"bit": bit, "of": "flags"} for name, bit in FLAG_BITS.items()}}


@dataclass(frozen=True, eq=False)
class ExportSpec:
    """A topic's table in an export: `columns` in row order (name -> (dtype, trailing shape, units));
    `row(message, clocks)` -> a tuple of them (None: images and flows, which the exporters decode into
    their big per-frame array `big`, of units `big_units`); `csv`: the suffix of its CSV file beside
    the export's (`""`: the export's own file, `".camera{camera}"`: a pattern of the topic's fields;
    None: not in the CSV export); `csv_row(message)`, when the CSV's cells are not the row's (MAVLink
    keeps the JSON's own numbers); `text`: a topic's JSON text, no data of its own (an export needs
    a table that is not)."""

    columns: Mapping[str, Column]
    row: Callable | None = None
    big: str = ""
    big_units: str = ""
    csv: str | None = None
    csv_row: Callable | None = None
    text: bool = False

    def units(self) -> dict[str, str | list[str]]:
        """column -> units of the columns that have them (a list for one per element; and of the big array)."""
        u = {name: list(unit) if isinstance(unit, tuple) else unit for name, (_, _, unit) in self.columns.items()
             if unit}
        if self.big:
            u[self.big] = self.big_units
        return u

    def attributes(self, name: str) -> dict:
        """What a format writes beside a column: its units and, for some, their full scale, resolution,
        element names, flag bit (`COLUMN_ATTRIBUTES`)."""
        units = self.units().get(name)
        extra = {k: v for k, v in COLUMN_ATTRIBUTES.get(name, {}).items() if v is not None}
        if "columns" in extra and name in self.columns:
            extra["columns"] = extra["columns"][:self.columns[name][1][0]]
        return {**({"units": units} if units else {}), **extra}

    def element_names(self) -> list[tuple[str, str | None]]:
        """(name, units) of each scalar column of the flat table (CSV, Parquet): an array column spread over
        its elements (dendrites as VS1.., axon as axon_VS1.., sums as sum_m_xx.., others as name[i])."""
        flat: list[tuple[str, str | None]] = []
        for name, (_, tail, unit) in self.columns.items():
            if not tail:
                flat.append((name, unit))
                continue
            names = CSV_ELEMENT_NAMES[name][:tail[0]] if name in CSV_ELEMENT_NAMES \
                else [f"{name}[{i}]" for i in range(tail[0])]
            units = unit if isinstance(unit, tuple) else (unit,) * tail[0]
            flat += zip(names, units)
        return flat

    def csv_header(self) -> tuple[str, ...]:
        """`name [unit]` (none for UNIT_ONE and the non-numeric); the times in seconds."""
        return tuple(f"{name} [s]" if name in CSV_SECONDS else f"{name} [{unit}]" if unit and unit != UNIT_ONE
                     else name for name, unit in self.element_names())


def _floats(values, n: int) -> list[float]:
    if len(values) != n:
        raise ValueError(f"expected {n} values, got {len(values)}")
    return [_nan(v) for v in values]


TIMES = {"log_time": (np.int64, (), "ns"), "publish_time": (np.int64, (), "ns")}
_DENDRITES = {"dendrites": (np.float64, (icd.N_DENDRITES,), CELL_UNIT)}
_CELL_VALUES = {**_DENDRITES, "axon": (np.float64, (icd.N_AXON,), CELL_UNIT)}
_ESTIMATE = {"axis_deg": (np.float64, (), "deg"), "rate_dps": (np.float64, (), "deg/s")}
#: the unwrapped sensor time beside the wire's u32 t_us (transports.sensor_time), and the boot
_UNWRAPPED = {"t_us_unwrapped": (np.int64, (), "us"), "epoch": (np.int32, (), UNIT_ONE)}
_SEQ = {"seq": (np.int64, (), UNIT_ONE)}
_T_US = {"t_us": (np.int64, (), "us")}
_FLAGS = {"flags": (np.uint8, (), UNIT_ONE)}
#: the flags' bits, as booleans (at the end of the table: the CSV's columns before them stay where they were)
_FLAG_COLUMNS = {name: (np.bool_, (), None) for name in FLAG_BITS}
_GREY = "8-bit grey level"


def _flag_bits(flags: int) -> tuple[bool, ...]:
    return tuple(bool(flags & bit) for bit in FLAG_BITS.values())


def _stamped(record, msg, clocks: SensorClocks):
    """(record, its SensorTime, publish_time ns on the session's time line): the stamp the file holds,
    or (a file of an earlier release) the one the hub would have given it from its receive time."""
    record = clocks.stamp(record, msg.log_time / 1e9)
    return record, record.sensor_time, record.sensor_time.t_us * 1000


def _row_serial_cells(msg, clocks: SensorClocks) -> tuple:
    r, st, publish = _stamped(decode_serial_cells(msg.data), msg, clocks)
    return (msg.log_time, publish, r.seq, r.t_us, st.t_us, st.epoch, r.camera, r.flags, r.axis_deg, r.rate_dps,
            _floats(r.dendrites, icd.N_DENDRITES), _floats(r.axon, icd.N_AXON), *_flag_bits(r.flags))


def _row_camera_cells(msg, clocks=None) -> tuple:
    d = json.loads(msg.data)
    return (msg.log_time, msg.publish_time, int(d["frame_id"]), int(d["seq"]), int(d["t_us"]),
            _nan(d["axis_deg"]), _nan(d["rate_dps"]),
            _floats(d["dendrites"], icd.N_DENDRITES), _floats(d["axon"], icd.N_AXON))


def _row_estimate(msg, clocks: SensorClocks) -> tuple:
    r, st, publish = _stamped(decode_serial_estimate(msg.data), msg, clocks)
    return (msg.log_time, publish, r.seq, r.t_us, st.t_us, st.epoch, r.flags, r.cameras, r.n_cameras, r.axis_deg,
            r.rate_dps, *_flag_bits(r.flags))


def _row_status(msg, clocks: SensorClocks) -> tuple:
    # a first-release status has no camera: camera 0's
    r, st, publish = _stamped(decode_serial_status(msg.data), msg, clocks)
    return (msg.log_time, publish, r.seq, r.t_us, st.t_us, st.epoch, r.camera, r.gain, float(r.exposure_us),
            r.mean_pixel, r.can_errors, r.uptime_s)


def _row_truth(msg, clocks=None) -> tuple:
    t = decode_truth(msg.data)
    d = json.loads(msg.data)
    depths = list(t.median_depth_m[:2]) + [math.nan] * (2 - len(t.median_depth_m[:2]))
    return (msg.log_time, msg.publish_time, int(d.get("seq", -1)), t.axis_deg, t.rate_dps, list(t.position_ned),
            list(t.velocity_ned), list(t.quaternion), list(t.body_rates_frd), depths, t.v_over_d)


def _row_can_cells(msg, clocks=None) -> tuple:
    m = decode_can_cells(msg.data)
    sums = [] if m.sums is None else _floats(m.sums, len(m.sums))
    return (msg.log_time, msg.publish_time, m.seq, _floats(m.dendrites, icd.N_DENDRITES),
            sums + [math.nan] * (icd.N_SUMS - len(sums)))      # a recording of ten sums: no noise sum


def _row_json(msg, clocks=None) -> tuple:
    return msg.log_time, msg.publish_time, msg.data.decode("utf-8", "replace")


_CAMERA = {"camera": (np.int8, (), UNIT_ONE)}
SERIAL_CELLS = ExportSpec({**TIMES, **_SEQ, **_T_US, **_UNWRAPPED, **_CAMERA, **_FLAGS, **_ESTIMATE, **_CELL_VALUES,
                           **_FLAG_COLUMNS}, _row_serial_cells, csv="")
SERIAL_ESTIMATE = ExportSpec({**TIMES, **_SEQ, **_T_US, **_UNWRAPPED, **_FLAGS,
                              "cameras": (np.uint8, (), UNIT_ONE), "n_cameras": (np.int8, (), UNIT_ONE), **_ESTIMATE,
                              **_FLAG_COLUMNS}, _row_estimate, csv=".estimate")
SERIAL_STATUS = ExportSpec({**TIMES, **_SEQ, **_T_US, **_UNWRAPPED, **_CAMERA,
                            "gain": (np.float64, (), UNIT_ONE), "exposure_us": (np.float64, (), "us"),
                            "mean_pixel": (np.int64, (), _GREY), "can_errors": (np.int64, (), UNIT_ONE),
                            "uptime_s": (np.int64, (), "s")}, _row_status)
SIM_TRUTH = ExportSpec({**TIMES, **_SEQ, **_ESTIMATE, "position_ned": (np.float64, (3,), "m"),
                        "velocity_ned": (np.float64, (3,), "m/s"), "quaternion": (np.float64, (4,), UNIT_ONE),
                        "body_rates_frd": (np.float64, (3,), "rad/s"), "median_depth": (np.float64, (2,), "m"),
                        "v_over_d": (np.float64, (), "rad/s")}, _row_truth)
CAMERA_CELLS = ExportSpec({**TIMES, "frame_id": (np.int64, (), UNIT_ONE), **_SEQ, **_T_US, **_ESTIMATE,
                           **_CELL_VALUES}, _row_camera_cells, csv=".camera{camera}")
CAMERA_IMAGE = ExportSpec({**TIMES, "width": (np.int32, (), "px"), "height": (np.int32, (), "px"),
                           "jpeg": (np.bool_, (), None)}, big="pixels", big_units=_GREY)
_FLOW_UNIT = "EMD response, arbitrary units"
CAMERA_FLOW = ExportSpec({**TIMES, "stride": (np.int32, (), "px"), "scale": (np.float32, (), _FLOW_UNIT),
                          "h": (np.int32, (), UNIT_ONE), "w": (np.int32, (), UNIT_ONE)}, big="values",
                         big_units=f"{_FLOW_UNIT} (component 0 rightward, 1 downward; sample (i, j) "
                                   "at pixel (i*stride, j*stride))")
CAN_CELLS = ExportSpec({**TIMES, **_SEQ, **_DENDRITES, "sums": (np.float64, (icd.N_SUMS,), SUM_UNITS)},
                       _row_can_cells, csv=".can{camera}")
#: any other JSON topic (/link/stats, /recorder/events, /camera/<i>/annotations, ...): its text
JSON_TEXT = ExportSpec({**TIMES, "json": (object, (), None)}, _row_json, text=True)


#: the numpy dtype of each MAVLink field type (pymavlink's names; HEARTBEAT's mavlink_version is a
#: "uint8_t_mavlink_version"): integers stay integers, floats are float64 as before
MAVLINK_DTYPES = {"int8_t": np.int8, "uint8_t": np.uint8, "int16_t": np.int16, "uint16_t": np.uint16,
                  "int32_t": np.int32, "uint32_t": np.uint32, "int64_t": np.int64, "uint64_t": np.uint64,
                  "float": np.float64, "double": np.float64}


def mavlink_dtype(field_type: str):
    """The numpy dtype of a pymavlink field type ("uint8_t", "uint8_t_mavlink_version", "float", ...)."""
    return MAVLINK_DTYPES[next(t for t in MAVLINK_DTYPES if field_type == t or field_type.startswith(t + "_"))]


@functools.lru_cache(maxsize=None)
def mavlink_fields(name: str) -> tuple[tuple[str, str, int, str], ...]:
    """(field, pymavlink type, array length (0: scalar), units) of a MAVLink message's numeric fields
    (UNIT_ONE for a field the dialect gives no unit: an enum, a bit mask, a count)."""
    cls = mavlink_message_class(name)
    if cls is None:
        return ()
    units = getattr(cls, "fieldunits_by_name", {}) or {}
    return tuple((f, t, n, units.get(f) or UNIT_ONE)
                 for f, t, n in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths) if t != "char")


def _ints(values, n: int) -> list[int]:
    if len(values) != n:
        raise ValueError(f"expected {n} values, got {len(values)}")
    return [int(v) for v in values]


@functools.lru_cache(maxsize=None)
def mavlink(name: str) -> ExportSpec | None:
    """A MAVLink message's table: its numeric fields (integers in the dialect's integer type, floats
    float64 with NaN for null; arrays as columns of their length), with the dialect's units; None for
    a message without numeric fields (its JSON text is exported). A message whose integer field is
    missing does not decode (it is skipped and counted)."""
    fields = mavlink_fields(name)
    if not fields:
        return None
    columns = {**TIMES, **{f: (mavlink_dtype(t), (n,) if n else (), unit) for f, t, n, unit in fields}}
    floating = {f: np.issubdtype(mavlink_dtype(t), np.floating) for f, t, _, _ in fields}

    def value(d: dict, f: str, n: int):
        if floating[f]:
            return _floats(d.get(f) or [], n) if n else _nan(d.get(f))
        return _ints(d[f], n) if n else int(d[f])

    def row(msg, clocks=None) -> tuple:
        d = json.loads(msg.data)
        return (msg.log_time, msg.publish_time, *(value(d, f, n) for f, _, n, _ in fields))

    def csv_row(msg) -> list:
        """The JSON's own numbers (an integer stays one), NaN and null as empty cells."""
        d = json.loads(msg.data)
        values = []
        for f, _, n, _ in fields:
            values += _floats(d.get(f) or [], n) if n else [d.get(f)]
        return values
    return ExportSpec(columns, row, csv=".mavlink.{name}", csv_row=csv_row)
