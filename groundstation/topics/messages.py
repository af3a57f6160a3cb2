"""The station's own message types, what the hub keeps and the recorder writes beside the links'
(`transports.codecs` holds the sensor's wire types, `transports.mavlink_io.MavlinkMessage` the
flight controller's):

    TruthSample       /sim/truth          the simulator's truth of one frame (and the pose, /sim/tf)
    StationEstimates  /station/cells      the station's recomputation of the ARM stage (not recorded)
                      /station/estimate
    GyroSample        /station/gyro       the flight controller's gyro in the sensor's axes (not recorded)
    FusionEstimate    /fusion/estimate    the visual estimate aligned against the gyro

Plain frozen data: no Qt, no threads, no I/O. Which topic each is published under, and how it is
recorded, kept and exported, is its `groundstation.topics.TopicSpec`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from transports.sensor_time import SensorTime

_NAN3 = (math.nan,) * 3


@dataclass(frozen=True, slots=True)
class TruthSample:
    """The simulator's truth for one frame: what `/sim/truth` records. axis_deg and rate_dps are camera
    0's (the body's) equatorial rotation; the rest is the vehicle's state (docs/conventions.md
    section 14): position and velocity in NED (m, m/s), the attitude as a quaternion (w, x, y, z,
    body FRD -> NED), the body rates (p, q, r) in rad/s, and the median depth each camera saw (m, inf
    at infinity). t_us: the frame's sensor time (0 where unknown). Recordings of earlier releases
    carry only seq, axis and rate: the rest is NaN."""

    seq: int
    axis_deg: float
    rate_dps: float
    t_us: int = 0
    position_ned: tuple[float, float, float] = _NAN3
    velocity_ned: tuple[float, float, float] = _NAN3
    quaternion: tuple[float, float, float, float] = (math.nan,) * 4
    body_rates_frd: tuple[float, float, float] = _NAN3
    median_depth_m: tuple[float, ...] = ()
    sensor_time: SensorTime | None = None
    #: the truth's frame time is the sensor's META time (a u64 that the sensor's reboot resets), on a
    #: clock of its own (transports.sensor_time): its place on the session's line is the frames'
    sensor_clock: ClassVar[str] = "truth"
    t_modulus: ClassVar[int] = 2 ** 64

    @property
    def has_state(self) -> bool:
        """A truth with the vehicle's state (this release's), not only the axis and rate."""
        return all(math.isfinite(v) for v in (*self.position_ned, *self.quaternion))

    @property
    def speed_mps(self) -> float:
        return math.hypot(*self.velocity_ned)

    @property
    def v_over_d(self) -> float:
        """Camera 0's translation speed over its median depth, rad/s (0 at infinity, NaN unknown)."""
        if not self.median_depth_m:
            return math.nan
        depth = self.median_depth_m[0]
        return 0.0 if depth == math.inf else self.speed_mps / depth if depth > 0 else math.nan

    def velocity_body(self) -> tuple[float, float, float]:
        """The velocity in body (FRD) components, m/s (NaN unknown)."""
        w, x, y, z = self.quaternion
        if not all(math.isfinite(c) for c in (w, x, y, z)):
            return _NAN3
        c = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                      [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                      [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        return tuple(float(v) for v in c.T @ np.asarray(self.velocity_ned))

    def translation_text(self) -> str:
        """The translation for people: speed, its body components (forward, right, up) and camera 0's
        v/D; "" for a truth without a state (an earlier release's recording)."""
        if not all(math.isfinite(v) for v in (*self.velocity_ned, *self.quaternion)):
            return ""
        speed = self.speed_mps
        if speed < 1e-6:
            return "truth: no translation"
        forward, right, down = self.velocity_body()
        v_d = self.v_over_d
        ratio = f"  v/D {v_d:.2f} rad/s" if math.isfinite(v_d) and v_d > 0 else ""
        def signed(v: float) -> str:
            return f"{v:+.2f}".replace("-0.00", "+0.00")
        return f"truth: {speed:.2f} m/s  fwd {signed(forward)} right {signed(right)} up {signed(-down)}{ratio}"


@dataclass(frozen=True, slots=True)
class StationEstimates:
    """Both rotation estimators recomputed by the station from one serial record (`record`): a
    camera's CELLS record (`/station/cells`, `camera` its camera) or the ARM's fused ESTIMATE
    (`/station/estimate`, `camera` -1). `paper`: the VS zero-crossing estimate (an `Estimate`, or a
    `FusedEstimate` for the fused), `gradient`: the estimate of the gradient sums (a
    `GradientEstimate`, `egomotion.NO_ESTIMATE` without sums); both have axis_deg, rate_dps and
    flags. `primary`: the estimator whose estimate the record carries ("paper" or "gradient", see
    `groundstation.streams.station_arm`); `sums`: whether the record (for the fused: any camera's) had the
    ten gradient sums."""

    seq: int
    camera: int
    primary: str
    paper: object
    gradient: object
    sums: bool
    record: object

    def estimate(self, name: str):
        """The estimate of the estimator `name` ("paper" or "gradient")."""
        return self.gradient if name == "gradient" else self.paper

    @property
    def other(self) -> str:
        """The estimator the record does not carry."""
        return "paper" if self.primary == "gradient" else "gradient"


@dataclass(frozen=True, slots=True)
class GyroSample:
    """A flight controller's gyro sample in the sensor's axes (`streams.inertial`, /station/gyro)."""

    t_rx: float
    vector: tuple[float, float, float]  # project rotation vector, camera-0 axes, °/s
    axis_deg: float
    rate_dps: float


@dataclass(frozen=True, slots=True)
class FusionEstimate:
    """The visual estimate aligned against the flight controller's gyro (`streams.inertial`,
    /fusion/estimate): its equatorial rotation through the 2 x 2 alignment A learnt online
    (`sensor_core.inertial.AlignmentCalibrator`); NaN where there is no estimate."""

    seq: int
    t_us: int                           # the visual estimate's sensor time on the session's time line
    axis_deg: float                     # the visual axis through the alignment against the gyro
    rate_dps: float                     # the visual rate through it
    visual_rate_dps: float
    gain: float                         # the alignment's scale of a rate about the visual axis
    gyro_rate_on_axis_dps: float
    gyro_axis_deg: float
    delay_ms: float                     # of the visual estimate behind the gyro (nan before a measurement)
    updates: int                        # samples the alignment has learnt from
    visual_axis_deg: float = math.nan
    axis_offset_deg: float = 0.0        # the angle the alignment turns an axis by
    residual_dps: float = math.nan      # RMS of the gyro minus the aligned visual rotation over its memory
    alignment: tuple = (1.0, 0.0, 0.0, 1.0)     # A: a_xx, a_xy, a_yx, a_yy (aligned = A · visual)


