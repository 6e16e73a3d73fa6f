#!/usr/bin/env python3
"""Benchmark bag_recorder on the whole simulated graph (prints what it measured).

Brings the simulated graph up (paced plant at ``--rate-hz``, default 1 kHz, the 3 deg / 1 Hz
swing running), starts ``bag_recorder`` as its own process on the default topic set
(``/spine/*`` and ``/diagnostics``), records for ``--duration`` seconds (60), stops the
recorder with SIGINT (as Ctrl-C does), then the graph, and reads the bag back with rosbags.

Drops per topic are measured three independent ways:

* **sequence gaps** — the recorder checks the DDS publication sequence numbers of each
  single-publisher topic as it receives (a jump = messages lost before reception) and stores
  the counts in the bag's metadata.yaml ``custom_data`` (``bag_recorder.lost_by_sequence``);
* **received vs written** — every message the recorder received is in the bag
  (``bag_recorder.received`` vs the per-topic ``message_count``);
* **stamp continuity** of ``joint_states`` — the plant stamps state k with its origin + k
  periods (sim time from 0 in lockstep, wall time from start-up when paced), so
  consecutive recorded stamps must differ by exactly one period; missing = the stamps
  absent between the first and the last recorded one.

The recorded topics: every ``/spine/*`` one (``EXPECTED_TOPICS`` must all be there, the
commands as sensor_msgs/JointState, the plant's transient-local ``loop_latency`` included)
and ``/diagnostics``.

``--mode lockstep`` runs the plant in lockstep at ``--rate-hz`` and records ``--duration``
seconds of *simulated* time (the recorder on ``--use-sim-time``): every topic then carries
exactly ``rate`` messages per simulated second, whatever the machine's speed, and the
plant never skips a step, so stamp continuity is an exact check. In paced mode the graph
runs at wall-clock pace and a machine too slow for the rate makes the plant skip steps
(reported separately: those messages were never published).

Usage::

    python tools/benchmark_recorder.py                  # 60 s at 1 kHz, paced
    python tools/benchmark_recorder.py --mode lockstep  # 60 s of sim time at 1 kHz
    python tools/benchmark_recorder.py --duration 5 --json out.json

Exit status 0 when nothing was lost, 1 otherwise (so it can gate CI).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from spine_control.core.stamps import stamp_to_seconds  # noqa: E402
from spine_control.launch.config import GraphConfig  # noqa: E402
from spine_control.launch.graph import SpineGraph  # noqa: E402
from spine_control.launch.probe import GraphProbe  # noqa: E402
from spine_control.launch.process_group import ProcessGroup  # noqa: E402

SWING = [math.radians(3.0), 1.0, 0.0, 0.0]
"""motion_command of the load: the 3 deg / 1 Hz in-phase swing until stopped."""
EXPECTED_TOPICS = ('joint_states', 'coil_currents', 'joint_reference', 'joint_torque_command',
                   'coil_current_command', 'loop_latency')
"""Topics of the graph the recorder must hold (under the namespace): the control path at the
plant's rate (the two commands are sensor_msgs/JointState), the 500 Hz reference and the
plant's 10 Hz, transient-local ``loop_latency``."""


@dataclass
class TopicResult:
    """Figures of one recorded topic."""

    topic: str
    messages: int
    rate_hz: float
    received: int
    lost_by_sequence: int | None
    missing_by_stamp: int | None

    @property
    def drops(self) -> int:
        return ((self.received - self.messages) + (self.lost_by_sequence or 0)
                + (self.missing_by_stamp or 0))


def stamp_gaps(stamps_ns: np.ndarray, period_ns: int) -> int:
    """Stamps missing between the first and the last one of a periodic series."""
    if stamps_ns.size < 2:
        return 0
    steps = np.diff(np.sort(stamps_ns))
    return int(np.sum(np.maximum(np.rint(steps / period_ns).astype(int) - 1, 0)))


def analyse_bag(bag: Path, rate_hz: int, namespace: str = '/spine') -> tuple[list[TopicResult],
                                                                                dict[str, Any]]:
    """Per-topic counts, rates and drops of a recorded bag (see the module docstring)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from spine_control.recording.metadata import read_metadata

    metadata = read_metadata(bag)
    custom = metadata.get('custom_data') or {}
    received = json.loads(custom.get('bag_recorder.received', '{}'))
    lost = json.loads(custom.get('bag_recorder.lost_by_sequence', '{}'))
    typestore = get_typestore(Stores.ROS2_JAZZY)
    receive: dict[str, list[int]] = {}
    state_stamps: list[int] = []
    plant_dropped = 0
    with Reader(bag) as reader:
        for connection, timestamp, data in reader.messages():
            receive.setdefault(connection.topic, []).append(timestamp)
            if connection.topic == f'{namespace}/joint_states':
                stamp = typestore.deserialize_cdr(data, connection.msgtype).header.stamp
                state_stamps.append(stamp.sec * 1_000_000_000 + stamp.nanosec)
            elif connection.topic == '/diagnostics':
                msg = typestore.deserialize_cdr(data, connection.msgtype)
                for status in msg.status:
                    if status.name == f'{namespace}/sim_plant':
                        for item in status.values:
                            if item.key == 'dropped_steps':
                                plant_dropped = int(float(item.value))
    results = []
    period_ns = round(1e9 / rate_hz)
    for topic, stamps in sorted(receive.items()):
        times = np.asarray(stamps)
        span = (times.max() - times.min()) / 1e9 if times.size > 1 else 0.0
        missing = (stamp_gaps(np.asarray(state_stamps), period_ns)
                   if topic == f'{namespace}/joint_states' else None)
        results.append(TopicResult(topic, len(stamps), (len(stamps) - 1) / span if span else 0.0,
                                   int(received.get(topic, len(stamps))), lost.get(topic),
                                   missing))
    extra = {
        'files': metadata['relative_file_paths'],
        'message_count': metadata['message_count'],
        'duration_s': metadata['duration']['nanoseconds'] / 1e9,
        'queue_high_water': int(custom.get('bag_recorder.queue_high_water', '-1')),
        'plant_dropped_steps': plant_dropped,
    }
    return results, extra


def run(duration_s: float, rate_hz: int, output: Path, domain_id: int,
        recorder_args: list[str], quiet: bool = False,
        mode: str = 'paced') -> tuple[list[TopicResult], dict[str, Any]]:
    """Graph up, recorder up, swing, record ``duration_s`` (sim time in lockstep), stop the
    recorder, then the graph."""
    from std_msgs.msg import Float64MultiArray

    from spine_control.nodes.common import CONTROL_QOS

    log_dir = output.parent / f'{output.name}_logs'
    config = GraphConfig(mode=mode, rate_hz=rate_hz, domain_id=domain_id, log_dir=log_dir)
    if config.sim_time:
        recorder_args = ['--use-sim-time', *recorder_args]
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST',
               ROS_DOMAIN_ID=str(domain_id), PYTHONUNBUFFERED='1')
    graph = SpineGraph(config, env=env)
    recorder = ProcessGroup(env, log_dir=log_dir, interrupt_timeout_s=120.0)
    probe: GraphProbe | None = None
    try:
        graph.start()
        probe = GraphProbe(config.namespace, config.nodes, domain_id)
        graph.wait_ready(probe.ready, timeout_s=60.0)
        recorder.start('bag_recorder', [sys.executable, '-m', 'spine_control.nodes.bag_recorder',
                                        '-o', str(output), *recorder_args])
        topics = [f'{config.namespace}/{name}' for name in EXPECTED_TOPICS] + ['/diagnostics']
        recorder.wait_ready(lambda: _subscribed(probe, topics), timeout_s=30.0)
        publisher = probe.node.create_publisher(Float64MultiArray, 'motion_command',
                                                CONTROL_QOS)
        publisher.publish(Float64MultiArray(data=SWING))
        if not quiet:
            print(f'[benchmark] recording {duration_s:.0f} s at {rate_hz} Hz into {output}',
                  flush=True)
        clock = _SimClock(probe) if config.sim_time else None
        now = clock.now_s if clock is not None else time.monotonic
        end = now() + duration_s
        started, last_print = time.monotonic(), time.monotonic()
        while now() < end:
            probe.executor.spin_once(timeout_sec=0.2)
            graph.check()
            recorder.check()
            if not quiet and time.monotonic() - last_print > 10.0:
                last_print = time.monotonic()
                print(f'[benchmark] {duration_s - (end - now()):5.1f} of {duration_s:.0f} s '
                      f'recorded ({time.monotonic() - started:.0f} s wall)', flush=True)
        recorder.stop('bag_recorder')
    finally:
        if probe is not None:
            probe.close()
        recorder.stop_all()
        graph.stop()
    return analyse_bag(output, rate_hz, config.namespace)


class _SimClock:
    """Sim time from ``joint_states`` stamps, seen by the probe."""

    def __init__(self, probe: GraphProbe) -> None:
        from sensor_msgs.msg import JointState

        from spine_control.nodes.common import CONTROL_QOS

        self.t = -math.inf
        probe.node.create_subscription(JointState, 'joint_states', self._on_state, CONTROL_QOS)
        deadline = time.monotonic() + 10.0
        while not math.isfinite(self.t) and time.monotonic() < deadline:
            probe.executor.spin_once(timeout_sec=0.1)

    def _on_state(self, msg: Any) -> None:
        self.t = stamp_to_seconds(msg.header.stamp)

    def now_s(self) -> float:
        return self.t


def _subscribed(probe: GraphProbe, topics: list[str]) -> bool:
    probe.executor.spin_once(timeout_sec=0.05)
    return all(any(info.node_name == 'bag_recorder'
                   for info in probe.node.get_subscriptions_info_by_topic(topic))
               for topic in topics)


def format_results(results: list[TopicResult], extra: dict[str, Any]) -> str:
    lines = [f'{"topic":<32} {"messages":>9} {"msg/s":>8} {"received":>9} {"seq.lost":>8} '
             f'{"stamp gaps":>10} {"drops":>6}']
    for item in results:
        lines.append(
            f'{item.topic:<32} {item.messages:>9} {item.rate_hz:>8.1f} {item.received:>9} '
            f'{"n/a" if item.lost_by_sequence is None else item.lost_by_sequence:>8} '
            f'{"-" if item.missing_by_stamp is None else item.missing_by_stamp:>10} '
            f'{item.drops:>6}')
    total = sum(item.messages for item in results)
    lines.append(f'total {total} messages in {extra["duration_s"]:.1f} s = '
                 f'{total / max(extra["duration_s"], 1e-9):.0f} msg/s; files '
                 f'{", ".join(extra["files"])}; recorder queue high-water mark '
                 f'{extra["queue_high_water"]}; plant dropped steps (not published, not a '
                 f'recorder drop) {extra["plant_dropped_steps"]}')
    return '\n'.join(lines)


def main(args: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description='Record the whole simulated graph with bag_recorder and report messages '
                    'per second and drops per topic.',
        epilog=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument('--duration', type=float, default=60.0, help='seconds to record (60)')
    parser.add_argument('--rate-hz', type=int, default=1000, help='plant rate, Hz (1000)')
    parser.add_argument('--mode', choices=('paced', 'lockstep'), default='paced',
                        help='plant mode (lockstep: --duration is simulated time)')
    parser.add_argument('--output', type=Path, default=None,
                        help='bag directory (default: a temporary directory, removed)')
    parser.add_argument('--domain-id', type=int, default=None,
                        help='ROS_DOMAIN_ID (default: derived from the pid)')
    parser.add_argument('--json', type=Path, default=None, help='also write the figures here')
    parser.add_argument('recorder_args', nargs=argparse.REMAINDER,
                        help='extra bag_recorder arguments after --, e.g. -- --executor events')
    options = parser.parse_args(args)
    domain_id = options.domain_id if options.domain_id is not None else 1 + os.getpid() % 100
    extra_args = [arg for arg in options.recorder_args if arg != '--']
    with tempfile.TemporaryDirectory(prefix='benchmark_recorder_') as tmp:
        output = options.output or Path(tmp) / 'bag'
        results, extra = run(options.duration, options.rate_hz, output, domain_id, extra_args,
                             mode=options.mode)
    print(format_results(results, extra))
    if options.json is not None:
        options.json.write_text(json.dumps(
            {'topics': [asdict(item) | {'drops': item.drops} for item in results], **extra},
            indent=2))
    missing = sorted({f'/spine/{name}' for name in EXPECTED_TOPICS}
                     - {item.topic for item in results})
    if missing:
        print(f'[benchmark] not recorded: {", ".join(missing)}', file=sys.stderr)
    return 0 if not missing and all(item.drops == 0 for item in results) else 1


if __name__ == '__main__':
    raise SystemExit(main())
