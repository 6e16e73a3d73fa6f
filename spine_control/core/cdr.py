"""ROS-free CDR codec of the control-path messages, for raw (``bytes``) publish and subscribe.

Reads and writes the serialized form (XCDR1, plain CDR little endian, as rmw_fastrtps puts on
the wire and ``rclpy.serialization.serialize_message`` returns) of ``sensor_msgs/JointState``
(stamp, frame_id, name[], position[] rad, velocity[] rad/s, effort[] N·m or A) and
``std_msgs/Float64MultiArray`` (layout, data[]), so a node can subscribe with ``raw=True`` and
publish ``bytes``, skipping rclpy's per-message conversion. Reading ignores padding and bytes
after the last field and is otherwise strict: anything that is not a well-formed message
raises :class:`CdrError` naming the field (NaN and infinite floats are valid CDR: checking
them is the caller's job). :class:`JointStateCodec` and :class:`Float64MultiArrayCodec` fix a
layout once for a one-``struct`` fast path, falling back to :func:`decode_joint_state` /
:func:`decode_float64_multi_array` for any other layout. docs/design.md, "Raw messages",
describes the wire format, the reading rules and the fast path in full.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import NamedTuple

ENCAPSULATION_HEADER = b'\x00\x01\x00\x00'
"""XCDR1 (plain CDR) little endian, options 0: the first 4 bytes of every message."""

_HEADER_SIZE = len(ENCAPSULATION_HEADER)
_INT32_RANGE = (-(2**31), 2**31 - 1)
_UINT32_RANGE = (0, 2**32 - 1)
_MIN_STRING_SIZE = 5
"""A serialized string is at least its uint32 length and its NUL."""

Buffer = bytes | bytearray | memoryview


class CdrError(ValueError):
    """Serialized data that is not a well-formed message; the text names the field."""


class JointStateData(NamedTuple):
    """A ``sensor_msgs/msg/JointState`` in plain Python (what the codecs read and write).

    Attributes:
        sec: header.stamp.sec, s (int32).
        nanosec: header.stamp.nanosec, ns (uint32).
        frame_id: header.frame_id.
        name: joint names.
        position: rad (or m), one per name or empty.
        velocity: rad/s, one per name or empty.
        effort: N·m, one per name or empty.
    """

    sec: int
    nanosec: int
    frame_id: str
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class MultiArrayDimensionData(NamedTuple):
    """A ``std_msgs/msg/MultiArrayDimension``: ``label``, ``size`` and ``stride`` (uint32)."""

    label: str
    size: int
    stride: int


class Float64MultiArrayData(NamedTuple):
    """A ``std_msgs/msg/Float64MultiArray``: ``layout.dim``, ``layout.data_offset``, ``data``."""

    dim: tuple[MultiArrayDimensionData, ...]
    data_offset: int
    data: tuple[float, ...]


# --------------------------------------------------------------------------- writing


class _Writer:
    """Appends CDR fields to a buffer, zero padding, and records where the padding went."""

    def __init__(self, message: str) -> None:
        self.message = message
        self.buffer = bytearray(ENCAPSULATION_HEADER)
        self.pads: list[tuple[int, int]] = []

    def _align(self, size: int) -> None:
        pad = -(len(self.buffer) - _HEADER_SIZE) % size
        if pad:
            self.pads.append((len(self.buffer), len(self.buffer) + pad))
            self.buffer += bytes(pad)

    def _integer(self, code: str, bounds: tuple[int, int], value: int, field: str) -> None:
        if isinstance(value, bool) or not isinstance(value, int):
            raise CdrError(f'{self.message}.{field}: expected an integer, got {value!r}')
        if not bounds[0] <= value <= bounds[1]:
            raise CdrError(f'{self.message}.{field}: {value} is outside [{bounds[0]}, {bounds[1]}]')
        self._align(4)
        self.buffer += struct.pack(code, value)

    def int32(self, value: int, field: str) -> None:
        self._integer('<i', _INT32_RANGE, value, field)

    def uint32(self, value: int, field: str) -> None:
        self._integer('<I', _UINT32_RANGE, value, field)

    def string(self, value: str, field: str) -> None:
        if not isinstance(value, str):
            raise CdrError(f'{self.message}.{field}: expected a str, got {value!r}')
        try:
            encoded = value.encode('utf-8')
        except UnicodeEncodeError as error:
            raise CdrError(f'{self.message}.{field}: not encodable as UTF-8 ({error})') from None
        if b'\x00' in encoded:
            raise CdrError(f'{self.message}.{field}: contains a NUL character')
        self.uint32(len(encoded) + 1, field)
        self.buffer += encoded + b'\x00'

    def strings(self, values: Sequence[str], field: str) -> None:
        self.uint32(len(values), f'{field} count')
        for index, value in enumerate(values):
            self.string(value, f'{field}[{index}]')

    def float64s(self, values: Sequence[float], field: str) -> tuple[int, int]:
        """Write a float64 sequence; returns the byte range of its elements."""
        self.uint32(len(values), f'{field} count')
        if values:
            self._align(8)
        start = len(self.buffer)
        try:
            self.buffer += struct.pack(f'<{len(values)}d', *values)
        except struct.error as error:
            raise CdrError(f'{self.message}.{field}: {error}') from None
        return start, len(self.buffer)


def _write_joint_state(writer: _Writer, state: JointStateData) -> list[tuple[int, int, str]]:
    """Write ``state``; returns the stamp's and the float arrays' (start, end, struct code)."""
    writer.int32(state.sec, 'header.stamp.sec')
    writer.uint32(state.nanosec, 'header.stamp.nanosec')
    variable = [(_HEADER_SIZE, _HEADER_SIZE + 8, 'iI')]
    writer.string(state.frame_id, 'header.frame_id')
    writer.strings(state.name, 'name')
    for field in ('position', 'velocity', 'effort'):
        values = getattr(state, field)
        start, end = writer.float64s(values, field)
        variable.append((start, end, f'{len(values)}d'))
    return variable


def _write_float64_multi_array(
    writer: _Writer, array: Float64MultiArrayData
) -> list[tuple[int, int, str]]:
    """Write ``array``; returns the data's (start, end, struct code)."""
    writer.uint32(len(array.dim), 'layout.dim count')
    for index, dim in enumerate(array.dim):
        writer.string(dim.label, f'layout.dim[{index}].label')
        writer.uint32(dim.size, f'layout.dim[{index}].size')
        writer.uint32(dim.stride, f'layout.dim[{index}].stride')
    writer.uint32(array.data_offset, 'layout.data_offset')
    start, end = writer.float64s(array.data, 'data')
    return [(start, end, f'{len(array.data)}d')]


def encode_joint_state(state: JointStateData) -> bytes:
    """Serialize a JointState, byte for byte as rmw_fastrtps does (padding zeroed).

    Raises:
        CdrError: naming the field: a stamp out of int32/uint32 range, a string with a NUL or
            not encodable, a non-number in an array.
    """
    writer = _Writer('JointState')
    _write_joint_state(writer, state)
    return bytes(writer.buffer)


def encode_float64_multi_array(array: Float64MultiArrayData) -> bytes:
    """Serialize a Float64MultiArray, byte for byte as rmw_fastrtps does (padding zeroed).

    Raises:
        CdrError: naming the field (out-of-range uint32, bad label, non-number in data).
    """
    writer = _Writer('Float64MultiArray')
    _write_float64_multi_array(writer, array)
    return bytes(writer.buffer)


# --------------------------------------------------------------------------- reading


class _Reader:
    """Reads CDR fields from a buffer with bounds checks; errors name the field."""

    def __init__(self, data: Buffer, message: str) -> None:
        self.data = data
        self.message = message
        self.end = len(data)
        if self.end < _HEADER_SIZE:
            raise CdrError(
                f'{message}: truncated: {self.end} bytes, not even the 4-byte encapsulation header'
            )
        header = bytes(data[:_HEADER_SIZE])
        if header != ENCAPSULATION_HEADER:
            kind = 'big-endian CDR is not supported; ' if header[:2] == b'\x00\x00' else ''
            raise CdrError(
                f'{message}: encapsulation header {header.hex(" ")}: {kind}expected 00 01 00 00 '
                '(XCDR1 little endian, options 0)'
            )
        self.offset = _HEADER_SIZE

    def _take(self, size: int, alignment: int, field: str) -> int:
        """Align, check that ``size`` bytes follow, advance; returns the start offset."""
        start = self.offset + (-(self.offset - _HEADER_SIZE) % alignment)
        if start + size > self.end:
            raise CdrError(
                f'{self.message}.{field}: truncated: needs {size} bytes at offset {start}, '
                f'the data has {self.end}'
            )
        self.offset = start + size
        return start

    def int32(self, field: str) -> int:
        return struct.unpack_from('<i', self.data, self._take(4, 4, field))[0]

    def uint32(self, field: str) -> int:
        return struct.unpack_from('<I', self.data, self._take(4, 4, field))[0]

    def count(self, field: str, element_size: int, what: str) -> int:
        """A sequence count, refused when its elements cannot fit in the bytes left."""
        count = self.uint32(f'{field} count')
        left = self.end - self.offset
        if count * element_size > left:
            raise CdrError(
                f'{self.message}.{field}: sequence count {count} needs at least '
                f'{count * element_size} bytes of {what}, only {left} left'
            )
        return count

    def string(self, field: str) -> str:
        length = self.uint32(f'{field} length')
        if length == 0:
            raise CdrError(f'{self.message}.{field}: string length 0 (a CDR string holds its NUL)')
        start = self._take(length, 1, field)
        raw = self.data[start:start + length - 1]
        if self.data[start + length - 1] != 0:
            raise CdrError(f'{self.message}.{field}: string not NUL-terminated')
        if 0 in raw:
            raise CdrError(f'{self.message}.{field}: string contains a NUL before its end')
        try:
            return str(raw, 'utf-8')
        except UnicodeDecodeError as error:
            raise CdrError(f'{self.message}.{field}: string not UTF-8 ({error})') from None

    def strings(self, field: str) -> tuple[str, ...]:
        count = self.count(field, _MIN_STRING_SIZE, 'strings')
        return tuple(self.string(f'{field}[{index}]') for index in range(count))

    def float64s(self, field: str) -> tuple[float, ...]:
        count = self.count(field, 8, 'float64')
        if not count:
            return ()
        return struct.unpack_from(f'<{count}d', self.data, self._take(8 * count, 8, field))


def decode_joint_state(data: Buffer) -> JointStateData:
    """Read a serialized JointState (any layout); trailing bytes are ignored.

    Raises:
        CdrError: naming the field, on any malformation (module docstring).
    """
    reader = _Reader(data, 'JointState')
    sec = reader.int32('header.stamp.sec')
    nanosec = reader.uint32('header.stamp.nanosec')
    frame_id = reader.string('header.frame_id')
    name = reader.strings('name')
    position = reader.float64s('position')
    velocity = reader.float64s('velocity')
    effort = reader.float64s('effort')
    return JointStateData(sec, nanosec, frame_id, name, position, velocity, effort)


def decode_float64_multi_array(data: Buffer) -> Float64MultiArrayData:
    """Read a serialized Float64MultiArray (any layout); trailing bytes are ignored.

    Raises:
        CdrError: naming the field, on any malformation (module docstring).
    """
    reader = _Reader(data, 'Float64MultiArray')
    # A dimension is at least a string and two uint32.
    count = reader.count('layout.dim', _MIN_STRING_SIZE + 8, 'dimensions')
    dims = []
    for index in range(count):
        label = reader.string(f'layout.dim[{index}].label')
        size = reader.uint32(f'layout.dim[{index}].size')
        stride = reader.uint32(f'layout.dim[{index}].stride')
        dims.append(MultiArrayDimensionData(label, size, stride))
    data_offset = reader.uint32('layout.data_offset')
    return Float64MultiArrayData(tuple(dims), data_offset, reader.float64s('data'))


# --------------------------------------------------------------------------- fixed layouts


class _FixedLayout:
    """A message of one fixed layout: constant bytes around variable fields (both messages
    end with a float64 array, possibly empty, so nothing constant follows the last one).

    ``packer.pack(*args)`` takes, for each variable field in order, the constant bytes before
    it (:attr:`constants`, padding zeroed) and then its values; ``unpacker.unpack_from``
    returns only the variable values; :meth:`matches` checks the constant bytes that are not
    padding, with one more ``unpack_from``.
    """

    def __init__(self, writer: _Writer, variable: list[tuple[int, int, str]]) -> None:
        buffer = bytes(writer.buffer)
        self.size = len(buffer)
        pack_format, unpack_format = ['<'], ['<']
        self.constants: list[bytes] = []
        position = 0
        for start, end, code in variable:
            self.constants.append(buffer[position:start])
            pack_format.append(f'{start - position}s{code}')
            unpack_format.append(f'{start - position}x{code}')
            position = end
        self.packer = struct.Struct(''.join(pack_format))
        self.unpacker = struct.Struct(''.join(unpack_format))
        # The constant byte ranges minus the padding, as 's' fields; everything else skipped.
        skipped = sorted([(start, end) for start, end, _ in variable] + writer.pads)
        check_format, expected = ['<'], []
        position = 0
        for start, end in skipped:
            if start > position:
                check_format.append(f'{start - position}s')
                expected.append(buffer[position:start])
            if end > max(start, position):
                check_format.append(f'{end - max(start, position)}x')
            position = max(position, end)
        self._checker = struct.Struct(''.join(check_format))
        self._expected = tuple(expected)

    def matches(self, data: Buffer) -> bool:
        """Whether ``data`` is a message of this layout (plus ignored trailing bytes)."""
        return len(data) >= self.size and self._checker.unpack_from(data) == self._expected


def _check_length(field: str, values: Sequence[float], expected: int) -> None:
    if len(values) != expected:
        raise CdrError(
            f'{field}: expected {expected} values for this layout, got {len(values)}'
        )


class JointStateCodec:
    """Encoder and fast decoder of JointStates with one fixed layout.

    Args:
        name: the joint names, in order (e.g. ``nodes.common.JOINT_NAMES``).
        frame_id: header.frame_id.
        velocity: the messages carry one velocity per joint (else an empty velocity).
        effort: the messages carry one effort per joint (else an empty effort).
        position: the messages carry one position per joint (else an empty position).

    Raises:
        CdrError: a name or frame_id that CDR cannot carry (NUL, not encodable).
    """

    def __init__(
        self,
        name: Sequence[str],
        *,
        frame_id: str = '',
        velocity: bool = True,
        effort: bool = False,
        position: bool = True,
    ) -> None:
        self.name = tuple(name)
        self.frame_id = frame_id
        count = len(self.name)
        self._counts = (count if position else 0, count if velocity else 0,
                        count if effort else 0)
        zeros = (0.0,) * count
        prototype = JointStateData(0, 0, frame_id, self.name, zeros if position else (),
                                   zeros if velocity else (), zeros if effort else ())
        writer = _Writer('JointState')
        self._layout = _FixedLayout(writer, _write_joint_state(writer, prototype))
        self._pack = self._layout.packer.pack
        self._unpack_from = self._layout.unpacker.unpack_from
        self._constants = tuple(self._layout.constants)
        position_end = 2 + self._counts[0]
        velocity_end = position_end + self._counts[1]
        self._slices = (slice(2, position_end), slice(position_end, velocity_end),
                        slice(velocity_end, None))

    @property
    def size(self) -> int:
        """Length of every message of this layout, bytes."""
        return self._layout.size

    def encode(
        self,
        sec: int,
        nanosec: int,
        position: Sequence[float],
        velocity: Sequence[float] = (),
        effort: Sequence[float] = (),
    ) -> bytes:
        """Serialize one JointState of this layout: stamp ``sec`` (int32) + ``nanosec``
        (uint32), and exactly one value per joint in each of position, velocity and effort
        that the layout has; an array the layout leaves empty must be empty.

        Raises:
            CdrError: a wrong array length naming the field, a stamp out of range or a
                non-number.
        """
        positions, velocities, efforts = self._counts
        _check_length('JointState.position', position, positions)
        _check_length('JointState.velocity', velocity, velocities)
        _check_length('JointState.effort', effort, efforts)
        head, before_position, before_velocity, before_effort = self._constants
        try:
            return self._pack(head, sec, nanosec, before_position, *position,
                              before_velocity, *velocity, before_effort, *effort)
        except struct.error as error:
            raise CdrError(f'JointState: header.stamp or an array: {error}') from None

    def decode(self, data: Buffer) -> JointStateData:
        """Read a serialized JointState: one ``unpack_from`` when it has this layout (names,
        frame_id and array lengths; ``name`` is then this codec's tuple), otherwise the
        general :func:`decode_joint_state`.

        Raises:
            CdrError: naming the field, on any malformation.
        """
        if not self._layout.matches(data):
            return decode_joint_state(data)
        values = self._unpack_from(data)
        position, velocity, effort = self._slices
        return JointStateData(values[0], values[1], self.frame_id, self.name,
                              values[position], values[velocity], values[effort])


class Float64MultiArrayCodec:
    """Encoder and fast decoder of Float64MultiArrays with one fixed layout and length.

    Args:
        length: number of data values.
        dim: layout.dim; empty by default (what ``ros2 topic pub`` sends).
        data_offset: layout.data_offset.

    Raises:
        CdrError: a dimension CDR cannot carry (label with NUL, size out of uint32 range).
    """

    def __init__(
        self, length: int, dim: Sequence[MultiArrayDimensionData] = (), data_offset: int = 0
    ) -> None:
        self.length = length
        self.dim = tuple(MultiArrayDimensionData(*item) for item in dim)
        self.data_offset = data_offset
        prototype = Float64MultiArrayData(self.dim, data_offset, (0.0,) * length)
        writer = _Writer('Float64MultiArray')
        self._layout = _FixedLayout(writer, _write_float64_multi_array(writer, prototype))
        self._pack = self._layout.packer.pack
        self._unpack_from = self._layout.unpacker.unpack_from
        self._head = self._layout.constants[0]

    @classmethod
    def labelled(cls, labels: Sequence[str]) -> Float64MultiArrayCodec:
        """The layout of ``nodes.common.make_array``: one dimension labelled with the element
        names joined by commas, size = stride = their number."""
        count = len(labels)
        return cls(count, (MultiArrayDimensionData(','.join(labels), count, count),))

    @property
    def size(self) -> int:
        """Length of every message of this layout, bytes."""
        return self._layout.size

    def encode(self, values: Sequence[float]) -> bytes:
        """Serialize ``values`` (exactly :attr:`length` floats) with this layout.

        Raises:
            CdrError: a wrong length or a non-number.
        """
        _check_length('Float64MultiArray.data', values, self.length)
        try:
            return self._pack(self._head, *values)
        except struct.error as error:
            raise CdrError(f'Float64MultiArray.data: {error}') from None

    def decode(self, data: Buffer) -> Float64MultiArrayData:
        """Read a serialized Float64MultiArray: one ``unpack_from`` when it has this layout
        (``dim`` is then this codec's tuple), otherwise the general
        :func:`decode_float64_multi_array` (any layout and length: check ``len(data)``).

        Raises:
            CdrError: naming the field, on any malformation.
        """
        if not self._layout.matches(data):
            return decode_float64_multi_array(data)
        return Float64MultiArrayData(self.dim, self.data_offset, self._unpack_from(data))


# --------------------------------------------------------------------------- /clock

_CLOCK = struct.Struct('<4siI')


def encode_clock(sec: int, nanosec: int) -> bytes:
    """Serialize a ``rosgraph_msgs/msg/Clock`` (one ``builtin_interfaces/Time``).

    Raises:
        CdrError: a stamp out of the int32 / uint32 range.
    """
    try:
        return _CLOCK.pack(ENCAPSULATION_HEADER, sec, nanosec)
    except struct.error as error:
        raise CdrError(f'Clock.clock: {error}') from None
