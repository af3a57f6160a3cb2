"""The recorder: a thread fed directly by the link workers, writing MCAP.

Crash safety: every FLUSH_PERIOD_S (0.5 s) the open chunk is closed and written
(`Writer.flush()`) and the file is fsync'ed: a `kill -9` or a power loss loses at most the last
half second (plus whatever a drive's own write cache holds back). Back pressure: the queue between the links
and the recorder is bounded; when it is full a message is dropped and counted, and the count is
written into the file as a /recorder/events message, so a gap in a recording is never silent.
A write error (disk full, unwritable path) stops the recording cleanly: what was flushed stays
readable (`groundstation recover` completes it), the error is kept for the GUI, nothing raises
into the caller.
"""

from __future__ import annotations

import json
import logging
import math
import os
import platform
import queue
import socket
import threading
import time
from pathlib import Path

from mcap.writer import CompressionType, Writer

from groundstation import topics

log = logging.getLogger(__name__)

FLUSH_PERIOD_S = 0.5
STATS_PERIOD_S = 1.0
QUEUE_CAPACITY = 20_000             # ~57 s of 350 Hz records, or ~1.5 GB of frames never: frames are ~290 kB
CHUNK_SIZE = 4 * 1024 * 1024        # the flush timer, not the size, closes chunks at the stream rates


class Recorder:
    def __init__(self, path: str | Path, hub=None, session: dict | None = None,
                 compression: CompressionType = CompressionType.ZSTD, opener=open, queue_capacity: int | None = None):
        self.path = Path(path)
        self.hub = hub
        self.error: str | None = None
        self.dropped = 0
        self.written = 0
        self.frames = 0
        self.records = 0
        self._queue: queue.Queue = queue.Queue(QUEUE_CAPACITY if queue_capacity is None else queue_capacity)
        self._stop = threading.Event()
        self._dropped_reported = 0
        # receive times are monotonic; log_time is wall clock: one offset fixed at the start
        self._wall_offset_ns = time.time_ns() - time.monotonic_ns()
        try:
            self._fh = opener(self.path, "wb")
        except OSError as exc:
            raise ValueError(f"cannot record to {self.path}: {exc.strerror or exc}") from None
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.started = time.monotonic()
        try:                                        # the header is the first write: a full disk shows here
            self._writer = Writer(self._fh, chunk_size=CHUNK_SIZE, compression=compression)
            self._writer.start(profile="", library="vs-groundstation")
            self._writer.add_metadata("session", {
                "start_time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "host": socket.gethostname(),
                "python": platform.python_version(), "settings": json.dumps(session or {}, default=str),
                "versions": json.dumps(_versions())})
        except OSError as exc:
            try:
                self._fh.close()
            except OSError:
                pass
            raise ValueError(f"cannot record to {self.path}: {exc.strerror or exc}") from None
        self._thread = threading.Thread(target=self._run, name="recorder", daemon=True)
        self._thread.start()
        if hub is not None:
            hub.add_sink(self.offer)

    # --- called on the link workers' threads ---------------------------------------------------
    def offer(self, topic: str, message, t_rx: float) -> None:
        """A hub sink: queue what is recorded (see `topics.to_record`), drop and count when full."""
        if self._stop.is_set() or not topics.is_recorded(topic):
            return
        try:
            self._queue.put_nowait((topic, message, t_rx))
        except queue.Full:
            self.dropped += 1

    # --- the recorder thread --------------------------------------------------------------------
    def _channel(self, topic: str, schema_name: str | None, encoding: str = "json", metadata=None) -> int:
        key = topic if schema_name is None else f"{topic}|{schema_name}"
        cid = self._channels.get(key)
        if cid is None:
            sid = 0
            if schema_name is not None:
                sid = self._schemas.get(schema_name)
                if sid is None:
                    sid = self._writer.register_schema(schema_name, "jsonschema",
                                                       json.dumps(topics.schema(schema_name)).encode())
                    self._schemas[schema_name] = sid
            cid = self._writer.register_channel(topic, encoding, sid, metadata or {})
            self._channels[key] = cid
        return cid

    def _write(self, topic: str, schema: str | None, data: bytes, t_rx: float, publish_ns: int, seq: int = 0,
               encoding: str = "json", metadata=None) -> None:
        log_ns = int(t_rx * 1e9) + self._wall_offset_ns
        self._writer.add_message(self._channel(topic, schema, encoding, metadata), log_time=log_ns,
                                 data=data, publish_time=publish_ns, sequence=seq % 2**32)
        self.written += 1

    def _record(self, topic: str, message, t_rx: float) -> None:
        for r in topics.to_record(message):
            self._write(r.topic, r.schema, r.data, t_rx, r.publish_ns, r.sequence, r.encoding, r.metadata)
        if topic == topics.SERIAL_CELLS:
            self.records += 1
        elif topics.parse_camera_topic(topic) is not None:
            self.frames += 1

    def _link_stats(self, now: float) -> None:
        if self.hub is None:
            return
        links = {s.name: {"messages_per_s": s.messages_per_s, "bytes_per_s": s.bytes_per_s, "lost": s.lost,
                          "loss_percent": s.loss_percent, "last_seen_age_s": _finite(s.last_seen_age_s),
                          "jitter_ms": _finite(s.jitter_ms), "counters": s.counters}
                 for s in self.hub.link_snapshots()}
        self._write(topics.LINK_STATS, "vs.LinkStats", topics.dumps({"links": links, "recorder_dropped": self.dropped}),
                    now, 0)

    def _report_drops(self, now: float) -> None:
        if self.dropped != self._dropped_reported:
            dropped = self.dropped
            self._write(topics.RECORDER_EVENTS, "vs.RecorderEvent",
                        topics.dumps({"event": "dropped", "dropped": dropped}), now, 0)
            self._dropped_reported = dropped

    def _run(self) -> None:
        next_flush = time.monotonic() + FLUSH_PERIOD_S
        next_stats = time.monotonic() + STATS_PERIOD_S
        try:
            while not (self._stop.is_set() and self._queue.empty()):
                try:
                    topic, message, t_rx = self._queue.get(timeout=0.05)
                    self._record(topic, message, t_rx)
                except queue.Empty:
                    pass
                except (ValueError, TypeError, KeyError, AttributeError) as exc:   # a message that cannot be encoded
                    self.dropped += 1
                    log.warning("recorder: dropped a %s message it cannot encode: %s", topic, exc)
                now = time.monotonic()
                if now >= next_stats:
                    next_stats += STATS_PERIOD_S
                    self._link_stats(now)
                    self._report_drops(now)
                if now >= next_flush:
                    next_flush = now + FLUSH_PERIOD_S
                    self._writer.flush()
                    os.fsync(self._fh.fileno())
            self._report_drops(time.monotonic())     # drops since the last 1 s tick go into the file too
            self._writer.finish()
            self._fh.flush()
            os.fsync(self._fh.fileno())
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
    def running(self) -> bool:
        return self._thread.is_alive()

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    @property
    def bytes_written(self) -> int:
        try:
            return self.path.stat().st_size
        except OSError:
            return 0

    def stop(self, timeout: float = 10.0) -> str | None:
        """Write what is queued, finish the file; returns the error, if recording failed."""
        if self.hub is not None:
            self.hub.remove_sink(self.offer)
        self._stop.set()
        self._thread.join(timeout)
        return self.error


def _finite(x):
    return x if isinstance(x, (int, float)) and math.isfinite(x) else None


def _versions() -> dict:
    from importlib.metadata import PackageNotFoundError, version
    out = {}
    for name in ("vs-groundstation", "mcap", "numpy", "PySide6-Essentials", "pyqtgraph", "python-can", "pyserial"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            pass
    return out
