"""The ARM stage once more, on the station: both rotation estimators of every serial record.

The sensor's ARM sends one estimate per camera and frame (CELLS) and, with two cameras, a fused one
(ESTIMATE), made by one of its two estimators (`sensor_core.config.ESTIMATORS`): the paper's (the VS
network, then the zero-crossing of the ten axon values) or this project's (the ten gradient sums,
low-passed, and their 3x3 least squares). The station recomputes both from what each record carries,
with the shipped calibration (`PipelineConfig()`: a recording carries none), so that the monitor
shows them side by side, live and in a replay:

- paper: `VSNetwork.couple(record.dendrites)`, then `RotationEstimator.estimate` of the axon values;
- gradient: `GradientEstimator.estimate(record.extra)`, one estimator per camera. Its low-pass is the
  station's own: it starts at the first record seen (a start, a seek: the hub of a seek is new) and
  follows the ARM's within a few time constants (5 x 20 ms). A record without the ten sums (`extra` of
  another length, or not finite) gives `egomotion.NO_ESTIMATE` and `sums` False ("no sums");
- fused, on each ESTIMATE record: the paper's estimates of that frame's cameras by
  `sensor_core.fusion.fuse` (what the ARM does when it runs the paper's), their low-passed sums by
  `egomotion.fuse_sums` in the body frame (one least-squares fit over both cameras' pixels).

Which estimator the record carries, `primary`, is read from the record: its axis and rate are
compared with both recomputed estimates. A record that matches one (axis within AXIS_MATCH_DEG, rate
within RATE_MATCH) and not the other is a vote for it; VOTES_TO_SWITCH votes in a row change the
primary (the first one decides). Until a vote, a record with sums is taken to carry the gradient
estimate (the pipeline's default), one without to carry the paper's. The cameras' CELLS records
vote together (the ARM runs one estimator for all cameras); the ESTIMATE records vote apart (until
their first vote they are taken to carry the CELLS records' estimator).

What the record carries is shown as it came, so once the primary is decided the station recomputes
the other estimator on every record and the record's own only on every VERIFY_EVERY-th frame (seq)
and until the primary is decided, to vote with (the gradient low-pass sees every frame's sums all
the same); in between the record's own estimator is `NOT_RECOMPUTED` (NaN, flags 0).

Cost, two cameras (each frame two CELLS and an ESTIMATE), in `DataHub.publish` on the serial link's
worker thread, never on the GUI thread: recomputing everything took about 60 us a frame on an idle
core (a camera's paper estimate 5, its 3x3 solve 7, the fused sums' solve 19, the rest bookkeeping),
120 us on a loaded machine, 4 % of a core at 350 frames/s, and under a saturated machine it cost the
monitor about a tenth of its redraws through the interpreter lock. No Qt here.
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from sensor_core.config import PipelineConfig
from sensor_core.egomotion import NO_ESTIMATE, GradientEstimator, fuse_sums
from sensor_core.estimator import FLAG_GAIN_AT_LIMIT, Estimate, RotationEstimator
from sensor_core.fusion import fuse
from sensor_core.geometry import CAMERA_MOUNTS
from sensor_core.gradient import SUM_COUNTS
from sensor_core.network import VSNetwork
from transports import icd

from groundstation import topics

AXIS_MATCH_DEG = 1.0                # a recomputed estimate is the record's if its axis is this close ...
RATE_MATCH = (0.05, 0.5)            # ... and its rate within 5 % + 0.5 deg/s (or neither has a rate)
VOTES_TO_SWITCH = 3
FRAMES_KEPT = 9                     # each camera's newest frames kept for the fused estimate (the ARM
                                    # fuses a frame whose other camera is late up to 8 frames later)
RESTART_BACK = 64                   # a step back of seq by more than this is a sender restart ...
RESTART_GAP = 350                   # ... and a gap of a second leaves the low-pass stale: both reset it
VERIFY_EVERY = 16                   # the record's own estimator recomputed on every 16th frame (22 a second)


@lru_cache(maxsize=1)
def shipped_config() -> PipelineConfig:
    """The shipped calibration and coupling (read once: every seek of a replay makes a new stage)."""
    return PipelineConfig()


#: the estimate of the record's own estimator between two frames that verify it: not recomputed
NOT_RECOMPUTED = Estimate(math.nan, math.nan, math.nan, math.nan, 0, "not recomputed: the record's own", math.nan)


@dataclass(frozen=True, slots=True)
class _Frame:
    """What the fused estimate needs of one camera's frame."""

    seq: int
    paper: Estimate
    smoothed: np.ndarray | None         # the low-passed sums after this frame (a copy), None: none yet
    noise_scale: float
    gain_at_limit: bool
    sums: bool


def _invalid(reason: str) -> Estimate:
    return Estimate(math.nan, math.nan, math.nan, math.nan, 0, reason, math.nan)


def _matches(axis_deg: float, rate_dps: float, estimate) -> bool:
    """Whether `estimate` gives this axis and rate (the axis as a line: +89 deg with rate r is -91
    deg with rate -r)."""
    if not math.isfinite(estimate.axis_deg):
        return False
    delta = (estimate.axis_deg - axis_deg + 180.0) % 360.0 - 180.0
    rate = estimate.rate_dps
    if abs(delta) > 90.0:
        delta -= math.copysign(180.0, delta)
        rate = -rate
    if abs(delta) > AXIS_MATCH_DEG:
        return False
    if math.isnan(rate_dps) or math.isnan(rate):
        return math.isnan(rate_dps) and math.isnan(rate)
    return abs(rate - rate_dps) <= RATE_MATCH[0] * abs(rate_dps) + RATE_MATCH[1]


class _Primary:
    """Which estimator a stream of records carries, from the votes of its records."""

    def __init__(self):
        self.name: str | None = None            # None until the first guess
        self.decided = False
        self._candidate: str | None = None
        self._streak = 0

    def vote(self, record, paper, gradient) -> None:
        if not math.isfinite(record.axis_deg):
            return                               # an invalid record tells the estimators apart too rarely
        is_paper = _matches(record.axis_deg, record.rate_dps, paper)
        is_gradient = _matches(record.axis_deg, record.rate_dps, gradient)
        if is_paper == is_gradient:
            return
        vote = "paper" if is_paper else "gradient"
        if vote == self.name:
            self.decided, self._streak = True, 0
            return
        self._streak = self._streak + 1 if vote == self._candidate else 1
        self._candidate = vote
        if not self.decided or self._streak >= VOTES_TO_SWITCH:
            self.name, self.decided, self._streak = vote, True, 0

    def skips(self, name: str, seq: int) -> bool:
        """Whether estimator `name` need not be recomputed for frame `seq`: it is this stream's
        decided primary and the frame is not one that verifies it."""
        return self.decided and name == self.name and seq % VERIFY_EVERY != 0


class StationArm:
    """The station's ARM stage of one hub, a hub processor (`processors.Processor`, "station_arm").
    `feed(topic, message)` takes a serial record and returns the (topic, StationEstimates) to keep
    beside it, or None for other topics. Thread-safe (a lock: a replay publishes from its worker
    and, when seeking, from the GUI thread)."""

    INPUTS = (topics.SERIAL_CELLS, topics.SERIAL_ESTIMATE)
    name = "station_arm"
    replaces = False

    def __init__(self, config: PipelineConfig | None = None):
        config = config if config is not None else shipped_config()
        self.config = config
        self.network = VSNetwork(config.coupling, config.hsn_into_vs10)
        self.paper = RotationEstimator(config.calibration)
        self.gradient: dict[int, GradientEstimator] = {}
        self._frames: dict[int, deque[_Frame]] = {}
        self._last_seq: dict[int, int] = {}
        self._cells_primary = _Primary()
        self._fused_primary = _Primary()
        self.errors = 0                         # records that could not be recomputed (should stay 0)
        self.thin = 1                           # > 1: estimates of every thin-th frame only (a seek's history)
        self._lock = threading.Lock()

    def consumes(self, topic: str) -> bool:
        return topic in self.INPUTS

    def process(self, topic: str, message, t_rx: float) -> tuple[tuple[str, topics.StationEstimates]] | None:
        """The hub's call: `feed`'s estimates to publish back, or None."""
        derived = self.feed(topic, message)
        return None if derived is None else (derived,)

    def feed(self, topic: str, message) -> tuple[str, topics.StationEstimates] | None:
        """(topic, estimates) to keep for a CELLS or ESTIMATE record; None for other topics (and for
        the frames `thin` leaves out)."""
        with self._lock:
            if topic == topics.SERIAL_CELLS:
                estimates, topic = self._cells(message), topics.STATION_CELLS
            elif topic == topics.SERIAL_ESTIMATE:
                estimates, topic = self._fused(message), topics.STATION_ESTIMATE
            else:
                return None
        return None if estimates is None else (topic, estimates)

    # --- one camera's record ---------------------------------------------------------------------
    def _estimator(self, camera: int, seq: int) -> GradientEstimator:
        estimator = self.gradient.get(camera)
        if estimator is None:
            config = self.config
            estimator = self.gradient[camera] = GradientEstimator(config.calibration.gradient, config.fps,
                                                                  config.tau_sums)
        last = self._last_seq.get(camera)
        if last is not None:
            step = (seq - last) % icd.SEQ_MODULUS
            if step > icd.SEQ_MODULUS - RESTART_BACK or RESTART_GAP < step <= icd.SEQ_MODULUS - RESTART_BACK:
                estimator.reset()
                self._frames.pop(camera, None)
        self._last_seq[camera] = seq
        return estimator

    def _cells(self, record) -> topics.StationEstimates | None:
        camera = int(record.camera)
        estimator = self._estimator(camera, record.seq)
        sums = _sums(record.extra)
        if self.thin > 1 and record.seq % self.thin:
            if sums is not None:
                estimator.update(sums)              # the low-pass sees every frame
            return None
        primary, seq = self._cells_primary, record.seq
        if primary.name is None:
            primary.name = "gradient" if sums is not None else "paper"
        # the fused paper estimate (once there are ESTIMATE records) needs the cameras' paper
        # estimates whenever it is recomputed
        fused = self._fused_primary
        if primary.skips("paper", seq) and (fused.name is None or fused.skips("paper", seq)):
            paper = NOT_RECOMPUTED
        else:
            try:
                paper = self.paper.estimate(self.network.couple(np.asarray(record.dendrites, dtype=np.float64)))
            except (ValueError, IndexError, TypeError) as exc:   # dendrites of the wrong length: no estimate
                self.errors += 1
                paper = _invalid(f"cannot recompute: {exc}")
        if sums is None:
            gradient = NO_ESTIMATE
        elif primary.skips("gradient", seq):
            estimator.update(sums)
            gradient = NOT_RECOMPUTED
        else:
            gradient = estimator.estimate(sums)
        if paper is not NOT_RECOMPUTED and gradient is not NOT_RECOMPUTED:
            primary.vote(record, paper, gradient)
        frames = self._frames.setdefault(camera, deque(maxlen=FRAMES_KEPT))
        smoothed = estimator.smoothed
        frames.append(_Frame(record.seq, paper, None if smoothed is None else smoothed.copy(), estimator.noise_scale,
                             bool(record.flags & FLAG_GAIN_AT_LIMIT), sums is not None))
        return topics.StationEstimates(record.seq, camera, primary.name, paper, gradient, sums is not None, record)

    # --- the ARM's fused estimate -----------------------------------------------------------------------
    def _fused(self, record) -> topics.StationEstimates | None:
        if self.thin > 1 and record.seq % self.thin:
            return None
        n = min(max(int(record.n_cameras), 1), len(CAMERA_MOUNTS))
        frames = [self._frame(camera, record.seq) for camera in range(n)]
        gains = [f is not None and f.gain_at_limit for f in frames]
        primary, seq = self._fused_primary, record.seq
        if primary.name is None:
            primary.name = self._cells_primary.name or "paper"
        if primary.skips("paper", seq):
            paper = NOT_RECOMPUTED
        else:
            paper = fuse([f.paper if f is not None else None for f in frames], gains)
        if primary.skips("gradient", seq):
            gradient = NOT_RECOMPUTED
        else:
            smoothed = [f.smoothed if f is not None else None for f in frames]
            scales = [f.noise_scale for f in frames if f is not None and f.smoothed is not None]
            cal = self.config.calibration.gradient
            gradient, _ = fuse_sums(smoothed, CAMERA_MOUNTS[:n], cal, self.config.fps, max(scales, default=1.0), gains)
        sums = any(f is not None and f.sums for f in frames)
        if paper is not NOT_RECOMPUTED and gradient is not NOT_RECOMPUTED:
            primary.vote(record, paper, gradient)
        return topics.StationEstimates(record.seq, -1, primary.name, paper, gradient, sums, record)

    def _frame(self, camera: int, seq: int) -> _Frame | None:
        for frame in reversed(self._frames.get(camera, ())):
            if frame.seq == seq:
                return frame
        return None


def _sums(extra):
    """The gradient sums of a record's extra values (the ten of ICD v2's first senders, or with the
    noise sum), or None (none, another count, not finite)."""
    if len(extra) not in SUM_COUNTS:
        return None
    try:
        return extra if math.isfinite(math.fsum(extra)) else None
    except (OverflowError, TypeError, ValueError):      # inf - inf in the sum, or not numbers
        return None
