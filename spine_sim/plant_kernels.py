"""Compiled (numba) kernels of the simulated plant's physics step
(:class:`~spine_sim.plant.SpinePlant`, whose module docstring describes the model): set-point
checks, the coil current loops, the torque map, the hard-stop margins and the encoder.

The state and parameter vector layouts (the ``_``-prefixed indices below) are the interface
between these kernels and :class:`~spine_sim.plant.SpinePlant` only.

numba's cache (``cache=True``) notices edits of this file only: after an edit of
:func:`spine_control.core.kernels.interpolate_grid` or
:func:`spine_control.core.filters.low_pass_step`, which these kernels call, clear the
``__pycache__`` numba index files of this module (``*.nbi``/``*.nbc``) to recompile.
"""

from __future__ import annotations

import math

import numba
import numpy as np
from numpy.typing import NDArray

from spine_control.core.actuator import TorqueMap
from spine_control.core.filters import low_pass_gain, low_pass_step
from spine_control.core.kernels import interpolate_grid
from spine_control.core.params import N_COILS, N_JOINTS
from spine_control.core.reluctance import ReluctanceModel
from spine_sim.plant_config import PlantConfig

FloatArray = NDArray[np.float64]

HARD_STOP_TOLERANCE_RAD = math.radians(0.01)
"""A joint counts as at its hard stop when its true angle is within this of ±range, rad.
The rigid stops hold a pressed joint within 2e-4 deg of ±range; 0.01 deg also covers the
few thousandths of a degree the links above can lift a held joint off its stop while they
still swing after an impact (measured up to 0.008 deg), so that is not counted as a new hit."""

CURRENT_FLOOR_A = 1e-9
"""A coil with zero set-point and integrator whose current has decayed below this (A) is set
to exactly zero, so that idle coils are skipped. 1 nA: 9 orders below the 3 A limit."""

# --- compiled kernels -------------------------------------------------------------------------
#
# The plant's numerical state lives in one float64 vector (layout below) and its constants in
# another, so that each kernel call crosses the Python/numba boundary with a handful of
# arrays (numba's dispatch costs ~0.1 µs per array argument). The MuJoCo arrays (qpos, qvel,
# qacc, qfrc_applied, jnt_margin) are passed as the bindings' zero-copy views.

# State vector. The first _MEASUREMENT_SIZE entries are what measure() snapshots.
_ENC_POS = 0
"""Encoder positions, rad (5)."""
_ENC_VEL = 5
"""Filtered velocity estimate, rad/s (5)."""
_TORQUE = 10
"""Coil torque applied over the last physics step, N·m (5)."""
_CURRENT = 15
"""Coil currents, A (10)."""
_MEASUREMENT_SIZE = 25
_INTEGRATOR = 30
"""PI integrators, V (10)."""
_VOLTAGE = 40
"""PI output of the last electrical sub-step, V (10)."""
_SETPOINT = 50
"""Set-points of the current step(), clamped to the limit, A (10)."""
_CLAMPED = 60
"""1.0 where the set-point was above the limit (10)."""
_MEAN = 70
"""Mean coil current over the physics step, A (10): what the torque map is evaluated at."""
_NOISE_INDEX = 80
"""Next unused row of the encoder noise block."""
_PENDING = 81
"""1.0 while the encoder has not sampled the state after the last physics step."""
_NOISE = 82
"""Standard-normal encoder noise, NOISE_ROWS × 5, drawn in blocks by the plant's generator."""
NOISE_ROWS = 1024
"""Rows of the encoder noise block (one generator call per 1024 samples)."""
_STATE_SIZE = _NOISE + NOISE_ROWS * N_JOINTS

# Parameter vector.
_KP, _KI_DT, _VBUS, _DT_E, _N_SUB, _LIMIT = 0, 1, 2, 3, 4, 5
_GAP, _L0, _L_SIGMA, _RESISTANCE, _SIN_RANGE, _COIL_RANGE = 6, 7, 8, 9, 10, 11
_H, _RANGE, _SIGMA, _RESOLUTION, _ALPHA, _IDEAL = 12, 13, 14, 15, 16, 17
_GRIDS = 18
"""Torque grids: per grid g (0 = coil 1, 1 = coil 2 when the map has one) a header of six
(angles, currents, zero-at-zero-current flag, then the offsets of the angle, current and
row-major table data), then coil 2's grid index and sign, then the data."""
_GRID_HEADER = 6
_COIL2_GRID = _GRIDS + 2 * _GRID_HEADER
_COIL2_SIGN = _COIL2_GRID + 1
_GRID_DATA = _COIL2_SIGN + 1

# Status bits returned by the kernels.
_NEAR_STOP = 1
"""(_begin_physics_step) A joint may reach its hard stop within this physics step: secure
the stops (second constraint pass)."""
_STOP_MASK = (1 << N_JOINTS) - 1
"""(_finish_sample) Bit j set: joint j + 1 at its hard stop."""
_REFILL = 1 << N_JOINTS
"""The encoder noise block is used up: draw the next one before the next kernel call."""

STOP_RECOVERY = 0.25
"""Fraction of a hard-stop penetration removed per physics step (only an unpredicted push
penetrates, see :func:`_stop_margins`)."""

STOP_CONTACT_ZONE_RAD = 1e-5
"""A joint this close to (or beyond) its stop keeps its stop constraint active, rad, so that
a push through the chain in the same step cannot drive it in."""

STOP_NEAR_ZONE_RAD = math.radians(1.0)
"""Distance from a stop within which a physics step is secured by the predicting second
constraint pass, on top of one step of travel, rad. Covers one step of acceleration up to
h⁻²·1 deg = 7e4 rad/s² (the strongest coil on the lightest mode reaches 6e4 rad/s²)."""

_STOP_EPSILON_RAD = 1e-9
"""Margin above the landing target that makes MuJoCo instantiate a stop row, rad."""


@numba.njit(cache=True)
def _grid_torque(params: FloatArray, grid: int, theta: float, current: float) -> float:
    """:func:`~spine_control.core.kernels.interpolate_grid` of grid ``grid`` in ``params``
    (the arithmetic of ``TorqueGrid.interpolate``), N·m."""
    header = _GRIDS + _GRID_HEADER * grid
    n_angles, n_currents = int(params[header]), int(params[header + 1])
    angles, currents = int(params[header + 3]), int(params[header + 4])
    table = int(params[header + 5])
    return interpolate_grid(params, angles, n_angles, currents, n_currents, table, theta,
                            current)


@numba.njit(cache=True)
def _coil_torques(params: FloatArray, theta: FloatArray, currents: FloatArray,
                  torque: FloatArray) -> None:
    """Net coil torque per joint (N·m) into ``torque`` (5,), for angles (5,) and currents (10,):
    ``τ_j = map.torque(1, θ_j, i_j1) + map.torque(2, θ_j, i_j2)``."""
    coil2_grid, coil2_sign = int(params[_COIL2_GRID]), params[_COIL2_SIGN]
    for joint in range(N_JOINTS):
        torque[joint] = 0.0
    for coil in range(N_COILS):
        current = currents[coil]
        grid, sign = (coil2_grid, coil2_sign) if coil & 1 else (0, 1.0)
        if current == 0.0 and params[_GRIDS + _GRID_HEADER * grid + 2] != 0.0:
            continue
        joint = coil >> 1
        torque[joint] += sign * _grid_torque(params, grid, sign * theta[joint], current)


@numba.njit(cache=True)
def _electrical(state: FloatArray, params: FloatArray, theta: FloatArray,
                omega: FloatArray) -> None:
    """Advance every coil's PI loop over one physics step
    (:class:`~spine_sim.plant_config.CurrentLoopConfig`); the mean currents go to
    ``state[_MEAN:]``. Idle coils (zero set-point, integrator and
    current, which provably stay zero) are skipped; a free-wheeling coil (PI output ≤ 0 all
    step) is advanced in closed form."""
    kp, ki_dt, vbus = params[_KP], params[_KI_DT], params[_VBUS]
    dt, n_sub, limit = params[_DT_E], int(params[_N_SUB]), params[_LIMIT]
    gap, l0, l_sigma = params[_GAP], params[_L0], params[_L_SIGMA]
    resistance, sin_range, coil_range = params[_RESISTANCE], params[_SIN_RANGE], params[_COIL_RANGE]
    for index in range(N_COILS):
        target = state[_SETPOINT + index]
        current = state[_CURRENT + index]
        integral = state[_INTEGRATOR + index]
        if target == 0.0 and integral == 0.0 and current <= CURRENT_FLOOR_A:
            state[_CURRENT + index] = 0.0
            state[_VOLTAGE + index] = 0.0
            state[_MEAN + index] = 0.0
            continue
        joint = index >> 1
        sign = -1.0 if index & 1 else 1.0
        angle = sign * theta[joint]  # clamped: a stop impact may overshoot the range
        if angle > coil_range:
            angle = coil_range
        elif angle < -coil_range:
            angle = -coil_range
        gamma = 1.0 - gap * math.sin(angle) / sin_range
        inductance = l_sigma + l0 / gamma
        slope = sign * l0 * gap * math.cos(angle) / (sin_range * gamma * gamma)  # dL/dθ_j
        r_eff = resistance + slope * omega[joint]
        x = r_eff * dt / inductance
        decay = math.exp(-x)
        if decay < 1.0 and kp * (target - current * decay ** float(n_sub - 1)) + integral <= 0.0:
            # The PI output stays <= 0 for the whole step (it rises as the current decays,
            # so its last sample is its largest): v = 0, the integrator is frozen
            # (error <= 0) and the current decays freely, i_k = decay^k·i_0, closed form.
            power = decay ** float(n_sub)
            state[_MEAN + index] = current * decay * (1.0 - power) / (1.0 - decay) / n_sub
            state[_CURRENT + index] = current * power
            state[_VOLTAGE + index] = 0.0
            continue
        gain = -math.expm1(-x) / r_eff if abs(x) > 1e-12 else dt / inductance
        total = 0.0
        voltage = 0.0
        for _ in range(n_sub):
            error = target - current
            output = kp * error + integral
            if 0.0 < output < vbus:
                new = decay * current + gain * output
                if new <= limit:  # linear region: the common case, kept short
                    current = new
                    voltage = output
                    integral += ki_dt * error
                    if integral < 0.0:
                        integral = 0.0
                    elif integral > vbus:
                        integral = vbus
                    total += current
                    continue
            if output <= 0.0:
                voltage = 0.0
                current *= decay
                if error > 0.0:
                    integral += ki_dt * error
                    if integral > vbus:
                        integral = vbus
            else:
                voltage = output if output < vbus else vbus
                new = decay * current + gain * voltage
                if new > limit:  # over-current trip: the PWM is cut at the limit
                    free = decay * current
                    if free >= limit:
                        voltage, new = 0.0, free
                    else:
                        voltage, new = (limit - free) / gain, limit
                    saturated = True
                else:
                    saturated = output >= vbus
                current = new
                if not saturated or error < 0.0:
                    integral += ki_dt * error
                    if integral < 0.0:
                        integral = 0.0
                    elif integral > vbus:
                        integral = vbus
            total += current
        state[_CURRENT + index] = current
        state[_INTEGRATOR + index] = integral
        state[_VOLTAGE + index] = voltage
        state[_MEAN + index] = total / n_sub


_low_pass_step = numba.njit(cache=True)(low_pass_step)
""":func:`~spine_control.core.filters.low_pass_step` compiled for the encoder kernel."""


@numba.njit(cache=True)
def _sample_encoder(state: FloatArray, params: FloatArray, theta: FloatArray,
                    filter_velocity: bool) -> None:
    """One encoder reading of the true angles (:class:`~spine_sim.plant_config.EncoderConfig`):
    noise, ADC quantisation, then (``filter_velocity``) the low-passed finite-difference
    velocity."""
    sigma, step = params[_SIGMA], params[_RESOLUTION]
    alpha, rate = params[_ALPHA], 1.0 / params[_H]
    row = _NOISE + N_JOINTS * int(state[_NOISE_INDEX])
    if sigma > 0.0:
        state[_NOISE_INDEX] += 1.0
    for joint in range(N_JOINTS):
        value = theta[joint]
        if sigma > 0.0:
            value = value + sigma * state[row + joint]
        if step != 0.0:
            value = step * math.floor(value / step + 0.5)
        if filter_velocity:
            state[_ENC_VEL + joint] = _low_pass_step(
                state[_ENC_VEL + joint], (value - state[_ENC_POS + joint]) * rate, alpha)
        state[_ENC_POS + joint] = value


@numba.njit(cache=True)
def _stop_margins(params: FloatArray, qpos: FloatArray, qvel: FloatArray,
                  margin: FloatArray) -> bool:
    """Per-step MuJoCo limit margins of the hard stops (speculative stops); True when a joint
    is near enough to a stop for the step to be secured by :func:`_secure_stops`.

    The stop rows use ``solref = (−1/h², 0)`` with a constant impedance
    (:func:`~spine_sim.chain_model.build_mjcf`), so an active row with violation
    ``r = dist − margin < 0`` demands a separating acceleration of at least ``−r/h²``: the
    joint must end the (semi-implicit Euler) step no further in than ``dist − h·v_c − r``.
    Choosing ``margin = h·v_c + T`` makes that bound the landing target ``T``: the stop
    itself (``T = 0``) for a joint outside it, ``(1 − STOP_RECOVERY)·dist`` for one inside.
    The row exists exactly when the joint's current velocity would carry it past the target
    within the step (``dist < margin``), and the solver pushes only as much as needed
    (MuJoCo limit rows are inequalities): a joint due to hit its stop lands on it at the end
    of the step instead of one step of travel beyond, at any speed below range/h. Only the
    nearer stop of each joint is watched (the margin is capped at the range, the other stop
    being at least that far)."""
    step, limit = params[_H], params[_RANGE]
    near = False
    for joint in range(N_JOINTS):
        side = 1.0 if qpos[joint] >= 0.0 else -1.0
        distance = limit - side * qpos[joint]
        closing = side * qvel[joint]
        value = step * closing + (1.0 - STOP_RECOVERY) * min(distance, 0.0) + _STOP_EPSILON_RAD
        if distance < STOP_CONTACT_ZONE_RAD:
            value = max(value, distance + _STOP_EPSILON_RAD)
        margin[joint] = min(value, limit)
        if distance < step * max(closing, 0.0) + STOP_NEAR_ZONE_RAD:
            near = True
    return near


@numba.njit(cache=True)
def _secure_stops(params: FloatArray, qpos: FloatArray, qvel: FloatArray, qacc: FloatArray,
                  margin: FloatArray) -> bool:
    """Second pass of a step near a stop, after ``mj_forward`` with :func:`_stop_margins`:
    a joint without a stop row whose predicted end-of-step position (``qacc`` includes what
    the other constraints do to it through the chain) passes its landing target gets a row
    (``margin = dist + ε``: no acceleration towards the stop in this step). True when a row
    was added (``mj_forward`` must run again)."""
    step, limit = params[_H], params[_RANGE]
    added = False
    for joint in range(N_JOINTS):
        side = 1.0 if qpos[joint] >= 0.0 else -1.0
        distance = limit - side * qpos[joint]
        if distance < margin[joint]:
            continue
        closing = side * (qvel[joint] + step * qacc[joint])
        target = (1.0 - STOP_RECOVERY) * min(distance, 0.0)
        if distance - step * closing < target - _STOP_EPSILON_RAD:
            margin[joint] = min(distance + _STOP_EPSILON_RAD, limit)
            added = True
    return added


@numba.njit(cache=True)
def _load_setpoints(state: FloatArray, params: FloatArray, setpoints: FloatArray) -> int:
    """Clamp and store the set-points of a ``step()``; return the index of the first
    invalid one (not finite or negative: nothing is stored) or −1."""
    for index in range(N_COILS):
        value = setpoints[index]
        if not (math.isfinite(value) and value >= 0.0):
            return index
    limit = params[_LIMIT]
    for index in range(N_COILS):
        value = setpoints[index]
        state[_CLAMPED + index] = 1.0 if value > limit else 0.0
        state[_SETPOINT + index] = min(value, limit)
    return -1


@numba.njit(cache=True)
def _begin_physics_step(state: FloatArray, params: FloatArray, setpoints: FloatArray,
                        qpos: FloatArray, qvel: FloatArray, qfrc_applied: FloatArray,
                        margin: FloatArray) -> int:
    """Everything of one physics step but the multibody: the set-points (as
    :func:`_load_setpoints`; an invalid one returns ``−1 − index`` with the state untouched),
    the encoder sample of the previous step (if pending), the current loops (or ideal
    currents), the coil torque into ``qfrc_applied`` (angle at the start of the step, mean
    currents over it) and the stop margins. Returns the status bits (_NEAR_STOP, _REFILL)."""
    bad = _load_setpoints(state, params, setpoints)
    if bad >= 0:
        return -1 - bad
    if state[_PENDING] != 0.0:
        _sample_encoder(state, params, qpos, True)
    if params[_IDEAL] != 0.0:
        for index in range(N_COILS):
            state[_CURRENT + index] = state[_SETPOINT + index]
            state[_MEAN + index] = state[_SETPOINT + index]
    else:
        _electrical(state, params, qpos, qvel)
    _coil_torques(params, qpos, state[_MEAN:_MEAN + N_COILS], state[_TORQUE:_TORQUE + N_JOINTS])
    for joint in range(N_JOINTS):
        qfrc_applied[joint] = state[_TORQUE + joint]
    status = _NEAR_STOP if _stop_margins(params, qpos, qvel, margin) else 0
    state[_PENDING] = 1.0
    if state[_NOISE_INDEX] >= NOISE_ROWS:
        status |= _REFILL
    return status


@numba.njit(cache=True)
def _finish_sample(state: FloatArray, params: FloatArray, qpos: FloatArray) -> int:
    """Bring the measurement part of ``state`` up to date (the pending encoder sample).
    Returns the hard-stop flags (_STOP_MASK bits: true angle within HARD_STOP_TOLERANCE_RAD
    of, or beyond, ±range) and the _REFILL bit."""
    if state[_PENDING] != 0.0:
        _sample_encoder(state, params, qpos, True)
        state[_PENDING] = 0.0
    at_stop = params[_RANGE] - HARD_STOP_TOLERANCE_RAD
    status = _REFILL if state[_NOISE_INDEX] >= NOISE_ROWS else 0
    for joint in range(N_JOINTS):
        if abs(qpos[joint]) >= at_stop:
            status |= 1 << joint
    return status


@numba.njit(cache=True)
def _restart_encoder(state: FloatArray, params: FloatArray, qpos: FloatArray) -> None:
    """Encoder after a reset: one sample of the rest pose, velocity estimate 0."""
    _sample_encoder(state, params, qpos, False)
    for joint in range(N_JOINTS):
        state[_ENC_VEL + joint] = 0.0
    state[_PENDING] = 0.0


def _pack_grids(torque_map: TorqueMap) -> list[float]:
    """The torque grids as the ``params[_GRIDS:]`` block read by :func:`_grid_torque`."""
    grids = [torque_map.coil1] if torque_map.coil2 is None else [torque_map.coil1,
                                                                 torque_map.coil2]
    header = [0.0] * (_GRID_DATA - _GRIDS)
    data: list[float] = []
    for index, grid in enumerate(grids):
        n_angles, n_currents = grid.angles_rad.size, grid.currents_a.size
        zero = grid.currents_a[0] == 0.0 and not np.any(grid.torque_nm[:, 0])
        start = _GRID_DATA + len(data)
        header[_GRID_HEADER * index:_GRID_HEADER * (index + 1)] = [
            n_angles, n_currents, float(zero), start, start + n_angles,
            start + n_angles + n_currents,
        ]
        data += [*grid.angles_rad.tolist(), *grid.currents_a.tolist(),
                 *grid.torque_nm.ravel().tolist()]
    # Coil 2: its own grid, or coil 1's mirrored, tau_2(theta, i) = -tau_1(-theta, i).
    header[_COIL2_GRID - _GRIDS:] = [1.0, 1.0] if torque_map.coil2 is not None else [0.0, -1.0]
    return header + data


def pack_params(config: PlantConfig, coil: ReluctanceModel, joint_range_rad: float,
                current_limit_a: float, torque_map: TorqueMap) -> FloatArray:
    """The kernels' parameter vector: the current loops of ``config`` with the coil's ``L(θ)``
    and ``R``, the physics step, the joint range (rad), the current limit (A), the encoder
    model and the torque grids."""
    h = config.physics_timestep_s
    loop, enc = config.current_loop, config.encoder
    n_sub = config.electrical_substeps
    dt_e = h / n_sub
    values = [0.0] * _GRIDS
    values[_KP] = loop.kp_v_per_a
    values[_KI_DT] = loop.ki_v_per_a_s * dt_e
    values[_VBUS] = loop.bus_voltage_v
    values[_DT_E] = dt_e
    values[_N_SUB] = n_sub
    values[_LIMIT] = current_limit_a
    values[_GAP] = coil.gap_coefficient
    values[_L0] = coil.l0_h
    values[_L_SIGMA] = coil.l_sigma_h
    values[_RESISTANCE] = coil.resistance_ohm
    values[_SIN_RANGE] = math.sin(math.radians(coil.range_deg))
    values[_COIL_RANGE] = math.radians(coil.range_deg)
    values[_H] = h
    values[_RANGE] = joint_range_rad
    values[_SIGMA] = enc.noise_std_rad
    values[_RESOLUTION] = enc.resolution_rad
    values[_ALPHA] = low_pass_gain(enc.velocity_cutoff_hz, h)
    values[_IDEAL] = float(config.ideal_current)
    return np.array(values + _pack_grids(torque_map))
