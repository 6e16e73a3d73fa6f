"""Paper model, exact chain model and the MuJoCo chain built from the same parameters."""

from __future__ import annotations

import math
import sys
import xml.etree.ElementTree as ET

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from spine_control.core.dynamics import (
    PAPER_MASS_MATRIX,
    PAPER_RELATIVE_ERROR_PERCENT,
    DynamicsModel,
    ExactModel,
    PaperModel,
    fit_link_inertia,
    relative_error_percent,
)
from spine_control.core.params import N_JOINTS, SpineParams, load_spine_params
from spine_control.core.scalar_dynamics import ScalarExactModel
from spine_sim.chain_model import ChainGeometry, build_mjcf

PARAMS = load_spine_params()
RANGE = math.radians(4.5)


def _vectors(bound: float):
    return arrays(np.float64, N_JOINTS, elements=st.floats(-bound, bound))


angles = _vectors(RANGE)
velocities = _vectors(10.0)
accelerations = _vectors(200.0)


def _potential_energy(model: ExactModel, theta: np.ndarray) -> float:
    masses = np.array([body.mass_kg for body in model.bodies])
    return float(model.params.gravity_mps2 * masses @ model.com_positions(theta)[:, 1])


# --- Eq. (3) and Eq. (4) --------------------------------------------------------------------


def test_exact_model_reproduces_eq3_at_zero_configuration():
    mass = ExactModel(PARAMS).mass_matrix(np.zeros(N_JOINTS))
    assert np.abs(mass - PAPER_MASS_MATRIX).max() <= 1e-4


@pytest.mark.parametrize('sign', [+1.0, -1.0])
def test_exact_model_reproduces_eq4_with_all_joints_at_range(sign):
    error = relative_error_percent(ExactModel(PARAMS), np.full(N_JOINTS, sign * RANGE))
    assert np.abs(error - PAPER_RELATIVE_ERROR_PERCENT).max() <= 0.05


def test_configured_inertia_is_the_fitted_one_and_meets_both_tolerances():
    fit = fit_link_inertia(PARAMS)
    assert fit.feasible_interval_kgm2 is not None
    low, high = fit.feasible_interval_kgm2
    assert low <= PARAMS.link_inertia_kgm2 <= high
    assert PARAMS.link_inertia_kgm2 == pytest.approx(fit.best_kgm2, abs=1e-6)
    assert fit.eq3_max_error_kgm2 <= 1e-4 and fit.eq4_max_error_pp <= 0.05


def test_inertia_outside_the_fitted_interval_fails_eq3():
    fit = fit_link_inertia(PARAMS)
    low, high = fit.feasible_interval_kgm2
    for inertia in (0.9 * low, 1.1 * high):
        model = ExactModel(SpineParams(link_inertia_kgm2=inertia))
        error3 = np.abs(model.mass_matrix(np.zeros(N_JOINTS)) - PAPER_MASS_MATRIX).max()
        error4 = np.abs(
            relative_error_percent(model, np.full(N_JOINTS, RANGE)) - PAPER_RELATIVE_ERROR_PERCENT
        ).max()
        assert error3 > 1e-4 or error4 > 0.05


def test_paper_constants_are_read_only_and_symmetric():
    assert np.array_equal(PAPER_MASS_MATRIX, PAPER_MASS_MATRIX.T)
    assert np.array_equal(PAPER_RELATIVE_ERROR_PERCENT, PAPER_RELATIVE_ERROR_PERCENT.T)
    with pytest.raises(ValueError):
        PAPER_MASS_MATRIX[0, 0] = 1.0


# --- Paper model ----------------------------------------------------------------------------


def test_paper_model_uses_printed_mass_matrix_and_eq2():
    model = PaperModel(PARAMS)
    assert np.array_equal(model.mass_matrix(), PAPER_MASS_MATRIX)
    theta, ddtheta = np.full(N_JOINTS, 0.03), np.arange(1.0, 6.0)
    tau = model.inverse_dynamics(theta, np.ones(N_JOINTS), ddtheta)
    np.testing.assert_allclose(tau, PAPER_MASS_MATRIX @ ddtheta + model.gravity(theta))
    assert model.mass_matrix(np.zeros((3, N_JOINTS))).shape == (3, N_JOINTS, N_JOINTS)


def test_paper_gravity_written_out_for_joint_5_and_joint_1():
    theta = np.array([0.01, -0.02, 0.03, 0.04, -0.05])
    phi = math.pi / 2 + np.cumsum(theta)
    m, g, big_l, lc = 0.31, 9.81, 0.042, 0.02208
    tau = PaperModel(PARAMS).gravity(theta)
    assert tau[4] == pytest.approx(m * g * lc * math.cos(phi[4]), rel=1e-12)
    expected_1 = m * g * sum(((4 - k) * big_l + lc) * math.cos(phi[k]) for k in range(5))
    assert tau[0] == pytest.approx(expected_1, rel=1e-12)


@given(angles)
def test_paper_gravity_equals_exact_point_mass_gravity(theta):
    np.testing.assert_allclose(
        PaperModel(PARAMS).gravity(theta), ExactModel(PARAMS).gravity(theta), atol=1e-14
    )


def test_gravity_sign_counter_clockwise_tilt_needs_clockwise_torque():
    tau = PaperModel(PARAMS).gravity(np.full(N_JOINTS, RANGE))
    assert np.all(tau < 0.0)
    np.testing.assert_allclose(PaperModel(PARAMS).gravity(np.zeros(N_JOINTS)), 0.0, atol=1e-15)


def test_paper_model_rejects_bad_shapes_and_matrices():
    model = PaperModel(PARAMS)
    with pytest.raises(ValueError, match='theta'):
        model.gravity(np.zeros(4))
    with pytest.raises(ValueError, match='positive definite'):
        PaperModel(PARAMS, mass_matrix=-np.eye(N_JOINTS))


def test_both_models_satisfy_the_protocol():
    assert isinstance(PaperModel(PARAMS), DynamicsModel)
    assert isinstance(ExactModel(PARAMS), DynamicsModel)


# --- Exact model: internal consistency ------------------------------------------------------


@pytest.mark.parametrize('top_core', [False, True])
@settings(max_examples=30)
@given(theta=angles)
def test_exact_gravity_is_gradient_of_potential_energy(top_core, theta):
    model = ExactModel(PARAMS, include_top_core=top_core)
    step = 1e-6
    gradient = [
        (_potential_energy(model, theta + step * e) - _potential_energy(model, theta - step * e))
        / (2 * step)
        for e in np.eye(N_JOINTS)
    ]
    np.testing.assert_allclose(model.gravity(theta), gradient, atol=1e-8)


@settings(max_examples=30)
@given(theta=angles, dtheta=velocities)
def test_coriolis_satisfies_energy_identity(theta, dtheta):
    # Passivity: θ̇ᵀ c(θ, θ̇) = ½ θ̇ᵀ Ṁ θ̇ with Ṁ = dM/dθ · θ̇.
    model = ExactModel(PARAMS, include_top_core=True)
    step = 1e-5
    mass_dot = (
        model.mass_matrix(theta + step * dtheta) - model.mass_matrix(theta - step * dtheta)
    ) / (2 * step)
    assert dtheta @ model.coriolis(theta, dtheta) == pytest.approx(
        0.5 * dtheta @ mass_dot @ dtheta, rel=1e-6, abs=1e-8
    )


def test_coriolis_is_quadratic_in_velocity_and_vanishes_at_rest():
    model = ExactModel(PARAMS, include_top_core=True)
    theta, dtheta = np.full(N_JOINTS, 0.05), np.array([1.0, -2.0, 0.5, 3.0, -1.0])
    c = model.coriolis(theta, dtheta)
    assert np.abs(c).max() > 1e-5
    np.testing.assert_allclose(model.coriolis(theta, 2.0 * dtheta), 4.0 * c, rtol=1e-12)
    np.testing.assert_allclose(model.coriolis(theta, np.zeros(N_JOINTS)), 0.0, atol=1e-18)


@given(theta=angles, dtheta=velocities, ddtheta=accelerations)
def test_forward_dynamics_inverts_inverse_dynamics(theta, dtheta, ddtheta):
    model = ExactModel(PARAMS, include_top_core=True)
    tau = model.inverse_dynamics(theta, dtheta, ddtheta)
    np.testing.assert_allclose(model.forward_dynamics(theta, dtheta, tau), ddtheta, atol=1e-8)


def test_batch_evaluation_matches_single_samples():
    rng = np.random.default_rng(3)
    theta = rng.uniform(-RANGE, RANGE, (4, 3, N_JOINTS))
    dtheta = rng.uniform(-5, 5, (4, 3, N_JOINTS))
    ddtheta = rng.uniform(-50, 50, (4, 3, N_JOINTS))
    model = ExactModel(PARAMS, include_top_core=True)
    batch = model.inverse_dynamics(theta, dtheta, ddtheta)
    assert batch.shape == (4, 3, N_JOINTS)
    for index in np.ndindex(4, 3):
        np.testing.assert_allclose(
            batch[index], model.inverse_dynamics(theta[index], dtheta[index], ddtheta[index])
        )


def test_top_core_adds_its_mass_to_every_joint():
    theta = np.full(N_JOINTS, RANGE)
    with_core = ExactModel(PARAMS, include_top_core=True)
    without = ExactModel(PARAMS)
    assert np.all(np.abs(with_core.gravity(theta)) > np.abs(without.gravity(theta)))
    extra = with_core.mass_matrix(np.zeros(N_JOINTS)) - without.mass_matrix(np.zeros(N_JOINTS))
    # Joint 5 sees the core at distance L + d from its axis plus the core's own inertia.
    arm = PARAMS.link_length_m + PARAMS.top_core_com_distance_m
    assert extra[4, 4] == pytest.approx(
        PARAMS.top_core_mass_kg * arm**2 + PARAMS.top_core_inertia_kgm2, rel=1e-12
    )


# --- MuJoCo cross-check ---------------------------------------------------------------------


def _mujoco(top_core: bool, **options) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model = mujoco.MjModel.from_xml_string(build_mjcf(PARAMS, include_top_core=top_core, **options))
    return model, mujoco.MjData(model)


def _mj_inverse(model, data, theta, dtheta, ddtheta) -> np.ndarray:
    data.qpos[:], data.qvel[:], data.qacc[:] = theta, dtheta, ddtheta
    mujoco.mj_inverse(model, data)
    return data.qfrc_inverse.copy()


@pytest.mark.parametrize('top_core', [False, True])
@settings(max_examples=60, deadline=None)
@given(theta=angles, dtheta=velocities, ddtheta=accelerations)
def test_exact_model_matches_mujoco_inverse_dynamics(top_core, theta, dtheta, ddtheta):
    mj_model, mj_data = _mujoco(top_core)
    expected = _mj_inverse(mj_model, mj_data, theta, dtheta, ddtheta)
    actual = ExactModel(PARAMS, include_top_core=top_core).inverse_dynamics(theta, dtheta, ddtheta)
    np.testing.assert_allclose(actual, expected, rtol=0.0, atol=1e-6)


@pytest.mark.parametrize('top_core', [False, True])
@settings(max_examples=30, deadline=None)
@given(theta=angles, dtheta=velocities)
def test_exact_coriolis_and_mass_matrix_match_mujoco(top_core, theta, dtheta):
    mj_model, mj_data = _mujoco(top_core)
    mj_model.opt.gravity[:] = 0.0
    mj_data.qpos[:], mj_data.qvel[:] = theta, dtheta
    mujoco.mj_forward(mj_model, mj_data)
    full = np.zeros((N_JOINTS, N_JOINTS))
    mujoco.mj_fullM(mj_model, mj_data, full)
    model = ExactModel(PARAMS, include_top_core=top_core)
    np.testing.assert_allclose(model.coriolis(theta, dtheta), mj_data.qfrc_bias, atol=1e-9)
    np.testing.assert_allclose(model.mass_matrix(theta), full, atol=1e-12)


def test_positive_angle_is_counter_clockwise_in_mujoco():
    mj_model, mj_data = _mujoco(True)
    theta = np.array([RANGE, 0.0, 0.0, 0.0, 0.0])
    mj_data.qpos[:] = theta
    mujoco.mj_forward(mj_model, mj_data)
    # World x-z plane = paper x-y plane: a counter-clockwise tilt moves the top towards −x.
    exact_coms = ExactModel(PARAMS, include_top_core=True).com_positions(theta)
    mj_coms = mj_data.xipos[1:]
    assert mj_coms[4, 0] < 0.0
    np.testing.assert_allclose(mj_coms[:, [0, 2]], exact_coms, atol=1e-12)


def test_mujoco_springs_and_damping_add_k_theta_and_b_dtheta():
    mj_model, mj_data = _mujoco(True, springs=True, damping=True)
    theta, dtheta, ddtheta = np.full(N_JOINTS, 0.04), np.full(N_JOINTS, 0.5), np.zeros(N_JOINTS)
    rigid = ExactModel(PARAMS, include_top_core=True).inverse_dynamics(theta, dtheta, ddtheta)
    expected = (
        rigid + PARAMS.spring_rates_nm_per_rad * theta + PARAMS.pin_damping_nms_per_rad * dtheta
    )
    np.testing.assert_allclose(_mj_inverse(mj_model, mj_data, theta, dtheta, ddtheta), expected)


# --- MJCF builder ---------------------------------------------------------------------------


def test_mjcf_joint_names_limits_and_explicit_inertia():
    xml = build_mjcf(PARAMS, joint_limits=True, timestep=1e-3)
    mj_model = mujoco.MjModel.from_xml_string(xml)
    names = [mj_model.joint(i).name for i in range(mj_model.njnt)]
    assert names == [f'joint_{i}' for i in range(1, 6)]
    assert mj_model.opt.timestep == pytest.approx(1e-3)
    np.testing.assert_allclose(mj_model.jnt_range, [[-RANGE, RANGE]] * N_JOINTS)
    assert np.all(mj_model.jnt_limited)
    assert mj_model.body_mass.sum() == pytest.approx(5 * 0.31 + PARAMS.top_core_mass_kg)
    for inertial in ET.fromstring(xml).iter('inertial'):
        assert {'pos', 'mass', 'diaginertia'} <= set(inertial.attrib)


def test_mjcf_defaults_have_no_passive_forces():
    mj_model, _ = _mujoco(False)
    assert mj_model.nbody == 1 + N_JOINTS
    assert np.all(mj_model.jnt_stiffness == 0.0) and np.all(mj_model.dof_damping == 0.0)
    assert not np.any(mj_model.jnt_limited)
    with pytest.raises(ValueError, match='timestep'):
        build_mjcf(PARAMS, timestep=0.0)


def test_chain_geometry_describes_the_urdf_tree():
    geometry = ChainGeometry.from_params(PARAMS)
    assert geometry.actuated_joint_names == tuple(f'joint_{i}' for i in range(1, 6))
    assert [b.parent for b in geometry.bodies][:2] == ['base_module', 'link_1']
    assert geometry.bodies[-1].joint_name == 'joint_6'
    assert geometry.bodies[-1].joint_type == 'fixed'
    assert len(ChainGeometry.from_params(PARAMS, include_top_core=False).bodies) == N_JOINTS


# --- ScalarExactModel: the plain-float O(n) kernels against ExactModel ------------------------

wide_angles = st.lists(st.floats(-math.pi, math.pi), min_size=N_JOINTS, max_size=N_JOINTS)
"""Any configuration (the recursions do not assume small angles), as plain floats."""
scalar_angles = st.one_of(
    st.lists(st.floats(-RANGE, RANGE), min_size=N_JOINTS, max_size=N_JOINTS), wide_angles
)
scalar_velocities = st.lists(st.floats(-10.0, 10.0), min_size=N_JOINTS, max_size=N_JOINTS)
scalar_accelerations = st.lists(st.floats(-200.0, 200.0), min_size=N_JOINTS, max_size=N_JOINTS)
SCALAR = {core: ScalarExactModel(PARAMS, include_top_core=core) for core in (False, True)}
EXACT = {core: ExactModel(PARAMS, include_top_core=core) for core in (False, True)}


GRAVITY_SCALE_NM = (
    PARAMS.gravity_mps2
    * (N_JOINTS * PARAMS.module_mass_kg + PARAMS.top_core_mass_kg)
    * (N_JOINTS + 1) * PARAMS.link_length_m
)
"""Size of the terms that sum to g(θ) (weight × chain length): near straight they cancel to
~1e-12 N·m, where both models keep only their rounding of these terms."""


def _scales(mass: np.ndarray, dtheta, ddtheta) -> tuple[float, float]:
    """Sizes of the summed terms of M·θ̈ and of c(θ, θ̇) (≈ M·θ̇², before cancellation)."""
    largest = float(np.abs(mass).max())
    return largest * float(np.abs(ddtheta).sum()), largest * float(np.abs(dtheta).sum()) ** 2


def _assert_close(actual, expected, scale: float) -> None:
    """Equal to 1e-12 relative, elementwise; ``scale`` (the size of the summed terms) bounds
    the absolute error of entries that cancel to near zero, and results that underflow to
    subnormals (velocities of 1e-159 rad/s) may differ below the smallest normal float."""
    assert all(type(value) is float for value in np.ravel(np.asarray(actual, dtype=object)))
    np.testing.assert_allclose(actual, expected, rtol=1e-12,
                               atol=1e-12 * scale + sys.float_info.min)


@pytest.mark.parametrize('core', [False, True])
@settings(max_examples=300, deadline=None)
@given(theta=scalar_angles, dtheta=scalar_velocities, ddtheta=scalar_accelerations)
def test_scalar_inverse_dynamics_terms_equal_the_exact_model(core, theta, dtheta, ddtheta):
    scalar, exact = SCALAR[core], EXACT[core]
    mass = exact.mass_matrix(theta)
    coriolis = exact.coriolis(theta, dtheta)
    gravity = exact.gravity(theta)
    inertial = mass @ ddtheta
    inertial_scale, coriolis_scale = _scales(mass, dtheta, ddtheta)
    motion_scale = inertial_scale + coriolis_scale
    _assert_close(scalar.gravity(theta), gravity, GRAVITY_SCALE_NM)
    _assert_close(scalar.coriolis(theta, dtheta), coriolis, coriolis_scale)
    _assert_close(scalar.mass_matrix(theta), mass, float(np.abs(mass).max()))
    _assert_close(scalar.inverse_dynamics(theta, dtheta, ddtheta),
                  exact.inverse_dynamics(theta, dtheta, ddtheta), motion_scale + GRAVITY_SCALE_NM)
    _assert_close(scalar.inverse_dynamics(theta, dtheta, ddtheta, gravity=False),
                  inertial + coriolis, motion_scale)
    feedforward, gravity_term = scalar.feedforward_and_gravity(theta, dtheta, ddtheta)
    _assert_close(feedforward, inertial + coriolis, motion_scale)
    _assert_close(gravity_term, gravity, GRAVITY_SCALE_NM)


@pytest.mark.parametrize('core', [False, True])
@settings(max_examples=300, deadline=None)
@given(theta=scalar_angles, dtheta=scalar_velocities,
       tau=st.lists(st.floats(-1.5, 1.5), min_size=N_JOINTS, max_size=N_JOINTS))
def test_scalar_forward_dynamics_equals_the_exact_model(core, theta, dtheta, tau):
    exact = EXACT[core]
    mass = exact.mass_matrix(theta)
    # θ̈ = M⁻¹·(τ − c − g): its size before cancellation is |M⁻¹|·(|τ| + |c| + |g|).
    scale = float(np.abs(np.linalg.inv(mass)).max()) * (
        float(np.abs(tau).sum()) + _scales(mass, dtheta, [0.0])[1] + GRAVITY_SCALE_NM
    )
    _assert_close(SCALAR[core].forward_dynamics(theta, dtheta, tau),
                  exact.forward_dynamics(theta, dtheta, tau), scale)


@settings(max_examples=200, deadline=None)
@given(theta=scalar_angles, dtheta=scalar_velocities, ddtheta=scalar_accelerations)
def test_scalar_forward_dynamics_inverts_scalar_inverse_dynamics(theta, dtheta, ddtheta):
    # Independent of ExactModel: the articulated-body solve undoes Newton-Euler.
    model = SCALAR[True]
    tau = model.inverse_dynamics(theta, dtheta, ddtheta)
    np.testing.assert_allclose(model.forward_dynamics(theta, dtheta, tau), ddtheta,
                               rtol=1e-9, atol=1e-9 * max(1.0, max(map(abs, ddtheta))))


@given(theta=scalar_angles)
def test_scalar_gravity_equals_the_paper_gravity_without_the_top_core(theta):
    expected = PaperModel(PARAMS).gravity(theta)
    _assert_close(SCALAR[False].gravity(theta), expected, GRAVITY_SCALE_NM)


def test_scalar_mass_matrix_at_zero_reproduces_eq3():
    mass = np.array(SCALAR[False].mass_matrix([0.0] * N_JOINTS))
    assert np.abs(mass - PAPER_MASS_MATRIX).max() <= 1e-4


def test_scalar_model_takes_numpy_vectors_and_tuples():
    theta = np.full(N_JOINTS, 0.03)
    expected = SCALAR[True].inverse_dynamics([0.03] * 5, [0.5] * 5, [3.0] * 5)
    assert SCALAR[True].inverse_dynamics(theta, (0.5,) * 5, np.full(5, 3.0)) == pytest.approx(
        expected, rel=1e-15
    )


@pytest.mark.parametrize(
    ('call', 'name'),
    [
        (lambda m: m.gravity([0.0] * 4), 'theta'),
        (lambda m: m.coriolis([0.0] * 5, [0.0] * 6), 'dtheta'),
        (lambda m: m.inverse_dynamics([0.0] * 5, [0.0] * 5, [0.0] * 3), 'ddtheta'),
        (lambda m: m.forward_dynamics([0.0] * 5, [0.0] * 5, []), 'tau'),
        (lambda m: m.mass_matrix([]), 'theta'),
    ],
)
def test_scalar_model_refuses_wrong_lengths_naming_the_argument(call, name):
    with pytest.raises(ValueError, match=rf'^{name}: expected 5 values'):
        call(SCALAR[True])
