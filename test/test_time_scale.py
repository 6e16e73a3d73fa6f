"""core.time_scale: the range of the emulated MCU's slow motion."""

import math

import pytest

from spine_control.core.time_scale import MIN_TIME_SCALE, check_time_scale


def test_the_range_ends_are_accepted() -> None:
    assert check_time_scale(MIN_TIME_SCALE) == MIN_TIME_SCALE
    assert check_time_scale(1.0) == 1.0


@pytest.mark.parametrize('value', [0.0, MIN_TIME_SCALE / 2, 1.5, math.nan])
def test_outside_the_range_is_refused(value: float) -> None:
    with pytest.raises(ValueError, match=r'time_scale: .* is outside'):
        check_time_scale(value)
