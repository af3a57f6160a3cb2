"""The queued sink: what the recorder and the Foxglove bridge share. No Qt here.

A `QueuedSink` is a hub sink (`DataHub.add_sink`) that takes the recorded topics
(`topics.is_recorded`) off the link workers' threads into a bounded queue, and handles them on a
thread of its own: a message that finds the queue full is dropped and counted (`dropped`), so the
link workers never wait. Once a second (STATS_PERIOD_S) the thread calls `_each_second`, where a
subclass writes `/link/stats` (`link_stats_document`: the hub's links, the sink's drop count under
`DROP_KEY`, and the hub's processor error counts once one is not zero). Receive times are the hub's
(time.monotonic); `log_ns` turns one into wall-clock nanoseconds by an offset fixed at the start.

A subclass implements `_handle(topic, message, t_rx)` (on the thread) and may override `_accept`
(on the link's thread, before queuing), `_each_pass` (every turn of the loop) and `_each_second`.
A message `_handle` cannot encode (ENCODE_ERRORS) is dropped, counted and logged; any other
exception ends the thread's loop (`_run`), which a subclass may catch around `super()._run()`.
With DRAIN_ON_STOP the thread handles what is queued before it ends.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

from transports.threads import NamedThread

from groundstation import topics

log = logging.getLogger(__name__)

STATS_PERIOD_S = 1.0
POLL_S = 0.05                           # the thread's wait for a message: its ticks come at least this often
ENCODE_ERRORS = (ValueError, TypeError, KeyError, AttributeError)


class QueuedSink:
    """A bounded queue and a thread between the hub's link workers and a slow consumer (see the module)."""

    DROP_KEY = "dropped"                # the sink's drop count in /link/stats: "recorder_dropped", "bridge_dropped"
    DRAIN_ON_STOP = False

    def __init__(self, hub, queue_capacity: int, thread_name: str):
        self.hub = hub
        self.dropped = 0
        self._queue: queue.Queue = queue.Queue(queue_capacity)
        self._stop = threading.Event()
        # receive times are monotonic; log_time is wall clock: one offset fixed at the start
        self._wall_offset_ns = time.time_ns() - time.monotonic_ns()
        self._thread = NamedThread(target=self._run, name=thread_name, daemon=True)

    def _start(self) -> None:
        """Start the thread and join the hub (the subclass's constructor calls this last)."""
        self._thread.start()
        if self.hub is not None:
            self.hub.add_sink(self.offer)

    def log_ns(self, t_rx: float) -> int:
        """A receive time (s, monotonic) as wall-clock ns."""
        return int(t_rx * 1e9) + self._wall_offset_ns

    # --- called on the link workers' threads ---------------------------------------------------
    def offer(self, topic: str, message, t_rx: float) -> None:
        """A hub sink: queue what is recorded (`topics.is_recorded`), drop and count when full."""
        if self._stop.is_set() or not topics.is_recorded(topic):
            return
        try:
            self._queue.put_nowait((topic, self._accept(topic, message, t_rx), t_rx))
        except queue.Full:
            self.dropped += 1

    def _accept(self, topic: str, message, t_rx: float):
        """The message to queue for `message` (on the link's thread)."""
        return message

    # --- the sink's thread ----------------------------------------------------------------------
    def _handle(self, topic: str, message, t_rx: float) -> None:
        raise NotImplementedError

    def _each_pass(self, now: float) -> None:
        """Every turn of the loop, after a message or POLL_S without one."""

    def _each_second(self, now: float) -> None:
        """Every STATS_PERIOD_S."""

    def link_stats_document(self) -> bytes:
        """/link/stats (vs.LinkStats): the hub's links, this sink's drops, the hub's processor errors."""
        counts = {self.DROP_KEY: self.dropped}
        counts.update(self.hub.processor_stats())
        return topics.link_stats(self.hub.link_snapshots(), counts)

    def _run(self) -> None:
        next_stats = time.monotonic() + STATS_PERIOD_S
        get, stop = self._queue.get, self._stop
        while not stop.is_set() or (self.DRAIN_ON_STOP and not self._queue.empty()):
            try:
                topic, message, t_rx = get(timeout=POLL_S)
            except queue.Empty:
                pass
            else:
                try:
                    self._handle(topic, message, t_rx)
                except ENCODE_ERRORS as exc:        # a message that cannot be encoded
                    self.dropped += 1
                    log.warning("%s: dropped a %s message it cannot encode: %s", self._thread.name, topic, exc)
            now = time.monotonic()
            if now >= next_stats:
                next_stats += STATS_PERIOD_S
                self._each_second(now)
            self._each_pass(now)

    # --- control ----------------------------------------------------------------------------------
    @property
    def running(self) -> bool:
        return self._thread.is_alive()

    def _leave(self, timeout: float) -> None:
        """Leave the hub, stop taking messages and end the thread (after the queue with DRAIN_ON_STOP)."""
        if self.hub is not None:
            self.hub.remove_sink(self.offer)
        self._stop.set()
        self._thread.join(timeout)
