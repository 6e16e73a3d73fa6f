"""The trajectory generator's checks (core.motion_commands), without ROS."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spine_control.core.errors import MessageError
from spine_control.core.motion_commands import (
    BACKWARD_RUN,
    StateStampFilter,
    check_joint_positions,
    check_motion_command,
)

LIMIT = math.radians(4.5)
NAMES = ('joint_1', 'joint_2', 'joint_3')


@pytest.mark.parametrize(('values', 'field'), [
    ([-0.01, 1.0, 0.0, 0.0], r'data\[0\] \(amplitude_rad\): must be >= 0'),
    ([0.1, 1.0, 0.0, 0.0], r'data\[0\] \(amplitude_rad\): 5.730 deg is beyond'),
    ([0.05, 1.0, 0.0, -1.0], r'data\[3\] \(cycles\)'),
    ([0.05, 0.0, 0.0, 0.0], r'data\[1\] \(frequency_hz\): must be in \(0, 2\] Hz'),
    ([0.05, 2.5, 0.0, 0.0], r'data\[1\] \(frequency_hz\)'),
])
def test_a_bad_motion_command_is_refused_naming_the_element(values, field):
    with pytest.raises(MessageError, match=field):
        check_motion_command(values, LIMIT, 2.0)


def test_good_motion_commands_pass():
    check_motion_command([0.05, 2.0, 1.0, 3.0], LIMIT, 2.0)
    check_motion_command([0.0, 0.0, 0.0, 0.0], LIMIT, 2.0)  # amplitude 0: come to rest


def test_a_joint_beyond_the_range_is_named_in_the_messages_order():
    positions = np.array([0.0, math.nan, 0.1])
    check_joint_positions(positions, 'position', ['joint_1'], NAMES, LIMIT)
    with pytest.raises(MessageError, match=r'position\[1\] \(joint_3\): 5.730 deg is beyond'):
        check_joint_positions(positions, 'position', ['joint_1', 'joint_3'], NAMES, LIMIT)


def test_a_reference_once_per_period_of_state_stamps():
    stamps = StateStampFilter(2_000_000)
    assert stamps.publish_at(10_000_000, None)
    assert not stamps.publish_at(11_000_000, 10_000_000)
    assert stamps.publish_at(11_999_500, 10_000_000)  # within the tolerance


def test_states_behind_are_refused_unless_a_rising_run_says_restarted_plant():
    stamps = StateStampFilter(2_000_000)
    with pytest.raises(MessageError, match='behind the reference time'):
        stamps.publish_at(0, 10_000_000)
    assert stamps.publish_at(12_000_000, 10_000_000)  # the plant's own: run reset
    for k in range(1, BACKWARD_RUN):
        with pytest.raises(MessageError):
            stamps.publish_at(k * 1000, 12_000_000)
    assert stamps.publish_at(BACKWARD_RUN * 1000, 12_000_000)
