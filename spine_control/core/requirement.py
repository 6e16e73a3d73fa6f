"""Torque requirement of a motion and its margin to the actuator capability.

Reproduces the analysis of the paper's Fig. 4 (requirement by the paper model), Fig. 10
(paper model against the full multibody chain with the top I-core, the paper's Simscape
check) and Fig. 11 (required actuator torque with springs against the 3 A capability).

Sign conventions: torques are counter-clockwise positive, N·m. A joint spring exerts −K·θ,
so the coils must supply the *actuator torque* τ_req + K·θ. Coil 1 supplies positive torque,
coil 2 negative; the capability callables return signed bounds: ``positive_capability(θ)``
≥ 0 (coil 1 at the current limit) and ``negative_capability(θ)`` ≤ 0 (coil 2).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from spine_control.core.actuator import TorqueMap
from spine_control.core.dynamics import DynamicsModel, ExactModel, PaperModel
from spine_control.core.params import N_JOINTS, SpineParams

CapabilityCurve = Callable[[np.ndarray], ArrayLike]
"""``capability(theta) -> (5,)``: signed torque bound of each joint's coil, N·m, at joint
angles ``theta`` (rad, shape (5,))."""


@dataclass(frozen=True)
class SampledMotion:
    """A joint motion sampled in time.

    Attributes:
        times_s: sample times, s, shape (N,).
        positions_rad: joint angles (deviation from straight), rad, shape (N, 5).
        velocities_rad_s: rad/s, shape (N, 5).
        accelerations_rad_s2: rad/s², shape (N, 5).
    """

    times_s: np.ndarray
    positions_rad: np.ndarray
    velocities_rad_s: np.ndarray
    accelerations_rad_s2: np.ndarray


def sinusoidal_motion(
    amplitude_rad: float,
    frequency_hz: float,
    *,
    phase_shift_rad: float = 0.0,
    cycles: float = 1.0,
    samples_per_cycle: int = 400,
) -> SampledMotion:
    """The paper's test motions: θ_j(t) = A·sin(2π f t − (j − 1)·φ) for joints j = 1..5.

    ``phase_shift_rad = 0`` is the in-phase swing, ``π/3`` the phase-shifted motion (each
    joint lags the one below by φ). Samples cover ``cycles`` periods including both ends.
    """
    if not (amplitude_rad >= 0.0 and frequency_hz > 0.0 and cycles > 0.0):
        raise ValueError('amplitude_rad must be >= 0, frequency_hz and cycles > 0')
    count = max(2, round(samples_per_cycle * cycles) + 1)
    times = np.linspace(0.0, cycles / frequency_hz, count)
    omega = 2.0 * math.pi * frequency_hz
    phase = omega * times[:, None] - phase_shift_rad * np.arange(N_JOINTS)
    return SampledMotion(
        times_s=times,
        positions_rad=amplitude_rad * np.sin(phase),
        velocities_rad_s=amplitude_rad * omega * np.cos(phase),
        accelerations_rad_s2=-amplitude_rad * omega**2 * np.sin(phase),
    )


@dataclass(frozen=True)
class JointRequirement:
    """Requirement summary of one joint over the motion.

    Attributes:
        joint: joint number, 1-based.
        peak_required_torque_paper_nm: max |τ| by the paper model (Eq. 2), N·m.
        peak_required_torque_exact_nm: max |τ| by the exact chain with the top core, N·m.
        peak_actuator_torque_nm: max |τ_req + K·θ|, N·m.
        capability_margin_nm: min over samples of the distance from the actuator torque to
            the capability bound on its side, N·m; negative when infeasible; ``nan`` when
            no capability was given.
        feasible: ``capability_margin_nm >= 0``; ``None`` when no capability was given.
    """

    joint: int
    peak_required_torque_paper_nm: float
    peak_required_torque_exact_nm: float
    peak_actuator_torque_nm: float
    capability_margin_nm: float
    feasible: bool | None


@dataclass(frozen=True)
class RequirementReport:
    """Torque requirement of a sampled motion, per joint and as time series.

    Time series have shape (N, 5) (samples × joints 1..5), N·m unless stated.

    Attributes:
        joints: per-joint summaries, joints 1..5.
        times_s: sample times, s, shape (N,).
        positions_rad: joint angles, rad.
        torque_paper_nm: M θ̈ + g(θ) by the paper model.
        torque_exact_nm: M(θ) θ̈ + c + g by the exact chain.
        spring_torque_nm: K·θ, the torque the springs take off the actuator (they exert −K·θ).
        actuator_torque_nm: τ_req + K·θ with τ_req from ``actuator_basis``.
        actuator_basis: which requirement the actuator torque uses, ``'exact'`` or ``'paper'``.
        positive_bound_nm: coil-1 bound (≥ 0) at each sample, or ``None``.
        negative_bound_nm: coil-2 bound (≤ 0) at each sample, or ``None``.
        margin_nm: distance of the actuator torque to the bound on its side, or ``None``.
    """

    joints: tuple[JointRequirement, ...]
    times_s: np.ndarray
    positions_rad: np.ndarray
    torque_paper_nm: np.ndarray
    torque_exact_nm: np.ndarray
    spring_torque_nm: np.ndarray
    actuator_torque_nm: np.ndarray
    actuator_basis: Literal['exact', 'paper']
    positive_bound_nm: np.ndarray | None
    negative_bound_nm: np.ndarray | None
    margin_nm: np.ndarray | None

    @property
    def feasible(self) -> bool | None:
        """Every joint feasible; ``None`` when no capability was given."""
        flags = [joint.feasible for joint in self.joints]
        return None if any(flag is None for flag in flags) else all(flags)


def _samples(name: str, value: ArrayLike, count: int) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.shape != (count, N_JOINTS):
        raise ValueError(f'{name}: expected shape ({count}, {N_JOINTS}), got {array.shape}')
    if not np.all(np.isfinite(array)):
        raise ValueError(f'{name}: must be finite')
    return array


def _bounds(name: str, curve: CapabilityCurve, positions: np.ndarray, sign: int) -> np.ndarray:
    bounds = np.array([np.asarray(curve(row), dtype=float) for row in positions])
    if bounds.shape != positions.shape:
        raise ValueError(f'{name}: expected a ({N_JOINTS},) result per sample')
    if np.any(np.isnan(bounds)) or np.any(sign * bounds < 0.0):
        side = '>= 0' if sign > 0 else '<= 0'
        raise ValueError(f'{name}: must return signed bounds {side}, without NaN')
    return bounds


def capability_margin(
    actuator_torque: ArrayLike, positive_bound: ArrayLike, negative_bound: ArrayLike
) -> np.ndarray:
    """Distance of each torque to the capability bound on its side, N·m (negative = outside).

    ``positive_bound − τ`` where τ ≥ 0, ``τ − negative_bound`` where τ < 0; all arrays
    broadcast together.
    """
    tau = np.asarray(actuator_torque, dtype=float)
    return np.where(
        tau >= 0.0,
        np.asarray(positive_bound, dtype=float) - tau,
        tau - np.asarray(negative_bound, dtype=float),
    )


def torque_requirement(
    times: ArrayLike,
    positions: ArrayLike,
    velocities: ArrayLike,
    accelerations: ArrayLike,
    params: SpineParams,
    *,
    positive_capability: CapabilityCurve | None = None,
    negative_capability: CapabilityCurve | None = None,
    spring_rates_nm_per_rad: ArrayLike | None = None,
    actuator_basis: Literal['exact', 'paper'] = 'exact',
    paper_model: DynamicsModel | None = None,
    exact_model: DynamicsModel | None = None,
) -> RequirementReport:
    """Torque requirement of a sampled motion and its margin to the actuator capability.

    Args:
        times: sample times, s, shape (N,), non-decreasing.
        positions: joint angles from straight, rad, shape (N, 5).
        velocities: rad/s, shape (N, 5).
        accelerations: rad/s², shape (N, 5).
        params: machine parameters (models and, by default, spring rates).
        positive_capability: coil-1 bound (≥ 0) per joint at an angle vector, N·m; give
            both capabilities or neither.
        negative_capability: coil-2 bound (≤ 0) per joint, N·m.
        spring_rates_nm_per_rad: K per joint, default Table I from ``params`` (zeros for
            a spine without springs).
        actuator_basis: requirement the actuator must meet: ``'exact'`` (default, the full
            chain with top core, the conservative one) or ``'paper'``.
        paper_model: default ``PaperModel(params)``.
        exact_model: default ``ExactModel(params, include_top_core=True)``.

    Raises:
        ValueError: on bad shapes, non-finite samples or a capability of the wrong sign.
    """
    times = np.asarray(times, dtype=float)
    if times.ndim != 1 or times.size == 0 or np.any(np.diff(times) < 0.0):
        raise ValueError(
            f'times: expected a non-empty, non-decreasing (N,) array, got shape {times.shape}'
        )
    count = times.size
    q = _samples('positions', positions, count)
    dq = _samples('velocities', velocities, count)
    ddq = _samples('accelerations', accelerations, count)
    if (positive_capability is None) != (negative_capability is None):
        raise ValueError('positive_capability and negative_capability: give both or neither')
    if actuator_basis not in ('exact', 'paper'):
        raise ValueError(f"actuator_basis: expected 'exact' or 'paper', got {actuator_basis!r}")
    rates = (
        params.spring_rates_nm_per_rad
        if spring_rates_nm_per_rad is None
        else np.asarray(spring_rates_nm_per_rad, dtype=float)
    )
    if rates.shape != (N_JOINTS,):
        raise ValueError(f'spring_rates_nm_per_rad: expected shape (5,), got {rates.shape}')

    paper = paper_model if paper_model is not None else PaperModel(params)
    exact = exact_model if exact_model is not None else ExactModel(params, include_top_core=True)
    torque_paper = np.asarray(paper.inverse_dynamics(q, dq, ddq))
    torque_exact = np.asarray(exact.inverse_dynamics(q, dq, ddq))
    spring_torque = q * rates
    actuator = (torque_exact if actuator_basis == 'exact' else torque_paper) + spring_torque

    positive = negative = margin = None
    if positive_capability is not None and negative_capability is not None:
        positive = _bounds('positive_capability', positive_capability, q, +1)
        negative = _bounds('negative_capability', negative_capability, q, -1)
        margin = capability_margin(actuator, positive, negative)

    joints = []
    for j in range(N_JOINTS):
        joint_margin = float(margin[:, j].min()) if margin is not None else math.nan
        joints.append(
            JointRequirement(
                joint=j + 1,
                peak_required_torque_paper_nm=float(np.abs(torque_paper[:, j]).max()),
                peak_required_torque_exact_nm=float(np.abs(torque_exact[:, j]).max()),
                peak_actuator_torque_nm=float(np.abs(actuator[:, j]).max()),
                capability_margin_nm=joint_margin,
                feasible=None if margin is None else joint_margin >= 0.0,
            )
        )
    return RequirementReport(
        joints=tuple(joints),
        times_s=times,
        positions_rad=q,
        torque_paper_nm=torque_paper,
        torque_exact_nm=torque_exact,
        spring_torque_nm=spring_torque,
        actuator_torque_nm=actuator,
        actuator_basis=actuator_basis,
        positive_bound_nm=positive,
        negative_bound_nm=negative,
        margin_nm=margin,
    )


def capability_curves(
    torque_map: TorqueMap, params: SpineParams,
) -> tuple[Callable[[np.ndarray], np.ndarray], Callable[[np.ndarray], np.ndarray]]:
    """Signed coil capability at the current limit, capped at the torque limit (N·m).

    The controller never asks for more than ``torque_limit_nm``, so the usable capability
    is the smaller of the coil's torque at ``current_limit_a`` and that limit.
    """

    def positive(theta: np.ndarray) -> np.ndarray:
        torque = torque_map.capability(1, theta, params.current_limit_a)
        return np.minimum(torque, params.torque_limit_nm)

    def negative(theta: np.ndarray) -> np.ndarray:
        torque = torque_map.capability(2, theta, params.current_limit_a)
        return np.maximum(torque, -params.torque_limit_nm)

    return positive, negative
