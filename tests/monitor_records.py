"""Records of the real pipeline for the monitor's tests (the window's in `test_monitor.py`, the
model's in `test_monitor_model.py`): 150 frames on two cameras of scene A, the body turning at
60 deg/s about the axis at +30 deg, and the serial records the ARM sends for them."""

from __future__ import annotations

import dataclasses
import math
from functools import lru_cache

import numpy as np

from transports.codecs import CellsRecord

AXIS, RATE = 30.0, 60.0                 # the rotation of the body: about the axis at +30 deg, 60 deg/s
FRAMES = 150


@lru_cache(maxsize=1)
def pipeline_run():
    """Each frame's StepResult of each camera, and the rig (its pipelines' state), made once per
    test process (seconds on a loaded machine)."""
    from sensor_core.simulator import ConstantRotation, SimulatedRig
    rig = SimulatedRig("A", ConstantRotation(AXIS, RATE), cameras=2)
    return rig, [rig.step()[0] for _ in range(FRAMES)]


def cells_record(k: int, camera: int, result, carries: str = "gradient", sums: bool = True) -> CellsRecord:
    """The CELLS record the ARM sends for a pipeline step: the estimate of `carries`, the ten sums."""
    e = result.gradient if carries == "gradient" else result.paper
    return CellsRecord(k, round(k * 1e6 / 350), camera, e.flags, tuple(float(v) for v in result.dendrites),
                       tuple(float(v) for v in result.axon), e.axis_deg, e.rate_dps,
                       tuple(float(v) for v in result.sums) if sums else ())


def paper_of(record):
    """The paper's estimate of a record, as the ARM computes it: network, then zero-crossing."""
    from sensor_core import PipelineConfig
    from sensor_core.estimator import RotationEstimator
    from sensor_core.network import VSNetwork
    config = PipelineConfig()
    axon = VSNetwork(config.coupling, config.hsn_into_vs10).couple(np.asarray(record.dendrites, dtype=np.float64))
    return RotationEstimator(config.calibration).estimate(axon)


def reading(axis: float, rate: float) -> str:
    """An axis and a rate as the dial writes them."""
    return f"{axis:+.1f}° / {rate:+.1f} °/s"


def no_v_over_d(estimate):
    """The pipeline's gradient estimate as the station recomputes it from serial records: the
    translation sums do not travel on serial, so without v/D."""
    return dataclasses.replace(estimate, translation=(math.nan,) * 3)
