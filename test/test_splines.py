"""Tests of the quintic shapes and the trajectory input checks shared by the generators."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spine_control.core.errors import TrajectoryError
from spine_control.core.splines import (
    evaluate_quintic,
    polynomial_extremes,
    quintic_coefficients,
    smoothstep,
)
from spine_control.core.trajectory_checks import (
    check_number,
    check_polynomial_range,
    check_range,
    check_vector,
)


def test_quintic_matches_both_end_states() -> None:
    p0, v0, a0 = np.array([0.01, -0.02]), np.array([0.1, 0.0]), np.array([0.0, 1.0])
    p1, v1, a1 = np.array([-0.03, 0.04]), np.array([0.0, -0.2]), np.array([0.5, 0.0])
    c = quintic_coefficients(p0, v0, a0, p1, v1, a1, 0.7)
    for expected, actual in zip((p0, v0, a0), evaluate_quintic(c, 0.0), strict=True):
        np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-15)
    for expected, actual in zip((p1, v1, a1), evaluate_quintic(c, 0.7), strict=True):
        np.testing.assert_allclose(actual, expected, rtol=0, atol=1e-12)
    assert np.all(polynomial_extremes(c, 0.7) >= np.maximum(np.abs(p0), np.abs(p1)))


def test_smoothstep_is_clamped_with_zero_end_derivatives() -> None:
    assert smoothstep(-1.0) == (0.0, 0.0, 0.0) and smoothstep(2.0) == (1.0, 0.0, 0.0)
    assert smoothstep(0.5) == pytest.approx((0.5, 1.875, 0.0))


def test_checks_name_the_field() -> None:
    with pytest.raises(TrajectoryError, match=r'^p\[2\] \(joint 3\): must be finite'):
        check_vector('p', [0.0, 0.0, math.nan, 0.0, 0.0])
    with pytest.raises(TrajectoryError, match=r'^d: must be > 0'):
        check_number('d', 0.0, minimum=0.0, strict=True)
    with pytest.raises(TrajectoryError, match=r'^d: expected a number'):
        check_number('d', True)
    with pytest.raises(TrajectoryError, match=r'^q\[1\] \(joint 2\): 5.000 deg is beyond'):
        check_range('q', np.radians([0.0, 5.0]), math.radians(4.5))
    zero = np.zeros(1)
    c = quintic_coefficients(zero, np.array([1.0]), zero, zero, zero, zero, 1.0)
    with pytest.raises(TrajectoryError, match=r'^s\[0\] \(joint 1\): the interpolated motion'):
        check_polynomial_range('s', c, 1.0, 0.01)
