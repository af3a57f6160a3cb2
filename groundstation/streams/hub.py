"""The data hub between the link workers and the GUI: no Qt here.

Link workers push into it from their own threads (cheap: one ring-buffer write per 350 Hz
record, one mailbox swap per UDP frame); the GUI's redraw timer pulls the newest data at 30-60 Hz.
There is never one Qt signal per record: PySide's queued signals are slow at such rates.
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from sensor_core.geometry import N_CELLS, N_VS
from transports.codecs import CellsRecord, ControlAck, DaemonStatus, Frame, StatusRecord

HISTORY_S = 10.0
CELLS_CAPACITY = 4096                   # > 10 s at 350 Hz
CELLS_DTYPE = np.dtype([("t_rx", "f8"), ("seq", "u4"), ("t_us", "u4"), ("flags", "u1"), ("axis", "f4"),
                        ("rate", "f4"), ("dendrites", "f4", (N_CELLS,)), ("axon", "f4", (N_VS,))])
TRUTH_DTYPE = np.dtype([("t_rx", "f8"), ("axis", "f4"), ("rate", "f4")])


class RingBuffer:
    """Fixed-capacity ring of a structured dtype, written at i and i + capacity so that the last n
    records are always one contiguous slice (no copy, no wrap handling for the reader)."""

    def __init__(self, dtype: np.dtype, capacity: int):
        self.capacity = capacity
        self._data = np.zeros(2 * capacity, dtype)
        self._i = 0
        self.count = 0
        self._lock = threading.Lock()

    def push(self, row: tuple) -> None:
        with self._lock:
            self._data[self._i] = row
            self._data[self._i + self.capacity] = row
            self._i = (self._i + 1) % self.capacity
            self.count += 1

    def last(self, n: int | None = None) -> np.ndarray:
        """A copy of the newest min(n, stored) rows, oldest first."""
        with self._lock:
            stored = min(self.count, self.capacity)
            n = stored if n is None else min(n, stored)
            end = self._i + self.capacity
            return self._data[end - n:end].copy()


class Mailbox:
    """Latest-only slot: a newer item replaces one the reader has not taken (counted as dropped)."""

    def __init__(self):
        self._item = None
        self._lock = threading.Lock()
        self.put_count = 0
        self.dropped = 0

    def put(self, item) -> None:
        with self._lock:
            if self._item is not None:
                self.dropped += 1
            self._item = item
            self.put_count += 1

    def take(self):
        with self._lock:
            item, self._item = self._item, None
            return item


@dataclass(frozen=True, slots=True)
class ReceivedFrame:
    frame: Frame
    t_rx: float


class DataHub:
    def __init__(self, clock=time.monotonic):
        self.clock = clock
        self.cells = RingBuffer(CELLS_DTYPE, CELLS_CAPACITY)
        self.truth = RingBuffer(TRUTH_DTYPE, CELLS_CAPACITY)
        self.frames = Mailbox()
        self.status: StatusRecord | None = None
        self.daemon_status: DaemonStatus | None = None
        self.last_ack: ControlAck | None = None
        self.links: dict[str, object] = {}
        self.last_record: CellsRecord | None = None
        self.recorders: list = []               # called with every message, on the worker thread

    # --- called on link worker threads -----------------------------------------------------
    def on_serial(self, message) -> None:
        now = self.clock()
        if isinstance(message, CellsRecord):
            self.cells.push((now, message.seq, message.t_us, message.flags, message.axis_deg, message.rate_dps,
                             message.dendrites, message.axon))
            self.last_record = message
        elif isinstance(message, StatusRecord):
            self.status = message
        for r in self.recorders:
            r("serial", message, now)

    def on_udp(self, message) -> None:
        now = self.clock()
        if isinstance(message, Frame):
            self.frames.put(ReceivedFrame(message, now))
        elif isinstance(message, DaemonStatus):
            self.daemon_status = message
        elif isinstance(message, ControlAck):
            self.last_ack = message
        for r in self.recorders:
            r("udp", message, now)

    def on_truth(self, seq: int, axis_deg: float, rate_dps: float) -> None:
        now = self.clock()
        self.truth.push((now, axis_deg, rate_dps))
        for r in self.recorders:
            r("truth", (seq, axis_deg, rate_dps), now)

    # --- called by the GUI ---------------------------------------------------------------------
    def history(self, seconds: float = HISTORY_S) -> np.ndarray:
        rows = self.cells.last()
        if rows.size:
            rows = rows[rows["t_rx"] >= self.clock() - seconds]
        return rows

    def truth_history(self, seconds: float = HISTORY_S) -> np.ndarray:
        rows = self.truth.last()
        if rows.size:
            rows = rows[rows["t_rx"] >= self.clock() - seconds]
        return rows

    def link_snapshots(self) -> list:
        return [link.stats.snapshot() for link in self.links.values()]


def percentile(values, q: float) -> float:
    a = np.asarray(values, dtype=np.float64)
    return float(np.percentile(a, q)) if a.size else math.nan
