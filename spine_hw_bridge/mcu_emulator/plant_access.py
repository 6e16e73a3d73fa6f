"""Plant access: the firmware drives any :class:`EmulatedPlant` through :class:`PlantDriver`.

Part of :mod:`spine_hw_bridge.mcu_emulator` (its docstring describes the whole emulator)."""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray


class EmulatedPlant(Protocol):
    """What the firmware needs of a plant (:class:`~spine_sim.plant.SpinePlant` is one)."""

    @property
    def physics_timestep_s(self) -> float:
        """The physics step, s."""
        ...

    @property
    def coil_currents_a(self) -> list[float]:
        """The coil currents of the last step, A (the plant's coils, wire order)."""
        ...

    @property
    def joint_positions_rad(self) -> Any:
        """True joint angles 1..5, rad."""
        ...

    def step(self, coil_setpoints_a: NDArray[np.float64], duration_s: float) -> None:
        """Advance by ``duration_s`` with these coil set-points, A."""
        ...

    def set_current_loop(self, **settings: float) -> None:
        """Change the current loops' ``kp_v_per_a``, ``ki_v_per_a_s``, ``bus_voltage_v``."""
        ...

    def reset_current_loops(self) -> None:
        """Zero the current loops' integrators."""
        ...


class PlantDriver:
    """The firmware's view of a :class:`~spine_sim.plant.SpinePlant`: 12 wire channels in,
    currents and true angles out, plus the loop controls of CONFIG (PI gains, PI reset, bus
    voltage) through the plant's public current-loop API.

    Args:
        plant: the plant.
    """

    def __init__(self, plant: EmulatedPlant) -> None:
        self.plant = plant

    @property
    def step_s(self) -> float:
        """Physics step, s (the firmware sample period)."""
        return float(self.plant.physics_timestep_s)

    def set_gains(self, kp_v_per_a: float, ki_v_per_a_s: float) -> None:
        """Current-loop gains of all coils, V/A and V/(A·s), from the next sample."""
        self.plant.set_current_loop(kp_v_per_a=kp_v_per_a, ki_v_per_a_s=ki_v_per_a_s)

    def set_bus_voltage(self, volts: float) -> None:
        """Converter supply, V (the PI output clamp; the plant takes at least 1 V)."""
        self.plant.set_current_loop(bus_voltage_v=max(0.0, float(volts)))

    def reset_integrators(self) -> None:
        """Zero the PI integrators (with a zero set-point the PWM is then off)."""
        self.plant.reset_current_loops()

    def step(self, coil_setpoints_a: NDArray[np.float64], duration_s: float) -> list[float]:
        """Run the plant for ``duration_s`` with the set-points of the 10 plant coils, A;
        return the 10 coil currents at the end of the step, A (channels 10, 11 have no
        coil: 0)."""
        self.plant.step(coil_setpoints_a, duration_s)
        return self.plant.coil_currents_a

    def true_angles_rad(self) -> list[float]:
        """True joint angles 1..6, rad (joint 6 = 0)."""
        return [*self.plant.joint_positions_rad, 0.0]


def make_default_plant(params_path: str | None = None) -> EmulatedPlant:
    """A SpinePlant with the shipped (or given) spine parameters and torque map."""
    from spine_control.core.actuator import default_torque_map
    from spine_control.core.params import load_spine_params
    from spine_sim.plant import SpinePlant

    return SpinePlant(load_spine_params(params_path), default_torque_map())
