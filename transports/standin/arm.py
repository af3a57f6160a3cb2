"""The ARM board stand-in: 13 dendritic values per frame from CAN -> VS network -> zero-crossing
-> CELLS records at the frame rate and STATUS at 1 Hz on the serial port.

It recomputes the network and the estimate from the CAN values (multiples of 1/128), as the
board does, with the same sensor_core stages the pipeline uses.

It has no thread of its own: the stand-in's frame loop calls `poll()` after the FPGA stage has put
a frame's CAN frames on the bus, and the ARM takes whatever the bus holds. A thread blocked on the
bus woke for every one of the 7 frames and took the interpreter lock from the FPGA stage each time:
that cost the simulated camera more CPU than its own pipeline.
"""

from __future__ import annotations

import time
from typing import Callable

import can
import numpy as np

from sensor_core import PipelineConfig
from sensor_core.estimator import RotationEstimator
from sensor_core.network import VSNetwork

from .. import icd
from ..codecs import CanDecoder, CellsRecord, StatusRecord, encode_cells, encode_status

STATUS_PERIOD_S = 1.0


class ArmStage:
    def __init__(self, bus: can.BusABC, write: Callable[[bytes], None], config: PipelineConfig,
                 camera_state: Callable[[], dict], noise: Callable[[bytes], bytes] = lambda b: b):
        self.bus = bus
        self.write = write
        self.network = VSNetwork(config.coupling, config.hsn_into_vs10)
        self.estimator = RotationEstimator(config.calibration)
        self.period_us = 1e6 / config.fps
        self.decoder = CanDecoder()
        self.camera_state = camera_state
        self.noise = noise
        self.records = 0
        self.status_records = 0
        self.write_errors = 0
        self.bytes_written = 0              # what the port took: a reader that has as many has every record
        self.can_frames = 0                 # CAN frames taken off the bus
        self._started = time.monotonic()
        self._next_status = self._started + STATUS_PERIOD_S
        self.last_seq = None

    def _send(self, packet: bytes) -> None:
        packet = self.noise(packet)
        try:
            self.write(packet)
        except OSError:
            self.write_errors += 1          # nobody reading the pty, or the port went away
        else:
            self.bytes_written += len(packet)

    def poll(self) -> None:
        """Takes every CAN frame waiting on the bus, writes a CELLS record for each complete set, and
        STATUS when its second is due. Called from the stand-in's frame loop."""
        now = time.monotonic()
        while (msg := self.bus.recv(0)) is not None:
            self.can_frames += 1
            for cells in self.decoder.feed(msg.arbitration_id, bytes(msg.data), now):
                self._send(encode_cells(self.cells_record(cells.seq, cells.camera, cells.dendrites)))
                self.records += 1
                self.last_seq = cells.seq
        if now >= self._next_status:
            self._next_status += STATUS_PERIOD_S
            self._send(encode_status(self.status_record(now)))
            self.status_records += 1

    def cells_record(self, seq: int, camera: int, dendrites) -> CellsRecord:
        d = np.asarray(dendrites, dtype=np.float64)
        axon = self.network.couple(d)
        est = self.estimator.estimate(axon)
        state = self.camera_state()
        flags = est.flags | (icd.FLAG_GAIN_AT_LIMIT if state.get("gain_at_limit") else 0)
        t_us = int(round(seq * self.period_us)) % icd.SEQ_MODULUS
        return CellsRecord(seq % icd.SEQ_MODULUS, t_us, camera, flags, tuple(float(v) for v in d),
                           tuple(float(v) for v in axon), est.axis_deg, est.rate_dps)

    def status_record(self, now: float) -> StatusRecord:
        state = self.camera_state()
        seq = self.last_seq or 0
        return StatusRecord(seq=seq, t_us=int(round(seq * self.period_us)) % icd.SEQ_MODULUS,
                            gain=float(state.get("gain", 1.0)), exposure_us=int(state.get("exposure_us", 2850)),
                            mean_pixel=int(round(state.get("mean_pixel", 0))), can_errors=self.decoder.counters().get("malformed", 0),
                            uptime_s=int(now - self._started))
