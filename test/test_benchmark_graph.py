"""Smoke test of ``tools/benchmark_graph.py``: the smallest run measures and reports.

Asserts what the tool found, never how fast: a floor and a graph run that produced numbers,
the per-process CPU of the layout's process, and a clean stop.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from ros_harness import domain_id_for, isolated_environment

ROOT = Path(__file__).resolve().parent.parent
DOMAIN_ID = domain_id_for(__file__)


def test_a_quick_pass_measures_the_floor_and_one_graph(tmp_path: Path) -> None:
    out = tmp_path / 'bench.json'
    result = subprocess.run(
        [sys.executable, str(ROOT / 'tools' / 'benchmark_graph.py'), '--layouts', 'single',
         '--executors', 'events', '--rates', '250', '--conditions', 'rest', '--seconds', '1',
         '--warmup', '0.5', '--lockstep-rate', '0', '--pingpong-seconds', '1',
         '--domain-id', str(DOMAIN_ID), '--log-dir', str(tmp_path / 'logs'), '--json', str(out)],
        cwd=ROOT, env=isolated_environment(DOMAIN_ID), capture_output=True, text=True,
        timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    report = json.loads(out.read_text())
    floor, = report['floor']
    assert floor['executor'] == 'events' and floor['rounds'] > 0
    assert floor['ping_cpu_us_per_round'] > 0 and floor['pong_cpu_us_per_round'] > 0
    run, = report['runs']
    assert (run['layout'], run['executor_used'], run['rate_hz']) == ('single', 'events', 250)
    assert run['achieved_rate_hz'] > 0 and run['latency_samples'] > 0
    assert list(run['cores']) == ['spine_bringup --single-process']
    assert run['cores']['spine_bringup --single-process'] > 0
    assert run['exit_code'] == 0 and report['failures'] == []
    assert '| single | events | 250 | rest |' in result.stdout
