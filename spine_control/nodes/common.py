"""Message plumbing of the spine nodes: QoS profiles, message conversion, raw readers.

Everything here is thin glue between ROS messages and the ROS-free core; no control logic.
The nodes' parameters are in :mod:`spine_control.nodes.parameters`, their health (staleness,
``/diagnostics``) in :mod:`spine_control.nodes.health`, executors and the shared ``main`` in
:mod:`spine_control.nodes.executors`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.cdr import (
    CdrError,
    Float64MultiArrayCodec,
    JointStateCodec,
)
from spine_control.core.errors import MessageError
from spine_control.core.params import N_JOINTS
from spine_control.core.stamps import NS_PER_S, stamp_to_seconds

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
        return stamp_to_seconds(self)

    @property
    def stamp_ns(self) -> int:
        """header.stamp as integer nanoseconds."""
        return self.sec * NS_PER_S + self.nanosec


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


