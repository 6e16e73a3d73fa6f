"""trajectory_generator node: rate, content (= core generators), refusals, stop, setpoints."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from ros_harness import (
    RosHarness,
    diagnostic_status,
    diagnostic_values,
    domain_id_for,
    isolated_environment,
)
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from spine_control.core.joint_trajectory import ChainedTrajectory
from spine_control.core.trajectory import SetpointMove, WaveMotion, stop_from
from spine_control.nodes.common import JOINT_NAMES, make_joint_state
from spine_control.nodes.parameters import ParameterError
from spine_control.nodes.trajectory_generator import TrajectoryGeneratorNode

DOMAIN_ID = domain_id_for(__file__)
NAME = '/spine/trajectory_generator'
DEG = math.pi / 180.0
P0 = np.array([0.5, -0.3, 0.2, 0.0, -0.1]) * DEG


@pytest.fixture
def ros():
    with RosHarness(DOMAIN_ID) as harness:
        yield harness


def seconds(stamp) -> float:
    """Stamp → s, rounded exactly as the node converts its clock (ns · 1e-9)."""
    return (stamp.sec * 10**9 + stamp.nanosec) * 1e-9


def start_generator(ros, clock=None, **parameters) -> tuple[TrajectoryGeneratorNode, object]:
    """A generator initialised from a joint_states at P0; returns it and the reference recorder.

    ``clock(node)`` (sim time) is called once before the joint_states and then while waiting
    for the first reference (the ROS-time timer only fires when /clock advances).
    """
    node = ros.add_node(TrajectoryGeneratorNode(**ros.node_kwargs(**parameters)))
    references = ros.record(JointState, '/spine/joint_reference')
    tick = (lambda: clock(node)) if clock is not None else (lambda: None)
    tick()
    states = ros.publisher(JointState, '/spine/joint_states')
    ros.wait_for_subscribers(states)
    ros.wait_for_publishers('/spine/joint_reference')
    states.publish(make_joint_state(Time(), P0, np.zeros(5)))

    def started() -> bool:
        tick()
        return len(references) > 0

    ros.spin_until(started, message='first joint_reference')
    return node, references


def command(ros, values, topic='/spine/motion_command') -> None:
    publisher = ros.publisher(Float64MultiArray, topic)
    ros.wait_for_subscribers(publisher)
    publisher.publish(Float64MultiArray(data=[float(value) for value in values]))


def wait_for_new_trajectory(ros, node, old):
    return ros.spin_until(lambda: node.active_trajectory is not old
                          and node.active_trajectory, message='a new trajectory')


def assert_matches(messages, trajectory, atol=1e-12) -> None:
    """Every message's position and velocity equal the core trajectory sampled at its stamp."""
    assert messages
    for msg in messages:
        expected = trajectory.sample(seconds(msg.header.stamp))
        assert list(msg.name) == list(JOINT_NAMES)
        np.testing.assert_allclose(msg.position, expected.positions, rtol=0, atol=atol)
        np.testing.assert_allclose(msg.velocity, expected.velocities, rtol=0, atol=atol)


def test_first_reference_is_the_measured_position(ros):
    _, references = start_generator(ros)
    np.testing.assert_allclose(references.last.position, P0, atol=1e-15)
    np.testing.assert_array_equal(references.last.velocity, np.zeros(5))


def test_sim_time_rate_and_wave_content_equal_core_wave_motion(ros):
    clock = ros.publisher(Clock, '/clock')
    generator: list[TrajectoryGeneratorNode] = []

    def advance_to(t_ns: int) -> None:
        clock.publish(Clock(clock=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9)))
        ros.spin_until(lambda: generator[0].get_clock().now().nanoseconds == t_ns,
                       message='clock')
        ros.executor.spin_once(timeout_sec=0.0)

    now_ns = [10**9 - 10**6]

    def tick(node: TrajectoryGeneratorNode) -> None:
        if not generator:
            generator.append(node)
            ros.wait_for_subscribers(clock)
        now_ns[0] += 10**6
        advance_to(now_ns[0])

    node, references = start_generator(ros, clock=tick, use_sim_time=True,
                                       publish_rate_hz=500.0)
    t_ns = now_ns[0]
    t0 = t_ns * 1e-9
    amplitude, frequency, phase = 3.0 * DEG, 1.0, math.pi / 3
    command(ros, [amplitude, frequency, phase, 0.0])
    wave = wait_for_new_trajectory(ros, node, None)
    assert isinstance(wave, WaveMotion)
    assert wave.start_time == pytest.approx(t0, abs=1e-9)
    references.clear()
    for _ in range(1200):  # 1.2 s of sim time in 1 ms steps
        t_ns += 10**6
        advance_to(t_ns)
    ros.spin_for(0.05)
    stamps = np.array([seconds(msg.header.stamp) for msg in references.messages])
    # 500 Hz of *sim* time: 600 references in 1.2 s (the timer follows /clock).
    assert abs(len(stamps) - 600) <= 2
    assert np.median(np.diff(stamps)) == pytest.approx(0.002, abs=1e-9)
    expected = WaveMotion(amplitude, frequency, phase, 0.0, t0, P0, ramp_time=1.0)
    assert_matches(references.messages, expected)
    # After the one-period ramp joint k follows A·sin(2πf(t − t0) − (k − 1)φ).
    late = [msg for msg in references.messages if seconds(msg.header.stamp) > t0 + 1.05]
    assert late
    for msg in late:
        tau = seconds(msg.header.stamp) - t0
        np.testing.assert_allclose(
            msg.position, amplitude * np.sin(2 * math.pi * tau - np.arange(5) * phase),
            atol=1e-12)


def test_bad_commands_are_refused_and_the_motion_continues(ros):
    node, references = start_generator(ros)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    command(ros, [2.0 * DEG, 1.0, 0.0, 0.0])
    wave = wait_for_new_trajectory(ros, node, None)
    setpoint = ros.publisher(JointState, '/spine/setpoint')
    trajectory = ros.publisher(JointTrajectory, '/spine/joint_trajectory')
    ros.wait_for_subscribers(setpoint)
    ros.wait_for_subscribers(trajectory)
    bad_motions = [
        [math.nan, 1.0, 0.0, 0.0],      # NaN
        [0.01, 1.0, 0.0],               # wrong length
        [5.0 * DEG, 1.0, 0.0, 0.0],     # beyond ±4.5 deg
        [1.0 * DEG, 2.5, 0.0, 0.0],     # frequency above max_frequency_hz
        [1.0 * DEG, 0.0, 0.0, 0.0],     # frequency zero
        [1.0 * DEG, 1.0, 0.0, -1.0],    # negative cycles
    ]
    for values in bad_motions:
        command(ros, values)
    unknown = JointState(name=['joint_9'], position=[0.0])
    beyond = JointState(name=['joint_2'], position=[5.0 * DEG])
    nan_setpoint = JointState(name=['joint_2', 'joint_3'], position=[0.0, math.nan])
    for msg in (unknown, beyond, nan_setpoint):
        setpoint.publish(msg)
    bad_trajectory = JointTrajectory(joint_names=['joint_1', 'elbow'], points=[
        JointTrajectoryPoint(positions=[0.0, 0.0], time_from_start=Duration(sec=1))])
    trajectory.publish(bad_trajectory)
    refusals = len(bad_motions) + 4
    references.clear()

    def refused() -> bool:
        return any(diagnostic_values(status).get('refused_commands') == str(refusals)
                   for status in diagnostic_status(diagnostics, NAME))

    ros.spin_until(refused, timeout=5.0, message=f'{refusals} refusals on /diagnostics')
    assert node.active_trajectory is wave
    assert len(references) > 5
    assert_matches(references.messages, wave)


def test_foreign_joint_states_behind_in_time_are_refused_and_the_motion_continues(ros):
    """Following joint_states (lockstep): a state stamped behind the reference time among
    the plant's own (another publisher, stamp 0) is refused and counted, the motion goes on;
    BACKWARD_RUN such states in a row, rising, are a restarted plant: the reference holds."""
    from spine_control.core.motion_commands import BACKWARD_RUN

    node = ros.add_node(TrajectoryGeneratorNode(
        **ros.node_kwargs(follow_joint_states=True, publish_rate_hz=500.0)))
    references = ros.record(JointState, '/spine/joint_reference')
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    states = ros.publisher(JointState, '/spine/joint_states')
    ros.wait_for_subscribers(states)
    t0_ns = node.get_clock().now().nanoseconds
    sent = [0]

    def state_at(stamp_ns: int) -> JointState:
        return make_joint_state(Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), P0,
                                np.zeros(5))

    def feed(count: int) -> None:
        for _ in range(count):
            states.publish(state_at(t0_ns + sent[0] * 2_000_000))
            sent[0] += 1
            ros.spin_for(0.002)

    feed(20)
    command(ros, [2.0 * DEG, 1.0, 0.0, 0.0])
    wave = wait_for_new_trajectory(ros, node, None)
    for _ in range(3):
        states.publish(state_at(0))  # a hand-made message: stamp 0
        feed(5)
    assert node.active_trajectory is wave

    def refused_states() -> int:
        counts = [int(diagnostic_values(status).get('refused_states', 0))
                  for status in diagnostic_status(diagnostics, NAME)]
        return max(counts, default=0)

    ros.spin_until(lambda: refused_states() == 3, timeout=5.0, message='3 refused states')
    assert node.active_trajectory is wave
    stamps = [seconds(msg.header.stamp) for msg in references.messages]
    assert stamps == sorted(stamps) and min(stamps) > 0.0  # nothing published for stamp 0
    # A restarted plant: its time starts again and rises.
    for k in range(BACKWARD_RUN):
        states.publish(state_at(k * 2_000_000))
        ros.spin_for(0.005)
    ros.spin_until(lambda: node.active_trajectory is None, timeout=5.0,
                   message='hold after the restarted plant')


def test_refusal_reasons_name_the_field(ros):
    node, _ = start_generator(ros)
    cases = {
        (math.nan, 1.0, 0.0, 0.0): 'data[0]',
        (0.01, 1.0, 0.0): 'expected 4 values',
        (5.0 * DEG, 1.0, 0.0, 0.0): 'amplitude_rad',
        (1.0 * DEG, 3.0, 0.0, 0.0): 'frequency_hz',
        (1.0 * DEG, 1.0, 0.0, -2.0): 'cycles',
    }
    for values, field in cases.items():
        command(ros, values)
        ros.spin_until(lambda field=field: field in node.refusals.last,
                       message=f'refusal naming {field}')
    trajectory = ros.publisher(JointTrajectory, '/spine/joint_trajectory')
    ros.wait_for_subscribers(trajectory)
    trajectory.publish(JointTrajectory(joint_names=['joint_1', 'elbow'], points=[
        JointTrajectoryPoint(positions=[0.0, 0.0], time_from_start=Duration(sec=1))]))
    ros.spin_until(lambda: 'elbow' in node.refusals.last, message='refusal naming elbow')
    assert node.refusals.last.startswith('joint_trajectory: joint_names')
    assert node.active_trajectory is None


def test_stop_service_decelerates_and_holds(ros):
    node, references = start_generator(ros, stop_deceleration_rad_s2=2.0)
    # 1.5 deg at 2 Hz: the stop ends well inside the range, so only the deceleration limit
    # sizes it (near the range end the core shortens a stop to stay in range).
    command(ros, [1.5 * DEG, 2.0, 0.0, 0.0])
    wave = wait_for_new_trajectory(ros, node, None)
    ros.spin_for(0.6)  # past the 0.5 s ramp: moving
    response = ros.call(Trigger, '/spine/trajectory_generator/stop', Trigger.Request())
    assert response.success and 'stopping' in response.message
    stop = node.active_trajectory
    assert isinstance(stop, SetpointMove) and stop is not wave
    at_stop = wave.sample(stop.end_time - stop.duration)
    assert np.max(np.abs(at_stop.velocities)) > 0.05  # it really was moving
    expected = stop_from(at_stop, stop.end_time - stop.duration, 2.0)
    np.testing.assert_allclose(stop.target_positions, expected.target_positions, atol=1e-12)
    references.clear()
    ros.spin_until(lambda: node.active_trajectory is None, timeout=5.0, message='stop finished')
    ros.spin_for(0.3)
    messages = references.messages
    t = np.array([seconds(msg.header.stamp) for msg in messages])
    v = np.array([msg.velocity for msg in messages])
    p = np.array([msg.position for msg in messages])
    assert_matches(messages, stop)
    acceleration = np.diff(v, axis=0) / np.diff(t)[:, None]
    assert np.max(np.abs(acceleration)) <= 2.0 * 1.05
    held = t > stop.end_time
    assert held.sum() > 5
    np.testing.assert_array_equal(v[held], 0.0)
    np.testing.assert_allclose(p[held], np.tile(stop.target_positions, (held.sum(), 1)),
                               atol=1e-15)


def test_amplitude_zero_ramps_a_wave_down_to_straight(ros):
    node, references = start_generator(ros)
    command(ros, [2.0 * DEG, 2.0, 0.0, 0.0])
    wave = wait_for_new_trajectory(ros, node, None)
    ros.spin_for(0.3)
    command(ros, [0.0, 0.0, 0.0, 0.0])
    ros.spin_until(lambda: wave.end_time is not None, message='wave ramping down')
    assert node.active_trajectory is wave
    ros.spin_until(lambda: node.active_trajectory is None, timeout=5.0, message='at rest')
    ros.spin_for(0.05)
    np.testing.assert_allclose(references.last.position, 0.0, atol=1e-15)
    np.testing.assert_array_equal(references.last.velocity, 0.0)


def test_new_motion_while_moving_starts_from_the_current_state(ros):
    node, references = start_generator(ros)
    command(ros, [3.0 * DEG, 2.0, 0.0, 0.0])
    first = wait_for_new_trajectory(ros, node, None)
    ros.spin_for(0.7)
    references.clear()
    command(ros, [2.0 * DEG, 1.0, math.pi / 3, 0.0])
    second = wait_for_new_trajectory(ros, node, first)
    assert isinstance(second, ChainedTrajectory)  # stop first, then the new wave
    ros.spin_for(0.5)
    messages = references.messages
    t = np.array([seconds(msg.header.stamp) for msg in messages])
    p = np.array([msg.position for msg in messages])
    v = np.array([msg.velocity for msg in messages])
    dt = np.diff(t)[:, None]
    # Continuous position and velocity: steps bounded by speed·dt and acceleration·dt.
    peak_speed = 3.0 * DEG * 2 * math.pi * 2.0  # of the first wave
    assert np.max(np.abs(np.diff(p, axis=0)) - peak_speed * dt) <= 0.0
    assert np.max(np.abs(np.diff(v, axis=0)) / dt) < 20.0
    assert np.max(np.abs(v)) > 0.05


def test_setpoint_subset_moves_named_joints_and_holds_the_others(ros):
    node, references = start_generator(ros, setpoint_max_velocity_rad_s=0.2)
    setpoint = ros.publisher(JointState, '/spine/setpoint')
    ros.wait_for_subscribers(setpoint)
    setpoint.publish(JointState(name=['joint_3', 'joint_1'], position=[2.0 * DEG, -1.0 * DEG]))
    move = wait_for_new_trajectory(ros, node, None)
    expected_target = P0.copy()
    expected_target[2], expected_target[0] = 2.0 * DEG, -1.0 * DEG
    np.testing.assert_allclose(move.target_positions, expected_target, atol=1e-15)
    references.clear()
    ros.spin_until(lambda: node.active_trajectory is None, timeout=5.0, message='move done')
    ros.spin_for(0.05)
    assert_matches(references.messages, move)
    np.testing.assert_allclose(references.last.position, expected_target, atol=1e-15)
    speed = np.max(np.abs([msg.velocity for msg in references.messages]))
    assert 0.1 < speed <= 0.2 + 1e-9


def test_joint_trajectory_any_order_reaches_its_points(ros):
    node, references = start_generator(ros)
    publisher = ros.publisher(JointTrajectory, '/spine/joint_trajectory')
    ros.wait_for_subscribers(publisher)
    order = ['joint_5', 'joint_4', 'joint_3', 'joint_2', 'joint_1']
    final = np.array([1.0, 2.0, -1.0, 0.5, -2.0]) * DEG  # in `order`
    msg = JointTrajectory(joint_names=order, points=[
        JointTrajectoryPoint(positions=list(final / 2), velocities=[0.0] * 5,
                             time_from_start=Duration(nanosec=400_000_000)),
        JointTrajectoryPoint(positions=list(final), velocities=[0.0] * 5,
                             time_from_start=Duration(nanosec=800_000_000)),
    ])
    publisher.publish(msg)
    trajectory = wait_for_new_trajectory(ros, node, None)
    references.clear()
    ros.spin_until(lambda: node.active_trajectory is None, timeout=5.0, message='done')
    ros.spin_for(0.05)
    assert_matches(references.messages, trajectory)
    np.testing.assert_allclose(references.last.position, final[::-1], atol=1e-15)


def test_messages_as_ros2_topic_pub_sends_them_are_accepted(ros):
    node, _ = start_generator(ros)
    # `ros2 topic pub` publishes reliable with depth 1 (volatile or transient-local), with no
    # layout and a zero stamp.
    for durability in (DurabilityPolicy.VOLATILE, DurabilityPolicy.TRANSIENT_LOCAL):
        qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=durability)
        publisher = ros.publisher(Float64MultiArray, '/spine/motion_command', qos)
        ros.wait_for_subscribers(publisher)
        old = node.active_trajectory
        publisher.publish(Float64MultiArray(data=[1.0 * DEG, 0.5, 0.0, 0.0]))
        assert isinstance(wait_for_new_trajectory(ros, node, old), WaveMotion | ChainedTrajectory)


def test_start_motion_starts_with_the_first_joint_states(ros):
    node, _ = start_generator(ros, start_motion=[3.0 * DEG, 1.0, 0.0, 0.0])
    wave = ros.spin_until(lambda: node.active_trajectory, message='start_motion')
    assert isinstance(wave, WaveMotion)
    assert wave.amplitude_rad == pytest.approx(3.0 * DEG)
    np.testing.assert_allclose(wave.sample(wave.start_time).positions, P0, atol=1e-15)


def test_bad_start_motion_is_refused_at_start(ros):
    with pytest.raises(ParameterError, match='amplitude_rad'):
        TrajectoryGeneratorNode(**ros.node_kwargs(start_motion=[6.0 * DEG, 1.0, 0.0, 0.0]))


def test_bad_parameter_file_exits_non_zero_naming_the_parameter(tmp_path):
    params = tmp_path / 'spine.yaml'
    params.write_text('/**/trajectory_generator:\n  ros__parameters:\n'
                      '    publish_rate_hz: 5000.0\n')
    result = subprocess.run(
        [sys.executable, '-m', 'spine_control.nodes.trajectory_generator', '--ros-args',
         '-r', '__ns:=/spine', '--params-file', str(params)],
        env=isolated_environment(DOMAIN_ID), capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2
    assert 'publish_rate_hz' in result.stderr


def test_help_lists_topics_and_parameters():
    result = subprocess.run(
        [sys.executable, '-m', 'spine_control.nodes.trajectory_generator', '--help'],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 0
    for word in ('joint_reference', 'motion_command', 'joint_trajectory', 'setpoint', '~/stop',
                 'publish_rate_hz', 'start_motion'):
        assert word in result.stdout
