"""core.prediction: the model the controller predicts with, the observer, and the closed loop
it makes possible under real latency (MuJoCo plant, no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spine_control.core.actuator import default_torque_map, scalar_unit_current_torques
from spine_control.core.allocation import allocate_currents
from spine_control.core.dynamics import ExactModel
from spine_control.core.params import N_JOINTS, load_spine_params
from spine_control.core.prediction import DelayCompensator, StatePredictor
from spine_sim.closed_loop import LoopConfig, simulate

PARAMS = load_spine_params()
TORQUE_MAP = default_torque_map()


def test_prediction_without_commands_is_the_free_chain() -> None:
    """No current: the predicted motion is the chain under springs, gravity and damping,
    as the vectorised exact model integrates it."""
    predictor = StatePredictor(PARAMS, TORQUE_MAP, substep_s=1e-4)
    for _ in range(10):
        predictor.record([0.0] * 10)
    theta = [0.03, -0.02, 0.01, 0.0, 0.02]
    position, velocity = predictor.predict(theta, [0.0] * N_JOINTS, 1e-3, 0.01)
    model = ExactModel(PARAMS, include_top_core=True)
    x, v = np.array(theta), np.zeros(N_JOINTS)
    springs = PARAMS.spring_rates_nm_per_rad
    for _ in range(100):
        tau = -springs * x - PARAMS.pin_damping_nms_per_rad * v
        v = v + model.forward_dynamics(x, v, tau) * 1e-4
        x = x + v * 1e-4
    np.testing.assert_allclose(position, x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(velocity, v, rtol=0, atol=1e-9)
    # The springs beat gravity: released at these angles, every joint heads back to zero.
    assert all(p * t < t * t for p, t in zip(position, theta, strict=True) if t)


def test_the_horizon_is_whole_periods_of_the_newest_commands() -> None:
    predictor = StatePredictor(PARAMS, TORQUE_MAP)
    theta = [0.0] * N_JOINTS
    assert predictor.predict(theta, theta, 1e-3, 0.005) == (theta, theta)  # nothing recorded
    predictor.record([2.0] + [0.0] * 9)  # coil 1 of joint 1: a positive torque
    predictor.record([0.0] * 10)
    near, _ = predictor.predict(theta, theta, 1e-3, 0.0004)  # under half a period: none
    assert near == theta
    one, _ = predictor.predict(theta, theta, 1e-3, 0.001)  # the newest only: zero current
    assert one[0] == pytest.approx(0.0, abs=1e-12)
    two, _ = predictor.predict(theta, theta, 1e-3, 0.002)  # the 2 A period, then zero
    assert two[0] > 0.0


def test_compensator_commits_exactly_what_the_allocator_sends() -> None:
    compensator = DelayCompensator(PARAMS, TORQUE_MAP, current_limit_a=2.5)
    torque, angle = [0.4, -0.3, 2.0, 0.0, -0.05], [0.05, -0.02, 0.07, 0.0, -0.06]
    expected = [0.0] * 10
    allocate_currents(torque, angle, scalar_unit_current_torques(TORQUE_MAP), expected,
                      current_limit_a=2.5)
    assert compensator.commit(torque, angle) == expected


def test_observer_tracks_a_measured_motion_and_restarts_on_a_gap() -> None:
    """Fed a sine it cannot predict (no commands recorded: it expects a free chain), the
    α-β observer still follows the measurement within a fraction of its amplitude; a
    skipped sample restarts it from the measurement."""
    compensator = DelayCompensator(PARAMS, TORQUE_MAP)
    period = 1e-3
    errors = []
    for k in range(2000):
        t = k * period
        theta = [0.05 * math.sin(2 * math.pi * t)] * N_JOINTS
        dtheta = [0.05 * 2 * math.pi * math.cos(2 * math.pi * t)] * N_JOINTS
        position, _, horizon = compensator.predict(t, theta, dtheta, period, 0.0)
        assert horizon == 0.0
        errors.append(abs(position[0] - theta[0]))
        compensator.commit([0.0] * N_JOINTS, position)
    assert max(errors[500:]) < 0.05 * 0.05
    assert compensator.restarts == 1
    compensator.predict(2.5, [0.0] * N_JOINTS, [0.0] * N_JOINTS, period, 0.0)
    assert compensator.restarts == 2


def test_refuses_bad_gains() -> None:
    with pytest.raises(ValueError, match='position_gain'):
        DelayCompensator(PARAMS, TORQUE_MAP, position_gain=0.0)
    with pytest.raises(ValueError, match='velocity_gain'):
        DelayCompensator(PARAMS, TORQUE_MAP, velocity_gain=1.5)
    with pytest.raises(ValueError, match='substep_s'):
        StatePredictor(PARAMS, TORQUE_MAP, substep_s=0.0)


@pytest.mark.parametrize(('rate_hz', 'phase_rad', 'latency_s'), [
    (1000, 0.0, 0.010),
    (1000, math.pi / 3, 0.010),
    (500, math.pi / 3, 0.005),
    (250, 0.0, 0.010),
])
def test_closed_loop_tracks_through_10_ms_of_latency_with_jitter(rate_hz, phase_rad, latency_s):
    """The shipped controller with delay compensation on the MuJoCo plant, latency
    ``latency_s`` ± 1 ms (uniform), compensating the measured 90th percentile: RMS error
    under 5 % of the amplitude on every joint, no stop contact. Without compensation the
    same loop fails (README / docs/control.md: 30-80 %)."""
    result = simulate(LoopConfig(rate_hz=rate_hz, phase_rad=phase_rad, latency_s=latency_s,
                                 jitter_s=0.001))
    assert np.max(result.rms_percent) < 5.0, result.rms_percent
    assert result.max_angle_deg < 4.45
