"""Bringup CLI, single-process mode and process supervision (issue 3, bringup).

Separate from test_system.py so its shared lockstep graph is stopped before these start.
"""


from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from spine_control.experiment.motions import Motion
from spine_control.launch.config import GraphConfig, default_params_file
from spine_control.launch.process_group import ChildExited, ProcessGroup

sys.path.insert(0, str(Path(__file__).resolve().parent))
from ros_harness import (
    cpu_cores,
    domain_id_for,
    isolated_environment,
    pid_alive,
    start_graph,
    stop_graph,
)

DOMAIN_ID = domain_id_for(__file__)
NAMESPACE = '/spine'
RATE_HZ = 1000
AMPLITUDE_RAD = math.radians(3.0)
CYCLES = 3.0  # 1 s ramp up, 1 s at full amplitude (the analysis window), 1 s ramp down
REST_S = 0.5
SWING = Motion('swing', AMPLITUDE_RAD, 1.0, 0.0, CYCLES)
PHASE = Motion('pi/3', AMPLITUDE_RAD, 1.0, math.pi / 3.0, CYCLES)
TARGET_PERCENT = 5.0
WATCHDOG_BOUND_S = 0.1
SUPERVISOR_IDLE_CORES = 0.05

os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_STATIC_PEERS', None)


# ---------------------------------------------------------------------- bringup CLI


def _span_deg(values: np.ndarray) -> np.ndarray:
    return np.degrees(values.max(axis=0) - values.min(axis=0))


def _bringup(args: list[str], domain_id: int) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, '-m', 'spine_control.launch.bringup', '--domain-id', str(domain_id),
         *args],
        env=isolated_environment(domain_id),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def _read_until(process: subprocess.Popen[str], pattern: str, timeout_s: float = 120.0) -> str:
    """Read the bringup's output until ``pattern``. Reads the pipe's file descriptor itself:
    ``readline`` on the text wrapper would pull a whole chunk (the banner) into Python's buffer
    and return one line, and ``select`` on the descriptor would then wait for output that never
    comes while the rest of the banner sits in that buffer."""
    import selectors

    assert process.stdout is not None
    fd = process.stdout.fileno()
    selector = selectors.DefaultSelector()
    selector.register(fd, selectors.EVENT_READ)
    text = ''
    deadline = time.monotonic() + timeout_s
    while pattern not in text:
        assert time.monotonic() < deadline, f'no {pattern!r} in:\n{text}'
        if not selector.select(0.1):
            assert process.poll() is None, f'bringup exited:\n{text}'
            continue
        chunk = os.read(fd, 65536)
        if not chunk:
            raise AssertionError(f'bringup exited before {pattern!r}:\n{text}')
        text += chunk.decode(errors='replace')
    selector.close()
    return text


def _stop_bringup(process: subprocess.Popen[str]) -> None:
    """Ctrl-C the bringup (it stops its children), SIGKILL its group if it hangs."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.communicate(timeout=20.0)
        except subprocess.TimeoutExpired:
            os.killpg(process.pid, signal.SIGKILL)
            process.communicate()


def _start_with_banner(domain_id: int) -> tuple[subprocess.Popen[str], str, int]:
    """Start a lockstep bringup and read its banner (the bringup is stopped on failure)."""
    process = _bringup(['--mode', 'lockstep'], domain_id)
    try:
        return process, _read_until(process, 'Ctrl-C stops every node', timeout_s=60.0), domain_id
    except BaseException:
        _stop_bringup(process)
        raise


def _child_pids(banner: str) -> dict[str, int]:
    return {name: int(pid) for name, pid in re.findall(r'^\s+(\w+)\s+pid (\d+)', banner, re.M)}


def _finish(process: subprocess.Popen[str], timeout_s: float = 30.0) -> tuple[int, str]:
    try:
        out, _ = process.communicate(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        out, _ = process.communicate()
        raise
    return process.returncode, out


def test_bringup_prints_where_it_is_and_ctrl_c_stops_every_child() -> None:
    domain_id = (DOMAIN_ID % 80) + 1
    process, banner, domain_id = _start_with_banner(domain_id)
    try:
        pids = _child_pids(banner)
        assert set(pids) == {
            'trajectory_generator', 'joint_controller', 'current_allocator', 'sim_plant'
        }
        assert all(pid_alive(pid) for pid in pids.values())
        assert f'ROS_DOMAIN_ID   {domain_id}' in banner
        pub = 'ros2 topic pub --once /spine/motion_command std_msgs/msg/Float64MultiArray'
        assert pub in banner
        assert '"{data: [0.0524, 1.0, 0.0, 5.0]}"' in banner
        assert 'ros2 service call /spine/trajectory_generator/stop std_srvs/srv/Trigger' in banner
        bag_line = next(line for line in banner.splitlines() if 'ros2 bag record' in line)
        assert bag_line.endswith('/diagnostics /clock')  # lockstep: the bag needs sim time
        assert 'spine.yaml' in banner
        for name in pids:
            line = next(line for line in banner.splitlines() if f' {name} ' in line
                        and ' pid ' in line)
            assert line.endswith('--executor events'), line  # the default executor
        process.send_signal(signal.SIGINT)
        code, out = _finish(process)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert code == 0, out
    assert 'still running: nothing' in out
    assert not [name for name, pid in pids.items() if pid_alive(pid)]


def test_the_supervisor_of_a_running_graph_only_polls_its_children() -> None:
    """Once the graph is up the supervisor has no ROS node left: its readiness probe, kept,
    took every 1 kHz joint_states message (0.2-0.3 of a core, measured)."""
    domain_id = ((DOMAIN_ID + 3) % 80) + 1
    process = _bringup(['--mode', 'paced', '--rate-hz', str(RATE_HZ)], domain_id)
    try:
        _read_until(process, 'Ctrl-C stops every node', timeout_s=60.0)
        cores = cpu_cores(process.pid, 3.0)
        assert cores < SUPERVISOR_IDLE_CORES, f'supervisor used {cores:.3f} cores'
        process.send_signal(signal.SIGINT)
        code, out = _finish(process)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert code == 0, out
    assert 'still running: nothing' in out


def test_bringup_reports_a_dead_child_and_stops_the_rest() -> None:
    domain_id = ((DOMAIN_ID + 1) % 80) + 1
    process, banner, domain_id = _start_with_banner(domain_id)
    try:
        pids = _child_pids(banner)
        os.kill(pids['joint_controller'], signal.SIGKILL)
        code, out = _finish(process)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
            process.wait()
    assert code == 1, out
    assert 'joint_controller exited unexpectedly (signal SIGKILL)' in out
    assert not [name for name, pid in pids.items() if pid_alive(pid)]


def test_single_process_graph_closes_the_loop(tmp_path: Path) -> None:
    domain_id = ((DOMAIN_ID + 2) % 80) + 1
    config = GraphConfig(
        mode='lockstep', rate_hz=500, single_process=True, domain_id=domain_id, log_dir=tmp_path
    )
    graph, recorder = start_graph(config)
    try:
        assert list(graph.group.children) == ['spine_graph']
        result_motion = Motion('swing', AMPLITUDE_RAD, 1.0, 0.0, 2.0)
        t_cmd = recorder.publish_motion(result_motion.command)
        deadline = time.monotonic() + 60.0
        while recorder.sim_time_s < t_cmd + 2.2:
            graph.check()
            assert time.monotonic() < deadline
            time.sleep(0.01)
        data = recorder.arrays()
        span = _span_deg(data['state_position'][data['state_t'] > t_cmd])
        assert np.all(span > 3.0), span
        # 500 Hz lockstep: states 2 ms of sim time apart. The observer may miss some of a
        # graph that runs faster than it reads (the plant's writer keeps the last 10; the
        # EventsExecutor's single process ran at 2 sim s per wall s), so the stamps it saw are
        # whole periods apart and the closest ones exactly one.
        periods = np.diff(data['state_t'][data['state_t'] > t_cmd]) / 0.002
        np.testing.assert_allclose(periods, np.round(periods), rtol=0, atol=1e-3)
        assert periods.min() == pytest.approx(1.0, abs=1e-3)
    finally:
        stop_graph(graph, recorder)


# ---------------------------------------------------------------------- process group


def test_process_group_escalates_and_leaves_nothing_running(tmp_path: Path) -> None:
    stubborn = (
        'import signal, time; signal.signal(signal.SIGINT, signal.SIG_IGN); '
        'print("ready", flush=True); time.sleep(60)'
    )
    # SIGINT back to Python's default: a test run started in the background of a
    # non-interactive shell hands its children SIGINT ignored.
    polite = ('import signal, time; signal.signal(signal.SIGINT, signal.default_int_handler); '
              'print("ready", flush=True); time.sleep(60)')

    def both_ready() -> bool:
        return all('ready' in (tmp_path / f'{name}.log').read_text()
                   for name in ('polite', 'stubborn'))

    # 2 s after SIGINT: a loaded machine may take a while to unwind the KeyboardInterrupt.
    with ProcessGroup(log_dir=tmp_path, interrupt_timeout_s=2.0, terminate_timeout_s=1.0) as group:
        group.start('polite', [sys.executable, '-c', polite])
        group.start('stubborn', [sys.executable, '-c', stubborn])
        group.wait_ready(both_ready, 10.0)
        pids = group.pids()
        codes = group.stop_all()
    assert codes['polite'] == -signal.SIGINT or codes['polite'] == 1  # KeyboardInterrupt
    assert codes['stubborn'] == -signal.SIGTERM
    assert not [name for name, pid in pids.items() if pid_alive(pid)]


def test_process_group_reports_an_unexpected_exit(tmp_path: Path) -> None:
    with ProcessGroup(log_dir=tmp_path) as group:
        crasher = 'print("bad parameter"); raise SystemExit(2)'
        group.start('crasher', [sys.executable, '-c', crasher])
        group.start('sleeper', [sys.executable, '-c', 'import time; time.sleep(60)'])
        with pytest.raises(ChildExited) as error:
            group.wait_ready(None, 10.0, settle_s=5.0)
        assert error.value.name == 'crasher' and error.value.returncode == 2
        assert 'bad parameter' in str(error.value)
        assert group.running() == ['sleeper']
    assert group.running() == []


def test_slowed_emulator_puts_the_graph_on_mcu_time_and_stretches_its_timeouts() -> None:
    from spine_control.launch.graph import SpineGraph

    config = GraphConfig(emulator=True, time_scale=0.1, rate_hz=1000)
    assert config.sim_time
    bridge = config.parameters_of('hw_bridge')
    assert bridge['clock_source'] == 'mcu' and bridge['state_rate_hz'] == 1000
    assert bridge['link_timeout_s'] == pytest.approx(0.5)  # 50 ms of MCU time
    for name in ('joint_controller', 'current_allocator'):
        values = config.parameters_of(name)
        assert values['use_sim_time'] is True
        assert values['input_timeout_s'] == pytest.approx(0.5)
    assert config.parameters_of('trajectory_generator')['follow_joint_states'] is True
    graph = SpineGraph(config)
    try:
        argv = graph.emulator_argv()
        assert argv[argv.index('--time-scale') + 1] == '0.1'
    finally:
        graph.stop()
    # A user's own value still wins over the stretched default.
    custom = GraphConfig(emulator=True, time_scale=0.5,
                         node_parameters={'hw_bridge': {'link_timeout_s': 0.3}})
    assert custom.parameters_of('hw_bridge')['link_timeout_s'] == 0.3
    # Real time: no /clock from the MCU, no stretched timeouts.
    real_time = GraphConfig(emulator=True)
    assert 'clock_source' not in real_time.parameters_of('hw_bridge')
    assert 'input_timeout_s' not in real_time.parameters_of('joint_controller')
    # Real hardware on its own clock.
    assert GraphConfig(port='/dev/ttyACM0', use_sim_time=True).parameters_of(
        'hw_bridge')['clock_source'] == 'mcu'


def test_time_scale_stretches_the_params_file_timeouts_not_the_defaults(tmp_path: Path) -> None:
    own = tmp_path / 'own.yaml'
    own.write_text('/spine/joint_controller:\n  ros__parameters:\n    input_timeout_s: 0.02\n'
                   '/**/hw_bridge:\n  ros__parameters:\n    link_timeout_s: 0.1\n'
                   'current_allocator:\n  ros__parameters:\n    input_timeout_s: 0.03\n')
    config = GraphConfig(params_files=[default_params_file(), own], emulator=True,
                         time_scale=0.1)
    assert config.parameters_of('joint_controller')['input_timeout_s'] == pytest.approx(0.2)
    assert config.parameters_of('hw_bridge')['link_timeout_s'] == pytest.approx(1.0)
    # 'current_allocator:' names a node in the root namespace: the shipped value applies.
    assert config.parameters_of('current_allocator')['input_timeout_s'] == pytest.approx(0.5)
    too_long = tmp_path / 'long.yaml'
    too_long.write_text('/**/current_allocator:\n  ros__parameters:\n    input_timeout_s: 0.2\n')
    with pytest.raises(ValueError, match=r'current_allocator input_timeout_s 0\.2 s .* 2 s of '
                                         r'wall time at x0\.1, above its maximum 1 s'):
        GraphConfig(params_files=[too_long], emulator=True, time_scale=0.1)
    # A node_parameters value is the user's wall-clock value: neither stretched nor checked.
    GraphConfig(params_files=[too_long], emulator=True, time_scale=0.1,
                node_parameters={'current_allocator': {'input_timeout_s': 0.9}})
    broken = tmp_path / 'broken.yaml'
    broken.write_text('/**/hw_bridge: [unclosed\n')
    with pytest.raises(ValueError, match=r'broken\.yaml: not valid YAML at line 2'):
        GraphConfig(params_files=[broken], emulator=True, time_scale=0.5)


@pytest.mark.parametrize(('key', 'fqn', 'matches'), [
    ('/**/joint_controller', '/spine/joint_controller', True),
    ('/**/joint_controller', '/joint_controller', True),
    ('/**/joint_controller', '/a/b/joint_controller', True),
    ('joint_controller', '/joint_controller', True),
    ('joint_controller', '/spine/joint_controller', False),
    ('/spine/joint_controller', '/spine/joint_controller', True),
    ('/*/joint_controller', '/spine/joint_controller', True),
    ('/*/joint_controller', '/a/b/joint_controller', False),
    ('/spine/*', '/spine/hw_bridge', True),
    ('/**', '/spine/hw_bridge', True),
    ('/**/hw_bridge', '/spine/joint_controller', False),
    ('/sp.ne/hw_bridge', '/spine/hw_bridge', False),
])
def test_params_file_node_keys_match_as_ros2_matches_them(key: str, fqn: str,
                                                          matches: bool) -> None:
    from spine_control.core.params_file import node_pattern_matches

    assert node_pattern_matches(key, fqn) is matches


@pytest.mark.parametrize(('kwargs', 'message'), [
    ({'emulator': True, 'mode': 'lockstep'}, 'lockstep needs sim_plant'),
    ({'port': '/dev/ttyACM0', 'mode': 'lockstep'}, 'lockstep needs sim_plant'),
    ({'time_scale': 0.5}, 'only with --emulator'),
    ({'emulator': True, 'time_scale': 0.01}, 'outside'),
    ({'emulator': True, 'time_scale': 2.0}, 'outside'),
])
def test_bad_hardware_timing_options_are_refused(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        GraphConfig(**kwargs)
