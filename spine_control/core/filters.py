"""The encoder velocity filter, ROS-free: a first-order low-pass over the finite difference
of position samples, ``v_k = v_{k−1} + α·((θ_k − θ_{k−1})/Δt − v_{k−1})`` with
``α = 1 − exp(−2π·f_c·Δt)``.

Two users, one arithmetic: the simulated plant's encoder (fixed ``Δt``, the physics step,
inside its compiled kernels: :func:`low_pass_gain` once, :func:`low_pass_step` per sample)
and the hardware bridge (:class:`VelocityFilter`, ``Δt`` from the MCU's sample times).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from spine_control.core.params import N_JOINTS

MAX_VELOCITY_GAP_S = 0.1
"""Samples further apart than this (MCU time) restart :class:`VelocityFilter` at zero, s."""
MCU_TIME_MODULUS_US = 1 << 32
"""The MCU's µs sample times are u32 and wrap (every 71.6 min)."""


def low_pass_gain(cutoff_hz: float, dt_s: float) -> float:
    """``α = 1 − exp(−2π·f_c·Δt)`` of the first-order low-pass with cutoff ``cutoff_hz`` (Hz)
    sampled every ``dt_s`` (s)."""
    return -math.expm1(-2.0 * math.pi * cutoff_hz * dt_s)


def low_pass_step(estimate: float, sample: float, alpha: float) -> float:
    """One step of the low-pass: ``estimate + α·(sample − estimate)``. Plain Python (this
    module does not import numba); the plant's kernels compile it with ``numba.njit``."""
    return estimate + alpha * (sample - estimate)


class VelocityFilter:
    """First-order low-pass filtered finite difference over the MCU sample times.

    ``v_k = v_{k−1} + α_k·((θ_k − θ_{k−1})/Δt_k − v_{k−1})`` with
    ``α_k = 1 − exp(−2π·f_c·Δt_k)`` and ``Δt_k = (t_k − t_{k−1}) mod 2³² µs`` (the MCU clock
    wraps). A repeated timestamp leaves the estimate unchanged; the first sample, and a
    sample more than :data:`MAX_VELOCITY_GAP_S` after the previous one (a link loss),
    restart the filter at zero velocity. Plain floats: it runs once per STATE.

    Args:
        cutoff_hz: cutoff frequency ``f_c``, Hz, > 0.
        n: channels.
    """

    def __init__(self, cutoff_hz: float, n: int = N_JOINTS) -> None:
        self.cutoff_hz = float(cutoff_hz)
        self._n = n
        self.reset()

    def reset(self) -> None:
        """Forget the history: the next sample restarts at zero velocity."""
        self._time_us: int | None = None
        self._position = [0.0] * self._n
        self._velocity = [0.0] * self._n

    def update(self, time_us: int, position: Sequence[float]) -> list[float]:
        """Account for ``position`` (rad, ``n`` values) sampled at MCU time ``time_us`` (µs);
        return the velocity estimate, rad/s (a new list)."""
        position = [float(value) for value in position]
        if self._time_us is not None:
            dt = ((time_us - self._time_us) % MCU_TIME_MODULUS_US) * 1e-6
            if dt == 0.0:
                return list(self._velocity)
            if dt <= MAX_VELOCITY_GAP_S:
                alpha = low_pass_gain(self.cutoff_hz, dt)
                self._velocity = [
                    low_pass_step(v, (p - p0) / dt, alpha)
                    for v, p, p0 in zip(self._velocity, position, self._position, strict=True)]
            else:
                self._velocity = [0.0] * self._n
        self._time_us = time_us
        self._position = position
        return list(self._velocity)
