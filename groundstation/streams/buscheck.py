"""The station's check of the CAN bus against the serial link: no Qt here.

The ARM board takes each camera frame's 13 dendrites off its CAN bus and sends the same values in
its CELLS record over USB serial (docs/icd.md sections 2, 5 and 9). When the station hears both
links, the two copies of a frame (one camera, one seq) must agree: exactly in cell units for a
version-1 record (raw / 128 both ways), and to the record's rounding for version 2, whose block
floating point keeps a value to half its step (docs/icd.md section 7.3). So a pair agrees when no
dendrite differs by more than max(1/128, half the step of block_float(the bus's dendrites)). A
pair that does not agree means a miswired bus (another camera's frames on this one), a bus that
corrupts frames, or an ARM that sends what it did not receive.

`BusCheck.can(...)` and `.serial(...)` are called by the hub (`process`) on the publishing threads
(the CAN and the serial link's workers); each side waits up to KEEP records for its partner, whichever
arrives first. `summary(camera, now)` gives the counts over the last WINDOW_S and since the start.
"""

from __future__ import annotations

import math
import threading
from collections import OrderedDict, deque
from dataclasses import dataclass

from transports.codecs import block_float_exponent

from groundstation import topics

WINDOW_S = 10.0         # the recent counts: as the link panel's loss window
KEEP = 1024             # unmatched records kept per camera and side: about 3 s at 350 Hz
CELL_UNIT_STEP = 1.0 / 128.0     # Q10.7: the bus's resolution in cell units


def tolerance(dendrites) -> float:
    """How far a serial record's dendrite may lie from the bus's value: 1/128, or half the block
    floating point step ICD v2 sends this group with when that is coarser."""
    e = block_float_exponent(dendrites, "dendrites")
    return max(CELL_UNIT_STEP, math.ldexp(1.0, e - 1))


@dataclass(frozen=True, slots=True)
class BusAgreement:
    """A camera's pairs of bus and serial dendrites: compared and disagreeing in the last WINDOW_S
    and since the start; the largest deviation in the window (cell units) and the tolerance of
    that pair; `disagreed_total` only grows (the link panel turns the row amber when it does)."""

    compared: int
    disagreed: int
    compared_total: int
    disagreed_total: int
    worst: float
    worst_tolerance: float

    def describe(self) -> str:
        if not self.compared_total:
            return "bus and serial: no frame seen on both links yet"
        if not self.compared:
            return (f"bus and serial: no frame on both links in the last {WINDOW_S:.0f} s "
                    f"({self.disagreed_total} of {self.compared_total} disagreed since the start)")
        if self.disagreed:
            return (f"bus and serial DISAGREE: {self.disagreed} of {self.compared} frames in the last "
                    f"{WINDOW_S:.0f} s differ from the ARM's serial dendrites (worst by {self.worst:.4g} cell units, "
                    f"allowed {self.worst_tolerance:.4g}): a miswired or corrupting bus")
        return (f"bus and serial agree: {self.compared} of {self.compared} frames in the last {WINDOW_S:.0f} s "
                f"(worst {self.worst:.4g} cell units, allowed {self.worst_tolerance:.4g}); "
                f"{self.disagreed_total} of {self.compared_total} disagreed since the start")


class _Camera:
    def __init__(self):
        self.can: OrderedDict[int, tuple] = OrderedDict()         # seq -> dendrites
        self.serial: OrderedDict[int, tuple] = OrderedDict()
        self.recent: deque = deque()                              # (t, deviation, tolerance)
        self.compared = 0
        self.disagreed = 0


class BusCheck:
    """The check of one hub, a hub processor (`processors.Processor`, "bus_check"): it consumes
    `/serial/cells` and every `/can/<i>/cells` and publishes nothing back (`summary` is read)."""

    name = "bus_check"
    replaces = False

    def __init__(self):
        self._cameras: dict[int, _Camera] = {}
        self._lock = threading.Lock()
        self.errors = 0

    def consumes(self, topic: str) -> bool:
        return topic == topics.SERIAL_CELLS or topics.parse_can_cells_topic(topic) is not None

    def process(self, topic: str, message, t_rx: float) -> None:
        check = self.serial if topic == topics.SERIAL_CELLS else self.can
        check(message.camera, message.seq, message.dendrites, t_rx)

    def can(self, camera: int, seq: int, dendrites, t: float) -> None:
        self._add(camera, seq, dendrites, t, "can", "serial")

    def serial(self, camera: int, seq: int, dendrites, t: float) -> None:
        self._add(camera, seq, dendrites, t, "serial", "can")

    def _add(self, camera: int, seq: int, dendrites, t: float, side: str, other: str) -> None:
        with self._lock:
            c = self._cameras.get(camera)
            if c is None:
                c = self._cameras[camera] = _Camera()
            partner = getattr(c, other).pop(seq, None)
            if partner is None:
                waiting = getattr(c, side)
                waiting[seq] = dendrites
                if len(waiting) > KEEP:
                    waiting.popitem(last=False)        # its partner was lost: forget it
                return
        bus, arm = (dendrites, partner) if side == "can" else (partner, dendrites)
        try:
            tol = tolerance(bus)
            deviation = max(abs(float(a) - float(b)) for a, b in zip(bus, arm, strict=True))
        except ValueError:                             # not finite, or of another length: cannot agree
            tol, deviation = CELL_UNIT_STEP, math.inf
        with self._lock:
            c.compared += 1
            c.disagreed += not deviation <= tol
            c.recent.append((t, deviation, tol))
            while c.recent and c.recent[0][0] < t - WINDOW_S:
                c.recent.popleft()

    def cameras(self) -> list[int]:
        with self._lock:
            return sorted(self._cameras)

    def summary(self, camera: int, now: float) -> BusAgreement:
        with self._lock:
            c = self._cameras.get(camera)
            if c is None:
                return BusAgreement(0, 0, 0, 0, math.nan, math.nan)
            recent = [r for r in c.recent if r[0] >= now - WINDOW_S]
            total, bad = c.compared, c.disagreed
        worst = max(recent, key=lambda r: r[1] - r[2], default=(0.0, math.nan, math.nan))
        return BusAgreement(len(recent), sum(not d <= tol for _, d, tol in recent), total, bad, worst[1], worst[2])
