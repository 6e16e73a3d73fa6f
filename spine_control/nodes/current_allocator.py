"""current_allocator: joint torques → coil currents (paper Eq. 6, Fig. 6; DESIGN.md section 3).

On each ``joint_torque_command`` (std_msgs/Float64MultiArray, 5 torques N·m) the core
:func:`~spine_control.core.allocation.allocate` computes the coil currents from the torque
map's 1 A curve at the latest measured ``joint_states`` positions; the node publishes
``coil_current_command`` (std_msgs/Float64MultiArray, 10 currents A in the order
``[j1c1, j1c2, …, j5c1, j5c2]``, layout labelled).

Safety at the output, independent of the upstream nodes:

- torque limited to ``torque_limit_nm`` (≤ 1.5 N·m) and current to ``current_limit_a``
  (≤ 3 A) by allocate(), then the published currents are clamped again to
  [0, current_limit_a] and a joint whose two coils would both be driven gets zero in both
  (counted as ``output_violations``; allocate() never does that);
- a torque command or joint_states older than ``input_timeout_s`` (steady clock, also under
  ``use_sim_time``) → a 100 Hz watchdog publishes zeros and reports ERROR on /diagnostics;
  a torque command arriving while joint_states is stale is answered with zeros.

Bad messages (wrong length, NaN) are refused naming the field, counted, and answered with
nothing (the watchdog zeros the output if no good command follows).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.time import Time
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from spine_control.core.actuator import TorqueMap, default_torque_map, load_torque_map_csv
from spine_control.core.allocation import allocate, flatten_currents
from spine_control.core.params import N_JOINTS, ConfigError
from spine_control.nodes.common import (
    COIL_LABELS,
    CONTROL_QOS,
    Diagnostics,
    MessageError,
    ParameterError,
    StaleInput,
    ZeroOutputSince,
    declare,
    finite_vector,
    joint_state_to_arrays,
    make_array,
    run_node,
    steady_clock,
)

NODE_NAME = 'current_allocator'
WATCHDOG_PERIOD_S = 0.01
"""Watchdog timer period on the steady clock, s (100 Hz)."""
MAX_CURRENT_A = 3.0
MAX_TORQUE_NM = 1.5
_LOG_THROTTLE_S = 1.0


def enforce_output(currents: np.ndarray, current_limit_a: float) -> tuple[np.ndarray, int]:
    """Clamp ``(5, 2)`` currents to [0, limit] and zero any joint with both coils on.

    Returns the safe currents and the number of joints that had both coils on.
    """
    safe = np.clip(np.nan_to_num(np.asarray(currents, float), nan=0.0), 0.0, current_limit_a)
    both = (safe[:, 0] > 0.0) & (safe[:, 1] > 0.0)
    safe[both] = 0.0
    return safe, int(both.sum())


class CurrentAllocatorNode(Node):
    """Thin ROS wrapper of :func:`~spine_control.core.allocation.allocate`.

    Parameters: ``current_limit_a`` ([0.01, 3] A), ``torque_limit_nm`` ([0.001, 1.5] N·m),
    ``input_timeout_s`` ([0.001, 1] s), ``torque_map_file`` ('' = shipped
    config/torque_map_coil1.csv, coil 2 mirrored; read at start).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        declare(self, 'current_limit_a', MAX_CURRENT_A, 'Coil current limit, A (never above 3)',
                value_range=(0.01, MAX_CURRENT_A))
        declare(self, 'torque_limit_nm', MAX_TORQUE_NM,
                'Actuator torque limit, N·m (never above 1.5)', value_range=(0.001, MAX_TORQUE_NM))
        declare(self, 'input_timeout_s', 0.05,
                'Torque command or joint_states older than this (steady clock) → zero current, s',
                value_range=(0.001, 1.0))
        declare(self, 'torque_map_file', '',
                "Coil-1 torque map CSV ('' = shipped config/torque_map_coil1.csv), read at start",
                read_only=True)
        path = self.get_parameter('torque_map_file').value
        try:
            self._torque_map: TorqueMap = load_torque_map_csv(path) if path else (
                default_torque_map())
        except ConfigError as error:
            raise ParameterError(f'torque_map_file: {error}') from None
        self.add_post_set_parameters_callback(self._apply_parameters)

        timeout = self.get_parameter('input_timeout_s').value
        self._torque_age = StaleInput(timeout)
        self._states_age = StaleInput(timeout)
        self._theta_stamp_ns = 0
        self._current_limit = float(self.get_parameter('current_limit_a').value)
        self._torque_limit = float(self.get_parameter('torque_limit_nm').value)
        self._theta: np.ndarray | None = None

        self._commands = 0
        self._current_limit_hits = np.zeros(N_JOINTS, dtype=int)
        self._torque_limit_hits = np.zeros(N_JOINTS, dtype=int)
        self._violations = 0
        self._refused_commands = 0
        self._refused_states = 0
        self._stale_zeros = 0
        self._zero_output = ZeroOutputSince()
        self._last_refusal = ''
        self._zero_msg = make_array(np.zeros(len(COIL_LABELS)), COIL_LABELS)

        self._publisher = self.create_publisher(
            Float64MultiArray, 'coil_current_command', CONTROL_QOS
        )
        self.create_subscription(JointState, 'joint_states', self._on_joint_states, CONTROL_QOS)
        self.create_subscription(
            Float64MultiArray, 'joint_torque_command', self._on_torque_command, CONTROL_QOS
        )
        self._watchdog = self.create_timer(WATCHDOG_PERIOD_S, self._on_watchdog,
                                           clock=steady_clock())
        self._diagnostics = Diagnostics(self, refresh=self._refresh_diagnostics)

    @property
    def torque_map(self) -> TorqueMap:
        """The map whose 1 A curve the allocation uses."""
        return self._torque_map

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        del parameters
        self._current_limit = float(self.get_parameter('current_limit_a').value)
        self._torque_limit = float(self.get_parameter('torque_limit_nm').value)
        timeout = float(self.get_parameter('input_timeout_s').value)
        self._torque_age.timeout_s = timeout
        self._states_age.timeout_s = timeout

    def _refuse(self, topic: str, error: Exception) -> None:
        self._last_refusal = f'{topic}: {error}'
        self.get_logger().warning(f'{topic} refused: {error}',
                                  throttle_duration_sec=_LOG_THROTTLE_S)

    def _on_joint_states(self, msg: JointState) -> None:
        try:
            self._theta = joint_state_to_arrays(msg).position
        except MessageError as error:
            self._refused_states += 1
            self._refuse('joint_states', error)
            return
        self._states_age.mark()
        self._theta_stamp_ns = Time.from_msg(msg.header.stamp).nanoseconds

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

    def _on_torque_command(self, msg: Float64MultiArray) -> None:
        try:
            torque = finite_vector(msg.data, N_JOINTS, 'data')
        except MessageError as error:
            self._refused_commands += 1
            self._refuse('joint_torque_command', error)
            return
        self._torque_age.mark()
        if self._theta_outdated():
            self._publish_zero()
            return
        allocation = allocate(torque, self._theta, self._torque_map,
                              current_limit_a=self._current_limit,
                              torque_limit_nm=self._torque_limit)
        currents, violations = enforce_output(allocation.currents, self._current_limit)
        wire = flatten_currents(currents)
        self._publisher.publish(make_array(wire, COIL_LABELS))
        self._zero_output.note(any(wire))
        self._commands += 1
        self._violations += violations
        self._current_limit_hits += allocation.current_limited
        self._torque_limit_hits += allocation.torque_limited

    def _on_watchdog(self) -> None:
        if self._torque_age.is_stale or self._states_age.is_stale:
            self._publish_zero()

    def _publish_zero(self) -> None:
        self._publisher.publish(self._zero_msg)
        self._stale_zeros += 1
        self._zero_output.note(False)

    def _refresh_diagnostics(self) -> None:
        torque_age, states_age = self._torque_age.age_s(), self._states_age.age_s()
        stale = [
            f'{name} stale for {age * 1e3:.0f} ms' if math.isfinite(age) else f'no {name} yet'
            for name, age, input_age in (
                ('joint_torque_command', torque_age, self._torque_age),
                ('joint_states', states_age, self._states_age),
            )
            if input_age.is_stale
        ]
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
            current_limit_hits=self._current_limit_hits.tolist(),
            torque_limit_hits=self._torque_limit_hits.tolist(),
            output_violations=self._violations,
            refused_torque_commands=self._refused_commands,
            refused_joint_states=self._refused_states,
            last_refusal=self._last_refusal or '-',
            torque_command_stale=self._torque_age.is_stale,
            joint_states_stale=self._states_age.is_stale,
            stale_zero_commands=self._stale_zeros,
            # CLOCK_MONOTONIC s of the first all-zero output of the current zero run (-1 =
            # the output is not zero): when the node zeroed, independent of delivery.
            zero_output_since_s=self._zero_output.report(),
            torque_command_age_ms=torque_age * 1e3,
            joint_states_age_ms=states_age * 1e3,
            current_limit_a=self._current_limit,
            torque_limit_nm=self._torque_limit,
        )


HELP = """\
topics (relative; start with --ros-args -r __ns:=/spine):
  subscribes  joint_torque_command  std_msgs/Float64MultiArray  5 torques N·m
              joint_states          sensor_msgs/JointState      positions for the map look-up
  publishes   coil_current_command  std_msgs/Float64MultiArray  10 currents A
                                    [j1c1, j1c2, ..., j5c1, j5c2]
  diagnostics /diagnostics
parameters:
  current_limit_a 3.0 [0.01, 3], torque_limit_nm 1.5 [0.001, 1.5],
  input_timeout_s 0.05 [0.001, 1] (steady clock),
  torque_map_file '' (shipped config/torque_map_coil1.csv; read at start), use_sim_time
"""


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run spine_control current_allocator``."""
    return run_node(CurrentAllocatorNode, args, 'Torque-to-current allocator of the spine.',
                    HELP)


if __name__ == '__main__':
    raise SystemExit(main())
