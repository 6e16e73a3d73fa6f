"""MCU emulator (spine_hw_bridge.mcu_emulator): firmware logic with an injected clock, link
fault injection, and the executable on a pty / TCP port.

The firmware tests drive :class:`McuFirmware` with a simulated host at 1 kHz (one SETPOINT
per ms when streaming) and check the rules of docs/wire_protocol.md §7 on the decoded STATE
and ACK frames. The subprocess tests check counts and proportions loosely and never assert
wall-clock speed.
"""

from __future__ import annotations

import itertools
import json
import os
import select
import signal
import statistics
import struct
import subprocess
import sys
import time
import zlib
from pathlib import Path

import pytest
import serial
from cobs import cobs

from spine_hw_bridge.mcu_emulator import (
    LISTEN_PREFIX,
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
    AckStatus,
    Config,
    Enable,
    EncoderCalibration,
    FaultFlags,
    FrameDecoder,
    Heartbeat,
    HeartbeatAck,
    MessageType,
    SequenceTracker,
    Setpoint,
    SetpointAt,
    State,
    encode_frame,
)

REPO = Path(__file__).resolve().parents[1]
MS = 1e-3


def currents(**channels: float) -> tuple[float, ...]:
    """12 set-points, A, from ``c0=1.0`` style keyword arguments (channel index)."""
    values = [0.0] * 12
    for name, value in channels.items():
        values[int(name[1:])] = value
    return tuple(values)


class Host:
    """A simulated host around a firmware with an injected clock (s)."""

    def __init__(self, options: FirmwareOptions | None = None) -> None:
        self.fw = McuFirmware(options=options)
        self.t = 0.0
        self.seq = 0
        self.decoder = FrameDecoder(accept=MCU_TO_HOST)
        self.tracker = SequenceTracker()
        self.states: list[State] = []
        self.acks: list[Ack] = []
        self.heartbeat_acks: list[HeartbeatAck] = []
        self.seqs: list[int] = []
        self.fw.tick(self.t)

    def send(self, message, seq: int | None = None) -> int:
        """Send one frame now; return its seq."""
        seq = self.seq if seq is None else seq
        self.seq = (seq + 1) & 0xFFFF
        self.fw.receive(encode_frame(message, seq), self.t)
        self.collect()
        return seq

    def send_raw(self, data: bytes) -> None:
        self.fw.receive(data, self.t)
        self.collect()

    def collect(self) -> None:
        for frame in self.decoder.feed(self.fw.tick(self.t)):
            self.tracker.update(frame.seq)
            self.seqs.append(frame.seq)
            message = frame.message
            if isinstance(message, State):
                self.states.append(message)
            elif isinstance(message, Ack):
                self.acks.append(message)
            else:
                self.heartbeat_acks.append(message)

    def run(self, duration_s: float, setpoint: tuple[float, ...] | None = None,
            step_s: float = MS) -> None:
        """Advance ``duration_s``, sending ``setpoint`` every ``step_s`` if given."""
        end = self.t + duration_s
        while self.t < end - 1e-9:
            self.t = min(end, self.t + step_s)
            if setpoint is not None:
                self.send(Setpoint(setpoint))
            else:
                self.collect()

    @property
    def last(self) -> State:
        return self.states[-1]

    def enable(self) -> None:
        seq = self.send(Enable(True))
        assert self.acks[-1] == Ack(seq, MessageType.ENABLE, AckStatus.OK)


def raw_frame(version: int, msg_type: int, seq: int, body: bytes) -> bytes:
    """A wire frame with arbitrary header fields and a valid CRC."""
    head = struct.pack('<BBH', version, msg_type, seq) + body
    return cobs.encode(head + struct.pack('<I', zlib.crc32(head))) + b'\x00'


# --- firmware: enable, set-points, limits ---------------------------------------------------


def test_power_up_streams_state_disabled_and_refuses_setpoints() -> None:
    host = Host()
    host.run(0.02)
    assert len(host.states) == 20
    assert host.last.faults == 0 and host.last.bus_voltage_v == 48.0
    assert all(abs(c - 2048) < 20 for c in host.last.encoder_counts)
    seq = host.send(Setpoint(currents(c0=1.0)))
    assert host.acks[-1] == Ack(seq, MessageType.SETPOINT, AckStatus.DISABLED)
    host.run(0.01)
    assert host.fw.setpoints_a == [0.0] * 12 and host.last.coil_currents_a == (0.0,) * 12


def test_enabled_currents_follow_setpoints() -> None:
    host = Host()
    host.enable()
    target = currents(c0=1.0, c3=0.5, c8=2.0)
    host.run(0.05, target)
    state = host.last
    assert state.faults & FaultFlags.ENABLED and not state.faults & FaultFlags.WATCHDOG
    for k in range(12):
        assert state.coil_currents_a[k] == pytest.approx(target[k], abs=0.02), k
    assert state.last_setpoint_seq == host.seq - 2  # STATE sampled before the last SETPOINT
    assert host.fw.counters.setpoints_applied == 50
    assert not host.acks[1:]  # applied set-points are not acknowledged
    # The counts are the plant's true angles through the default calibration (+ 2 LSB noise).
    theta = host.fw.driver.true_angles_rad()
    assert abs(theta[4]) > 0.01  # joint 5 (coil 1 at 2 A) moved
    calibration = EncoderCalibration()
    for j in range(6):
        expected = calibration.to_counts(theta[j])
        assert abs(state.encoder_counts[j] - expected) <= 12, j  # 6 sigma, + 1 ms of motion


def test_setpoint_above_limit_refused_whole_and_does_not_feed_watchdog() -> None:
    host = Host()
    host.enable()
    host.run(0.01, currents(c0=1.0))
    applied_seq = host.last_setpoint = host.fw.last_setpoint_seq
    seq = host.send(Setpoint(currents(c0=2.0, c5=3.001)))
    assert host.acks[-1] == Ack(seq, MessageType.SETPOINT, AckStatus.LIMIT)
    assert host.fw.setpoints_a == list(currents(c0=1.0))
    assert host.fw.last_setpoint_seq == applied_seq
    # Only over-limit frames from now on: the watchdog is not fed and trips.
    host.run(0.06, currents(c0=3.5))
    assert host.fw.watchdog_tripped and host.fw.setpoints_a == [0.0] * 12
    assert host.fw.counters.acks['LIMIT'] == 61
    # A lower configured limit applies to set-points (3.000 A accepted by default).
    seq = host.send(Config(current_limit_a=1.0))
    assert host.acks[-1] == Ack(seq, MessageType.CONFIG, AckStatus.OK)
    seq = host.send(Setpoint(currents(c2=1.001)))
    assert host.acks[-1] == Ack(seq, MessageType.SETPOINT, AckStatus.LIMIT)
    host.send(Setpoint(currents(c2=1.0)))
    assert host.fw.setpoints_a[2] == 1.0 and not host.fw.watchdog_tripped


def test_setpoint_with_both_coils_of_a_module_refused_whole() -> None:
    """Never both coils of a joint (docs/wire_protocol.md §7.4): the whole frame is refused
    with ACK BOTH_COILS, the previous set-points kept, the watchdog not fed; counted."""
    host = Host()
    host.enable()
    host.run(0.01, currents(c0=1.0))
    applied_seq = host.fw.last_setpoint_seq
    seq = host.send(Setpoint(currents(c2=3.0, c3=3.0)))
    assert host.acks[-1] == Ack(seq, MessageType.SETPOINT, AckStatus.BOTH_COILS)
    assert host.fw.setpoints_a == list(currents(c0=1.0))
    assert host.fw.last_setpoint_seq == applied_seq
    seq = host.send(Setpoint(currents(c10=0.001, c11=0.001)))  # module 6 too
    assert host.acks[-1] == Ack(seq, MessageType.SETPOINT, AckStatus.BOTH_COILS)
    assert host.fw.counters.both_coils_refused == 2
    host.run(0.06, currents(c8=1.0, c9=1.0))
    assert host.fw.watchdog_tripped and host.fw.setpoints_a == [0.0] * 12
    assert host.fw.stats()['both_coils_refused'] == 62


def test_setpoint_at_acts_from_its_release_time_and_states_report_the_slack() -> None:
    """SETPOINT_AT (§7.4): held until the MCU time it names, then applied (watchdog fed,
    ``last_setpoint_seq``), the STATE carrying release − arrival; one already due acts at
    once with a negative slack; a plain SETPOINT acts now and drops the queued ones; a newer
    one due no later supersedes a queued one."""
    host = Host()
    host.enable()
    host.run(0.01, currents(c0=1.0))
    now_us = host.fw.mcu_time_us
    seq = host.send(SetpointAt(now_us + 5000, currents(c2=2.0)))
    host.run(0.004)
    assert host.fw.setpoints_a == list(currents(c0=1.0))  # not yet
    host.run(0.002)
    assert host.fw.setpoints_a == list(currents(c2=2.0)) and host.fw.last_setpoint_seq == seq
    assert host.last.last_setpoint_seq == seq and host.last.setpoint_slack_us == 5000
    # Late: released 3 ms ago, applied on arrival, slack -3000 µs.
    late = host.send(SetpointAt(host.fw.mcu_time_us - 3000, currents(c4=0.5)))
    host.run(0.001)
    assert host.fw.last_setpoint_seq == late and host.last.setpoint_slack_us == -3000
    assert host.fw.counters.late_setpoints == 1
    # Queued, then a stop (plain SETPOINT of zeros): the queued one never acts.
    host.send(SetpointAt(host.fw.mcu_time_us + 4000, currents(c6=1.0)))
    stop = host.send(Setpoint(currents()))
    host.run(0.006)
    assert host.fw.setpoints_a == [0.0] * 12 and host.fw.last_setpoint_seq == stop
    assert host.last.setpoint_slack_us == 0
    # A newer one due earlier supersedes the queued one.
    base = host.fw.mcu_time_us
    host.send(SetpointAt(base + 6000, currents(c0=3.0)))
    newer = host.send(SetpointAt(base + 3000, currents(c1=0.2)))
    host.run(0.008, None)
    assert host.fw.last_setpoint_seq == newer and host.fw.setpoints_a == list(currents(c1=0.2))
    assert host.fw.counters.timed_dropped == 2  # the one before the stop, the superseded one
    # The same checks as SETPOINT: both coils refused with ACK BOTH_COILS.
    seq = host.send(SetpointAt(host.fw.mcu_time_us + 2000, currents(c0=1.0, c1=1.0)))
    assert host.acks[-1] == Ack(seq, MessageType.SETPOINT_AT, AckStatus.BOTH_COILS)


def test_config_range_errors_refused_whole_and_valid_config_applied() -> None:
    host = Host()
    bad = [Config(current_limit_a=3.001), Config(watchdog_s=0.0), Config(watchdog_s=1.001),
           Config(state_rate_hz=0), Config(state_rate_hz=2001),
           Config(current_limit_a=2.0, state_rate_hz=2001)]
    for message in bad:
        seq = host.send(message)
        assert host.acks[-1] == Ack(seq, MessageType.CONFIG, AckStatus.RANGE), message
    assert host.fw.config.current_limit_a == 3.0 and host.fw.config.state_rate_hz == 1000
    seq = host.send(Config(current_limit_a=2.5, pi_kp_v_per_a=30.0, pi_ki_v_per_a_s=4000.0,
                           watchdog_s=0.02, state_rate_hz=500))
    assert host.acks[-1] == Ack(seq, MessageType.CONFIG, AckStatus.OK)
    assert host.fw.config.watchdog_s == 0.02
    assert host.fw.driver.plant.current_loop_gains[:2] == pytest.approx((30.0, 4000.0))
    host.states.clear()
    host.run(0.2)
    assert len(host.states) == 100  # 500 Hz
    times = [s.mcu_time_us for s in host.states]
    assert {b - a for a, b in itertools.pairwise(times)} == {2000}


def test_disable_zeroes_currents() -> None:
    host = Host()
    host.enable()
    host.run(0.03, currents(c0=2.0, c9=1.5))
    assert host.last.coil_currents_a[0] > 1.9
    seq = host.send(Enable(False))
    assert host.acks[-1] == Ack(seq, MessageType.ENABLE, AckStatus.OK)
    assert host.fw.setpoints_a == [0.0] * 12 and not host.fw.enabled
    host.run(0.15)
    assert not host.last.faults & FaultFlags.ENABLED
    assert max(host.last.coil_currents_a) < 0.01  # free-wheeling decay, L/R ≤ 19 ms
    seq = host.send(Setpoint(currents(c0=1.0)))
    assert host.acks[-1].status == AckStatus.DISABLED


def test_stale_setpoint_discarded_silently() -> None:
    host = Host()
    host.enable()
    seq = host.send(Setpoint(currents(c0=1.0)))
    host.send(Setpoint(currents(c0=2.0)), seq=seq)  # duplicate seq
    assert host.fw.setpoints_a[0] == 1.0 and host.fw.counters.setpoints_stale == 1
    assert len(host.acks) == 1  # only the ENABLE ACK
    # ENABLE resets sequence tracking: a restarted host with seq 0 is accepted.
    host.send(Enable(True), seq=40000)
    host.send(Setpoint(currents(c1=0.5)), seq=0)
    assert host.fw.setpoints_a[1] == 0.5 and host.fw.last_setpoint_seq == 0


# --- firmware: watchdog ----------------------------------------------------------------------


def test_watchdog_zeroes_currents_within_period_and_clears_on_setpoint() -> None:
    host = Host()
    host.enable()
    host.run(0.03, currents(c0=2.0, c4=1.0))
    last_setpoint_us = round(host.t * 1e6)
    before = len(host.states)
    # Silence (heartbeats only: they do not feed the watchdog).
    for _ in range(10):
        host.run(0.01)
        host.send(Heartbeat(round(host.t * 1e6)))
    tripped = [s for s in host.states[before:] if s.faults & FaultFlags.WATCHDOG]
    first = tripped[0]
    assert 49_000 <= first.mcu_time_us - last_setpoint_us <= 51_000
    assert first.faults & FaultFlags.ENABLED
    assert host.fw.setpoints_a == [0.0] * 12 and host.fw.counters.watchdog_trips == 1
    assert all(s.faults & FaultFlags.WATCHDOG for s in host.states[before:][-40:])
    # 50 ms after the trip the coil currents have decayed (free-wheeling).
    assert max(host.last.coil_currents_a) < 0.2
    host.run(0.05)
    assert max(host.last.coil_currents_a) < 0.02
    host.send(Setpoint(currents(c0=1.0)))
    host.run(0.002)
    assert not host.last.faults & FaultFlags.WATCHDOG and host.fw.setpoints_a[0] == 1.0


def test_watchdog_period_from_config() -> None:
    host = Host()
    host.send(Config(watchdog_s=0.01))
    host.enable()
    host.run(0.005, currents(c0=1.0))
    host.run(0.0095)
    assert not host.fw.watchdog_tripped
    host.run(0.001)
    assert host.fw.watchdog_tripped


# --- firmware: heartbeat, bad type ------------------------------------------------------------


def test_heartbeat_echo() -> None:
    host = Host()
    host.run(0.0123)
    host.send(Heartbeat(123456789))
    ack = host.heartbeat_acks[-1]
    assert ack.host_time_us == 123456789 and ack.mcu_time_us == 12000
    assert not host.acks


def test_unknown_or_wrong_direction_type_gets_bad_type() -> None:
    host = Host()
    host.send_raw(raw_frame(1, 0x7F, 9, b'\x01\x02'))
    assert host.acks[-1] == Ack(9, 0x7F, AckStatus.BAD_TYPE)
    host.send_raw(raw_frame(1, 0x81, 10, bytes(48)))
    assert host.acks[-1] == Ack(10, 0x81, AckStatus.BAD_TYPE)
    host.send_raw(raw_frame(2, 0x02, 11, b'\x01'))  # other version: discarded, no reply
    host.send_raw(raw_frame(1, 0x02, 12, b'\x07'))  # ENABLE value 7: malformed, no reply
    assert len(host.acks) == 2 and not host.fw.enabled
    assert host.fw.decoder.framing_errors == 4


# --- firmware: faults ------------------------------------------------------------------------


def test_encoder_freeze_sets_joint_fault_after_100_ms() -> None:
    host = Host(FirmwareOptions(freeze_encoder=3, freeze_at_s=0.05))
    host.run(0.148)
    assert not any(s.faults & FaultFlags.ENCODER for s in host.states)
    host.run(0.01)
    faults = host.last.faults
    assert faults & FaultFlags.ENCODER and faults & FaultFlags.ENCODER_J3
    assert FaultFlags.encoder_fault_joints(faults) == [3]
    frozen = {s.encoder_counts[2] for s in host.states[55:]}
    assert len(frozen) == 1
    assert len({s.encoder_counts[1] for s in host.states[55:]}) > 3  # others stay live


def test_live_encoders_never_report_frozen_at_rest() -> None:
    host = Host()
    host.run(0.3)
    assert not any(s.faults & FaultFlags.ENCODER for s in host.states)
    assert len({s.encoder_counts[5] for s in host.states}) > 3  # joint 6 noise


def test_over_current_injection_latches_until_enable() -> None:
    host = Host(FirmwareOptions(over_current_at_s=0.03))
    host.enable()
    host.run(0.05, currents(c0=1.0))
    faults = host.last.faults
    assert faults & FaultFlags.OVER_CURRENT and not faults & FaultFlags.ENABLED
    assert host.acks[-1].status == AckStatus.DISABLED  # set-points refused after the trip
    host.run(0.1)
    assert host.last.faults & FaultFlags.OVER_CURRENT  # latched
    assert max(host.last.coil_currents_a) < 0.01
    host.enable()
    host.run(0.01, currents(c0=1.0))
    assert host.last.faults == FaultFlags.ENABLED
    assert host.fw.counters.over_current_trips == 1


def test_over_current_detected_from_measured_current() -> None:
    host = Host()
    host.enable()
    host.run(0.03, currents(c0=2.0))
    # A lower limit clamps the set-point, but the coil current decays slowly from 2 A and
    # stays above 0.5 + 0.5 A for more than 1 ms: the firmware trips.
    host.send(Config(current_limit_a=0.5))
    assert host.fw.setpoints_a[0] == 0.5
    host.run(0.01, currents(c0=0.5))
    assert host.fw.over_current and not host.fw.enabled


def test_under_voltage_holds_outputs_off_with_hysteresis() -> None:
    host = Host()
    host.enable()
    host.run(0.02, currents(c0=1.0))
    host.fw.set_bus_voltage(38.0)
    host.run(0.05, currents(c0=1.0))
    state = host.last
    assert state.faults & FaultFlags.UNDER_VOLTAGE and state.faults & FaultFlags.ENABLED
    assert state.bus_voltage_v == 38.0 and state.coil_currents_a[0] < 0.1
    assert host.fw.setpoints_a[0] == 1.0  # stored
    host.fw.set_bus_voltage(41.0)
    host.run(0.01, currents(c0=1.0))
    assert host.last.faults & FaultFlags.UNDER_VOLTAGE
    host.fw.set_bus_voltage(42.0)
    host.run(0.03, currents(c0=1.0))
    assert not host.last.faults & FaultFlags.UNDER_VOLTAGE
    assert host.last.coil_currents_a[0] == pytest.approx(1.0, abs=0.02)


# --- firmware: timing -------------------------------------------------------------------------


@pytest.mark.parametrize('step_s', [0.0003, 0.0005, 0.001, 0.0017])
def test_state_rate_follows_mcu_clock_not_call_pattern(step_s: float) -> None:
    host = Host()
    host.run(0.5, step_s=step_s)
    # 1 kHz of MCU time; a call interval above the period replaces (never queues) STATEs.
    assert len(host.states) + host.fw.counters.states_replaced == 500
    assert host.tracker.dropped == 0
    times = [s.mcu_time_us for s in host.states]
    assert all(t % 1000 == 0 for t in times) and times[-1] == 500_000
    if step_s <= 0.001:
        assert len(host.states) == 500
        assert {b - a for a, b in itertools.pairwise(times)} == {1000}


def test_late_tick_replaces_states_without_seq_gap() -> None:
    host = Host()
    host.run(0.2, step_s=0.01)
    assert len(host.states) == 20  # one (the newest) per late call
    assert host.fw.counters.states_replaced == 180
    assert host.tracker.dropped == 0  # replaced STATEs never got a seq
    assert host.last.mcu_time_us == 200_000


def test_stall_longer_than_catch_up_is_not_replayed() -> None:
    host = Host()
    host.run(0.01)
    host.t += 5.0
    host.collect()
    assert host.fw.counters.stalls == 1
    assert host.fw.time_s == pytest.approx(0.01 + 0.02, abs=1e-3)


def test_power_cycle_restarts_clock_and_seq() -> None:
    host = Host()
    host.enable()
    host.run(0.02, currents(c0=1.0))
    host.fw.power_cycle(host.t)
    assert not host.fw.enabled and host.fw.setpoints_a == [0.0] * 12
    host.seqs.clear()
    host.run(0.003)
    assert host.last.mcu_time_us == 3000 and host.last.faults == 0
    assert host.seqs == [0, 1, 2]  # the MCU's seq counter restarted
    seq = host.send(Setpoint(currents(c0=1.0)))  # power-up state: disabled
    assert host.acks[-1] == Ack(seq, MessageType.SETPOINT, AckStatus.DISABLED)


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


# --- executable -------------------------------------------------------------------------------


def _start(args: list[str]) -> tuple[subprocess.Popen, str]:
    proc = subprocess.Popen([sys.executable, '-m', 'spine_hw_bridge.mcu_emulator', *args],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready, _, _ = select.select([proc.stdout], [], [], 20.0)
    if not ready:
        proc.kill()
        pytest.fail('mcu_emulator printed nothing within 20 s')
    line = proc.stdout.readline().strip()
    assert line.startswith(LISTEN_PREFIX), line
    return proc, line[len(LISTEN_PREFIX):]


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        out, _ = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return proc.returncode, out


class SerialHost:
    """A minimal host over pyserial: decode, count, answer each STATE with a SETPOINT."""

    def __init__(self, port: serial.Serial) -> None:
        self.port = port
        self.seq = 0
        self.decoder = FrameDecoder(accept=MCU_TO_HOST)
        self.tracker = SequenceTracker()
        self.states: list[State] = []
        self.acks: list[Ack] = []

    def send(self, message) -> None:
        self.port.write(encode_frame(message, self.seq))
        self.seq = (self.seq + 1) & 0xFFFF

    def pump(self, duration_s: float, setpoint: tuple[float, ...] | None) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            data = self.port.read(4096)
            if not data:
                time.sleep(0.0005)
                continue
            for frame in self.decoder.feed(data):
                self.tracker.update(frame.seq)
                if isinstance(frame.message, State):
                    self.states.append(frame.message)
                    if setpoint is not None:
                        self.send(Setpoint(setpoint))
                elif isinstance(frame.message, Ack):
                    self.acks.append(frame.message)


def _read_stats(path: Path) -> dict:
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        try:
            return json.loads(path.read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            time.sleep(0.05)
    pytest.fail(f'no stats file {path}')


def test_pty_emulator_streams_follows_setpoints_and_counts_corruption(tmp_path: Path) -> None:
    stats_path, link = tmp_path / 'stats.json', tmp_path / 'ttySPINE'
    proc, path = _start(['--pty', '--link', str(link), '--corrupt-fraction', '0.1',
                         '--seed', '3', '--stats-file', str(stats_path)])
    try:
        assert path.startswith('/dev/') and os.path.realpath(link) == path
        port = serial.Serial(str(link), 921600, timeout=0)
        host = SerialHost(port)
        port.write(b'\x00')

        def enabled() -> bool:
            return any(a.acked_type == MessageType.ENABLE and a.status == AckStatus.OK
                       for a in host.acks)

        # As a host does: ENABLE again until it is acknowledged (once in a full CI-like run
        # the first one's ACK never came within 1.5 s on the loaded machine).
        for _ in range(10):
            host.send(Enable(True))
            host.pump(0.5, currents(c0=1.0, c6=0.5))
            if enabled():
                break
        assert enabled()
        host.pump(1.0, currents(c0=1.0, c6=0.5))
        snapshot = _read_stats(stats_path)
        host.pump(1.0, currents(c0=1.0, c6=0.5))  # everything counted in snapshot arrives
        port.close()
        final = _read_stats(stats_path)
        assert final['uptime_s'] > snapshot['uptime_s']  # rewritten while running
    finally:
        code, out = _stop(proc)
    assert code == 0 and 'summary' in out and not link.exists()
    final = json.loads(stats_path.read_text())
    assert len(host.states) > 100
    assert all(s.faults & FaultFlags.ENABLED for s in host.states[-50:])
    # Tracking (a starved test process may let the watchdog trip now and then: skip those).
    fed = [s for s in host.states[len(host.states) // 2:] if not s.faults & FaultFlags.WATCHDOG]
    assert len(fed) > 0.5 * (len(host.states) - len(host.states) // 2)
    assert statistics.median(s.coil_currents_a[0] for s in fed) == pytest.approx(1.0, abs=0.05)
    assert statistics.median(s.coil_currents_a[6] for s in fed) == pytest.approx(0.5, abs=0.05)
    crc = host.decoder.crc_errors
    assert host.decoder.framing_errors == 0
    assert 0.04 <= crc / (crc + len(host.states)) <= 0.2
    assert snapshot['injected_corruptions'] - 3 <= crc <= final['injected_corruptions']
    assert abs(host.tracker.dropped - crc) <= 2  # each corrupted STATE is one seq gap
    assert final['frames_in'] >= 0.9 * host.seq and final['crc_errors_in'] == 0
    assert final['setpoints_applied'] > 100


def test_tcp_emulator_heartbeat_and_bad_config(tmp_path: Path) -> None:
    proc, address = _start(['--tcp', '0', '--duration', '20'])
    try:
        port = serial.serial_for_url(address.replace('tcp://', 'socket://'), timeout=0)
        host = SerialHost(port)
        host.send(Heartbeat(42))
        host.send(Config(state_rate_hz=2001))
        host.pump(0.5, None)
        port.close()
    finally:
        code, _ = _stop(proc)
    assert code == 0
    assert host.acks and host.acks[-1] == Ack(1, MessageType.CONFIG, AckStatus.RANGE)
    assert len(host.states) > 10 and host.states[-1].faults == 0


def test_disconnect_and_reconnect_on_the_same_link(tmp_path: Path) -> None:
    link = tmp_path / 'ttySPINE'
    proc, first = _start(['--link', str(link), '--disconnect-after', '0.5',
                          '--reconnect-after', '0.5'])
    try:
        deadline = time.monotonic() + 10
        while link.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        assert not link.exists()  # the port disappeared
        while not link.exists() and time.monotonic() < deadline:
            time.sleep(0.02)
        port = serial.Serial(str(link), 921600, timeout=0)
        host = SerialHost(port)
        host.pump(0.3, None)
        port.close()
    finally:
        code, out = _stop(proc)
    assert code == 0 and 'disconnected' in out
    assert len(host.states) > 10 and host.states[0].mcu_time_us < 1_000_000  # MCU restarted
    assert first.startswith('/dev/')


def test_time_scale_slows_the_mcu_clock_and_its_state_rate(tmp_path: Path) -> None:
    # --time-scale 0.2: 5 wall seconds per MCU second. Over 1.5 s of wall time the host sees
    # about 0.3 s of MCU time at the 1 kHz STATE rate of MCU time, i.e. about 300 STATEs.
    proc, address = _start(['--tcp', '0', '--time-scale', '0.2', '--duration', '20'])
    try:
        port = serial.serial_for_url(address.replace('tcp://', 'socket://'), timeout=0)
        host = SerialHost(port)
        host.pump(0.2, None)
        started, first = time.monotonic(), len(host.states)
        host.pump(1.5, None)
        wall_s = time.monotonic() - started
        port.close()
    finally:
        code, _ = _stop(proc)
    assert code == 0
    states = host.states[first:]
    mcu_s = (states[-1].mcu_time_us - states[0].mcu_time_us) * 1e-6
    assert mcu_s / wall_s == pytest.approx(0.2, rel=0.15)
    gaps = [b.mcu_time_us - a.mcu_time_us for a, b in itertools.pairwise(states)]
    assert statistics.median(gaps) == 1000 and all(gap % 1000 == 0 for gap in gaps)
    assert len(states) / wall_s == pytest.approx(200, rel=0.15)  # 1 kHz of MCU time


def test_time_scale_outside_its_range_is_refused() -> None:
    for value in ('0', '1.5', 'nan'):
        result = subprocess.run([sys.executable, '-m', 'spine_hw_bridge.mcu_emulator',
                                 '--time-scale', value], cwd=REPO, capture_output=True,
                                text=True, timeout=30)
        assert result.returncode == 2 and '--time-scale' in result.stderr, result.stderr


def test_clean_exit_delivers_every_frame_written_before_closing_the_pty(tmp_path: Path) -> None:
    # Closing a pty master discards the slave's unread input: a host that is slow to read at
    # the moment of SIGTERM must still get every STATE the emulator counts as written.
    stats_path = tmp_path / 'stats.json'
    proc, path = _start(['--pty', '--stats-file', str(stats_path)])
    try:
        port = serial.Serial(path, 921600, timeout=0)
        host = SerialHost(port)
        host.pump(0.5, None)
        proc.send_signal(signal.SIGTERM)
        time.sleep(0.2)  # not reading: STATEs pile up unread in the pty
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            try:
                host.pump(0.05, None)
            except serial.SerialException:
                break  # the emulator closed the pty after we read everything
            if proc.poll() is not None and not port.in_waiting:
                break
        port.close()
    finally:
        code, _ = _stop(proc)
    assert code == 0
    final = json.loads(stats_path.read_text())
    assert len(host.states) > 100 and host.decoder.crc_errors == 0
    assert len(host.states) == final['frames_out_by_type']['STATE']
