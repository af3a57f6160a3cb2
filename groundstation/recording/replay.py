"""Replay of a recording into a DataHub, so that every view behaves as it does live: no Qt here.

`Recording.load(path)` reads an MCAP file once (complete or cut short, via `mcap_io.scan`), keeps its
messages sorted by log_time under their topic names of this release (`topics.canonical`: the first
release's `/camera/image`, `/camera/flow` and `/camera/cells` are camera 0's) and groups each
camera's image, flow and cells into frames. `ReplaySource` is a Source whose worker thread advances a
replay clock (replay time += wall dt x speed while playing) and publishes every message with
log_time <= replay time into the hub by topic, as the live links' messages are published. What
is played, how it is decoded and on which link it counts, with its size on the wire, is each topic's
`topics.ReplaySpec` (`topics.REPLAYED`); a new played topic is a spec, not a branch here:

    /serial/cells       CellsRecord, every camera's (a first-release file's too)
    /serial/estimate    EstimateRecord, the ARM's fused estimate (files of this release)
    /serial/status      StatusRecord, each camera's (no camera field recorded: camera 0)
    /sim/truth          TruthSample
    /can/<i>/cells      CellsFromCan, camera i's cell sets as they crossed its CAN bus
    /mavlink/<NAME>     MavlinkMessage, the flight controller's messages (so the station recomputes
                        the gyro and the fused estimate)
    /camera/<i>/image   one Frame per recorded frame of camera i (image + flow + camera cells
                        recombined; META rebuilt, with the camera of the topic)

each with its recorded receive time on the replay clock as t_rx (`hub.publish(topic, message,
t_rx)`), so the strip charts keep the recorded timing and the hub's sinks (a recorder) see what they
would live. /link/stats and /recorder/events are not played: `recorded_links()` gives the link rows
the recording wrote at the replay position (the health the operator saw then), for the link panel.

Opening: `start()` delivers everything up to the recording's first camera frame with motion in
its flow at or after the first serial records with an estimate (camera 0's when it has one;
`Recording.first_frame_ns`), so a replay opens on a picture with the profile, dial and charts
drawn, not on an empty window waiting for Play.

Time: the hub's `clock` is the replay clock (`ReplaySource.clock`, i.e. `position_mono`). The hub
is made before its source (`sources.open_source(hub, config)`), so the source sets it once, when it
is made; the scratch hubs of a seek are made with it. The GUI's "now" is then replay time, and its
10 s windows work at any speed, paused or scrubbing. `position_mono` is the position plus an offset
that jumps forward by HISTORY_S at every seek: it never goes backwards, as the GUI and LinkStats
expect of a clock, and what was delivered before a seek is older than every history window.

Seek (and a step back): what the HISTORY_S before the new position holds is published into a
scratch DataHub (the same clock, no sinks), with the newest status of each camera even if it is
older, and swapped into the hub at once with `hub.adopt`: no half-filled history on screen, and a
recorder on the hub does not get the history a second time. The scratch hub's own ARM stage
recomputes both estimators from that history (`streams.station_arm`; every SEEK_THIN-th frame's but in
the last SEEK_FULL_RATE_S) and comes with it: the gradient estimators' low-pass starts again at
the history's first record. Camera frames are not rebuilt: each camera's frame nearest in time to
the new position is published instead.

Step: n sensor frames forward or back. A step is one run of serial records (cells and estimate) with
the same seq: one record in a one-camera recording of the first release, camera 0's cells, camera
1's cells and the estimate in a two-camera one.
"""

from __future__ import annotations

import functools
import json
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
from transports.stats import RATE_WINDOW_S, LinkSnapshot, LinkStats

from groundstation import topics
from groundstation.recording.mcap_io import RecordedMessage, scan
from groundstation.streams.hub import HISTORY_S, DataHub
from groundstation.streams.source import Source

log = logging.getLogger(__name__)

SPEED_MIN, SPEED_MAX = 0.1, 10.0
TICK_S = 0.005                  # worker period while playing: 200 deliveries/s
SEEK_GAP_S = HISTORY_S          # the replay clock jumps this far forward at a seek
# a seek's history: the station's estimates of every SEEK_THIN-th frame, but of every frame in the
# last SEEK_FULL_RATE_S (87 a second are more than the strip charts' pixels; all of them tripled a seek)
SEEK_THIN = 4
SEEK_FULL_RATE_S = 1.0
OPENING_FRAMES = 30             # a replay opens on the first of these frames with motion in its flow ...
OPENING_RECORDS = 3500          # ... at or after the first of these CELLS records with a valid estimate (10 s)
_NS = 1_000_000_000

# what the timeline delivers, one event kind per spec a replay plays (`topics.REPLAYED`, with its
# link, decoder and wire size: `topics.ReplaySpec`); other topics (/link/stats, /recorder/events, a
# camera's annotations) are counted, not played
_KIND = {spec: kind for kind, spec in enumerate(topics.REPLAYED)}
CELLS, ESTIMATE, STATUS, TRUTH, FRAME, MAVLINK, CAN = (
    _KIND[s] for s in (topics.SPEC_SERIAL_CELLS, topics.SPEC_SERIAL_ESTIMATE, topics.SPEC_SERIAL_STATUS,
                       topics.SPEC_SIM_TRUTH, topics.SPEC_CAMERA_IMAGE, topics.SPEC_MAVLINK, topics.SPEC_CAN_CELLS))
#: the hub's topics of one name a seek rebuilds: what the hub keeps rows of (the serial records', the
#: truth's, and the station's estimates, which the scratch hub recomputes from that history) and the
#: newest of what a replay plays (the status); camera frames are not rebuilt (the nearest frame of
#: each camera is shown instead), the CAN buses' rows are added per camera
HISTORY_TOPICS = tuple(s.pattern for s in topics.SPECS if s.regex is None and
                       (s.storage.kind == "series" or s.replay is not None))
_DECODE_ERRORS = (ValueError, KeyError, TypeError, IndexError, AttributeError, struct.error)
#: the replay's links in the link panel's order (a link a new topic's ReplaySpec names comes after)
_LINK_ORDER = ("serial", "udp", "mavlink", "can")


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
    camera: int = 0


class Recording:
    """A recording loaded once: `messages` sorted by log_time (file order among equal times) under
    their topic names of this release (`legacy_topics`: the first-release names the file used),
    `by_topic[topic]` the same per topic, `frames` the camera messages recombined per frame and
    camera, `cameras` the cameras that have frames."""

    def __init__(self, path: Path, messages: list[RecordedMessage], complete: bool, stopped_by: str,
                 metadata: dict[str, dict], legacy_topics: list[str] = ()):
        self.path = path
        self.legacy_topics = sorted(legacy_topics)
        self.messages = messages                # under canonical names (`mcap_io.scan(..., canonical=True)`)
        self.complete = complete
        self.stopped_by = stopped_by          # what ended a truncated file ('' when complete)
        self.metadata = metadata
        self.start_ns = messages[0].log_time
        self.end_ns = max(m.log_time for m in messages)
        self.by_topic: dict[str, list[RecordedMessage]] = {}
        for m in messages:
            self.by_topic.setdefault(m.topic, []).append(m)
        self.counts = {topic: len(ms) for topic, ms in self.by_topic.items()}
        self.has_estimate = bool(self.counts.get(topics.SERIAL_ESTIMATE))
        self.frames = self._group_frames()
        self.cameras = sorted({f.camera for f in self.frames})
        self.link_stats = self.by_topic.get(topics.LINK_STATS, [])
        self.link_stats_ns = np.array([m.log_time for m in self.link_stats], np.int64)
        self._index()

    @classmethod
    def load(cls, path) -> "Recording":
        """Read the file, or the parts of a split recording as one (a folder or a list of files:
        `mcap_io.session_parts`); ValueError with one sentence for a missing, unreadable or empty file."""
        s = scan(path, canonical=True)        # ValueError: no such file
        messages = list(s)                    # ValueError: cannot open
        if not messages:
            raise ValueError(f"{s.path}: no messages to replay (an empty file, or not an MCAP recording)")
        messages.sort(key=lambda m: m.log_time)
        return cls(Path(s.path), messages, s.complete, "" if s.complete else s.stopped_by, dict(s.metadata), s.legacy_topics)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / _NS

    @functools.cached_property
    def first_frame_ns(self) -> int:
        """The log_time of the first camera frame worth opening on (camera 0's if it has frames): the
        first with motion in its flow (a sensor's first frames have none: its detectors need a
        previous frame) among the first OPENING_FRAMES at or after the first serial cells and estimate
        records and the first CELLS with a valid axis (the serial link may start after the camera,
        and the sensor's first records have no estimate: a frame before them would open on empty
        charts, a flat profile and no estimate), else the first of those frames; the start without
        frames."""
        if not self.frames:
            return self.start_ns
        camera = 0 if any(f.camera == 0 for f in self.frames) else self.frames[0].camera
        frames = [f for f in self.frames if f.camera == camera]
        serial = [self.by_topic[t][0].log_time for t in (topics.SERIAL_CELLS, topics.SERIAL_ESTIMATE)
                  if self.by_topic.get(t)]
        valid = self._first_valid_cells_ns()
        if valid is not None:
            serial.append(valid)
        if serial:
            frames = [f for f in frames if f.log_time >= max(serial)] or frames[-1:]
        for f in frames[:OPENING_FRAMES]:
            if f.flow is None:
                continue
            try:
                values = topics.decode_flow_message(f.flow.data).values
            except _DECODE_ERRORS:
                continue
            if np.any(np.isfinite(values) & (values != 0)):
                return f.log_time
        return frames[0].log_time

    def _first_valid_cells_ns(self) -> int | None:
        """The log_time of the first CELLS record with a valid axis among the first OPENING_RECORDS
        (a sensor's first records have no estimate yet: its detectors and low-pass need frames)."""
        for m in self.by_topic.get(topics.SERIAL_CELLS, [])[:OPENING_RECORDS]:
            try:
                if int(json.loads(m.data)["flags"]) & icd.FLAG_AXIS_VALID:
                    return m.log_time
            except (*_DECODE_ERRORS, json.JSONDecodeError):
                continue
        return None

    def _group_frames(self) -> list[RecordedFrame]:
        """Per camera, consecutive camera messages with one publish_time form a frame; a part seen
        twice starts the next frame (frames without META all have publish_time 0)."""
        frames: list[RecordedFrame] = []
        open_frames: dict[int, tuple[RecordedMessage, dict]] = {}     # camera -> (first message, parts)
        self._frame_of_first: dict[int, RecordedFrame] = {}           # id(first message) -> its frame
        parsed: dict[str, tuple[int, str] | None] = {}

        def close(camera: int) -> None:
            first, parts = open_frames.pop(camera)
            frame = RecordedFrame(first.log_time, first.publish_time, first.sequence, camera=camera, **parts)
            frames.append(frame)
            self._frame_of_first[id(first)] = frame

        for m in self.messages:
            if m.topic not in parsed:
                parsed[m.topic] = topics.parse_camera_topic(m.topic)
            camera_part = parsed[m.topic]
            if camera_part is None:
                continue
            camera, part = camera_part
            current = open_frames.get(camera)
            if current is not None and (part in current[1] or m.publish_time != current[0].publish_time):
                close(camera)
                current = None
            if current is None:
                current = open_frames[camera] = (m, {})
            current[1][part] = m
        for camera in list(open_frames):
            close(camera)
        frames.sort(key=lambda f: f.log_time)
        return frames

    def _index(self) -> None:
        """The timeline the replay walks: one event per delivered message or frame, by log_time."""
        ns, kind, items, cameras = [], [], [], []
        for m in self.messages:
            spec, fields = topics.lookup(m.topic)
            if spec is None or spec.replay is None or spec.replay.frame:
                frame = self._frame_of_first.get(id(m))      # a camera's frame, by its first message
                if frame is None:
                    continue
                k, m, camera = FRAME, frame, frame.camera
            else:
                k, camera = _KIND[spec], fields.get("camera", -1)
            ns.append(m.log_time)
            kind.append(k)
            items.append(m)
            cameras.append(camera)
        self.event_ns = np.array(ns, np.int64)
        self.event_kind = np.array(kind, np.int8)
        self.event_items = items
        self.event_camera = np.array(cameras, np.int16)
        self.status_events = np.flatnonzero(self.event_kind == STATUS)
        self.frame_events_of = {c: np.flatnonzero((self.event_kind == FRAME) & (self.event_camera == c))
                                for c in self.cameras}
        self.can_cameras = sorted(set(self.event_camera[self.event_kind == CAN].tolist()))
        # steps: the last serial record (cells or estimate) of each run with one seq (MCAP sequence)
        serial = np.flatnonzero((self.event_kind == CELLS) | (self.event_kind == ESTIMATE))
        seq = np.array([items[i].sequence for i in serial], np.int64)
        self.step_events = serial[np.append(seq[1:] != seq[:-1], True)] if serial.size else serial
        # the camera of each status (decoded once: about one a second per camera; -1: does not decode)
        self.status_camera = np.array([_status_camera(items[i]) for i in self.status_events], np.int16)


def _age(value, missing: float = math.inf) -> float:
    """A recorded age or jitter: a number, or null for "never" (`missing`)."""
    return float(value) if isinstance(value, (int, float)) else missing


def _status_camera(m: RecordedMessage) -> int:
    try:
        return int(json.loads(m.data).get("camera", 0))
    except (*_DECODE_ERRORS, json.JSONDecodeError):
        return -1


def assemble_frame(recorded: RecordedFrame, malformed=lambda: None) -> Frame:
    """The Frame the live UDP link would have delivered. META is not recorded: it is rebuilt from
    what the other sections carry (seq, t_us, width, height) and the camera of the topic; gain and
    exposure are NaN. A section that does not decode is left out and reported through `malformed()`."""
    frame_id, seq, t_us = recorded.sequence, 0, recorded.publish_time // 1000
    image = flow = cells = stamp = translation = None
    if recorded.cells is not None:
        try:
            frame_id, seq, t_us, cells, stamp, translation = topics.decode_camera_cells(recorded.cells.data)
        except _DECODE_ERRORS:
            malformed()
    if recorded.image is not None:
        try:
            image = topics.decode_image(recorded.image.data, recorded.image.schema)
        except _DECODE_ERRORS:
            malformed()
    if recorded.flow is not None:
        try:
            flow = topics.decode_flow_message(recorded.flow.data)
        except _DECODE_ERRORS:
            malformed()
    width, height = (image.width, image.height) if isinstance(image, ImageRaw) else (0, 0)
    meta = Meta(seq, t_us, math.nan, math.nan, width, height, recorded.camera)
    return Frame(frame_id & 0xFFFFFFFF, meta, image, flow, cells, sensor_time=stamp, translation=translation)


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
    stale while paused). Sequence gaps in the replayed streams count as lost: each camera's serial
    cells, the estimates and the UDP frame_id (one counter for all cameras, as the daemon sends it)
    are followed apart."""

    def __init__(self, name: str, clock, lost_key: str):
        self.name = name
        self._clock = clock
        self._lost_key = lost_key
        self.connected = False
        self.status = ""
        self.reset()

    def reset(self) -> None:
        """Fresh statistics (after a seek: what happened before it is no longer the recent past)."""
        self._trackers: dict = {}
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

    def record(self, sizes, now: float, seq: int | None = None, stream=0) -> None:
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

    def __init__(self, hub: DataHub, recording: Recording, *, tick_s: float = TICK_S, wall_clock=time.monotonic,
                 open_on_first_frame: bool = True):
        """`open_on_first_frame`: start() moves to the first camera frame (False: stays at the start,
        with only its first instant delivered)."""
        super().__init__(hub)
        self._open_on_first_frame = open_on_first_frame
        self.recording = recording
        self._tick_s = tick_s
        self._wall = wall_clock
        self._lock = threading.RLock()            # delivery, seeks and steps
        self._stop_event = threading.Event()
        self._wake = threading.Event()
        self._thread: threading.Thread | None = None
        self._state = _Transport(recording.start_ns, wall_clock(), 1.0, False, 0.0)
        self._cursor = 0                         # next event to deliver
        self._last_frame: dict[int, int] = {}    # camera -> event index of the frame last given to the hub
        self._shown_ahead: dict[int, int] = {}   # camera -> a frame shown before its time by a seek or step
        self._frame_sizes: dict[int, list[int]] = {}
        self._links_cache: tuple[int, list] = (-1, [])
        self._n = len(recording.event_items)
        self._wire_version = 2 if recording.has_estimate else 1
        # a link for each link the played topics count on (`topics.ReplaySpec.link`): the serial and
        # UDP links always; the flight controller's (its messages played as the link delivered them,
        # so the station recomputes the gyro and the fused estimate) and the CAN bus's (checked
        # against the serial dendrites again) when the file has them
        used = {topics.REPLAYED[k].replay.link for k in np.unique(recording.event_kind).tolist()}
        names = [*_LINK_ORDER[:2], *(n for n in _LINK_ORDER[2:] if n in used), *sorted(used - set(_LINK_ORDER))]
        for name in names:
            link = ReplayLink(name, self.clock, "lost_frames" if name == "udp" else "lost")
            self.links.append(link)
            hub.links[link.name] = link
        self._links = {link.name: link for link in self.links}     # by the name a ReplaySpec gives
        self.serial_link, self.udp_link = self._links["serial"], self._links["udp"]
        self.mavlink_link, self.can_link = self._links.get("mavlink"), self._links.get("can")
        hub.clock = self.clock                   # the hub was made first (see the module docstring)

    # --- the clock ------------------------------------------------------------------------------
    def clock(self) -> float:
        """The hub's clock: `position_mono`."""
        return self.position_mono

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
        """The position plus an offset that only grows (see the module docstring)."""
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
        """Start the worker, paused; the first time, on the recording's first frame (see the module
        docstring): everything up to it is delivered, as playing to there would."""
        with self._lock:
            if self._thread is not None:
                return self
            if self._open_on_first_frame and self._cursor == 0 and not self._state.playing:
                self._state = replace(self._state, position_ns=max(self._state.position_ns,
                                                                    self.recording.first_frame_ns))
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
        cameras = f", {len(r.cameras)} cameras" if len(r.cameras) > 1 else ""
        return f"replay: {r.path.name} ({r.duration_s:.1f} s{cameras}{'' if r.complete else ', truncated'})"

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
        before it (strip charts), the newest status of each camera and each camera's frame nearest
        in time."""
        t_s = float(t_s)
        if math.isnan(t_s):
            raise ValueError("a replay position must be a number of seconds")
        r = self.recording
        position = r.start_ns + round(min(max(t_s, 0.0), r.duration_s) * _NS)
        with self._lock:
            self._jump(position, int(np.searchsorted(r.event_ns, position, "right")))
            self._show_nearest_frames(position)

    def step(self, n: int = 1) -> None:
        """Move n sensor frames forward (n > 0) or back (n < 0), pausing first: a frame is the run of
        serial records with one seq (see the module docstring). Forward delivers what lies between as
        playing would; back rebuilds the hub's history as a seek does. The position becomes the
        log_time of the frame's last record; each camera's frame nearest in time is shown."""
        n = int(n)
        self.pause()
        r = self.recording
        steps = r.step_events
        with self._lock:
            if n == 0 or not steps.size:
                return
            newest = int(np.searchsorted(steps, self._cursor)) - 1      # the newest step delivered
            target = min(max(newest + n, 0), steps.size - 1)
            if target == newest:
                return
            event = int(steps[target])
            position = int(r.event_ns[event])
            if target > newest:
                self._deliver_range(self._cursor, event + 1)
                self._state = replace(self._state, position_ns=position, wall=self._wall())
            else:
                self._jump(position, event + 1)
            self._show_nearest_frames(position)

    def recorded_links(self) -> list[LinkSnapshot]:
        """The link rows of the newest /link/stats the recording holds at or before the position,
        as the links' snapshots (their age grown by the time since that message; the message counts
        are not recorded: 0); [] when the file has none there."""
        r = self.recording
        position = self._position_ns(self._state)
        i = int(np.searchsorted(r.link_stats_ns, position, "right")) - 1
        if i < 0:
            return []
        if self._links_cache[0] != i:
            try:
                doc = json.loads(r.link_stats[i].data)
                links = doc["links"]
                rows = [(name, float(v["messages_per_s"]), float(v["bytes_per_s"]), int(v.get("lost", 0)),
                         float(v.get("loss_percent", math.nan)), _age(v.get("last_seen_age_s")),
                         _age(v.get("jitter_ms"), math.nan), dict(v.get("counters") or {})) for name, v in links.items()]
            except (*_DECODE_ERRORS, json.JSONDecodeError):
                rows = []
            self._links_cache = (i, rows)
        since = (position - int(r.link_stats_ns[i])) / _NS
        at = (int(r.link_stats_ns[i]) - r.start_ns) / _NS
        return [LinkSnapshot(name, True, 0, 0, rate, bps, age + since, jitter, lost, loss, counters,
                             f"recorded at {at:.1f} s of the replay")
                for name, rate, bps, lost, loss, age, jitter, counters in self._links_cache[1]]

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

    def _publish(self, link: ReplayLink, hub: DataHub, topic: str, message, t_rx: float) -> None:
        try:
            hub.publish(topic, message, t_rx)
        except Exception:                     # a view's bug must not stop the replay
            log.exception("replay: publishing %s failed", topic)
            link.stats.count("subscriber_errors")

    def _deliver(self, i: int, hub: DataHub) -> None:
        """Play event i into `hub` as its link delivered it: decoded (a frame recombined) and counted on
        its link as its spec says (`topics.ReplaySpec`)."""
        r = self.recording
        kind, item = r.event_kind[i], r.event_items[i]
        t_rx = self._mono(int(r.event_ns[i]), self._state.offset_s)
        if kind == FRAME:
            camera = item.camera
            frame = self._frame(i)
            self.udp_link.record(self._frame_sizes[i], t_rx, frame.frame_id)
            shown = self._shown_ahead.pop(camera, -1) == i      # already on screen since a seek or step
            self._last_frame[camera] = i
            if not shown:
                self._publish(self.udp_link, hub, topics.camera_topic(camera, "image"), frame, t_rx)
            return
        replay = topics.REPLAYED[kind].replay
        link = self._links[replay.link]
        try:
            message = replay.decode(item, t_rx)
        except _DECODE_ERRORS:
            if replay.wire is not None:             # the truth is the simulator's, not the serial link's
                link.stats.count("malformed")
            return
        if replay.wire is not None:
            sizes, seq, stream = replay.wire(message, item, self._wire_version)
            link.record(sizes, t_rx, seq, stream)
        self._publish(link, hub, item.topic, message, t_rx)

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
        self._shown_ahead.clear()
        self._last_frame.clear()
        for link in self.links:
            link.reset()
        # rebuilt on a scratch hub, then swapped in whole: no half-filled history on screen, and
        # the sinks of the hub (a recorder) do not see the history a second time
        scratch = DataHub(clock=self.clock)
        begin = int(np.searchsorted(r.event_ns, position_ns - int(HISTORY_S * _NS), "left"))
        self._newest_status_before(begin, cursor, scratch)
        rate_window = position_ns - int(RATE_WINDOW_S * _NS)
        full_rate = int(np.searchsorted(r.event_ns, position_ns - int(SEEK_FULL_RATE_S * _NS), "left"))
        scratch.arm.thin = SEEK_THIN
        for i in range(begin, cursor):
            if i == full_rate:
                scratch.arm.thin = 1
            if r.event_kind[i] == FRAME:
                if r.event_ns[i] >= rate_window:      # only for the link panel's rates: not decoded
                    recorded = r.event_items[i]
                    sizes = self._frame_sizes.get(i) or recorded_frame_datagrams(recorded)
                    self.udp_link.record(sizes, self._mono(int(r.event_ns[i]), offset), recorded.sequence)
            else:
                self._deliver(i, scratch)
        scratch.arm.thin = 1
        hub.adopt(scratch, [*HISTORY_TOPICS, *map(topics.can_cells_topic, r.can_cameras)])
        self._update_status()

    def _newest_status_before(self, begin: int, cursor: int, scratch: DataHub) -> None:
        """Publish into `scratch` the newest status of each camera from before the history window
        (events before `begin`): the views show a camera's newest status however old it is. The
        window's own statuses, published after these, replace them."""
        r = self.recording
        end = int(np.searchsorted(r.status_events, min(begin, cursor)))
        wanted = set(r.status_camera[:end].tolist()) - {-1}
        newest: dict[int, int] = {}
        for k in range(end - 1, -1, -1):
            camera = int(r.status_camera[k])
            if camera in wanted and camera not in newest:
                newest[camera] = int(r.status_events[k])
                if len(newest) == len(wanted):
                    break
        for i in sorted(newest.values()):
            try:
                status = topics.decode_serial_status(r.event_items[i].data)
            except _DECODE_ERRORS:
                continue
            scratch.publish(topics.SERIAL_STATUS, status, self._mono(int(r.event_ns[i]), self._state.offset_s))

    def _show_nearest_frames(self, position_ns: int) -> None:
        """Give the hub each camera's frame nearest in time to the position (if not already given)."""
        r = self.recording
        for camera, frames in r.frame_events_of.items():
            if not frames.size:
                continue
            k = int(np.searchsorted(frames, self._cursor))       # frames[k] is the first not delivered
            candidates = [int(frames[j]) for j in (k - 1, k) if 0 <= j < frames.size]
            best = min(candidates, key=lambda i: abs(int(r.event_ns[i]) - position_ns))
            if best in (self._last_frame.get(camera), self._shown_ahead.get(camera)):
                continue
            frame = self._frame(best)
            ahead = best >= self._cursor
            stamp_ns = position_ns if ahead else int(r.event_ns[best])
            if ahead:
                self._shown_ahead[camera] = best
            else:
                self._last_frame[camera] = best
            self._publish(self.udp_link, self.hub, topics.camera_topic(camera, "image"), frame,
                          self._mono(stamp_ns, self._state.offset_s))


def open_replay(hub: DataHub, path) -> ReplaySource:
    """A ReplaySource for the file at `path` (ValueError with one sentence if it cannot be read)."""
    return ReplaySource(hub, Recording.load(path))
