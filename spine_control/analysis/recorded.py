"""What a recorded run did, ROS-free: the limits it reached (:func:`find_limit_hits`), its
tracking error over the whole run and per recorded motion (:func:`motion_tracking`), the
torque requirement of the recorded motion and the recorded loop latency."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from spine_control.analysis.numerics import DEFAULT_SMOOTHING_S, estimate_acceleration
from spine_control.core import metrics
from spine_control.core.actuator import TorqueMap
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import N_JOINTS, SpineParams
from spine_control.core.requirement import (
    RequirementReport,
    capability_curves,
    torque_requirement,
)
from spine_control.experiment.evaluation import STALE_WORDS, analysis_ramp_cycles
from spine_control.recording.run_data import BagError, RunData

FloatArray = NDArray[np.float64]

LEVEL_ERROR = 2
LEVEL_STALE = 3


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
    positive, negative = capability_curves(torque_map, params)
    report = torque_requirement(data.times_s, data.positions_rad, velocity, acceleration, params,
                                positive_capability=positive, negative_capability=negative)
    return report, velocity, acceleration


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
