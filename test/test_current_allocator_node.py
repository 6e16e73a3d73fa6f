"""current_allocator node: output = core allocate(), output limits, refusals, stale inputs."""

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

from spine_control.core.actuator import default_torque_map
from spine_control.core.allocation import COIL_LAYOUT, allocate, flatten_currents
from spine_control.nodes.common import make_joint_state
from spine_control.nodes.current_allocator import ANGLE_RUN, CurrentAllocatorNode

DOMAIN_ID = domain_id_for(__file__)
NAME = '/spine/current_allocator'
DEG = math.pi / 180.0


JOINTS = tuple(f'joint_{index}' for index in range(1, 6))


def torque_command(torque, *, position=(), names=JOINTS, sec=0, nanosec=0) -> JointState:
    """A joint_torque_command as the controller sends it (``position``: the look-up angles;
    empty = the allocator's measured ones) or as ``ros2 topic pub`` would."""
    msg = JointState(name=list(names), effort=[float(value) for value in torque],
                     position=[float(value) for value in position])
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nanosec
    return msg


class Rig:
    def __init__(self, ros: RosHarness, **parameters) -> None:
        self.ros = ros
        # A long timeout while syncing (below); tests that need the 50 ms one set it after.
        parameters.setdefault('input_timeout_s', 1.0)
        self.node = ros.add_node(CurrentAllocatorNode(**ros.node_kwargs(**parameters)))
        self.currents = ros.record(JointState, '/spine/coil_current_command')
        self.states = ros.publisher(JointState, '/spine/joint_states')
        self.torques = ros.publisher(JointState, '/spine/joint_torque_command')
        ros.wait_for_subscribers(self.states)
        ros.wait_for_subscribers(self.torques)
        ros.wait_for_publishers('/spine/coil_current_command')
        # Before the first command the watchdog publishes zeros (torque command stale): prime
        # the node, wait until the output is quiet (everything sent has arrived), and from
        # then on match answers by count (one publisher: in-order, reliable delivery).
        self.state(np.zeros(5))
        self.torques.publish(torque_command([0.0] * 5))
        ros.spin_until(lambda: self.node.commands == 1, message='priming command')
        self._wait_quiet()
        self.base = self.published() - len(self.currents)

    def _wait_quiet(self, quiet_s: float = 0.2) -> None:
        def quiet() -> bool:
            return bool(self.currents.items) and (
                time.monotonic() - self.currents.items[-1].time > quiet_s)

        self.ros.spin_until(quiet, timeout=10.0, message='quiet output')

    def published(self) -> int:
        return self.node.commands + self.node.stale_zero_commands

    def state(self, theta) -> None:
        before = self.node.states_received
        self.states.publish(make_joint_state(Time(), theta, np.zeros(5)))
        self.ros.spin_until(lambda: self.node.states_received > before, message='state')

    def command(self, torque, **fields) -> np.ndarray:
        """Publish a torque command and return the currents published in answer to it."""
        count = self.published()
        self.torques.publish(torque_command(torque, **fields))
        self.ros.spin_until(
            lambda: self.published() > count
            and len(self.currents) + self.base >= self.published(),
            message='current command')
        return np.array(self.currents.last.effort)


def test_output_equals_core_allocate_and_respects_the_limits(ros):
    rig = Rig(ros)
    rng = np.random.default_rng(3)
    for _ in range(40):
        theta = rng.uniform(-4.6, 4.6, 5) * DEG
        torque = rng.uniform(-2.5, 2.5, 5)
        rig.state(theta)
        currents = rig.command(torque)
        expected = allocate(torque, theta, default_torque_map()).currents
        np.testing.assert_allclose(currents, flatten_currents(expected), rtol=0, atol=1e-12)
        pairs = currents.reshape(5, 2)
        assert np.all(pairs >= 0.0) and np.all(pairs <= 3.0)
        assert not np.any((pairs[:, 0] > 0) & (pairs[:, 1] > 0))
    assert list(rig.currents.last.name) == list(COIL_LAYOUT)
    assert sum(rig.node.current_limit_hits) > 0
    assert sum(rig.node.torque_limit_hits) > 0


def test_a_coil2_map_of_its_own_is_allocated_with(ros, tmp_path):
    """Given ``torque_map_coil2_file`` (the plant's own coil-2 map, here half the mirrored
    torque), negative torques are allocated from that map's 1 A curve (√2 × the current the
    mirror gives), positive ones from coil 1's; before, the allocator had no such parameter
    and drove a plant with its own coil-2 map by the mirror."""
    from spine_control.core.actuator import TorqueGrid, TorqueMap, write_torque_map_csv

    shipped = default_torque_map()
    coil1 = shipped.coil1
    coil2 = TorqueGrid(-coil1.angles_rad[::-1], coil1.currents_a,
                       -0.5 * coil1.torque_nm[::-1, :])
    own = TorqueMap(coil1, coil2)
    write_torque_map_csv(own, tmp_path / 'c1.csv', coil2_path=tmp_path / 'c2.csv')
    rig = Rig(ros, torque_map_file=str(tmp_path / 'c1.csv'),
              torque_map_coil2_file=str(tmp_path / 'c2.csv'))
    theta = np.array([1.0, -2.0, 0.5, 0.0, 3.0]) * DEG
    torque = np.array([-0.05, -0.03, 0.15, -0.02, -0.06])  # within 3 A with either map
    rig.state(theta)
    currents = rig.command(torque)
    loaded = rig.node.torque_map
    np.testing.assert_allclose(currents, flatten_currents(allocate(torque, theta, loaded).currents),
                               rtol=0, atol=1e-12)
    mirrored = flatten_currents(allocate(torque, theta, shipped).currents)
    negative = [2 * k + 1 for k in range(5) if torque[k] < 0]
    np.testing.assert_allclose(currents[negative], math.sqrt(2.0) * np.array(mirrored)[negative],
                               rtol=1e-3)


def test_current_limit_parameter(ros):
    rig = Rig(ros)
    results = ros.set_parameters(NAME, current_limit_a=4.0)
    assert not results[0].successful and 'current_limit_a' in results[0].reason
    assert rig.node.get_parameter('current_limit_a').value == 3.0
    assert ros.set_parameters(NAME, current_limit_a=1.0)[0].successful
    rig.state(np.full(5, -4.0 * DEG))
    currents = rig.command([1.4, -1.4, 1.4, -1.4, 1.4])
    assert np.max(currents) == pytest.approx(1.0)
    expected = allocate([1.4, -1.4, 1.4, -1.4, 1.4], np.full(5, -4.0 * DEG),
                        default_torque_map(), current_limit_a=1.0).currents
    np.testing.assert_allclose(currents, flatten_currents(expected), atol=1e-12)
    assert not ros.set_parameters(NAME, torque_limit_nm=2.0)[0].successful


def test_bad_torque_commands_are_refused_naming_the_field(ros):
    rig = Rig(ros)
    rig.state(np.zeros(5))
    rig.torques.publish(torque_command([0.1, 0.1, 0.1, 0.1], names=JOINTS[:4]))
    ros.spin_until(lambda: rig.node.refusals.count('joint_torque_command') == 1, message='refusal')
    commands = rig.node.commands
    assert "missing 'joint_5'" in rig.node.refusals.last
    rig.torques.publish(torque_command([0.1, math.nan, 0.1, 0.1, 0.1]))
    ros.spin_until(lambda: rig.node.refusals.count('joint_torque_command') == 2, message='refusal')
    assert 'effort[1]' in rig.node.refusals.last
    assert rig.node.commands == commands


def test_stale_inputs_give_zeros_within_100_ms_and_error(ros):
    rig = Rig(ros)
    assert ros.set_parameters(NAME, input_timeout_s=0.05)[0].successful
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    torque = [0.3, -0.3, 0.2, -0.2, 0.1]
    # Fresh inputs: non-zero currents (at least once: a loaded machine may delay a message
    # past the 50 ms timeout, and then zeros are the right answer).
    answers = []
    for _ in range(10):
        rig.state(np.zeros(5))
        answers.append(np.max(rig.command(torque)))
    assert max(answers) > 0.5
    # joint_states stop: the next torque command is answered with zeros.
    ros.spin_for(0.08)
    assert not np.any(rig.command(torque))
    # Torque commands stop too: the watchdog publishes zeros within 100 ms.
    rig.state(np.zeros(5))
    rig.command(torque)
    last_input = time.monotonic()
    rig.currents.clear()
    ros.spin_until(lambda: any(not any(item.msg.effort) for item in rig.currents.items),
                   timeout=2.0, message='zero currents')
    first_zero = next(item for item in rig.currents.items if not any(item.msg.effort))
    assert first_zero.time - last_input < 0.1

    def error() -> bool:
        return any(status.level == DiagnosticStatus.ERROR and 'stale' in status.message
                   for status in diagnostic_status(diagnostics, NAME))

    ros.spin_until(error, timeout=2.0, message='ERROR on /diagnostics')


def test_messages_as_ros2_topic_pub_sends_them_are_accepted(ros):
    rig = Rig(ros)
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    publisher = ros.publisher(JointState, '/spine/joint_torque_command', qos)
    ros.wait_for_subscribers(publisher)
    rig.state(np.zeros(5))
    publisher.publish(torque_command([0.2, 0.0, -0.2, 0.0, 0.0]))
    ros.spin_until(lambda: rig.node.commands == 2
                   and len(rig.currents) + rig.base >= rig.published(), message='accepted')
    currents = np.array(rig.currents.last.effort).reshape(5, 2)
    assert currents[0, 0] > 0 and currents[2, 1] > 0 and currents[0, 1] == 0


def test_bad_torque_map_file_exits_non_zero(tmp_path):
    params = tmp_path / 'spine.yaml'
    params.write_text('/**/current_allocator:\n  ros__parameters:\n'
                      f'    torque_map_file: "{tmp_path / "missing.csv"}"\n')
    result = subprocess.run(
        [sys.executable, '-m', 'spine_control.nodes.current_allocator', '--ros-args',
         '-r', '__ns:=/spine', '--params-file', str(params)],
        env=isolated_environment(DOMAIN_ID), capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2
    assert 'torque_map_file' in result.stderr


def test_allocates_at_the_commands_angle_and_copies_its_stamp(ros):
    """The controller names the angle its torque is for: the allocator looks the map up
    there, not at the measured angle, and stamps the currents like the command."""
    rig = Rig(ros)
    rig.state(np.zeros(5))
    angle = np.array([4.0, -4.0, 2.0, -2.0, 0.5]) * DEG
    torque = [0.3, 0.3, -0.2, 0.1, 0.05]
    currents = rig.command(torque, position=angle, sec=12, nanosec=3_000_000)
    expected = allocate(torque, angle, default_torque_map()).currents
    np.testing.assert_allclose(currents, flatten_currents(expected), rtol=0, atol=1e-12)
    stamp = rig.currents.last.header.stamp
    assert (stamp.sec, stamp.nanosec) == (12, 3_000_000)
    assert rig.node.commands_with_angle >= 1


def test_joint_states_are_dropped_while_commands_carry_angles_and_taken_back_after(ros):
    """A run of commands with their own angles: the node unsubscribes joint_states (no 1 kHz
    delivery it does not need); a command without angles subscribes it again, answered with
    zeros until a state arrives, then at the measured angle."""
    rig = Rig(ros)
    angle = np.full(5, 1.0 * DEG)
    for _ in range(ANGLE_RUN):
        rig.command([0.1] * 5, position=angle)
    assert not rig.node.joint_states_subscribed
    assert all(sub.topic_name != '/spine/joint_states' for sub in rig.node.subscriptions)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    assert np.max(rig.command([0.1] * 5)) == 0.0  # no measured angle yet
    assert rig.node.joint_states_subscribed
    # It had states before it dropped them: stale, not "none yet" (a dead plant, found by
    # the controller's zeros, which come without angles).
    ros.spin_until(lambda: any(
        'joint_states stale: none since it was subscribed again' in status.message
        for status in diagnostic_status(diagnostics, '/spine/current_allocator')),
        timeout=5.0, message='the diagnostics of the states subscribed again')
    rig.state(np.zeros(5))
    currents = rig.command([0.1] * 5)
    expected = allocate([0.1] * 5, np.zeros(5), default_torque_map()).currents
    np.testing.assert_allclose(currents, flatten_currents(expected), atol=1e-12)
