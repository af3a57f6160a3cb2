"""LinkStats (transports/stats.py) on a fake clock: the 1 s rate window, bytes/s, last-seen age,
inter-arrival jitter, loss % from the codec's counters and counters merged by name.

Every expected number below is worked out by hand in the comment beside it, never recomputed with
the formula the code uses."""

import dataclasses
import math

import pytest

from transports.stats import LinkStats


class FakeClock:
    def __init__(self, t: float = 100.0):
        self.t = t

    def __call__(self) -> float:
        return self.t


class FakeCodec:
    """Stands in for a codec: a live dict of counters, read at every snapshot."""

    def __init__(self, **counters):
        self.values = dict(counters)

    def counters(self) -> dict:
        return dict(self.values)


def _stats(t=100.0):
    clock = FakeClock(t)
    return LinkStats("serial", clock=clock), clock


def test_nothing_received_yet():
    stats, clock = _stats()
    s = stats.snapshot()
    assert s.name == "serial"
    assert s.messages == 0 and s.bytes == 0
    assert s.messages_per_s == 0.0 and s.bytes_per_s == 0.0
    assert s.last_seen_age_s == math.inf and s.stale()
    assert math.isnan(s.jitter_ms)                      # no inter-arrival time yet
    assert s.lost == 0 and s.loss_percent == 0.0        # nothing received, nothing lost: 0 %, not NaN
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.messages = 1


def test_rates_count_only_the_last_second():
    stats, clock = _stats(100.0)
    # 10 messages of 120 bytes at 100.00, 100.05, ..., 100.45 (a burst of half a second)
    for k in range(10):
        clock.t = 100.0 + 0.05 * k
        stats.record(120)
    clock.t = 100.6
    s = stats.snapshot()
    # all 10 are younger than 1 s: 10 messages/s, 10 * 120 = 1200 bytes/s
    assert s.messages_per_s == pytest.approx(10.0) and s.bytes_per_s == pytest.approx(1200.0)
    assert s.messages == 10 and s.bytes == 1200
    assert s.last_seen_age_s == pytest.approx(0.15)     # 100.6 - 100.45
    clock.t = 101.22
    s = stats.snapshot()
    # window (100.22, 101.22]: the messages at 100.25, 100.30, ..., 100.45 are left, i.e. 5
    assert s.messages_per_s == pytest.approx(5.0) and s.bytes_per_s == pytest.approx(600.0)
    clock.t = 101.6
    s = stats.snapshot()
    # a burst, then silence: the last message (100.45) is 1.15 s old, the rate is back to 0
    assert s.messages_per_s == 0.0 and s.bytes_per_s == 0.0
    assert s.messages == 10 and s.bytes == 1200          # the totals stay
    assert s.last_seen_age_s == pytest.approx(1.15) and s.stale()


def test_a_steady_stream_and_bytes_per_second():
    stats, clock = _stats(0.0)
    # 350 records/s for 3 s, 117 bytes each (a CELLS record with COBS and CRC), given explicit
    # receive times as the links do; the clock is only read by snapshot()
    for k in range(1050):
        stats.record(117, now=10.0 + k / 350.0)
    clock.t = 10.0 + 1049 / 350.0 + 0.001
    s = stats.snapshot()
    # the last second holds the records of the last 350 periods (k = 700..1049): 350/s, 40,950 B/s
    assert s.messages_per_s == pytest.approx(350.0, abs=1.0)
    assert s.bytes_per_s == pytest.approx(40_950.0, abs=117.0)
    assert s.messages == 1050 and s.bytes == 122_850     # 1050 * 117
    assert s.last_seen_age_s == pytest.approx(0.001)
    assert not s.stale()


def test_last_seen_age_and_staleness_boundary():
    stats, clock = _stats(50.0)
    stats.record(10)
    clock.t = 51.0
    s = stats.snapshot()
    assert s.last_seen_age_s == 1.0 and not s.stale()     # exactly 1 s old: not (yet) stale
    clock.t = 51.001
    assert stats.snapshot().stale()
    clock.t = 51.5
    assert stats.snapshot().last_seen_age_s == pytest.approx(1.5)
    stats.record(10)                                      # a new message resets the age
    assert stats.snapshot().last_seen_age_s == 0.0


def test_jitter_is_the_standard_deviation_of_the_inter_arrival_times_in_ms():
    stats, clock = _stats(0.0)
    # arrivals at 0, 10, 30, 40, 60 ms: gaps 10, 20, 10, 20 ms. Mean 15 ms, every deviation +-5 ms,
    # sum of squares 4 * 25 = 100 ms^2; sample standard deviation sqrt(100 / 3) = 5.7735 ms
    # (the population one would be sqrt(100 / 4) = 5.0 ms)
    for t_ms in (0.0, 10.0, 30.0, 40.0, 60.0):
        clock.t = t_ms / 1000.0
        stats.record(1)
    assert stats.snapshot().jitter_ms == pytest.approx(5.7735, abs=1e-3)

    one_gap, clock = _stats(0.0)
    one_gap.record(1)
    clock.t = 0.01
    one_gap.record(1)
    assert math.isnan(one_gap.snapshot().jitter_ms)      # a single gap has no spread

    steady, clock = _stats(0.0)
    for k in range(20):                                  # every 1/256 s = 3.90625 ms (exact in binary
        clock.t = k / 256.0                              # floating point): no jitter at all
        steady.record(1)
    assert steady.snapshot().jitter_ms == pytest.approx(0.0, abs=1e-9)

    other, clock = _stats(0.0)
    # gaps 2, 2, 2, 8 ms: mean 3.5, deviations -1.5, -1.5, -1.5, 4.5, squares 2.25 * 3 + 20.25 = 27,
    # 27 / 3 = 9, sqrt = 3.0 ms
    for t_ms in (0.0, 2.0, 4.0, 6.0, 14.0):
        clock.t = t_ms / 1000.0
        other.record(1)
    assert other.snapshot().jitter_ms == pytest.approx(3.0, abs=1e-3)


def test_jitter_follows_the_recent_arrivals():
    stats, clock = _stats(0.0)
    t = 0.0
    for k in range(100):                                 # irregular at first: gaps of 10 and 30 ms
        t += 0.010 if k % 2 else 0.030
        clock.t = t
        stats.record(1)
    assert stats.snapshot().jitter_ms > 9.0              # gaps 10/30 ms alternately: std ~10 ms
    for _ in range(400):                                 # then steady for longer than the samples kept
        t += 1 / 128.0
        clock.t = t
        stats.record(1)
    assert stats.snapshot().jitter_ms < 0.01             # the old irregular gaps have aged out


def test_loss_percent_from_the_codec_counters():
    stats, clock = _stats(0.0)
    codec = FakeCodec(lost=3, crc_errors=2, malformed=0)
    stats.attach_codec(codec)
    for k in range(97):
        stats.record(10, now=k * 0.001)
    s = stats.snapshot()
    # 97 received, 3 lost (sequence gaps): 3 / (97 + 3) = 3.00 %
    assert s.lost == 3 and s.loss_percent == pytest.approx(3.0)
    codec.values["lost"] = 0
    s = stats.snapshot()
    assert s.lost == 0 and s.loss_percent == 0.0
    codec.values["lost"] = 1                             # counters are read live at every snapshot
    # 1 / (97 + 1) = 1.0204 %
    assert stats.snapshot().loss_percent == pytest.approx(1.0204, abs=1e-4)

    udp, _ = _stats(0.0)
    udp.attach_codec(FakeCodec(lost_frames=2))           # UDP counts frame_id gaps as lost_frames
    for k in range(6):
        udp.record(288_000, now=k / 12.0)
    s = udp.snapshot()
    # 6 frames received, 2 lost: 2 / 8 = 25 %
    assert s.lost == 2 and s.loss_percent == pytest.approx(25.0)

    both, _ = _stats(0.0)
    both.attach_codec(FakeCodec(lost=1, lost_frames=1))
    for k in range(8):
        both.record(1, now=k * 0.01)
    s = both.snapshot()
    # 1 + 1 lost, 8 received: 2 / 10 = 20 %
    assert s.lost == 2 and s.loss_percent == pytest.approx(20.0)

    silent, _ = _stats(0.0)
    silent.attach_codec(FakeCodec(lost=4))
    # nothing received, 4 lost: everything was lost, 100 %
    assert silent.snapshot().loss_percent == pytest.approx(100.0)


def test_counters_are_merged_by_name():
    stats, _ = _stats(0.0)
    codec = FakeCodec(crc_errors=2, malformed=5, duplicates=1)
    stats.attach_codec(codec)
    stats.count("crc_errors")
    stats.count("port_lost", 3)
    stats.count("port_lost")
    c = stats.snapshot().counters
    # the link's own crc_errors (1) and the codec's (2) add up; names only one side has are kept
    assert c["crc_errors"] == 3
    assert c["malformed"] == 5 and c["duplicates"] == 1
    assert c["port_lost"] == 4
    codec.values["malformed"] = 6
    c2 = stats.snapshot().counters
    assert c2["malformed"] == 6 and c2["crc_errors"] == 3
    assert c["malformed"] == 5                           # an earlier snapshot does not change

    plain, _ = _stats(0.0)                               # without a codec: the link's own counters
    plain.count("not_allowed", 2)
    assert plain.snapshot().counters == {"not_allowed": 2}
    assert plain.snapshot().lost == 0


def test_connected_and_status_are_carried_into_the_snapshot():
    stats, _ = _stats(0.0)
    assert not stats.snapshot().connected
    stats.connected = True
    stats.status = "open /dev/pts/3"
    s = stats.snapshot()
    assert s.connected and s.status == "open /dev/pts/3"
