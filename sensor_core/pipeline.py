"""The embedded pipeline of one camera, stage by stage, as the FPGA and the ARM board compute it.

    frame (uint8 240x240)
      -> AutoGain           mean pixel, 1 s low-pass, gain command for the next exposure  (FPGA)
      -> Preprocessor       log LUT + first-order high-pass                                (FPGA)
      -> MotionDetector     low-pass + correlation with the left and upper neighbours      (FPGA)
      -> WideFieldIntegrator  13 dendritic cell values                                     (FPGA)
      -> VSNetwork          axon = W d, d10 = VS10 + HSN                                   (ARM)
      -> RotationEstimator  zero-crossing, slope, calibration, flags                       (ARM)

`PipelineConfig(arithmetic="fixed")` runs the FPGA stages in the Q10.7 arithmetic of
`fixedpoint`; the ARM stages compute in floating point in both modes, on dendrites that are
multiples of 1/128 in fixed mode (as they arrive over CAN).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .agc import AutoGain
from .config import PipelineConfig
from .emd import MotionDetector
from .estimator import FLAG_GAIN_AT_LIMIT, RotationEstimator
from .geometry import IMAGE_SIZE
from .integration import WideFieldIntegrator
from .network import VSNetwork
from .preprocess import Preprocessor

FRAME_SHAPE = (IMAGE_SIZE, IMAGE_SIZE)


@dataclass(frozen=True, slots=True)
class StepResult:
    """Everything the pipeline computed for one frame. Arrays are read-only."""

    frame_index: int
    flow: np.ndarray          # float32 (2, 240, 240): [0] rightward, [1] downward local motion
    dendrites: np.ndarray     # float64 (13,): VS1..VS10, HSN, HSE, HSS
    axon: np.ndarray          # float64 (10,): VS axon terminals after network coupling
    crossing_deg: float       # raw zero-crossing azimuth (NaN without a crossing)
    slope: float              # profile slope at the crossing, axon units per degree
    axis_deg: float           # calibrated axis azimuth; NaN when not valid
    rate_dps: float           # calibrated signed rate; NaN when not valid
    flags: int                # ICD CELLS flags: bit0 axis, bit1 rate valid, bit2 saturated, bit3 gain limit
    reason: str               # why the estimate is (in)valid, for people
    gain: float               # camera gain commanded for the next exposure
    mean_pixel: float         # mean pixel value of this frame inside the image circle


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class Pipeline:
    """One camera's pipeline; `step(frame)` advances it by one frame and returns a StepResult."""

    def __init__(self, config: PipelineConfig | None = None):
        self.config = config = config if config is not None else PipelineConfig()
        self.agc = AutoGain(config.tau_gain, config.fps, config.gain_target, config.gain_rate,
                            config.gain_min, config.gain_max)
        self.preprocessor = Preprocessor(config.tau_hp, config.fps, config.log_scale, config.arithmetic)
        self.detector = MotionDetector(config.tau_lp, config.fps, config.arithmetic)
        self.integrator = WideFieldIntegrator(config.arithmetic)
        self.network = VSNetwork(config.coupling, config.hsn_into_vs10)
        self.estimator = RotationEstimator(config.calibration)
        self.frame_index = 0

    def step(self, frame: np.ndarray) -> StepResult:
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.shape != FRAME_SHAPE:
            what = f"{frame.dtype} {frame.shape}" if isinstance(frame, np.ndarray) else type(frame).__name__
            raise ValueError(f"frame must be a uint8 array of shape {FRAME_SHAPE}, got {what}")
        frame = np.ascontiguousarray(frame)
        gain = self.agc.update(frame)
        flow = self.detector.step(self.preprocessor.step(frame))
        dendrites = self.integrator.integrate(flow)
        axon = self.network.couple(dendrites)
        est = self.estimator.estimate(axon)
        flags = est.flags | (FLAG_GAIN_AT_LIMIT if self.agc.at_limit else 0)
        result = StepResult(self.frame_index, _read_only(flow), _read_only(dendrites), _read_only(axon),
                            est.crossing_deg, est.slope, est.axis_deg, est.rate_dps, flags, est.reason,
                            gain, self.agc.mean_pixel)
        self.frame_index += 1
        return result
