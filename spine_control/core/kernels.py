"""Compiled (numba) kernels of the control loop's model evaluations.

The delay compensation integrates the exact chain over the loop latency every period: tens of
forward-dynamics and torque-map evaluations per period, ~40 µs per millisecond of latency in
plain Python (``ScalarExactModel``), i.e. a third of a core at 1 kHz with 10 ms of latency,
which would itself add latency. These kernels do the same arithmetic compiled; the tests
check them against :class:`~spine_control.core.scalar_dynamics.ScalarExactModel` and
:class:`~spine_control.core.actuator.TorqueMap`.

Data are flat float64 arrays built once by :func:`pack_chain` and :func:`pack_torque_map`.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from spine_control.core.actuator import TorqueMap
from spine_control.core.dynamics import ZERO_CONFIGURATION_OFFSET_RAD, chain_bodies
from spine_control.core.params import N_JOINTS, SpineParams
from spine_control.core.reluctance import ReluctanceModel

FloatArray = NDArray[np.float64]

# pack_chain layout: [link_length, gravity, n_bodies, then per body: link, offset, mass, inertia]
_BODY = 4


def pack_chain(params: SpineParams) -> FloatArray:
    """The chain of :class:`~spine_control.core.dynamics.ExactModel` with the top I-core
    (the controller's model) as a flat array for :func:`forward_dynamics`."""
    bodies = chain_bodies(params, include_top_core=True)
    values = [params.link_length_m, params.gravity_mps2, float(len(bodies))]
    for body in bodies:
        values += [float(body.link), body.offset_m, body.mass_kg, body.inertia_kgm2]
    return np.array(values)


def pack_torque_map(torque_map: TorqueMap) -> FloatArray:
    """Coil 1's and coil 2's grids as a flat array for :func:`coil_torques`:
    ``[mirrored, n_angles, n_currents, angles…, currents…, table (row-major)…]`` per grid;
    a map without a coil-2 grid is mirrored from coil 1, ``τ₂(θ, i) = −τ₁(−θ, i)``."""
    grids = [torque_map.coil1] if torque_map.coil2 is None else [torque_map.coil1,
                                                                 torque_map.coil2]
    values = [1.0 if torque_map.coil2 is None else 0.0]
    for grid in grids:
        values += [float(grid.angles_rad.size), float(grid.currents_a.size)]
        values += grid.angles_rad.tolist() + grid.currents_a.tolist()
        values += grid.torque_nm.ravel().tolist()
    return np.array(values)


@numba.njit(cache=True)
def _interval(values: FloatArray, start: int, count: int, x: float) -> int:
    """Index ``i`` of the grid cell ``[v_i, v_i+1]`` holding ``x`` (clamped to the grid), as
    ``searchsorted(…, 'right') − 1`` clipped to ``[0, count − 2]``."""
    low, high = 0, count
    while low < high:
        middle = (low + high) // 2
        if x < values[start + middle]:
            high = middle
        else:
            low = middle + 1
    return min(max(low - 1, 0), count - 2)


@numba.njit(cache=True)
def interpolate_grid(values: FloatArray, angles: int, n_angles: int, currents: int,
                     n_currents: int, table: int, theta: float, current: float) -> float:
    """Bilinear ``TorqueGrid.interpolate`` (the same clamping, bracketing and arithmetic) of a
    grid stored in ``values``: its ``n_angles`` angles (rad, increasing) from index
    ``angles``, its ``n_currents`` currents (A, increasing) from ``currents`` and its torque
    table (N·m, row-major, one row per angle) from ``table``. The angle is clamped to the
    grid, the current's magnitude too; returns N·m."""
    theta = min(max(theta, values[angles]), values[angles + n_angles - 1])
    current = min(max(abs(current), values[currents]), values[currents + n_currents - 1])
    row = _interval(values, angles, n_angles, theta)
    col = _interval(values, currents, n_currents, current)
    u = (theta - values[angles + row]) / (values[angles + row + 1] - values[angles + row])
    v = (current - values[currents + col]) / (values[currents + col + 1]
                                              - values[currents + col])
    lower = table + row * n_currents + col
    upper = lower + n_currents
    low = (1.0 - v) * values[lower] + v * values[lower + 1]
    high = (1.0 - v) * values[upper] + v * values[upper + 1]
    return (1.0 - u) * low + u * high


@numba.njit(cache=True)
def _grid_torque(packed: FloatArray, offset: int, theta: float, current: float) -> float:
    """Bilinear ``TorqueGrid.interpolate`` of the grid at ``packed[offset:]``, N·m."""
    n_angles, n_currents = int(packed[offset]), int(packed[offset + 1])
    angles = offset + 2
    currents = angles + n_angles
    table = currents + n_currents
    return interpolate_grid(packed, angles, n_angles, currents, n_currents, table, theta,
                            current)


@numba.njit(cache=True)
def coil_torques(packed: FloatArray, theta: FloatArray, currents: FloatArray,
                 out: FloatArray) -> None:
    """Net coil torque per joint into ``out`` (5,), N·m, for angles (5,) rad and the 10
    currents (A, wire layout): ``τ₁(θ, i₁) + τ₂(θ, i₂)``, as ``TorqueMap.torque``."""
    mirrored = packed[0] != 0.0
    second = 1 + 2 + int(packed[1]) + int(packed[2]) + int(packed[1]) * int(packed[2])
    for joint in range(theta.size):
        total = 0.0
        current = currents[2 * joint]
        if current > 0.0:
            total += _grid_torque(packed, 1, theta[joint], current)
        current = currents[2 * joint + 1]
        if current > 0.0:
            if mirrored:
                total -= _grid_torque(packed, 1, -theta[joint], current)
            else:
                total += _grid_torque(packed, second, theta[joint], current)
        out[joint] = total


@numba.njit(cache=True)
def forward_dynamics(chain: FloatArray, theta: FloatArray, dtheta: FloatArray,
                     tau: FloatArray, out: FloatArray) -> None:
    """θ̈ = M(θ)⁻¹ (τ − c(θ, θ̇) − g(θ)) of the packed chain into ``out`` (5,), rad/s²
    (the conventions of :mod:`spine_control.core.dynamics`; ``tau`` the net joint torque)."""
    n = theta.size
    length, gravity, bodies = chain[0], chain[1], int(chain[2])
    ux, uy = np.empty(n), np.empty(n)  # link unit vectors
    jx, jy = np.empty(n), np.empty(n)  # joint positions
    omega = np.empty(n)  # absolute angular rates
    ax, ay = np.empty(n), np.empty(n)  # joint accelerations at zero θ̈ (centripetal)
    phi, rate, px, py, accx, accy = ZERO_CONFIGURATION_OFFSET_RAD, 0.0, 0.0, 0.0, 0.0, 0.0
    for k in range(n):
        phi += theta[k]
        rate += dtheta[k]
        ux[k], uy[k] = math.cos(phi), math.sin(phi)
        jx[k], jy[k] = px, py
        ax[k], ay[k] = accx, accy
        omega[k] = rate
        px += length * ux[k]
        py += length * uy[k]
        accx -= length * rate * rate * ux[k]
        accy -= length * rate * rate * uy[k]
    mass = np.zeros((n, n))
    bias = np.zeros(n)  # c + g
    for b in range(bodies):
        base = 3 + _BODY * b
        link, offset, m, inertia = int(chain[base]), chain[base + 1], chain[base + 2], \
            chain[base + 3]
        cx, cy = jx[link] + offset * ux[link], jy[link] + offset * uy[link]
        w2 = omega[link] * omega[link]
        bx = ax[link] - offset * w2 * ux[link]  # COM acceleration at zero θ̈
        by = ay[link] - offset * w2 * uy[link]
        for j in range(link + 1):
            # Jacobian column j: ẑ × (COM − joint j)
            rjx, rjy = -(cy - jy[j]), cx - jx[j]
            bias[j] += m * (rjx * bx + rjy * by) + m * gravity * (cx - jx[j])
            for k in range(j, link + 1):
                rkx, rky = -(cy - jy[k]), cx - jx[k]
                value = m * (rjx * rkx + rjy * rky) + inertia
                mass[j, k] += value
                if k != j:
                    mass[k, j] += value
    rhs = np.empty(n)
    for j in range(n):
        rhs[j] = tau[j] - bias[j]
    # Cholesky solve of the symmetric positive definite M.
    lower = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1):
            total = mass[i, j]
            for k in range(j):
                total -= lower[i, k] * lower[j, k]
            lower[i, j] = math.sqrt(total) if i == j else total / lower[j, j]
    for i in range(n):
        total = rhs[i]
        for k in range(i):
            total -= lower[i, k] * out[k]
        out[i] = total / lower[i, i]
    for i in range(n - 1, -1, -1):
        total = out[i]
        for k in range(i + 1, n):
            total -= lower[k, i] * out[k]
        out[i] = total / lower[i, i]



def pack_coil_model(model: ReluctanceModel, rise_time_constant_s: float) -> FloatArray:
    """The coil's ``L(θ)`` and ``R`` (:class:`~spine_control.core.reluctance.ReluctanceModel`)
    and the current loop's rise time constant, s, as a flat array for :func:`integrate`."""
    return np.array([model.gap_coefficient, math.sin(math.radians(model.range_deg)),
                     model.l0_h, model.l_sigma_h, model.resistance_ohm, rise_time_constant_s,
                     math.radians(model.range_deg)])


@numba.njit(cache=True)
def advance_coils(coil_model: FloatArray, theta: FloatArray, setpoints: FloatArray,
                  coils: FloatArray, dt: float) -> None:
    """Advance the coil currents ``coils`` (10 A, wire layout) in place over ``dt`` s toward
    their ``setpoints``: a rise follows the current loop (first order, the rise time
    constant); a fall is the free-wheeling decay with the coil's ``L(θ)/R`` (a buck converter
    cannot reverse the voltage), never below the set-point."""
    gap, sin_range, l0, l_sigma = coil_model[0], coil_model[1], coil_model[2], coil_model[3]
    resistance, rise, coil_range = coil_model[4], coil_model[5], coil_model[6]
    rise_factor = math.exp(-dt / rise) if rise > 0.0 else 0.0
    for index in range(coils.size):
        target, current = setpoints[index], coils[index]
        if target >= current:
            coils[index] = target - (target - current) * rise_factor
            continue
        angle = -theta[index >> 1] if index & 1 else theta[index >> 1]
        angle = min(max(angle, -coil_range), coil_range)
        inductance = l_sigma + l0 / (1.0 - gap * math.sin(angle) / sin_range)
        coils[index] = max(target, current * math.exp(-dt * resistance / inductance))


@numba.njit(cache=True)
def integrate(chain: FloatArray, torque_map: FloatArray, springs: FloatArray, damping: float,
              coil_model: FloatArray, position: FloatArray, velocity: FloatArray,
              coils: FloatArray, start_s: float, duration_s: float, period_s: float,
              substeps: int, latency_s: float, stamps: FloatArray, currents: FloatArray,
              count: int) -> None:
    """Advance ``position``, ``velocity`` (5,) and the coil currents ``coils`` (10,) in place
    from ``start_s`` over ``duration_s`` (whole periods) with the recorded commands acting as
    the plant applies them.

    The commands are ``count`` rows: ``stamps[i]`` (s, increasing) and ``currents[i]`` (10
    set-points, A); the one acting during the period from τ is the newest whose
    ``stamp + latency_s`` is at most τ (half a period tolerance), none (zero current) before
    the first. The currents follow their set-points as :func:`advance_coils` models it.
    Semi-implicit Euler with ``substeps`` per period; springs and pin damping as in the plant.
    """
    n = position.size
    periods = round(duration_s / period_s)
    dt = period_s / substeps
    torque = np.empty(n)
    acceleration = np.empty(n)
    zero = np.zeros(currents.shape[1])
    active = -1
    for p in range(periods):
        tau_start = start_s + p * period_s
        while active + 1 < count and stamps[active + 1] + latency_s <= tau_start + 0.5 * period_s:
            active += 1
        row = currents[active] if active >= 0 else zero
        for _ in range(substeps):
            advance_coils(coil_model, position, row, coils, dt)
            coil_torques(torque_map, position, coils, torque)
            for j in range(n):
                torque[j] -= springs[j] * position[j] + damping * velocity[j]
            forward_dynamics(chain, position, velocity, torque, acceleration)
            for j in range(n):
                velocity[j] += acceleration[j] * dt
                position[j] += velocity[j] * dt


def warm_up() -> None:
    """Compile the kernels (or load them from numba's cache) now rather than on the first
    control step."""
    from spine_control.core.actuator import default_torque_map
    from spine_control.core.params import SpineParams

    chain = pack_chain(SpineParams())
    grids = pack_torque_map(default_torque_map())
    coil_model = pack_coil_model(ReluctanceModel(), 3e-4)
    zeros = np.zeros(N_JOINTS)
    integrate(chain, grids, zeros, 0.0, coil_model, zeros.copy(), zeros.copy(),
              np.zeros(2 * N_JOINTS), 0.0, 0.001, 0.001, 1, 0.0, np.zeros(1),
              np.zeros((1, 2 * N_JOINTS)), 1)
