"""Rigid-body dynamics of the spine as a planar open chain (paper Sec. II-B).

Two models share one interface (:class:`DynamicsModel`):

* :class:`PaperModel` — what the paper's controller uses: τ = M θ̈ + g(θ) with the constant
  mass matrix printed as Eq. (3) and the point-mass gravity of Eq. (5).
* :class:`ExactModel` — the full chain τ = M(θ) θ̈ + c(θ, θ̇) + g(θ): each link is a point
  mass at ``lc`` plus a rotational inertia about its centre of mass; optionally the top
  I-core (module 6, rigidly attached to link 5 because joint 6 is held at 0).

:class:`~spine_control.core.scalar_dynamics.ScalarExactModel` is the same chain for one state
in plain Python floats, for the 1 kHz control loop.

Conventions (all functions):

* ``theta`` are joint angles 1..5 as deviations from straight, rad, shape ``(..., 5)``;
  leading dimensions are a batch and broadcast. The paper's zero configuration
  θ1 = π/2 is applied internally only.
* Positive angles and torques are counter-clockwise (paper Fig. 3); the chain stands in the
  vertical plane with gravity along −y (paper plane: x horizontal, y up).
* Every returned torque is the joint torque *needed* to realise the motion (N·m), so at rest
  τ = g(θ); a link tilted counter-clockwise needs a negative (clockwise) holding torque.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from spine_control.core.params import N_JOINTS, SpineParams

ZERO_CONFIGURATION_OFFSET_RAD = math.pi / 2
"""Absolute angle of link 1 from the horizontal when the spine is straight (paper: θ1 = π/2)."""

PAPER_MASS_MATRIX = np.array(
    [
        [0.0236, 0.0167, 0.0104, 0.0051, 0.0015],
        [0.0167, 0.0123, 0.0079, 0.0040, 0.0012],
        [0.0104, 0.0079, 0.0054, 0.0029, 0.0009],
        [0.0051, 0.0040, 0.0029, 0.0018, 0.0006],
        [0.0015, 0.0012, 0.0009, 0.0006, 0.0003],
    ]
)
"""Eq. (3) as printed: mass matrix at zero configuration, kg·m² (4 decimals, i.e. ±5e-5)."""
PAPER_MASS_MATRIX.setflags(write=False)

PAPER_RELATIVE_ERROR_PERCENT = np.array(
    [
        [0.75, 0.71, 0.87, 1.24, 1.80],
        [0.71, 0.48, 0.46, 0.65, 1.05],
        [0.87, 0.46, 0.26, 0.27, 0.50],
        [1.24, 0.65, 0.27, 0.10, 0.15],
        [1.80, 1.05, 0.50, 0.15, 0.00],
    ]
)
"""Eq. (4) as printed: 100·|M(θ) − M(0)| / M(0) with all joints at 4.5 deg, percent."""
PAPER_RELATIVE_ERROR_PERCENT.setflags(write=False)


@runtime_checkable
class DynamicsModel(Protocol):
    """Joint-space dynamics τ = M(θ) θ̈ + c(θ, θ̇) + g(θ) of joints 1..5 (SI units)."""

    def mass_matrix(self, theta: ArrayLike) -> np.ndarray:
        """M(θ), kg·m², shape ``(..., 5, 5)``."""
        ...

    def coriolis(self, theta: ArrayLike, dtheta: ArrayLike) -> np.ndarray:
        """Coriolis and centripetal torque vector c(θ, θ̇), N·m, shape ``(..., 5)``."""
        ...

    def gravity(self, theta: ArrayLike) -> np.ndarray:
        """Gravitational torque g(θ), N·m, shape ``(..., 5)``."""
        ...

    def inverse_dynamics(
        self, theta: ArrayLike, dtheta: ArrayLike, ddtheta: ArrayLike
    ) -> np.ndarray:
        """Joint torque needed for the motion, N·m, shape ``(..., 5)``."""
        ...


def _joint_array(name: str, value: ArrayLike) -> np.ndarray:
    array = np.asarray(value, dtype=float)
    if array.ndim == 0 or array.shape[-1] != N_JOINTS:
        raise ValueError(f'{name}: expected shape (..., {N_JOINTS}), got {array.shape}')
    return array


def absolute_link_angles(theta: ArrayLike) -> np.ndarray:
    """Absolute angle of links 1..5 from the horizontal, rad, shape ``(..., 5)``.

    ``φ_k = π/2 + θ_1 + … + θ_k`` for deviations ``theta`` from straight.
    """
    phi = np.cumsum(_joint_array('theta', theta), axis=-1)
    return phi + ZERO_CONFIGURATION_OFFSET_RAD


class PaperModel:
    """The paper's control model: τ = M θ̈ + g(θ) (Eq. 2), Coriolis neglected.

    Args:
        params: machine parameters; ``module_mass_kg``, ``link_length_m``,
            ``com_distance_m`` and ``gravity_mps2`` enter Eq. (5).
        mass_matrix: constant mass matrix in kg·m², default Eq. (3) as printed. Pass e.g.
            ``ExactModel(params).mass_matrix(np.zeros(5))`` to use the unrounded one.
    """

    def __init__(self, params: SpineParams, mass_matrix: ArrayLike | None = None) -> None:
        self.params = params
        matrix = PAPER_MASS_MATRIX if mass_matrix is None else np.asarray(mass_matrix, float)
        if matrix.shape != (N_JOINTS, N_JOINTS):
            raise ValueError(f'mass_matrix: expected shape (5, 5), got {matrix.shape}')
        if not np.allclose(matrix, matrix.T) or np.any(np.linalg.eigvalsh(matrix) <= 0.0):
            raise ValueError('mass_matrix: must be symmetric positive definite')
        self._mass_matrix = matrix.copy()
        self._mass_matrix.setflags(write=False)
        length, lc = params.link_length_m, params.com_distance_m
        # Moment arms of Eq. (5): σ for link k (0-based) is ((4 − k)·L + lc)·cos φ_k.
        self._arms_m = np.array([(N_JOINTS - 1 - k) * length + lc for k in range(N_JOINTS)])

    def mass_matrix(self, theta: ArrayLike | None = None) -> np.ndarray:
        """Constant M, kg·m²; broadcast to ``theta``'s batch shape when ``theta`` is given."""
        if theta is None:
            return self._mass_matrix.copy()
        batch = _joint_array('theta', theta).shape[:-1]
        return np.broadcast_to(self._mass_matrix, (*batch, N_JOINTS, N_JOINTS)).copy()

    def coriolis(self, theta: ArrayLike, dtheta: ArrayLike) -> np.ndarray:
        """Zero: the paper neglects c(θ, θ̇) at low angular velocity. N·m, shape ``(..., 5)``."""
        theta, dtheta = np.broadcast_arrays(
            _joint_array('theta', theta), _joint_array('dtheta', dtheta)
        )
        return np.zeros(theta.shape)

    def gravity(self, theta: ArrayLike) -> np.ndarray:
        """Eq. (5) as printed: g_j = m·g·Σ_{k ≥ j} σ_k, N·m, shape ``(..., 5)``."""
        sigma = self._arms_m * np.cos(absolute_link_angles(theta))
        tail_sums = np.flip(np.cumsum(np.flip(sigma, axis=-1), axis=-1), axis=-1)
        return self.params.module_mass_kg * self.params.gravity_mps2 * tail_sums

    def inverse_dynamics(
        self, theta: ArrayLike, dtheta: ArrayLike, ddtheta: ArrayLike
    ) -> np.ndarray:
        """Eq. (2): τ = M θ̈ + g(θ), N·m. ``dtheta`` is only checked for shape."""
        _joint_array('dtheta', dtheta)
        ddtheta = _joint_array('ddtheta', ddtheta)
        return ddtheta @ self._mass_matrix.T + self.gravity(theta)


@dataclass(frozen=True)
class ChainBody:
    """A rigid body carried by one link of the chain.

    Attributes:
        link: 0-based index of the link that carries it (0 = link 1, moved by joint 1).
        offset_m: distance of its centre of mass from that link's joint, along the link.
        mass_kg: mass.
        inertia_kgm2: rotational inertia about its centre of mass, about the joint axes.
    """

    link: int
    offset_m: float
    mass_kg: float
    inertia_kgm2: float


def chain_bodies(params: SpineParams, include_top_core: bool = False) -> tuple[ChainBody, ...]:
    """Bodies of the planar chain: five modules and, optionally, the top I-core.

    The I-core (module 6) sits ``top_core_com_distance_m`` beyond joint 6, which is at the
    end of link 5 and held at 0, so it is rigidly part of link 5.
    """
    bodies = [
        ChainBody(k, params.com_distance_m, params.module_mass_kg, params.link_inertia_kgm2)
        for k in range(N_JOINTS)
    ]
    if include_top_core:
        bodies.append(
            ChainBody(
                N_JOINTS - 1,
                params.link_length_m + params.top_core_com_distance_m,
                params.top_core_mass_kg,
                params.top_core_inertia_kgm2,
            )
        )
    return tuple(bodies)


def _perp(vectors: np.ndarray) -> np.ndarray:
    """Rotate planar vectors (..., 2) by +90 deg: ẑ × r."""
    return np.stack([-vectors[..., 1], vectors[..., 0]], axis=-1)


class ExactModel:
    """Exact planar open chain of joints 1..5: τ = M(θ) θ̈ + c(θ, θ̇) + g(θ).

    Each link k is a point mass ``module_mass_kg`` at ``com_distance_m`` from joint k plus a
    rotational inertia ``link_inertia_kgm2`` about that point. With ``include_top_core`` the
    I-core of module 6 is added to link 5 (see :func:`chain_bodies`). All methods are
    vectorised over leading batch dimensions and need no symbolic algebra.
    """

    def __init__(self, params: SpineParams, include_top_core: bool = False) -> None:
        self.params = params
        self.include_top_core = include_top_core
        self.bodies = chain_bodies(params, include_top_core)
        self._link = np.array([body.link for body in self.bodies])
        self._offset = np.array([body.offset_m for body in self.bodies])
        self._mass = np.array([body.mass_kg for body in self.bodies])
        inertia = np.array([body.inertia_kgm2 for body in self.bodies])
        # _moves[b, j]: joint j rotates body b (joints 1..link of b).
        self._moves = np.arange(N_JOINTS)[None, :] <= self._link[:, None]
        moves = self._moves.astype(float)
        self._rotational_mass_matrix = np.einsum('b,bj,bk->jk', inertia, moves, moves)

    def _kinematics(self, theta: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Link unit vectors (..., 5, 2), joint positions (..., 5, 2), COMs (..., B, 2), m."""
        phi = absolute_link_angles(theta)
        axes = np.stack([np.cos(phi), np.sin(phi)], axis=-1)
        steps = self.params.link_length_m * axes
        joints = np.cumsum(steps, axis=-2) - steps
        coms = joints[..., self._link, :] + self._offset[:, None] * axes[..., self._link, :]
        return axes, joints, coms

    def _lever_arms(self, joints: np.ndarray, coms: np.ndarray) -> np.ndarray:
        """COM of body b relative to joint j, zero where joint j does not move b, (..., B, 5, 2)."""
        arms = coms[..., :, None, :] - joints[..., None, :, :]
        return arms * self._moves[..., None]

    def com_positions(self, theta: ArrayLike) -> np.ndarray:
        """Centre of mass of every body, m, in the paper plane (joint 1 at the origin, y up).

        Shape ``(..., B, 2)``, bodies in the order of :attr:`bodies`.
        """
        return self._kinematics(theta)[2]

    def mass_matrix(self, theta: ArrayLike) -> np.ndarray:
        """M(θ), kg·m², shape ``(..., 5, 5)``: Σ_b m_b J_bᵀ J_b + I_b ω_bᵀ ω_b."""
        _, joints, coms = self._kinematics(theta)
        arms = self._lever_arms(joints, coms)
        translational = np.einsum('b,...bjx,...bkx->...jk', self._mass, arms, arms)
        return translational + self._rotational_mass_matrix

    def coriolis(self, theta: ArrayLike, dtheta: ArrayLike) -> np.ndarray:
        """Coriolis and centripetal torque c(θ, θ̇) = Σ_b m_b J_bᵀ J̇_b θ̇, N·m, shape ``(..., 5)``.

        Planar links have no gyroscopic term, so only the point masses contribute.
        """
        dtheta = _joint_array('dtheta', dtheta)
        axes, joints, coms = self._kinematics(theta)
        omega_sq = np.cumsum(dtheta, axis=-1)[..., None] ** 2
        # Acceleration of each joint and COM when θ̈ = 0: centripetal terms −ω_k²·r along links.
        centripetal = -self.params.link_length_m * omega_sq * axes
        joint_acc = np.cumsum(centripetal, axis=-2) - centripetal
        com_acc = (
            joint_acc[..., self._link, :]
            - self._offset[:, None] * omega_sq[..., self._link, :] * axes[..., self._link, :]
        )
        jacobian = _perp(self._lever_arms(joints, coms))
        return np.einsum('b,...bjx,...bx->...j', self._mass, jacobian, com_acc)

    def gravity(self, theta: ArrayLike) -> np.ndarray:
        """g(θ) = ∂V/∂θ, N·m, shape ``(..., 5)``; same sign convention as Eq. (5)."""
        _, joints, coms = self._kinematics(theta)
        horizontal_arms = self._lever_arms(joints, coms)[..., 0]
        return self.params.gravity_mps2 * np.einsum('b,...bj->...j', self._mass, horizontal_arms)

    def inverse_dynamics(
        self, theta: ArrayLike, dtheta: ArrayLike, ddtheta: ArrayLike
    ) -> np.ndarray:
        """τ = M(θ) θ̈ + c(θ, θ̇) + g(θ), N·m, shape ``(..., 5)``."""
        ddtheta = _joint_array('ddtheta', ddtheta)
        inertial = np.einsum('...jk,...k->...j', self.mass_matrix(theta), ddtheta)
        return inertial + self.coriolis(theta, dtheta) + self.gravity(theta)

    def forward_dynamics(
        self, theta: ArrayLike, dtheta: ArrayLike, tau: ArrayLike
    ) -> np.ndarray:
        """Joint acceleration θ̈ = M(θ)⁻¹ (τ − c − g), rad/s², shape ``(..., 5)``."""
        tau = _joint_array('tau', tau)
        rhs = tau - self.coriolis(theta, dtheta) - self.gravity(theta)
        return np.linalg.solve(self.mass_matrix(theta), rhs[..., None])[..., 0]


def relative_error_percent(model: DynamicsModel, theta: ArrayLike) -> np.ndarray:
    """Eq. (4): 100·|M(θ) − M(0)| / M(0) elementwise, percent, shape ``(..., 5, 5)``."""
    theta = _joint_array('theta', theta)
    reference = model.mass_matrix(np.zeros(N_JOINTS))
    return 100.0 * np.abs(model.mass_matrix(theta) - reference) / np.abs(reference)


@dataclass(frozen=True)
class LinkInertiaFit:
    """Result of :func:`fit_link_inertia`.

    Attributes:
        best_kgm2: inertia minimising the largest Eq. (3) cell error, kg·m².
        eq3_max_error_kgm2: that largest Eq. (3) cell error at ``best_kgm2``, kg·m².
        eq4_max_error_pp: largest Eq. (4) cell error at ``best_kgm2``, percentage points.
        feasible_interval_kgm2: ``(low, high)`` inertias meeting both tolerances, or ``None``.
    """

    best_kgm2: float
    eq3_max_error_kgm2: float
    eq4_max_error_pp: float
    feasible_interval_kgm2: tuple[float, float] | None


def _eq3_eq4_errors(params: SpineParams, inertia_kgm2: np.ndarray) -> tuple[np.ndarray, ...]:
    """Largest Eq. (3) and Eq. (4) cell errors for each candidate inertia (vectorised)."""
    # M is affine in the link inertia: M = M_point + I·N with N_jk = 5 − max(j, k).
    point = ExactModel(dataclasses.replace(params, link_inertia_kgm2=0.0))
    index = np.arange(N_JOINTS)
    counts = (N_JOINTS - np.maximum(index[:, None], index[None, :])).astype(float)
    rotated = np.full(N_JOINTS, math.radians(params.joint_range_deg))
    candidates = inertia_kgm2[:, None, None] * counts
    at_zero = point.mass_matrix(np.zeros(N_JOINTS)) + candidates
    at_full = point.mass_matrix(rotated) + candidates
    eq3 = np.abs(at_zero - PAPER_MASS_MATRIX).max(axis=(-2, -1))
    relative = 100.0 * np.abs(at_full - at_zero) / at_zero
    eq4 = np.abs(relative - PAPER_RELATIVE_ERROR_PERCENT).max(axis=(-2, -1))
    return eq3, eq4


def fit_link_inertia(
    params: SpineParams,
    *,
    eq3_tolerance_kgm2: float = 1e-4,
    eq4_tolerance_pp: float = 0.05,
    search_max_kgm2: float = 1e-3,
    samples: int = 100_001,
) -> LinkInertiaFit:
    """Infer the link inertia about its COM that the paper's Eq. (3) and (4) imply.

    The paper does not print the Creo inertia. This scans ``[0, search_max_kgm2]`` on a
    uniform grid (resolution ``search_max_kgm2 / (samples − 1)``), all joints at
    ``+joint_range_deg`` for Eq. (4), the other parameters taken from ``params``.
    """
    grid = np.linspace(0.0, search_max_kgm2, samples)
    eq3, eq4 = _eq3_eq4_errors(params, grid)
    best = int(np.argmin(eq3))
    ok = (eq3 <= eq3_tolerance_kgm2) & (eq4 <= eq4_tolerance_pp)
    interval = (float(grid[ok].min()), float(grid[ok].max())) if ok.any() else None
    return LinkInertiaFit(float(grid[best]), float(eq3[best]), float(eq4[best]), interval)
