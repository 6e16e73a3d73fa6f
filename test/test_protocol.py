"""Wire protocol v1 messages (spine_hw_bridge.protocol) against docs/wire_protocol.md: the
test vectors both ways and their agreement with the document, round trips of every message
type, range errors, and the document's frame sizes and link budget."""

import math
import re
from pathlib import Path

import numpy as np
import pytest
from cobs import cobs
from hypothesis import given
from hypothesis import strategies as st
from wire_cases import FAST, VECTORS, floats, u16, unhex

from spine_hw_bridge.protocol import (
    ADC_MAX,
    BODY_SIZES,
    Ack,
    AckStatus,
    Config,
    Enable,
    FrameDecoder,
    Heartbeat,
    HeartbeatAck,
    MessageType,
    Setpoint,
    State,
    encode_frame,
    encode_payload,
    link_utilisation,
    max_frame_rate_hz,
    message_from_fields,
    message_to_fields,
    wire_size,
)

DOC_PATH = Path(__file__).resolve().parent.parent / 'docs' / 'wire_protocol.md'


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
    assert encode_payload(message, vector['seq']) == unhex(vector['payload'])
    assert encode_frame(message, vector['seq']) == unhex(vector['wire'])


@pytest.mark.parametrize('vector', VECTORS, ids=[v['name'] for v in VECTORS])
def test_vector_bytes_decode_to_its_fields(vector):
    wire = unhex(vector['wire'])
    assert wire[-1] == 0 and 0 not in wire[:-1]
    assert cobs.decode(wire[:-1]) == unhex(vector['payload'])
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
        examples[name] = {'payload': unhex(payload.group(1)), 'wire': unhex(wire.group(1))}
    return examples


def test_document_examples_are_exactly_the_vectors():
    doc = _doc_examples()
    assert set(doc) == {v['name'] for v in VECTORS}
    for vector in VECTORS:
        assert doc[vector['name']]['payload'] == unhex(vector['payload']), vector['name']
        assert doc[vector['name']]['wire'] == unhex(vector['wire']), vector['name']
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
# Round trips
# --------------------------------------------------------------------------------------------

u32 = st.integers(0, 0xFFFFFFFF)


messages = st.one_of(
    st.builds(Setpoint, st.lists(floats(0.0, 65.535), min_size=12, max_size=12)),
    st.builds(Enable, st.booleans()),
    st.builds(Heartbeat, u32),
    st.builds(Config, floats(0.0, 65.535), floats(0.0, 65.535), floats(0.0, 4294967.295),
              floats(0.0, 65.535), u16),
    st.builds(State, u32, st.lists(st.integers(0, ADC_MAX), min_size=6, max_size=6),
              st.lists(floats(-32.768, 32.767), min_size=12, max_size=12),
              floats(0.0, 655.35), u16, u16),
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
