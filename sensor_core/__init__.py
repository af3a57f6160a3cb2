"""sensor_core: the sensor's embedded pipeline and its simulator, pure numpy (no I/O, threads or Qt)."""

from .calibration import Calibration
from .config import PipelineConfig
from .pipeline import Pipeline, StepResult

__all__ = ["Calibration", "Pipeline", "PipelineConfig", "StepResult"]
