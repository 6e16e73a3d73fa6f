"""Analytic model of the spine's reluctance actuator (coil 1): the torque ``tau(theta, i)``
the shipped default torque map is sampled from, and the coil inductance ``L(theta)`` and
resistance the simulated plant and the delay compensation use (docs/model.md, "The reluctance
model"). Units: rad, A, N·m, H, Ω.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from spine_control.core.actuator import FloatArray, TorqueMap


@dataclass(frozen=True)
class ReluctanceModel:
    """Analytic coil-1 model behind the default map (docs/model.md, "The reluctance model").

    Calibrated to the paper's statements, not to FEA data (Fig. 5 is not published as
    numbers):

    - normalised airgap ``gamma(theta) = 1 - a·sin(theta)/sin(range)``; coil 1 closes its gap
      as ``theta`` grows, ``gamma(+4.5 deg) / gamma(-4.5 deg) = 0.385 / 1.615`` (≈ 1 : 4.2);
    - unsaturated torque ``tau = K(theta)·i²``, ``K(theta) = K0·cos(theta)/gamma(theta)²``;
    - flux-limited saturation above the knee current ``i_k(theta) = i_k0·gamma(theta)``
      (knee torque ``K0·i_k0²·cos(theta)`` ≈ 1.5 N·m at every angle):
      ``tau = K(theta)·(i_k² + 2·i_k·(|i| - i_k))``, continuous in value and slope;
    - inductance ``L(theta) = L_sigma + L0/gamma(theta)``.

    The model is meant for ``|theta| <= range_deg``; beyond it the formulas extrapolate and
    raise ``ValueError`` once ``gamma`` would reach zero.

    Attributes:
        gap_coefficient: ``a``, dimensionless (0.615; calibrated, docs/model.md).
        k0_nm_per_a2: ``K0``, N·m/A² (0.0503; calibrated, docs/model.md).
        knee_current_a: ``i_k0``, knee current at ``gamma = 1``, A (5.47; calibrated,
            docs/model.md).
        range_deg: joint half-range that normalises the gap, deg (4.5; paper Sec. II-A).
        l0_h: ``L0``, H. ESTIMATE (12.8 mH): the value co-energy consistency demands,
            ``0.5·i²·dL/dtheta = K(theta)·i²`` ⇒ ``L0 = 2·K0·sin(range)/a`` = 12.83 mH.
        l_sigma_h: ``L_sigma``, angle-independent leakage inductance, H. ESTIMATE: 2.0 mH,
            ≈ 15 % of the magnetising inductance at straight (``L0``); it carries no torque,
            so it affects only the current-loop dynamics, not the torque map.
        resistance_ohm: coil resistance, Ω. ESTIMATE (1.9 Ω).
    """

    gap_coefficient: float = 0.615
    k0_nm_per_a2: float = 0.0503
    knee_current_a: float = 5.47
    range_deg: float = 4.5
    l0_h: float = 12.8e-3
    l_sigma_h: float = 2.0e-3
    resistance_ohm: float = 1.9

    def __post_init__(self) -> None:
        for name in ('k0_nm_per_a2', 'knee_current_a', 'range_deg', 'l0_h', 'resistance_ohm'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name}: must be finite and > 0, got {value!r}')
        if not (math.isfinite(self.l_sigma_h) and self.l_sigma_h >= 0.0):
            raise ValueError(f'l_sigma_h: must be finite and >= 0, got {self.l_sigma_h!r}')
        if not 0.0 <= self.gap_coefficient < 1.0:
            raise ValueError(f'gap_coefficient: must be in [0, 1), got {self.gap_coefficient!r}')
        if not self.range_deg < 90.0:
            raise ValueError(f'range_deg: must be < 90, got {self.range_deg!r}')

    def gap_ratio(self, theta: ArrayLike) -> FloatArray:
        """Normalised airgap ``gamma(theta)`` of coil 1 (dimensionless, 1 at straight)."""
        theta = np.asarray(theta, dtype=float)
        gamma = 1.0 - self.gap_coefficient * np.sin(theta) / math.sin(math.radians(self.range_deg))
        if np.any(gamma <= 0.0):
            raise ValueError('theta beyond the angle where the modelled airgap closes')
        return gamma

    def torque_constant(self, theta: ArrayLike) -> FloatArray:
        """Unsaturated ``K(theta) = tau / i²``, N·m/A²."""
        gamma = self.gap_ratio(theta)
        return self.k0_nm_per_a2 * np.cos(theta) / gamma**2

    def knee_current(self, theta: ArrayLike) -> FloatArray:
        """Saturation knee current ``i_k(theta)``, A."""
        return self.knee_current_a * self.gap_ratio(theta)

    def torque(self, theta: ArrayLike, current: ArrayLike) -> FloatArray:
        """Coil-1 torque, N·m (≥ 0), at ``theta`` (rad) and ``current`` (A; sign ignored).

        Inputs broadcast. Coil 2 is the mirror, ``-torque(-theta, current)``.
        """
        theta = np.asarray(theta, dtype=float)
        current = np.abs(np.asarray(current, dtype=float))
        k = self.torque_constant(theta)
        knee = self.knee_current(theta)
        saturated = k * (knee**2 + 2.0 * knee * (current - knee))
        return np.where(current <= knee, k * current**2, saturated)

    def inductance(self, theta: ArrayLike) -> FloatArray:
        """Coil-1 inductance ``L(theta)``, H (unsaturated)."""
        return self.l_sigma_h + self.l0_h / self.gap_ratio(theta)

    def to_torque_map(self, angles_deg: ArrayLike, currents_a: ArrayLike) -> TorqueMap:
        """Sample coil 1 on the grid ``angles_deg`` (deg) × ``currents_a`` (A); coil 2 mirrored."""
        angles_rad = np.radians(np.asarray(angles_deg, dtype=float))
        currents = np.asarray(currents_a, dtype=float)
        table = self.torque(angles_rad[:, None], currents[None, :])
        return TorqueMap.from_arrays(angles_rad, currents, table)
