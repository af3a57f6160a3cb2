"""Export a recording (MCAP, complete or cut short) to CSV, HDF5, NumPy .npz, an MP4 video
(`groundstation.recording.video`) or a ROS 2 bag (`groundstation.recording.rosbag`).

Every export reads the file twice with `mcap_io.scan`: a survey counts the messages per topic and
measures image and flow sizes, so the second pass fills preallocated arrays (or HDF5 datasets, a
block of frames at a time) and never holds an image twice. Messages that do not decode are
skipped and counted. The output is written under a temporary name and renamed when complete, so
a failed export leaves no half-written file behind. No Qt here: the CLI and the GUI both call it.

What a topic becomes is its spec's: `topics.export_of(topic)` gives its table (columns with dtypes
and units, the row of a message, its CSV file: `groundstation.topics.columns.ExportSpec`), and a JSON
topic without one is exported as its text. A new recorded topic with a table needs nothing here.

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
                                         rows by camera)
  /serial/estimate   serial_estimate_*   log_time, publish_time, seq, t_us, t_us_unwrapped, epoch,
                                         flags, cameras (bit i:
                                         camera i contributed), n_cameras, axis_deg, rate_dps (the
                                         ARM's fused estimate, body frame)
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
                                         dendrites (as they crossed camera i's CAN bus), sums (n, 10:
                                         the gradient sums, NaN for a set without them)
  /mavlink/<NAME>    mavlink_<NAME>_*    log_time, publish_time, and every numeric field of the message
                                         as pymavlink names it (float64; arrays (n, length)), with the
                                         dialect's units (xgyro rad/s, time_usec us, ...)
  other JSON topics (/link/stats, /recorder/events, ...): log_time, publish_time, json (the text)
Images or flows whose size changes within a topic are padded to the largest (pixels with 0, flow
with NaN); width/height and h/w give each frame's own size.

CSV: `<out>` holds the serial cells of every camera (SERIAL_CSV_COLUMNS, with the camera); beside it
`<stem>.estimate.csv` the fused estimates (ESTIMATE_CSV_COLUMNS) when the file has /serial/estimate,
and `<stem>.camera<i>.csv` camera i's cells (CAMERA_CSV_COLUMNS) for each camera that has them,
`<stem>.can<i>.csv` the cell sets of camera i's CAN bus (CAN_CSV_COLUMNS) when the file has them, and
`<stem>.mavlink.<NAME>.csv` each MAVLink message's numeric fields, the units in the header
("xgyro [rad/s]").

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

FORMATS = ("csv", "hdf5", "npz", "mp4", "rosbag2")
SUFFIXES = {"csv": ".csv", "hdf5": ".h5", "npz": ".npz", "mp4": ".mp4", "rosbag2": ".rosbag2"}    # rosbag2: a folder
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
    kind = topics.export_of(topic)
    return kind is not None and kind.sensor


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
    if not s.counts.get(topics.SERIAL_CELLS):
        raise _nothing_to_export(path, s, topics.SERIAL_CELLS)
    outputs = _csv_outputs(out, s)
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
    return out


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
        raise _nothing_to_export(path, s, "sensor (cells, status, truth, image or flow)")


def _info(path: Path, s: _Survey, skipped: int) -> dict:
    return {"source": str(path), "complete": s.complete, "stopped_by": s.stopped_by, "skipped_messages": skipped}


def _export_npz(path: Path, out: Path, progress: Progress | None) -> Path:
    s = _survey(path, sizes=True)
    _check_arrays_input(path, s)

    def make_big(topic, kind, n):
        shape, dtype, fill = _big_shape(s, topic, kind, n)
        return _InMemory(shape, dtype, fill)

    tables, skipped = _fill_tables(path, s, make_big, progress)
    arrays: dict[str, np.ndarray] = {}
    units: dict[str, str] = {}
    for topic, table in tables.items():
        prefix = _prefix(topic)
        for name, a in table.columns().items():
            arrays[f"{prefix}_{name}"] = a.astype(str) if a.dtype == object else a
        if table.big is not None:
            arrays[f"{prefix}_{table.kind.big}"] = table.big.array[:table.count]
        units.update({f"{prefix}_{name}": unit for name, unit in table.units().items()})
    arrays["metadata"] = np.array(json.dumps(s.metadata))
    arrays["units"] = np.array(json.dumps(units))
    arrays["cell_names"] = np.array(CELL_NAMES)
    arrays["info"] = np.array(json.dumps(_info(path, s, skipped)))
    tmp = _partial(out)
    try:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, out)
    except OSError as exc:
        raise _cannot_write(out, exc) from None
    finally:
        _remove(tmp)
    return out


# gzip (readable everywhere HDF5 is: MATLAB, h5py, HDFView) at its fastest level; shuffle helps the
# float columns and flows most (about 2x), noisy camera images gain little
_H5_COMPRESSION = {"compression": "gzip", "compression_opts": 1, "shuffle": True}


def _export_hdf5(path: Path, out: Path, progress: Progress | None) -> Path:
    import h5py
    s = _survey(path, sizes=True)
    _check_arrays_input(path, s)
    tmp = _partial(out)
    try:
        try:
            f = h5py.File(tmp, "w")
        except OSError as exc:
            raise _cannot_write(out, exc) from None
        with f:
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
                for name, unit in table.units().items():
                    group[name].attrs["units"] = unit
                for name in ("dendrites", "axon"):
                    if name in group:
                        group[name].attrs["columns"] = list(CELL_NAMES[:group[name].shape[1]])
            f.attrs["metadata"] = json.dumps(s.metadata)
            f.attrs["cell_names"] = list(CELL_NAMES)
            for key, value in _info(path, s, skipped).items():
                f.attrs[key] = value
        os.replace(tmp, out)
    except OSError as exc:
        raise _cannot_write(out, exc) from None
    finally:
        _remove(tmp)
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


# --- entry point ----------------------------------------------------------------------------------

_EXPORTERS = {"csv": _export_csv, "hdf5": _export_hdf5, "npz": _export_npz, "mp4": _export_mp4,
              "rosbag2": _export_rosbag2}
_OUTPUT_CHECKS = {"rosbag2": _check_rosbag2_output}     # the others: _check_output


def _format(to: str) -> str:
    fmt = _ALIASES.get(str(to).lower().lstrip("."), str(to).lower().lstrip("."))
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {to!r}; choose one of {', '.join(FORMATS)}.")
    return fmt


def export(path, to: str, out: str | Path | None = None, progress: Progress | None = None) -> Path:
    """Export the recording at `path` to format `to` (one of FORMATS); returns the written path.

    csv writes the serial cells to `out` and beside it `<stem>.estimate.csv` (if the recording has
    fused estimates), `<stem>.camera<i>.csv` (camera i's cells, for each camera that has them),
    `<stem>.can<i>.csv` (camera i's CAN bus) and `<stem>.mavlink.<NAME>.csv`; rosbag2 writes
    `out` as a new folder (`groundstation.recording.rosbag`). Raises ValueError (one sentence) for an unknown format, a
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
    out = Path(out) if out is not None else path.with_suffix(SUFFIXES[fmt])
    _OUTPUT_CHECKS.get(fmt, _check_output)(path, out)
    if isinstance(progress, TextProgress) and progress.label is None:
        progress.label = f"export {fmt}"
    try:
        return _EXPORTERS[fmt](path, out, progress)
    finally:
        if isinstance(progress, TextProgress):
            progress.close()
