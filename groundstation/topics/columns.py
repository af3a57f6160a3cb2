"""How a recorded topic comes out of `groundstation.recording.export`: its columns, in row order, each
with its dtype, trailing shape and units, and the function that makes a row of a recorded message.
A topic's `TopicSpec.export` holds one `ExportSpec`; the exporters (CSV, HDF5, npz) read nothing
else. No Qt, no I/O: a row is made of a recorded message's `data`, `log_time` and `publish_time`.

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

from sensor_core.geometry import CELL_NAMES
from sensor_core.gradient import SUM_NAMES
from transports import icd
from transports.mavlink_io import mavlink_message_class
from transports.sensor_time import SensorClocks

from .codec import (_nan, decode_can_cells, decode_serial_cells, decode_serial_estimate, decode_serial_status,
                    decode_truth)

#: a column: (dtype, trailing shape, units or None)
Column = tuple[object, tuple, "str | None"]

AXON_NAMES = tuple(f"axon_{name}" for name in CELL_NAMES[:icd.N_AXON])
#: the CSV's names of the array columns' elements (others: "<column>[i]")
CSV_ELEMENT_NAMES = {"dendrites": CELL_NAMES, "axon": AXON_NAMES, "sums": tuple(f"sum_{n}" for n in SUM_NAMES)}
#: the CSV's time columns are in seconds
CSV_SECONDS = ("log_time", "publish_time")


@dataclass(frozen=True, eq=False)
class ExportSpec:
    """A topic's table in an export: `columns` in row order (name -> (dtype, trailing shape, units));
    `row(message, clocks)` -> a tuple of them (None: images and flows, which the exporters decode into
    their big per-frame array `big`, of units `big_units`); `csv`: the suffix of its CSV file beside
    the export's (`""`: the export's own file, `".camera{camera}"`: a pattern of the topic's fields;
    None: not in the CSV export); `csv_row(message)`, when the CSV's cells are not the row's (MAVLink
    keeps the JSON's own numbers); `units_in_header`: the CSV header names the units ("xgyro
    [rad/s]"); `sensor`: one of the sensor's topics, which an array export needs at least one of."""

    columns: Mapping[str, Column]
    row: Callable | None = None
    big: str = ""
    big_units: str = ""
    csv: str | None = None
    csv_row: Callable | None = None
    units_in_header: bool = False
    sensor: bool = False

    def units(self) -> dict[str, str]:
        """column -> units of the columns that have them (and of the big array)."""
        u = {name: unit for name, (_, _, unit) in self.columns.items() if unit}
        if self.big:
            u[self.big] = self.big_units
        return u

    def csv_header(self) -> tuple[str, ...]:
        header: list[str] = []
        for name, (_, tail, unit) in self.columns.items():
            label = f"{name}_s" if name in CSV_SECONDS else f"{name} [{unit}]" if self.units_in_header and unit \
                else name
            if not tail:
                header.append(label)
            elif name in CSV_ELEMENT_NAMES and not self.units_in_header:
                header += CSV_ELEMENT_NAMES[name][:tail[0]]
            else:
                header += [f"{label}[{i}]" for i in range(tail[0])]
        return tuple(header)


def _floats(values, n: int) -> list[float]:
    if len(values) != n:
        raise ValueError(f"expected {n} values, got {len(values)}")
    return [_nan(v) for v in values]


TIMES = {"log_time": (np.int64, (), "ns"), "publish_time": (np.int64, (), "ns")}
_CELL_VALUES = {"dendrites": (np.float64, (icd.N_DENDRITES,), None), "axon": (np.float64, (icd.N_AXON,), None)}
_ESTIMATE = {"axis_deg": (np.float64, (), "deg"), "rate_dps": (np.float64, (), "deg/s")}
#: the unwrapped sensor time beside the wire's u32 t_us (transports.sensor_time), and the boot
_UNWRAPPED = {"t_us_unwrapped": (np.int64, (), "us"), "epoch": (np.int32, (), None)}
_SEQ = {"seq": (np.int64, (), None)}
_T_US = {"t_us": (np.int64, (), "us")}


def _stamped(record, msg, clocks: SensorClocks):
    """(record, its SensorTime, publish_time ns on the session's time line): the stamp the file holds,
    or (a file of an earlier release) the one the hub would have given it from its receive time."""
    record = clocks.stamp(record, msg.log_time / 1e9)
    return record, record.sensor_time, record.sensor_time.t_us * 1000


def _row_serial_cells(msg, clocks: SensorClocks) -> tuple:
    r, st, publish = _stamped(decode_serial_cells(msg.data), msg, clocks)
    return (msg.log_time, publish, r.seq, r.t_us, st.t_us, st.epoch, r.camera, r.flags, r.axis_deg, r.rate_dps,
            _floats(r.dendrites, icd.N_DENDRITES), _floats(r.axon, icd.N_AXON))


def _row_camera_cells(msg, clocks=None) -> tuple:
    d = json.loads(msg.data)
    return (msg.log_time, msg.publish_time, int(d["frame_id"]), int(d["seq"]), int(d["t_us"]),
            _nan(d["axis_deg"]), _nan(d["rate_dps"]),
            _floats(d["dendrites"], icd.N_DENDRITES), _floats(d["axon"], icd.N_AXON))


def _row_estimate(msg, clocks: SensorClocks) -> tuple:
    r, st, publish = _stamped(decode_serial_estimate(msg.data), msg, clocks)
    return (msg.log_time, publish, r.seq, r.t_us, st.t_us, st.epoch, r.flags, r.cameras, r.n_cameras, r.axis_deg,
            r.rate_dps)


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


SERIAL_CELLS = ExportSpec({**TIMES, **_SEQ, **_T_US, **_UNWRAPPED, "camera": (np.int8, (), None),
                           "flags": (np.uint8, (), None), **_ESTIMATE, **_CELL_VALUES}, _row_serial_cells, csv="",
                          sensor=True)
SERIAL_ESTIMATE = ExportSpec({**TIMES, **_SEQ, **_T_US, **_UNWRAPPED, "flags": (np.uint8, (), None),
                              "cameras": (np.uint8, (), None), "n_cameras": (np.int8, (), None), **_ESTIMATE},
                             _row_estimate, csv=".estimate", sensor=True)
SERIAL_STATUS = ExportSpec({**TIMES, **_SEQ, **_T_US, **_UNWRAPPED, "camera": (np.int8, (), None),
                            "gain": (np.float64, (), None), "exposure_us": (np.float64, (), "us"),
                            "mean_pixel": (np.int64, (), None), "can_errors": (np.int64, (), None),
                            "uptime_s": (np.int64, (), "s")}, _row_status, sensor=True)
SIM_TRUTH = ExportSpec({**TIMES, **_SEQ, **_ESTIMATE, "position_ned": (np.float64, (3,), "m"),
                        "velocity_ned": (np.float64, (3,), "m/s"), "quaternion": (np.float64, (4,), None),
                        "body_rates_frd": (np.float64, (3,), "rad/s"), "median_depth": (np.float64, (2,), "m"),
                        "v_over_d": (np.float64, (), "rad/s")}, _row_truth, sensor=True)
CAMERA_CELLS = ExportSpec({**TIMES, "frame_id": (np.int64, (), None), **_SEQ, **_T_US, **_ESTIMATE, **_CELL_VALUES},
                          _row_camera_cells, csv=".camera{camera}", sensor=True)
CAMERA_IMAGE = ExportSpec({**TIMES, "width": (np.int32, (), "px"), "height": (np.int32, (), "px"),
                           "jpeg": (np.bool_, (), None)}, big="pixels", big_units="8-bit grey level", sensor=True)
CAMERA_FLOW = ExportSpec({**TIMES, "stride": (np.int32, (), "px"), "scale": (np.float32, (), None),
                          "h": (np.int32, (), None), "w": (np.int32, (), None)}, big="values",
                         big_units="EMD response, arbitrary units (component 0 rightward, 1 downward; sample (i, j) "
                                   "at pixel (i*stride, j*stride))", sensor=True)
CAN_CELLS = ExportSpec({**TIMES, **_SEQ, "dendrites": (np.float64, (icd.N_DENDRITES,), None),
                        "sums": (np.float64, (icd.N_SUMS,), None)}, _row_can_cells, csv=".can{camera}")
#: any other JSON topic (/link/stats, /recorder/events, ...): its text
JSON_TEXT = ExportSpec({**TIMES, "json": (object, (), None)}, _row_json)


@functools.lru_cache(maxsize=None)
def mavlink_fields(name: str) -> tuple[tuple[str, str, int, str | None], ...]:
    """(field, pymavlink type, array length (0: scalar), units) of a MAVLink message's numeric fields."""
    cls = mavlink_message_class(name)
    if cls is None:
        return ()
    units = getattr(cls, "fieldunits_by_name", {}) or {}
    return tuple((f, t, n, units.get(f) or None) for f, t, n in zip(cls.fieldnames, cls.fieldtypes, cls.array_lengths)
                 if t != "char")


@functools.lru_cache(maxsize=None)
def mavlink(name: str) -> ExportSpec | None:
    """A MAVLink message's table: its numeric fields (float64, arrays as columns of their length), with
    the dialect's units (in the CSV's header too); None for a message without numeric fields (its
    JSON text is exported)."""
    fields = mavlink_fields(name)
    if not fields:
        return None
    columns = {**TIMES, **{f: (np.float64, (n,) if n else (), unit) for f, _, n, unit in fields}}

    def row(msg, clocks=None) -> tuple:
        d = json.loads(msg.data)
        return (msg.log_time, msg.publish_time,
                *(_floats(d.get(f) or [], n) if n else _nan(d.get(f)) for f, _, n, _ in fields))

    def csv_row(msg) -> list:
        """The JSON's own numbers (an integer stays one), NaN and null as empty cells."""
        d = json.loads(msg.data)
        values = []
        for f, _, n, _ in fields:
            values += _floats(d.get(f) or [], n) if n else [d.get(f)]
        return values
    return ExportSpec(columns, row, csv=".mavlink.{name}", csv_row=csv_row, units_in_header=True)
