"""The embedded pipeline of one camera, stage by stage, as the FPGA and the ARM board compute it.

    frame (uint8 240x240)
      -> AutoGain           mean pixel, 1 s low-pass, gain command for the next exposure  (FPGA)
      -> Preprocessor       log LUT + first-order high-pass                                (FPGA)
      -> MotionDetector     low-pass + correlation with the left and upper neighbours      (FPGA)
      -> WideFieldIntegrator  13 dendritic cell values                                     (FPGA)
      -> VSNetwork          axon = W d, d10 = VS10 + HSN                                   (ARM)
      -> RotationEstimator  zero-crossing, slope, calibration, flags: the paper's estimate (ARM)
    log image (the LUT's output)
      -> GradientSums       blur, frame pair, derivatives, rotation templates, and the
                            noise table's entries of the pixels: 11 sums; and a third of
                            the 18 translation sums (a group a frame)                      (FPGA)
      -> GradientEstimator  noise removed, low-pass, least squares, the joint fit's check
                            for translation, flags: this project's estimate; the ARM      (ARM)
                            rewrites the noise table as the gain changes

`PipelineConfig.estimator` says which estimate fills axis_deg, rate_dps, flags and reason
("gradient" by default, "paper" for the paper's exactly). The chosen one is made every frame; the
other when StepResult.paper (or crossing_deg, slope) or StepResult.gradient is first read, with the
numbers it would have had in its frame: the paper's estimator keeps no state, and the gradient
estimator's low-passes move on every frame whatever is read (only the solve and the joint fit wait).
The FPGA stages, the gradient sums included, run every frame: the sums go out over CAN whichever
estimator the ARM runs.

`PipelineConfig(arithmetic="fixed")` runs the FPGA stages in the Q10.7 arithmetic of
`fixedpoint`; the ARM stages compute in floating point in both modes, on dendrites that are
multiples of 1/128 in fixed mode (as they arrive over CAN).
"""

from __future__ import annotations

import numpy as np

from .agc import AutoGain
from .camera import sigma_dn
from .config import PipelineConfig
from .emd import MotionDetector
from .egomotion import GradientEstimate, GradientEstimator, estimate_later
from .estimator import FLAG_GAIN_AT_LIMIT, Estimate, RotationEstimator
from .gradient import GradientSums, noise_table
from .geometry import IMAGE_SIZE
from .integration import WideFieldIntegrator
from .network import VSNetwork
from .preprocess import Preprocessor

FRAME_SHAPE = (IMAGE_SIZE, IMAGE_SIZE)
#: the ARM rewrites the noise table when the gain has moved by more than this since (relative)
NOISE_TABLE_GAIN_STEP = 0.02


class StepResult:
    """Everything the pipeline computed for one frame. Arrays are read-only; the result is frozen.

    The estimate of the estimator not chosen (PipelineConfig.estimator) is made when it is first
    read (`paper`, with crossing_deg and slope, or `gradient`), from what its frame left: the same
    numbers as if it had been made in the frame (the paper's estimator keeps no state; the gradient
    estimator's low-passes move on every frame whatever is read, `GradientEstimator.advance`)."""

    __slots__ = ("frame_index", "flow", "dendrites", "axon", "axis_deg", "rate_dps", "flags", "reason", "gain",
                 "mean_pixel", "sums", "translation", "_paper", "_gradient")

    frame_index: int
    flow: np.ndarray          # float32 (2, 240, 240): [0] rightward, [1] downward local motion
    dendrites: np.ndarray     # float64 (13,): VS1..VS10, HSN, HSE, HSS
    axon: np.ndarray          # float64 (10,): VS axon terminals after network coupling
    axis_deg: float           # calibrated axis azimuth; NaN when not valid
    rate_dps: float           # calibrated signed rate; NaN when not valid
    flags: int                # ICD CELLS flags: bit0 axis, bit1 rate valid, bit2 saturated, bit3 gain limit
    reason: str               # why the estimate is (in)valid, for people
    gain: float               # camera gain commanded for the next exposure
    mean_pixel: float         # mean pixel value of this frame inside the image circle
    sums: np.ndarray          # float64 (11,): the gradient sums (gradient.SUM_NAMES) the FPGA sends
    #: the frame's translation sums as the FPGA sends them: (group, its six sums), None on the first frame
    translation: tuple[int, np.ndarray] | None

    def __init__(self, frame_index: int, flow: np.ndarray, dendrites: np.ndarray, axon: np.ndarray, axis_deg: float,
                 rate_dps: float, flags: int, reason: str, gain: float, mean_pixel: float, sums: np.ndarray,
                 paper, gradient, translation: tuple[int, np.ndarray] | None = None):
        """paper, gradient: the estimate, or (function, argument) that makes it when it is first read."""
        for name, value in (("frame_index", frame_index), ("flow", flow), ("dendrites", dendrites), ("axon", axon),
                            ("axis_deg", axis_deg), ("rate_dps", rate_dps), ("flags", flags), ("reason", reason),
                            ("gain", gain), ("mean_pixel", mean_pixel), ("sums", sums), ("translation", translation),
                            ("_paper", paper), ("_gradient", gradient)):
            object.__setattr__(self, name, value)

    def __setattr__(self, name, value):
        raise AttributeError(f"a StepResult is frozen: cannot set {name!r}")

    def __delattr__(self, name):
        raise AttributeError(f"a StepResult is frozen: cannot delete {name!r}")

    def _made(self, slot: str):
        """The estimate in `slot`, made now if it is still (function, argument)."""
        made = getattr(self, slot)
        if isinstance(made, tuple):
            made = made[0](made[1])
            object.__setattr__(self, slot, made)
        return made

    @property
    def paper(self) -> Estimate:
        """The paper's estimate (VS zero-crossing), whichever estimator is chosen."""
        return self._made("_paper")

    @property
    def gradient(self) -> GradientEstimate:
        """This project's estimate from the gradient sums, whichever estimator is chosen."""
        return self._made("_gradient")

    @property
    def crossing_deg(self) -> float:
        """The raw zero-crossing azimuth of the paper's estimator (NaN without a crossing)."""
        return self.paper.crossing_deg

    @property
    def slope(self) -> float:
        """The profile slope at the crossing, axon units per degree (the paper's estimator)."""
        return self.paper.slope

    def __reduce__(self):
        return (StepResult, (self.frame_index, self.flow, self.dendrites, self.axon, self.axis_deg, self.rate_dps,
                             self.flags, self.reason, self.gain, self.mean_pixel, self.sums, self.paper,
                             self.gradient, self.translation))

    def __repr__(self) -> str:
        return (f"StepResult(frame_index={self.frame_index}, axis_deg={self.axis_deg!r}, rate_dps={self.rate_dps!r}, "
                f"flags={self.flags}, reason={self.reason!r}, gain={self.gain!r}, mean_pixel={self.mean_pixel!r})")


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
        self.gradient_sums = GradientSums(config.arithmetic, float(np.max(np.abs(self.preprocessor.lut))))
        self.egomotion = GradientEstimator(config.calibration.gradient, config.fps, config.tau_sums)
        self._use_gradient = config.estimator == "gradient"
        self._noise_table: np.ndarray | None = None
        self._noise_gain = 0.0
        self.frame_index = 0

    def noise_table(self, gain: float) -> np.ndarray:
        """The noise table for a frame exposed at `gain` (gradient.noise_table of the camera's
        noise, config.noise_model and noise_fraction), remade only when the gain has moved by more
        than NOISE_TABLE_GAIN_STEP (the fixed model's does not depend on the gain)."""
        config = self.config
        if self._noise_table is None or (config.noise_model != "fixed" and
                                         abs(gain - self._noise_gain) > NOISE_TABLE_GAIN_STEP * self._noise_gain):
            self._noise_table = noise_table(
                self.preprocessor.lut, lambda mu: sigma_dn(mu, gain, config.noise_model, config.noise_fraction),
                config.arithmetic == "fixed")
            self._noise_gain = gain
        return self._noise_table

    def step(self, frame: np.ndarray) -> StepResult:
        if not isinstance(frame, np.ndarray) or frame.dtype != np.uint8 or frame.shape != FRAME_SHAPE:
            what = f"{frame.dtype} {frame.shape}" if isinstance(frame, np.ndarray) else type(frame).__name__
            raise ValueError(f"frame must be a uint8 array of shape {FRAME_SHAPE}, got {what}")
        frame = np.ascontiguousarray(frame)
        noise = self.noise_table(self.agc.gain)          # the gain this frame was exposed at
        gain = self.agc.update(frame)
        flow, dendrites = self.detector.step_integrated(self.preprocessor.step(frame), self.integrator)
        sums = self.gradient_sums.step(self.preprocessor.log, self.preprocessor.level, noise)
        axon = self.network.couple(dendrites)
        axon = _read_only(axon)
        translation = self.gradient_sums.translation
        if translation is not None:
            translation = (translation[0], _read_only(translation[1]))
        # the chosen estimator's estimate now; the other's when someone reads it (StepResult)
        if self._use_gradient:
            chosen = grad = self.egomotion.estimate(sums, translation)
            paper = (self.estimator.estimate, axon)
        else:
            chosen = paper = self.estimator.estimate(axon)
            grad = (estimate_later, self.egomotion.advance(sums, translation))
        flags = chosen.flags | (FLAG_GAIN_AT_LIMIT if self.agc.at_limit else 0)
        result = StepResult(self.frame_index, _read_only(flow), _read_only(dendrites), axon,
                            chosen.axis_deg, chosen.rate_dps, flags, chosen.reason,
                            gain, self.agc.mean_pixel, _read_only(sums), paper, grad, translation)
        self.frame_index += 1
        return result
