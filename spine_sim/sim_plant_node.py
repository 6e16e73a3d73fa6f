"""``sim_plant``: the simulated spine (MuJoCo plant) as a ROS 2 node.

A thin ROS layer over :class:`spine_sim.plant.SpinePlant` (the ROS-free plant: six-link
chain, springs, rigid hard stops, pin damping, PI current loops with L(θ), R and the 48 V
limit, 2-D torque map with saturation, encoder model). This node only converts messages,
keeps the simulation time (:mod:`spine_sim.pacing`) and decides *when* the plant advances
(:mod:`spine_sim.command_pairing`).

Subscribes ``coil_current_command`` (coil set-points, A, stamped with the state they
answer); publishes ``joint_states`` (rad, rad/s, N·m), ``coil_currents`` (A),
``loop_latency`` (s), ``/clock`` and ``/diagnostics``; service ``~/reset``. ``mode``:
``paced`` (one period per steady-clock tick at ``real_time_factor`` × wall speed, stamps on
the wall clock) or ``lockstep`` (one period per answered state, time from 0: the nodes
follow ``/clock``). The node is the clock source and never runs on simulated time itself.
docs/sim_plant.md describes the topics, the time, the modes and the latency in full.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

from builtin_interfaces.msg import Time as TimeMsg
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.timer import Timer
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import Trigger

from spine_control.core.actuator import TorqueMap
from spine_control.core.cdr import Float64MultiArrayCodec, JointStateCodec, encode_clock
from spine_control.core.errors import MessageError
from spine_control.core.parameter_spec import render_help
from spine_control.core.params import N_JOINTS, ConfigError, SpineParams, load_spine_params
from spine_control.core.stamps import NS_PER_S
from spine_control.nodes.common import (
    CLOCK_QOS,
    COIL_LABELS,
    CONTROL_QOS,
    JOINT_NAMES,
    LATENCY_QOS,
    NEWEST_QOS,
    STREAM_QOS,
    JointStateReader,
)
from spine_control.nodes.executors import run_node
from spine_control.nodes.health import Diagnostics, steady_clock
from spine_control.nodes.parameters import (
    ParameterError,
    check_ranges,
    declare_table,
    load_torque_map,
)
from spine_sim.command_pairing import CommandPairing
from spine_sim.pacing import SimClock, steps_per_period
from spine_sim.plant import PlantMeasurement, SpinePlant
from spine_sim.plant_config import PlantConfig, plant_config_from_mapping
from spine_sim.plant_events import PlantEvents
from spine_sim.plant_parameters import INITIAL_POSITIONS, MODES, PLANT_FIELDS, SIM_PLANT

NODE_NAME = 'sim_plant'
DIAGNOSTICS_PERIOD_S = 0.5
"""Period of /diagnostics, s; the achieved real-time factor is averaged over it."""

LATENCY_PERIOD_S = 0.1
"""Period of ``loop_latency`` and of the playout latency's refresh, s (10 Hz)."""

def stamp_from_ns(nanoseconds: int) -> TimeMsg:
    """A ``builtin_interfaces/Time`` from integer nanoseconds (exact, no float rounding)."""
    seconds, rest = divmod(int(nanoseconds), NS_PER_S)
    return TimeMsg(sec=seconds, nanosec=rest)


class SimPlantNode(Node):
    """Publishes the simulated spine's state and applies coil current commands.

    Keyword arguments go to :class:`rclpy.node.Node` (``parameter_overrides``,
    ``namespace``, ``context``, …).

    Raises:
        ParameterError: a parameter, the model file or a torque-map file is bad; the
            message names the parameter.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._refuse_sim_time()
        self._declare_parameters()
        get = self.get_parameter
        self._mode = str(get('mode').value)
        rate_hz = int(get('rate_hz').value)
        self._real_time_factor = float(get('real_time_factor').value)
        self._input_timeout_s = float(get('input_timeout_s').value)
        self._lockstep_idle_s = float(get('lockstep_idle_s').value)
        self._stall_tolerance_s = float(get('lockstep_stall_tolerance_s').value)
        self._advance_when_idle = bool(get('lockstep_advance_when_idle').value)

        self._params: SpineParams = self._load_model()
        checked = self._check_positions([get(INITIAL_POSITIONS)])
        if not checked.successful:
            raise ParameterError(checked.reason)
        config = self._plant_config()
        try:
            steps_per_period(rate_hz, config.physics_timestep_s)
        except ConfigError as error:
            raise ParameterError(str(error)) from None
        self._plant = SpinePlant(self._params, self._load_torque_map(), config)
        self._events = PlantEvents(config.current_loop.bus_voltage_v)
        # Stamps: steps × period after the origin. Paced, the origin is the system clock at
        # start (see SimClock.start_pacing); lockstep runs its own time from 0.
        self._sim_clock = SimClock(rate_hz)
        self._pairing = CommandPairing(
            self._sim_clock, lockstep=self._mode == 'lockstep',
            playout=bool(get('command_playout').value), rate_hz=rate_hz,
            current_limit_a=float(self._params.current_limit_a), now_s=time.monotonic())
        self._report_wall = time.monotonic()
        self._report_steps = 0

        # Control-rate messages are published as serialized bytes (nodes.common, "raw
        # messages"); the command subscription is raw too.
        self._state_codec = JointStateCodec(JOINT_NAMES, velocity=True, effort=True)
        self._currents_codec = Float64MultiArrayCodec.labelled(COIL_LABELS)
        self._command_reader = JointStateReader(COIL_LABELS, layout=('effort',),
                                                require_position=False, require_effort=True)
        self._latency_msg = Float64()

        self._clock_pub = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self._state_pub = self.create_publisher(JointState, 'joint_states', STREAM_QOS)
        self._currents_pub = self.create_publisher(Float64MultiArray, 'coil_currents', STREAM_QOS)
        self._latency_pub = self.create_publisher(Float64, 'loop_latency', LATENCY_QOS)
        # Paced, only the newest command is worth a queue slot (NEWEST_QOS); lockstep waits
        # for every answer, and an unstamped zero queued behind one must not displace it.
        self._command_sub = self.create_subscription(
            JointState, 'coil_current_command', self._on_command,
            NEWEST_QOS if self._mode == 'paced' else CONTROL_QOS, raw=True
        )
        self._reset_srv = self.create_service(Trigger, '~/reset', self._on_reset)
        self._diagnostics = Diagnostics(
            self, hardware_id='spine_sim', period_s=DIAGNOSTICS_PERIOD_S, refresh=self._report
        )

        self._steady = steady_clock()
        self.create_timer(LATENCY_PERIOD_S, self._publish_latency, clock=self._steady)
        self._pace_timer: Timer | None = None
        self._idle_timer: Timer | None = None
        self._start_timers()
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._publish_state(self._plant.measure())
        self._report()
        detail = (
            f'real-time factor {self._real_time_factor:g}'
            if self._mode == 'paced'
            else f'idle advance after {self._lockstep_idle_s:g} s'
        )
        self.get_logger().info(
            f'{self._mode} simulation at {rate_hz} Hz '
            f'({self._sim_clock.period_s * 1e3:g} ms of sim time per step, {detail}); '
            'publishing joint_states, coil_currents, /clock'
        )

    # ----------------------------------------------------------------------- parameters

    def _refuse_sim_time(self) -> None:
        """The plant is the clock source: it must run on wall/steady time."""
        if self.get_parameter('use_sim_time').value:
            self.get_logger().warning(
                'use_sim_time:=true ignored: sim_plant publishes /clock and runs on '
                'wall/steady time itself'
            )
            self.set_parameters([Parameter('use_sim_time', Parameter.Type.BOOL, False)])

    def _declare_parameters(self) -> None:
        declare_table(self, SIM_PLANT)
        mode = self.get_parameter('mode').value
        if mode not in MODES:
            raise ParameterError(f"mode: {mode!r} is not one of {', '.join(MODES)}")

    def _check_positions(self, parameters: list[Parameter]) -> SetParametersResult:
        """``initial_positions_deg``: 5 finite angles within ±joint_range_deg."""
        limit = float(self._params.joint_range_deg)
        return check_ranges(parameters, {INITIAL_POSITIONS: (-limit, limit)},
                            {INITIAL_POSITIONS: N_JOINTS})

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        for parameter in parameters:
            if parameter.name == 'use_sim_time' and parameter.value:
                return SetParametersResult(
                    successful=False,
                    reason='use_sim_time: sim_plant is the /clock source and cannot run on '
                    'simulated time',
                )
        return self._check_positions(parameters)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        restart = False
        for parameter in parameters:
            if parameter.name == 'real_time_factor':
                self._real_time_factor = float(parameter.value)
                restart = True
            elif parameter.name == 'lockstep_idle_s':
                self._lockstep_idle_s = float(parameter.value)
                restart = True
            elif parameter.name == 'input_timeout_s':
                self._input_timeout_s = float(parameter.value)
            elif parameter.name == 'lockstep_stall_tolerance_s':
                self._stall_tolerance_s = float(parameter.value)
            elif parameter.name == 'lockstep_advance_when_idle':
                self._advance_when_idle = bool(parameter.value)
        if restart:
            self._start_timers()

    def _load_model(self) -> SpineParams:
        path = str(self.get_parameter('model_file').value)
        try:
            return load_spine_params(path or None)
        except ConfigError as error:
            raise ParameterError(f'model_file: {error}') from None

    def _load_torque_map(self) -> TorqueMap:
        return load_torque_map(str(self.get_parameter('torque_map_file').value),
                               str(self.get_parameter('torque_map_coil2_file').value))

    def _plant_config(self) -> PlantConfig:
        values: dict[str, Any] = {
            item.name: self.get_parameter(item.name).value for item in PLANT_FIELDS
        }
        values['initial_positions_rad'] = self._initial_positions_rad()
        try:
            return plant_config_from_mapping(values)
        except ConfigError as error:  # the message starts with the dotted parameter name
            raise ParameterError(str(error)) from None

    def _initial_positions_rad(self) -> tuple[float, ...]:
        degrees = self.get_parameter(INITIAL_POSITIONS).value
        return tuple(math.radians(float(angle)) for angle in degrees)

    # ----------------------------------------------------------------------- stepping

    def _start_timers(self) -> None:
        """(Re)create the mode's steady-clock timer from the current parameters."""
        for timer in (self._pace_timer, self._idle_timer):
            if timer is not None:
                self.destroy_timer(timer)
        self._pace_timer = self._idle_timer = None
        if self._mode == 'paced':
            self._sim_clock.start_pacing(time.monotonic(), time.time_ns(), self._real_time_factor)
            self._pace_timer = self.create_timer(
                self._sim_clock.period_s / self._real_time_factor, self._on_pace_tick,
                clock=self._steady
            )
        else:
            self._idle_timer = self.create_timer(
                self._lockstep_idle_s / 4.0, self._on_idle_tick, clock=self._steady
            )

    def _on_pace_tick(self) -> None:
        """Paced mode: advance to where wall time × real_time_factor puts sim time.

        A command arriving during [t_k, t_k+1] acts from t_k+1 at the earliest, as an MCU
        latches set-points at its control tick, never back in time over an interval already
        begun. With ``command_playout`` it waits further, until its state's stamp + the
        playout latency (see :meth:`CommandPairing.next_command`).
        """
        now = time.monotonic()
        due = self._sim_clock.due_steps(now)
        if due <= 0:
            return
        pairing = self._pairing
        stale = pairing.check_stale(now, self._input_timeout_s, due)
        for _ in range(due):
            self._advance(*((pairing.zero, 0) if stale else pairing.next_command()))

    def _on_idle_tick(self) -> None:
        """Lockstep mode: keep the graph (and /clock) going when no command comes."""
        if not self._pairing.should_idle(time.monotonic(), self._lockstep_idle_s,
                                         self._stall_tolerance_s):
            return
        if self._advance_when_idle:
            self._advance(self._pairing.idle_step())
        else:
            self._publish_state(self._plant.measure())

    def _on_command(self, data: bytes) -> None:
        try:
            command = self._command_reader.read(data)
            currents = self._pairing.validate(command.effort)
        except MessageError as error:
            refused = self._pairing.refuse(error)
            self.get_logger().warning(
                f'coil_current_command refused ({refused} so far): {error}',
                throttle_duration_sec=1.0
            )
            return
        if self._pairing.receive(currents, command.stamp_ns, time.monotonic()):
            self._advance(currents, command.stamp_ns)

    def _advance(self, currents: Sequence[float], stamp_ns: int = 0) -> None:
        """Apply ``currents`` (A), the command stamped ``stamp_ns`` (0: none), for one period
        of sim time, then publish the new state."""
        self._pairing.apply(stamp_ns)
        self._plant.step(currents, self._sim_clock.period_s)
        self._sim_clock.advance()
        measurement = self._plant.measure()
        self._events.record(measurement.at_hard_stop, self._plant.coil_voltages_v)
        self._publish_state(measurement)

    def _publish_state(self, measurement: PlantMeasurement) -> None:
        """Publish /clock, joint_states and coil_currents stamped with the current sim time."""
        seconds, nanoseconds = divmod(self._sim_clock.stamp_ns, NS_PER_S)
        self._pairing.begin_state()
        self._clock_pub.publish(encode_clock(seconds, nanoseconds))
        self._state_pub.publish(self._state_codec.encode(
            seconds, nanoseconds, measurement.positions_rad.tolist(),
            measurement.velocities_rad_s.tolist(), measurement.effort_nm.tolist()))
        self._currents_pub.publish(
            self._currents_codec.encode(measurement.coil_currents_a.tolist()))
        self._pairing.state_sent(time.monotonic())

    def _publish_latency(self) -> None:
        """Publish ``loop_latency`` (see :meth:`CommandPairing.loop_latency_s`)."""
        latency_s = self._pairing.loop_latency_s()
        if latency_s is not None:
            self._latency_msg.data = latency_s
            self._latency_pub.publish(self._latency_msg)

    def _on_reset(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        positions = self._initial_positions_rad()
        try:
            self._plant.reset(positions)
        except ValueError as error:
            response.success = False
            response.message = f'reset refused: {error}'
            return response
        self._pairing.clear()
        self._events.reset()
        self._publish_state(self._plant.measure())
        degrees = ', '.join(f'{math.degrees(angle):g}' for angle in positions)
        response.success = True
        response.message = (
            f'plant reset to [{degrees}] deg at rest at sim time {self.sim_time_s:g} s'
        )
        self.get_logger().info(response.message)
        return response

    # ----------------------------------------------------------------------- health

    @property
    def sim_time_s(self) -> float:
        """Current simulation time, s (steps × period; monotonic across resets)."""
        return self._sim_clock.sim_time_s

    def _report(self) -> None:
        """Refresh the /diagnostics status (called just before each publish)."""
        now = time.monotonic()
        clock, pairing, events = self._sim_clock, self._pairing, self._events
        wall_s = now - self._report_wall
        sim_s = (clock.steps - self._report_steps) * clock.period_s
        achieved = sim_s / wall_s if wall_s > 0 else 0.0
        self._report_wall, self._report_steps = now, clock.steps
        stale = self._mode == 'paced' and pairing.is_stale(now, self._input_timeout_s)
        level, message = Diagnostics.OK, f'{self._mode} simulation running'
        if stale:
            level = Diagnostics.WARN
            message = 'no fresh coil_current_command: applying zero current (watchdog)'
        elif pairing.refused:
            level = Diagnostics.WARN
            message = f'{pairing.refused} commands refused, last: {pairing.last_refusal}'
        self._diagnostics.update(
            level,
            message,
            mode=self._mode,
            sim_time_s=self.sim_time_s,
            rate_hz=1.0 / clock.period_s,
            real_time_factor_achieved=achieved,
            steps=clock.steps,
            commands_received=pairing.received,
            commands_refused=pairing.refused,
            last_refusal=pairing.last_refusal or 'none',
            idle_steps=pairing.idle_steps,
            stale_command_steps=pairing.stale_steps,
            dropped_steps=clock.dropped_steps,
            both_coils_commands=pairing.both_coils,
            unstamped_commands=pairing.unstamped,
            late_commands=pairing.late,
            unknown_stamp_commands=pairing.unknown,
            overwritten_commands=pairing.overwritten,
            unanswered_states=pairing.unanswered,
            **pairing.latency_summary(),
            hard_stop_hits=[int(count) for count in events.hard_stop_hits],
            at_hard_stop=[bool(flag) for flag in events.at_hard_stop],
            voltage_limited_steps=events.voltage_limited_steps,
            stamp_origin_s=clock.origin_ns / NS_PER_S,
        )


HELP_DESCRIPTION = (
    'Simulated spine (MuJoCo plant): publishes joint_states, coil_currents and /clock, '
    'driven by coil_current_command.'
)


HELP_EPILOG = """\
topics (relative names, run with --ros-args -r __ns:=/spine):
  sub  coil_current_command  sensor_msgs/JointState      name j1c1..j5c2, effort = current A;
                                                         stamp = the joint_states it answers
                                                         (0 = none)
  pub  joint_states          sensor_msgs/JointState      position rad, velocity rad/s,
                                                         effort N*m; stamp = sim time
  pub  coil_currents         std_msgs/Float64MultiArray  10 measured currents A
  pub  loop_latency          std_msgs/Float64            state -> application latency s
                                                         (p90 of the last second, 10 Hz)
  pub  /clock                rosgraph_msgs/Clock         sim time, every step (paced: starts
                                                         at the wall clock's time)
  pub  /diagnostics          diagnostic_msgs/DiagnosticArray
  srv  ~/reset               std_srvs/Trigger            back to initial_positions_deg at rest

""" + render_help(SIM_PLANT, 'parameters (-p name:=value or --params-file config/spine.yaml; '
                      'run-time changeable unless read only)') + """
use_sim_time:=true is ignored: this node is the /clock source.

examples:
  sim_plant --ros-args -r __ns:=/spine --params-file config/spine.yaml
  sim_plant --ros-args -r __ns:=/spine -p mode:=lockstep
  ros2 service call /spine/sim_plant/reset std_srvs/srv/Trigger
"""


def main(args: list[str] | None = None) -> int:
    """Run the node; ``args`` is a full argv (program name first), default ``sys.argv``.

    Exit code 0 on SIGINT/SIGTERM, 2 when a parameter is refused at start.
    """
    return run_node(SimPlantNode, args, HELP_DESCRIPTION, HELP_EPILOG)


if __name__ == '__main__':
    raise SystemExit(main())
