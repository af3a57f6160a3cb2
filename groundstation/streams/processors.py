"""The hub's processors: what the station derives from the messages it receives. No Qt here.

The hub (`hub.DataHub`) stores each published message and fans it out; everything it makes of a
message is a processor, registered with `DataHub.add_processor` as a sink is with `add_sink`:

- `SensorTimeStamp` (name "sensor_time"): every serial record and camera frame stamped with its
  sensor time on the session's time line (`transports.sensor_time`), before it is stored;
- `station_arm.StationArm` ("station_arm"): both rotation estimators of every CELLS and ESTIMATE
  record, into `/station/cells` and `/station/estimate`;
- `inertial.StationInertial` ("inertial"): the gyro in the sensor's axes (`/station/gyro`) and the
  fused estimate (`/fusion/estimate`);
- `buscheck.BusCheck` ("bus_check"): the CAN bus's cell sets against the serial CELLS records.

A processor is any object with these (`Processor`, a structural protocol):

- `name`: its name on `/link/stats` (unique in a hub);
- `errors`: failures counted so far; the hub adds one for every exception its `process` raises,
  the processor may count its own (a record it cannot use);
- `replaces`: False for a derivation, True for a stage that runs before the message is stored;
- `consumes(topic) -> bool`: whether it wants this topic's messages (asked once per topic: the
  answer must depend on the topic only);
- `process(topic, message, t_rx)`: for a derivation, the derived messages to publish back, an
  iterable of (topic, message) pairs, or None; for a replacing stage, the message to store and
  hand on in place of `message`.

The hub publishes what a derivation returns under its topics at the same receive time, before the
sinks get the original message: it is stored like any topic (the views read it with
`hub.newest` and `hub.history`) and the processors that consume it get it too; the sinks get it
when its topic is recorded (`topics.is_recorded`: `/fusion/estimate` is, the `/station/*` topics
are not). A processor that raises is skipped for that message: the message is stored all the same
(a replacing stage's failure keeps the message as it came), the other processors and the sinks get
it, its error is counted, and logged rate-limited (`FailureLog`). The hub's error counts go on
`/link/stats` under "processors" once one of them is not zero (`DataHub.processor_stats`).
"""

from __future__ import annotations

import logging
import time
from typing import Iterable, Protocol, runtime_checkable

from transports.sensor_time import SensorClocks

from groundstation import topics

log = logging.getLogger(__name__)

_DERIVED = frozenset((*topics.STATION_TOPICS, topics.FUSION_ESTIMATE))
LOG_EVERY_S = 10.0          # a failing processor (or sink) is logged at most once in this span


@runtime_checkable
class Processor(Protocol):
    """What the hub needs of a processor (see the module's docstring)."""

    name: str
    errors: int
    replaces: bool

    def consumes(self, topic: str) -> bool: ...

    def process(self, topic: str, message, t_rx: float) -> Iterable[tuple[str, object]] | object | None: ...


class FailureLog:
    """Rate-limited logging of repeated failures: the first of each name with its traceback, then at
    most one line every `every_s` with the count since the last (time.monotonic, not a hub's clock:
    a replay's clock may stand still)."""

    def __init__(self, logger: logging.Logger, every_s: float = LOG_EVERY_S, clock=time.monotonic):
        self._log, self._every_s, self._clock = logger, every_s, clock
        self._last: dict[object, tuple[float, int]] = {}        # name -> (logged at, failures then)

    def failed(self, name, what: str, total: int) -> None:
        """Failure number `total` of `name` (on `what`); call from an `except` block."""
        now = self._clock()
        last = self._last.get(name)
        if last is not None and now - last[0] < self._every_s:
            return
        since = total - (last[1] if last is not None else 0)
        self._last[name] = (now, total)
        if last is None:
            self._log.exception("hub: %s failed on %s", name, what)
        else:
            self._log.error("hub: %s failed %d more times (%d in all), the last on %s", name, since, total, what,
                            exc_info=True)


class SensorTimeStamp:
    """The serial records, camera frames and the simulator's truth, stamped with their sensor time on
    the session's time line (`SensorClocks.stamp`: the u32 t_us unwrapped per clock, a reboot a new
    epoch) before the hub stores them, so the views, the recorder and the bridge read one monotone
    time. A replacing processor."""

    name = "sensor_time"
    replaces = True

    def __init__(self, clocks: SensorClocks | None = None):
        self.clocks = clocks if clocks is not None else SensorClocks()
        self.errors = 0

    def consumes(self, topic: str) -> bool:
        # a frame is known by its type, under whatever topic it comes; the station's own topics
        # (what the processors derive) carry no sensor time of their own
        return topic not in _DERIVED

    def process(self, topic: str, message, t_rx: float):
        if topics.has_sensor_time(topic, message):
            return self.clocks.stamp(message, t_rx)
        return message
