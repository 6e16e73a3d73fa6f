"""Wire protocol v1 framing (spine_hw_bridge.protocol): CRC and COBS, including literal ports
of the C reference snippets of docs/wire_protocol.md; the decoder under
corruption/truncation/garbage (never raises, never yields a frame that was not sent,
resynchronises) with exact error counters; sequence tracking with wrap-around."""

import itertools
import struct
import zlib

import pytest
from cobs import cobs
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from wire_cases import FAST, VECTORS, u16, unhex

from spine_hw_bridge.protocol import (
    HOST_TO_MCU,
    MAX_ENCODED_FRAME_LEN,
    Enable,
    Frame,
    FrameDecoder,
    FrameError,
    Heartbeat,
    MessageType,
    SeqResult,
    SequenceTracker,
    Setpoint,
    State,
    crc32,
    decode_payload,
    encode_frame,
    encode_payload,
    message_from_fields,
    next_seq,
)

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
        payload = unhex(vector['payload'])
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
