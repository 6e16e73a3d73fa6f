"""The main job (executable ``spine_demo``): the paper's experiment on the simulated spine.

Brings the simulated graph up (:class:`~spine_control.launch.bringup.SpineGraph`; lockstep by
default, so the run is deterministic in simulated time and as fast as the graph runs), then
an in-process observer node performs Ku & Banerjee's Sec. IV experiment by publishing
``motion_command``: the 3 deg / 1 Hz in-phase swing, rest, then the π/3 phase-shifted
motion. It records ``joint_states``, ``joint_reference``, ``joint_torque_command``,
``coil_current_command`` (both JointStates stamped with the state they answer),
``coil_currents``, ``loop_latency`` and ``/diagnostics``, prints progress, and at the end a
summary per motion: per-joint RMS and peak tracking error after the start ramp (deg and % of
the amplitude; a motion that is all ramp, ``--cycles 2`` at the default one-period ramps, is
measured as a whole), peak coil currents, the plant's measured loop latency and which limits
were hit (3 A, 1.5 N·m, ±4.5 deg hard stop, stale input). The raw series go to
``output/demo_run.npz``.

Time. Every series is on the plant's clock: lockstep sim time starts at 0; in paced mode the
plant stamps wall time and the generator stamps its references with the wall clock too, so
the analysis compares them directly (and refuses, with the offset, references stamped seconds
away from the states received with them: two clocks).

The run is also recorded as a real rosbag2 bag (``--bag DIR``, default ``output/demo_bag``;
``--no-bag`` skips it): ``bag_recorder`` runs as one more child of the graph (same ROS
domain), records every ``/spine/*`` topic (``motion_command`` included) and
``/diagnostics``, stamped with ``/clock`` time when the graph runs on sim time. It starts once
the graph is up and before the first motion (the demo waits until the recorder receives the
graph's streams and listens to ``motion_command``), and is stopped with SIGINT after the last
rest, before the rest of the graph, so ``metadata.yaml`` is written. The demo then checks the
bag (metadata, ``motion_command`` count, no joint state missing against the observer over
the span both saw) and prints, per motion, the ``spine_analyze report BAG --window`` that
reproduces its tracking numbers from the bag. An existing DIR is refused, as
``ros2 bag record -o`` does, unless it is the default directory (the demo's own output,
replaced on every run like ``demo_run.npz``) or ``--replace-bag`` is given; a directory that
is not a bag is never deleted.

Exit status: 0 when the graph ran the experiment (1 with ``--strict`` if a target was
missed), 2 when the graph failed (a node died, did not come up, or stopped publishing), the
bag directory was refused, or the bag could not be recorded.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import signal
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spine_control.core import metrics
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import N_JOINTS
from spine_control.launch.bringup import (
    DEFAULT_DISCOVERY_RANGE,
    DISCOVERY_RANGE_VARIABLE,
    GraphConfig,
    GraphProbe,
    ParameterValue,
    SpineGraph,
    add_viewer_arguments,
    viewer_config,
)
from spine_control.launch.process_group import ChildExited

TARGET_RMS_PERCENT = 5.0
"""Issue target: per-joint RMS tracking error after the start ramp, % of the amplitude."""

STALE_WORDS = ('stale', 'timeout', 'timed out')
"""A diagnostics message at ERROR level containing one of these counts as a stale input."""

DEFAULT_BAG = Path('output/demo_bag')
"""Bag directory of the run when ``--bag`` is not given (replaced on every run)."""

BAG_RECORDER = 'bag_recorder'
"""Name of the recorder child in the graph's process group and of its ROS node (``/``)."""

BAG_RECORDER_MODULE = 'spine_control.nodes.bag_recorder'

RECORDED_STREAMS = (
    'joint_states', 'joint_reference', 'joint_torque_command', 'coil_current_command',
    'coil_currents',
)
"""Topics (under the namespace) that must reach the recorder before the first motion."""

LATENCY_TOPIC = 'loop_latency'
"""Recorded too, but not waited for: the plant publishes it once commands are applied."""

MOTION_TOPIC = 'motion_command'

RECORDER_READY_TIMEOUT_S = 30.0
"""Wall time the recorder gets to discover and subscribe (it polls the graph every 1 s)."""

RECORDER_STOP_TIMEOUT_S = 30.0
"""Wall time the recorder gets after SIGINT to drain its queue and write metadata.yaml."""


@dataclass(frozen=True)
class Motion:
    """One wave of the experiment (a ``motion_command``).

    Attributes:
        name: label in the report.
        amplitude_rad: rad.
        frequency_hz: Hz.
        phase_shift_rad: rad (0 in-phase swing, π/3 the paper's phase shift).
        cycles: periods (> 0).
        ramp_cycles: envelope ramp of the trajectory generator, periods (its
            ``ramp_cycles`` parameter, 1 by default).
    """

    name: str
    amplitude_rad: float
    frequency_hz: float
    phase_shift_rad: float
    cycles: float
    ramp_cycles: float = 1.0

    @property
    def command(self) -> list[float]:
        """The ``motion_command`` payload."""
        return [self.amplitude_rad, self.frequency_hz, self.phase_shift_rad, self.cycles]

    @property
    def duration_s(self) -> float:
        """Length of the motion, ramps included, s."""
        return self.cycles / self.frequency_hz


def paper_motions(
    amplitude_deg: float = 3.0,
    frequency_hz: float = 1.0,
    cycles: float = 5.0,
    ramp_cycles: float = 1.0,
) -> list[Motion]:
    """The experiment of the paper (Sec. IV, Fig. 15): in-phase swing, then π/3."""
    amplitude = math.radians(amplitude_deg)
    return [
        Motion('in-phase swing', amplitude, frequency_hz, 0.0, cycles, ramp_cycles),
        Motion('pi/3 phase-shifted', amplitude, frequency_hz, math.pi / 3.0, cycles, ramp_cycles),
    ]


# ---------------------------------------------------------------------- observer


def _stamp_s(stamp: Any) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


_NANS = (math.nan,) * N_JOINTS
"""A joint vector the message did not carry (velocity, effort, the look-up angle)."""

_ZEROS = (0.0,) * N_JOINTS


class GraphRecorder:
    """An observer rclpy node (own context) that records the graph's topics.

    Times are header stamps (s) on the plant's clock. The commands carry the stamp of the
    ``joint_states`` they answer; those stamped zero (the stale-input zeros, which answer no
    state) and the samples without a header (``coil_currents``, ``loop_latency``,
    ``/diagnostics`` entries) are tagged with the stamp of the latest ``joint_states``
    received before them — the state they follow or accompany. Every state and command is
    also tagged with its arrival time on the steady clock (``time.monotonic``).

    The control-rate topics are subscribed raw and read with the graph's own codecs
    (:class:`~spine_control.nodes.common.JointStateReader`, ``ArrayReader``), which saves
    rclpy's conversion of each message (10-20 µs) beside a 1 kHz graph on a 2-core machine.
    It spins rclpy's EventsExecutor (in 0.1 s slices, as the nodes do), which also serves
    the service clients and subscriptions tests create on this node from other threads
    (checked). Measured with 2,000 messages/s of the graph's five control topics: 119 µs of
    CPU per message; 311 µs with the SingleThreadedExecutor, whose own cost per message is
    most of that, which beside a 1 kHz graph took most of a core from it. A message
    those readers refuse (malformed, a missing name, a non-finite value) is not recorded and
    counted in :attr:`refused` per topic.

    Args:
        namespace: the graph's namespace.
        domain_id: ROS domain (``ROS_DOMAIN_ID`` of this process when ``None``).
        depth: subscription queue depth (a deep queue so a busy observer loses nothing).
        node_name: name of the observer node.
        topics: the topics to subscribe (default: all of them; names as in the table of
            subscriptions, e.g. ``'joint_states'``, ``'/diagnostics'``).
    """

    def __init__(
        self,
        namespace: str = '/spine',
        domain_id: int | None = None,
        depth: int = 1000,
        node_name: str = 'spine_demo_observer',
        topics: Sequence[str] | None = None,
    ) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64, Float64MultiArray

        from spine_control.nodes.common import (
            COIL_LABELS,
            CONTROL_QOS,
            JOINT_NAMES,
            LATENCY_QOS,
            ArrayReader,
            JointStateReader,
            create_executor,
        )

        self.context = rclpy.Context()
        init_kwargs: dict[str, Any] = {'context': self.context}
        if domain_id is not None:
            init_kwargs['domain_id'] = domain_id
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO, **init_kwargs)
        self.node = rclpy.create_node(
            node_name, namespace=namespace, context=self.context, start_parameter_services=False
        )
        qos = QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.recording = True
        self.sim_time_s = math.nan
        self.states = 0
        self.refused: dict[str, int] = {}
        self.state_t: list[float] = []
        self.state_arrival: list[float] = []
        self.state_position: list[Sequence[float]] = []
        self.state_velocity: list[Sequence[float]] = []
        self.state_effort: list[Sequence[float]] = []
        self.ref_t: list[float] = []
        self.ref_state_t: list[float] = []
        self.ref_position: list[Sequence[float]] = []
        self.ref_velocity: list[Sequence[float]] = []
        self.torque_t: list[float] = []
        self.torque_arrival: list[float] = []
        self.torque: list[Sequence[float]] = []
        self.torque_angle: list[Sequence[float]] = []
        self.command_t: list[float] = []
        self.command_arrival: list[float] = []
        self.command: list[Sequence[float]] = []
        self.current_t: list[float] = []
        self.current: list[Sequence[float]] = []
        self.latency_t: list[float] = []
        self.latency: list[float] = []
        self.diagnostics: list[tuple[float, float, str, int, str, dict[str, str]]] = []
        self._state_reader = JointStateReader()
        self._reference_reader = JointStateReader(layout=('position', 'velocity'))
        self._torque_reader = JointStateReader(JOINT_NAMES, layout=('position', 'effort'),
                                               require_position=False, require_effort=True)
        self._command_reader = JointStateReader(COIL_LABELS, layout=('effort',),
                                                require_position=False, require_effort=True)
        self._current_reader = ArrayReader(COIL_LABELS)
        # topic: (type, callback, QoS, raw)
        subscriptions = {
            'joint_states': (JointState, self._on_state, qos, True),
            'joint_reference': (JointState, self._on_reference, qos, True),
            'joint_torque_command': (JointState, self._on_torque, qos, True),
            'coil_current_command': (JointState, self._on_command, qos, True),
            'coil_currents': (Float64MultiArray, self._on_current, qos, True),
            'loop_latency': (Float64, self._on_latency, LATENCY_QOS, False),
            '/diagnostics': (DiagnosticArray, self._on_diagnostics, 100, False),
        }
        for topic in subscriptions if topics is None else topics:
            msg_type, callback, topic_qos, raw = subscriptions[topic]
            self.node.create_subscription(msg_type, topic, callback, topic_qos, raw=raw)
        self.motion_publisher = self.node.create_publisher(
            Float64MultiArray, 'motion_command', CONTROL_QOS
        )
        self.executor, _ = create_executor('events', [self.node])
        self._thread: threading.Thread | None = None

    # callbacks ---------------------------------------------------------------

    def _read(self, reader: Any, data: bytes, topic: str) -> Any:
        """``reader.read(data)``, or None (counted in :attr:`refused`) when it refuses."""
        from spine_control.nodes.common import MessageError

        try:
            return reader.read(data)
        except MessageError:
            self.refused[topic] = self.refused.get(topic, 0) + 1
            return None

    def _answer_time(self, sample: Any) -> float:
        """A command's time: the stamp of the state it answers, else the latest state's."""
        return sample.stamp_s if sample.sec or sample.nanosec else self.sim_time_s

    def _on_state(self, data: bytes) -> None:
        state = self._read(self._state_reader, data, 'joint_states')
        if state is None:
            return
        t = state.stamp_s
        self.sim_time_s = t
        self.states += 1
        if self.recording:
            self.state_arrival.append(time.monotonic())
            self.state_t.append(t)
            self.state_position.append(state.position)
            self.state_velocity.append(state.velocity or _NANS)
            self.state_effort.append(state.effort or _NANS)

    def _on_reference(self, data: bytes) -> None:
        reference = self._read(self._reference_reader, data, 'joint_reference')
        if self.recording and reference is not None:
            self.ref_t.append(reference.stamp_s)
            self.ref_state_t.append(self.sim_time_s)
            self.ref_position.append(reference.position)
            self.ref_velocity.append(reference.velocity or _ZEROS)

    def _on_torque(self, data: bytes) -> None:
        command = self._read(self._torque_reader, data, 'joint_torque_command')
        if self.recording and command is not None:
            self.torque_arrival.append(time.monotonic())
            self.torque_t.append(self._answer_time(command))
            self.torque.append(command.effort)
            self.torque_angle.append(command.position or _NANS)

    def _on_command(self, data: bytes) -> None:
        command = self._read(self._command_reader, data, 'coil_current_command')
        if self.recording and command is not None:
            self.command_arrival.append(time.monotonic())
            self.command_t.append(self._answer_time(command))
            self.command.append(command.effort)

    def _on_current(self, data: bytes) -> None:
        currents = self._read(self._current_reader, data, 'coil_currents')
        if self.recording and currents is not None:
            self.current_t.append(self.sim_time_s)
            self.current.append(currents)

    def _on_latency(self, msg: Any) -> None:
        if self.recording:
            self.latency_t.append(self.sim_time_s)
            self.latency.append(float(msg.data))

    def _on_diagnostics(self, msg: Any) -> None:
        now = time.monotonic()
        for status in msg.status:
            level = status.level if isinstance(status.level, int) else status.level[0]
            values = {item.key: item.value for item in status.values}
            self.diagnostics.append(
                (self.sim_time_s, now, status.name, int(level), status.message, values)
            )

    # control -----------------------------------------------------------------

    def start(self) -> None:
        """Spin the observer in a background thread."""
        self._thread = threading.Thread(target=self._spin, name='spine_observer', daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        """Spin until the context shuts down. Entities created or destroyed from another
        thread (a test's publisher or service client) can make one wait fail with
        InvalidHandle ("destruction was requested"); the next wait is built without them, so
        that is not a reason to stop observing."""
        from rclpy.executors import ExternalShutdownException
        from rclpy.impl.implementation_singleton import rclpy_implementation
        from rclpy.task import Future

        from spine_control.nodes.common import SPIN_SLICE_S

        never = Future()  # the EventsExecutor spins in slices (common.SPIN_SLICE_S)
        while self.context.ok():
            try:
                self.executor.spin_until_future_complete(never, timeout_sec=SPIN_SLICE_S)
            except ExternalShutdownException:
                return
            except rclpy_implementation.InvalidHandle:
                continue
            except rclpy_implementation.RCLError:
                if self.context.ok():
                    raise
                return  # shut down (close()) while waiting

    def wait_for_subscribers(self, timeout_s: float = 10.0) -> bool:
        """Wait until the trajectory generator listens to ``motion_command``."""
        deadline = time.monotonic() + timeout_s
        while self.motion_publisher.get_subscription_count() == 0:
            if time.monotonic() > deadline:
                return False
            time.sleep(0.02)
        return True

    def publish_motion(self, values: Sequence[float]) -> float:
        """Publish a ``motion_command`` (as ``ros2 topic pub`` does); returns the sim time."""
        from std_msgs.msg import Float64MultiArray

        self.motion_publisher.publish(Float64MultiArray(data=[float(v) for v in values]))
        return self.sim_time_s

    def close(self) -> None:
        """Stop spinning and shut the observer's context down."""
        self.recording = False
        self.context.try_shutdown()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.executor.shutdown()
        self.node.destroy_node()

    # data --------------------------------------------------------------------

    def arrays(self) -> dict[str, np.ndarray]:
        """Everything recorded, as numpy arrays (times in s, SI units): ``state_*``,
        ``ref_*`` (``ref_state_t``: the stamp of the latest state received before each
        reference, NaN before the first), ``torque_*`` (``torque_angle``: the look-up angle
        each torque command carried, rad, NaN where none), ``command_*`` (coil current
        commands), ``current_*`` (measured), ``latency_t`` / ``latency`` (the plant's
        ``loop_latency``, s); ``*_t`` are the times of the class docstring, ``*_arrival`` the
        steady-clock arrival times.

        Safe while recording: each group of series (one topic) is snapshotted and cut to its
        shortest member, since the callbacks append to them one after the other.
        """

        def group(*series: list[Any]) -> list[list[Any]]:
            copies = [list(values) for values in series]
            n = min(len(values) for values in copies)
            return [values[:n] for values in copies]

        def matrix(rows: list[Any], width: int) -> np.ndarray:
            return np.array([list(row) for row in rows], dtype=float).reshape(-1, width)

        st, sa, sp, sv, se = group(
            self.state_t, self.state_arrival, self.state_position, self.state_velocity,
            self.state_effort,
        )
        rt, rs, rp, rv = group(self.ref_t, self.ref_state_t, self.ref_position,
                               self.ref_velocity)
        tt, ta, tq, tp = group(self.torque_t, self.torque_arrival, self.torque,
                               self.torque_angle)
        ct, ca, cc = group(self.command_t, self.command_arrival, self.command)
        mt, mc = group(self.current_t, self.current)
        lt, lv = group(self.latency_t, self.latency)
        return {
            'state_t': np.array(st, dtype=float),
            'state_arrival': np.array(sa, dtype=float),
            'state_position': matrix(sp, N_JOINTS),
            'state_velocity': matrix(sv, N_JOINTS),
            'state_effort': matrix(se, N_JOINTS),
            'ref_t': np.array(rt, dtype=float),
            'ref_state_t': np.array(rs, dtype=float),
            'ref_position': matrix(rp, N_JOINTS),
            'ref_velocity': matrix(rv, N_JOINTS),
            'torque_t': np.array(tt, dtype=float),
            'torque_arrival': np.array(ta, dtype=float),
            'torque': matrix(tq, N_JOINTS),
            'torque_angle': matrix(tp, N_JOINTS),
            'command_t': np.array(ct, dtype=float),
            'command_arrival': np.array(ca, dtype=float),
            'command': matrix(cc, 2 * N_JOINTS),
            'current_t': np.array(mt, dtype=float),
            'current': matrix(mc, 2 * N_JOINTS),
            'latency_t': np.array(lt, dtype=float),
            'latency': np.array(lv, dtype=float),
        }

    def latest_values(self, status_name: str) -> dict[str, str]:
        """Key/values of the last DiagnosticStatus named ``status_name`` ({} if none yet)."""
        for _, _, name, _, _, values in reversed(list(self.diagnostics)):
            if name == status_name:
                return values
        return {}

    def stale_reports(self, begin_s: float, end_s: float) -> list[tuple[float, str, str]]:
        """ERROR-level stale-input diagnostics between sim times ``begin_s`` and ``end_s``."""
        return [
            (t, name, message)
            for t, _, name, level, message, _ in self.diagnostics
            if level >= 2
            and begin_s <= t <= end_s
            and any(word in message.lower() for word in STALE_WORDS)
        ]


# ---------------------------------------------------------------------- analysis


@dataclass
class MotionResult:
    """Analysis of one motion of the run.

    Attributes:
        motion: the motion.
        command_sim_s: plant time at which it was commanded, s.
        start_s: when its reference started moving, s.
        tracking: error over its full-amplitude part (the whole motion when it is all
            ramp, :func:`analysis_ramp_cycles`).
        limits: limits reached from the start to the end of the motion.
        stale: stale-input reports ``(time s, node, message)`` during it.
        loop_latency_ms: median and maximum of the plant's ``loop_latency`` samples during
            the motion, ms; ``None`` when none was received.
    """

    motion: Motion
    command_sim_s: float
    start_s: float
    tracking: metrics.TrackingMetrics
    limits: metrics.LimitReport
    stale: list[tuple[float, str, str]] = field(default_factory=list)
    loop_latency_ms: tuple[float, float] | None = None

    @property
    def meets_target(self) -> bool:
        """Per-joint RMS < 5 % of the amplitude, no over-current, never both coils."""
        return bool(
            np.all(self.tracking.rms_error_percent < TARGET_RMS_PERCENT)
            and not self.limits.over_current_command
            and not self.limits.over_current_measured
            and not self.limits.both_coils_commanded
        )


CLOCK_MISMATCH_S = 0.5
"""References stamped further than this from the states received with them are on another
clock than the plant's, s (on one clock: a period or two; an observer busy with one topic
delays it by up to its queue, 1 s, but not all the time)."""


def analysis_ramp_cycles(cycles: float, ramp_cycles: float) -> float:
    """The ramp (periods) a wave's tracking window leaves out at each end: the generator's
    ``ramp_cycles``, or 0 for a motion that is all ramp (``0 < cycles <= 2 · ramp_cycles``:
    its full-amplitude part is at most an instant), which is then measured as a whole.

    ``spine_analyze report`` applies the same rule to the motions of a bag.
    """
    return 0.0 if 0.0 < cycles <= 2.0 * ramp_cycles else ramp_cycles


def reference_lead_s(data: dict[str, np.ndarray], after_s: float) -> float:
    """How far ahead of the plant's stamps the generator stamps its references, s: of the
    references received after the state stamped ``after_s``, the ``ref_t − ref_state_t``
    (reference stamp minus the stamp of the state received just before it) closest to zero.

    A period or less when both stamp the same time; the observer falling behind on one
    topic makes single samples look further apart, never all of them. Seconds when they
    are on two clocks: e.g. a paced ``sim_plant`` whose stamps fall behind the wall clock by
    every step it dropped, while the generator stamps wall time. 0 without such references.
    """
    after = data['ref_state_t'] >= after_s
    lead = (data['ref_t'] - data['ref_state_t'])[after]
    return float(lead[np.argmin(np.abs(lead))]) if lead.size else 0.0


def _between(t: np.ndarray, values: np.ndarray, begin: float, end: float) -> np.ndarray:
    inside = (t >= begin) & (t <= end)
    return values[inside]


def analyse_motion(
    data: dict[str, np.ndarray],
    motion: Motion,
    command_sim_s: float,
    stale: list[tuple[float, str, str]] | None = None,
) -> MotionResult:
    """Tracking error over the motion's full-amplitude window (the whole motion when it is
    all ramp), limits and loop latency over the motion.

    ``data`` holds the series of :meth:`GraphRecorder.arrays` (``latency_t`` / ``latency``
    optional), all on the plant's clock: sim time from 0 in lockstep, wall time in paced mode.

    With ``ref_state_t`` in ``data`` (the observer's), references stamped on another clock
    than the states (:func:`reference_lead_s`) are refused: compared by their stamps, they
    would give numbers that mean nothing.

    Raises:
        ValueError: the reference and the states are on two clocks, the reference never
            moved after the command, or no data in the window.
    """
    lead = reference_lead_s(data, command_sim_s) if 'ref_state_t' in data else 0.0
    if abs(lead) > CLOCK_MISMATCH_S:
        raise ValueError(
            f'{motion.name}: joint_reference is stamped {lead:+.3f} s from the joint_states '
            'received with it: the generator and the plant stamp two clocks, so their samples '
            'cannot be compared (a paced sim_plant stamps wall time less the steps it '
            "dropped: see dropped_steps on its /diagnostics; lockstep, or a machine that "
            'keeps up, has one clock)')
    found = metrics.wave_tracking(data['state_t'], data['state_position'], data['ref_t'],
                                  data['ref_position'], data['ref_velocity'], command_sim_s,
                                  motion.command,
                                  analysis_ramp_cycles(motion.cycles, motion.ramp_cycles))
    if found is None:
        raise ValueError(f'{motion.name}: the reference never moved after the command')
    start, tracking = found
    begin, end = start, start + motion.duration_s
    limits = metrics.limit_report(
        _between(data['command_t'], data['command'], begin, end),
        _between(data['current_t'], data['current'], begin, end),
        _between(data['torque_t'], data['torque'], begin, end),
        _between(data['state_t'], data['state_position'], begin, end),
        stale_events=len(stale or []),
    )
    latency = (_between(data['latency_t'], data['latency'], begin, end) if 'latency' in data
               else np.empty(0))
    latency_ms = ((float(np.median(latency)) * 1e3, float(latency.max()) * 1e3)
                  if latency.size else None)
    return MotionResult(motion, command_sim_s, start, tracking, limits, list(stale or []),
                        latency_ms)


def format_result(result: MotionResult) -> str:
    """The human-readable summary of one motion."""
    motion, tracking, limits = result.motion, result.tracking, result.limits
    begin, end = tracking.window_s
    lines = [
        f'{motion.name}: {math.degrees(motion.amplitude_rad):.2f} deg at '
        f'{motion.frequency_hz:g} Hz, phase {math.degrees(motion.phase_shift_rad):.0f} deg, '
        f'{motion.cycles:g} cycles (started at sim t = {result.start_s:.3f} s; error over '
        f'{begin - result.start_s:.2f}..{end - result.start_s:.2f} s after the start, '
        f'{tracking.samples} samples)',
        '  joint     RMS error          peak error',
    ]
    for j in range(N_JOINTS):
        lines.append(
            f'  joint_{j + 1}  {tracking.rms_error_deg[j]:7.4f} deg '
            f'{tracking.rms_error_percent[j]:6.2f} %  {tracking.peak_error_deg[j]:7.4f} deg '
            f'{tracking.peak_error_percent[j]:6.2f} %'
        )
    commanded = ' '.join(
        f'{label}={value:.2f}'
        for label, value in zip(COIL_LAYOUT, limits.peak_command_a, strict=True)
    )
    measured = ' '.join(
        f'{label}={value:.2f}'
        for label, value in zip(COIL_LAYOUT, limits.peak_measured_a, strict=True)
    )
    lines.append(f'  peak coil current commanded, A: {commanded}')
    lines.append(f'  peak coil current measured,  A: {measured}')
    if result.loop_latency_ms is not None:
        median, peak = result.loop_latency_ms
        lines.append(f'  loop latency (state -> application, the plant\'s p90 per second): '
                     f'median {median:.2f} ms, max {peak:.2f} ms')
    hits = limits.describe()
    none = 'none (3 A, 1.5 N·m, ±4.5 deg, one coil per joint, no stale input)'
    lines.append('  limits hit: ' + ('; '.join(hits) if hits else none))
    verdict = 'yes' if result.meets_target else 'NO'
    lines.append(
        f'  target (RMS < {TARGET_RMS_PERCENT:g} % of amplitude on every joint, <= 3 A, '
        f'one coil): {verdict}'
    )
    return '\n'.join(lines)


# ---------------------------------------------------------------------- experiment


class GraphFailedError(RuntimeError):
    """The graph did not come up or stopped working during the experiment."""


# ---------------------------------------------------------------------- bag


class BagDirectoryError(ValueError):
    """The bag directory cannot be used; the message says what to do."""


def looks_like_bag(path: Path) -> bool:
    """Whether directory ``path`` holds a rosbag2 bag (metadata.yaml or MCAP storage files)."""
    return (path / 'metadata.yaml').is_file() or any(path.glob('*.mcap*'))


def prepare_bag_dir(path: Path, *, replace: bool) -> None:
    """Make ``path`` ready for the recorder to create (it refuses an existing directory).

    A missing ``path`` gets its parent directory. An existing one is refused, as
    ``ros2 bag record -o`` does, unless ``replace`` is true and it is a bag
    (:func:`looks_like_bag`), which is then deleted; anything else is never deleted.

    Raises:
        BagDirectoryError: ``path`` exists and may not or cannot be replaced.
    """
    import shutil

    if path.exists() or path.is_symlink():
        if not replace:
            raise BagDirectoryError(
                f'bag directory {path} exists already (ros2 bag record -o refuses too); '
                'remove it, choose another --bag DIR, or pass --replace-bag')
        if not path.is_dir() or path.is_symlink() or not looks_like_bag(path):
            raise BagDirectoryError(
                f'{path} exists and is not a bag (no metadata.yaml or .mcap file), so it is '
                'not replaced; remove it yourself or choose another --bag DIR')
        shutil.rmtree(path)
    path.parent.mkdir(parents=True, exist_ok=True)


def recorder_argv(bag: Path, namespace: str, sim_time: bool) -> list[str]:
    """Command line of the recorder child: ``namespace``/* and /diagnostics into ``bag``.

    The recorder's own selection is ``/spine/*`` + ``/diagnostics`` and follows topics that
    appear later; another namespace is named topic by topic.
    """
    argv = [sys.executable, '-m', BAG_RECORDER_MODULE, '-o', str(bag)]
    if namespace.rstrip('/') != '/spine':
        argv += [f'{namespace}/{topic}'
                 for topic in (*RECORDED_STREAMS, LATENCY_TOPIC, MOTION_TOPIC)]
        argv.append('/diagnostics')
    if sim_time:
        argv.append('--use-sim-time')
    return argv


def recorder_missing(observer: GraphRecorder, namespace: str) -> list[str]:
    """What the recorder does not record yet, from its own ``/diagnostics`` counters.

    A stream counts once the recorder has received a message of it; ``motion_command`` once
    the recorder subscribed to it (its counters exist) and our publisher matched it.
    """
    values = observer.latest_values(f'/{BAG_RECORDER}')
    if not values:
        return ['its first /diagnostics status']
    missing = [topic for topic in RECORDED_STREAMS
               if int(values.get(f'received {namespace}/{topic}', '0') or 0) == 0]
    subscribed = f'received {namespace}/{MOTION_TOPIC}' in values
    # trajectory_generator plus the recorder
    if not subscribed or observer.motion_publisher.get_subscription_count() < 2:
        missing.append(MOTION_TOPIC)
    return missing


def start_bag_recorder(
    graph: SpineGraph, observer: GraphRecorder, bag: Path,
    timeout_s: float = RECORDER_READY_TIMEOUT_S,
) -> None:
    """Start ``bag_recorder`` in the graph's group and wait until it records every stream.

    Raises:
        GraphFailedError: the recorder (or a node) exited, or it is not recording in time.
    """
    namespace = graph.config.namespace
    graph.group.start(BAG_RECORDER, recorder_argv(bag, namespace, graph.config.sim_time))
    try:
        # settle_s: our publisher matching the recorder does not yet mean the recorder
        # matched us (discovery is not symmetric); half a second more covers that.
        graph.wait_ready(lambda: not recorder_missing(observer, namespace), timeout_s,
                         settle_s=0.5)
    except ChildExited as error:
        raise GraphFailedError(str(error)) from None
    except TimeoutError:
        log = graph.group[BAG_RECORDER].log_path
        raise GraphFailedError(
            f'bag_recorder does not record {", ".join(recorder_missing(observer, namespace))} '
            f'after {timeout_s:g} s; see {log or "its output"}, or run with --no-bag'
        ) from None


@dataclass
class BagRun:
    """The bag of a run, checked after the recorder closed it.

    Attributes:
        path: the bag directory.
        message_counts: messages per topic (metadata.yaml).
        state_stamps_s: header stamps of the recorded joint states, sorted, s; the first is
            t = 0 of ``spine_analyze report``.
        missing_states: joint states the observer received within the bag's stamp span that
            are not in the bag (0 when the bag lost nothing).
        error: '' when the bag is complete; the problem otherwise.
    """

    path: Path
    message_counts: dict[str, int] = field(default_factory=dict)
    state_stamps_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    missing_states: int = 0
    error: str = ''

    @property
    def start_stamp_s(self) -> float:
        """Stamp of the first recorded joint state (the report's t = 0), s; NaN if none."""
        return float(self.state_stamps_s[0]) if self.state_stamps_s.size else math.nan

    def window(self, data: dict[str, np.ndarray], window_s: tuple[float, float]) -> tuple[
            float, float]:
        """``window_s`` (sim s) as ``spine_analyze report --window`` of this bag, s.

        The bounds sit half a state period outside the first and last joint state inside
        ``window_s``, so the report takes exactly the demo's samples despite rounding.
        """
        t = data['state_t']
        inside = t[metrics.in_window(t, window_s)]
        if inside.size == 0 or not self.state_stamps_s.size:
            return math.nan, math.nan
        half = 0.5 * float(np.median(np.diff(t))) if t.size > 1 else 0.0
        start = self.start_stamp_s
        return float(inside[0] - start - half), float(inside[-1] - start + half)


def read_state_stamps(bag: Path, topic: str) -> np.ndarray:
    """Header stamps of every message on JointState ``topic`` of ``bag``, sorted, s."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from spine_control.bag_data import deserialize

    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        stamps = [_stamp_s(deserialize(typestore, raw, c.msgtype).header.stamp)
                  for c, _, raw in reader.messages(connections=connections)]
    return np.sort(np.array(stamps, dtype=float))


def stop_bag_recorder(
    graph: SpineGraph, bag: Path, timeout_s: float = RECORDER_STOP_TIMEOUT_S
) -> BagRun:
    """SIGINT the recorder (it drains its queue and writes metadata.yaml), wait, check.

    Escalates to SIGTERM/SIGKILL only after ``timeout_s``. Never raises for a bad bag: the
    problem is in :attr:`BagRun.error`.
    """
    import subprocess

    from spine_control.recording import read_metadata

    group = graph.group
    group.signal(BAG_RECORDER, signal.SIGINT, expected=True)
    with contextlib.suppress(subprocess.TimeoutExpired):
        group[BAG_RECORDER].process.wait(timeout=timeout_s)
    code = group.stop(BAG_RECORDER)
    run = BagRun(bag)
    if not (bag / 'metadata.yaml').is_file():
        run.error = (f'bag_recorder exited with {code} and wrote no {bag}/metadata.yaml; '
                     f'recover it with `bag_recorder --recover {bag}`; its log: '
                     f'{group[BAG_RECORDER].log_path or "above"}')
        return run
    try:
        metadata = read_metadata(bag)
        run.message_counts = {item['topic_metadata']['name']: int(item['message_count'])
                              for item in metadata.get('topics_with_message_count', [])}
        run.state_stamps_s = read_state_stamps(bag, f'{graph.config.namespace}/joint_states')
    except Exception as error:  # rosbags and ruamel raise several types
        run.error = (f'cannot read {bag} back ({error or type(error).__name__}); try '
                     f'`bag_recorder --recover {bag}`')
        return run
    if code != 0:
        run.error = f'bag_recorder exited with {code}; see {group[BAG_RECORDER].log_path}'
    elif not run.state_stamps_s.size:
        run.error = f'{bag} holds no joint_states'
    return run


def check_bag(run: BagRun, observer_stamps_s: np.ndarray, motions: int, namespace: str) -> None:
    """Fill in :attr:`BagRun.missing_states` and flag a bag that lost motions or states.

    The recorder and the observer are independent subscribers that start and stop at
    different moments, so they are compared over the stamp span both cover.
    """
    if run.error:
        return
    bag_ns = np.round(run.state_stamps_s * 1e9).astype(np.int64)
    seen_ns = np.round(observer_stamps_s * 1e9).astype(np.int64)
    common = seen_ns[(seen_ns >= bag_ns[0]) & (seen_ns <= bag_ns[-1])]
    run.missing_states = int(np.count_nonzero(~np.isin(common, bag_ns)))
    recorded_motions = run.message_counts.get(f'{namespace}/{MOTION_TOPIC}', 0)
    problems = []
    if recorded_motions != motions:
        problems.append(f'{recorded_motions} of {motions} motion_command messages')
    if run.missing_states:
        problems.append(f'{run.missing_states} joint states fewer than the observer received')
    if problems:
        run.error = f'the bag {run.path} holds {" and ".join(problems)}'


def format_bag(run: BagRun, namespace: str) -> str:
    """One line: where the bag is, what it holds, how to report it."""
    prefix = namespace.rstrip('/') + '/'
    counts = ', '.join(f'{name.removeprefix(prefix)} {count}'
                       for name, count in sorted(run.message_counts.items()))
    verdict = 'none missing against the observer' if not run.error else f'PROBLEM: {run.error}'
    return (f'[spine_demo] bag: {run.path} ({sum(run.message_counts.values())} messages: '
            f'{counts}; {verdict}); report: spine_analyze report {run.path}')


@dataclass
class ExperimentRun:
    """What :func:`run_experiment` returns.

    Attributes:
        data: the observer's arrays (:meth:`GraphRecorder.arrays`).
        results: one :class:`MotionResult` per motion.
        observer: the (closed) observer.
        bag: the checked bag, or ``None`` without one.
    """

    data: dict[str, np.ndarray]
    results: list[MotionResult]
    observer: GraphRecorder
    bag: BagRun | None = None


def run_experiment(
    config: GraphConfig,
    motions: Sequence[Motion],
    *,
    rest_s: float = 1.0,
    settle_s: float = 0.5,
    ready_timeout_s: float = 60.0,
    progress: bool = True,
    bag: Path | None = None,
) -> ExperimentRun:
    """Bring up the graph, run ``motions`` one after the other, analyse, stop the graph.

    Args:
        config: the graph (lockstep recommended).
        motions: waves to run in order; each is followed by ``rest_s`` of rest.
        rest_s: rest after each motion, sim s.
        settle_s: rest before the first motion, sim s.
        ready_timeout_s: how long the graph may take to come up, wall s.
        progress: print progress lines.
        bag: record the run into this (not yet existing) bag directory with
            ``bag_recorder``, from before the first motion until after the last rest.

    Returns:
        The recorded arrays, one :class:`MotionResult` per motion, the (closed) observer and
        the bag (its problems in :attr:`BagRun.error`, not raised).

    Raises:
        GraphFailedError: a node or the recorder died, the graph or the recorder did not come
            up, or sim time stopped advancing.
    """
    graph = SpineGraph(config)
    observer: GraphRecorder | None = None
    say = print if progress else (lambda *_a, **_k: None)
    try:
        observer = _bring_up(graph, ready_timeout_s, say)
        if bag is not None:
            start_bag_recorder(graph, observer, bag)
            say(f'[spine_demo] recording the bag {bag} (bag_recorder pid '
                f'{graph.group[BAG_RECORDER].pid}: {config.namespace}/* and /diagnostics'
                f'{", /clock stamps" if config.sim_time else ""})', flush=True)
        _wait_sim(graph, observer, _now_or_wait(graph, observer) + settle_s, 'settle', say)
        commands = _perform(graph, observer, motions, rest_s, say)
        observer.recording = False
        bag_run = stop_bag_recorder(graph, bag) if bag is not None else None
        data = observer.arrays()
        if bag_run is not None:
            check_bag(bag_run, data['state_t'], len(motions), config.namespace)
        results = []
        for motion, t_cmd in zip(motions, commands, strict=True):
            stale = observer.stale_reports(t_cmd, t_cmd + motion.duration_s)
            results.append(analyse_motion(data, motion, t_cmd, stale))
        return ExperimentRun(data, results, observer, bag_run)
    finally:
        if observer is not None:
            observer.close()
        codes = graph.stop()
        bad = {name: code for name, code in codes.items() if code not in (0, None)}
        if bad and progress:
            print(f'[spine_demo] node exit codes: {codes}', file=sys.stderr)


def _bring_up(graph: SpineGraph, ready_timeout_s: float, say: Any) -> GraphRecorder:
    """Start the graph, wait until it runs, and start the observer (returned, spinning)."""
    config = graph.config
    graph.start()
    probe = GraphProbe(config.namespace, config.nodes, graph.domain_id)
    try:
        graph.wait_ready(probe.ready, ready_timeout_s)
    except (ChildExited, TimeoutError) as error:
        raise GraphFailedError(str(error)) from None
    finally:
        probe.close()
    say(f'[spine_demo] graph up ({config.mode}, pids {graph.group.pids()})', flush=True)
    observer = GraphRecorder(config.namespace, graph.domain_id)
    observer.start()
    if not observer.wait_for_subscribers():
        observer.close()
        raise GraphFailedError('trajectory_generator does not subscribe to motion_command')
    return observer


def _perform(
    graph: SpineGraph, observer: GraphRecorder, motions: Sequence[Motion], rest_s: float,
    say: Any,
) -> list[float]:
    """Publish each motion and wait out it and its rest; returns the command sim times, s."""
    commands: list[float] = []
    for motion in motions:
        t_cmd = observer.publish_motion(motion.command)
        commands.append(t_cmd)
        say(
            f'[spine_demo] sim t = {t_cmd:7.3f} s: {motion.name} '
            f'{motion.command} ({motion.duration_s:g} s + {rest_s:g} s rest)',
            flush=True,
        )
        _wait_sim(graph, observer, t_cmd + motion.duration_s + rest_s, motion.name, say)
    return commands


def _now_or_wait(graph: SpineGraph, recorder: GraphRecorder, timeout_s: float = 20.0) -> float:
    deadline = time.monotonic() + timeout_s
    while math.isnan(recorder.sim_time_s):
        _check(graph)
        if time.monotonic() > deadline:
            raise GraphFailedError('no joint_states reached the observer')
        time.sleep(0.01)
    return recorder.sim_time_s


def _check(graph: SpineGraph) -> None:
    try:
        graph.check()
    except ChildExited as error:
        raise GraphFailedError(str(error)) from None


def _wait_sim(
    graph: SpineGraph, recorder: GraphRecorder, until_s: float, label: str, say: Any
) -> None:
    """Wait until the plant's sim time reaches ``until_s``; fail if it stops advancing."""
    last_time, last_change = recorder.sim_time_s, time.monotonic()
    last_print = time.monotonic()
    while recorder.sim_time_s < until_s:
        _check(graph)
        now = time.monotonic()
        if recorder.sim_time_s != last_time:
            last_time, last_change = recorder.sim_time_s, now
        elif now - last_change > 10.0:
            raise GraphFailedError(f'sim time stopped at {last_time:.3f} s during {label}')
        if now - last_print >= 1.0:
            last_print = now
            say(_progress_line(recorder, label, until_s), flush=True)
        time.sleep(0.02)


def _progress_line(recorder: GraphRecorder, label: str, until_s: float) -> str:
    position = recorder.state_position[-1] if recorder.state_position else [math.nan] * N_JOINTS
    command = recorder.command[-1] if recorder.command else [0.0] * (2 * N_JOINTS)
    angles = ' '.join(f'{math.degrees(value):+5.2f}' for value in position)
    return (
        f'[spine_demo]   sim t = {recorder.sim_time_s:7.3f} s ({label}, until {until_s:.1f}): '
        f'joints [{angles}] deg, max coil current {max(command):.2f} A'
    )


def motion_summary(result: MotionResult, data: dict[str, np.ndarray],
                   bag: BagRun | None) -> dict[str, Any]:
    """JSON-able summary of one motion; ``bag_window_s`` is its ``report --window`` (s)."""
    summary: dict[str, Any] = {
        'name': result.motion.name,
        'command': result.motion.command,
        'command_sim_s': result.command_sim_s,
        'start_s': result.start_s,
        'tracking': result.tracking.as_dict(),
        'limits': result.limits.as_dict(),
        'stale_reports': result.stale,
        'loop_latency_ms': (None if result.loop_latency_ms is None
                            else dict(zip(('median', 'max'), result.loop_latency_ms,
                                          strict=True))),
        'meets_target': result.meets_target,
    }
    if bag is not None:
        summary['bag_window_s'] = list(bag.window(data, result.tracking.window_s))
    return summary


def bag_summary(bag: BagRun) -> dict[str, Any]:
    """JSON-able summary of the bag: path, counts, first stamp, the check's verdict."""
    return {
        'path': str(bag.path),
        'message_counts': bag.message_counts,
        'joint_states': int(bag.state_stamps_s.size),
        'start_stamp_s': bag.start_stamp_s,
        'missing_states': bag.missing_states,
        'error': bag.error,
    }


def save_run(
    path: Path, run: ExperimentRun, config: GraphConfig
) -> None:
    """Write the raw series and the summary (JSON in ``summary``) to an ``.npz`` file."""
    path.parent.mkdir(parents=True, exist_ok=True)
    summary = {
        'mode': config.mode,
        'node_parameters': config.node_parameters,
        'coil_layout': list(COIL_LAYOUT),
        'motions': [motion_summary(result, run.data, run.bag) for result in run.results],
        'bag': bag_summary(run.bag) if run.bag is not None else None,
    }
    np.savez_compressed(path, summary=np.array(json.dumps(summary, default=str)), **run.data)


# ---------------------------------------------------------------------- command line


def parse_set(items: Sequence[str]) -> dict[str, dict[str, ParameterValue]]:
    """``NODE.PARAM=VALUE`` items (VALUE in YAML: 1.5, true, [1.0, 2.0]) → node parameters."""
    import yaml

    out: dict[str, dict[str, ParameterValue]] = {}
    for item in items:
        key, sep, text = item.partition('=')
        node, dot, name = key.partition('.')
        if not (sep and dot and node and name):
            raise ValueError(f'--set {item!r}: expected NODE.PARAM=VALUE')
        out.setdefault(node, {})[name] = yaml.safe_load(text)
    return out


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='spine_demo',
        description=(
            "Run the paper's experiment on the simulated spine (or, with --emulator, through "
            'the serial path to the emulated MCU): 3 deg / 1 Hz in-phase swing, rest, then '
            'the pi/3 phase-shifted motion; print per-joint RMS and peak tracking error, peak '
            'coil currents and limits hit; save the raw series.'
        ),
        epilog='Exit status: 0 ran (1 with --strict and a missed target), 2 graph failure.',
    )
    parser.add_argument('--mode', choices=('lockstep', 'paced'), default=None,
                        help='sim_plant mode (default lockstep: deterministic, fast; paced '
                        'with --emulator)')
    parser.add_argument('--amplitude-deg', type=float, default=3.0, help='amplitude, deg (3)')
    parser.add_argument('--frequency-hz', type=float, default=1.0, help='frequency, Hz (1)')
    parser.add_argument('--cycles', type=float, default=5.0, help='cycles per motion (5)')
    parser.add_argument('--rest-s', type=float, default=1.0, help='rest after each motion, s')
    parser.add_argument('--only', choices=('swing', 'phase'), default=None,
                        help='run only the swing or only the pi/3 motion')
    parser.add_argument('--rate-hz', type=int, default=None,
                        help='sim_plant rate, or with --emulator the MCU STATE rate, Hz')
    parser.add_argument('--emulator', action='store_true',
                        help='run the motions through the serial path: hw_bridge <-> pty <-> '
                        'mcu_emulator instead of sim_plant (spine_bringup --emulator)')
    parser.add_argument('--time-scale', type=float, default=1.0, metavar='F',
                        help='with --emulator: MCU seconds per wall second (default 1, real '
                        'time); e.g. --rate-hz 1000 --time-scale 0.1 on a 2-core machine')
    parser.add_argument('--params-file', action='append', type=Path, default=None,
                        metavar='YAML', help='ros__parameters YAML (repeatable)')
    parser.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                        help='extra node parameter, e.g. '
                        'joint_controller.gravity_compensation=false')
    parser.add_argument('--single-process', action='store_true',
                        help='run the nodes in one process')
    parser.add_argument('--domain-id', type=int, default=None, help='ROS_DOMAIN_ID')
    parser.add_argument('--output', type=Path, default=Path('output/demo_run.npz'),
                        help='raw series file (.npz)')
    parser.add_argument('--log-dir', type=Path, default=Path('output/demo_logs'),
                        help="nodes' output goes to DIR/<node>.log")
    bag = parser.add_mutually_exclusive_group()
    bag.add_argument('--bag', type=Path, default=None, metavar='DIR',
                     help=f'record the run into this rosbag2 bag directory (default '
                     f'{DEFAULT_BAG}, replaced on every run); an existing DIR you name is '
                     'refused, as ros2 bag record -o does, unless --replace-bag')
    bag.add_argument('--no-bag', action='store_true', help='do not record a bag')
    parser.add_argument('--replace-bag', action='store_true',
                        help='delete an existing bag at --bag DIR first (only if it is a bag)')
    parser.add_argument('--json', action='store_true', help='print the summary as JSON')
    parser.add_argument('--strict', action='store_true',
                        help='exit 1 when a motion misses the tracking/current target')
    parser.add_argument('--quiet', action='store_true', help='no progress lines')
    add_viewer_arguments(parser)
    return parser


def _raise_interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def _bag_dir(options: argparse.Namespace) -> Path | None:
    """The bag directory of this run, ready for the recorder (``None`` with ``--no-bag``).

    Raises:
        BagDirectoryError: it exists and may not be replaced.
    """
    if options.no_bag:
        return None
    bag = options.bag if options.bag is not None else DEFAULT_BAG
    prepare_bag_dir(bag, replace=options.replace_bag or options.bag is None)
    return bag


def print_summary(run: ExperimentRun, options: argparse.Namespace, config: GraphConfig,
                  elapsed_s: float) -> None:
    """The human-readable end of the run: timing, files, bag, one block per motion."""
    data = run.data
    sim_span = float(data['state_t'][-1] - data['state_t'][0]) if data['state_t'].size else 0
    print()
    print(f'[spine_demo] {sim_span:.1f} s of simulated time in {elapsed_s:.1f} s of wall time '
          f'({config.mode}); raw series: {options.output}; node logs: {options.log_dir}')
    if run.bag is not None:
        print(format_bag(run.bag, config.namespace))
    for result in run.results:
        print()
        print(format_result(result))
        if run.bag is not None and not run.bag.error:
            begin, end = run.bag.window(data, result.tracking.window_s)
            print(f'  the same from the bag: spine_analyze report {run.bag.path} '
                  f'--window {begin:.4f} {end:.4f}')


def graph_config(options: argparse.Namespace) -> GraphConfig:
    """The graph the command line asks for: lockstep ``sim_plant`` by default; with
    ``--emulator`` the serial path (paced: the emulated MCU keeps its own time).

    Raises:
        ValueError: an option the graph refuses (e.g. ``--time-scale`` without
            ``--emulator``), naming it.
    """
    return GraphConfig(
        params_files=list(options.params_file or []),
        mode=options.mode or ('paced' if options.emulator else 'lockstep'),
        rate_hz=options.rate_hz,
        emulator=options.emulator,
        time_scale=options.time_scale,
        single_process=options.single_process,
        domain_id=options.domain_id,
        node_parameters=parse_set(options.set),
        log_dir=options.log_dir,
        **viewer_config(options),
    )


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``spine_demo``."""
    os.environ.setdefault(DISCOVERY_RANGE_VARIABLE, DEFAULT_DISCOVERY_RANGE)  # and its observer
    parser = build_parser()
    options = parser.parse_args(args)
    try:
        config = graph_config(options)
    except ValueError as error:
        parser.error(str(error))
    motions = paper_motions(options.amplitude_deg, options.frequency_hz, options.cycles)
    if options.only == 'swing':
        motions = motions[:1]
    elif options.only == 'phase':
        motions = motions[1:]
    try:
        bag = _bag_dir(options)
    except BagDirectoryError as error:
        print(f'[spine_demo] {error}', file=sys.stderr)
        return 2
    started = time.monotonic()
    # SIGTERM (e.g. `timeout`, CI) unwinds like Ctrl-C so the graph is always stopped.
    signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        run = run_experiment(
            config, motions, rest_s=options.rest_s, progress=not options.quiet, bag=bag
        )
    except KeyboardInterrupt:
        print('[spine_demo] interrupted; the graph was stopped', file=sys.stderr)
        return 130
    except GraphFailedError as error:
        print(f'[spine_demo] graph failed: {error}', file=sys.stderr)
        print(f'[spine_demo] node logs: {options.log_dir}', file=sys.stderr)
        return 2
    except ValueError as error:
        print(f'[spine_demo] analysis failed: {error}', file=sys.stderr)
        return 2
    save_run(options.output, run, config)
    if options.json:
        print(json.dumps({
            'motions': [motion_summary(result, run.data, run.bag) for result in run.results],
            'bag': bag_summary(run.bag) if run.bag is not None else None,
        }, indent=2, default=str))
    else:
        print_summary(run, options, config, time.monotonic() - started)
    if run.bag is not None and run.bag.error:
        print(f'[spine_demo] bag failed: {run.bag.error}', file=sys.stderr)
        return 2
    if options.strict and not all(result.meets_target for result in run.results):
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
