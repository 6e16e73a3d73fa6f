#!/usr/bin/env python3
"""How the closed loop tolerates loop latency: the core controller and allocator on the MuJoCo
plant, in one process, with a chosen loop rate and a delay of whole periods (not a test;
prints what it measured).

The ROS graph adds latency between a state and the current command it causes: one period in
lockstep, several milliseconds plus jitter in real time. This study takes ROS out: every
period the plant is sampled, the sample waits ``delay`` periods (a FIFO), then the Eq. 7
controller (with the shipped ``config/spine.yaml`` options, or ``--set``) and the Eq. 6
allocator compute the currents the plant applies for the next period. ``delay = 1`` is the
lockstep graph. Reported: the RMS tracking error of the 3 deg / 1 Hz swing over its
full-amplitude second, % of the amplitude, per joint.

Usage::

    python tools/latency_study.py --rates 250 500 1000 --delays 1 2 3 4
    python tools/latency_study.py --set kp=[3.5,2.85,2.2,1.6,1.2] --delays 1 2 4
"""

from __future__ import annotations

import argparse
import math
import sys
from collections import deque
from pathlib import Path

import numpy as np
import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from spine_control.core.actuator import default_torque_map
from spine_control.core.allocation import allocate, flatten_currents
from spine_control.core.control import (
    ControlOptions,
    Gains,
    JointController,
    make_dynamics_model,
)
from spine_control.core.params import load_spine_params
from spine_control.core.trajectory import WaveMotion
from spine_control.resources import config_path
from spine_sim.plant import SpinePlant

AMPLITUDE_RAD = math.radians(3.0)


def shipped_controller_parameters() -> dict:
    """The ``joint_controller`` section of the shipped ``config/spine.yaml``."""
    data = yaml.safe_load(config_path('spine.yaml').read_text())
    return dict(data['/**/joint_controller']['ros__parameters'])


def run(rate_hz: int, delay: int, overrides: dict) -> np.ndarray:
    """RMS error, % of amplitude, per joint, for one (rate, delay) point."""
    values = {**shipped_controller_parameters(), **overrides}
    params = load_spine_params()
    torque_map = default_torque_map()
    controller = JointController(
        make_dynamics_model(params, str(values['dynamics_model'])),
        params.spring_rates_nm_per_rad,
        Gains(kp=tuple(values['kp']), kd=tuple(values['kd'])),
        ControlOptions(gravity_compensation=bool(values['gravity_compensation']),
                       spring_compensation=bool(values['spring_compensation']),
                       inertial_feedforward=bool(values['inertial_feedforward']),
                       torque_limit_nm=float(values['torque_limit_nm'])),
    )
    plant = SpinePlant(params, torque_map)
    motion = WaveMotion(AMPLITUDE_RAD, 1.0, 0.0, cycles=3.0, start_time=0.5)
    period = 1.0 / rate_hz
    pending: deque = deque()
    currents = [0.0] * 10
    errors = []
    for k in range(int(4.0 * rate_hz)):
        t = k * period
        sample = plant.measure()
        pending.append((t, sample.positions_rad.copy(), sample.velocities_rad_s.copy()))
        if len(pending) >= delay:
            t_s, theta, omega = pending.popleft()
            ref = motion.sample(t_s)  # as in the graph: the reference at the state stamp
            torque = controller.compute(theta, omega, ref.positions, ref.velocities,
                                        ref.accelerations).torque
            currents = flatten_currents(allocate(torque, theta, torque_map).currents)
        truth = motion.sample(t)
        if 1.5 <= t <= 2.5:
            errors.append(sample.positions_rad - truth.positions)
        plant.step(currents, period)
    return np.sqrt(np.mean(np.square(errors), axis=0)) / AMPLITUDE_RAD * 100.0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rates', type=int, nargs='+', default=[250, 500, 1000])
    parser.add_argument('--delays', type=int, nargs='+', default=[1, 2, 3, 4])
    parser.add_argument('--set', action='append', default=[], metavar='PARAM=VALUE',
                        help='joint_controller parameter override (YAML value)')
    args = parser.parse_args(argv)
    overrides = {}
    for item in args.set:
        key, _, text = item.partition('=')
        overrides[key] = yaml.safe_load(text)
    print(f'controller overrides: {overrides or "none (shipped config/spine.yaml)"}')
    print(f'{"rate Hz":>7} {"delay":>5} {"delay ms":>8}  RMS error % of amplitude, joints 1..5')
    for rate in args.rates:
        for delay in args.delays:
            rms = run(rate, delay, overrides)
            print(f'{rate:>7} {delay:>5} {delay * 1e3 / rate:>8.1f}  '
                  + ' '.join(f'{v:7.1f}' for v in rms), flush=True)
    return 0


if __name__ == '__main__':
    sys.exit(main())
