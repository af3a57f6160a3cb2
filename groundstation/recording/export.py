"""Export a recording (MCAP, complete or cut short) to CSV, HDF5, NumPy .npz, Parquet, an MP4 video
(`groundstation.recording.video`) or a ROS 2 bag (`groundstation.recording.rosbag`).

Every export reads the file twice with `mcap_io.scan`: a survey counts the messages per topic and
measures image and flow sizes, so the second pass fills preallocated arrays (or HDF5 datasets, a
block of frames at a time) and never holds an image twice. Messages that do not decode are
skipped and counted. The output is written under a temporary name and renamed when complete, so
a failed export leaves no half-written file behind. No Qt here: the CLI and the GUI both call it.

What a topic becomes is its spec's: `topics.export_of(topic)` gives its table (columns with dtypes
and units, the row of a message, its CSV file: `groundstation.topics.columns.ExportSpec`), and a JSON
topic without one is exported as its text. A new recorded topic with a table needs nothing here.
Every format exports any recording that holds one table that is not text (the sensor's, the CAN
bus's, the flight controller's: a MAVLink-only recording too); one that holds none is refused.

Units: one style in every format (`groundstation.topics.columns`): each numeric column has one ("1"
for the dimensionless: counts, indices, bit fields), the CSV header says `name [unit]` (none for
"1"), HDF5 datasets have the attribute `units`, the npz its `units` JSON (and `attributes`: the
same attributes as the HDF5 datasets), Parquet fields the metadata `units`. The cell values carry
their full scale and resolution beside it (`full_scale`, `resolution`), the flags' boolean columns
their bit (`bit`, `of`).

Topics come out under their names in this release (`topics.canonical`): a first-release recording's
`/camera/image`, `/camera/flow` and `/camera/cells` are camera 0's `/camera/0/...`, its status
records camera 0's.

Time: the serial records' u32 t_us wraps every 71.6 minutes. Their publish_time column is their
sensor time on the session's time line in ns (monotone across wraps and reboots), and `t_us_unwrapped`
and `epoch` (the sensor's boot) stand beside the wire's `t_us`: from the file's own stamps, or, for a
file of an earlier release, unwrapped here from the receive times the way the station does
(`transports.sensor_time`).

Array layout: a group (HDF5, datasets `<topic>/<name>`) or a prefix (npz keys `<prefix>_<name>`,
the topic's slashes as underscores) per topic, so per camera for the camera topics:
  /serial/cells      serial_cells_*      log_time, publish_time (int64 ns), seq, t_us, t_us_unwrapped,
                                         epoch, camera, flags,
                                         axis_deg, rate_dps (NaN: no estimate), dendrites (n, 13),
                                         axon (n, 10): every camera's records as received (select
                                         rows by camera); flag_axis_valid .. flag_translation
                                         (bool: the bits of flags)
  /serial/estimate   serial_estimate_*   log_time, publish_time, seq, t_us, t_us_unwrapped, epoch,
                                         flags, cameras (bit i:
                                         camera i contributed), n_cameras, axis_deg, rate_dps (the
                                         ARM's fused estimate, body frame), flag_* (the bits of flags)
  /serial/status     serial_status_*     log_time, publish_time, seq, t_us, t_us_unwrapped, epoch,
                                         camera, gain, exposure_us,
                                         mean_pixel, can_errors, uptime_s
  /sim/truth         sim_truth_*         log_time, publish_time, seq (-1 if absent), axis_deg, rate_dps
                                         (camera 0's equatorial rotation), position_ned (n, 3, m),
                                         velocity_ned (n, 3, m/s), quaternion (n, 4: w, x, y, z, body
                                         FRD -> NED), body_rates_frd (n, 3, rad/s), median_depth
                                         (n, 2: cameras 0 and 1, m, inf at infinity), v_over_d
                                         (rad/s); NaN in a recording of an earlier release
  /camera/<i>/cells  camera_<i>_cells_*  log_time, publish_time, frame_id, seq, t_us, axis_deg,
                                         rate_dps (camera i's own frame), dendrites, axon
  /camera/<i>/image  camera_<i>_image_*  log_time, publish_time, width, height, jpeg, pixels (n, H, W) uint8
  /camera/<i>/flow   camera_<i>_flow_*   log_time, publish_time, stride, scale, h, w, values (n, 2, h, w) float32
  /can/<i>/cells     can_<i>_cells_*     log_time, publish_time (0: the bus carries no time), seq,
                                         dendrites (as they crossed camera i's CAN bus), sums (n, 11:
                                         the gradient sums, NaN for a set without them)
  /mavlink/<NAME>    mavlink_<NAME>_*    log_time, publish_time, and every numeric field of the message
                                         as pymavlink names it (integers in their MAVLink type, floats
                                         float64; arrays (n, length)), with the dialect's units (xgyro
                                         rad/s, time_usec us, ...)
  other JSON topics (/link/stats, /recorder/events, /camera/<i>/annotations, ...): log_time,
                     publish_time, json (the text; in the npz `<prefix>_json_utf8`, every text's UTF-8
                     bytes one after the other, and `<prefix>_json_offsets` (n + 1): text i is
                     bytes [offsets[i], offsets[i + 1]))
Images or flows whose size changes within a topic are padded to the largest (pixels with 0, flow
with NaN); width/height and h/w give each frame's own size.

CSV: `<out>` holds the serial cells of every camera (SERIAL_CSV_COLUMNS, with the camera); beside it
`<stem>.estimate.csv` the fused estimates (ESTIMATE_CSV_COLUMNS) when the file has /serial/estimate,
and `<stem>.camera<i>.csv` camera i's cells (CAMERA_CSV_COLUMNS) for each camera that has them,
`<stem>.can<i>.csv` the cell sets of camera i's CAN bus (CAN_CSV_COLUMNS) when the file has them, and
`<stem>.mavlink.<NAME>.csv` each MAVLink message's numeric fields, the units in the header
("xgyro [rad/s]"). A recording without serial cells has no `<out>`: the files beside it (export()
returns the first one written).

Parquet: `<out>` is a folder (default `<stem>_parquet` beside the recording) of one file per topic,
`<prefix>.parquet` (serial_cells.parquet, mavlink_HIGHRES_IMU.parquet, ...), its columns as the
CSV's (arrays spread over their elements, the times in ns), each field's units in its metadata; an
image's pixels as its bytes (uint8, row-major height x width), a flow's values as float32 bytes
(2, h, w); the file's metadata holds the topic, the session metadata and the export's info.

MP4: `groundstation.recording.video`.
"""

from __future__ import annotations

import base64
import csv
import json
import math
import os
import re
import struct
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

import numpy as np

from sensor_core.flowfield import ArrowField, block_mean_field
from sensor_core.geometry import CELL_NAMES, IMAGE_SIZE
from transports import icd
from transports.sensor_time import SensorClocks

from groundstation import topics
from groundstation.topics import columns
from groundstation.topics.columns import ExportSpec
from groundstation.recording.mcap_io import RecordedMessage, scan

FORMATS = ("csv", "hdf5", "npz", "parquet", "mp4", "rosbag2")
SUFFIXES = {"csv": ".csv", "hdf5": ".h5", "npz": ".npz", "parquet": "_parquet", "mp4": ".mp4",
            "rosbag2": ".rosbag2"}              # parquet and rosbag2: a folder
_ALIASES = {"h5": "hdf5"}

Progress = Callable[[int, int], None]

#: the CSV files' columns, from the topics' export columns (`topics.columns`)
SERIAL_CSV_COLUMNS = columns.SERIAL_CELLS.csv_header()
CAMERA_CSV_COLUMNS = columns.CAMERA_CELLS.csv_header()
CAN_CSV_COLUMNS = columns.CAN_CELLS.csv_header()
ESTIMATE_CSV_COLUMNS = columns.SERIAL_ESTIMATE.csv_header()

_DECODE_ERRORS = (ValueError, KeyError, TypeError, IndexError, AttributeError, struct.error)


# --- progress -------------------------------------------------------------------------------------

class TextProgress:
    """A one-line bar on a text stream, `export csv [#####.....] 42 %`, redrawn with '\\r' at most
    `max_rate` times a second and ended with a newline when done reaches total (or on close())."""

    def __init__(self, stream: TextIO | None = None, label: str | None = None, width: int = 30,
                 max_rate: float = 10.0, clock: Callable[[], float] = time.monotonic):
        self.stream = stream if stream is not None else sys.stderr
        self._clock = clock
        self.label = label              # export() fills in "export <format>" when left None
        self.width = width
        self.min_interval = 1.0 / max_rate
        self._last = -math.inf
        self._open = False              # a line is drawn and not yet ended

    def __call__(self, done: int, total: int) -> None:
        finished = total <= 0 or done >= total
        now = self._clock()
        if not finished and self._open and now - self._last < self.min_interval:
            return
        self._last = now
        fraction = 1.0 if total <= 0 else min(max(done / total, 0.0), 1.0)
        filled = int(fraction * self.width)
        bar = "#" * filled + "." * (self.width - filled)
        self.stream.write(f"\r{self.label or 'export'} [{bar}] {int(fraction * 100):3d} %")
        self._open = True
        if finished:
            self.close()
        else:
            self.stream.flush()

    def close(self) -> None:
        """End the line (export() calls this when it fails half way)."""
        if self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False


def say(progress: Progress | None, text: str) -> None:
    """One line for the user during an export: on the progress bar's stream (its line ended first),
    else on stderr."""
    stream = sys.stderr
    if isinstance(progress, TextProgress):
        progress.close()
        stream = progress.stream
    print(text, file=stream, flush=True)


def text_progress(stream: TextIO | None = None, label: str | None = None,
                  clock: Callable[[], float] = time.monotonic) -> TextProgress:
    """A progress(done, total) callable drawing a one-line bar on `stream` (default stderr)."""
    return TextProgress(stream, label, clock=clock)


class _Ticker:
    """Calls progress about 200 times over the pass, not once per message."""

    def __init__(self, progress: Progress | None, total: int):
        self.progress, self.total = progress, total
        self.step = max(1, total // 200)
        self.done = 0
        if progress is not None:
            progress(0, total)

    def tick(self) -> None:
        self.done += 1
        if self.progress is not None and self.done % self.step == 0 and self.done < self.total:
            self.progress(self.done, self.total)

    def finish(self) -> None:
        if self.progress is not None:
            self.progress(self.total, self.total)


# --- decoding -------------------------------------------------------------------------------------

def _nan(x) -> float:
    return math.nan if x is None else float(x)


def _jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(height, width) from a JPEG's start-of-frame marker, without decoding it."""
    i = 2
    while i + 9 <= len(data):
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:                 # fill byte
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        length = int.from_bytes(data[i + 2:i + 4], "big")
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            height, width = struct.unpack_from(">HH", data, i + 5)
            return height, width
        i += 2 + length
    return None


def _is_jpeg_message(msg: RecordedMessage, d: dict) -> bool:
    return msg.schema == "foxglove.CompressedImage" or ("format" in d and "width" not in d)


def _image_size(msg: RecordedMessage) -> tuple[int, int] | None:
    """(height, width) of a camera image message, cheaply; None if it does not decode."""
    try:
        d = json.loads(msg.data)
        if _is_jpeg_message(msg, d):
            data = base64.b64decode(d["data"])
            return _jpeg_size(data) or _decode_image(msg)[0].shape
        height, width = int(d["height"]), int(d["width"])
        if not (0 < height and 0 < width and height * width <= len(d["data"]) * 3 // 4):
            return None             # sizes the data cannot fill: do not allocate for them
        return height, width
    except _DECODE_ERRORS:
        return None


def _decode_image(msg: RecordedMessage) -> tuple[np.ndarray, bool]:
    """(uint8 (height, width) pixels, was JPEG) of a camera image message; ValueError if it does not decode."""
    import cv2
    d = json.loads(msg.data)
    data = base64.b64decode(d["data"])
    if _is_jpeg_message(msg, d):
        # ignore EXIF orientation, so the size is the one the start-of-frame marker gives
        pixels = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION)
        if pixels is None:
            raise ValueError("JPEG does not decode")
        return pixels, True
    width, height, encoding = int(d["width"]), int(d["height"]), d.get("encoding", "mono8")
    channels = {"mono8": 1, "8UC1": 1, "rgb8": 3, "bgr8": 3}.get(encoding)
    if channels is None:
        raise ValueError(f"unsupported raw image encoding {encoding!r}")
    step = int(d.get("step") or width * channels)
    rows = np.frombuffer(data, np.uint8, count=height * step).reshape(height, step)
    pixels = rows[:, :width * channels]
    if channels == 3:
        code = cv2.COLOR_RGB2GRAY if encoding == "rgb8" else cv2.COLOR_BGR2GRAY
        pixels = cv2.cvtColor(np.ascontiguousarray(pixels.reshape(height, width, 3)), code)
    return pixels, False


def _camera_part(topic: str) -> tuple[int, str] | None:
    return topics.parse_camera_topic(topic)


def _kind_of(topic: str, message_encoding: str) -> ExportSpec | None:
    """How a topic (a canonical name) is exported: the table of its spec (`topics.export_of`: its own,
    its camera part's, a MAVLink message's fields), else its JSON text."""
    kind = topics.export_of(topic)
    if kind is None and message_encoding == "json":
        return columns.JSON_TEXT
    return kind


def _is_known(topic: str) -> bool:
    """Whether a topic has a table of its own (not only its JSON text)."""
    kind = topics.export_of(topic)
    return kind is not None and not kind.text


def _prefix(topic: str) -> str:
    return re.sub(r"[^0-9A-Za-z]+", "_", topic.strip("/")) or "topic"


# --- the survey (first pass) ----------------------------------------------------------------------

@dataclass
class _Survey:
    counts: dict[str, int] = field(default_factory=dict)
    encodings: dict[str, str] = field(default_factory=dict)
    total: int = 0
    image_hw: dict[str, tuple[int, int]] = field(default_factory=dict)    # image topic -> the largest image
    first_image_hw: dict[int, tuple[int, int]] = field(default_factory=dict)     # camera -> its first image
    flow_hw: dict[str, tuple[int, int]] = field(default_factory=dict)     # flow topic -> the largest grid
    image_times: dict[int, list[tuple[int, int]]] = field(default_factory=dict)  # camera -> [(publish, log) ns]
    flow_magnitudes: list[np.ndarray] = field(default_factory=list)    # per flow, its block means' sizes (mp4)
    flow_block_px: list[int] = field(default_factory=list)             # per flow, its blocks' size (mp4)
    metadata: dict = field(default_factory=dict)
    complete: bool = False
    stopped_by: str = ""

    def cameras_with(self, part: str) -> list[int]:
        """The cameras that have messages of this part (image, flow or cells)."""
        return sorted(camera for camera, p in filter(None, map(_camera_part, self.counts)) if p == part)


def _survey(path: Path, sizes: bool, magnitudes: bool = False) -> _Survey:
    s = _Survey()
    recording = scan(path, canonical=True)
    parts: dict[str, tuple[int, str] | None] = {}
    for msg in recording:
        s.total += 1
        s.counts[msg.topic] = s.counts.get(msg.topic, 0) + 1
        s.encodings.setdefault(msg.topic, msg.message_encoding)
        if not sizes:
            continue
        if msg.topic not in parts:
            parts[msg.topic] = _camera_part(msg.topic)
        camera_part = parts[msg.topic]
        if camera_part is None:
            continue
        camera, part = camera_part
        if part == "image":
            hw = _image_size(msg)
            if hw is not None:
                old = s.image_hw.get(msg.topic, (0, 0))
                s.image_hw[msg.topic] = (max(old[0], hw[0]), max(old[1], hw[1]))
                s.first_image_hw.setdefault(camera, hw)
                s.image_times.setdefault(camera, []).append((msg.publish_time, msg.log_time))
        elif part == "flow":
            try:
                if magnitudes:          # the arrows the video will draw, for its one scale
                    stride, _, values = topics.decode_flow(msg.data)
                    h, w = values.shape[1:]
                    blocks = _flow_field(values, stride)
                    s.flow_magnitudes.append(blocks.magnitude.astype(np.float32))
                    s.flow_block_px.append(blocks.block_px)
                else:
                    stride, _, h, w = icd.FLOW_HEADER.unpack_from(msg.data)
            except _DECODE_ERRORS:
                continue
            old = s.flow_hw.get(msg.topic, (0, 0))
            s.flow_hw[msg.topic] = (max(old[0], h), max(old[1], w))
    s.metadata, s.complete, s.stopped_by = recording.metadata, recording.complete, recording.stopped_by
    return s


def _nothing_to_export(path: Path, s: _Survey, what: str) -> ValueError:
    if s.total == 0 and not s.complete:
        return ValueError(f"{path} is not a readable MCAP recording or holds no messages ({s.stopped_by}).")
    return ValueError(f"{path} holds no {what} messages to export.")


# --- output files ---------------------------------------------------------------------------------

def _partial(out: Path) -> Path:
    """The temporary name the export writes to (same folder and suffix, for renaming and for OpenCV)."""
    return out.with_name(f".{out.stem}.partial{out.suffix}")


def _cannot_write(out: Path, exc: BaseException) -> ValueError:
    reason = getattr(exc, "strerror", None) or str(exc) or type(exc).__name__
    return ValueError(f"cannot write {out}: {reason}.")


def _check_output(path: Path, out: Path) -> None:
    if out.exists() and out.is_dir():
        raise ValueError(f"cannot write {out}: it is a directory.")
    if not out.parent.is_dir():
        raise ValueError(f"cannot write {out}: the folder {out.parent} does not exist.")
    try:
        if out.exists() and out.samefile(path):
            raise ValueError(f"refusing to overwrite the recording {path} with its own export.")
    except OSError:
        pass


def _remove(p: Path) -> None:
    try:
        p.unlink()
    except OSError:
        pass


@contextmanager
def _replacing(out: Path):
    """The temporary name to write `out` under (`_partial`), renamed to `out` when the block ends
    without an error, removed in any case; an OSError becomes one sentence (`_cannot_write`)."""
    tmp = _partial(out)
    try:
        yield tmp
        os.replace(tmp, out)
    except OSError as exc:
        raise _cannot_write(out, exc) from None
    finally:
        _remove(tmp)


# --- CSV ------------------------------------------------------------------------------------------

def _seconds(ns: int) -> str:
    return f"{ns // 1_000_000_000}.{ns % 1_000_000_000:09d}"


def _cell(x):
    return "" if x is None or (isinstance(x, float) and x != x) else x


def _csv_outputs(out: Path, s: _Survey) -> list[tuple[Path, str, ExportSpec]]:
    """(file, topic, table) of each topic the CSV export writes (`ExportSpec.csv`): the serial cells
    into `out`, the others beside it, in the order of their specs, then by camera or name."""
    order = {spec: k for k, spec in enumerate(topics.SPECS)}
    found = []
    for topic in s.counts:
        kind = topics.export_of(topic)
        if kind is None or kind.csv is None:
            continue
        spec, fields = topics.lookup(topic)
        suffix = kind.csv.format(**fields)
        found.append(((order[spec], sorted(fields.items())), topic, kind,
                      out if not suffix else out.with_name(f"{out.stem}{suffix}.csv")))
    found.sort(key=lambda f: f[0])
    return [(path, topic, kind) for _, topic, kind, path in found]


def _csv_row(kind: ExportSpec, msg: RecordedMessage, clocks: SensorClocks) -> tuple:
    """A CSV row: the times in seconds, empty cells for NaN, arrays spread over their columns."""
    if kind.csv_row is not None:
        return (_seconds(msg.log_time), _seconds(msg.publish_time), *map(_cell, kind.csv_row(msg)))
    row = kind.row(msg, clocks)
    cells = []
    for value in row[2:]:
        if isinstance(value, (list, tuple, np.ndarray)):
            cells += map(_cell, value)
        else:
            cells.append(_cell(value))
    return (_seconds(row[0]), _seconds(row[1]), *cells)


def _export_csv(path: Path, out: Path, progress: Progress | None) -> Path:
    s = _survey(path, sizes=False)
    outputs = _csv_outputs(out, s)
    if not outputs:
        raise _nothing_to_export(path, s, "cells, estimate, CAN or MAVLink")
    targets = [(final, _partial(final)) for final, _, _ in outputs]
    files = []
    try:
        try:
            for _, tmp in targets:
                files.append(open(tmp, "w", newline="", encoding="utf-8"))
        except OSError as exc:
            raise _cannot_write(targets[len(files)][0], exc) from None
        writers = {}
        for fh, (_, topic, kind) in zip(files, outputs):
            writers[topic] = (csv.writer(fh), kind)
            writers[topic][0].writerow(kind.csv_header())
        ticker = _Ticker(progress, s.total)
        clocks = SensorClocks()                   # the serial records' sensor time, unwrapped
        for msg in scan(path, canonical=True):
            ticker.tick()
            writer = writers.get(msg.topic)
            if writer is None:
                continue
            try:
                writer[0].writerow(_csv_row(writer[1], msg, clocks))
            except _DECODE_ERRORS:
                continue
        for fh in files:
            fh.close()
        for final, tmp in targets:
            os.replace(tmp, final)
        ticker.finish()
    except OSError as exc:
        raise _cannot_write(out, exc) from None
    finally:
        for fh in files:
            fh.close()
        for _, tmp in targets:
            _remove(tmp)
    return outputs[0][0]


# --- arrays (npz, HDF5) ---------------------------------------------------------------------------

class _Blocked:
    """Rows of a big HDF5 dataset written a block at a time (appended in order, padded with fill)."""

    def __init__(self, dataset, fill, rows: int):
        self.dataset, self.fill = dataset, fill
        self.buffer = np.full((rows, *dataset.shape[1:]), fill, dataset.dtype)
        self.start = 0
        self.count = 0

    def put(self, i: int, value: np.ndarray) -> None:
        if i != self.start + self.count:
            raise IndexError("rows are written in order")
        _pad_into(self.buffer[self.count], value)
        self.count += 1
        if self.count == len(self.buffer):
            self.flush()

    def flush(self) -> None:
        if self.count:
            self.dataset[self.start:self.start + self.count] = self.buffer[:self.count]
            self.buffer.fill(self.fill)
            self.start += self.count
            self.count = 0

    def finish(self, n: int) -> None:
        self.flush()
        self.dataset.resize(n, axis=0)


class _InMemory:
    def __init__(self, shape, dtype, fill):
        self.array = np.full(shape, fill, dtype)

    def put(self, i: int, value: np.ndarray) -> None:
        _pad_into(self.array[i], value)


def _pad_into(row: np.ndarray, value: np.ndarray) -> None:
    row[tuple(slice(0, n) for n in value.shape)] = value


class _Table:
    """The arrays of one topic: small columns converted a block of rows at a time into
    preallocated arrays, plus an optional big per-frame array (an _InMemory or _Blocked)."""

    BLOCK = 4096

    def __init__(self, topic: str, kind: ExportSpec, n: int, big=None):
        self.topic, self.kind, self.capacity = topic, kind, n
        self.arrays = {name: np.empty((n, *tail), dtype) for name, (dtype, tail, _) in kind.columns.items()}
        self.big = big
        self.count = 0
        self._rows: list[tuple] = []

    @property
    def full(self) -> bool:
        return self.count + len(self._rows) >= self.capacity

    def append(self, row: tuple, big_value: np.ndarray | None = None) -> None:
        if big_value is not None:
            self.big.put(self.count + len(self._rows), big_value)
        self._rows.append(row)
        if len(self._rows) >= self.BLOCK:
            self.flush()

    def flush(self) -> None:
        if not self._rows:
            return
        k = len(self._rows)
        for (name, (dtype, _, _)), column in zip(self.kind.columns.items(), zip(*self._rows)):
            self.arrays[name][self.count:self.count + k] = np.asarray(column, dtype=dtype)
        self.count += k
        self._rows.clear()

    def columns(self) -> dict[str, np.ndarray]:
        self.flush()
        return {name: a[:self.count] for name, a in self.arrays.items()}

    def units(self) -> dict[str, str]:
        return self.kind.units()


def _fill_tables(path: Path, s: _Survey, make_big, progress: Progress | None) -> tuple[dict[str, _Table], int]:
    """Second pass: decode every message into its topic's table. Returns (tables, skipped messages)."""
    tables: dict[str, _Table] = {}
    for topic, n in s.counts.items():
        kind = _kind_of(topic, s.encodings[topic])
        if kind is not None:
            tables[topic] = _Table(topic, kind, n, make_big(topic, kind, n) if kind.big else None)
    skipped = 0
    clocks = SensorClocks()
    ticker = _Ticker(progress, s.total)
    for msg in scan(path, canonical=True):
        ticker.tick()
        table = tables.get(msg.topic)
        if table is None or table.full:         # a file still growing: keep what the survey counted
            continue
        try:
            if table.kind.big == "pixels":
                pixels, jpeg = _decode_image(msg)
                surveyed = s.image_hw.get(msg.topic, (0, 0))
                if pixels.shape[0] > surveyed[0] or pixels.shape[1] > surveyed[1]:
                    raise ValueError("image larger than surveyed")
                table.append((msg.log_time, msg.publish_time, pixels.shape[1], pixels.shape[0], jpeg), pixels)
            elif table.kind.big == "values":
                stride, scale, values = topics.decode_flow(msg.data)
                surveyed = s.flow_hw.get(msg.topic, (0, 0))
                if values.shape[1] > surveyed[0] or values.shape[2] > surveyed[1]:
                    raise ValueError("flow larger than surveyed")
                table.append((msg.log_time, msg.publish_time, stride, scale, values.shape[1], values.shape[2]),
                             values)
            else:
                table.append(table.kind.row(msg, clocks))
        except _DECODE_ERRORS:
            skipped += 1
    for table in tables.values():
        table.flush()
    ticker.finish()
    return tables, skipped


def _big_shape(s: _Survey, topic: str, kind: ExportSpec, n: int) -> tuple[tuple[int, ...], type, float]:
    # at least 1 x 1, for a topic none of whose messages decoded in the survey (HDF5 chunks must not be empty)
    if kind.big == "pixels":
        return (n, *(max(1, d) for d in s.image_hw.get(topic, (0, 0)))), np.uint8, 0
    return (n, 2, *(max(1, d) for d in s.flow_hw.get(topic, (0, 0)))), np.float32, np.nan


def _check_arrays_input(path: Path, s: _Survey) -> None:
    if not any(_is_known(t) for t in s.counts):
        raise _nothing_to_export(path, s, "sensor, CAN or MAVLink (cells, status, truth, image, flow, "
                                          "flight controller)")


def _utf8_with_offsets(texts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Texts as one uint8 array of their UTF-8 bytes one after the other and the (n + 1) offsets of
    their starts: text i is data[offsets[i]:offsets[i + 1]] (no padding to the longest, no pickle)."""
    encoded = [str(t).encode("utf-8") for t in texts]
    offsets = np.zeros(len(encoded) + 1, np.int64)
    np.cumsum([len(b) for b in encoded], out=offsets[1:])
    return np.frombuffer(b"".join(encoded), np.uint8), offsets


def _save_npz(path: Path, arrays: dict[str, np.ndarray], deflated: set[str]) -> None:
    """np.savez, but the arrays named in `deflated` (the texts: JSON compresses well, the images do not
    and would only cost time) are compressed in the archive; np.load reads both kinds of member."""
    import zipfile
    with zipfile.ZipFile(path, "w", allowZip64=True) as z:
        for name, a in arrays.items():
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED if name in deflated else zipfile.ZIP_STORED
            with z.open(info, "w", force_zip64=True) as fh:
                np.lib.format.write_array(fh, np.asanyarray(a), allow_pickle=False)


def _info(path: Path, s: _Survey, skipped: int) -> dict:
    return {"source": str(path), "complete": s.complete, "stopped_by": s.stopped_by, "skipped_messages": skipped}


def _in_memory_tables(path: Path, progress: Progress | None) -> tuple[_Survey, dict[str, _Table], int]:
    """(survey, tables, skipped messages) of a recording, the images and flows held in memory."""
    s = _survey(path, sizes=True)
    _check_arrays_input(path, s)

    def make_big(topic, kind, n):
        shape, dtype, fill = _big_shape(s, topic, kind, n)
        return _InMemory(shape, dtype, fill)

    tables, skipped = _fill_tables(path, s, make_big, progress)
    return s, tables, skipped


def _export_npz(path: Path, out: Path, progress: Progress | None) -> Path:
    s, tables, skipped = _in_memory_tables(path, progress)
    arrays: dict[str, np.ndarray] = {}
    units: dict[str, str | list[str]] = {}
    attributes: dict[str, dict] = {}
    for topic, table in tables.items():
        prefix = _prefix(topic)
        for name, a in table.columns().items():
            if a.dtype == object:
                arrays[f"{prefix}_{name}_utf8"], arrays[f"{prefix}_{name}_offsets"] = _utf8_with_offsets(a)
            else:
                arrays[f"{prefix}_{name}"] = a
        if table.big is not None:
            arrays[f"{prefix}_{table.kind.big}"] = table.big.array[:table.count]
        units.update({f"{prefix}_{name}": unit for name, unit in table.units().items()})
        for name in (*table.kind.columns, table.kind.big):
            if name and table.kind.attributes(name):
                attributes[f"{prefix}_{name}"] = table.kind.attributes(name)
    arrays["metadata"] = np.array(json.dumps(s.metadata))
    arrays["units"] = np.array(json.dumps(units))
    arrays["attributes"] = np.array(json.dumps(attributes))
    arrays["cell_names"] = np.array(CELL_NAMES)
    arrays["info"] = np.array(json.dumps(_info(path, s, skipped)))
    with _replacing(out) as tmp:
        _save_npz(tmp, arrays, deflated={k for k in arrays if k.endswith("_utf8")})
    return out


# --- Parquet --------------------------------------------------------------------------------------

def _field_metadata(attributes: dict) -> dict[bytes, bytes]:
    """Parquet field metadata: strings as they are, other values as JSON."""
    return {k.encode(): (v if isinstance(v, str) else json.dumps(v)).encode() for k, v in attributes.items()}


def _parquet_table(topic: str, table: _Table, file_metadata: dict):
    """A topic's table as a pyarrow Table: the CSV's columns (arrays spread over their elements), the
    times in ns, each field with its attributes (units, full scale, ...) as metadata; the big array as
    one binary value per row (the frame's own size)."""
    import pyarrow as pa
    kind = table.kind
    names, arrays, fields = [], [], []
    flat = iter(kind.element_names())
    for name, a in table.columns().items():
        attributes = kind.attributes(name)
        parts = [a] if a.ndim == 1 else [a[:, i] for i in range(a.shape[1])]
        for part in parts:
            label, unit = next(flat)
            meta = {k: v for k, v in attributes.items() if k != "columns"}
            if unit:
                meta["units"] = unit
            column = pa.array(part.tolist(), pa.string()) if a.dtype == object else pa.array(np.ascontiguousarray(part))
            names.append(label)
            arrays.append(column)
            fields.append(pa.field(label, column.type, metadata=_field_metadata(meta) or None))
    if table.big is not None:
        big = table.big.array[:table.count]
        if kind.big == "pixels":
            sizes = zip(table.arrays["height"][:table.count], table.arrays["width"][:table.count])
            values = [big[i, :h, :w].tobytes() for i, (h, w) in enumerate(sizes)]
            layout = "uint8, row-major (height, width)"
        else:
            sizes = zip(table.arrays["h"][:table.count], table.arrays["w"][:table.count])
            values = [big[i, :, :h, :w].astype("<f4").tobytes() for i, (h, w) in enumerate(sizes)]
            layout = "float32 little-endian, row-major (2, h, w)"
        column = pa.array(values, pa.binary())
        arrays.append(column)
        fields.append(pa.field(kind.big, column.type,
                               metadata=_field_metadata({**kind.attributes(kind.big), "layout": layout})))
    schema = pa.schema(fields, metadata=_field_metadata({"topic": topic, **file_metadata}))
    return pa.Table.from_arrays(arrays, schema=schema)


def _is_parquet_folder(out: Path) -> bool:
    """Whether `out` is a folder that an earlier Parquet export wrote (only .parquet files), to replace."""
    return out.is_dir() and all(p.is_file() and p.suffix == ".parquet" for p in out.iterdir())


def _export_parquet(path: Path, out: Path, progress: Progress | None) -> Path:
    import shutil

    import pyarrow.parquet as pq
    s, tables, skipped = _in_memory_tables(path, progress)
    file_metadata = {"metadata": json.dumps(s.metadata), "info": json.dumps(_info(path, s, skipped))}
    tmp, old = _partial(out), out.with_name(f".{out.name}.old")
    try:
        for stale in (tmp, old):
            shutil.rmtree(stale, ignore_errors=True)
        tmp.mkdir()
        for topic, table in tables.items():
            pq.write_table(_parquet_table(topic, table, file_metadata), tmp / f"{_prefix(topic)}.parquet")
        if out.exists():
            out.rename(old)
        tmp.rename(out)
        shutil.rmtree(old, ignore_errors=True)
    except OSError as exc:
        raise _cannot_write(out, exc) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


# --- HDF5 -----------------------------------------------------------------------------------------

# gzip (readable everywhere HDF5 is: MATLAB, h5py, HDFView) at its fastest level; shuffle helps the
# float columns and flows most (about 2x), noisy camera images gain little
_H5_COMPRESSION = {"compression": "gzip", "compression_opts": 1, "shuffle": True}


def _export_hdf5(path: Path, out: Path, progress: Progress | None) -> Path:
    import h5py
    s = _survey(path, sizes=True)
    _check_arrays_input(path, s)
    with _replacing(out) as tmp, h5py.File(tmp, "w") as f:     # closed before it is renamed
        big: dict[str, _Blocked] = {}

        def make_big(topic, kind, n):
            shape, dtype, fill = _big_shape(s, topic, kind, n)
            dataset = f.create_dataset(f"{topic}/{kind.big}", shape=shape, maxshape=(None, *shape[1:]),
                                       dtype=dtype, chunks=(1, *shape[1:]), fillvalue=fill, **_H5_COMPRESSION)
            big[topic] = _Blocked(dataset, fill, rows=32)
            return big[topic]

        tables, skipped = _fill_tables(path, s, make_big, progress)
        for topic, table in tables.items():
            group = f.require_group(topic)
            group.attrs["topic"] = topic
            group.attrs["messages"] = table.count
            camera_part = _camera_part(topic)
            if camera_part is not None:
                group.attrs["camera"] = camera_part[0]
            for name, a in table.columns().items():
                if a.dtype == object:
                    group.create_dataset(name, data=a.astype(str).astype(object), dtype=h5py.string_dtype())
                else:
                    group.create_dataset(name, data=a, **(_H5_COMPRESSION if len(a) else {}))
            if topic in big:
                big[topic].finish(table.count)
            for name in (*table.kind.columns, table.kind.big):
                if name:
                    group[name].attrs.update(table.kind.attributes(name))
        f.attrs["metadata"] = json.dumps(s.metadata)
        f.attrs["cell_names"] = list(CELL_NAMES)
        for key, value in _info(path, s, skipped).items():
            f.attrs[key] = value
    return out


# --- MP4 ------------------------------------------------------------------------------------------

def _flow_field(values: np.ndarray, stride: int) -> ArrowField:
    """The arrows the video draws: the block means of the flow (`sensor_core.flowfield`), as the
    Foxglove annotations draw them, over the lens's image circle when the flow spans the sensor's
    image (h = w = ceil(IMAGE_SIZE / stride), docs/icd.md), else (an image of another size, whose
    circle the geometry does not give) over every sample."""
    h, w = values.shape[1:]
    return block_mean_field(values, stride, circle=h == w == -(-IMAGE_SIZE // max(1, stride)))


def _export_mp4(path: Path, out: Path, progress: Progress | None) -> Path:
    from groundstation.recording.video import export_mp4
    return export_mp4(path, out, progress)


# --- ROS 2 bag ------------------------------------------------------------------------------------

def _export_rosbag2(path: Path, out: Path, progress: Progress | None) -> Path:
    from groundstation.recording.rosbag import export_rosbag2
    return export_rosbag2(path, out, progress)


def _check_rosbag2_output(path: Path, out: Path) -> None:
    from groundstation.recording.rosbag import check_output
    check_output(path, out)


def _check_parquet_output(path: Path, out: Path) -> None:
    """A Parquet export replaces an earlier one's folder, and nothing else."""
    if out.exists():
        if not _is_parquet_folder(out):
            raise ValueError(f"cannot write {out}: a Parquet export is a folder, and this is a file or a folder "
                             f"with other files than .parquet ones.")
    else:
        _check_output(path, out)


# --- entry point ----------------------------------------------------------------------------------

_EXPORTERS = {"csv": _export_csv, "hdf5": _export_hdf5, "npz": _export_npz, "parquet": _export_parquet,
              "mp4": _export_mp4, "rosbag2": _export_rosbag2}
_OUTPUT_CHECKS = {"rosbag2": _check_rosbag2_output, "parquet": _check_parquet_output}     # the others: _check_output


def _format(to: str) -> str:
    fmt = _ALIASES.get(str(to).lower().lstrip("."), str(to).lower().lstrip("."))
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {to!r}; choose one of {', '.join(FORMATS)}.")
    return fmt


def export(path, to: str, out: str | Path | None = None, progress: Progress | None = None) -> Path:
    """Export the recording at `path` to format `to` (one of FORMATS); returns the written path.

    csv writes the serial cells to `out` and beside it `<stem>.estimate.csv` (if the recording has
    fused estimates), `<stem>.camera<i>.csv` (camera i's cells, for each camera that has them),
    `<stem>.can<i>.csv` (camera i's CAN bus) and `<stem>.mavlink.<NAME>.csv` (it returns the first of
    them written: `out` unless the recording has no serial cells); parquet writes the folder `out`
    (default `<stem>_parquet`), a file per topic; rosbag2 writes `out` as a new folder
    (`groundstation.recording.rosbag`). Raises ValueError (one sentence) for an unknown format, a
    missing or unreadable input, an input without the messages the format needs, or an output
    that cannot be written. `progress(done, total)` is called as messages are processed.
    """
    fmt = _format(to)
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{path} is a directory, not a recording.")
    if not path.is_file():
        raise ValueError(f"{path}: no such recording.")
    if not os.access(path, os.R_OK):
        raise ValueError(f"cannot read {path}: permission denied.")
    out = Path(out) if out is not None else path.with_name(path.stem + SUFFIXES[fmt])
    _OUTPUT_CHECKS.get(fmt, _check_output)(path, out)
    if isinstance(progress, TextProgress) and progress.label is None:
        progress.label = f"export {fmt}"
    try:
        return _EXPORTERS[fmt](path, out, progress)
    finally:
        if isinstance(progress, TextProgress):
            progress.close()
