"""Two cameras, one body: each camera's estimate in the body frame, and the fused estimate.

Camera 0's frame is the body frame; camera 1 looks backward, its frame turned 180 deg about Z
(`geometry.CAMERA_MOUNTS`). A body rotation about the equatorial axis at azimuth theta with rate
omega is, in camera 1's frame, a rotation about the same line, at azimuth theta again (the axis
a = (cos theta, sin theta, 0) reads (-cos theta, -sin theta, 0) there, i.e. -a), hence with rate
-omega. So camera 1's VS profile crosses at the same azimuth with the opposite slope sign: its
body-frame estimate is (axis, -rate).

The fused axis is the weighted mean of the cameras' axes as lines (doubled angles, so that 89 deg
and -89 deg average to 90 deg, not to 0); the weight of a camera is the steepness |slope| of its
profile at the crossing, which is small where a camera sees little texture (a sky) and its
crossing is least reliable. Rates are averaged with the same weights, each camera's sign taken to
the fused axis's direction. The fused rate is valid only if no contributing camera says the rate is
beyond the velocity optimum (both see the same rotation, so one saturated profile means the other
camera's rate sits on the falling side of its bell curve too).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from .estimator import FLAG_AXIS_VALID, FLAG_GAIN_AT_LIMIT, FLAG_RATE_SATURATED, FLAG_RATE_VALID, Estimate
from .geometry import CAMERA_RATE_SIGN


@dataclass(frozen=True, slots=True)
class FusedEstimate:
    """The body-frame estimate: axis azimuth in (-90, 90] deg of body X, signed rate (right-hand
    rule about that axis), ICD flags, and `cameras`, a bit mask of the cameras whose axis was used."""

    axis_deg: float
    rate_dps: float
    flags: int
    cameras: int


def body_rate(camera: int, rate_dps: float) -> float:
    """A camera's rate estimate about its axis, as a body-frame rate about the same azimuth."""
    return CAMERA_RATE_SIGN[camera] * rate_dps


def fuse(estimates: Sequence[Estimate | None], gain_at_limit: Sequence[bool] = ()) -> FusedEstimate:
    """The fused estimate of the cameras' own estimates (index = camera; None: no record). An
    estimate is anything with `axis_deg`, `rate_dps`, `slope` and `flags`: the ARM's `Estimate`, or
    a pipeline `StepResult`."""
    lines: list[tuple[float, float]] = []           # (axis, weight)
    rates: list[tuple[float, float, float]] = []    # (axis, body rate, weight)
    cameras = flags = 0
    saturated = False
    for camera, e in enumerate(estimates):
        if e is None or not e.flags & FLAG_AXIS_VALID:
            continue
        weight = abs(e.slope) if math.isfinite(e.slope) and e.slope else 1e-30
        lines.append((e.axis_deg, weight))
        cameras |= 1 << camera
        saturated |= bool(e.flags & FLAG_RATE_SATURATED)
        if e.flags & FLAG_RATE_VALID:
            rates.append((e.axis_deg, body_rate(camera, e.rate_dps), weight))
    if any(gain_at_limit):
        flags |= FLAG_GAIN_AT_LIMIT
    if not lines:
        return FusedEstimate(math.nan, math.nan, flags, 0)
    c = sum(w * math.cos(math.radians(2 * a)) for a, w in lines)
    s = sum(w * math.sin(math.radians(2 * a)) for a, w in lines)
    axis = math.degrees(math.atan2(s, c)) / 2
    if axis <= -90.0:
        axis += 180.0
    flags |= FLAG_AXIS_VALID
    if saturated:
        return FusedEstimate(axis, math.nan, flags | FLAG_RATE_SATURATED, cameras)
    if not rates:
        return FusedEstimate(axis, math.nan, flags, cameras)
    # a camera whose axis lies across +-90 deg from the fused one names the same line with the
    # opposite direction: its rate changes sign
    total = sum(w for _, _, w in rates)
    rate = sum(w * (r if abs(_wrap180(a - axis)) <= 90.0 else -r) for a, r, w in rates) / total
    return FusedEstimate(axis, rate, flags | FLAG_RATE_VALID, cameras)


def _wrap180(deg: float) -> float:
    return (deg + 180.0) % 360.0 - 180.0
