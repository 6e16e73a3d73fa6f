"""hw_bridge node lifecycle against the fake MCU (test/fake_mcu.py): configure, autostart,
the transitions and the ~/enable service and the frames each sends; the bridge process
(SIGTERM, the events executor)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from fake_mcu import (
    LENIENT_TIMEOUT_S,
    NODE,
    STATE_RATE_HZ,
    FakeMcu,
    activate,
    answer_states,
    bridge,
    lifecycle_state,
    new_mcu,
    transition,
    wait_diag,
)
from lifecycle_msgs.msg import State as LifecycleStateMsg
from lifecycle_msgs.msg import Transition
from ros_harness import RosHarness, diagnostic_values, domain_id_for, isolated_environment
from std_msgs.msg import Float64
from std_srvs.srv import SetBool

from spine_control.nodes.common import LATENCY_QOS
from spine_hw_bridge.protocol import Config, Enable, Heartbeat, Setpoint

DOMAIN_ID = domain_id_for(__file__)
REPO = Path(__file__).resolve().parents[1]


# ------------------------------------------------------------------------------ lifecycle


def test_configure_fails_cleanly_on_a_missing_port(ros: RosHarness, tmp_path: Path) -> None:
    missing = str(tmp_path / 'no_such_tty')
    diagnostics = ros.record(DiagnosticArray, '/diagnostics')
    bridge(ros, missing)
    assert not transition(ros, Transition.TRANSITION_CONFIGURE)
    assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_UNCONFIGURED
    status = wait_diag(ros, diagnostics, lambda s, v: missing in s.message)
    assert status.level == DiagnosticStatus.ERROR
    assert missing in diagnostic_values(status)['port_error']
    response = ros.call(SetBool, f'{NODE}/enable', SetBool.Request(data=True))
    assert not response.success and missing in response.message


def test_autostart_retries_until_the_port_appears(
    ros: RosHarness, mcus: list[FakeMcu], tmp_path: Path
) -> None:
    link = tmp_path / 'ttySPINE'
    node = bridge(ros, str(link), autostart=True, reconnect_min_s=0.02, reconnect_max_s=0.1)
    ros.spin_until(lambda: node.counts['autostart_attempts'] >= 3, 5.0, 'three attempts')
    assert node.lifecycle_state == 'unconfigured'
    mcu = new_mcu(mcus, link)
    ros.spin_until(lambda: node.lifecycle_state == 'active', 5.0, 'autostart activation')
    ros.spin_until(lambda: mcu.messages(Enable), 5.0, 'ENABLE at the MCU')
    assert [type(m) for m in mcu.messages() if not isinstance(m, Heartbeat)][:2] == [
        Config, Enable]
    assert mcu.messages(Enable)[0].enabled is True


def test_lifecycle_transitions_send_config_enable_and_disable(
    ros: RosHarness, mcus: list[FakeMcu]
) -> None:
    mcu = new_mcu(mcus)
    bridge(ros, mcu.path, current_limit_a=2.5, pi_kp_v_per_a=40.0, pi_ki_v_per_a_s=5000.0,
           watchdog_s=0.04, heartbeat_rate_hz=0.0)

    def sent() -> list[Any]:
        return mcu.messages()

    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_INACTIVE
    ros.spin_for(0.1)
    assert sent() == []  # configure only opens the port

    assert transition(ros, Transition.TRANSITION_ACTIVATE)
    ros.spin_until(lambda: len(sent()) >= 2, 5.0, 'CONFIG + ENABLE')
    assert sent() == [Config(2.5, 40.0, 5000.0, 0.04, STATE_RATE_HZ), Enable(True)]

    mcu.clear()
    assert transition(ros, Transition.TRANSITION_DEACTIVATE)
    ros.spin_until(lambda: len(sent()) >= 2, 5.0, 'zero SETPOINT + ENABLE 0')
    assert sent() == [Setpoint((0.0,) * 12), Enable(False)]

    mcu.clear()
    response = ros.call(SetBool, f'{NODE}/enable', SetBool.Request(data=True))
    assert response.success and response.message == 'active'
    ros.spin_until(lambda: len(sent()) >= 2, 5.0, 'enable service: CONFIG + ENABLE')
    assert [type(m) for m in sent()] == [Config, Enable] and sent()[1].enabled
    mcu.clear()
    response = ros.call(SetBool, f'{NODE}/enable', SetBool.Request(data=False))
    assert response.success and lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_INACTIVE
    ros.spin_until(lambda: len(sent()) >= 2, 5.0, 'enable service: zero + disable')
    assert sent() == [Setpoint((0.0,) * 12), Enable(False)]

    assert transition(ros, Transition.TRANSITION_CLEANUP)
    assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_UNCONFIGURED
    mcu.clear()
    ros.spin_for(0.1)
    assert sent() == []

    # Shutdown from active: zero currents and disable before closing.
    activate(ros)
    ros.spin_until(lambda: len(mcu.messages(Enable)) >= 1, 5.0, 'ENABLE')
    mcu.clear()
    assert transition(ros, Transition.TRANSITION_ACTIVE_SHUTDOWN)
    assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_FINALIZED
    ros.spin_until(lambda: len(sent()) >= 2, 5.0, 'shutdown: zero + disable')
    assert sent() == [Setpoint((0.0,) * 12), Enable(False)]


# ------------------------------------------------------------------------------ process


def test_sigterm_zeroes_and_disables_before_exit(mcus: list[FakeMcu]) -> None:
    mcu = new_mcu(mcus)
    env = isolated_environment(DOMAIN_ID + 1 if DOMAIN_ID < 101 else 1)
    process = subprocess.Popen(
        [sys.executable, '-m', 'spine_hw_bridge.hw_bridge_node', '--ros-args', '-r',
         '__ns:=/spine', '-p', f'port:={mcu.path}', '-p', f'state_rate_hz:={STATE_RATE_HZ}'],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 20.0
        while not mcu.messages(Enable) and time.monotonic() < deadline:
            time.sleep(0.02)
        assert mcu.messages(Enable) == [Enable(True)], 'autostart did not enable the MCU'
        mcu.clear()
        process.send_signal(signal.SIGTERM)
        code = process.wait(timeout=10.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    output = process.stdout.read().decode() if process.stdout else ''
    assert code == 0, output
    sent = [m for m in mcu.messages() if not isinstance(m, Heartbeat)]
    assert sent == [Setpoint((0.0,) * 12), Enable(False)], output


def other_domain(offset: int) -> int:
    """A ROS_DOMAIN_ID next to this module's, for a test with a process of its own."""
    return 1 + (DOMAIN_ID - 1 + offset) % 101


def test_the_bridge_process_spins_the_events_executor(mcus: list[FakeMcu], tmp_path: Path) -> None:
    """Without a guard condition the bridge runs on rclpy's EventsExecutor (no fallback to
    the SingleThreadedExecutor logged) and closes the loop there: it answers its lifecycle
    and ~/enable services and measures the latency of stamped commands (host stamps)."""
    mcu = new_mcu(mcus)
    domain = other_domain(2)
    log = tmp_path / 'hw_bridge.log'
    with log.open('w') as out:
        process = subprocess.Popen(
            [sys.executable, '-m', 'spine_hw_bridge.hw_bridge_node', '--executor', 'events',
             '--ros-args', '-r', '__ns:=/spine', '-p', f'port:={mcu.path}',
             '-p', f'state_rate_hz:={STATE_RATE_HZ}', '-p', f'link_timeout_s:={LENIENT_TIMEOUT_S}'],
            cwd=REPO, env=isolated_environment(domain), stdout=out, stderr=subprocess.STDOUT)
    try:
        with RosHarness(domain) as ros:
            latencies = ros.record(Float64, '/spine/loop_latency', LATENCY_QOS)
            answer_states(ros, [0.5, 0.0] * 5, timeout=30.0)
            ros.spin_until(lambda: len(latencies) >= 3, 20.0, 'loop_latency')
            assert all(0.0 <= msg.data < 1.0 for msg in latencies.messages), latencies.messages
            assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_ACTIVE
            assert ros.call(SetBool, f'{NODE}/enable', SetBool.Request(data=False)).success
            assert lifecycle_state(ros) == LifecycleStateMsg.PRIMARY_STATE_INACTIVE
            assert ros.call(SetBool, f'{NODE}/enable', SetBool.Request(data=True)).success
        process.send_signal(signal.SIGTERM)
        code = process.wait(timeout=10.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    output = log.read_text()
    assert code == 0, output
    assert 'link up' in output and 'SingleThreadedExecutor' not in output, output
