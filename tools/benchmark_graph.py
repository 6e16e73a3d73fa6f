#!/usr/bin/env python3
"""Benchmark the simulated graph's closed loop (not a test; prints what it measured).

For each loop rate (default 250, 500 and 1000 Hz) and each process layout (separate processes,
single process), the paced plant runs the 3 deg / 1 Hz swing for a fixed number of plant
cycles while an observer node records, on one steady clock (``time.monotonic``), the arrival
of every ``joint_states`` (with its stamp) and every ``coil_current_command``.

Matching a command to the state it answers. ``coil_current_command`` carries no stamp, and
at 1 kHz the state → controller → allocator path can take longer than one period, so "the
latest state before the command" would be wrong exactly in the tail we want to measure.
Instead the loop is one-to-one and in order (the controller publishes one torque per state,
the allocator one command per torque, nothing is dropped on these reliable topics, and the
watchdogs stay quiet while the plant runs), so the n-th command after a *marker* answers the
n-th state after it. The marker is a gap: the plant's process is paused (SIGSTOP) for
``--gap-ms`` (below the 50 ms watchdog timeout) and resumed; the first state and the first
command after the gap belong together. Latency = command arrival − arrival of its state at
the observer: the state → command path through the graph, excluding the plant → observer
hop that both messages share. Samples where the matching is implausible (negative) are
counted and reported.

Reported per run:

* achieved rate: plant cycles (states) per wall second over the measured window;
* missed cycles: plant steps dropped by the paced plant (its ``dropped_steps`` diagnostic),
  states without a command, and commands that arrived after the next state (the plant then
  applied the previous command for that cycle);
* state → current-command latency p50 / p99 / max, ms.

Usage::

    python tools/benchmark_graph.py                     # all rates, both layouts
    python tools/benchmark_graph.py --rates 1000 --cycles 5000 --layouts separate
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from spine_control.bringup import GraphConfig, GraphProbe, SpineGraph  # noqa: E402
from spine_control.demo import GraphRecorder  # noqa: E402

SWING = [math.radians(3.0), 1.0, 0.0, 0.0]
"""motion_command of the load: the 3 deg / 1 Hz in-phase swing until stopped."""


@dataclass
class BenchResult:
    """Figures of one run (times in ms unless named otherwise)."""

    layout: str
    rate_hz: int
    cycles: int
    achieved_rate_hz: float
    dropped_steps: int
    states_without_command: int
    late_commands: int
    latency_p50_ms: float
    latency_p99_ms: float
    latency_max_ms: float
    unmatched: int

    @property
    def missed_cycles(self) -> int:
        return self.dropped_steps + self.states_without_command + max(self.late_commands, 0)

    @property
    def missed_percent(self) -> float:
        return 100.0 * self.missed_cycles / max(self.cycles, 1)


def _gap_index(arrivals: np.ndarray, after: float, min_gap_s: float) -> int | None:
    """Index of the first sample after the first inter-arrival gap >= min_gap_s past ``after``."""
    gaps = np.flatnonzero((np.diff(arrivals) >= min_gap_s) & (arrivals[1:] > after))
    return int(gaps[0]) + 1 if gaps.size else None


def _dropped_steps(recorder: GraphRecorder, namespace: str) -> int:
    for _, _, name, _, _, values in reversed(recorder.diagnostics):
        if name == f'{namespace}/sim_plant' and 'dropped_steps' in values:
            return int(float(values['dropped_steps']))
    return -1


def run_one(layout: str, rate_hz: int, cycles: int, gap_ms: float, domain_id: int) -> BenchResult:
    """Bring up one paced graph, mark, measure ``cycles`` plant cycles, tear down."""
    config = GraphConfig(
        mode='paced',
        use_sim_time=True,
        rate_hz=rate_hz,
        single_process=layout == 'single',
        domain_id=domain_id,
        log_dir=ROOT / 'output' / 'benchmark_logs' / f'{layout}_{rate_hz}',
    )
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST')
    graph = SpineGraph(config, env=env)
    recorder: GraphRecorder | None = None
    try:
        graph.start()
        probe = GraphProbe(config.namespace, config.nodes, domain_id)
        try:
            graph.wait_ready(probe.ready, timeout_s=60.0)
        finally:
            probe.close()
        recorder = GraphRecorder(
            config.namespace,
            domain_id,
            node_name='benchmark_observer',
            topics=('joint_states', 'coil_current_command', '/diagnostics'),
        )
        recorder.start()
        if not recorder.wait_for_subscribers():
            raise RuntimeError('motion_command has no subscriber')
        recorder.publish_motion(SWING)
        time.sleep(1.5)  # discovery settled, swing ramping up
        plant_pid = graph.group.pids()['spine_graph' if layout == 'single' else 'sim_plant']
        marker = time.monotonic()
        os.kill(plant_pid, signal.SIGSTOP)
        time.sleep(gap_ms / 1e3)
        os.kill(plant_pid, signal.SIGCONT)
        period = 1.0 / rate_hz
        wall = cycles * period
        time.sleep(0.5 + wall * 1.05 + 1.0)  # skip the catch-up burst, measure, diagnostics
        graph.check()
        recorder.recording = False
        dropped_total = _dropped_steps(recorder, config.namespace)
        data = recorder.arrays()
    finally:
        if recorder is not None:
            recorder.close()
        graph.stop()

    states, commands = data['state_arrival'], data['command_arrival']
    min_gap = 0.6 * gap_ms / 1e3
    first_state = _gap_index(states, marker, min_gap)
    # Measure after the catch-up burst that follows the pause, for `cycles` plant periods.
    begin = (states[first_state] if first_state is not None else marker) + 0.5
    end = begin + cycles / rate_hz
    window_states = states[(states >= begin) & (states < end)]
    window_commands = commands[(commands >= begin) & (commands < end)]
    n = int(window_states.size)
    span = float(window_states[-1] - window_states[0]) if n > 1 else math.nan
    # FIFO match (n-th command after the marker answers the n-th state after it), valid only
    # when no message was lost on the way; else fall back to the latest state before each
    # command (a lower bound of the latency once it exceeds one period).
    first_command = _gap_index(commands, marker, min_gap)
    fifo_ok = (
        first_state is not None
        and first_command is not None
        and abs((states.size - first_state) - (commands.size - first_command)) <= 2
    )
    if fifo_ok:
        assert first_state is not None and first_command is not None
        k = min(states.size - first_state, commands.size - first_command)
        pairs_s = states[first_state : first_state + k]
        pairs_c = commands[first_command : first_command + k]
        keep = (pairs_s >= begin) & (pairs_s < end)
        latency = pairs_c[keep] - pairs_s[keep]
        next_state = np.append(states[first_state + 1 : first_state + k + 1], np.inf)[: k]
        late = int(np.sum(pairs_c[keep] > next_state[keep]))
    else:
        index = np.searchsorted(window_states, window_commands, side='right') - 1
        valid = index >= 0
        latency = window_commands[valid] - window_states[index[valid]]
        late = -1
    matched = latency >= 0.0
    good = latency[matched]
    return BenchResult(
        layout=layout,
        rate_hz=rate_hz,
        cycles=n,
        achieved_rate_hz=(n - 1) / span if n > 1 and span > 0 else math.nan,
        dropped_steps=max(dropped_total, 0),
        states_without_command=max(0, n - int(window_commands.size)),
        late_commands=late,
        latency_p50_ms=float(np.percentile(good, 50) * 1e3) if good.size else math.nan,
        latency_p99_ms=float(np.percentile(good, 99) * 1e3) if good.size else math.nan,
        latency_max_ms=float(good.max() * 1e3) if good.size else math.nan,
        unmatched=int(np.sum(~matched)) if fifo_ok else -1,
    )


def format_table(results: list[BenchResult]) -> str:
    header = (
        '| layout | rate Hz | cycles | achieved Hz | missed (dropped/no cmd/late) | '
        'latency p50 ms | p99 ms | max ms | unmatched |'
    )
    lines = [header, '|' + '---|' * 9]
    for r in results:
        lines.append(
            f'| {r.layout} | {r.rate_hz} | {r.cycles} | {r.achieved_rate_hz:.1f} | '
            f'{r.missed_cycles} = {r.missed_percent:.2f} % ({r.dropped_steps}/'
            f'{r.states_without_command}/{r.late_commands}) | {r.latency_p50_ms:.3f} | '
            f'{r.latency_p99_ms:.3f} | {r.latency_max_ms:.3f} | {r.unmatched} |'
        )
    return '\n'.join(lines)


def _raise_interrupt(_signum: int, _frame: object) -> None:
    raise KeyboardInterrupt


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description='Benchmark the paced closed loop: achieved rate, missed cycles and '
        'state-to-current-command latency, in separate-process and single-process layouts.'
    )
    parser.add_argument('--rates', type=int, nargs='+', default=[250, 500, 1000],
                        help='plant rates, Hz (default 250 500 1000)')
    parser.add_argument('--layouts', nargs='+', choices=('separate', 'single'),
                        default=['separate', 'single'], help='process layouts')
    parser.add_argument('--cycles', type=int, default=3000,
                        help='plant cycles measured per run (default 3000)')
    parser.add_argument('--gap-ms', type=float, default=25.0,
                        help='marker pause of the plant, ms (< the 50 ms watchdog)')
    parser.add_argument('--domain-id', type=int, default=77, help='ROS_DOMAIN_ID (77)')
    parser.add_argument('--json', type=Path, default=None, help='also write results as JSON')
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, _raise_interrupt)  # unwind so every graph is stopped
    results = []
    for layout in args.layouts:
        for rate in args.rates:
            print(f'[benchmark] {layout} processes, {rate} Hz, {args.cycles} cycles ...',
                  flush=True)
            result = run_one(layout, rate, args.cycles, args.gap_ms, args.domain_id)
            results.append(result)
            print(format_table([result]).splitlines()[-1], flush=True)
    print()
    print(f'machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; '
          f'RMW {os.environ.get("RMW_IMPLEMENTATION", "default")}')
    print(format_table(results))
    if args.json is not None:
        args.json.write_text(json.dumps([asdict(r) for r in results], indent=2))
    return 0


if __name__ == '__main__':
    sys.exit(main())
