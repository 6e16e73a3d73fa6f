"""ROS-free loader of a recorded spine run: a rosbag2 bag (MCAP or SQLite) → numpy arrays.

Reads a bag written by ``bag_recorder`` or ``ros2 bag record`` with the ``rosbags`` library
(no ROS installation needed) and returns a :class:`RunData` with one set of arrays per topic:

============================  =====================================  ========================
topic (namespace ``/spine``)  type                                   arrays
============================  =====================================  ========================
``joint_states``              sensor_msgs/JointState                 times, positions,
                                                                     velocities, efforts
``joint_reference``           sensor_msgs/JointState                 reference times, ...
``joint_torque_command``      sensor_msgs/JointState (effort 5 N·m,  torque commands and
                              position = look-up angle rad)          their look-up angles
``coil_current_command``      sensor_msgs/JointState (effort 10 A)   current commands
``coil_currents``             std_msgs/Float64MultiArray (10, A)     measured currents
``loop_latency``              std_msgs/Float64 (s)                   the plant's measured
                                                                     state → application
                                                                     latency
``motion_command``            std_msgs/Float64MultiArray (4)         motion commands
``/diagnostics``              diagnostic_msgs/DiagnosticArray        levels, names, messages
============================  =====================================  ========================

Bags recorded before the commands became JointStates (``joint_torque_command`` and
``coil_current_command`` as std_msgs/Float64MultiArray ``data``) are read too; which format a
topic has is decided by the type the bag's metadata records for it.

Clock. All times are in s on the clock of the ``joint_states`` header stamps (the plant's sim
time in a lockstep run, wall time in a paced one), relative to the first joint state. The
reference uses its own header stamps, and so does a JointState command with a non-zero stamp:
it is the stamp of the joint state the command answers. Messages without a header (the
Float64MultiArray topics, ``loop_latency``, commands of the old format), commands stamped zero
(the stale-input zeros, which answer no state) and the diagnostics (whose stamps may be on the
steady clock) are tagged, like the demo's observer does, with the stamp of the latest
``joint_states`` recorded at or before them (by the bag's receive time): the state a command
answers or a measurement accompanies. Such messages recorded before the first joint state get
its stamp. Command series are sorted by these times (stable: arrival order among equal ones).

Coil order is ``[j1c1, j1c2, ..., j5c2]`` (:data:`~spine_control.core.allocation.COIL_LAYOUT`);
angles are rad, velocities rad/s.

A demo ``.npz`` (``spine_demo --output``) is accepted too (:func:`load_npz`).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import N_COILS, N_JOINTS
from spine_control.core.stamps import stamp_to_seconds
from spine_control.recording.run_data import (
    DEFAULT_NAMESPACE,
    DIAGNOSTICS_TOPIC,
    JOINT_NAMES,
    MOTION_WIDTH,
    TOPICS,
    BagError,
    FloatArray,
    RunData,
    align_reference,
    load_npz,
)

JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
"""Type of the command topics since they carry stamps; anything else is read as the old
std_msgs/msg/Float64MultiArray (``data``)."""

COIL_NAMES = tuple(COIL_LAYOUT)
"""Coil names of ``coil_current_command`` (``j1c1, j1c2, ..., j5c2``)."""

PROGRESS_THRESHOLD = 20_000
"""Show the progress bar (``progress=None``) on bags with at least this many messages."""



# --------------------------------------------------------------------------- progress bar


class ProgressBar:
    """A plain-text progress bar on a stream (stderr by default); no dependencies.

    On a terminal it redraws one line; otherwise it prints a line every 10 %.
    """

    def __init__(self, total: int, label: str, stream: TextIO | None = None,
                 width: int = 40) -> None:
        self.total = max(int(total), 1)
        self.label = label
        self.stream = stream if stream is not None else sys.stderr
        self.width = width
        self.tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self._step = 1 if self.tty else 10
        self._shown = -1

    def update(self, done: int) -> None:
        """Show ``done`` of ``total`` items (redraws only when the percentage moves)."""
        percent = min(100, int(100 * done / self.total))
        if percent // self._step == self._shown // self._step and self._shown >= 0:
            return
        self._shown = percent
        filled = self.width * percent // 100
        bar = '#' * filled + '.' * (self.width - filled)
        text = f'{self.label} [{bar}] {percent:3d}% ({done}/{self.total} messages)'
        if self.tty:
            self.stream.write('\r' + text)
        else:
            self.stream.write(text + '\n')
        self.stream.flush()

    def close(self) -> None:
        """Finish the bar at 100 %."""
        self.update(self.total)
        if self.tty:
            self.stream.write('\n')
            self.stream.flush()


# --------------------------------------------------------------------------- loading


def _level(value: Any) -> int:
    if isinstance(value, bytes | bytearray):
        return int(value[0]) if value else 0
    if isinstance(value, np.ndarray):
        return int(value.reshape(-1)[0]) if value.size else 0
    return int(value)


def _matrix(rows: list[Sequence[float]], width: int) -> FloatArray:
    return np.array(rows, dtype=float).reshape(-1, width)


def _named_vector(names: Sequence[str], values: Any,
                  order: Sequence[str] = JOINT_NAMES) -> list[float] | None:
    """The values in ``order`` (joints or coils), or None when unusable; [] → NaNs.

    Values are reordered when ``names`` is a permutation of ``order``; with other names
    (none, say) they are taken as they are if there is one per element of ``order``.
    """
    values = [float(v) for v in values]
    if not values:
        return [math.nan] * len(order)
    if len(values) != len(order):
        return None
    names = list(names)
    if sorted(names) == sorted(order) and names != list(order):
        return [values[names.index(name)] for name in order]
    return values


def _resolve_topics(available: Sequence[str], namespace: str) -> dict[str, str]:
    """Map our series keys to the bag's topic names (namespace first, else a unique match)."""
    found: dict[str, str] = {}
    prefix = namespace.rstrip('/')
    for key, name in TOPICS.items():
        exact = f'{prefix}/{name}'
        if exact in available:
            found[key] = exact
            continue
        matches = [topic for topic in available if topic.rstrip('/').split('/')[-1] == name]
        if len(matches) == 1:
            found[key] = matches[0]
    if DIAGNOSTICS_TOPIC in available:
        found['diagnostics'] = DIAGNOSTICS_TOPIC
    return found


CDR_TAIL_SLACK = 8
"""Trailing bytes accepted after a CDR payload (at most this many). Fast-CDR (rmw_fastrtps:
what ``rclpy.serialization.serialize_message`` and raw subscriptions give) pads some
messages; e.g. a JointState with an empty ``effort`` ends in 4 zero bytes, one more than
``rosbags``' ``Typestore.deserialize_cdr`` tolerates, so rosbags alone rejects such recorded
messages with "CDR message size mismatch". Two or more empty arrays give 8 (measured for
every combination of empty position / velocity / effort, 0-3 names): the JointState commands
of a typed publisher, e.g. a ``coil_current_command`` with only ``effort``."""


def deserialize(typestore: Any, raw: bytes | memoryview, typename: str) -> Any:
    """A CDR message decoded by ``rosbags``, tolerating Fast-CDR's end padding.

    Same as ``typestore.deserialize_cdr`` except that up to ``CDR_TAIL_SLACK`` trailing
    bytes are accepted (rosbags accepts 3).

    Raises:
        ValueError: bad encapsulation, undecodable data, or more bytes than the message.
    """
    if len(raw) < 4 or bytes(raw[:2]) not in (b'\x00\x00', b'\x00\x01'):
        raise ValueError(f'{typename}: invalid or unsupported CDR encapsulation')
    msgdef = typestore.get_msgdef(typename)
    decode = msgdef.deserialize_cdr_le if raw[1] else msgdef.deserialize_cdr_be
    message, position = decode(raw[4:], 0, msgdef.cls, typestore)
    if len(raw) - 4 - position > CDR_TAIL_SLACK:
        raise ValueError(f'{typename}: {len(raw) - 4 - position} bytes beyond the message')
    return message


def _command(msg: Any, names: Sequence[str], *,
             angles: bool) -> tuple[float, list[float], list[float]] | None:
    """A JointState command as ``(stamp s, effort in names order, angles rad)``, or None
    without one effort per name. The stamp is NaN when zero (the command answers no state);
    ``angles`` is the ``position`` in joint order with ``angles`` (NaN where absent), else
    empty."""
    effort = _named_vector(msg.name, msg.effort, names) if len(msg.effort) else None
    if effort is None:
        return None
    stamp = msg.header.stamp
    answered = stamp_to_seconds(msg.header.stamp) if stamp.sec or stamp.nanosec else math.nan
    if not angles:
        return answered, effort, []
    return answered, effort, _named_vector(msg.name, msg.position, names) or [math.nan] * len(
        names)


def _open_reader(path: Path) -> Any:
    from rosbags.rosbag2 import Reader

    hint = ('give the bag directory (the one holding metadata.yaml) written by bag_recorder '
            "or 'ros2 bag record', or run 'spine_analyze report' without BAG for the "
            'model-only report')
    if not path.exists():
        raise BagError(f'{path}: no such bag (file or directory); {hint}')
    bag_dir = path
    if path.is_file():
        if path.name == 'metadata.yaml' or path.suffix in ('.mcap', '.db3'):
            bag_dir = path.parent
        else:
            raise BagError(f'{path}: not a rosbag2 bag; {hint}')
    recover = (f'if the recorder crashed, recover it with `python -m spine_control.recording '
               f'recover {bag_dir}` (or `ros2 bag reindex {bag_dir}`)')
    if bag_dir.is_dir() and not (bag_dir / 'metadata.yaml').exists():
        raise BagError(f'{path}: no metadata.yaml in this directory; {recover}; otherwise '
                       f'{hint}')
    try:
        reader = Reader(bag_dir)
        reader.open()
    except Exception as error:  # rosbags raises several types (ReaderError, OSError, ...)
        reason = str(error) or type(error).__name__
        raise BagError(f'{path}: cannot read the bag ({reason}); {recover}; otherwise '
                       f'{hint}') from None
    return reader


def load_run(
    bag_path: str | Path,
    *,
    namespace: str = DEFAULT_NAMESPACE,
    progress: bool | None = None,
    progress_stream: TextIO | None = None,
) -> RunData:
    """Read a recorded run from a rosbag2 bag directory.

    Args:
        bag_path: the bag directory (a path to its ``metadata.yaml`` or to a ``.mcap`` /
            ``.db3`` file inside it is accepted too), or a demo ``.npz``.
        namespace: namespace of the spine topics (``/spine``); a topic of the right base
            name in another namespace is used when it is the only one.
        progress: show a progress bar on stderr; ``None`` = only on bags with at least
            :data:`PROGRESS_THRESHOLD` messages.
        progress_stream: where the bar goes (default ``sys.stderr``).

    Raises:
        BagError: missing path, unreadable or corrupt bag, or no joint states in it.
    """
    path = Path(bag_path)
    if path.suffix == '.npz' and path.is_file():
        return load_npz(path)
    reader = _open_reader(path)
    try:
        return _read(reader, path, namespace, progress, progress_stream)
    except BagError:
        raise
    except Exception as error:  # a truncated chunk or a bad message
        reason = str(error) or type(error).__name__
        raise BagError(
            f'{path}: the bag is corrupt or truncated ({reason}); if the recorder crashed, '
            f'recover it with `python -m spine_control.recording recover {path}`, else '
            're-record it'
        ) from None
    finally:
        reader.close()


def _read(
    reader: Any, path: Path, namespace: str, progress: bool | None,
    progress_stream: TextIO | None,
) -> RunData:
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    topics = _resolve_topics([c.topic for c in reader.connections], namespace)
    if 'states' not in topics:
        present = ', '.join(sorted({c.topic for c in reader.connections})) or 'no topics'
        raise BagError(
            f'{path}: no {namespace.rstrip("/")}/joint_states topic in the bag ({present}); '
            'record the spine graph (bag_recorder records every /spine/* topic by default)'
        )
    wanted = {topic: key for key, topic in topics.items()}
    connections = [c for c in reader.connections if c.topic in wanted]
    total = sum(c.msgcount for c in connections)
    show = total >= PROGRESS_THRESHOLD if progress is None else progress
    bar = ProgressBar(total, f'reading {path.name}', progress_stream) if show else None

    states: list[tuple[int, float, list[float], list[float], list[float]]] = []
    refs: list[tuple[float, list[float], list[float]]] = []
    # Per series: (log time ns, header stamp s or NaN = tag by log time, values, angles).
    arrays: dict[str, list[tuple[int, float, list[float], list[float]]]] = {
        key: [] for key in ('torques', 'commands', 'currents', 'latencies', 'motions')}
    widths = {'torques': N_JOINTS, 'commands': N_COILS, 'currents': N_COILS, 'latencies': 1,
              'motions': MOTION_WIDTH}
    diagnostics: list[tuple[int, int, str, str]] = []
    counts = {topic: 0 for topic in topics.values()}
    skipped: dict[str, int] = {}
    for done, (connection, log_time, raw) in enumerate(
            reader.messages(connections=connections), 1):
        key = wanted[connection.topic]
        counts[connection.topic] += 1
        msg = deserialize(typestore, raw, connection.msgtype)
        ok = True
        if key in ('states', 'references'):
            position = _named_vector(msg.name, msg.position)
            velocity = _named_vector(msg.name, msg.velocity)
            if position is None or velocity is None or math.isnan(position[0]):
                ok = False
            elif key == 'states':
                effort = _named_vector(msg.name, msg.effort) or [math.nan] * N_JOINTS
                states.append((log_time, stamp_to_seconds(msg.header.stamp), position, velocity,
                               effort))
            else:
                velocity = [0.0 if math.isnan(v) else v for v in velocity]
                refs.append((stamp_to_seconds(msg.header.stamp), position, velocity))
        elif key == 'diagnostics':
            for status in msg.status:
                diagnostics.append((log_time, _level(status.level), str(status.name),
                                    str(status.message)))
        elif key in ('torques', 'commands') and connection.msgtype == JOINT_STATE_TYPE:
            command = (_command(msg, JOINT_NAMES, angles=True) if key == 'torques'
                       else _command(msg, COIL_NAMES, angles=False))
            if command is None:
                ok = False
            else:
                arrays[key].append((log_time, *command))
        elif key == 'latencies':
            arrays[key].append((log_time, math.nan, [float(msg.data)], []))
        else:
            data = [float(v) for v in msg.data]
            if len(data) == widths[key]:
                arrays[key].append((log_time, math.nan, data, []))
            else:
                ok = False
        if not ok:
            skipped[connection.topic] = skipped.get(connection.topic, 0) + 1
        if bar is not None:
            bar.update(done)
    if bar is not None:
        bar.close()
    if not states:
        raise BagError(f'{path}: {topics["states"]} holds no 5-joint states; nothing to report')

    states.sort(key=lambda item: item[0])
    state_log = np.array([item[0] for item in states], dtype=np.int64)
    state_stamp = np.array([item[1] for item in states], dtype=float)
    order = np.argsort(state_stamp, kind='stable')
    start = float(state_stamp[order[0]])

    def tag(log_times: Sequence[int]) -> FloatArray:
        """Stamp of the latest state received at or before each log time, rel. to start."""
        index = np.searchsorted(state_log, np.asarray(log_times, dtype=np.int64), side='right')
        return state_stamp[np.clip(index - 1, 0, state_stamp.size - 1)] - start

    times = state_stamp[order] - start
    positions = _matrix([states[i][2] for i in order], N_JOINTS)
    velocities = _matrix([states[i][3] for i in order], N_JOINTS)
    efforts = _matrix([states[i][4] for i in order], N_JOINTS)
    refs.sort(key=lambda item: item[0])
    ref_times = np.array([item[0] for item in refs], dtype=float) - start
    ref_positions = _matrix([item[1] for item in refs], N_JOINTS)
    ref_velocities = _matrix([item[2] for item in refs], N_JOINTS)
    series: dict[str, tuple[FloatArray, FloatArray]] = {}
    for key, items in arrays.items():
        stamps = np.array([item[1] for item in items], dtype=float)
        when = np.where(np.isnan(stamps), tag([item[0] for item in items]), stamps - start)
        by_time = np.argsort(when, kind='stable')
        arrays[key] = [items[index] for index in by_time]
        series[key] = (when[by_time], _matrix([item[2] for item in arrays[key]], widths[key]))
    angles = _matrix([item[3] for item in arrays['torques']], N_JOINTS)
    return RunData(
        source=path,
        start_stamp_s=start,
        times_s=times,
        positions_rad=positions,
        velocities_rad_s=velocities,
        efforts_nm=efforts,
        references_rad=align_reference(times, ref_times, ref_positions),
        reference_times_s=ref_times,
        reference_positions_rad=ref_positions,
        reference_velocities_rad_s=ref_velocities,
        torque_times_s=series['torques'][0],
        torque_commands_nm=series['torques'][1],
        torque_angles_rad=angles,
        current_command_times_s=series['commands'][0],
        current_commands_a=series['commands'][1],
        current_times_s=series['currents'][0],
        currents_a=series['currents'][1],
        diagnostics_times_s=tag([item[0] for item in diagnostics]),
        diagnostics_levels=np.array([item[1] for item in diagnostics], dtype=np.int64),
        diagnostics_names=tuple(item[2] for item in diagnostics),
        diagnostics_messages=tuple(item[3] for item in diagnostics),
        message_counts=counts,
        skipped=skipped,
        motion_command_times_s=series['motions'][0],
        motion_commands=series['motions'][1],
        latency_times_s=series['latencies'][0],
        latencies_s=series['latencies'][1].reshape(-1),
    )
