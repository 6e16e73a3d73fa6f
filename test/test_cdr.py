"""The ROS-free CDR codec against rclpy's own serialization, malformed input, the wire."""

from __future__ import annotations

import contextlib
import math
import struct
import subprocess
import sys

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

from spine_control.core.cdr import (
    ENCAPSULATION_HEADER,
    CdrError,
    Float64MultiArrayCodec,
    Float64MultiArrayData,
    JointStateCodec,
    JointStateData,
    MultiArrayDimensionData,
    decode_float64_multi_array,
    decode_joint_state,
    encode_clock,
    encode_float64_multi_array,
    encode_joint_state,
)

JOINTS = tuple(f'joint_{index}' for index in range(1, 6))
COILS = tuple(f'j{joint}c{coil}' for joint in range(1, 6) for coil in (1, 2))

# --- an independent reference layout ------------------------------------------------------------


def _string(text: str) -> list[tuple[int, bytes]]:
    encoded = text.encode('utf-8') + b'\x00'
    return [(4, struct.pack('<I', len(encoded))), (1, encoded)]


def _doubles(values: tuple[float, ...]) -> list[tuple[int, bytes]]:
    items = [(4, struct.pack('<I', len(values)))]
    if values:
        items.append((8, struct.pack(f'<{len(values)}d', *values)))
    return items


def _layout(items: list[tuple[int, bytes]]) -> tuple[bytes, set[int]]:
    """CDR bytes of ``(alignment, bytes)`` items with zero padding, and the padding offsets."""
    out, pads = bytearray(ENCAPSULATION_HEADER), set()
    for alignment, chunk in items:
        while (len(out) - 4) % alignment:
            pads.add(len(out))
            out.append(0)
        out += chunk
    return bytes(out), pads


def _joint_state_layout(state: JointStateData) -> tuple[bytes, set[int]]:
    items = [(4, struct.pack('<iI', state.sec, state.nanosec)), *_string(state.frame_id),
             (4, struct.pack('<I', len(state.name)))]
    for name in state.name:
        items += _string(name)
    for values in (state.position, state.velocity, state.effort):
        items += _doubles(values)
    return _layout(items)


def _array_layout(array: Float64MultiArrayData) -> tuple[bytes, set[int]]:
    items = [(4, struct.pack('<I', len(array.dim)))]
    for dim in array.dim:
        items += [*_string(dim.label), (4, struct.pack('<II', dim.size, dim.stride))]
    items += [(4, struct.pack('<I', array.data_offset)), *_doubles(array.data)]
    return _layout(items)


def _assert_equal_to_rclpy(ours: bytes, theirs: bytes, pads: set[int]) -> None:
    """``ours`` is rclpy's serialization except in the padding (rclpy leaves it
    uninitialised, we write zeros) and rclpy's trailing size-estimate slack."""
    assert len(theirs) >= len(ours)
    masked = bytes(0 if index in pads else byte for index, byte in enumerate(theirs[:len(ours)]))
    assert masked == ours


# --- messages ------------------------------------------------------------------------------------

texts = st.text(st.characters(exclude_categories=('Cs',), exclude_characters='\x00'), max_size=12)
floats = st.floats(allow_nan=True, allow_infinity=True)
float_arrays = st.lists(floats, max_size=8).map(tuple)
int32 = st.integers(-(2**31), 2**31 - 1)
uint32 = st.integers(0, 2**32 - 1)
joint_states = st.builds(
    JointStateData,
    sec=int32,
    nanosec=uint32,
    frame_id=texts,
    name=st.lists(texts, max_size=8).map(tuple),
    position=float_arrays,
    velocity=float_arrays,
    effort=float_arrays,
)
arrays = st.builds(
    Float64MultiArrayData,
    dim=st.lists(st.builds(MultiArrayDimensionData, texts, uint32, uint32), max_size=4).map(tuple),
    data_offset=uint32,
    data=float_arrays,
)


def _bits(values) -> list[bytes]:
    """Floats compared bit for bit (NaN payloads and signed zeros included)."""
    return [struct.pack('<d', value) for value in values]


def _same_state(decoded: JointStateData, expected: JointStateData) -> bool:
    return (
        decoded[:4] == expected[:4]
        and all(_bits(getattr(decoded, f)) == _bits(getattr(expected, f))
                for f in ('position', 'velocity', 'effort'))
    )


def _same_array(decoded: Float64MultiArrayData, expected: Float64MultiArrayData) -> bool:
    return decoded[:2] == expected[:2] and _bits(decoded.data) == _bits(expected.data)


def _to_ros_state(state: JointStateData) -> JointState:
    msg = JointState()
    msg.header.stamp.sec, msg.header.stamp.nanosec = state.sec, state.nanosec
    msg.header.frame_id = state.frame_id
    msg.name = list(state.name)
    msg.position, msg.velocity, msg.effort = state.position, state.velocity, state.effort
    return msg


def _from_ros_state(msg: JointState) -> JointStateData:
    return JointStateData(msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id,
                          tuple(msg.name), tuple(msg.position), tuple(msg.velocity),
                          tuple(msg.effort))


def _to_ros_array(array: Float64MultiArrayData) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=d.label, size=d.size, stride=d.stride)
                      for d in array.dim]
    msg.layout.data_offset = array.data_offset
    msg.data = array.data
    return msg


def _from_ros_array(msg: Float64MultiArray) -> Float64MultiArrayData:
    dims = tuple(MultiArrayDimensionData(d.label, d.size, d.stride) for d in msg.layout.dim)
    return Float64MultiArrayData(dims, msg.layout.data_offset, tuple(msg.data))


# --- equality with rclpy -------------------------------------------------------------------------


@settings(max_examples=400, deadline=None)
@given(state=joint_states)
def test_joint_state_bytes_and_values_equal_rclpy(state):
    ours = encode_joint_state(state)
    reference, pads = _joint_state_layout(state)
    assert ours == reference
    theirs = serialize_message(_to_ros_state(state))
    _assert_equal_to_rclpy(ours, theirs, pads)
    assert _same_state(_from_ros_state(deserialize_message(ours, JointState)), state)
    for raw in (theirs, ours, bytearray(theirs), memoryview(theirs)):
        assert _same_state(decode_joint_state(raw), state)


@settings(max_examples=400, deadline=None)
@given(array=arrays)
def test_float64_multi_array_bytes_and_values_equal_rclpy(array):
    ours = encode_float64_multi_array(array)
    reference, pads = _array_layout(array)
    assert ours == reference
    theirs = serialize_message(_to_ros_array(array))
    _assert_equal_to_rclpy(ours, theirs, pads)
    assert _same_array(_from_ros_array(deserialize_message(ours, Float64MultiArray)), array)
    for raw in (theirs, ours, memoryview(theirs)):
        assert _same_array(decode_float64_multi_array(raw), array)


@settings(max_examples=300, deadline=None)
@given(
    name=st.lists(texts, max_size=8),
    frame_id=texts,
    velocity=st.booleans(),
    effort=st.booleans(),
    with_position=st.booleans(),
    stamp=st.tuples(int32, uint32),
    data=st.data(),
)
def test_joint_state_codec_fast_path_equals_rclpy(
    name, frame_id, velocity, effort, with_position, stamp, data
):
    codec = JointStateCodec(name, frame_id=frame_id, velocity=velocity, effort=effort,
                            position=with_position)
    count = len(name)
    position = data.draw(st.lists(floats, min_size=count, max_size=count).map(tuple)) \
        if with_position else ()
    speeds = data.draw(st.lists(floats, min_size=count, max_size=count).map(tuple)) if velocity \
        else ()
    efforts = data.draw(st.lists(floats, min_size=count, max_size=count).map(tuple)) if effort \
        else ()
    state = JointStateData(*stamp, frame_id, tuple(name), position, speeds, efforts)
    ours = codec.encode(*stamp, position, speeds, efforts)
    assert len(ours) == codec.size
    assert ours == encode_joint_state(state)
    theirs = serialize_message(_to_ros_state(state))
    # rclpy's padding is garbage: the fast path must not look at it.
    for raw in (ours, theirs, bytearray(theirs), memoryview(theirs)):
        decoded = codec.decode(raw)
        assert decoded.name is codec.name, 'fast path not taken'
        assert _same_state(decoded, state)


@settings(max_examples=300, deadline=None)
@given(array=arrays)
def test_float64_multi_array_codec_fast_path_equals_rclpy(array):
    codec = Float64MultiArrayCodec(len(array.data), array.dim, array.data_offset)
    ours = codec.encode(array.data)
    assert len(ours) == codec.size
    assert ours == encode_float64_multi_array(array)
    theirs = serialize_message(_to_ros_array(array))
    for raw in (ours, theirs, memoryview(theirs)):
        decoded = codec.decode(raw)
        assert decoded.dim is codec.dim, 'fast path not taken'
        assert _same_array(decoded, array)


@settings(max_examples=200, deadline=None)
@given(state=joint_states, other=joint_states)
def test_codecs_fall_back_to_the_general_decoder_for_other_layouts(state, other):
    codec = JointStateCodec(other.name, frame_id=other.frame_id)
    assert _same_state(codec.decode(serialize_message(_to_ros_state(state))), state)
    array_codec = Float64MultiArrayCodec.labelled(COILS)
    array = Float64MultiArrayData((), 0, state.position)
    assert _same_array(array_codec.decode(encode_float64_multi_array(array)), array)


def test_labelled_codec_is_the_nodes_make_array_layout():
    from spine_control.nodes.common import make_array

    values = [0.25 * index for index in range(10)]
    codec = Float64MultiArrayCodec.labelled(COILS)
    _assert_equal_to_rclpy(codec.encode(values), serialize_message(make_array(values, COILS)),
                           _array_layout(codec.decode(codec.encode(values)))[1])
    assert codec.decode(serialize_message(make_array(values, COILS))).data == tuple(values)


# --- malformed input -----------------------------------------------------------------------------

STATE = JointStateData(7, 8, 'base', JOINTS, (0.1,) * 5, (0.2,) * 5, (0.3,) * 5)
ARRAY = Float64MultiArrayData((MultiArrayDimensionData('a,b', 2, 2),), 3, (1.0, 2.0))


@pytest.mark.parametrize(
    'decode',
    [decode_joint_state, JointStateCodec(JOINTS, frame_id='base', effort=True).decode],
    ids=['general', 'codec'],
)
def test_joint_state_truncated_at_every_length_is_refused(decode):
    raw = encode_joint_state(STATE)
    assert _same_state(decode(raw), STATE)
    for length in range(len(raw)):
        with pytest.raises(CdrError, match=r'^JointState'):
            decode(raw[:length])


@pytest.mark.parametrize(
    'decode', [decode_float64_multi_array, Float64MultiArrayCodec(2, ARRAY.dim, 3).decode],
    ids=['general', 'codec'],
)
def test_float64_multi_array_truncated_at_every_length_is_refused(decode):
    raw = encode_float64_multi_array(ARRAY)
    assert _same_array(decode(raw), ARRAY)
    for length in range(len(raw)):
        with pytest.raises(CdrError, match=r'^Float64MultiArray'):
            decode(raw[:length])


def test_truncation_names_the_field():
    raw = encode_joint_state(STATE)
    with pytest.raises(CdrError, match=r'^JointState\.effort: truncated'):
        decode_joint_state(raw[:-1])
    with pytest.raises(CdrError, match=r'^JointState\.header\.stamp\.nanosec: truncated'):
        decode_joint_state(raw[:10])
    with pytest.raises(CdrError, match=r'not even the 4-byte encapsulation header'):
        decode_joint_state(b'\x00\x01')


@pytest.mark.parametrize(
    ('header', 'message'),
    [
        (b'\x00\x00\x00\x00', 'big-endian CDR is not supported'),
        (b'\x00\x01\x00\x01', 'encapsulation header 00 01 00 01'),
        (b'\x00\x07\x00\x00', 'expected 00 01 00 00'),
        (b'\x00\x03\x00\x00', 'expected 00 01 00 00'),
    ],
)
def test_other_encapsulations_are_refused(header, message):
    for raw, decode in ((encode_joint_state(STATE), decode_joint_state),
                        (encode_float64_multi_array(ARRAY), decode_float64_multi_array),
                        (encode_joint_state(STATE), JointStateCodec(JOINTS).decode)):
        with pytest.raises(CdrError, match=message):
            decode(header + raw[4:])


def _patch_uint32(raw: bytes, offset: int, value: int) -> bytes:
    return raw[:offset] + struct.pack('<I', value) + raw[offset + 4:]


NAME_COUNT_AT = 4 + 8 + 4 + 8  # header, stamp, frame_id 'base' (length + 5 bytes + 3 pad)


@pytest.mark.parametrize('count', [6, 1000, 2**31, 2**32 - 1])
def test_absurd_sequence_counts_are_refused_before_allocating(count):
    raw = encode_joint_state(STATE)
    assert struct.unpack_from('<I', raw, NAME_COUNT_AT)[0] == 5
    with pytest.raises(CdrError, match=r'^JointState\.name'):
        decode_joint_state(_patch_uint32(raw, NAME_COUNT_AT, count))
    empty = encode_joint_state(JointStateData(0, 0, '', (), (), (), ()))
    for field, offset in (('position', 24), ('velocity', 28), ('effort', 32)):
        with pytest.raises(CdrError, match=rf'^JointState\.{field}: sequence count {count}'):
            decode_joint_state(_patch_uint32(empty, offset, count))
    array = encode_float64_multi_array(Float64MultiArrayData((), 0, ()))
    with pytest.raises(CdrError, match=rf'^Float64MultiArray\.layout\.dim: sequence count {count}'):
        decode_float64_multi_array(_patch_uint32(array, 4, count))
    with pytest.raises(CdrError, match=rf'^Float64MultiArray\.data: sequence count {count}'):
        decode_float64_multi_array(_patch_uint32(array, 12, count))


FRAME_ID_AT = 12  # the uint32 length of header.frame_id


@pytest.mark.parametrize(
    ('frame_id_field', 'message'),
    [
        (struct.pack('<I', 2**32 - 1), r'header\.frame_id: truncated'),
        (struct.pack('<I', 0), r'header\.frame_id: string length 0'),
        (struct.pack('<I', 5) + b'base!', r'header\.frame_id: string not NUL-terminated'),
        (struct.pack('<I', 5) + b'ba\x00e\x00', r'header\.frame_id: string contains a NUL'),
        (struct.pack('<I', 5) + b'ba\xffe\x00', r'header\.frame_id: string not UTF-8'),
    ],
)
def test_malformed_strings_are_refused(frame_id_field, message):
    raw = encode_joint_state(STATE)
    patched = raw[:FRAME_ID_AT] + frame_id_field + raw[FRAME_ID_AT + len(frame_id_field):]
    with pytest.raises(CdrError, match=rf'^JointState\.{message}'):
        decode_joint_state(patched)


@settings(max_examples=500, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    state=joint_states,
    edits=st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=4),
    cut=st.integers(0, 10**6),
)
def test_corrupted_joint_states_decode_as_rclpy_or_raise_cdr_error(state, edits, cut):
    """Random byte edits and cuts: the result is a CdrError or, when accepted, what rclpy reads
    from the same bytes (rclpy is only asked once our checks passed: its reader would try to
    allocate a corrupt count)."""
    raw = bytearray(encode_joint_state(state))
    for offset, value in edits:
        raw[offset % len(raw)] = value
    raw = bytes(raw[:max(4, len(raw) - cut % 16)])
    codec = JointStateCodec(state.name, frame_id=state.frame_id)
    for decode in (decode_joint_state, codec.decode):
        try:
            decoded = decode(raw)
        except CdrError:
            continue
        assert _same_state(decoded, _from_ros_state(deserialize_message(raw, JointState)))


@settings(max_examples=300, deadline=None)
@given(raw=st.binary(max_size=64))
def test_arbitrary_bytes_decode_or_raise_cdr_error(raw):
    for data in (raw, ENCAPSULATION_HEADER + raw):
        for decode in (decode_joint_state, decode_float64_multi_array):
            with contextlib.suppress(CdrError):
                decode(data)


# --- encoding errors -----------------------------------------------------------------------------


def test_encoders_refuse_what_cdr_cannot_carry_naming_the_field():
    with pytest.raises(CdrError, match=r'^JointState\.name\[1\]: contains a NUL'):
        encode_joint_state(STATE._replace(name=('a', 'b\x00c')))
    with pytest.raises(CdrError, match=r'^JointState\.header\.frame_id: not encodable'):
        encode_joint_state(STATE._replace(frame_id='\ud800'))
    with pytest.raises(CdrError, match=r'^JointState\.header\.stamp\.sec: 2147483648 is outside'):
        encode_joint_state(STATE._replace(sec=2**31))
    with pytest.raises(CdrError, match=r'^JointState\.header\.stamp\.nanosec: expected an integer'):
        encode_joint_state(STATE._replace(nanosec=1.5))
    with pytest.raises(CdrError, match=r'^JointState\.velocity: required argument is not a float'):
        encode_joint_state(STATE._replace(velocity=('x',)))
    with pytest.raises(CdrError, match=r'^Float64MultiArray\.layout\.dim\[0\]\.size: -1'):
        encode_float64_multi_array(ARRAY._replace(dim=(MultiArrayDimensionData('a', -1, 0),)))
    with pytest.raises(CdrError, match=r'^JointState\.name\[0\]: contains a NUL'):
        JointStateCodec(['\x00'])


def test_codecs_refuse_other_lengths_and_bad_values_naming_the_field():
    codec = JointStateCodec(JOINTS)
    with pytest.raises(CdrError, match=r'^JointState\.position: expected 5 values.*got 4'):
        codec.encode(0, 0, [0.0] * 4, [0.0] * 5)
    with pytest.raises(CdrError, match=r'^JointState\.velocity: expected 5'):
        codec.encode(0, 0, [0.0] * 5)
    with pytest.raises(CdrError, match=r'^JointState\.effort: expected 0'):
        codec.encode(0, 0, [0.0] * 5, [0.0] * 5, [0.0] * 5)
    with pytest.raises(CdrError, match=r'^JointState: header\.stamp or an array'):
        codec.encode(2**31, 0, [0.0] * 5, [0.0] * 5)
    array_codec = Float64MultiArrayCodec.labelled(JOINTS)
    with pytest.raises(CdrError, match=r'^Float64MultiArray\.data: expected 5'):
        array_codec.encode([0.0] * 6)
    with pytest.raises(CdrError, match=r'^Float64MultiArray\.data: '):
        array_codec.encode([0.0, 0.0, None, 0.0, 0.0])


def test_nan_passes_through_for_the_caller_to_check():
    codec = JointStateCodec(JOINTS)
    decoded = codec.decode(codec.encode(1, 2, [math.nan] * 5, [math.inf] * 5))
    assert all(math.isnan(value) for value in decoded.position)
    assert decoded.velocity == (math.inf,) * 5


def test_the_module_does_not_import_rclpy():
    code = ('import sys, spine_control.core.cdr; '
            'sys.exit(1 if any(m.split(".")[0] == "rclpy" for m in sys.modules) else 0)')
    assert subprocess.run([sys.executable, '-c', code], check=False).returncode == 0


# --- over the wire: raw subscriptions and bytes publishers with the DDS middleware ----------------


def test_raw_publish_and_subscribe_through_the_middleware(ros):
    """Normal publisher → raw subscription + our decoder, and our bytes → a normal
    subscription: what a node sees on the real wire (the padding is the middleware's)."""
    state = JointStateData(12, 345, '', JOINTS, (0.01, -0.02, 0.03, -0.04, 0.05),
                           (0.1,) * 5, (-0.5,) * 5)
    codec = JointStateCodec(JOINTS, effort=True)
    raw_states: list[bytes] = []
    ros.probe.create_subscription(JointState, 'states', raw_states.append, 10, raw=True)
    typed_states = ros.record(JointState, 'raw_states')
    typed_publisher = ros.publisher(JointState, 'states')
    raw_publisher = ros.publisher(JointState, 'raw_states')
    ros.wait_for_subscribers(typed_publisher)
    ros.wait_for_subscribers(raw_publisher)
    typed_publisher.publish(_to_ros_state(state))
    raw_publisher.publish(codec.encode(12, 345, state.position, state.velocity, state.effort))
    ros.spin_until(lambda: raw_states and typed_states.messages)
    assert isinstance(raw_states[0], bytes)
    decoded = codec.decode(raw_states[0])
    assert decoded.name is codec.name and _same_state(decoded, state)
    assert _same_state(_from_ros_state(typed_states.messages[0]), state)

    array_codec = Float64MultiArrayCodec.labelled(COILS)
    raw_arrays: list[bytes] = []
    ros.probe.create_subscription(Float64MultiArray, 'currents', raw_arrays.append, 10, raw=True)
    array_publisher = ros.publisher(Float64MultiArray, 'currents')
    ros.wait_for_subscribers(array_publisher)
    values = tuple(0.1 * index for index in range(10))
    array_publisher.publish(array_codec.encode(values))
    ros.spin_until(lambda: raw_arrays)
    assert array_codec.decode(raw_arrays[0]).data == values


@given(st.integers(-2**31, 2**31 - 1), st.integers(0, 2**32 - 1))
def test_clock_equals_rclpy(sec, nanosec):
    from rosgraph_msgs.msg import Clock

    expected = Clock()
    expected.clock.sec, expected.clock.nanosec = sec, nanosec
    raw = encode_clock(sec, nanosec)
    assert raw == serialize_message(expected)[:len(raw)]
    decoded = deserialize_message(raw, Clock)
    assert (decoded.clock.sec, decoded.clock.nanosec) == (sec, nanosec)


def test_clock_out_of_range_names_the_field():
    with pytest.raises(CdrError, match=r'Clock\.clock'):
        encode_clock(0, -1)
