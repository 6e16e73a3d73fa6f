"""``spine_analyze``: the paper's model, torque requirement and allocation from the command line.

Sub-commands (human-readable output by default, ``--json`` for machines):

* ``model``: Eq. (3) against the exact chain, the Eq. (4) relative error, Table I springs and
  the lower-bound spring rates.
* ``requirement``: per-joint torque requirement of a sinusoidal motion (Fig. 4, 10, 11) and
  its margin against the 3 A capability with springs; ``--plot`` draws the figures.
* ``allocate``: the coil currents the allocator (Eq. 6, Fig. 6) gives for angles and torques.

The ``report`` sub-command (plots from a recorded bag) is added by the recording tools.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from spine_control.core.actuator import TorqueMap, default_torque_map, load_torque_map_csv
from spine_control.core.allocation import COIL_LAYOUT, allocate
from spine_control.core.dynamics import (
    PAPER_MASS_MATRIX,
    PAPER_RELATIVE_ERROR_PERCENT,
    ExactModel,
    PaperModel,
    relative_error_percent,
)
from spine_control.core.params import ConfigError, SpineParams, load_spine_params
from spine_control.core.requirement import (
    RequirementReport,
    capability_curves,
    sinusoidal_motion,
    torque_requirement,
)
from spine_control.core.springs import spring_rate_lower_bound, table_i


def model_summary(params: SpineParams) -> dict[str, Any]:
    """Eq. (3)/(4) reproduction and spring figures as plain JSON-able data."""
    exact = ExactModel(params)
    theta_full = np.full(params.n_joints, params.joint_range_rad)
    table = table_i(params.springs)
    lower = spring_rate_lower_bound(PaperModel(params), params)
    m_exact = exact.mass_matrix(np.zeros(params.n_joints))
    relative = relative_error_percent(exact, theta_full)
    return {
        'mass_matrix_paper': PAPER_MASS_MATRIX.tolist(),
        'mass_matrix_exact': m_exact.tolist(),
        'mass_matrix_max_abs_difference_kgm2': float(np.max(np.abs(m_exact - PAPER_MASS_MATRIX))),
        'mass_matrix_relative_error_percent': relative.tolist(),
        'mass_matrix_relative_error_percent_paper': PAPER_RELATIVE_ERROR_PERCENT.tolist(),
        'link_inertia_kgm2_estimate': params.link_inertia_kgm2,
        'spring_lever_arm_m': table.lever_arm_m,
        'spring_rates_nm_per_deg': params.spring_rates_nm_per_deg.tolist(),
        'spring_rates_table_i_nm_per_deg': [row.printed_nm_per_deg for row in table.rows],
        'spring_rate_lower_bound_nm_per_deg': lower.nm_per_deg.tolist(),
        'peak_gravity_torque_nm': lower.peak_gravity_torque_nm.tolist(),
    }


def requirement_report(
    params: SpineParams,
    torque_map: TorqueMap,
    amplitude_deg: float,
    frequency_hz: float,
    phase_deg: float,
) -> RequirementReport:
    """The torque requirement of one steady sinusoidal cycle of the given motion."""
    if not 0.0 < amplitude_deg <= params.joint_range_deg:
        raise ValueError(
            f'--amplitude-deg: {amplitude_deg} outside (0, {params.joint_range_deg}] deg'
        )
    if not 0.0 < frequency_hz <= 20.0:
        raise ValueError(f'--frequency-hz: {frequency_hz} outside (0, 20] Hz')
    motion = sinusoidal_motion(
        math.radians(amplitude_deg), frequency_hz, phase_shift_rad=math.radians(phase_deg)
    )
    positive, negative = capability_curves(torque_map, params)
    return torque_requirement(
        motion.times_s,
        motion.positions_rad,
        motion.velocities_rad_s,
        motion.accelerations_rad_s2,
        params,
        positive_capability=positive,
        negative_capability=negative,
    )


def requirement_summary(report: RequirementReport, motion: dict[str, float],
                        params: SpineParams | None = None) -> dict[str, Any]:
    params = params if params is not None else SpineParams()
    return {
        'motion': motion,
        'current_limit_a': params.current_limit_a,
        'torque_limit_nm': params.torque_limit_nm,
        'feasible': bool(report.feasible),
        'joints': [
            {
                'joint': item.joint,
                'peak_required_torque_paper_nm': item.peak_required_torque_paper_nm,
                'peak_required_torque_exact_nm': item.peak_required_torque_exact_nm,
                'peak_actuator_torque_nm': item.peak_actuator_torque_nm,
                'capability_margin_nm': item.capability_margin_nm,
                'feasible': bool(item.feasible),
            }
            for item in report.joints
        ],
    }


def allocation_summary(
    torque_map: TorqueMap, params: SpineParams, angles_deg: Sequence[float],
    torques_nm: Sequence[float],
) -> dict[str, Any]:
    if len(angles_deg) != len(torques_nm):
        raise ValueError(
            f'--angles-deg has {len(angles_deg)} values but --torques-nm has {len(torques_nm)}'
        )
    result = allocate(
        np.asarray(torques_nm, float),
        np.radians(np.asarray(angles_deg, float)),
        torque_map,
        current_limit_a=params.current_limit_a,
        torque_limit_nm=params.torque_limit_nm,
    )
    return {
        'joints': [
            {
                'joint': index + 1,
                'angle_deg': float(angles_deg[index]),
                'requested_torque_nm': float(torques_nm[index]),
                'commanded_torque_nm': float(result.commanded_torque[index]),
                'coil_1_current_a': float(result.currents[index, 0]),
                'coil_2_current_a': float(result.currents[index, 1]),
                'torque_limited': bool(result.torque_limited[index]),
                'current_limited': bool(result.current_limited[index]),
            }
            for index in range(len(angles_deg))
        ],
        'layout': list(COIL_LAYOUT[: 2 * len(angles_deg)]),
    }


# --------------------------------------------------------------------------- text output


def _matrix_text(matrix: Sequence[Sequence[float]], fmt: str) -> str:
    return '\n'.join('  ' + ' '.join(format(value, fmt) for value in row) for row in matrix)


def _print_model(summary: dict[str, Any]) -> None:
    print('Mass matrix at zero configuration, paper Eq. (3) [kg m^2]:')
    print(_matrix_text(summary['mass_matrix_paper'], '8.4f'))
    print(f"Exact planar chain (link inertia {summary['link_inertia_kgm2_estimate']:.3g} kg m^2,"
          ' an estimate inferred from Eq. 3):')
    print(_matrix_text(summary['mass_matrix_exact'], '8.4f'))
    print(f"  largest difference {summary['mass_matrix_max_abs_difference_kgm2']:.2e} kg m^2")
    print('Relative change with all joints at 4.5 deg, Eq. (4) [%] (exact model / paper):')
    for ours, paper in zip(summary['mass_matrix_relative_error_percent'],
                           summary['mass_matrix_relative_error_percent_paper'], strict=True):
        print('  ' + ' '.join(f'{a:5.2f}/{b:4.2f}' for a, b in zip(ours, paper, strict=True)))
    print(f"Springs (lever arm {summary['spring_lever_arm_m'] * 1000:.2f} mm implied by Table I):")
    print('  joint   rate [Nm/deg]   Table I   lower bound')
    for index, (rate, printed, low) in enumerate(zip(
            summary['spring_rates_nm_per_deg'], summary['spring_rates_table_i_nm_per_deg'],
            summary['spring_rate_lower_bound_nm_per_deg'], strict=True), 1):
        print(f'  {index:5d}   {rate:13.4f}   {printed:7.4f}   {low:11.4f}')


def _print_requirement(summary: dict[str, Any]) -> None:
    motion = summary['motion']
    print(f"Motion: {motion['amplitude_deg']} deg at {motion['frequency_hz']} Hz, "
          f"phase shift {motion['phase_deg']} deg between joints")
    print('  joint  paper [Nm]  exact [Nm]  actuator [Nm]  margin [Nm]  feasible')
    for joint in summary['joints']:
        print(f"  {joint['joint']:5d}  {joint['peak_required_torque_paper_nm']:10.3f}  "
              f"{joint['peak_required_torque_exact_nm']:10.3f}  "
              f"{joint['peak_actuator_torque_nm']:13.3f}  {joint['capability_margin_nm']:11.3f}"
              f"  {'yes' if joint['feasible'] else 'NO'}")
    verdict = 'fits' if summary['feasible'] else 'does NOT fit'
    print(f"The motion {verdict} within the {summary['current_limit_a']:g} A capability with "
          f"springs (torque limit {summary['torque_limit_nm']:g} N·m applied).")


def _print_allocation(summary: dict[str, Any]) -> None:
    print('  joint  angle [deg]  torque [Nm]  coil 1 [A]  coil 2 [A]  limits')
    for joint in summary['joints']:
        limits = ', '.join(name for name, hit in (('torque', joint['torque_limited']),
                                                  ('current', joint['current_limited'])) if hit)
        print(f"  {joint['joint']:5d}  {joint['angle_deg']:11.3f}  "
              f"{joint['commanded_torque_nm']:11.4f}  {joint['coil_1_current_a']:10.4f}  "
              f"{joint['coil_2_current_a']:10.4f}  {limits or '-'}")


# --------------------------------------------------------------------------- entry point


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='spine_analyze',
        description='Model, torque requirement and current allocation of the Ku & Banerjee '
                    'spine (ROS-free).')
    parser.add_argument('--model-file', type=Path, default=None,
                        help='spine model YAML (default: the shipped config/spine_model.yaml)')
    parser.add_argument('--torque-map', type=Path, default=None,
                        help='coil-1 torque map CSV (default: the shipped reluctance-model map)')
    commands = parser.add_subparsers(dest='command', required=True, metavar='COMMAND')

    model = commands.add_parser('model', help='Eq. (3), Eq. (4), Table I and spring bounds')
    model.add_argument('--json', action='store_true', help='print JSON instead of text')

    requirement = commands.add_parser(
        'requirement', help='torque requirement and capability margin of a sinusoidal motion')
    requirement.add_argument('--amplitude-deg', type=float, default=4.5,
                             help='joint amplitude, deg, at most the 4.5 deg range (default 4.5)')
    requirement.add_argument('--frequency-hz', type=float, default=2.0,
                             help='motion frequency, Hz (default 2, as Fig. 4)')
    requirement.add_argument('--phase-deg', type=float, default=0.0,
                             help='phase lag between neighbouring joints, deg (0 = in-phase '
                                  'swing, 60 = the paper\'s pi/3 motion)')
    requirement.add_argument('--json', action='store_true', help='print JSON instead of text')
    requirement.add_argument('--plot', type=Path, default=None, metavar='FILE',
                             help='write the Fig. 4 / Fig. 10 / Fig. 11 views to this PNG')

    alloc = commands.add_parser('allocate', help='coil currents for joint angles and torques')
    alloc.add_argument('--angles-deg', type=float, nargs='+', required=True)
    alloc.add_argument('--torques-nm', type=float, nargs='+', required=True)
    alloc.add_argument('--json', action='store_true', help='print JSON instead of text')
    _add_report_command(commands)
    return parser


def _add_report_command(commands: Any) -> None:
    """Hook for the bag report sub-command (spine_control.analysis.report), when present."""
    try:
        from spine_control.analysis import report
    except ImportError:
        return
    report.add_subcommand(commands)


def main(args: list[str] | None = None) -> int:
    """Entry point of ``spine_analyze``; returns the exit code."""
    options = build_parser().parse_args(args)
    try:
        params = load_spine_params(options.model_file)
        if options.command == 'report':
            from spine_control.analysis import report

            return report.run(options, params)
        torque_map = (load_torque_map_csv(options.torque_map) if options.torque_map
                      else default_torque_map())
        if options.command == 'model':
            summary = model_summary(params)
            printer = _print_model
        elif options.command == 'requirement':
            report_data = requirement_report(params, torque_map, options.amplitude_deg,
                                             options.frequency_hz, options.phase_deg)
            summary = requirement_summary(report_data, {
                'amplitude_deg': options.amplitude_deg,
                'frequency_hz': options.frequency_hz,
                'phase_deg': options.phase_deg,
            }, params)
            if options.plot is not None:
                from spine_control.analysis.plots import plot_requirement

                plot_requirement(report_data, torque_map, params, options.plot)
                summary['plot'] = str(options.plot)
            printer = _print_requirement
        else:
            summary = allocation_summary(torque_map, params, options.angles_deg,
                                         options.torques_nm)
            printer = _print_allocation
    except (ConfigError, ValueError) as error:
        print(f'spine_analyze: error: {error}', file=sys.stderr)
        return 2
    if options.json:
        print(json.dumps(summary, indent=2))
    else:
        printer(summary)
        if 'plot' in summary:
            print(f"Plot written to {summary['plot']}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
