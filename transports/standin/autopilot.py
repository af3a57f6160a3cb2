"""A simulated flight controller: the simulator's body rotation as a MAVLink 2 autopilot would
report it, for comparing the sensor with a gyroscope.

`SimulatedAutopilot` speaks MAVLink 2 (common dialect) through any pymavlink connection string
(``udpout:127.0.0.1:14550``, ``udpin:0.0.0.0:14550``, a serial port, ...) as system 1, component 1:

    HEARTBEAT      1 Hz     quadrotor, generic autopilot, active
    HIGHRES_IMU  250 Hz     gyro = true rate + bias + noise (rad/s, FRD); acc = specific force + noise;
                            magnetometer, pressure and temperature constant
    ATTITUDE      50 Hz     roll, pitch, yaw of the true attitude (body FRD -> NED), the true rates
    LOCAL_POSITION_NED 50 Hz  the true position and velocity (NED)
    SCALED_IMU      off     the same IMU in integer units (mG, mrad/s, mgauss)

and answers COMMAND_LONG (MAV_CMD_SET_MESSAGE_INTERVAL for the five messages above; any other
command gets MAV_RESULT_UNSUPPORTED) and TIMESYNC requests.

**The true motion** is the simulator's trajectory (`sensor_core.trajectory`): the same object the
cameras fly, so the gyro, the attitude and the position are the cameras' truth. Body rates are its
(p, q, r) in FRD; the attitude its rotation body -> NED (for the gimbal trajectories, at every frame
instant camera 0's orientation in NED / FRD components, diag(1, 1, -1) R diag(1, 1, -1), the rate
held over each frame period as the simulator holds it). Time t is seconds since the time origin,
the frame loop's t = 0; before the origin is known (or for t < 0) the vehicle rests where the
trajectory starts, level or as its first pose is.

**The accelerometer** reads the specific force at the IMU, gravity included:
C^T (a - g) in FRD (`VehicleState.specific_force_frd`), so a vehicle at rest and level reads
(0, 0, -g) and a banked turn reads the thrust direction; the IMU sits at the body's origin (no
lever arm).

**LOCAL_POSITION_NED** carries the trajectory's position and velocity (NED, m and m/s) in the
local frame whose origin is the world's.

**The gyro's errors** are a consumer-grade MEMS gyro's (the constants below): white rate noise, a
constant turn-on bias per axis drawn once, and a bias random walk. A message carries the IMU's
mean over its interval, so the white noise per message has σ = density · √(rate / 2).

Clock: `time.perf_counter`, the frame loop's monotonic clock (`runner.StandIn.run_frames`), so a
time origin taken from the frame loop needs no conversion. Boot is `start()`.
"""

from __future__ import annotations

import math
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink2

from sensor_core.inertial import frd_angular_velocity
from sensor_core.trajectory import GRAVITY_MPS2, Trajectory, VehicleState

from .. import mavlink_io
from ..threads import NamedThread
from ..mavlink_io import is_datagram, read_messages, reset_parser

SYSTEM_ID = 1
COMPONENT_ID = 1

# -- the gyro's error model: a consumer-grade MEMS IMU of the MPU-6000 / MPU-6050 class --------------
# MPU-6000/6050 product specification rev. 3.4, table 6.1: rate noise spectral density 0.005 °/s/√Hz
# (the newer ICM-42688-P: 0.0028 °/s/√Hz); accelerometer noise 400 µg/√Hz (ICM-42688-P: 70 µg/√Hz).
GYRO_NOISE_DENSITY_DPS_RTHZ = 0.005
# The datasheet's initial zero-rate output is ±20 °/s (ICM-42688-P: ±0.5 °/s); a flight controller
# calibrates it at rest at boot, leaving a residual of up to ±0.2 °/s per axis (drawn once, uniform).
GYRO_TURN_ON_BIAS_DPS = 0.2
# Bias random walk: not a datasheet figure; typical of this class in Allan-variance measurements.
GYRO_BIAS_WALK_DPS_RTS = 0.002
ACCEL_NOISE_DENSITY_UG_RTHZ = 400.0

MAG_FRD_GAUSS = (0.21, 0.0, 0.43)               # mid-latitude Earth field, level, heading north
ABS_PRESSURE_HPA = 1013.25                      # standard atmosphere at sea level
PRESSURE_ALT_M = 0.0
IMU_TEMPERATURE_C = 40.0                        # an IMU die on a powered board: warmer than the room
SEED_SALT = 0x4D41564C                          # "MAVL": the autopilot's noise stream, apart from the cameras'

# -- messages and their rates ------------------------------------------------------------------------
HEARTBEAT_INTERVAL_S = 1.0
HIGHRES_IMU_INTERVAL_S = 1.0 / 250.0
ATTITUDE_INTERVAL_S = 1.0 / 50.0
LOCAL_POSITION_INTERVAL_S = 1.0 / 50.0
MIN_INTERVAL_US = 1000.0                        # SET_MESSAGE_INTERVAL faster than 1 kHz is denied
HEARTBEAT_BASE_MODE = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED
HEARTBEAT_CUSTOM_MODE = 0
HIGHRES_IMU_FIELDS = (mavlink2.HIGHRES_IMU_UPDATED_XACC | mavlink2.HIGHRES_IMU_UPDATED_YACC
                      | mavlink2.HIGHRES_IMU_UPDATED_ZACC | mavlink2.HIGHRES_IMU_UPDATED_XGYRO
                      | mavlink2.HIGHRES_IMU_UPDATED_YGYRO | mavlink2.HIGHRES_IMU_UPDATED_ZGYRO
                      | mavlink2.HIGHRES_IMU_UPDATED_XMAG | mavlink2.HIGHRES_IMU_UPDATED_YMAG
                      | mavlink2.HIGHRES_IMU_UPDATED_ZMAG | mavlink2.HIGHRES_IMU_UPDATED_ABS_PRESSURE
                      | mavlink2.HIGHRES_IMU_UPDATED_PRESSURE_ALT | mavlink2.HIGHRES_IMU_UPDATED_TEMPERATURE)
INT16_MAX = 32767

# -- pacing ------------------------------------------------------------------------------------------
MAX_BACKLOG_S = 0.1             # a stream that fell further behind skips samples instead of bursting them
MAX_WAIT_S = 0.05               # longest wait for input between sends (how quickly stop() is obeyed)
MAX_RECEIVED_PER_TICK = 200     # messages taken off the link between two rounds of sends


def frd_rates(axis_deg: float, rate_dps: float) -> tuple[float, float, float]:
    """The gyro's (p, q, r) in rad/s, FRD body axes, for the project's rotation (axis azimuth
    axis_deg, signed rate rate_dps): p = −ω cos θ, q = −ω sin θ, r = 0 (`sensor_core.inertial`,
    docs/conventions.md sections 1 and 4)."""
    theta = math.radians(axis_deg)
    p, q, r = frd_angular_velocity((rate_dps * math.cos(theta), rate_dps * math.sin(theta), 0.0))
    return float(p), float(q), float(r)


class TrueMotion:
    """The vehicle's true motion for the flight controller: the trajectory's state at motion time t,
    and at rest where it starts for a time before the origin (None or t < 0)."""

    def __init__(self, trajectory: Trajectory):
        self.trajectory = trajectory
        start = trajectory.state(0.0)
        zero = np.zeros(3)
        self._rest = VehicleState(0.0, start.position_ned, zero, zero, start.attitude, zero, start.axis_deg, 0.0)

    def state(self, t_s: float | None) -> VehicleState:
        if t_s is None or t_s < 0:
            return self._rest
        return self.trajectory.state(t_s)

    def rates(self, t_s: float | None) -> tuple[float, float, float]:
        """True (p, q, r), rad/s, at motion time t_s (None or negative: at rest)."""
        p, q, r = self.state(t_s).body_rates_frd
        return float(p), float(q), float(r)


class ImuModel:
    """The IMU's errors. The bias walks with time (`GYRO_BIAS_WALK_DPS_RTS`); each reading adds white
    noise for a reading rate of rate_hz (the mean over its interval: σ = density · √(rate_hz / 2))."""

    def __init__(self, rng: np.random.Generator):
        self.rng = rng
        self.bias = np.radians(rng.uniform(-GYRO_TURN_ON_BIAS_DPS, GYRO_TURN_ON_BIAS_DPS, 3))
        self._bias_t: float | None = None

    def gyro(self, true_rates: tuple[float, float, float], t_s: float, rate_hz: float) -> np.ndarray:
        """A gyro reading (rad/s, FRD) at clock time t_s."""
        if self._bias_t is not None and t_s > self._bias_t:
            step = math.radians(GYRO_BIAS_WALK_DPS_RTS) * math.sqrt(t_s - self._bias_t)
            self.bias = self.bias + self.rng.normal(0.0, step, 3)
        self._bias_t = t_s if self._bias_t is None else max(self._bias_t, t_s)
        sigma = math.radians(GYRO_NOISE_DENSITY_DPS_RTHZ) * math.sqrt(rate_hz / 2.0)
        return np.asarray(true_rates) + self.bias + self.rng.normal(0.0, sigma, 3)

    def accel(self, specific_force_frd: np.ndarray, rate_hz: float) -> np.ndarray:
        """An accelerometer reading (m/s², FRD): the true specific force plus white noise."""
        sigma = ACCEL_NOISE_DENSITY_UG_RTHZ * 1e-6 * GRAVITY_MPS2 * math.sqrt(rate_hz / 2.0)
        return np.asarray(specific_force_frd, dtype=np.float64) + self.rng.normal(0.0, sigma, 3)


@dataclass
class _Stream:
    """One periodic message: its interval (None: off) and its next due time."""
    name: str
    default_interval_s: float | None
    interval_s: float | None = None
    next_due: float = 0.0
    skipped: int = 0

    @property
    def rate_hz(self) -> float:
        return 1.0 / self.interval_s if self.interval_s else 0.0


def open_connection(connection: str) -> mavutil.mavfile:
    """Opens a pymavlink connection as system 1, component 1, speaking MAVLink 2 from the first byte;
    ValueError, one sentence, when it cannot be opened."""
    return mavlink_io.open_connection(connection, SYSTEM_ID, COMPONENT_ID)


class SimulatedAutopilot:
    """A flight controller on its own thread, sending the true motion through a MAVLink 2 link.

    `time_origin` is the clock time (`time.perf_counter`) of the motion profile's t = 0, or a callable
    that returns it once known (None before: the vehicle is at rest), or None for the autopilot's own
    boot. `motion_clock`, if given, replaces it: clock time -> the trajectory's time (None: not yet),
    the cameras' own time (the stand-in's frame loop), so that a simulation slower than real time
    flies the gyro, the attitude and the position with its frames, not ahead of them. Counters: `sent` (per message type), `commands_received`, `commands_ignored` (addressed to
    another system), `timesyncs_answered`, `send_errors`, `bad_input` (undecodable bytes: BAD_DATA
    messages and parser exceptions), `skipped` (samples dropped after a stall, per message type) and
    `no_peer` (messages not sent on a udpin link that has not heard from anybody yet: pymavlink
    would drop them silently)."""

    def __init__(self, connection: str, motion: Trajectory, seed: int = 0,
                 time_origin: float | Callable[[], float | None] | None = None,
                 motion_clock: Callable[[float], float | None] | None = None):
        self.connection = connection
        self.conn = open_connection(connection)
        self._datagrams = is_datagram(self.conn)
        self.truth = TrueMotion(motion)
        self.imu = ImuModel(np.random.default_rng((seed, SEED_SALT)))
        self._time_origin = time_origin
        self._origin: float | None = time_origin if isinstance(time_origin, (int, float)) else None
        self._motion_clock = motion_clock
        self.streams = {mavlink2.MAVLINK_MSG_ID_HEARTBEAT: _Stream("HEARTBEAT", HEARTBEAT_INTERVAL_S),
                        mavlink2.MAVLINK_MSG_ID_HIGHRES_IMU: _Stream("HIGHRES_IMU", HIGHRES_IMU_INTERVAL_S),
                        mavlink2.MAVLINK_MSG_ID_ATTITUDE: _Stream("ATTITUDE", ATTITUDE_INTERVAL_S),
                        mavlink2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: _Stream("LOCAL_POSITION_NED",
                                                                            LOCAL_POSITION_INTERVAL_S),
                        mavlink2.MAVLINK_MSG_ID_SCALED_IMU: _Stream("SCALED_IMU", None)}
        for stream in self.streams.values():
            stream.interval_s = stream.default_interval_s
        self.boot_s: float | None = None
        self.sent: Counter[str] = Counter()
        self.commands_received = 0
        self.commands_ignored = 0
        self.timesyncs_answered = 0
        self.send_errors = 0
        self.bad_input = 0
        self.no_peer = 0
        self._stop = threading.Event()
        self._thread = NamedThread(target=self._run, name="standin-autopilot", daemon=True)
        self._closed = False

    # -- life cycle ----------------------------------------------------------------------------------
    def start(self) -> SimulatedAutopilot:
        self.boot_s = time.perf_counter()
        for stream in self.streams.values():
            stream.next_due = self.boot_s
        self._thread.start()
        return self

    def stop(self) -> None:
        """Ends the thread and closes the link; calling it again does nothing."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)
        if not self._closed:
            self._closed = True
            try:
                self.conn.close()
            except OSError:
                pass

    def counters(self) -> dict:
        return {"sent": dict(self.sent), "commands_received": self.commands_received,
                "commands_ignored": self.commands_ignored, "timesyncs_answered": self.timesyncs_answered,
                "send_errors": self.send_errors, "bad_input": self.bad_input, "no_peer": self.no_peer,
                "skipped": {s.name: s.skipped for s in self.streams.values() if s.skipped}}

    # -- clocks --------------------------------------------------------------------------------------
    def _motion_time(self, t_s: float) -> float | None:
        if self._motion_clock is not None:
            return self._motion_clock(t_s)
        return self._since_origin(t_s)

    def _since_origin(self, t_s: float) -> float | None:
        """Seconds since the time origin at clock time t_s (None while the origin is unknown)."""
        if self._origin is None:
            if callable(self._time_origin):
                self._origin = self._time_origin()
            elif self._time_origin is None:
                self._origin = self.boot_s
        return None if self._origin is None else t_s - self._origin

    def _boot_us(self, t_s: float) -> int:
        return max(0, round((t_s - self.boot_s) * 1e6))

    def _boot_ms(self, t_s: float) -> int:
        return max(0, int((t_s - self.boot_s) * 1e3)) & 0xFFFFFFFF

    # -- the loop ------------------------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            due = [s.next_due for s in self.streams.values() if s.interval_s is not None]
            wait = min(due) - time.perf_counter() if due else MAX_WAIT_S
            if wait > 0:
                try:
                    self.conn.select(min(wait, MAX_WAIT_S))
                except (OSError, ValueError):
                    time.sleep(min(wait, MAX_WAIT_S))
            self._receive()
            self._send_due(time.perf_counter())

    def _send_due(self, now: float) -> None:
        """Sends every sample due by now, in time order; a stream more than MAX_BACKLOG_S behind skips
        to MAX_BACKLOG_S behind (the samples it skips are never sent)."""
        while True:
            active = [s for s in self.streams.values() if s.interval_s is not None and s.next_due <= now]
            if not active:
                return
            stream = min(active, key=lambda s: s.next_due)
            behind = now - MAX_BACKLOG_S - stream.next_due
            if behind > 0:
                skip = math.floor(behind / stream.interval_s) + 1
                stream.skipped += skip
                stream.next_due += skip * stream.interval_s
                continue
            self._send_sample(stream, stream.next_due)
            stream.next_due += stream.interval_s

    def _send_sample(self, stream: _Stream, t_s: float) -> None:
        mav = self.conn.mav
        if stream.name == "HEARTBEAT":
            self._send(mav.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_GENERIC,
                                            HEARTBEAT_BASE_MODE, HEARTBEAT_CUSTOM_MODE, mavlink2.MAV_STATE_ACTIVE))
            return
        state = self.truth.state(self._motion_time(t_s))
        rates = tuple(float(v) for v in state.body_rates_frd)
        if stream.name == "ATTITUDE":
            roll, pitch, yaw = state.euler()
            self._send(mav.attitude_encode(self._boot_ms(t_s), roll, pitch, yaw, *rates))
            return
        if stream.name == "LOCAL_POSITION_NED":
            self._send(mav.local_position_ned_encode(self._boot_ms(t_s), *map(float, state.position_ned),
                                                     *map(float, state.velocity_ned)))
            return
        gyro = self.imu.gyro(rates, t_s, stream.rate_hz)
        acc = self.imu.accel(state.specific_force_frd(), stream.rate_hz)
        if stream.name == "HIGHRES_IMU":
            self._send(mav.highres_imu_encode(self._boot_us(t_s), *map(float, acc), *map(float, gyro), *MAG_FRD_GAUSS,
                                              ABS_PRESSURE_HPA, 0.0, PRESSURE_ALT_M, IMU_TEMPERATURE_C,
                                              HIGHRES_IMU_FIELDS))
        else:                                                   # SCALED_IMU
            self._send(mav.scaled_imu_encode(self._boot_ms(t_s), *_int16(acc / GRAVITY_MPS2 * 1e3),
                                             *_int16(gyro * 1e3), *_int16(np.asarray(MAG_FRD_GAUSS) * 1e3),
                                             round(IMU_TEMPERATURE_C * 100)))

    def _send(self, message) -> None:
        if self._datagrams and self.conn.udp_server and not self.conn.clients:
            self.no_peer += 1
            return
        try:
            self.conn.mav.send(message)
            self.sent[message.get_type()] += 1
        except Exception:  # noqa: BLE001  a link error, or a value the message cannot carry
            self.send_errors += 1

    # -- input ---------------------------------------------------------------------------------------
    def _receive(self) -> None:
        for _ in range(MAX_RECEIVED_PER_TICK):
            try:
                messages = self._read()
            except Exception:  # noqa: BLE001  pymavlink may raise on garbage: drop what it had buffered
                self.bad_input += 1
                self._reset_parser()
                continue
            if messages is None:
                return
            for message in messages:
                kind = message.get_type()
                if kind == "BAD_DATA":
                    self.bad_input += 1
                elif kind == "COMMAND_LONG":
                    self._on_command_long(message)
                elif kind == "TIMESYNC":
                    self._on_timesync(message)

    def _read(self) -> list | None:
        """The messages of the next datagram (UDP, each parsed on its own) or the next message (a byte
        stream); None when nothing is waiting."""
        messages, leftover = read_messages(self.conn)
        if leftover:
            self.bad_input += 1
        return messages

    def _reset_parser(self) -> None:
        reset_parser(self.conn.mav)

    def _on_command_long(self, message) -> None:
        if message.target_system not in (0, SYSTEM_ID) or message.target_component not in (0, COMPONENT_ID):
            self.commands_ignored += 1
            return
        self.commands_received += 1
        if message.command == mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL:
            result = self._set_message_interval(message.param1, message.param2)
        else:
            result = mavlink2.MAV_RESULT_UNSUPPORTED
        self._send(self.conn.mav.command_ack_encode(message.command, result, 0, 0, message.get_srcSystem(),
                                                    message.get_srcComponent()))

    def _set_message_interval(self, message_id: float, interval_us: float) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: interval_us > 0 sets it, 0 restores the default, −1 stops."""
        if not math.isfinite(message_id) or message_id != int(message_id) or int(message_id) not in self.streams:
            return mavlink2.MAV_RESULT_UNSUPPORTED
        stream = self.streams[int(message_id)]
        if interval_us == -1:
            interval_s = None
        elif interval_us == 0:
            interval_s = stream.default_interval_s
        elif math.isfinite(interval_us) and interval_us >= MIN_INTERVAL_US:
            interval_s = interval_us * 1e-6
        else:
            return mavlink2.MAV_RESULT_DENIED
        stream.interval_s = interval_s
        stream.next_due = time.perf_counter()               # the first one at once, then at the new rate
        return mavlink2.MAV_RESULT_ACCEPTED

    def _on_timesync(self, message) -> None:
        """A request (tc1 = 0) gets tc1 = this autopilot's time since boot in ns, ts1 mirrored."""
        if message.tc1 != 0:
            return
        now_ns = int((time.perf_counter() - self.boot_s) * 1e9)
        self._send(self.conn.mav.timesync_encode(now_ns, message.ts1))
        self.timesyncs_answered += 1


def _int16(values) -> list[int]:
    return [max(-INT16_MAX, min(INT16_MAX, round(float(v)))) for v in values]
