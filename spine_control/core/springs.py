"""Distributed springs (paper Sec. II-E, Table I): rates, and bounds for choosing them.

* :func:`table_i` reproduces Table I from the spring counts (14.2 and 4.69 lbs/in) and the
  lever arm that Table I itself implies, and compares it with the printed rates.
* :func:`spring_rate_lower_bound`: the paper's lower bound, peak gravitational torque over
  the joint range divided by the range.
* :func:`spring_rate_upper_bound`: the largest spring rate for which a trajectory's required
  actuator torque τ_req + K·θ stays within the actuator's capability.

Spring torque convention: a joint spring exerts −K·θ, so the actuator must supply
τ_req + K·θ, where τ_req is the rigid-body torque requirement (N·m) and θ is the deviation
from straight (rad).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from spine_control.core.dynamics import DynamicsModel
from spine_control.core.params import N_JOINTS, TABLE_I_NM_PER_DEG, SpineParams, SpringSpec

RAD_PER_DEG = math.pi / 180.0

CapabilityFn = Callable[[int, np.ndarray, int], ArrayLike]
"""``capability(joint_index, theta, sign) -> N·m``.

``joint_index`` is 0-based (0 = joint 1); ``theta`` an array of that joint's angles in rad;
``sign`` is +1 (coil 1, counter-clockwise) or −1 (coil 2, clockwise). Returns, for each
angle, the signed torque bound the actuator can reach on that side: ≥ 0 for ``sign = +1``,
≤ 0 for ``sign = −1``. It must accept an array and return an array of the same shape (or
a scalar).
"""


@dataclass(frozen=True)
class TableIRow:
    """One joint of Table I, computed from the spring counts versus printed.

    Attributes:
        joint: joint number, 1-based.
        spring_1_count: number of 14.2 lbs/in springs.
        spring_2_count: number of 4.69 lbs/in springs.
        computed_nm_per_deg: (n1·k1 + n2·k2)·r², N·m/deg.
        printed_nm_per_deg: the paper's Table I value, N·m/deg.
        deviation_nm_per_deg: computed − printed, N·m/deg.
        deviation_percent: 100·(computed − printed)/printed.
    """

    joint: int
    spring_1_count: int
    spring_2_count: int
    computed_nm_per_deg: float
    printed_nm_per_deg: float
    deviation_nm_per_deg: float
    deviation_percent: float


@dataclass(frozen=True)
class TableI:
    """Table I reproduced (see :func:`table_i`).

    Attributes:
        lever_arm_m: lever arm r used, m (k_t = k_lin·r²).
        rows: joints 1..5.
    """

    lever_arm_m: float
    rows: tuple[TableIRow, ...]

    @property
    def max_abs_deviation_percent(self) -> float:
        """Largest |deviation| from the printed table, percent."""
        return max(abs(row.deviation_percent) for row in self.rows)

    def format(self) -> str:
        """Plain-text table for reports."""
        lines = [
            f'Table I reproduced with lever arm r = {1000.0 * self.lever_arm_m:.2f} mm',
            'joint  n(14.2)  n(4.69)  computed Nm/deg  printed Nm/deg  deviation',
        ]
        for row in self.rows:
            lines.append(
                f'{row.joint:5d}  {row.spring_1_count:7d}  {row.spring_2_count:7d}  '
                f'{row.computed_nm_per_deg:15.4f}  {row.printed_nm_per_deg:14.4f}  '
                f'{row.deviation_percent:+8.2f} %'
            )
        return '\n'.join(lines)


def table_i(spec: SpringSpec | None = None) -> TableI:
    """Reproduce Table I from the spring counts and compare it with the printed rates.

    With the lever arm Table I implies (one 4.69 lbs/in spring = 0.0306 N·m/deg at joint 5),
    joints 1, 2, 4, 5 match to the printed digits but joint 3 (three 4.69 lbs/in springs)
    gives 3 × 0.0306 = 0.0918 N·m/deg against the printed 0.0927 (−1.0 %): the printed value
    cannot come from the printed counts with one common lever arm.
    """
    spec = spec if spec is not None else SpringSpec()
    computed = spec.rates_nm_per_deg()
    rows = []
    for index in range(N_JOINTS):
        printed = TABLE_I_NM_PER_DEG[index]
        deviation = float(computed[index]) - printed
        rows.append(
            TableIRow(
                joint=index + 1,
                spring_1_count=spec.spring_1_count[index],
                spring_2_count=spec.spring_2_count[index],
                computed_nm_per_deg=float(computed[index]),
                printed_nm_per_deg=printed,
                deviation_nm_per_deg=deviation,
                deviation_percent=100.0 * deviation / printed,
            )
        )
    return TableI(spec.effective_lever_arm_m, tuple(rows))


@dataclass(frozen=True)
class SpringRateLowerBound:
    """Per-joint lower bound on the spring rate (paper Sec. II-E).

    Attributes:
        nm_per_rad: bound, N·m/rad, shape (5,).
        nm_per_deg: bound, N·m/deg, shape (5,).
        peak_gravity_torque_nm: peak |g_j| over the range, N·m, shape (5,).
        worst_case_theta_rad: the joint angles where each joint's peak occurs, rad,
            shape (5, 5) (row j for joint j+1).
        range_rad: the deflection the peak torque is divided by, rad.
    """

    nm_per_rad: np.ndarray
    nm_per_deg: np.ndarray
    peak_gravity_torque_nm: np.ndarray
    worst_case_theta_rad: np.ndarray
    range_rad: float


def _range_corners(limit_rad: float) -> np.ndarray:
    """All 2⁵ corners of the box [−limit, +limit]⁵, shape (32, 5)."""
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=N_JOINTS)))
    return limit_rad * signs


def spring_rate_lower_bound(model: DynamicsModel, params: SpineParams) -> SpringRateLowerBound:
    """Lower bound K_j ≥ max |g_j(θ)| / θ_max for each joint (paper Sec. II-E).

    "Peak over the range": the maximum of |g_j| over every pose with each joint within
    ±θ_max (``params.joint_range_deg``), divided by θ_max, the largest deflection of one
    joint from straight. Every COM's horizontal offset from joint j is a sum of
    ``−a·sin(θ_1 + … + θ_k)`` terms with a > 0, each monotonic in every joint angle (the
    joints below j included) while the cumulative tilt stays below 90 deg (5 × 4.5 = 22.5 deg
    here). The maximum of |g_j| is hence at a corner of the range box: the corner with all
    joints deflected together to the same side, where the spring at joint j exerts
    K_j·θ_max against g_j. The 32 corners are searched, so the result does not rest on
    that argument; the tests check that no interior pose exceeds it.

    This is the paper's criterion and a necessary one: with K_j below it, the spine fully
    bent to one side needs coil torque to stay there. It does not make every pose in the range
    current-free (a joint at 0 under tilted neighbours still carries gravity torque).

    Args:
        model: any dynamics model; only ``gravity`` is used (the paper model gives the
            paper's bound; ``ExactModel(params, include_top_core=True)`` adds the I-core).
        params: supplies ``joint_range_deg``.
    """
    limit = params.joint_range_rad
    corners = _range_corners(limit)
    torques = np.abs(np.asarray(model.gravity(corners)))
    worst = np.argmax(torques, axis=0)
    peak = torques[worst, np.arange(N_JOINTS)]
    per_rad = peak / limit
    return SpringRateLowerBound(
        nm_per_rad=per_rad,
        nm_per_deg=per_rad * RAD_PER_DEG,
        peak_gravity_torque_nm=peak,
        worst_case_theta_rad=corners[worst],
        range_rad=limit,
    )


def vertical_stiffness_margin(model: DynamicsModel, rates_nm_per_rad: ArrayLike) -> float:
    """Smallest eigenvalue of diag(K) + ∂g/∂θ at straight, N·m/rad.

    Positive means straight is a stable equilibrium of the unpowered spine with these
    springs (the gravity stiffness ∂g/∂θ is negative: gravity tips the spine over). The
    Jacobian is taken by central differences with a 1e-6 rad step.
    """
    rates = np.asarray(rates_nm_per_rad, dtype=float)
    if rates.shape != (N_JOINTS,):
        raise ValueError(f'rates_nm_per_rad: expected shape (5,), got {rates.shape}')
    step = 1e-6
    probes = step * np.eye(N_JOINTS)
    jacobian = (np.asarray(model.gravity(probes)) - np.asarray(model.gravity(-probes))).T / (
        2.0 * step
    )
    stiffness = np.diag(rates) + 0.5 * (jacobian + jacobian.T)
    return float(np.linalg.eigvalsh(stiffness).min())


@dataclass(frozen=True)
class SpringRateUpperBound:
    """Spring rates for which a trajectory stays within the actuator capability.

    For joint j, the rates K ≥ 0 with bound_−(θ) ≤ τ_req + K·θ ≤ bound_+(θ) at every sample
    form an interval ``[nm_per_rad_min[j], nm_per_rad[j]]`` (empty when ``feasible[j]`` is
    false).

    Attributes:
        nm_per_rad: largest admissible rate, N·m/rad (``inf`` when unbounded), shape (5,).
        nm_per_deg: the same in N·m/deg.
        nm_per_rad_min: smallest admissible rate (≥ 0) the trajectory imposes, N·m/rad.
        feasible: whether any rate K ≥ 0 works, shape (5,).
    """

    nm_per_rad: np.ndarray
    nm_per_deg: np.ndarray
    nm_per_rad_min: np.ndarray
    feasible: np.ndarray


def spring_rate_upper_bound(
    theta: ArrayLike,
    required_torque: ArrayLike,
    capability: CapabilityFn,
) -> SpringRateUpperBound:
    """Largest spring rate K_j such that τ_req + K_j·θ stays within the capability.

    The actuator torque a = τ_req + K·θ is linear in K at each sample, so each sample
    bounds K from one side (θ > 0: K ≤ (bound_+ − τ)/θ and K ≥ (bound_− − τ)/θ; θ < 0:
    the reverse); samples at θ = 0 do not depend on K and make the joint infeasible when
    τ_req alone is out of the capability.

    Args:
        theta: joint angles along the trajectory, rad, shape (N, 5).
        required_torque: rigid-body torque requirement at those samples, N·m, shape (N, 5)
            (e.g. ``ExactModel.inverse_dynamics``).
        capability: see :data:`CapabilityFn`.

    Raises:
        ValueError: on mismatched shapes or a capability of the wrong sign.
    """
    theta = np.asarray(theta, dtype=float)
    tau = np.asarray(required_torque, dtype=float)
    if theta.ndim != 2 or theta.shape[1] != N_JOINTS or tau.shape != theta.shape:
        raise ValueError(
            f'theta and required_torque: expected equal shapes (N, 5), got '
            f'{theta.shape} and {tau.shape}'
        )
    upper = np.full(N_JOINTS, np.inf)
    lower = np.zeros(N_JOINTS)
    feasible = np.ones(N_JOINTS, dtype=bool)
    for j in range(N_JOINTS):
        q, t = theta[:, j], tau[:, j]
        high = np.broadcast_to(np.asarray(capability(j, q, +1), dtype=float), q.shape)
        low = np.broadcast_to(np.asarray(capability(j, q, -1), dtype=float), q.shape)
        if np.any(high < 0.0) or np.any(low > 0.0):
            raise ValueError(
                f'capability for joint {j + 1}: expected >= 0 for sign +1 and <= 0 for sign -1'
            )
        pos, neg, zero = q > 0.0, q < 0.0, q == 0.0
        caps_k = np.concatenate([(high - t)[pos] / q[pos], (low - t)[neg] / q[neg]])
        floors_k = np.concatenate([(low - t)[pos] / q[pos], (high - t)[neg] / q[neg]])
        if caps_k.size:
            upper[j] = caps_k.min()
        if floors_k.size:
            lower[j] = max(0.0, floors_k.max())
        feasible[j] = bool(
            lower[j] <= upper[j] and np.all((low[zero] <= t[zero]) & (t[zero] <= high[zero]))
        )
    return SpringRateUpperBound(
        nm_per_rad=upper,
        nm_per_deg=upper * RAD_PER_DEG,
        nm_per_rad_min=lower,
        feasible=feasible,
    )
