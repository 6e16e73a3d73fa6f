"""Rigid-body dynamics of the spine as a planar open chain (paper Sec. II-B).

Two models share one interface (:class:`DynamicsModel`):

* :class:`PaperModel` — what the paper's controller uses: τ = M θ̈ + g(θ) with the constant
  mass matrix printed as Eq. (3) and the point-mass gravity of Eq. (5).
* :class:`ExactModel` — the full chain τ = M(θ) θ̈ + c(θ, θ̇) + g(θ): each link is a point
  mass at ``lc`` plus a rotational inertia about its centre of mass; optionally the top
  I-core (module 6, rigidly attached to link 5 because joint 6 is held at 0).

:class:`ScalarExactModel` is the same chain for one state in plain Python floats (recursive
Newton–Euler, composite bodies, articulated bodies): 10–30× faster per call, for the 1 kHz
control loop; lists in and out, one state, so not a drop-in :class:`DynamicsModel`.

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
from collections.abc import Sequence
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


_HALF_PI = ZERO_CONFIGURATION_OFFSET_RAD
_ZEROS = (0.0,) * N_JOINTS


def _check_length(name: str, values: Sequence[float]) -> None:
    if len(values) != N_JOINTS:
        raise ValueError(f'{name}: expected {N_JOINTS} values, got {len(values)}')


class ScalarExactModel:
    """:class:`ExactModel` for one state in plain Python floats, for the 1 kHz control loop.

    The same chain (:func:`chain_bodies`, optionally with the top I-core) evaluated by the
    O(n) recursive algorithms of a planar chain instead of vectorised matrices:

    * :meth:`inverse_dynamics`, :meth:`gravity`, :meth:`coriolis`,
      :meth:`feedforward_and_gravity`: recursive Newton–Euler (RNEA);
    * :meth:`mass_matrix`: composite rigid bodies (CRBA);
    * :meth:`forward_dynamics`: the articulated-body algorithm (ABA), so a controller can
      integrate the model a few periods ahead (delay compensation).

    Contract of every method: arguments are sequences of exactly 5 numbers (joints 1..5, the
    units and sign conventions of this module: rad, rad/s, rad/s², N·m); results are new lists
    of 5 floats (5 lists of 5 for the mass matrix) equal to the :class:`ExactModel` result to
    rounding (tested to 1e-12 relative on random states, any configuration). Lists or tuples
    of floats are the fast input; a NumPy vector works but its np.float64 arithmetic is
    several times slower (pass ``array.tolist()``). A sequence of another length raises
    ``ValueError`` naming the argument; values are not checked for finiteness (NaN in gives
    NaN out: the caller's check, done once per message).

    Cost per call, CPython 3.11 on this shared 2-core machine (``timeit``, 7 repeats of
    20,000 calls, min / median µs, quietest of three runs; runs under load were up to 2–3×
    slower for both columns):

    =========================== ============ ==========================================
    method                       µs           NumPy :class:`ExactModel`, µs
    =========================== ============ ==========================================
    gravity                      4.9 / 7.4    41 / 59
    coriolis                     5.7 / 8.6    68 / 72
    inverse_dynamics             5.8 / 6.8    173 / 231
    feedforward_and_gravity      7.6 / 14     (``JointController.compute`` exact: 215 / 231)
    mass_matrix                  6.5 / 10     45 / 71
    forward_dynamics             13.5 / 13.8  187 / 224
    =========================== ============ ==========================================

    Args:
        params: machine parameters (link length, masses, COM distance, inertias, gravity).
        include_top_core: add the I-core of module 6 to link 5, as :class:`ExactModel`.
    """

    __slots__ = ('_gravity', '_length', '_links', 'include_top_core', 'params')

    def __init__(self, params: SpineParams, include_top_core: bool = False) -> None:
        self.params = params
        self.include_top_core = include_top_core
        # All bodies of a link lie on its axis, so they merge into one rigid body per link:
        # mass m, first moment h = Σ m·d about the joint along the link, inertia about the
        # joint J = Σ (I + m·d²).
        mass = [0.0] * N_JOINTS
        first_moment = [0.0] * N_JOINTS
        inertia = [0.0] * N_JOINTS
        for body in chain_bodies(params, include_top_core):
            mass[body.link] += body.mass_kg
            first_moment[body.link] += body.mass_kg * body.offset_m
            inertia[body.link] += body.inertia_kgm2 + body.mass_kg * body.offset_m**2
        self._links = tuple(zip(mass, first_moment, inertia, strict=True))
        self._length = params.link_length_m
        self._gravity = params.gravity_mps2

    def _axes(self, theta: Sequence[float]) -> list[tuple[float, float]]:
        """Unit vector (cos φ_k, sin φ_k) of every link in the paper plane."""
        _check_length('theta', theta)
        cos, sin = math.cos, math.sin
        phi = _HALF_PI
        axes = []
        for angle in theta:
            phi += angle
            axes.append((cos(phi), sin(phi)))
        return axes

    def _rnea(
        self,
        axes: list[tuple[float, float]],
        dtheta: Sequence[float],
        ddtheta: Sequence[float],
        base_acceleration_y: float,
    ) -> list[float]:
        """Joint torques for the motion with the base accelerating up at the given rate
        (``base_acceleration_y = g`` includes gravity: a base accelerating up at g is
        equivalent)."""
        _check_length('dtheta', dtheta)
        _check_length('ddtheta', ddtheta)
        length = self._length
        # Forward: angular rate w and acceleration a of each link, linear acceleration
        # (ax, ay) of its joint, and (tx, ty) = a·n − w²·u, the acceleration of a point at unit
        # distance along the link relative to its joint (u the link axis, n = ẑ × u).
        w = a = ax = 0.0
        ay = base_acceleration_y
        states = []
        for (c, s), rate, acceleration in zip(axes, dtheta, ddtheta, strict=True):
            w += rate
            a += acceleration
            w2 = w * w
            tx = -a * s - w2 * c
            ty = a * c - w2 * s
            states.append((c, s, a, ax, ay, tx, ty))
            ax += length * tx
            ay += length * ty
        # Backward: force (fx, fy) and moment n that link k receives from its parent at joint
        # k. Moments about the (accelerating) joint: n_k = J·a + h·u × a_joint + L·u × f_{k+1}
        # + n_{k+1}; force f_k = m·a_joint + h·t + f_{k+1}.
        tau = []
        fx = fy = n = 0.0
        for (c, s, a, ax, ay, tx, ty), (mass, first_moment, inertia) in zip(
            reversed(states), reversed(self._links), strict=True
        ):
            n += inertia * a + first_moment * (c * ay - s * ax) + length * (c * fy - s * fx)
            fx += mass * ax + first_moment * tx
            fy += mass * ay + first_moment * ty
            tau.append(n)
        tau.reverse()
        return tau

    def _gravity_torque(self, axes: list[tuple[float, float]]) -> list[float]:
        """RNEA at rest: n_k = cos φ_k·(g·h_k + L·F_{k+1}) + n_{k+1}, F the weight beyond."""
        g, length = self._gravity, self._length
        tau = []
        weight = n = 0.0
        for (c, _), (mass, first_moment, _) in zip(
            reversed(axes), reversed(self._links), strict=True
        ):
            n += c * (g * first_moment + length * weight)
            weight += g * mass
            tau.append(n)
        tau.reverse()
        return tau

    def gravity(self, theta: Sequence[float]) -> list[float]:
        """g(θ), N·m: the torque that holds the chain at rest (= :meth:`ExactModel.gravity`)."""
        return self._gravity_torque(self._axes(theta))

    def coriolis(self, theta: Sequence[float], dtheta: Sequence[float]) -> list[float]:
        """Coriolis and centripetal torque c(θ, θ̇), N·m (= :meth:`ExactModel.coriolis`)."""
        return self._rnea(self._axes(theta), dtheta, _ZEROS, 0.0)

    def inverse_dynamics(
        self,
        theta: Sequence[float],
        dtheta: Sequence[float],
        ddtheta: Sequence[float],
        *,
        gravity: bool = True,
    ) -> list[float]:
        """τ = M(θ)·θ̈ + c(θ, θ̇) [+ g(θ)], N·m (= :meth:`ExactModel.inverse_dynamics`).

        ``gravity=False`` leaves out g(θ): the inertial feed-forward M(θ)·θ̈ + c(θ, θ̇).
        """
        return self._rnea(self._axes(theta), dtheta, ddtheta, self._gravity if gravity else 0.0)

    def feedforward_and_gravity(
        self, theta: Sequence[float], dtheta: Sequence[float], ddtheta: Sequence[float]
    ) -> tuple[list[float], list[float]]:
        """``(M(θ)·θ̈ + c(θ, θ̇), g(θ))``, N·m each, from one evaluation of the link axes.

        The two terms the Eq. 7 controller switches separately (inertial feed-forward and
        gravity compensation); their sum is :meth:`inverse_dynamics` to rounding.
        """
        axes = self._axes(theta)
        return self._rnea(axes, dtheta, ddtheta, 0.0), self._gravity_torque(axes)

    def _mass_matrix(self, axes: list[tuple[float, float]]) -> list[list[float]]:
        """CRBA: composite of links j..5 about joint j, then M_ij = M_(i+1)j + L·u_i·H_j."""
        length = self._length
        matrix = [[0.0] * N_JOINTS for _ in range(N_JOINTS)]
        # Composite of links j..5: mass, first moment (vector, about joint j), inertia about
        # joint j. Moving the composite of links j+1..5 from joint j+1 to joint j (r = L·u_j):
        # H += m·r, J += 2·r·H + m·L².
        mass = hx = hy = inertia = 0.0
        for j in range(N_JOINTS - 1, -1, -1):
            c, s = axes[j]
            link_mass, link_first_moment, link_inertia = self._links[j]
            inertia += link_inertia + 2.0 * length * (c * hx + s * hy) + length * length * mass
            hx += (link_first_moment + length * mass) * c
            hy += (link_first_moment + length * mass) * s
            mass += link_mass
            matrix[j][j] = inertia
            for i in range(j - 1, -1, -1):
                ci, si = axes[i]
                value = matrix[i + 1][j] + length * (ci * hx + si * hy)
                matrix[i][j] = value
                matrix[j][i] = value
        return matrix

    def mass_matrix(self, theta: Sequence[float]) -> list[list[float]]:
        """M(θ), kg·m², as 5 rows of 5 floats (= :meth:`ExactModel.mass_matrix`)."""
        return self._mass_matrix(self._axes(theta))

    def forward_dynamics(
        self, theta: Sequence[float], dtheta: Sequence[float], tau: Sequence[float]
    ) -> list[float]:
        """Joint acceleration θ̈ = M(θ)⁻¹·(τ − c(θ, θ̇) − g(θ)), rad/s²
        (= :meth:`ExactModel.forward_dynamics`).

        ``tau`` is the net joint torque on the rigid chain, N·m: add the plant's passive
        torques yourself (springs −K·θ, pin damping −b·θ̇). To predict a few periods ahead,
        step e.g. semi-implicit Euler, ``dθ += dt·θ̈; θ += dt·dθ``, once per period.

        Featherstone's articulated-body algorithm in one world frame (spatial vectors
        ``(ω, vx, vy)`` of the body point at the origin of the paper plane; forces
        ``(n_z, fx, fy)`` with moments about that origin); gravity enters as the base
        accelerating up at g.
        """
        _check_length('dtheta', dtheta)
        _check_length('tau', tau)
        axes = self._axes(theta)
        length = self._length
        # Pass 1, base to tip: joint axis S = (1, sx, sy) = (1, p_y, −p_x) for the joint at p,
        # link velocity v, velocity-product acceleration c = v × S·θ̇ (its ω part is zero),
        # spatial inertia about the origin (j0, first moment (hx, hy), mass m) and bias force
        # p = v ×* (I·v).
        px = py = w = vx = vy = 0.0
        links = []
        for k in range(N_JOINTS):
            c, s = axes[k]
            rate = dtheta[k]
            sx, sy = py, -px
            w += rate
            vx += sx * rate
            vy += sy * rate
            cx = rate * (vy - w * sy)
            cy = rate * (w * sx - vx)
            mass, first_moment, inertia = self._links[k]
            hx = mass * px + first_moment * c
            hy = mass * py + first_moment * s
            j0 = inertia + 2.0 * first_moment * (px * c + py * s) + mass * (px * px + py * py)
            fx = mass * vx - hy * w
            fy = mass * vy + hx * w
            links.append((sx, sy, cx, cy, j0, hx, hy, mass, vx * fy - vy * fx, -w * fy, w * fx))
            px += length * c
            py += length * s
        # Pass 2, tip to base: articulated inertia A (symmetric 3×3) and bias force b of the
        # subtree, projected on the joint: U = A·S, D = Sᵀ·U, u = τ − Sᵀ·b; the parent gets
        # A − U·Uᵀ/D and b + (A − U·Uᵀ/D)·c + U·u/D.
        a00 = a01 = a02 = a11 = a12 = a22 = b0 = b1 = b2 = 0.0
        projections = []
        for k in range(N_JOINTS - 1, -1, -1):
            sx, sy, cx, cy, j0, hx, hy, mass, p0, p1, p2 = links[k]
            a00 += j0
            a01 -= hy
            a02 += hx
            a11 += mass
            a22 += mass
            b0 += p0
            b1 += p1
            b2 += p2
            u0 = a00 + a01 * sx + a02 * sy
            u1 = a01 + a11 * sx + a12 * sy
            u2 = a02 + a12 * sx + a22 * sy
            inverse_d = 1.0 / (u0 + sx * u1 + sy * u2)
            u = tau[k] - (b0 + sx * b1 + sy * b2)
            projections.append((u0, u1, u2, inverse_d, u))
            a00 -= u0 * u0 * inverse_d
            a01 -= u0 * u1 * inverse_d
            a02 -= u0 * u2 * inverse_d
            a11 -= u1 * u1 * inverse_d
            a12 -= u1 * u2 * inverse_d
            a22 -= u2 * u2 * inverse_d
            ratio = u * inverse_d
            b0 += a01 * cx + a02 * cy + u0 * ratio
            b1 += a11 * cx + a12 * cy + u1 * ratio
            b2 += a12 * cx + a22 * cy + u2 * ratio
        # Pass 3, base to tip: θ̈_k = (u − Uᵀ·(a_parent + c))/D, a = a_parent + c + S·θ̈_k.
        projections.reverse()
        aw = ax = 0.0
        ay = self._gravity
        ddtheta = [0.0] * N_JOINTS
        for k in range(N_JOINTS):
            sx, sy, cx, cy = links[k][:4]
            u0, u1, u2, inverse_d, u = projections[k]
            ax += cx
            ay += cy
            acceleration = (u - u0 * aw - u1 * ax - u2 * ay) * inverse_d
            aw += acceleration
            ax += sx * acceleration
            ay += sy * acceleration
            ddtheta[k] = acceleration
        return ddtheta
