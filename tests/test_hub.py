import numpy as np

from groundstation.streams.hub import CELLS_CAPACITY, DataHub, Mailbox, RingBuffer
from transports.codecs import CellsRecord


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


def test_hub_history_holds_ten_seconds_at_full_rate():
    t = [0.0]
    hub = DataHub(clock=lambda: t[0])
    for k in range(5000):
        t[0] = k / 350
        hub.on_serial(CellsRecord(k, k * 2857, 0, 3, tuple([0.0] * 13), tuple([1.0] * 10), 12.5, 40.0))
    rows = hub.history()
    assert CELLS_CAPACITY >= 3500 and 3490 <= rows.size <= 3501
    assert np.all(np.diff(rows["seq"]) == 1) and rows["seq"][-1] == 4999
    assert rows["axis"][-1] == np.float32(12.5)
