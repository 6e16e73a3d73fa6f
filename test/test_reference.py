"""The joint controller's reference handling (core.reference), without ROS."""

from __future__ import annotations

import pytest

from spine_control.core.reference import (
    DEFAULT_PERIOD_S,
    MAX_EXTRAPOLATION_S,
    LoopPeriod,
    ReferenceTrack,
    ReferenceWait,
    clock_mismatch,
    wait_s,
)


def test_acceleration_is_the_velocity_difference_over_the_stamps():
    track = ReferenceTrack(2)
    track.update((0.0, 0.0), (0.1, 0.2), 10.0)
    assert track.acceleration == (0.0, 0.0)  # one reference: nothing to difference
    track.update((0.0, 0.0), (0.2, 0.0), 10.002)
    assert track.acceleration == pytest.approx((50.0, -100.0))
    track.update((0.0, 0.0), (0.3, 0.0), 10.002)  # same stamp: the estimate stays
    assert track.acceleration == pytest.approx((50.0, -100.0))
    track.update((0.0, 0.0), (0.3, 0.0), 10.5)  # too far apart: no estimate
    assert track.acceleration == (0.0, 0.0)
    track.update((0.0, 0.0), (), 10.501)  # no velocity = zero velocity
    assert track.velocity == (0.0, 0.0)


def test_the_reference_is_extrapolated_by_at_most_the_clamp():
    track = ReferenceTrack(1)
    track.update((1.0,), (2.0,), 10.0)
    track.update((1.0,), (2.0,), 10.001)
    position, velocity, acceleration = track.at(10.011, stale=False)
    assert position == pytest.approx([1.0 + 2.0 * 0.01])
    assert velocity == pytest.approx([2.0]) and acceleration == pytest.approx((0.0,))
    position, _, _ = track.at(20.0, stale=False)
    assert position == pytest.approx([1.0 + 2.0 * MAX_EXTRAPOLATION_S])
    position, _, _ = track.at(0.0, stale=False)
    assert position == pytest.approx([1.0 - 2.0 * MAX_EXTRAPOLATION_S])
    assert track.at(10.011, stale=True) == ((1.0,), (0.0,), (0.0,))


def test_the_first_measured_position_is_held_until_a_reference_arrives():
    track = ReferenceTrack(2)
    track.hold((0.1, 0.2), 5.0)
    track.hold((0.3, 0.4), 6.0)  # only the first
    position, velocity, acceleration = track.at(6.0, stale=True)
    assert list(position) == [0.1, 0.2] and list(velocity) == list(acceleration) == [0.0, 0.0]
    assert not track.from_generator
    track.update((0.5, 0.5), (0.0, 0.0), 7.0)
    track.hold((0.3, 0.4), 8.0)
    assert track.position == (0.5, 0.5)


def test_a_state_is_behind_its_reference_by_a_whole_reference_period():
    track = ReferenceTrack(1)
    track.update((0.0,), (0.0,), 10.000)
    assert not track.is_behind(10.004, stale=False)  # no period known yet
    track.update((0.0,), (0.0,), 10.002)
    assert not track.is_behind(10.003, stale=False)
    assert track.is_behind(10.004, stale=False)
    assert not track.is_behind(10.004, stale=True)


def test_a_held_state_is_released_or_given_up_after_its_wait():
    wait: ReferenceWait[str] = ReferenceWait()
    assert wait.pending is None and not wait.overdue(100.0, 0.05)
    wait.hold('state', 1.0)
    assert wait.pending == 'state'
    assert not wait.overdue(1.02, 0.05)
    assert wait.overdue(1.026, 0.05)  # half of input_timeout_s
    assert wait.release() == 'state' and wait.timeouts == 0 and wait.pending is None
    wait.hold('later', 2.0)
    assert wait.give_up() == 'later' and wait.timeouts == 1
    assert wait_s(0.05) == pytest.approx(0.025) and wait_s(1.0) == pytest.approx(0.1)


def test_the_loop_period_is_the_median_of_recent_state_gaps():
    period = LoopPeriod()
    assert period.period_s == DEFAULT_PERIOD_S
    for stamp in (1.0, 1.002, 1.004, 1.0045, 1.0065, 2.0):  # 2.0: a pause, not a period
        period.note(stamp)
    assert period.period_s == pytest.approx(0.002)
    assert period.last_stamp_s == 2.0


def test_a_clock_mismatch_names_the_fix():
    assert clock_mismatch(100.0, 100.5, on_sim_time=False) == ''
    assert clock_mismatch(100.0, 105.0, on_sim_time=False) == ''
    text = clock_mismatch(5.0, 1_700_000_000.0, on_sim_time=False)
    assert 'another clock' in text and 'use_sim_time:=true' in text
    assert 'sim_plant paced' in clock_mismatch(1_700_000_000.0, 5.0, on_sim_time=True)
