"""Figures of ``spine_analyze report``: recorded runs (paper Fig. 15, 16, 10/11 from data, the
loop latency) and the model-only comparison of the paper model with the multibody engine
(Fig. 4, 10, 11).

Every function takes already-computed arrays (SI units in, degrees only on the axes), saves
one PNG and returns the matplotlib Figure, so tests can compare the plotted ``Line2D`` data
with the data it came from. Lines carry labels (``Line2D.get_label()``) and, where a test
needs to find them, a ``gid`` (``Line2D.get_gid()``) such as ``'measured_1'`` (joint 1).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use('Agg')

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from numpy.typing import NDArray

from spine_control.analysis.plots import JOINT_COLOURS
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import N_JOINTS

FloatArray = NDArray[np.float64]

CapabilityCurves = tuple[FloatArray, FloatArray, FloatArray]
"""``(angles_deg, coil-1 bound ≥ 0, coil-2 bound ≤ 0)`` in deg and N·m, as
:func:`spine_control.analysis.plots.capability_curves_deg` returns them."""


def _save(figure: Figure, path: Path | str) -> Figure:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return figure


def find_line(figure: Figure, gid: str) -> Line2D:
    """The first line of ``figure`` whose ``gid`` is ``gid`` (KeyError if none)."""
    for axis in figure.axes:
        for line in axis.get_lines():
            if line.get_gid() == gid:
                return line
    raise KeyError(f'no line with gid {gid!r} in the figure')


# --------------------------------------------------------------------------- recorded run


def plot_joint_positions(
    times_s: FloatArray,
    positions_rad: FloatArray,
    references_rad: FloatArray,
    path: Path | str,
    title: str = 'Joint positions and references (paper Fig. 15)',
) -> Figure:
    """Measured joint angles with their references over time, one panel per joint.

    Args:
        times_s: s, (N,).
        positions_rad: measured, rad, (N, 5); plotted in deg (gid ``measured_<j>``).
        references_rad: reference at the same times, rad, (N, 5), NaN where none
            (gid ``reference_<j>``).
        path: PNG file.
    """
    figure, axes = plt.subplots(N_JOINTS, 1, figsize=(10, 11), sharex=True,
                                constrained_layout=True)
    for joint, axis in enumerate(axes):
        colour = JOINT_COLOURS[joint]
        axis.plot(times_s, np.degrees(references_rad[:, joint]), color='black',
                  linestyle='--', linewidth=1.0, label='reference', gid=f'reference_{joint + 1}')
        axis.plot(times_s, np.degrees(positions_rad[:, joint]), color=colour, linewidth=1.2,
                  label='measured', gid=f'measured_{joint + 1}')
        axis.set_ylabel(f'joint {joint + 1} [deg]')
        axis.grid(True, alpha=0.3)
    axes[0].legend(loc='upper right', fontsize='small')
    axes[-1].set_xlabel('time [s]')
    figure.suptitle(title)
    return _save(figure, path)


def plot_module_currents(
    current_times_s: FloatArray,
    currents_a: FloatArray,
    command_times_s: FloatArray,
    commands_a: FloatArray,
    path: Path | str,
    joint: int = 1,
    current_limit_a: float = 3.0,
) -> Figure:
    """Both coil currents of one module over time (paper Fig. 16 for ``joint = 1``).

    Args:
        current_times_s: s, (K,); currents_a: measured, A, (K, 10) (gid ``measured_j1c1``).
        command_times_s: s, (Q,); commands_a: commanded, A, (Q, 10) (gid ``command_j1c1``).
        path: PNG file.
        joint: module / joint number, 1..5.
        current_limit_a: drawn as a horizontal line, A.
    """
    figure, axis = plt.subplots(figsize=(10, 4.5), constrained_layout=True)
    for coil, colour in ((1, 'tab:blue'), (2, 'tab:red')):
        label = f'j{joint}c{coil}'
        column = COIL_LAYOUT.index(label)
        if commands_a.size:
            axis.plot(command_times_s, commands_a[:, column], color=colour, linestyle='--',
                      linewidth=0.9, alpha=0.7, label=f'{label} commanded', gid=f'command_{label}')
        if currents_a.size:
            axis.plot(current_times_s, currents_a[:, column], color=colour, linewidth=1.2,
                      label=f'{label} measured', gid=f'measured_{label}')
    axis.axhline(current_limit_a, color='grey', linestyle=':', label=f'{current_limit_a:g} A limit')
    axis.set(title=f'Coil currents of module {joint} (paper Fig. 16)', xlabel='time [s]',
             ylabel='current [A]')
    axis.grid(True, alpha=0.3)
    axis.legend(fontsize='small', loc='upper right')
    return _save(figure, path)


def plot_tracking_error(
    times_s: FloatArray,
    errors_rad: FloatArray,
    path: Path | str,
    window_s: tuple[float, float] | None = None,
    rms_error_rad: Sequence[float] | None = None,
) -> Figure:
    """Tracking error ``θ_ref − θ`` per joint over time, deg (gid ``error_<j>``).

    Args:
        times_s: s, (N,).
        errors_rad: rad, (N, 5), NaN where no reference.
        path: PNG file.
        window_s: the analysis window of the summary, shaded, s.
        rms_error_rad: per-joint RMS for the legend, rad.
    """
    figure, axis = plt.subplots(figsize=(10, 4.5), constrained_layout=True)
    for joint in range(N_JOINTS):
        label = f'joint {joint + 1}'
        if rms_error_rad is not None:
            label += f' (RMS {np.degrees(rms_error_rad[joint]):.3f} deg)'
        axis.plot(times_s, np.degrees(errors_rad[:, joint]), color=JOINT_COLOURS[joint],
                  linewidth=1.0, label=label, gid=f'error_{joint + 1}')
    if window_s is not None:
        axis.axvspan(window_s[0], window_s[1], color='grey', alpha=0.1, label='summary window')
    axis.set(title='Tracking error per joint (reference − measured)', xlabel='time [s]',
             ylabel='error [deg]')
    axis.grid(True, alpha=0.3)
    axis.legend(fontsize='small', loc='upper right')
    return _save(figure, path)


def plot_limits(
    series: Mapping[str, tuple[FloatArray, FloatArray]],
    hits: Mapping[str, FloatArray],
    limits: Mapping[str, float],
    path: Path | str,
) -> Figure:
    """Limit hits over time: coil current vs 3 A, torque vs 1.5 N·m, |θ| vs the 4.5 deg stop,
    diagnostics levels with the stale reports.

    Args:
        series: ``name -> (times s, values)`` for ``'current_measured'``, ``'current_command'``
            (max |i| over the coils, A), ``'torque'`` (max |τ| over the joints, N·m),
            ``'position'`` (max |θ| over the joints, deg) and ``'diagnostics'`` (levels);
            missing or empty ones are left out. Lines have gid ``<name>``.
        hits: ``name -> times`` (s) of the samples at a limit, same names (plus ``'stale'``);
            drawn as markers with gid ``hits_<name>``.
        limits: ``'current'`` A, ``'torque'`` N·m, ``'position'`` deg: the limit lines.
        path: PNG file.
    """
    panels = (
        ('current', ('current_measured', 'current_command'), 'max |coil current| [A]'),
        ('torque', ('torque',), 'max |torque command| [N m]'),
        ('position', ('position',), 'max |joint angle| [deg]'),
        ('diagnostics', ('diagnostics',), 'diagnostics level'),
    )
    figure, axes = plt.subplots(len(panels), 1, figsize=(10, 10), sharex=True,
                                constrained_layout=True)
    styles = {'current_measured': ('tab:blue', '-'), 'current_command': ('tab:orange', '--'),
              'torque': ('tab:green', '-'), 'position': ('tab:purple', '-')}
    for axis, (limit_name, names, ylabel) in zip(axes, panels, strict=True):
        for name in names:
            times, values = series.get(name, (np.empty(0), np.empty(0)))
            if name == 'diagnostics':
                axis.plot(times, values, linestyle='none', marker='.', color='tab:grey',
                          label='status level', gid=name)
                axis.set_yticks([0, 1, 2, 3], ['OK', 'WARN', 'ERROR', 'STALE'])
            elif times.size:
                colour, style = styles[name]
                axis.plot(times, values, color=colour, linestyle=style, linewidth=1.0,
                          label=name.replace('_', ' '), gid=name)
            hit_name = 'stale' if name == 'diagnostics' else name
            hit_times = np.asarray(hits.get(hit_name, np.empty(0)), dtype=float)
            if hit_times.size:
                if name == 'diagnostics':
                    level = np.full(hit_times.shape, 2.5)
                else:
                    level = np.interp(hit_times, times, values) if times.size else hit_times * 0
                axis.plot(hit_times, level, linestyle='none', marker='x', color='red',
                          label=(f'stale reports ({hit_times.size})' if hit_name == 'stale'
                                 else f'{hit_name.replace("_", " ")} at limit '
                                      f'({hit_times.size})'),
                          gid=f'hits_{hit_name}')
        if limit_name in limits:
            axis.axhline(limits[limit_name], color='red', linestyle=':', linewidth=1.0,
                         label=f'limit {limits[limit_name]:g}')
        axis.set_ylabel(ylabel)
        axis.grid(True, alpha=0.3)
        if axis.get_lines():
            axis.legend(fontsize='small', loc='upper right')
    axes[0].set_title('Limit hits (current ≥ 3 A, torque at 1.5 N m, |θ| at the 4.5 deg '
                      'stop, stale diagnostics)')
    axes[-1].set_xlabel('time [s]')
    return _save(figure, path)


def plot_loop_latency(times_s: FloatArray, latencies_s: FloatArray, path: Path | str) -> Figure:
    """The plant's measured loop latency (``loop_latency``: state → application, the 90th
    percentile of each last second) over time, ms (gid ``loop_latency``).

    Args:
        times_s: s, (L,).
        latencies_s: s, (L,); plotted in ms.
        path: PNG file.
    """
    figure, axis = plt.subplots(figsize=(10, 3.5), constrained_layout=True)
    axis.plot(times_s, np.asarray(latencies_s) * 1e3, color='tab:blue', marker='.',
              markersize=3, linewidth=1.0, label='loop_latency (p90 of the last second)',
              gid='loop_latency')
    axis.set(title='Measured loop latency (state stamp to the step its command acts on)',
             xlabel='time [s]', ylabel='latency [ms]')
    axis.set_ylim(bottom=0.0)
    axis.grid(True, alpha=0.3)
    axis.legend(fontsize='small', loc='upper right')
    return _save(figure, path)


# --------------------------------------------------------------------------- torque views


def plot_torque_vs_position(
    positions_rad: FloatArray,
    torque_model_nm: FloatArray,
    torque_multibody_nm: FloatArray,
    actuator_torque_nm: FloatArray,
    capability: CapabilityCurves,
    path: Path | str,
    *,
    title: str,
    multibody_label: str = 'multibody',
    commanded: tuple[FloatArray, FloatArray] | None = None,
) -> Figure:
    """Fig. 10 view (required torque against position: paper model solid, multibody dashed)
    and Fig. 11 view (actuator torque τ + Kθ against the 3 A capability with the torque cap).

    Args:
        positions_rad: rad, (N, 5) (x axes in deg).
        torque_model_nm: paper model M θ̈ + g, N·m, (N, 5) (gid ``model_<j>``).
        torque_multibody_nm: multibody / exact chain torque, N·m, (N, 5)
            (gid ``multibody_<j>``).
        actuator_torque_nm: τ + Kθ, N·m, (N, 5) (gid ``actuator_<j>``).
        capability: coil bounds (:data:`CapabilityCurves`), gids ``capability_coil1/2``.
        path: PNG file.
        title: figure title.
        multibody_label: legend name of the dashed curves.
        commanded: recorded ``(angles rad, torque commands N·m)``, each (P, 5): each command
            at the angle it was computed for (where the allocator evaluates the torque map),
            drawn as dots in the Fig. 11 view (gid ``commanded_<j>``).
    """
    figure, axes = plt.subplots(1, 2, figsize=(15, 5.5), constrained_layout=True)
    position_deg = np.degrees(positions_rad)
    for joint in range(N_JOINTS):
        colour = JOINT_COLOURS[joint]
        label = f'joint {joint + 1}'
        axes[0].plot(position_deg[:, joint], torque_model_nm[:, joint], color=colour,
                     label=f'{label} paper model', gid=f'model_{joint + 1}')
        axes[0].plot(position_deg[:, joint], torque_multibody_nm[:, joint], color=colour,
                     linestyle='--', label=f'{label} {multibody_label}',
                     gid=f'multibody_{joint + 1}')
        if commanded is not None and commanded[0].size:
            axes[1].plot(np.degrees(commanded[0][:, joint]), commanded[1][:, joint],
                         linestyle='none', marker='.', markersize=1.5, color=colour, alpha=0.25,
                         gid=f'commanded_{joint + 1}')
        axes[1].plot(position_deg[:, joint], actuator_torque_nm[:, joint], color=colour,
                     label=label, gid=f'actuator_{joint + 1}')
    angles_deg, positive, negative = capability
    axes[1].plot(angles_deg, positive, color='black', label='coil 1 at 3 A (capped 1.5 N m)',
                 gid='capability_coil1')
    axes[1].plot(angles_deg, negative, color='grey', label='coil 2 at 3 A (capped 1.5 N m)',
                 gid='capability_coil2')
    if commanded is not None and commanded[0].size:
        axes[1].plot([], [], linestyle='none', marker='.', color='grey',
                     label='recorded torque command')
    axes[0].set(title=f'Required torque vs position: paper model (solid), {multibody_label} '
                      '(dashed) (Fig. 10)', xlabel='position [deg]', ylabel='torque [N m]')
    axes[1].set(title='Actuator torque with springs τ + Kθ vs capability (Fig. 11)',
                xlabel='position [deg]', ylabel='torque [N m]')
    for axis in axes:
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize='x-small', ncol=2)
    figure.suptitle(title)
    return _save(figure, path)


def plot_torque_traces(
    motions: Sequence[tuple[str, FloatArray, FloatArray, FloatArray, FloatArray]],
    path: Path | str,
    multibody_label: str = 'multibody (MuJoCo)',
) -> Figure:
    """Fig. 4: joint positions and required torques over time, one column per motion.

    Args:
        motions: ``(name, times s (N,), positions rad (N, 5), paper-model torque N·m (N, 5),
            multibody torque N·m (N, 5))`` per motion. Gids ``<column>_position_<j>``,
            ``<column>_model_<j>``, ``<column>_multibody_<j>`` (column 0-based).
        path: PNG file.
    """
    figure, axes = plt.subplots(2, len(motions), figsize=(7.5 * len(motions), 8), squeeze=False,
                                constrained_layout=True)
    for column, (name, times, positions, model, multibody) in enumerate(motions):
        for joint in range(N_JOINTS):
            colour = JOINT_COLOURS[joint]
            axes[0, column].plot(times, np.degrees(positions[:, joint]), color=colour,
                                 label=f'joint {joint + 1}',
                                 gid=f'{column}_position_{joint + 1}')
            axes[1, column].plot(times, model[:, joint], color=colour,
                                 label=f'joint {joint + 1} paper model',
                                 gid=f'{column}_model_{joint + 1}')
            axes[1, column].plot(times, multibody[:, joint], color=colour, linestyle='--',
                                 linewidth=0.9, gid=f'{column}_multibody_{joint + 1}')
        axes[1, column].plot([], [], color='black', linestyle='--', label=multibody_label)
        axes[0, column].set(title=f'({chr(97 + column)}) {name}: positions',
                            xlabel='time [s]', ylabel='position [deg]')
        axes[1, column].set(title=f'({chr(97 + column)}) {name}: required torque (Fig. 4)',
                            xlabel='time [s]', ylabel='torque [N m]')
        for axis in axes[:, column]:
            axis.grid(True, alpha=0.3)
            axis.legend(fontsize='x-small')
    figure.suptitle('Spine dynamics (paper Fig. 4): paper model (solid) and multibody (dashed)')
    return _save(figure, path)


def plot_model_views(
    motions: Sequence[tuple[str, FloatArray, FloatArray, FloatArray]],
    path: Path | str,
    *,
    title: str,
    ylabel: str,
    dashed_label: str,
    capability: CapabilityCurves | None = None,
) -> Figure:
    """One torque-against-position panel per motion (paper layout (a), (b), ...).

    For Fig. 10 pass ``(name, positions rad, paper-model torque, multibody torque)``; for
    Fig. 11 ``(name, positions, actuator torque τ + Kθ (multibody), same again or the paper
    model's actuator torque)`` and the capability curves. Gids ``<column>_solid_<j>``,
    ``<column>_dashed_<j>``.
    """
    figure, axes = plt.subplots(1, len(motions), figsize=(7.5 * len(motions), 5.5),
                                squeeze=False, constrained_layout=True)
    for column, (name, positions, solid, dashed) in enumerate(motions):
        axis = axes[0, column]
        degrees = np.degrees(positions)
        for joint in range(N_JOINTS):
            colour = JOINT_COLOURS[joint]
            axis.plot(degrees[:, joint], solid[:, joint], color=colour,
                      label=f'joint {joint + 1}', gid=f'{column}_solid_{joint + 1}')
            axis.plot(degrees[:, joint], dashed[:, joint], color=colour, linestyle='--',
                      linewidth=0.9, gid=f'{column}_dashed_{joint + 1}')
        axis.plot([], [], color='black', linestyle='--', label=dashed_label)
        if capability is not None:
            angles_deg, positive, negative = capability
            axis.plot(angles_deg, positive, color='black', linewidth=1.5,
                      label='coil 1 at 3 A', gid=f'{column}_capability_coil1')
            axis.plot(angles_deg, negative, color='grey', linewidth=1.5,
                      label='coil 2 at 3 A', gid=f'{column}_capability_coil2')
        axis.set(title=f'({chr(97 + column)}) {name}', xlabel='position [deg]', ylabel=ylabel)
        axis.grid(True, alpha=0.3)
        axis.legend(fontsize='x-small')
    figure.suptitle(title)
    return _save(figure, path)
