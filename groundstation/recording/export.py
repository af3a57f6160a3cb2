"""Export a recording (MCAP, complete or cut short) to CSV, HDF5, NumPy .npz, Parquet or an MP4 video.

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
                                         dendrites (as they crossed camera i's CAN bus), sums (n, 10:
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

MP4: one video frame per image of the first camera (camera 0), upscaled by an integer factor
towards 720 px, the flow drawn as the Foxglove annotations draw it: one arrow per block of 24
pixels, the block mean of the local motion detectors inside the image circle
(`sensor_core.flowfield`), coloured by its length in blocks (`annotations.LENGTH_BIN_COLOURS`), at
one scale for the whole video (the 95th percentile of the block means of every frame spans one
block, so lengths compare from frame to frame; no motion, no arrows). The top line gives the sensor
time and the camera's own axis and rate. With two cameras camera 1's frame nearest in sensor time is
drawn beside it, with its own flow and line. When the file has /serial/estimate, the bottom line
gives the ARM's fused body-frame axis and rate of that sensor frame (by seq; else the newest
estimate received before the image). When it has /sim/truth, the simulator's true axis and rate (of
the sensor frame nearest by seq, within TRUTH_MAX_SEQ_GAP) follow the estimate to compare them with:
the fused one's, else camera 0's. A line too long for its frame is drawn smaller, then without the
words "axis" and "rate".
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
from collections import deque
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TextIO

import numpy as np

from sensor_core.flowfield import ArrowField, arrow_scale, arrow_segments, block_mean_field
from sensor_core.geometry import CELL_NAMES, IMAGE_SIZE
from transports import icd
from transports.sensor_time import SensorClocks

from groundstation import topics
from groundstation.topics import columns
from groundstation.topics.columns import ExportSpec
from groundstation.annotations import LENGTH_BIN_COLOURS, length_bins
from groundstation.recording.mcap_io import RecordedMessage, scan

FORMATS = ("csv", "hdf5", "npz", "parquet", "mp4")
SUFFIXES = {"csv": ".csv", "hdf5": ".h5", "npz": ".npz", "parquet": "_parquet", "mp4": ".mp4"}
_ALIASES = {"h5": "hdf5"}

Progress = Callable[[int, int], None]

#: the CSV files' columns, from the topics' export columns (`topics.columns`)
SERIAL_CSV_COLUMNS = columns.SERIAL_CELLS.csv_header()
CAMERA_CSV_COLUMNS = columns.CAMERA_CELLS.csv_header()
CAN_CSV_COLUMNS = columns.CAN_CELLS.csv_header()
ESTIMATE_CSV_COLUMNS = columns.SERIAL_ESTIMATE.csv_header()

VIDEO_FALLBACK_FPS = 12.0
VIDEO_FPS_DECIMALS = 2          # the frame rate handed to OpenCV, rounded (see _frame_rate)
VIDEO_TARGET_PX = 720           # the camera image is upscaled by an integer factor (1..3) towards this
                                # (more for an image less than two text bands tall)
ARROW_THICKNESS_PX = 2          # video pixels (the image is upscaled 3x: a block is 72 of them)
ARROW_SHIFT = 4                 # fractional bits of the arrows' video coordinates (OpenCV's `shift`)
TEXT_ORIGIN = (8, 22)           # baseline start of a line of text in its band (OpenCV Hershey simplex)
TEXT_SCALE = 0.6
TEXT_SCALES = (TEXT_SCALE, 0.5, 0.4)    # tried in turn until a line fits its frame (smaller is hard to read)
BAND_PX = 32                    # the darkened band behind a line of text (top: the camera's, bottom: fused)
TRUTH_MAX_SEQ_GAP = 8           # sensor frames: the truth shown beside an estimate is at most this far by seq
_RECENT_BY_SEQ = 4096           # estimates and truths kept by seq for the frames not yet written
_OUTLINE_KERNEL = np.ones((3, 3), np.uint8)    # the text's dark outline: its ink grown a pixel each way
_ARROW_BGR = tuple(tuple(reversed(rgb)) for rgb in LENGTH_BIN_COLOURS)   # the annotations' colours, for OpenCV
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

def _frame_rate(times: list[tuple[int, int]]) -> float:
    """The median image rate, from sensor time (publish_time), else receive time; fallback 12 fps.
    Rounded to VIDEO_FPS_DECIMALS: OpenCV hands FFmpeg the rate as a fraction over the power of ten
    that gets it within 0.001, and MPEG-4 takes time-base denominators up to 65535 only, so the
    simulator's 87.497 frames/s of sensor time (87497/1000) left the video writer unopened."""
    for column in (0, 1):
        t = np.array([row[column] for row in times], dtype=np.int64)
        dt = np.diff(t)
        dt = dt[dt > 0]
        if dt.size:
            fps = 1e9 / float(np.median(dt))
            if 0.5 <= fps <= 240:
                return round(fps, VIDEO_FPS_DECIMALS)
    return VIDEO_FALLBACK_FPS


def _flow_field(values: np.ndarray, stride: int) -> ArrowField:
    """The arrows the video draws: the block means of the flow (`sensor_core.flowfield`), as the
    Foxglove annotations draw them, over the lens's image circle when the flow spans the sensor's
    image (h = w = ceil(IMAGE_SIZE / stride), docs/icd.md), else (an image of another size, whose
    circle the geometry does not give) over every sample."""
    h, w = values.shape[1:]
    return block_mean_field(values, stride, circle=h == w == -(-IMAGE_SIZE // max(1, stride)))


def _video_arrow_scale(magnitudes: list[np.ndarray], block_px: list[int]) -> float:
    """Image pixels per flow unit for the whole video, so that an arrow's length means the same
    motion in every frame: flowfield.arrow_scale's rule (the SCALE_PERCENTILE of the magnitudes
    spans one block) over the block means of every surveyed frame pooled; 0 (no arrows) when the
    recording has no motion."""
    if not magnitudes:
        return 0.0
    m = np.concatenate(magnitudes).astype(np.float64)
    zeros = np.zeros_like(m)
    pooled = ArrowField(zeros, zeros, m, zeros, np.ones(m.size, np.int64), int(np.median(block_px)))
    scale = arrow_scale(pooled)
    return scale if math.isfinite(scale) else 0.0


def _arrow_lines(blocks: ArrowField, px_per_flow_unit: float,
                 zoom: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The arrows of `blocks` drawn at `px_per_flow_unit` image pixels per flow unit in a video frame
    of `zoom` (x, y) video pixels per image pixel: (segments (n, 3, 2, 2) as flowfield.arrow_segments
    gives them, in OpenCV's pixel coordinates of the video frame; colour bin of each arrow, its length
    in blocks against the annotations' LENGTH_BIN_EDGES).

    flowfield's coordinates are Foxglove's, continuous with pixel (r, c) covering [c, c + 1) x
    [r, r + 1); scaling the image multiplies them, so image point (x, y) is video point (x * zx,
    y * zy) in the same convention. OpenCV puts integer coordinates at pixel centres, half a pixel in
    from those corners: subtract 0.5. (Image pixel centre c + 0.5 becomes c*k + (k - 1)/2, the centre
    of its k video pixels.)"""
    seg = arrow_segments(blocks, px_per_flow_unit)
    return seg * np.asarray(zoom, np.float64) - 0.5, length_bins(seg, blocks.block_px)


def _fmt(x: float, spec: str) -> str:
    return "--" if x is None or not math.isfinite(x) else format(x, spec)


def _truth_text(truth: tuple[float, float] | None, short: bool) -> str:
    """The truth beside an estimate ('' when the recording has none; NaN: none near this frame)."""
    if truth is None:
        return ""
    axis, rate = _fmt(truth[0], '+.1f'), _fmt(truth[1], '+.1f')
    return f"  truth {axis} deg {rate} deg/s" if short else f"   truth axis {axis} deg   rate {rate} deg/s"


def camera_text(cells: dict | None, truth: tuple[float, float] | None = None, label: str = "",
                short: bool = False) -> str:
    """A camera panel's top line: `label` (e.g. "cam 1"), the sensor time, axis and rate of its cells
    (a dict with t_us, axis_deg, rate_dps; None: none for this frame), and the truth when given.
    `short`: the form without the words "axis" and "rate", for frames too narrow for the long one."""
    if cells is None:
        text = "no camera cells for this frame"
    else:
        t, axis, rate = cells.get("t_us"), _fmt(cells["axis_deg"], '+.1f'), _fmt(cells["rate_dps"], '+.1f')
        t = _fmt(None if t is None else t / 1e6, '.3f')
        text = f"t {t} s  {axis} deg {rate} deg/s" if short else f"t {t} s   axis {axis} deg   rate {rate} deg/s"
    if label:
        text = f"{label}  {text}" if short else f"{label}   {text}"
    return text + _truth_text(truth, short)


def fused_text(estimate: tuple[float, float] | None, truth: tuple[float, float] | None = None,
               short: bool = False) -> str:
    """The MP4's bottom line: the ARM's fused body-frame estimate (axis, rate) of the frame (None:
    none recorded), and the truth when given; `short` as for camera_text."""
    if estimate is None:
        text = "fused  no estimate" if short else "fused (body)   no estimate for this frame"
    else:
        axis, rate = _fmt(estimate[0], '+.1f'), _fmt(estimate[1], '+.1f')
        text = f"fused {axis} deg {rate} deg/s" if short else f"fused (body)   axis {axis} deg   rate {rate} deg/s"
    return text + _truth_text(truth, short)


def _keep_recent(by_seq: dict, seq: int, value) -> None:
    """Add a value by seq, dropping the oldest beyond _RECENT_BY_SEQ (frames wait a few dozen seqs)."""
    by_seq[seq] = value
    if len(by_seq) > _RECENT_BY_SEQ:
        del by_seq[next(iter(by_seq))]


def _nearest_truth(truths: dict[int, tuple[float, float]], seq: int | None) -> tuple[float, float]:
    """The truth (axis, rate) of the sensor frame nearest `seq`, at most TRUTH_MAX_SEQ_GAP frames away;
    NaNs (shown as "--") when there is none that near."""
    if seq is not None:
        for gap in range(TRUTH_MAX_SEQ_GAP + 1):
            for k in (seq - gap, seq + gap):
                if k in truths:
                    return truths[k]
    return math.nan, math.nan


class _Renderer:
    def __init__(self, height: int, width: int, px_per_flow_unit: float):
        self.height, self.width = height, width
        # at least two bands tall, so the top and the bottom line never overlap
        self.up = max(1, min(3, VIDEO_TARGET_PX // max(height, width)), math.ceil(2 * BAND_PX / height))
        self.size = (width * self.up, height * self.up)     # (w, h) as OpenCV wants
        self.px_per_flow_unit = px_per_flow_unit            # image pixels per flow unit (0: no arrows)

    def render(self, pixels: np.ndarray | None, flow: ArrowField | None, lines: tuple[str, ...]) -> np.ndarray:
        """One camera's panel: the image upscaled (grey when None: no image yet), the flow's block-mean
        arrows and the first of `lines` (longest first) that fits on top."""
        import cv2
        if pixels is None:
            frame = np.full((self.size[1], self.size[0], 3), 64, np.uint8)
            flow = None
        else:
            sy, sx = self.height / pixels.shape[0], self.width / pixels.shape[1]
            if (sy, sx) != (1.0, 1.0):      # an image of another size than the first: fit it to the video
                pixels = cv2.resize(pixels, (self.width, self.height), interpolation=cv2.INTER_AREA)
            frame = cv2.resize(cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR), self.size, interpolation=cv2.INTER_NEAREST)
        if flow is not None and len(flow) and self.px_per_flow_unit > 0:
            self._arrows(frame, flow, (sx * self.up, sy * self.up))
        _text_line(frame, lines, top=True)
        return frame

    def _arrows(self, frame: np.ndarray, blocks: ArrowField, zoom: tuple[float, float]) -> None:
        """Every arrow's three strokes, a polyline call per colour (not a call per arrow)."""
        import cv2
        seg, colour = _arrow_lines(blocks, self.px_per_flow_unit, zoom)
        points = np.round(seg * (1 << ARROW_SHIFT)).astype(np.int32).reshape(-1, 2, 2)
        colour = np.repeat(colour, 3)
        for c in np.unique(colour).tolist():
            cv2.polylines(frame, points[colour == c], False, _ARROW_BGR[c], ARROW_THICKNESS_PX, cv2.LINE_AA,
                          ARROW_SHIFT)


def _fit_text(lines: tuple[str, ...], width: int) -> tuple[str, float]:
    """(text, scale): the first of `lines` (longest first) at the largest of TEXT_SCALES whose width,
    outline included, leaves the margin TEXT_ORIGIN[0] on both sides of a `width` pixels frame; the
    last line at the smallest scale (cut off at the edge) when none does."""
    import cv2
    room = width - 2 * TEXT_ORIGIN[0]
    for text in lines:
        for scale in TEXT_SCALES:
            if cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][0] + 2 <= room:   # + the outline
                return text, scale
    return lines[-1], TEXT_SCALES[-1]


def _text_line(frame: np.ndarray, lines: tuple[str, ...], top: bool) -> None:
    """The first of `lines` that fits the frame's width (`_fit_text`), in white with a dark outline
    on a darkened band at the top (or the bottom) of `frame`."""
    import cv2
    text, scale = _fit_text(lines, frame.shape[1])
    band = frame[:BAND_PX] if top else frame[-BAND_PX:]
    ink = np.zeros(band.shape[:2], np.uint8)
    cv2.putText(ink, text, TEXT_ORIGIN, cv2.FONT_HERSHEY_SIMPLEX, scale, 255, 1, cv2.LINE_AA)
    # the outline is the thin text's ink grown a pixel each way, drawn once (eight shifted copies of
    # the text cost eight putText calls a line). Not thicker text: OpenCV draws that in a bolder face
    # whose glyphs advance further, so a thickness-3 outline ran ahead of the white text and its
    # last "s" stood beside the white one: "deg/ss"
    band //= 2                                          # darken behind the text line
    shade = cv2.cvtColor(255 - cv2.dilate(ink, _OUTLINE_KERNEL), cv2.COLOR_GRAY2BGR)
    cv2.multiply(band, shade, band, scale=1 / 255)      # black under the outline ...
    np.maximum(band, ink[..., None], out=band)          # ... the white text on it


class _Assembler:
    """One camera's frames from its image, flow and cells messages, which share the sensor time; with
    equal times (no META) the newest frame still lacking a part takes it. A frame is handed on when
    8 newer ones are pending (or at the end)."""

    def __init__(self):
        self.pending: list[dict] = []

    def add(self, publish_time: int, parts: dict) -> list[dict]:
        for entry in reversed(self.pending):
            if entry["t"] == publish_time and not parts.keys() & entry.keys():
                entry.update(parts)
                return []
        self.pending.append({"t": publish_time, **parts})
        done = []
        while len(self.pending) > 8:
            done.append(self.pending.pop(0))
        return done

    def finish(self) -> list[dict]:
        done, self.pending = self.pending, []
        return done


class _SideBySide:
    """Pairs the first camera's frames with the nearest in sensor time of every other camera: a
    frame of the first waits until each other camera has one at or after its time (at most 16
    frames, for a camera that stopped sending), then `write(entries)` gets it with the others'."""

    WAIT_FRAMES = 16
    KEEP_FRAMES = 64

    def __init__(self, cameras: list[int], write):
        self.primary, self.others = cameras[0], cameras[1:]
        self.queues = {c: deque() for c in cameras}
        self.shown = {c: None for c in self.others}
        self.write = write

    def add(self, camera: int, entry: dict) -> None:
        if "image" not in entry or camera not in self.queues:
            return
        self.queues[camera].append(entry)
        if camera != self.primary and len(self.queues[camera]) > self.KEEP_FRAMES:
            self.queues[camera].popleft()
        self.drain(final=False)

    def drain(self, final: bool) -> None:
        primary = self.queues[self.primary]
        while primary:
            t = primary[0]["t"]
            waiting = any(not self.queues[c] or self.queues[c][-1]["t"] < t for c in self.others)
            if waiting and not final and len(primary) <= self.WAIT_FRAMES:
                return
            entries = [primary.popleft()]
            for c in self.others:
                q = self.queues[c]
                while len(q) >= 2 and abs(q[1]["t"] - t) <= abs(q[0]["t"] - t):
                    q.popleft()
                if q:
                    self.shown[c] = q[0]
                entries.append(self.shown[c])
            self.write(entries)


def _export_mp4(path: Path, out: Path, progress: Progress | None) -> Path:
    import cv2
    s = _survey(path, sizes=True, magnitudes=True)
    cameras = sorted(s.first_image_hw)
    if not cameras:
        raise _nothing_to_export(path, s, "camera image (/camera/<i>/image)")
    fps = _frame_rate(s.image_times[cameras[0]])
    px_per_flow_unit = _video_arrow_scale(s.flow_magnitudes, s.flow_block_px)   # one for every camera
    s.flow_magnitudes.clear()
    renderer = _Renderer(*s.first_image_hw[cameras[0]], px_per_flow_unit)    # every panel this size
    with_estimate = bool(s.counts.get(topics.SERIAL_ESTIMATE))
    with_truth = bool(s.counts.get(topics.SIM_TRUTH))
    size = (renderer.size[0] * len(cameras), renderer.size[1])
    tmp = _partial(out)
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, size, True)
    try:
        if not writer.isOpened():
            raise ValueError(f"cannot write {out}: OpenCV could not open an mp4v video writer for it "
                             f"(does the folder exist, and does the name end in .mp4?).")
        estimates: dict[int, tuple[float, float]] = {}      # seq -> (axis, rate) of the recent estimates
        truths: dict[int, tuple[float, float]] = {}         # seq -> (axis, rate) of the recent truths
        newest_estimate: list = [None]                      # (seq, axis, rate)

        def write(entries: list[dict | None]) -> None:
            first = entries[0]
            seq = (first.get("cells") or {}).get("seq")
            shown = (seq, *estimates[seq]) if seq in estimates else first.get("estimate")
            # the truth goes on the line of the estimate to compare it with: the fused one's, by its
            # seq (else the frame's), or without fused estimates the first camera's, by its cells' seq
            truth_seq = shown[0] if with_estimate and shown is not None else seq
            truth = _nearest_truth(truths, truth_seq) if with_truth else None
            panels = []
            for k, (camera, entry) in enumerate(zip(cameras, entries)):
                label = f"cam {camera}" if len(cameras) > 1 else ""
                if entry is None:
                    lines = (f"{label}   no image yet" if label else "no image yet",)
                    panels.append(renderer.render(None, None, lines))
                    continue
                line_truth = truth if k == 0 and not with_estimate else None
                lines = tuple(camera_text(entry.get("cells"), line_truth, label, short) for short in (False, True))
                panels.append(renderer.render(entry["image"], entry.get("flow"), lines))
            frame = np.hstack(panels) if len(panels) > 1 else panels[0]
            for k in range(1, len(panels)):                  # a dark line between the panels
                frame[:, k * renderer.size[0] - 1:k * renderer.size[0] + 1] = 0
            if with_estimate:
                estimate = None if shown is None else shown[1:]
                _text_line(frame, tuple(fused_text(estimate, truth, short) for short in (False, True)), top=False)
            writer.write(frame)

        mixer = _SideBySide(cameras, write)
        assemblers = {c: _Assembler() for c in cameras}
        parts: dict[str, tuple[int, str] | None] = {}
        ticker = _Ticker(progress, s.total)
        for msg in scan(path, canonical=True):
            ticker.tick()
            try:
                if msg.topic == topics.SERIAL_ESTIMATE:
                    r = topics.decode_serial_estimate(msg.data)
                    newest_estimate[0] = (r.seq, r.axis_deg, r.rate_dps)
                    _keep_recent(estimates, r.seq, (r.axis_deg, r.rate_dps))
                    continue
                if msg.topic == topics.SIM_TRUTH:
                    r = topics.decode_truth(msg.data)
                    _keep_recent(truths, r.seq, (r.axis_deg, r.rate_dps))
                    continue
                if msg.topic not in parts:
                    parts[msg.topic] = _camera_part(msg.topic)
                camera_part = parts[msg.topic]
                if camera_part is None or camera_part[0] not in assemblers:
                    continue
                camera, part = camera_part
                if part == "image":
                    new = {"image": _decode_image(msg)[0], "estimate": newest_estimate[0]}
                elif part == "flow":
                    stride, _, values = topics.decode_flow(msg.data)
                    new = {"flow": _flow_field(values, stride)}
                else:
                    d = json.loads(msg.data)
                    new = {"cells": {"t_us": d.get("t_us"), "seq": d.get("seq"), "axis_deg": _nan(d.get("axis_deg")),
                                     "rate_dps": _nan(d.get("rate_dps"))}}
                for entry in assemblers[camera].add(msg.publish_time, new):
                    mixer.add(camera, entry)
            except _DECODE_ERRORS:
                continue
        for camera, assembler in assemblers.items():
            for entry in assembler.finish():
                mixer.add(camera, entry)
        mixer.drain(final=True)
        writer.release()
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise ValueError(f"cannot write {out}: OpenCV wrote no video.")
        os.replace(tmp, out)
        ticker.finish()
    except OSError as exc:
        raise _cannot_write(out, exc) from None
    finally:
        writer.release()
        _remove(tmp)
    return out


# --- entry point ----------------------------------------------------------------------------------

_EXPORTERS = {"csv": _export_csv, "hdf5": _export_hdf5, "npz": _export_npz, "parquet": _export_parquet,
              "mp4": _export_mp4}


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
    (default `<stem>_parquet`), a file per topic. Raises ValueError (one sentence) for an unknown format, a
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
    if fmt == "parquet" and out.exists():
        if not _is_parquet_folder(out):
            raise ValueError(f"cannot write {out}: a Parquet export is a folder, and this is a file or a folder "
                             f"with other files than .parquet ones.")
    else:
        _check_output(path, out)
    if isinstance(progress, TextProgress) and progress.label is None:
        progress.label = f"export {fmt}"
    try:
        return _EXPORTERS[fmt](path, out, progress)
    finally:
        if isinstance(progress, TextProgress):
            progress.close()
