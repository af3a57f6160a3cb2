"""The ARM board stand-in: each camera's CAN set per frame (13 dendritic values and, ICD v2, the 10
gradient sums) -> both estimators -> a CELLS record per camera and frame, the fused body-frame
ESTIMATE once every camera's set of a frame is in (ICD v2), and STATUS at 1 Hz per camera, on the
serial port.

Per camera it runs the paper's estimator (VS network and zero-crossing, `sensor_core.network`,
`sensor_core.estimator`) on the dendrites and this project's (`sensor_core.egomotion`: low-pass of
the sums, least squares) on the sums; `PipelineConfig.estimator` says which one fills CELLS' axis,
rate and flags and the ESTIMATE (fused with `egomotion.fuse_sums` for "gradient", with
`sensor_core.fusion.fuse` for "paper"). It recomputes everything from the values as they came over
CAN (cells multiples of 1/128, sums in block floating point), as the board does, with the same
sensor_core stages the pipeline uses. A frame whose sums did not come (a lost sums frame, an FPGA of
the first release) leaves the gradient low-pass where it was: its estimate is the held state's, and
its CELLS v2 record carries no sums (n_extra = 0, docs/icd.md section 7.9).

It has no thread of its own: the stand-in's frame loop calls `poll()` after the FPGA stages have
put a frame's CAN frames on their buses, and the ARM takes whatever the buses hold. A thread blocked
on the bus woke for every one of the frames and took the interpreter lock from the FPGA stage each
time: that cost the simulated camera more CPU than its own pipeline.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Callable, Sequence

import can
import numpy as np

from sensor_core import PipelineConfig
from sensor_core.egomotion import NO_ESTIMATE, GradientEstimate, GradientEstimator, fuse_sums, solve
from sensor_core.estimator import Estimate, RotationEstimator
from sensor_core.fusion import fuse
from sensor_core.geometry import CAMERA_MOUNTS
from sensor_core.network import VSNetwork

from .. import icd
from ..codecs import CanDecoder, CellsRecord, EstimateRecord, StatusRecord, encode_cells, encode_estimate, encode_status

STATUS_PERIOD_S = 1.0
PENDING_FRAMES = 8                  # frames waiting for their other camera's set before fusing without it


@dataclass(frozen=True, slots=True)
class CameraView:
    """What the ARM made of one camera's set of one frame: both estimates, and the gradient
    low-pass state they came from (a copy: None before the camera's first sums)."""

    paper: Estimate
    gradient: GradientEstimate
    smoothed: np.ndarray | None
    noise_scale: float
    translation: np.ndarray | None = None     # the low-passed translation sums, once all groups came


class ArmStage:
    """`buses`: the CAN bus of each camera (or one bus shared by all: the identifiers tell the cameras
    apart). `camera_state()` gives each camera's gain, exposure, mean pixel and gain-at-limit.
    `version`: the ICD version of the serial records (2: CELLS v2 with the sums, ESTIMATE, STATUS per
    camera; 1: CELLS v1 without the sums and one STATUS, no ESTIMATE, for receivers of the first
    release). Either carries the estimate of `config.estimator`."""

    def __init__(self, buses: Sequence[can.BusABC], write: Callable[[bytes], None], config: PipelineConfig,
                 camera_state: Callable[[], Sequence[dict]], noise: Callable[[bytes], bytes] = lambda b: b,
                 cameras: int = 1, version: int = 2):
        if version not in (1, 2):
            raise ValueError(f"the ARM writes serial ICD version 1 or 2, got {version!r}")
        self.buses = list(buses)
        self.write = write
        self.cameras = cameras
        self.version = version
        self.use_gradient = config.estimator == "gradient"
        self.network = VSNetwork(config.coupling, config.hsn_into_vs10)
        self.estimator = RotationEstimator(config.calibration)
        self.gradient_calibration = config.calibration.gradient
        self.fps = config.fps
        self._tau_sums = config.tau_sums
        self.gradient = [GradientEstimator(self.gradient_calibration, config.fps, config.tau_sums)
                         for _ in range(icd.N_CAMERAS)]
        self.period_us = 1e6 / config.fps
        self.decoders = [CanDecoder() for _ in self.buses]
        self.camera_state = camera_state
        self.noise = noise
        self.records = 0                    # CELLS records, all cameras
        self.estimates = 0
        self.status_records = 0
        self.write_errors = 0
        self.bytes_written = 0              # what the port took: a reader that has as many has every record
        self.can_frames = 0                 # CAN frames taken off the buses
        self._started = time.monotonic()
        self._next_status = self._started + STATUS_PERIOD_S
        self.last_seq = None
        self._pending: dict[int, list] = {}    # seq -> [CameraView | None] per camera, until all are in
        self.start_t_us = 0                    # the clock at seq 0 (StandInOptions.start_t_us; 0 after a reboot)
        self._batch: list[bytes] = []          # the records of the poll under way (`_write`)

    def reboot(self) -> None:
        """A restart of the ARM board with the sensor: its clock from 0, no frame waiting, the
        estimators' low-pass state and the uptime afresh."""
        self.start_t_us = 0
        self._pending.clear()
        self.last_seq = None
        self.gradient = [GradientEstimator(self.gradient_calibration, self.fps, self._tau_sums)
                         for _ in range(icd.N_CAMERAS)]
        self._started = time.monotonic()

    def _send(self, packet: bytes) -> None:
        """Queues a record for this poll's one write (`_write`)."""
        self._batch.append(self.noise(packet))

    def _write(self) -> None:
        """Writes the records of this poll at once: one write per frame instead of three (two CELLS
        and an ESTIMATE) cost the frame loop two pty writes a frame. The port takes all or none of
        it (SerialOut.write), so each record of a failed write counts as a write error."""
        batch, self._batch = self._batch, []
        if not batch:
            return
        data = batch[0] if len(batch) == 1 else b"".join(batch)
        try:
            self.write(data)
        except OSError:
            self.write_errors += len(batch)     # nobody reading the pty, or the port went away
        else:
            self.bytes_written += len(data)

    def poll(self) -> None:
        """Takes every CAN frame waiting on the buses, writes a CELLS record for each complete set, the
        ESTIMATE of each frame whose sets are all in, and STATUS when its second is due. Called from
        the stand-in's frame loop."""
        now = time.monotonic()
        for bus, decoder in zip(self.buses, self.decoders):
            while (msg := bus.recv(0)) is not None:
                self.can_frames += 1
                for cells in decoder.feed(msg.arbitration_id, bytes(msg.data), now):
                    self._cells(cells.seq, cells.camera, cells.dendrites, cells.sums, cells.translation)
        if now >= self._next_status:
            # once a second, and after a stall (the frame loop starts seconds after this stage is
            # made, or a loaded machine held it) one STATUS, not a burst that catches up the seconds
            self._next_status += STATUS_PERIOD_S
            if self._next_status <= now:
                self._next_status = now + STATUS_PERIOD_S
            for camera in range(self.cameras if self.version == 2 else 1):
                self._send(encode_status(self.status_record(now, camera), version=self.version))
                self.status_records += 1
        self._write()

    def _cells(self, seq: int, camera: int, dendrites, sums=None, translation=None) -> None:
        record, view = self.cells_record(seq, camera, dendrites, sums, translation)
        self._send(encode_cells(record, version=self.version))
        self.records += 1
        self.last_seq = seq
        if self.version == 1 or camera >= self.cameras:
            return
        views = self._pending.setdefault(seq, [None] * self.cameras)
        views[camera] = view
        if all(v is not None for v in views):
            self._estimate(seq, self._pending.pop(seq))
        # a set that never came: fuse without it once PENDING_FRAMES newer frames have come from any
        # camera (frames arrive in seq order), or when more than that many wait
        while self._pending and (len(self._pending) > PENDING_FRAMES
                                 or next(iter(self._pending)) < seq - PENDING_FRAMES):
            oldest = next(iter(self._pending))
            self._estimate(oldest, self._pending.pop(oldest))

    def _estimate(self, seq: int, views: list[CameraView | None]) -> None:
        limits = [bool(s.get("gain_at_limit")) for s in self.camera_state()[:self.cameras]]
        if self.use_gradient:
            present = [v for v in views if v is not None and v.smoothed is not None]
            noise_scale = max((v.noise_scale for v in present), default=1.0)
            fused, cameras = fuse_sums([v.smoothed if v is not None else None for v in views],
                                       CAMERA_MOUNTS[:self.cameras], self.gradient_calibration, self.fps,
                                       noise_scale, limits, [v.translation if v is not None else None for v in views])
            flags, axis, rate = fused.flags, fused.axis_deg, fused.rate_dps
        else:
            fused = fuse([v.paper if v is not None else None for v in views], limits)
            flags, cameras, axis, rate = fused.flags, fused.cameras, fused.axis_deg, fused.rate_dps
        self._send(encode_estimate(EstimateRecord(seq % icd.SEQ_MODULUS, self._t_us(seq), flags, cameras,
                                                  self.cameras, axis, rate)))
        self.estimates += 1

    def _t_us(self, seq: int) -> int:
        return (self.start_t_us + int(round(seq * self.period_us))) % icd.SEQ_MODULUS

    def _gradient(self, camera: int, sums, translation=None) -> GradientEstimate:
        """The gradient estimate of a camera's frame: its sums (and translation group) through the
        low-pass, or (no sums) the held low-pass state's."""
        stage = self.gradient[camera]
        if sums is not None:
            return stage.estimate(sums, translation)
        if stage.smoothed is None:
            return NO_ESTIMATE
        return solve(stage.smoothed, self.gradient_calibration, self.fps, stage.noise_scale)

    def cells_record(self, seq: int, camera: int, dendrites, sums=None,
                     translation=None) -> tuple[CellsRecord, CameraView]:
        d = np.asarray(dendrites, dtype=np.float64)
        axon = self.network.couple(d)
        paper = self.estimator.estimate(axon)
        gradient = self._gradient(camera, sums, translation)
        stage = self.gradient[camera]
        joint = stage.translation
        view = CameraView(paper, gradient, None if stage.smoothed is None else stage.smoothed.copy(),
                          stage.noise_scale, None if joint is None else joint.copy())
        est = gradient if self.use_gradient else paper
        states = self.camera_state()
        state = states[camera] if camera < len(states) else {}
        flags = est.flags | (icd.FLAG_GAIN_AT_LIMIT if state.get("gain_at_limit") else 0)
        extra = tuple(sums) if sums is not None and self.version == 2 else ()
        # tolist: the float64 values as Python floats, as float() of each makes them
        record = CellsRecord(seq % icd.SEQ_MODULUS, self._t_us(seq), camera, flags, tuple(d.tolist()),
                             tuple(np.asarray(axon, dtype=np.float64).tolist()), est.axis_deg, est.rate_dps, extra)
        return record, view

    def status_record(self, now: float, camera: int = 0) -> StatusRecord:
        state = self.camera_state()[camera]
        seq = self.last_seq or 0
        can_errors = sum(d.counters().get("malformed", 0) for d in self.decoders)
        return StatusRecord(seq=seq, t_us=self._t_us(seq), gain=float(state.get("gain", 1.0)),
                            exposure_us=int(state.get("exposure_us", 2850)),
                            mean_pixel=int(round(state.get("mean_pixel", 0))), can_errors=can_errors,
                            uptime_s=int(now - self._started), camera=camera)
