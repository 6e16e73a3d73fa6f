"""Wire protocol v1 codec (spine_hw_bridge.protocol) against docs/wire_protocol.md.

Covers: the test vectors both ways and their agreement with the document, the C reference
snippets of the document (ported literally), round trips of every message type, range errors,
the decoder under corruption/truncation/garbage (never raises, never yields a frame that was not
sent, resynchronises), exact error counters, sequence tracking with wrap-around, and the encoder
calibration model and fault rules.
"""

import itertools
import json
import math
import re
import struct
import zlib
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from spine_hw_bridge.protocol import (
    ADC_MAX,
    BODY_SIZES,
    HOST_TO_MCU,
    MAX_ENCODED_FRAME_LEN,
    Ack,
    AckStatus,
    Config,
    Enable,
    EncoderCalibration,
    EncoderFaultDetector,
    FaultFlags,
    Frame,
    FrameDecoder,
    FrameError,
    Heartbeat,
    HeartbeatAck,
    MessageType,
    SeqResult,
    SequenceTracker,
    Setpoint,
    State,
    counts_at_rail,
    crc32,
    decode_payload,
    encode_frame,
    encode_payload,
    link_utilisation,
    max_frame_rate_hz,
    message_from_fields,
    message_to_fields,
    next_seq,
    wire_size,
)

ROOT = Path(__file__).resolve().parent.parent
VECTORS_PATH = ROOT / 'test' / 'data' / 'wire_vectors.json'
DOC_PATH = ROOT / 'docs' / 'wire_protocol.md'
VECTORS = json.loads(VECTORS_PATH.read_text())['vectors']
FAST = settings(max_examples=150, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])


def _hex(text: str) -> bytes:
    return bytes.fromhex(''.join(text.split()))


# --------------------------------------------------------------------------------------------
# Test vectors and the document
# --------------------------------------------------------------------------------------------


def test_vectors_cover_every_message_type_and_status():
    types = {v['type'] for v in VECTORS}
    assert types == {t.name for t in MessageType}
    statuses = {v['fields']['status'] for v in VECTORS if v['type'] == 'ACK'}
    assert statuses == {int(s) for s in AckStatus}
    assert len({v['name'] for v in VECTORS}) == len(VECTORS)


@pytest.mark.parametrize('vector', VECTORS, ids=[v['name'] for v in VECTORS])
def test_vector_encodes_to_its_bytes(vector):
    message = message_from_fields(vector['type'], vector['fields'])
    assert encode_payload(message, vector['seq']) == _hex(vector['payload'])
    assert encode_frame(message, vector['seq']) == _hex(vector['wire'])


@pytest.mark.parametrize('vector', VECTORS, ids=[v['name'] for v in VECTORS])
def test_vector_bytes_decode_to_its_fields(vector):
    wire = _hex(vector['wire'])
    assert wire[-1] == 0 and 0 not in wire[:-1]
    assert cobs.decode(wire[:-1]) == _hex(vector['payload'])
    decoder = FrameDecoder()
    frames = decoder.feed(wire)
    assert len(frames) == 1 and decoder.frames_ok == 1
    frame = frames[0]
    assert frame.seq == vector['seq']
    assert frame.type.name == vector['type']
    assert message_to_fields(frame.message) == vector['fields']
    assert len(wire) == wire_size(MessageType[vector['type']])


def _doc_examples() -> dict[str, dict[str, bytes]]:
    text = DOC_PATH.read_text()
    section = text.split('\n## 10. Example frames', 1)[1].split('\n## 11.', 1)[0]
    examples: dict[str, dict[str, bytes]] = {}
    for block in re.split(r'\n### ', section)[1:]:
        name = block.split('\n', 1)[0].strip()
        payload = re.search(r'```text\n(.*?)```', block, re.S)
        wire = re.search(r'```hex\n(.*?)```', block, re.S)
        assert payload and wire, f'example {name}: payload/wire block missing'
        examples[name] = {'payload': _hex(payload.group(1)), 'wire': _hex(wire.group(1))}
    return examples


def test_document_examples_are_exactly_the_vectors():
    doc = _doc_examples()
    assert set(doc) == {v['name'] for v in VECTORS}
    for vector in VECTORS:
        assert doc[vector['name']]['payload'] == _hex(vector['payload']), vector['name']
        assert doc[vector['name']]['wire'] == _hex(vector['wire']), vector['name']
    # Every hex block of the section belongs to an example (nothing stray).
    section = DOC_PATH.read_text().split('\n## 10. Example frames', 1)[1].split('\n## 11.')[0]
    assert len(re.findall(r'```(?:hex|text)\n', section)) == 2 * len(VECTORS)


def test_document_message_table_matches_codec_sizes():
    text = DOC_PATH.read_text()
    rows = re.findall(r'^\| 0x([0-9A-F]{2}) \| (\w+) \| [^|]+ \| (\d+) \| (\d+) \| (\d+) \|',
                      text, re.M)
    assert {name for _, name, *_ in rows} == {t.name for t in MessageType}
    for code, name, body, payload, wire in rows:
        msg_type = MessageType[name]
        assert int(code, 16) == msg_type
        assert BODY_SIZES[msg_type] == int(body)
        assert int(payload) == int(body) + 8
        assert wire_size(msg_type) == int(wire)


# --------------------------------------------------------------------------------------------
# CRC and COBS, including literal ports of the document's C reference code
# --------------------------------------------------------------------------------------------


def _crc_doc_c_reference(octets: bytes) -> int:
    crc = 0xFFFFFFFF
    for octet in octets:
        crc ^= octet & 0xFF
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 & ((0 - (crc & 1)) & 0xFFFFFFFF))
    return crc ^ 0xFFFFFFFF


def _cobs_encode_doc_c_reference(data: bytes) -> bytes:
    out = [0] * (len(data) + len(data) // 254 + 1)
    code_idx, o, code, n = 0, 1, 1, len(data)
    for i, octet in enumerate(data):
        if octet == 0:
            out[code_idx] = code
            code_idx, o, code = o, o + 1, 1
        else:
            out[o] = octet
            o += 1
            code += 1
            if code == 0xFF and i + 1 < n:
                out[code_idx] = code
                code_idx, o, code = o, o + 1, 1
    out[code_idx] = code
    return bytes(out[:o])


def _cobs_decode_doc_c_reference(data: bytes) -> bytes | None:
    i, out, n = 0, [], len(data)
    while i < n:
        code = data[i]
        i += 1
        if code == 0 or i + code - 1 > n:
            return None
        out.extend(data[i:i + code - 1])
        i += code - 1
        if code < 0xFF and i < n:
            out.append(0)
    return bytes(out)


def test_crc_check_value_and_residue():
    assert crc32(b'123456789') == 0xCBF43926
    assert _crc_doc_c_reference(b'123456789') == 0xCBF43926
    for vector in VECTORS:
        payload = _hex(vector['payload'])
        (trailer,) = struct.unpack('<I', payload[-4:])
        assert trailer == zlib.crc32(payload[:-4])
        assert zlib.crc32(payload) == 0x2144DF1C  # residue quoted in the document


@FAST
@given(st.binary(max_size=600))
def test_doc_c_reference_crc_and_cobs_match_the_libraries(data):
    assert _crc_doc_c_reference(data) == zlib.crc32(data)
    encoded = cobs.encode(data)
    assert _cobs_encode_doc_c_reference(data) == encoded
    assert _cobs_decode_doc_c_reference(encoded) == data


# --------------------------------------------------------------------------------------------
# Round trips
# --------------------------------------------------------------------------------------------

u16 = st.integers(0, 0xFFFF)
u32 = st.integers(0, 0xFFFFFFFF)


def _floats(lo, hi):
    return st.floats(lo, hi, allow_nan=False, allow_infinity=False)


messages = st.one_of(
    st.builds(Setpoint, st.lists(_floats(0.0, 65.535), min_size=12, max_size=12)),
    st.builds(Enable, st.booleans()),
    st.builds(Heartbeat, u32),
    st.builds(Config, _floats(0.0, 65.535), _floats(0.0, 65.535), _floats(0.0, 4294967.295),
              _floats(0.0, 65.535), u16),
    st.builds(State, u32, st.lists(st.integers(0, ADC_MAX), min_size=6, max_size=6),
              st.lists(_floats(-32.768, 32.767), min_size=12, max_size=12),
              _floats(0.0, 655.35), u16, u16),
    st.builds(Ack, u16, st.integers(0, 255), st.integers(0, 255)),
    st.builds(HeartbeatAck, u32, u32),
)

LSB = {'currents_a': 0.001, 'coil_currents_a': 0.001, 'bus_voltage_v': 0.01,
       'current_limit_a': 0.001, 'pi_kp_v_per_a': 0.001, 'pi_ki_v_per_a_s': 0.001,
       'watchdog_s': 0.001}


@FAST
@given(messages, u16)
def test_round_trip_every_type_within_quantisation(message, seq):
    wire = encode_frame(message, seq)
    assert len(wire) == wire_size(message.TYPE)
    frames = FrameDecoder().feed(wire)
    assert len(frames) == 1
    frame = frames[0]
    assert frame.seq == seq and type(frame.message) is type(message)
    sent, got = message_to_fields(message), message_to_fields(frame.message)
    for name, value in sent.items():
        if name in LSB:
            tol = LSB[name] / 2 * (1 + 1e-9) + 1e-12 * abs(np.max(value))
            assert np.all(np.abs(np.subtract(got[name], value)) <= tol), name
        else:
            assert got[name] == value, name
    # Quantisation is idempotent: the decoded message encodes to the same bytes.
    assert encode_frame(frame.message, seq) == wire


def test_decoded_values_are_exact_lsb_multiples():
    frame = FrameDecoder().feed(encode_frame(Setpoint([1.234] + [0.0] * 11), 0))[0]
    assert frame.message.currents_a[0] == 1.234
    state = State(0, [0] * 6, [-0.001] * 12, 48.07, 0, 0)
    assert FrameDecoder().feed(encode_frame(state, 0))[0].message == state


# --------------------------------------------------------------------------------------------
# Range errors
# --------------------------------------------------------------------------------------------


def test_out_of_range_value_names_the_field():
    with pytest.raises(ValueError) as err:
        encode_frame(Setpoint([0.0, 0.0, 0.0, 70.0] + [0.0] * 8), 0)
    assert str(err.value) == 'currents_a[3]: 70.0 A outside 0..65.535 A'


@pytest.mark.parametrize(('message', 'field'), [
    (Setpoint([-0.001] + [0.0] * 11), 'currents_a[0]'),
    (Setpoint([0.0] * 11 + [math.nan]), 'currents_a[11]'),
    (Config(current_limit_a=65.536), 'current_limit_a'),
    (Config(pi_kp_v_per_a=-1.0), 'pi_kp_v_per_a'),
    (Config(pi_ki_v_per_a_s=4294967.296), 'pi_ki_v_per_a_s'),
    (Config(watchdog_s=math.inf), 'watchdog_s'),
    (Config(state_rate_hz=70000), 'state_rate_hz'),
    (Config(state_rate_hz=10.5), 'state_rate_hz'),
    (State(0, [0, 0, 4096, 0, 0, 0], [0.0] * 12, 48.0, 0, 0), 'encoder_counts[2]'),
    (State(0, [0] * 6, [0.0] * 5 + [32.768] + [0.0] * 6, 48.0, 0, 0), 'coil_currents_a[5]'),
    (State(0, [0] * 6, [0.0] * 12, 655.36, 0, 0), 'bus_voltage_v'),
    (State(2**32, [0] * 6, [0.0] * 12, 48.0, 0, 0), 'mcu_time_us'),
    (State(0, [0] * 6, [0.0] * 12, 48.0, 1 << 16, 0), 'faults'),
    (Heartbeat(-1), 'host_time_us'),
    (HeartbeatAck(0, 2**32), 'mcu_time_us'),
    (Ack(70000, 1, 0), 'seq'),
    (Ack(0, 256, 0), 'acked_type'),
    (Enable(2), 'enabled'),
])
def test_out_of_range_fields_raise(message, field):
    with pytest.raises(ValueError, match=rf'^{re.escape(field)}: '):
        encode_frame(message, 0)


def test_bad_seq_and_shape_raise():
    with pytest.raises(ValueError, match=r'^seq: 65536'):
        encode_frame(Enable(True), 65536)
    with pytest.raises(ValueError, match='currents_a: expected 12 values, got 10'):
        Setpoint([0.0] * 10)
    with pytest.raises(ValueError, match='encoder_counts: expected 6'):
        State(0, [0] * 5, [0.0] * 12, 48.0, 0, 0)
    with pytest.raises(TypeError):
        encode_frame(object(), 0)
    assert Setpoint(np.zeros(12)).currents_a == (0.0,) * 12


def test_config_mcu_range_errors():
    assert Config().mcu_range_errors() == []
    assert Config(3.0, 0.0, 0.0, 0.001, 1).mcu_range_errors() == []
    assert Config(3.0, 45.0, 6000.0, 1.0, 2000).mcu_range_errors() == []
    errors = Config(3.001, 45.0, 6000.0, 0.0, 2001).mcu_range_errors()
    assert [e.split(':')[0] for e in errors] == ['current_limit_a', 'watchdog_s', 'state_rate_hz']
    assert Config(watchdog_s=1.001).mcu_range_errors()[0].startswith('watchdog_s')
    assert Config(state_rate_hz=0).mcu_range_errors()[0].startswith('state_rate_hz')


# --------------------------------------------------------------------------------------------
# Decoder robustness
# --------------------------------------------------------------------------------------------

SAMPLE_MESSAGES = [message_from_fields(v['type'], v['fields']) for v in VECTORS]


def _feed_in_chunks(decoder: FrameDecoder, data: bytes, cuts: list[int]) -> list[Frame]:
    frames: list[Frame] = []
    positions = sorted({c % (len(data) + 1) for c in cuts} | {0, len(data)})
    for a, b in itertools.pairwise(positions):
        frames.extend(decoder.feed(data[a:b]))
    return frames


@FAST
@given(st.binary(max_size=2000), st.lists(st.integers(0, 10**6), max_size=10))
def test_garbage_never_raises(data, cuts):
    decoder = FrameDecoder()
    frames = _feed_in_chunks(decoder, data, cuts)
    for frame in frames:  # a random frame passing the CRC is possible but must be valid
        payload = encode_payload(frame.message, frame.seq)
        assert zlib.crc32(payload[:-4]) == struct.unpack('<I', payload[-4:])[0]
    assert decoder.frames_ok == len(frames)
    assert decoder.buffered <= MAX_ENCODED_FRAME_LEN


corruption = st.tuples(st.sampled_from(['flip', 'insert', 'delete']),
                       st.integers(0, 10**6), st.integers(0, 255))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    st.lists(st.sampled_from(SAMPLE_MESSAGES), min_size=1, max_size=14),
    u16,
    st.lists(corruption, max_size=8),
    st.one_of(st.none(), st.integers(0, 10**6)),
    st.lists(st.integers(0, 10**6), max_size=6),
    st.binary(max_size=20),
)
def test_corrupted_stream_resynchronises(messages_sent, seq0, ops, truncate, cuts, prefix):
    n = len(messages_sent)
    seqs = [(seq0 + i) % 65536 for i in range(n)]
    bodies = [bytearray(encode_frame(m, s)[:-1]) for m, s in zip(messages_sent, seqs, strict=True)]
    delims = [bytearray(b'\x00') for _ in range(n)]
    body_hit = [False] * n
    for op, pos, value in ops:
        i = pos % n
        body, delim = bodies[i], delims[i]
        j = (pos // n) % (len(body) + 1)
        if j == len(body):  # the op targets the delimiter (or the spot just before it)
            if op == 'insert':
                body.append(value)
                body_hit[i] = True
            elif delim:
                if op == 'flip':
                    delim[0] ^= 1 << (value % 8)
                else:
                    delim.clear()
        else:
            if op == 'flip':
                body[j] ^= 1 << (value % 8)
            elif op == 'insert':
                body.insert(j, value)
            else:
                del body[j]
            body_hit[i] = True
    delim_ok = [bytes(d) == b'\x00' for d in delims]
    # Garbage before the first frame ends with a delimiter so it cannot merge with frame 0.
    stream = bytearray(prefix + b'\x00')
    ends = []
    for body, delim in zip(bodies, delims, strict=True):
        stream += body + delim
        ends.append(len(stream))
    if truncate is not None:
        stream = stream[:truncate % (len(stream) + 1)]
    decoder = FrameDecoder()
    frames = _feed_in_chunks(decoder, bytes(stream), cuts)

    index_of_seq = {s: i for i, s in enumerate(seqs)}
    got = []
    for frame in frames:
        payload = encode_payload(frame.message, frame.seq)
        assert zlib.crc32(payload[:-4]) == struct.unpack('<I', payload[-4:])[0]
        assert frame.seq in index_of_seq, 'decoder yielded a frame that was never sent'
        i = index_of_seq[frame.seq]
        assert frame.message == messages_sent[i]
        assert encode_frame(frame.message, frame.seq) == encode_frame(messages_sent[i], seqs[i])
        got.append(i)
    assert got == sorted(set(got)), 'frames out of order or duplicated'
    expected = [i for i in range(n)
                if not body_hit[i] and delim_ok[i] and (i == 0 or delim_ok[i - 1])
                and ends[i] <= len(stream)]
    assert set(expected) <= set(got), 'an intact frame after corruption was not decoded'
    assert decoder.frames_ok == len(frames)


def test_every_single_bit_flip_costs_exactly_that_frame():
    good = encode_frame(SAMPLE_MESSAGES[8], 77)  # a STATE, the longest frame
    before, after = encode_frame(Enable(True), 76), encode_frame(Enable(False), 78)
    for j in range(len(good) - 1):
        for bit in range(8):
            bad = bytearray(good)
            bad[j] ^= 1 << bit
            decoder = FrameDecoder()
            frames = decoder.feed(before + bytes(bad) + after)
            assert [f.seq for f in frames] == [76, 78], (j, bit)
            errors = decoder.crc_errors + decoder.framing_errors
            if bad[j] != 0:
                assert errors == 1, (j, bit)
                assert decoder.bytes_discarded == len(good) - 1
            else:  # a new 0x00 splits the frame into two rejected pieces (one if j == 0)
                assert errors == (1 if j == 0 else 2), (j, bit)


def _payload_frame(raw_payload: bytes) -> bytes:
    """Wire bytes for an arbitrary payload with a valid CRC."""
    return cobs.encode(raw_payload + struct.pack('<I', zlib.crc32(raw_payload))) + b'\x00'


def test_counters_match_injected_corruption_exactly():
    good = [encode_frame(Setpoint([0.5] * 12), s) for s in range(3)]
    crc_bad_payload = bytearray(encode_payload(State(1, [2048] * 6, [0.1] * 12, 48.0, 16, 2), 9))
    crc_bad_payload[20] ^= 0x10
    rejected = {
        'crc': cobs.encode(bytes(crc_bad_payload)) + b'\x00',
        'version': _payload_frame(struct.pack('<BBH', 2, 0x01, 10) + bytes(24)),
        'type': _payload_frame(struct.pack('<BBH', 1, 0x7F, 11) + b'\x05'),
        'length': _payload_frame(struct.pack('<BBH', 1, 0x01, 12) + bytes(23)),
        'cobs': b'\x05\x01\x02\x00',
        'short': cobs.encode(b'\x01\x01\x02\x00\x03') + b'\x00',
        'value': _payload_frame(struct.pack('<BBH', 1, 0x02, 13) + b'\x02'),
    }
    overflow = b'\x55' * 300 + b'\x00'
    tail = good[0][:10]
    stream = (good[0] + rejected['crc'] + good[1] + b''.join(
        v for k, v in rejected.items() if k != 'crc') + overflow + b'\x00\x00' + good[2] + tail)
    expected_discarded = sum(len(v) - 1 for v in rejected.values()) + 300
    for chunk in (len(stream), 1, 7):
        decoder = FrameDecoder()
        frames = []
        for k in range(0, len(stream), chunk):
            frames += decoder.feed(stream[k:k + chunk])
        assert [f.seq for f in frames] == [0, 1, 2]
        assert decoder.frames_ok == 3
        assert decoder.crc_errors == 1
        assert decoder.framing_errors == 7
        assert decoder.bytes_discarded == expected_discarded
        assert dict(decoder.error_kinds) == {k: 1 for k in [*rejected, 'overflow']}
        assert list(decoder.rejected_types) == [(11, 0x7F)]
        assert decoder.buffered == 10
    decoder.reset()
    assert decoder.buffered == 0 and decoder.bytes_discarded == expected_discarded + 10


def test_long_run_without_delimiter_is_capped_and_counted():
    decoder = FrameDecoder()
    for _ in range(100):
        assert decoder.feed(b'\xAA' * 1000) == []
        assert decoder.buffered <= MAX_ENCODED_FRAME_LEN
    frame = encode_frame(Heartbeat(5), 3)
    assert decoder.feed(b'\x00' + frame) == [Frame(3, Heartbeat(5))]
    assert decoder.framing_errors == 1 and decoder.crc_errors == 0
    assert decoder.bytes_discarded == 100_000


def test_accept_filter_rejects_wrong_direction():
    decoder = FrameDecoder(accept=HOST_TO_MCU)
    state = encode_frame(SAMPLE_MESSAGES[8], 40)
    setpoint = encode_frame(Setpoint([0.0] * 12), 41)
    frames = decoder.feed(state + setpoint)
    assert [f.seq for f in frames] == [41]
    assert decoder.framing_errors == 1
    assert list(decoder.rejected_types) == [(40, MessageType.STATE)]


def test_decode_payload_check_order():
    payload = bytearray(encode_payload(Enable(True), 5))
    payload[0] = 3  # bad version AND bad CRC: the CRC is checked first
    with pytest.raises(FrameError, match='CRC') as err:
        decode_payload(bytes(payload))
    assert err.value.kind == 'crc'


# --------------------------------------------------------------------------------------------
# Sequence numbers
# --------------------------------------------------------------------------------------------


def test_sequence_in_order_across_wrap():
    tracker = SequenceTracker()
    results = [tracker.update(s) for s in (65533, 65534, 65535, 0, 1)]
    assert results == [SeqResult.FIRST] + [SeqResult.IN_ORDER] * 4
    assert tracker.dropped == 0 and tracker.out_of_order == 0 and tracker.accepted == 5
    assert next_seq(65535) == 0


def test_sequence_gap_across_wrap_counts_drops():
    tracker = SequenceTracker()
    tracker.update(65530)
    assert tracker.update(2) == SeqResult.GAP  # 65531..65535, 0, 1 lost
    assert tracker.dropped == 7
    assert tracker.update(3) == SeqResult.IN_ORDER
    assert tracker.dropped == 7


def test_sequence_duplicates_reorders_and_restart():
    tracker = SequenceTracker(reorder_window=256)
    for s in (100, 101, 103):
        tracker.update(s)
    assert tracker.dropped == 1
    assert tracker.update(102) == SeqResult.OUT_OF_ORDER
    assert not SeqResult.OUT_OF_ORDER.is_new
    assert tracker.update(103) == SeqResult.DUPLICATE
    assert tracker.out_of_order == 1 and tracker.duplicates == 1
    assert tracker.update(104) == SeqResult.IN_ORDER  # the late frame did not move `last`
    assert tracker.dropped == 1
    # Behind by more than the window: the sender restarted.
    assert tracker.update((104 - 257) % 65536) == SeqResult.RESTART
    assert tracker.restarts == 1 and tracker.last == (104 - 257) % 65536
    # Out of order across the wrap.
    tracker.reset()
    tracker.update(2)
    assert tracker.update(65534) == SeqResult.OUT_OF_ORDER
    assert tracker.received == 9 and tracker.accepted == 6


def test_sequence_largest_forward_jump_is_a_gap():
    tracker = SequenceTracker()
    tracker.update(0)
    assert tracker.update(32767) == SeqResult.GAP and tracker.dropped == 32766
    with pytest.raises(ValueError):
        tracker.update(65536)
    with pytest.raises(ValueError):
        SequenceTracker(reorder_window=40000)


@FAST
@given(u16, st.lists(st.booleans(), min_size=1, max_size=300))
def test_sequence_drop_count_equals_frames_removed(seq0, keep):
    tracker = SequenceTracker()
    seqs = [(seq0 + i) % 65536 for i in range(len(keep) + 1)]
    received = [seqs[0]] + [s for s, k in zip(seqs[1:], keep, strict=True) if k]
    for s in received:
        assert tracker.update(s).is_new
    assert tracker.dropped == (seqs.index(received[-1])) - (len(received) - 1)
    assert tracker.out_of_order == 0


# --------------------------------------------------------------------------------------------
# Encoder calibration and faults
# --------------------------------------------------------------------------------------------

DEG = math.pi / 180.0


def _quantisation_bound(cal: EncoderCalibration, theta: np.ndarray) -> np.ndarray:
    """Half a count through the steepest asin slope within ±0.5 count of the sample."""
    x = np.abs(cal.offset + cal.amplitude * np.sin(cal.gain * theta) - cal.offset) + 0.5
    return 0.5 / (cal.gain * np.sqrt(cal.amplitude**2 - x**2))


def test_default_calibration_inverse_within_quantisation():
    cal = EncoderCalibration()
    theta = np.linspace(-4.5 * DEG, 4.5 * DEG, 20001)
    counts = cal.to_counts(theta)
    assert counts.dtype == np.int64 and counts.shape == theta.shape
    assert counts.min() == 775 and counts.max() == 3321
    error = np.abs(cal.to_angle(counts) - theta)
    assert np.all(error <= _quantisation_bound(cal, theta) * (1 + 1e-9))
    assert error.max() > 0.3 * _quantisation_bound(cal, theta).max()  # the bound is tight
    assert cal.resolution_rad() == pytest.approx(1 / 18000)
    assert cal.max_angle_rad == pytest.approx(9 * DEG)


@FAST
@given(_floats(500, 3500), _floats(50, 2000), _floats(1, 15), _floats(-1, 1))
def test_calibration_inverse_hypothesis(offset, amplitude, gain, fraction):
    amplitude = min(amplitude, offset - 1, ADC_MAX - offset - 1)
    cal = EncoderCalibration(offset, amplitude, gain)
    theta = fraction * min(4.5 * DEG, 0.9 * cal.max_angle_rad)
    counts = cal.to_counts(theta)
    assert isinstance(counts, int) and 0 <= counts <= ADC_MAX
    back = cal.to_angle(counts)
    assert isinstance(back, float)
    assert abs(back - theta) <= _quantisation_bound(cal, np.array(theta)) * (1 + 1e-9)


def test_calibration_clipping_and_scalars():
    cal = EncoderCalibration(2048, 1800, 10)
    assert cal.to_counts(0.0) == 2048
    assert cal.to_angle(4095) == pytest.approx(cal.max_angle_rad)
    assert cal.to_angle(0) == pytest.approx(-cal.max_angle_rad)
    many = cal.to_counts(np.linspace(-1, 1, 1001))
    assert many.min() >= 0 and many.max() <= ADC_MAX
    assert cal.to_angle(np.array([[2048, 3848]])).shape == (1, 2)
    assert EncoderCalibration.from_mapping({'offset': 2000}).offset == 2000.0


@pytest.mark.parametrize(('kwargs', 'match'), [
    ({'amplitude': 0.0}, 'amplitude'),
    ({'gain': -1.0}, 'gain'),
    ({'offset': math.nan}, 'offset'),
    ({'offset': 2048, 'amplitude': 2048}, 'strictly inside'),
    ({'offset': 3000, 'amplitude': 1095}, 'strictly inside'),
    ({'gain': '10'}, 'gain'),
])
def test_calibration_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        EncoderCalibration(**kwargs)
    with pytest.raises(ValueError, match='unknown keys'):
        EncoderCalibration.from_mapping({'ofset': 1})


def test_counts_at_rail():
    assert counts_at_rail(0) and counts_at_rail(4095) and not counts_at_rail(1)
    assert not counts_at_rail(4094)
    assert counts_at_rail(np.array([0, 1, 2048, 4094, 4095])).tolist() == [
        True, False, False, False, True]


def test_encoder_fault_detector_rail_and_frozen():
    det = EncoderFaultDetector(rail_time_s=0.005, frozen_time_s=0.1)
    rng = np.random.default_rng(0)
    dt = 0.001

    def live():
        return 2048 + rng.integers(-3, 4, size=6) * np.array([1, 1, 1, 1, 1, 1]) + np.arange(6)

    for _ in range(50):
        assert not any(det.update(live(), dt))
    # Joint 3 goes to the 4095 rail: fault after 5 ms, not before.
    masks = []
    for _ in range(7):
        c = live()
        c[2] = 4095
        masks.append(det.update(c, dt)[2])
    assert masks == [False, False, False, False, True, True, True]
    # Back to life: clears at once.
    c = live()
    assert not det.update(c, dt)[2]
    # Joint 5 frozen: fault after 100 ms of identical counts.
    frozen_mask = []
    for _ in range(101):
        c = live()
        c[4] = 2222
        frozen_mask.append(det.update(c, dt)[4])
    assert not any(frozen_mask[:99]) and frozen_mask[100]
    flags = det.flags(det.update(np.array([2048, 2048, 0, 2048, 2049, 2050]), 0.01))
    assert flags & FaultFlags.ENCODER_J3 and flags & FaultFlags.ENCODER
    assert FaultFlags.encoder_fault_joints(flags) == [3]
    no_frozen = EncoderFaultDetector(frozen_time_s=0.0)
    for _ in range(500):
        assert not any(no_frozen.update([2048] * 6, dt))


def test_fault_flag_bits():
    assert FaultFlags.encoder_joint(1) == 0x100 and FaultFlags.encoder_joint(6) == 0x2000
    with pytest.raises(ValueError):
        FaultFlags.encoder_joint(7)
    assert (FaultFlags.OVER_CURRENT, FaultFlags.WATCHDOG, FaultFlags.UNDER_VOLTAGE,
            FaultFlags.ENCODER, FaultFlags.ENABLED) == (1, 2, 4, 8, 16)
    assert FaultFlags.from_encoder_mask([False, True, False, False, False, True]) == (
        FaultFlags.ENCODER | FaultFlags.ENCODER_J2 | FaultFlags.ENCODER_J6)


# --------------------------------------------------------------------------------------------
# Sizes and bandwidth (the arithmetic of the document)
# --------------------------------------------------------------------------------------------


def test_frame_sizes_and_link_budget():
    assert wire_size(MessageType.STATE) == 58
    assert wire_size(MessageType.SETPOINT) == 34
    assert link_utilisation(MessageType.STATE, 1000) == pytest.approx(0.6293, abs=1e-4)
    assert link_utilisation(MessageType.SETPOINT, 1000) == pytest.approx(0.3689, abs=1e-4)
    assert link_utilisation(MessageType.STATE, 1000) < 1.0
    assert max_frame_rate_hz(MessageType.STATE) == pytest.approx(1588.97, abs=0.01)
    assert max_frame_rate_hz(MessageType.STATE, 3_000_000) == pytest.approx(5172.41, abs=0.01)
    worst = link_utilisation(MessageType.STATE, 1000) + link_utilisation(MessageType.ACK, 1000)
    assert worst == pytest.approx(0.7813, abs=1e-4) and worst < 1.0
