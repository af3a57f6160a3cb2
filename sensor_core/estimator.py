"""Rotation estimate from the VS axon profile (paper 3.2.3): zero-crossing location and slope.

The ten axon values sit at the cell centres phi_k = -92.5 + 18.5 (k - 0.5) deg. Where the profile
changes sign between cells k and k+1, linear interpolation gives the raw crossing azimuth; the
slope there, (x_{k+1} - x_k) / 18.5 per degree, gives the direction (positive: the camera turns
right-handed about the axis) and, through the bell-shaped slope-rate curve, the rate. The
calibration maps both to deg/s and degrees.

Validity (flags as in the ICD CELLS record, plus a reason for people):
- too little motion: RMS of the axon profile below the calibration's motion floor;
- no crossing, or several crossings: no single sign change, so no axis;
- rate saturated: the profile's shape (|slope| / RMS, which cancels the contrast) says the distal
  cells are past their velocity optimum, where the bell curve cannot tell a fast rotation from a
  slower one; the axis stays valid, the rate is NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .calibration import Calibration
from .geometry import VS_CENTRES_DEG, VS_SPACING_DEG

FLAG_AXIS_VALID = 0x01
FLAG_RATE_VALID = 0x02
FLAG_RATE_SATURATED = 0x04
FLAG_GAIN_AT_LIMIT = 0x08
#: the gradient estimator's reading is withheld because translation moves the image as much as the
#: rotation's stated accuracy (egomotion.translation_check); axis and rate are then not valid
FLAG_TRANSLATION = 0x10

REASON_OK = "ok"
REASON_LITTLE_MOTION = "too little motion"
REASON_NO_CROSSING = "no crossing"
REASON_SEVERAL_CROSSINGS = "several crossings"
REASON_RATE_SATURATED = "rate beyond the velocity optimum"

_CENTRES = VS_CENTRES_DEG.tolist()


@dataclass(frozen=True, slots=True)
class Crossing:
    """The raw zero-crossing of a profile: azimuth (deg), slope (units/deg), number of sign changes."""

    azimuth_deg: float
    slope: float
    count: int


def zero_crossing(profile) -> Crossing:
    """Find the sign changes of the 10-value profile; report the steepest one and how many there are.

    Zero counts as positive, so a profile touching zero at a cell crosses once there. With no sign
    change the azimuth and slope are NaN.
    """
    x = profile if isinstance(profile, list) else [float(v) for v in profile]
    best_k, best_step, count = -1, 0.0, 0
    for k in range(len(x) - 1):
        a, b = x[k], x[k + 1]
        if (a >= 0.0) != (b >= 0.0):
            count += 1
            if abs(b - a) > abs(best_step):
                best_k, best_step = k, b - a
    if best_k < 0:
        return Crossing(math.nan, math.nan, 0)
    a = x[best_k]
    return Crossing(_CENTRES[best_k] - VS_SPACING_DEG * a / best_step, best_step / VS_SPACING_DEG, count)


@dataclass(frozen=True, slots=True)
class Estimate:
    crossing_deg: float
    slope: float
    axis_deg: float
    rate_dps: float
    flags: int
    reason: str
    motion: float


class RotationEstimator:
    """Zero-crossing, calibration and validity flags for one axon profile."""

    def __init__(self, calibration: Calibration):
        self.calibration = calibration

    def estimate(self, axon: np.ndarray) -> Estimate:
        values = axon.tolist()
        motion = math.sqrt(math.fsum(v * v for v in values) / len(values))
        c = zero_crossing(values)
        if motion < self.calibration.min_motion:
            return Estimate(c.azimuth_deg, c.slope, math.nan, math.nan, 0, REASON_LITTLE_MOTION, motion)
        if c.count == 0:
            return Estimate(c.azimuth_deg, c.slope, math.nan, math.nan, 0, REASON_NO_CROSSING, motion)
        if c.count > 1:
            return Estimate(c.azimuth_deg, c.slope, math.nan, math.nan, 0, REASON_SEVERAL_CROSSINGS, motion)
        axis = self.calibration.axis(c.azimuth_deg)
        rate, saturated = self.calibration.rate(c.slope, axis, abs(c.slope) / motion if motion > 0 else 0.0)
        if saturated:
            return Estimate(c.azimuth_deg, c.slope, axis, math.nan, FLAG_AXIS_VALID | FLAG_RATE_SATURATED,
                            REASON_RATE_SATURATED, motion)
        return Estimate(c.azimuth_deg, c.slope, axis, rate, FLAG_AXIS_VALID | FLAG_RATE_VALID, REASON_OK, motion)
