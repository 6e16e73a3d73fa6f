"""A recorded spine run as numpy arrays (:class:`RunData`), read from a bag by
:func:`spine_control.recording.reader.load_run` or from a demo ``.npz`` (:func:`load_npz`);
ROS-free. The clock and the topics are those of :mod:`spine_control.recording.reader`."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from spine_control.core.params import N_COILS, N_JOINTS

FloatArray = NDArray[np.float64]

JOINT_NAMES = tuple(f'joint_{index + 1}' for index in range(N_JOINTS))
"""Joint names as the sim plant and the controllers publish them."""

DEFAULT_NAMESPACE = '/spine'
"""Namespace of the graph's topics."""

TOPICS = {
    'states': 'joint_states',
    'references': 'joint_reference',
    'torques': 'joint_torque_command',
    'commands': 'coil_current_command',
    'currents': 'coil_currents',
    'latencies': 'loop_latency',
    'motions': 'motion_command',
}
"""Relative topic names (under the namespace) of the series :class:`RunData` holds."""

DIAGNOSTICS_TOPIC = '/diagnostics'

MOTION_WIDTH = 4
"""Elements of a ``motion_command``: amplitude rad, frequency Hz, phase shift rad, cycles."""


class BagError(ValueError):
    """The bag is missing, unreadable or holds no spine run; the message says what to do."""


@dataclass(frozen=True)
class RunData:
    """One recorded run as numpy arrays (the clock: :mod:`spine_control.recording.reader`).

    Attributes:
        source: the bag directory (or ``.npz`` file) read.
        start_stamp_s: absolute stamp of the first joint state, s (times are relative to it).
        times_s: joint-state times, s, (N,).
        positions_rad: measured joint angles, rad, (N, 5).
        velocities_rad_s: measured joint velocities, rad/s, (N, 5) (NaN where not sent).
        efforts_nm: JointState effort field, N·m, (N, 5) (NaN where not sent).
        references_rad: reference angles interpolated linearly to ``times_s``, rad, (N, 5);
            NaN outside the time span the reference covers (no extrapolation).
        reference_times_s: reference stamps, s, (M,).
        reference_positions_rad: reference angles as recorded, rad, (M, 5).
        reference_velocities_rad_s: reference velocities as recorded, rad/s, (M, 5).
        torque_times_s: times of the torque commands, s, (P,).
        torque_commands_nm: commanded joint torques, N·m, (P, 5).
        torque_angles_rad: the angle each torque command was computed for and the allocator
            evaluates the torque map at (the command's ``position``: the controller's
            predicted angle), rad, (P, 5); NaN rows where a command carried none (old bags,
            stale-input zeros).
        current_command_times_s: s, (Q,).
        current_commands_a: commanded coil currents, A, (Q, 10).
        current_times_s: s, (K,).
        currents_a: measured coil currents, A, (K, 10).
        diagnostics_times_s: s, (D,), one entry per DiagnosticStatus.
        diagnostics_levels: DiagnosticStatus levels (0 OK, 1 WARN, 2 ERROR, 3 STALE), (D,).
        diagnostics_names: status names, length D.
        diagnostics_messages: status messages, length D.
        message_counts: messages read per topic.
        skipped: messages ignored per topic (wrong array length), when any.
        motion_command_times_s: times of the recorded motion commands, s, (C,).
        motion_commands: ``[amplitude_rad, frequency_hz, phase_shift_rad, cycles]`` as sent
            (the generator may have refused some), (C, 4).
        latency_times_s: times of the ``loop_latency`` samples, s, (L,).
        latencies_s: the plant's measured state → application latency (p90 of its last
            second), s, (L,).
    """

    source: Path
    start_stamp_s: float
    times_s: FloatArray
    positions_rad: FloatArray
    velocities_rad_s: FloatArray
    efforts_nm: FloatArray
    references_rad: FloatArray
    reference_times_s: FloatArray
    reference_positions_rad: FloatArray
    reference_velocities_rad_s: FloatArray
    torque_times_s: FloatArray
    torque_commands_nm: FloatArray
    current_command_times_s: FloatArray
    current_commands_a: FloatArray
    current_times_s: FloatArray
    currents_a: FloatArray
    diagnostics_times_s: FloatArray
    diagnostics_levels: NDArray[np.int64]
    diagnostics_names: tuple[str, ...]
    diagnostics_messages: tuple[str, ...]
    message_counts: dict[str, int] = field(default_factory=dict)
    skipped: dict[str, int] = field(default_factory=dict)
    motion_command_times_s: FloatArray = field(default_factory=lambda: np.empty(0))
    motion_commands: FloatArray = field(default_factory=lambda: np.empty((0, MOTION_WIDTH)))
    torque_angles_rad: FloatArray = field(default_factory=lambda: np.empty((0, N_JOINTS)))
    latency_times_s: FloatArray = field(default_factory=lambda: np.empty(0))
    latencies_s: FloatArray = field(default_factory=lambda: np.empty(0))

    @property
    def duration_s(self) -> float:
        """Span of the joint states, s (0 without states)."""
        return float(self.times_s[-1] - self.times_s[0]) if self.times_s.size else 0.0

    @property
    def tracking_errors_rad(self) -> FloatArray:
        """``θ_ref − θ`` at the joint-state times, rad, (N, 5); NaN where no reference."""
        return self.references_rad - self.positions_rad


def align_reference(
    times_s: FloatArray, reference_times_s: FloatArray, reference_rad: FloatArray
) -> FloatArray:
    """Reference angles linearly interpolated to ``times_s`` (rad, (N, 5)).

    NaN where ``times_s`` lies outside ``[reference_times_s[0], reference_times_s[-1]]`` or
    without any reference. ``reference_times_s`` must be sorted.
    """
    out = np.full((times_s.size, N_JOINTS), np.nan)
    if reference_times_s.size == 0:
        return out
    inside = (times_s >= reference_times_s[0]) & (times_s <= reference_times_s[-1])
    for joint in range(N_JOINTS):
        out[inside, joint] = np.interp(times_s[inside], reference_times_s,
                                       reference_rad[:, joint])
    return out


def load_npz(path: str | Path) -> RunData:
    """Read the raw series a ``spine_demo`` run saved (``output/demo_run.npz``).

    The demo times its series as :func:`load_run` does (stamped commands by their stamps,
    the rest by the latest joint-state stamp); its diagnostics are not in the file (only the
    stale reports of its summary, which become ERROR entries here). Files of older demo runs
    without ``torque_angle`` or ``latency`` load with NaN angles and no latency samples.

    Raises:
        BagError: the file is missing or not a demo run.
    """
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)

        def get(key: str) -> FloatArray:
            return np.asarray(data[key], dtype=float)

        state_t = get('state_t')
        summary = json.loads(str(data['summary'])) if 'summary' in data else {}
        series = {key: get(key) for key in (
            'state_position', 'state_velocity', 'ref_t', 'ref_position', 'ref_velocity',
            'torque_t', 'torque', 'command_t', 'command', 'current_t', 'current')}
        effort = get('state_effort') if 'state_effort' in data else np.full_like(
            series['state_position'], np.nan)
        angles = get('torque_angle') if 'torque_angle' in data else np.full_like(
            series['torque'], np.nan)
        latency_t, latency = ((get('latency_t'), get('latency')) if 'latency' in data
                              else (np.empty(0), np.empty(0)))
    except (OSError, KeyError, ValueError) as error:
        raise BagError(f'{path}: not a spine_demo run file ({error}); give a bag directory or '
                       'the .npz that spine_demo --output wrote') from None
    if state_t.size == 0:
        raise BagError(f'{path}: holds no joint states; nothing to report')
    order = np.argsort(state_t, kind='stable')
    start = float(state_t[order[0]])
    times = state_t[order] - start
    ref_order = np.argsort(series['ref_t'], kind='stable')
    ref_t = series['ref_t'][ref_order] - start
    ref_q = series['ref_position'].reshape(-1, N_JOINTS)[ref_order]
    torque_order = np.argsort(series['torque_t'], kind='stable')
    command_order = np.argsort(series['command_t'], kind='stable')
    stale = [item for motion in summary.get('motions', [])
             for item in motion.get('stale_reports', [])]
    return RunData(
        source=path,
        start_stamp_s=start,
        times_s=times,
        positions_rad=series['state_position'].reshape(-1, N_JOINTS)[order],
        velocities_rad_s=series['state_velocity'].reshape(-1, N_JOINTS)[order],
        efforts_nm=effort.reshape(-1, N_JOINTS)[order],
        references_rad=align_reference(times, ref_t, ref_q),
        reference_times_s=ref_t,
        reference_positions_rad=ref_q,
        reference_velocities_rad_s=series['ref_velocity'].reshape(-1, N_JOINTS)[ref_order],
        torque_times_s=series['torque_t'][torque_order] - start,
        torque_commands_nm=series['torque'].reshape(-1, N_JOINTS)[torque_order],
        torque_angles_rad=angles.reshape(-1, N_JOINTS)[torque_order],
        current_command_times_s=series['command_t'][command_order] - start,
        current_commands_a=series['command'].reshape(-1, N_COILS)[command_order],
        current_times_s=series['current_t'] - start,
        currents_a=series['current'].reshape(-1, N_COILS),
        diagnostics_times_s=np.array([float(item[0]) - start for item in stale], dtype=float),
        diagnostics_levels=np.full(len(stale), 2, dtype=np.int64),
        diagnostics_names=tuple(str(item[1]) for item in stale),
        diagnostics_messages=tuple(str(item[2]) for item in stale),
        message_counts={'joint_states': int(state_t.size)},
        latency_times_s=latency_t - start,
        latencies_s=latency,
    )
