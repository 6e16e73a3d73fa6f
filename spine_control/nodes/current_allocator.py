"""current_allocator: joint torques → coil currents (Eq. 6, Fig. 6; README, 'The node graph').

On each ``joint_torque_command`` (sensor_msgs/JointState: ``effort`` the 5 torques N·m,
``position`` the angles the torques are for) the core
:func:`~spine_control.core.allocation.allocate_currents` computes the coil currents from the
torque map's 1 A curve at the command's angles (the controller's prediction of where the
joints will be when the currents act), or at the latest measured ``joint_states`` positions
for a command without angles (``ros2 topic pub``); the node publishes
``coil_current_command`` (sensor_msgs/JointState: ``name`` the coils
``j1c1, j1c2, …, j5c2``, ``effort`` the currents A) with the command's ``header.stamp``, the
stamp of the state it answers (0 for the stale-input zeros).

Safety at the output, independent of the upstream nodes:

- torque limited to ``torque_limit_nm`` (≤ 1.5 N·m) and current to ``current_limit_a``
  (≤ 3 A) by allocate(), then the published currents are clamped again to
  [0, current_limit_a] and a joint whose two coils would both be driven gets zero in both
  (counted as ``output_violations``; allocate() never does that);
- a torque command older than ``input_timeout_s`` (steady clock, also under
  ``use_sim_time``) → a 100 Hz watchdog publishes zeros and reports ERROR on /diagnostics;
  while commands come without angles, the same for ``joint_states``, and a command arriving
  while joint_states is stale is answered with zeros. After :data:`ANGLE_RUN` commands with
  their own angles (the controller's) the node unsubscribes ``joint_states`` (it is not
  needed, and its 1 kHz delivery costs ~0.1 core); the next command without angles
  subscribes it again and is answered with zeros until a state has arrived.

Bad messages (wrong length, NaN) are refused naming the field, counted, and answered with
nothing (the watchdog zeros the output if no good command follows).
"""

from __future__ import annotations

import math
from typing import Any

from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState

from spine_control.core.actuator import TorqueMap, scalar_unit_current_torques
from spine_control.core.allocation import allocate_currents, enforce_output
from spine_control.core.cdr import JointStateCodec
from spine_control.core.input_health import StaleInput, ZeroOutputSince
from spine_control.core.parameter_spec import render_help
from spine_control.core.params import N_JOINTS
from spine_control.nodes.common import (
    COIL_LABELS,
    CONTROL_QOS,
    STREAM_QOS,
    JointStateReader,
)
from spine_control.nodes.executors import run_node
from spine_control.nodes.health import Diagnostics, RefusalLog, steady_clock
from spine_control.nodes.parameter_tables import CURRENT_ALLOCATOR
from spine_control.nodes.parameters import declare_table, load_torque_map

NODE_NAME = 'current_allocator'
WATCHDOG_PERIOD_S = 0.01
"""Watchdog timer period on the steady clock, s (100 Hz)."""
ANGLE_RUN = 100
"""Consecutive commands with their own angles after which joint_states is unsubscribed."""
_LOG_THROTTLE_S = 1.0


class CurrentAllocatorNode(Node):
    """Thin ROS wrapper of :func:`~spine_control.core.allocation.allocate`.

    Parameters: :data:`~spine_control.nodes.parameter_tables.CURRENT_ALLOCATOR`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        declare_table(self, CURRENT_ALLOCATOR)
        self._torque_map: TorqueMap = load_torque_map(
            self.get_parameter('torque_map_file').value,
            self.get_parameter('torque_map_coil2_file').value)
        self._unit_curves = scalar_unit_current_torques(self._torque_map)
        self.add_post_set_parameters_callback(self._apply_parameters)

        timeout = self.get_parameter('input_timeout_s').value
        self._torque_age = StaleInput(timeout)
        self._states_age = StaleInput(timeout)
        self._theta_stamp_ns = 0
        self._current_limit = float(self.get_parameter('current_limit_a').value)
        self._torque_limit = float(self.get_parameter('torque_limit_nm').value)
        self._theta: tuple[float, ...] | None = None

        self._commands = 0
        self._states_received = 0
        self._current_limit_hits = [0] * N_JOINTS
        self._torque_limit_hits = [0] * N_JOINTS
        self._violations = 0
        self._stale_zeros = 0
        self._zero_output = ZeroOutputSince()
        self.refusals = RefusalLog(self, _LOG_THROTTLE_S)
        """The refused input messages: counts per topic, the last reason (read only)."""
        self._states_reader = JointStateReader()
        self._torque_reader = JointStateReader(layout=('position', 'effort'),
                                               require_position=False, require_effort=True)
        self._currents_codec = JointStateCodec(COIL_LABELS, position=False, velocity=False,
                                               effort=True)
        self._currents = [0.0] * len(COIL_LABELS)
        self._zero_msg = self._currents_codec.encode(0, 0, (), (), self._currents)
        self._commands_with_angle = 0

        # Raw subscriptions and bytes publishing: see nodes.common, "raw messages".
        self._publisher = self.create_publisher(
            JointState, 'coil_current_command', STREAM_QOS
        )
        # joint_states only while commands come without angles (see _on_torque_command).
        self._states_subscription: Any = None
        self._subscribe_states()
        self._with_angle_run = 0  # consecutive commands that carried their angles
        self.create_subscription(
            JointState, 'joint_torque_command', self._on_torque_command, CONTROL_QOS, raw=True
        )
        self._watchdog = self.create_timer(WATCHDOG_PERIOD_S, self._on_watchdog,
                                           clock=steady_clock())
        self._diagnostics = Diagnostics(self, refresh=self._refresh_diagnostics)

    @property
    def torque_map(self) -> TorqueMap:
        """The map whose 1 A curve the allocation uses."""
        return self._torque_map

    # ------------------------------------------------------------------ counters (read only)

    @property
    def commands(self) -> int:
        """Torque commands answered with currents."""
        return self._commands

    @property
    def stale_zero_commands(self) -> int:
        """All-zero current commands published for a stale or missing input."""
        return self._stale_zeros

    @property
    def states_received(self) -> int:
        """joint_states messages accepted."""
        return self._states_received

    @property
    def current_limit_hits(self) -> tuple[int, ...]:
        """Commands whose currents were limited, per joint."""
        return tuple(self._current_limit_hits)

    @property
    def torque_limit_hits(self) -> tuple[int, ...]:
        """Commands whose torque was limited, per joint."""
        return tuple(self._torque_limit_hits)

    @property
    def commands_with_angle(self) -> int:
        """Torque commands that carried their own look-up angles."""
        return self._commands_with_angle

    @property
    def joint_states_subscribed(self) -> bool:
        """Whether joint_states is subscribed (commands come without their own angles)."""
        return self._needs_states()

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        del parameters
        self._current_limit = float(self.get_parameter('current_limit_a').value)
        self._torque_limit = float(self.get_parameter('torque_limit_nm').value)
        timeout = float(self.get_parameter('input_timeout_s').value)
        self._torque_age.timeout_s = timeout
        self._states_age.timeout_s = timeout

    def _subscribe_states(self) -> None:
        self._states_age = StaleInput(self._torque_age.timeout_s)
        self._theta = None
        self._states_subscription = self.create_subscription(
            JointState, 'joint_states', self._on_joint_states, CONTROL_QOS, raw=True)

    def _on_joint_states(self, data: bytes) -> None:
        state = self.refusals.read(self._states_reader, data, 'joint_states')
        if state is None:
            return
        self._states_age.mark()
        self._states_received += 1
        self._theta = state.position
        self._theta_stamp_ns = state.stamp_ns

    def _theta_outdated(self) -> bool:
        """Whether the angles are too old to allocate a just-arrived torque command with.

        Steady time decides, except under ``use_sim_time`` while the simulated world stands
        still: a lockstep plant that is merely slow has not moved since its last state, so
        that state's angles are current (a torque command arriving proves the loop alive;
        a dead plant is caught by the watchdog, which stays on steady time).
        """
        if self._theta is None:
            return True
        if not self._states_age.is_stale:
            return False
        if not self.get_parameter('use_sim_time').value:
            return True
        sim_age_s = (self.get_clock().now().nanoseconds - self._theta_stamp_ns) * 1e-9
        return sim_age_s > self._states_age.timeout_s

    def _on_torque_command(self, data: bytes) -> None:
        command = self.refusals.read(self._torque_reader, data, 'joint_torque_command')
        if command is None:
            return
        self._torque_age.mark()
        # The controller sends the angle it expects when the command acts; a command without
        # one (ros2 topic pub, the controller's stale-input zeros) is allocated at the latest
        # measured angle. Measured angles are needed only then: after a run of commands with
        # angles the joint_states subscription (a 1 kHz delivery, ~0.1 core) is dropped, and
        # taken again at the next command without them.
        if command.position:
            theta = command.position
            self._commands_with_angle += 1
            self._with_angle_run += 1
            if self._states_subscription is not None and self._with_angle_run >= ANGLE_RUN:
                self.destroy_subscription(self._states_subscription)
                self._states_subscription = None
        else:
            self._with_angle_run = 0
            if self._states_subscription is None:
                # No measured angles until the new subscription delivers: answer with zeros
                # first, so a slow subscription set-up cannot delay the safe output.
                self._publish_zero()
                self._subscribe_states()
                return
            if self._theta_outdated():
                self._publish_zero()
                return
            theta = self._theta
        currents = self._currents
        torque_limited, current_limited = allocate_currents(
            command.effort, theta, self._unit_curves, currents,
            current_limit_a=self._current_limit, torque_limit_nm=self._torque_limit)
        violations = enforce_output(currents, self._current_limit)
        self._publisher.publish(
            self._currents_codec.encode(command.sec, command.nanosec, (), (), currents))
        self._zero_output.note(any(currents))
        self._commands += 1
        if violations or torque_limited or current_limited:
            self._violations += violations
            for k in range(N_JOINTS):
                self._torque_limit_hits[k] += torque_limited >> k & 1
                self._current_limit_hits[k] += current_limited >> k & 1

    def _on_watchdog(self) -> None:
        if self._torque_age.is_stale or (self._needs_states() and self._states_age.is_stale):
            self._publish_zero()

    def _needs_states(self) -> bool:
        """Whether the commands depend on measured angles (they come without their own)."""
        return self._states_subscription is not None

    def _publish_zero(self) -> None:
        self._publisher.publish(self._zero_msg)
        self._stale_zeros += 1
        self._zero_output.note(False)

    def _stale_text(self, name: str, age_s: float) -> str:
        if math.isfinite(age_s):
            return f'{name} stale for {age_s * 1e3:.0f} ms'
        if name == 'joint_states' and self._commands_with_angle:
            # Subscribed again after a run of commands with angles: it had states before.
            return 'joint_states stale: none since it was subscribed again'
        return f'no {name} yet'

    def _refresh_diagnostics(self) -> None:
        torque_age, states_age = self._torque_age.age_s(), self._states_age.age_s()
        inputs = [('joint_torque_command', torque_age, self._torque_age)]
        if self._needs_states():
            inputs.append(('joint_states', states_age, self._states_age))
        stale = [self._stale_text(name, age) for name, age, input_age in inputs
                 if input_age.is_stale]
        if math.isinf(torque_age) and math.isinf(states_age):
            level, message = Diagnostics.WARN, 'no input received yet: zero current'
        elif stale:
            level, message = Diagnostics.ERROR, '; '.join(stale) + ': zero current'
        else:
            level, message = Diagnostics.OK, 'running'
        self._diagnostics.update(
            level,
            message,
            commands=self._commands,
            current_limit_hits=self._current_limit_hits,
            torque_limit_hits=self._torque_limit_hits,
            output_violations=self._violations,
            refused_torque_commands=self.refusals.count('joint_torque_command'),
            refused_joint_states=self.refusals.count('joint_states'),
            last_refusal=self.refusals.last or '-',
            torque_command_stale=self._torque_age.is_stale,
            joint_states_stale=self._needs_states() and self._states_age.is_stale,
            joint_states_subscribed=self._needs_states(),
            stale_zero_commands=self._stale_zeros,
            # CLOCK_MONOTONIC s of the first all-zero output of the current zero run (-1 =
            # the output is not zero): when the node zeroed, independent of delivery.
            zero_output_since_s=self._zero_output.report(),
            torque_command_age_ms=torque_age * 1e3,
            joint_states_age_ms=states_age * 1e3,
            current_limit_a=self._current_limit,
            torque_limit_nm=self._torque_limit,
            commands_with_angle=self._commands_with_angle,
        )


HELP = """\
topics (relative; start with --ros-args -r __ns:=/spine):
  subscribes  joint_torque_command  sensor_msgs/JointState  effort = 5 torques N·m, position
                                    = look-up angles rad (empty: the measured ones)
              joint_states          sensor_msgs/JointState  measured positions
  publishes   coil_current_command  sensor_msgs/JointState  name j1c1..j5c2, effort = 10
                                    currents A, stamp copied from the torque command
  diagnostics /diagnostics
""" + render_help(CURRENT_ALLOCATOR)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run spine_control current_allocator``."""
    return run_node(CurrentAllocatorNode, args, 'Torque-to-current allocator of the spine.',
                    HELP)


if __name__ == '__main__':
    raise SystemExit(main())
