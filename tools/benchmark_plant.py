#!/usr/bin/env python3
"""Benchmark :class:`spine_sim.plant.SpinePlant` (not a test; prints what it measured).

What a 1 kHz loop costs the plant: the CPU time (``time.process_time``) of one
``plant.step(currents, 1 ms)`` followed by ``plant.measure()``, averaged over a recorded
command sequence, and the real-time factor it allows (1 ms / that time). Reported for:

* ``swing``: the coil set-points of a closed-loop 3 deg / 1 Hz in-phase swing (the core Eq. 7
  controller with the shipped ``config/spine.yaml`` gains and the Eq. 6 allocator, one
  period of delay as in the lockstep graph). Recorded once, then replayed open loop on a
  reset plant, which reproduces the same trajectory (the plant is deterministic): coils
  switch on and off every half period and every current changes every step.
* ``swing, ideal current``: the same commands with ``ideal_current=True`` (no PI current
  loops: the multibody, the torque map and the encoder only).
* ``idle``: zero set-points (every coil skipped).
* ``MuJoCo alone``: the two ``mujoco.mj_step`` calls of a 1 ms step and nothing else, the
  floor of any plant built on MuJoCo at a 0.5 ms physics step.

Each case runs ``--repeats`` times (the machine is shared: take the range, not one number).
``--first-call N`` also starts N fresh interpreters and reports the whole import +
construction + first ``step`` + ``measure``, wall and CPU, and the share of it after the
import (construction and first step, where the numba kernels are compiled or loaded from
their cache), twice: with the kernels' on-disk cache as it is (warm after any earlier run)
and with an empty cache directory (``NUMBA_CACHE_DIR``: everything compiled, what the very
first run on a machine pays).

Usage::

    python tools/benchmark_plant.py [--seconds 4] [--repeats 5] [--first-call 3]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from collections import deque
from pathlib import Path

import mujoco
import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from spine_control.core.actuator import TorqueMap, default_torque_map
from spine_control.core.allocation import allocate, flatten_currents
from spine_control.core.params import SpineParams, load_spine_params
from spine_control.core.resources import config_path
from spine_control.core.trajectory import WaveMotion
from spine_sim.closed_loop import build_controller
from spine_sim.plant import SpinePlant
from spine_sim.plant_config import PlantConfig

PERIOD_S = 1e-3
"""Control period of the benchmark, s (1 kHz)."""

AMPLITUDE_RAD = math.radians(3.0)
"""Swing amplitude, rad (the paper's experiment: 3 deg at 1 Hz)."""

FIRST_CALL_SNIPPET = """
import json, time
t0, c0 = time.perf_counter(), time.process_time()
import numpy as np
from spine_control.core.actuator import default_torque_map
from spine_control.core.params import load_spine_params
from spine_sim.plant import SpinePlant
params, torque_map = load_spine_params(), default_torque_map()
t1 = time.perf_counter()
plant = SpinePlant(params, torque_map)
currents = np.zeros(10)
currents[0] = 1.0
plant.step(currents, 1e-3)
plant.measure()
t2, c2 = time.perf_counter(), time.process_time()
print(json.dumps({'first_wall': t2 - t1, 'total_wall': t2 - t0, 'total_cpu': c2 - c0}))
"""


def record_swing(params: SpineParams, torque_map: TorqueMap, seconds: float) -> np.ndarray:
    """Coil set-points (A, shape (n, 10)) of a closed-loop swing, one per 1 ms period."""
    values = yaml.safe_load(config_path('spine.yaml').read_text())
    options = values['/**/joint_controller']['ros__parameters']
    # The recorded swing has always run without swing damping and delay compensation, so
    # that the benchmark's numbers stay comparable.
    controller, _ = build_controller(
        params, torque_map, {**options, 'swing_damping_ratio': 0.0, 'delay_compensation': False})
    motion = WaveMotion(AMPLITUDE_RAD, 1.0, 0.0, cycles=seconds, start_time=0.0)
    plant = SpinePlant(params, torque_map)
    commands = []
    pending: deque = deque()
    currents = [0.0] * 10
    for k in range(round(seconds / PERIOD_S)):
        sample = plant.measure()
        pending.append((k * PERIOD_S, sample.positions_rad.copy(), sample.velocities_rad_s.copy()))
        t_s, theta, omega = pending.popleft()
        ref = motion.sample(t_s)
        torque = controller.compute(theta, omega, ref.positions, ref.velocities,
                                    ref.accelerations).torque
        currents = flatten_currents(allocate(torque, theta, torque_map).currents)
        commands.append(currents)
        plant.step(currents, PERIOD_S)
    return np.array(commands)


def time_replay(plant: SpinePlant, commands: np.ndarray, repeats: int) -> list[float]:
    """CPU µs per ``step(1 ms)`` + ``measure()``, one value per repeat."""
    rows = [np.array(row) for row in commands]
    results = []
    for _ in range(repeats):
        plant.reset()
        start = time.process_time()
        for row in rows:
            plant.step(row, PERIOD_S)
            plant.measure()
        results.append((time.process_time() - start) / len(rows) * 1e6)
    return results


def time_mujoco(plant: SpinePlant, steps: int, repeats: int) -> list[float]:
    """CPU µs of two ``mj_step`` calls (one 1 ms step of the plant's multibody alone)."""
    model, data = plant.model, plant.data
    results = []
    for _ in range(repeats):
        plant.reset()
        start = time.process_time()
        for _ in range(steps):
            mujoco.mj_step(model, data)
            mujoco.mj_step(model, data)
        results.append((time.process_time() - start) / steps * 1e6)
    return results


def first_call(runs: int, cold: bool) -> list[dict[str, float]]:
    """Fresh-interpreter timings (s) of construction + first step and of import + build +
    first step; ``cold``: each run with an empty numba cache directory."""
    out = []
    for _ in range(runs):
        with tempfile.TemporaryDirectory(prefix='spine_numba_cache_') as cache:
            env = {**os.environ, 'NUMBA_CACHE_DIR': cache} if cold else None
            result = subprocess.run([sys.executable, '-c', FIRST_CALL_SNIPPET], check=True,
                                    capture_output=True, text=True, env=env,
                                    cwd=Path(__file__).resolve().parent.parent)
        out.append(json.loads(result.stdout.strip().splitlines()[-1]))
    return out


def _range(values: list[float], fmt: str = '.1f') -> str:
    return f'{min(values):{fmt}}-{max(values):{fmt}} (median {float(np.median(values)):{fmt}})'


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=4.0, help='recorded swing, s')
    parser.add_argument('--repeats', type=int, default=5, help='replays per case')
    parser.add_argument('--first-call', type=int, default=3, metavar='N',
                        help='fresh interpreters for the first-call timing (0 = skip)')
    args = parser.parse_args(argv)
    params, torque_map = load_spine_params(), default_torque_map()
    commands = record_swing(params, torque_map, args.seconds)
    switching = np.count_nonzero(np.diff(commands > 0.0, axis=0)) / (len(commands) * PERIOD_S)
    print(f'swing: {len(commands)} commands of 1 ms, peak {commands.max():.2f} A, '
          f'{switching:.0f} coil on/off switches per second')
    cases = [
        ('swing, current loops', PlantConfig(), commands),
        ('swing, ideal current', PlantConfig(ideal_current=True), commands),
        ('idle (zero current)', PlantConfig(), np.zeros_like(commands)),
    ]
    plants = [SpinePlant(params, torque_map, config) for _, config, _ in cases]
    micros: list[list[float]] = [[] for _ in range(len(cases) + 1)]
    for _ in range(args.repeats):  # round robin: every case sees the same machine load
        for index, ((_, _, sequence), plant) in enumerate(zip(cases, plants, strict=True)):
            micros[index] += time_replay(plant, sequence, 1)
        micros[-1] += time_mujoco(plants[0], len(commands), 1)
    floor = micros[-1]
    print(f'{"case":<22} {"CPU us per 1 ms step + measure":>40}  {"real-time factor":>22}  '
          f'{"x MuJoCo alone":>14}')
    for name, values in zip([name for name, _, _ in cases] + ['MuJoCo alone'], micros,
                            strict=True):
        ratios = [value / base for value, base in zip(values, floor, strict=True)]
        print(f'{name:<22} {_range(values):>40}  {_range([1e3 / v for v in values], ".0f"):>22}'
              f'  {_range(ratios, ".2f"):>14}', flush=True)
    for cold in (False, True) if args.first_call > 0 else ():
        runs = first_call(args.first_call, cold)
        first = [r['first_wall'] for r in runs]
        total = [r['total_wall'] for r in runs]
        total_cpu = [r['total_cpu'] for r in runs]
        print(f'{"empty" if cold else "warm"} numba cache, fresh interpreter: import + '
              f'construction + first step + measure {_range(total, ".2f")} s wall, '
              f'{_range(total_cpu, ".2f")} s CPU; construction + first step '
              f'{_range(first, ".2f")} s wall')
    return 0


if __name__ == '__main__':
    sys.exit(main())
