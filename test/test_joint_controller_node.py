"""joint_controller node: output = core JointController, switches, parameter refusals, stale."""

from __future__ import annotations

import math
import subprocess
import sys
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import RosHarness, diagnostic_status, domain_id_for, isolated_environment
from sensor_msgs.msg import JointState

from spine_control.core.control import DEFAULT_GAINS, ControlOptions, JointController
from spine_control.core.dynamics import PaperModel
from spine_control.core.params import load_spine_params
from spine_control.nodes.common import make_joint_state
from spine_control.nodes.joint_controller import JointControllerNode

DOMAIN_ID = domain_id_for(__file__)
NAME = '/spine/joint_controller'
DEG = math.pi / 180.0
THETA = np.array([1.0, -0.5, 0.8, 0.2, -1.2]) * DEG
DTHETA = np.array([0.01, -0.02, 0.0, 0.03, 0.01])
REF = np.array([1.5, 0.0, 0.5, -0.5, -1.0]) * DEG
REF_V = np.array([0.05, 0.02, -0.01, 0.0, 0.04])
PARAMS = load_spine_params()
MODEL = PaperModel(PARAMS)


def core(options: ControlOptions | None = None, gains=DEFAULT_GAINS) -> JointController:
    return JointController(MODEL, PARAMS.spring_rates_nm_per_rad, gains, options)


def stamp(t: float) -> Time:
    ns = round(t * 1e9)
    return Time(sec=ns // 10**9, nanosec=ns % 10**9)


class Rig:
    """The controller under test plus the probe's publishers and the torque recorder."""

    def __init__(self, ros: RosHarness, **parameters) -> None:
        self.ros = ros
        parameters.setdefault('input_timeout_s', 1.0)  # no watchdog zeros between steps
        self.node = ros.add_node(JointControllerNode(**ros.node_kwargs(**parameters)))
        self.torques = ros.record(JointState, '/spine/joint_torque_command')
        ros.wait_for_publishers('/spine/joint_torque_command')
        ros.spin_until(lambda: len(self.torques) > 0, message='watchdog zeros')
        self.states = ros.publisher(JointState, '/spine/joint_states')
        self.references = ros.publisher(JointState, '/spine/joint_reference')
        ros.wait_for_subscribers(self.states)
        ros.wait_for_subscribers(self.references)
        ros.wait_for_publishers('/spine/joint_torque_command')

    def reference(self, t: float, position=REF, velocity=REF_V) -> None:
        count = self.node.references_received
        self.references.publish(make_joint_state(stamp(t), position, velocity))
        self.ros.spin_until(lambda: self.node.references_received > count, message='ref')

    def step(self, t: float, theta=THETA, dtheta=DTHETA) -> np.ndarray:
        """Publish one state and return the torque command it produced."""
        loops = self.node.loops
        self.torques.clear()
        self.states.publish(make_joint_state(stamp(t), theta, dtheta))
        self.ros.spin_until(lambda: self.node.loops > loops, message='control step')
        return self.answer()

    def answer(self) -> np.ndarray:
        """The first non-zero torque command received since the last clear.

        Watchdog zeros (sent while no state was fresh) may still be in flight; the inputs of
        these tests never give an all-zero torque, so the answer is the non-zero one.
        """
        found = self.ros.spin_until(
            lambda: [item.msg for item in self.torques.items if any(item.msg.effort)],
            message='torque command')
        return np.array(found[0].effort)

    def set(self, **values):
        return self.ros.set_parameters(NAME, **values)


def test_no_reference_holds_the_first_measured_position(ros):
    rig = Rig(ros)
    torque = rig.step(10.0)
    expected = core().compute(THETA, DTHETA, THETA, np.zeros(5)).torque
    np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-12)
    command = rig.torques.last
    assert list(command.name) == ['joint_1', 'joint_2', 'joint_3', 'joint_4', 'joint_5']
    # It answers the state at 10 s, and names the angle its torque is for (measured here).
    assert (command.header.stamp.sec, command.header.stamp.nanosec) == (10, 0)
    np.testing.assert_allclose(command.position, THETA, rtol=0, atol=1e-15)


def test_output_equals_core_with_the_reference_extrapolated_to_the_state_stamp(ros):
    rig = Rig(ros)
    rig.reference(10.0)
    torque = rig.step(10.004)
    expected = core().compute(THETA, DTHETA, REF + REF_V * 0.004, REF_V).torque
    np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-12)
    # Back too (a plant's stamps trail the wall clock the references are stamped with) ...
    torque = rig.step(9.997)
    expected = core().compute(THETA, DTHETA, REF - REF_V * 0.003, REF_V).torque
    np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-12)
    # ... and the extrapolation interval is clamped to ±0.05 s.
    torque = rig.step(10.3)
    expected = core().compute(THETA, DTHETA, REF + REF_V * 0.05, REF_V).torque
    np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-12)
    torque = rig.step(9.0)
    expected = core().compute(THETA, DTHETA, REF - REF_V * 0.05, REF_V).torque
    np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize('switch', ['gravity_compensation', 'spring_compensation'])
def test_each_compensation_switch_changes_the_output_by_exactly_its_term(ros, switch):
    rig = Rig(ros)
    rig.reference(10.0)
    before = rig.step(10.0)
    results = rig.set(**{switch: False})
    assert results[0].successful
    after = rig.step(10.0)
    terms = core().compute(THETA, DTHETA, REF, REF_V)
    term = terms.gravity if switch == 'gravity_compensation' else terms.spring
    assert np.max(np.abs(term)) > 1e-3
    np.testing.assert_allclose(before - after, term, rtol=0, atol=1e-12)


def test_inertial_feedforward_adds_m_times_the_estimated_reference_acceleration(ros):
    rig = Rig(ros)
    acceleration = np.array([0.5, -0.2, 0.1, 0.3, -0.4])
    rig.reference(10.0, REF, REF_V)
    rig.reference(10.002, REF, REF_V + acceleration * 0.002)
    before = rig.step(10.002)
    assert rig.set(inertial_feedforward=True)[0].successful
    after = rig.step(10.002)
    np.testing.assert_allclose(after - before, MODEL.mass_matrix() @ acceleration,
                               rtol=1e-9, atol=1e-12)


def test_exact_dynamics_model_feedforward_uses_m_of_theta_and_coriolis(ros):
    from spine_control.core.control import make_dynamics_model

    rig = Rig(ros, inertial_feedforward=True)
    acceleration = np.array([0.5, -0.2, 0.1, 0.3, -0.4])
    rig.reference(10.0, REF, REF_V)
    rig.reference(10.002, REF, REF_V + acceleration * 0.002)
    assert rig.node.get_parameter('dynamics_model').value == 'paper'
    assert rig.set(dynamics_model='exact')[0].successful
    torque = rig.step(10.002)
    exact = JointController(make_dynamics_model(PARAMS, 'exact'), PARAMS.spring_rates_nm_per_rad,
                            DEFAULT_GAINS, ControlOptions(inertial_feedforward=True))
    expected = exact.compute(THETA, DTHETA, REF, REF_V + acceleration * 0.002, acceleration)
    np.testing.assert_allclose(torque, expected.torque, rtol=1e-9, atol=1e-12)
    assert rig.node.controller.state_dependent


def test_gains_are_changeable_at_run_time(ros):
    rig = Rig(ros)
    rig.reference(10.0)
    kp = [10.0, 8.0, 6.0, 4.0, 2.0]
    assert rig.set(kp=kp)[0].successful
    torque = rig.step(10.0)
    gains = type(DEFAULT_GAINS)(kp=tuple(kp), kd=DEFAULT_GAINS.kd)
    expected = core(gains=gains).compute(THETA, DTHETA, REF, REF_V).torque
    np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-12)


@pytest.mark.parametrize(('values', 'reason'), [
    ({'kp': [1.0, 2.0, 3.0, 4.0]}, 'kp: expected 5 values, got 4'),
    ({'kd': [0.01, -0.02, 0.01, 0.01, 0.01]}, 'kd[1]'),
    ({'kp': [1.0, 2.0, 300.0, 4.0, 5.0]}, 'kp[2]'),
    ({'torque_limit_nm': 2.0}, 'torque_limit_nm'),
    ({'input_timeout_s': 0.0}, 'input_timeout_s'),
    ({'dynamics_model': 'fancy'}, 'dynamics_model'),
])
def test_bad_parameter_sets_are_refused_and_the_old_value_kept(ros, values, reason):
    rig = Rig(ros)
    rig.reference(10.0)
    before = rig.step(10.0)
    name = next(iter(values))
    old = rig.node.get_parameter(name).value
    results = rig.set(**values)
    assert not results[0].successful
    assert reason in results[0].reason
    assert rig.node.get_parameter(name).value == old
    np.testing.assert_array_equal(rig.step(10.0), before)


def test_torque_is_limited(ros):
    rig = Rig(ros, torque_limit_nm=0.2)
    rig.reference(10.0, np.full(5, 4.0 * DEG), np.zeros(5))
    torque = rig.step(10.0, np.full(5, -4.0 * DEG), np.zeros(5))
    assert np.max(np.abs(torque)) == pytest.approx(0.2)
    assert rig.node.limit_hits[0] == 1


def test_bad_messages_are_refused_and_counted(ros):
    rig = Rig(ros)
    rig.step(10.0)
    bad = [
        JointState(name=['joint_1'], position=[0.0], velocity=[0.0]),             # missing joints
        make_joint_state(stamp(10.0), [math.nan, 0, 0, 0, 0], np.zeros(5)),       # NaN
        make_joint_state(stamp(10.0), np.zeros(5)),                               # no velocity
    ]
    # One at a time: the controller keeps only the newest joint_states (NEWEST_QOS).
    for count, msg in enumerate(bad, start=1):
        rig.states.publish(msg)
        ros.spin_until(lambda count=count: rig.node.refusals.count('joint_states') == count,
                       message=f'{count} refusals')
    assert 'velocity' in rig.node.refusals.last
    assert rig.node.loops == 1


def test_stale_joint_states_give_zeros_within_100_ms_and_error_then_recover(ros):
    rig = Rig(ros, input_timeout_s=0.05)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    rig.reference(10.0)
    for k in range(20):
        torque = rig.step(10.0 + 0.002 * k)
    assert np.max(np.abs(torque)) > 1e-3
    last_state = time.monotonic()
    rig.torques.clear()
    ros.spin_until(lambda: any(not any(item.msg.effort) for item in rig.torques.items),
                   timeout=2.0, message='zero torque')
    first_zero = next(item for item in rig.torques.items if not any(item.msg.effort))
    assert first_zero.time - last_state < 0.1

    def error() -> bool:
        return any(status.level == DiagnosticStatus.ERROR and 'joint_states stale' in
                   status.message for status in diagnostic_status(diagnostics, NAME))

    ros.spin_until(error, timeout=2.0, message='ERROR on /diagnostics')
    stopped = next(status for status in diagnostic_status(diagnostics, NAME)
                   if status.level == DiagnosticStatus.ERROR)
    zero_since = float({v.key: v.value for v in stopped.values}['zero_output_since_s'])
    assert last_state < zero_since <= first_zero.time  # the node's own record of the stop
    torque = rig.step(10.1)
    assert np.max(np.abs(torque)) > 1e-3
    diagnostics.clear()

    def ok_while_states_flow() -> bool:
        rig.references.publish(make_joint_state(stamp(10.1), REF, REF_V))
        rig.states.publish(make_joint_state(stamp(10.1), THETA, DTHETA))
        # Not ERROR: the test's stamps (10 s) are not on the node's wall clock, which the
        # node reports as a WARN (test_states_on_another_clock_are_reported).
        return any(status.level != DiagnosticStatus.ERROR and
                   {v.key: v.value for v in status.values}['zero_output_since_s'] == '-1'
                   for status in diagnostic_status(diagnostics, NAME))

    ros.spin_until(ok_while_states_flow, timeout=10.0, message='running again, output non-zero')


def test_states_on_another_clock_are_reported(ros):
    """joint_states stamped at 10 s while the node's clock reads the wall time (~1.8e9 s):
    WARN on /diagnostics naming the fix; stamps on the node's clock: no warning."""
    rig = Rig(ros)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    rig.step(10.0)

    def message(level: bytes) -> str:
        found = [status.message for status in diagnostic_status(diagnostics, NAME)
                 if status.level == level]
        return found[-1] if found else ''

    text = ros.spin_until(lambda: message(DiagnosticStatus.WARN), timeout=3.0,
                          message='WARN on /diagnostics')
    assert 'another clock' in text and 'use_sim_time:=true' in text
    diagnostics.clear()
    now = rig.node.get_clock().now().nanoseconds * 1e-9
    rig.reference(now)
    rig.step(now)
    ros.spin_until(lambda: message(DiagnosticStatus.OK), timeout=3.0, message='OK')


def test_messages_as_ros2_topic_pub_sends_them_are_accepted(ros):
    rig = Rig(ros)
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    states = ros.publisher(JointState, '/spine/joint_states', qos)
    ros.wait_for_subscribers(states)
    # Any joint order, zero stamp.
    msg = JointState(name=['joint_5', 'joint_4', 'joint_3', 'joint_2', 'joint_1'],
                     position=list(THETA[::-1]), velocity=list(DTHETA[::-1]))
    rig.torques.clear()
    states.publish(msg)
    expected = core().compute(THETA, DTHETA, THETA, np.zeros(5)).torque
    np.testing.assert_allclose(rig.answer(), expected, rtol=0, atol=1e-12)


def test_bad_parameter_file_exits_non_zero_naming_the_parameter(tmp_path):
    params = tmp_path / 'spine.yaml'
    params.write_text('/**/joint_controller:\n  ros__parameters:\n'
                      '    kp: [1.0, 2.0, 3.0, 4.0]\n')
    result = subprocess.run(
        [sys.executable, '-m', 'spine_control.nodes.joint_controller', '--ros-args',
         '-r', '__ns:=/spine', '--params-file', str(params)],
        env=isolated_environment(DOMAIN_ID), capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2
    assert 'kp: expected 5 values, got 4' in result.stderr


def test_wait_for_reference_pairs_each_state_with_the_reference_for_its_stamp(ros):
    rig = Rig(ros, wait_for_reference=True)
    rig.reference(10.000)
    rig.reference(10.002)  # the generator's period: 2 ms
    # A state between two references is answered at once, on the extrapolated reference.
    torque = rig.step(10.003)
    expected = core().compute(THETA, DTHETA, REF + REF_V * 0.001, REF_V).torque
    np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-12)
    # A state at the next reference's stamp waits for that reference.
    loops = rig.node.loops
    rig.torques.clear()
    rig.states.publish(make_joint_state(stamp(10.004), THETA, DTHETA))
    ros.spin_until(lambda: rig.node.holding_state, message='the state to wait')
    ros.spin_for(0.03)
    assert rig.node.loops == loops  # still waiting (< 0.1 s)
    later = REF + 0.001
    rig.references.publish(make_joint_state(stamp(10.004), later, REF_V))
    ros.spin_until(lambda: rig.node.loops > loops, message='the answer after the reference')
    expected = core().compute(THETA, DTHETA, later, REF_V).torque
    np.testing.assert_allclose(rig.answer(), expected, rtol=0, atol=1e-12)
    # No reference comes: after 0.1 s of steady time the state is answered anyway.
    loops = rig.node.loops
    waited = time.monotonic()
    rig.states.publish(make_joint_state(stamp(10.006), THETA, DTHETA))
    ros.spin_until(lambda: rig.node.loops > loops, timeout=2.0, message='the timed-out answer')
    assert time.monotonic() - waited >= 0.1
    assert rig.node.reference_wait_timeouts == 1


def test_without_wait_for_reference_a_state_is_answered_at_once(ros):
    rig = Rig(ros)
    rig.reference(10.000)
    rig.reference(10.002)
    torque = rig.step(10.004)  # no reference for 10.004 yet: extrapolated, not held
    expected = core().compute(THETA, DTHETA, REF + REF_V * 0.002, REF_V).torque
    np.testing.assert_allclose(torque, expected, rtol=0, atol=1e-12)


def test_a_held_state_is_answered_inside_the_stale_input_stop(ros):
    # The last state of a plant that dies while its reference is awaited: answered after
    # half of input_timeout_s at most, before the watchdog's zeros begin, never after them.
    rig = Rig(ros, wait_for_reference=True, input_timeout_s=0.05)
    rig.reference(10.000)
    rig.reference(10.002)
    rig.step(10.003)
    loops = rig.node.loops
    rig.torques.clear()
    sent = time.monotonic()
    rig.states.publish(make_joint_state(stamp(10.004), THETA, DTHETA))
    ros.spin_until(lambda: rig.node.loops > loops, timeout=2.0, message='the held answer')
    answered = time.monotonic()
    ros.spin_until(lambda: any(not any(item.msg.effort) for item in rig.torques.items),
                   timeout=2.0, message='the stale-input zeros')
    data = [any(item.msg.effort) for item in rig.torques.items]
    assert data[0] and not any(data[data.index(False):])  # the answer, then only zeros
    assert answered - sent < 0.05 + 0.02  # well before the 50 ms stop (+ spin slack)
