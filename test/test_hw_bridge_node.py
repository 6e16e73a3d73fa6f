"""hw_bridge node data path against the fake MCU (test/fake_mcu.py): STATE frames become
joint_states and coil_currents (host or MCU clock), heartbeats, coil-current commands become
clamped or refused set-points, the loop latency of stamped commands."""

from __future__ import annotations

import math

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from fake_mcu import (
    NODE,
    FakeMcu,
    activate,
    answer_states,
    bridge,
    coil_command,
    last_status,
    new_mcu,
    setpoint_of,
    transition,
    wait_diag,
)
from lifecycle_msgs.msg import Transition
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import RosHarness, diagnostic_values
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from spine_control.core.actuator import default_torque_map
from spine_control.nodes.common import COIL_LABELS, LATENCY_QOS
from spine_control.nodes.parameters import ParameterError
from spine_hw_bridge.hw_bridge_node import HwBridgeNode
from spine_hw_bridge.protocol import Config, Enable, EncoderCalibration, Heartbeat, Setpoint

DEEP_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)


# ------------------------------------------------------------------------------ data path


def test_state_frames_become_joint_states_and_coil_currents(
    ros: RosHarness, mcus: list[FakeMcu]
) -> None:
    calibrations = [EncoderCalibration(), EncoderCalibration(2000.0, 1500.0, 8.0),
                    EncoderCalibration(), EncoderCalibration(2100.0, 1700.0, 12.0),
                    EncoderCalibration()]
    angles = np.array([0.0, 0.05, -0.03, 0.06, -0.07])
    mcu = new_mcu(mcus)
    mcu.counts = [calibrations[j].to_counts(angles[j]) for j in range(5)] + [2048]
    mcu.currents = [1.0, 0.0, 0.0, 0.5, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.777, 0.777]
    bridge(ros, mcu.path, velocity_cutoff_hz=5.0,
           encoder_offset=[c.offset for c in calibrations],
           encoder_amplitude=[c.amplitude for c in calibrations],
           encoder_gain=[c.gain for c in calibrations])
    states = ros.record(JointState, '/spine/joint_states')
    currents = ros.record(Float64MultiArray, '/spine/coil_currents')
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    assert transition(ros, Transition.TRANSITION_CONFIGURE)  # inactive: state still flows
    ros.spin_until(lambda: len(states) >= 20 and len(currents) >= 20, 5.0, 'state topics')

    msg = states.last
    assert list(msg.name) == [f'joint_{j}' for j in range(1, 6)]
    resolution = np.array([c.resolution_rad(a) for c, a in zip(calibrations, angles, strict=True)])
    assert np.all(np.abs(np.array(msg.position) - angles) <= 0.6 * resolution)
    assert np.allclose(msg.velocity, 0.0, atol=1e-9)
    torque_map = default_torque_map()
    position = np.array(msg.position)
    i = np.array(mcu.currents[:10]).reshape(5, 2)
    expected = torque_map.torque(1, position, i[:, 0]) + torque_map.torque(2, position, i[:, 1])
    assert np.allclose(msg.effort, expected, atol=1e-9) and abs(msg.effort[3]) > 0
    assert list(currents.last.data) == pytest.approx(mcu.currents[:10])  # module 6 dropped
    assert currents.last.layout.dim[0].label.startswith('j1c1,j1c2')

    # A constant-rate ramp on joint 1: the filtered finite difference settles at the rate.
    rate = 0.05  # rad/s
    start = mcu.time_us * 1e-6
    calibration = calibrations[0]
    mcu.counts_at = lambda t: [calibration.to_counts(-0.06 + rate * (t - start)),
                               *mcu.counts[1:]]
    ros.spin_for(1.2)
    assert states.last.velocity[0] == pytest.approx(rate, rel=0.15)
    assert states.last.velocity[1] == pytest.approx(0.0, abs=1e-9)

    status = wait_diag(ros, diagnostics, lambda s, v: int(v['states_received']) > 100)
    values = diagnostic_values(status)
    assert values['link'] == 'up' and values['lifecycle_state'] == 'inactive'
    assert float(values['state_fps']) > 0.0
    assert values['mcu_faults'] == 'none' and float(values['bus_voltage_v']) == 48.0


def test_clock_source_mcu_stamps_states_with_mcu_time_and_publishes_clock(
    ros: RosHarness, mcus: list[FakeMcu]
) -> None:
    mcu = new_mcu(mcus)
    mcu.time_us = (1 << 32) - 100 * mcu.period_us  # wraps 100 STATEs in
    bridge(ros, mcu.path, clock_source='mcu')
    # Deep reader histories: the stamps are compared one by one, and the probe shares its
    # executor (and the GIL) with the bridge, so a busy machine could overflow depth 10.
    states = ros.record(JointState, '/spine/joint_states', DEEP_QOS)
    clocks = ros.record(Clock, '/clock', DEEP_QOS)
    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    ros.spin_until(lambda: len(states) >= 150 and len(clocks) >= 150, 10.0, 'states + clock')
    stamps = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9
                       for m in states.messages[:150]])
    # MCU time from 0 at the first STATE (the probe may have missed the first few), exactly
    # one STATE period apart, across the 32-bit wrap.
    periods = stamps[0] / (mcu.period_us * 1e-6)
    assert periods == pytest.approx(round(periods), abs=1e-6) and periods < 100
    assert np.allclose(np.diff(stamps), mcu.period_us * 1e-6, atol=1e-9)
    clock_times = {round(m.clock.sec + m.clock.nanosec * 1e-9, 9) for m in clocks.messages}
    assert set(np.round(stamps, 9).tolist()) <= clock_times  # /clock carries every stamp


def test_clock_source_must_be_host_or_mcu(ros: RosHarness) -> None:
    with pytest.raises(ParameterError, match="clock_source: 'wall'"):
        HwBridgeNode(**ros.node_kwargs(port='loop://', autostart=False, clock_source='wall'))


def test_heartbeat_latency_is_reported(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, heartbeat_rate_hz=50.0)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    status = wait_diag(ros, diagnostics, lambda s, v: int(v['heartbeat_rtt_samples']) >= 5)
    values = diagnostic_values(status)
    assert 0.0 < float(values['heartbeat_rtt_p50_ms']) <= float(values['heartbeat_rtt_max_ms'])
    assert values['latency_samples'] == '0'  # the loop latency: no command answered a state
    assert len(mcu.messages(Heartbeat)) >= 5
    # HEARTBEAT_ACKs share the MCU's sequence counter with STATE: no frame counts as lost.
    assert values['dropped_frames'] == '0'


# ------------------------------------------------------------------------------ commands


def test_commands_become_clamped_setpoints(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    node = bridge(ros, mcu.path, current_limit_a=2.0, heartbeat_rate_hz=0.0)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    publisher = ros.publisher(JointState, '/spine/coil_current_command')
    ros.wait_for_subscribers(publisher)
    activate(ros)
    ros.spin_until(lambda: mcu.messages(Enable), 5.0, 'ENABLE')

    command = [0.5, 0.0, 4.0, 0.0, 0.0, 1.999, 0.0, 0.0, 0.25, 0.0]
    publisher.publish(coil_command(command))
    ros.spin_until(lambda: mcu.messages(Setpoint), 5.0, 'SETPOINT')
    assert mcu.messages(Setpoint)[-1] == Setpoint(
        (0.5, 0.0, 2.0, 0.0, 0.0, 1.999, 0.0, 0.0, 0.25, 0.0, 0.0, 0.0))
    # Any coil order: the set-points go to the named coils.
    publisher.publish(coil_command(command[::-1], names=COIL_LABELS[::-1]))
    ros.spin_until(lambda: len(mcu.messages(Setpoint)) >= 2, 5.0, 'second SETPOINT')
    assert mcu.messages(Setpoint)[-1] == mcu.messages(Setpoint)[0]

    # The 3 A ceiling holds whatever the configured limit: it cannot be raised above 3 A.
    results = ros.set_parameters(NODE, current_limit_a=3.5)
    assert not results[0].successful
    assert ros.set_parameters(NODE, current_limit_a=3.0)[0].successful
    ros.spin_until(lambda: mcu.messages(Config)[-1].current_limit_a == 3.0, 5.0,
                   'CONFIG re-sent with the new limit')
    publisher.publish(coil_command([7.0] + [0.0] * 9))
    ros.spin_until(lambda: mcu.messages(Setpoint)[-1].currents_a[0] == 3.0, 5.0, '3 A clamp')

    sent = len(mcu.messages(Setpoint))
    refused = [
        (coil_command([0.1] * 9, names=COIL_LABELS[:9]), "name: missing 'j5c2'"),
        (coil_command([0.1] * 9), 'effort: expected 10 values, got 9'),
        (coil_command([0.1] * 9 + [0.2], names=[*COIL_LABELS[:9], 'j6c1']), "unknown name 'j6c1'"),
        (coil_command([math.nan] + [0.0] * 9), 'effort[0]: not a finite number'),
        (JointState(name=list(COIL_LABELS)), 'effort: required'),
        (coil_command([0.0, -1.0] + [0.0] * 8), 'effort[1] (j1c2): negative current'),
    ]
    for index, (msg, reason) in enumerate(refused, start=1):
        publisher.publish(msg)
        status = wait_diag(ros, diagnostics, lambda s, v, n=index: v['commands_refused'] == str(n),
                           message=f'refusal {index}')
        assert reason in diagnostic_values(status)['last_refusal']
    assert int(diagnostic_values(status)['currents_clamped']) == 3
    assert node.counts['commands_refused'] == len(refused)
    ros.spin_for(0.1)
    assert len(mcu.messages(Setpoint)) == sent
    # The MCU applied them: STATE confirms through last_setpoint_seq.
    assert diagnostic_values(status)['mcu_enabled'] == 'True'


def test_a_refused_command_keeps_the_last_good_one(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, heartbeat_rate_hz=0.0)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    publisher = ros.publisher(JointState, '/spine/coil_current_command')
    ros.wait_for_subscribers(publisher)
    activate(ros)
    ros.spin_until(lambda: mcu.messages(Enable), 5.0, 'ENABLE')
    good = [1.0, 0.0] * 5
    publisher.publish(coil_command(good))
    ros.spin_until(lambda: mcu.messages(Setpoint), 5.0, 'the good SETPOINT')
    good_seq = mcu.last_setpoint_seq
    wait_diag(ros, diagnostics, lambda s, v: v['last_setpoint_seq_applied'] == str(good_seq),
              message='the good SETPOINT applied')
    # One at a time: the bridge keeps only the newest coil_current_command (NEWEST_QOS).
    both_coils = [0.0, 0.0, 2.0, 2.0] + [0.0] * 6
    for count, bad in enumerate(([1.0, -0.5] * 5, [math.inf] * 10, both_coils), start=1):
        publisher.publish(coil_command(bad))
        wait_diag(ros, diagnostics, lambda s, v, count=count: v['commands_refused'] == str(count),
                  message=f'{count} refused')
    ros.spin_for(0.2)  # 40 STATE periods: any SETPOINT of a refused command would be applied
    values = diagnostic_values(last_status(diagnostics))
    # Nothing was sent for them: the MCU still runs the good set-points.
    assert mcu.messages(Setpoint) == [setpoint_of(good)]
    assert values['last_setpoint_seq_applied'] == str(good_seq)
    assert values['setpoints_sent'] == '1' and values['commands_refused'] == '3'
    assert values['both_coils_commands'] == '1'
    assert 'both coils of joint 2 on' in values['last_refusal']


def test_stamped_commands_give_the_loop_latency(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    """With MCU stamps the samples are exact and whole STATE periods: with the playout
    (SETPOINT_AT) from the state a command answers to the MCU time it acted
    (≥ 0: this fake MCU's clock moves only with its STATEs); with plain SETPOINTs to the
    first STATE the MCU sent after applying it (≥ 1 period)."""
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, clock_source='mcu', heartbeat_rate_hz=0.0, command_playout=True)
    latencies = ros.record(Float64, '/spine/loop_latency', LATENCY_QOS)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    answered = answer_states(ros, [0.5, 0.0] * 5)
    activate(ros)
    ros.spin_until(lambda: len(latencies) >= 3, 10.0, 'loop_latency')
    period_s = mcu.period_us * 1e-6
    for msg in latencies.messages:
        periods = msg.data / period_s
        assert periods == pytest.approx(round(periods), abs=1e-6) and 0 <= round(periods) < 100
    status = wait_diag(ros, diagnostics, lambda s, v: int(v['latency_samples']) >= 50,
                       message='50 latency samples')
    values = diagnostic_values(status)
    p50, p99, worst = (float(values[f'latency_{key}_ms']) for key in ('p50', 'p99', 'max'))
    assert 0.0 <= p50 <= p99 <= worst < 1000.0
    assert int(values['timed_setpoints_sent']) > 0
    # At most one sample per STATE answered. The MCU clock starts at 0: the answer to that
    # first state carries stamp 0, i.e. counts as unstamped.
    assert int(values['latency_samples']) <= len(answered)
    assert int(values['unstamped_commands']) <= answered.count(0) <= 1


def test_unstamped_commands_give_no_latency_samples(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, heartbeat_rate_hz=0.0)
    latencies = ros.record(Float64, '/spine/loop_latency', LATENCY_QOS)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    publisher = ros.publisher(JointState, '/spine/coil_current_command')
    ros.wait_for_subscribers(publisher)
    activate(ros)
    ros.spin_until(lambda: mcu.messages(Enable), 5.0, 'ENABLE')
    for k in range(20):
        publisher.publish(coil_command([0.1 * (k % 3), 0.0] * 5))  # stamp 0: answers no state
        ros.spin_for(0.01)
    status = wait_diag(ros, diagnostics, lambda s, v: v['unstamped_commands'] == '20'
                       and v['last_setpoint_seq_applied'] == str(mcu.last_setpoint_seq),
                       message='20 unstamped commands sent and applied')
    values = diagnostic_values(status)
    assert values['setpoints_sent'] == '20' and values['latency_samples'] == '0'
    assert math.isnan(float(values['latency_p50_ms']))
    ros.spin_for(2 * 0.1)  # two loop_latency periods
    assert len(latencies) == 0
