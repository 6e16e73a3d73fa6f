"""Quintic polynomial shapes of the reference trajectories, ROS-free: the smoothstep blend, the
quintic that matches two end states (position, velocity, acceleration), its evaluation and its
largest excursion. Units are the caller's (rad, rad/s, rad/s², s).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

CHECK_SAMPLES_PER_SEGMENT = 64
"""Grid intervals per segment on which :func:`polynomial_extremes` looks for the extremes."""


def smoothstep(x: float) -> tuple[float, float, float]:
    """Quintic 10x³ − 15x⁴ + 6x⁵ clamped to [0, 1], with its 1st and 2nd derivative in x."""
    if x <= 0.0:
        return 0.0, 0.0, 0.0
    if x >= 1.0:
        return 1.0, 0.0, 0.0
    x2 = x * x
    return (
        x2 * x * (10.0 + x * (-15.0 + 6.0 * x)),
        30.0 * x2 * (1.0 - x) ** 2,
        60.0 * x * (1.0 - x) * (1.0 - 2.0 * x),
    )


def quintic_coefficients(
    p0: FloatArray,
    v0: FloatArray,
    a0: FloatArray,
    p1: FloatArray,
    v1: FloatArray,
    a1: FloatArray,
    duration: float,
) -> FloatArray:
    """Coefficients c[0..5] (rows) of p(τ) = Σ c_i τ^i matching both end states."""
    t = duration
    c0, c1, c2 = p0, v0, a0 / 2.0
    d_p = p1 - (c0 + c1 * t + c2 * t * t)
    d_v = v1 - (c1 + 2.0 * c2 * t)
    d_a = a1 - 2.0 * c2
    c3 = (10.0 * d_p - 4.0 * d_v * t + 0.5 * d_a * t * t) / t**3
    c4 = (-15.0 * d_p + 7.0 * d_v * t - d_a * t * t) / t**4
    c5 = (6.0 * d_p - 3.0 * d_v * t + 0.5 * d_a * t * t) / t**5
    return np.vstack([c0, c1, c2, c3, c4, c5])


def evaluate_quintic(
    coefficients: FloatArray, tau: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Position, velocity and acceleration of p(τ) = Σ c_i τ^i at ``tau`` (coefficients from
    :func:`quintic_coefficients`), each shape ``(n,)``."""
    c = coefficients
    p = c[0] + tau * (c[1] + tau * (c[2] + tau * (c[3] + tau * (c[4] + tau * c[5]))))
    v = c[1] + tau * (2.0 * c[2] + tau * (3.0 * c[3] + tau * (4.0 * c[4] + tau * 5.0 * c[5])))
    a = 2.0 * c[2] + tau * (6.0 * c[3] + tau * (12.0 * c[4] + tau * 20.0 * c[5]))
    return p, v, a


def polynomial_extremes(coefficients: FloatArray, duration: float) -> FloatArray:
    """Largest |p(τ)| per joint over τ ∈ [0, duration], on a fine grid plus both ends."""
    tau = np.linspace(0.0, duration, CHECK_SAMPLES_PER_SEGMENT + 1)
    powers = np.vander(tau, 6, increasing=True)
    return np.max(np.abs(powers @ coefficients), axis=0)
