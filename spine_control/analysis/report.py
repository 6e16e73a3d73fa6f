"""``spine_analyze report [BAG] [--out DIR] [--json]``: the paper's figures from a recorded run
or, without a bag, from the model and the multibody engine.

**From a bag** (a rosbag2 directory from ``bag_recorder`` / ``ros2 bag record``, or a
``spine_demo`` ``.npz``), read by :func:`spine_control.recording.reader.load_run`; PNG files in
``--out`` (default ``<bag>/report``):

* ``joint_positions.png`` — joint positions with their references (paper Fig. 15);
* ``coil_currents_module1.png`` — j1c1 and j1c2, measured and commanded (Fig. 16);
* ``torque_vs_position.png`` — the Fig. 10 / Fig. 11 views of the recorded motion: the
  required torque τ = M θ̈ + g by the paper model (and the exact chain with the top core)
  against the recorded position, and the actuator torque τ + Kθ against the 3 A capability
  curves (:func:`spine_control.analysis.plots.capability_curves_deg`), with the recorded torque
  commands as dots at the angle each was computed for (the command's ``position``, where the
  allocator evaluates the torque map; the measured angle at the command's time for commands
  without one). θ̈ is estimated from the recorded velocity by
  :func:`~spine_control.analysis.numerics.estimate_acceleration`;
* ``tracking_error.png`` — θ_ref − θ per joint over time;
* ``limits.png`` — samples at a limit: coil current ≥ 3 A, torque command at 1.5 N·m,
  |θ| at the 4.5 deg stop, stale diagnostics;
* ``loop_latency.png`` — the plant's measured state → application latency over time, when
  the bag holds ``loop_latency``.

and ``summary.txt`` / ``summary.json``: duration, per-joint RMS and peak tracking error over
the whole run (or ``--window``), the same **per recorded motion**
(:func:`~spine_control.analysis.recorded.motion_tracking`: every wave ``motion_command`` in the
bag, over its full-amplitude part, as ``spine_demo`` reports it; a motion that is all ramp over
its whole length), peak current per coil, limit hits, the loop latency when recorded, the
torque requirement of the recorded motion, and the figures.

**Model only** (no bag; ``--out`` default ``output/report``): the paper's Section III check for
the 4.5 deg / 2 Hz in-phase swing and π/3 motions. The paper model (Eq. 2) is compared with the
inverse dynamics of the MuJoCo multibody chain
(:class:`~spine_control.analysis.numerics.MultibodyInverseDynamics`, the same MJCF the
simulated plant uses, top I-core included), the independent engine that plays Simscape's part:
``fig4_torque_traces.png``, ``fig10_model_vs_multibody.png``, ``fig11_capability.png`` and one
four-panel ``requirement_<motion>.png`` per motion
(:func:`spine_control.analysis.plots.plot_requirement`, its dashed curves the MuJoCo torque).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.figure import Figure
from numpy.typing import NDArray

from spine_control.analysis import report_plots
from spine_control.analysis.numerics import DEFAULT_SMOOTHING_S, MultibodyInverseDynamics
from spine_control.analysis.plots import capability_curves_deg, plot_requirement
from spine_control.analysis.recorded import (
    DEFAULT_RAMP_CYCLES,
    command_angles,
    find_limit_hits,
    latency_summary,
    motion_tracking,
    recorded_requirement,
    run_tracking,
)
from spine_control.core import metrics
from spine_control.core.actuator import TorqueMap, default_torque_map, load_torque_map_csv
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.dynamics import ExactModel, PaperModel
from spine_control.core.params import N_JOINTS, SpineParams
from spine_control.core.requirement import (
    RequirementReport,
    capability_curves,
    sinusoidal_motion,
    torque_requirement,
)
from spine_control.recording.reader import load_run
from spine_control.recording.run_data import BagError, RunData

FloatArray = NDArray[np.float64]

DEFAULT_MODEL_OUT = Path('output/report')
"""Output directory of the model-only report."""

MODEL_MOTIONS = (
    ('in-phase swing, 4.5 deg, 2 Hz', 'swing_4p5deg_2hz', 4.5, 2.0, 0.0),
    ('pi/3 phase-shifted, 4.5 deg, 2 Hz', 'phase_4p5deg_2hz', 4.5, 2.0, 60.0),
)
"""The motions of the paper's Fig. 4, 10 and 11: (title, slug, amplitude deg, Hz, phase deg)."""


# --------------------------------------------------------------------------- command line


def add_subcommand(commands: Any) -> argparse.ArgumentParser:
    """Add ``report`` to ``spine_analyze``'s sub-parsers; returns its parser."""
    parser = commands.add_parser(
        'report',
        help='figures and summary of a recorded run (BAG), or of the model alone',
        description='Paper figures from a recorded rosbag2 run (Fig. 15, 16, 10/11 from data, '
                    'tracking error, limit hits) or, without BAG, the model-only report '
                    '(Fig. 4, 10, 11: paper model vs the MuJoCo multibody chain).',
        epilog='Exit status: 0 written, 2 the bag is missing/unreadable or the output cannot be '
               'written.')
    parser.add_argument('bag', nargs='?', type=Path, default=None, metavar='BAG',
                        help='rosbag2 bag directory (or a spine_demo .npz); omit for the '
                             'model-only report')
    parser.add_argument('--out', type=Path, default=None, metavar='DIR',
                        help='where the PNG files and summary go (default <BAG>/report, or '
                             f'{DEFAULT_MODEL_OUT} without BAG)')
    parser.add_argument('--json', action='store_true', help='print the summary as JSON')
    parser.add_argument('--smoothing-s', type=float, default=DEFAULT_SMOOTHING_S,
                        help='window of the velocity fit giving the acceleration for the '
                             f'torque views, s (default {DEFAULT_SMOOTHING_S})')
    parser.add_argument('--window', type=float, nargs=2, default=None,
                        metavar=('BEGIN', 'END'),
                        help='tracking-error window, s from the first joint state (default: '
                             'wherever a reference was recorded)')
    parser.add_argument('--namespace', default='/spine', help='topic namespace (/spine)')
    parser.add_argument('--no-progress', action='store_true',
                        help='no progress bar while reading the bag')
    return parser


def run(options: argparse.Namespace, params: SpineParams) -> int:
    """Entry point of ``spine_analyze report`` (called by
    :func:`spine_control.analysis.analyze.main`)."""
    try:
        torque_map = (load_torque_map_csv(options.torque_map)
                      if getattr(options, 'torque_map', None) else default_torque_map())
        if options.bag is None:
            out = options.out if options.out is not None else DEFAULT_MODEL_OUT
            result = model_report(params, torque_map, out)
            text = format_model_summary(result.summary)
        else:
            if not math.isfinite(options.smoothing_s) or options.smoothing_s <= 0.0:
                raise ValueError(f'--smoothing-s: must be > 0 s, got {options.smoothing_s}')
            data = load_run(options.bag, namespace=options.namespace,
                            progress=False if options.no_progress else None)
            out = options.out if options.out is not None else default_bag_out(options.bag)
            window = tuple(options.window) if options.window is not None else None
            result = bag_report(data, params, torque_map, out, smoothing_s=options.smoothing_s,
                                window_s=window)
            text = format_bag_summary(result.summary)
        (out / 'summary.txt').write_text(text + '\n', encoding='utf-8')
        (out / 'summary.json').write_text(json.dumps(result.summary, indent=2) + '\n',
                                          encoding='utf-8')
    except BagError as error:
        print(f'spine_analyze report: error: {error}', file=sys.stderr)
        return 2
    except OSError as error:
        print(f'spine_analyze report: error: cannot write the report: {error}; choose a '
              'writable directory with --out', file=sys.stderr)
        return 2
    if options.json:
        print(json.dumps(result.summary, indent=2))
    else:
        print(text)
    return 0


def default_bag_out(bag: Path) -> Path:
    """``<bag>/report`` for a bag directory, ``<dir>/<stem>_report`` for a file."""
    bag = Path(bag)
    if bag.is_file():
        if bag.suffix in ('.mcap', '.db3') or bag.name == 'metadata.yaml':
            return bag.parent / 'report'
        return bag.parent / f'{bag.stem}_report'
    return bag / 'report'


def _jsonable(value: Any) -> Any:
    """Plain JSON data: NaN/inf → None, numpy → Python."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


@dataclass
class Report:
    """A written report: its summary (JSON-able), figures and their files."""

    summary: dict[str, Any]
    figures: dict[str, Figure] = field(default_factory=dict)
    paths: dict[str, Path] = field(default_factory=dict)
    requirements: dict[str, RequirementReport] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


def _coil_peaks(values: FloatArray) -> dict[str, float | None]:
    if not values.size:
        return {label: None for label in COIL_LAYOUT}
    peaks = np.max(np.abs(values), axis=0)
    return {label: float(peak) for label, peak in zip(COIL_LAYOUT, peaks, strict=True)}


def bag_report(
    data: RunData,
    params: SpineParams,
    torque_map: TorqueMap,
    out_dir: Path | str,
    *,
    smoothing_s: float = DEFAULT_SMOOTHING_S,
    window_s: tuple[float, float] | None = None,
) -> Report:
    """Write the figures of a recorded run to ``out_dir`` and return them with the summary."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tracking = run_tracking(data, window_s)
    motions = motion_tracking(data)
    hits = find_limit_hits(data, params)
    limits = metrics.limit_report(data.current_commands_a, data.currents_a,
                                  data.torque_commands_nm, data.positions_rad,
                                  stale_events=int(hits.stale[0].size))
    requirement, velocity, acceleration = recorded_requirement(data, params, torque_map,
                                                               smoothing_s)
    report = Report(summary={}, requirements={'recorded': requirement},
                    extra={'velocity_rad_s': velocity, 'acceleration_rad_s2': acceleration,
                           'tracking': tracking, 'hits': hits})

    def add(name: str, figure: Figure) -> None:
        report.figures[name] = figure
        report.paths[name] = out / f'{name}.png'

    add('joint_positions', report_plots.plot_joint_positions(
        data.times_s, data.positions_rad, data.references_rad, out / 'joint_positions.png'))
    add('coil_currents_module1', report_plots.plot_module_currents(
        data.current_times_s, data.currents_a, data.current_command_times_s,
        data.current_commands_a, out / 'coil_currents_module1.png',
        current_limit_a=params.current_limit_a))
    commanded = None
    if data.torque_commands_nm.size:
        commanded = (command_angles(data), data.torque_commands_nm)
    add('torque_vs_position', report_plots.plot_torque_vs_position(
        requirement.positions_rad, requirement.torque_paper_nm, requirement.torque_exact_nm,
        requirement.actuator_torque_nm, capability_curves_deg(torque_map, params),
        out / 'torque_vs_position.png', multibody_label='exact chain + top core',
        commanded=commanded,
        title=f'Recorded motion: torque requirement (θ̈ from the recorded velocity, '
              f'{smoothing_s:g} s fit) and capability with springs'))
    add('tracking_error', report_plots.plot_tracking_error(
        data.times_s, data.tracking_errors_rad, out / 'tracking_error.png',
        window_s=tracking.window_s, rms_error_rad=tracking.rms_error_rad))

    def maximum(values: FloatArray) -> FloatArray:
        return np.max(np.abs(values), axis=1) if values.size else np.empty(0)

    series = {
        'current_measured': (data.current_times_s, maximum(data.currents_a)),
        'current_command': (data.current_command_times_s, maximum(data.current_commands_a)),
        'torque': (data.torque_times_s, maximum(data.torque_commands_nm)),
        'position': (data.times_s, np.degrees(maximum(data.positions_rad))),
        'diagnostics': (data.diagnostics_times_s, data.diagnostics_levels.astype(float)),
    }
    hit_times = {'current_measured': hits.current_measured[0],
                 'current_command': hits.current_command[0], 'torque': hits.torque[0],
                 'position': hits.hard_stop[0], 'stale': hits.stale[0]}
    add('limits', report_plots.plot_limits(
        series, hit_times, {'current': params.current_limit_a, 'torque': params.torque_limit_nm,
                            'position': params.joint_range_deg}, out / 'limits.png'))
    if data.latencies_s.size:
        add('loop_latency', report_plots.plot_loop_latency(
            data.latency_times_s, data.latencies_s, out / 'loop_latency.png'))

    report.summary = _jsonable({
        'source': str(data.source),
        'out_dir': str(out),
        'duration_s': data.duration_s,
        'joint_states': int(data.times_s.size),
        'message_counts': data.message_counts,
        'skipped_messages': data.skipped,
        'tracking': tracking.as_dict(),
        'motions': [motion.as_dict() for motion in motions],
        'peak_current_command_a': _coil_peaks(data.current_commands_a),
        'peak_current_measured_a': _coil_peaks(data.currents_a),
        'over_current_command': limits.over_current_command,
        'over_current_measured': limits.over_current_measured,
        'both_coils_commanded_samples': limits.both_coils_samples,
        'limit_hits': hits.as_dict(),
        'limits_hit': hits.describe(),
        'loop_latency_ms': latency_summary(data),
        'torque_requirement': {
            'acceleration': f'slope of a least-squares line through the recorded velocity '
                            f'over {smoothing_s:g} s',
            'smoothing_s': smoothing_s,
            'peak_required_torque_paper_nm': [j.peak_required_torque_paper_nm
                                              for j in requirement.joints],
            'peak_required_torque_exact_nm': [j.peak_required_torque_exact_nm
                                              for j in requirement.joints],
            'peak_actuator_torque_nm': [j.peak_actuator_torque_nm for j in requirement.joints],
            'capability_margin_nm': [j.capability_margin_nm for j in requirement.joints],
            'feasible': bool(requirement.feasible),
        },
        'figures': {name: str(path) for name, path in report.paths.items()},
    })
    return report


def format_bag_summary(summary: dict[str, Any]) -> str:
    """The human-readable summary of :func:`bag_report`."""
    tracking = summary['tracking']
    begin, end = tracking['window_s']
    lines = [
        f"Run report of {summary['source']}: {summary['duration_s']:.3f} s, "
        f"{summary['joint_states']} joint states",
        f'Tracking error (reference - measured) over {begin:.3f}..{end:.3f} s '
        f"({tracking['samples']} samples; % of the {math.degrees(tracking['amplitude_rad']):.2f}"
        ' deg amplitude):',
        '  joint   RMS [deg]      (%)   peak [deg]      (%)',
    ]
    for j in range(N_JOINTS):
        lines.append(f"  {j + 1:5d}  {tracking['rms_error_deg'][j]:10.4f} "
                     f"{tracking['rms_error_percent'][j]:8.2f}  "
                     f"{tracking['peak_error_deg'][j]:11.4f} "
                     f"{tracking['peak_error_percent'][j]:8.2f}")
    if summary['motions']:
        lines.append('Per recorded motion_command (error over its full-amplitude part, '
                     f'{DEFAULT_RAMP_CYCLES:g}-period ramps assumed, the whole motion when it '
                     'is all ramp; % of the commanded amplitude), joints 1..5:')
    for number, motion in enumerate(summary['motions'], 1):
        window = motion['tracking']
        first, last = window['window_s']
        lines.append(f"  {number}. {motion['description']}: started at "
                     f"{motion['start_s']:.3f} s, window {first:.3f}..{last:.3f} s "
                     f"({window['samples']} samples)")
        lines.append('     RMS  % ' + ' '.join(f'{v:6.2f}' for v in window['rms_error_percent']))
        lines.append('     peak % ' + ' '.join(f'{v:6.2f}' for v in window['peak_error_percent']))

    def coil_line(peaks: dict[str, float | None]) -> str:
        return ' '.join(f'{label}={"-" if value is None else format(value, ".3f")}'
                        for label, value in peaks.items())

    lines.append(f"Peak coil current commanded, A: {coil_line(summary['peak_current_command_a'])}")
    lines.append(f"Peak coil current measured,  A: {coil_line(summary['peak_current_measured_a'])}")
    requirement = summary['torque_requirement']
    lines.append(f"Torque requirement of the recorded motion (theta'' from the velocity, "
                 f"{requirement['smoothing_s']:g} s fit):")
    lines.append('  joint  paper [Nm]  exact [Nm]  actuator [Nm]  margin at 3 A [Nm]')
    for j in range(N_JOINTS):
        lines.append(f"  {j + 1:5d}  {requirement['peak_required_torque_paper_nm'][j]:10.3f}  "
                     f"{requirement['peak_required_torque_exact_nm'][j]:10.3f}  "
                     f"{requirement['peak_actuator_torque_nm'][j]:13.3f}  "
                     f"{requirement['capability_margin_nm'][j]:18.3f}")
    latency = summary.get('loop_latency_ms')
    if latency is not None:
        lines.append(f"Loop latency (state -> application, the plant's p90 per second; "
                     f"{latency['samples']} samples): median {latency['median']:.2f} ms, "
                     f"max {latency['max']:.2f} ms")
    hits = summary['limits_hit']
    lines.append('Limits hit:' + (' none (3 A, 1.5 N·m, ±4.5 deg, no stale input)' if not hits
                                  else ''))
    lines += [f'  - {line}' for line in hits]
    lines.append(f"Figures in {summary['out_dir']}:")
    lines += [f'  {path}' for path in summary['figures'].values()]
    return '\n'.join(lines)


# --------------------------------------------------------------------------- model report


def model_report(params: SpineParams, torque_map: TorqueMap, out_dir: Path | str) -> Report:
    """Fig. 4, 10 and 11 of the 4.5 deg / 2 Hz swing and π/3 motions: paper model against
    the MuJoCo multibody chain with the top I-core, and the capability view. Also checks the
    MuJoCo torque against our analytic :class:`ExactModel` (top core), two independent
    implementations of the same multibody (summary ``multibody_vs_exact_max_nm``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    multibody = MultibodyInverseDynamics(params, include_top_core=True)
    exact = ExactModel(params, include_top_core=True)
    paper = PaperModel(params)
    positive, negative = capability_curves(torque_map, params)
    capability = capability_curves_deg(torque_map, params)
    report = Report(summary={})
    motions_summary = []
    traces, fig10, fig11 = [], [], []
    for title, slug, amplitude_deg, frequency_hz, phase_deg in MODEL_MOTIONS:
        motion = sinusoidal_motion(math.radians(amplitude_deg), frequency_hz,
                                   phase_shift_rad=math.radians(phase_deg))
        requirement = torque_requirement(
            motion.times_s, motion.positions_rad, motion.velocities_rad_s,
            motion.accelerations_rad_s2, params, positive_capability=positive,
            negative_capability=negative, exact_model=multibody, paper_model=paper)
        report.requirements[slug] = requirement
        exact_torque = exact.inverse_dynamics(motion.positions_rad, motion.velocities_rad_s,
                                              motion.accelerations_rad_s2)
        mb, model = requirement.torque_exact_nm, requirement.torque_paper_nm
        peak_mb = np.max(np.abs(mb), axis=0)
        peak_model = np.max(np.abs(model), axis=0)
        name = f'requirement_{slug}'
        report.figures[name] = plot_requirement(requirement, torque_map, params,
                                                out / f'{name}.png')
        report.paths[name] = out / f'{name}.png'
        traces.append((title, motion.times_s, motion.positions_rad, model, mb))
        fig10.append((title, motion.positions_rad, model, mb))
        fig11.append((title, motion.positions_rad, requirement.actuator_torque_nm,
                      model + requirement.spring_torque_nm))
        motions_summary.append({
            'motion': title,
            'amplitude_deg': amplitude_deg,
            'frequency_hz': frequency_hz,
            'phase_deg': phase_deg,
            'peak_torque_paper_model_nm': peak_model,
            'peak_torque_multibody_nm': peak_mb,
            'peak_model_below_multibody_percent': 100.0 * (peak_mb - peak_model) / peak_mb,
            'max_model_multibody_difference_nm': np.max(np.abs(mb - model), axis=0),
            'multibody_vs_exact_max_nm': float(np.max(np.abs(mb - exact_torque))),
            'peak_actuator_torque_nm': [j.peak_actuator_torque_nm for j in requirement.joints],
            'capability_margin_nm': [j.capability_margin_nm for j in requirement.joints],
            'feasible': bool(requirement.feasible),
        })
    for name, figure in (
        ('fig4_torque_traces', report_plots.plot_torque_traces(
            traces, out / 'fig4_torque_traces.png')),
        ('fig10_model_vs_multibody', report_plots.plot_model_views(
            fig10, out / 'fig10_model_vs_multibody.png', ylabel='torque [N m]',
            dashed_label='multibody (MuJoCo, top core)',
            title='Torque vs position, 4.5 deg at 2 Hz (paper Fig. 10): paper model (solid), '
                  'multibody (dashed)')),
        ('fig11_capability', report_plots.plot_model_views(
            fig11, out / 'fig11_capability.png', ylabel='actuator torque τ + Kθ [N m]',
            dashed_label='paper model + Kθ', capability=capability,
            title='Required actuator torque with springs (multibody, solid) vs the 3 A '
                  'capability (paper Fig. 11)')),
    ):
        report.figures[name] = figure
        report.paths[name] = out / f'{name}.png'
    report.summary = _jsonable({
        'out_dir': str(out),
        'multibody': 'MuJoCo mj_inverse on spine_sim.chain_model.build_mjcf (top I-core)',
        'motions': motions_summary,
        'figures': {name: str(path) for name, path in report.paths.items()},
    })
    return report


def format_model_summary(summary: dict[str, Any]) -> str:
    """The human-readable summary of :func:`model_report`."""
    lines = ['Model-only report: paper model (Eq. 2) vs the multibody chain '
             f"({summary['multibody']})"]
    for motion in summary['motions']:
        verdict = 'fits' if motion['feasible'] else 'does NOT fit'
        agreement = motion['multibody_vs_exact_max_nm']
        lines.append(f"{motion['motion']}: {verdict} the 3 A capability with springs; "
                     f'multibody vs our exact chain within {agreement:.1e} N·m')
        lines.append('  joint  paper [Nm]  multibody [Nm]  model lower by  actuator [Nm]  '
                     'margin [Nm]')
        for j in range(N_JOINTS):
            lines.append(
                f"  {j + 1:5d}  {motion['peak_torque_paper_model_nm'][j]:10.3f}  "
                f"{motion['peak_torque_multibody_nm'][j]:14.3f}  "
                f"{motion['peak_model_below_multibody_percent'][j]:12.1f} %  "
                f"{motion['peak_actuator_torque_nm'][j]:13.3f}  "
                f"{motion['capability_margin_nm'][j]:11.3f}")
    lines.append(f"Figures in {summary['out_dir']}:")
    lines += [f'  {path}' for path in summary['figures'].values()]
    return '\n'.join(lines)
