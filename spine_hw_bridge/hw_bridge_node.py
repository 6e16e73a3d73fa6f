"""``hw_bridge``: the spine's F28379D MCU on a serial link, as a managed (lifecycle) ROS 2 node.

Speaks wire protocol v1 (``docs/wire_protocol.md``, codec :mod:`spine_hw_bridge.protocol`)
over pyserial: a device path (``/dev/ttyACM0``), a pty path, or a pyserial URL
(``socket://host:port``, ``loop://``). It replaces ``sim_plant`` in the node graph: same
topics, same units.

Topics (relative names; the nodes run in ``/spine`` by default):

* subscribes ``coil_current_command`` (sensor_msgs/JointState, read raw): ``name`` the coils
  ``j1c1, j1c2, …, j5c2`` (:data:`~spine_control.nodes.common.COIL_LABELS`, any order),
  ``effort`` their set-points, A; ``header.stamp`` the stamp of the ``joint_states`` the
  command answers, or zero for one that answers no state (the stale-input zeros of the
  controller and allocator, a hand-made ``ros2 topic pub``). Refused (logged, counted,
  naming the element, e.g. ``effort[4] (j3c1)``) when a coil is missing, unknown or
  repeated, or a set-point is NaN/inf or negative; nothing is sent then, so the MCU keeps
  the last good set-points (until its watchdog). Values above ``current_limit_a`` (≤ 3 A)
  are clamped to it (counted). Sent as one SETPOINT per message while the node is
  **active** (module 6 = 0 A); ignored (counted) otherwise.
* publishes ``joint_states`` (sensor_msgs/JointState, as serialized bytes), one per STATE
  from the MCU while the port is open (inactive and active): ``joint_1``..``joint_5``

  - position, rad: ``θ = asin(clip((counts − offset)/amplitude, −1, 1)) / gain`` per joint
    (:class:`~spine_hw_bridge.protocol.EncoderCalibration`, parameters ``encoder_offset``,
    ``encoder_amplitude``, ``encoder_gain``; encoder channel 6 is not a joint and is ignored);
  - velocity, rad/s: :class:`VelocityFilter`, a first-order low-pass filtered finite
    difference over the MCU timestamps, ``α = 1 − exp(−2π·f_c·Δt)`` with
    ``f_c = velocity_cutoff_hz`` (the same filter as ``sim_plant``'s encoder model);
  - effort, N·m: estimated net coil torque ``map.torque(1, θ, i₁) + map.torque(2, θ, i₂)``
    from the *measured* currents through the torque map (``torque_map_file``; empty when
    ``publish_effort`` is false);
  - ``header.stamp``: host (ROS) time at which the frame was read from the port, or with
    ``clock_source: mcu`` the MCU's own time (:class:`McuClock`).
* publishes ``/clock`` (rosgraph_msgs/Clock, serialized) only with ``clock_source: mcu``: the
  MCU time of every STATE, continuous over reconnects and MCU resets (starts at 0), so the
  control nodes can run on the MCU's time with ``use_sim_time`` — what ``spine_bringup
  --use-sim-time`` sets up, and ``spine_bringup --emulator --time-scale F`` for an emulated
  MCU in slow motion.
* publishes ``coil_currents`` (std_msgs/Float64MultiArray, serialized): the 10 measured
  currents of modules 1..5, A (module 6 dropped), labelled with the COIL_LAYOUT.
* publishes ``loop_latency`` (std_msgs/Float64, 10 Hz, QoS ``LATENCY_QOS``: keep-last 10,
  transient local), for the joint controller's delay compensation, s: with the playout the
  playout latency (what every on-time command gets, see "Playout"), else the 90th
  percentile of the state → application latencies (see "Latency") of the last second of
  stamps; nothing while no stamped command was applied in that second.
* publishes ``/diagnostics``: lifecycle state, link up/down (+ reason), STATE frames per
  second, CRC and framing errors, dropped/out-of-order/duplicate frames (sequence tracking),
  MCU fault flags by name, bus voltage, the loop latency (``latency_p50_ms``,
  ``latency_p99_ms``, ``latency_max_ms`` over the last :data:`LATENCY_WINDOW` samples,
  ``latency_samples``), the HEARTBEAT round trip (``heartbeat_rtt_p50_ms``/``_max_ms`` over
  the last :data:`HEARTBEAT_WINDOW` round trips), ACK errors (last one named), reconnects,
  command counts (received, refused with the last reason, clamped, unstamped, ignored while
  inactive, set-points sent / not sent). Published every 0.5 s **and at once** on every link
  change and every change of the MCU's fault word (e.g. WATCHDOG set or cleared).
* service ``~/enable`` (std_srvs/SetBool): ``true`` = configure (if needed) + activate,
  ``false`` = deactivate — the same transitions as ``ros2 lifecycle set``.

Playout (``command_playout``, default false: for links with 10 ms or more of latency, see
below). A stamped command is sent as SETPOINT_AT with a release time: the MCU time of the
STATE it answers (the bridge remembers the MCU time of the last :data:`STAMP_MEMORY` states
it published) + the playout, the 90th percentile of the recent arrival ages rounded up to
whole STATE periods (at most ``MAX_PLAYOUT_S``; 0 = act on arrival before any is known),
taken whole the first time, then approached one period at a time (up at 10 Hz, down at
most once a second; :class:`~spine_hw_bridge.timing.PlayoutStep`). The MCU holds it until then
(docs/wire_protocol.md §7.4), so every on-time command acts the same time after its state,
whatever the host's scheduling and the link did to it — the jitter buffer ``sim_plant``
has in paced mode, which the delay compensation needs beyond ~10 ms (docs/control.md). The
arrival ages come back exactly in each STATE's ``setpoint_slack_us`` (release − arrival).
Unstamped commands (the stale-input zeros, a hand-made command) and commands whose state is
no longer remembered go as plain SETPOINTs, acting at once (and discarding the queued ones).
Off by default: on this 2-core host at 1 kHz in real time the host's scheduling delays are
heavy-tailed, the p90 playout rose to 10-11 ms in one full test run and the π/3 wave went
into the stops, where acting on arrival (2-4 ms) tracks; through 20 ms ± 1 ms of link
latency the playout is what keeps the loop stable (docs/control.md).

Latency. Each set-point sent for a stamped command remembers the command's stamp under its
host sequence number (:class:`LoopLatency`); the first STATE whose ``last_setpoint_seq``
reports it applied gives one sample. For a SETPOINT_AT it is exact, in MCU time: from the
state it answers to its release time (or its arrival, when it came late). For a plain
SETPOINT it is the stamp of the ``joint_states`` published for that STATE − the command's
stamp, both on one clock (host read times with ``clock_source: host``, MCU sample times with
``mcu``): an **upper bound** on the true state → application latency, by at most one STATE
period (the MCU applies a SETPOINT on arrival, the next STATE reports it; with host stamps
also the jitter of the host's reads). Unstamped commands give no sample (with
``clock_source: mcu`` the first STATE is stamped 0, so the answer to it is one); a
set-point superseded before any STATE reported it gives none either.

Lifecycle (``ros2 lifecycle set /spine/hw_bridge <transition>``):

* **configure** opens the port (``serial.serial_for_url``), sends a lone ``0x00`` and starts
  the reader thread; it **fails** (back to unconfigured, reason logged with the port and what
  to check) when the port cannot be opened or a parameter file is bad.
* **activate** sends CONFIG (current limit, PI gains, watchdog, state rate) and ENABLE 1. It
  does not wait for the ACKs: the CONFIG ACK is checked when it arrives (RANGE → ERROR on
  /diagnostics). Activation succeeds also while the link is reconnecting: CONFIG + ENABLE
  are then sent on the reopen.
* **deactivate** sends a zero SETPOINT and ENABLE 0.
* **cleanup** stops the reader thread and closes the port.
* **shutdown** (and ``destroy_node``, i.e. SIGINT/SIGTERM via ``main``) sends a zero
  SETPOINT (if active) and ENABLE 0, then closes the port.
* ``autostart`` (default true) configures and activates at start. If the configure fails
  the node stays unconfigured and retries with exponential back-off (``reconnect_min_s`` ..
  ``reconnect_max_s``) until it succeeds, so ``ros2 run`` before the MCU is plugged in
  works; it never exits for a missing port. A manual transition ends the autostart.

Link supervision (in :class:`SerialLink`): the link is *down* when no valid STATE arrived for
``link_timeout_s`` (default 50 ms; reported within ``link_timeout_s + read_timeout_s`` ≈
60 ms) or a read/write raised (the port vanished). The port is then closed and reopened
with exponential back-off ``reconnect_min_s`` → ``reconnect_max_s`` (doubling per failed
attempt, reset by the first STATE). A reopened port counts as a failed attempt when its
first STATE takes longer than ``connect_timeout_s`` (default 0.5 s). On every reopen the
decoder and the sequence tracking are reset, a lone ``0x00`` is sent and, if the node is
active, CONFIG + ENABLE are re-sent (ENABLE 1 also resets the MCU's sequence tracking,
protocol §5). While the link is down
set-points are dropped (counted); the MCU watchdog zeroes the currents on its own.

Threading: one reader thread per open port does all reads, decoding, sequence tracking, timeout
detection and reopening; it is the only thread that opens or closes the port after configure.
It also converts each STATE and publishes ``joint_states``, ``coil_currents`` (and ``/clock``)
itself as serialized bytes (rclpy publishers are thread-safe), and takes the latency samples:
waking the executor once per frame would cost a full executor iteration per STATE. Link
events, ACKs, HEARTBEAT_ACKs and fault changes go to the executor through a bounded
thread-safe deque; the reader thread wakes it by resetting a cancelled one-shot steady-clock
timer (it fires :data:`WAKE_DELAY_S` later and cancels itself). No guard condition: rclpy
7.1's EventsExecutor refuses them, and this node spins on it. Measured on this 2-core host
(``mcu_emulator --pty`` at 1 kHz, every state answered): 0.16–0.19 ms of executor-thread CPU
per ``coil_current_command`` instead of 0.57–0.70 ms with the SingleThreadedExecutor and
typed messages, which could not keep up (420–550 of ~970 commands/s applied). Diagnostics,
services and lifecycle stay on the executor. Writes (set-points, heartbeats, CONFIG/ENABLE)
may come from the executor or the reader thread (re-enable on reopen) and are serialised by
the link's transmit lock together with the host sequence counter. Nothing in the executor
ever blocks on the port for longer than ``write_timeout_s``.
"""

from __future__ import annotations

import collections
import contextlib
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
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
from spine_control.core.allocation import both_coils_text
from spine_control.core.cdr import Float64MultiArrayCodec, JointStateCodec, encode_clock
from spine_control.core.filters import VelocityFilter
from spine_control.core.params import N_COILS, N_JOINTS
from spine_control.nodes.common import (
    CLOCK_QOS,
    COIL_LABELS,
    JOINT_NAMES,
    LATENCY_QOS,
    NEWEST_QOS,
    STREAM_QOS,
    Diagnostics,
    JointStateReader,
    MessageError,
    ParameterError,
    check_ranges,
    declare,
    load_torque_map,
    run_node,
    steady_clock,
)
from spine_hw_bridge.commands import (
    fault_names,
    parse_current_command,
    setpoint_from_command,
    wire_current_limit,
)
from spine_hw_bridge.protocol import (
    MCU_MAX_CURRENT_LIMIT_A,
    Ack,
    AckStatus,
    Config,
    Enable,
    EncoderCalibration,
    FaultFlags,
    Frame,
    Heartbeat,
    HeartbeatAck,
    Message,
    MessageType,
    SetpointAt,
    State,
)
from spine_hw_bridge.serial_link import LinkEvent, LinkSettings, SerialLink
from spine_hw_bridge.timing import (
    NS_PER_S,
    U32_MODULUS,
    LoopLatency,
    McuClock,
    PlayoutStep,
    host_time_us,
)

NODE_NAME = 'hw_bridge'
CLOCK_SOURCES = ('host', 'mcu')
"""Values of ``clock_source``: stamps from the host's ROS clock, or the MCU's STATE time."""
HEARTBEAT_WINDOW = 100
"""HEARTBEAT round trips kept for the p50/max round trip on /diagnostics (10 s at 10 Hz)."""
LATENCY_PERIOD_S = 0.1
"""Period of ``loop_latency``, s (10 Hz)."""
STAMP_MEMORY = 512
"""Published states whose MCU time the bridge remembers, to time the commands answering them."""
WAKE_DELAY_S = 0.0005
"""The executor's wake-up timer fires this long after the reader thread resets it, s."""
RX_QUEUE_LEN = 512
"""Frames/events buffered between the reader thread and the executor; older ones drop."""
DIAGNOSTICS_PERIOD_S = 0.5
AUTOSTART_TICK_S = 0.05
"""Period of the autostart retry check, s (the retry delay itself backs off)."""
_LOG_THROTTLE_S = 1.0

CALIBRATION_PARAMETERS = ('encoder_offset', 'encoder_amplitude', 'encoder_gain')
LIST_RANGES = {
    'encoder_offset': (1.0, 4094.0),
    'encoder_amplitude': (1.0, 2047.0),
    'encoder_gain': (0.01, 1000.0),
}
LIST_LENGTHS = {name: N_JOINTS for name in CALIBRATION_PARAMETERS}
CONFIG_PARAMETERS = ('current_limit_a', 'pi_kp_v_per_a', 'pi_ki_v_per_a_s', 'watchdog_s',
                     'state_rate_hz')
"""Parameters sent in CONFIG; a run-time change re-sends CONFIG while active."""
RUNTIME_PARAMETERS = frozenset(
    CONFIG_PARAMETERS + CALIBRATION_PARAMETERS + ('velocity_cutoff_hz', 'command_playout'))
"""Parameters applied at once; every other one takes effect at the next configure."""


# ------------------------------------------------------------------------------ the node


@dataclass
class McuStatus:
    """Latest MCU state seen by the executor (for /diagnostics)."""

    faults: int = 0
    bus_voltage_v: float = math.nan
    mcu_time_us: int = 0
    last_setpoint_seq: int = 0
    joint6_counts: int = 0


class HwBridgeNode(LifecycleNode):
    """Managed node bridging the ROS graph to the MCU over a serial link.

    Keyword arguments go to :class:`rclpy.lifecycle.LifecycleNode` (``parameter_overrides``,
    ``namespace``, ``context``, …).

    Raises:
        ParameterError: a parameter is out of range at start; the message names it.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._declare_parameters()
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
        self._state_lock = threading.Lock()  # active flag + the frames that go with it
        self._active = False
        self._link: SerialLink | None = None
        self._rx: collections.deque[tuple[str, Any, float]] = collections.deque(
            maxlen=RX_QUEUE_LEN)
        self._rx_overflows = 0
        # The reader thread's wake-up of the executor: a one-shot timer, cancelled until the
        # reader resets it (module docstring, "Threading").
        self._wake = self.create_timer(WAKE_DELAY_S, self._on_wake, clock=steady_clock())
        self._wake.cancel()

        self._calibrations = self._read_calibrations()
        self._velocity = VelocityFilter(self._param('velocity_cutoff_hz'))
        self._torque_map: TorqueMap | None = None
        self._coil_torques: tuple[Callable[[float, float], float],
                                  Callable[[float, float], float]] | None = None
        self._limit_a = wire_current_limit(self._param('current_limit_a'))
        self._mcu = McuStatus()
        self._link_state = 'closed'
        self._link_reason = 'unconfigured'
        self._port_error = ''
        self._rtts_ms: collections.deque[float] = collections.deque(maxlen=HEARTBEAT_WINDOW)
        self._latency = LoopLatency()
        self._state_times: collections.deque[tuple[int, int]] = collections.deque(
            maxlen=STAMP_MEMORY)  # (joint_states stamp ns, MCU time µs) of the published states
        self._playout_step = PlayoutStep()
        self._playout = bool(self._param('command_playout'))
        self._config_seq: int | None = None
        self._config_status = 'not sent'
        self._counts = collections.Counter[str]()
        self._last_ack_error = 'none'
        self._last_refusal = ''
        self._fps = 0.0
        self._fps_mark = (time.monotonic(), 0)

        # Control-rate messages as serialized bytes, the command subscription raw
        # (nodes.common, "raw messages"). The joint_states layout (with or without effort) is
        # fixed at configure, with the torque map.
        self._state_codec = JointStateCodec(JOINT_NAMES, velocity=True, effort=True)
        self._currents_codec = Float64MultiArrayCodec.labelled(COIL_LABELS)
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

        self._autostart_delay_s = float(self._param('reconnect_min_s'))
        self._autostart_next = time.monotonic()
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

    def _declare_parameters(self) -> None:
        declare(self, 'port', '/dev/ttyACM0', 'serial device path, pty path or pyserial URL '
                '(socket://host:port, loop://); read at configure')
        declare(self, 'baud_rate', 921_600, 'UART rate, baud (8N1); read at configure',
                value_range=(1200, 12_500_000))
        declare(self, 'read_timeout_s', 0.01, 'longest blocking read of the reader thread, s; '
                'read at configure', value_range=(0.001, 0.1))
        declare(self, 'write_timeout_s', 0.01, 'longest blocking write, s; read at configure',
                value_range=(0.0005, 1.0))
        declare(self, 'link_timeout_s', 0.05, 'no valid STATE for this long = link down, s '
                '(>= 2/state_rate_hz); read at configure', value_range=(0.005, 5.0))
        declare(self, 'connect_timeout_s', 0.5, 'after an open, wait this long for the first '
                'STATE before closing and backing off, s; read at configure',
                value_range=(0.005, 10.0))
        declare(self, 'reconnect_min_s', 0.05, 'first reopen/retry delay after a loss, s; '
                'read at configure', value_range=(0.01, 10.0))
        declare(self, 'reconnect_max_s', 2.0, 'longest reopen/retry delay (doubling back-off), '
                's; read at configure', value_range=(0.01, 60.0))
        declare(self, 'current_limit_a', MCU_MAX_CURRENT_LIMIT_A, 'set-point clamp and MCU '
                'CONFIG current limit, A (<= 3)', value_range=(0.0, MCU_MAX_CURRENT_LIMIT_A))
        declare(self, 'watchdog_s', 0.05, 'MCU set-point watchdog period (CONFIG), s',
                value_range=(0.001, 1.0))
        declare(self, 'pi_kp_v_per_a', 45.0, 'MCU current-loop proportional gain (CONFIG), V/A',
                value_range=(0.0, 65.535))
        declare(self, 'pi_ki_v_per_a_s', 6000.0, 'MCU current-loop integral gain (CONFIG), '
                'V/(A·s)', value_range=(0.0, 4_294_967.0))
        declare(self, 'state_rate_hz', 1000, 'MCU STATE streaming rate (CONFIG), Hz',
                value_range=(1, 2000))
        declare(self, 'heartbeat_rate_hz', 10.0, 'HEARTBEAT rate for the round-trip latency, '
                'Hz (0 = off); read at configure', value_range=(0.0, 1000.0))
        declare(self, 'encoder_offset', [2048.0] * N_JOINTS, 'joint 1..5 encoder counts at '
                'θ = 0, ADC counts', value_range=LIST_RANGES['encoder_offset'])
        declare(self, 'encoder_amplitude', [1800.0] * N_JOINTS, 'joint 1..5 encoder peak '
                'deviation from offset, ADC counts', value_range=LIST_RANGES['encoder_amplitude'])
        declare(self, 'encoder_gain', [10.0] * N_JOINTS, 'joint 1..5 electrical rad per joint '
                'rad (counts = offset + amplitude·sin(gain·θ))',
                value_range=LIST_RANGES['encoder_gain'])
        declare(self, 'velocity_cutoff_hz', 100.0, 'cutoff of the low-pass filtered finite-'
                'difference velocity, Hz', value_range=(0.1, 10_000.0))
        declare(self, 'publish_effort', True, 'joint_states effort = net coil torque estimated '
                'from the measured currents through the torque map, N·m (false: empty)')
        declare(self, 'command_playout', False, 'send stamped commands as SETPOINT_AT, to act '
                'at the MCU time of the state they answer + the 90th percentile of their '
                'arrival ages (a jitter buffer on the MCU; for links with >= 10 ms of latency); '
                'false: SETPOINT, acting on arrival')
        declare(self, 'torque_map_file', '', "coil-1 torque map CSV ('' = shipped); read at "
                'configure')
        declare(self, 'torque_map_coil2_file', '', "coil-2 torque map CSV ('' = mirror of coil "
                '1); read at configure')
        declare(self, 'autostart', True, 'configure + activate at start, retrying a failed '
                'configure with back-off', read_only=True)
        declare(self, 'clock_source', 'host', "joint_states stamps: 'host' (ROS time at "
                "read) or 'mcu' (the MCU's STATE time, also published on /clock)",
                read_only=True)

    def _validate_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        """Check ``parameters`` together with the current values of the others."""
        result = check_ranges(parameters, LIST_RANGES, LIST_LENGTHS)
        if not result.successful:
            return result
        new = {parameter.name: parameter.value for parameter in parameters}

        def value(name: str) -> Any:
            return new[name] if name in new else self._param(name)

        try:
            self._read_calibrations(value)
            errors = self._config(value).mcu_range_errors()
        except ValueError as error:
            return SetParametersResult(successful=False, reason=str(error))
        if errors:
            return SetParametersResult(successful=False, reason='; '.join(errors))
        if value('reconnect_min_s') > value('reconnect_max_s'):
            return SetParametersResult(
                successful=False, reason=f"reconnect_min_s: {value('reconnect_min_s')} s above "
                f"reconnect_max_s {value('reconnect_max_s')} s")
        min_timeout = 2.0 / value('state_rate_hz')
        if value('link_timeout_s') < min_timeout:
            return SetParametersResult(
                successful=False, reason=f"link_timeout_s: {value('link_timeout_s')} s is shorter "
                f"than two STATE periods at state_rate_hz {value('state_rate_hz')} "
                f'({min_timeout:g} s)')
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters: list[Parameter]) -> None:
        names = {parameter.name for parameter in parameters}
        self._calibrations = self._read_calibrations()
        self._velocity.cutoff_hz = float(self._param('velocity_cutoff_hz'))
        self._limit_a = wire_current_limit(self._param('current_limit_a'))
        self._playout = bool(self._param('command_playout'))
        if names & set(CONFIG_PARAMETERS):
            with self._state_lock:
                if self._active:
                    self._send_config()
        later = sorted(names - RUNTIME_PARAMETERS)
        changed = ', '.join(f'{parameter.name}={parameter.value}' for parameter in parameters)
        note = f' ({", ".join(later)}: at the next configure)' if later else ''
        self.get_logger().info(f'parameters changed: {changed}{note}')

    def _read_calibrations(
        self, value: Callable[[str], Any] | None = None
    ) -> list[EncoderCalibration]:
        """Per-joint calibrations; ``ValueError`` naming the joint when one is invalid."""
        value = value or self._param
        offset, amplitude, gain = (list(value(name)) for name in CALIBRATION_PARAMETERS)
        calibrations = []
        for joint in range(N_JOINTS):
            try:
                calibrations.append(
                    EncoderCalibration(offset[joint], amplitude[joint], gain[joint]))
            except ValueError as error:
                raise ValueError(f'encoder calibration of joint {joint + 1} (encoder_offset/'
                                 f'encoder_amplitude/encoder_gain[{joint}]): {error}') from None
        return calibrations

    def _config(self, value: Callable[[str], Any] | None = None) -> Config:
        value = value or self._param
        return Config(
            current_limit_a=wire_current_limit(float(value('current_limit_a'))),
            pi_kp_v_per_a=float(value('pi_kp_v_per_a')),
            pi_ki_v_per_a_s=float(value('pi_ki_v_per_a_s')),
            watchdog_s=float(value('watchdog_s')),
            state_rate_hz=int(value('state_rate_hz')),
        )

    def _link_settings(self) -> LinkSettings:
        return LinkSettings(
            port=str(self._param('port')),
            baud_rate=int(self._param('baud_rate')),
            read_timeout_s=float(self._param('read_timeout_s')),
            write_timeout_s=float(self._param('write_timeout_s')),
            link_timeout_s=float(self._param('link_timeout_s')),
            connect_timeout_s=float(self._param('connect_timeout_s')),
            reconnect_min_s=float(self._param('reconnect_min_s')),
            reconnect_max_s=float(self._param('reconnect_max_s')),
        )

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
    def link(self) -> SerialLink | None:
        """The serial link while configured."""
        return self._link

    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self._torque_map = self._load_torque_map() if self._param('publish_effort') else None
            self._coil_torques = (None if self._torque_map is None
                                  else scalar_coil_torques(self._torque_map))
            self._state_codec = JointStateCodec(JOINT_NAMES, velocity=True,
                                                effort=self._coil_torques is not None)
        except Exception as error:  # any file problem fails the transition
            self._port_error = f'torque map: {error}'
            self.get_logger().error(f'configure failed: {self._port_error}')
            return TransitionCallbackReturn.FAILURE
        settings = self._link_settings()
        link = SerialLink(settings, self._on_link_frame, self._on_link_event,
                          self._on_link_reopen)
        try:
            link.open()
        except (OSError, ValueError) as error:
            self._port_error = f'cannot open serial port {settings.port!r}: {error}'
            self._link_reason = self._port_error
            self.get_logger().error(
                f'configure failed: {self._port_error}. Check that the MCU is plugged in and '
                'powered, the path (ls -l /dev/serial/by-id/), that no other program holds the '
                "port and that you may open it (group 'dialout'), or set the 'port' parameter "
                '(a device path or a pyserial URL such as socket://host:port).')
            return TransitionCallbackReturn.FAILURE
        self._port_error = ''
        self._link = link
        self._velocity.reset()
        self._set_link_state('connecting', f'opened {settings.port}, waiting for STATE')
        link.start()
        rate = float(self._param('heartbeat_rate_hz'))
        if rate > 0.0:
            self._heartbeat_timer = self.create_timer(1.0 / rate, self._on_heartbeat,
                                                      clock=steady_clock())
        self.get_logger().info(f'configured: {settings.port} open at {settings.baud_rate} baud')
        return TransitionCallbackReturn.SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self._state_lock:
            self._active = True
            self._latency.clear()  # set-points of an earlier activation: no samples
            self._enable_mcu()
        self.get_logger().info('activated: CONFIG + ENABLE sent, set-points forwarded')
        return super().on_activate(state)

    def on_deactivate(self, state: LifecycleState) -> TransitionCallbackReturn:
        with self._state_lock:
            self._active = False
            self._disable_mcu(zero_setpoint=True)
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
        with self._state_lock:
            was_active, self._active = self._active, False
            if self._link is not None:
                self._disable_mcu(zero_setpoint=was_active)
        self._close_link()

    def _close_link(self) -> None:
        link, self._link = self._link, None
        if link is not None:
            link.stop()
        self._rx.clear()  # the reader thread has stopped: drop what it left behind
        if self._heartbeat_timer is not None:
            self.destroy_timer(self._heartbeat_timer)
            self._heartbeat_timer = None
        self._set_link_state('closed', 'port closed')

    def _enable_mcu(self) -> None:
        """CONFIG + ENABLE 1 (call with ``_state_lock`` held)."""
        self._send_config()
        self._send(Enable(True))

    def _disable_mcu(self, zero_setpoint: bool) -> None:
        """Zero SETPOINT (optional) + ENABLE 0 (call with ``_state_lock`` held)."""
        if zero_setpoint:
            self._send(setpoint_from_command([0.0] * N_COILS))
        self._send(Enable(False))

    def _send_config(self) -> None:
        self._config_seq = self._send(self._config())
        self._config_status = 'pending' if self._config_seq is not None else 'not sent'

    def _send(self, message: Message,
              on_seq: Callable[[int], None] | None = None) -> int | None:
        """:meth:`SerialLink.send` on the current link; None without one."""
        link = self._link
        return None if link is None else link.send(message, on_seq)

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
        if time.monotonic() < self._autostart_next:
            return
        self._counts['autostart_attempts'] += 1
        if self._trigger(self.trigger_configure):
            self._stop_autostart()
            self._trigger(self.trigger_activate)
            return
        if not self.context.ok():
            return
        delay = self._autostart_delay_s
        self._autostart_next = time.monotonic() + delay
        self._autostart_delay_s = min(delay * 2.0, float(self._param('reconnect_max_s')))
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
        if self._port_error and not response.success:
            response.message += f': {self._port_error}'
        return response

    # ------------------------------------------------------------------ reader-thread hooks

    def _post(self, item: tuple[str, Any, float]) -> None:
        """Hand ``item`` (kind, payload, steady time of the read) to the executor and wake
        it (any thread)."""
        if len(self._rx) == RX_QUEUE_LEN:
            self._rx_overflows += 1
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
        stamp_ns = self._stamp_ns(state)
        counts = state.encoder_counts
        calibrations = self._calibrations
        position = [calibrations[j].to_angle(counts[j]) for j in range(N_JOINTS)]
        velocity = self._velocity.update(state.mcu_time_us, position)
        currents = state.coil_currents_a[:N_COILS]
        effort: list[float] = []
        if self._coil_torques is not None:
            tau1, tau2 = self._coil_torques
            effort = [tau1(theta, max(currents[2 * j], 0.0))
                      + tau2(theta, max(currents[2 * j + 1], 0.0))
                      for j, theta in enumerate(position)]
        sec, nanosec = divmod(stamp_ns, NS_PER_S)
        self._state_pub.publish(self._state_codec.encode(sec, nanosec, position, velocity,
                                                         effort))
        self._currents_pub.publish(self._currents_codec.encode(currents))
        self._state_times.append((stamp_ns, state.mcu_time_us))
        self._latency.applied(state.last_setpoint_seq, stamp_ns, state.setpoint_slack_us)
        previous = self._mcu.faults
        self._mcu = McuStatus(int(state.faults), state.bus_voltage_v, state.mcu_time_us,
                              state.last_setpoint_seq, counts[N_JOINTS])
        if state.faults != previous:
            new_faults = set(fault_names(state.faults)) - set(fault_names(previous))
            if new_faults:
                self.get_logger().warning(f'MCU faults: {", ".join(sorted(new_faults))}',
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

    def _on_link_reopen(self) -> None:
        with self._state_lock:
            if self._active:
                self._enable_mcu()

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
                rtt_us = (round(t_mono * 1e6) - payload.host_time_us) % U32_MODULUS
                self._rtts_ms.append(rtt_us * 1e-3)

    def _handle_ack(self, ack: Ack) -> None:
        is_config = ack.acked_type == MessageType.CONFIG and ack.seq == self._config_seq
        status = ack.status.name if isinstance(ack.status, AckStatus) else str(ack.status)
        if is_config:
            self._config_status = 'acked' if ack.status == AckStatus.OK else f'refused: {status}'
        if ack.status == AckStatus.OK:
            return
        self._counts['ack_errors'] += 1
        try:
            what = MessageType(ack.acked_type).name
        except ValueError:
            what = f'type 0x{ack.acked_type:02X}'
        self._last_ack_error = f'{what} seq {ack.seq}: {status}'
        self.get_logger().warning(f'MCU refused {self._last_ack_error}',
                                  throttle_duration_sec=_LOG_THROTTLE_S)

    def _handle_event(self, event: LinkEvent) -> None:
        log = self.get_logger()
        if event.kind == 'up':
            self._set_link_state('up', 'receiving STATE')
            log.info('link up')
        elif event.kind == 'down':
            self._set_link_state('down', event.reason)
            text = f'link down: {event.reason}; reopening in {event.delay_s:g} s'
            if event.was_up:
                log.error(text)
            else:
                log.warning(text, throttle_duration_sec=_LOG_THROTTLE_S)
        elif event.kind == 'reopened':
            self._set_link_state('connecting', 'port reopened, waiting for STATE')
            log.info('port reopened' + (', CONFIG + ENABLE re-sent' if self._active else ''))
        elif event.kind == 'retry':
            self._link_reason = f'cannot reopen: {event.reason}'
            log.warning(f'cannot reopen the port ({event.reason}); retrying in '
                        f'{event.delay_s:g} s', throttle_duration_sec=_LOG_THROTTLE_S)
            return
        self._diagnostics.publish()

    def _set_link_state(self, state: str, reason: str) -> None:
        self._link_state = state
        self._link_reason = reason

    def _on_command(self, data: bytes) -> None:
        """A serialized ``coil_current_command``: validated, clamped and, while active, sent
        as one SETPOINT; a stamped one is remembered for its latency sample."""
        self._counts['commands_received'] += 1
        try:
            command = self._command_reader.read(data)
            currents, clamped = parse_current_command(command.effort, self._limit_a)
            reason = both_coils_text(currents)
            if reason is not None:
                self._counts['both_coils_commands'] += 1
                raise MessageError(reason)
        except MessageError as error:
            self._counts['commands_refused'] += 1
            self._last_refusal = str(error)
            self.get_logger().warning(
                f'coil_current_command refused ({self._counts["commands_refused"]} so far): '
                f'{error}', throttle_duration_sec=_LOG_THROTTLE_S)
            return
        self._counts['currents_clamped'] += clamped
        if not self._active:
            self._counts['commands_ignored_inactive'] += 1
            return
        stamp_ns = command.stamp_ns
        if not stamp_ns:
            self._counts['unstamped_commands'] += 1
            sent = self._send(setpoint_from_command(currents))  # acts now (a stop, zeros)
        else:
            state_us = self._state_mcu_time(stamp_ns) if self._playout else None
            if state_us is None:
                sent = self._send(setpoint_from_command(currents),
                                  lambda seq: self._latency.sent(seq, stamp_ns))
            else:
                release_us = (state_us + self._playout_step.playout_us) & 0xFFFFFFFF
                sent = self._send(
                    SetpointAt(release_us, (*currents, 0.0, 0.0)),
                    lambda seq: self._latency.sent(seq, stamp_ns, release_us, state_us))
                self._counts['timed_setpoints_sent'] += sent is not None
        self._counts['setpoints_not_sent' if sent is None else 'setpoints_sent'] += 1

    def _state_mcu_time(self, stamp_ns: int) -> int | None:
        """MCU time (µs) of the published state stamped ``stamp_ns``, or None if it is not
        among the last :data:`STAMP_MEMORY` (the reader thread appends meanwhile)."""
        times = self._state_times
        try:
            for back in range(1, len(times) + 1):
                stamp, mcu_us = times[-back]
                if stamp == stamp_ns:
                    return mcu_us
                if stamp < stamp_ns:
                    return None
        except IndexError:  # cleared by a new link meanwhile
            pass
        return None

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
        link = self._link
        if link is not None and link.is_open:
            link.send(Heartbeat(host_time_us()))
            self._counts['heartbeats_sent'] += 1

    # ------------------------------------------------------------------ diagnostics

    def _refresh_diagnostics(self) -> None:
        link = self._link
        stats = link.snapshot() if link is not None else {}
        now = time.monotonic()
        mark_t, mark_n = self._fps_mark
        states = stats.get('states', mark_n)
        if now > mark_t and states >= mark_n:
            self._fps = (states - mark_n) / (now - mark_t)
        self._fps_mark = (now, states)
        level, message = self._status()
        rtts = sorted(self._rtts_ms)
        self._diagnostics.update(
            level, message,
            port=str(self._param('port')),
            lifecycle_state=self.lifecycle_state,
            link=self._link_state,
            link_reason=self._link_reason,
            state_fps=self._fps if self._link_state == 'up' else 0.0,
            states_received=stats.get('states', 0),
            crc_errors=stats.get('crc_errors', 0),
            framing_errors=stats.get('framing_errors', 0),
            bytes_discarded=stats.get('bytes_discarded', 0),
            dropped_frames=stats.get('dropped', 0),
            out_of_order_frames=stats.get('out_of_order', 0),
            duplicate_frames=stats.get('duplicates', 0),
            mcu_restarts=stats.get('restarts', 0),
            link_losses=stats.get('losses', 0),
            reconnects=stats.get('reconnects', 0),
            reopen_failures=stats.get('open_failures', 0),
            frames_sent=stats.get('frames_sent', 0),
            tx_errors=stats.get('tx_errors', 0) + stats.get('tx_timeouts', 0),
            rx_queue_overflows=self._rx_overflows,
            mcu_faults=', '.join(fault_names(self._mcu.faults)) or 'none',
            mcu_enabled=bool(self._mcu.faults & FaultFlags.ENABLED),
            bus_voltage_v=self._mcu.bus_voltage_v,
            mcu_time_us=self._mcu.mcu_time_us,
            last_setpoint_seq_applied=self._mcu.last_setpoint_seq,
            **self._latency.summary(),
            heartbeat_rtt_p50_ms=float(np.median(rtts)) if rtts else math.nan,
            heartbeat_rtt_max_ms=rtts[-1] if rtts else math.nan,
            heartbeat_rtt_samples=len(rtts),
            config=self._config_status,
            ack_errors=self._counts['ack_errors'],
            last_ack_error=self._last_ack_error,
            commands_received=self._counts['commands_received'],
            commands_refused=self._counts['commands_refused'],
            both_coils_commands=self._counts['both_coils_commands'],
            unstamped_commands=self._counts['unstamped_commands'],
            last_refusal=self._last_refusal or 'none',
            currents_clamped=self._counts['currents_clamped'],
            commands_ignored_inactive=self._counts['commands_ignored_inactive'],
            setpoints_sent=self._counts['setpoints_sent'],
            timed_setpoints_sent=self._counts['timed_setpoints_sent'],
            playout_ms=self._playout_step.playout_us * 1e-3 if self._playout else math.nan,
            setpoints_not_sent=self._counts['setpoints_not_sent'],
            autostart_attempts=self._counts['autostart_attempts'],
            port_error=self._port_error or 'none',
        )

    def _status(self) -> tuple[int, str]:
        state = self.lifecycle_state
        if self._link is None:
            if self._port_error:
                return Diagnostics.ERROR, f'{state}: {self._port_error}'
            return Diagnostics.WARN, f'{state}: port closed'
        if self._link_state == 'down':
            return Diagnostics.ERROR, f'link down: {self._link_reason}'
        if self._link_state != 'up':
            return Diagnostics.WARN, f'{state}: link {self._link_state} ({self._link_reason})'
        faults = fault_names(self._mcu.faults)
        if faults:
            return Diagnostics.ERROR, f'{state}, link up; MCU faults: {", ".join(faults)}'
        if self._config_status.startswith('refused'):
            return Diagnostics.ERROR, f'{state}, link up; CONFIG {self._config_status}'
        if state == 'active' and not self._mcu.faults & FaultFlags.ENABLED:
            return Diagnostics.WARN, 'active, link up; MCU power stage not enabled (yet)'
        return Diagnostics.OK, f'{state}, link up'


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

parameters (-p name:=value or --params-file config/spine.yaml):
  port                '/dev/ttyACM0'  device path, pty path or URL (socket://h:p, loop://)
  baud_rate           921600          UART rate, baud
  read_timeout_s      0.01            reader-thread read timeout, s
  write_timeout_s     0.01            write timeout, s
  link_timeout_s      0.05            no STATE for this long = link down, s
  connect_timeout_s   0.5             first STATE after an open may take this long, s
  reconnect_min_s     0.05            first reopen delay, s (doubles per failure)
  reconnect_max_s     2.0             longest reopen delay, s
  current_limit_a     3.0             clamp + MCU current limit, A (<= 3)
  watchdog_s          0.05            MCU set-point watchdog, s
  pi_kp_v_per_a       45.0            MCU current-loop Kp, V/A
  pi_ki_v_per_a_s     6000.0          MCU current-loop Ki, V/(A s)
  state_rate_hz       1000            MCU STATE rate, Hz
  heartbeat_rate_hz   10.0            latency HEARTBEAT rate, Hz (0 = off)
  encoder_offset      [2048.0]*5      counts = offset + amplitude*sin(gain*theta)
  encoder_amplitude   [1800.0]*5
  encoder_gain        [10.0]*5
  velocity_cutoff_hz  100.0           velocity low-pass cutoff, Hz
  publish_effort      true            effort from measured currents via the torque map
  command_playout     false           stamped commands as SETPOINT_AT (MCU jitter buffer)
  torque_map_file     ''              coil-1 torque map CSV ('' = shipped)
  torque_map_coil2_file ''            coil-2 torque map CSV ('' = mirror)
  autostart           true            configure + activate at start
  clock_source        'host'          stamps: 'host' ROS time, or 'mcu' time (+ /clock)

examples:
  hw_bridge --ros-args -r __ns:=/spine -p port:=/dev/ttyACM0
  hw_bridge --ros-args -r __ns:=/spine -p port:=socket://localhost:5760
  ros2 service call /spine/hw_bridge/enable std_srvs/srv/SetBool "{data: false}"
"""


def main(args: list[str] | None = None) -> None:
    """Run the node; ``args`` is a full argv (program name first), default ``sys.argv``.

    Exit code 0 on SIGINT/SIGTERM (after zeroing the currents and disabling the MCU), 2 when
    a parameter is refused at start.

    rclpy's ``spin`` can race its own signal-handler shutdown (``RCLError: ... context is
    not valid``) after ``run_node`` has already destroyed the node (zeroed, disabled,
    closed): that is a clean exit too.
    """
    try:
        code = run_node(HwBridgeNode, args, HELP_DESCRIPTION, HELP_EPILOG)
    except _rclpy.RCLError as error:
        if 'context' not in str(error):
            raise
        code = 0
    sys.exit(code)


if __name__ == '__main__':
    main()
