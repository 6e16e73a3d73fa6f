"""bag_recorder and spine_control.recording: bags written, read back by two readers, split,
compressed, recovered after SIGKILL, stamped with sim time; no drops on the 1 kHz graph.

The recorder runs as a subprocess (``python -m spine_control.nodes.bag_recorder``) in this
module's own ROS domain with LOCALHOST discovery and is always stopped (ProcessGroup). The
bags are read with rosbags (``Reader`` + Jazzy typestore) and, independently, with the
``mcap`` package and its ROS 2 decoder.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zstandard
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from ros_harness import RosHarness, domain_id_for, isolated_environment
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from spine_control.launch.process_group import ProcessGroup
from spine_control.nodes.bag_recorder import adapted_qos, to_bag_qos
from spine_control.recording.metadata import make_qos, qos_time, read_metadata
from spine_control.recording.recovery import recover_bag
from spine_control.recording.writer import BagWriter

DOMAIN_ID = domain_id_for(__file__)
ROOT = Path(__file__).resolve().parent.parent
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
STATES = '/spine/joint_states'
CURRENTS = '/spine/coil_currents'
TORQUES = '/spine/joint_torque_command'
COMMANDS = '/spine/coil_current_command'
LATENCY = '/spine/loop_latency'
DIAGNOSTICS = '/diagnostics'
PROBE_STATUS = 'recorder_test_status'
LATCHED_QOS = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""QoS of the test's state and current publishers: a recorder that matches late still gets
every message (it adapts to transient local), and a burst never overruns the writer's
history — so any loss is the recorder's."""


ROS_PROBE_NAME = 'bag_test_probe'
"""Name of the :class:`RosHarness` probe node of the shared ``ros`` fixture (conftest)."""


@pytest.fixture
def group(tmp_path: Path) -> Iterator[ProcessGroup]:
    with ProcessGroup(isolated_environment(DOMAIN_ID) | {'PYTHONUNBUFFERED': '1'},
                      log_dir=tmp_path / 'logs', interrupt_timeout_s=20.0) as processes:
        yield processes


def start_recorder(group: ProcessGroup, bag: Path, *args: str) -> None:
    group.start('bag_recorder', [sys.executable, '-m', 'spine_control.nodes.bag_recorder',
                                 '-o', str(bag), *args])


# --------------------------------------------------------------------------- publishing


def joint_state(index: int) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + index // 1000, (index % 1000) * 10**6
    msg.name = [f'joint_{j}' for j in range(1, 6)]
    msg.position = [index * 1e-3 + j * 0.1 for j in range(5)]
    msg.velocity = [-index * 1e-4 - j for j in range(5)]
    msg.effort = [0.5 * j + index for j in range(5)]
    return msg


def currents(index: int) -> Float64MultiArray:
    return Float64MultiArray(data=[index + k / 16.0 for k in range(10)])


def diagnostic(index: int) -> DiagnosticArray:
    status = DiagnosticStatus(level=DiagnosticStatus.WARN, name=PROBE_STATUS,
                              message=f'message {index}', hardware_id='test',
                              values=[KeyValue(key='index', value=str(index))])
    return DiagnosticArray(status=[status])


class Publishers:
    """The probe's three publishers and the indices of what they published per topic."""

    def __init__(self, ros: RosHarness) -> None:
        self.ros = ros
        self.states = ros.publisher(JointState, STATES, LATCHED_QOS)
        self.currents = ros.publisher(Float64MultiArray, CURRENTS, LATCHED_QOS)
        self.diagnostics = ros.publisher(DiagnosticArray, DIAGNOSTICS)
        self.sent: dict[str, list[int]] = {STATES: [], CURRENTS: [], DIAGNOSTICS: []}

    def wait_for_recorder(self, timeout: float = 20.0) -> None:
        for publisher in (self.states, self.currents, self.diagnostics):
            self.ros.wait_for_subscribers(publisher, timeout=timeout)
        # Volatile /diagnostics: matched on our side does not yet mean matched on the
        # recorder's side (discovery is not symmetric); give it time.
        self.ros.spin_for(1.0)

    def publish(self, count: int, start: int = 0, diagnostics_every: int = 10) -> None:
        for index in range(start, start + count):
            for topic, publisher, msg in ((STATES, self.states, joint_state(index)),
                                          (CURRENTS, self.currents, currents(index))):
                publisher.publish(msg)
                self.sent[topic].append(index)
            if index % diagnostics_every == 0:
                self.diagnostics.publish(diagnostic(index))
                self.sent[DIAGNOSTICS].append(index)
            if index % 20 == 0:
                self.ros.spin_for(0.002)


def stop_recorder(group: ProcessGroup) -> str:
    code = group.stop('bag_recorder')
    log = group['bag_recorder'].log_tail(60)
    assert code == 0, f'recorder exit code {code}:\n{log}'
    return log


# --------------------------------------------------------------------------- reading


def read_rosbags(bag: Path) -> dict[str, list[tuple[int, bytes, Any]]]:
    """Every message by topic: (timestamp, raw bytes, deserialized) via rosbags."""
    out: dict[str, list[tuple[int, bytes, Any]]] = {}
    with Reader(bag) as reader:
        for connection, timestamp, data in reader.messages():
            msg = TYPESTORE.deserialize_cdr(data, connection.msgtype)
            out.setdefault(connection.topic, []).append((timestamp, bytes(data), msg))
    return out


def read_mcap(files: list[Path]) -> dict[str, list[tuple[int, Any]]]:
    """Every message by topic: (log time, decoded) via the mcap package's ROS 2 decoder."""
    out: dict[str, list[tuple[int, Any]]] = {}
    for path in files:
        with path.open('rb') as stream:
            reader = make_reader(stream, decoder_factories=[DecoderFactory()])
            assert reader.get_summary() is not None, f'{path}: no MCAP summary'
            for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
                out.setdefault(channel.topic, []).append((message.log_time, decoded))
    return out


def probe_diagnostics(messages: list[Any]) -> list[str]:
    """Messages of the test's own DiagnosticStatus (the recorder publishes /diagnostics too)."""
    return [status.message for msg in messages for status in msg.status
            if status.name == PROBE_STATUS]


def state_fields(msg: Any) -> tuple[Any, ...]:
    """Every field of a JointState (any reader's message class) for exact comparison."""
    return ((msg.header.stamp.sec, msg.header.stamp.nanosec), msg.header.frame_id,
            list(msg.name), list(msg.position), list(msg.velocity), list(msg.effort))


def assert_matches_published(bag: Path, sent: dict[str, list[int]],
                             files: list[Path] | None = None) -> None:
    """Both readers return exactly the published messages, in order, field by field."""
    by_rosbags = read_rosbags(bag)
    assert sent[STATES] == list(range(len(sent[STATES])))
    count = len(sent[STATES])
    expected_states = [state_fields(joint_state(i)) for i in range(count)]
    assert [state_fields(msg) for _, _, msg in by_rosbags[STATES]] == expected_states
    assert [list(msg.data) for _, _, msg in by_rosbags[CURRENTS]] == [
        currents(i).data.tolist() for i in range(count)]
    expected_diag = [f'message {i}' for i in sent[DIAGNOSTICS]]
    assert probe_diagnostics([msg for _, _, msg in by_rosbags[DIAGNOSTICS]]) == expected_diag

    if files is None:
        files = [bag / name for name in read_metadata(bag)['relative_file_paths']]
    by_mcap = read_mcap(files)
    assert [state_fields(msg) for _, msg in by_mcap[STATES]] == expected_states
    assert [list(msg.data) for _, msg in by_mcap[CURRENTS]] == [
        currents(i).data.tolist() for i in range(count)]
    assert probe_diagnostics([msg for _, msg in by_mcap[DIAGNOSTICS]]) == expected_diag
    # Same stamps from both readers.
    assert [t for t, _, _ in by_rosbags[STATES]] == sorted(t for t, _ in by_mcap[STATES])


# --------------------------------------------------------------------------- tests: ROS-free


def test_adapted_qos_follows_the_publishers() -> None:
    reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    best_effort = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    assert adapted_qos([reliable], 1000).reliability == ReliabilityPolicy.RELIABLE
    assert adapted_qos([reliable, best_effort], 1000).reliability == (
        ReliabilityPolicy.BEST_EFFORT)
    assert adapted_qos([latched], 5).durability == DurabilityPolicy.TRANSIENT_LOCAL
    assert adapted_qos([latched, reliable], 5).durability == DurabilityPolicy.VOLATILE
    assert adapted_qos([reliable], 1000).depth == 1000
    qos = to_bag_qos(latched)
    assert (qos.reliability.name, qos.durability.name, qos.depth) == (
        'RELIABLE', 'TRANSIENT_LOCAL', 1)
    assert (qos.deadline.sec, qos.deadline.nsec) == (0, 0)  # default = unspecified
    assert tuple(qos_time(2**63 - 1)) == (9223372036, 854775807)  # rmw's infinite


def test_bag_writer_splits_by_duration_into_one_bag(tmp_path: Path) -> None:
    bag = tmp_path / 'run'
    writer = BagWriter(bag, max_bag_duration_ns=1_000_000_000)
    topic = writer.add_topic(STATES, 'sensor_msgs/msg/JointState', [make_qos(depth=10)])
    payloads = [serialize_message(joint_state(i)) for i in range(35)]
    for index, data in enumerate(payloads):  # 10 Hz for 3.5 s
        writer.write(topic, 5_000_000_000 + index * 100_000_000, data)
    summary = writer.close()
    metadata = read_metadata(bag)
    assert metadata['relative_file_paths'] == ['run_0.mcap', 'run_1.mcap', 'run_2.mcap',
                                               'run_3.mcap']
    assert [item['message_count'] for item in metadata['files']] == [10, 10, 10, 5]
    assert metadata['message_count'] == 35 == summary.message_count
    assert metadata['starting_time']['nanoseconds_since_epoch'] == 5_000_000_000
    assert metadata['duration']['nanoseconds'] == 3_400_000_000
    assert not list(bag.glob('.*')), 'per-file metadata left behind'
    assert [raw for _, raw, _ in read_rosbags(bag)[STATES]] == payloads


# --------------------------------------------------------------------------- tests: recorder


def test_recorded_bag_matches_the_published_messages(ros: RosHarness, group: ProcessGroup,
                                                     tmp_path: Path) -> None:
    bag = tmp_path / 'bag'
    start_recorder(group, bag)
    publishers = Publishers(ros)
    delivered: list[bytes] = []  # what the middleware delivers to any raw subscriber
    ros.probe.create_subscription(JointState, STATES, delivered.append, LATCHED_QOS, raw=True)
    publishers.wait_for_recorder()
    publishers.publish(300)
    ros.spin_until(lambda: len(delivered) >= 300)
    ros.spin_for(0.5)
    log = stop_recorder(group)

    metadata = read_metadata(bag)
    assert metadata['version'] == 9
    assert metadata['storage_identifier'] == 'mcap'
    assert metadata['relative_file_paths'] == ['bag_0.mcap']
    topics = {item['topic_metadata']['name']: item for item in
              metadata['topics_with_message_count']}
    assert topics[STATES]['message_count'] == 300
    assert topics[CURRENTS]['message_count'] == 300
    assert topics[STATES]['topic_metadata']['type'] == 'sensor_msgs/msg/JointState'
    assert topics[STATES]['topic_metadata']['type_description_hash'].startswith('RIHS01_')
    offered = topics[STATES]['topic_metadata']['offered_qos_profiles']
    assert len(offered) == 1
    assert offered[0]['reliability'] == 'reliable'
    assert offered[0]['durability'] == 'transient_local'
    assert set(offered[0]) == {'history', 'depth', 'reliability', 'durability', 'deadline',
                               'lifespan', 'liveliness', 'liveliness_lease_duration',
                               'avoid_ros_namespace_conventions'}
    assert metadata['message_count'] == sum(item['message_count'] for item in topics.values())
    assert json.loads(metadata['custom_data']['bag_recorder.lost_by_sequence'])[STATES] == 0
    assert '300 written' in log and STATES in log
    assert_matches_published(bag, publishers.sent)
    # Byte for byte what the middleware delivered (CDR padding included): no re-encoding.
    assert [raw for _, raw, _ in read_rosbags(bag)[STATES]] == delivered
    # Stamps are receive times on the (system) clock: recent and increasing per topic.
    stamps = [t for t, _, _ in read_rosbags(bag)[STATES]]
    assert stamps == sorted(stamps)
    assert abs(stamps[-1] / 1e9 - time.time()) < 60.0


def test_split_by_size_gives_several_readable_files(ros: RosHarness, group: ProcessGroup,
                                                    tmp_path: Path) -> None:
    bag = tmp_path / 'split'
    start_recorder(group, bag, '--max-bag-size', '40000', '--ros-args', '-p',
                   'chunk_interval_s:=0.05')
    publishers = Publishers(ros)
    publishers.wait_for_recorder()
    publishers.publish(1500)
    ros.spin_for(0.5)
    stop_recorder(group)
    metadata = read_metadata(bag)
    files = metadata['relative_file_paths']
    assert len(files) >= 3, files
    assert files == [f'split_{index}.mcap' for index in range(len(files))]
    assert sorted(path.name for path in bag.glob('*.mcap')) == sorted(files)
    assert sum(item['message_count'] for item in metadata['files']) == metadata['message_count']
    for name in files:  # every file is a complete MCAP on its own
        with (bag / name).open('rb') as stream:
            assert make_reader(stream).get_summary() is not None
    assert_matches_published(bag, publishers.sent)


@pytest.mark.parametrize('options', [
    ('--compression-mode', 'file', '--compression-format', 'zstd'),
    ('--compression-mode', 'message', '--compression-format', 'zstd'),
    ('--storage-preset-profile', 'zstd_fast'),
], ids=['file', 'message', 'chunks'])
def test_zstd_compressed_bags_are_readable(ros: RosHarness, group: ProcessGroup,
                                           tmp_path: Path, options: tuple[str, ...]) -> None:
    bag = tmp_path / 'zstd'
    start_recorder(group, bag, *options)
    publishers = Publishers(ros)
    publishers.wait_for_recorder()
    publishers.publish(200)
    ros.spin_for(0.5)
    stop_recorder(group)
    metadata = read_metadata(bag)
    mode = options[1] if options[0] == '--compression-mode' else ''
    assert metadata['compression_mode'] == mode
    assert metadata['compression_format'] == ('zstd' if mode else '')
    by_rosbags = read_rosbags(bag)
    assert [state_fields(msg) for _, _, msg in by_rosbags[STATES]] == [
        state_fields(joint_state(i)) for i in publishers.sent[STATES]]
    if mode == 'file':
        assert metadata['relative_file_paths'] == ['zstd_0.mcap.zstd']
        plain = tmp_path / 'zstd_0.mcap'
        plain.write_bytes(zstandard.ZstdDecompressor().stream_reader(
            (bag / 'zstd_0.mcap.zstd').open('rb')).read())
        assert_matches_published(bag, publishers.sent, files=[plain])
    elif mode == 'message':
        with (bag / 'zstd_0.mcap').open('rb') as stream:
            raw = [zstandard.ZstdDecompressor().decompress(message.data)
                   for _, channel, message in make_reader(stream).iter_messages()
                   if channel.topic == STATES]
        assert [state_fields(TYPESTORE.deserialize_cdr(data, 'sensor_msgs/msg/JointState'))
                for data in raw] == [state_fields(joint_state(i)) for i in publishers.sent[STATES]]
        assert raw == [data for _, data, _ in by_rosbags[STATES]]
    else:
        with (bag / 'zstd_0.mcap').open('rb') as stream:
            summary = make_reader(stream).get_summary()
        assert summary is not None
        assert {index.compression for index in summary.chunk_indexes} == {'zstd'}
        assert_matches_published(bag, publishers.sent)


def test_killed_recorder_bag_is_recovered_up_to_the_last_chunk(
        ros: RosHarness, group: ProcessGroup, tmp_path: Path) -> None:
    bag = tmp_path / 'crash'
    start_recorder(group, bag, '--ros-args', '-p', 'chunk_interval_s:=0.2')
    publishers = Publishers(ros)
    publishers.wait_for_recorder()
    publishers.publish(300)
    ros.spin_for(1.5)  # the writer thread flushes the chunk while idle
    publishers.publish(50, start=300)
    group.signal('bag_recorder', signal.SIGKILL)
    group['bag_recorder'].process.wait(timeout=10)
    assert not (bag / 'metadata.yaml').exists()
    with (bag / 'crash_0.mcap').open('rb') as stream, pytest.raises(McapError):
        make_reader(stream).get_summary()  # no summary/footer: not readable as is

    reports = recover_bag(bag)
    assert [(report.path, report.complete) for report in reports] == [('crash_0.mcap', False)]
    assert (bag / 'crash_0.mcap.damaged').exists()
    metadata = read_metadata(bag)
    assert metadata['relative_file_paths'] == ['crash_0.mcap']
    by_rosbags = read_rosbags(bag)
    recovered = [state_fields(msg) for _, _, msg in by_rosbags[STATES]]
    assert 300 <= len(recovered) <= 350
    assert recovered == [state_fields(joint_state(i)) for i in range(len(recovered))]
    by_mcap = read_mcap([bag / 'crash_0.mcap'])
    assert [list(msg.position) for _, msg in by_mcap[STATES]] == [
        list(joint_state(i).position) for i in range(len(recovered))]
    topics = {item['topic_metadata']['name']: item for item in
              metadata['topics_with_message_count']}
    assert topics[STATES]['message_count'] == len(recovered)
    assert topics[STATES]['topic_metadata']['offered_qos_profiles'][0]['reliability'] == (
        'reliable')
    # The command line does the same on a second copy of nothing to do: files are complete.
    result = subprocess.run([sys.executable, '-m', 'spine_control.recording', 'recover',
                             str(bag)], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert 'crash_0.mcap: ' in result.stdout and 'complete' in result.stdout


def test_command_topics_and_the_latched_latency_are_recorded_as_published(
        ros: RosHarness, group: ProcessGroup, tmp_path: Path) -> None:
    """The control-path contract: JointState commands (stamps, look-up angles, efforts) and
    the plant's transient-local ``loop_latency``, whose value published before the recorder
    started is recorded too (a transient-local subscription gets it). A topic with a
    subscriber of another type (a node still on the old Float64MultiArray commands, or ahead
    of them) is recorded with its publisher's type."""
    from std_msgs.msg import Float64

    from spine_control.nodes.common import CONTROL_QOS, JOINT_NAMES, LATENCY_QOS
    from spine_control.recording.reader import deserialize

    latency = ros.publisher(Float64, LATENCY, LATENCY_QOS)
    latency.publish(Float64(data=0.003))  # before the recorder exists
    torques = ros.publisher(JointState, TORQUES, CONTROL_QOS)
    legacy = ros.publisher(Float64MultiArray, COMMANDS, CONTROL_QOS)
    with RosHarness(DOMAIN_ID, probe_name='new_type_listener') as other:
        other.probe.create_subscription(JointState, COMMANDS, lambda _msg: None, CONTROL_QOS)
        # Sorted as rclpy lists them: the subscriber's type first.
        ros.spin_until(lambda: dict(ros.probe.get_topic_names_and_types()).get(COMMANDS) == [
            'sensor_msgs/msg/JointState', 'std_msgs/msg/Float64MultiArray'], 10.0,
            f'both types on {COMMANDS}')
        bag = tmp_path / 'contract'
        start_recorder(group, bag)
        for publisher in (latency, torques, legacy):
            ros.wait_for_subscribers(publisher, timeout=20.0)
        ros.spin_for(1.0)
        sent = []
        for index in range(50):
            msg = JointState(name=list(JOINT_NAMES), position=[0.01 * index + j for j in range(5)],
                             effort=[0.1 * j - 0.01 * index for j in range(5)])
            msg.header.stamp.sec, msg.header.stamp.nanosec = 7, index * 1_000_000
            torques.publish(msg)
            legacy.publish(Float64MultiArray(data=[index + k / 8 for k in range(10)]))
            sent.append(msg)
        latency.publish(Float64(data=0.004))
        ros.spin_for(0.5)
        stop_recorder(group)

    metadata = read_metadata(bag)
    topics = {item['topic_metadata']['name']: item for item in
              metadata['topics_with_message_count']}
    assert topics[TORQUES]['topic_metadata']['type'] == 'sensor_msgs/msg/JointState'
    assert topics[COMMANDS]['topic_metadata']['type'] == 'std_msgs/msg/Float64MultiArray'
    assert topics[LATENCY]['topic_metadata']['type'] == 'std_msgs/msg/Float64'
    # (Discovery does not carry the history depth: rmw reports 0, as in ros2 bag record's.)
    [offered] = topics[LATENCY]['topic_metadata']['offered_qos_profiles']
    assert (offered['durability'], offered['reliability']) == ('transient_local', 'reliable')
    recorded: dict[str, list[Any]] = {}
    with Reader(bag) as reader:
        for connection, _, data in reader.messages():
            recorded.setdefault(connection.topic, []).append(
                deserialize(TYPESTORE, data, connection.msgtype))
    assert [msg.data for msg in recorded[LATENCY]] == [0.003, 0.004]
    assert [state_fields(msg) for msg in recorded[TORQUES]] == [
        state_fields(msg) for msg in sent]
    assert [list(msg.data) for msg in recorded[COMMANDS]] == [
        [index + k / 8 for k in range(10)] for index in range(50)]
    by_mcap = read_mcap([bag / name for name in metadata['relative_file_paths']])
    assert [state_fields(msg) for _, msg in by_mcap[TORQUES]] == [
        state_fields(msg) for msg in sent]
    assert [msg.data for _, msg in by_mcap[LATENCY]] == [0.003, 0.004]


def test_use_sim_time_stamps_follow_clock(ros: RosHarness, group: ProcessGroup,
                                          tmp_path: Path) -> None:
    bag = tmp_path / 'sim'
    clock = ros.publisher(Clock, '/clock')
    start_recorder(group, bag, STATES, '--use-sim-time')
    states = ros.publisher(JointState, STATES, LATCHED_QOS)
    ros.wait_for_subscribers(clock, timeout=20.0)
    ros.wait_for_subscribers(states, timeout=20.0)
    sim_ns = 5000 * 10**9

    def tick(ns: int) -> None:
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(ns, 10**9)
        clock.publish(msg)

    for _ in range(20):  # let the recorder's time source take the clock
        tick(sim_ns)
        ros.spin_for(0.02)
    clock_values = []
    for index in range(100):
        sim_ns += 10_000_000
        tick(sim_ns)
        clock_values.append(sim_ns)
        ros.spin_for(0.01)
        states.publish(joint_state(index))
    ros.spin_for(0.5)
    stop_recorder(group)
    stamps = [t for t, _, _ in read_rosbags(bag)[STATES]]
    assert len(stamps) == 100
    assert all(5000 * 10**9 <= t <= clock_values[-1] for t in stamps), stamps[:3]
    assert stamps == sorted(stamps)
    # Stamps are clock values that were published (sim time, not wall time), the one of
    # each state's tick give or take the ordering of the two subscriptions in the recorder.
    assert set(stamps) <= set(clock_values) | {5000 * 10**9}
    assert all(abs(t - c) <= 30_000_000 for t, c in zip(stamps, clock_values, strict=True))


def test_whole_graph_at_1khz_recorded_without_missing_joint_states(tmp_path: Path) -> None:
    """Short version of tools/benchmark_recorder.py: nothing lost on any topic. Lockstep, so
    the plant never skips a step and stamp continuity is exact (a paced plant on a busy
    machine skips steps, which are never published and are no recorder loss)."""
    result = subprocess.run(
        [sys.executable, str(ROOT / 'tools' / 'benchmark_recorder.py'), '--mode', 'lockstep',
         '--duration', '2',
         '--output', str(tmp_path / 'bench'), '--json', str(tmp_path / 'bench.json'),
         '--domain-id', str(1 + (DOMAIN_ID + 40) % 80)],
        capture_output=True, text=True, timeout=240)
    assert (tmp_path / 'bench.json').exists(), result.stdout + result.stderr
    figures = json.loads((tmp_path / 'bench.json').read_text())
    by_topic = {item['topic']: item for item in figures['topics']}
    states = by_topic[STATES]
    assert states['messages'] > 1000
    assert states['missing_by_stamp'] == 0
    for topic, item in by_topic.items():
        assert item['received'] == item['messages'], topic
        if item['lost_by_sequence'] is not None:
            assert item['lost_by_sequence'] == 0, topic
    assert result.returncode == 0, result.stdout + result.stderr
