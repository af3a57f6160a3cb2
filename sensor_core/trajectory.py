"""Where the vehicle is and how it turns: trajectories, pose(t) with its body rates, velocity and
acceleration, in the frames of docs/conventions.md section 14 ("Flight").

Frames:
- World: NED (x north, y east, z down), metres, as MAVLink's LOCAL_POSITION_NED.
- Body: FRD (x forward, y right, z down), as a flight controller's (docs/conventions.md section 1,
  "Comparing with a gyroscope"). The attitude is the rotation matrix C from body to NED components
  (a proper rotation, det +1), the body rates (p, q, r) in rad/s are the physical angular velocity
  in body components: dC/dt = C [w]x.
- Camera 0: the project's camera frame (X forward, Y right, Z up), i.e. body (x, y, -z): its
  components are FRD_TO_CAMERA0 @ body components (a reflection, its own inverse). Camera i's frame
  is camera 0's turned by geometry.CAMERA_MOUNTS[i] (camera-i components to camera-0 components).

So a camera-i ray r goes to NED as C @ FRD_TO_CAMERA0 @ CAMERA_MOUNTS[i] @ r (`camera_to_ned`). The
panorama renderer's world is the project's left-handed (north, east, up) frame of a camera at rest
at the origin, FRD_TO_CAMERA0 @ NED (`panorama_view`): for a rotation-only trajectory that is the
orientation R of docs/conventions.md section 1 exactly (C = D R D, D = FRD_TO_CAMERA0, and
multiplying by D only flips signs), so the frames of today's gimbal are the same bit for bit.

A project rotation vector (deg/s, camera-0 components, the sign convention of section 1) is
`inertial.gyro_rotation_vector(p, q, r)` = (-p, -q, r) in deg/s; in camera i's components it is
CAMERA_MOUNTS[i].T @ that (a proper rotation turns an axial vector like any other).

Trajectories (`Trajectory`: `state(t)` and `describe()`; `trajectory_from_description` rebuilds one
from its description, `make_trajectory` builds one by its name in TRAJECTORY_NAMES):

- Gimbal trajectories (`GimbalTrajectory`: `ConstantRotation`, `AxisSteps`, `SinusoidalRate`, and
  `BodyFrameMotion` for experiments) are today's motion profiles: `at(t)` gives (axis, rate) and the
  attitude at frame n is the simulator's recursion R_{n+1} = R_n Rot(a_n, omega_n / fps), replayed
  with the same float64 operations in the same order, so it is the simulator's bit for bit (between
  frames the frame's rate is held, as the stand-in's flight controller does). The recursion is the
  definition, not a closed form, because an AxisSteps attitude depends on every step before it;
  each object keeps a small cache of recent frames and sparse checkpoints (bounded, whatever the
  run's length) so calls in time order cost one step, and an earlier time than the cache holds is
  integrated again from frame 0 (correct, only slower). The cache lives outside the dataclass
  fields and is left out of pickles: `dataclasses.asdict`, equality, hashing and pickling see the
  parameters only. Its entries are immutable and replaced whole, so threads may share an object
  without a lock (sensor_core has no threads of its own).
- Flight trajectories (`FlightTrajectory`: `Hover`, `ForwardFlight`, `ClimbFlight`, `CircleFlight`,
  `FigureEightFlight`) are analytic positions with derivatives up to the jerk, fitted into a
  `FlightVolume` with a margin. A quadrotor's attitude follows from its acceleration (differential
  flatness, `flat_attitude`): thrust along body -z, so z_b = -(a - g)/|a - g|, the nose as near the
  yaw psi as that allows; the body rates come analytically from the jerk and the yaw rate, so they
  agree with the attitude to rounding (a numerical derivative would cost six attitude evaluations
  and still trade truncation against rounding). Every speed change is a minimum-jerk blend of the
  velocity (10s^3 - 15s^4 + 6s^5), so acceleration and jerk are continuous (the accelerometer and
  the gyro see no steps), and every trajectory starts at rest, level, with zero jerk.
- `SampledTrajectory` replays samples (a CSV file or a flight log, read by
  transports/trajectory_files.py, since sensor_core does no I/O): a not-a-knot cubic spline for the
  position (C^2, and exact for cubics, so a smooth flight is reproduced to the end samples), slerp
  for the attitude with its constant rate per interval (attitude and rates agree exactly).

Positions, velocities and accelerations are numpy float64 arrays; times are seconds from the
trajectory's start. For t < 0 every trajectory gives its state at 0 (the gimbal ones at rest).
"""

from __future__ import annotations

import bisect
import math
from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, field, fields

import numpy as np

from .config import FPS
from .geometry import CAMERA_MOUNTS, CAMERA_RATE_SIGN, axis_vector, rotation_matrix
from .inertial import (AXIS_HALF_RANGE_DEG, LINE_PERIOD_DEG, frd_angular_velocity, gyro_axis_rate,
                       gyro_rotation_vector)

GRAVITY_MPS2 = 9.80665                          # standard gravity; NED: g = (0, 0, +GRAVITY_MPS2)
GRAVITY_NED = np.array([0.0, 0.0, GRAVITY_MPS2])
#: camera-0 components of a body (FRD) vector, and back: camera 0 is body (x, y, -z)
FRD_TO_CAMERA0 = np.diag([1.0, 1.0, -1.0])
@dataclass(frozen=True, slots=True)
class FlightVolume:
    """The box a world leaves free for flying: centre (NED, m) and half extents (north, east, down, m).
    Flight trajectories fit themselves into it."""

    centre_ned: tuple[float, float, float]
    half_extent_m: tuple[float, float, float]

    def __post_init__(self):
        if len(self.centre_ned) != 3 or len(self.half_extent_m) != 3:
            raise ValueError("FlightVolume takes three coordinates for its centre and its half extents")
        if any(not (h >= 0 and math.isfinite(h)) for h in self.half_extent_m):
            raise ValueError(f"FlightVolume half extents must be finite and >= 0, got {self.half_extent_m!r}")

    @property
    def centre(self) -> np.ndarray:
        return np.asarray(self.centre_ned, dtype=np.float64)

    @property
    def half_extent(self) -> np.ndarray:
        return np.asarray(self.half_extent_m, dtype=np.float64)

    def contains(self, position_ned, margin_m: float = 1e-9) -> bool:
        return bool(np.all(np.abs(np.asarray(position_ned, dtype=np.float64) - self.centre) <= self.half_extent + margin_m))


#: a volume for worlds whose scene is at infinity (position changes nothing in the image)
UNBOUNDED = FlightVolume((0.0, 0.0, -1.5), (10.0, 10.0, 1.0))


@dataclass(frozen=True, slots=True, eq=False)
class VehicleState:
    """The vehicle at time t_s: pose, its derivatives, and the equatorial rotation of camera 0.

    axis_deg / rate_dps: camera 0's (the body's) equatorial rotation as the sensor reports it
    (docs/conventions.md section 4); a rotation-only trajectory sets them to its profile's values
    exactly, others to `inertial.gyro_axis_rate` of the rotation vector (axis NaN without an
    equatorial part)."""

    t_s: float
    position_ned: np.ndarray         # (3,) m
    velocity_ned: np.ndarray         # (3,) m/s
    acceleration_ned: np.ndarray     # (3,) m/s^2
    attitude: np.ndarray             # (3, 3) body FRD -> NED
    body_rates_frd: np.ndarray       # (3,) rad/s: p, q, r
    axis_deg: float
    rate_dps: float

    # -- the attitude in other forms -------------------------------------------------------------
    def quaternion(self) -> tuple[float, float, float, float]:
        """(w, x, y, z) of the attitude (body -> NED, Hamilton, scalar first), w >= 0."""
        return matrix_to_quaternion(self.attitude)

    def euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) in rad, ZYX intrinsic, as MAVLink's ATTITUDE."""
        c = self.attitude
        roll = math.atan2(c[2, 1], c[2, 2])
        pitch = math.asin(max(-1.0, min(1.0, -c[2, 0])))
        yaw = math.atan2(c[1, 0], c[0, 0])
        return roll, pitch, yaw

    # -- what the IMU feels --------------------------------------------------------------------------
    def velocity_body(self) -> np.ndarray:
        """The velocity in body (FRD) components, m/s."""
        return self.attitude.T @ self.velocity_ned

    def specific_force_frd(self) -> np.ndarray:
        """What an accelerometer at the body origin reads, m/s^2 FRD: C^T (a - g); at rest and level
        (0, 0, -g)."""
        return self.attitude.T @ (self.acceleration_ned - GRAVITY_NED)

    # -- the cameras ---------------------------------------------------------------------------------
    def rotation_vector_dps(self, camera: int = 0) -> np.ndarray:
        """The project rotation vector (deg/s, sign convention of section 1) in camera `camera`'s components."""
        v = gyro_rotation_vector(*self.body_rates_frd)
        return v if camera == 0 else CAMERA_MOUNTS[camera].T @ v

    def camera_axis_rate(self, camera: int = 0) -> tuple[float, float]:
        """(axis_deg, rate_dps): the equatorial rotation camera `camera` sees in its own frame."""
        if math.isfinite(self.axis_deg):
            return self.axis_deg, CAMERA_RATE_SIGN[camera] * self.rate_dps
        axis, rate = gyro_axis_rate(self.rotation_vector_dps(camera))
        return float(axis), float(rate)

    def camera_to_ned(self, camera: int = 0, mount_error: np.ndarray | None = None) -> np.ndarray:
        """The rotation from camera `camera`'s components to NED; `mount_error` (3x3, camera
        components) turns the camera on its mount before that (None: the nominal mount)."""
        m = self.attitude @ FRD_TO_CAMERA0 @ CAMERA_MOUNTS[camera]
        return m if mount_error is None else m @ mount_error

    def panorama_view(self, camera: int = 0, mount_error: np.ndarray | None = None) -> np.ndarray:
        """The camera-to-world rotation of the panorama renderer (`render.FisheyeRenderer.render`),
        whose world is (north, east, up) in the project's components: FRD_TO_CAMERA0 @ camera_to_ned."""
        return FRD_TO_CAMERA0 @ self.camera_to_ned(camera, mount_error)


def equatorial_of_body_rates(w) -> tuple[float, float]:
    """(axis_deg, rate_dps) of camera 0's equatorial rotation for FRD body rates w (rad/s): what
    `inertial.gyro_axis_rate(gyro_rotation_vector(*w))` gives, for one vector with scalars (the
    numpy route costs 90 us, and every state of a flight needs it)."""
    x, y = -math.degrees(float(w[0])), -math.degrees(float(w[1]))      # the project vector (-p, -q, r)
    rate = math.hypot(x, y)
    if not rate > 0:
        return math.nan, rate if rate == rate else math.nan
    axis = math.degrees(math.atan2(y, x))
    if axis > AXIS_HALF_RANGE_DEG:
        return axis - LINE_PERIOD_DEG, -rate
    if axis <= -AXIS_HALF_RANGE_DEG:
        return axis + LINE_PERIOD_DEG, -rate
    return axis, rate


def matrix_to_quaternion(c: np.ndarray) -> tuple[float, float, float, float]:
    """(w, x, y, z) of a rotation matrix (Shepperd's method), w >= 0."""
    c = np.asarray(c, dtype=np.float64)
    trace = c[0, 0] + c[1, 1] + c[2, 2]
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        q = (0.25 * s, (c[2, 1] - c[1, 2]) / s, (c[0, 2] - c[2, 0]) / s, (c[1, 0] - c[0, 1]) / s)
    elif c[0, 0] > c[1, 1] and c[0, 0] > c[2, 2]:
        s = 2.0 * math.sqrt(1.0 + c[0, 0] - c[1, 1] - c[2, 2])
        q = ((c[2, 1] - c[1, 2]) / s, 0.25 * s, (c[0, 1] + c[1, 0]) / s, (c[0, 2] + c[2, 0]) / s)
    elif c[1, 1] > c[2, 2]:
        s = 2.0 * math.sqrt(1.0 + c[1, 1] - c[0, 0] - c[2, 2])
        q = ((c[0, 2] - c[2, 0]) / s, (c[0, 1] + c[1, 0]) / s, 0.25 * s, (c[1, 2] + c[2, 1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + c[2, 2] - c[0, 0] - c[1, 1])
        q = ((c[1, 0] - c[0, 1]) / s, (c[0, 2] + c[2, 0]) / s, (c[1, 2] + c[2, 1]) / s, 0.25 * s)
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    sign = -1.0 if w < 0 else 1.0
    return (sign * w / n, sign * x / n, sign * y / n, sign * z / n)


def quaternion_to_matrix(q) -> np.ndarray:
    """The rotation matrix of a (w, x, y, z) quaternion (normalised first)."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0:
        raise ValueError(f"a quaternion of norm 0 is no rotation: {q!r}")
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                     [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                     [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def quaternion_multiply(a, b) -> tuple[float, float, float, float]:
    """The Hamilton product a * b of two (w, x, y, z) quaternions: the rotation b, then a (as matrices,
    quaternion_to_matrix(a * b) = quaternion_to_matrix(a) @ quaternion_to_matrix(b))."""
    aw, ax, ay, az = (float(v) for v in a)
    bw, bx, by, bz = (float(v) for v in b)
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


# ================================================================================================
# The interface
# ================================================================================================

#: a time within this many frame periods of a frame instant is that frame (float times such as
#: n / fps * fps are not always integers)
FRAME_SNAP = 1e-9

_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)
_IDENTITY = np.eye(3)
_IDENTITY.setflags(write=False)


class Trajectory(ABC):
    """A vehicle's motion: `state(t)` for any t (seconds from the start; t < 0 gives the state at 0),
    cheap enough for 350 calls a second per camera and a 250 Hz IMU, and `describe()`, a JSON-able
    {"kind": ..., parameters...} that `trajectory_from_description` turns back into an equal
    trajectory (the stand-in sends trajectories to its child processes as JSON)."""

    @abstractmethod
    def state(self, t_s: float) -> VehicleState:
        """The vehicle at time t_s."""

    @abstractmethod
    def describe(self) -> dict:
        """{"kind": class name, parameters...}, JSON-able (lists, not tuples)."""


def _jsonable(value):
    """Tuples (and numpy arrays) as lists, recursively, so that a description equals its JSON round trip."""
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return value.tolist()
    return value


def _float(name: str, value, *, positive: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v) or (positive and not v > 0):
        raise ValueError(f"{name} must be a finite number{' > 0' if positive else ''}, got {value!r}")
    return v


def _is_positive(value) -> bool:
    try:
        return float(value) > 0
    except (TypeError, ValueError):
        return False


def _vector3(name: str, value) -> tuple[float, float, float]:
    try:
        values = tuple(value)
    except TypeError:
        raise ValueError(f"{name} must be three numbers, got {value!r}") from None
    if len(values) != 3:
        raise ValueError(f"{name} must be three numbers, got {value!r}")
    return tuple(_float(name, v) for v in values)


class _Parameters:
    """For frozen dataclasses whose derived data (caches, precomputed plans) live beside the fields,
    in the instance __dict__: pickles (and copies) carry the fields only and the derived data is
    made again on first use; `describe` is the class name and the fields."""

    def __getstate__(self):
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def _derived(self, key: str, make):
        value = self.__dict__.get(key)
        if value is None:
            value = make()
            self.__dict__[key] = value      # a plain store: frozen only guards __setattr__
        return value

    def _set(self, name: str, value) -> None:
        object.__setattr__(self, name, value)

    def describe(self) -> dict:
        return {"kind": type(self).__name__, **_jsonable(asdict(self))}


# ================================================================================================
# Gimbal trajectories: today's motion profiles
# ================================================================================================

#: the attitudes of this many frames before the latest are kept (a consumer a little behind another,
#: e.g. the IMU behind a camera, finds its frames without integrating again)
RECENT_FRAMES = 128
#: a checkpoint every this many frames ...
CHECKPOINT_FRAMES = 512
#: ... and this many checkpoints (about 94 s at 350 frames/s) for a consumer further behind
CHECKPOINTS = 64


class _FrameCache:
    """Attitudes R_n by frame, bounded: a ring of the last RECENT_FRAMES frames walked to, sparse
    checkpoints and the latest frame. Entries are (n, R) tuples, never changed once stored, and each
    store replaces one list item or attribute (atomic in CPython), so concurrent readers see either
    the old or the new entry, both correct."""

    __slots__ = ("recent", "checkpoints", "last")

    def __init__(self):
        self.recent: list = [None] * RECENT_FRAMES
        self.checkpoints: list = [None] * CHECKPOINTS
        self.last: tuple[int, np.ndarray] = (0, _IDENTITY)

    def start(self, n: int) -> tuple[int, np.ndarray]:
        """The cached frame k <= n nearest to n, (k, R_k) (frame 0 if nothing better)."""
        entry = self.recent[n % RECENT_FRAMES]
        if entry is not None and entry[0] == n:
            return entry
        last = self.last
        if last[0] <= n:
            return last
        best = (0, _IDENTITY)
        point = self.checkpoints[(n // CHECKPOINT_FRAMES) % CHECKPOINTS]
        if point is not None and point[0] <= n:
            best = point
        # behind the latest frame: the ring may hold one just before n (a consumer behind another,
        # or one walking forward far behind the latest, finds its previous frame first)
        for k in range(n - 1, max(best[0], n - RECENT_FRAMES), -1):
            entry = self.recent[k % RECENT_FRAMES]
            if entry is not None and entry[0] == k:
                return entry
        return best

    def store(self, k: int, r: np.ndarray, target: int) -> None:
        entry = (k, r)
        if target - k < RECENT_FRAMES:
            self.recent[k % RECENT_FRAMES] = entry
        if k % CHECKPOINT_FRAMES == 0:
            slot = (k // CHECKPOINT_FRAMES) % CHECKPOINTS
            old = self.checkpoints[slot]
            if old is None or old[0] < k:       # a walk from frame 0 does not evict newer checkpoints
                self.checkpoints[slot] = entry
        if k > self.last[0]:
            self.last = entry


class GimbalTrajectory(_Parameters, Trajectory):
    """A vehicle turning in place at the origin about an equatorial axis of camera 0 (a gimbal):
    `at(t)` gives (axis azimuth deg, signed rate deg/s) in the conventions of docs/conventions.md
    section 4; position, velocity and acceleration are 0.

    The attitude at frame n (t = n / fps) is the simulator's: R_0 = I, R_{n+1} = R_n @
    rotation_matrix(axis_vector(axis_n), radians(rate_n) / fps), (axis_n, rate_n) = at(n / fps), and
    C = FRD_TO_CAMERA0 @ R @ FRD_TO_CAMERA0, so `panorama_view(camera)` is R @ CAMERA_MOUNTS[camera]
    bit for bit. Between frames the frame's rate is held: R_n @ rotation_matrix(axis_vector(axis_n),
    radians(rate_n) (t - n / fps)). The state's body rates are frd_angular_velocity(rate_n a_n), its
    axis_deg and rate_dps exactly (axis_n, rate_n). Before t = 0: at rest, level, heading north.

    Subclasses are frozen dataclasses with a keyword-only field `fps` (default config.FPS)."""

    fps: float

    @abstractmethod
    def at(self, t_s: float) -> tuple[float, float]:
        """(axis azimuth deg, signed rate deg/s) at time t_s."""

    # -- the recursion -------------------------------------------------------------------------------
    def _step(self, axis_deg: float, rate_dps: float) -> tuple[np.ndarray, np.ndarray]:
        """The frame's rotation and its body rates, remembered for the last (axis, rate): the same
        arguments give the same bits, so a constant profile makes them once. The key keeps the signs
        of zeros, which could change the sign of a zero in the matrix."""
        key = (axis_deg, rate_dps, math.copysign(1.0, axis_deg), math.copysign(1.0, rate_dps))
        memo = self.__dict__.get("_step_memo")
        if memo is not None and memo[0] == key:
            return memo[1], memo[2]
        a = axis_vector(axis_deg)
        step = rotation_matrix(a, math.radians(rate_dps) / self.fps)
        rates = frd_angular_velocity(rate_dps * a)
        step.setflags(write=False)
        rates.setflags(write=False)
        self.__dict__["_step_memo"] = (key, step, rates)
        return step, rates

    def frame_orientation(self, n: int) -> np.ndarray:
        """R_n, the simulator's orientation of camera 0 at frame n (read-only)."""
        if n < 0:
            raise ValueError(f"frames count from 0, got {n!r}")
        cache = self._derived("_frames", _FrameCache)
        k, r = cache.start(n)
        fps = self.fps
        while k < n:
            step, _ = self._step(*self.at(k / fps))
            r = r @ step
            r.setflags(write=False)
            k += 1
            cache.store(k, r, n)
        return r

    def _frame_of(self, t_s: float) -> tuple[int, bool]:
        """(n, on_frame): the frame period holding t_s, and whether t_s is its instant (within FRAME_SNAP)."""
        x = t_s * self.fps
        n = round(x)
        if abs(x - n) <= FRAME_SNAP:
            return int(n), True
        return math.floor(x), False

    def _rotation_state(self, t_s: float) -> tuple[np.ndarray, np.ndarray, float, float, np.ndarray]:
        """(C, body rates, axis_n, rate_n, R) at t_s >= 0."""
        n, on_frame = self._frame_of(t_s)
        r = self.frame_orientation(n)
        axis, rate = self.at(n / self.fps)
        _, rates = self._step(axis, rate)
        if not on_frame:
            r = r @ rotation_matrix(axis_vector(axis), math.radians(rate) * (t_s - n / self.fps))
        return FRD_TO_CAMERA0 @ r @ FRD_TO_CAMERA0, rates, axis, rate, r

    def state(self, t_s: float) -> VehicleState:
        t = float(t_s)
        if math.isnan(t):
            raise ValueError("a trajectory's state needs a time, got NaN")
        if t < 0:
            return VehicleState(t, _ZERO3, _ZERO3, _ZERO3, np.eye(3), _ZERO3, math.nan, 0.0)
        c, rates, axis, rate, _ = self._rotation_state(t)
        return VehicleState(t, _ZERO3, _ZERO3, _ZERO3, c, rates, axis, rate)


def _check_fps(trajectory) -> None:
    trajectory._set("fps", _float(f"{type(trajectory).__name__}.fps", trajectory.fps, positive=True))


@dataclass(frozen=True)
class ConstantRotation(GimbalTrajectory):
    """A constant rotation about one axis."""

    axis_deg: float
    rate_dps: float
    fps: float = field(default=FPS, kw_only=True)

    def __post_init__(self):
        self._set("axis_deg", _float("ConstantRotation.axis_deg", self.axis_deg))
        self._set("rate_dps", _float("ConstantRotation.rate_dps", self.rate_dps))
        _check_fps(self)

    def at(self, t_s: float) -> tuple[float, float]:
        return self.axis_deg, self.rate_dps


@dataclass(frozen=True)
class AxisSteps(GimbalTrajectory):
    """Steps through a list of axes, dwell_s seconds each, at a constant rate; repeats."""

    axes_deg: tuple[float, ...]
    dwell_s: float
    rate_dps: float
    fps: float = field(default=FPS, kw_only=True)

    def __post_init__(self):
        try:
            axes = tuple(float(a) for a in self.axes_deg)
        except (TypeError, ValueError):
            raise ValueError(f"AxisSteps.axes_deg must be a list of numbers, got {self.axes_deg!r}") from None
        if not axes or not _is_positive(self.dwell_s):
            raise ValueError("AxisSteps needs at least one axis and dwell_s > 0")
        self._set("axes_deg", tuple(_float("AxisSteps.axes_deg", a) for a in axes))
        self._set("dwell_s", _float("AxisSteps.dwell_s", self.dwell_s, positive=True))
        self._set("rate_dps", _float("AxisSteps.rate_dps", self.rate_dps))
        _check_fps(self)

    def at(self, t_s: float) -> tuple[float, float]:
        k = int(t_s // self.dwell_s) % len(self.axes_deg)
        return self.axes_deg[k], self.rate_dps


@dataclass(frozen=True)
class SinusoidalRate(GimbalTrajectory):
    """Rate oscillating about a fixed axis: rate = mean + amplitude sin(2 pi t / period)."""

    axis_deg: float
    amplitude_dps: float
    period_s: float
    mean_dps: float = 0.0
    fps: float = field(default=FPS, kw_only=True)

    def __post_init__(self):
        if not _is_positive(self.period_s):
            raise ValueError("SinusoidalRate needs period_s > 0")
        self._set("axis_deg", _float("SinusoidalRate.axis_deg", self.axis_deg))
        self._set("amplitude_dps", _float("SinusoidalRate.amplitude_dps", self.amplitude_dps))
        self._set("period_s", _float("SinusoidalRate.period_s", self.period_s, positive=True))
        self._set("mean_dps", _float("SinusoidalRate.mean_dps", self.mean_dps))
        _check_fps(self)

    def at(self, t_s: float) -> tuple[float, float]:
        return self.axis_deg, self.mean_dps + self.amplitude_dps * math.sin(2 * math.pi * t_s / self.period_s)


def _skew(w) -> np.ndarray:
    """[w]x: [w]x v = w x v (right-handed components)."""
    x, y, z = w
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def _integrated_rotation(w: np.ndarray, tau: float) -> np.ndarray:
    """J(tau) = integral over [0, tau] of exp([w]x s) ds = tau I + (1 - cos(|w| tau)) / |w|^2 [w]x
    + (|w| tau - sin(|w| tau)) / |w|^3 [w]x^2, by its series where |w| tau is small (the closed form
    cancels catastrophically there) and exactly tau I for w = 0."""
    k = _skew(w)
    omega = float(np.linalg.norm(w))
    y = omega * tau
    if abs(y) < 1e-2:
        # error of the truncation < y^6 / 40320 relative: below rounding for |y| < 1e-2
        y2 = y * y
        c1 = tau * tau * (0.5 - y2 / 24.0 + y2 * y2 / 720.0)
        c2 = tau ** 3 * (1.0 / 6.0 - y2 / 120.0 + y2 * y2 / 5040.0)
    else:
        c1 = (1.0 - math.cos(y)) / (omega * omega)
        c2 = (y - math.sin(y)) / omega ** 3
    return tau * np.eye(3) + c1 * k + c2 * (k @ k)


@dataclass(frozen=True)
class BodyFrameMotion(GimbalTrajectory):
    """For experiments: `ConstantRotation(axis_deg, rate_dps)` (the same attitude, bit for bit) plus a
    constant velocity in body components, velocity_frd (m/s), the position passing pass_position_ned
    at pass_time_s.

    With the body rate w constant, C(s) = C(t) exp([w]x (s - t)), so p(t) = p_pass + integral from
    pass_time to t of C(s) v_b ds = p_pass - C(t) J(pass_time - t) v_b (`_integrated_rotation`),
    written from C(t) so that it needs no attitude but the current one. Velocity C(t) v_b,
    acceleration C(t) (w x v_b). Before t = 0: at rest (rates, velocity and acceleration 0) at the
    position of t = 0, as the other gimbal trajectories."""

    axis_deg: float
    rate_dps: float
    velocity_frd: tuple[float, float, float] = (0.0, 0.0, 0.0)
    pass_time_s: float = 0.0
    pass_position_ned: tuple[float, float, float] = (0.0, 0.0, 0.0)
    fps: float = field(default=FPS, kw_only=True)

    def __post_init__(self):
        self._set("axis_deg", _float("BodyFrameMotion.axis_deg", self.axis_deg))
        self._set("rate_dps", _float("BodyFrameMotion.rate_dps", self.rate_dps))
        self._set("velocity_frd", _vector3("BodyFrameMotion.velocity_frd", self.velocity_frd))
        self._set("pass_time_s", _float("BodyFrameMotion.pass_time_s", self.pass_time_s))
        self._set("pass_position_ned", _vector3("BodyFrameMotion.pass_position_ned", self.pass_position_ned))
        _check_fps(self)

    def at(self, t_s: float) -> tuple[float, float]:
        return self.axis_deg, self.rate_dps

    def _position(self, c: np.ndarray, w: np.ndarray, t_s: float) -> np.ndarray:
        v_b = np.asarray(self.velocity_frd)
        return np.asarray(self.pass_position_ned) - c @ (_integrated_rotation(w, self.pass_time_s - t_s) @ v_b)

    def state(self, t_s: float) -> VehicleState:
        t = float(t_s)
        if math.isnan(t):
            raise ValueError("a trajectory's state needs a time, got NaN")
        _, w = self._step(self.axis_deg, self.rate_dps)
        if t < 0:
            return VehicleState(t, self._position(np.eye(3), w, 0.0), _ZERO3, _ZERO3, np.eye(3), _ZERO3, math.nan, 0.0)
        c, rates, axis, rate, _ = self._rotation_state(t)
        v_b = np.asarray(self.velocity_frd)
        return VehicleState(t, self._position(c, w, t), c @ v_b, c @ np.cross(w, v_b), c, rates, axis, rate)


# ================================================================================================
# Flight trajectories
# ================================================================================================

#: a flight trajectory keeps this fraction of each half extent free at the volume's walls
VOLUME_MARGIN_FRACTION = 0.05
#: peak acceleration of every speed change (a minimum-jerk blend of the speed): about 6 deg of tilt
RAMP_ACCEL_MPS2 = 1.0
#: peak slope of the minimum-jerk blend 10s^3 - 15s^4 + 6s^5 (at s = 1/2): a blend to speed V
#: reaching RAMP_ACCEL_MPS2 lasts MIN_JERK_PEAK_SLOPE * V / RAMP_ACCEL_MPS2
MIN_JERK_PEAK_SLOPE = 1.875
#: a curve flight's horizontal acceleration may reach g (a 45 deg bank), no more
MAX_HORIZONTAL_ACCEL_MPS2 = GRAVITY_MPS2
FORWARD_SPEED_MPS = 1.0
FORWARD_TURN_S = 3.0             # the 180 deg turn in yaw at each end of the shuttle
CLIMB_SPEED_MPS = 0.5
CLIMB_DWELL_S = 1.0              # hovering at the top and at the bottom
CURVE_SPEED_MPS = 1.0            # circle and figure-8
HOVER_DRIFT_RMS_M = 0.15         # per axis
HOVER_DRIFT_PERIODS_S = (2.0, 10.0)
HOVER_YAW_RMS_DEG = 10.0
HOVER_YAW_PERIODS_S = (8.0, 20.0)
HOVER_SINUSOIDS = 3              # per axis (and for the yaw)
HOVER_RAMP_S = 3.0               # the drift fades in over this time
HOVER_SEED_SALT = 0x484F5652     # "HOVR": the hover's stream of random numbers, apart from others'


def _min_jerk(u: float) -> tuple[float, float, float]:
    """The minimum-jerk blend q(u) = 10u^3 - 15u^4 + 6u^5 and its first two derivatives in u
    (q' and q'' vanish at u = 0 and 1, so a speed blended by q has continuous acceleration and jerk)."""
    u2 = u * u
    return (u2 * u * (10.0 - 15.0 * u + 6.0 * u2), 30.0 * u2 * (1.0 - u) ** 2, 60.0 * u * (1.0 - u) * (1.0 - 2.0 * u))


def _min_jerk_integral(u: float) -> float:
    """The integral of q from 0 to u: 2.5u^4 - 3u^5 + u^6 (1/2 at u = 1)."""
    u2 = u * u
    return u2 * u2 * (2.5 - 3.0 * u + u2)


def _smoother_step(u: float) -> tuple[float, float, float, float]:
    """E(u) = 35u^4 - 84u^5 + 70u^6 - 20u^7 (0 to 1) and its derivatives up to the third: E', E''
    and E''' vanish at both ends, so a quantity faded in by E starts with zero velocity,
    acceleration and jerk. Held at 1 beyond u = 1."""
    if u >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    if u <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    v = 1.0 - u
    u2, u3 = u * u, u * u * u
    e = u2 * u2 * (35.0 - 84.0 * u + 70.0 * u2 - 20.0 * u3)
    e1 = 140.0 * u3 * v ** 3
    e2 = 420.0 * u2 * v * v * (1.0 - 2.0 * u)
    e3 = 840.0 * u * v * (1.0 - 5.0 * u + 5.0 * u2)
    return e, e1, e2, e3


def flat_attitude(acceleration_ned, jerk_ned, yaw_rad: float, yaw_rate_rps: float) -> tuple[np.ndarray, np.ndarray]:
    """(C, w): a quadrotor's attitude (body FRD -> NED) and body rates (rad/s, FRD) from its
    acceleration, jerk, yaw and yaw rate (differential flatness).

    The thrust is along body -z, so z_b = -(a - g)/|a - g|; the nose is the yaw direction
    x_c = (cos psi, sin psi, 0) made perpendicular to z_b: y_b = normalize(z_b x x_c), x_b = y_b x z_b,
    C = [x_b y_b z_b]. From dC/dt = C [w]x: dz_b/dt = w2 x_b - w1 y_b, so w1 = -y_b . dz_b/dt and
    w2 = x_b . dz_b/dt with dz_b/dt = -(j - (u.j) u)/|a - g| (u the unit specific force), and
    w3 = y_b . dx_b/dt = -x_b . dn/dt / |n| for n = z_b x x_c. Plain floats: numpy's small-array
    calls (np.cross alone) would cost more than the whole computation."""
    ax, ay, az = (float(v) for v in acceleration_ned)
    jx, jy, jz = (float(v) for v in jerk_ned)
    fx, fy, fz = ax, ay, az - GRAVITY_MPS2
    f = math.sqrt(fx * fx + fy * fy + fz * fz)
    if not f > 1e-9:
        raise ValueError("a vehicle in free fall (acceleration = gravity) has no attitude to follow")
    ux, uy, uz = fx / f, fy / f, fz / f
    zx, zy, zz = -ux, -uy, -uz
    cps, sps = math.cos(yaw_rad), math.sin(yaw_rad)
    nx, ny, nz = -zz * sps, zz * cps, zx * sps - zy * cps          # z_b x x_c
    m = math.sqrt(nx * nx + ny * ny + nz * nz)
    if not m > 1e-9:
        raise ValueError("the thrust is horizontal along the yaw direction: the attitude is undefined")
    yx, yy, yz = nx / m, ny / m, nz / m
    xx, xy, xz = yy * zz - yz * zy, yz * zx - yx * zz, yx * zy - yy * zx   # y_b x z_b
    uj = ux * jx + uy * jy + uz * jz
    dzx, dzy, dzz = -(jx - uj * ux) / f, -(jy - uj * uy) / f, -(jz - uj * uz) / f
    w1 = -(yx * dzx + yy * dzy + yz * dzz)
    w2 = xx * dzx + xy * dzy + xz * dzz
    dcx, dcy = -yaw_rate_rps * sps, yaw_rate_rps * cps             # dx_c/dt (its z is 0)
    # dn/dt = dz_b/dt x x_c + z_b x dx_c/dt
    dnx = -dzz * sps - zz * dcy
    dny = dzz * cps + zz * dcx
    dnz = dzx * sps - dzy * cps + zx * dcy - zy * dcx
    w3 = -(xx * dnx + xy * dny + xz * dnz) / m
    c = np.array([[xx, yx, zx], [xy, yy, zy], [xz, yz, zz]])
    return c, np.array([w1, w2, w3])


class FlightTrajectory(_Parameters, Trajectory):
    """A flown trajectory: `kinematics(t)` gives the position and its derivatives up to the jerk and
    the yaw with its rate; `state` turns them into the attitude and body rates (`flat_attitude`).
    axis_deg / rate_dps are `inertial.gyro_axis_rate` of the body rates' project rotation vector
    (NaN axis without an equatorial part). Every one starts at rest at t = 0; t < 0 is t = 0.
    Subclasses are frozen dataclasses; `volume` is where they fly, kept VOLUME_MARGIN_FRACTION of
    each half extent off its walls."""

    volume: FlightVolume

    @abstractmethod
    def kinematics(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, float, float]:
        """(position, velocity, acceleration, jerk) in NED, (3,) each, and (yaw rad, yaw rate rad/s), t_s >= 0."""

    def state(self, t_s: float) -> VehicleState:
        t = float(t_s)
        if math.isnan(t):
            raise ValueError("a trajectory's state needs a time, got NaN")
        p, v, a, j, yaw, yaw_rate = self.kinematics(max(t, 0.0))
        c, w = flat_attitude(a, j, yaw, yaw_rate)
        axis, rate = equatorial_of_body_rates(w)
        return VehicleState(t, p, v, a, c, w, float(axis), float(rate))

    def _room(self) -> np.ndarray:
        """Half extents left for flying after the margin, (3,)."""
        return self.volume.half_extent * (1.0 - VOLUME_MARGIN_FRACTION)


def _check_volume(trajectory) -> None:
    if not isinstance(trajectory.volume, FlightVolume):
        raise ValueError(f"{type(trajectory).__name__}.volume must be a FlightVolume, got {trajectory.volume!r}")


class _Sinusoids:
    """sum_k A_k sin(w_k t + phi_k) for each row of (A, w, phi) arrays (rows, k), and its first three
    derivatives: `at(t)` gives four lists of one float per row. Plain floats: a handful of sines
    costs less than numpy's calls on arrays this small."""

    def __init__(self, amplitudes: np.ndarray, omegas: np.ndarray, phases: np.ndarray):
        self.rows = [list(zip(a, w, p)) for a, w, p in zip(np.atleast_2d(amplitudes).tolist(),
                                                           np.atleast_2d(omegas).tolist(),
                                                           np.atleast_2d(phases).tolist())]

    def at(self, t: float) -> tuple[list[float], list[float], list[float], list[float]]:
        out = ([], [], [], [])
        for row in self.rows:
            y = y1 = y2 = y3 = 0.0
            for a, w, phi in row:
                x = w * t + phi
                s, c = math.sin(x), math.cos(x)
                aw = a * w
                aw2 = aw * w
                y += a * s
                y1 += aw * c
                y2 -= aw2 * s
                y3 -= aw2 * w * c
            for values, value in zip(out, (y, y1, y2, y3)):
                values.append(value)
        return out


@dataclass(frozen=True)
class Hover(FlightTrajectory):
    """Hovering at the volume's centre with a slow drift: per axis HOVER_SINUSOIDS sinusoids of
    periods in HOVER_DRIFT_PERIODS_S, RMS drift_rms_m (less where the volume is too small: the sum
    of the amplitudes never exceeds the room), and a slowly wandering yaw about north (RMS
    HOVER_YAW_RMS_DEG). Both fade in over HOVER_RAMP_S (`_smoother_step`, so the vehicle starts at
    rest at the centre, heading north, with no jerk). Seeded: the same seed, the same flight."""

    volume: FlightVolume = UNBOUNDED
    seed: int = 0
    drift_rms_m: float = HOVER_DRIFT_RMS_M

    def __post_init__(self):
        _check_volume(self)
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"Hover.seed must be an integer >= 0, got {self.seed!r}")
        self._set("seed", int(self.seed))
        self._set("drift_rms_m", _float("Hover.drift_rms_m", self.drift_rms_m))
        if self.drift_rms_m < 0:
            raise ValueError(f"Hover.drift_rms_m must be >= 0, got {self.drift_rms_m!r}")
        self._plan()

    def _plan(self) -> tuple[np.ndarray, _Sinusoids, _Sinusoids]:
        return self._derived("_hover_plan", self._make_plan)

    def _make_plan(self):
        rng = np.random.default_rng((self.seed, HOVER_SEED_SALT))
        n = HOVER_SINUSOIDS
        lo, hi = HOVER_DRIFT_PERIODS_S
        periods = rng.uniform(lo, hi, (3, n))
        raw = rng.uniform(0.5, 1.0, (3, n))
        # RMS of a sum of sinusoids of distinct frequencies: sqrt(sum A^2 / 2)
        amplitudes = raw * (self.drift_rms_m / np.sqrt((raw ** 2).sum(-1, keepdims=True) / 2.0))
        peak = amplitudes.sum(-1, keepdims=True)
        room = self._room()[:, None]
        amplitudes = np.where(peak > room, amplitudes * room / np.where(peak > 0, peak, 1.0), amplitudes)
        drift = _Sinusoids(amplitudes, 2.0 * math.pi / periods, rng.uniform(0.0, 2.0 * math.pi, (3, n)))
        lo, hi = HOVER_YAW_PERIODS_S
        yaw_periods = rng.uniform(lo, hi, n)
        yaw_raw = rng.uniform(0.5, 1.0, n)
        yaw_amp = yaw_raw * (math.radians(HOVER_YAW_RMS_DEG) / math.sqrt((yaw_raw ** 2).sum() / 2.0))
        yaw = _Sinusoids(yaw_amp, 2.0 * math.pi / yaw_periods, rng.uniform(0.0, 2.0 * math.pi, n))
        return self.volume.centre, drift, yaw

    def kinematics(self, t_s: float):
        centre, drift, yaw = self._plan()
        e, e1, e2, e3 = _smoother_step(t_s / HOVER_RAMP_S)
        e1, e2, e3 = e1 / HOVER_RAMP_S, e2 / HOVER_RAMP_S ** 2, e3 / HOVER_RAMP_S ** 3
        d, d1, d2, d3 = (np.array(values) for values in drift.at(t_s))
        p = centre + e * d
        v = e1 * d + e * d1
        a = e2 * d + 2.0 * e1 * d1 + e * d2
        j = e3 * d + 3.0 * e2 * d1 + 3.0 * e1 * d2 + e * d3
        (y,), (y1,), _, _ = yaw.at(t_s)
        return p, v, a, j, e * y, e1 * y + e * y1


class _Shuttle:
    """Back and forth along a segment of length `length`: accelerate (a minimum-jerk blend of the
    speed up to `speed`, peak RAMP_ACCEL_MPS2), cruise, decelerate to a stop at the far end, rest
    `dwell_s`, come back the same way, rest, repeat. `at(t)` gives the distance from the start and
    its derivatives up to the jerk, the leg (0 out, 1 back) and the fraction of the rest (None while
    moving)."""

    def __init__(self, name: str, length: float, speed: float, dwell_s: float):
        self.length, self.speed, self.dwell = length, speed, dwell_s
        self.t_ramp = MIN_JERK_PEAK_SLOPE * speed / RAMP_ACCEL_MPS2
        self.d_ramp = 0.5 * speed * self.t_ramp
        if 2.0 * self.d_ramp > length:
            v_max = math.sqrt(length * RAMP_ACCEL_MPS2 / MIN_JERK_PEAK_SLOPE)
            raise ValueError(f"{name} at {speed:g} m/s needs {2.0 * self.d_ramp:.2f} m to speed up and stop, the "
                             f"volume leaves {length:.2f} m: give a speed of at most {v_max:.2f} m/s or a larger volume")
        self.t_cruise = (length - 2.0 * self.d_ramp) / speed
        self.t_leg = 2.0 * self.t_ramp + self.t_cruise
        self.half = self.t_leg + dwell_s
        self.period = 2.0 * self.half

    def at(self, t: float) -> tuple[float, float, float, float, int, float | None]:
        r = t % self.period
        leg = 0 if r < self.half else 1
        tau = r - leg * self.half
        v0, tr = self.speed, self.t_ramp
        rest = None
        if tau < tr:
            u = tau / tr
            q, q1, q2 = _min_jerk(u)
            x, v, a, j = v0 * tr * _min_jerk_integral(u), v0 * q, v0 * q1 / tr, v0 * q2 / (tr * tr)
        elif tau < tr + self.t_cruise:
            x, v, a, j = self.d_ramp + v0 * (tau - tr), v0, 0.0, 0.0
        elif tau < self.t_leg:
            u = (tau - tr - self.t_cruise) / tr
            q, q1, q2 = _min_jerk(u)
            x = self.d_ramp + v0 * self.t_cruise + v0 * tr * (u - _min_jerk_integral(u))
            v, a, j = v0 * (1.0 - q), -v0 * q1 / tr, -v0 * q2 / (tr * tr)
        else:
            x, v, a, j = self.length, 0.0, 0.0, 0.0
            rest = (tau - self.t_leg) / self.dwell
        if leg == 1:
            x, v, a, j = self.length - x, -v, -a, -j
        return x, v, a, j, leg, rest


def _check_speed(trajectory) -> None:
    trajectory._set("speed_mps", _float(f"{type(trajectory).__name__}.speed_mps", trajectory.speed_mps, positive=True))


@dataclass(frozen=True)
class ForwardFlight(FlightTrajectory):
    """Shuttles along the volume's longest horizontal axis (north on a tie), at its centre line and
    depth: from one end at rest it accelerates, cruises at speed_mps, decelerates to a stop short of
    the other end, turns 180 deg in yaw on the spot (FORWARD_TURN_S, a minimum-jerk blend; right on
    the way out, back left on the way home) and flies back. The nose is along the direction of travel."""

    volume: FlightVolume = UNBOUNDED
    speed_mps: float = FORWARD_SPEED_MPS

    def __post_init__(self):
        _check_volume(self)
        _check_speed(self)
        self._plan()

    def _plan(self):
        return self._derived("_forward_plan", self._make_plan)

    def _make_plan(self):
        room = self._room()
        k = 0 if room[0] >= room[1] else 1
        direction = np.zeros(3)
        direction[k] = 1.0
        shuttle = _Shuttle("forward flight", 2.0 * room[k], self.speed_mps, FORWARD_TURN_S)
        return self.volume.centre - room[k] * direction, direction, shuttle, math.atan2(direction[1], direction[0])

    def kinematics(self, t_s: float):
        start, direction, shuttle, heading = self._plan()
        x, v, a, j, leg, rest = shuttle.at(t_s)
        yaw, yaw_rate = heading + math.pi * leg, 0.0
        if rest is not None:
            q, q1, _ = _min_jerk(rest)
            sign = 1.0 if leg == 0 else -1.0
            yaw, yaw_rate = heading + math.pi * (leg + sign * q), sign * math.pi * q1 / FORWARD_TURN_S
        return start + x * direction, v * direction, a * direction, j * direction, yaw, yaw_rate


@dataclass(frozen=True)
class ClimbFlight(FlightTrajectory):
    """Climbs from the bottom of the volume (at its horizontal centre) to the top at speed_mps,
    hovers CLIMB_DWELL_S, descends, hovers, repeats; accelerations at both ends as `ForwardFlight`'s.
    Heading north, level throughout (the acceleration is vertical)."""

    volume: FlightVolume = UNBOUNDED
    speed_mps: float = CLIMB_SPEED_MPS

    def __post_init__(self):
        _check_volume(self)
        _check_speed(self)
        self._plan()

    def _plan(self):
        return self._derived("_climb_plan", self._make_plan)

    def _make_plan(self):
        room = self._room()[2]
        if not room > 0:
            raise ValueError("a climb needs a volume with a vertical extent > 0")
        bottom = self.volume.centre + np.array([0.0, 0.0, room])
        return bottom, np.array([0.0, 0.0, -1.0]), _Shuttle("climb", 2.0 * room, self.speed_mps, CLIMB_DWELL_S)

    def kinematics(self, t_s: float):
        bottom, up, shuttle = self._plan()
        x, v, a, j, _, _ = shuttle.at(t_s)
        return bottom + x * up, v * up, a * up, j * up, 0.0, 0.0


class _SpeedRamp:
    """Distance along a path: from rest up to `speed` by a minimum-jerk blend (peak
    RAMP_ACCEL_MPS2), then constant. `at(t)` gives s and its derivatives up to the third."""

    def __init__(self, speed: float):
        self.speed = speed
        self.t_ramp = MIN_JERK_PEAK_SLOPE * speed / RAMP_ACCEL_MPS2

    def at(self, t: float) -> tuple[float, float, float, float]:
        v, tr = self.speed, self.t_ramp
        if t >= tr:
            return 0.5 * v * tr + v * (t - tr), v, 0.0, 0.0
        u = t / tr
        q, q1, q2 = _min_jerk(u)
        return v * tr * _min_jerk_integral(u), v * q, v * q1 / tr, v * q2 / (tr * tr)


class _CurveFlight(FlightTrajectory):
    """A horizontal closed curve flown at speed_mps (after the ramp from rest), the nose along the
    tangent. Subclasses give the curve by arc length: `_frame(s)` -> (P, P', P'', P''') in NED, the
    derivatives in s (P' the unit tangent, P'' the curvature vector)."""

    speed_mps: float

    @abstractmethod
    def _frame(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        ...

    @abstractmethod
    def _max_curvature(self) -> float:
        ...

    def _check_bank(self, name: str) -> None:
        lateral = self.speed_mps ** 2 * self._max_curvature()
        if lateral > MAX_HORIZONTAL_ACCEL_MPS2:
            v_max = math.sqrt(MAX_HORIZONTAL_ACCEL_MPS2 / self._max_curvature())
            raise ValueError(f"a {name} at {self.speed_mps:g} m/s in this volume would bank past 45 deg "
                             f"({lateral:.1f} m/s^2 sideways): give a speed of at most {v_max:.2f} m/s or a larger volume")

    def kinematics(self, t_s: float):
        s, s1, s2, s3 = self._ramp().at(t_s)
        p, d1, d2, d3 = self._frame(s)
        v = d1 * s1
        a = d2 * (s1 * s1) + d1 * s2
        j = d3 * (s1 ** 3) + d2 * (3.0 * s1 * s2) + d1 * s3
        yaw = math.atan2(d1[1], d1[0])
        yaw_rate = (d1[0] * d2[1] - d1[1] * d2[0]) * s1        # signed curvature times speed
        return p, v, a, j, yaw, float(yaw_rate)

    def _ramp(self) -> _SpeedRamp:
        return self._derived("_speed_ramp", lambda: _SpeedRamp(self.speed_mps))


@dataclass(frozen=True)
class CircleFlight(_CurveFlight):
    """A horizontal circle about the volume's centre, as large as its horizontal room allows, at
    speed_mps, clockwise seen from above (north, then east: a right turn); it starts at rest at the
    circle's north point heading east. Once up to speed the yaw rate is constant, speed / radius, and
    the vehicle banks by its centripetal acceleration speed^2 / radius."""

    volume: FlightVolume = UNBOUNDED
    speed_mps: float = CURVE_SPEED_MPS

    def __post_init__(self):
        _check_volume(self)
        _check_speed(self)
        if not self.radius_m > 0:
            raise ValueError("a circle needs a volume with a horizontal extent > 0 in both directions")
        self._check_bank("circle")

    @property
    def radius_m(self) -> float:
        return self._plan()[1]

    def _plan(self) -> tuple[np.ndarray, float]:
        return self._derived("_circle_plan", lambda: (self.volume.centre, float(min(self._room()[:2]))))

    def _max_curvature(self) -> float:
        return 1.0 / self.radius_m

    def _frame(self, s: float):
        centre, r = self._plan()
        th = s / r
        c, sn = math.cos(th), math.sin(th)
        return (centre + np.array([r * c, r * sn, 0.0]), np.array([-sn, c, 0.0]),
                np.array([-c / r, -sn / r, 0.0]), np.array([sn / (r * r), -c / (r * r), 0.0]))


#: Gauss-Legendre rule on each panel of the figure-8's arc-length table (exact to rounding on
#: panels this small for a smooth speed)
_GAUSS_NODES, _GAUSS_WEIGHTS = np.polynomial.legendre.leggauss(8)
FIGURE8_PANELS = 1024


class _Gerono:
    """The lemniscate of Gerono p(th) = (A_u sin th, A_w sin 2th) in the plane of two unit vectors,
    by arc length: a table of s(th) over [0, pi] (|p'| has period pi), inverted by Newton's method
    from the nearest node, so th(s) is exact to rounding and the derivatives in s (by the chain rule
    from those in th) belong to the position. Scalar work in plain floats (it runs per call)."""

    def __init__(self, a_u: float, a_w: float):
        self.a_u, self.a_w = a_u, a_w
        nodes = np.linspace(0.0, math.pi, FIGURE8_PANELS + 1)
        lo, hi = nodes[:-1], nodes[1:]
        half = 0.5 * (hi - lo)
        x = (lo + hi)[:, None] * 0.5 + half[:, None] * _GAUSS_NODES[None, :]
        panels = (self._speeds(x) * _GAUSS_WEIGHTS).sum(-1) * half
        arc = np.concatenate([[0.0], np.cumsum(panels)])
        self.nodes, self.arc = nodes.tolist(), arc.tolist()
        self.half_length = self.arc[-1]
        self._rule = list(zip(_GAUSS_NODES.tolist(), _GAUSS_WEIGHTS.tolist()))
        th = np.linspace(0.0, math.pi, 4097)
        d1u, d1w = a_u * np.cos(th), 2.0 * a_w * np.cos(2.0 * th)
        d2u, d2w = -a_u * np.sin(th), -4.0 * a_w * np.sin(2.0 * th)
        self.max_curvature = float(np.max(np.abs(d1u * d2w - d1w * d2u) / self._speeds(th) ** 3))
        self._last: tuple[int, float] | None = None     # (panel, theta) of the last call

    def _speeds(self, th: np.ndarray) -> np.ndarray:
        return np.hypot(self.a_u * np.cos(th), 2.0 * self.a_w * np.cos(2.0 * th))

    def _speed(self, th: float) -> float:
        return math.hypot(self.a_u * math.cos(th), 2.0 * self.a_w * math.cos(2.0 * th))

    def _arc_from(self, lo: float, th: float) -> float:
        """The arc length from lo to th (within a panel or so), by the Gauss-Legendre rule."""
        half = 0.5 * (th - lo)
        mid = lo + half
        return half * sum(w * self._speed(mid + half * x) for x, w in self._rule)

    def theta(self, s: float) -> float:
        k = math.floor(s / self.half_length)
        r = s - k * self.half_length
        i = min(max(bisect.bisect_right(self.arc, r) - 1, 0), FIGURE8_PANELS - 1)
        lo, s_lo = self.nodes[i], self.arc[i]
        # Newton from the last call's root when it lies in the same panel (consecutive frames and IMU
        # samples: one or two steps instead of four or five), else from the panel's start
        last = self._last
        th = last[1] if last is not None and last[0] == i else lo + (r - s_lo) / self._speed(lo)
        for _ in range(8):
            step = (s_lo + self._arc_from(lo, th) - r) / self._speed(th)
            th -= step
            if abs(step) < 1e-15:
                break
        self._last = (i, th)
        return k * math.pi + th

    def frame(self, s: float) -> tuple[tuple[float, float], ...]:
        """(p, p_s, p_ss, p_sss) in the plane's (u, w) components, each a pair."""
        th = self.theta(s)
        au, aw = self.a_u, self.a_w
        c1, s1, c2, s2 = math.cos(th), math.sin(th), math.cos(2.0 * th), math.sin(2.0 * th)
        d1 = (au * c1, 2.0 * aw * c2)
        d2 = (-au * s1, -4.0 * aw * s2)
        d3 = (-au * c1, -8.0 * aw * c2)
        # u = 1/|p'| and its derivatives in th; d/ds = u d/dth
        g11 = d1[0] * d1[0] + d1[1] * d1[1]
        g12 = d1[0] * d2[0] + d1[1] * d2[1]
        u = 1.0 / math.sqrt(g11)
        u1 = -g12 * u ** 3
        u2 = -(d2[0] * d2[0] + d2[1] * d2[1] + d1[0] * d3[0] + d1[1] * d3[1]) * u ** 3 + 3.0 * g12 * g12 * u ** 5
        a, b = u * u, 3.0 * u * u1
        c = u * u2 + u1 * u1
        return ((au * s1, aw * s2), (d1[0] * u, d1[1] * u),
                ((d2[0] * u + d1[0] * u1) * u, (d2[1] * u + d1[1] * u1) * u),
                ((d3[0] * a + d2[0] * b + d1[0] * c) * u, (d3[1] * a + d2[1] * b + d1[1] * c) * u))


@dataclass(frozen=True)
class FigureEightFlight(_CurveFlight):
    """A horizontal figure-8 (a lemniscate of Gerono) filling the volume's horizontal room, its long
    lobes along the longer horizontal axis (north on a tie), at its depth, flown at speed_mps along
    its arc length (constant speed once up to speed), the nose along the direction of travel. It
    starts at rest at the crossing, the volume's centre."""

    volume: FlightVolume = UNBOUNDED
    speed_mps: float = CURVE_SPEED_MPS

    def __post_init__(self):
        _check_volume(self)
        _check_speed(self)
        room = self._room()
        if not (room[0] > 0 and room[1] > 0):
            raise ValueError("a figure-8 needs a volume with a horizontal extent > 0 in both directions")
        self._check_bank("figure-8")

    def _plan(self):
        return self._derived("_figure8_plan", self._make_plan)

    def _make_plan(self):
        room = self._room()
        k = 0 if room[0] >= room[1] else 1         # the NED index of the long lobes' axis
        return self.volume.centre, k, _Gerono(float(room[k]), float(room[1 - k]))

    def _max_curvature(self) -> float:
        return self._plan()[2].max_curvature

    def _frame(self, s: float):
        centre, k, curve = self._plan()
        p, d1, d2, d3 = curve.frame(s)
        if k == 0:
            ned = [np.array([x, y, 0.0]) for x, y in (p, d1, d2, d3)]
        else:
            ned = [np.array([y, x, 0.0]) for x, y in (p, d1, d2, d3)]
        return centre + ned[0], ned[1], ned[2], ned[3]


# ================================================================================================
# Trajectories from samples
# ================================================================================================

def _solve_tridiagonal(sub: list, diag: list, sup: list, rhs: np.ndarray) -> np.ndarray:
    """Thomas algorithm for one tridiagonal matrix (sub[0] and sup[-1] unused) and the columns of
    rhs (n, k). Plain floats in Python loops: numpy has no banded solver, and per-row numpy calls
    would cost more than the arithmetic (scipy is not a dependency)."""
    n = len(diag)
    cp = [0.0] * n
    inv = [0.0] * n
    inv[0] = 1.0 / diag[0]
    cp[0] = sup[0] * inv[0] if n > 1 else 0.0
    for i in range(1, n):
        inv[i] = 1.0 / (diag[i] - sub[i] * cp[i - 1])
        cp[i] = sup[i] * inv[i] if i < n - 1 else 0.0
    out = np.empty_like(rhs)
    for col in range(rhs.shape[1]):
        d = rhs[:, col].tolist()
        d[0] *= inv[0]
        for i in range(1, n):
            d[i] = (d[i] - sub[i] * d[i - 1]) * inv[i]
        for i in range(n - 2, -1, -1):
            d[i] -= cp[i] * d[i + 1]
        out[:, col] = d
    return out


class CubicSpline:
    """The not-a-knot cubic spline through (x_i, y_i): C^2, and exact for a cubic (the not-a-knot
    ends impose no made-up end condition, where a natural spline would force y'' = 0 at both ends).
    Two points: the straight line; three: the parabola. y is (N,) or (N, k). `evaluate(xq)` gives
    (y, y', y'') at scalar or array xq, continuing the end pieces outside [x_0, x_N-1]."""

    def __init__(self, x, y):
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if x.ndim != 1 or x.size < 2 or y.shape[:1] != x.shape:
            raise ValueError(f"a spline needs at least 2 points and one value per point, got {x.shape} and {y.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ValueError("a spline's points must be finite")
        h = np.diff(x)
        if not np.all(h > 0):
            raise ValueError("a spline's abscissae must be strictly increasing")
        self.x = x
        self._shape = y.shape[1:]
        y2 = y.reshape(x.size, -1)
        m = self._moments(x, h, y2)
        hh = h[:, None]
        c0 = y2[:-1]
        c1 = (y2[1:] - y2[:-1]) / hh - hh * (2.0 * m[:-1] + m[1:]) / 6.0
        c2 = 0.5 * m[:-1]
        c3 = (m[1:] - m[:-1]) / (6.0 * hh)
        self.coefficients = np.stack([c0, c1, c2, c3], axis=1)    # (N-1, 4, k): y = sum c_i (x - x_lo)^i

    @staticmethod
    def _moments(x: np.ndarray, h: np.ndarray, y: np.ndarray) -> np.ndarray:
        """The second derivatives M_i at the points."""
        n = x.size
        delta = (y[1:] - y[:-1]) / h[:, None]
        if n == 2:
            return np.zeros_like(y)
        if n == 3:
            return np.repeat(2.0 * (delta[1] - delta[0])[None, :] / (x[2] - x[0]), 3, axis=0)
        hl = h.tolist()
        rhs = 6.0 * (delta[1:] - delta[:-1])                    # rows i = 1 .. n-2
        sub = hl[:-1]                                           # h_{i-1}
        diag = [2.0 * (hl[i - 1] + hl[i]) for i in range(1, n - 1)]
        sup = hl[1:]                                            # h_i
        # not-a-knot: y''' continuous at x_1 and x_{n-2}, i.e. M_0 and M_{n-1} from their neighbours
        h0, h1 = hl[0], hl[1]
        diag[0] += h0 * (h0 + h1) / h1
        sup[0] -= h0 * h0 / h1
        ha, hb = hl[-2], hl[-1]
        diag[-1] += hb * (ha + hb) / ha
        sub[-1] -= hb * hb / ha
        inner = _solve_tridiagonal(sub, diag, sup, rhs)
        first = ((h0 + h1) * inner[0] - h0 * inner[1]) / h1
        last = ((ha + hb) * inner[-1] - hb * inner[-2]) / ha
        return np.concatenate([first[None], inner, last[None]])

    def interval(self, xq):
        """The index of the piece for each xq (the end pieces outside)."""
        i = np.searchsorted(self.x, xq, side="right") - 1
        return np.clip(i, 0, self.x.size - 2)

    def evaluate(self, xq):
        xq = np.asarray(xq, dtype=np.float64)
        i = self.interval(xq)
        u = (xq - self.x[i])[..., None]
        c = self.coefficients[i]
        c0, c1, c2, c3 = c[..., 0, :], c[..., 1, :], c[..., 2, :], c[..., 3, :]
        y = c0 + u * (c1 + u * (c2 + u * c3))
        y1 = c1 + u * (2.0 * c2 + 3.0 * u * c3)
        y2 = 2.0 * c2 + 6.0 * u * c3
        shape = xq.shape + self._shape
        return y.reshape(shape), y1.reshape(shape), y2.reshape(shape)

    def __call__(self, xq):
        return self.evaluate(xq)[0]


#: what a SampledTrajectory does after its last sample (its describe() says so too)
SAMPLED_AFTER_END = "held at the last pose, at rest"


class SampledTrajectory(Trajectory):
    """A trajectory through samples: times t_s (N,), strictly increasing (shifted so the first is
    t = 0; the shift is kept as t_offset_s), positions (N, 3) NED in m, attitude quaternions (N, 4)
    (w, x, y, z), body FRD -> NED (normalised; sign flips between neighbours are undone, so each
    interval turns the short way).

    Position: the not-a-knot `CubicSpline` through the samples, velocity and acceleration its
    derivatives. Attitude: slerp between neighbours, body rates the slerp's, constant within each
    interval (dC/dt = C [w]x holds exactly; the rates step at the samples, as the samples' own
    resolution allows). After the last sample: held at the last pose, at rest (SAMPLED_AFTER_END).
    A call looks its interval up with np.searchsorted and evaluates one cubic and one rotation.

    `describe()` carries the samples themselves (lists), so it survives JSON and needs no file;
    `source` (e.g. the file's path) is only noted in it. `t_offset_s` is the first sample's time on
    an outer clock (a flight log's time since boot, say): t_offset_s + t_s[0]."""

    def __init__(self, t_s, position_ned, quaternion, *, source: str | None = None, t_offset_s: float = 0.0):
        # copies: the caller's arrays may change later, the samples behind describe() must not
        t = np.array(t_s, dtype=np.float64)
        pos = np.array(position_ned, dtype=np.float64)
        q = np.array(quaternion, dtype=np.float64)
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"a sampled trajectory needs at least 2 samples, got {t.size if t.ndim == 1 else t.shape}")
        n = t.size
        if pos.shape != (n, 3) or q.shape != (n, 4):
            raise ValueError(f"a sampled trajectory needs positions (N, 3) and quaternions (N, 4) for its {n} "
                             f"times, got {pos.shape} and {q.shape}")
        for name, values in (("times", t), ("positions", pos), ("quaternions", q)):
            if not np.all(np.isfinite(values)):
                raise ValueError(f"a sampled trajectory's {name} must be finite: sample {_first_bad(values)} is not")
        steps = np.diff(t)
        if not np.all(steps > 0):
            k = int(np.argmin(steps > 0)) + 1
            raise ValueError(f"a sampled trajectory's times must be strictly increasing: sample {k} at "
                             f"{float(t[k])!r} s follows {float(t[k - 1])!r} s")
        norms = np.linalg.norm(q, axis=1)
        if not np.all(norms > 0):
            raise ValueError(f"quaternion {int(np.argmin(norms > 0))} of a sampled trajectory is zero: no rotation")
        self.source = None if source is None else str(source)
        self.t_offset_s = float(t_offset_s) + float(t[0])
        self._t_raw = t - t[0]
        self._pos_raw, self._q_raw = pos, q
        self.t = self._t_raw
        self.spline = CubicSpline(self.t, pos)
        qn = q / norms[:, None]
        # undo sign flips: q and -q are one rotation, and slerp must turn the short way
        flips = np.where(np.einsum("ij,ij->i", qn[1:], qn[:-1]) < 0, -1.0, 1.0)
        qn = qn * np.concatenate([[1.0], np.cumprod(flips)])[:, None]
        self.quaternions = qn
        # the body-frame turn of each interval: conj(q_i) * q_{i+1} = (cos(phi/2), sin(phi/2) n)
        a, b = qn[:-1], qn[1:]
        rw = np.einsum("ij,ij->i", a, b)
        rv = (a[:, :1] * b[:, 1:] - b[:, :1] * a[:, 1:]) - np.cross(a[:, 1:], b[:, 1:])
        sin_half = np.linalg.norm(rv, axis=1)
        angle = 2.0 * np.arctan2(sin_half, rw)
        axis = np.divide(rv, sin_half[:, None], out=np.zeros_like(rv), where=sin_half[:, None] > 0)
        self._axes, self._angles = axis, angle
        self.body_rates = axis * (angle / steps)[:, None]        # (N-1, 3) rad/s, FRD
        self._steps = steps
        # the held pose: the spline's and the slerp's end, so the pose is continuous there (shared by
        # every state after the end, hence read-only)
        self._end_position = self.spline(self.t[-1])
        self._end_attitude = self._attitude(n - 2, steps[-1])
        for array in (self._end_position, self._end_attitude, self.body_rates):
            array.setflags(write=False)

    @property
    def duration_s(self) -> float:
        """The time of the last sample (the first is at 0)."""
        return float(self.t[-1])

    def _attitude(self, i: int, u: float) -> np.ndarray:
        half = 0.5 * float(self._angles[i]) * u / float(self._steps[i])
        s = math.sin(half)
        ax = self._axes[i]
        turn = (math.cos(half), s * float(ax[0]), s * float(ax[1]), s * float(ax[2]))
        return quaternion_to_matrix(quaternion_multiply(self.quaternions[i], turn))

    def state(self, t_s: float) -> VehicleState:
        t = float(t_s)
        if math.isnan(t):
            raise ValueError("a trajectory's state needs a time, got NaN")
        t = max(t, 0.0)
        if t > self.t[-1]:
            return VehicleState(float(t_s), self._end_position, _ZERO3, _ZERO3, self._end_attitude, _ZERO3, math.nan, 0.0)
        i = int(self.spline.interval(t))
        p, v, a = self.spline.evaluate(t)
        w = self.body_rates[i]
        axis, rate = equatorial_of_body_rates(w)
        return VehicleState(float(t_s), p, v, a, self._attitude(i, t - float(self.t[i])), w, float(axis), float(rate))

    def describe(self) -> dict:
        return {"kind": "SampledTrajectory", "t_s": self._t_raw.tolist(), "position_ned": self._pos_raw.tolist(),
                "quaternion": self._q_raw.tolist(), "t_offset_s": self.t_offset_s, "source": self.source,
                "after_end": SAMPLED_AFTER_END}

    def __repr__(self) -> str:
        return (f"SampledTrajectory({self.t.size} samples over {self.duration_s:g} s"
                f"{', from ' + self.source if self.source else ''})")


def _first_bad(values: np.ndarray) -> int:
    bad = ~np.isfinite(values.reshape(values.shape[0], -1)).all(axis=1)
    return int(np.argmax(bad))


# ================================================================================================
# By name, and from descriptions
# ================================================================================================

class Placed(Trajectory):
    """Another trajectory moved by a constant offset (NED, m): a gimbal turning in place at a world's
    flight-volume centre instead of at the origin (the floor of a room). Attitude, rates and
    velocity are the inner trajectory's; `at` is the inner's where it has one."""

    def __init__(self, trajectory: Trajectory, offset_ned):
        if not isinstance(trajectory, Trajectory):
            raise ValueError(f"Placed moves a trajectory, got {type(trajectory).__name__}")
        self.trajectory = trajectory
        self.offset_ned = _vector3("Placed.offset_ned", offset_ned)
        self._offset = np.asarray(self.offset_ned)
        self._offset.setflags(write=False)

    def state(self, t_s: float) -> VehicleState:
        s = self.trajectory.state(t_s)
        return VehicleState(s.t_s, s.position_ned + self._offset, s.velocity_ned, s.acceleration_ned, s.attitude,
                            s.body_rates_frd, s.axis_deg, s.rate_dps)

    def __getattr__(self, name):
        if name == "trajectory":                       # while unpickling
            raise AttributeError(name)
        return getattr(self.trajectory, name)          # at(), fps, ... of a gimbal

    def __eq__(self, other):
        return isinstance(other, Placed) and (self.trajectory, self.offset_ned) == (other.trajectory, other.offset_ned)

    def __hash__(self):
        return hash((self.trajectory, self.offset_ned))

    def describe(self) -> dict:
        return {"kind": "Placed", "trajectory": self.trajectory.describe(), "offset_ned": list(self.offset_ned)}


def placed(trajectory: Trajectory, volume: FlightVolume) -> Trajectory:
    """A gimbal trajectory at the volume's centre (others as they are: they fly in their volume)."""
    if isinstance(trajectory, GimbalTrajectory) and np.any(volume.centre != 0):
        return Placed(trajectory, volume.centre_ned)
    return trajectory


TRAJECTORY_NAMES = ("constant", "steps", "sine", "hover", "forward", "climb", "circle", "figure8")
#: the axes `make_trajectory("steps")` goes through (as `sensor-standin --profile steps`)
STEP_AXES_DEG = (-60.0, -30.0, 0.0, 30.0, 60.0)

_KINDS = {cls.__name__: cls for cls in (ConstantRotation, AxisSteps, SinusoidalRate, BodyFrameMotion, Hover,
                                        ForwardFlight, ClimbFlight, CircleFlight, FigureEightFlight)}


def make_trajectory(name: str, volume: FlightVolume = UNBOUNDED, *, speed: float | None = None, seed: int = 0,
                    axis_deg: float = 20.0, rate_dps: float = 60.0, dwell_s: float = 2.0,
                    period_s: float = 4.0) -> Trajectory:
    """The trajectory called `name` (TRAJECTORY_NAMES).

    Gimbal ones as `sensor-standin --profile`: "constant" ConstantRotation(axis_deg, rate_dps);
    "steps" AxisSteps(STEP_AXES_DEG, dwell_s, rate_dps); "sine" SinusoidalRate(axis_deg, rate_dps,
    period_s) (rate_dps is the amplitude); each turns in place at the volume's centre (`placed`). Flight ones in `volume`: "hover" (seeded by `seed`),
    "forward", "climb", "circle", "figure8" at `speed` m/s (None: each one's default). Parameters a
    trajectory does not use are ignored. ValueError, one sentence, for an unknown name or a bad
    parameter."""
    if name not in TRAJECTORY_NAMES:
        raise ValueError(f"unknown trajectory {name!r}; choose one of {', '.join(TRAJECTORY_NAMES)}")
    if name in ("forward", "climb", "circle", "figure8") and speed is not None:
        speed = _float("the speed", speed, positive=True)
    if name == "constant":
        return placed(ConstantRotation(axis_deg, rate_dps), volume)
    if name == "steps":
        return placed(AxisSteps(STEP_AXES_DEG, dwell_s, rate_dps), volume)
    if name == "sine":
        return placed(SinusoidalRate(axis_deg, rate_dps, period_s), volume)
    if name == "hover":
        return Hover(volume, seed)
    cls = {"forward": ForwardFlight, "climb": ClimbFlight, "circle": CircleFlight, "figure8": FigureEightFlight}[name]
    return cls(volume) if speed is None else cls(volume, speed)


def _tuples(value):
    return tuple(_tuples(v) for v in value) if isinstance(value, list) else value


def trajectory_from_description(description: dict) -> Trajectory:
    """The trajectory a `describe()` (or its JSON round trip) describes; ValueError, one sentence, for
    a description that names no known kind or carries parameters its kind does not take."""
    if not isinstance(description, dict) or "kind" not in description:
        raise ValueError(f"a trajectory description is a dict with a 'kind', got {description!r:.80}")
    d = dict(description)
    kind = d.pop("kind")
    if kind == "Placed":
        try:
            return Placed(trajectory_from_description(d["trajectory"]), d["offset_ned"])
        except KeyError as exc:
            raise ValueError(f"a Placed description lacks its {exc.args[0]!r}") from None
    if kind == "SampledTrajectory":
        try:
            return SampledTrajectory(d["t_s"], d["position_ned"], d["quaternion"], source=d.get("source"),
                                     t_offset_s=d.get("t_offset_s", 0.0))
        except KeyError as exc:
            raise ValueError(f"a SampledTrajectory description lacks its {exc.args[0]!r}") from None
    cls = _KINDS.get(kind)
    if cls is None:
        raise ValueError(f"unknown trajectory kind {kind!r}; choose one of {', '.join([*_KINDS, 'SampledTrajectory'])}")
    args = {k: _tuples(v) for k, v in d.items()}
    if isinstance(args.get("volume"), dict):
        vol = args["volume"]
        try:
            args["volume"] = FlightVolume(tuple(vol["centre_ned"]), tuple(vol["half_extent_m"]))
        except (KeyError, TypeError):
            raise ValueError(f"a FlightVolume description has centre_ned and half_extent_m, got {vol!r}") from None
    try:
        return cls(**args)
    except TypeError as exc:
        raise ValueError(f"a {kind} description does not fit its parameters: {exc}") from None
