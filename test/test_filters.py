"""The encoder velocity filter (spine_control.core.filters): the hardware bridge's filter over
MCU sample times and the low-pass step the simulated plant's encoder compiles."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spine_control.core.filters import (
    MAX_VELOCITY_GAP_S,
    VelocityFilter,
    low_pass_gain,
    low_pass_step,
)


def test_velocity_filter_tracks_a_ramp_across_the_mcu_clock_wrap() -> None:
    velocity = VelocityFilter(cutoff_hz=50.0, n=1)
    t0 = (1 << 32) - 50_000  # wraps 50 ms into the ramp
    for k in range(200):
        estimate = velocity.update((t0 + 1000 * k) % (1 << 32), np.array([0.2 * k * 1e-3]))
    assert estimate[0] == pytest.approx(0.2, rel=1e-6)
    # A gap longer than MAX_VELOCITY_GAP_S restarts at zero.
    assert MAX_VELOCITY_GAP_S < 0.5
    assert velocity.update((t0 + 1000 * 200 + 500_000) % (1 << 32), np.array([5.0]))[0] == 0.0


def test_velocity_filter_starts_at_zero_and_holds_on_a_repeated_time() -> None:
    velocity = VelocityFilter(cutoff_hz=100.0, n=2)
    assert velocity.update(1000, [0.1, -0.1]) == [0.0, 0.0]
    first = velocity.update(2000, [0.2, -0.2])
    alpha = low_pass_gain(100.0, 1e-3)
    assert first == [alpha * 0.1 / 1e-3, -alpha * 0.1 / 1e-3]  # the same arithmetic, exactly
    assert velocity.update(2000, [9.0, 9.0]) == first
    velocity.reset()
    assert velocity.update(3000, [1.0, 1.0]) == [0.0, 0.0]


def test_low_pass_gain_and_step() -> None:
    assert low_pass_gain(100.0, 5e-4) == -math.expm1(-2.0 * math.pi * 100.0 * 5e-4)
    assert low_pass_step(1.0, 3.0, 0.25) == 1.5
