"""Replay of a recording into a DataHub, so that every view behaves as it does live: no Qt here.

`Recording.load(path)` reads an MCAP file once (complete or cut short, via `mcap_io.scan`) and
keeps its messages sorted by log_time. `ReplaySource` is a Source whose worker thread advances a
replay clock (replay time += wall dt x speed while playing) and delivers every message with
log_time <= replay time to the hub as the live links would: CellsRecord and StatusRecord to
`on_serial`, one `Frame` per recorded frame (image + flow + camera cells recombined) to `on_udp`,
the simulator's truth to `on_truth`.

Time: the hub's `clock` is replaced by the replay clock (`ReplaySource.position_mono`), so the
GUI's "now" and the receive times the hub stamps are replay time and its 10 s windows work at any
speed, paused or scrubbing. A delivered message is stamped with its own recorded receive time, not
with the worker's tick, so the strip charts keep the recorded timing. `position_mono` is the
position plus an offset that jumps forward by HISTORY_S at every seek: it never goes backwards,
as the GUI and LinkStats expect of a clock, and what was delivered before a seek is older than
every history window. On a seek (and a step back) the hub's ring buffers are replaced by ones
holding the HISTORY_S before the new position.
"""

from __future__ import annotations

import logging
import math
import struct
import threading
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from transports import icd
from transports.codecs import Frame, ImageJpeg, ImageRaw, Meta, SequenceTracker
from transports.stats import RATE_WINDOW_S, LinkStats

from groundstation import topics
from groundstation.streams.hub import HISTORY_S, DataHub
from groundstation.recording.mcap_io import RecordedMessage, scan
from groundstation.streams.source import Source
from groundstation.topics import decode_camera_cells, decode_flow_message, decode_image, decode_serial_status, decode_truth

log = logging.getLogger(__name__)

SPEED_MIN, SPEED_MAX = 0.1, 10.0
TICK_S = 0.005                  # worker period while playing: 200 deliveries/s
SEEK_GAP_S = HISTORY_S          # the replay clock jumps this far forward at a seek
_NS = 1_000_000_000

# what the timeline delivers; other topics (/link/stats, /recorder/events) are counted, not played
CELLS, STATUS, TRUTH, FRAME = range(4)
_CAMERA_TOPICS = (topics.CAMERA_IMAGE, topics.CAMERA_FLOW, topics.CAMERA_CELLS)
_DECODE_ERRORS = (ValueError, KeyError, TypeError, IndexError, AttributeError, struct.error)



def _serial_wire(payload: int) -> int:
    """Bytes on the serial wire for a payload: COBS(type, version, payload, crc) + delimiter."""
    body = icd.SERIAL_HEADER.size + payload + icd.SERIAL_CRC.size
    return body + 1 + body // 254 + len(icd.SERIAL_DELIMITER)


_CELLS_WIRE = _serial_wire(icd.SERIAL_CELLS_PAYLOAD.size)       # 112 bytes, for the link panel's kB/s
_STATUS_WIRE = _serial_wire(icd.SERIAL_STATUS_PAYLOAD.size)


# ============================================================================ the recording

@dataclass
class ReplayConfig:
    """A recording to replay, as a source of the hub."""
    path: str


@dataclass(frozen=True, slots=True)
class RecordedFrame:
    """The messages of one camera frame (image, flow and cells share publish_time and log_time)."""

    log_time: int
    publish_time: int
    sequence: int                       # the recorder writes frame_id as the MCAP sequence
    image: RecordedMessage | None = None
    flow: RecordedMessage | None = None
    cells: RecordedMessage | None = None


_FRAME_PART = {topics.CAMERA_IMAGE: "image", topics.CAMERA_FLOW: "flow", topics.CAMERA_CELLS: "cells"}


class Recording:
    """A recording loaded once: `messages` sorted by log_time (file order among equal times),
    `by_topic[topic]` the same per topic, `frames` the camera messages recombined per frame."""

    def __init__(self, path: Path, messages: list[RecordedMessage], complete: bool, stopped_by: str,
                 metadata: dict[str, dict]):
        self.path = path
        self.messages = messages
        self.complete = complete
        self.stopped_by = stopped_by          # what ended a truncated file ('' when complete)
        self.metadata = metadata
        self.start_ns = messages[0].log_time
        self.end_ns = max(m.log_time for m in messages)
        self.by_topic: dict[str, list[RecordedMessage]] = {}
        for m in messages:
            self.by_topic.setdefault(m.topic, []).append(m)
        self.counts = {topic: len(ms) for topic, ms in self.by_topic.items()}
        self.frames = self._group_frames()
        self._index()

    @classmethod
    def load(cls, path) -> "Recording":
        """Read the file; ValueError with one sentence for a missing, unreadable or empty file."""
        path = Path(path)
        if path.is_dir():
            raise ValueError(f"{path} is a directory, not a recording")
        s = scan(path)                        # ValueError: no such file
        messages = list(s)                    # ValueError: cannot open
        if not messages:
            raise ValueError(f"{path}: no messages to replay (an empty file, or not an MCAP recording)")
        messages.sort(key=lambda m: m.log_time)
        return cls(path, messages, s.complete, "" if s.complete else s.stopped_by, dict(s.metadata))

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / _NS

    def _group_frames(self) -> list[RecordedFrame]:
        """Consecutive camera messages with one publish_time form a frame; a topic seen twice
        starts the next frame (frames without META all have publish_time 0)."""
        frames, parts, first = [], {}, None
        self._frame_of_first: dict[int, RecordedFrame] = {}      # id(first message) -> its frame

        def close():
            frame = RecordedFrame(first.log_time, first.publish_time, first.sequence, **parts)
            frames.append(frame)
            self._frame_of_first[id(first)] = frame

        for m in self.messages:
            part = _FRAME_PART.get(m.topic)
            if part is None:
                continue
            if parts and (part in parts or m.publish_time != first.publish_time):
                close()
                parts = {}
            if not parts:
                first = m
            parts[part] = m
        if parts:
            close()
        return frames

    def _index(self) -> None:
        """The timeline the replay walks: one event per delivered message or frame, by log_time."""
        kinds = {topics.SERIAL_CELLS: CELLS, topics.SERIAL_STATUS: STATUS, topics.SIM_TRUTH: TRUTH}
        ns, kind, items = [], [], []
        for m in self.messages:
            k = kinds.get(m.topic)
            if k is None and m.topic in _CAMERA_TOPICS:
                frame = self._frame_of_first.get(id(m))
                if frame is None:
                    continue
                k, m = FRAME, frame
            elif k is None:
                continue
            ns.append(m.log_time)
            kind.append(k)
            items.append(m)
        self.event_ns = np.array(ns, np.int64)
        self.event_kind = np.array(kind, np.int8)
        self.event_items = items
        self.cells_events = np.flatnonzero(self.event_kind == CELLS)
        self.status_events = np.flatnonzero(self.event_kind == STATUS)
        self.frame_events = np.flatnonzero(self.event_kind == FRAME)


def assemble_frame(recorded: RecordedFrame, malformed=lambda: None) -> Frame:
    """The Frame the live UDP link would have delivered. META is not recorded: it is rebuilt from
    what the other sections carry (seq, t_us, width, height); gain and exposure are NaN and camera 0.
    A section that does not decode is left out and reported through `malformed()`."""
    frame_id, seq, t_us = recorded.sequence, 0, recorded.publish_time // 1000
    image = flow = cells = None
    if recorded.cells is not None:
        try:
            frame_id, seq, t_us, cells = decode_camera_cells(recorded.cells.data)
        except _DECODE_ERRORS:
            malformed()
    if recorded.image is not None:
        try:
            image = decode_image(recorded.image.data, recorded.image.schema)
        except _DECODE_ERRORS:
            malformed()
    if recorded.flow is not None:
        try:
            flow = decode_flow_message(recorded.flow.data)
        except _DECODE_ERRORS:
            malformed()
    width, height = (image.width, image.height) if isinstance(image, ImageRaw) else (0, 0)
    meta = Meta(seq, t_us, math.nan, math.nan, width, height, 0)
    return Frame(frame_id & 0xFFFFFFFF, meta, image, flow, cells)


def frame_datagrams(frame: Frame) -> list[int]:
    """Sizes of the UDP datagrams that carried this frame (section headers, fragment headers)."""
    head = icd.SECTION_HEADER.size
    n = head + icd.META.size if frame.meta is not None else 0
    if isinstance(frame.image, ImageRaw):
        n += head + frame.image.width * frame.image.height
    elif isinstance(frame.image, ImageJpeg):
        n += head + len(frame.image.data)
    if frame.flow is not None:
        n += head + icd.FLOW_HEADER.size + 4 * frame.flow.h * frame.flow.w
    if frame.cells is not None:
        n += head + icd.UDP_CELLS.size
    return _datagrams(n)


def recorded_frame_datagrams(recorded: RecordedFrame) -> list[int]:
    """frame_datagrams() estimated without decoding: the image from its base64 length (within the
    JSON fields, a few hundred bytes), the flow exactly (recorded as on the wire)."""
    head = icd.SECTION_HEADER.size
    n = head + icd.META.size
    if recorded.image is not None:
        n += head + len(recorded.image.data) * 3 // 4
    if recorded.flow is not None:
        n += head + len(recorded.flow.data)
    if recorded.cells is not None:
        n += head + icd.UDP_CELLS.size
    return _datagrams(n)


def _datagrams(frame_len: int) -> list[int]:
    step = icd.UDP_MAX_PAYLOAD
    count = max(1, -(-frame_len // step))
    return [icd.UDP_HEADER_SIZE + min(step, frame_len - i * step) for i in range(count)]


# ============================================================================ the source

class ReplayLink:
    """A pseudo-link for the link panel: `stats` is a LinkStats on the replay clock, so rates,
    age and loss are those of the recording at the replay position (350 msg/s at any speed, not
    stale while paused). Sequence gaps in the replayed stream count as lost."""

    def __init__(self, name: str, clock, lost_key: str):
        self.name = name
        self._clock = clock
        self._lost_key = lost_key
        self.connected = False
        self.status = ""
        self.reset()

    def reset(self) -> None:
        """Fresh statistics (after a seek: what happened before it is no longer the recent past)."""
        self._trackers: dict[int, SequenceTracker] = {}
        stats = LinkStats(self.name, self._clock)
        stats.attach_codec(self)
        stats.connected, stats.status = self.connected, self.status
        self.stats = stats

    def set_state(self, connected: bool, status: str) -> None:
        self.connected, self.status = connected, status
        self.stats.connected, self.stats.status = connected, status

    def counters(self) -> dict[str, int]:
        ts = self._trackers.values()
        return {self._lost_key: sum(t.lost for t in ts), "duplicates": sum(t.duplicates for t in ts),
                "reordered": sum(t.reordered for t in ts)}

    def record(self, sizes, now: float, seq: int | None = None, stream: int = 0) -> None:
        for n in sizes:
            self.stats.record(n, now)
        if seq is not None:
            tracker = self._trackers.get(stream)
            if tracker is None:
                tracker = self._trackers[stream] = SequenceTracker()
            tracker.update(seq & 0xFFFFFFFF)

    # a Source starts and stops its links
    def start(self) -> "ReplayLink":
        return self

    def stop(self) -> None:
        pass


@dataclass(frozen=True, slots=True)
class _Transport:
    """The replay clock, swapped whole so that any thread reads a consistent state without a lock."""

    position_ns: int        # log_time at `wall` (and while paused)
    wall: float
    speed: float
    playing: bool
    offset_s: float         # position_mono = (position_ns - start_ns) / 1e9 + offset_s


class ReplaySource(Source):
    """Plays a Recording into a DataHub. Its worker thread starts with `start()` (or the first
    `play()`); it starts paused at position 0 with the first instant delivered."""

    kind = "replay"

    def __init__(self, hub: DataHub, recording: Recording, *, tick_s: float = TICK_S, wall_clock=time.monotonic):
        super().__init__(hub)
        self.recording = recording
        self._tick_s = tick_s
        self._wall = wall_clock
        self._lock = threading.RLock()            # delivery, seeks and steps
        self._stop_event = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._stamp = threading.local()          # the receive time of the message being delivered
        self._state = _Transport(recording.start_ns, wall_clock(), 1.0, False, 0.0)
        self._cursor = 0                         # next event to deliver
        self._last_frame = -1                    # event index of the frame last given to the hub
        self._shown_ahead = -1                   # a frame shown before its time by a seek or step
        self._frame_sizes: dict[int, list[int]] = {}
        self._n = len(recording.event_items)
        clock = lambda: self.position_mono       # noqa: E731
        self.serial_link = ReplayLink("serial", clock, "lost")
        self.udp_link = ReplayLink("udp", clock, "lost_frames")
        for link in (self.serial_link, self.udp_link):
            self.links.append(link)
            hub.links[link.name] = link
        hub.clock = self._hub_clock

    # --- the clock ------------------------------------------------------------------------------
    def _hub_clock(self) -> float:
        stamp = getattr(self._stamp, "t", None)
        return self.position_mono if stamp is None else stamp

    def _position_ns(self, s: _Transport, wall: float | None = None) -> int:
        if not s.playing:
            return s.position_ns
        wall = self._wall() if wall is None else wall
        return min(self.recording.end_ns, s.position_ns + int((wall - s.wall) * s.speed * _NS))

    def _mono(self, ns: int, offset_s: float) -> float:
        return (ns - self.recording.start_ns) / _NS + offset_s

    @property
    def position_s(self) -> float:
        """Seconds from the start of the recording, 0..duration_s."""
        return (self._position_ns(self._state) - self.recording.start_ns) / _NS

    @property
    def position_mono(self) -> float:
        """The hub's clock: the position plus an offset that only grows (see the module docstring)."""
        s = self._state
        return self._mono(self._position_ns(s), s.offset_s)

    @property
    def playing(self) -> bool:
        return self._state.playing

    @property
    def at_end(self) -> bool:
        """Everything delivered and the position at the end (playing is then False)."""
        with self._lock:
            return self._at_end()

    def _at_end(self) -> bool:
        return self._cursor >= self._n and self._position_ns(self._state) >= self.recording.end_ns

    @property
    def speed(self) -> float:
        return self._state.speed

    @speed.setter
    def speed(self, value: float) -> None:
        value = float(value)
        if not SPEED_MIN <= value <= SPEED_MAX:          # also NaN
            raise ValueError(f"replay speed must be between {SPEED_MIN:g}x and {SPEED_MAX:g}x, got {value!r}")
        with self._lock:
            s, wall = self._state, self._wall()
            self._state = replace(s, position_ns=self._position_ns(s, wall), wall=wall, speed=value)
            self._update_status()

    # --- control --------------------------------------------------------------------------------
    def start(self) -> "ReplaySource":
        with self._lock:
            if self._thread is not None:
                return self
            self._deliver_until(self._position_ns(self._state))
            self._stop_event.clear()
            self._thread = threading.Thread(target=self._run, name="replay", daemon=True)
            self._thread.start()
            for link in self.links:
                link.set_state(True, "")
            self._update_status()
        return self

    def stop(self) -> None:
        self.pause()
        self._stop_event.set()
        self._wake.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(2.0)
        for link in self.links:
            link.set_state(False, f"replay of {self.recording.path.name} stopped")

    def describe(self) -> str:
        r = self.recording
        return f"replay: {r.path.name} ({r.duration_s:.1f} s{'' if r.complete else ', truncated'})"

    def play(self) -> None:
        """Play from the position (from the start when at the end); starts the worker if needed."""
        if self._thread is None:
            self.start()
        with self._lock:
            if self._at_end():
                self._jump(self.recording.start_ns, 0)
            s = self._state
            if not s.playing:
                self._state = replace(s, wall=self._wall(), playing=True)
            self._update_status()
        self._wake.set()

    def pause(self) -> None:
        with self._lock:
            s, wall = self._state, self._wall()
            if s.playing:
                position = self._position_ns(s, wall)
                self._deliver_until(position)
                self._state = replace(s, position_ns=position, wall=wall, playing=False)
                self._update_status()

    def seek(self, t_s: float) -> None:
        """Move to t_s seconds from the start (clamped to the recording); keeps playing if it was.
        Everything at or before that time counts as delivered; the hub then holds the HISTORY_S
        before it (strip charts), the newest status and the frame nearest in time."""
        t_s = float(t_s)
        if math.isnan(t_s):
            raise ValueError("a replay position must be a number of seconds")
        r = self.recording
        position = r.start_ns + round(min(max(t_s, 0.0), r.duration_s) * _NS)
        with self._lock:
            self._jump(position, int(np.searchsorted(r.event_ns, position, "right")))
            self._show_nearest_frame(position)

    def step(self, n: int = 1) -> None:
        """Move n serial records forward (n > 0) or back (n < 0), pausing first. Forward delivers
        what lies between as playing would; back rebuilds the hub's history as a seek does. The
        position becomes the newest record's log_time; the frame nearest in time is shown."""
        n = int(n)
        self.pause()
        r = self.recording
        cells = r.cells_events
        with self._lock:
            if n == 0 or not cells.size:
                return
            newest = int(np.searchsorted(cells, self._cursor)) - 1      # index among the records
            target = min(max(newest + n, 0), cells.size - 1)
            if target == newest:
                return
            event = int(cells[target])
            position = int(r.event_ns[event])
            if target > newest:
                self._deliver_range(self._cursor, event + 1)
                self._state = replace(self._state, position_ns=position, wall=self._wall())
            else:
                self._jump(position, event + 1)
            self._show_nearest_frame(position)

    # --- the worker -----------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop_event.is_set():
            with self._lock:
                s, wall = self._state, self._wall()
                if s.playing:
                    position = self._position_ns(s, wall)
                    self._deliver_until(position)
                    if position >= self.recording.end_ns and self._cursor >= self._n:
                        self._state = replace(s, position_ns=position, wall=wall, playing=False)
                        self._update_status()
                playing = self._state.playing
            if playing:
                self._stop_event.wait(self._tick_s)
            else:
                self._wake.wait(0.5)
                self._wake.clear()

    def _update_status(self) -> None:
        s = self._state
        what = (f"playing at {s.speed:g}x" if s.playing else
                "at the end" if self._at_end() else f"paused ({s.speed:g}x)")
        name = self.recording.path.name
        for link in self.links:
            if link.connected:
                link.set_state(True, f"replay of {name}: {what}")

    # --- delivery (under self._lock) --------------------------------------------------------------
    def _deliver_until(self, position_ns: int) -> None:
        end = int(np.searchsorted(self.recording.event_ns, position_ns, "right"))
        self._deliver_range(self._cursor, end)

    def _deliver_range(self, begin: int, end: int) -> None:
        hub = self.hub
        for i in range(begin, end):
            try:
                self._deliver(i, hub)
            finally:
                self._cursor = i + 1

    def _call(self, link: ReplayLink, fn, *args) -> None:
        try:
            fn(*args)
        except Exception:                     # a view's bug must not stop the replay
            log.exception("replay: a hub subscriber failed")
            link.stats.count("subscriber_errors")

    def _deliver(self, i: int, hub: DataHub) -> None:
        r = self.recording
        kind, item = r.event_kind[i], r.event_items[i]
        now = self._mono(int(r.event_ns[i]), self._state.offset_s)
        self._stamp.t = now
        try:
            if kind == CELLS:
                try:
                    record = topics.decode_serial_cells(item.data)
                except _DECODE_ERRORS:
                    self.serial_link.stats.count("malformed")
                    return
                self.serial_link.record((_CELLS_WIRE,), now, record.seq, record.camera)
                self._call(self.serial_link, hub.on_serial, record)
            elif kind == STATUS:
                try:
                    status = decode_serial_status(item.data)
                except _DECODE_ERRORS:
                    self.serial_link.stats.count("malformed")
                    return
                self.serial_link.record((_STATUS_WIRE,), now)
                self._call(self.serial_link, hub.on_serial, status)
            elif kind == TRUTH:
                try:
                    truth = decode_truth(item.data)
                except _DECODE_ERRORS:
                    return
                self._call(self.serial_link, hub.on_truth, *truth)
            elif kind == FRAME:
                frame = self._frame(i)
                self.udp_link.record(self._frame_sizes[i], now, frame.frame_id)
                shown = i == self._shown_ahead    # already on screen since a seek or step
                self._shown_ahead, self._last_frame = -1, i
                if not shown:
                    self._call(self.udp_link, hub.on_udp, frame)
        finally:
            self._stamp.t = None

    def _frame(self, i: int) -> Frame:
        frame = assemble_frame(self.recording.event_items[i], lambda: self.udp_link.stats.count("malformed"))
        if i not in self._frame_sizes:
            self._frame_sizes[i] = frame_datagrams(frame)
        return frame

    def _jump(self, position_ns: int, cursor: int) -> None:
        """Make `position_ns` the position with events before `cursor` delivered: the clock jumps
        forward, the links' statistics and the hub's history are rebuilt from the recording."""
        r, hub = self.recording, self.hub
        s, wall = self._state, self._wall()
        old_mono = self._mono(self._position_ns(s, wall), s.offset_s)
        offset = old_mono + SEEK_GAP_S - (position_ns - r.start_ns) / _NS
        self._state = replace(s, position_ns=position_ns, wall=wall, offset_s=offset)
        self._cursor = cursor
        self._shown_ahead = self._last_frame = -1
        for link in self.links:
            link.reset()
        # rebuilt on a scratch hub, then swapped in whole: no half-filled history on screen, and
        # the recorders subscribed to the hub do not see the history a second time
        scratch = DataHub(clock=self._hub_clock)
        begin = int(np.searchsorted(r.event_ns, position_ns - int(HISTORY_S * _NS), "left"))
        rate_window = position_ns - int(RATE_WINDOW_S * _NS)
        for i in range(begin, cursor):
            if r.event_kind[i] == FRAME:
                if r.event_ns[i] >= rate_window:      # only for the link panel's rates: not decoded
                    recorded = r.event_items[i]
                    sizes = self._frame_sizes.get(i) or recorded_frame_datagrams(recorded)
                    self.udp_link.record(sizes, self._mono(int(r.event_ns[i]), offset), recorded.sequence)
            else:
                self._deliver(i, scratch)
        hub.cells, hub.truth, hub.last_record = scratch.cells, scratch.truth, scratch.last_record
        k = int(np.searchsorted(r.status_events, cursor)) - 1
        status = None
        if k >= 0:
            try:
                status = decode_serial_status(r.event_items[int(r.status_events[k])].data)
            except _DECODE_ERRORS:
                pass
        hub.status = status
        self._update_status()

    def _show_nearest_frame(self, position_ns: int) -> None:
        """Give the hub the frame nearest in time to the position (if not already given)."""
        r = self.recording
        frames = r.frame_events
        if not frames.size:
            return
        k = int(np.searchsorted(frames, self._cursor))       # frames[k] is the first not delivered
        candidates = [int(frames[j]) for j in (k - 1, k) if 0 <= j < frames.size]
        best = min(candidates, key=lambda i: abs(int(r.event_ns[i]) - position_ns))
        if best in (self._last_frame, self._shown_ahead):
            return
        frame = self._frame(best)
        ahead = best >= self._cursor
        stamp_ns = position_ns if ahead else int(r.event_ns[best])
        if ahead:
            self._shown_ahead = best
        else:
            self._last_frame = best
        self._stamp.t = self._mono(stamp_ns, self._state.offset_s)
        try:
            self._call(self.udp_link, self.hub.on_udp, frame)
        finally:
            self._stamp.t = None


def open_replay(hub: DataHub, path) -> ReplaySource:
    """A ReplaySource for the file at `path` (ValueError with one sentence if it cannot be read)."""
    return ReplaySource(hub, Recording.load(path))
