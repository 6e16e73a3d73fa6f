"""hw_bridge's ROS-free bookkeeping: its status and /diagnostics values, the parameters turned
into calibrations/CONFIG/link settings, the joint_states conversion helpers, the autostart
back-off."""

from __future__ import annotations

import math

import pytest

from spine_control.core.cdr import decode_joint_state
from spine_control.core.errors import MessageError
from spine_hw_bridge.backoff import Backoff
from spine_hw_bridge.bridge_params import (
    link_settings,
    mcu_config,
    parameter_errors,
    read_calibrations,
)
from spine_hw_bridge.bridge_status import ERROR, OK, WARN, BridgeStatus, McuStatus
from spine_hw_bridge.forwarding import CommandForwarder
from spine_hw_bridge.joint_state import StateOutput, StateTimes, coil_efforts, joint_positions
from spine_hw_bridge.mcu_session import McuSession
from spine_hw_bridge.protocol import (
    Ack,
    AckStatus,
    Config,
    Enable,
    EncoderCalibration,
    FaultFlags,
    HeartbeatAck,
    MessageType,
    Setpoint,
    SetpointAt,
    State,
)
from spine_hw_bridge.serial_link import LinkEvent
from spine_hw_bridge.timing import LoopLatency, PlayoutStep

DEFAULTS = {
    'port': '/dev/ttyACM0', 'baud_rate': 921_600, 'read_timeout_s': 0.01,
    'write_timeout_s': 0.01, 'link_timeout_s': 0.05, 'connect_timeout_s': 0.5,
    'reconnect_min_s': 0.05, 'reconnect_max_s': 2.0, 'current_limit_a': 3.0,
    'watchdog_s': 0.05, 'pi_kp_v_per_a': 45.0, 'pi_ki_v_per_a_s': 6000.0,
    'state_rate_hz': 1000, 'encoder_offset': [2048.0] * 5,
    'encoder_amplitude': [1800.0] * 5, 'encoder_gain': [10.0] * 5,
}


def lookup(**changes):
    values = {**DEFAULTS, **changes}
    return values.__getitem__


def test_defaults_make_a_valid_config_and_link():
    assert parameter_errors(lookup()) is None
    config = mcu_config(lookup(current_limit_a=2.9999))
    assert config.current_limit_a == pytest.approx(2.999)
    assert config.state_rate_hz == 1000
    settings = link_settings(lookup(port='loop://'))
    assert settings.port == 'loop://' and settings.reconnect_max_s == 2.0
    assert read_calibrations(lookup()) == [EncoderCalibration()] * 5


@pytest.mark.parametrize(('changes', 'words'), [
    ({'encoder_amplitude': [1800.0, 1800.0, 2047.0, 1800.0, 1800.0]}, 'joint 3'),
    ({'watchdog_s': 2.0}, 'watchdog_s'),
    ({'reconnect_min_s': 3.0}, 'reconnect_min_s: 3.0 s above'),
    ({'state_rate_hz': 10}, 'two STATE periods'),
])
def test_parameters_that_do_not_go_together_are_named(changes, words):
    reason = parameter_errors(lookup(**changes))
    assert reason is not None and words in reason


def test_status_levels_follow_the_link_and_the_mcu():
    status = BridgeStatus(0.0)
    assert status.level('unconfigured', False) == (WARN, 'unconfigured: port closed')
    status.port_error = 'cannot open'
    assert status.level('unconfigured', False)[0] == ERROR
    status.set_link('connecting', 'waiting')
    assert status.level('inactive', True) == (WARN, 'inactive: link connecting (waiting)')
    status.set_link('up', 'receiving STATE')
    assert status.level('active', True)[0] == WARN  # power stage not enabled yet
    status.mcu = McuStatus(faults=int(FaultFlags.ENABLED))
    assert status.level('active', True) == (OK, 'active, link up')
    status.mcu = McuStatus(faults=int(FaultFlags.ENABLED | FaultFlags.WATCHDOG))
    assert status.level('active', True) == (ERROR, 'active, link up; MCU faults: WATCHDOG')


def test_acks_set_the_config_status_and_name_refusals():
    status = BridgeStatus(0.0)
    status.config_sent(7)
    assert status.config_status == 'pending'
    assert status.ack(Ack(7, MessageType.CONFIG, AckStatus.RANGE)) == 'CONFIG seq 7: RANGE'
    assert status.config_status == 'refused: RANGE'
    assert status.level('active', True)[0] == WARN  # link not up yet
    assert status.ack(Ack(8, MessageType.SETPOINT, AckStatus.OK)) is None
    assert status.ack(Ack(9, 0x7E, AckStatus.BAD_TYPE)) == 'type 0x7E seq 9: BAD_TYPE'
    values = status.values(1.0, {}, {}, math.nan)
    assert values['ack_errors'] == 2 and values['last_ack_error'] == 'type 0x7E seq 9: BAD_TYPE'
    status.config_sent(None)
    assert status.config_status == 'not sent'


def test_values_count_states_per_second_and_round_trips():
    status = BridgeStatus(10.0)
    status.set_link('up', 'receiving STATE')
    status.values(10.0, {'states': 0}, {}, math.nan)
    assert status.refused('effort[0] (j1c1): negative') == 1
    status.heartbeat_ack(HeartbeatAck(host_time_us=1_000, mcu_time_us=0), 0.003)
    values = status.values(10.5, {'states': 500, 'tx_errors': 1, 'tx_timeouts': 2},
                           {'latency_samples': 0}, 2.0)
    assert values['state_fps'] == pytest.approx(1000.0)
    assert values['tx_errors'] == 3
    assert values['heartbeat_rtt_p50_ms'] == pytest.approx(2.0)
    assert values['heartbeat_rtt_samples'] == 1
    assert values['commands_refused'] == 1 and values['last_refusal'].startswith('effort[0]')
    assert values['latency_samples'] == 0 and values['playout_ms'] == 2.0
    assert values['autostart_attempts'] == 0 and values['port_error'] == 'none'
    assert list(values)[:2] == ['link', 'link_reason']


def test_state_times_find_the_mcu_time_of_a_recent_stamp():
    times = StateTimes(maxlen=3)
    for k in range(5):
        times.append(100 * k, 1000 * k)
    assert times.mcu_time(400) == 4000
    assert times.mcu_time(200) == 2000
    assert times.mcu_time(100) is None  # forgotten
    assert times.mcu_time(250) is None  # never published


def test_positions_and_efforts_of_a_state():
    calibrations = [EncoderCalibration()] * 5
    assert joint_positions(calibrations, [2048] * 6) == [0.0] * 5
    theta = joint_positions(calibrations, [2048 + 900, 2048, 2048, 2048, 2048, 0])[0]
    assert theta == pytest.approx(math.asin(0.5) / 10.0)
    torques = (lambda theta, i: 2.0 * i, lambda theta, i: -3.0 * i)
    currents = [1.0, 0.0, 0.0, 1.0, -0.5, -0.5, 0.0, 0.0, 0.0, 0.0]
    assert coil_efforts(torques, [0.0] * 5, currents) == [2.0, -3.0, 0.0, 0.0, 0.0]


def test_backoff_doubles_up_to_its_maximum():
    backoff = Backoff(0.05, now_s=1.0)
    assert backoff.due(1.0)
    assert backoff.failed(1.0, max_s=0.15) == 0.05
    assert not backoff.due(1.04) and backoff.due(1.05)
    assert backoff.failed(1.05, max_s=0.15) == 0.1
    assert backoff.failed(1.2, max_s=0.15) == 0.15
    assert backoff.delay_s == 0.15


def test_diagnostic_keys_keep_their_order():
    keys = list(BridgeStatus(0.0).values(0.0, {}, {'latency_p50_ms': 0.0}, math.nan))
    assert keys == [
        'link', 'link_reason', 'state_fps', 'states_received', 'crc_errors', 'framing_errors',
        'bytes_discarded', 'dropped_frames', 'out_of_order_frames', 'duplicate_frames',
        'mcu_restarts', 'link_losses', 'reconnects', 'reopen_failures', 'frames_sent',
        'tx_errors', 'rx_queue_overflows', 'mcu_faults', 'mcu_enabled', 'bus_voltage_v',
        'mcu_time_us', 'last_setpoint_seq_applied', 'latency_p50_ms', 'heartbeat_rtt_p50_ms',
        'heartbeat_rtt_max_ms', 'heartbeat_rtt_samples', 'config', 'ack_errors',
        'last_ack_error', 'commands_received', 'commands_refused', 'both_coils_commands',
        'unstamped_commands', 'last_refusal', 'currents_clamped', 'commands_ignored_inactive',
        'setpoints_sent', 'timed_setpoints_sent', 'playout_ms', 'setpoints_not_sent',
        'autostart_attempts', 'port_error']


class Recorder:
    """A link that records what it is asked to send and numbers it (None when 'closed')."""

    def __init__(self) -> None:
        self.sent: list[object] = []
        self.closed = False

    def __call__(self, message, on_seq):
        if self.closed:
            return None
        seq = len(self.sent)
        if on_seq is not None:
            on_seq(seq)
        self.sent.append(message)
        return seq


def forwarder() -> tuple[CommandForwarder, BridgeStatus, StateTimes, Recorder]:
    status, times, link = BridgeStatus(0.0), StateTimes(), Recorder()
    return CommandForwarder(status, LoopLatency(), times, PlayoutStep(), link), status, times, link


def test_commands_are_checked_clamped_and_counted():
    fwd, status, _, _ = forwarder()
    assert fwd.check([4.0] + [0.0] * 9, 3.0) == [3.0] + [0.0] * 9
    assert status.counts['currents_clamped'] == 1
    with pytest.raises(MessageError, match='both'):
        fwd.check([1.0, 1.0] + [0.0] * 8, 3.0)
    assert status.counts['both_coils_commands'] == 1
    with pytest.raises(MessageError, match=r'effort\[2\]'):
        fwd.check([0.0, 0.0, -1.0] + [0.0] * 7, 3.0)


def test_commands_go_as_setpoints_or_timed_setpoints_while_active():
    fwd, status, times, link = forwarder()
    currents = [1.0] + [0.0] * 9
    fwd.forward(currents, 5, active=False, playout=False)
    assert link.sent == [] and status.counts['commands_ignored_inactive'] == 1
    fwd.forward(currents, 0, active=True, playout=True)  # unstamped: acts now
    fwd.forward(currents, 5, active=True, playout=True)  # state not remembered
    times.append(7, 0xFFFFFFF0)
    fwd.forward(currents, 7, active=True, playout=True)
    assert [type(m) for m in link.sent] == [Setpoint, Setpoint, SetpointAt]
    assert link.sent[0].currents_a == (1.0, *[0.0] * 11)
    assert link.sent[2].release_mcu_time_us == 0xFFFFFFF0  # playout 0 before any sample
    link.closed = True
    fwd.forward(currents, 7, active=True, playout=False)
    assert (status.counts['unstamped_commands'], status.counts['timed_setpoints_sent'],
            status.counts['setpoints_sent'], status.counts['setpoints_not_sent']) == (1, 1, 3, 1)


def test_link_events_set_the_link_state_and_say_how_to_log_them():
    status = BridgeStatus(0.0)
    assert status.link_event(LinkEvent('up'), active=True) == ('info', 'link up')
    assert status.link_state == 'up'
    assert status.link_event(LinkEvent('down', 'no STATE for 60 ms', 0.05, was_up=True),
                             active=True) == (
        'error', 'link down: no STATE for 60 ms; reopening in 0.05 s')
    assert status.link_event(LinkEvent('down', 'x', 0.1), active=True)[0] == 'warning'
    assert status.link_event(LinkEvent('reopened'), active=True) == (
        'info', 'port reopened, CONFIG + ENABLE re-sent')
    assert status.link_state == 'connecting'
    assert status.link_event(LinkEvent('retry', 'gone', 0.2), active=False) == (
        'warning', 'cannot reopen the port (gone); retrying in 0.2 s')
    assert (status.link_state, status.link_reason) == ('connecting', 'cannot reopen: gone')
    assert status.link_event(LinkEvent('other'), active=False) is None


def test_mcu_states_report_new_faults_once():
    status = BridgeStatus(0.0)

    def state(faults: int) -> State:
        return State(5, (2048,) * 5 + (99,), (0.0,) * 12, 48.0, faults, 3)

    assert status.mcu_state(state(0)) is None
    assert status.mcu == McuStatus(0, 48.0, 5, 3, 99)
    both = int(FaultFlags.WATCHDOG | FaultFlags.UNDER_VOLTAGE)
    assert status.mcu_state(state(both)) == ['UNDER_VOLTAGE', 'WATCHDOG']
    assert status.mcu_state(state(both)) is None
    assert status.mcu_state(state(int(FaultFlags.WATCHDOG))) == []


class FakeLink:
    """Records what the session writes, numbering it like SerialLink.send."""

    def __init__(self) -> None:
        self.sent: list[object] = []

    def send(self, message, on_seq=None):
        self.sent.append(message)
        return len(self.sent) - 1


def test_session_sends_the_frames_of_each_lifecycle_change():
    status = BridgeStatus(0.0)
    session = McuSession(status, LoopLatency(), lambda: mcu_config(lookup()))
    assert session.send(Enable(True)) is None  # no link yet
    session.stop()  # nothing to send without a link
    link = FakeLink()
    session.link = link
    session.config_changed()  # inactive: nothing
    session.reopened()
    assert link.sent == []
    session.activate()
    assert session.active and [type(m) for m in link.sent] == [Config, Enable]
    assert link.sent[1] == Enable(True) and status.config_status == 'pending'
    session.config_changed()
    session.reopened()
    assert [type(m) for m in link.sent[2:]] == [Config, Config, Enable]
    session.deactivate()
    assert not session.active
    assert link.sent[-2:] == [Setpoint((0.0,) * 12), Enable(False)]
    session.activate()
    del link.sent[:]
    session.stop()
    assert link.sent == [Setpoint((0.0,) * 12), Enable(False)]
    session.stop()  # inactive: ENABLE 0 only
    assert link.sent[-1] == Enable(False) and len(link.sent) == 3


def test_state_output_publishes_joint_states_and_currents():
    status, latency, times = BridgeStatus(0.0), LoopLatency(), StateTimes()
    states: list[bytes] = []
    currents: list[bytes] = []
    output = StateOutput(status, latency, times, lambda t, p: [0.5] * 5, states.append,
                         currents.append, [f'joint_{j}' for j in range(1, 6)],
                         [f'c{k}' for k in range(10)], [EncoderCalibration()] * 5)
    state = State(1000, (2048,) * 6, (1.0,) + (0.0,) * 11, 48.0, 0, 0)
    output.set_coil_torques((lambda theta, i: 2.0 * i, lambda theta, i: -i))
    assert output.publish(state, 3_000_000_001) is None
    message = decode_joint_state(states[-1])
    assert (message.sec, message.nanosec) == (3, 1)
    assert list(message.velocity) == [0.5] * 5 and list(message.effort) == [2.0, 0, 0, 0, 0]
    assert len(currents) == 1 and times.mcu_time(3_000_000_001) == 1000
    output.set_coil_torques(None)
    output.publish(state, 4)
    assert list(decode_joint_state(states[-1]).effort) == []
