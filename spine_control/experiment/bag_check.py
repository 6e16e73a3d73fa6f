"""The run's bag: its directory (refused or replaced as ``ros2 bag record -o`` would), the
recorder child's command line and readiness, and the check of the closed bag against the
observer (:class:`BagRun`)."""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from spine_control.core import metrics
from spine_control.core.stamps import stamp_to_seconds
from spine_control.experiment.observer import GraphRecorder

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

    from spine_control.recording.reader import deserialize

    typestore = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        connections = [c for c in reader.connections if c.topic == topic]
        stamps = [stamp_to_seconds(deserialize(typestore, raw, c.msgtype).header.stamp)
                  for c, _, raw in reader.messages(connections=connections)]
    return np.sort(np.array(stamps, dtype=float))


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
