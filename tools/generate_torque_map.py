#!/usr/bin/env python3
"""Generate the default coil-1 torque map CSV from the analytic reluctance model.

The paper's FEA map (Fig. 5) is not published as numbers, so the shipped
``config/torque_map_coil1.csv`` is sampled from
:class:`spine_control.core.reluctance.ReluctanceModel` (docs/model.md, "The reluctance model").
Re-run after changing the model; ``test/test_actuator.py`` checks that the shipped file is
exactly what this script produces with its defaults.

Usage::

    python tools/generate_torque_map.py                      # rewrite the shipped map
    python tools/generate_torque_map.py --out /tmp/map.csv --angle-step-deg 0.5
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from spine_control.core.actuator import (
    DEFAULT_MAP_FILE,
    TorqueMap,
    write_torque_map_csv,
)
from spine_control.core.reluctance import ReluctanceModel

DEFAULT_OUT = Path(__file__).resolve().parent.parent / 'config' / DEFAULT_MAP_FILE
SIGNIFICANT_DIGITS = 6
"""Torque cells are written to 6 significant digits (≪ 1 % of any model uncertainty)."""


def grid(start: float, stop: float, step: float, name: str) -> np.ndarray:
    """``start, start+step, …, stop`` with ``(stop - start)/step`` a whole number.

    Raises:
        ValueError: ``step <= 0``, ``stop <= start`` or the step does not divide the span.
    """
    if not step > 0.0 or not stop > start:
        raise ValueError(f'{name}: need step > 0 and stop > start, got {start}..{stop} by {step}')
    count = (stop - start) / step
    if abs(count - round(count)) > 1e-9 * max(1.0, count):
        raise ValueError(f'{name}: step {step} does not divide the span {start}..{stop}')
    # Rounding removes binary noise such as 0.30000000000000004 from the written grid.
    return np.round(start + step * np.arange(round(count) + 1), 9)


def build_map(
    angle_min_deg: float = -4.5,
    angle_max_deg: float = 4.5,
    angle_step_deg: float = 0.25,
    current_max_a: float = 6.0,
    current_step_a: float = 0.25,
    model: ReluctanceModel | None = None,
) -> TorqueMap:
    """Sample ``model`` (default :class:`ReluctanceModel`) on the grid, currents from 0 A."""
    model = model if model is not None else ReluctanceModel()
    angles = grid(angle_min_deg, angle_max_deg, angle_step_deg, 'angle grid')
    currents = grid(0.0, current_max_a, current_step_a, 'current grid')
    return model.to_torque_map(angles, currents)


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        description='Write the coil-1 torque map CSV (angles in deg, currents in A, '
        'torque in N·m) sampled from the documented reluctance model.'
    )
    parser.add_argument('--out', type=Path, default=DEFAULT_OUT, help=f'output CSV ({DEFAULT_OUT})')
    parser.add_argument('--angle-min-deg', type=float, default=-4.5, help='first angle, deg')
    parser.add_argument('--angle-max-deg', type=float, default=4.5, help='last angle, deg')
    parser.add_argument('--angle-step-deg', type=float, default=0.25, help='angle step, deg')
    parser.add_argument('--current-max-a', type=float, default=6.0, help='last current, A')
    parser.add_argument('--current-step-a', type=float, default=0.25, help='current step, A')
    return parser.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point; returns the process exit status."""
    args = parse_args(argv)
    try:
        torque_map = build_map(
            args.angle_min_deg,
            args.angle_max_deg,
            args.angle_step_deg,
            args.current_max_a,
            args.current_step_a,
        )
    except ValueError as error:
        print(f'generate_torque_map: {error}', file=sys.stderr)
        return 2
    write_torque_map_csv(torque_map, args.out, significant_digits=SIGNIFICANT_DIGITS)
    shape = (torque_map.angles_rad.size, torque_map.currents_a.size)
    print(f'wrote {args.out} ({shape[0]} angles x {shape[1]} currents)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
