"""The recorder: a thread fed directly by the link workers, writing MCAP.

Crash safety: every FLUSH_PERIOD_S (0.5 s) the open chunk is closed and written
(`Writer.flush()`) and the file is fsync'ed: a `kill -9` or a power loss loses at most the last
half second (plus whatever a drive's own write cache holds back). Back pressure: the queue between the links
and the recorder is bounded; when it is full a message is dropped and counted, and the count is
written into the file as a /recorder/events message, so a gap in a recording is never silent.
A write error (disk full, unwritable path) stops the recording cleanly: what was flushed stays
readable (`groundstation recover` completes it), the error is kept for the GUI, nothing raises
into the caller.

Long sessions (`Split`, `record --split`): at a flush, when the part being written has reached its
size or length, the recorder finishes it (summary, footer, fsync) and starts the next, between two
messages' records, so a camera frame's messages never straddle two parts and nothing is lost or
written twice; every part carries the session's metadata and its own `part` record.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import re
import socket
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

from mcap.writer import CompressionType

from transports.codecs import Frame
from transports.sensor_time import SensorClocks, clock_key

from groundstation import topics
from groundstation.streams.sink import QueuedSink
from groundstation.recording.mcap_io import Writer

log = logging.getLogger(__name__)

FLUSH_PERIOD_S = 0.5
QUEUE_CAPACITY = 20_000             # ~57 s of 350 Hz records, or ~1.5 GB of frames never: frames are ~290 kB
CHUNK_SIZE = 4 * 1024 * 1024        # the flush timer, not the size, closes chunks at the stream rates


@dataclass(frozen=True)
class Split:
    """When a recording rotates to its next part: after `max_bytes` written or `max_s` seconds
    (either may be None). The parts are `<folder>/<stem>-NNNN.mcap` (`part_path`), each a complete
    MCAP file with the session's metadata and its own `part` metadata (index, session id)."""

    max_bytes: int | None = None
    max_s: float | None = None

    def __post_init__(self):
        if self.max_bytes is None and self.max_s is None:
            raise ValueError("a split needs a size or a duration")
        if self.max_bytes is not None and self.max_bytes < MIN_SPLIT_BYTES:
            raise ValueError(f"a split size is at least {MIN_SPLIT_BYTES // 10**6} MB")
        if self.max_s is not None and self.max_s < MIN_SPLIT_S:
            raise ValueError(f"a split duration is at least {MIN_SPLIT_S:g} s")

    def due(self, part_bytes: int, part_s: float) -> bool:
        return ((self.max_bytes is not None and part_bytes >= self.max_bytes)
                or (self.max_s is not None and part_s >= self.max_s))


MIN_SPLIT_BYTES = 10**6
MIN_SPLIT_S = 1.0
_SIZE_UNITS = {"b": 1, "kb": 10**3, "mb": 10**6, "gb": 10**9, "kib": 2**10, "mib": 2**20, "gib": 2**30}
_TIME_UNITS = {"s": 1.0, "min": 60.0, "m": 60.0, "h": 3600.0}


def parse_split(text: str) -> Split:
    """`--split SIZE|DURATION`: 500MB, 2GiB, 1.5GB; 30s, 10min, 1h (ValueError with a sentence)."""
    m = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([a-zA-Z]+)\s*", text)
    unit = m.group(2).lower() if m else ""
    if m and unit in _SIZE_UNITS:
        return Split(max_bytes=int(float(m.group(1)) * _SIZE_UNITS[unit]))
    if m and unit in _TIME_UNITS:
        return Split(max_s=float(m.group(1)) * _TIME_UNITS[unit])
    raise ValueError(f"--split takes a size (500MB, 2GB) or a duration (30s, 10min, 1h), got {text!r}")


def split_folder(path: str | Path) -> Path:
    """The folder of a split recording named `path` (`flight.mcap` -> `flight/`)."""
    path = Path(path)
    return path.with_suffix("") if path.suffix == ".mcap" else path


def part_path(folder: Path, index: int) -> Path:
    return folder / f"{folder.name}-{index:04d}.mcap"


class Recorder(QueuedSink):
    """Records the hub's recorded topics into `path`, or with `split` into the parts of the folder
    `split_folder(path)` (which must not exist or be empty). A queued sink (`streams.sink`) that
    drains its queue when stopped and writes /link/stats into the file once a second."""

    DROP_KEY = "recorder_dropped"
    DRAIN_ON_STOP = True

    def __init__(self, path: str | Path, hub=None, session: dict | None = None,
                 compression: CompressionType = CompressionType.ZSTD, opener=open, queue_capacity: int | None = None,
                 split: Split | None = None):
        super().__init__(hub, QUEUE_CAPACITY if queue_capacity is None else queue_capacity, "recorder")
        self.split = split
        self.folder = split_folder(path) if split else None
        self.parts: list[Path] = []
        self.error: str | None = None
        self.written = 0
        self.written_by_family: dict[str, int] = {}     # every message written, by topics.family
        self.frames = 0
        self.records = 0
        self._dropped_reported = 0
        # serial records offered without a stamp (not through a hub) get one here, the hub's way
        self._clocks = SensorClocks()
        self._compression, self._opener = compression, opener
        self._session = {"start_time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                         "host": socket.gethostname(), "python": platform.python_version(),
                         "settings": json.dumps(session or {}, default=str), "versions": json.dumps(_versions())}
        self._session_id = uuid.uuid4().hex
        self._closed_bytes = 0                      # of the parts before the one being written
        if self.folder is not None:
            if self.folder.exists() and (not self.folder.is_dir() or any(self.folder.iterdir())):
                raise ValueError(f"cannot record the parts into {self.folder}: it exists and is not an empty folder")
            try:
                self.folder.mkdir(exist_ok=True)
            except OSError as exc:
                raise ValueError(f"cannot record to {self.folder}: {exc.strerror or exc}") from None
        self.started = time.monotonic()
        self._open_part(part_path(self.folder, 0) if self.folder is not None else Path(path))
        self._start()

    def _open_part(self, path: Path) -> None:
        """Open `path` and write the MCAP header and the session's metadata (ValueError with a sentence)."""
        self.path = path
        try:
            self._fh = self._opener(path, "wb")
        except OSError as exc:
            raise ValueError(f"cannot record to {path}: {exc.strerror or exc}") from None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self._part_started = time.monotonic()
        try:                                        # the header is the first write: a full disk shows here
            self._writer = Writer(self._fh, chunk_size=CHUNK_SIZE, compression=self._compression)
            self._writer.start(profile="", library="vs-groundstation")
            self._writer.add_metadata("session", self._session)
            if self.split is not None:
                self._writer.add_metadata("part", {"index": str(len(self.parts)), "session_id": self._session_id,
                                                   "previous": self.parts[-1].name if self.parts else ""})
        except OSError as exc:
            try:
                self._fh.close()
            except OSError:
                pass
            raise ValueError(f"cannot record to {path}: {exc.strerror or exc}") from None
        self.parts.append(path)

    def _finish_part(self) -> int:
        """Write the summary and footer, close the file; returns its size."""
        self._writer.finish()
        self._fh.flush()
        os.fsync(self._fh.fileno())
        size = self._fh.tell()
        self._fh.close()
        return size

    def _rotate(self) -> None:
        """Finish this part and start the next (on the recorder thread, between two messages' records)."""
        self._closed_bytes += self._finish_part()
        try:
            self._open_part(part_path(self.folder, len(self.parts)))
        except ValueError as exc:
            raise OSError(str(exc)) from None

    # --- called on the link workers' threads (`offer`: see streams.sink) ---------------------------
    def _accept(self, topic: str, message, t_rx: float):
        if topics.has_sensor_time(topic, message):
            # stamped as it is offered, not after the queue's drops (a hub has stamped it already)
            return self._clocks.stamp(message, t_rx)
        return message

    # --- the recorder thread --------------------------------------------------------------------
    def _channel(self, topic: str, schema_name: str | None, encoding: str = "json", metadata=None) -> int:
        key = topic if schema_name is None else f"{topic}|{schema_name}"
        cid = self._channels.get(key)
        if cid is None:
            sid = 0
            if schema_name is not None:
                sid = self._schemas.get(schema_name)
                if sid is None:
                    sid = self._writer.register_schema(schema_name, "jsonschema", topics.schema_bytes(schema_name))
                    self._schemas[schema_name] = sid
            cid = self._writer.register_channel(topic, encoding, sid, metadata or {})
            self._channels[key] = cid
        return cid

    def _write(self, topic: str, schema: str | None, data: bytes, t_rx: float, publish_ns: int, seq: int = 0,
               encoding: str = "json", metadata=None) -> None:
        self._writer.add_message(self._channel(topic, schema, encoding, metadata), log_time=self.log_ns(t_rx),
                                 data=data, publish_time=publish_ns, sequence=seq % 2**32)
        self.written += 1
        name = topics.family(topic)
        self.written_by_family[name] = self.written_by_family.get(name, 0) + 1

    def _handle(self, topic: str, message, t_rx: float) -> None:
        st = getattr(message, "sensor_time", None)
        if st is not None and st.event:
            self._clock_event(message, t_rx)
        for r in topics.to_record(message):
            self._write(r.topic, r.schema, r.data, t_rx, r.publish_ns, r.sequence, r.encoding, r.metadata)
        if topic == topics.SERIAL_CELLS:
            self.records += 1
        elif topics.parse_camera_topic(topic) is not None:
            self.frames += 1

    def _clock_event(self, message, t_rx: float) -> None:
        """A wrap of the sensor's u32 clock or a reboot of the sensor, as /recorder/events: which clock
        (`sensor_time.clock_key`: a camera's CELLS, its STATUS, "estimate", its frames), the boot, the
        wire and the unwrapped time of the first record after it."""
        st = message.sensor_time
        wire = message.meta if isinstance(message, Frame) else message      # a frame's clock is its META's
        event = {"event": "sensor_clock_wrap" if st.event == "wrap" else "sensor_reboot", "clock": str(clock_key(message)),
                 "epoch": st.epoch, "t_us": wire.t_us, "t_us_unwrapped": st.t_us, "seq": wire.seq}
        self._write(topics.RECORDER_EVENTS, "vs.RecorderEvent", topics.dumps(event), t_rx, 0)   # a station topic

    def _link_stats(self, now: float) -> None:
        if self.hub is None:
            return
        self._write(topics.LINK_STATS, "vs.LinkStats", self.link_stats_document(), now, 0)

    def _report_drops(self, now: float) -> None:
        if self.dropped != self._dropped_reported:
            dropped = self.dropped
            self._write(topics.RECORDER_EVENTS, "vs.RecorderEvent",
                        topics.dumps({"event": "dropped", "dropped": dropped}), now, 0)
            self._dropped_reported = dropped

    def _each_second(self, now: float) -> None:
        self._link_stats(now)
        self._report_drops(now)

    def _each_pass(self, now: float) -> None:
        if now >= self._next_flush:
            self._next_flush = now + FLUSH_PERIOD_S
            self._writer.flush()
            os.fsync(self._fh.fileno())
            if self.split is not None and self.split.due(self._fh.tell(), now - self._part_started):
                self._rotate()

    def _run(self) -> None:
        self._next_flush = time.monotonic() + FLUSH_PERIOD_S
        try:
            super()._run()                           # until stopped and the queue is empty
            self._report_drops(time.monotonic())     # drops since the last 1 s tick go into the file too
            self._finish_part()
        except OSError as exc:
            self.error = f"recording stopped: cannot write {self.path}: {exc.strerror or exc}"
            self._stop.set()
        except Exception as exc:                    # never a silent end: the GUI and `record` show this
            log.exception("recorder stopped by an error")
            self.error = f"recording stopped by an error: {type(exc).__name__}: {exc}"
            self._stop.set()
        finally:
            try:
                self._fh.close()
            except OSError:
                pass

    # --- control ----------------------------------------------------------------------------------
    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    @property
    def bytes_written(self) -> int:
        """Of every part so far."""
        try:
            return self._closed_bytes + self.path.stat().st_size
        except OSError:
            return self._closed_bytes

    @property
    def output(self) -> Path:
        """What was named: the file, or the folder of the parts."""
        return self.folder if self.folder is not None else self.path

    def stop(self, timeout: float = 10.0) -> str | None:
        """Write what is queued, finish the file; returns the error, if recording failed."""
        self._leave(timeout)
        return self.error


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version
    out = {}
    for name in ("vs-groundstation", "mcap", "numpy", "PySide6-Essentials", "pyqtgraph", "python-can", "pyserial"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            pass
    return out
