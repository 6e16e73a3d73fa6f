"""Figures of the paper drawn from our models (matplotlib, Agg backend, PNG files).

Every function takes the already-computed data and returns the matplotlib Figure after
saving it, so tests can compare the plotted series with the data they came from.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use('Agg')

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure

from spine_control.core.actuator import TorqueMap
from spine_control.core.params import SpineParams
from spine_control.core.requirement import RequirementReport, capability_curves

JOINT_COLOURS = ('tab:blue', 'tab:orange', 'tab:green', 'tab:red', 'tab:purple')


def capability_curves_deg(
    torque_map: TorqueMap, params: SpineParams, samples: int = 181
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Angle grid (deg) and the signed coil capability at the current limit (N·m).

    The curves are capped at the torque limit, like the controller's output.
    """
    angles_deg = np.linspace(-params.joint_range_deg, params.joint_range_deg, samples)
    positive, negative = capability_curves(torque_map, params)
    theta = np.radians(angles_deg)
    return angles_deg, positive(theta), negative(theta)


def plot_requirement(
    report: RequirementReport, torque_map: TorqueMap, params: SpineParams, path: Path | str
) -> Figure:
    """Fig. 4 (torques over time), Fig. 10 (torque against position, paper model against the
    multibody chain) and Fig. 11 (actuator torque with springs against the 3 A capability)
    of one motion, side by side in one PNG."""
    figure, axes = plt.subplots(1, 4, figsize=(20, 4.8), constrained_layout=True)
    position_deg = np.degrees(report.positions_rad)
    time = report.times_s
    for joint in range(params.n_joints):
        colour = JOINT_COLOURS[joint]
        label = f'joint {joint + 1}'
        axes[0].plot(time, position_deg[:, joint], color=colour, label=label)
        axes[1].plot(time, report.torque_paper_nm[:, joint], color=colour, label=label)
        axes[2].plot(position_deg[:, joint], report.torque_paper_nm[:, joint], color=colour,
                     label=f'{label} model')
        axes[2].plot(position_deg[:, joint], report.torque_exact_nm[:, joint], color=colour,
                     linestyle='--', label=f'{label} multibody')
        axes[3].plot(position_deg[:, joint], report.actuator_torque_nm[:, joint], color=colour,
                     label=label)
    angles_deg, positive, negative = capability_curves_deg(torque_map, params)
    axes[3].plot(angles_deg, positive, color='black', label='coil 1 at 3 A')
    axes[3].plot(angles_deg, negative, color='grey', label='coil 2 at 3 A')
    axes[0].set(title='Joint positions (Fig. 4)', xlabel='time [s]', ylabel='position [deg]')
    axes[1].set(title='Required torque, paper model (Fig. 4)', xlabel='time [s]',
                ylabel='torque [N m]')
    axes[2].set(title='Torque vs position: model (solid), multibody (dashed) (Fig. 10)',
                xlabel='position [deg]', ylabel='torque [N m]')
    axes[3].set(title='Actuator torque with springs vs capability (Fig. 11)',
                xlabel='position [deg]', ylabel='torque [N m]')
    for axis in axes:
        axis.grid(True, alpha=0.3)
    axes[0].legend(fontsize='small')
    axes[3].legend(fontsize='small')
    feasible = 'fits' if report.feasible else 'does NOT fit'
    figure.suptitle(f'Torque requirement: motion {feasible} the capability with springs '
                    f'(peak joint-1 requirement {np.max(np.abs(report.torque_paper_nm[:, 0])):.3f}'
                    ' N m, paper model)')
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return figure


def degrees(values: np.ndarray) -> np.ndarray:
    return np.asarray(values, dtype=float) * (180.0 / math.pi)
