"""bag_recorder: ``ros2 bag record`` for machines without rosbag2 (README, 'The node graph').

Writes a rosbag2 bag — MCAP storage, ``metadata.yaml`` version 9 (Jazzy), the offered QoS
profiles of every recorded topic — through :class:`spine_control.recording.writer.BagWriter`
(the ``rosbags`` library). ``ros2 bag info`` / ``ros2 bag play``, Foxglove, rosbags and the
``mcap`` package read it.

- Topics: the positional list, or by default every topic under ``/spine/`` plus
  ``/diagnostics``, or ``--all`` (every non-hidden topic). The graph is polled every
  ``discovery_period_s`` (1 s), so topics that appear later are picked up.
- A topic is recorded with its publishers' type (a subscriber of another type on the same
  topic does not change it) once it has a publisher.
- Subscription QoS adapts to the publishers like rosbag2: reliable if every publisher is
  reliable, else best effort; transient local if every publisher is (e.g. ``loop_latency``:
  the latched newest value is recorded too), else volatile; keep-last with a deep queue
  (``queue_depth``, 10000) so bursts are not lost.
- Messages arrive RAW (serialized CDR, ``raw=True``) and are written byte for byte; the
  stamp of each is its receive time on the node clock (``use_sim_time`` → sim time).
- Hot path: each subscription callback only appends ``(topic, stamp, bytes)`` to a queue; a
  writer thread drains it into the bag. Received/written counts per topic and the queue's
  high-water mark are on ``/diagnostics``.
- Gaps (:mod:`spine_control.core.gaps`): a topic that has streamed (10 messages) and then
  stays silent for more than ``gap_threshold_s`` (0.5 s, steady clock) has a gap — a cut
  network link, a stopped publisher. A running gap turns ``/diagnostics`` WARN naming the
  topic; gaps per topic, the longest and their total are on ``/diagnostics``, in the summary
  and in metadata.yaml ``custom_data``. What was received is kept.
- Ctrl-C / SIGTERM: the queue is drained, the bag closed (metadata.yaml written) and the
  messages per topic printed. A killed recorder leaves unfinished ``.mcap`` files readable up
  to the last flushed chunk (flushed every ``chunk_interval_s``); repair with
  ``bag_recorder --recover BAG`` (= ``python -m spine_control.recording recover BAG``).
"""

from __future__ import annotations

import argparse
import importlib
import queue
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from spine_control.core.gaps import GapDetector
from spine_control.core.parameter_spec import RCLPY_PARAMETERS, render_help
from spine_control.nodes.executors import (
    ShutdownRequest,
    create_executor,
    shutdown_executor,
    spin_until_shutdown,
)
from spine_control.nodes.health import Diagnostics, steady_clock
from spine_control.nodes.parameter_tables import BAG_RECORDER
from spine_control.nodes.parameters import ParameterError, declare_table
from spine_control.recording.metadata import COMPRESSION_MODES, BagSummary, RecordingError, make_qos
from spine_control.recording.writer import BagWriter

NODE_NAME = 'bag_recorder'
DEFAULT_NAMESPACE_PREFIX = '/spine/'
DEFAULT_EXTRA_TOPICS = ('/diagnostics',)
STORAGE_PRESETS = ('none', 'fastwrite', 'zstd_fast', 'zstd_small')
"""rosbag2's MCAP presets; the zstd ones select MCAP chunk compression."""
_STOP = (-1, 0, b'')


@dataclass(frozen=True)
class RecordedTopic:
    """A subscribed topic: its index in the bag, name, type and the QoS it was offered."""

    index: int
    name: str
    msgtype: str
    offered_qos: tuple[QoSProfile, ...]
    subscription_qos: QoSProfile


def message_class(msgtype: str) -> Any:
    """The Python class of ``pkg/msg/Name`` (imported from the installed interfaces)."""
    package, kind, name = msgtype.split('/')
    return getattr(importlib.import_module(f'{package}.{kind}'), name)


def adapted_qos(offered: Sequence[QoSProfile], depth: int) -> QoSProfile:
    """rosbag2's adaptive subscription QoS for the publishers' offered profiles.

    Reliable when every publisher is reliable (else best effort, which matches all);
    transient local when every publisher is (else volatile); keep-last ``depth``.
    """
    reliable = bool(offered) and all(
        item.reliability == ReliabilityPolicy.RELIABLE for item in offered)
    latched = bool(offered) and all(
        item.durability == DurabilityPolicy.TRANSIENT_LOCAL for item in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST,
        depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE,
    )


def to_bag_qos(profile: QoSProfile) -> Any:
    """An rclpy QoSProfile as the rosbags Qos written to metadata.yaml and the MCAP channel."""
    return make_qos(
        history=profile.history.name,
        depth=profile.depth,
        reliability=profile.reliability.name,
        durability=profile.durability.name,
        liveliness=profile.liveliness.name,
        deadline_ns=profile.deadline.nanoseconds,
        lifespan_ns=profile.lifespan.nanoseconds,
        liveliness_lease_duration_ns=profile.liveliness_lease_duration.nanoseconds,
        avoid_ros_namespace_conventions=profile.avoid_ros_namespace_conventions,
    )


def default_output() -> str:
    """rosbag2's default bag name: ``rosbag2_YYYY_MM_DD-HH_MM_SS`` in the working directory."""
    return datetime.now().strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


class BagRecorderNode(Node):
    """Records topics into a rosbag2 (MCAP) bag; see the module docstring.

    Parameters (read at start): :data:`~spine_control.nodes.parameter_tables.BAG_RECORDER`.
    """

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        topics = declare_table(self, BAG_RECORDER)['topics']
        value = self.get_parameter
        self._output = Path(value('output').value or default_output())
        self._wanted = [self.resolve_topic_name(name) for name in (topics or []) if name]
        self._all = bool(value('all_topics').value)
        self._depth = int(value('queue_depth').value)
        mode = value('compression_mode').value
        if mode not in COMPRESSION_MODES:
            raise ParameterError(f'compression_mode: expected one of {COMPRESSION_MODES}, '
                                 f'got {mode!r}')
        preset = value('storage_preset_profile').value
        if preset not in STORAGE_PRESETS:
            raise ParameterError(f'storage_preset_profile: expected one of {STORAGE_PRESETS}, '
                                 f'got {preset!r}')
        try:
            self._bag = BagWriter(
                self._output,
                max_bag_duration_ns=int(value('max_bag_duration_s').value * 1e9),
                max_bag_size=int(value('max_bag_size').value),
                compression_mode=mode,
                compression_format=value('compression_format').value,
                storage_compression=preset.startswith('zstd'),
                chunk_interval_ns=int(value('chunk_interval_s').value * 1e9),
            )
        except RecordingError as error:
            raise ParameterError(str(error)) from None
        self._chunk_interval_s = float(value('chunk_interval_s').value)

        self._topics: list[RecordedTopic] = []
        self._by_name: dict[str, RecordedTopic] = {}
        self._received: list[int] = []
        self._written: list[int] = []
        self._lost: list[int] = []
        self._last_sequence: list[int] = []
        self._single_publisher: list[bool] = []
        self._gap_threshold_s = float(value('gap_threshold_s').value)
        self._gaps: list[GapDetector] = []
        self._warned: set[str] = set()
        self._queue: queue.SimpleQueue[tuple[int, int, bytes]] = queue.SimpleQueue()
        self._high_water = 0
        self._error = ''
        self._closed = False
        self._clock = self.get_clock()
        self._writer_thread = threading.Thread(target=self._drain, name='bag_writer',
                                               daemon=True)
        self._writer_thread.start()
        self._diagnostics = Diagnostics(self, refresh=self._refresh_diagnostics)
        period = float(value('discovery_period_s').value)
        self._discovery = self.create_timer(period, self.discover, clock=steady_clock())
        self.discover()
        self.get_logger().info(
            f'recording to {self._output} ('
            + ('all topics' if self._all else ', '.join(self._wanted) if self._wanted
               else f'{DEFAULT_NAMESPACE_PREFIX}* and /diagnostics') + ')')

    # ------------------------------------------------------------------ parameters

    # ------------------------------------------------------------------ discovery

    def _selected(self, name: str) -> bool:
        if self._wanted:
            return name in self._wanted
        if self._all:
            return not any(part.startswith('_') for part in name.split('/'))
        return name.startswith(DEFAULT_NAMESPACE_PREFIX) or name in DEFAULT_EXTRA_TOPICS

    def discover(self) -> None:
        """Subscribe to every selected topic that has publishers and is not recorded yet."""
        if self._closed:
            return
        for name, _ in self.get_topic_names_and_types():
            if name in self._by_name or not self._selected(name):
                continue
            publishers = self.get_publishers_info_by_topic(name)
            if not publishers:
                continue  # only subscribers so far: nothing to learn the type and QoS from
            # The publishers' type, not the topic's: a subscriber of another type (say, a
            # node still on an old message type) adds its type to the topic's list.
            types = sorted({info.topic_type for info in publishers})
            if len(types) != 1 and name not in self._warned:
                self._warned.add(name)
                self.get_logger().warning(f'{name} is published with several types {types}: '
                                          f'recording {types[0]}')
            offered = [info.qos_profile for info in publishers if info.topic_type == types[0]]
            self._subscribe(name, types[0], offered)
        self._check_late_publishers()

    def _subscribe(self, name: str, msgtype: str, offered: list[QoSProfile]) -> None:
        try:
            msg_class = message_class(msgtype)
        except (ImportError, AttributeError, ValueError) as error:
            if name not in self._warned:
                self._warned.add(name)
                self.get_logger().error(f'{name}: cannot import {msgtype} ({error}); skipped')
            return
        qos = adapted_qos(offered, self._depth)
        topic = RecordedTopic(len(self._topics), name, msgtype, tuple(offered), qos)
        # Registered before the subscription exists: the writer thread reads it by index.
        self._topics.append(topic)
        self._received.append(0)
        self._written.append(0)
        self._by_name[name] = topic
        self._lost.append(0)
        self._last_sequence.append(0)
        gaps = GapDetector(self._gap_threshold_s)
        self._gaps.append(gaps)
        note_gap, steady = gaps.note, time.monotonic
        put = self._queue.put
        now = self._clock.now
        received, lost, last_sequence = self._received, self._lost, self._last_sequence
        single_publisher = self._single_publisher
        single_publisher.append(len(offered) == 1)
        index = topic.index

        def accept(data: bytes, info: dict[str, Any]) -> None:
            put((index, now().nanoseconds, data))
            received[index] += 1
            note_gap(steady())
            # Publication sequence numbers count per publisher: with one publisher, a jump
            # means messages lost before they reached us (the first one is a baseline).
            sequence = info.get('publication_sequence_number') or 0
            previous = last_sequence[index]
            if previous and single_publisher[index] and sequence > previous + 1:
                lost[index] += sequence - previous - 1
            last_sequence[index] = sequence

        subscription: Any = None

        def on_message(data: bytes, info: dict[str, Any]) -> None:
            accept(data, info)
            # The executor rebuilds its wait set for every message it hands out, which caps
            # an rclpy node at a few thousand messages per second; a burst is taken here in
            # one go instead (same take call as the executor's, so nothing is reordered).
            handle = subscription.handle if subscription is not None else None
            if handle is None:
                return
            with handle:
                for _ in range(self._depth):
                    taken = handle.take_message(msg_class, True)
                    if taken is None:
                        break
                    accept(*taken)

        subscription = self.create_subscription(msg_class, name, on_message, qos, raw=True)
        self.get_logger().info(
            f'subscribed to {name} [{msgtype}] ({qos.reliability.name.lower()}, '
            f'{qos.durability.name.lower()}, {len(offered)} publisher(s))')

    def _check_late_publishers(self) -> None:
        for topic in self._topics:
            if self._single_publisher[topic.index] and self.count_publishers(topic.name) > 1:
                self._single_publisher[topic.index] = False  # sequence check impossible
            if topic.subscription_qos.reliability != ReliabilityPolicy.RELIABLE:
                continue
            for info in self.get_publishers_info_by_topic(topic.name):
                if (info.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
                        and topic.name not in self._warned):
                    self._warned.add(topic.name)
                    self.get_logger().warning(
                        f'{topic.name}: a best-effort publisher appeared after the reliable '
                        'subscription was made; its messages are not recorded')

    # ------------------------------------------------------------------ writing

    def _drain(self) -> None:
        """Writer thread: move queued messages into the bag until the stop marker."""
        registered: dict[int, int] = {}
        last_flush = time.monotonic()
        get = self._queue.get
        while True:
            try:
                index, stamp, data = get(timeout=0.1)
            except queue.Empty:
                index = -2
            now = time.monotonic()
            if index >= 0 and not self._error:
                depth = self._queue.qsize() + 1
                if depth > self._high_water:
                    self._high_water = depth
                try:
                    if index not in registered:
                        topic = self._topics[index]
                        registered[index] = self._bag.add_topic(
                            topic.name, topic.msgtype,
                            [to_bag_qos(profile) for profile in topic.offered_qos])
                    self._bag.write(registered[index], stamp, data)
                    self._written[index] += 1
                except (RecordingError, OSError, KeyError, ValueError) as error:
                    self._error = f'writing failed: {error}'
                    self.get_logger().error(self._error)
            if index == -1:
                return
            if now - last_flush >= self._chunk_interval_s and not self._error:
                try:
                    self._bag.flush()
                except OSError as error:
                    self._error = f'flush failed: {error}'
                last_flush = now

    def close(self) -> BagSummary:
        """Stop recording: drain the queue, close the bag (writes metadata.yaml)."""
        if not self._closed:
            self._closed = True
            self._queue.put(_STOP)
            self._writer_thread.join()
            self._bag.summary.custom_data.update(self.loss_report())
            if not self._error:
                try:
                    self._bag.close()
                except (RecordingError, OSError) as error:
                    self._error = f'closing failed: {error}'
        return self._bag.summary

    @property
    def output(self) -> Path:
        """The bag directory."""
        return self._output

    @property
    def error(self) -> str:
        """'' while writing works; the reason otherwise."""
        return self._error

    def received_counts(self) -> dict[str, int]:
        """Messages received per topic so far."""
        return {topic.name: self._received[topic.index] for topic in self._topics}

    def written_counts(self) -> dict[str, int]:
        """Messages written to the bag per topic so far."""
        return {topic.name: self._written[topic.index] for topic in self._topics}

    def lost_counts(self) -> dict[str, int | None]:
        """Messages lost per topic before reception, from publication sequence gaps.

        ``None`` for topics with several publishers (sequence numbers count per publisher).
        """
        return {topic.name: self._lost[topic.index] if self._single_publisher[topic.index]
                else None for topic in self._topics}

    def loss_report(self) -> dict[str, str]:
        """The recorder's counts as metadata.yaml ``custom_data`` (JSON strings)."""
        import json

        return {
            'bag_recorder.received': json.dumps(self.received_counts(), sort_keys=True),
            'bag_recorder.lost_by_sequence': json.dumps(self.lost_counts(), sort_keys=True),
            'bag_recorder.queue_high_water': str(self._high_water),
            'bag_recorder.gaps': json.dumps(self.gap_report(), sort_keys=True),
        }

    def gap_report(self) -> dict[str, dict[str, float]]:
        """Per topic with gaps: their ``count``, ``longest_s`` and ``total_s`` (steady s)."""
        return {topic.name: {'count': gaps.count, 'longest_s': round(gaps.longest_s, 3),
                             'total_s': round(gaps.total_s, 3)}
                for topic, gaps in zip(self._topics, self._gaps, strict=True) if gaps.count}

    def format_summary(self, summary: BagSummary) -> str:
        """Files, then messages written / lost (sequence gaps) per topic."""
        lost = self.lost_counts()
        lines = [f'[bag_recorder] closed {summary.path}: {summary.message_count} messages in '
                 f'{len(summary.files)} file(s) ({", ".join(f.path for f in summary.files)}); '
                 f'queue high-water mark {self._high_water}']
        for name, info in summary.topics.items():
            gaps = lost.get(name)
            topic = self._by_name.get(name)
            detector = self._gaps[topic.index] if topic is not None else None
            silences = (f'  {detector.count} gap(s), longest {detector.longest_s:.2f} s'
                        if detector is not None and detector.count else '')
            lines.append(f'  {info.message_count:>9} written  '
                         f'{"n/a" if gaps is None else gaps:>5} lost  {name}{silences}')
        return '\n'.join(lines)

    def destroy_node(self) -> None:
        self.close()
        super().destroy_node()

    # ------------------------------------------------------------------ diagnostics

    def _refresh_diagnostics(self) -> None:
        if self._error:
            level, message = Diagnostics.ERROR, self._error
        elif not self._topics:
            level, message = Diagnostics.WARN, 'no topic to record yet'
        else:
            level, message = Diagnostics.OK, f'recording {len(self._topics)} topic(s)'
        now = time.monotonic()
        silent = [(topic.name, gaps.open_gap_s(now))
                  for topic, gaps in zip(self._topics, self._gaps, strict=True)
                  if gaps.open_gap_s(now) > 0]
        if silent and level == Diagnostics.OK:
            level = Diagnostics.WARN
            message = 'gap: no message for ' + ', '.join(
                f'{seconds:.1f} s on {name}' for name, seconds in silent)
        values: dict[str, Any] = {
            'output': str(self._output),
            'files': self._bag.file_index + (1 if self._bag.current_file else 0),
            'queue_size': self._queue.qsize(),
            'queue_high_water': self._high_water,
            'received_total': sum(self._received),
            'written_total': sum(self._written),
            'gaps_total': sum(gaps.count for gaps in self._gaps),
            'open_gaps': len(silent),
        }
        for topic in self._topics:
            values[f'received {topic.name}'] = self._received[topic.index]
            values[f'written {topic.name}'] = self._written[topic.index]
            lost = self._lost[topic.index] if self._single_publisher[topic.index] else '-'
            values[f'lost {topic.name}'] = lost
            gaps = self._gaps[topic.index]
            values[f'gaps {topic.name}'] = gaps.count
            values[f'longest gap s {topic.name}'] = f'{gaps.longest_s:.3f}'
        self._diagnostics.update(level, message, **values)


# --------------------------------------------------------------------------- command line

HELP = """\
topics: the positional TOPIC list (relative names resolve in the node's namespace), else
  every topic under /spine/ plus /diagnostics, or --all (every non-hidden topic); polled
  every second, so topics that appear later are recorded too.
storage: <OUTPUT>/<OUTPUT>_<n>.mcap (+ .zstd in file compression mode) and metadata.yaml
  (rosbag2 version 9 / Jazzy, storage mcap, offered_qos_profiles per topic). Open it with
  `ros2 bag info OUTPUT`, `ros2 bag play OUTPUT`, Foxglove, rosbags or the mcap package.
stop: Ctrl-C or SIGTERM closes the bag and prints the messages per topic.
crash: a killed recorder leaves files readable up to the last flushed chunk (every
  chunk_interval_s); repair with `bag_recorder --recover OUTPUT`.
publishes /diagnostics (received/written per topic, queue high-water mark).
""" + render_help(BAG_RECORDER, 'parameters (also settable with --ros-args -p, read at start)',
                  [('use_sim_time', 'stamp messages with /clock time (--use-sim-time)'),
                   *RCLPY_PARAMETERS[1:]])


def build_parser(prog: str | None = None) -> argparse.ArgumentParser:
    """The ``ros2 bag record``-like command line (options default to None = parameter)."""
    parser = argparse.ArgumentParser(
        prog=prog or 'bag_recorder',
        description='Record topics into a rosbag2 bag (MCAP), like `ros2 bag record`.',
        epilog=HELP, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('topics', nargs='*', metavar='TOPIC', help='topics to record')
    parser.add_argument('-a', '--all', action='store_true', default=None,
                        help='record every (non-hidden) topic')
    parser.add_argument('-o', '--output', metavar='DIR', default=None,
                        help='bag directory to create (default rosbag2_<date>-<time>)')
    parser.add_argument('-d', '--max-bag-duration', type=float, metavar='S', default=None,
                        help='split: new file after S seconds of messages')
    parser.add_argument('-b', '--max-bag-size', type=int, metavar='BYTES', default=None,
                        help='split: new file at BYTES bytes')
    parser.add_argument('--compression-mode', choices=COMPRESSION_MODES, default=None,
                        help='rosbag2 compression: file (each closed file) or message')
    parser.add_argument('--compression-format', choices=('zstd',), default=None,
                        help='compression format (zstd)')
    parser.add_argument('--storage-preset-profile', choices=STORAGE_PRESETS, default=None,
                        help='MCAP preset; zstd_fast/zstd_small compress the chunks')
    parser.add_argument('--use-sim-time', action='store_true', default=None,
                        help='stamp messages with /clock time')
    parser.add_argument('--queue-depth', dest='queue_depth', type=int,
                        default=None, metavar='N', help='subscription queue depth (10000)')
    # Not the EventsExecutor: rclpy 7.1's fails ("SystemError: null argument to internal
    # routine") once this node subscribes a topic it discovered while spinning.
    parser.add_argument('--executor', choices=('single', 'multi'), default='single',
                        help='rclpy executor (single-threaded by default)')
    parser.add_argument('--recover', metavar='BAG', type=Path, default=None,
                        help='repair the bag of a killed recorder and exit')
    return parser


def parameters_from_options(options: argparse.Namespace) -> list[Parameter]:
    """Parameter overrides for the options given on the command line (others untouched)."""
    mapping: dict[str, Any] = {
        'output': options.output,
        'topics': list(options.topics) or None,
        'all_topics': options.all,
        'max_bag_duration_s': None if options.max_bag_duration is None
        else float(options.max_bag_duration),
        'max_bag_size': options.max_bag_size,
        'compression_mode': options.compression_mode,
        'compression_format': options.compression_format,
        'storage_preset_profile': options.storage_preset_profile,
        'use_sim_time': options.use_sim_time,
        'queue_depth': options.queue_depth,
    }
    return [Parameter(name, value=value) for name, value in mapping.items() if value is not None]


def main(args: list[str] | None = None) -> int:
    """Entry point of ``bag_recorder`` / ``ros2 run spine_control bag_recorder``."""
    import rclpy
    from rclpy.exceptions import (
        InvalidParameterTypeException,
        InvalidParameterValueException,
        ParameterException,
    )
    from rclpy.executors import ExternalShutdownException
    from rclpy.signals import SignalHandlerOptions

    argv = list(sys.argv if args is None else args)
    ros_start = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    parser = build_parser(Path(argv[0]).name if argv else None)
    options = parser.parse_args(argv[1:ros_start])
    if options.recover is not None:
        from spine_control.recording import recovery

        return recovery.main(['recover', str(options.recover)])
    node: BagRecorderNode | None = None
    executor: Any = None
    code = 0
    # SIGINT/SIGTERM stop the spin instead of raising in a callback (see run_node).
    with ShutdownRequest() as request:
        try:
            rclpy.init(args=[argv[0] if argv else NODE_NAME, *argv[ros_start:]],
                       signal_handler_options=SignalHandlerOptions.NO)
            node = BagRecorderNode(parameter_overrides=parameters_from_options(options))
            executor, _ = create_executor(options.executor, [node])
            spin_until_shutdown(executor, request)
        except (KeyboardInterrupt, ExternalShutdownException):
            pass
        except (ParameterError, InvalidParameterValueException, InvalidParameterTypeException,
                ParameterException) as error:
            print(f'[ERROR] parameter refused: {error}', file=sys.stderr)
            code = 2
        finally:
            if node is not None:
                summary = node.close()
                if node.error:
                    print(f'[ERROR] {node.error}', file=sys.stderr)
                    code = 1
                print(node.format_summary(summary), flush=True)
                node.destroy_node()
            if executor is not None:
                shutdown_executor(executor)
            rclpy.try_shutdown()
    return code


if __name__ == '__main__':
    raise SystemExit(main())
