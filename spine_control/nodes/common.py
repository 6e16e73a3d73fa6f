"""Shared plumbing of the spine nodes: message conversion, parameters, diagnostics, staleness.

Everything here is thin glue between ROS messages and the ROS-free core; no control logic.
"""

from __future__ import annotations

import array
import math
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    SetParametersResult,
)
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from spine_control.core.actuator import TorqueMap, default_torque_map, load_torque_map_csv
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.cdr import (
    CdrError,
    Float64MultiArrayCodec,
    JointStateCodec,
)
from spine_control.core.errors import MessageError
from spine_control.core.params import N_JOINTS, ConfigError
from spine_control.core.params_file import (
    ParamsFileError,
    node_pattern_matches,
    params_files,
    read_params_file,
)

JOINT_NAMES: tuple[str, ...] = tuple(f'joint_{index}' for index in range(1, N_JOINTS + 1))
"""Actuated joints, bottom to top, in the order of every array on the wire."""

CONTROL_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
"""QoS of every spine topic: reliable, volatile, depth 10, i.e. what ``ros2 topic pub`` and
``ros2 bag record`` use by default, so the command-line tools interoperate."""

NEWEST_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
"""QoS of the control path's subscriptions to what the plant side sends and receives (the
controller's joint_states, the bridge's and the paced plant's current commands):
:data:`CONTROL_QOS` keeping only the newest message. (Not the allocator's torque commands:
in lockstep a stale-input zero queued behind the controller's answer must not displace it.)
Only the newest state or command is worth acting on: a consumer that fell behind on a busy
machine skips what is outdated instead of working through a queue, where each queued
message added a period of latency (measured: with depth 10 the emulated 1 kHz loop went from
3 to 5-12 ms of latency under load and lost the π/3 wave). Depth is not matched."""

STREAM_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
"""QoS of the publishers of the control-rate streams (states, references, commands, coil
currents): :data:`CONTROL_QOS` with a writer history of 1000 samples (1 s at 1 kHz). A
reliable keep-last writer can no longer resend a sample its history dropped, so a subscriber
that stalled for a moment on a busy machine (a recorder, a Python observer) lost states:
measured in lockstep, 60-221 states per run with depth 10 and gaps of 100-200 ms still with
depth 100; none in the runs since. Depth is not part of QoS matching: subscribers and the
command-line tools match exactly as before."""


LATENCY_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=10,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
"""``loop_latency`` (the plant's measured state → application latency, 10 Hz): a controller
started later gets the recent values at once, the newest last (transient local; ``ros2 topic
echo`` and bags, volatile readers, are served as well). Depth 10, not 1: a keep-last-1 writer
replaced values a recorder that stalled for 100 ms had not acknowledged (measured: 2 lost in
a CI-like run)."""


CLOCK_QOS = QoSProfile(
    history=HistoryPolicy.KEEP_LAST,
    depth=1,
    reliability=ReliabilityPolicy.RELIABLE,
    durability=DurabilityPolicy.VOLATILE,
)
"""``/clock`` (sim_plant, hw_bridge with ``clock_source: mcu``): only the newest time matters
(depth 1); reliable, so that the best-effort TimeSource subscriptions and reliable tools
(``ros2 topic echo``, bags) all match."""


def finite_vector(values: Iterable[float], length: int, field: str) -> np.ndarray:
    """Return ``values`` as a float array after checking its length and finiteness.

    Raises:
        MessageError: naming ``field`` when the length differs or an element is NaN/inf.
    """
    array = np.asarray(list(values), dtype=float)
    if array.shape != (length,):
        raise MessageError(f'{field}: expected {length} values, got {array.size}')
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise MessageError(f'{field}[{bad[0]}]: not a finite number ({array[bad[0]]})')
    return array


@dataclass(frozen=True)
class JointArrays:
    """A JointState in joint order (joint_1..joint_5); absent fields are ``None``."""

    position: np.ndarray
    velocity: np.ndarray | None
    effort: np.ndarray | None


def joint_state_to_arrays(
    msg: JointState, joint_names: Sequence[str] = JOINT_NAMES, *, require_all: bool = True
) -> JointArrays:
    """Reorder a JointState (any joint order) into arrays indexed like ``joint_names``.

    Unknown names, duplicates, missing joints (when ``require_all``), length mismatches and
    non-finite values raise :class:`MessageError` naming the field. Joints not named in a
    partial message (``require_all=False``) come back as NaN for the caller to fill in.
    """
    names = list(msg.name)
    if len(set(names)) != len(names):
        raise MessageError(f'name: duplicate joint names in {names}')
    unknown = [name for name in names if name not in joint_names]
    if unknown:
        raise MessageError(f'name: unknown joint {unknown[0]!r} (known: {", ".join(joint_names)})')
    if require_all and len(names) != len(joint_names):
        missing = [name for name in joint_names if name not in names]
        raise MessageError(f'name: missing joint {missing[0]!r}')
    index = [joint_names.index(name) for name in names]

    def reorder(values: Sequence[float], field: str, optional: bool) -> np.ndarray | None:
        if optional and len(values) == 0:
            return None
        given = finite_vector(values, len(names), field)
        out = np.full(len(joint_names), np.nan)
        out[index] = given
        return out

    position = reorder(msg.position, 'position', optional=False)
    assert position is not None
    return JointArrays(
        position=position,
        velocity=reorder(msg.velocity, 'velocity', optional=True),
        effort=reorder(msg.effort, 'effort', optional=True),
    )


def make_joint_state(
    stamp: Any,
    position: Sequence[float],
    velocity: Sequence[float] | None = None,
    effort: Sequence[float] | None = None,
    joint_names: Sequence[str] = JOINT_NAMES,
) -> JointState:
    """Build a JointState in joint order with the given header stamp."""
    msg = JointState()
    msg.header.stamp = stamp
    msg.name = list(joint_names)
    msg.position = [float(value) for value in position]
    msg.velocity = [float(value) for value in velocity] if velocity is not None else []
    msg.effort = [float(value) for value in effort] if effort is not None else []
    return msg


def make_array(values: Sequence[float], labels: Sequence[str]) -> Float64MultiArray:
    """A Float64MultiArray with one dimension whose label lists the element names."""
    msg = Float64MultiArray()
    msg.layout.dim = [
        MultiArrayDimension(label=','.join(labels), size=len(labels), stride=len(labels))
    ]
    msg.data = [float(value) for value in values]
    return msg


TORQUE_LABELS = JOINT_NAMES
COIL_LABELS: tuple[str, ...] = tuple(COIL_LAYOUT)


# --------------------------------------------------------------------------- raw messages
#
# The control-rate topics are subscribed with ``raw=True`` and published as serialized bytes
# (spine_control.core.cdr): rclpy's conversion between a message's C and Python forms costs
# 10-20 µs per message each way, several times the work the nodes do with it.


class JointSample(NamedTuple):
    """One JointState in joint order (joint_1..joint_5) as plain floats.

    ``velocity`` and ``effort`` are empty tuples when the message had none.
    """

    sec: int
    nanosec: int
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]

    @property
    def stamp_s(self) -> float:
        """header.stamp as float seconds."""
        return self.sec + self.nanosec * 1e-9

    @property
    def stamp_ns(self) -> int:
        """header.stamp as integer nanoseconds."""
        return self.sec * 1_000_000_000 + self.nanosec


def _check_finite(values: tuple[float, ...], field: str) -> None:
    # sum() is finite exactly when no element is NaN/inf (barring overflow, re-checked).
    if math.isfinite(sum(values)):
        return
    for index, value in enumerate(values):
        if not math.isfinite(value):
            raise MessageError(f'{field}[{index}]: not a finite number ({value})')


class JointStateReader:
    """Reads serialized sensor_msgs/JointState (a ``raw=True`` subscription) in name order.

    The layout this graph publishes on the topic (``names`` in order, the arrays of
    ``layout``) is read by the fixed-layout codec in about 2 µs; any other (``ros2 topic
    pub``, another order, other arrays) by the general decoder, then reordered and checked
    like :func:`joint_state_to_arrays` (every name required, no unknown or duplicate one).

    Args:
        names: the joints (or coils), in the order of the returned tuples.
        layout: the arrays the graph's own publisher fills (the fast path).
        require_position, require_velocity, require_effort: refuse a message that does not
            carry one such value per name.
    """

    def __init__(
        self,
        names: Sequence[str] = JOINT_NAMES,
        *,
        layout: Sequence[str] = ('position', 'velocity', 'effort'),
        require_position: bool = True,
        require_velocity: bool = False,
        require_effort: bool = False,
    ) -> None:
        self._names = tuple(names)
        self._codec = JointStateCodec(self._names, position='position' in layout,
                                      velocity='velocity' in layout, effort='effort' in layout)
        self._required = (require_position, require_velocity, require_effort)

    def read(self, data: bytes) -> JointSample:
        """The message in name order.

        Raises:
            MessageError: naming the field: malformed bytes, an unknown, duplicate or missing
                name, a length mismatch, a non-finite value, a required array absent.
        """
        try:
            msg = self._codec.decode(data)
        except CdrError as error:
            raise MessageError(str(error)) from None
        fields = (msg.position, msg.velocity, msg.effort)
        if msg.name is not self._names:
            fields = self._reorder(msg.name, fields)
        count = len(self._names)
        for field, values, required in zip(_FIELDS, fields, self._required, strict=True):
            if values:
                _check_finite(values, field)
            elif required:
                raise MessageError(f'{field}: required ({count} values), got none')
        return JointSample(msg.sec, msg.nanosec, *fields)

    def _reorder(
        self, names: tuple[str, ...], fields: tuple[tuple[float, ...], ...]
    ) -> tuple[tuple[float, ...], ...]:
        if len(set(names)) != len(names):
            raise MessageError(f'name: duplicate names in {list(names)}')
        for name in names:
            if name not in self._names:
                raise MessageError(f'name: unknown name {name!r} (known: {", ".join(self._names)})')
        for name in self._names:
            if name not in names:
                raise MessageError(f'name: missing {name!r}')
        order = [names.index(name) for name in self._names]
        out = []
        for field, values in zip(_FIELDS, fields, strict=True):
            if not values:
                out.append(())
                continue
            if len(values) != len(names):
                raise MessageError(f'{field}: expected {len(names)} values, got {len(values)}')
            out.append(tuple(values[index] for index in order))
        return tuple(out)


_FIELDS = ('position', 'velocity', 'effort')


class ArrayReader:
    """Reads a serialized std_msgs/Float64MultiArray of a fixed length, any layout.

    Args:
        labels: element names; the layout the nodes publish (one dimension labelled with
            them, :func:`make_array`) takes the codec's fast path.
    """

    def __init__(self, labels: Sequence[str]) -> None:
        self._length = len(labels)
        self._codec = Float64MultiArrayCodec.labelled(labels)

    def read(self, data: bytes, field: str = 'data') -> tuple[float, ...]:
        """The ``data`` values.

        Raises:
            MessageError: naming the field: malformed bytes, a wrong length, a non-finite
                value.
        """
        try:
            values = self._codec.decode(data).data
        except CdrError as error:
            raise MessageError(str(error)) from None
        if len(values) != self._length:
            raise MessageError(f'{field}: expected {self._length} values, got {len(values)}')
        _check_finite(values, field)
        return values



# --------------------------------------------------------------------------- parameters


def float_range(low: float, high: float) -> list[FloatingPointRange]:
    return [FloatingPointRange(from_value=float(low), to_value=float(high), step=0.0)]


def int_range(low: int, high: int) -> list[IntegerRange]:
    return [IntegerRange(from_value=int(low), to_value=int(high), step=1)]


def declare(
    node: Node,
    name: str,
    default: Any,
    description: str,
    *,
    value_range: tuple[float, float] | None = None,
    read_only: bool = False,
) -> Any:
    """Declare a parameter with a description and range; return its (validated) value.

    rclpy enforces ``value_range`` for scalars on ``ros2 param set``; list parameters are
    checked element-wise by :func:`check_ranges` from the node's set-parameters callback.
    """
    descriptor = ParameterDescriptor(description=description, read_only=read_only)
    if value_range is not None:
        low, high = value_range
        if isinstance(default, bool):
            pass
        elif isinstance(default, int):
            descriptor.integer_range = int_range(int(low), int(high))
        elif isinstance(default, float):
            descriptor.floating_point_range = float_range(low, high)
        else:
            descriptor.additional_constraints = f'each element in [{low}, {high}]'
    return node.declare_parameter(name, default, descriptor).value


def check_ranges(
    parameters: Sequence[Parameter],
    ranges: dict[str, tuple[float, float]],
    lengths: dict[str, int] | None = None,
) -> SetParametersResult:
    """Validate list parameters element-wise (finite, in range, right length).

    Returns a failed :class:`SetParametersResult` whose ``reason`` names the parameter and
    element; rclpy then refuses the whole set and keeps the old values.
    """
    lengths = lengths or {}
    for parameter in parameters:
        value = parameter.value
        if isinstance(value, array.array):  # array parameters set via the service arrive so
            value = list(value)
        if parameter.name in lengths and (
            not isinstance(value, list | tuple) or len(value) != lengths[parameter.name]
        ):
            size = len(value) if isinstance(value, list | tuple) else 1
            return SetParametersResult(
                successful=False,
                reason=f'{parameter.name}: expected {lengths[parameter.name]} values, got {size}',
            )
        if parameter.name not in ranges:
            continue
        low, high = ranges[parameter.name]
        values = value if isinstance(value, list | tuple) else [value]
        for index, item in enumerate(values):
            is_number = isinstance(item, int | float) and not isinstance(item, bool)
            if not is_number or not math.isfinite(item):
                return SetParametersResult(
                    successful=False, reason=f'{parameter.name}[{index}]: not a finite number'
                )
            if not low <= item <= high:
                return SetParametersResult(
                    successful=False,
                    reason=f'{parameter.name}[{index}]: {item} outside [{low}, {high}]',
                )
    return SetParametersResult(successful=True)


# --------------------------------------------------------------------------- health


class StaleInput:
    """Tracks the age of an input on the steady (monotonic) clock.

    Steady time is used on purpose, also under ``use_sim_time``: a paused or dead simulator
    stops ``/clock``, and the safety stop must still fire.
    """

    def __init__(self, timeout_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.timeout_s = timeout_s
        self._clock = clock
        self._last: float | None = None

    def mark(self) -> None:
        """Record that a good message has just arrived."""
        self._last = self._clock()

    def age_s(self) -> float:
        """Seconds since the last good message; infinity before the first one."""
        return math.inf if self._last is None else self._clock() - self._last

    @property
    def is_stale(self) -> bool:
        return self.age_s() > self.timeout_s


class ZeroOutputSince:
    """Since when a node's output has been all zeros, on the steady clock (s): the node's own
    record of when its safety stop began, reported on ``/diagnostics`` as
    ``zero_output_since_s`` (-1 while the last output was not all zeros), so the stop can be
    timed without the delivery delay to whoever observes the output."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._since: float | None = None

    def note(self, nonzero: bool) -> None:
        """Record one published output: whether any of its values was non-zero."""
        if nonzero:
            self._since = None
        elif self._since is None:
            self._since = self._clock()

    def report(self) -> str:
        """Steady time of the first of the current run of all-zero outputs, s, to the
        microsecond (``.6g`` would round a steady time of hours to 0.1 s); '-1' if none."""
        return '-1' if self._since is None else f'{self._since:.6f}'


class Diagnostics:
    """Publishes one DiagnosticStatus for the node on ``/diagnostics`` at a fixed rate.

    Call :meth:`update` from callbacks with the current level, message and key values; the
    periodic publish keeps the last update, so it reflects the node's state even when idle.
    """

    OK = DiagnosticStatus.OK
    WARN = DiagnosticStatus.WARN
    ERROR = DiagnosticStatus.ERROR
    STALE = DiagnosticStatus.STALE

    def __init__(
        self,
        node: Node,
        hardware_id: str = 'spine',
        period_s: float = 0.5,
        refresh: Callable[[], None] | None = None,
    ) -> None:
        self._node = node
        self._hardware_id = hardware_id
        self._publisher = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._level = DiagnosticStatus.OK
        self._message = 'starting'
        self._values: dict[str, str] = {}
        self._refresh = refresh
        # Steady clock: diagnostics keep flowing when /clock stops (a dead simulator).
        self._timer = node.create_timer(period_s, self.publish, clock=steady_clock())

    def update(self, level: bytes | int, message: str, **values: Any) -> None:
        self._level = level if isinstance(level, bytes) else bytes([level])
        self._message = message
        self._values.update({key: _format_value(value) for key, value in values.items()})

    def publish(self) -> None:
        """Publish the current status; calls ``refresh`` first (if given) to update it.

        ``refresh`` lets a node keep cheap counters in its hot path and format them only here,
        at the diagnostics rate, instead of on every message.
        """
        if self._refresh is not None:
            self._refresh()
        status = DiagnosticStatus(
            level=self._level,
            name=f'{self._node.get_fully_qualified_name()}',
            message=self._message,
            hardware_id=self._hardware_id,
            values=[KeyValue(key=key, value=value) for key, value in sorted(self._values.items())],
        )
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(array)


def _format_value(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, np.ndarray | list | tuple):
        return '[' + ', '.join(_format_value(item) for item in value) + ']'
    return str(value)


def steady_clock() -> Clock:
    """A steady (monotonic) clock for watchdog timers: it runs on also under ``use_sim_time``."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def stamp_to_seconds(stamp: Any) -> float:
    """A builtin_interfaces/Time as float seconds."""
    return stamp.sec + stamp.nanosec * 1e-9


class ParameterError(ValueError):
    """A parameter value is refused at start; the text names the parameter and the range."""


def load_torque_map(path: str, coil2_path: str = '') -> TorqueMap:
    """The torque map of the parameters ``torque_map_file`` / ``torque_map_coil2_file``:
    the shipped map for ``''``, else the CSV file(s) (coil 2 mirrored without its own).

    Raises:
        ParameterError: naming the parameter: a missing or malformed file, a coil-2 map
            without a coil-1 map.
    """
    if not path:
        if coil2_path:
            raise ParameterError('torque_map_coil2_file: needs torque_map_file as well')
        return default_torque_map()
    for name, value in (('torque_map_file', path), ('torque_map_coil2_file', coil2_path)):
        if value and not Path(value).is_file():
            raise ParameterError(f'{name}: no such file {value!r}')
    try:
        return load_torque_map_csv(path, coil2_path or None)
    except ConfigError as error:
        raise ParameterError(f'torque_map_file: {error}') from None


EXECUTORS: tuple[str, ...] = ('events', 'single', 'multi')
"""Executors a spine process can spin: rclpy's ``experimental.EventsExecutor`` (callbacks
dispatched from C++; measured here at a third of the SingleThreadedExecutor's CPU per message),
``SingleThreadedExecutor`` and ``MultiThreadedExecutor``."""

DEFAULT_EXECUTOR = 'events'
"""What every node process and ``spine_bringup --single-process`` spin by default."""

SPIN_SLICE_S = 0.1
"""Longest single ``spin`` call, s. A signal handler only runs when Python code runs in the main
thread, so this bounds how late an idle executor notices SIGINT/SIGTERM. It is also needed:
rclpy 7.1's EventsExecutor busy-waits (a whole core) when spun without a timeout."""


class ShutdownRequest:
    """SIGINT and SIGTERM, while in its ``with`` block, complete :attr:`future` (with the
    signal number) instead of raising or shutting rclpy down from the signal handler.

    The spinning executor is then stopped by the future (see :func:`spin_until_shutdown`) and
    the context is shut down after it, never under it. rclpy's own handlers shut the context
    down from the signal and then raise KeyboardInterrupt, which under the EventsExecutor
    mostly lands inside a callback: the executor logs it as a FATAL callback exception with
    its traceback, and a publish or take in progress fails on the invalid context. The first
    signal restores the previous handlers, so a second one acts as usual (Ctrl-C twice
    forces a KeyboardInterrupt, a second SIGTERM terminates).
    """

    def __init__(self) -> None:
        import signal

        from rclpy.task import Future

        self.future = Future()
        self._signals = (signal.SIGINT, signal.SIGTERM)
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> ShutdownRequest:
        import signal

        self._previous = {signum: signal.signal(signum, self._handle) for signum in self._signals}
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._restore()

    def _handle(self, signum: int, _frame: object) -> None:
        self._restore()
        if not self.future.done():
            self.future.set_result(signum)

    def _restore(self) -> None:
        import signal

        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous = {}


def create_executor(kind: str, nodes: Sequence[Node]) -> tuple[Any, str]:
    """An executor of ``kind`` (one of :data:`EXECUTORS`) with ``nodes`` added to it, and the
    kind actually used.

    rclpy 7.1's EventsExecutor refuses guard conditions (it raises on its first spin), so for
    a node that has one 'events' falls back to 'single', which the node logs (none of the
    spine's nodes has one: ``hw_bridge`` wakes its executor with a timer).

    Raises:
        ValueError: ``kind`` is not one of :data:`EXECUTORS`.
    """
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    if kind not in EXECUTORS:
        raise ValueError(f'executor: expected one of {", ".join(EXECUTORS)}, got {kind!r}')
    guarded = [node for node in nodes if list(node.guards)]
    if kind == 'events' and guarded:
        guarded[0].get_logger().info(
            'spinning with the SingleThreadedExecutor: this rclpy\'s EventsExecutor does not '
            'support guard conditions')
        kind = 'single'
    executor: Any
    context = nodes[0].context if nodes else None  # the nodes' (the default one normally)
    if kind == 'events':
        from rclpy.experimental import EventsExecutor

        executor = EventsExecutor(context=context)
    elif kind == 'multi':
        executor = MultiThreadedExecutor(context=context)
    else:
        executor = SingleThreadedExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    return executor, kind


def spin_until_shutdown(executor: Any, request: ShutdownRequest) -> None:
    """Spin ``executor`` until ``request`` sees SIGINT/SIGTERM or its context is shut down.

    The EventsExecutor spins until the request's future completes (it stops at once when the
    signal handler runs inside one of its callbacks); rclpy's Python executors spin one
    callback at a time, as ``rclpy.spin`` does (their ``spin_until_future_complete`` would
    leave two done-callbacks on the future per call).

    Raises:
        ExternalShutdownException: the context was shut down while spinning (EventsExecutor).
    """
    from rclpy.executors import Executor

    while not request.future.done() and executor.context.ok():
        if isinstance(executor, Executor):
            executor.spin_once(timeout_sec=SPIN_SLICE_S)
        else:
            executor.spin_until_future_complete(request.future, timeout_sec=SPIN_SLICE_S)


def shutdown_executor(executor: Any) -> None:
    """Shut ``executor`` down after the callbacks it is still running have returned.

    rclpy 7.1's ``Executor.shutdown`` skips its wait for running callbacks, and the
    MultiThreadedExecutor runs them in a thread pool it never joins: a callback still running
    then fails on the executor's destroyed guard condition or the node destroyed after it
    ("cannot use Destroyable because destruction was requested", printed at exit as an
    exception never retrieved). Its pool is joined first.
    """
    from concurrent.futures import ThreadPoolExecutor

    workers = getattr(executor, '_executor', None)  # the MultiThreadedExecutor's pool
    if isinstance(workers, ThreadPoolExecutor):
        workers.shutdown(wait=True)
    executor.shutdown()


def undeclared_parameters(node: Node, sections: dict[str, dict[str, Any]]) -> list[str]:
    """Keys of parameter-file sections that name ``node`` (their last token is its name, not
    a wildcard) and match no parameter it declared: a typo, or a key for another node."""
    name = node.get_fully_qualified_name()
    unknown = []
    for pattern, values in sections.items():
        if pattern.rsplit('/', 1)[-1] != node.get_name() or not node_pattern_matches(pattern, name):
            continue
        unknown += [f'{pattern}: {key}' for key in values if not node.has_parameter(key)]
    return unknown


def _unknown_option_hint(unknown: Sequence[str]) -> str:
    ros_like = [arg for arg in unknown if arg in ('--params-file', '-p', '--param', '-r',
                                                   '--remap', '--log-level')
                or ':=' in arg]
    if ros_like:
        return (f'ROS arguments go after --ros-args: did you mean --ros-args '
                f'{" ".join(unknown)}?')
    return 'see --help for the options; ROS arguments go after --ros-args'


def run_node(
    factory: Callable[[], Node],
    args: Sequence[str] | None,
    description: str,
    epilog: str = '',
) -> int:
    """The shared ``main`` of the spine nodes; returns the process exit code.

    Parses ``--help`` and ``--executor`` (one of :data:`EXECUTORS`, default
    :data:`DEFAULT_EXECUTOR`) with argparse before ROS starts (everything else goes to rclpy),
    builds the node with ``factory``, spins until SIGINT/SIGTERM (:class:`ShutdownRequest`)
    and shuts down cleanly (exit 0). Exit code 2, with the reason on stderr: an option this
    executable does not know (ROS arguments belong after ``--ros-args``), a ``--params-file``
    that is missing or not valid YAML, ROS arguments rcl refuses, a parameter refused at
    start (out of range, wrong length, unreadable file). Keys of a parameter file that name
    this node but match none of its parameters are warned about.
    """
    import argparse
    import sys

    import rclpy
    from rclpy.exceptions import (
        InvalidParameterTypeException,
        InvalidParameterValueException,
        ParameterException,
    )
    from rclpy.executors import ExternalShutdownException
    from rclpy.impl.implementation_singleton import rclpy_implementation
    from rclpy.signals import SignalHandlerOptions

    RCLError = rclpy_implementation.RCLError  # noqa: N806 - an exception class

    argv = list(sys.argv if args is None else args)
    parser = argparse.ArgumentParser(
        prog=Path(argv[0]).name if argv else None,
        description=description,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        '--executor', choices=EXECUTORS, default=DEFAULT_EXECUTOR,
        help=f'rclpy executor to spin with (default {DEFAULT_EXECUTOR}: EventsExecutor)')
    # Only the arguments before --ros-args are ours; ROS arguments go to rclpy untouched.
    ros_start = argv.index('--ros-args') if '--ros-args' in argv else len(argv)
    options, unknown = parser.parse_known_args(argv[1:ros_start])
    if unknown:
        parser.error(f'unrecognized arguments: {" ".join(unknown)} '
                     f'({_unknown_option_hint(unknown)})')
    ros_args = argv[ros_start:]
    sections: dict[str, dict[str, Any]] = {}
    try:
        for path in params_files(ros_args):
            for pattern, values in read_params_file(path).items():
                sections.setdefault(pattern, {}).update(values)
    except ParamsFileError as error:
        print(f'[ERROR] {error}', file=sys.stderr)
        return 2
    node: Node | None = None
    executor: Any = None
    code = 0
    initialised = False
    with ShutdownRequest() as request:
        try:
            try:
                rclpy.init(args=[argv[0] if argv else 'node', *ros_args],
                           signal_handler_options=SignalHandlerOptions.NO)
            except RCLError as error:
                print(f'[ERROR] ROS arguments refused ({" ".join(ros_args)}): {error}',
                      file=sys.stderr)
                return 2
            initialised = True
            node = factory()
            for key in undeclared_parameters(node, sections):
                node.get_logger().warning(
                    f'parameter file key matches no parameter of this node: {key}')
            executor, _ = create_executor(options.executor, [node])
            spin_until_shutdown(executor, request)
        except ExternalShutdownException:
            pass
        except (RCLError, RuntimeError):
            # A context shut down by other means than our signals (a callback) can leave a
            # publish or take failing on the invalid context: not an error then.
            if rclpy.ok() or not initialised:
                raise
        except (
            ParameterError,
            InvalidParameterValueException,
            InvalidParameterTypeException,
            ParameterException,
        ) as error:
            print(f'[ERROR] parameter refused: {error}', file=sys.stderr)
            code = 2
        finally:
            if executor is not None:
                shutdown_executor(executor)
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()
    return code
