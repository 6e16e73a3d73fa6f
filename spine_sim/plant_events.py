"""What ``sim_plant`` counts of the plant's steps for ``/diagnostics``, ROS-free: hard-stop
contacts per joint and steps at the bus-voltage limit."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from spine_control.core.params import N_JOINTS


class PlantEvents:
    """Hard-stop hits and voltage-limited steps over the steps of a plant.

    Args:
        bus_voltage_v: a step whose largest coil voltage reaches this counts as voltage
            limited, V.
    """

    def __init__(self, bus_voltage_v: float) -> None:
        self._bus_voltage_v = bus_voltage_v
        self.hard_stop_hits: NDArray[np.int_] = np.zeros(N_JOINTS, dtype=int)
        """Per joint, how many times it arrived at a hard stop."""
        self.at_hard_stop: NDArray[np.bool_] = np.zeros(N_JOINTS, dtype=bool)
        """Per joint, at its hard stop after the last step."""
        self.voltage_limited_steps = 0
        """Steps after which a coil's voltage was at the bus-voltage limit."""

    def record(self, at_stop: NDArray[np.bool_], coil_voltages_v: NDArray[np.float64]) -> None:
        """Account for one step: the joints at their stops after it (``at_hard_stop`` of the
        measurement) and the coil voltages of its last sub-step, V."""
        if at_stop.any() or self.at_hard_stop.any():
            self.hard_stop_hits += at_stop & ~self.at_hard_stop
            self.at_hard_stop = at_stop.copy()
        if max(coil_voltages_v) >= self._bus_voltage_v:
            self.voltage_limited_steps += 1

    def reset(self) -> None:
        """The plant was reset: no joint at a stop (the hit counts stay)."""
        self.at_hard_stop = np.zeros(N_JOINTS, dtype=bool)
