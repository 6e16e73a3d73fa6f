"""Validation of trajectory inputs, ROS-free, shared by :mod:`spine_control.core.trajectory`
and :mod:`spine_control.core.joint_trajectory`: every refusal raises
:class:`~spine_control.core.errors.TrajectoryError` with a message that starts with the
offending field. Angles in rad.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spine_control.core.errors import TrajectoryError
from spine_control.core.params import N_JOINTS
from spine_control.core.splines import polynomial_extremes

FloatArray = NDArray[np.float64]

RANGE_TOLERANCE_RAD = 1e-9
"""Rounding allowed beyond the joint range before a position is refused, rad."""


def check_vector(name: str, value: ArrayLike, n: int = N_JOINTS) -> FloatArray:
    """``value`` as a new float array of shape ``(n,)``, every element finite."""
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise TrajectoryError(f'{name}: expected {n} numbers, got {value!r}') from None
    if array.shape != (n,):
        raise TrajectoryError(
            f'{name}: expected {n} values (joints 1..{n}), got shape {array.shape}'
        )
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        i = int(bad[0])
        raise TrajectoryError(f'{name}[{i}] (joint {i + 1}): must be finite, got {array[i]!r}')
    return array


def check_number(
    name: str, value: float, *, minimum: float | None = None, strict: bool = False
) -> float:
    """``value`` as a finite float, ``>= minimum`` (``> minimum`` if ``strict``); a bool or
    a non-number is refused."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise TrajectoryError(f'{name}: expected a number, got {value!r}')
    number = float(value)
    if not math.isfinite(number):
        raise TrajectoryError(f'{name}: must be finite, got {number!r}')
    if minimum is not None and (number <= minimum if strict else number < minimum):
        relation = '>' if strict else '>='
        raise TrajectoryError(f'{name}: must be {relation} {minimum}, got {number!r}')
    return number


def check_position_limit(value: float) -> float:
    """``value`` as the joint range ``position_limit_rad``, rad: a finite number > 0."""
    return check_number('position_limit_rad', value, minimum=0.0, strict=True)


def check_range(name: str, positions: FloatArray, limit: float) -> None:
    """Refuse ``positions`` (rad) beyond ±``limit`` (rad, plus :data:`RANGE_TOLERANCE_RAD`)."""
    over = np.flatnonzero(np.abs(positions) > limit + RANGE_TOLERANCE_RAD)
    if over.size:
        i = int(over[0])
        raise TrajectoryError(
            f'{name}[{i}] (joint {i + 1}): {math.degrees(positions[i]):.3f} deg is beyond the '
            f'joint range ±{math.degrees(limit):.3f} deg'
        )


def check_polynomial_range(
    name: str, coefficients: FloatArray, duration: float, limit: float
) -> None:
    """Refuse a quintic (:func:`~spine_control.core.splines.quintic_coefficients`, over
    ``[0, duration]`` s) whose positions leave ±``limit`` rad."""
    extremes = polynomial_extremes(coefficients, duration)
    over = np.flatnonzero(extremes > limit + RANGE_TOLERANCE_RAD)
    if over.size:
        i = int(over[0])
        raise TrajectoryError(
            f'{name}[{i}] (joint {i + 1}): the interpolated motion reaches '
            f'{math.degrees(extremes[i]):.3f} deg, beyond the joint range '
            f'±{math.degrees(limit):.3f} deg'
        )
