"""Tests of the reference generators (spine_control.core.trajectory)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spine_control.core.errors import TrajectoryError
from spine_control.core.joint_trajectory import Waypoint, WaypointTrajectory
from spine_control.core.trajectory import (
    DEFAULT_POSITION_LIMIT_RAD,
    MIN_MOVE_DURATION_S,
    Hold,
    SetpointMove,
    Trajectory,
    TrajectoryPoint,
    WaveMotion,
    stop_from,
)

LIMIT = DEFAULT_POSITION_LIMIT_RAD
A3 = math.radians(3.0)


def samples(traj: Trajectory, t0: float, t1: float, dt: float = 1e-4):
    times = np.arange(t0, t1, dt)
    points = [traj.sample(float(t)) for t in times]
    p = np.array([q.positions for q in points])
    v = np.array([q.velocities for q in points])
    a = np.array([q.accelerations for q in points])
    return times, p, v, a


def assert_smooth(
    traj: Trajectory, t0: float, t1: float, dt: float = 1e-4, *, c2: bool = True
) -> None:
    """No step in position or velocity, and v (and a if ``c2``) are the derivatives."""
    _, p, v, a = samples(traj, t0, t1, dt)
    v_scale = max(float(np.max(np.abs(v))), 1e-6)
    a_scale = max(float(np.max(np.abs(a))), 1e-6)
    # A step would make one difference much larger than max|v|·dt (or max|a|·dt).
    assert np.max(np.abs(np.diff(p, axis=0))) <= 1.05 * v_scale * dt + 1e-12
    assert np.max(np.abs(np.diff(v, axis=0))) <= 1.05 * a_scale * dt + 1e-12
    central_v = (p[2:] - p[:-2]) / (2 * dt)
    np.testing.assert_allclose(central_v, v[1:-1], atol=1e-3 * v_scale + 1e-9)
    if c2:
        central_a = (v[2:] - v[:-2]) / (2 * dt)
        np.testing.assert_allclose(central_a, a[1:-1], atol=2e-2 * a_scale + 1e-9)


def fit_sine(times: np.ndarray, values: np.ndarray, frequency: float) -> tuple[float, float]:
    """Amplitude and phase of values ≈ amp·sin(2πf t + phase) over whole periods."""
    w = 2 * math.pi * frequency
    s = 2 * np.mean(values * np.sin(w * times))
    c = 2 * np.mean(values * np.cos(w * times))
    return math.hypot(s, c), math.atan2(c, s)


def wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


# --------------------------------------------------------------------------------- wave


@pytest.mark.parametrize('phase', [0.0, math.pi / 3, -math.pi / 4])
def test_wave_amplitude_and_phase_after_ramp(phase: float) -> None:
    wave = WaveMotion(A3, 1.0, phase, cycles=0, start_time=2.0)
    times = np.arange(4.0, 6.0, 1e-3)  # after the one-period ramp, two whole periods
    p = np.array([wave.sample(float(t)).positions for t in times])
    for k in range(5):
        amplitude, ph = fit_sine(times - 2.0, p[:, k], 1.0)
        assert amplitude == pytest.approx(A3, rel=1e-3)
        # Joint k+1 lags joint 1 by k·φ: joint 1 leads for φ > 0.
        assert wrap(ph + k * phase) == pytest.approx(0.0, abs=1e-3)


def test_wave_joint_one_leads_for_positive_phase() -> None:
    wave = WaveMotion(A3, 1.0, math.pi / 3, start_time=0.0)
    times, p, _, _ = samples(wave, 3.0, 4.0, 1e-3)
    peak_times = [times[np.argmax(p[:, k])] for k in range(5)]
    assert all(np.diff(peak_times) > 0)  # each joint peaks after the one below
    np.testing.assert_allclose(np.diff(peak_times), 1.0 / 6.0, atol=2e-3)


def test_wave_starts_and_ends_smoothly_from_rest() -> None:
    wave = WaveMotion(A3, 1.0, math.pi / 3, cycles=4, start_time=1.0)
    assert wave.end_time == pytest.approx(5.0)
    assert_smooth(wave, 0.5, 5.5)
    for t in (0.0, 1.0, 5.0, 7.0):
        point = wave.sample(t)
        np.testing.assert_allclose(point.positions, 0.0, atol=1e-15)
        np.testing.assert_allclose(point.velocities, 0.0, atol=1e-15)
        np.testing.assert_allclose(point.accelerations, 0.0, atol=1e-15)
    assert not wave.is_finished(4.999)
    assert wave.is_finished(5.0)


@pytest.mark.parametrize('cycles', [2, 3, 5])
def test_wave_cycles_count(cycles: int) -> None:
    wave = WaveMotion(A3, 2.0, 0.0, cycles=cycles, start_time=0.5)
    assert wave.end_time == pytest.approx(0.5 + cycles / 2.0)
    _, p, _, _ = samples(wave, 0.5, wave.end_time, 1e-4)
    rising = np.flatnonzero((p[:-1, 0] < 0) & (p[1:, 0] >= 0))
    assert len(rising) == cycles - 1  # interior upward zero crossings, one per period
    if cycles >= 3:  # one period up, at least one at full amplitude, one period down
        assert np.max(np.abs(p[:, 0])) == pytest.approx(A3, rel=1e-3)


def test_wave_open_ended_until_stopped() -> None:
    wave = WaveMotion(A3, 1.0, 0.0, cycles=0)
    assert wave.end_time is None
    assert not wave.is_finished(1e6)
    end = wave.stop(10.25)
    assert end == pytest.approx(11.25)
    assert wave.end_time == pytest.approx(11.25)
    assert_smooth(wave, 9.5, 12.0)
    _, p, v, _ = samples(wave, 11.25, 12.0, 1e-3)
    np.testing.assert_allclose(p, 0.0, atol=1e-15)
    np.testing.assert_allclose(v, 0.0, atol=1e-15)
    # The stop decelerates: the envelope only shrinks after the request.
    _, p_stop, _, _ = samples(wave, 10.25, 11.25, 1e-3)
    free = WaveMotion(A3, 1.0, 0.0, cycles=0)
    _, p_free, _, _ = samples(free, 10.25, 11.25, 1e-3)
    assert np.all(np.abs(p_stop) <= np.abs(p_free) + 1e-15)


def test_wave_stop_during_ramp_up_and_after_ramp_down_started() -> None:
    wave = WaveMotion(A3, 1.0, math.pi / 3, cycles=6, start_time=0.0)
    assert wave.stop(0.4) == pytest.approx(1.4)
    assert_smooth(wave, 0.0, 2.0)
    late = WaveMotion(A3, 1.0, 0.0, cycles=6, start_time=0.0)
    assert late.stop(5.5) == pytest.approx(6.0)  # ramp-down already began at 5.0
    assert late.stop(3.0) == pytest.approx(4.0)  # an earlier stop still shortens it


def test_wave_stop_before_start_cancels() -> None:
    start = np.radians([1.0, -1.0, 0.5, 0.0, 2.0])
    wave = WaveMotion(A3, 1.0, 0.0, start_time=5.0, start_positions=start)
    assert wave.stop(4.0) == 5.0
    for t in (0.0, 5.0, 8.0):
        np.testing.assert_allclose(wave.sample(t).positions, start)
        np.testing.assert_allclose(wave.sample(t).velocities, 0.0)
    assert wave.is_finished(5.0)


def test_wave_blends_from_start_positions() -> None:
    start = np.radians([4.0, -4.5, 2.0, 0.0, -1.0])
    wave = WaveMotion(A3, 1.0, math.pi / 3, cycles=5, start_time=1.0, start_positions=start)
    np.testing.assert_allclose(wave.sample(1.0).positions, start)
    np.testing.assert_allclose(wave.sample(0.0).positions, start)
    assert_smooth(wave, 0.8, 6.2)
    reference = WaveMotion(A3, 1.0, math.pi / 3, cycles=5, start_time=1.0)
    for t in (2.0, 2.37, 3.5):  # after the ramp the start positions are forgotten
        np.testing.assert_allclose(wave.sample(t).positions, reference.sample(t).positions,
                                   atol=1e-15)
    _, p, _, _ = samples(wave, 1.0, 6.0, 1e-3)
    assert np.max(np.abs(p)) <= LIMIT + 1e-12


def test_wave_zero_amplitude_comes_to_rest() -> None:
    start = np.radians([2.0, 1.0, 0.0, -1.0, -2.0])
    wave = WaveMotion(0.0, 1.0, 0.0, cycles=1, start_time=0.0, start_positions=start)
    assert wave.end_time == pytest.approx(1.0)
    assert_smooth(wave, -0.1, 1.2)
    np.testing.assert_allclose(wave.sample(1.0).positions, 0.0, atol=1e-15)


def test_wave_custom_ramp_time_and_short_motion() -> None:
    wave = WaveMotion(A3, 1.0, 0.0, cycles=10, ramp_time=0.25)
    assert wave.ramp_time == 0.25
    assert abs(wave.sample(0.5).positions[0]) == pytest.approx(0.0, abs=1e-12)
    assert wave.sample(0.25 + 0.0).positions[0] == pytest.approx(A3 * math.sin(math.pi / 2))
    short = WaveMotion(A3, 1.0, 0.0, cycles=1)
    assert short.ramp_time == pytest.approx(0.5)
    assert_smooth(short, -0.1, 1.1)


@pytest.mark.parametrize(
    ('kwargs', 'field'),
    [
        ({'amplitude_rad': math.radians(4.6)}, 'amplitude_rad'),
        ({'amplitude_rad': -0.01}, 'amplitude_rad'),
        ({'amplitude_rad': math.nan}, 'amplitude_rad'),
        ({'frequency_hz': 0.0}, 'frequency_hz'),
        ({'frequency_hz': -1.0}, 'frequency_hz'),
        ({'frequency_hz': 2.5}, 'frequency_hz'),
        ({'frequency_hz': math.inf}, 'frequency_hz'),
        ({'phase_shift_rad': math.nan}, 'phase_shift_rad'),
        ({'cycles': -1}, 'cycles'),
        ({'cycles': math.inf}, 'cycles'),
        ({'start_time': math.nan}, 'start_time'),
        ({'start_positions': [0.0] * 4}, 'start_positions'),
        ({'start_positions': [0.0, math.nan, 0, 0, 0]}, 'start_positions[1]'),
        ({'start_positions': [0.0, 0.0, 0.0, 0.0, 0.08]}, 'start_positions[4]'),
        ({'ramp_time': 0.0}, 'ramp_time'),
        ({'position_limit_rad': -1.0}, 'position_limit_rad'),
        ({'max_frequency_hz': 0.0}, 'max_frequency_hz'),
        ({'amplitude_rad': 0.05, 'position_limit_rad': 0.04}, 'amplitude_rad'),
    ],
)
def test_wave_validation(kwargs: dict, field: str) -> None:
    args = {'amplitude_rad': A3, 'frequency_hz': 1.0} | kwargs
    with pytest.raises(TrajectoryError) as info:
        WaveMotion(**args)
    assert str(info.value).startswith(field)
    assert isinstance(info.value, ValueError)


def test_wave_higher_frequency_allowed_when_configured() -> None:
    wave = WaveMotion(A3, 4.0, max_frequency_hz=5.0)
    assert wave.frequency_hz == 4.0


@settings(max_examples=60, deadline=None)
@given(
    amplitude=st.floats(0.0, LIMIT),
    frequency=st.floats(0.05, 2.0),
    phase=st.floats(-math.pi, math.pi),
    cycles=st.one_of(st.just(0.0), st.floats(0.2, 6.0)),
    start=st.lists(st.floats(-LIMIT, LIMIT), min_size=5, max_size=5),
    stop_fraction=st.one_of(st.none(), st.floats(0.0, 1.5)),
    ramp=st.one_of(st.none(), st.floats(0.05, 3.0)),
)
def test_wave_never_leaves_range(amplitude, frequency, phase, cycles, start, stop_fraction,
                                 ramp) -> None:
    wave = WaveMotion(amplitude, frequency, phase, cycles, start_time=0.3,
                      start_positions=start, ramp_time=ramp)
    horizon = (cycles or 3.0) / frequency
    if stop_fraction is not None:
        wave.stop(0.3 + stop_fraction * horizon)
    end = wave.end_time if wave.end_time is not None else 0.3 + horizon
    times = np.linspace(0.0, end + 0.5, 1500)
    p = np.array([wave.sample(float(t)).positions for t in times])
    assert np.max(np.abs(p)) <= LIMIT + 1e-12
    assert np.max(np.abs(p)) <= max(amplitude, max(abs(x) for x in start)) + 1e-12
    if wave.end_time is not None:
        np.testing.assert_allclose(wave.sample(wave.end_time + 1.0).velocities, 0.0)


# ----------------------------------------------------------------------------- setpoint


def test_setpoint_reaches_target_and_holds() -> None:
    start = np.radians([0.0, 1.0, -2.0, 3.0, 0.0])
    target = np.radians([2.0, -1.0, -2.0, 0.0, 4.0])
    move = SetpointMove(start, np.zeros(5), target, start_time=1.0, duration=0.8)
    assert move.end_time == pytest.approx(1.8)
    np.testing.assert_allclose(move.sample(1.0).positions, start)
    np.testing.assert_allclose(move.sample(0.0).positions, start)
    for t in (1.8, 2.0, 100.0):
        point = move.sample(t)
        np.testing.assert_allclose(point.positions, target)
        np.testing.assert_allclose(point.velocities, 0.0)
        np.testing.assert_allclose(point.accelerations, 0.0)
    np.testing.assert_allclose(move.sample(1.8 - 1e-9).velocities, 0.0, atol=1e-6)
    assert_smooth(move, 0.9, 2.0)
    assert move.is_finished(1.8)
    assert not move.is_finished(1.79)


def test_setpoint_matches_start_velocity() -> None:
    v0 = np.array([0.02, -0.03, 0.0, 0.05, -0.01])
    move = SetpointMove(np.zeros(5), v0, np.full(5, 0.01), start_time=0.0, duration=1.0)
    np.testing.assert_allclose(move.sample(0.0).velocities, v0)
    np.testing.assert_allclose(move.sample(0.0).accelerations, 0.0, atol=1e-12)
    assert_smooth(move, 0.0, 1.2)


def test_setpoint_duration_from_max_velocity() -> None:
    target = np.radians([4.0, 0.0, 0.0, 0.0, -4.0])
    move = SetpointMove(np.zeros(5), np.zeros(5), target, 0.0, max_velocity=0.1)
    _, _, v, _ = samples(move, 0.0, move.end_time, 1e-3)
    assert np.max(np.abs(v)) == pytest.approx(0.1, rel=1e-3)
    tiny = SetpointMove(np.zeros(5), np.zeros(5), np.full(5, 1e-6), 0.0)
    assert tiny.duration == MIN_MOVE_DURATION_S


def test_setpoint_validation() -> None:
    ok = {'start_positions': np.zeros(5), 'start_velocities': np.zeros(5),
          'target_positions': np.zeros(5), 'start_time': 0.0}
    for field, value in [
        ('start_positions', [0.0] * 3),
        ('start_velocities', [math.nan] * 5),
        ('target_positions', [0.0, 0.0, 0.1, 0.0, 0.0]),
        ('start_positions', [0.0, -0.1, 0.0, 0.0, 0.0]),
        ('start_time', math.inf),
        ('duration', 0.0),
        ('duration', -1.0),
        ('max_velocity', 0.0),
    ]:
        with pytest.raises(TrajectoryError) as info:
            SetpointMove(**(ok | {field: value}))
        assert str(info.value).startswith(field), (field, info.value)


def test_setpoint_overshoot_beyond_range_is_refused() -> None:
    near = np.full(5, math.radians(4.0))
    with pytest.raises(TrajectoryError, match=r'target_positions.*beyond the joint range'):
        SetpointMove(near, np.full(5, 0.5), near, 0.0, duration=1.0)


def test_hold() -> None:
    hold = Hold(np.full(5, 0.01))
    assert hold.is_finished(0.0)
    np.testing.assert_allclose(hold.sample(3.0).positions, 0.01)
    with pytest.raises(TrajectoryError, match='positions'):
        Hold(np.full(5, 0.1))


# ----------------------------------------------------------------------------- waypoints


STATE = TrajectoryPoint(np.radians([1.0, 0.0, -1.0, 0.5, 0.0]),
                        np.array([0.01, 0.0, -0.02, 0.0, 0.03]),
                        np.array([0.1, 0.0, 0.0, -0.2, 0.0]))


def test_waypoints_linear() -> None:
    p1 = np.radians([2.0, 1.0, 0.0, -1.0, 3.0])
    p2 = np.radians([-2.0, 1.0, 0.0, 1.0, 0.0])
    traj = WaypointTrajectory([Waypoint(1.0, p1), Waypoint(3.0, p2)], 10.0, STATE)
    assert traj.end_time == 13.0
    np.testing.assert_allclose(traj.sample(10.0).positions, STATE.positions)
    np.testing.assert_allclose(traj.sample(11.0).positions, p1)
    np.testing.assert_allclose(traj.sample(10.5).positions, (STATE.positions + p1) / 2)
    np.testing.assert_allclose(traj.sample(12.0).positions, (p1 + p2) / 2)
    np.testing.assert_allclose(traj.sample(12.0).velocities, (p2 - p1) / 2.0)
    np.testing.assert_allclose(traj.sample(12.0).accelerations, 0.0)
    np.testing.assert_allclose(traj.sample(10.2).velocities, p1 - STATE.positions)


def test_waypoints_cubic_hermite() -> None:
    p1, v1 = np.radians([2.0, 1.0, 0.0, -1.0, 3.0]), np.array([0.01, 0.0, 0.02, -0.01, 0.0])
    p2, v2 = np.radians([0.0, 1.0, 0.5, 1.0, 0.0]), np.zeros(5)
    traj = WaypointTrajectory([Waypoint(1.0, p1, v1), Waypoint(2.5, p2, v2)], 0.0, STATE)
    np.testing.assert_allclose(traj.sample(0.0).velocities, STATE.velocities)
    for t, p, v in ((1.0, p1, v1), (1.0 - 1e-9, p1, v1), (2.5 - 1e-9, p2, v2)):
        np.testing.assert_allclose(traj.sample(t).positions, p, atol=1e-9)
        np.testing.assert_allclose(traj.sample(t).velocities, v, atol=1e-6)
    # C¹: no step in position or velocity at the knots (acceleration may step).
    assert_smooth(traj, 0.0, 2.5 - 1e-4, c2=False)


def test_waypoints_quintic() -> None:
    p1 = np.radians([2.0, 1.0, 0.0, -1.0, 3.0])
    v1, a1 = np.full(5, 0.01), np.full(5, -0.05)
    p2 = np.radians([0.0, 1.0, 0.5, 1.0, 0.0])
    traj = WaypointTrajectory(
        [Waypoint(1.0, p1, v1, a1), Waypoint(2.0, p2, np.zeros(5), np.zeros(5))], 0.0, STATE
    )
    start = traj.sample(0.0)
    np.testing.assert_allclose(start.positions, STATE.positions)
    np.testing.assert_allclose(start.velocities, STATE.velocities)
    np.testing.assert_allclose(start.accelerations, STATE.accelerations)
    for t in (1.0, 1.0 - 1e-9):
        point = traj.sample(t)
        np.testing.assert_allclose(point.positions, p1, atol=1e-9)
        np.testing.assert_allclose(point.velocities, v1, atol=1e-6)
        np.testing.assert_allclose(point.accelerations, a1, atol=1e-5)
    assert_smooth(traj, 0.0, 2.0 - 1e-4)


def test_waypoints_before_start_and_after_end() -> None:
    p1 = np.radians([2.0, 1.0, 0.0, -1.0, 3.0])
    traj = WaypointTrajectory([Waypoint(1.0, p1, np.full(5, 0.02))], 5.0, STATE)
    before = traj.sample(4.0)
    np.testing.assert_allclose(before.positions, STATE.positions)
    np.testing.assert_allclose(before.velocities, 0.0)
    for t in (6.0, 7.0):
        after = traj.sample(t)
        np.testing.assert_allclose(after.positions, p1)
        np.testing.assert_allclose(after.velocities, 0.0)
        np.testing.assert_allclose(after.accelerations, 0.0)
    assert traj.is_finished(6.0)
    assert not traj.is_finished(5.999)


def test_waypoints_first_point_at_zero_replaces_start_state() -> None:
    p0, p1 = np.radians([1.0] * 5), np.radians([2.0] * 5)
    traj = WaypointTrajectory([Waypoint(0.0, p0), Waypoint(1.0, p1)], 0.0, STATE)
    np.testing.assert_allclose(traj.sample(0.0).positions, p0)
    np.testing.assert_allclose(traj.sample(0.5).positions, (p0 + p1) / 2)


@pytest.mark.parametrize(
    ('points', 'field'),
    [
        ([], 'points'),
        ([Waypoint(1.0, [0.0] * 4)], 'points[0].positions'),
        ([Waypoint(1.0, [0.0, math.nan, 0, 0, 0])], 'points[0].positions[1]'),
        ([Waypoint(1.0, [0.0, 0.0, 0.09, 0, 0])], 'points[0].positions[2]'),
        ([Waypoint(1.0, [0.0] * 5), Waypoint(1.0, [0.0] * 5)], 'points[1].time_from_start'),
        ([Waypoint(2.0, [0.0] * 5), Waypoint(1.0, [0.0] * 5)], 'points[1].time_from_start'),
        ([Waypoint(-1.0, [0.0] * 5)], 'points[0].time_from_start'),
        ([Waypoint(math.nan, [0.0] * 5)], 'points[0].time_from_start'),
        ([Waypoint(1.0, [0.0] * 5, [0.0] * 5), Waypoint(2.0, [0.0] * 5)], 'points[1].velocities'),
        ([Waypoint(1.0, [0.0] * 5, [0.0] * 5, [0.0] * 5), Waypoint(2.0, [0.0] * 5, [0.0] * 5)],
         'points[1].accelerations'),
        ([Waypoint(1.0, [0.0] * 5, None, [0.0] * 5)], 'points[0].accelerations'),
        ([Waypoint(1.0, [0.0] * 5, [0.0] * 6)], 'points[0].velocities'),
        ([Waypoint(1.0, [0.0] * 5, [0.0] * 5, [math.inf] * 5)], 'points[0].accelerations[0]'),
        # In-range knots whose cubic overshoots the range between them.
        ([Waypoint(1.0, [0.07] * 5, [1.0] * 5)], 'points[0].positions'),
    ],
)
def test_waypoint_validation(points: list[Waypoint], field: str) -> None:
    with pytest.raises(TrajectoryError) as info:
        WaypointTrajectory(points, 0.0, TrajectoryPoint.at_rest(np.zeros(5)))
    assert str(info.value).startswith(field), info.value


def test_waypoint_start_state_validation() -> None:
    with pytest.raises(TrajectoryError, match=r'start_state\.positions'):
        WaypointTrajectory([Waypoint(1.0, [0.0] * 5)], 0.0,
                           TrajectoryPoint.at_rest(np.full(5, 0.1)))
    with pytest.raises(TrajectoryError, match='start_time'):
        WaypointTrajectory([Waypoint(1.0, [0.0] * 5)], math.nan, STATE)
    with pytest.raises(TrajectoryError, match='positions'):
        TrajectoryPoint([0.0] * 3, [0.0] * 5, [0.0] * 5)


# --------------------------------------------------------------------------------- stop


def test_stop_from_moving_state_decelerates_and_holds() -> None:
    wave = WaveMotion(A3, 1.0, 0.0)
    t = 2.05  # swinging fast through straight; the range does not bind the stop
    state = wave.sample(t)
    assert np.max(np.abs(state.velocities)) > 0.3
    stop = stop_from(state, t, max_deceleration=2.0)
    np.testing.assert_allclose(stop.sample(t).positions, state.positions)
    np.testing.assert_allclose(stop.sample(t).velocities, state.velocities)
    end = stop.end_time
    _, p, v, a = samples(stop, t, end, 1e-4)
    assert np.max(np.abs(a)) <= 2.0 * (1 + 1e-3)
    assert np.max(np.abs(a)) >= 2.0 * 0.99  # and uses it: the shortest such stop
    # Each joint decelerates monotonically: velocity never changes sign or grows.
    for k in range(5):
        assert np.all(v[:, k] * state.velocities[k] >= -1e-12)
        assert np.max(np.abs(v[:, k])) <= abs(state.velocities[k]) + 1e-12
    assert_smooth(stop, t, end + 0.5)
    held = stop.sample(end + 3.0)
    np.testing.assert_allclose(held.velocities, 0.0)
    np.testing.assert_allclose(held.positions, p[-1], atol=1e-6)
    assert np.max(np.abs(p)) <= LIMIT


def test_stop_from_rest_holds_immediately() -> None:
    state = TrajectoryPoint.at_rest(np.radians([1.0, 2.0, 3.0, 4.0, -4.5]))
    stop = stop_from(state, 2.0)
    assert stop.duration == MIN_MOVE_DURATION_S
    np.testing.assert_allclose(stop.sample(5.0).positions, state.positions)


def test_stop_from_near_limit_shortens_rather_than_overshoots() -> None:
    state = TrajectoryPoint(np.zeros(5), np.full(5, 0.4), np.zeros(5))
    relaxed = stop_from(state, 0.0, max_deceleration=1.0)  # would travel 0.12 rad
    assert relaxed.duration < 1.5 * 0.4 / 1.0
    assert np.max(np.abs(relaxed.target_positions)) <= LIMIT + 1e-12


def test_stop_from_near_limit_never_leaves_range() -> None:
    p = np.radians([4.4, -4.4, 4.5, 4.49, 0.0])
    v = np.array([0.3, -0.3, 0.2, 0.5, 0.3])
    stop = stop_from(TrajectoryPoint(p, v, np.zeros(5)), 0.0, max_deceleration=0.5)
    _, positions, velocities, _ = samples(stop, 0.0, stop.end_time + 0.1, 1e-4)
    assert np.max(np.abs(positions)) <= LIMIT + 1e-12
    assert stop.duration >= MIN_MOVE_DURATION_S
    np.testing.assert_allclose(velocities[-1], 0.0)


def test_stop_from_clamps_noisy_positions_into_range() -> None:
    state = TrajectoryPoint.at_rest(np.full(5, LIMIT + 1e-4))
    stop = stop_from(state, 0.0)
    np.testing.assert_allclose(stop.sample(1.0).positions, LIMIT)


def test_stop_from_validation() -> None:
    with pytest.raises(TrajectoryError, match='max_deceleration'):
        stop_from(STATE, 0.0, max_deceleration=0.0)
    with pytest.raises(TrajectoryError, match=r'^t:'):
        stop_from(STATE, math.nan)
