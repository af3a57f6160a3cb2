"""Link health: message and byte rates, loss, error counts, last-seen age and jitter per link.

`LinkStats` is owned by one link worker, which calls `record()` for every message and `count()`
for every error; any thread may call `snapshot()`, which returns a frozen `LinkSnapshot`. The
counters a codec keeps (CRC errors, malformed, sequence gaps, duplicates, reordering) are merged
into the snapshot by name, so the codecs stay pure and the link does not duplicate them.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass, field

RATE_WINDOW_S = 1.0          # messages/s and bytes/s over the last second
JITTER_SAMPLES = 256         # inter-arrival times kept for the jitter estimate


@dataclass(frozen=True, slots=True)
class LinkSnapshot:
    name: str
    connected: bool
    messages: int
    bytes: int
    messages_per_s: float
    bytes_per_s: float
    last_seen_age_s: float          # inf before the first message
    jitter_ms: float                # standard deviation of the inter-arrival time
    lost: int
    loss_percent: float             # lost / (received + lost) since the start
    counters: dict = field(default_factory=dict)   # crc_errors, malformed, duplicates, reordered, ...
    status: str = ""

    def stale(self, max_age_s: float = 1.0) -> bool:
        return self.last_seen_age_s > max_age_s


class LinkStats:
    def __init__(self, name: str, clock=time.monotonic):
        self.name = name
        self._clock = clock
        self._lock = threading.Lock()
        self._times: deque[tuple[float, int]] = deque()
        self._gaps: deque[float] = deque(maxlen=JITTER_SAMPLES)
        self._messages = 0
        self._bytes = 0
        self._last: float | None = None
        self._counters: dict[str, int] = {}
        self._codec = None
        self.connected = False
        self.status = ""

    def attach_codec(self, codec) -> None:
        """Merge this codec's `counters()` dict into every snapshot."""
        self._codec = codec

    def record(self, n_bytes: int, now: float | None = None) -> None:
        now = self._clock() if now is None else now
        with self._lock:
            self._messages += 1
            self._bytes += n_bytes
            self._times.append((now, n_bytes))
            if self._last is not None:
                self._gaps.append(now - self._last)
            self._last = now
            self._trim(now)

    def count(self, counter: str, n: int = 1) -> None:
        with self._lock:
            self._counters[counter] = self._counters.get(counter, 0) + n

    def _trim(self, now: float) -> None:
        while self._times and self._times[0][0] < now - RATE_WINDOW_S:
            self._times.popleft()

    def snapshot(self) -> LinkSnapshot:
        now = self._clock()
        with self._lock:
            self._trim(now)
            n_window = len(self._times)
            b_window = sum(b for _, b in self._times)
            gaps = list(self._gaps)
            counters = dict(self._counters)
            messages, n_bytes, last = self._messages, self._bytes, self._last
        if self._codec is not None:
            for key, value in self._codec.counters().items():
                counters[key] = counters.get(key, 0) + value
        lost = int(counters.get("lost", 0) + counters.get("lost_frames", 0))   # serial/CAN seq, UDP frame_id gaps
        jitter = 1000.0 * float(_std(gaps)) if len(gaps) > 1 else math.nan
        total = messages + lost
        return LinkSnapshot(self.name, self.connected, messages, n_bytes, n_window / RATE_WINDOW_S,
                            b_window / RATE_WINDOW_S, math.inf if last is None else now - last, jitter,
                            lost, 100.0 * lost / total if total else 0.0, counters, self.status)


def _std(values: list[float]) -> float:
    mean = sum(values) / len(values)
    return math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
