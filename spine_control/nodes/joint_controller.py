"""joint_controller: the paper's Eq. 7 on every ``joint_states`` message (README, 'The node graph').

Event driven, no control timer: each ``joint_states`` (all of joint_1..joint_5, position rad
and velocity rad/s) gives one evaluation of the core
:class:`~spine_control.core.control.JointController`::

    τ = Kp·(θ_ref − θ) + Kd·(θ̇_ref − θ̇) [+ D·(θ̇_ref − θ̇)] + g(θ) + K·θ  [+ M·θ̈_ref]

clipped to ±torque_limit_nm and published as one ``joint_torque_command`` (``effort`` N·m,
``header.stamp`` the state's stamp, ``position`` the angle the torque is for). With
``delay_compensation`` the law acts on the state predicted for ``stamp + L``
(:mod:`spine_control.core.prediction`; ``L`` = ``latency_s`` or the measured
``loop_latency``, s). A 100 Hz watchdog publishes zero torques (stamp 0) while
``joint_states`` is older than ``input_timeout_s``. docs/joint_controller.md describes the
models, the delay compensation, the output, the reference extrapolation, holding, the
safety stop, ``wait_for_reference`` and the run-time parameters in full.
"""

from __future__ import annotations

import math
import time
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from spine_control.core.cdr import JointStateCodec, JointStateData, encode_joint_state
from spine_control.core.control import (
    DYNAMICS_MODELS,
    MAX_HORIZON_S,
    ControlOptions,
    Gains,
    JointController,
    make_dynamics_model,
)
from spine_control.core.input_health import StaleInput, ZeroOutputSince
from spine_control.core.parameter_spec import list_lengths, list_ranges, render_help
from spine_control.core.params import N_JOINTS, ConfigError, load_spine_params
from spine_control.core.prediction import DelayCompensator
from spine_control.core.reference import LoopPeriod, ReferenceTrack, ReferenceWait, clock_mismatch
from spine_control.nodes.common import (
    CONTROL_QOS,
    JOINT_NAMES,
    LATENCY_QOS,
    NEWEST_QOS,
    STREAM_QOS,
    JointSample,
    JointStateReader,
)
from spine_control.nodes.executors import run_node
from spine_control.nodes.health import Diagnostics, RefusalLog, steady_clock
from spine_control.nodes.parameter_tables import JOINT_CONTROLLER
from spine_control.nodes.parameters import (
    ParameterError,
    check_ranges,
    declare_table,
    load_torque_map,
)

NODE_NAME = 'joint_controller'
WATCHDOG_PERIOD_S = 0.01
"""Watchdog timer period on the steady clock, s (100 Hz)."""
REFERENCE_STALE_S = 0.5
"""A reference older than this (steady clock) is held at its last position, s."""

LIST_RANGES = list_ranges(JOINT_CONTROLLER)
LIST_LENGTHS = list_lengths(JOINT_CONTROLLER)
_LOG_THROTTLE_S = 1.0
_ZEROS = (0.0,) * N_JOINTS


class JointControllerNode(Node):
    """Thin ROS wrapper of :class:`~spine_control.core.control.JointController`.

    Parameters: ``kp`` (5 × N·m/rad, each in [0, 200]), ``kd`` (5 × N·m·s/rad, [0, 10]),
    ``gravity_compensation``, ``spring_compensation``, ``inertial_feedforward`` (bool),
    ``dynamics_model`` ('paper' | 'exact'),
    ``torque_limit_nm`` ([0.001, 1.5] N·m), ``input_timeout_s`` ([0.001, 1] s),
    ``model_file`` ('' = shipped config/spine_model.yaml; read at start).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        declare_table(self, JOINT_CONTROLLER)
        model_file = self.get_parameter('model_file').value
        try:
            params = load_spine_params(model_file or None)
        except ConfigError as error:
            raise ParameterError(f'model_file: {error}') from None
        # Both models are built once; the parameter dynamics_model picks one (run-time).
        self._models = {name: make_dynamics_model(params, name) for name in DYNAMICS_MODELS}
        self._springs = params.spring_rates_nm_per_rad
        torque_map = load_torque_map(self.get_parameter('torque_map_file').value,
                                     self.get_parameter('torque_map_coil2_file').value)
        self._compensator = DelayCompensator(
            params, torque_map,
            position_gain=float(self.get_parameter('observer_position_gain').value),
            velocity_gain=float(self.get_parameter('observer_velocity_gain').value))
        self._compensate = bool(self.get_parameter('delay_compensation').value)
        self._latency_s = float(self.get_parameter('latency_s').value)
        self._measured_latency_s = 0.0
        names = ('kp', 'kd')
        check = check_ranges([self.get_parameter(name) for name in names], LIST_RANGES,
                             LIST_LENGTHS)
        if not check.successful:
            raise ParameterError(check.reason)
        try:
            self._controller = self._build_controller({})
        except ValueError as error:
            raise ParameterError(str(error)) from None
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        timeout = self.get_parameter('input_timeout_s').value
        self._states_age = StaleInput(timeout)
        self._reference_age = StaleInput(REFERENCE_STALE_S)
        self._reference = ReferenceTrack(N_JOINTS)
        self._wait_for_reference = bool(self.get_parameter('wait_for_reference').value)
        self._reference_wait: ReferenceWait[JointSample] = ReferenceWait()

        self._loops = 0
        self._references = 0
        self._limit_hits = [0] * N_JOINTS
        self._stale_zeros = 0
        self._zero_output = ZeroOutputSince()
        self.refusals = RefusalLog(self, _LOG_THROTTLE_S)
        """The refused input messages: counts per topic, the last reason (read only)."""
        self._states_reader = JointStateReader(require_velocity=True)
        self._reference_reader = JointStateReader(layout=('position', 'velocity'))
        self._torque_codec = JointStateCodec(JOINT_NAMES, velocity=False, effort=True)
        self._torque = [0.0] * N_JOINTS
        # Stale-input zeros answer no state: stamp 0, no look-up angle.
        self._zero_msg = encode_joint_state(
            JointStateData(0, 0, '', JOINT_NAMES, (), (), _ZEROS))
        self._loop_period = LoopPeriod()
        self._last_state_steady = 0.0

        # Raw subscriptions and bytes publishing: see nodes.common, "raw messages".
        self._publisher = self.create_publisher(
            JointState, 'joint_torque_command', STREAM_QOS
        )
        self.create_subscription(Float64, 'loop_latency', self._on_loop_latency, LATENCY_QOS)
        self.create_subscription(JointState, 'joint_states', self._on_joint_states, NEWEST_QOS,
                                 raw=True)
        self.create_subscription(
            JointState, 'joint_reference', self._on_joint_reference, CONTROL_QOS, raw=True
        )
        self._watchdog = self.create_timer(WATCHDOG_PERIOD_S, self._on_watchdog,
                                           clock=steady_clock())
        self._diagnostics = Diagnostics(self, refresh=self._refresh_diagnostics)

    # ------------------------------------------------------------------ parameters

    def _build_controller(self, changes: dict[str, Any]) -> JointController:
        """A controller from the current parameters overlaid with ``changes`` (validated)."""

        def value(name: str) -> Any:
            return changes[name] if name in changes else self.get_parameter(name).value

        gains = Gains(kp=tuple(value('kp')), kd=tuple(value('kd')))
        options = ControlOptions(
            gravity_compensation=bool(value('gravity_compensation')),
            spring_compensation=bool(value('spring_compensation')),
            inertial_feedforward=bool(value('inertial_feedforward')),
            torque_limit_nm=float(value('torque_limit_nm')),
            swing_damping_ratio=float(value('swing_damping_ratio')),
        )
        model_name = str(value('dynamics_model'))
        if model_name not in self._models:
            raise ValueError(
                f"dynamics_model: {model_name!r} is not one of {', '.join(DYNAMICS_MODELS)}")
        return JointController(self._models[model_name], self._springs, gains, options)

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        result = check_ranges(parameters, LIST_RANGES, LIST_LENGTHS)
        if not result.successful:
            return result
        try:
            self._build_controller({parameter.name: parameter.value for parameter in parameters})
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        self._controller = self._build_controller({})
        self._states_age.timeout_s = float(self.get_parameter('input_timeout_s').value)
        self._latency_s = float(self.get_parameter('latency_s').value)
        changed = ', '.join(f'{parameter.name}={parameter.value}' for parameter in parameters)
        self.get_logger().info(f'parameters changed: {changed}')

    @property
    def controller(self) -> JointController:
        """The core controller in use (rebuilt on every accepted parameter change)."""
        return self._controller

    # ------------------------------------------------------------------ counters (read only)

    @property
    def loops(self) -> int:
        """Control steps taken (torque commands that answered a state)."""
        return self._loops

    @property
    def references_received(self) -> int:
        """joint_reference messages accepted."""
        return self._references

    @property
    def limit_hits(self) -> tuple[int, ...]:
        """Control steps whose torque was limited, per joint."""
        return tuple(self._limit_hits)

    @property
    def holding_state(self) -> bool:
        """``wait_for_reference``: whether a state is waiting for its reference."""
        return self._reference_wait.pending is not None

    @property
    def reference_wait_timeouts(self) -> int:
        """``wait_for_reference``: states answered without their reference."""
        return self._reference_wait.timeouts

    # ------------------------------------------------------------------ inputs

    def _on_joint_reference(self, data: bytes) -> None:
        reference = self.refusals.read(self._reference_reader, data, 'joint_reference')
        if reference is None:
            return
        self._reference.update(reference.position, reference.velocity, reference.stamp_s)
        self._reference_age.mark()
        self._references += 1
        pending = self._reference_wait.pending
        if pending is not None and not self._reference_behind(pending.stamp_s):
            self._control(self._reference_wait.release())

    def _reference_behind(self, stamp: float) -> bool:
        """Whether the reference for a state at ``stamp`` (s) has not been published yet."""
        return self._reference.is_behind(stamp, self._reference_age.is_stale)

    def _on_joint_states(self, data: bytes) -> None:
        state = self.refusals.read(self._states_reader, data, 'joint_states')
        if state is None:
            return
        self._states_age.mark()
        if self._reference_wait.pending is not None:  # a newer state: answer the waiting one
            self._control(self._reference_wait.give_up())
        if self._wait_for_reference and self._reference_behind(state.stamp_s):
            self._reference_wait.hold(state, time.monotonic())
            return
        self._control(state)

    def _on_loop_latency(self, msg: Float64) -> None:
        if math.isfinite(msg.data) and 0.0 <= msg.data <= MAX_HORIZON_S:
            self._measured_latency_s = msg.data

    def _latency(self) -> float:
        """The latency to compensate, s: the parameter, or the plant's measurement."""
        return self._latency_s if self._latency_s >= 0.0 else self._measured_latency_s

    def _control(self, state: JointSample) -> None:
        """One control step for the measured ``state``."""
        stamp = state.stamp_s
        self._loop_period.note(stamp)
        self._last_state_steady = time.monotonic()  # for the clock check of the diagnostics
        self._reference.hold(state.position, stamp)
        if self._compensate:
            theta, dtheta, horizon = self._compensator.predict(
                stamp, state.position, state.velocity, self._loop_period.period_s,
                self._latency())
        else:
            theta, dtheta, horizon = state.position, state.velocity, 0.0
        theta_ref, dtheta_ref, ddtheta_ref = self._reference.at(
            stamp + horizon, self._reference_age.is_stale)
        torque = self._torque
        limited = self._controller.torque_into(
            theta, dtheta, theta_ref, dtheta_ref, ddtheta_ref, torque)
        if self._compensate:
            self._compensator.commit(stamp, torque, theta)
        self._publisher.publish(
            self._torque_codec.encode(state.sec, state.nanosec, theta, (), torque))
        self._zero_output.note(any(torque))
        self._loops += 1
        if limited:
            for k in range(N_JOINTS):
                self._limit_hits[k] += limited >> k & 1

    def _on_watchdog(self) -> None:
        if self._reference_wait.overdue(time.monotonic(), self._states_age.timeout_s):
            self._control(self._reference_wait.give_up())
        if self._states_age.is_stale:
            self._publisher.publish(self._zero_msg)
            self._stale_zeros += 1
            self._zero_output.note(False)
            self._compensator.reset()  # none of its commands is acting any more

    # ------------------------------------------------------------------ diagnostics

    def _clock_mismatch(self) -> str:
        """A warning when the joint_states are stamped on another clock than this node's
        ('' when they agree or none arrived): references and latency need one clock."""
        stamp = self._loop_period.last_stamp_s
        if not math.isfinite(stamp):
            return ''
        now = self.get_clock().now().nanoseconds * 1e-9
        arrival = now - (time.monotonic() - self._last_state_steady)
        return clock_mismatch(stamp, arrival, bool(self.get_parameter('use_sim_time').value))

    def _refresh_diagnostics(self) -> None:
        age = self._states_age.age_s()
        reference_age = self._reference_age.age_s()
        mismatch = self._clock_mismatch()
        if mismatch:
            self.get_logger().warning(mismatch, throttle_duration_sec=10.0)
        if math.isinf(age):
            level, message = Diagnostics.WARN, 'no joint_states received yet: zero torque'
        elif self._states_age.is_stale:
            level, message = Diagnostics.ERROR, (
                f'joint_states stale for {age * 1e3:.0f} ms: zero torque')
        elif mismatch:
            level, message = Diagnostics.WARN, mismatch
        elif not self._reference.from_generator:
            level, message = Diagnostics.OK, 'no joint_reference yet: holding the first position'
        elif self._reference_age.is_stale:
            level, message = Diagnostics.WARN, (
                f'joint_reference stale for {reference_age * 1e3:.0f} ms: holding its last '
                'position')
        else:
            level, message = Diagnostics.OK, 'running'
        options = self._controller.options
        self._diagnostics.update(
            level,
            message,
            loops=self._loops,
            torque_limit_hits=self._limit_hits,
            refused_joint_states=self.refusals.count('joint_states'),
            refused_joint_references=self.refusals.count('joint_reference'),
            last_refusal=self.refusals.last or '-',
            stale_zero_commands=self._stale_zeros,
            zero_output_since_s=self._zero_output.report(),
            joint_states_age_ms=age * 1e3,
            reference_age_ms=reference_age * 1e3,
            gravity_compensation=options.gravity_compensation,
            spring_compensation=options.spring_compensation,
            inertial_feedforward=options.inertial_feedforward,
            dynamics_model=self.get_parameter('dynamics_model').value,
            wait_for_reference=self._wait_for_reference,
            reference_wait_timeouts=self._reference_wait.timeouts,
            delay_compensation=self._compensate,
            latency_compensated_ms=self._latency() * 1e3 if self._compensate else 0.0,
            latency_measured_ms=self._measured_latency_s * 1e3,
            loop_period_ms=self._loop_period.period_s * 1e3,
            observer_restarts=self._compensator.restarts,
        )


HELP = """\
topics (relative; start with --ros-args -r __ns:=/spine):
  subscribes  joint_states          sensor_msgs/JointState   (one control step per message)
              joint_reference       sensor_msgs/JointState   position rad, velocity rad/s
              loop_latency          std_msgs/Float64         plant's measured latency, s
  publishes   joint_torque_command  sensor_msgs/JointState   effort = torques N·m after
                                    limits, position = look-up angle rad, stamp = the state's
  diagnostics /diagnostics
"""
HELP += render_help(JOINT_CONTROLLER, 'parameters (run-time changeable unless read only; '
                    'config/spine.yaml sets the shipped law)')


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run spine_control joint_controller``."""
    return run_node(JointControllerNode, args, 'Eq. 7 joint controller of the spine.', HELP)


if __name__ == '__main__':
    raise SystemExit(main())
