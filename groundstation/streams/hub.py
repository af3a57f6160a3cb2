"""The data hub between the link workers and the GUI, in topics: no Qt here.

Link workers `publish(topic, message)` from their own threads (cheap: one ring-buffer write per
350 Hz record, one mailbox swap per camera frame); the GUI's redraw timer pulls the newest data at
30-60 Hz. There is never one Qt signal per record: PySide's queued signals are slow at such rates.

Every stream is named by its topic (`groundstation.topics`: `/serial/cells`, `/camera/1/image`,
`/serial/estimate`, `/sim/truth`, ...) and kept as the topic's spec says: a ring of rows (one per
camera for `/serial/cells`), a latest-only mailbox (camera frames) or the newest message. A second
camera, a flight controller or any new source adds topics; the hub has no field per stream.

The hub stores and fans out. What the station derives is made by the hub's processors
(`processors`: the protocol, the error counts, the rate-limited log), registered with
`add_processor` as sinks are with `add_sink`, and run on the publishing thread in their order:
`SensorTimeStamp` stamps every serial record and camera frame with its sensor time on the session's
time line before it is kept or handed on; `station_arm.StationArm` recomputes every CELLS and
ESTIMATE record into `/station/cells` and `/station/estimate` (both rotation estimators);
`inertial.StationInertial` turns the gyro into `/station/gyro` and fuses it with the visual estimate
into `/fusion/estimate`; `buscheck.BusCheck` pairs each camera's cell sets from the CAN bus with the
same frames' serial CELLS records and checks that their dendrites agree. What a processor derives is
published back into the hub and stored like any topic, before the sinks get the message it came
from; the sinks get it only if it is recorded (the `/station/*` topics are not). A processor that
raises stops neither the storing of the message, nor the other processors, nor the sinks; its
errors are counted (`processor_errors`, on `/link/stats` once not zero: `processor_stats`).
Sinks (the recorder, the Foxglove bridge) get every message published on the worker's thread.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass
from typing import Callable

import numpy as np

from groundstation import topics

from transports.sensor_time import SensorClocks

from .station_arm import StationArm
from .buscheck import BusCheck
from .inertial import StationInertial
from .processors import FailureLog, Processor, SensorTimeStamp

log = logging.getLogger(__name__)

HISTORY_S = 10.0                        # what the strip charts show live, by default
KEPT_S = 600.0                          # what a series keeps: 10 minutes at full rate, to scroll back over
#: rows per ring: 2**18 = 12.5 minutes at 350 Hz, in memory that is only touched as it fills: full,
#: a camera's /serial/cells ring is 32 MB, a station estimate ring 8 MB, /sim/truth 5 MB
#: (docs/monitor.md, "Memory of the history")
SERIES_CAPACITY = 2 ** 18
SEARCH_STEP = 4096                      # RingBuffer.since looks back this many rows first, then 4x more

Sink = Callable[[str, object, float], None]


class RingBuffer:
    """Fixed-capacity ring of a structured dtype: each row is held once; a read copies the newest
    rows out in order, in one slice or two where they wrap (every read copied anyway, so holding each
    row twice for one contiguous slice doubled the history's memory for nothing)."""

    def __init__(self, dtype: np.dtype, capacity: int):
        self.capacity = capacity
        self._data = np.zeros(capacity, dtype)      # pages are touched only as the ring fills
        self._i = 0
        self.count = 0
        self._lock = threading.Lock()

    def push(self, row: tuple) -> None:
        with self._lock:
            self._data[self._i] = row
            self._i = (self._i + 1) % self.capacity
            self.count += 1

    def _newest(self, n: int, column: str | None = None) -> np.ndarray:
        """A copy of the newest n rows (n <= stored), oldest first, of one column or all; under the lock."""
        data = self._data if column is None else self._data[column]
        i = self._i
        if n <= i:
            return data[i - n:i].copy()
        return np.concatenate((data[self.capacity - (n - i):], data[:i]))

    def last(self, n: int | None = None) -> np.ndarray:
        """A copy of the newest min(n, stored) rows, oldest first."""
        with self._lock:
            stored = min(self.count, self.capacity)
            n = stored if n is None else min(n, stored)
            return self._newest(n)

    def since(self, t0: float) -> np.ndarray:
        """A copy of the stored rows received at or after t0 (rows arrive in t_rx order). The search
        looks back from the newest row in growing steps: a strip chart's seconds out of minutes of
        history cost their own rows, not a copy of the whole ring's times (searchsorted on a full
        ring's t_rx column copies all of it: 14 ms a redraw with four fields)."""
        with self._lock:
            stored = min(self.count, self.capacity)
            times = self._data["t_rx"]
            span = SEARCH_STEP
            while span < stored and times[(self._i - span) % self.capacity] >= t0:
                span *= 4
            span = min(span, stored)
            tail = self._newest(span, "t_rx")
            return self._newest(span - int(np.searchsorted(tail, t0, "left")))


class Mailbox:
    """Latest-only slot: a newer item replaces one the reader has not taken (counted as dropped)."""

    def __init__(self):
        self._item = None
        self._lock = threading.Lock()
        self.dropped = 0
        self.newest = None

    def put(self, item) -> None:
        with self._lock:
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self.newest = item

    def take(self):
        with self._lock:
            item, self._item = self._item, None
            return item


@dataclass(frozen=True, slots=True)
class ReceivedFrame:
    frame: object                           # transports.codecs.Frame
    t_rx: float


class _Stream:
    """A topic's storage: rings per key, a mailbox or the newest message, and its count."""

    def __init__(self, spec: topics.StreamSpec):
        self.spec = spec
        self.rings: dict = {}
        self.mailbox = Mailbox() if spec.kind == "mailbox" else None
        self.newest: dict = {}              # key -> newest message
        self.count = 0

    def put(self, message, t_rx: float) -> None:
        spec = self.spec
        key = spec.key(message) if spec.key is not None else None
        if spec.kind == "series":
            ring = self.rings.get(key)
            if ring is None:
                ring = self.rings[key] = RingBuffer(spec.dtype, SERIES_CAPACITY)
            ring.push(spec.row(message, t_rx))
        elif self.mailbox is not None:
            self.mailbox.put(ReceivedFrame(message, t_rx))
        self.newest[key] = message
        self.count += 1


class _Route:
    """What the hub does with one topic's messages: the processors that consume it, those that run
    before it is stored, and whether the sinks get it when a processor derived it (it is recorded)."""

    __slots__ = ("before", "after", "recorded")

    def __init__(self, topic: str, processors):
        self.before = tuple(p for p in processors if p.replaces and p.consumes(topic))
        self.after = tuple(p for p in processors if not p.replaces and p.consumes(topic))
        self.recorded = topics.is_recorded(topic)


def default_processors() -> list[Processor]:
    """A hub's processors, in the order they run (`processors`): the time stamp, the station's ARM
    stage, the visual-inertial stage, the bus check."""
    return [SensorTimeStamp(), StationArm(), StationInertial(), BusCheck()]


class DataHub:
    """Stores what the links publish, by topic, and fans it out: to its processors (which publish
    what they derive back into it) and to its sinks. See the module's docstring and `processors`."""

    def __init__(self, clock=time.monotonic, processors: list[Processor] | None = None):
        self.clock = clock
        self._streams: dict[str, _Stream] = {}
        self._lock = threading.Lock()       # creating a stream; pushing into one takes the ring's own lock
        self._sinks: list[Sink] = []
        self.links: dict[str, object] = {}
        self._processors: list[Processor] = []
        self._routes: dict[str, _Route] = {}
        self._failures = FailureLog(log)
        self.sink_errors = 0
        for processor in default_processors() if processors is None else processors:
            self.add_processor(processor)

    # --- called on link worker threads -----------------------------------------------------
    def publish(self, topic: str, message, t_rx: float | None = None) -> None:
        """Keep `message` under `topic`, with what the processors derive of it, and hand it to every sink."""
        self._publish(topic, message, self.clock() if t_rx is None else t_rx, False)

    def _publish(self, topic: str, message, t_rx: float, derived: bool) -> None:
        route = self._routes.get(topic)
        if route is None:
            route = self._route(topic)
        for processor in route.before:                  # the time stamp: once, for every view and sink
            try:
                message = processor.process(topic, message, t_rx)
            except Exception:                           # kept as it came
                self._failed(processor, topic)
        self._stream(topic).put(message, t_rx)
        for processor in route.after:
            try:
                out = processor.process(topic, message, t_rx)
                if out is not None:
                    for derived_topic, derived_message in out:
                        self._publish(derived_topic, derived_message, t_rx, True)
            except Exception:                           # a processor's bug must stop neither the link nor the others
                self._failed(processor, topic)
        if derived and not route.recorded:
            return                                      # the station's own views' topics: kept, not handed on
        for sink in self._sinks:
            try:
                sink(topic, message, t_rx)
            except Exception:                           # a sink's bug must not stop the link
                self.sink_errors += 1
                self._failures.failed(f"a sink ({getattr(sink, '__qualname__', sink)})", topic, self.sink_errors)

    def _failed(self, processor: Processor, topic: str) -> None:
        processor.errors += 1
        self._failures.failed(f"the processor {processor.name}", topic, processor.errors)

    def _route(self, topic: str) -> _Route:
        with self._lock:
            route = self._routes[topic] = _Route(topic, self._processors)
        return route

    def _stream(self, topic: str) -> _Stream:
        stream = self._streams.get(topic)
        if stream is None:
            with self._lock:
                stream = self._streams.setdefault(topic, _Stream(topics.stream_spec(topic)))
        return stream

    def receive(self, message) -> None:
        """A link's subscriber: publishes the message under its topic (others are ignored)."""
        topic = topics.topic_of(message)
        if topic is not None:
            self.publish(topic, message)

    def add_processor(self, processor: Processor) -> None:
        """Run `processor` on the messages of the topics it consumes, after those added before it."""
        with self._lock:
            if any(p.name == processor.name for p in self._processors):
                raise ValueError(f"the hub has a processor named {processor.name!r} already")
            self._processors.append(processor)
            self._routes = {}

    def remove_processor(self, processor: Processor) -> None:
        with self._lock:
            if processor in self._processors:
                self._processors.remove(processor)
                self._routes = {}

    @property
    def processors(self) -> tuple[Processor, ...]:
        return tuple(self._processors)

    def processor(self, name: str) -> Processor | None:
        return next((p for p in self._processors if p.name == name), None)

    @property
    def arm(self) -> StationArm:
        """The station's ARM stage (`station_arm`): its estimators and error count."""
        return self.processor(StationArm.name)

    @property
    def inertial(self) -> StationInertial:
        return self.processor(StationInertial.name)

    @property
    def bus_check(self) -> BusCheck:
        return self.processor(BusCheck.name)

    @property
    def sensor_clocks(self) -> SensorClocks:
        return self.processor(SensorTimeStamp.name).clocks

    def processor_errors(self) -> dict[str, int]:
        """Each processor's error count, by name."""
        return {p.name: p.errors for p in self._processors}

    def processor_stats(self) -> dict:
        """What `/link/stats` carries of the processors: {"processors": {name: {"errors": n}}} once
        one has failed, else nothing (a session without failures writes the document it always did)."""
        errors = self.processor_errors()
        if not any(errors.values()):
            return {}
        return {"processors": {name: {"errors": n} for name, n in errors.items()}}

    def add_sink(self, sink: Sink) -> None:
        # a new list, not one changed in place: a link's thread may be handing a message to every sink
        self._sinks = [*self._sinks, sink]

    def remove_sink(self, sink: Sink) -> None:
        self._sinks = [s for s in self._sinks if s != sink]

    # --- called by the GUI and by replay -----------------------------------------------------
    def topics(self) -> list[str]:
        return sorted(self._streams)

    def count(self, topic: str, key=None) -> int:
        """Messages kept under `topic` (with `key`: that key's rows of a series, e.g. a camera's CELLS)."""
        stream = self._streams.get(topic)
        if stream is None:
            return 0
        if key is None:
            return stream.count
        ring = stream.rings.get(key)
        return ring.count if ring is not None else 0

    def keys(self, topic: str) -> list:
        """The keys a series topic has rows for (the cameras of `/serial/cells`)."""
        stream = self._streams.get(topic)
        return sorted(stream.rings) if stream else []

    def history(self, topic: str, seconds: float = HISTORY_S, key=None) -> np.ndarray:
        """The rows of a series topic (for `key`) received in the last `seconds`, oldest first."""
        stream = self._streams.get(topic)
        ring = stream.rings.get(key) if stream else None
        if ring is None:
            spec = topics.stream_spec(topic)
            return np.zeros(0, spec.dtype) if spec.dtype is not None else np.zeros(0)
        return ring.since(self.clock() - seconds)

    def newest(self, topic: str, key=None):
        """The newest message of a topic (for `key` on a keyed series), or None."""
        stream = self._streams.get(topic)
        return stream.newest.get(key) if stream else None

    def take(self, topic: str) -> ReceivedFrame | None:
        """The newest item of a mailbox topic not taken yet (a camera frame and its receive time)."""
        stream = self._streams.get(topic)
        return stream.mailbox.take() if stream and stream.mailbox else None

    def dropped(self, topic: str | None = None) -> int:
        """Mailbox items replaced before they were taken (all mailbox topics when None)."""
        boxes = [s.mailbox for t, s in self._streams.items() if s.mailbox and (topic is None or t == topic)]
        return sum(b.dropped for b in boxes)

    def cameras(self) -> list[int]:
        """The cameras seen: by their CELLS records or their frames."""
        seen = set(self.keys(topics.SERIAL_CELLS))
        for topic in self._streams:
            camera = topics.parse_camera_topic(topic)
            if camera is not None:
                seen.add(camera[0])
        return sorted(seen)

    def adopt(self, other: "DataHub", names: list[str] | None = None) -> None:
        """Take `other`'s streams of these topics (all when None) whole, replacing ours: replay builds
        the history of a new position on a scratch hub and swaps it in at once. With the station's
        topics comes `other`'s ARM stage, whose low-pass state is that history's (with the serial
        topics its time stamp's clocks, with the CAN topics its bus check)."""
        names = other.topics() if names is None else names
        taken = []
        if any(topic in names for topic in topics.STATION_TOPICS):
            taken.append(StationArm.name)
        if any(topic in names for topic in topics.SENSOR_TIME_TOPICS):
            taken.append(SensorTimeStamp.name)
        if any(topics.parse_can_cells_topic(topic) is not None for topic in names):
            taken.append(BusCheck.name)
        theirs = {p.name: p for p in other._processors if p.name in taken}
        with self._lock:
            for topic in names:
                if topic in other._streams:
                    self._streams[topic] = other._streams[topic]
                else:
                    self._streams.pop(topic, None)
            self._processors = [theirs.get(p.name, p) for p in self._processors]
            self._routes = {}

    def link_snapshots(self) -> list:
        return [link.stats.snapshot() for link in self.links.values()]


def percentile(values, q: float) -> float:
    a = np.asarray(values, dtype=np.float64)
    return float(np.percentile(a, q)) if a.size else math.nan
