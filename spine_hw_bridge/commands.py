"""Coil-current commands on their way to the MCU, ROS-free: a ``coil_current_command``'s
set-points checked and clamped, the SETPOINT that carries them, the wire's current LSB and
the names of the MCU's fault bits."""

from __future__ import annotations

import math
from collections.abc import Sequence

from spine_control.core.coil_commands import coil_currents
from spine_control.core.params import N_COILS
from spine_hw_bridge.protocol import NUM_COILS, FaultFlags, Setpoint

CURRENT_LSB_A = 0.001
"""The wire's current resolution, A (1 mA per LSB)."""


def parse_current_command(data: Sequence[float], limit_a: float) -> tuple[list[float], int]:
    """Validate the set-points of a ``coil_current_command`` (its ``effort``, in
    :data:`COIL_LAYOUT` order) and clamp them to ``limit_a``.

    Returns:
        The 10 set-points, A, each in [0, ``limit_a``], and how many were clamped.

    Raises:
        MessageError: naming the element (index and coil label) that is missing, not
            finite or negative.
    """
    currents = coil_currents(data)
    if max(currents) <= limit_a:
        return currents, 0
    clamped = sum(1 for value in currents if value > limit_a)
    return [min(value, limit_a) for value in currents], clamped


def setpoint_from_command(currents_a: Sequence[float]) -> Setpoint:
    """SETPOINT of the 10 graph currents (A, COIL_LAYOUT order) with module 6 at 0 A."""
    values = [float(value) for value in currents_a] + [0.0] * (NUM_COILS - N_COILS)
    return Setpoint(tuple(values))


def wire_current_limit(limit_a: float) -> float:
    """``limit_a`` rounded *down* to the 1 mA LSB, so clamped set-points never round above
    the limit the MCU enforces, A."""
    return math.floor(limit_a / CURRENT_LSB_A + 1e-9) * CURRENT_LSB_A


def fault_names(faults: int) -> list[str]:
    """Names of the :class:`FaultFlags` bits set in ``faults`` (ENABLED is a status, not a
    fault, and is left out)."""
    return [flag.name for flag in FaultFlags
            if flag is not FaultFlags.ENABLED and faults & flag and flag.name]
