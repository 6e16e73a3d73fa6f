"""core.prediction: the model the controller predicts with, the observer, and the closed loop
it makes possible under real latency (MuJoCo plant, no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spine_control.core import kernels
from spine_control.core.actuator import default_torque_map, scalar_unit_current_torques
from spine_control.core.allocation import allocate_currents
from spine_control.core.dynamics import ExactModel
from spine_control.core.params import N_JOINTS, load_spine_params
from spine_control.core.prediction import DelayCompensator
from spine_control.core.scalar_dynamics import ScalarExactModel
from spine_sim.closed_loop import LoopConfig, simulate

PARAMS = load_spine_params()
TORQUE_MAP = default_torque_map()


def test_kernels_equal_the_reference_models() -> None:
    """The compiled forward dynamics and torque map equal ScalarExactModel (to rounding)
    and TorqueMap.torque (exactly), on random states, torques and currents."""
    chain, grids = kernels.pack_chain(PARAMS), kernels.pack_torque_map(TORQUE_MAP)
    model = ScalarExactModel(PARAMS, include_top_core=True)
    rng = np.random.default_rng(4)
    acceleration, torque = np.empty(N_JOINTS), np.empty(N_JOINTS)
    for _ in range(300):
        theta, dtheta = rng.uniform(-0.09, 0.09, N_JOINTS), rng.uniform(-3.0, 3.0, N_JOINTS)
        tau = rng.uniform(-1.5, 1.5, N_JOINTS)
        kernels.forward_dynamics(chain, theta, dtheta, tau, acceleration)
        expected = model.forward_dynamics(theta.tolist(), dtheta.tolist(), tau.tolist())
        np.testing.assert_allclose(acceleration, expected, rtol=1e-10, atol=1e-9)
        currents = rng.uniform(0.0, 3.5, 2 * N_JOINTS) * (rng.uniform(size=2 * N_JOINTS) > 0.4)
        kernels.coil_torques(grids, theta, currents, torque)
        pairs = currents.reshape(N_JOINTS, 2)
        expected = TORQUE_MAP.torque(1, theta, pairs[:, 0]) + TORQUE_MAP.torque(2, theta,
                                                                                pairs[:, 1])
        np.testing.assert_array_equal(torque, expected)


def test_prediction_without_commands_is_the_free_chain() -> None:
    """No command recorded: the prediction is the chain under springs, gravity and pin
    damping, as the vectorised exact model integrates it."""
    compensator = DelayCompensator(PARAMS, TORQUE_MAP, substep_s=1e-4)
    theta = [0.03, -0.02, 0.01, 0.0, 0.02]
    position, velocity, horizon = compensator.predict(0.0, theta, [0.0] * N_JOINTS, 1e-3, 0.01)
    assert horizon == pytest.approx(0.01)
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


def test_a_command_acts_from_its_stamp_plus_the_latency() -> None:
    """With 3 ms of latency, predicting from the state at 1 ms covers [1, 4) ms: a command
    answering the state at 0 acts in it (over [3, 4) ms) and pushes joint 1; one answering
    the state at 1 ms acts only from 4 ms, beyond the prediction."""
    rest = [0.0] * N_JOINTS
    push = [0.3, 0.0, 0.0, 0.0, 0.0]  # joint 1, positive: coil 1
    positions = {}
    for name, commands in (('stamp 0', [(0.0, push)]), ('stamp 1 ms', [(1e-3, push)])):
        compensator = DelayCompensator(PARAMS, TORQUE_MAP)
        compensator.predict(0.0, rest, rest, 1e-3, 0.003)
        for stamp, torque in commands:
            compensator.commit(stamp, torque, rest)
        assert compensator.currents[0] > 0.0
        positions[name], _, horizon = compensator.predict(1e-3, rest, rest, 1e-3, 0.003)
        assert horizon == pytest.approx(0.003)
    assert positions['stamp 0'][0] > 1e-8
    assert positions['stamp 1 ms'][0] == pytest.approx(0.0, abs=1e-12)


def test_compensator_commits_exactly_what_the_allocator_sends() -> None:
    compensator = DelayCompensator(PARAMS, TORQUE_MAP, current_limit_a=2.5)
    torque, angle = [0.4, -0.3, 2.0, 0.0, -0.05], [0.05, -0.02, 0.07, 0.0, -0.06]
    expected = [0.0] * 10
    allocate_currents(torque, angle, scalar_unit_current_torques(TORQUE_MAP), expected,
                      current_limit_a=2.5)
    assert compensator.commit(0.0, torque, angle) == expected


def test_observer_tracks_a_measured_motion_bridges_gaps_and_restarts_after_a_stall() -> None:
    """Fed a sine it cannot predict (no current: it expects a free chain), the α-β observer
    follows the measurement within a fraction of its amplitude; missed states (a 5 ms gap)
    are bridged, a gap over 50 ms restarts it from the measurement."""
    compensator = DelayCompensator(PARAMS, TORQUE_MAP)
    period = 1e-3
    errors = []
    for k in [*range(1000), *range(1005, 2000)]:
        t = k * period
        theta = [0.05 * math.sin(2 * math.pi * t)] * N_JOINTS
        dtheta = [0.05 * 2 * math.pi * math.cos(2 * math.pi * t)] * N_JOINTS
        position, _, horizon = compensator.predict(t, theta, dtheta, period, 0.0)
        assert horizon == 0.0
        errors.append(abs(position[0] - theta[0]))
        compensator.commit(t, [0.0] * N_JOINTS, position)
    assert max(errors[500:]) < 0.05 * 0.05
    assert compensator.restarts == 1
    compensator.predict(2.1, [0.0] * N_JOINTS, [0.0] * N_JOINTS, period, 0.0)
    assert compensator.restarts == 2


def test_refuses_bad_gains() -> None:
    with pytest.raises(ValueError, match='position_gain'):
        DelayCompensator(PARAMS, TORQUE_MAP, position_gain=0.0)
    with pytest.raises(ValueError, match='velocity_gain'):
        DelayCompensator(PARAMS, TORQUE_MAP, velocity_gain=1.5)
    with pytest.raises(ValueError, match='substep_s'):
        DelayCompensator(PARAMS, TORQUE_MAP, substep_s=0.0)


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


@pytest.mark.parametrize('disturbance', [
    {'stall_s': (2.0, 4.0)},  # the controller frozen for 2 s (SIGSTOP)
    {'foreign_s': (2.0, 6.0)},  # 4 s of 3 A on every coil 1 from another publisher
])
def test_the_loop_returns_to_tracking_within_2_s_of_a_disturbance(disturbance):
    """After the disturbance (plant watchdog zeros during the stall; the joints driven into
    their stops by the foreign commands) the wave is tracked again: RMS over the second
    from 2 s after its end under 5 %; with 5 ms ± 1 ms of latency."""
    end = next(iter(disturbance.values()))[1]
    result = simulate(LoopConfig(rate_hz=1000, latency_s=0.005, jitter_s=0.001,
                                 duration_s=end + 3.0, window_s=(end + 2.0, end + 3.0),
                                 **disturbance))
    assert np.max(result.rms_percent) < 5.0, result.rms_percent


def test_a_stop_leaves_less_than_a_tenth_of_a_degree_within_1_s() -> None:
    """The wave stopped (one-period ramp to rest): 1 s after it is at rest, every joint's
    peak-to-peak motion over the next 0.5 s is below 0.1 deg; at 10 ms ± 1 ms latency."""
    result = simulate(LoopConfig(rate_hz=1000, latency_s=0.01, jitter_s=0.001, stop_at_s=2.5,
                                 duration_s=5.0))
    late = result.times_s >= 4.5  # at rest from 3.5 s
    span = np.degrees(np.ptp(result.angles_rad[late], axis=0))
    assert np.all(span < 0.1), span


@pytest.mark.parametrize(('rate_hz', 'applied_ms'), [(250, 24.0), (500, 22.0), (1000, 21.0)])
def test_with_command_playout_20_ms_of_jittered_latency_is_stable_and_tracked(
        rate_hz, applied_ms):
    """The plant's jitter buffer (sim_plant ``command_playout``) makes the latency the
    prediction assumes the one every on-time command gets: the π/3 wave with 20 ms ± 1 ms
    (unstable without the buffer, docs/control.md) is tracked within 5 % and stays away
    from the stops for 8 s (before the current decay was modelled and the observer gain
    scaled to the period, 250 Hz grew into the stops from 2.5 s on)."""
    result = simulate(LoopConfig(rate_hz=rate_hz, phase_rad=math.pi / 3.0, latency_s=0.02,
                                 jitter_s=0.001, playout=True, duration_s=8.0))
    assert np.max(result.rms_percent) < 5.0, result.rms_percent
    late = result.times_s > 2.5
    assert np.degrees(np.max(np.abs(result.angles_rad[late]))) < 4.0
    # 20 ms ± 1 ms, p90 in whole periods + one: every command acts this long after its state.
    assert result.latency_p50_ms == pytest.approx(applied_ms) == result.latency_p99_ms


def test_predicted_coil_currents_follow_the_plants_current_loops() -> None:
    """The prediction's coil model (fast rise, L(θ)/R free-wheeling fall) against the
    plant's PI loops on a set-point step up and back to zero: within 0.02 A of a 1 A step
    (the set-point itself is 0.88 A off one millisecond after the step down)."""
    from spine_control.core.prediction import CURRENT_RISE_TIME_CONSTANT_S
    from spine_control.core.reluctance import ReluctanceModel
    from spine_sim.plant import SpinePlant

    plant = SpinePlant(PARAMS, TORQUE_MAP)
    model = kernels.pack_coil_model(ReluctanceModel(), CURRENT_RISE_TIME_CONSTANT_S)
    setpoints, coils = np.zeros(2 * N_JOINTS), np.zeros(2 * N_JOINTS)
    setpoints[0], setpoints[3] = 1.0, 0.6
    errors = []
    for k in range(60):
        if k == 20:
            setpoints[:] = 0.0
        theta = np.array(plant.joint_positions_rad)
        for _ in range(2):
            kernels.advance_coils(model, theta, setpoints, coils, 5e-4)
        plant.step(setpoints, 1e-3)
        errors.append(np.max(np.abs(np.array(plant.coil_currents_a) - coils)))
        if k == 20:
            assert plant.coil_currents_a[0] > 0.85  # still flowing after the step down
    assert max(errors) < 0.02, max(errors)
