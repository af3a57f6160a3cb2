"""Trajectories (sensor_core.trajectory): the physics, not the shapes.

The gimbal trajectories are today's simulator bit for bit; every trajectory's attitude, body rates,
velocity and acceleration agree with each other as derivatives; flights start at rest, never step,
stay inside their volume and do what their names say; samples of a flight reproduce it; and
descriptions survive JSON."""

from __future__ import annotations

import dataclasses
import json
import math
import pickle
import threading
from dataclasses import dataclass

import numpy as np
import pytest

from sensor_core.config import FPS
from sensor_core.geometry import CAMERA_MOUNTS, axis_vector, rotation_matrix
from sensor_core.inertial import frd_angular_velocity, gyro_axis_rate, gyro_rotation_vector
from sensor_core.trajectory import (CHECKPOINT_FRAMES, CHECKPOINTS, GRAVITY_MPS2, GRAVITY_NED, RECENT_FRAMES, STEP_AXES_DEG,
                                    TRAJECTORY_NAMES, UNBOUNDED, AxisSteps, BodyFrameMotion, CircleFlight,
                                    ClimbFlight, ConstantRotation, CubicSpline, FigureEightFlight,
                                    FlightTrajectory, FlightVolume, ForwardFlight, GimbalTrajectory, Hover, Placed,
                                    SampledTrajectory, SinusoidalRate, flat_attitude, make_trajectory,
                                    matrix_to_quaternion, quaternion_to_matrix, trajectory_from_description)

FLIGHTS = ("hover", "forward", "climb", "circle", "figure8")
#: a small room, longer east than north, off the origin
ROOM = FlightVolume((2.0, -1.0, -1.2), (1.8, 2.5, 0.9))


def simulator_orientations(profile, n_frames: int, fps: float = FPS) -> list[np.ndarray]:
    """A copy of today's simulator recursion (sensor_core.simulator.SimulatedSensor.step)."""
    orientation = np.eye(3)
    out = [orientation]
    for n in range(n_frames):
        axis_deg, rate_dps = profile.at(n / fps)
        orientation = orientation @ rotation_matrix(axis_vector(axis_deg), math.radians(rate_dps) / fps)
        out.append(orientation)
    return out


def log_so3(r: np.ndarray) -> np.ndarray:
    """The rotation vector of a rotation matrix (right-handed components)."""
    c = max(-1.0, min(1.0, (np.trace(r) - 1.0) / 2.0))
    angle = math.acos(c)
    v = np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    return v * (0.5 if angle < 1e-8 else angle / (2.0 * math.sin(angle)))


def all_trajectories() -> list:
    sampled_source = make_trajectory("figure8", ROOM, speed=1.2)
    t = np.arange(0.0, 12.0, 0.01)
    states = [sampled_source.state(x) for x in t]
    return ([make_trajectory(name) for name in TRAJECTORY_NAMES]
            + [make_trajectory(name, ROOM) for name in FLIGHTS]
            + [BodyFrameMotion(-35.0, 80.0, (1.0, -0.4, 0.2), 1.5, (1.0, 2.0, -3.0)),
               SampledTrajectory(t, [s.position_ned for s in states], [s.quaternion() for s in states])])


TRAJECTORIES = all_trajectories()
IDS = [f"{type(tr).__name__}{'-room' if getattr(tr, 'volume', None) == ROOM else ''}" for tr in TRAJECTORIES]


def probe_times(trajectory, n: int = 150, span: float = 40.0) -> np.ndarray:
    """Times to differentiate at: mid-frame for a gimbal (its rate is held over each frame period,
    so t +- h must stay in one period), between samples for a SampledTrajectory (its rates step at
    the samples), anywhere otherwise."""
    rng = np.random.default_rng(7)
    if isinstance(trajectory, GimbalTrajectory):
        return (rng.integers(0, int(span * FPS), n) + 0.5) / FPS
    if isinstance(trajectory, SampledTrajectory):
        return (rng.integers(0, trajectory.t.size - 1, n) + 0.5) * 0.01
    return rng.uniform(0.0, span, n)


# -- gimbal trajectories: today's simulator -----------------------------------------------------------

GIMBALS = [ConstantRotation(20.0, 60.0), ConstantRotation(-70.0, -240.0),
           AxisSteps((-60.0, -30.0, 0.0, 30.0, 60.0), 0.4, 90.0), SinusoidalRate(25.0, 120.0, 1.3, 10.0)]


@pytest.mark.parametrize("profile", GIMBALS, ids=lambda p: type(p).__name__)
def test_gimbal_attitudes_are_the_simulators_recursion_bit_for_bit(profile):
    """At every frame instant, panorama_view(camera) is the simulator's R_n @ CAMERA_MOUNTS[camera]
    exactly (np.array_equal), across AxisSteps' steps and through a sinusoidal rate; the state's
    axis and rate are the profile's, its body rates the gyro's for them."""
    n_frames = 1400                     # 4 s: ten AxisSteps steps
    expected = simulator_orientations(profile, n_frames)
    for n in range(n_frames + 1):
        state = profile.state(n / FPS)
        assert np.array_equal(state.panorama_view(0), expected[n]), n
        assert np.array_equal(state.panorama_view(1), expected[n] @ CAMERA_MOUNTS[1]), n
        axis, rate = profile.at(n / FPS)
        assert (state.axis_deg, state.rate_dps) == (axis, rate)
        assert np.array_equal(state.body_rates_frd, frd_angular_velocity(rate * axis_vector(axis)))
        assert not np.any(state.position_ned) and not np.any(state.velocity_ned) and not np.any(state.acceleration_ned)


def test_a_gimbal_holds_the_frames_rate_between_frames_and_snaps_to_frame_instants():
    profile = AxisSteps((-60.0, 0.0, 45.0), 0.05, 150.0)
    expected = simulator_orientations(profile, 80)
    for n in (0, 17, 18, 35, 79):
        axis, rate = profile.at(n / FPS)
        t = (n + 0.37) / FPS
        held = expected[n] @ rotation_matrix(axis_vector(axis), math.radians(rate) * (t - n / FPS))
        assert np.array_equal(profile.state(t).panorama_view(), held)
        assert profile.state(t).axis_deg == axis
        # a time within 1e-9 frame periods of the instant is the frame exactly
        for near in (n / FPS * (1 + 1e-15), (n + 5e-10) / FPS, (n - 5e-10) / FPS):
            if near >= 0:
                assert np.array_equal(profile.state(near).panorama_view(), expected[n])


def quaternion_turned(q, rates, dt):
    """q * exp(w dt / 2): the previous release's flight controller integration (autopilot._rotate)."""
    p, qr, r = rates
    norm = math.sqrt(p * p + qr * qr + r * r)
    if norm == 0.0 or dt <= 0.0:
        return q
    s = math.sin(0.5 * norm * dt) / norm
    bw, bx, by, bz = math.cos(0.5 * norm * dt), p * s, qr * s, r * s
    aw, ax, ay, az = q
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def test_a_gimbal_is_the_previous_flight_controllers_attitude():
    """The previous release's stand-in flight controller integrated the gyro's held rates
    (frd_rates of the frame's axis and rate) as a quaternion: the gimbal's attitude is that one, at
    frame instants and between them (to rounding), so attitude and rates keep the conventions."""
    profile = AxisSteps((-60.0, -30.0, 0.0, 30.0, 60.0), 0.3, 120.0)
    q, t_done = (1.0, 0.0, 0.0, 0.0), 0.0
    for t in np.arange(0.0, 2.5, 0.0071):
        while t_done < t:
            n = math.floor(t_done * FPS + 1e-9)
            t_end = min(t, (n + 1) / FPS)
            axis, rate = profile.at(n / FPS)
            q = quaternion_turned(q, frd_angular_velocity(rate * axis_vector(axis)), t_end - t_done)
            t_done = t_end
        assert np.allclose(profile.state(t).attitude, quaternion_to_matrix(q), atol=1e-11)


def test_a_gimbal_is_at_rest_before_the_start():
    state = ConstantRotation(20.0, 60.0).state(-0.5)
    assert np.array_equal(state.attitude, np.eye(3)) and not np.any(state.body_rates_frd)
    assert math.isnan(state.axis_deg) and state.rate_dps == 0.0


@dataclass(frozen=True)
class CountingSteps(AxisSteps):
    """AxisSteps that counts its profile look-ups (one per frame integrated, one per state)."""

    def at(self, t_s):
        COUNT[0] += 1
        return super().at(t_s)


COUNT = [0]


def test_calls_in_time_order_cost_one_step_and_the_cache_stays_bounded():
    profile = CountingSteps((-60.0, 0.0, 60.0), 0.2, 90.0)
    expected = simulator_orientations(AxisSteps((-60.0, 0.0, 60.0), 0.2, 90.0), 3000)
    COUNT[0] = 0
    for n in range(3000):
        profile.state(n / FPS)
        profile.state((n + 0.5) / FPS)              # a second consumer between frames
    assert COUNT[0] <= 3 * 3000 + 10
    # a consumer a little behind finds its frames; one far behind integrates again, correctly
    COUNT[0] = 0
    assert np.array_equal(profile.state(2990 / FPS).panorama_view(), expected[2990])
    assert COUNT[0] <= 2
    assert np.array_equal(profile.state(7 / FPS).panorama_view(), expected[7])
    assert np.array_equal(profile.state(2999 / FPS).panorama_view(), expected[2999])
    cache = profile.__dict__["_frames"]
    assert len(cache.recent) == RECENT_FRAMES and len(cache.checkpoints) == CHECKPOINTS
    for n in range(3000, 40_000, 7):                # far beyond: the cache does not grow
        profile.state(n / FPS)
    assert len(cache.recent) == RECENT_FRAMES and len(cache.checkpoints) == CHECKPOINTS
    # a consumer walking forward far behind the latest frame costs one step per frame too
    COUNT[0] = 0
    for n in range(5, 1005):
        profile.state(n / FPS)
    assert COUNT[0] <= 2 * 1000 + 5 + CHECKPOINT_FRAMES


def test_threads_sharing_a_gimbal_trajectory_get_exact_attitudes():
    profile = SinusoidalRate(10.0, 200.0, 0.7)
    expected = simulator_orientations(profile, 2000)
    bad = []

    def consumer(offset):
        for n in range(offset, 2000, 3):
            if not np.array_equal(profile.state(n / FPS).panorama_view(), expected[n]):
                bad.append(n)

    threads = [threading.Thread(target=consumer, args=(k,)) for k in range(3)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert not bad


def test_pickles_and_asdict_carry_the_parameters_only():
    profile = AxisSteps([-60, 0, 60], 0.5, 90)
    profile.state(12.3)
    assert dataclasses.asdict(profile) == {"axes_deg": (-60.0, 0.0, 60.0), "dwell_s": 0.5, "rate_dps": 90.0, "fps": FPS}
    copy = pickle.loads(pickle.dumps(profile))
    assert copy == profile and set(copy.__dict__) == {"axes_deg", "dwell_s", "rate_dps", "fps"}
    assert np.array_equal(copy.state(12.3).attitude, profile.state(12.3).attitude)
    assert len(pickle.dumps(profile)) < 400
    assert hash(ConstantRotation(20, 60)) == hash(ConstantRotation(20.0, 60.0))


def test_a_gimbal_at_another_frame_rate_steps_at_that_rate():
    profile = ConstantRotation(30.0, 90.0, fps=100.0)
    expected = simulator_orientations(profile, 50, fps=100.0)
    assert np.array_equal(profile.state(0.37).panorama_view(), expected[37])


# -- BodyFrameMotion ------------------------------------------------------------------------------------

@pytest.mark.slow
def test_body_frame_motion_turns_as_a_constant_rotation_and_passes_its_point():
    motion = BodyFrameMotion(-35.0, 80.0, (1.5, -0.4, 0.2), 2.0 + 0.3 / FPS, (1.0, 2.0, -3.0))
    rotation = ConstantRotation(-35.0, 80.0)
    for t in (0.0, 1.0, 2.0 + 0.3 / FPS, 3.7, 10.0 + 0.5 / FPS):
        s = motion.state(t)
        assert np.array_equal(s.attitude, rotation.state(t).attitude)
        assert np.array_equal(s.body_rates_frd, rotation.state(t).body_rates_frd)
        assert np.allclose(s.velocity_body(), (1.5, -0.4, 0.2), atol=1e-12)
        assert np.allclose(s.acceleration_ned, s.attitude @ np.cross(s.body_rates_frd, (1.5, -0.4, 0.2)), atol=1e-12)
    passing = motion.state(2.0 + 0.3 / FPS)
    assert np.allclose(passing.position_ned, (1.0, 2.0, -3.0), atol=1e-12)
    # the position is the integral of the velocity: trapezoids over a fine grid from the pass point
    t = np.linspace(2.0 + 0.3 / FPS, 4.0, 20001)
    v = np.array([motion.state(x).velocity_ned for x in t])
    integral = np.array([1.0, 2.0, -3.0]) + np.trapezoid(v, t, axis=0)
    assert np.allclose(motion.state(4.0).position_ned, integral, atol=1e-6)


def test_body_frame_motion_without_rotation_flies_straight():
    motion = BodyFrameMotion(0.0, 0.0, (2.0, 0.0, 0.0), 1.0, (0.0, 0.0, -1.0))
    assert np.allclose(motion.state(3.0).position_ned, (4.0, 0.0, -1.0), atol=1e-12)


# -- all trajectories: the derivatives agree ---------------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize("trajectory", TRAJECTORIES, ids=IDS)
def test_body_rates_are_the_attitudes_derivative(trajectory):
    """w = vee(log(C(t-h)^T C(t+h))) / 2h agrees with the reported body rates to 1e-5 rad/s; the
    state's axis and rate are the sensor's reading of them."""
    h = 1e-5
    for t in probe_times(trajectory):
        s = trajectory.state(t)
        w = log_so3(trajectory.state(t - h).attitude.T @ trajectory.state(t + h).attitude) / (2 * h)
        assert np.allclose(w, s.body_rates_frd, atol=1e-5, rtol=0), t
        c = s.attitude
        assert np.allclose(c.T @ c, np.eye(3), atol=1e-12) and np.linalg.det(c) == pytest.approx(1.0, abs=1e-12)
        axis, rate = gyro_axis_rate(gyro_rotation_vector(*s.body_rates_frd))
        assert rate == pytest.approx(s.rate_dps, abs=1e-9)
        if math.isfinite(s.axis_deg) and abs(s.rate_dps) > 1e-9:
            assert float(axis) == pytest.approx(s.axis_deg, abs=1e-9) or abs(abs(float(axis) - s.axis_deg) - 180) < 1e-9


@pytest.mark.slow
@pytest.mark.parametrize("trajectory", TRAJECTORIES, ids=IDS)
def test_velocity_is_the_positions_derivative_and_acceleration_the_velocitys(trajectory):
    h = 1e-4
    for t in probe_times(trajectory):
        before, s, after = trajectory.state(t - h), trajectory.state(t), trajectory.state(t + h)
        assert np.allclose((after.position_ned - before.position_ned) / (2 * h), s.velocity_ned, atol=1e-6), t
        assert np.allclose((after.velocity_ned - before.velocity_ned) / (2 * h), s.acceleration_ned, atol=1e-5), t


# -- flights ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("volume", [UNBOUNDED, ROOM], ids=["unbounded", "room"])
@pytest.mark.parametrize("name", FLIGHTS)
def test_every_flight_stays_inside_its_volume_for_120_s(name, volume):
    trajectory = make_trajectory(name, volume)
    positions = np.array([trajectory.state(t).position_ned for t in np.arange(0.0, 120.0, 0.01)])
    offset = np.abs(positions - volume.centre)
    assert np.all(offset <= volume.half_extent), (offset.max(axis=0), volume.half_extent)
    assert all(volume.contains(p) for p in positions[::50])


@pytest.mark.slow
@pytest.mark.parametrize("name", FLIGHTS)
def test_a_flight_starts_at_rest_and_level_and_never_steps(name):
    """At t = 0 no velocity, acceleration or rotation (and before it, the same state); then no step
    in the acceleration or the body rates anywhere: what an accelerometer and a gyro see is
    continuous (differences over 1 ms stay small)."""
    trajectory = make_trajectory(name, ROOM)
    start = trajectory.state(0.0)
    assert np.allclose(start.velocity_ned, 0, atol=1e-15) and np.allclose(start.acceleration_ned, 0, atol=1e-15)
    assert np.allclose(start.body_rates_frd, 0, atol=1e-15)
    assert np.allclose(start.specific_force_frd(), (0.0, 0.0, -GRAVITY_MPS2), atol=1e-12)
    early = trajectory.state(-3.0)
    assert np.array_equal(early.position_ned, start.position_ned) and np.array_equal(early.attitude, start.attitude)
    dt = 1e-3
    states = [trajectory.state(t) for t in np.arange(0.0, 60.0, dt)]
    acc = np.array([s.acceleration_ned for s in states])
    rates = np.array([s.body_rates_frd for s in states])
    # a step of 0.02 m/s^2 or 0.02 rad/s within 1 ms would show; a tight figure-8 has a real jerk of ~7 m/s^3
    assert np.max(np.abs(np.diff(acc, axis=0))) < 20.0 * dt
    assert np.max(np.abs(np.diff(rates, axis=0))) < 20.0 * dt


def test_a_hovering_vehicle_feels_gravity_within_its_small_accelerations():
    trajectory = make_trajectory("hover", UNBOUNDED, seed=3)
    t = np.arange(0.0, 120.0, 0.05)
    states = [trajectory.state(x) for x in t]
    for s in states:
        a = np.linalg.norm(s.acceleration_ned)
        assert a < 1.5
        assert np.all(np.abs(s.specific_force_frd() - (0.0, 0.0, -GRAVITY_MPS2)) <= a + 1e-12)
    drift = np.array([s.position_ned for s in states if s.t_s > 5.0]) - UNBOUNDED.centre
    rms = np.sqrt(np.mean(drift ** 2, axis=0))
    assert np.all((rms > 0.07) & (rms < 0.25)), rms
    yaw = np.degrees([s.euler()[2] for s in states])
    assert 1.0 < np.std(yaw) < 30.0                                   # a yaw that wanders, slowly
    assert np.max(np.abs(np.diff(yaw))) < 0.05 * 60.0                 # under 60 deg/s
    # seeded: the same seed the same flight, another seed another
    assert np.array_equal(make_trajectory("hover", seed=3).state(7.0).position_ned, states[140].position_ned)
    assert not np.allclose(make_trajectory("hover", seed=4).state(7.0).position_ned, states[140].position_ned)


def test_a_banked_circle_feels_its_specific_force_along_body_minus_z_only():
    volume = FlightVolume((1.0, 1.0, -2.0), (3.0, 4.0, 1.0))
    speed = 2.0
    trajectory = CircleFlight(volume, speed)
    r = trajectory.radius_m
    assert r == pytest.approx(3.0 * 0.95)
    g_lateral = speed ** 2 / r
    for t in np.linspace(10.0, 40.0, 61):
        s = trajectory.state(t)
        assert np.linalg.norm(s.velocity_ned) == pytest.approx(speed, rel=1e-12)
        assert np.linalg.norm(s.position_ned[:2] - volume.centre[:2]) == pytest.approx(r, rel=1e-12)
        assert s.position_ned[2] == pytest.approx(volume.centre[2])
        f = s.specific_force_frd()
        assert np.allclose(f[:2], 0.0, atol=1e-12)
        assert -f[2] == pytest.approx(math.hypot(GRAVITY_MPS2, g_lateral), rel=1e-12)
        roll, pitch, yaw = s.euler()
        assert roll == pytest.approx(math.atan2(g_lateral, GRAVITY_MPS2), abs=1e-9)      # right wing down
        assert math.cos(yaw - math.atan2(s.velocity_ned[1], s.velocity_ned[0])) == pytest.approx(1.0, abs=1e-12)
        assert s.body_rates_frd[1] ** 2 + s.body_rates_frd[2] ** 2 == pytest.approx((speed / r) ** 2, rel=1e-9)


def test_forward_flight_cruises_nose_first_and_turns_at_the_ends():
    trajectory = ForwardFlight(ROOM, 1.0)          # the room's longest horizontal axis is east
    t = np.arange(0.0, 60.0, 0.01)
    states = [trajectory.state(x) for x in t]
    speeds = np.array([np.linalg.norm(s.velocity_ned) for s in states])
    cruising = [s for s, v in zip(states, speeds) if abs(v - 1.0) < 1e-12]
    assert len(cruising) > 500
    for s in cruising:
        nose = s.attitude[:, 0]
        assert np.allclose(nose, s.velocity_ned / 1.0, atol=1e-12)               # level, nose along the velocity
        assert abs(s.velocity_ned[1]) == pytest.approx(1.0)                      # east or west
    east = np.array([s.position_ned[1] for s in states])
    room = ROOM.half_extent[1] * 0.95
    assert east.min() == pytest.approx(ROOM.centre[1] - room) and east.max() == pytest.approx(ROOM.centre[1] + room)
    headings = np.degrees([s.euler()[2] for s in states])
    assert np.any(np.abs(headings - 90.0) < 1e-9) and np.any(np.abs(np.abs(headings) - 180.0 + 90.0) < 1e-9)
    # accelerating, it pitches nose down (thrust forward); the turn in place is a pure yaw
    accelerating = trajectory.state(0.9)
    assert accelerating.euler()[1] < -0.01
    turning = [s for s, v in zip(states, speeds) if v == 0.0 and abs(s.body_rates_frd[2]) > 0.1]
    assert turning and all(np.allclose(s.body_rates_frd[:2], 0.0, atol=1e-12) for s in turning)
    assert all(math.isnan(s.axis_deg) for s in turning)


def test_a_climb_goes_from_the_bottom_to_the_top_and_stays_level():
    trajectory = ClimbFlight(ROOM)
    states = [trajectory.state(t) for t in np.arange(0.0, 30.0, 0.01)]
    down = np.array([s.position_ned[2] for s in states])
    room = ROOM.half_extent[2] * 0.95
    assert down[0] == pytest.approx(ROOM.centre[2] + room)
    assert down.min() == pytest.approx(ROOM.centre[2] - room)
    assert max(abs(s.velocity_ned[2]) for s in states) == pytest.approx(0.5)
    assert min(s.velocity_ned[2] for s in states) == pytest.approx(-0.5)       # climbing: z falls
    for s in states:
        assert np.allclose(s.attitude, np.eye(3), atol=1e-15) and not np.any(s.body_rates_frd)
        assert s.specific_force_frd()[2] == pytest.approx(s.acceleration_ned[2] - GRAVITY_MPS2)


def test_a_figure8_crosses_its_centre_and_turns_both_ways_at_speed():
    trajectory = FigureEightFlight(ROOM, 1.2)
    states = [trajectory.state(t) for t in np.arange(0.0, 80.0, 0.01)]
    p = np.array([s.position_ned for s in states])
    v = np.array([s.velocity_ned for s in states])
    room = ROOM.half_extent * 0.95
    span = p.max(axis=0) - p.min(axis=0)
    assert span[0] == pytest.approx(2 * room[0], rel=1e-3) and span[1] == pytest.approx(2 * room[1], rel=1e-3)
    assert np.ptp(p[:, 2]) < 1e-12
    speed = np.linalg.norm(v, axis=1)
    assert np.allclose(speed[t_index(5.0):], 1.2, rtol=1e-9)                 # constant speed along the curve
    heading = np.arctan2(v[:, 1], v[:, 0])
    assert np.ptp(np.cos(heading)) > 1.9 and np.ptp(np.sin(heading)) > 1.9  # every direction
    yaw_rates = np.array([s.body_rates_frd[2] for s in states[t_index(5.0):]])
    assert yaw_rates.max() > 0.1 and yaw_rates.min() < -0.1                  # right and left turns
    crossings = np.linalg.norm(p[:, :2] - ROOM.centre[:2], axis=1) < 0.01
    assert crossings[t_index(5.0):].any()
    for s in states[t_index(5.0)::97]:
        assert np.allclose(s.specific_force_frd()[:2], 0.0, atol=1e-12)
        nose = s.attitude[:2, 0]
        assert np.dot(nose, s.velocity_ned[:2]) / (np.linalg.norm(nose) * 1.2) == pytest.approx(1.0, abs=1e-12)


def t_index(t_s: float, dt: float = 0.01) -> int:
    return round(t_s / dt)


def test_flat_attitude_on_known_cases():
    c, w = flat_attitude((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0, 0.0)
    assert np.allclose(c, np.eye(3)) and not np.any(w)
    c, w = flat_attitude((0.0, GRAVITY_MPS2, 0.0), (0.0, 0.0, 0.0), 0.0, 0.3)   # 45 deg right bank
    roll = math.atan2(c[2, 1], c[2, 2])
    assert roll == pytest.approx(math.radians(45.0))
    # a yaw rate alone, level: r = yaw rate
    _, w = flat_attitude((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 1.0, 0.3)
    assert np.allclose(w, (0.0, 0.0, 0.3))
    with pytest.raises(ValueError, match="free fall"):
        flat_attitude(GRAVITY_NED, (0.0, 0.0, 0.0), 0.0, 0.0)


# -- samples ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["figure8", "hover", "forward"])
def test_samples_of_a_flight_at_100_hz_reproduce_it(name):
    """Through 100 Hz samples of an analytic flight, the spline and slerp give its position to
    < 1 mm and its attitude to < 0.01 deg anywhere between the samples, the rates close to its."""
    source = make_trajectory(name, ROOM)
    t = np.arange(0.0, 30.0 + 1e-9, 0.01)
    states = [source.state(x) for x in t]
    sampled = SampledTrajectory(t + 100.0, [s.position_ned for s in states], [s.quaternion() for s in states])
    assert sampled.duration_s == pytest.approx(30.0) and sampled.t_offset_s == 100.0
    for x in np.random.default_rng(1).uniform(0.0, 30.0, 500):
        truth, s = source.state(x), sampled.state(x)
        assert np.linalg.norm(s.position_ned - truth.position_ned) < 1e-3
        assert np.degrees(np.linalg.norm(log_so3(truth.attitude.T @ s.attitude))) < 0.01
        assert np.linalg.norm(s.velocity_ned - truth.velocity_ned) < 1e-3
        # the slerp's rate is the interval's mean: off by the angular acceleration times h / 2 at most
        assert np.linalg.norm(s.body_rates_frd - truth.body_rates_frd) < 0.05


def test_a_sampled_trajectory_is_exact_at_its_samples_and_held_after_them():
    rng = np.random.default_rng(2)
    t = np.cumsum(rng.uniform(0.005, 0.02, 60))
    pos = rng.normal(size=(60, 3))
    q = rng.normal(size=(60, 4))
    sampled = SampledTrajectory(t, pos, q)
    for i in (0, 1, 30, 59):
        s = sampled.state(t[i] - t[0])
        assert np.allclose(s.position_ned, pos[i], atol=1e-12)
        assert np.allclose(s.attitude, quaternion_to_matrix(q[i]), atol=1e-12)
    end = sampled.state(sampled.duration_s + 5.0)
    assert np.allclose(end.position_ned, pos[-1], atol=1e-12) and np.allclose(end.attitude, quaternion_to_matrix(q[-1]))
    assert not np.any(end.velocity_ned) and not np.any(end.acceleration_ned) and not np.any(end.body_rates_frd)
    assert "at rest" in sampled.describe()["after_end"]
    assert np.array_equal(sampled.state(-1.0).position_ned, sampled.state(0.0).position_ned)


def test_a_sampled_trajectory_turns_the_short_way_whatever_the_quaternions_signs():
    angles = np.radians(np.arange(0.0, 400.0, 10.0))
    q = np.stack([np.cos(angles / 2), 0 * angles, 0 * angles, np.sin(angles / 2)], axis=1)   # yaw
    flipped = q * np.where(np.arange(len(q)) % 3 == 1, -1.0, 1.0)[:, None]
    t = np.arange(len(q)) * 0.1
    a = SampledTrajectory(t, np.zeros((len(q), 3)), q)
    b = SampledTrajectory(t, np.zeros((len(q), 3)), flipped * 3.0)       # not normalised either
    for x in np.arange(0.0, t[-1], 0.0137):
        assert np.allclose(a.state(x).attitude, b.state(x).attitude, atol=1e-12)
        assert np.allclose(b.state(x).body_rates_frd, (0.0, 0.0, math.radians(10.0) / 0.1), atol=1e-9)


@pytest.mark.parametrize("t, pos, q, match", [
    ([0.0, 1.0, 1.0], np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1)), "strictly increasing"),
    ([0.0, 2.0, 1.0], np.zeros((3, 3)), np.tile([1.0, 0, 0, 0], (3, 1)), "strictly increasing"),
    ([0.0, math.nan], np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), "finite"),
    ([0.0, 1.0], [[0, 0, 0], [0, math.nan, 0]], np.tile([1.0, 0, 0, 0], (2, 1)), "finite"),
    ([0.0], np.zeros((1, 3)), [[1.0, 0, 0, 0]], "at least 2"),
    ([0.0, 1.0], np.zeros((2, 3)), [[1.0, 0, 0, 0], [0, 0, 0, 0]], "zero"),
    ([0.0, 1.0], np.zeros((2, 2)), np.tile([1.0, 0, 0, 0], (2, 1)), r"\(N, 3\)"),
])
def test_bad_samples_are_one_sentence(t, pos, q, match):
    with pytest.raises(ValueError, match=match) as info:
        SampledTrajectory(t, pos, q)
    assert "\n" not in str(info.value)


def test_the_cubic_spline_is_exact_for_a_cubic_and_c2():
    rng = np.random.default_rng(5)
    x = np.cumsum(rng.uniform(0.1, 1.0, 40))
    cubic = lambda u: 0.3 * u ** 3 - 2.0 * u ** 2 + u - 4.0     # noqa: E731
    spline = CubicSpline(x, np.stack([cubic(x), 2.0 * cubic(x)], axis=1))
    xq = np.linspace(x[0], x[-1], 777)
    y, y1, y2 = spline.evaluate(xq)
    assert np.allclose(y[:, 0], cubic(xq), rtol=1e-10, atol=1e-9)
    assert np.allclose(y1[:, 0], 0.9 * xq ** 2 - 4.0 * xq + 1.0, rtol=1e-9, atol=1e-8)
    assert np.allclose(y2[:, 1], 2.0 * (1.8 * xq - 4.0), rtol=1e-8, atol=1e-7)
    # C^2 at the knots for any data
    spline = CubicSpline(x, rng.normal(size=40))
    left = spline.evaluate(x[1:-1] - 1e-9)
    right = spline.evaluate(x[1:-1] + 1e-9)
    for a, b in zip(left, right):
        assert np.allclose(a, b, atol=1e-6)
    assert np.allclose(CubicSpline([0.0, 2.0], [1.0, 5.0])(1.5), 4.0)                    # a line
    assert np.allclose(CubicSpline([0.0, 1.0, 3.0], [0.0, 1.0, 9.0])(2.0), 4.0)          # a parabola


# -- by name, and from descriptions ---------------------------------------------------------------------------

@pytest.mark.parametrize("trajectory", TRAJECTORIES + [ConstantRotation(10.0, 30.0, fps=200.0), Hover(ROOM, 9, 0.05)],
                         ids=IDS + ["ConstantRotation-200fps", "Hover-seed9"])
@pytest.mark.slow
def test_descriptions_round_trip_through_json_to_the_same_states(trajectory):
    description = trajectory.describe()
    text = json.dumps(description)
    again = trajectory_from_description(json.loads(text))
    assert json.loads(text) == description and type(again) is type(trajectory)
    if dataclasses.is_dataclass(trajectory):
        assert again == trajectory
        assert description == {"kind": type(trajectory).__name__, **json.loads(json.dumps(dataclasses.asdict(trajectory)))}
    for t in (0.0, 0.77, 3.0 + 0.5 / FPS, 11.9, 50.0):
        a, b = trajectory.state(t), again.state(t)
        for name in ("position_ned", "velocity_ned", "acceleration_ned", "attitude", "body_rates_frd"):
            assert np.array_equal(getattr(a, name), getattr(b, name)), (t, name)


def test_make_trajectory_builds_the_stand_ins_profiles_and_the_flights():
    # the gimbal ones turn in place at the volume's centre (in a room: not on its floor)
    centre = UNBOUNDED.centre_ned
    assert make_trajectory("constant", axis_deg=-10.0, rate_dps=45.0) == Placed(ConstantRotation(-10.0, 45.0), centre)
    assert make_trajectory("steps", dwell_s=1.5, rate_dps=30.0) == Placed(AxisSteps(STEP_AXES_DEG, 1.5, 30.0), centre)
    assert STEP_AXES_DEG == (-60.0, -30.0, 0.0, 30.0, 60.0)
    assert make_trajectory("sine", axis_deg=5.0, rate_dps=80.0, period_s=2.0) == \
        Placed(SinusoidalRate(5.0, 80.0, 2.0), centre)
    placed_steps = make_trajectory("steps", ROOM)
    assert np.array_equal(placed_steps.state(1.3).position_ned, ROOM.centre)
    assert np.array_equal(placed_steps.state(1.3).attitude, AxisSteps(STEP_AXES_DEG, 2.0, 60.0).state(1.3).attitude)
    assert placed_steps.at(2.5) == (-30.0, 60.0)
    assert make_trajectory("hover", ROOM, seed=4) == Hover(ROOM, 4)
    assert make_trajectory("forward", ROOM) == ForwardFlight(ROOM, 1.0)
    assert make_trajectory("climb", ROOM) == ClimbFlight(ROOM, 0.5)
    assert make_trajectory("circle", ROOM, speed=2.0) == CircleFlight(ROOM, 2.0)
    assert make_trajectory("figure8", ROOM) == FigureEightFlight(ROOM, 1.0)
    for name in TRAJECTORY_NAMES:
        tr = make_trajectory(name, ROOM)
        inner = tr.trajectory if isinstance(tr, Placed) else tr
        assert isinstance(inner, GimbalTrajectory if name in ("constant", "steps", "sine") else FlightTrajectory)


@pytest.mark.parametrize("call, match", [
    (lambda: make_trajectory("spiral"), "choose one of constant, steps, sine, hover, forward, climb, circle, figure8"),
    (lambda: make_trajectory("forward", speed=-1.0), "speed"),
    (lambda: make_trajectory("circle", speed=math.nan), "speed"),
    (lambda: make_trajectory("forward", FlightVolume((0, 0, -1), (1.0, 0.5, 0.5)), speed=2.0), "at most"),
    (lambda: make_trajectory("circle", FlightVolume((0, 0, -1), (0.5, 0.5, 0.5)), speed=5.0), "at most"),
    (lambda: make_trajectory("climb", FlightVolume((0, 0, -1), (3.0, 3.0, 0.0))), "vertical"),
    (lambda: make_trajectory("circle", FlightVolume((0, 0, -1), (3.0, 0.0, 1.0))), "horizontal"),
    (lambda: make_trajectory("steps", dwell_s=0.0), "dwell_s"),
    (lambda: make_trajectory("sine", period_s=-1.0), "period_s"),
    (lambda: make_trajectory("constant", axis_deg=math.inf), "axis_deg"),
    (lambda: make_trajectory("hover", seed=-1), "seed"),
    (lambda: trajectory_from_description({"kind": "Warp"}), "unknown trajectory kind"),
    (lambda: trajectory_from_description({"kind": "ConstantRotation", "axis_deg": 1.0}), "ConstantRotation"),
    (lambda: ConstantRotation(1.0, 2.0).state(math.nan), "NaN"),
])
def test_bad_names_and_parameters_are_one_sentence(call, match):
    with pytest.raises(ValueError, match=match) as info:
        call()
    assert "\n" not in str(info.value)


def test_the_quaternion_helpers_invert_each_other():
    rng = np.random.default_rng(3)
    for q in rng.normal(size=(50, 4)):
        q = q / np.linalg.norm(q) * np.sign(q[0])
        assert np.allclose(matrix_to_quaternion(quaternion_to_matrix(q)), q, atol=1e-12)


@pytest.mark.slow
def test_state_calls_are_cheap():
    """A guard against an accidental integration from the start per call: 3500 calls in time order
    (10 s of one camera) of each trajectory in well under a second each on a loaded machine."""
    import time
    for trajectory in TRAJECTORIES:
        start = time.perf_counter()
        for n in range(3500):
            trajectory.state(n / FPS)
        assert time.perf_counter() - start < 2.0, type(trajectory).__name__


def test_the_scalar_equatorial_rotation_is_the_inertial_modules():
    """The flights' axis and rate (a scalar shortcut) equal inertial.gyro_axis_rate of the project
    vector, on the fold's edges too (pure pitch, pure yaw, at rest)."""
    from sensor_core.inertial import gyro_axis_rate, gyro_rotation_vector
    from sensor_core.trajectory import equatorial_of_body_rates
    rng = np.random.default_rng(3)
    edges = [np.zeros(3), np.array([0.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0]),
             np.array([0.0, 1.0, 0.0]), np.array([0.0, -1.0, 0.0])]
    for w in list(rng.normal(size=(500, 3))) + edges:
        axis, rate = gyro_axis_rate(gyro_rotation_vector(*w))
        a, r = equatorial_of_body_rates(w)
        assert r == pytest.approx(float(rate), abs=1e-9)
        assert (math.isnan(a) and math.isnan(axis)) or a == pytest.approx(float(axis), abs=1e-9)
