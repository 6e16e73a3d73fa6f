#!/usr/bin/env python3
"""Benchmark the simulated graph's real-time loop against this machine's rclpy floor.

Not a test: it prints what it measured (and writes it as JSON with ``--json``): the floor, a
two-process ping-pong per executor (round trips per second, round-trip time ms, CPU µs per
round), then ``spine_bringup`` itself for each layout × executor × rate, paced (at rest and
during the 3 deg / 1 Hz swing) and lockstep (achieved rate Hz, missed cycles, the plant's
state → command latency ms, CPU cores per process, the ratios to the floor, the exit code).
The ratios to the floor, measured in the same run, are what to compare. docs/benchmarks.md,
"What tools/benchmark_graph.py measures", defines every figure; the result tables are
:mod:`graph_report`.

Usage::

    python tools/benchmark_graph.py --json output/benchmark_graph.json      # everything
    python tools/benchmark_graph.py --layouts separate --executors events --rates 1000 \\
        --conditions rest --seconds 5 --lockstep-rate 0 --pingpong-seconds 3   # a quick pass
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import re
import signal
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from graph_report import (  # noqa: E402  (tools/, the script's directory)
    SINGLE_PROCESS,
    FloorResult,
    GraphResult,
    format_floor,
    format_lockstep,
    format_paced,
    machine_text,
    with_floor_ratios,
)

from spine_control.launch.process_group import cpu_seconds  # noqa: E402
from spine_control.nodes.executors import EXECUTORS  # noqa: E402

SWING = [math.radians(3.0), 1.0, 0.0, 0.0]
"""motion_command of the load: the 3 deg / 1 Hz in-phase swing until stopped."""
SWING_RAMP_S = 1.5
"""Sim time from the swing command to full amplitude (one-period ramp), with margin, s."""
NAMESPACE = '/spine'
PLANT = f'{NAMESPACE}/sim_plant'
GRAPH_NODES = ('trajectory_generator', 'joint_controller', 'current_allocator', 'sim_plant')
READY_TIMEOUT_S = 90.0
STOP_TIMEOUT_S = 30.0
PINGPONG_WARMUP_ROUNDS = 200


# ---------------------------------------------------------------------- floor


def _pingpong_child(role: str, executor_kind: str, seconds: float) -> int:
    """One side of the ping-pong (run as ``--pingpong-role``): ``pong`` answers every
    ``ping`` until SIGINT; ``ping`` pings again on every answer, prints ``start`` after
    :data:`PINGPONG_WARMUP_ROUNDS` rounds, and after ``seconds`` more ``done`` + JSON."""
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from spine_control.nodes.common import COIL_LABELS, CONTROL_QOS, make_array, make_joint_state
    from spine_control.nodes.executors import (
        ShutdownRequest,
        create_executor,
        shutdown_executor,
        spin_until_shutdown,
    )
    from spine_control.nodes.health import steady_clock

    class Ping:
        """Times each round trip; stops the spin (``request``) when the window is over."""

        def __init__(self, node: Node, request: ShutdownRequest) -> None:
            self.request = request
            self.state = make_joint_state(node.get_clock().now().to_msg(), [0.01] * 5,
                                          [0.1] * 5, [0.2] * 5)
            self.publisher = node.create_publisher(JointState, 'ping', CONTROL_QOS)
            node.create_subscription(Float64MultiArray, 'pong', self.on_pong, CONTROL_QOS)
            node.create_timer(0.5, self.resend_if_lost, clock=steady_clock())
            self.sent = 0.0
            self.rounds = 0
            self.end = math.inf
            self.rtts: list[float] = []
            self.resends = 0

        def send(self) -> None:
            self.sent = time.monotonic()
            self.publisher.publish(self.state)

        def on_pong(self, _msg: Any) -> None:
            now = time.monotonic()
            self.rounds += 1
            if self.rounds > PINGPONG_WARMUP_ROUNDS:
                self.rtts.append(now - self.sent)
                if now >= self.end:
                    self.request.future.set_result(0)
                    return
            elif self.rounds == PINGPONG_WARMUP_ROUNDS:
                self.end = now + seconds
                print('start', flush=True)
            self.send()

        def resend_if_lost(self) -> None:
            if time.monotonic() - self.sent > 0.5:
                self.resends += 1
                self.send()

    with ShutdownRequest() as request:
        rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        node = Node(f'benchmark_{role}', start_parameter_services=False)
        ping = None
        if role == 'pong':
            command = make_array([1.0] * len(COIL_LABELS), COIL_LABELS)
            reply = node.create_publisher(Float64MultiArray, 'pong', CONTROL_QOS)
            node.create_subscription(JointState, 'ping', lambda _msg: reply.publish(command),
                                     CONTROL_QOS)
        else:
            ping = Ping(node, request)
        executor, _ = create_executor(executor_kind, [node])
        if ping is not None:
            while not (ping.publisher.get_subscription_count()
                       and node.count_publishers('pong')):
                executor.spin_once(timeout_sec=0.05)
            ping.send()
        spin_until_shutdown(executor, request)
        shutdown_executor(executor)
        node.destroy_node()
        rclpy.try_shutdown()
    if ping is not None and ping.rtts:
        values = np.asarray(ping.rtts) * 1e3
        print('done ' + json.dumps({
            'rounds': len(ping.rtts), 'seconds': seconds, 'resends': ping.resends,
            'rtt_p50_ms': float(np.percentile(values, 50)),
            'rtt_p99_ms': float(np.percentile(values, 99)), 'rtt_max_ms': float(values.max())}),
            flush=True)
    return 0


def measure_floor(executor: str, seconds: float, env: dict[str, str]) -> FloorResult:
    """Run the ping-pong of ``executor`` for ``seconds`` and measure both processes."""
    me = [sys.executable, str(Path(__file__).resolve()), '--executors', executor,
          '--pingpong-seconds', repr(seconds), '--pingpong-role']
    pong = subprocess.Popen([*me, 'pong'], env=env, stdout=subprocess.DEVNULL)
    ping = subprocess.Popen([*me, 'ping'], env=env, stdout=subprocess.PIPE, text=True)
    try:
        assert ping.stdout is not None
        if ping.stdout.readline().strip() != 'start':
            raise RuntimeError(f'ping-pong ({executor}) did not start')
        cpu0 = (cpu_seconds(ping.pid), cpu_seconds(pong.pid))
        line = ping.stdout.readline().strip()
        cpu1 = (cpu_seconds(ping.pid), cpu_seconds(pong.pid))
        if not line.startswith('done '):
            raise RuntimeError(f'ping-pong ({executor}) ended without a result: {line!r}')
        result = json.loads(line[len('done '):])
        ping.wait(timeout=STOP_TIMEOUT_S)
    finally:
        for process in (ping, pong):
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process in (ping, pong):
            try:
                process.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
    rounds = int(result['rounds'])
    return FloorResult(
        executor=executor, rounds=rounds, seconds=seconds,
        round_trips_per_s=rounds / seconds,
        rtt_p50_ms=result['rtt_p50_ms'], rtt_p99_ms=result['rtt_p99_ms'],
        rtt_max_ms=result['rtt_max_ms'],
        ping_cpu_us_per_round=(cpu1[0] - cpu0[0]) / rounds * 1e6,
        pong_cpu_us_per_round=(cpu1[1] - cpu0[1]) / rounds * 1e6,
        resends=int(result['resends']))


# ---------------------------------------------------------------------- graph


class Bringup:
    """``spine_bringup`` as a subprocess, its output in ``log_dir/spine_bringup.log``."""

    def __init__(self, layout: str, executor: str, mode: str, rate_hz: int, domain_id: int,
                 log_dir: Path, env: dict[str, str], viewer: bool = False) -> None:
        log_dir.mkdir(parents=True, exist_ok=True)
        self.log = log_dir / 'spine_bringup.log'
        argv = [sys.executable, '-m', 'spine_control.launch.bringup', '--domain-id', str(domain_id),
                '--executor', executor, '--mode', mode, '--rate-hz', str(rate_hz)]
        argv += ['--single-process'] if layout == 'single' else ['--log-dir', str(log_dir)]
        if viewer:  # spine_viewer (and robot_description) beside the graph, any free port
            argv += ['--viewer', '--viewer-port', '0']
        with self.log.open('w') as handle:
            self.process = subprocess.Popen(argv, env=env, stdout=handle,
                                            stderr=subprocess.STDOUT, start_new_session=True)
        self.layout = layout
        self.pids: dict[str, int] = {}
        self.executor_used = executor

    def output(self) -> str:
        return self.log.read_text(errors='replace')

    def wait_started(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Wait for the banner (separate processes) or the single process's start line and
        take the process ids from it."""
        pattern = 'Ctrl-C stops every node' if self.layout == 'separate' else 'executor: '
        deadline = time.monotonic() + timeout_s
        while pattern not in self.output():
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f'spine_bringup did not start:\n{self.output()[-3000:]}')
            time.sleep(0.1)
        text = self.output()
        if self.layout == 'separate':
            self.pids = {name: int(pid) for name, pid in
                         re.findall(r'^\s+(\w+)\s+pid (\d+)', text, re.M)}
            self.pids['spine_bringup'] = self.process.pid
        else:
            found = re.search(r'single process \(pid \d+\), (\w+) executor', text)
            self.executor_used = found.group(1) if found else '?'
            self.pids = {SINGLE_PROCESS: self.process.pid}

    def stop(self) -> int | None:
        """SIGINT (as Ctrl-C), then SIGKILL of everything it started if it hangs."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                return self.process.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                for pid in self.pids.values():
                    with contextlib.suppress(ProcessLookupError, PermissionError):
                        os.killpg(pid, signal.SIGKILL)
                self.process.wait()
                return None
        return self.process.returncode


def _plant_statuses(recorder: Any) -> list[tuple[float, dict[str, str]]]:
    """(arrival, values) of every sim_plant status received so far."""
    return [(arrival, values) for _, arrival, name, _, _, values in list(recorder.diagnostics)
            if name == PLANT]


def _value(values: dict[str, str], key: str) -> float:
    try:
        return float(values.get(key, 'nan'))
    except ValueError:
        return math.nan


def _wait_for(predicate: Any, timeout_s: float, what: str, bringup: Bringup) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if bringup.process.poll() is not None:
            raise RuntimeError(f'spine_bringup exited while waiting for {what}:\n'
                               f'{bringup.output()[-3000:]}')
        if time.monotonic() > deadline:
            raise RuntimeError(f'timed out waiting for {what}')
        time.sleep(0.05)


def run_graph(layout: str, executor: str, mode: str, rate_hz: int, condition: str,
              seconds: float, warmup_s: float, domain_id: int, log_root: Path,
              env: dict[str, str], viewer: bool = False) -> GraphResult:
    """Bring one graph up with ``spine_bringup``, warm up, measure a window, stop it."""
    from spine_control.experiment.observer import GraphRecorder

    name = f'{layout}_{executor}_{mode}_{rate_hz}_{condition}' + ('_viewer' if viewer else '')
    bringup = Bringup(layout, executor, mode, rate_hz, domain_id, log_root / name, env, viewer)
    recorder = None
    notes: list[str] = []
    try:
        bringup.wait_started()
        recorder = GraphRecorder(NAMESPACE, domain_id, node_name='benchmark_observer',
                                 topics=('/diagnostics',))
        recorder.start()
        expected = {f'{NAMESPACE}/{node}' for node in GRAPH_NODES}

        def all_reporting() -> bool:
            names = {entry[2] for entry in list(recorder.diagnostics)}
            return expected <= names and any(
                _value(values, 'steps') > 0 for _, values in _plant_statuses(recorder))

        _wait_for(all_reporting, READY_TIMEOUT_S, 'diagnostics of every node', bringup)
        if not recorder.wait_for_subscribers():
            raise RuntimeError('motion_command has no subscriber')
        start_sim = _value(_plant_statuses(recorder)[-1][1], 'sim_time_s')
        warm_sim_s = warmup_s
        if condition == 'swing':
            recorder.publish_motion(SWING)
            warm_sim_s = max(warmup_s, SWING_RAMP_S)
        # Warm up by the plant's sim time (lockstep may run slower than wall time).
        _wait_for(lambda: _value(_plant_statuses(recorder)[-1][1], 'sim_time_s')
                  >= start_sim + warm_sim_s, 20 * warm_sim_s + 30.0, 'the warm-up', bringup)
        pids = dict(bringup.pids)
        cpu0 = {proc: cpu_seconds(pid) for proc, pid in pids.items()}
        own0 = cpu_seconds(os.getpid())
        t0 = time.monotonic()
        time.sleep(seconds)
        cpu1 = {proc: cpu_seconds(pid) for proc, pid in pids.items()}
        own1 = cpu_seconds(os.getpid())
        t1 = time.monotonic()
        load = os.getloadavg()[0]
        _wait_for(lambda: _plant_statuses(recorder)[-1][0] > t1, 5.0, 'diagnostics', bringup)
        if bringup.process.poll() is not None:
            notes.append('spine_bringup exited during the window')
    finally:
        if recorder is not None:
            recorder.close()
        code = bringup.stop()
    statuses = _plant_statuses(recorder)
    inside = [(arrival, values) for arrival, values in statuses if t0 <= arrival <= t1]
    if len(inside) < 2:
        inside = [item for item in statuses if item[0] >= t0][:2]
        notes.append('window shorter than two diagnostics periods')
    (a_time, a), (b_time, b) = inside[0], inside[-1]
    span = b_time - a_time

    def delta(key: str) -> float:
        return _value(b, key) - _value(a, key)

    wall = t1 - t0
    return GraphResult(
        layout=layout + ('+viewer' if viewer else ''), executor=executor, mode=mode,
        rate_hz=rate_hz, condition=condition,
        window_s=span,
        achieved_rate_hz=delta('steps') / span if span > 0 else math.nan,
        sim_s_per_wall_s=delta('sim_time_s') / span if span > 0 else math.nan,
        dropped_steps=int(delta('dropped_steps')),
        unanswered_states=int(delta('unanswered_states')),
        latency_samples=int(_value(b, 'latency_samples')),
        latency_p50_ms=_value(b, 'latency_p50_ms'),
        latency_p99_ms=_value(b, 'latency_p99_ms'),
        latency_max_ms=_value(b, 'latency_max_ms'),
        response_p50_ms=_value(b, 'response_p50_ms'),
        response_p99_ms=_value(b, 'response_p99_ms'),
        response_max_ms=_value(b, 'response_max_ms'),
        cores={proc: (cpu1[proc] - cpu0[proc]) / wall for proc in pids},
        observer_cores=(own1 - own0) / wall,
        exit_code=code, load_average=load, executor_used=bringup.executor_used, notes=notes)


# ---------------------------------------------------------------------- command line


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        description='Benchmark the paced and lockstep graph (achieved rate, missed cycles, '
        'state-to-command latency, CPU per process) against a two-process ping-pong floor.')
    parser.add_argument('--layouts', nargs='+', choices=('separate', 'single'),
                        default=['separate', 'single'], help='process layouts')
    parser.add_argument('--executors', nargs='+', choices=EXECUTORS,
                        default=['events', 'single'], help='executors (default events single)')
    parser.add_argument('--rates', type=int, nargs='+', default=[250, 500, 1000],
                        help='paced plant rates, Hz (default 250 500 1000)')
    parser.add_argument('--conditions', nargs='+', choices=('rest', 'swing'),
                        default=['rest', 'swing'], help='load: at rest and/or the 3 deg swing')
    parser.add_argument('--seconds', type=float, default=10.0,
                        help='measurement window per run, s (default 10)')
    parser.add_argument('--warmup', type=float, default=2.0,
                        help='sim time between the loop closing and the window, s (default 2; '
                        'at least the swing ramp)')
    parser.add_argument('--lockstep-rate', type=int, default=1000,
                        help='lockstep plant rate, Hz (default 1000; 0 = no lockstep runs)')
    parser.add_argument('--pingpong-seconds', type=float, default=5.0,
                        help='ping-pong window per executor, s (default 5; 0 = no floor)')
    parser.add_argument('--domain-id', type=int, default=77, help='ROS_DOMAIN_ID (77)')
    parser.add_argument('--log-dir', type=Path, default=ROOT / 'output' / 'benchmark_logs',
                        help='where each run leaves its logs (output/benchmark_logs)')
    parser.add_argument('--viewer', action='store_true',
                        help='run every separate-process graph twice: without and with '
                        'spine_viewer (spine_bringup --viewer), to show what the viewer costs '
                        'the loop')
    parser.add_argument('--json', type=Path, default=None, help='also write results as JSON')
    parser.add_argument('--pingpong-role', choices=('ping', 'pong'), help=argparse.SUPPRESS)
    return parser


def _raise_interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.pingpong_role is not None:
        return _pingpong_child(args.pingpong_role, args.executors[0], args.pingpong_seconds)
    signal.signal(signal.SIGTERM, _raise_interrupt)  # unwind, so every graph is stopped
    os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
    os.environ['ROS_DOMAIN_ID'] = str(args.domain_id)
    env = dict(os.environ)
    print(f'[benchmark] machine: {machine_text()}', flush=True)
    floors: dict[str, FloorResult] = {}
    if args.pingpong_seconds > 0:
        for executor in args.executors:
            print(f'[benchmark] floor: ping-pong, {executor} executor, '
                  f'{args.pingpong_seconds:g} s ...', flush=True)
            floors[executor] = measure_floor(executor, args.pingpong_seconds, env)
            print(format_floor([floors[executor]]).splitlines()[-1], flush=True)
    plan = [(layout, executor, 'paced', rate, condition) for layout in args.layouts
            for executor in args.executors for rate in args.rates
            for condition in args.conditions]
    if args.viewer:
        plan = [(*entry, viewer) for entry in plan
                for viewer in ((False, True) if entry[0] == 'separate' else (False,))]
    else:
        plan = [(*entry, False) for entry in plan]
    if args.lockstep_rate > 0:
        plan += [(layout, executor, 'lockstep', args.lockstep_rate, condition, False)
                 for layout in args.layouts for executor in args.executors
                 for condition in args.conditions]
    results: list[GraphResult] = []
    failures: list[str] = []
    for layout, executor, mode, rate, condition, viewer in plan:
        what = (f'{layout} processes, {executor} executor, {mode} {rate} Hz, {condition}'
                + (', with spine_viewer' if viewer else ''))
        print(f'[benchmark] {what}, {args.seconds:g} s ...', flush=True)
        try:
            result = with_floor_ratios(
                run_graph(layout, executor, mode, rate, condition, args.seconds, args.warmup,
                          args.domain_id, args.log_dir, env, viewer), floors)
        except RuntimeError as error:
            failures.append(f'{what}: {error}')
            print(f'[benchmark] FAILED: {error}', flush=True)
            continue
        results.append(result)
        table = format_paced if mode == 'paced' else format_lockstep
        print(table([result]).splitlines()[-1], flush=True)
    print(f'\nmachine: {machine_text()}')
    if floors:
        print('\nFloor (two processes, JointState out / Float64MultiArray back):')
        print(format_floor(list(floors.values())))
    paced = [r for r in results if r.mode == 'paced']
    lockstep = [r for r in results if r.mode == 'lockstep']
    if paced:
        print('\nPaced graph (latency: the plant\'s own, since the loop closed):')
        print(format_paced(paced))
    if lockstep:
        print('\nLockstep graph:')
        print(format_lockstep(lockstep))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({
            'machine': machine_text(),
            'floor': [dict(asdict(f), cpu_us_per_round=f.cpu_us_per_round)
                      for f in floors.values()],
            'runs': [dict(asdict(r), total_cores=r.total_cores, missed_cycles=r.missed_cycles,
                          missed_percent=r.missed_percent, cpu_us_per_cycle=r.cpu_us_per_cycle)
                     for r in results],
            'failures': failures,
        }, indent=2))
    for failure in failures:
        print(f'FAILED: {failure}')
    return 0 if not failures and all(r.exit_code == 0 for r in results) else 1


if __name__ == '__main__':
    sys.exit(main())
