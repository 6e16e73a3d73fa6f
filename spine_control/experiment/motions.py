"""The motions of the experiment: one ``motion_command`` wave (:class:`Motion`) and the
paper's sequence (:func:`paper_motions`)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class Motion:
    """One wave of the experiment (a ``motion_command``).

    Attributes:
        name: label in the report.
        amplitude_rad: rad.
        frequency_hz: Hz.
        phase_shift_rad: rad (0 in-phase swing, π/3 the paper's phase shift).
        cycles: periods (> 0).
        ramp_cycles: envelope ramp of the trajectory generator, periods (its
            ``ramp_cycles`` parameter, 1 by default).
    """

    name: str
    amplitude_rad: float
    frequency_hz: float
    phase_shift_rad: float
    cycles: float
    ramp_cycles: float = 1.0

    @property
    def command(self) -> list[float]:
        """The ``motion_command`` payload."""
        return [self.amplitude_rad, self.frequency_hz, self.phase_shift_rad, self.cycles]

    @property
    def duration_s(self) -> float:
        """Length of the motion, ramps included, s."""
        return self.cycles / self.frequency_hz


def paper_motions(
    amplitude_deg: float = 3.0,
    frequency_hz: float = 1.0,
    cycles: float = 5.0,
    ramp_cycles: float = 1.0,
) -> list[Motion]:
    """The experiment of the paper (Sec. IV, Fig. 15): in-phase swing, then π/3."""
    amplitude = math.radians(amplitude_deg)
    return [
        Motion('in-phase swing', amplitude, frequency_hz, 0.0, cycles, ramp_cycles),
        Motion('pi/3 phase-shifted', amplitude, frequency_hz, math.pi / 3.0, cycles, ramp_cycles),
    ]
