"""JTC semantics (core.joint_trajectory): the time shift, the first-point check, chaining."""

from __future__ import annotations

import numpy as np
import pytest

from spine_control.core.errors import MessageError
from spine_control.core.joint_trajectory import (
    ChainedTrajectory,
    Waypoint,
    WaypointTrajectory,
    schedule_waypoints,
)
from spine_control.core.trajectory import Hold, TrajectoryPoint

REST = TrajectoryPoint.at_rest(np.zeros(5))
P1 = np.full(5, 0.01)
P2 = np.full(5, 0.02)


def test_a_trajectory_starting_now_runs_as_given():
    trajectory, count, start = schedule_waypoints(
        [Waypoint(1.0, P1), Waypoint(2.0, P2)], 10.0, 10.0, REST, None)
    assert isinstance(trajectory, WaypointTrajectory) and count == 2 and start == 10.0
    np.testing.assert_allclose(trajectory.sample(11.0).positions, P1)
    assert trajectory.end_time == pytest.approx(12.0)


def test_a_past_stamp_drops_the_points_already_due_and_starts_now():
    trajectory, count, start = schedule_waypoints(
        [Waypoint(1.0, P1), Waypoint(2.0, P2)], 10.0, 11.5, REST, None)
    assert count == 1 and start == 11.5
    assert trajectory.end_time == pytest.approx(12.0)  # the second point keeps its time
    np.testing.assert_allclose(trajectory.sample(12.0).positions, P2)
    with pytest.raises(MessageError, match=r'header\.stamp: the whole trajectory lies in the past'):
        schedule_waypoints([Waypoint(1.0, P1)], 10.0, 11.5, REST, None)


def test_a_future_stamp_lets_the_current_motion_run_until_then():
    trajectory, _, start = schedule_waypoints([Waypoint(1.0, P1)], 20.0, 10.0, REST, None)
    assert isinstance(trajectory, ChainedTrajectory) and start == 20.0
    assert isinstance(trajectory.first, Hold) and trajectory.switch_time == 20.0
    active = Hold(P2)
    trajectory, _, _ = schedule_waypoints([Waypoint(1.0, P2)], 20.0, 10.0,
                                          TrajectoryPoint.at_rest(P2), active)
    assert trajectory.first is active


def test_a_first_point_at_zero_must_be_the_current_reference():
    with pytest.raises(MessageError, match=r'points\[0\].time_from_start: 0 with positions'):
        schedule_waypoints([Waypoint(0.0, P1), Waypoint(1.0, P2)], 10.0, 10.0, REST, None)
    _, count, _ = schedule_waypoints(
        [Waypoint(0.0, np.zeros(5)), Waypoint(1.0, P2)], 10.0, 10.0, REST, None)
    assert count == 2


def test_a_chained_trajectory_switches_at_its_time():
    chained = ChainedTrajectory(Hold(P1), Hold(P2), 5.0)
    np.testing.assert_allclose(chained.sample(4.999).positions, P1)
    np.testing.assert_allclose(chained.sample(5.0).positions, P2)
    assert chained.end_time == Hold(P2).end_time
