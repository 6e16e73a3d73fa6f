"""The ``joint_states`` the bridge publishes, ROS-free: joint angles from encoder counts,
efforts from the measured coil currents, and the memory of the published stamps' MCU times
that times the commands answering them."""

from __future__ import annotations

import collections
from collections.abc import Callable, Sequence

from spine_control.core.params import N_JOINTS
from spine_hw_bridge.protocol import EncoderCalibration

STAMP_MEMORY = 512
"""Published states whose MCU time the bridge remembers, to time the commands answering them."""

CoilTorque = Callable[[float, float], float]
"""Torque of one coil at a joint angle (rad) and coil current (A), N·m."""


def joint_positions(calibrations: Sequence[EncoderCalibration],
                    counts: Sequence[int]) -> list[float]:
    """Angles of joints 1..5 from their encoder counts (channel 6 is not a joint), rad."""
    return [calibrations[j].to_angle(counts[j]) for j in range(N_JOINTS)]


def coil_efforts(coil_torques: tuple[CoilTorque, CoilTorque], position: Sequence[float],
                 currents: Sequence[float]) -> list[float]:
    """Net coil torque per joint ``tau1(θ, i₁) + tau2(θ, i₂)``, N·m, from the measured
    currents (A, COIL_LAYOUT order; negative readings count as 0 A)."""
    tau1, tau2 = coil_torques
    return [tau1(theta, max(currents[2 * j], 0.0)) + tau2(theta, max(currents[2 * j + 1], 0.0))
            for j, theta in enumerate(position)]


class StateTimes:
    """The MCU time of the last :data:`STAMP_MEMORY` published states, by their stamp.

    One thread appends (the reader) while another looks up (the executor)."""

    def __init__(self, maxlen: int = STAMP_MEMORY) -> None:
        self._times: collections.deque[tuple[int, int]] = collections.deque(maxlen=maxlen)

    def append(self, stamp_ns: int, mcu_time_us: int) -> None:
        """Remember a published state: its ``joint_states`` stamp, ns, and MCU time, µs."""
        self._times.append((stamp_ns, mcu_time_us))

    def mcu_time(self, stamp_ns: int) -> int | None:
        """MCU time (µs) of the published state stamped ``stamp_ns``, or None if it is not
        among the remembered ones (the reader thread appends meanwhile)."""
        times = self._times
        try:
            for back in range(1, len(times) + 1):
                stamp, mcu_us = times[-back]
                if stamp == stamp_ns:
                    return mcu_us
                if stamp < stamp_ns:
                    return None
        except IndexError:  # cleared by a new link meanwhile
            pass
        return None
