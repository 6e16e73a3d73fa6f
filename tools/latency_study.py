#!/usr/bin/env python3
"""How the closed loop tolerates loop latency (not a test; prints what it measured).

The core controller and allocator on the MuJoCo plant in one process, no ROS
(:mod:`spine_sim.closed_loop`): every period the plant is sampled, the command computed from
that sample arrives ``latency`` ± ``jitter`` later (uniform, in order, at least one period;
0 = lockstep), and the plant applies the newest arrived command from its next step, as the
paced ``sim_plant`` does. The controller compensates the latency the plant measures (the
90th percentile of the last second) when ``delay_compensation`` is on (the shipped
``config/spine.yaml``). Reported: the RMS tracking error of the 3 deg / 1 Hz motion over its
full-amplitude second, % of the amplitude, per joint, and the largest joint angle (a stop
contact shows as 4.5 deg).

Usage::

    python tools/latency_study.py                                # the issue's matrix
    python tools/latency_study.py --rates 1000 --latencies-ms 1 5 10 20 --jitter-ms 1
    python tools/latency_study.py --set delay_compensation=false --latencies-ms 1 3 5
    python tools/latency_study.py --json study.json
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from spine_sim.closed_loop import LoopConfig, simulate

MOTIONS = {'swing': 0.0, 'pi/3': math.pi / 3}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rates', type=int, nargs='+', default=[250, 500, 1000])
    parser.add_argument('--latencies-ms', type=float, nargs='+', default=[0, 1, 5, 10, 20],
                        help='state -> arrival latency, ms; 0 = lockstep; below one period '
                        'counts as one period')
    parser.add_argument('--jitter-ms', type=float, default=1.0,
                        help='uniform +- jitter on latencies above one period, ms')
    parser.add_argument('--motions', nargs='+', choices=sorted(MOTIONS), default=['swing', 'pi/3'])
    parser.add_argument('--set', action='append', default=[], metavar='PARAM=VALUE',
                        help='joint_controller parameter override (YAML value)')
    parser.add_argument('--playout', action='store_true',
                        help="the plant plays commands out at a fixed latency (sim_plant's "
                        'command_playout: a jitter buffer)')
    parser.add_argument('--json', type=Path, help='write the results as JSON')
    args = parser.parse_args(argv)
    overrides = {}
    for item in args.set:
        key, _, text = item.partition('=')
        overrides[key] = yaml.safe_load(text)
    print(f'controller overrides: {overrides or "none (shipped config/spine.yaml)"}')
    print(f'{"rate Hz":>7} {"motion":>6} {"latency ms":>10} {"jitter":>6} {"p50/p99 ms":>11}  '
          'RMS error % of amplitude, joints 1..5    max angle')
    rows = []
    for rate in args.rates:
        for motion in args.motions:
            for latency_ms in args.latencies_ms:
                latency = max(latency_ms * 1e-3, 1.0 / rate) if latency_ms else 0.0
                jitter = args.jitter_ms * 1e-3 if latency > 1.5 / rate else 0.0
                config = LoopConfig(rate_hz=rate, latency_s=latency, jitter_s=jitter,
                                    phase_rad=MOTIONS[motion], controller=overrides,
                                    playout=args.playout)
                started = time.process_time()
                result = simulate(config)
                rms = [round(float(value), 2) for value in result.rms_percent]
                rows.append({'rate_hz': rate, 'motion': motion, 'playout': args.playout,
                             'latency_ms': latency * 1e3,
                             'jitter_ms': jitter * 1e3, 'rms_percent': rms,
                             'max_angle_deg': result.max_angle_deg,
                             'latency_p50_ms': result.latency_p50_ms,
                             'latency_p99_ms': result.latency_p99_ms,
                             'cpu_s': time.process_time() - started})
                print(f'{rate:>7} {motion:>6} {latency * 1e3:>10.1f} {jitter * 1e3:>6.1f} '
                      f'{result.latency_p50_ms:>5.1f}/{result.latency_p99_ms:<5.1f}  '
                      + ' '.join(f'{value:6.2f}' for value in rms)
                      + f'    {result.max_angle_deg:5.2f} deg', flush=True)
    if args.json:
        args.json.write_text(json.dumps({'overrides': overrides, 'rows': rows}, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
