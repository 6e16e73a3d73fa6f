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
  without one). θ̈ is estimated from the recorded velocity by :func:`estimate_acceleration`;
* ``tracking_error.png`` — θ_ref − θ per joint over time;
* ``limits.png`` — samples at a limit: coil current ≥ 3 A, torque command at 1.5 N·m,
  |θ| at the 4.5 deg stop, stale diagnostics;
* ``loop_latency.png`` — the plant's measured state → application latency over time, when
  the bag holds ``loop_latency``.

and ``summary.txt`` / ``summary.json``: duration, per-joint RMS and peak tracking error over the
whole run (or ``--window``), the same **per recorded motion** (:func:`motion_tracking`: every
wave ``motion_command`` in the bag, over its full-amplitude part, as ``spine_demo`` reports
it; a motion that is all ramp over its whole length), peak current per coil, limit hits, the
loop latency when recorded, the torque requirement of the recorded motion, and the figures.

**Model only** (no bag; ``--out`` default ``output/report``): the paper's Section III check
for the 4.5 deg / 2 Hz in-phase swing and π/3 motions. The paper model (Eq. 2) is compared
with the inverse dynamics of the MuJoCo multibody chain (:class:`MultibodyInverseDynamics`,
the same MJCF the simulated plant uses, top I-core included), the independent engine that
plays Simscape's part: ``fig4_torque_traces.png``, ``fig10_model_vs_multibody.png``,
``fig11_capability.png`` and one four-panel ``requirement_<motion>.png`` per motion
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
from numpy.typing import ArrayLike, NDArray

from spine_control.analysis import report_plots
from spine_control.analysis.plots import capability_curves_deg, plot_requirement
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
from spine_control.experiment.evaluation import analysis_ramp_cycles
from spine_control.recording.reader import load_run
from spine_control.recording.run_data import BagError, RunData

FloatArray = NDArray[np.float64]

DEFAULT_SMOOTHING_S = 0.1
"""Window of the velocity fit that gives θ̈ from a recording, s (see
:func:`estimate_acceleration`)."""

DEFAULT_MODEL_OUT = Path('output/report')
"""Output directory of the model-only report."""

STALE_WORDS = ('stale', 'timeout', 'timed out')
"""An ERROR diagnostics message containing one of these counts as a stale input (as the demo
counts them); a status of level STALE (3) always does."""

LEVEL_ERROR = 2
LEVEL_STALE = 3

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


# --------------------------------------------------------------------------- numerics


def estimate_acceleration(
    times_s: ArrayLike, velocities: ArrayLike, smoothing_s: float = DEFAULT_SMOOTHING_S
) -> tuple[FloatArray, FloatArray]:
    """Smoothed velocity and acceleration from a recorded velocity series.

    At every sample a least-squares straight line is fitted to the velocity samples within
    ``±smoothing_s / 2`` (by sample count from the median step: ``h = round(smoothing_s /
    (2·median Δt))`` samples each side, fewer at the ends, where the window is one-sided).
    The line's slope is θ̈ and its value at the sample the smoothed θ̇. This rejects the
    encoder velocity noise (≈ 0.06 rad/s rms at 2 kHz, which a plain finite difference
    would turn into tens of rad/s²), is exact for a linear velocity, and scales a sinusoid's
    acceleration by ``3(sin x − x cos x)/x³`` with ``x = π f · smoothing_s``: 0.990 at 1 Hz
    and 0.961 at 2 Hz for the default 0.1 s.

    Args:
        times_s: s, (N,), non-decreasing.
        velocities: rad/s, (N, 5).
        smoothing_s: window length, s, > 0.

    Returns:
        ``(velocity rad/s, acceleration rad/s²)``, each (N, 5).
    """
    t = np.asarray(times_s, dtype=float)
    v = np.asarray(velocities, dtype=float)
    count = t.size
    if count < 2:
        return v.copy(), np.zeros_like(v)
    steps = np.diff(t)
    positive = steps[steps > 0.0]
    step = float(np.median(positive)) if positive.size else 1.0
    half = max(1, round(smoothing_s / (2.0 * step)))
    index = np.arange(count)
    weight = np.zeros(count)
    sum_t = np.zeros(count)
    sum_v = np.zeros_like(v)
    for offset in range(-half, half + 1):
        other = index + offset
        valid = ((other >= 0) & (other < count)).astype(float)
        other = np.clip(other, 0, count - 1)
        weight += valid
        sum_t += valid * t[other]
        sum_v += valid[:, None] * v[other]
    mean_t = sum_t / weight
    mean_v = sum_v / weight[:, None]
    s_tt = np.zeros(count)
    s_tv = np.zeros_like(v)
    for offset in range(-half, half + 1):
        other = index + offset
        valid = ((other >= 0) & (other < count)).astype(float)
        other = np.clip(other, 0, count - 1)
        dt = valid * (t[other] - mean_t)
        s_tt += dt * dt
        s_tv += dt[:, None] * (v[other] - mean_v)
    with np.errstate(invalid='ignore', divide='ignore'):
        slope = np.where(s_tt[:, None] > 0.0, s_tv / s_tt[:, None], 0.0)
    smoothed = mean_v + slope * (t - mean_t)[:, None]
    return smoothed, slope


class MultibodyInverseDynamics:
    """Joint torques of the MuJoCo multibody chain (``mujoco.mj_inverse``), N·m.

    The chain is :func:`spine_sim.chain_model.build_mjcf` — the model the simulated plant
    integrates — without springs, damping or hard stops, so ``qfrc_inverse = M(θ) θ̈ + c + g``
    is the torque the joints must supply, in the sign convention of
    :class:`~spine_control.core.dynamics.ExactModel`. An engine independent of our analytic
    chain: it plays the part of the paper's Simscape model. Satisfies the
    :class:`~spine_control.core.dynamics.DynamicsModel` protocol (batched, ``(..., 5)``).
    """

    def __init__(self, params: SpineParams, include_top_core: bool = True) -> None:
        import mujoco

        from spine_sim.chain_model import build_mjcf

        self._mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_string(build_mjcf(
            params, include_top_core=include_top_core, springs=False, damping=False,
            joint_limits=False))
        self.data = mujoco.MjData(self.model)

    def _rows(self, *arrays: ArrayLike) -> tuple[tuple[int, ...], list[FloatArray]]:
        broadcast = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in arrays))
        shape = broadcast[0].shape
        if not shape or shape[-1] != N_JOINTS:
            raise ValueError(f'expected shape (..., {N_JOINTS}), got {shape}')
        return shape, [a.reshape(-1, N_JOINTS) for a in broadcast]

    def inverse_dynamics(
        self, theta: ArrayLike, dtheta: ArrayLike, ddtheta: ArrayLike
    ) -> FloatArray:
        """τ = M(θ) θ̈ + c(θ, θ̇) + g(θ) by ``mj_inverse``, N·m, shape ``(..., 5)``."""
        shape, (q, dq, ddq) = self._rows(theta, dtheta, ddtheta)
        out = np.empty_like(q)
        for row in range(q.shape[0]):
            self.data.qpos[:], self.data.qvel[:], self.data.qacc[:] = q[row], dq[row], ddq[row]
            self._mujoco.mj_inverse(self.model, self.data)
            out[row] = self.data.qfrc_inverse
        return out.reshape(shape)

    def gravity(self, theta: ArrayLike) -> FloatArray:
        """g(θ), N·m (inverse dynamics at rest)."""
        zeros = np.zeros_like(np.asarray(theta, dtype=float))
        return self.inverse_dynamics(theta, zeros, zeros)

    def coriolis(self, theta: ArrayLike, dtheta: ArrayLike) -> FloatArray:
        """c(θ, θ̇), N·m."""
        theta = np.asarray(theta, dtype=float)
        zeros = np.zeros(np.broadcast_shapes(theta.shape, np.shape(dtheta)))
        return self.inverse_dynamics(theta, dtheta, zeros) - self.gravity(theta + zeros)

    def mass_matrix(self, theta: ArrayLike) -> FloatArray:
        """M(θ), kg·m², ``(..., 5, 5)`` (``mj_fullM``)."""
        shape, (q,) = self._rows(theta)
        out = np.empty((q.shape[0], N_JOINTS, N_JOINTS))
        for row in range(q.shape[0]):
            self.data.qpos[:] = q[row]
            self._mujoco.mj_forward(self.model, self.data)
            self._mujoco.mj_fullM(self.model, out[row], self.data.qM)
        return out.reshape(*shape, N_JOINTS)


def _capabilities(torque_map: TorqueMap, params: SpineParams) -> tuple[Any, Any]:
    return capability_curves(torque_map, params)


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


# --------------------------------------------------------------------------- bag report


@dataclass(frozen=True)
class LimitHits:
    """Samples of a run at a limit (times in s on the run's clock).

    Attributes:
        current_command: times of commands with some coil ≥ 3 A, and the coils per sample.
        current_measured: the same for the measured currents.
        torque: times of torque commands with some joint at ±1.5 N·m, and the joints.
        hard_stop: times of joint states with some |θ| at the 4.5 deg stop, and the joints.
        stale: times, names and messages of stale diagnostics.
    """

    current_command: tuple[FloatArray, list[list[str]]]
    current_measured: tuple[FloatArray, list[list[str]]]
    torque: tuple[FloatArray, list[list[int]]]
    hard_stop: tuple[FloatArray, list[list[int]]]
    stale: tuple[FloatArray, list[str], list[str]]

    def describe(self) -> list[str]:
        """One line per kind of limit that was hit."""
        lines = []
        for label, (times, items) in (
            ('coil current command at/above 3 A', self.current_command),
            ('measured coil current at/above 3 A', self.current_measured),
            ('torque command at the 1.5 N·m limit', self.torque),
            ('joint at the ±4.5 deg hard stop', self.hard_stop),
        ):
            if times.size:
                which = sorted({str(item) for row in items for item in row})
                unit = 'joints' if label.startswith(('torque', 'joint')) else 'coils'
                lines.append(f'{label}: {times.size} samples, first at t = {times[0]:.3f} s '
                             f'({unit} {", ".join(which)})')
        times, names, _ = self.stale
        if times.size:
            lines.append(f'stale input reported {times.size} times, first at t = '
                         f'{times[0]:.3f} s ({", ".join(sorted(set(names)))})')
        return lines

    def as_dict(self) -> dict[str, Any]:
        def entry(times: FloatArray, items: list[list[Any]]) -> dict[str, Any]:
            return {'samples': int(times.size),
                    'first_time_s': float(times[0]) if times.size else None,
                    'which': sorted({item for row in items for item in row})}

        times, names, messages = self.stale
        return {
            'current_command_at_limit': entry(*self.current_command),
            'current_measured_at_limit': entry(*self.current_measured),
            'torque_at_limit': entry(*self.torque),
            'hard_stop': entry(*self.hard_stop),
            'stale_diagnostics': {'count': int(times.size),
                                  'first_time_s': float(times[0]) if times.size else None,
                                  'names': sorted(set(names)),
                                  'messages': sorted(set(messages))},
        }


def find_limit_hits(data: RunData, params: SpineParams) -> LimitHits:
    """Every sample at a limit: current ≥ ``current_limit_a`` (within 1e-9 A, the allocator
    clamps exactly), |τ| ≥ ``torque_limit_nm`` (within 1e-9 N·m), |θ| within 0.02 deg of
    the ±``joint_range_deg`` stop, and diagnostics of level STALE, or ERROR with a stale /
    timeout message."""

    def coils(times: FloatArray, values: FloatArray) -> tuple[FloatArray, list[list[str]]]:
        at = np.abs(values) >= params.current_limit_a - metrics.CURRENT_TOLERANCE_A
        rows = np.flatnonzero(at.any(axis=1)) if values.size else np.empty(0, int)
        return times[rows], [[COIL_LAYOUT[c] for c in np.flatnonzero(at[r])] for r in rows]

    def joints(times: FloatArray, at: NDArray[np.bool_]) -> tuple[FloatArray, list[list[int]]]:
        rows = np.flatnonzero(at.any(axis=1)) if at.size else np.empty(0, int)
        return times[rows], [[int(j) + 1 for j in np.flatnonzero(at[r])] for r in rows]

    torque_at = (np.abs(data.torque_commands_nm)
                 >= params.torque_limit_nm - metrics.TORQUE_TOLERANCE_NM)
    stop_at = (np.abs(data.positions_rad)
               >= params.joint_range_rad - metrics.HARD_STOP_MARGIN_RAD)
    stale = [
        index for index, (level, message) in enumerate(
            zip(data.diagnostics_levels, data.diagnostics_messages, strict=True))
        if level == LEVEL_STALE
        or (level >= LEVEL_ERROR and any(word in message.lower() for word in STALE_WORDS))
    ]
    return LimitHits(
        current_command=coils(data.current_command_times_s, data.current_commands_a),
        current_measured=coils(data.current_times_s, data.currents_a),
        torque=joints(data.torque_times_s, torque_at),
        hard_stop=joints(data.times_s, stop_at),
        stale=(data.diagnostics_times_s[stale] if stale else np.empty(0),
               [data.diagnostics_names[i] for i in stale],
               [data.diagnostics_messages[i] for i in stale]),
    )


def run_tracking(
    data: RunData, window_s: tuple[float, float] | None = None
) -> metrics.TrackingMetrics:
    """RMS and peak of ``θ_ref − θ`` per joint over the joint states in ``window_s`` that
    have a reference (default: all of them). The percentages refer to the largest |θ_ref|
    in the window (the motion's amplitude; the joint range if the reference is all zero).

    Raises:
        BagError: no joint state with a reference in the window.
    """
    errors = data.tracking_errors_rad
    usable = np.all(np.isfinite(errors), axis=1)
    if window_s is not None:
        usable &= metrics.in_window(data.times_s, window_s)
    if not usable.any():
        where = '' if window_s is None else f' in [{window_s[0]:g}, {window_s[1]:g}] s'
        raise BagError(f'{data.source}: no joint state with a recorded reference{where}; '
                       'was joint_reference recorded? (or widen --window)')
    times = data.times_s[usable]
    inside = errors[usable]
    amplitude = float(np.max(np.abs(data.references_rad[usable])))
    if amplitude <= 0.0:
        amplitude = math.radians(4.5)
    return metrics.TrackingMetrics(
        window_s=(float(times[0]), float(times[-1])),
        samples=int(times.size),
        amplitude_rad=amplitude,
        rms_error_rad=np.sqrt(np.mean(inside**2, axis=0)),
        peak_error_rad=np.max(np.abs(inside), axis=0),
    )


DEFAULT_RAMP_CYCLES = 1.0
"""The trajectory generator's default ``ramp_cycles`` (envelope ramp, periods). A bag does not
record the generator's parameters, so :func:`motion_tracking` assumes this one."""


@dataclass(frozen=True)
class RecordedMotion:
    """One wave ``motion_command`` of a run and the tracking error over its full amplitude.

    Attributes:
        command: ``(amplitude_rad, frequency_hz, phase_shift_rad, cycles)`` as recorded.
        commanded_s: when it was recorded (the latest joint-state time), s.
        start_s: when the reference started moving, s.
        tracking: error over the full-amplitude window, % of the commanded amplitude.
    """

    command: tuple[float, float, float, float]
    commanded_s: float
    start_s: float
    tracking: metrics.TrackingMetrics

    def describe(self) -> str:
        amplitude, frequency, phase, cycles = self.command
        count = f'{cycles:g} cycles' if cycles > 0 else 'until stopped'
        return (f'{math.degrees(amplitude):.2f} deg at {frequency:g} Hz, phase '
                f'{math.degrees(phase):.0f} deg, {count}')

    def as_dict(self) -> dict[str, Any]:
        return {'command': list(self.command), 'description': self.describe(),
                'commanded_s': self.commanded_s, 'start_s': self.start_s,
                'tracking': self.tracking.as_dict()}


RECEIVE_LAG_S = 0.2
"""How much later than the trajectory generator a recorder may receive a ``motion_command``,
s of the run's clock (seen: 90 ms of sim time, on a busy 2-core machine with the recorder
on ``/clock``): the command's recorded time may follow the motion it started by this much."""

REST_VELOCITY_RAD_S = 1e-6
"""A reference velocity at most this counts as at rest, rad/s (as
:func:`~spine_control.core.metrics.detect_motion_start` decides)."""


def command_time(data: RunData, commanded_s: float, floor_s: float = -math.inf) -> float:
    """When a recorded ``motion_command`` reached the generator at the latest, s.

    A message without a header is timed by the latest joint state the recorder had received
    (:mod:`spine_control.recording.reader`): a busy recorder can receive the command after the
    generator has already started the motion, which the start detection would then miss by
    a sample or more. So when the reference is moving at ``commanded_s`` and was at rest less
    than :data:`RECEIVE_LAG_S` before (and not before ``floor_s``: the previous command or
    the previous motion's end), the last rest sample is the command's time; otherwise
    ``commanded_s``.
    """
    t = data.reference_times_s
    moving = np.any(np.abs(data.reference_velocities_rad_s) > REST_VELOCITY_RAD_S, axis=1)
    at = int(np.searchsorted(t, commanded_s, side='right')) - 1
    if at < 0 or not moving[at]:
        return commanded_s
    rest = np.flatnonzero(~moving[:at])
    if rest.size and t[rest[-1]] >= max(floor_s, commanded_s - RECEIVE_LAG_S):
        return float(t[rest[-1]])
    return commanded_s


def motion_tracking(data: RunData,
                    ramp_cycles: float = DEFAULT_RAMP_CYCLES) -> list[RecordedMotion]:
    """The tracking error of every wave motion the run recorded, one window per motion.

    For each ``motion_command`` with a positive amplitude and frequency: the start is the
    first reference sample moving after the command (as ``spine_demo`` finds it; the
    command's time as :func:`command_time` corrects it), the window its full-amplitude part
    (:func:`~spine_control.core.metrics.wave_tracking` with ``ramp_cycles`` periods of ramp,
    or the whole motion when it is all ramp:
    :func:`spine_control.experiment.evaluation.analysis_ramp_cycles`; a motion ``until
    stopped`` or cut short by the next command ends there), the percentages
    refer to the commanded amplitude. Commands the reference never followed (refused, or a
    stop) and windows without samples are left out.
    """
    motions = []
    times = data.motion_command_times_s.tolist()
    floor = -math.inf
    for index, (commanded_s, row) in enumerate(zip(times, data.motion_commands.tolist(),
                                                   strict=True)):
        amplitude, frequency, phase, cycles = row
        after = command_time(data, commanded_s, floor)
        floor = max(floor, commanded_s)
        if not (amplitude > 0.0 and frequency > 0.0 and cycles >= 0.0):
            continue
        until = times[index + 1] if index + 1 < len(times) else None
        try:
            found = metrics.wave_tracking(data.times_s, data.positions_rad,
                                          data.reference_times_s, data.reference_positions_rad,
                                          data.reference_velocities_rad_s, after, row,
                                          analysis_ramp_cycles(cycles, ramp_cycles), until)
        except ValueError:  # all ramp, or no samples / reference in the window
            continue
        if found is not None:
            start, tracking = found
            if cycles > 0.0:
                floor = max(floor, start + cycles / frequency)
            motions.append(RecordedMotion((amplitude, frequency, phase, cycles), commanded_s,
                                          start, tracking))
    return motions


def recorded_requirement(
    data: RunData, params: SpineParams, torque_map: TorqueMap,
    smoothing_s: float = DEFAULT_SMOOTHING_S,
) -> tuple[RequirementReport, FloatArray, FloatArray]:
    """Torque requirement of the recorded motion (paper model and exact chain with the top
    core) and the actuator torque τ + Kθ with its 3 A capability margin.

    θ̈ and the smoothed θ̇ come from :func:`estimate_acceleration` of the recorded velocity
    (of the recorded position when the velocity was not sent); θ is the recorded position.

    Returns:
        ``(report, smoothed velocity rad/s (N, 5), acceleration rad/s² (N, 5))``.
    """
    source = data.velocities_rad_s
    if not np.all(np.isfinite(source)):
        _, source = estimate_acceleration(data.times_s, data.positions_rad, smoothing_s)
    velocity, acceleration = estimate_acceleration(data.times_s, source, smoothing_s)
    positive, negative = _capabilities(torque_map, params)
    report = torque_requirement(data.times_s, data.positions_rad, velocity, acceleration, params,
                                positive_capability=positive, negative_capability=negative)
    return report, velocity, acceleration


@dataclass
class Report:
    """A written report: its summary (JSON-able), figures and their files."""

    summary: dict[str, Any]
    figures: dict[str, Figure] = field(default_factory=dict)
    paths: dict[str, Path] = field(default_factory=dict)
    requirements: dict[str, RequirementReport] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


def command_angles(data: RunData) -> FloatArray:
    """The angle of each torque command, rad, (P, 5): the look-up angle it carried
    (:attr:`RunData.torque_angles_rad`), else the measured angle interpolated to its time
    (old bags, stale-input zeros, a hand-built RunData without angles)."""
    measured = np.column_stack([np.interp(data.torque_times_s, data.times_s,
                                          data.positions_rad[:, j]) for j in range(N_JOINTS)])
    if data.torque_angles_rad.shape != measured.shape:
        return measured
    return np.where(np.isnan(data.torque_angles_rad), measured, data.torque_angles_rad)


def latency_summary(data: RunData) -> dict[str, float] | None:
    """Samples, median and maximum of the recorded ``loop_latency`` (ms), None without any."""
    values = data.latencies_s[np.isfinite(data.latencies_s)]
    if not values.size:
        return None
    return {'samples': int(values.size), 'median': float(np.median(values)) * 1e3,
            'max': float(values.max()) * 1e3}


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
    positive, negative = _capabilities(torque_map, params)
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

