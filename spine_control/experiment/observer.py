"""The experiment's observer: an rclpy node in a private context that records the graph's
topics (:class:`GraphRecorder`)."""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from spine_control.core.params import N_JOINTS
from spine_control.experiment.evaluation import STALE_WORDS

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
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64, Float64MultiArray

        from spine_control.launch.probe import private_node
        from spine_control.nodes.common import (
            COIL_LABELS,
            CONTROL_QOS,
            JOINT_NAMES,
            LATENCY_QOS,
            ArrayReader,
            JointStateReader,
        )
        from spine_control.nodes.executors import create_executor

        self.context, self.node = private_node(node_name, namespace, domain_id)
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
        from spine_control.core.errors import MessageError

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

        from spine_control.nodes.executors import SPIN_SLICE_S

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
