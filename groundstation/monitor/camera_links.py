"""Per-camera rows for the link panel (no Qt): what each camera's share of a link looks like.

With two cameras the serial link carries both cameras' CELLS (and the fused ESTIMATE), the UDP
link both cameras' frames and the CAN link (the stand-in's tap) both cameras' buses, so a link's
row says little about one camera: camera 1 can go quiet while the serial row stays green. These
rows are what can be told per camera, honestly and cheaply, from the hub (so they work the same
live, simulated and in a replay) and from the links' own decoders:

- `serial camN`: CELLS records/s of that camera over the last second, age of its newest record,
  loss over the hub's history (the last 10 s) from the gaps in its seq; the tooltip adds what the
  serial decoder's `trackers[N]` counted since the start (lost, duplicates, reordered, restarts).
- `udp camN`: frames/s of that camera (its image topic's count over the last second) and the age
  of its newest frame. No loss: the camera daemon numbers the frames of both cameras in one
  frame_id sequence, so a gap cannot be blamed on a camera (the udp row has the link's loss).
- `can camN` (when the CAN link is there): cell sets/s, age of the newest set, loss over the last
  10 s from the CAN decoder's `trackers[N]` against the sets the hub received; the tooltip says
  whether the bus's dendrites agree with the ARM's serial ones of the same frames (the hub's
  `bus_check`), and the row turns amber when a pair disagrees. With one camera there are no
  per-camera rows: `with_bus_check` puts that on the `can` row itself.

kB/s, CRC and malformed are per link, not per camera: None here, shown as a dash. Rows are
`LinkSnapshot`s, so the panel colours them by the same rules (stale, lossy, disconnected).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import replace
from itertools import pairwise

import numpy as np

from groundstation import topics
from transports.stats import LinkSnapshot

RATE_WINDOW_S = 1.0                 # records/s and frames/s over the last second (as the links' rows)
LOSS_WINDOW_S = 10.0                # loss over the last 10 s (the hub's history)
SAMPLE_S = 0.1                      # counts are kept at most every 0.1 s (the newest one always)
_U32 = 1 << 32
_NOT_PER_CAMERA = {"crc_errors": None, "malformed": None}


def seq_loss(seq: np.ndarray) -> int:
    """Records missing from u32 sequence numbers in arrival order: in each run, the numbers from
    the lowest to the highest that never arrived (late records fill their gap, duplicates count
    once). A step back of more than 64 is a restart of the sender and starts a new run."""
    if seq.size < 2:
        return 0
    d = (seq[1:].astype(np.int64) - seq[:-1].astype(np.int64)) % _U32
    step = np.where(d >= _U32 // 2, d - _U32, d)             # signed, across the u32 wrap
    restart = step < -64
    position = np.concatenate(([0], np.cumsum(np.where(restart, 0, step))))
    starts = np.concatenate(([0], np.flatnonzero(restart) + 1, [seq.size]))
    lost = 0
    for a, b in pairwise(starts):
        run = position[a:b]
        lost += int(run.max() - run.min() + 1) - np.unique(run).size
    return lost


class _CountRate:
    """Samples a cumulative count (and optionally a cumulative loss) against the hub's clock: the
    rate over the last second, the time it last grew, the loss over the last LOSS_WINDOW_S."""

    def __init__(self):
        self.samples: deque = deque()              # (t, count, lost)
        self.changed_at = -math.inf

    def update(self, t: float, count: int, lost: int = 0) -> None:
        s = self.samples
        if s and (count < s[-1][1] or t < s[-1][0]):    # a new hub or a replay seek: start afresh
            s.clear()
            self.changed_at = -math.inf
        previous = s[-1][1] if s else 0
        if count != previous:                      # it grew since the last sample (or is seen for the first time)
            self.changed_at = t
        if len(s) >= 2 and t - s[-2][0] < SAMPLE_S:
            s[-1] = (t, count, lost)               # the newest sample follows the count between kept ones
        else:
            s.append((t, count, lost))
        while len(s) > 2 and s[1][0] <= t - LOSS_WINDOW_S:
            s.popleft()

    def rate(self) -> float:
        s = self.samples
        if len(s) < 2:
            return 0.0
        t, count, _ = s[-1]
        for t0, c0, _ in s:                        # the oldest sample within the last second
            if t0 >= t - RATE_WINDOW_S - 1e-9:
                break
        return (count - c0) / (t - t0) if t > t0 else 0.0

    def loss_percent(self) -> float:
        s = self.samples
        if len(s) < 2:
            return 0.0
        received, lost = s[-1][1] - s[0][1], s[-1][2] - s[0][2]
        return 100.0 * lost / (received + lost) if received + lost > 0 else 0.0


class CameraLinkRows:
    """Builds the per-camera rows. `watch(hub)` runs on every redraw (a few dict lookups: the
    frame counts, so a frame's age is known to a redraw period even while the views are paused);
    `rows(hub, cameras, snapshots)` at the link panel's rate returns the link snapshots with each
    camera's rows after its link's row."""

    def __init__(self):
        self._frames: dict[int, _CountRate] = {}
        self._can: dict[int, _CountRate] = {}

    def reset(self) -> None:
        self._frames.clear()
        self._can.clear()

    def watch(self, hub, cameras) -> None:
        now = hub.clock()
        can = hub.links.get("can")
        for camera in cameras:
            counter = self._frames.setdefault(camera, _CountRate())
            count = hub.count(topics.camera_topic(camera, "image"))
            if not counter.samples or count != counter.samples[-1][1]:
                counter.update(now, count)
            if can is not None or hub.count(topics.can_cells_topic(camera)):
                self._sample_can(hub, can, camera, now)

    def _sample_can(self, hub, link, camera: int, now: float) -> _CountRate:
        counter = self._can.setdefault(camera, _CountRate())
        tracker = _tracker(link, camera)
        counter.update(now, hub.count(topics.can_cells_topic(camera)), tracker.lost if tracker is not None else 0)
        return counter

    def rows(self, hub, cameras, snapshots) -> list:
        now = hub.clock()
        out = []
        for snap in snapshots:
            out.append(snap)
            link = hub.links.get(snap.name)
            if snap.name == "serial":
                out += [self._serial(hub, link, snap, camera, now) for camera in cameras]
            elif snap.name == "udp":
                out += [self._udp(snap, camera, now) for camera in cameras]
            elif snap.name == "can":
                out += [self._can_row(hub, link, snap, camera, now) for camera in cameras]
        return out

    @staticmethod
    def with_bus_check(hub, snapshots) -> list:
        """One camera: the `can` link's own row says whether the bus agrees with the serial link
        (as the `can camN` rows do with two cameras), and turns amber while it does not."""
        out = []
        for snap in snapshots:
            if snap.name == "can":
                text, counters = _bus_check(hub, 0, hub.clock())
                snap = replace(snap, status=f"{snap.status}\n{text}".strip(),
                               counters={**(snap.counters or {}), **counters})
            out.append(snap)
        return out

    @staticmethod
    def _row(snap, camera: int, messages: int, rate: float, age: float, loss: float, status: str,
             lost: int = 0, counters: dict | None = None) -> LinkSnapshot:
        return LinkSnapshot(f"{snap.name} cam{camera}", snap.connected, messages, 0, rate, math.nan, age, math.nan,
                            lost, loss, {**_NOT_PER_CAMERA, **(counters or {})}, status)

    def _serial(self, hub, link, snap, camera: int, now: float) -> LinkSnapshot:
        rows = hub.history(topics.SERIAL_CELLS, LOSS_WINDOW_S, key=camera)
        t_rx = rows["t_rx"]
        rate = float(np.count_nonzero(t_rx >= now - RATE_WINDOW_S)) / RATE_WINDOW_S
        age = max(0.0, now - float(t_rx[-1])) if rows.size else math.inf      # a record newer than `now`: 0
        lost = seq_loss(rows["seq"])
        loss = 100.0 * lost / (rows.size + lost) if rows.size + lost else 0.0
        status = f"camera {camera}'s CELLS records; loss over the last {LOSS_WINDOW_S:.0f} s from their seq gaps"
        tracker = _tracker(link, camera)
        if tracker is not None:
            status += (f"; since the start the decoder counted {tracker.lost} lost, {tracker.duplicates} duplicates, "
                       f"{tracker.reordered} reordered, {tracker.restarts} restarts")
        return self._row(snap, camera, int(rows.size), rate, age, loss, status, lost)

    def _udp(self, snap, camera: int, now: float) -> LinkSnapshot:
        counter = self._frames.get(camera) or _CountRate()
        count = counter.samples[-1][1] if counter.samples else 0
        if counter.samples:
            counter.update(now, count)             # the rate falls when no frame comes
        status = (f"camera {camera}'s frames; no loss per camera: the daemon numbers both cameras' frames in one "
                  f"frame_id sequence (the udp row has the link's loss)")
        return self._row(snap, camera, count, counter.rate(), max(0.0, now - counter.changed_at), math.nan, status)

    def _can_row(self, hub, link, snap, camera: int, now: float) -> LinkSnapshot:
        counter = self._sample_can(hub, link, camera, now)
        count = counter.samples[-1][1]
        tracker = _tracker(link, camera)
        newest = hub.newest(topics.can_cells_topic(camera))
        age = max(0.0, now - float(newest.received_at)) if newest is not None else math.inf
        loss = counter.loss_percent() if tracker is not None else math.nan
        status = f"camera {camera}'s cell sets on its CAN bus; loss over the last {LOSS_WINDOW_S:.0f} s from their seq"
        text, counters = _bus_check(hub, camera, now)
        return self._row(snap, camera, count, counter.rate(), age, loss, f"{status}\n{text}",
                         tracker.lost if tracker is not None else 0, counters)


def _bus_check(hub, camera: int, now: float) -> tuple[str, dict]:
    """The bus's dendrites against the ARM's serial ones of the same frames (streams.buscheck): the
    tooltip's line and the counter that turns the row amber when it grows ("mismatched")."""
    agreement = hub.bus_check.summary(camera, now)
    return agreement.describe(), {"mismatched": agreement.disagreed_total}


def _tracker(link, camera: int):
    """The link decoder's sequence tracker of a camera (the serial and CAN links have them; a
    replay's pseudo-links do not)."""
    trackers = getattr(getattr(link, "decoder", None), "trackers", None)
    return trackers[camera] if trackers is not None and camera < len(trackers) else None
