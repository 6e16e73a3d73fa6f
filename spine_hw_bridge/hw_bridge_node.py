"""``hw_bridge``: the spine's F28379D MCU on a serial link, as a managed (lifecycle) ROS 2 node.

Speaks wire protocol v1 (``docs/wire_protocol.md``, codec :mod:`spine_hw_bridge.protocol`)
over pyserial (a device path, a pty path or a pyserial URL) and replaces ``sim_plant`` in the
node graph: same topics, same units. Subscribes ``coil_current_command`` (A, checked and
clamped by :mod:`spine_hw_bridge.commands`, sent as SETPOINT, or SETPOINT_AT with
``command_playout``); publishes ``joint_states`` (rad, rad/s, N·m), ``coil_currents`` (A),
``loop_latency`` (s), ``/diagnostics`` (:mod:`spine_hw_bridge.bridge_status`) and, with
``clock_source: mcu``, ``/clock``; service ``~/enable``.

This file is the ROS side: parameters, lifecycle transitions, messages. The port and its
reader thread are :class:`~spine_hw_bridge.serial_link.SerialLink`; the MCU clock, velocity
filter, loop latency and playout :mod:`spine_hw_bridge.timing`; the parameters' meaning
:mod:`spine_hw_bridge.bridge_params`; the published states :mod:`spine_hw_bridge.joint_state`.
docs/hw_bridge.md describes the topics, the playout, the latency samples, the lifecycle, the
link supervision and the threading in full.
"""

from __future__ import annotations

import collections
import contextlib
import math
import sys
import time
from collections.abc import Callable
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray
from std_srvs.srv import SetBool

from spine_control.core.actuator import (
    TorqueMap,
    scalar_coil_torques,
)
from spine_control.core.cdr import encode_clock
from spine_control.core.errors import MessageError
from spine_control.core.filters import VelocityFilter
from spine_control.core.parameter_spec import render_help
from spine_control.core.stamps import NS_PER_S
from spine_control.nodes.common import (
    CLOCK_QOS,
    COIL_LABELS,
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
    check_table,
    declare_table,
    load_torque_map,
)
from spine_hw_bridge.backoff import Backoff
from spine_hw_bridge.bridge_params import (
    CALIBRATION_PARAMETERS,
    CONFIG_PARAMETERS,
    HW_BRIDGE,
    RUNTIME_PARAMETERS,
    link_settings,
    mcu_config,
    parameter_errors,
    read_calibrations,
)
from spine_hw_bridge.bridge_status import BridgeStatus
from spine_hw_bridge.commands import (
    wire_current_limit,
)
from spine_hw_bridge.forwarding import CommandForwarder
from spine_hw_bridge.joint_state import StateOutput, StateTimes
from spine_hw_bridge.mcu_session import McuSession
from spine_hw_bridge.protocol import (
    Ack,
    Frame,
    Heartbeat,
    HeartbeatAck,
    MessageType,
    State,
)
from spine_hw_bridge.serial_link import LinkEvent, SerialLink
from spine_hw_bridge.timing import (
    LoopLatency,
    McuClock,
    PlayoutStep,
    host_time_us,
)

NODE_NAME = 'hw_bridge'
CLOCK_SOURCES = ('host', 'mcu')
"""Values of ``clock_source``: stamps from the host's ROS clock, or the MCU's STATE time."""
LATENCY_PERIOD_S = 0.1
"""Period of ``loop_latency``, s (10 Hz)."""
WAKE_DELAY_S = 0.0005
"""The executor's wake-up timer fires this long after the reader thread resets it, s."""
RX_QUEUE_LEN = 512
"""Frames/events buffered between the reader thread and the executor; older ones drop."""
DIAGNOSTICS_PERIOD_S = 0.5
AUTOSTART_TICK_S = 0.05
"""Period of the autostart retry check, s (the retry delay itself backs off)."""
_LOG_THROTTLE_S = 1.0


# ------------------------------------------------------------------------------ the node


class HwBridgeNode(LifecycleNode):
    """Managed node bridging the ROS graph to the MCU over a serial link.

    Keyword arguments go to :class:`rclpy.lifecycle.LifecycleNode` (``parameter_overrides``,
    ``namespace``, ``context``, …).

    Raises:
        ParameterError: a parameter is out of range at start; the message names it.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        declare_table(self, HW_BRIDGE)
        checked = self._validate_parameters(
            [self.get_parameter(name) for name in CALIBRATION_PARAMETERS])
        if not checked.successful:
            raise ParameterError(checked.reason)
        if self._param('clock_source') not in CLOCK_SOURCES:
            raise ParameterError(f"clock_source: {self._param('clock_source')!r} is not one of "
                                 f"{', '.join(CLOCK_SOURCES)}")
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        # The reader thread must get the GIL soon after a frame arrives, not after the default
        # 5 ms switch interval of a busy executor thread (5 frames at 1 kHz). Process-wide, so
        # it is set here: the node may run inside spine_bringup --single-process too.
        sys.setswitchinterval(min(sys.getswitchinterval(), 0.0005))
        self._rx: collections.deque[tuple[str, Any, float]] = collections.deque(
            maxlen=RX_QUEUE_LEN)
        # The reader thread's wake-up of the executor: a one-shot timer, cancelled until the
        # reader resets it (docs/hw_bridge.md, "Threading").
        self._wake = self.create_timer(WAKE_DELAY_S, self._on_wake, clock=steady_clock())
        self._wake.cancel()

        self._velocity = VelocityFilter(self._param('velocity_cutoff_hz'))
        self._torque_map: TorqueMap | None = None
        self._limit_a = wire_current_limit(self._param('current_limit_a'))
        self._status = BridgeStatus(time.monotonic())
        self._latency = LoopLatency()
        self._session = McuSession(self._status, self._latency, lambda: mcu_config(self._param))
        self._state_times = StateTimes()
        self._playout_step = PlayoutStep()
        self._playout = bool(self._param('command_playout'))
        self._forwarder = CommandForwarder(self._status, self._latency, self._state_times,
                                           self._playout_step, self._session.send)

        # Control-rate messages as serialized bytes, the command subscription raw
        # (nodes.common, "raw messages"). The joint_states layout (with or without effort) is
        # fixed at configure, with the torque map.
        self._command_reader = JointStateReader(COIL_LABELS, layout=('effort',),
                                                require_position=False, require_effort=True)
        self._state_pub = self.create_publisher(JointState, 'joint_states', STREAM_QOS)
        self._mcu_clock: McuClock | None = None
        self._clock_pub = None
        if self._param('clock_source') == 'mcu':
            self._mcu_clock = McuClock()
            self._clock_pub = self.create_publisher(ClockMsg, '/clock', CLOCK_QOS)
        self._currents_pub = self.create_publisher(Float64MultiArray, 'coil_currents',
                                                   STREAM_QOS)
        self._output = StateOutput(
            self._status, self._latency, self._state_times, self._velocity.update,
            self._state_pub.publish, self._currents_pub.publish, JOINT_NAMES, COIL_LABELS,
            read_calibrations(self._param))
        self._latency_pub = self.create_publisher(Float64, 'loop_latency', LATENCY_QOS)
        self._latency_msg = Float64()
        self.create_subscription(JointState, 'coil_current_command', self._on_command,
                                 NEWEST_QOS, raw=True)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.create_timer(LATENCY_PERIOD_S, self._publish_latency, clock=steady_clock())
        self._heartbeat_timer = None
        self._diagnostics = Diagnostics(self, hardware_id='spine_mcu',
                                        period_s=DIAGNOSTICS_PERIOD_S,
                                        refresh=self._refresh_diagnostics)

        self._autostart = Backoff(float(self._param('reconnect_min_s')), time.monotonic())
        self._autostart_timer = None
        if self._param('autostart'):
            self._autostart_timer = self.create_timer(AUTOSTART_TICK_S, self._on_autostart,
                                                      clock=steady_clock())
        self.get_logger().info(
            f"hw_bridge for port {self._param('port')!r} at {self._param('baud_rate')} baud "
            f"({'autostart' if self._param('autostart') else 'waiting for lifecycle commands'})")

    # ------------------------------------------------------------------ parameters

    def _param(self, name: str) -> Any:
        return self.get_parameter(name).value

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Check ``parameters`` together with the current values of the others."""
        result = check_table(parameters, HW_BRIDGE)
        if not result.successful:
            return result
        new = {parameter.name: parameter.value for parameter in parameters}
        reason = parameter_errors(lambda name: new[name] if name in new else self._param(name))
        if reason is not None:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        names = {parameter.name for parameter in parameters}
        self._output.calibrations = read_calibrations(self._param)
        self._velocity.cutoff_hz = float(self._param('velocity_cutoff_hz'))
        self._limit_a = wire_current_limit(self._param('current_limit_a'))
        self._playout = bool(self._param('command_playout'))
        if names & set(CONFIG_PARAMETERS):
            self._session.config_changed()
        later = sorted(names - RUNTIME_PARAMETERS)
        changed = ', '.join(f'{parameter.name}={parameter.value}' for parameter in parameters)
        note = f' ({", ".join(later)}: at the next configure)' if later else ''
        self.get_logger().info(f'parameters changed: {changed}{note}')

    def _load_torque_map(self) -> TorqueMap:
        return load_torque_map(str(self._param('torque_map_file')),
                               str(self._param('torque_map_coil2_file')))

    # ------------------------------------------------------------------ lifecycle

    @property
    def lifecycle_state(self) -> str:
        """Label of the current primary state ('unconfigured', 'inactive', 'active',
        'finalized') or of the transition in progress."""
        return str(self._state_machine.current_state[1])

    @property
    def counts(self) -> collections.Counter[str]:
        """A copy of the event counters by name (``commands_refused``,
        ``autostart_attempts``, …, as on /diagnostics; a missing name reads 0)."""
        return collections.Counter(self._status.counts)

    @property
    def link(self) -> SerialLink | None:
        """The serial link while configured."""
        return self._session.link

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._torque_map = self._load_torque_map() if self._param('publish_effort') else None
            self._output.set_coil_torques(None if self._torque_map is None
                                          else scalar_coil_torques(self._torque_map))
        except Exception as error:  # any file problem fails the transition
            self._status.port_error = f'torque map: {error}'
            self.get_logger().error(f'configure failed: {self._status.port_error}')
            return TransitionCallbackReturn.FAILURE
        settings = link_settings(self._param)
        link = SerialLink(settings, self._on_link_frame, self._on_link_event,
                          self._session.reopened)
        try:
            link.open()
        except (OSError, ValueError) as error:
            reason = f'cannot open serial port {settings.port!r}: {error}'
            self._status.port_error = self._status.link_reason = reason
            self.get_logger().error(
                f'configure failed: {reason}. Check that the MCU is plugged in and '
                'powered, the path (ls -l /dev/serial/by-id/), that no other program holds the '
                "port and that you may open it (group 'dialout'), or set the 'port' parameter "
                '(a device path or a pyserial URL such as socket://host:port).')
            return TransitionCallbackReturn.FAILURE
        self._status.port_error = ''
        self._session.link = link
        self._velocity.reset()
        self._status.set_link('connecting', f'opened {settings.port}, waiting for STATE')
        link.start()
        rate = float(self._param('heartbeat_rate_hz'))
        if rate > 0.0:
            self._heartbeat_timer = self.create_timer(1.0 / rate, self._on_heartbeat,
                                                      clock=steady_clock())
        self.get_logger().info(f'configured: {settings.port} open at {settings.baud_rate} baud')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._session.activate()
        self.get_logger().info('activated: CONFIG + ENABLE sent, set-points forwarded')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._session.deactivate()
        self.get_logger().info('deactivated: zero SETPOINT + ENABLE 0 sent')
        return super().on_deactivate(state)

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._close_link()
        self.get_logger().info('cleaned up: port closed')
        return TransitionCallbackReturn.SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._safe_stop()
        self._stop_autostart()
        self.get_logger().info('shut down: currents zeroed, MCU disabled, port closed')
        return TransitionCallbackReturn.SUCCESS

    def on_error(self, state: LifecycleState) -> TransitionCallbackReturn:
        self._safe_stop()
        self.get_logger().error('error during a transition: MCU disabled, port closed')
        return TransitionCallbackReturn.SUCCESS

    def destroy_node(self) -> None:
        """Zero the currents, disable the MCU and close the port, then destroy the node."""
        self._safe_stop()
        super().destroy_node()

    def _safe_stop(self) -> None:
        """Zero SETPOINT (if active) + ENABLE 0, then close the port (idempotent)."""
        self._session.stop()
        self._close_link()

    def _close_link(self) -> None:
        link, self._session.link = self._session.link, None
        if link is not None:
            link.stop()
        self._rx.clear()  # the reader thread has stopped: drop what it left behind
        if self._heartbeat_timer is not None:
            self.destroy_timer(self._heartbeat_timer)
            self._heartbeat_timer = None
        self._status.set_link('closed', 'port closed')

    # ------------------------------------------------------------------ autostart, enable

    def _trigger(self, transition: Callable[[], TransitionCallbackReturn]) -> bool:
        """Run a lifecycle transition from inside the node; True on SUCCESS. A SIGINT/SIGTERM
        arriving during it (rclpy can no longer publish the transition event) ends it
        quietly: ``destroy_node`` then zeroes and disables."""
        try:
            return transition() == TransitionCallbackReturn.SUCCESS
        except Exception:
            if self.context.ok():
                raise
            return False

    def _on_autostart(self) -> None:
        if self.lifecycle_state != 'unconfigured':
            self._stop_autostart()
            return
        if not self._autostart.due(time.monotonic()):
            return
        self._status.counts['autostart_attempts'] += 1
        if self._trigger(self.trigger_configure):
            self._stop_autostart()
            self._trigger(self.trigger_activate)
            return
        if not self.context.ok():
            return
        delay = self._autostart.failed(time.monotonic(), float(self._param('reconnect_max_s')))
        self.get_logger().warning(f'autostart: configure failed, retrying in {delay:g} s')

    def _stop_autostart(self) -> None:
        if self._autostart_timer is not None:
            self.destroy_timer(self._autostart_timer)
            self._autostart_timer = None

    def _on_enable(self, request: SetBool.Request, response: SetBool.Response) -> Any:
        """``true``: configure (if unconfigured) + activate; ``false``: deactivate.
        ``success`` tells whether the node ended in the requested state; ``message`` names
        the state (and the reason of a failed configure)."""
        self._stop_autostart()
        if request.data:
            if self.lifecycle_state == 'unconfigured':
                self._trigger(self.trigger_configure)
            if self.lifecycle_state == 'inactive':
                self._trigger(self.trigger_activate)
            response.success = self.lifecycle_state == 'active'
        else:
            if self.lifecycle_state == 'active':
                self._trigger(self.trigger_deactivate)
            response.success = self.lifecycle_state != 'active'
        response.message = self.lifecycle_state
        if self._status.port_error and not response.success:
            response.message += f': {self._status.port_error}'
        return response

    # ------------------------------------------------------------------ reader-thread hooks

    def _post(self, item: tuple[str, Any, float]) -> None:
        """Hand ``item`` (kind, payload, steady time of the read) to the executor and wake
        it (any thread)."""
        if len(self._rx) == RX_QUEUE_LEN:
            self._status.rx_overflows += 1
        self._rx.append(item)
        with contextlib.suppress(Exception):  # the node may be shutting down
            self._wake.reset()

    def _on_link_frame(self, frame: Frame, t_mono: float) -> None:
        """Reader thread: publish a STATE at once; hand anything else to the executor."""
        if frame.type is not MessageType.STATE:
            self._post(('frame', frame.message, t_mono))
            return
        # No lock: the velocity filter is used only here and in _on_link_event, both on the
        # reader thread once the link runs, and _mcu is replaced whole (the executor's
        # diagnostics read one consistent status).
        try:
            self._handle_state(frame.message)
        except Exception:
            if self.context.ok():
                raise
            # rclpy is shutting down under the reader thread (SIGINT): nothing to publish to.

    def _stamp_ns(self, state: State) -> int:
        """Reader thread: the stamp of ``state``, ns: host (ROS) time now, or the MCU time
        (also published on /clock)."""
        if self._mcu_clock is None:
            return self.get_clock().now().nanoseconds
        stamp_ns = self._mcu_clock.update(state.mcu_time_us) * 1000
        self._clock_pub.publish(encode_clock(*divmod(stamp_ns, NS_PER_S)))
        return stamp_ns

    def _handle_state(self, state: State) -> None:
        """Reader thread: publish joint_states and coil_currents of ``state``, take its
        latency sample, note the MCU status (a fault change is reported at once)."""
        new_faults = self._output.publish(state, self._stamp_ns(state))
        if new_faults is not None:
            if new_faults:
                self.get_logger().warning(f'MCU faults: {", ".join(new_faults)}',
                                          throttle_duration_sec=_LOG_THROTTLE_S)
            self._post(('faults', None, 0.0))  # reported at once, by the executor

    def _on_link_event(self, event: LinkEvent) -> None:
        if event.kind == 'up':
            # Reader thread, before the first STATE of the new link: the MCU may report a
            # set-point of the old link, whose sequence numbers the new one reuses.
            self._velocity.reset()
            self._latency.clear()
            if self._mcu_clock is not None:
                self._mcu_clock.restart()
        self._post(('event', event, time.monotonic()))

    # ------------------------------------------------------------------ executor side

    def _on_wake(self) -> None:
        # Cancel before draining: an item posted meanwhile resets the timer again.
        self._wake.cancel()
        try:
            self._drain()
        except Exception:
            if self.context.ok():
                raise
            # SIGINT/SIGTERM shut rclpy down while publishing: destroy_node follows.

    def _drain(self) -> None:
        while self.context.ok():
            try:
                kind, payload, t_mono = self._rx.popleft()
            except IndexError:
                return
            if kind == 'event':
                self._handle_event(payload)
            elif kind == 'faults':
                self._diagnostics.publish()
            elif isinstance(payload, Ack):
                self._handle_ack(payload)
            elif isinstance(payload, HeartbeatAck):
                self._status.heartbeat_ack(payload, t_mono)

    def _handle_ack(self, ack: Ack) -> None:
        refused = self._status.ack(ack)
        if refused is not None:
            self.get_logger().warning(f'MCU refused {refused}',
                                      throttle_duration_sec=_LOG_THROTTLE_S)

    def _handle_event(self, event: LinkEvent) -> None:
        log = self.get_logger()
        logged = self._status.link_event(event, self._session.active)
        if logged is not None:
            severity, text = logged
            if severity == 'info':
                log.info(text)
            elif severity == 'error':
                log.error(text)
            else:
                log.warning(text, throttle_duration_sec=_LOG_THROTTLE_S)
        if event.kind != 'retry':
            self._diagnostics.publish()

    def _on_command(self, data: bytes) -> None:
        """A serialized ``coil_current_command``: validated, clamped and, while active, sent
        as one SETPOINT; a stamped one is remembered for its latency sample."""
        self._status.counts['commands_received'] += 1
        try:
            command = self._command_reader.read(data)
            currents = self._forwarder.check(command.effort, self._limit_a)
        except MessageError as error:
            refused = self._status.refused(str(error))
            self.get_logger().warning(
                f'coil_current_command refused ({refused} so far): '
                f'{error}', throttle_duration_sec=_LOG_THROTTLE_S)
            return
        self._forwarder.forward(currents, command.stamp_ns, self._session.active,
                                self._playout)

    def _publish_latency(self) -> None:
        """Refresh the playout and publish ``loop_latency``: with the playout, the playout
        itself (what every on-time command gets, as ``sim_plant`` publishes it: the
        controller then predicts over the latency the MCU applies from now on), else the
        90th percentile of the last second's samples, s (nothing without one)."""
        period_us = round(1e6 / float(self._param('state_rate_hz')))
        playout_us = self._playout_step.update(self._latency.playout_us(period_us), period_us,
                                               time.monotonic())
        if self._playout and playout_us:
            self._latency_msg.data = playout_us * 1e-6
            self._latency_pub.publish(self._latency_msg)
            return
        latency_s = self._latency.recent_p90()
        if latency_s is not None:
            self._latency_msg.data = latency_s
            self._latency_pub.publish(self._latency_msg)

    def _on_heartbeat(self) -> None:
        link = self._session.link
        if link is not None and link.is_open:
            link.send(Heartbeat(host_time_us()))
            self._status.counts['heartbeats_sent'] += 1

    # ------------------------------------------------------------------ diagnostics

    def _refresh_diagnostics(self) -> None:
        link = self._session.link
        level, message = self._status.level(self.lifecycle_state, link is not None)
        self._diagnostics.update(
            level, message,
            port=str(self._param('port')),
            lifecycle_state=self.lifecycle_state,
            **self._status.values(
                time.monotonic(), link.snapshot() if link is not None else {},
                self._latency.summary(),
                self._playout_step.playout_us * 1e-3 if self._playout else math.nan),
        )


HELP_DESCRIPTION = (
    'Hardware bridge (managed node): the spine MCU on a serial port or pyserial URL, '
    'publishing joint_states and coil_currents and forwarding coil_current_command.'
)

HELP_EPILOG = """\
topics (relative names, run with --ros-args -r __ns:=/spine):
  sub  coil_current_command  sensor_msgs/JointState      name j1c1..j5c2, effort = current A,
                                                         clamped to current_limit_a; stamp =
                                                         the joint_states it answers (0 = none)
  pub  joint_states          sensor_msgs/JointState      position rad, velocity rad/s,
                                                         effort N*m (torque-map estimate)
  pub  coil_currents         std_msgs/Float64MultiArray  10 measured currents A
  pub  loop_latency          std_msgs/Float64            state -> application latency s (an
                                                         upper bound; p90 of the last second,
                                                         10 Hz)
  pub  /diagnostics          diagnostic_msgs/DiagnosticArray  link, errors, faults, latency
  pub  /clock                rosgraph_msgs/Clock         MCU time, only with clock_source:=mcu
  srv  ~/enable              std_srvs/SetBool            true: configure+activate, false:
                                                         deactivate
lifecycle: ros2 lifecycle set /spine/hw_bridge configure|activate|deactivate|cleanup|shutdown
  configure  open the port (fails if it cannot)   activate    CONFIG + ENABLE 1
  deactivate zero SETPOINT + ENABLE 0             cleanup     close the port
  shutdown / SIGINT / SIGTERM: zero SETPOINT + ENABLE 0, close
  autostart:=true (default) configures + activates at start, retrying with back-off.

""" + render_help(HW_BRIDGE, 'parameters (-p name:=value or --params-file config/spine.yaml; '
    'run-time changeable unless read only)') + """
examples:
  hw_bridge --ros-args -r __ns:=/spine -p port:=/dev/ttyACM0
  hw_bridge --ros-args -r __ns:=/spine -p port:=socket://localhost:5760
  ros2 service call /spine/hw_bridge/enable std_srvs/srv/SetBool "{data: false}"
"""


def main(args: list[str] | None = None) -> int:
    """Run the node; ``args`` is a full argv (program name first), default ``sys.argv``.

    Exit code 0 on SIGINT/SIGTERM (after zeroing the currents and disabling the MCU), 2 when
    a parameter is refused at start.
    """
    return run_node(HwBridgeNode, args, HELP_DESCRIPTION, HELP_EPILOG)


if __name__ == '__main__':
    raise SystemExit(main())
