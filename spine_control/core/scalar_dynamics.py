"""The exact planar chain of :class:`~spine_control.core.dynamics.ExactModel` for one state
in plain Python floats (recursive Newton–Euler, composite bodies, articulated bodies): 10–30×
faster per call, for the 1 kHz control loop; lists in and out, one state, so not a drop-in
:class:`~spine_control.core.dynamics.DynamicsModel`. Units and sign conventions are those of
:mod:`spine_control.core.dynamics` (rad, rad/s, rad/s², N·m, counter-clockwise positive).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from spine_control.core.dynamics import ZERO_CONFIGURATION_OFFSET_RAD, chain_bodies
from spine_control.core.params import N_JOINTS, SpineParams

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
