"""MCU emulator firmware (spine_hw_bridge.mcu_emulator.McuFirmware) with an injected clock:
enable, set-points, limits, watchdog, heartbeat, faults and the STATE timing.

The tests drive :class:`McuFirmware` with a simulated host at 1 kHz
(test/emulator_host.py: one SETPOINT per ms when streaming) and check the rules of
docs/wire_protocol.md §7 on the decoded STATE and ACK frames.
"""

from __future__ import annotations

import itertools

import pytest
from emulator_host import Host, currents, raw_frame

from spine_hw_bridge.mcu_emulator import FirmwareOptions
from spine_hw_bridge.protocol import (
    Ack,
    AckStatus,
    Config,
    Enable,
    EncoderCalibration,
    FaultFlags,
    Heartbeat,
    MessageType,
    Setpoint,
    SetpointAt,
)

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
