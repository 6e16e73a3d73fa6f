"""MCU emulator on the wire: its STATE frames are the protocol encoding, its fast SETPOINT
receive path behaves as the frame decoder, ``frame_type``, and the link fault injection
(``corrupt_frame``, :class:`FaultInjector`)."""

from __future__ import annotations

import pytest
from cobs import cobs
from emulator_host import MS, Host, currents, raw_frame

from spine_hw_bridge.mcu_emulator import (
    FaultInjector,
    FirmwareOptions,
    McuFirmware,
    corrupt_frame,
    frame_type,
    split_frames,
)
from spine_hw_bridge.mcu_emulator.fast_wire import state_frame
from spine_hw_bridge.protocol import (
    MCU_TO_HOST,
    Ack,
    Enable,
    FrameDecoder,
    Heartbeat,
    HeartbeatAck,
    SequenceTracker,
    Setpoint,
    State,
    encode_frame,
)


def test_state_frames_are_the_protocol_encoding_of_their_values() -> None:
    # The firmware packs STATE fields directly (no State object, no per-field checks): every
    # frame must be byte for byte what protocol.encode_frame makes of the decoded values,
    # also with noise on every field, currents beyond the i16 range and an odd bus voltage.
    host = Host(FirmwareOptions(encoder_noise_counts=3.0, current_noise_a=0.01, seed=2))
    host.enable()
    raw: list[bytes] = []
    for step in range(300):
        host.t += MS
        if step == 150:
            host.fw.set_bus_voltage(47.123)
        host.fw.receive(encode_frame(Setpoint(currents(c0=2.5, c7=1.234, c9=0.5)), step + 1),
                        host.t)
        raw += split_frames(host.fw.tick(host.t))
    states = 0
    for frame in raw:
        decoded = FrameDecoder(accept=MCU_TO_HOST).feed(frame)
        assert len(decoded) == 1
        if isinstance(decoded[0].message, State):
            states += 1
            assert frame == encode_frame(decoded[0].message, decoded[0].seq)
    assert states == 300
    saturated = state_frame(
        (7, 0, 4095, 1, 2, 3, 4, 0x7FFF, -0x8000, *[0] * 10, 0xFFFF, 0xFFFF, 0xFFFF, 0), 9)
    message = FrameDecoder().feed(saturated)[0].message
    assert message.coil_currents_a[:2] == (32.767, -32.768) and message.bus_voltage_v == 655.35
    assert saturated == encode_frame(message, 9)


def test_fast_setpoint_receive_path_behaves_as_the_frame_decoder() -> None:
    # receive() decodes a lone whole SETPOINT itself; everything must come out as through
    # FrameDecoder: a second firmware with the fast path disabled gets the same bytes.
    import random

    rng = random.Random(11)
    fast = McuFirmware()
    plain = McuFirmware(options=FirmwareOptions(fast_receive=False))  # the decoder for all
    chunks = [encode_frame(Enable(True), 0)]
    for k in range(1, 400):
        frame = encode_frame(Setpoint(currents(c0=rng.uniform(0, 3.2), c5=rng.uniform(0, 1))),
                             rng.choice([k, k, k, k - 1, 0]))
        roll = rng.random()
        if roll < 0.1:
            frame = corrupt_frame(frame, rng)  # CRC error
        elif roll < 0.15:
            frame = raw_frame(2, 0x01, k, bytes(24))  # other version
        elif roll < 0.2:
            frame = raw_frame(1, 0x01, k, bytes(22))  # short body
        elif roll < 0.25:
            frame = frame[:10]  # a frame split over two reads
            chunks.append(frame)
            frame = encode_frame(Setpoint(currents(c1=0.5)), k)[10:]
        elif roll < 0.3:
            frame = frame + encode_frame(Heartbeat(k), k)  # two frames in one read
        elif roll < 0.33:
            frame = bytes(frame[:-1]) + b'\x01\x00'  # bad COBS
        chunks.append(frame)
    t = 0.0
    for chunk in chunks:
        t += 0.5 * MS
        fast.receive(chunk, t)
        plain.receive(chunk, t)
        assert fast.tick(t) == plain.tick(t)
        assert fast.setpoints_a == plain.setpoints_a
        assert fast.last_setpoint_seq == plain.last_setpoint_seq
    for name in ('frames_ok', 'crc_errors', 'framing_errors', 'bytes_discarded', 'error_kinds'):
        assert getattr(fast.decoder, name) == getattr(plain.decoder, name), name
    assert fast.counters == plain.counters
    assert fast.counters.setpoints_applied > 200 and fast.counters.setpoints_stale > 10
    assert fast.decoder.crc_errors > 20 and fast.counters.acks['LIMIT'] > 5


def test_frame_type_reads_the_type_without_decoding_and_agrees_with_decoding() -> None:
    import random

    rng = random.Random(5)
    messages = [State(1, (2048,) * 6, (0.0,) * 12, 48.0, 0, 0), Ack(3, 1, 0),
                HeartbeatAck(5, 6), Setpoint(currents(c3=1.0)), Enable(True), Heartbeat(7)]
    for message in messages:
        for seq in (0, 1, 255, 256, 0xFFFF):
            frame = encode_frame(message, seq)
            assert frame_type(frame) == int(message.TYPE)
            corrupted = corrupt_frame(frame, rng)
            payload = cobs.decode(corrupted[:-1])
            assert frame_type(corrupted) == payload[1]
    assert frame_type(cobs.encode(b'\x01\x00\x81') + b'\x00') == 0  # type byte 0 (decoded)
    assert frame_type(b'\x05\x01\x00') is None  # truncated block: does not decode


# --- link faults ------------------------------------------------------------------------------


def test_corrupt_frame_gives_exactly_one_crc_error_each() -> None:
    import random

    rng = random.Random(1)
    frames = [encode_frame(State(k, (2048,) * 6, (0.0,) * 12, 48.0, 0, 0), k)
              for k in range(300)]
    decoder = FrameDecoder()
    decoder.feed(b''.join(corrupt_frame(f, rng) for f in frames))
    assert decoder.crc_errors == 300 and decoder.framing_errors == 0
    assert decoder.frames_ok == 0


def test_fault_injector_drops_and_corrupts_in_proportion() -> None:
    injector = FaultInjector(drop_fraction=0.05, corrupt_fraction=0.1, latency_s=0.002, seed=4)
    decoder, tracker = FrameDecoder(), SequenceTracker()
    ack = encode_frame(Ack(1, 2, 0), 0)
    sent = 0
    for k in range(2000):
        data = encode_frame(State(k, (2048,) * 6, (0.0,) * 12, 48.0, 0, 0), k + 1)
        injector.push(ack + data if k == 0 else data, k * 1e-3)
        out = injector.pop_due(k * 1e-3)
        if k < 2:
            assert out == b''  # 2 ms latency
        for frame in decoder.feed(out):
            tracker.update(frame.seq)
            sent += 1
    for frame in decoder.feed(injector.pop_due(10.0)):
        tracker.update(frame.seq)
        sent += 1
    assert 50 <= injector.dropped <= 150 and 120 <= injector.corrupted <= 280
    assert decoder.crc_errors == injector.corrupted and decoder.framing_errors == 0
    assert sent == 2001 - injector.dropped - injector.corrupted
    assert tracker.dropped == injector.dropped + injector.corrupted
    assert split_frames(ack + ack) == [ack, ack]


def test_fault_injector_without_faults_delays_the_bytes_unchanged() -> None:
    injector = FaultInjector(latency_s=0.003)
    frames = [encode_frame(State(k, (2048,) * 6, (0.0,) * 12, 48.0, 0, 0), k) for k in range(3)]
    injector.push(frames[0] + frames[1], 0.0)
    injector.push(frames[2], 0.001)
    assert injector.pop_due(0.0029) == b''
    assert injector.next_due() == pytest.approx(0.003)
    assert injector.pop_due(0.0035) == frames[0] + frames[1]
    assert injector.pop_due(0.004) == frames[2]
    assert injector.frames == 3 and injector.dropped == injector.corrupted == 0
