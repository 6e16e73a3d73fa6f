"""``spine_viewer`` with the graph (``GraphConfig(viewer=True)``, as ``spine_bringup --viewer``
starts it), seen by a real WebSocket client speaking the Foxglove WebSocket protocol
(``websockets``; the protobuf messages decoded with the schemas the server advertises):

- the channels are advertised, a subscription gets messages; the joint angles are those of
  ``/spine/joint_states`` with the same stamp, and the frame transforms put the top of the
  spine where MuJoCo's kinematics of the chain model puts it for those angles;
- a client that sends garbage and drops its connection changes nothing: the viewer, the graph
  and the next client carry on;
- a viewer without a graph serves anyway and says that it waits.
"""

from __future__ import annotations

import base64
import contextlib
import json
import math
import re
import struct
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mujoco
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import RosHarness, domain_id_for, interrupt, isolated_environment, poll_until
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from websockets.sync.client import ClientConnection, connect

from spine_control.core.params import load_spine_params
from spine_control.core.resources import urdf_path
from spine_control.launch.config import GraphConfig
from spine_control.launch.graph import SpineGraph
from spine_control.launch.probe import GraphProbe
from spine_sim.chain_model import build_mjcf

DOMAIN_ID = domain_id_for(__file__)
ALONE_DOMAIN_ID = domain_id_for(__file__ + '.alone')
NS = '/spine'
SUBPROTOCOL = 'foxglove.sdk.v1'
WANTED = (f'{NS}/joint_states', f'{NS}/joint_reference', f'{NS}/tracking',
          f'{NS}/joint_torque_command', f'{NS}/coil_current_command', f'{NS}/coil_currents',
          '/tf', f'{NS}/robot_description', f'{NS}/diagnostics')
SWING = [math.radians(3.0), 1.0, 0.0, 0.0]
RECORD_QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
URL_PATTERN = re.compile(r'serving /spine/\* on (ws://127\.0\.0\.1:\d+)')


class FoxgloveClient:
    """A minimal Foxglove WebSocket protocol client (JSON control messages, binary
    ``messageData`` frames: opcode 1, uint32 subscription id, uint64 log time, payload)."""

    def __init__(self, url: str) -> None:
        self._stack = contextlib.ExitStack()
        self.ws: ClientConnection = self._stack.enter_context(
            connect(url, subprotocols=[SUBPROTOCOL], open_timeout=10))
        assert self.ws.subprotocol == SUBPROTOCOL
        self.channels: dict[str, dict[str, Any]] = {}
        self.server_info: dict[str, Any] | None = None
        self.statuses: list[dict[str, Any]] = []
        self.messages: dict[str, list[tuple[int, Any]]] = {}
        self._topic_of_subscription: dict[int, str] = {}
        self._decoders: dict[str, Any] = {}

    def pump(self, timeout_s: float = 0.01) -> None:
        """Handle what arrived within ``timeout_s`` (at most one frame)."""
        try:
            frame = self.ws.recv(timeout=timeout_s)
        except TimeoutError:
            return
        if isinstance(frame, str):
            message = json.loads(frame)
            if message['op'] == 'serverInfo':
                self.server_info = message
            elif message['op'] == 'advertise':
                for channel in message['channels']:
                    self.channels[channel['topic']] = channel
            elif message['op'] == 'status':
                self.statuses.append(message)
            return
        opcode, subscription, log_time = frame[0], *struct.unpack_from('<IQ', frame, 1)
        assert opcode == 1, f'unexpected binary opcode {opcode}'
        topic = self._topic_of_subscription[subscription]
        self.messages.setdefault(topic, []).append((log_time, self.decode(topic, frame[13:])))

    def subscribe(self, topics: tuple[str, ...]) -> None:
        subscriptions = []
        for index, topic in enumerate(topics, start=1):
            subscriptions.append({'id': index, 'channelId': self.channels[topic]['id']})
            self._topic_of_subscription[index] = topic
        self.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': subscriptions}))

    def decode(self, topic: str, payload: bytes) -> Any:
        channel = self.channels[topic]
        if channel['encoding'] == 'json':
            return json.loads(payload)
        assert channel['encoding'] == 'protobuf', channel
        if topic not in self._decoders:
            files = descriptor_pb2.FileDescriptorSet.FromString(
                base64.b64decode(channel['schema']))
            pool = descriptor_pool.DescriptorPool()
            for file in files.file:
                pool.Add(file)
            self._decoders[topic] = message_factory.GetMessageClass(
                pool.FindMessageTypeByName(channel['schemaName']))
        return self._decoders[topic].FromString(payload)

    def close(self) -> None:
        self._stack.close()


def pump_until(client: FoxgloveClient, predicate: Any, timeout_s: float, what: str,
               graph: SpineGraph | None = None, ros: RosHarness | None = None) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, f'timed out waiting for {what}'
        client.pump(0.005)
        if ros is not None:
            ros.executor.spin_once(timeout_sec=0)
        if graph is not None:
            graph.check()


@pytest.fixture(scope='module')
def viewer_graph(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[SpineGraph, str]]:
    """The paced graph at 250 Hz with the viewer (any free port) and robot_description."""
    log_dir = tmp_path_factory.mktemp('viewer_graph')
    config = GraphConfig(domain_id=DOMAIN_ID, rate_hz=250, viewer=True, viewer_port=0,
                         log_dir=log_dir)
    graph = SpineGraph(config, env=isolated_environment(DOMAIN_ID))
    try:
        graph.start()
        probe = GraphProbe(NS, config.nodes, DOMAIN_ID)
        try:
            graph.wait_ready(probe.ready, timeout_s=90.0)
        finally:
            probe.close()
        log = log_dir / 'spine_viewer.log'
        found = poll_until(lambda: log.exists() and URL_PATTERN.search(log.read_text()), 60.0,
                           'the viewer to serve', check=graph.check)
        yield graph, found.group(1)
        graph.check()  # nobody died during the tests
    finally:
        pids = list(graph.group.pids().values())
        graph.stop()
        assert not [pid for pid in pids if _alive(pid)], 'children left running'


def _alive(pid: int) -> bool:
    try:
        Path(f'/proc/{pid}').stat()
    except FileNotFoundError:
        return False
    return True


def quaternion_matrix(q: Any) -> np.ndarray:
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def top_from_transforms(transforms: Any) -> np.ndarray:
    """Compose base_module → … → top_core from a decoded foxglove.FrameTransforms."""
    by_child = {item.child_frame_id: item for item in transforms.transforms}
    position = np.zeros(3)
    frame = 'top_core'
    while frame != 'base_module':
        item = by_child[frame]
        translation = np.array([item.translation.x, item.translation.y, item.translation.z])
        position = quaternion_matrix(item.rotation) @ position + translation
        frame = item.parent_frame_id
    return position


def mujoco_top(angles: list[float]) -> np.ndarray:
    model = mujoco.MjModel.from_xml_string(build_mjcf(load_spine_params()))
    data = mujoco.MjData(model)
    data.qpos[:] = angles
    mujoco.mj_kinematics(model, data)
    return data.xpos[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, 'top_core')].copy()


def ts_ns(timestamp: Any) -> int:
    """A decoded google.protobuf.Timestamp in ns."""
    return int(timestamp.seconds) * 1_000_000_000 + int(timestamp.nanos)


def stamp_ns(stamp: Any) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def test_a_foxglove_client_sees_the_joint_states_and_the_spine_bending(viewer_graph) -> None:
    graph, url = viewer_graph
    with RosHarness(DOMAIN_ID) as ros:
        states = ros.record(JointState, f'{NS}/joint_states', RECORD_QOS)
        motion = ros.publisher(Float64MultiArray, f'{NS}/motion_command')
        ros.wait_for_subscribers(motion, timeout=30.0)
        motion.publish(Float64MultiArray(data=SWING))
        # The probe's joint_states subscription is matched (and, reliable, misses nothing
        # from now on) before the client can see any state to compare.
        ros.spin_until(lambda: len(states) >= 1, 30.0, 'the probe receiving joint_states')
        client = FoxgloveClient(url)
        try:
            pump_until(client, lambda: set(WANTED) <= set(client.channels), 30.0,
                       'the advertised channels', graph, ros)
            assert client.server_info is not None
            assert client.channels['/tf']['schemaName'] == 'foxglove.FrameTransforms'
            assert client.channels[f'{NS}/joint_states']['schemaName'] == 'foxglove.JointStates'
            client.subscribe(WANTED)

            def bent() -> list[Any]:
                # states of a spine that moves (the swing ramps up over its first period)
                return [msg for _, msg in client.messages.get(f'{NS}/joint_states', [])
                        if max(abs(joint.position) for joint in msg.joints) > math.radians(1.0)]

            def with_frames() -> set[int]:
                tf = {ts_ns(item.transforms[0].timestamp) for _, item in
                      client.messages.get('/tf', [])}
                return {ts_ns(msg.timestamp) for msg in bent()} & tf

            pump_until(client, lambda: len(with_frames()) >= 10 and all(
                client.messages.get(topic) for topic in WANTED if topic != f'{NS}/diagnostics'),
                60.0, 'bent joint states and every stream', graph, ros)
            # /diagnostics logs a line per change: each node's first status is one.
            pump_until(client, lambda: client.messages.get(f'{NS}/diagnostics'), 30.0,
                       'a diagnostics log line', graph, ros)
        finally:
            client.close()
        received = bent()
        wanted_stamps = {ts_ns(msg.timestamp) for msg in received}
        by_stamp: dict[int, Any] = {}

        def all_seen() -> bool:
            by_stamp.update({stamp_ns(msg.header.stamp): msg for msg in states.messages})
            return wanted_stamps <= set(by_stamp)

        ros.spin_until(all_seen, 30.0, 'the same states on /spine/joint_states')
    for msg in received:
        ros_msg = by_stamp[ts_ns(msg.timestamp)]
        assert [joint.name for joint in msg.joints] == list(ros_msg.name)
        assert [joint.position for joint in msg.joints] == list(ros_msg.position)
        assert [joint.effort for joint in msg.joints] == list(ros_msg.effort)
    # The frame transforms of those stamps put the top where MuJoCo's kinematics of the
    # chain model put it for the measured angles.
    transforms = {ts_ns(item.transforms[0].timestamp): item
                  for _, item in client.messages['/tf']}
    checked = 0
    for stamp in wanted_stamps & set(transforms):
        angles = list(by_stamp[stamp].position)
        top = top_from_transforms(transforms[stamp])
        np.testing.assert_allclose(top, mujoco_top(angles), atol=1e-12)
        assert abs(top[0]) > 1e-4  # bent: the top is off the vertical
        checked += 1
    assert checked >= 10, checked
    # Tracking = reference − measured; coil currents: ten named values; the URDF is the
    # shipped one (robot_description's, served by the viewer).
    tracking = client.messages[f'{NS}/tracking'][-1][1]
    assert len(tracking['measured_deg']) == 5
    assert tracking['error_rad'] == pytest.approx(
        [r - m for r, m in zip(tracking['reference_rad'], tracking['measured_rad'],
                               strict=True)])
    coils = client.messages[f'{NS}/coil_currents'][-1][1]
    assert coils['names'][:2] == ['j1c1', 'j1c2'] and len(coils['current_a']) == 10
    assert len(client.messages[f'{NS}/coil_current_command'][-1][1]['current_a']) == 10
    assert len(client.messages[f'{NS}/joint_torque_command'][-1][1]['torque_nm']) == 5
    assert client.messages[f'{NS}/robot_description'][-1][1]['data'] == urdf_path().read_text()
    log_line = client.messages[f'{NS}/diagnostics'][0][1]
    assert log_line.name.startswith(f'{NS}/') and log_line.message


def test_garbage_and_a_dropped_client_change_nothing(viewer_graph) -> None:
    graph, url = viewer_graph
    rude = FoxgloveClient(url)
    pump_until(rude, lambda: f'{NS}/joint_states' in rude.channels, 30.0, 'advertise', graph)
    rude.ws.send('this is not json')
    rude.ws.send(json.dumps({'op': 'no such op'}))
    rude.ws.send(json.dumps({'op': 'subscribe', 'subscriptions': [{'id': 1, 'channelId': 99999}]}))
    rude.ws.send(json.dumps({'op': 'subscribe'}))
    rude.ws.send(b'\x99\x00\x01garbage')
    rude.subscribe((f'{NS}/joint_states',))
    pump_until(rude, lambda: rude.statuses and rude.messages.get(f'{NS}/joint_states'), 30.0,
               'status replies and then data still', graph)
    assert any(status['level'] == 2 for status in rude.statuses)  # errors, to that client
    rude.ws.socket.close()  # gone without a close handshake
    with RosHarness(DOMAIN_ID) as ros:
        states = ros.record(JointState, f'{NS}/joint_states', RECORD_QOS)
        polite = FoxgloveClient(url)
        try:
            pump_until(polite, lambda: set(WANTED) <= set(polite.channels), 30.0, 'advertise',
                       graph, ros)
            polite.subscribe((f'{NS}/joint_states', '/tf'))
            pump_until(polite, lambda: len(polite.messages.get(f'{NS}/joint_states', [])) >= 20
                       and polite.messages.get('/tf'), 30.0, 'data for the next client',
                       graph, ros)
        finally:
            polite.close()
        ros.spin_until(lambda: len(states) >= 100, 30.0, 'the graph still publishing')
    graph.check()


def test_a_viewer_without_a_graph_waits_and_says_so(tmp_path: Path) -> None:
    log = tmp_path / 'spine_viewer.log'
    with log.open('w') as handle:
        process = subprocess.Popen(
            [sys.executable, '-m', 'spine_control.nodes.spine_viewer', '--ros-args', '-r',
             f'__ns:={NS}', '-p', 'port:=0', '-p', 'wait_notice_s:=0.5'],
            stdout=handle, stderr=subprocess.STDOUT, env=isolated_environment(ALONE_DOMAIN_ID))
    try:
        def running() -> None:
            assert process.poll() is None, log.read_text()

        found = poll_until(lambda: URL_PATTERN.search(log.read_text()), 60.0, 'the server',
                           check=running)
        poll_until(lambda: log.read_text().count('waiting for /spine/joint_states') >= 2, 30.0,
                   'two waiting notices', check=running)
        client = FoxgloveClient(found.group(1))
        try:
            pump_until(client, lambda: set(WANTED) <= set(client.channels), 30.0, 'advertise')
            client.subscribe((f'{NS}/robot_description',))
            # Its own URDF (from the model file) until the graph's arrives.
            pump_until(client, lambda: client.messages.get(f'{NS}/robot_description'), 30.0,
                       'the URDF')
            assert not client.messages.get(f'{NS}/joint_states')
        finally:
            client.close()
        running()
    finally:
        code = interrupt(process)
    assert code == 0, log.read_text()
    assert client.messages[f'{NS}/robot_description'][0][1]['data'] == urdf_path().read_text()
