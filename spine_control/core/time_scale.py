"""The emulated MCU's slow motion: ``--time-scale`` of ``spine_bringup`` and ``mcu_emulator``.

ROS-free and light, so that ``spine_bringup --help`` does not load the emulator.
"""

from __future__ import annotations

MIN_TIME_SCALE = 0.05
"""Slowest ``--time-scale``: 1 MCU second per 20 wall seconds."""


def check_time_scale(time_scale: float) -> float:
    """``time_scale`` (MCU seconds per wall second) if it is in [:data:`MIN_TIME_SCALE`, 1].

    Raises:
        ValueError: it is outside that range (or NaN).
    """
    if not MIN_TIME_SCALE <= time_scale <= 1.0:
        raise ValueError(f'time_scale: {time_scale!r} is outside [{MIN_TIME_SCALE}, 1]')
    return time_scale
