"""The results of tools/benchmark_graph.py (:class:`FloorResult`, :class:`GraphResult`;
times in ms, CPU in µs or cores) and their Markdown tables. No ROS: plain data and text.

A sibling module of the benchmark, not a package: ``benchmark_graph.py`` imports it from its
own directory (the script's directory is first on ``sys.path``).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

SINGLE_PROCESS = 'spine_bringup --single-process'
"""Name of the one process of the single-process layout in the per-process CPU."""


# ---------------------------------------------------------------------- results


@dataclass
class FloorResult:
    """The ping-pong of one executor."""

    executor: str
    rounds: int
    seconds: float
    round_trips_per_s: float
    rtt_p50_ms: float
    rtt_p99_ms: float
    rtt_max_ms: float
    ping_cpu_us_per_round: float
    pong_cpu_us_per_round: float
    resends: int

    @property
    def cpu_us_per_round(self) -> float:
        """CPU of both processes per round trip, µs."""
        return self.ping_cpu_us_per_round + self.pong_cpu_us_per_round


@dataclass
class GraphResult:
    """One graph run (times in ms unless named otherwise)."""

    layout: str
    executor: str
    mode: str
    rate_hz: int
    condition: str
    window_s: float
    achieved_rate_hz: float
    sim_s_per_wall_s: float
    dropped_steps: int
    unanswered_states: int
    latency_samples: int
    latency_p50_ms: float
    latency_p99_ms: float
    latency_max_ms: float
    cores: dict[str, float]
    observer_cores: float
    exit_code: int | None
    load_average: float
    floor_cpu_ratio: float = math.nan
    floor_latency_ratio: float = math.nan
    response_p50_ms: float = math.nan
    response_p99_ms: float = math.nan
    response_max_ms: float = math.nan
    executor_used: str = ''
    notes: list[str] = field(default_factory=list)

    @property
    def missed_cycles(self) -> int:
        return self.dropped_steps + self.unanswered_states

    @property
    def missed_percent(self) -> float:
        expected = self.rate_hz * self.window_s if self.mode == 'paced' else (
            self.achieved_rate_hz * self.window_s)
        return 100.0 * self.missed_cycles / expected if expected > 0 else math.nan

    @property
    def total_cores(self) -> float:
        return sum(self.cores.values())

    @property
    def cpu_us_per_cycle(self) -> float:
        """CPU of every process of the layout per plant cycle, µs."""
        if not self.achieved_rate_hz > 0:
            return math.nan
        return self.total_cores / self.achieved_rate_hz * 1e6


# ---------------------------------------------------------------------- report


def _f(value: float, digits: int = 2) -> str:
    return '—' if not math.isfinite(value) else f'{value:.{digits}f}'


def format_floor(results: Sequence[FloorResult]) -> str:
    lines = ['| executor | round trips/s | RTT p50 / p99 / max ms | CPU µs per round '
             '(ping + pong) |', '|---|---|---|---|']
    for r in results:
        lines.append(
            f'| {r.executor} | {r.round_trips_per_s:,.0f} | {_f(r.rtt_p50_ms, 3)} / '
            f'{_f(r.rtt_p99_ms, 3)} / {_f(r.rtt_max_ms, 2)} | {r.cpu_us_per_round:.0f} '
            f'({r.ping_cpu_us_per_round:.0f} + {r.pong_cpu_us_per_round:.0f}) |')
    return '\n'.join(lines)


def _cores_text(cores: dict[str, float]) -> str:
    short = {'trajectory_generator': 'gen', 'joint_controller': 'ctl',
             'current_allocator': 'alloc', 'sim_plant': 'plant', 'spine_bringup': 'sup',
             SINGLE_PROCESS: 'all'}
    return ' '.join(f'{short.get(name, name)} {value:.2f}' for name, value in cores.items())


def format_paced(results: Sequence[GraphResult]) -> str:
    lines = ['| layout | executor | Hz | motion | achieved Hz | missed % (dropped/unanswered) | '
             'state → command response p50 / p99 / max ms | applied p50 / p99 ms | '
             'cores (per process) | CPU µs/cycle | × floor CPU | × floor RTT | exit |',
             '|' + '---|' * 13]
    for r in results:
        lines.append(
            f'| {r.layout} | {r.executor_used or r.executor} | {r.rate_hz} | {r.condition} | '
            f'{_f(r.achieved_rate_hz, 1)} | {_f(r.missed_percent)} ({r.dropped_steps}/'
            f'{r.unanswered_states}) | {_f(r.response_p50_ms)} / {_f(r.response_p99_ms)} / '
            f'{_f(r.response_max_ms, 1)} | {_f(r.latency_p50_ms)} / {_f(r.latency_p99_ms)} | '
            f'{r.total_cores:.2f} ({_cores_text(r.cores)}) | '
            f'{_f(r.cpu_us_per_cycle, 0)} | {_f(r.floor_cpu_ratio, 1)} | '
            f'{_f(r.floor_latency_ratio, 1)} | {r.exit_code} |')
    return '\n'.join(lines)


def format_lockstep(results: Sequence[GraphResult]) -> str:
    lines = ['| layout | executor | Hz | motion | sim s / wall s | steps/s | response p50 / p99 ms '
             '| cores (per process) | CPU µs/cycle | × floor CPU | exit |', '|' + '---|' * 11]
    for r in results:
        lines.append(
            f'| {r.layout} | {r.executor_used or r.executor} | {r.rate_hz} | {r.condition} | '
            f'{_f(r.sim_s_per_wall_s, 3)} | {_f(r.achieved_rate_hz, 0)} | '
            f'{_f(r.response_p50_ms)} / {_f(r.response_p99_ms)} | {r.total_cores:.2f} '
            f'({_cores_text(r.cores)}) | {_f(r.cpu_us_per_cycle, 0)} | '
            f'{_f(r.floor_cpu_ratio, 1)} | {r.exit_code} |')
    return '\n'.join(lines)


def with_floor_ratios(result: GraphResult, floors: dict[str, FloorResult]) -> GraphResult:
    """Fill in the ratios to the floor of the executor the graph actually spun."""
    floor = floors.get(result.executor_used or result.executor)
    if floor is not None:
        result.floor_cpu_ratio = result.cpu_us_per_cycle / floor.cpu_us_per_round
        latency = (result.response_p50_ms if math.isfinite(result.response_p50_ms)
                   else result.latency_p50_ms)
        result.floor_latency_ratio = latency / floor.rtt_p50_ms
    return result


def machine_text() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        rclpy_version = version('ros-jazzy-rclpy')
    except PackageNotFoundError:
        rclpy_version = '?'
    return (f'{os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f}; rclpy '
            f'{rclpy_version}; RMW {os.environ.get("RMW_IMPLEMENTATION", "default")}')
