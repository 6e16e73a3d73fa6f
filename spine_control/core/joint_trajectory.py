"""joint_trajectory_controller (JTC) semantics, ROS-free: waypoint trajectories, the time
shift of a trajectory stamped in the past or the future, and chaining two trajectories.

:class:`WaypointTrajectory` follows the sampling contract of
:mod:`spine_control.core.trajectory`, with the same input checks
(:mod:`~spine_control.core.trajectory_checks`) and quintic segments
(:mod:`~spine_control.core.splines`); :func:`schedule_waypoints` is what the
trajectory_generator node does with a ``joint_trajectory`` message once it has turned it into
:class:`Waypoint` s. Times are absolute seconds on the caller's clock.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from spine_control.core.errors import MessageError, TrajectoryError
from spine_control.core.params import N_JOINTS
from spine_control.core.splines import evaluate_quintic, quintic_coefficients
from spine_control.core.trajectory import (
    DEFAULT_POSITION_LIMIT_RAD,
    FloatArray,
    Hold,
    Trajectory,
    TrajectoryPoint,
)
from spine_control.core.trajectory_checks import (
    check_number,
    check_polynomial_range,
    check_position_limit,
    check_range,
    check_vector,
)

SAME_POSITION_RAD = 1e-6
"""A first point at time_from_start 0 may differ from the current reference by this, rad."""


class ChainedTrajectory(Trajectory):
    """``first`` before ``switch_time`` (s), ``second`` from then on.

    The caller builds ``second`` from ``first.sample(switch_time)`` so the join is continuous.
    """

    def __init__(self, first: Trajectory, second: Trajectory, switch_time: float) -> None:
        self.first = first
        self.second = second
        self.switch_time = float(switch_time)

    @property
    def end_time(self) -> float | None:
        return self.second.end_time

    def sample(self, t: float) -> TrajectoryPoint:
        return self.first.sample(t) if t < self.switch_time else self.second.sample(t)


def _cubic_coefficients(
    p0: FloatArray, v0: FloatArray, p1: FloatArray, v1: FloatArray, duration: float
) -> FloatArray:
    t = duration
    c2 = (3.0 * (p1 - p0) - (2.0 * v0 + v1) * t) / t**2
    c3 = (2.0 * (p0 - p1) + (v0 + v1) * t) / t**3
    zero = np.zeros_like(p0)
    return np.vstack([p0, v0, c2, c3, zero, zero])


def _linear_coefficients(p0: FloatArray, p1: FloatArray, duration: float) -> FloatArray:
    zero = np.zeros_like(p0)
    return np.vstack([p0, (p1 - p0) / duration, zero, zero, zero, zero])


@dataclass(frozen=True)
class Waypoint:
    """One point of a :class:`WaypointTrajectory` (like trajectory_msgs/JointTrajectoryPoint).

    Attributes:
        time_from_start: s after the trajectory's start time, >= 0.
        positions: rad, (5,).
        velocities: rad/s, (5,) or None.
        accelerations: rad/s², (5,) or None (requires velocities).
    """

    time_from_start: float
    positions: ArrayLike
    velocities: ArrayLike | None = None
    accelerations: ArrayLike | None = None


class WaypointTrajectory(Trajectory):
    """Waypoints interpolated with joint_trajectory_controller semantics.

    The first segment runs from ``start_state`` at ``start_time`` to the first point. The
    fields given decide the spline, the same for every segment (all points must give the same
    fields): positions only → linear (velocity = the segment's slope, zero acceleration);
    positions + velocities → cubic Hermite; + accelerations → quintic. ``start_state``
    supplies the start velocity/acceleration. A first point at ``time_from_start == 0``
    replaces the start state (no first segment). Before ``start_time`` the start positions
    are held at rest; at and after the last point its positions are held at rest.

    Args:
        points: at least one :class:`Waypoint`; strictly increasing ``time_from_start``.
        start_time: s.
        start_state: the current reference state; positions within range.
        position_limit_rad: joint range, rad, > 0.

    Raises:
        TrajectoryError: naming ``points[i].<field>`` (or ``start_state``) for NaN/inf, wrong
            lengths, inconsistent fields, non-increasing times, positions beyond the range,
            or splines that overshoot the range between points.
    """

    def __init__(
        self,
        points: Sequence[Waypoint],
        start_time: float,
        start_state: TrajectoryPoint,
        *,
        position_limit_rad: float = DEFAULT_POSITION_LIMIT_RAD,
    ) -> None:
        limit = check_position_limit(position_limit_rad)
        self._t0 = check_number('start_time', start_time)
        if not isinstance(start_state, TrajectoryPoint):
            raise TrajectoryError(f'start_state: expected a TrajectoryPoint, got {start_state!r}')
        check_range('start_state.positions', start_state.positions, limit)
        if len(points) == 0:
            raise TrajectoryError('points: at least one point is required')
        has_velocities = points[0].velocities is not None
        has_accelerations = points[0].accelerations is not None

        times: list[float] = []
        states: list[TrajectoryPoint] = []
        zero = np.zeros(N_JOINTS)
        for i, point in enumerate(points):
            name = f'points[{i}]'
            t = check_number(f'{name}.time_from_start', point.time_from_start, minimum=0.0)
            if times and t <= times[-1]:
                raise TrajectoryError(
                    f'{name}.time_from_start: must be > the previous point\'s {times[-1]}, got {t}'
                )
            if (point.velocities is not None) != has_velocities:
                raise TrajectoryError(
                    f'{name}.velocities: every point must give velocities or none'
                )
            if (point.accelerations is not None) != has_accelerations:
                raise TrajectoryError(
                    f'{name}.accelerations: every point must give accelerations or none'
                )
            if has_accelerations and not has_velocities:
                raise TrajectoryError(f'{name}.accelerations: given without velocities')
            p = check_vector(f'{name}.positions', point.positions)
            check_range(f'{name}.positions', p, limit)
            v = check_vector(f'{name}.velocities', point.velocities) if has_velocities else zero
            a = (check_vector(f'{name}.accelerations', point.accelerations)
                 if has_accelerations else zero)
            times.append(t)
            states.append(TrajectoryPoint(p, v, a))

        if times[0] > 0.0:
            times.insert(0, 0.0)
            states.insert(0, start_state)
        self._times = np.array(times)
        self._states = states
        self._segments: list[FloatArray] = []
        for i in range(len(times) - 1):
            a, b, dt = states[i], states[i + 1], times[i + 1] - times[i]
            if has_accelerations:
                c = quintic_coefficients(
                    a.positions, a.velocities, a.accelerations,
                    b.positions, b.velocities, b.accelerations, dt,
                )
            elif has_velocities:
                c = _cubic_coefficients(a.positions, a.velocities, b.positions, b.velocities, dt)
            else:
                c = _linear_coefficients(a.positions, b.positions, dt)
            point_index = i + len(points) - (len(times) - 1)
            check_polynomial_range(f'points[{point_index}].positions', c, dt, limit)
            self._segments.append(c)
        self._before = TrajectoryPoint.at_rest(start_state.positions)
        self._after = TrajectoryPoint.at_rest(states[-1].positions)

    @property
    def start_time(self) -> float:
        """s."""
        return self._t0

    @property
    def end_time(self) -> float:
        return self._t0 + float(self._times[-1])

    def sample(self, t: float) -> TrajectoryPoint:
        tau = t - self._t0
        if tau < 0.0:
            return self._before
        if tau >= self._times[-1]:
            return self._after
        i = int(np.searchsorted(self._times, tau, side='right')) - 1
        return TrajectoryPoint(*evaluate_quintic(self._segments[i], tau - float(self._times[i])))


def schedule_waypoints(
    points: Sequence[Waypoint],
    start: float,
    now: float,
    current: TrajectoryPoint,
    active: Trajectory | None,
    *,
    position_limit_rad: float = DEFAULT_POSITION_LIMIT_RAD,
) -> tuple[Trajectory, int, float]:
    """The trajectory of ``points`` starting at ``start`` (s), JTC style, at time ``now``.

    A past ``start`` drops the points already due and shifts the rest to start now; a future
    one lets ``active`` (or, without one, a hold at ``current``) run until then. A first
    point at ``time_from_start`` 0 must equal ``current`` (it would make the reference jump).

    Returns:
        The trajectory, the number of waypoints kept and the start time used (s).

    Raises:
        MessageError: the whole trajectory lies in the past, or the first point jumps.
        TrajectoryError: the waypoints are refused (:class:`WaypointTrajectory`).
    """
    kept = list(points)
    if start < now:
        kept = [dataclasses.replace(point, time_from_start=start + point.time_from_start - now)
                for point in kept if start + point.time_from_start > now]
        if not kept:
            raise MessageError('header.stamp: the whole trajectory lies in the past')
        start = now
    first = kept[0]
    if first.time_from_start <= 0.0 and np.max(
            np.abs(np.asarray(first.positions) - current.positions)) > SAME_POSITION_RAD:
        raise MessageError(
            'points[0].time_from_start: 0 with positions away from the current reference '
            'would make the reference jump'
        )
    trajectory: Trajectory = WaypointTrajectory(
        kept, start, current, position_limit_rad=position_limit_rad
    )
    if start > now:
        before = active if active is not None else Hold(
            current.positions, position_limit_rad=position_limit_rad
        )
        trajectory = ChainedTrajectory(before, trajectory, start)
    return trajectory, len(kept), start
