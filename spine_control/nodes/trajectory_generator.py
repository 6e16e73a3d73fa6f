"""trajectory_generator: the reference source of the spine (README, 'The node graph').

Publishes ``joint_reference`` (sensor_msgs/JointState: position rad, velocity rad/s, joints
joint_1..joint_5, stamp = now on the node clock, which follows ``/clock`` under
``use_sim_time``) at ``publish_rate_hz``. The motion comes from the ROS-free core
(:mod:`spine_control.core.trajectory`); this node only turns messages into core generators and
samples them. Inputs: ``motion_command`` (``[amplitude_rad, frequency_hz, phase_shift_rad,
cycles]``, a :class:`~spine_control.core.trajectory.WaveMotion`), ``joint_trajectory``
(joint_trajectory_controller semantics), ``setpoint`` (positions, rad), the first
``joint_states`` (the initial reference) and the service ``~/stop``. Every new motion starts
from the current reference state, so the reference never steps; a bad command is refused
with a reason naming the field and the current motion continues.
docs/trajectory_generator.md describes every input and the refusals in full.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.exceptions import ParameterUninitializedException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory

from spine_control.core.cdr import JointStateCodec
from spine_control.core.errors import MessageError, TrajectoryError
from spine_control.core.joint_trajectory import ChainedTrajectory, Waypoint, schedule_waypoints
from spine_control.core.motion_commands import (
    StateStampFilter,
    check_joint_positions,
    check_motion_command,
)
from spine_control.core.parameter_spec import render_help
from spine_control.core.params import N_JOINTS
from spine_control.core.stamps import stamp_to_seconds
from spine_control.core.trajectory import (
    SetpointMove,
    Trajectory,
    TrajectoryPoint,
    WaveMotion,
    stop_from,
)
from spine_control.nodes.common import (
    CONTROL_QOS,
    JOINT_NAMES,
    STREAM_QOS,
    JointSample,
    JointStateReader,
    finite_vector,
    joint_state_to_arrays,
)
from spine_control.nodes.executors import run_node
from spine_control.nodes.health import Diagnostics, RefusalLog
from spine_control.nodes.parameter_tables import TRAJECTORY_GENERATOR
from spine_control.nodes.parameters import ParameterError, declare_table

NODE_NAME = 'trajectory_generator'
MOTION_FIELDS = ('amplitude_rad', 'frequency_hz', 'phase_shift_rad', 'cycles')
"""Elements of a ``motion_command``."""

_AT_REST_RAD_S = 1e-9
_LOG_THROTTLE_S = 0.5
_REFUSED = (MessageError, TrajectoryError)
"""What refuses a command: the message, or the motion it asks for."""
COMMAND_TOPICS = ('motion_command', 'setpoint', 'joint_trajectory')
"""The inputs that command a motion (refusals counted as ``refused_commands``)."""


class TrajectoryGeneratorNode(Node):
    """Samples the active core trajectory at ``publish_rate_hz`` onto ``joint_reference``.

    Parameters: :data:`~spine_control.nodes.parameter_tables.TRAJECTORY_GENERATOR`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        declare_table(self, TRAJECTORY_GENERATOR)
        self._limit_rad = math.radians(self.get_parameter('joint_range_deg').value)
        try:
            start_motion = self.get_parameter('start_motion').value or []
        except ParameterUninitializedException:  # `start_motion: []` in YAML = not set
            start_motion = []
        problem = self._check_start_motion(start_motion)
        if problem:
            raise ParameterError(problem)
        self._start_motion: list[float] = list(start_motion)
        self.add_on_set_parameters_callback(self._validate_parameters)

        self._trajectory: Trajectory | None = None
        self._state: TrajectoryPoint | None = None
        self._last_t: float | None = None
        self._motion = 'none'
        self._published = 0
        self._accepted = 0
        self.refusals = RefusalLog(
            self, _LOG_THROTTLE_S, '{topic} refused ({count} so far), keeping the current '
            'motion: {error}', groups={'joint_states': 'states'})
        """The refused input messages: counts per topic, the last reason (read only)."""
        self._clock_jumps = 0

        self._publisher = self.create_publisher(JointState, 'joint_reference', STREAM_QOS)
        self.create_subscription(
            Float64MultiArray, 'motion_command', self._on_motion_command, CONTROL_QOS
        )
        self.create_subscription(
            JointTrajectory, 'joint_trajectory', self._on_joint_trajectory, CONTROL_QOS
        )
        self.create_subscription(JointState, 'setpoint', self._on_setpoint, CONTROL_QOS)
        # joint_reference is published as serialized bytes and joint_states (the plant's
        # rate in follow_joint_states mode) subscribed raw: nodes.common, "raw messages".
        self._reference_codec = JointStateCodec(JOINT_NAMES, velocity=True)
        self._states_reader = JointStateReader()
        self._states_subscription = self.create_subscription(
            JointState, 'joint_states', self._on_joint_states, CONTROL_QOS, raw=True
        )
        self.create_service(Trigger, '~/stop', self._on_stop)
        rate = self.get_parameter('publish_rate_hz').value
        self._stamps = StateStampFilter(round(1e9 / rate))
        self._follow_states = bool(self.get_parameter('follow_joint_states').value)
        self._timer = None if self._follow_states else self.create_timer(1.0 / rate, self._on_timer)
        self._diagnostics = Diagnostics(self, refresh=self._refresh_diagnostics)
        trigger = 'on joint_states stamps' if self._follow_states else 'on a timer'
        self.get_logger().info(
            f'publishing joint_reference at {rate:g} Hz ({trigger}) once the first joint_states '
            'arrives'
        )

    # ------------------------------------------------------------------ parameters

    def _check_start_motion(self, value: Sequence[float] | None) -> str:
        if not value:
            return ''
        try:
            self._check_motion(finite_vector(value, len(MOTION_FIELDS), 'start_motion'))
        except (MessageError, TrajectoryError) as error:
            return str(error).replace('data[', 'start_motion[')
        return ''

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name == 'start_motion':
                problem = self._check_start_motion(parameter.value)
                if problem:
                    return SetParametersResult(successful=False, reason=problem)
        return SetParametersResult(successful=True)

    def _param(self, name: str) -> float:
        return float(self.get_parameter(name).value)

    # ------------------------------------------------------------------ state

    @property
    def active_trajectory(self) -> Trajectory | None:
        """The core trajectory being sampled, ``None`` while holding (read it, do not modify)."""
        return self._trajectory

    @property
    def reference(self) -> TrajectoryPoint | None:
        """The last published reference state, ``None`` before the first publish."""
        return self._state

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _reference_at(self, t: float) -> TrajectoryPoint:
        """The reference state at ``t`` (s), initialising to straight if nothing is known."""
        if self._state is None:
            self._state = TrajectoryPoint.at_rest(np.zeros(N_JOINTS))
        if self._last_t is not None:
            t = max(t, self._last_t)
        return self._trajectory.sample(t) if self._trajectory is not None else self._state

    def _set_trajectory(self, trajectory: Trajectory, motion: str) -> None:
        self._trajectory = trajectory
        self._motion = motion
        self._accepted += 1
        self.get_logger().info(f'new motion: {motion}')

    # ------------------------------------------------------------------ timer

    def _on_timer(self) -> None:
        if self._state is None:
            return
        self._publish_at(self.get_clock().now())

    def _publish_at(self, now_time: Time) -> None:
        """Sample the active trajectory at ``now_time`` and publish it as the reference."""
        t = now_time.nanoseconds * 1e-9
        if self._last_t is not None and t < self._last_t:
            self._clock_jumps += 1
            self.get_logger().warning(
                f'clock jumped back by {self._last_t - t:.3f} s: holding the reference '
                f'({self._clock_jumps} jumps so far)', throttle_duration_sec=_LOG_THROTTLE_S)
            self._trajectory = None
            self._motion = 'hold (clock jumped back)'
            self._state = TrajectoryPoint.at_rest(self._state.positions)
        if self._trajectory is not None:
            self._state = self._trajectory.sample(t)
            if self._trajectory.is_finished(t):
                self._trajectory = None
                self._motion = f'hold (after {self._motion})'
        self._last_t = t
        sec, nanosec = now_time.seconds_nanoseconds()
        self._publisher.publish(self._reference_codec.encode(
            sec, nanosec, self._state.positions.tolist(), self._state.velocities.tolist()))
        self._published += 1
        if (self._published == 1 and self._states_subscription is not None
                and not self._follow_states):
            self.destroy_subscription(self._states_subscription)
            self._states_subscription = None

    # ------------------------------------------------------------------ inputs

    def _on_joint_states(self, data: bytes) -> None:
        state = self.refusals.read(self._states_reader, data, 'joint_states')
        if state is None:
            return
        if self._state is not None:
            if self._follow_states:
                self._publish_on_state(state)
            return
        positions = np.clip(state.position, -self._limit_rad, self._limit_rad)
        self._state = TrajectoryPoint.at_rest(positions)
        self._last_t = None
        self.get_logger().info(
            f'initial reference from joint_states: {np.degrees(positions).round(3)} deg'
        )
        if self._start_motion:
            self._start_wave(np.array(self._start_motion), 'start_motion')

    def _publish_on_state(self, state: JointSample) -> None:
        stamp_ns = state.stamp_ns
        last_ns = None if self._last_t is None else round(self._last_t * 1e9)
        try:
            publish = self._stamps.publish_at(stamp_ns, last_ns)
        except MessageError as error:
            self.refusals.refuse('joint_states', error)
            return
        if publish:
            self._publish_at(Time(nanoseconds=stamp_ns,
                                  clock_type=self.get_clock().clock_type))

    def _on_motion_command(self, msg: Float64MultiArray) -> None:
        self.refusals.attempt('motion_command', self._start_motion_command, msg, errors=_REFUSED)

    def _start_motion_command(self, msg: Float64MultiArray) -> None:
        self._start_wave(finite_vector(msg.data, len(MOTION_FIELDS), 'data'), 'motion_command')

    def _check_motion(self, values: np.ndarray) -> None:
        check_motion_command(values, self._limit_rad, self._param('max_frequency_hz'))

    def _start_wave(self, values: np.ndarray, source: str) -> None:
        self._check_motion(values)
        amplitude, frequency, phase, cycles = (float(value) for value in values)
        now = self._now()
        if amplitude == 0.0:
            self._come_to_rest(now)
            return
        current = self._reference_at(now)
        options = {
            'ramp_time': self._param('ramp_cycles') / frequency,
            'position_limit_rad': self._limit_rad,
            'max_frequency_hz': self._param('max_frequency_hz'),
        }
        description = (
            f'{source} wave {math.degrees(amplitude):.3g} deg at {frequency:g} Hz, '
            f'phase {phase:.4g} rad, {"until stopped" if cycles == 0 else f"{cycles:g} cycles"}'
        )
        if float(np.max(np.abs(current.velocities))) <= _AT_REST_RAD_S:
            wave = WaveMotion(amplitude, frequency, phase, cycles, now, current.positions,
                              **options)
            self._set_trajectory(wave, description)
            return
        stop = self._stop_move(current, now)
        wave = WaveMotion(amplitude, frequency, phase, cycles, stop.end_time,
                          stop.target_positions, **options)
        self._set_trajectory(
            ChainedTrajectory(stop, wave, stop.end_time), f'{description} (after a stop)'
        )

    def _active_wave(self, t: float) -> WaveMotion | None:
        trajectory = self._trajectory
        if isinstance(trajectory, ChainedTrajectory) and t >= trajectory.switch_time:
            trajectory = trajectory.second
        return trajectory if isinstance(trajectory, WaveMotion) else None

    def _come_to_rest(self, now: float) -> None:
        wave = self._active_wave(now)
        if wave is None:
            self._stop(now, 'amplitude 0')
            return
        end = wave.stop(now)
        self._accepted += 1
        self._motion = f'wave ramping down to straight by t = {end:.3f} s'
        self.get_logger().info(self._motion)

    def _stop_move(self, current: TrajectoryPoint, now: float) -> SetpointMove:
        return stop_from(current, now, self._param('stop_deceleration_rad_s2'),
                         position_limit_rad=self._limit_rad)

    def _stop(self, now: float, reason: str) -> SetpointMove:
        move = self._stop_move(self._reference_at(now), now)
        self._set_trajectory(move, f'stop ({reason}) within {move.duration:.3f} s')
        return move

    def _on_setpoint(self, msg: JointState) -> None:
        self.refusals.attempt('setpoint', self._move_to, msg, errors=_REFUSED)

    def _move_to(self, msg: JointState) -> None:
        if not msg.name:
            raise MessageError('name: no joint named')
        arrays = joint_state_to_arrays(msg, require_all=False)
        self._check_positions(arrays.position, 'position', msg.name)
        now = self._now()
        current = self._reference_at(now)
        target = np.where(np.isnan(arrays.position), current.positions, arrays.position)
        speed = self._param('setpoint_max_velocity_rad_s')
        description = f'setpoint {np.degrees(target).round(3)} deg'
        try:
            move: Trajectory = SetpointMove(current.positions, current.velocities, target, now,
                                            max_velocity=speed, position_limit_rad=self._limit_rad)
        except TrajectoryError:
            # Moving fast towards the range end: stop first, then move from rest.
            stop = self._stop_move(current, now)
            second = SetpointMove(stop.target_positions, np.zeros(N_JOINTS), target,
                                  stop.end_time, max_velocity=speed,
                                  position_limit_rad=self._limit_rad)
            move = ChainedTrajectory(stop, second, stop.end_time)
            description += ' (after a stop)'
        self._set_trajectory(move, description)

    def _check_positions(self, positions: np.ndarray, field: str, names: Sequence[str]) -> None:
        check_joint_positions(positions, field, names, JOINT_NAMES, self._limit_rad)

    def _on_joint_trajectory(self, msg: JointTrajectory) -> None:
        self.refusals.attempt('joint_trajectory', self._follow, msg, errors=_REFUSED)

    def _follow(self, msg: JointTrajectory) -> None:
        names = list(msg.joint_names)
        if len(set(names)) != len(names):
            raise MessageError(f'joint_names: duplicate joint names in {names}')
        for name in names:
            if name not in JOINT_NAMES:
                raise MessageError(
                    f'joint_names: unknown joint {name!r} (known: {", ".join(JOINT_NAMES)})'
                )
        if not names:
            raise MessageError('joint_names: no joint named')
        now = self._now()
        if not msg.points:
            self._stop(now, 'empty joint_trajectory')
            return
        index = [JOINT_NAMES.index(name) for name in names]
        stamp = stamp_to_seconds(msg.header.stamp)
        start = now if stamp == 0.0 else stamp
        # JTC: a future trajectory waits while the current motion goes on.
        current = self._reference_at(max(start, now))
        waypoints: list[Waypoint] = []
        for i, point in enumerate(msg.points):
            field = f'points[{i}]'
            tfs = stamp_to_seconds(point.time_from_start)
            positions = current.positions.copy()
            positions[index] = finite_vector(point.positions, len(names), f'{field}.positions')
            self._check_positions(positions, f'{field}.positions', JOINT_NAMES)
            velocities = accelerations = None
            if len(point.velocities):
                velocities = np.zeros(N_JOINTS)
                velocities[index] = finite_vector(
                    point.velocities, len(names), f'{field}.velocities'
                )
            if len(point.accelerations):
                accelerations = np.zeros(N_JOINTS)
                accelerations[index] = finite_vector(
                    point.accelerations, len(names), f'{field}.accelerations'
                )
            waypoints.append(Waypoint(tfs, positions, velocities, accelerations))
        trajectory, count, start = schedule_waypoints(
            waypoints, start, now, current, self._trajectory, position_limit_rad=self._limit_rad)
        self._set_trajectory(
            trajectory, f'joint_trajectory of {count} points from t = {start:.3f} s'
        )

    def _on_stop(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        del request
        if self._state is None:
            response.success = True
            response.message = 'nothing to stop: no reference yet'
            return response
        move = self._stop(self._now(), '~/stop')
        response.success = True
        response.message = (
            f'stopping within {move.duration:.3f} s; holding '
            f'{np.degrees(move.target_positions).round(3).tolist()} deg'
        )
        return response

    # ------------------------------------------------------------------ diagnostics

    def _refresh_diagnostics(self) -> None:
        refused_commands = self.refusals.count(*COMMAND_TOPICS)
        if self._state is None:
            level, message = Diagnostics.OK, 'waiting for the first joint_states'
        elif refused_commands and self.refusals.last:
            level, message = Diagnostics.OK, f'{self._motion}; last refused: {self.refusals.last}'
        else:
            level, message = Diagnostics.OK, self._motion
        self._diagnostics.update(
            level,
            message,
            published=self._published,
            accepted_commands=self._accepted,
            refused_commands=refused_commands,
            refused_states=self.refusals.count('joint_states'),
            clock_jumps=self._clock_jumps,
            last_refusal=self.refusals.last or '-',
            motion=self._motion,
        )


HELP = """\
topics (relative; start with --ros-args -r __ns:=/spine):
  publishes   joint_reference   sensor_msgs/JointState   position rad, velocity rad/s
  subscribes  motion_command    std_msgs/Float64MultiArray
                                [amplitude_rad, frequency_hz, phase_shift_rad, cycles]
              joint_trajectory  trajectory_msgs/JointTrajectory (JTC semantics)
              setpoint          sensor_msgs/JointState (name + position; subset allowed)
              joint_states      sensor_msgs/JointState (first message = initial reference)
  service     ~/stop            std_srvs/Trigger: decelerate and hold
  diagnostics /diagnostics
""" + render_help(TRAJECTORY_GENERATOR) + """\
example:
  ros2 topic pub --once /spine/motion_command std_msgs/msg/Float64MultiArray \\
    "{data: [0.05236, 1.0, 0.0, 0.0]}"
  ros2 service call /spine/trajectory_generator/stop std_srvs/srv/Trigger
"""


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run spine_control trajectory_generator``."""
    return run_node(
        TrajectoryGeneratorNode, args, 'Reference trajectory generator of the spine.', HELP
    )


if __name__ == '__main__':
    raise SystemExit(main())
