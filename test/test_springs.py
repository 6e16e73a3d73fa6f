"""Table I reproduction and the spring-rate bounds of Sec. II-E."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from spine_control.core.dynamics import ExactModel, PaperModel
from spine_control.core.params import (
    LBS_PER_IN_TO_N_PER_M,
    N_JOINTS,
    TABLE_I_NM_PER_DEG,
    SpringSpec,
    load_spine_params,
)
from spine_control.core.springs import (
    spring_rate_lower_bound,
    spring_rate_upper_bound,
    table_i,
    vertical_stiffness_margin,
)

PARAMS = load_spine_params()
RANGE = math.radians(4.5)
angles = arrays(np.float64, N_JOINTS, elements=st.floats(-RANGE, RANGE))


# --- Table I --------------------------------------------------------------------------------


def test_table_i_matches_printed_rates_except_joint_3():
    table = table_i()
    rows = {row.joint: row for row in table.rows}
    for joint in (1, 2, 4, 5):
        assert abs(rows[joint].deviation_nm_per_deg) <= 5e-5  # the printed 4th decimal
    # Three 4.69 lbs/in springs are three joint-5 units: 0.0918, not the printed 0.0927.
    assert rows[3].computed_nm_per_deg == pytest.approx(3 * TABLE_I_NM_PER_DEG[4], rel=1e-12)
    assert rows[3].computed_nm_per_deg == pytest.approx(0.0918, abs=5e-5)
    assert rows[3].deviation_percent == pytest.approx(-0.97, abs=0.01)
    assert table.max_abs_deviation_percent == pytest.approx(abs(rows[3].deviation_percent))


def test_table_i_lever_arm_is_implied_by_joint_5():
    table = table_i()
    k2 = 4.69 * LBS_PER_IN_TO_N_PER_M
    assert k2 * table.lever_arm_m**2 * math.pi / 180 == pytest.approx(TABLE_I_NM_PER_DEG[4])
    assert 0.04 < table.lever_arm_m < 0.05


def test_table_i_follows_a_given_spec_and_formats_every_joint():
    table = table_i(SpringSpec(spring_2_count=(2, 1, 3, 2, 2), lever_arm_m=0.05))
    assert table.lever_arm_m == 0.05
    k2 = 4.69 * LBS_PER_IN_TO_N_PER_M
    expected_joint_5 = 2 * k2 * 0.05**2 * math.pi / 180
    assert table.rows[4].computed_nm_per_deg == pytest.approx(expected_joint_5, rel=1e-12)
    assert table.rows[4].computed_nm_per_deg == pytest.approx(table.rows[3].computed_nm_per_deg)
    text = table.format()
    assert len(text.splitlines()) == 2 + N_JOINTS and '0.0927' in text


# --- Lower bound ----------------------------------------------------------------------------


def test_lower_bound_joint_5_is_written_out():
    bound = spring_rate_lower_bound(PaperModel(PARAMS), PARAMS)
    peak = 0.31 * 9.81 * 0.02208 * math.sin(5 * RANGE)
    assert bound.peak_gravity_torque_nm[4] == pytest.approx(peak, rel=1e-12)
    assert bound.nm_per_rad[4] == pytest.approx(peak / RANGE, rel=1e-12)
    assert bound.nm_per_deg[4] == pytest.approx(peak / 4.5, rel=1e-12)


def test_lower_bound_worst_case_is_all_joints_to_one_side():
    bound = spring_rate_lower_bound(PaperModel(PARAMS), PARAMS)
    for row in bound.worst_case_theta_rad:
        assert np.allclose(row, RANGE) or np.allclose(row, -RANGE)


@given(angles)
def test_no_pose_in_range_exceeds_the_peak_gravity_torque(theta):
    model = ExactModel(PARAMS, include_top_core=True)
    bound = spring_rate_lower_bound(model, PARAMS)
    assert np.all(np.abs(model.gravity(theta)) <= bound.peak_gravity_torque_nm + 1e-15)


def test_lower_bound_decreases_up_the_spine_and_table_i_meets_it():
    for model in (PaperModel(PARAMS), ExactModel(PARAMS, include_top_core=True)):
        bound = spring_rate_lower_bound(model, PARAMS)
        assert np.all(np.diff(bound.nm_per_deg) < 0.0)
        assert np.all(PARAMS.spring_rates_nm_per_deg > bound.nm_per_deg)
    paper = spring_rate_lower_bound(PaperModel(PARAMS), PARAMS)
    core = spring_rate_lower_bound(ExactModel(PARAMS, include_top_core=True), PARAMS)
    assert np.all(core.nm_per_rad > paper.nm_per_rad)


def test_vertical_is_stable_with_table_i_springs_and_unstable_without():
    model = PaperModel(PARAMS)
    assert vertical_stiffness_margin(model, PARAMS.spring_rates_nm_per_rad) > 0.0
    assert vertical_stiffness_margin(model, np.zeros(N_JOINTS)) < 0.0
    with pytest.raises(ValueError):
        vertical_stiffness_margin(model, np.zeros(3))


# --- Upper bound ----------------------------------------------------------------------------


def _constant_capability(level: float):
    def capability(joint_index: int, theta: np.ndarray, sign: int) -> np.ndarray:
        return sign * level * (1.0 + joint_index) * np.ones_like(theta)

    return capability


def _actuator_margin(theta, tau, rates, capability):
    actuator = tau + rates * theta
    margins = np.empty(N_JOINTS)
    for j in range(N_JOINTS):
        high = capability(j, theta[:, j], +1)
        low = capability(j, theta[:, j], -1)
        a = actuator[:, j]
        margins[j] = np.where(a >= 0, high - a, a - low).min()
    return margins


def _swing():
    t = np.linspace(0.0, 0.5, 201)
    theta = RANGE * np.sin(2 * np.pi * 2.0 * t)[:, None] * np.ones(N_JOINTS)
    ddtheta = -((2 * np.pi * 2.0) ** 2) * theta
    dtheta = RANGE * 2 * np.pi * 2.0 * np.cos(2 * np.pi * 2.0 * t)[:, None] * np.ones(N_JOINTS)
    tau = ExactModel(PARAMS, include_top_core=True).inverse_dynamics(theta, dtheta, ddtheta)
    return theta, tau


def test_upper_bound_is_the_largest_rate_that_stays_within_capability():
    theta, tau = _swing()
    capability = _constant_capability(0.5)
    bound = spring_rate_upper_bound(theta, tau, capability)
    assert np.all(bound.feasible) and np.all(np.isfinite(bound.nm_per_rad))
    at_bound = _actuator_margin(theta, tau, bound.nm_per_rad, capability)
    above = _actuator_margin(theta, tau, bound.nm_per_rad * 1.01 + 1e-6, capability)
    assert np.all(at_bound >= -1e-12)
    assert np.all(above < 0.0)
    assert np.all(bound.nm_per_rad >= bound.nm_per_rad_min)
    np.testing.assert_allclose(bound.nm_per_deg, bound.nm_per_rad * math.pi / 180)


def test_upper_bound_reports_a_trajectory_minimum_rate_when_gravity_needs_springs():
    theta, tau = _swing()
    capability = _constant_capability(0.05)
    bound = spring_rate_upper_bound(theta, tau, capability)
    # Joint 1 needs ~0.9 N·m at the ends of the swing; 0.05 N·m of coil needs a spring.
    assert bound.nm_per_rad_min[0] > 0.0 and bound.feasible[0]
    mid = 0.5 * (bound.nm_per_rad_min + bound.nm_per_rad)
    assert _actuator_margin(theta, tau, mid, capability)[0] >= 0.0
    below = _actuator_margin(theta, tau, bound.nm_per_rad_min * 0.98, capability)
    assert below[0] < 0.0


def test_upper_bound_infeasible_when_torque_at_zero_angle_exceeds_capability():
    theta = np.zeros((3, N_JOINTS))
    tau = np.full((3, N_JOINTS), 1.0)
    bound = spring_rate_upper_bound(theta, tau, _constant_capability(0.1))
    assert not np.any(bound.feasible)
    assert np.all(np.isinf(bound.nm_per_rad))


def test_upper_bound_rejects_wrong_sign_and_shapes():
    theta, tau = _swing()

    def unsigned(joint_index, q, sign):
        return np.ones_like(q)

    with pytest.raises(ValueError, match='sign'):
        spring_rate_upper_bound(theta, tau, unsigned)
    with pytest.raises(ValueError, match='shape'):
        spring_rate_upper_bound(theta[:, :4], tau, _constant_capability(1.0))
