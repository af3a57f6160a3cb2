"""The common shape of a link: a worker thread, subscribers, statistics, a stop method."""

from __future__ import annotations

import logging
import threading
from typing import Callable

from ..stats import LinkStats
from ..threads import NamedThread

log = logging.getLogger(__name__)


class Link:
    """Base of every link. Subclasses implement `_run()`, which loops until `self._stop` is set.

    `wait_ready()` returns once the link can receive: a link whose socket or bus is open from its
    constructor is ready when its worker starts; one that opens its port on the worker
    (`opens_in_worker`, the serial link) calls `_set_ready()` after the open. A sender that must not
    lose its first messages (the simulated sensor) starts after it."""

    name = "link"
    opens_in_worker = False

    def __init__(self, name: str | None = None):
        self.name = name or self.name
        self.stats = LinkStats(self.name)
        self._subscribers: list[Callable] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()

    def subscribe(self, callback: Callable) -> None:
        """callback(message) is called on the worker thread for every decoded message."""
        self._subscribers.append(callback)

    def _deliver(self, message) -> None:
        for callback in self._subscribers:
            try:
                callback(message)
            except Exception:                      # a subscriber's bug must not kill the link
                log.exception("%s: subscriber failed", self.name)
                self.stats.count("subscriber_errors")

    def start(self) -> "Link":
        if self._thread is None:
            self._thread = NamedThread(target=self._guarded_run, name=f"{self.name}-link", daemon=True)
            self._thread.start()
        return self

    def _set_ready(self) -> None:
        self._ready.set()

    def wait_ready(self, timeout: float | None = None) -> bool:
        """True once the link can receive (False if `timeout` passed first)."""
        return self._ready.wait(timeout)

    def _guarded_run(self) -> None:
        if not self.opens_in_worker:
            self._set_ready()
        try:
            self._run()
        except Exception:
            log.exception("%s: worker stopped by an error", self.name)
            self.stats.status = "stopped by an error (see log)"
        finally:
            self.stats.connected = False

    def _run(self) -> None:                     # pragma: no cover - abstract
        raise NotImplementedError

    def stop(self, timeout: float = 5.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        self._close()

    def _close(self) -> None:
        pass

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
