"""core.coil_commands: the check of a coil_current_command's set-points."""

import math

import pytest

from spine_control.core.coil_commands import coil_currents
from spine_control.core.errors import MessageError


def test_ten_non_negative_finite_currents_are_returned_as_floats() -> None:
    assert coil_currents([0, 1, 2, 3, 4, 5, 6, 7, 8, 9]) == [float(i) for i in range(10)]


@pytest.mark.parametrize(('data', 'words'), [
    ([0.0] * 9, 'expected 10 coil currents'),
    ([0.0] * 3 + [math.nan] + [0.0] * 6, 'effort[3] (j2c2): not a finite number'),
    ([0.0] * 9 + [-1.0], 'effort[9] (j5c2): negative current'),
])
def test_malformed_set_points_are_refused_by_element(data: list[float], words: str) -> None:
    with pytest.raises(MessageError) as error:
        coil_currents(data)
    assert words in str(error.value)


def test_above_the_limit_is_refused_only_when_a_limit_is_given() -> None:
    data = [0.0] * 9 + [2.5]
    assert coil_currents(data) == data
    assert coil_currents(data, limit_a=2.0, tolerance_a=0.5) == data
    with pytest.raises(MessageError, match='above the 2 A limit'):
        coil_currents(data, limit_a=2.0)
