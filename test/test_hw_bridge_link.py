"""hw_bridge node link faults against the fake MCU (test/fake_mcu.py): garbage and corrupted
frames are counted; a vanished port or a silent MCU is reported within 100 ms and the bridge
reconnects."""

from __future__ import annotations

import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from fake_mcu import NODE, FakeMcu, activate, bridge, last_status, new_mcu, transition, wait_diag
from lifecycle_msgs.msg import Transition
from ros_harness import RosHarness, diagnostic_values
from sensor_msgs.msg import JointState

from spine_hw_bridge.protocol import Config, Enable, Heartbeat

# ------------------------------------------------------------------------------ frame errors


def test_garbage_and_a_corrupted_frame_are_counted(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, heartbeat_rate_hz=0.0)
    states = ros.record(JointState, '/spine/joint_states')
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    wait_diag(ros, diagnostics, lambda s, v: v['link'] == 'up' and int(v['states_received']) > 0)
    before = diagnostic_values(last_status(diagnostics))
    assert before['crc_errors'] == '0' and before['framing_errors'] == '0'

    # One framing error (a run of garbage ended by 0x00) ...
    mcu.inject(b'\x17\x42\x99\x05\x00')
    # ... and one CRC error: a STATE with one body byte changed (still valid COBS), whose
    # sequence number is then missing: one dropped frame.
    mcu.inject(mcu.corrupted_state_frame())
    received = len(states)
    status = wait_diag(ros, diagnostics, lambda s, v: v['crc_errors'] == '1'
                       and v['framing_errors'] == '1' and v['dropped_frames'] == '1', 5.0,
                       'one CRC, one framing error, one dropped frame')
    assert status.level == DiagnosticStatus.OK
    ros.spin_until(lambda: len(states) > received + 50, 5.0, 'state after the garbage')


# ------------------------------------------------------------------------------ unplug


def test_port_vanishing_is_reported_and_the_bridge_reconnects(
    ros: RosHarness, mcus: list[FakeMcu], tmp_path: Path
) -> None:
    link = tmp_path / 'ttySPINE'
    first = new_mcu(mcus, link)
    node = bridge(ros, str(link), reconnect_min_s=0.02, reconnect_max_s=0.2,
                  link_timeout_s=0.05)
    states = ros.record(JointState, '/spine/joint_states')
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    activate(ros)
    ros.spin_until(lambda: len(states) > 20, 5.0, 'state from the first MCU')

    unplugged = time.monotonic()
    first.close()
    status = wait_diag(ros, diagnostics, lambda s, v: s.message.startswith('link down'), 2.0,
                       "'link down' on /diagnostics")
    reported = next(item.time for item in diagnostics.items if item.time >= unplugged and any(
        s.name == NODE and s.message.startswith('link down') for s in item.msg.status))
    assert status.level == DiagnosticStatus.ERROR
    assert reported - unplugged < 0.1, f'loss reported after {reported - unplugged:.3f} s'
    wait_diag(ros, diagnostics, lambda s, v: int(v['reopen_failures']) >= 2, 5.0,
              'reopen attempts on the vanished port')
    assert node.lifecycle_state == 'active'  # the node stays active and keeps retrying

    second = new_mcu(mcus, link)  # replugged: a new pty behind the same path
    received = len(states)
    ros.spin_until(lambda: len(states) > received + 20, 5.0, 'state from the second MCU')
    ros.spin_until(lambda: second.messages(Enable), 5.0, 'ENABLE re-sent')
    assert [type(m) for m in second.messages() if not isinstance(m, Heartbeat)][:2] == [
        Config, Enable]
    wait_diag(ros, diagnostics, lambda s, v: s.level == DiagnosticStatus.OK
              and v['link'] == 'up' and int(v['reconnects']) >= 1, 5.0, 'link up again')


def test_link_timeout_without_state_is_reported(ros: RosHarness, mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, link_timeout_s=0.05)
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    wait_diag(ros, diagnostics, lambda s, v: v['link'] == 'up')
    silenced = time.monotonic()
    mcu.streaming = False
    wait_diag(ros, diagnostics, lambda s, v: 'no STATE' in s.message, 2.0, 'link timeout')
    reported = next(item.time for item in diagnostics.items if item.time >= silenced and any(
        s.name == NODE and 'no STATE' in s.message for s in item.msg.status))
    assert reported - silenced < 0.1, f'loss reported after {reported - silenced:.3f} s'
    mcu.streaming = True
    wait_diag(ros, diagnostics, lambda s, v: v['link'] == 'up'
              and s.level == DiagnosticStatus.OK, 5.0,
              'link up after the silence')
