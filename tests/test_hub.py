"""The topic hub: rings per camera that hold ten seconds at full rate, a latest-only mailbox per
camera's frames, sinks that see every published message (and whose failures stop nothing), and
`adopt`, which swaps another hub's streams in whole (replay's seek)."""

import logging
import math
from types import MappingProxyType

import numpy as np
import pytest

from groundstation import topics
from groundstation.streams.hub import SERIES_CAPACITY, DataHub, Mailbox, RingBuffer
from groundstation.streams.processors import FailureLog
from transports.codecs import CellsFromCan, CellsRecord, EstimateRecord, Frame, Meta, StatusRecord
from transports.links.mavlink_link import MavlinkMessage


def _cells(k: int, camera: int = 0, axis: float = 12.5) -> CellsRecord:
    return CellsRecord(k, k * 2857, camera, 3, tuple([0.0] * 13), tuple([1.0] * 10), axis, 40.0)


def _frame(frame_id: int, camera: int) -> Frame:
    return Frame(frame_id, Meta(frame_id, 1000 * frame_id, 1.0, 900.0, 0, 0, camera))


def test_ring_buffer_keeps_the_newest_rows_in_order():
    ring = RingBuffer(np.dtype([("x", "i8")]), 8)
    for i in range(21):
        ring.push((i,))
    assert ring.last()["x"].tolist() == list(range(13, 21))
    assert ring.last(3)["x"].tolist() == [18, 19, 20]


def test_mailbox_keeps_only_the_latest_and_counts_what_it_dropped():
    box = Mailbox()
    for i in range(5):
        box.put(i)
    assert box.take() == 4 and box.take() is None and box.dropped == 4
    box.put(7)
    assert box.take() == 7 and box.dropped == 4


def test_hub_history_holds_ten_seconds_at_full_rate_for_each_camera():
    t = [0.0]
    hub = DataHub(clock=lambda: t[0])
    for k in range(5000):
        t[0] = k / 350
        for camera in (0, 1):
            hub.publish(topics.SERIAL_CELLS, _cells(k, camera, axis=12.5 + camera))
    assert SERIES_CAPACITY >= 3500 and hub.keys(topics.SERIAL_CELLS) == [0, 1] == hub.cameras()
    for camera in (0, 1):
        rows = hub.history(topics.SERIAL_CELLS, key=camera)
        assert 3490 <= rows.size <= 3501
        assert np.all(np.diff(rows["seq"]) == 1) and rows["seq"][-1] == 4999
        assert np.all(rows["camera"] == camera) and rows["axis"][-1] == np.float32(12.5 + camera)
        assert hub.newest(topics.SERIAL_CELLS, camera).camera == camera
    assert hub.count(topics.SERIAL_CELLS) == 10_000
    assert hub.history(topics.SERIAL_CELLS, key=2).size == 0           # a camera never seen: empty, typed
    assert hub.history(topics.SERIAL_CELLS, key=2).dtype == topics.CELLS_DTYPE


def test_receive_keeps_each_message_under_its_topic_and_the_sinks_see_it_with_its_receive_time():
    t = [100.0]
    hub = DataHub(clock=lambda: t[0])
    seen = []

    def broken_sink(topic, message, t_rx):
        raise RuntimeError("a sink's bug")

    hub.add_sink(broken_sink)                     # first: its failure must not keep the next one from its copy
    hub.add_sink(lambda topic, message, t_rx: seen.append((topic, message, t_rx)))
    frames = [_frame(1, 0), _frame(2, 1), _frame(3, 1)]
    estimate = EstimateRecord(9, 9 * 2857, 3, 0b11, 2, 20.0, 60.0)
    status = StatusRecord(9, 9 * 2857, 1.0, 900, 128, 0, 1, camera=1)
    truth = topics.TruthSample(9, 21.0, 60.0)
    for message in (*frames, estimate, status, truth):
        t[0] += 0.25
        hub.receive(message)
    hub.publish(topics.SERIAL_CELLS, _cells(9), 7.0)          # an explicit receive time is kept
    assert [(topic, t_rx) for topic, _, t_rx in seen] == [
        ("/camera/0/image", 100.25), ("/camera/1/image", 100.5), ("/camera/1/image", 100.75),
        (topics.SERIAL_ESTIMATE, 101.0), (topics.SERIAL_STATUS, 101.25), (topics.SIM_TRUTH, 101.5),
        (topics.SERIAL_CELLS, 7.0)]
    # the frames as received, stamped with their place on the session's time line (their META's t_us)
    taken = hub.take("/camera/0/image").frame
    assert taken.meta is frames[0].meta and taken.frame_id == frames[0].frame_id
    assert taken.sensor_time.t_us == frames[0].meta.t_us
    received = hub.take("/camera/1/image")                       # each camera its own mailbox
    assert received.frame.meta is frames[2].meta and received.t_rx == 100.75 and hub.take("/camera/1/image") is None
    assert hub.dropped("/camera/1/image") == 1 and hub.dropped("/camera/0/image") == 0 and hub.dropped() == 1
    assert hub.history(topics.SERIAL_ESTIMATE)["axis"].tolist() == [20.0]
    assert hub.history(topics.SIM_TRUTH)["seq"].tolist() == [9]
    assert hub.newest(topics.SERIAL_STATUS) == status and hub.cameras() == [0, 1]
    hub.remove_sink(broken_sink)
    hub.receive(object())                                         # not a hub topic: ignored
    assert len(seen) == 7


def test_adopt_swaps_the_named_streams_in_whole_and_drops_those_the_other_hub_lacks():
    hub, scratch = DataHub(clock=lambda: 10.0), DataHub(clock=lambda: 10.0)
    for k in range(5):
        hub.publish(topics.SERIAL_CELLS, _cells(k), float(k))
    hub.publish(topics.SERIAL_STATUS, StatusRecord(4, 0, 1.0, 900, 128, 0, 1), 4.0)
    hub.publish("/camera/0/image", _frame(1, 0), 4.0)
    scratch.publish(topics.SERIAL_CELLS, _cells(2), 2.0)
    hub.adopt(scratch, [topics.SERIAL_CELLS, topics.SERIAL_STATUS])
    assert hub.history(topics.SERIAL_CELLS, math.inf, key=0)["seq"].tolist() == [2] and hub.count(topics.SERIAL_CELLS) == 1
    assert hub.newest(topics.SERIAL_STATUS) is None                       # named, and not in the other hub
    assert hub.take("/camera/0/image").frame.frame_id == 1                # not named: kept


def test_since_finds_the_rows_of_the_last_seconds_in_a_full_ring_of_minutes():
    """The strip charts' live window out of the 10 minutes a ring keeps: the rows at or after t0,
    whether t0 falls in the newest rows, deep in the history, before it or after it."""
    from groundstation.streams.hub import SEARCH_STEP
    ring = RingBuffer(np.dtype([("t_rx", "f8"), ("v", "f4")]), 5 * SEARCH_STEP)
    n = 7 * SEARCH_STEP                                  # wrapped: the oldest 2 * SEARCH_STEP are gone
    for k in range(n):
        ring.push((k / 350.0, float(k)))
    kept = np.arange(n - 5 * SEARCH_STEP, n)
    for t0 in (kept[-1] / 350.0, (n - 3500) / 350.0, (n - 3 * SEARCH_STEP + 0.5) / 350.0, kept[0] / 350.0,
               0.0, 1e9):
        rows = ring.since(t0)
        expected = kept[kept / 350.0 >= t0]
        assert rows["v"].tolist() == expected.astype(np.float32).tolist(), t0


class _Broken:
    """A processor that raises on every message of the topics it consumes."""

    replaces = False

    def __init__(self, name: str, consumed=(topics.SERIAL_CELLS,), replaces: bool = False):
        self.name, self.consumed, self.replaces, self.errors, self.calls = name, consumed, replaces, 0, 0

    def consumes(self, topic: str) -> bool:
        return topic in self.consumed

    def process(self, topic, message, t_rx):
        self.calls += 1
        raise RuntimeError(f"{self.name}'s bug")


class _Doubler:
    """A processor that publishes each CELLS record's rate, doubled, as a status-like topic of its own."""

    name, replaces = "doubler", False

    def __init__(self):
        self.errors = 0

    def consumes(self, topic: str) -> bool:
        return topic == topics.SERIAL_CELLS

    def process(self, topic, message, t_rx):
        return (("/test/doubled", 2 * message.rate_dps),)


def test_a_raising_processor_stops_neither_the_others_nor_the_storage_and_every_failure_is_counted(caplog):
    """The processors of the data plane: one that raises on every record (before the station's, and
    one before storage) is counted on each, logged rate-limited, and the record is stored, stamped,
    recomputed by the station's ARM stage, checked against the bus, derived by the next processor
    and handed to the sinks all the same."""
    t = [50.0]
    hub = DataHub(clock=lambda: t[0])
    assert [p.name for p in hub.processors] == ["sensor_time", "station_arm", "inertial", "bus_check"]
    early, late = _Broken("early"), _Broken("stamp-breaker", replaces=True)
    hub._processors.insert(1, early)                    # before the station's ARM stage (test only: the order)
    hub.add_processor(late)
    hub.add_processor(_Doubler())
    with pytest.raises(ValueError):
        hub.add_processor(_Broken("early"))             # names are unique: they key /link/stats
    seen = []
    hub.add_sink(lambda topic, message, t_rx: seen.append(topic))
    with caplog.at_level(logging.ERROR, logger="groundstation.streams.hub"):
        for k in range(20):
            t[0] += 1 / 350
            hub.publish(topics.SERIAL_CELLS, _cells(k))
            hub.publish(topics.can_cells_topic(0), CellsFromCan(0, k, tuple([0.0] * 13), t[0]))
    assert early.calls == early.errors == 20 and late.errors == 20
    assert hub.count(topics.SERIAL_CELLS) == 20                                  # stored ...
    assert hub.newest(topics.SERIAL_CELLS, key=0).sensor_time is not None        # ... stamped ...
    assert hub.count(topics.STATION_CELLS) == 20                                 # ... recomputed ...
    assert hub.newest(topics.STATION_CELLS, key=0).seq == 19
    assert hub.bus_check.summary(0, t[0]).compared == 20                         # ... checked ...
    assert hub.newest("/test/doubled") == 80.0 and hub.count("/test/doubled") == 20   # ... derived by the next one
    assert seen.count(topics.SERIAL_CELLS) == 20 and topics.STATION_CELLS not in seen   # ... and handed on
    assert hub.processor_errors() == {"sensor_time": 0, "early": 20, "station_arm": 0, "inertial": 0,
                                      "bus_check": 0, "stamp-breaker": 20, "doubler": 0}
    failures = [r for r in caplog.records if "early" in r.getMessage()]
    assert len(failures) == 1 and failures[0].exc_info is not None               # rate-limited: not 20 lines
    assert hub.processor_stats() == {"processors": {name: {"errors": n} for name, n in hub.processor_errors().items()}}


def test_a_processor_that_raises_before_storage_keeps_the_message_as_it_came():
    hub = DataHub(processors=[_Broken("stamp", consumed=(topics.SERIAL_CELLS,), replaces=True)])
    hub.publish(topics.SERIAL_CELLS, _cells(3), 1.0)
    assert hub.newest(topics.SERIAL_CELLS, key=0) == _cells(3) and hub.processor_errors() == {"stamp": 1}
    assert hub.processor_stats() == {"processors": {"stamp": {"errors": 1}}}
    assert DataHub().processor_stats() == {}                # no failure: /link/stats as it always was


def test_the_station_arm_failing_leaves_the_sensor_s_own_records_and_the_fusion_going():
    """The station's recomputation raising on every record: the sensor's records are stored and
    handed on, the inertial stage still fuses them with the gyro, and the failures are counted."""
    hub = DataHub()

    def broken(topic, message):
        raise RuntimeError("the recomputation's bug")

    hub.arm.feed = broken
    fields = {"time_usec": 0, "xgyro": 0.1, "ygyro": 0.0, "zgyro": 0.0}
    gyro = MavlinkMessage("HIGHRES_IMU", 105, MappingProxyType(fields), 1, 1, 0)
    hub.publish(topics.mavlink_topic("HIGHRES_IMU"), gyro, 1.0)
    for k in range(5):
        hub.publish(topics.SERIAL_CELLS, _cells(k), 1.0 + k / 350)
    assert hub.count(topics.SERIAL_CELLS) == 5 and hub.count(topics.STATION_CELLS) == 0
    assert hub.count(topics.FUSION_ESTIMATE) == 5 and hub.count(topics.STATION_GYRO) == 1
    assert hub.arm.errors == 5 and hub.inertial.errors == 0


def test_repeated_failures_are_logged_once_and_then_once_per_period_with_their_count(caplog):
    now = [0.0]
    failures = FailureLog(logging.getLogger("test.failures"), every_s=10.0, clock=lambda: now[0])
    with caplog.at_level(logging.ERROR, logger="test.failures"):
        for total in range(1, 6):
            try:
                raise RuntimeError("again")
            except RuntimeError:
                failures.failed("the processor x", "/serial/cells", total)
            now[0] += 3.0                                  # failures 1..5 at 0, 3, 6, 9, 12 s
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["hub: the processor x failed on /serial/cells",
                     "hub: the processor x failed 4 more times (5 in all), the last on /serial/cells"]
