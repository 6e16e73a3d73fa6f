"""spine_viewer: the graph, live, on a Foxglove WebSocket server (README, 'Seeing the spine
live'; the channels it serves: docs/viewer.md).

Serves joint states, reference, tracking error, torques, coil currents, the link frames
(``/tf``, from the chain model at the measured angles), the URDF and the diagnostics on
``ws://<host>:<port>`` with the Foxglove SDK. The control-rate topics are *sampled*, not
received: their best-effort depth-1 subscriptions are on a second node that no executor
spins, and a steady-clock timer at ``rate_hz`` takes the newest serialized sample of each,
so no Python runs per message. Started without a graph it serves anyway and says every
``wait_notice_s`` that it waits for ``joint_states``; bad client messages change nothing.
"""

from __future__ import annotations

import json
import time
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from foxglove import ServerListener
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String

from spine_control.core.errors import MessageError
from spine_control.core.parameter_spec import render_help
from spine_control.nodes.common import (
    COIL_LABELS,
    CONTROL_QOS,
    JOINT_NAMES,
    ArrayReader,
    JointSample,
    JointStateReader,
)
from spine_control.nodes.executors import run_node
from spine_control.nodes.health import steady_clock
from spine_control.nodes.parameter_tables import SPINE_VIEWER
from spine_control.nodes.parameters import ParameterError, declare_table
from spine_control.nodes.robot_description import DESCRIPTION_QOS, load_model
from spine_control.viewer.frames import FrameTransform, LinkFrames
from spine_control.viewer.payloads import (
    STRING_SCHEMA,
    TRACKING_SCHEMA,
    DiagnosticsLog,
    LatestSamples,
    LogEntry,
    WaitingNotice,
    period_s,
    tracking_payload,
    vector_payload,
    vector_schema,
)

NODE_NAME = 'spine_viewer'
SAMPLED_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)
"""The sampled control-rate topics: only the newest sample is wanted, and a best-effort
reader (compatible with the graph's reliable writers) sends them no acknowledgements."""
TF_TOPIC = '/tf'

_STATE, _REFERENCE, _TORQUE, _COIL_COMMAND, _COIL_CURRENT = (
    'joint_states', 'joint_reference', 'joint_torque_command', 'coil_current_command',
    'coil_currents')


class SpineViewerNode(Node):
    """Serves the graph on a Foxglove WebSocket server (see the module docstring).

    Parameters (all read at start):
    :data:`~spine_control.nodes.parameter_tables.SPINE_VIEWER`.

    Raises:
        ParameterError: the model file is refused, or the server cannot listen on
            host:port (in use, bad address).
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        import foxglove
        from foxglove.channels import (
            FrameTransformsChannel,
            JointStatesChannel,
            LogChannel,
        )

        from spine_sim.chain_model import ChainGeometry
        from spine_sim.urdf import build_urdf

        values = declare_table(self, SPINE_VIEWER)
        self._rate_hz = float(values['rate_hz'])
        host, port = str(values['host']), int(values['port'])
        wait_notice_s = float(values['wait_notice_s'])
        urdf_period_s = float(values['urdf_period_s'])
        try:
            period = period_s(self._rate_hz)
        except ValueError as error:
            raise ParameterError(str(error)) from None
        params = load_model(str(self.get_parameter('model_file').value))
        self._frames = LinkFrames(ChainGeometry.from_params(params))
        self._urdf = build_urdf(params)
        self._urdf_source = 'model_file'

        self._fox = foxglove
        self._fox_context = foxglove.Context()
        try:
            self._server = foxglove.start_server(
                name='spine_viewer', host=host, port=port, context=self._fox_context,
                server_listener=_Listener(self))
        except Exception as error:  # the SDK raises RuntimeError or OSError
            raise ParameterError(f'host/port: cannot serve on {host}:{port}: {error} (in use? '
                                 'give another -p port:=...)') from None
        self.url = f'ws://{host}:{self._server.port}'
        ns = self.get_namespace().rstrip('/')
        self._topic_prefix = ns
        context = self._fox_context
        self._ch_state = JointStatesChannel(f'{ns}/joint_states', context=context)
        self._ch_reference = JointStatesChannel(f'{ns}/joint_reference', context=context)
        self._ch_tf = FrameTransformsChannel(TF_TOPIC, context=context)
        self._ch_log = LogChannel(f'{ns}/diagnostics', context=context)
        self._ch_tracking = foxglove.Channel(f'{ns}/tracking', schema=TRACKING_SCHEMA,
                                             context=context)
        self._ch_torque = foxglove.Channel(f'{ns}/joint_torque_command',
                                           schema=vector_schema('torque_nm', 'N·m'),
                                           context=context)
        self._ch_coil_command = foxglove.Channel(f'{ns}/coil_current_command',
                                                 schema=vector_schema('current_a', 'A'),
                                                 context=context)
        self._ch_coil_current = foxglove.Channel(f'{ns}/coil_currents',
                                                 schema=vector_schema('current_a', 'A'),
                                                 context=context)
        self._ch_urdf = foxglove.Channel(
            f'{ns}/robot_description', message_encoding='json',
            schema=foxglove.Schema(name='std_msgs/String', encoding='jsonschema',
                                   data=json.dumps(STRING_SCHEMA).encode()),
            context=context)

        self._latest = LatestSamples()
        self._state_reader = JointStateReader(JOINT_NAMES)
        self._reference_reader = JointStateReader(JOINT_NAMES, layout=('position', 'velocity'))
        self._torque_reader = JointStateReader(JOINT_NAMES, layout=('position', 'effort'),
                                               require_position=False, require_effort=True)
        self._coil_command_reader = JointStateReader(COIL_LABELS, layout=('effort',),
                                                     require_position=False,
                                                     require_effort=True)
        self._coil_reader = ArrayReader(COIL_LABELS)
        self._reference: JointSample | None = None
        self._diagnostics = DiagnosticsLog()
        self._pending_logs: list[LogEntry] = []
        self.resend_logs = False
        """Set by the server's thread when a client subscribes to the log: the tick re-sends
        every node's current status."""
        self._waiting = WaitingNotice(wait_notice_s)
        self.sent = 0
        self.refused = 0
        # The control-rate topics are sampled, not received: their subscriptions live on a
        # node no executor spins, each keeps only the newest sample in its DDS reader, and
        # the send timer takes it. A callback per message costs ~0.1 ms of Python each
        # (rclpy's per-message floor): 5,000 messages/s at 1 kHz took 0.29 of a core.
        self._sampler = Node(f'{NODE_NAME}_sampler', namespace=self.get_namespace(),
                             context=self.context, start_parameter_services=False)
        self._sampled = {
            topic: self._sampler.create_subscription(msg_type, topic, _never_called,
                                                     SAMPLED_QOS, raw=True)
            for topic, msg_type in ((_STATE, JointState), (_REFERENCE, JointState),
                                    (_TORQUE, JointState), (_COIL_COMMAND, JointState),
                                    (_COIL_CURRENT, Float64MultiArray))}
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                 CONTROL_QOS)
        self.create_subscription(String, 'robot_description', self._on_description,
                                 DESCRIPTION_QOS)
        clock = steady_clock()
        self._tick_timer = self.create_timer(period, self._tick, clock=clock)
        self._slow_timer = self.create_timer(urdf_period_s, self._send_urdf, clock=clock)
        self._notice_timer = self.create_timer(0.5, self._notice, clock=clock)
        self.get_logger().info(
            f'serving {ns}/* on {self.url} at {self._rate_hz:g} Hz (Foxglove: Open connection '
            f'→ Foxglove WebSocket → {self.url})')

    # ------------------------------------------------------------------ callbacks

    def _take_samples(self) -> None:
        """Move the newest sample of every sampled topic (if one came since the last take)
        into :attr:`_latest`, serialized, without running any callback."""
        put = self._latest.put
        for topic, subscription in self._sampled.items():
            with subscription.handle:  # what rclpy's executors do to take a message
                taken = subscription.handle.take_message(subscription.msg_type, True)
            if taken is not None:
                put(topic, taken[0])

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        for status in msg.status:
            entry = self._diagnostics.update(status.name, status.level[0]
                                             if isinstance(status.level, bytes)
                                             else int(status.level), status.message)
            if entry is not None:
                self._pending_logs.append(entry)

    def _on_description(self, msg: String) -> None:
        self._urdf = msg.data
        self._urdf_source = 'robot_description'
        self.get_logger().info(f'serving the URDF of {self._topic_prefix}/robot_description '
                               f'({len(msg.data)} characters)')
        self._send_urdf()

    def _notice(self) -> None:
        if self._waiting.due(time.monotonic()):
            self.get_logger().warning(
                f'waiting for {self._topic_prefix}/joint_states: no graph running in this '
                f'ROS domain yet? (start it with spine_bringup); serving {self.url} meanwhile')

    # ------------------------------------------------------------------ the send timer

    def _tick(self) -> None:
        self._take_samples()
        new = self._latest.take()
        for topic, data in new.items():
            try:
                self._send(topic, data)
            except MessageError as error:
                self.refused += 1
                self.get_logger().warning(f'{topic}: message refused ({error})',
                                          throttle_duration_sec=5.0)
        logs, self._pending_logs = self._pending_logs, []
        if self.resend_logs:
            self.resend_logs = False
            logs = self._diagnostics.current()
        for entry in logs:
            self._send_log(entry)

    def _send(self, topic: str, data: bytes) -> None:
        fox = self._fox.messages
        if topic == _STATE:
            sample = self._state_reader.read(data)
            if self._waiting.waiting:
                self._waiting.arrived()
                self.get_logger().info(f'receiving {self._topic_prefix}/joint_states; '
                                       f'serving on {self.url}')
            stamp = fox.Timestamp(sec=sample.sec, nsec=sample.nanosec)
            self._ch_state.log(self._joint_states(sample, stamp), log_time=sample.stamp_ns)
            transforms = self._frames.transforms(sample.position)
            self._ch_tf.log(fox.FrameTransforms(
                transforms=[self._transform(item, stamp) for item in transforms]),
                log_time=sample.stamp_ns)
            if self._reference is not None:
                self._ch_tracking.log(tracking_payload(
                    sample.stamp_s, self._reference.position, sample.position),
                    log_time=sample.stamp_ns)
            self.sent += 1
        elif topic == _REFERENCE:
            sample = self._reference_reader.read(data)
            self._reference = sample
            stamp = fox.Timestamp(sec=sample.sec, nsec=sample.nanosec)
            self._ch_reference.log(self._joint_states(sample, stamp), log_time=sample.stamp_ns)
        elif topic == _TORQUE:
            sample = self._torque_reader.read(data)
            self._ch_torque.log(vector_payload(sample.stamp_s, 'torque_nm', sample.effort,
                                               JOINT_NAMES), log_time=sample.stamp_ns or None)
        elif topic == _COIL_COMMAND:
            sample = self._coil_command_reader.read(data)
            self._ch_coil_command.log(vector_payload(sample.stamp_s, 'current_a', sample.effort,
                                                     COIL_LABELS),
                                      log_time=sample.stamp_ns or None)
        elif topic == _COIL_CURRENT:
            values = self._coil_reader.read(data)
            self._ch_coil_current.log(vector_payload(time.time(), 'current_a', values,
                                                     COIL_LABELS))

    def _joint_states(self, sample: JointSample, stamp: Any) -> Any:
        fox = self._fox.messages
        joints = []
        for index, name in enumerate(JOINT_NAMES):
            fields: dict[str, Any] = {'name': name, 'position': sample.position[index]}
            if sample.velocity:
                fields['velocity'] = sample.velocity[index]
            if sample.effort:
                fields['effort'] = sample.effort[index]
            joints.append(fox.JointState(**fields))
        return fox.JointStates(timestamp=stamp, joints=joints)

    def _transform(self, item: FrameTransform, stamp: Any) -> Any:
        fox = self._fox.messages
        x, y, z = item.translation_m
        qx, qy, qz, qw = item.rotation
        return fox.FrameTransform(
            timestamp=stamp, parent_frame_id=item.parent, child_frame_id=item.child,
            translation=fox.Vector3(x=x, y=y, z=z),
            rotation=fox.Quaternion(x=qx, y=qy, z=qz, w=qw))

    def _send_log(self, entry: LogEntry) -> None:
        fox = self._fox.messages
        level = {'info': fox.LogLevel.Info, 'warning': fox.LogLevel.Warning,
                 'error': fox.LogLevel.Error}[entry.level]
        now = time.time_ns()
        self._ch_log.log(fox.Log(
            timestamp=fox.Timestamp(sec=now // 1_000_000_000, nsec=now % 1_000_000_000),
            level=level, message=entry.message, name=entry.name))
        if entry.level == 'info':
            self._server.remove_status([entry.status_id])
        else:
            status = (self._fox.StatusLevel.Warning if entry.level == 'warning'
                      else self._fox.StatusLevel.Error)
            self._server.publish_status(f'{entry.name}: {entry.message}', status,
                                        entry.status_id)

    def _send_urdf(self) -> None:
        self._ch_urdf.log({'data': self._urdf})

    def destroy_node(self) -> None:
        """Stop the WebSocket server (clients are disconnected), then the node."""
        server = getattr(self, '_server', None)
        if server is not None:
            server.stop()
            self._server = None
        sampler = getattr(self, '_sampler', None)
        if sampler is not None:
            sampler.destroy_node()
            self._sampler = None
        super().destroy_node()


def _never_called(_data: bytes) -> None:
    """Callback of the sampled subscriptions, whose node no executor spins."""


class _Listener(ServerListener):
    """The server's callbacks (called from its own thread: they only set a flag)."""

    def __init__(self, viewer: SpineViewerNode) -> None:
        self._viewer = viewer
        self._log_topic = f'{viewer.get_namespace().rstrip("/")}/diagnostics'

    def on_subscribe(self, _client: Any, channel: Any) -> None:
        if channel.topic == self._log_topic:
            self._viewer.resend_logs = True


HELP = """\
topics (relative; start with --ros-args -r __ns:=/spine):
  subscribes  joint_states, joint_reference, joint_torque_command, coil_current_command
              (sensor_msgs/JointState), coil_currents (std_msgs/Float64MultiArray),
              robot_description (std_msgs/String, transient local), /diagnostics
  serves      ws://host:port (Foxglove WebSocket protocol, foxglove-sdk): <ns>/joint_states,
              <ns>/joint_reference (foxglove.JointStates), <ns>/tracking,
              <ns>/joint_torque_command, <ns>/coil_current_command, <ns>/coil_currents
              (JSON), /tf (foxglove.FrameTransforms of the URDF links),
              <ns>/robot_description (the URDF), <ns>/diagnostics (foxglove.Log)
""" + render_help(SPINE_VIEWER, 'parameters (read at start)') + """\
example:
  spine_viewer --ros-args -r __ns:=/spine -p port:=8765
  then in Foxglove: Open connection -> Foxglove WebSocket -> ws://localhost:8765, and
  import the layout config/foxglove_layout.json
"""


def main(args: list[str] | None = None) -> int:
    """Entry point of ``ros2 run spine_control spine_viewer``."""
    return run_node(SpineViewerNode, args,
                    'Live view of the spine graph on a Foxglove WebSocket server.', HELP)


if __name__ == '__main__':
    raise SystemExit(main())
