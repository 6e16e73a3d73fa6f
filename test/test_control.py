"""Tests of the Eq. 7 joint controller (spine_control.core.control)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spine_control.core.control import (
    DEFAULT_GAINS,
    ControlOptions,
    DynamicsModel,
    Gains,
    JointController,
    make_dynamics_model,
)
from spine_control.core.params import N_JOINTS, TABLE_I_NM_PER_DEG, SpineParams

# The paper's Eq. 3, copied here so these tests do not depend on the dynamics module.
PAPER_M = np.array(
    [
        [0.0236, 0.0167, 0.0104, 0.0051, 0.0015],
        [0.0167, 0.0123, 0.0079, 0.0040, 0.0012],
        [0.0104, 0.0079, 0.0054, 0.0029, 0.0009],
        [0.0051, 0.0040, 0.0029, 0.0018, 0.0006],
        [0.0015, 0.0012, 0.0009, 0.0006, 0.0003],
    ]
)


class FakeModel:
    """Linearised stand-in: g(θ) = g0 − G·θ (the inverted chain is pulled over by gravity)."""

    def __init__(self, mass: np.ndarray = PAPER_M, stiffness: np.ndarray | None = None) -> None:
        self.mass = np.array(mass, float)
        self.stiffness = np.diag([1.7, 1.2, 0.8, 0.45, 0.15]) if stiffness is None else stiffness
        self.offset = np.array([0.01, -0.02, 0.03, -0.04, 0.05])
        self.gravity_calls: list[np.ndarray] = []

    def mass_matrix(self) -> np.ndarray:
        return self.mass.copy()

    def gravity(self, theta: np.ndarray) -> np.ndarray:
        self.gravity_calls.append(np.array(theta))
        return self.offset - self.stiffness @ theta


SPRINGS = SpineParams().spring_rates_nm_per_rad
GAINS = Gains(kp=(1.0, 2.0, 3.0, 4.0, 5.0), kd=(0.1, 0.2, 0.3, 0.4, 0.5))
THETA = np.radians([1.0, -0.5, 0.25, 2.0, -1.5])
DTHETA = np.array([0.01, -0.02, 0.03, 0.0, 0.05])
THETA_REF = np.radians([1.5, 0.0, -0.25, 1.0, -1.0])
DTHETA_REF = np.array([0.02, 0.0, -0.01, 0.04, 0.0])
DDTHETA_REF = np.array([0.5, -1.0, 2.0, 0.0, 1.5])


def controller(**options: object) -> tuple[JointController, FakeModel]:
    model = FakeModel()
    return JointController(model, SPRINGS, GAINS, ControlOptions(**options)), model


def test_fake_model_satisfies_protocol() -> None:
    assert isinstance(FakeModel(), DynamicsModel)


def test_eq7_per_joint_by_hand() -> None:
    ctrl, model = controller()
    out = ctrl.compute(THETA, DTHETA, THETA_REF, DTHETA_REF)
    gravity = model.offset - model.stiffness @ THETA
    for k in range(N_JOINTS):
        expected = (
            GAINS.kp[k] * (THETA_REF[k] - THETA[k])
            + GAINS.kd[k] * (DTHETA_REF[k] - DTHETA[k])
            + gravity[k]
            + SPRINGS[k] * THETA[k]
        )
        assert out.torque_unlimited[k] == pytest.approx(expected, rel=1e-12, abs=1e-15)
    np.testing.assert_array_equal(model.gravity_calls[-1], THETA)  # measured θ, not θ_ref
    assert not out.limited.any()
    np.testing.assert_array_equal(out.torque, out.torque_unlimited)


def test_worked_example_joint_one() -> None:
    # Joint 1 at 1 deg, reference 2 deg, at rest, Kp = 10 N·m/rad, no gravity:
    # τ = 10·(π/180) + 0.1538 N·m/deg · 1 deg ≈ 0.17453 + 0.15385 N·m.
    ctrl = JointController(
        FakeModel(), SPRINGS, Gains.uniform(10.0, 0.0), ControlOptions(gravity_compensation=False)
    )
    out = ctrl.compute(np.radians([1, 0, 0, 0, 0]), np.zeros(5), np.radians([2, 0, 0, 0, 0]),
                       np.zeros(5))
    assert out.torque[0] == pytest.approx(10.0 * math.pi / 180.0 + 0.15385, abs=1e-4)
    np.testing.assert_allclose(out.torque[1:], 0.0, atol=1e-15)


def test_spring_term_uses_rad_rates_equal_to_table_i_per_degree() -> None:
    ctrl = JointController(FakeModel(), SPRINGS, Gains.uniform(0.0, 0.0),
                           ControlOptions(gravity_compensation=False))
    one_deg = np.full(5, math.radians(1.0))
    out = ctrl.compute(one_deg, np.zeros(5), one_deg, np.zeros(5))
    np.testing.assert_allclose(out.spring, SpineParams().spring_rates_nm_per_deg, rtol=1e-12)
    # Table I prints 0.0927 for joint 3 where three spring-2 units give 0.0918: 1 % apart.
    np.testing.assert_allclose(out.spring, TABLE_I_NM_PER_DEG, rtol=0.015)
    np.testing.assert_allclose(out.torque, out.spring)


@pytest.mark.parametrize(
    ('switch', 'term'),
    [('gravity_compensation', 'gravity'), ('spring_compensation', 'spring')],
)
def test_each_compensation_switch_removes_exactly_its_term(switch: str, term: str) -> None:
    full, _ = controller()
    reduced, _ = controller(**{switch: False})
    a = full.compute(THETA, DTHETA, THETA_REF, DTHETA_REF)
    b = reduced.compute(THETA, DTHETA, THETA_REF, DTHETA_REF)
    assert np.any(getattr(a, term) != 0.0)
    np.testing.assert_array_equal(getattr(b, term), np.zeros(5))
    np.testing.assert_allclose(a.torque_unlimited - b.torque_unlimited, getattr(a, term),
                               rtol=1e-12, atol=1e-15)
    for other in {'feedback', 'gravity', 'spring'} - {term}:
        np.testing.assert_array_equal(getattr(a, other), getattr(b, other))


def test_gravity_not_evaluated_when_disabled() -> None:
    ctrl, model = controller(gravity_compensation=False)
    ctrl.compute(THETA, DTHETA, THETA_REF, DTHETA_REF)
    assert model.gravity_calls == []


def test_terms_sum_to_unlimited_torque() -> None:
    ctrl, _ = controller(inertial_feedforward=True)
    out = ctrl.compute(THETA, DTHETA, THETA_REF, DTHETA_REF, DDTHETA_REF)
    np.testing.assert_allclose(
        out.feedback + out.gravity + out.spring + out.feedforward, out.torque_unlimited
    )


def test_feedforward_only_when_enabled() -> None:
    off, _ = controller()
    on, _ = controller(inertial_feedforward=True)
    out_off = off.compute(THETA, DTHETA, THETA_REF, DTHETA_REF, DDTHETA_REF)
    out_on = on.compute(THETA, DTHETA, THETA_REF, DTHETA_REF, DDTHETA_REF)
    np.testing.assert_array_equal(out_off.feedforward, np.zeros(5))
    np.testing.assert_allclose(out_on.feedforward, PAPER_M @ DDTHETA_REF)
    np.testing.assert_allclose(out_on.torque_unlimited - out_off.torque_unlimited,
                               PAPER_M @ DDTHETA_REF, atol=1e-15)
    # No acceleration reference: feed-forward is zero even when enabled.
    no_acc = on.compute(THETA, DTHETA, THETA_REF, DTHETA_REF)
    np.testing.assert_array_equal(no_acc.feedforward, np.zeros(5))


def test_limit_clamps_and_sets_mask() -> None:
    ctrl = JointController(FakeModel(), SPRINGS, Gains.uniform(100.0, 0.0),
                           ControlOptions(torque_limit_nm=1.2))
    theta_ref = np.radians([4.0, -4.0, 0.1, 0.0, 0.5])  # joints 1, 2 far off
    out = ctrl.compute(np.zeros(5), np.zeros(5), theta_ref, np.zeros(5))
    assert out.torque_unlimited[0] > 1.2
    assert out.torque_unlimited[1] < -1.2
    assert out.torque[0] == 1.2
    assert out.torque[1] == -1.2
    np.testing.assert_array_equal(out.limited, np.abs(out.torque_unlimited) > 1.2)
    assert out.limited[:2].all()
    assert out.any_limited
    np.testing.assert_array_equal(out.torque[2:], out.torque_unlimited[2:])


def test_default_limit_is_paper_value() -> None:
    assert ControlOptions().torque_limit_nm == 1.5
    ctrl = JointController(FakeModel(), SPRINGS, Gains.uniform(1000.0, 0.0))
    out = ctrl.compute(np.zeros(5), np.zeros(5), np.full(5, 0.05), np.zeros(5))
    np.testing.assert_array_equal(out.torque, np.full(5, 1.5))


def test_output_arrays_are_read_only() -> None:
    ctrl, _ = controller()
    out = ctrl.compute(THETA, DTHETA, THETA_REF, DTHETA_REF)
    with pytest.raises(ValueError):
        out.torque[0] = 0.0


@pytest.mark.parametrize(
    ('kwargs', 'needle'),
    [
        ({'kp': (1, 2, math.nan, 4, 5), 'kd': (0,) * 5}, 'kp[2] (joint 3)'),
        ({'kp': (1,) * 5, 'kd': (0, 0, 0, 0, -0.1)}, 'kd[4] (joint 5)'),
        ({'kp': (1, math.inf, 1, 1, 1), 'kd': (0,) * 5}, 'kp[1] (joint 2)'),
        ({'kp': (1,) * 4, 'kd': (0,) * 5}, 'kp:'),
        ({'kp': (1,) * 5, 'kd': (0,) * 6}, 'kd:'),
        ({'kp': (1, 1, True, 1, 1), 'kd': (0,) * 5}, 'kp[2]'),
        ({'kp': 'abcde', 'kd': (0,) * 5}, 'kp:'),
    ],
)
def test_gains_validation_names_field_and_joint(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError) as info:
        Gains(**kwargs)
    assert needle in str(info.value)


def test_gains_uniform_and_scaled() -> None:
    gains = Gains.uniform(2.0, 0.1)
    assert gains.kp == (2.0,) * 5
    assert gains.kd == (0.1,) * 5
    doubled = DEFAULT_GAINS.scaled(2.0, 3.0)
    np.testing.assert_allclose(doubled.kp_array, 2.0 * DEFAULT_GAINS.kp_array)
    np.testing.assert_allclose(doubled.kd_array, 3.0 * DEFAULT_GAINS.kd_array)
    with pytest.raises(ValueError, match='kp'):
        DEFAULT_GAINS.scaled(-1.0)
    with pytest.raises(ValueError, match='kp'):
        Gains.uniform(math.nan, 0.0)


def test_gains_are_frozen_and_coerced_to_tuples() -> None:
    gains = Gains(kp=np.arange(5.0), kd=[0, 0, 0, 0, 1])
    assert gains.kp == (0.0, 1.0, 2.0, 3.0, 4.0)
    assert isinstance(gains.kd, tuple)
    with pytest.raises(AttributeError):
        gains.kp = (0.0,) * 5  # type: ignore[misc]


def test_set_and_with_gains() -> None:
    ctrl, _ = controller()
    new = Gains.uniform(7.0, 0.7)
    other = ctrl.with_gains(new)
    assert other.gains == new
    assert ctrl.gains == GAINS
    ctrl.set_gains(new)
    assert ctrl.gains == new
    with pytest.raises(ValueError, match='gains'):
        ctrl.set_gains((1, 2, 3, 4, 5))  # type: ignore[arg-type]
    assert ctrl.gains == new
    out = ctrl.compute(np.zeros(5), np.zeros(5), np.full(5, 0.01), np.zeros(5))
    np.testing.assert_allclose(out.feedback, 7.0 * 0.01)


@pytest.mark.parametrize('field', ['theta', 'dtheta', 'theta_ref', 'dtheta_ref', 'ddtheta_ref'])
@pytest.mark.parametrize('bad', [[0.0] * 4, [0.0, 0.0, math.nan, 0.0, 0.0], 'x', [[0.0] * 5]])
def test_bad_inputs_raise_naming_field(field: str, bad: object) -> None:
    ctrl, _ = controller(inertial_feedforward=True)
    args = {'theta': THETA, 'dtheta': DTHETA, 'theta_ref': THETA_REF,
            'dtheta_ref': DTHETA_REF, 'ddtheta_ref': DDTHETA_REF}
    args[field] = bad
    with pytest.raises(ValueError) as info:
        ctrl.compute(**args)
    assert str(info.value).startswith(field)


def test_nan_names_joint() -> None:
    ctrl, _ = controller()
    with pytest.raises(ValueError, match=r'theta\[3\] \(joint 4\)'):
        ctrl.compute([0, 0, 0, math.inf, 0], DTHETA, THETA_REF, DTHETA_REF)


def test_constructor_validation() -> None:
    with pytest.raises(ValueError, match=r'spring_rates_nm_per_rad\[1\] \(joint 2\)'):
        JointController(FakeModel(), [1, -1, 1, 1, 1])
    with pytest.raises(ValueError, match='spring_rates_nm_per_rad'):
        JointController(FakeModel(), [1, 1, 1])
    with pytest.raises(ValueError, match='mass_matrix'):
        JointController(FakeModel(mass=np.eye(4)), SPRINGS)
    with pytest.raises(ValueError, match='torque_limit_nm'):
        ControlOptions(torque_limit_nm=0.0)
    with pytest.raises(ValueError, match='torque_limit_nm'):
        ControlOptions(torque_limit_nm=math.nan)
    with pytest.raises(ValueError, match=r'model\.gravity'):
        bad = FakeModel()
        bad.gravity = lambda theta: np.full(5, math.nan)  # type: ignore[method-assign]
        JointController(bad, SPRINGS).compute(THETA, DTHETA, THETA_REF, DTHETA_REF)


def test_default_gains_are_valid_and_decrease_up_the_spine() -> None:
    assert isinstance(DEFAULT_GAINS, Gains)
    assert all(a > b for a, b in zip(DEFAULT_GAINS.kp, DEFAULT_GAINS.kp[1:], strict=False))
    assert all(a > b for a, b in zip(DEFAULT_GAINS.kd, DEFAULT_GAINS.kd[1:], strict=False))
    # Documented structure: Kp ∝ row sums of M (equal relative swing error), Kd = 6 ms · Kp.
    row_sums = PAPER_M.sum(axis=1)
    np.testing.assert_allclose(DEFAULT_GAINS.kp_array / DEFAULT_GAINS.kp[0],
                               row_sums / row_sums[0], rtol=0.05)
    np.testing.assert_allclose(DEFAULT_GAINS.kd_array, 0.006 * DEFAULT_GAINS.kp_array, rtol=0.05)


# ----------------------------------------------------------------- closed-loop behaviour


def simulate(
    gains: Gains,
    *,
    feedforward: bool,
    phase: float,
    rate_hz: float = 1000.0,
    delay_s: float = 1e-3,
    mass_error: float = 0.05,
    duration_s: float = 8.0,
    noise_rad: float = 0.0,
) -> np.ndarray:
    """RMS tracking error / amplitude per joint over the last 2 s of a 3 deg / 1 Hz wave.

    Plant: (1 + mass_error)·M θ̈ = τ(t − delay) − g(θ) − K·θ, a zero-order hold at
    ``rate_hz``, backward-difference velocity, the controller's model the nominal one.
    """
    rng = np.random.default_rng(0)
    model = FakeModel()
    ctrl = JointController(model, SPRINGS, gains, ControlOptions(inertial_feedforward=feedforward))
    plant_inv = np.linalg.inv((1.0 + mass_error) * PAPER_M)
    period, substeps = 1.0 / rate_hz, 10
    h = period / substeps
    delay_steps = round(delay_s / h)
    pending = [np.zeros(5)] * delay_steps
    theta, omega, last = np.zeros(5), np.zeros(5), np.zeros(5)
    amplitude, w = math.radians(3.0), 2.0 * math.pi
    lags = np.arange(5) * phase
    errors = []
    for step in range(int(duration_s * rate_hz)):
        t = step * period
        x = min(t, 1.0)
        env = x**3 * (10 - 15 * x + 6 * x**2)
        denv = 30 * x**2 * (1 - x) ** 2 if t < 1.0 else 0.0
        ddenv = 60 * x * (1 - x) * (1 - 2 * x) if t < 1.0 else 0.0
        s, c = np.sin(w * t - lags), np.cos(w * t - lags)
        ref = amplitude * env * s
        dref = amplitude * (denv * s + env * w * c)
        ddref = amplitude * (ddenv * s + 2 * denv * w * c - env * w * w * s)
        measured = theta + noise_rad * rng.standard_normal(5)
        velocity = (measured - last) / period
        last = measured
        torque = ctrl.compute(measured, velocity, ref, dref, ddref).torque
        if t >= duration_s - 2.0:
            errors.append((ref - theta) / amplitude)
        for _ in range(substeps):
            pending.append(torque)
            applied = pending.pop(0)
            plant_gravity = model.offset - model.stiffness @ theta
            accel = plant_inv @ (applied - plant_gravity - SPRINGS * theta)
            omega = omega + h * accel
            theta = theta + h * omega
        assert np.all(np.abs(theta) < 1.0), 'closed loop diverged'
    return np.sqrt(np.mean(np.square(errors), axis=0))


@pytest.mark.parametrize('phase', [0.0, math.pi / 3])
def test_default_gains_with_feedforward_meet_tracking_target(phase: float) -> None:
    rms = simulate(DEFAULT_GAINS, feedforward=True, phase=phase)
    assert np.all(rms < 0.05), rms


def test_default_gains_stable_at_500_hz_with_delay() -> None:
    rms = simulate(DEFAULT_GAINS, feedforward=True, phase=0.0, rate_hz=500.0)
    assert np.all(rms < 0.05), rms


def test_pd_alone_cannot_meet_target_under_delay() -> None:
    # Documents the limitation stated in DEFAULT_GAINS: without feed-forward the error is large.
    rms = simulate(DEFAULT_GAINS, feedforward=False, phase=0.0)
    assert np.max(rms) > 0.05


# ---------------------------------------------------------------------- dynamics_model


def _model_params() -> SpineParams:
    from spine_control.core.params import load_spine_params

    return load_spine_params()


def test_make_dynamics_model_by_name() -> None:
    from spine_control.core.control import DYNAMICS_MODELS, make_dynamics_model
    from spine_control.core.dynamics import ExactModel, PaperModel

    params = _model_params()
    assert DYNAMICS_MODELS == ('paper', 'exact')
    assert isinstance(make_dynamics_model(params), PaperModel)
    exact = make_dynamics_model(params, 'exact')
    assert isinstance(exact, ExactModel) and exact.include_top_core
    with pytest.raises(ValueError, match='dynamics_model'):
        make_dynamics_model(params, 'fancy')


def test_exact_model_feedforward_is_m_of_theta_times_acceleration_plus_coriolis() -> None:
    from spine_control.core.control import make_dynamics_model

    params = _model_params()
    model = make_dynamics_model(params, 'exact')
    controller = JointController(
        model, params.spring_rates_nm_per_rad, options=ControlOptions(inertial_feedforward=True)
    )
    assert controller.state_dependent
    theta = np.radians([2.0, -1.5, 3.0, 1.0, -2.5])
    dtheta = np.array([0.2, -0.1, 0.3, 0.05, -0.2])
    ddref = np.array([1.0, -0.5, 0.7, 0.2, -1.1])
    out = controller.compute(theta, dtheta, theta, dtheta, ddref)
    expected = model.mass_matrix(theta) @ ddref + model.coriolis(theta, dtheta)
    np.testing.assert_allclose(out.feedforward, expected, rtol=1e-12, atol=1e-15)
    # M(θ) differs from M(0): the feed-forward really is configuration dependent.
    assert np.max(np.abs(out.feedforward - model.mass_matrix(np.zeros(5)) @ ddref)) > 1e-6
    np.testing.assert_allclose(out.gravity, model.gravity(theta), rtol=1e-12)
    np.testing.assert_allclose(controller.mass_matrix, model.mass_matrix(np.zeros(5)))
    # Everything else is Eq. 7 unchanged; off by default, as with the paper model.
    plain = JointController(model, params.spring_rates_nm_per_rad).compute(
        theta, dtheta, theta, dtheta, ddref)
    assert not np.any(plain.feedforward)
    np.testing.assert_allclose(out.torque_unlimited - out.feedforward, plain.torque_unlimited)


def test_paper_model_controller_is_unchanged_and_not_state_dependent() -> None:
    from spine_control.core.control import make_dynamics_model

    params = _model_params()
    model = make_dynamics_model(params, 'paper')
    controller = JointController(
        model, params.spring_rates_nm_per_rad, options=ControlOptions(inertial_feedforward=True)
    )
    assert not controller.state_dependent
    ddref = np.array([1.0, -0.5, 0.7, 0.2, -1.1])
    out = controller.compute(np.zeros(5), np.ones(5), np.zeros(5), np.ones(5), ddref)
    np.testing.assert_allclose(out.feedforward, model.mass_matrix() @ ddref, rtol=1e-12)


@pytest.mark.parametrize('model_name', ['paper', 'exact'])
@pytest.mark.parametrize('options', [
    ControlOptions(),
    ControlOptions(inertial_feedforward=True),
    ControlOptions(gravity_compensation=False, inertial_feedforward=True),
    ControlOptions(spring_compensation=False, torque_limit_nm=0.2),
    ControlOptions(gravity_compensation=False, spring_compensation=False),
    ControlOptions(inertial_feedforward=True, swing_damping_ratio=0.5),
])
def test_torque_into_equals_compute(model_name: str, options: ControlOptions) -> None:
    """The plain-float hot path gives compute()'s torques and limit mask, also when limiting,
    with the reference acceleration given or None."""
    params = SpineParams()
    control = JointController(make_dynamics_model(params, model_name),
                              params.spring_rates_nm_per_rad,
                              Gains((7.0, 5.7, 4.4, 3.25, 2.4), (0.02,) * N_JOINTS), options)
    rng = np.random.default_rng(7)
    out = [0.0] * N_JOINTS
    for trial in range(100):
        args = [rng.uniform(-0.08, 0.08, N_JOINTS).tolist() for _ in range(2)]
        args += [rng.uniform(-1.0, 1.0, N_JOINTS).tolist() for _ in range(2)]
        args.append(None if trial % 4 == 0 else rng.uniform(-20.0, 20.0, N_JOINTS).tolist())
        mask = control.torque_into(*args, out)
        reference = control.compute(*args)
        np.testing.assert_allclose(out, reference.torque, rtol=0.0, atol=1e-12)
        assert mask == sum(1 << k for k in range(N_JOINTS) if reference.limited[k])


def test_swing_damping_acts_on_the_slowest_mode_only() -> None:
    """D = 2ζω₁·M·φ₁φ₁ᵀ·M: symmetric, D·φ₁ = 2ζω₁·M·φ₁ (the modal force of that mode) and
    D·φ_i = 0 for the other modes of (diag(Kp), M)."""
    params = SpineParams()
    gains = Gains((7.0, 5.7, 4.4, 3.25, 2.4), (0.0175, 0.01425, 0.011, 0.008125, 0.006))
    control = JointController(make_dynamics_model(params, 'exact'),
                              params.spring_rates_nm_per_rad, gains,
                              ControlOptions(swing_damping_ratio=0.5))
    damping, mass = control.swing_damping, control.mass_matrix
    np.testing.assert_allclose(damping, damping.T, atol=1e-15)
    lower_inverse = np.linalg.inv(np.linalg.cholesky(mass))
    omega_sq, vectors = np.linalg.eigh(lower_inverse @ np.diag(gains.kp) @ lower_inverse.T)
    modes = lower_inverse.T @ vectors
    np.testing.assert_allclose(damping @ modes[:, 0],
                               2 * 0.5 * math.sqrt(omega_sq[0]) * mass @ modes[:, 0], rtol=1e-9)
    for index in range(1, N_JOINTS):
        np.testing.assert_allclose(damping @ modes[:, index], 0.0, atol=1e-12)
    undamped = control.with_options(ControlOptions())
    assert not np.any(undamped.swing_damping)


@pytest.mark.parametrize('ratio', [-0.1, 2.5, math.nan, True])
def test_swing_damping_ratio_is_range_checked(ratio) -> None:
    with pytest.raises(ValueError, match='swing_damping_ratio'):
        ControlOptions(swing_damping_ratio=ratio)
