"""Run analysis of recorded closed-loop series: tracking error and limit checks, ROS-free.

Used by the demo (``spine_demo``), the system tests and offline reports on recorded runs.
Inputs are plain arrays: sample times in s (one clock for all series, e.g. the plant's sim
time from message stamps), joint angles in rad (deviations from straight), currents in A,
torques in N·m.

Tracking error is measured at the *measured* samples: the reference series (sent at its own
rate) is linearly interpolated to the measurement times, ``e = θ_ref(t) − θ(t)``, and only
samples inside an analysis window count — normally the full-amplitude part of a wave motion,
after its start ramp and before its stop ramp (:func:`wave_window`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spine_control.core.params import N_JOINTS

FloatArray = NDArray[np.float64]

CURRENT_LIMIT_A = 3.0
"""Coil current limit of the paper (Sec. II-D), A."""

TORQUE_LIMIT_NM = 1.5
"""Actuator torque limit of the paper (Sec. II-D), N·m."""

HARD_STOP_RAD = math.radians(4.5)
"""Mechanical joint range (±4.5 deg), rad."""

CURRENT_TOLERANCE_A = 1e-9
"""Numerical slack on the current limit, A (the allocator clamps exactly)."""

MEASURED_CURRENT_TOLERANCE_A = 0.05
"""Slack on *measured* currents, A: the PI current loop may overshoot its set-point briefly."""

TORQUE_TOLERANCE_NM = 1e-9
"""A commanded torque within this of the limit counts as limited, N·m."""

HARD_STOP_MARGIN_RAD = math.radians(0.02)
"""A joint within this of ±4.5 deg counts as at the hard stop, rad."""

COIL_ON_A = 1e-6
"""A coil current above this counts as driven, A."""


def _series(name: str, values: ArrayLike, columns: int | None = None) -> FloatArray:
    array = np.asarray(values, dtype=float)
    if columns is None:
        if array.ndim != 1:
            raise ValueError(f'{name}: expected a 1-D series, got shape {array.shape}')
    elif array.ndim != 2 or array.shape[1] != columns:
        raise ValueError(f'{name}: expected shape (n, {columns}), got {array.shape}')
    return array


def wave_window(
    start_time_s: float, frequency_hz: float, cycles: float, ramp_time_s: float | None = None
) -> tuple[float, float]:
    """The full-amplitude part of a :class:`~spine_control.core.trajectory.WaveMotion`.

    Args:
        start_time_s: when the motion started, s.
        frequency_hz: its frequency, Hz, > 0.
        cycles: its number of periods, > 0.
        ramp_time_s: its envelope ramp, s; one period when omitted (the WaveMotion default,
            shortened to half the motion for short motions, as WaveMotion does).

    Returns:
        ``(t_begin, t_end)`` in s: after the start ramp, before the stop ramp. Empty
        (``t_begin >= t_end``) when the motion is all ramp.
    """
    if not (frequency_hz > 0.0 and cycles > 0.0):
        raise ValueError('frequency_hz and cycles must be > 0')
    duration = cycles / frequency_hz
    ramp = 1.0 / frequency_hz if ramp_time_s is None else ramp_time_s
    ramp = min(ramp, 0.5 * duration)
    return start_time_s + ramp, start_time_s + duration - ramp


MOTION_START_LOOKBACK_S = 0.5
"""How far before the command time the start of a motion may lie, s: the command's time is
when an observer (the demo, a recorder on its own /clock) saw it go out or come in, and the
generator may have started the motion earlier than that observer's clock says."""


def detect_motion_start(
    times_s: ArrayLike, velocities: ArrayLike, after_s: float, threshold: float = 1e-6,
    lookback_s: float = MOTION_START_LOOKBACK_S,
) -> float | None:
    """Start of the motion that is under way at or after ``after_s``.

    The first sample at or after ``after_s`` with any reference velocity off zero belongs
    to the motion; its start is the last sample at rest before the moving run that sample
    is in, looked for back to ``after_s - lookback_s`` (so an observer whose clock saw the
    command late, or a recorder that received it late, finds the same start as one that
    saw it early).

    Args:
        times_s: reference sample times, s, (n,).
        velocities: reference velocities, rad/s, (n, 5).
        after_s: the command's time, s.
        threshold: |velocity| above this counts as moving, rad/s.
        lookback_s: how far before ``after_s`` the moving run is followed back, s; a run
            still moving there (a command given during another motion) starts at its first
            sample after ``after_s``.

    Returns:
        The time in s of the last sample at rest before the motion (the motion's start to
        within one reference period), or ``None`` if it never moves.
    """
    t = _series('times_s', times_s)
    v = _series('velocities', velocities, N_JOINTS)
    if t.shape[0] != v.shape[0]:
        raise ValueError('times_s and velocities differ in length')
    moving = np.any(np.abs(v) > threshold, axis=1)
    hits = np.flatnonzero((t >= after_s) & moving)
    if hits.size == 0:
        return None
    first = int(hits[0])
    k = first
    while k > 0 and moving[k - 1] and t[k - 1] >= after_s - lookback_s:
        k -= 1
    if k > 0 and not moving[k - 1]:
        return float(t[k - 1])
    if k == 0 and k < first:
        return float(t[0])  # moving since the first sample: as early as it is known
    return float(t[first - 1]) if first > 0 and t[first - 1] >= after_s else float(t[first])


@dataclass(frozen=True)
class TrackingMetrics:
    """Tracking error of joints 1..5 over one analysis window.

    Attributes:
        window_s: ``(t_begin, t_end)``, s.
        samples: number of measured samples in the window.
        amplitude_rad: the amplitude the percentages refer to, rad.
        rms_error_rad: RMS of ``θ_ref − θ`` per joint, rad, (5,).
        peak_error_rad: max |θ_ref − θ| per joint, rad, (5,).
    """

    window_s: tuple[float, float]
    samples: int
    amplitude_rad: float
    rms_error_rad: FloatArray
    peak_error_rad: FloatArray

    @property
    def rms_error_deg(self) -> FloatArray:
        """RMS error per joint, deg."""
        return np.degrees(self.rms_error_rad)

    @property
    def peak_error_deg(self) -> FloatArray:
        """Peak error per joint, deg."""
        return np.degrees(self.peak_error_rad)

    @property
    def rms_error_percent(self) -> FloatArray:
        """RMS error per joint, % of the amplitude."""
        return 100.0 * self.rms_error_rad / self.amplitude_rad

    @property
    def peak_error_percent(self) -> FloatArray:
        """Peak error per joint, % of the amplitude."""
        return 100.0 * self.peak_error_rad / self.amplitude_rad

    def as_dict(self) -> dict[str, object]:
        """Plain-Python summary (lists, floats) for JSON or npz metadata."""
        return {
            'window_s': list(self.window_s),
            'samples': self.samples,
            'amplitude_rad': self.amplitude_rad,
            'rms_error_deg': self.rms_error_deg.tolist(),
            'peak_error_deg': self.peak_error_deg.tolist(),
            'rms_error_percent': self.rms_error_percent.tolist(),
            'peak_error_percent': self.peak_error_percent.tolist(),
        }


EDGE_TOLERANCE_S = 1e-9
"""A sample this close outside a window edge counts as inside, s: window edges computed from
sample times (start + ramp) land on samples, and which side rounding puts them on must not
depend on the time base (absolute sim stamps in the demo, re-based times in a bag)."""


def in_window(times_s: ArrayLike, window_s: tuple[float, float]) -> NDArray[np.bool_]:
    """Which of ``times_s`` lie in ``[begin, end]`` (within :data:`EDGE_TOLERANCE_S`)."""
    t = np.asarray(times_s, dtype=float)
    return (t >= float(window_s[0]) - EDGE_TOLERANCE_S) & (
        t <= float(window_s[1]) + EDGE_TOLERANCE_S)


def tracking_error(
    state_times_s: ArrayLike,
    positions: ArrayLike,
    reference_times_s: ArrayLike,
    reference_positions: ArrayLike,
    window_s: tuple[float, float],
    amplitude_rad: float,
) -> TrackingMetrics:
    """RMS and peak tracking error per joint inside ``window_s``.

    Args:
        state_times_s: measurement times, s, (n,).
        positions: measured angles, rad, (n, 5).
        reference_times_s: reference times, s, (m,), strictly increasing after sorting.
        reference_positions: reference angles, rad, (m, 5).
        window_s: ``(t_begin, t_end)``, s; measurement samples with t_begin <= t <= t_end
            count, and the reference must cover the window.
        amplitude_rad: amplitude for the percentages, rad, > 0.

    Raises:
        ValueError: bad shapes, a non-positive amplitude, no samples in the window, or a
            reference that does not cover it.
    """
    t = _series('state_times_s', state_times_s)
    q = _series('positions', positions, N_JOINTS)
    tr = _series('reference_times_s', reference_times_s)
    qr = _series('reference_positions', reference_positions, N_JOINTS)
    if t.shape[0] != q.shape[0] or tr.shape[0] != qr.shape[0]:
        raise ValueError('times and values differ in length')
    if not (amplitude_rad > 0.0 and math.isfinite(amplitude_rad)):
        raise ValueError(f'amplitude_rad: must be finite and > 0, got {amplitude_rad!r}')
    begin, end = float(window_s[0]), float(window_s[1])
    inside = in_window(t, (begin, end))
    if not inside.any():
        raise ValueError(f'no measured samples in the window [{begin:.4f}, {end:.4f}] s')
    order = np.argsort(tr, kind='stable')
    tr, qr = tr[order], qr[order]
    if tr.size == 0 or tr[0] > begin + EDGE_TOLERANCE_S or tr[-1] < end - EDGE_TOLERANCE_S:
        covered = f'[{tr[0]:.4f}, {tr[-1]:.4f}]' if tr.size else 'nothing'
        raise ValueError(
            f'the reference covers {covered} s, not the window [{begin:.4f}, {end:.4f}] s'
        )
    times = t[inside]
    reference = np.column_stack([np.interp(times, tr, qr[:, j]) for j in range(N_JOINTS)])
    error = reference - q[inside]
    return TrackingMetrics(
        window_s=(begin, end),
        samples=int(times.size),
        amplitude_rad=float(amplitude_rad),
        rms_error_rad=np.sqrt(np.mean(error**2, axis=0)),
        peak_error_rad=np.max(np.abs(error), axis=0),
    )


def wave_tracking(
    state_times_s: ArrayLike,
    positions: ArrayLike,
    reference_times_s: ArrayLike,
    reference_positions: ArrayLike,
    reference_velocities: ArrayLike,
    commanded_s: float,
    command: Sequence[float],
    ramp_cycles: float = 1.0,
    until_s: float | None = None,
) -> tuple[float, TrackingMetrics] | None:
    """Start and full-amplitude tracking error of one wave ``motion_command``.

    The start is the first reference sample moving after ``commanded_s``
    (:func:`detect_motion_start`); the window is the motion's full-amplitude part
    (:func:`wave_window` with ``ramp_cycles`` periods of ramp), or for ``cycles`` 0 (until
    stopped) everything after the start ramp; ``until_s`` (e.g. the next command) ends it
    earlier. Percentages refer to the commanded amplitude.

    Args:
        command: ``(amplitude_rad, frequency_hz, phase_shift_rad, cycles)``, amplitude and
            frequency > 0, cycles >= 0; the other series as in :func:`tracking_error`,
            ``reference_velocities`` rad/s, (m, 5).

    Returns:
        ``(start_s, metrics)``, or ``None`` when the reference never moved after the command.

    Raises:
        ValueError: as :func:`tracking_error` (e.g. an all-ramp motion: no samples).
    """
    amplitude, frequency, _, cycles = (float(value) for value in command)
    start = detect_motion_start(reference_times_s, reference_velocities, commanded_s)
    if start is None:
        return None
    ramp_s = ramp_cycles / frequency
    if cycles > 0.0:
        begin, end = wave_window(start, frequency, cycles, ramp_s)
    else:  # until stopped: up to the end of the recorded series
        begin = start + ramp_s
        end = min(float(np.max(_series('state_times_s', state_times_s))),
                  float(np.max(_series('reference_times_s', reference_times_s))))
    if until_s is not None:
        end = min(end, until_s)
    return start, tracking_error(state_times_s, positions, reference_times_s,
                                 reference_positions, (begin, end), amplitude)


@dataclass(frozen=True)
class LimitReport:
    """Which limits a run reached.

    Attributes:
        peak_command_a: max commanded current per coil, A, (10,) in COIL_LAYOUT order.
        peak_measured_a: max measured current per coil, A, (10,) (NaN without data).
        over_current_command: some command exceeded 3 A.
        over_current_measured: some measured current exceeded 3 A + the PI-overshoot slack.
        both_coils_commanded: some command drove both coils of a joint at once.
        both_coils_samples: number of such command samples.
        torque_limited: some commanded torque reached ±1.5 N·m (per joint, (5,)).
        hard_stop: some joint reached ±4.5 deg (per joint, (5,)).
        peak_position_rad: max |θ| per joint, rad, (5,).
        stale_events: number of stale-input reports seen (diagnostics).
    """

    peak_command_a: FloatArray
    peak_measured_a: FloatArray
    over_current_command: bool
    over_current_measured: bool
    both_coils_commanded: bool
    both_coils_samples: int
    torque_limited: NDArray[np.bool_]
    hard_stop: NDArray[np.bool_]
    peak_position_rad: FloatArray
    stale_events: int

    @property
    def any_limit(self) -> bool:
        """True when any limit or fault was reached."""
        return bool(
            self.over_current_command
            or self.over_current_measured
            or self.both_coils_commanded
            or self.torque_limited.any()
            or self.hard_stop.any()
            or self.stale_events > 0
        )

    def describe(self) -> list[str]:
        """One line per limit that was hit; empty when none was."""
        lines = []
        if self.over_current_command:
            lines.append(f'commanded current above {CURRENT_LIMIT_A} A')
        if self.over_current_measured:
            lines.append(f'measured current above {CURRENT_LIMIT_A} A')
        if self.both_coils_commanded:
            lines.append(f'both coils of a joint commanded ({self.both_coils_samples} samples)')
        for index in np.flatnonzero(self.torque_limited):
            lines.append(f'joint_{index + 1}: torque limit {TORQUE_LIMIT_NM} N·m reached')
        for index in np.flatnonzero(self.hard_stop):
            lines.append(f'joint_{index + 1}: hard stop ±4.5 deg reached')
        if self.stale_events:
            lines.append(f'stale input reported {self.stale_events} times')
        return lines

    def as_dict(self) -> dict[str, object]:
        """Plain-Python summary for JSON or npz metadata."""
        return {
            'peak_command_a': self.peak_command_a.tolist(),
            'peak_measured_a': self.peak_measured_a.tolist(),
            'over_current_command': self.over_current_command,
            'over_current_measured': self.over_current_measured,
            'both_coils_commanded': self.both_coils_commanded,
            'both_coils_samples': self.both_coils_samples,
            'torque_limited': self.torque_limited.tolist(),
            'hard_stop': self.hard_stop.tolist(),
            'peak_position_deg': np.degrees(self.peak_position_rad).tolist(),
            'stale_events': self.stale_events,
            'limits_hit': self.describe(),
        }


def limit_report(
    current_commands: ArrayLike,
    measured_currents: ArrayLike | None = None,
    torque_commands: ArrayLike | None = None,
    positions: ArrayLike | None = None,
    stale_events: int = 0,
) -> LimitReport:
    """Check a run against the paper's limits (3 A, 1.5 N·m, ±4.5 deg, one coil per joint).

    Args:
        current_commands: commanded coil currents, A, (n, 10) in COIL_LAYOUT order.
        measured_currents: measured coil currents, A, (k, 10), optional.
        torque_commands: commanded joint torques, N·m, (p, 5), optional.
        positions: measured angles, rad, (q, 5), optional.
        stale_events: number of stale-input diagnostics seen.
    """
    commands = _series('current_commands', current_commands, 2 * N_JOINTS)
    nan10 = np.full(2 * N_JOINTS, np.nan)
    peak_command = np.max(np.abs(commands), axis=0) if commands.size else nan10.copy()
    pairs = np.abs(commands).reshape(-1, N_JOINTS, 2) > COIL_ON_A
    both = np.all(pairs, axis=2).any(axis=1)
    if measured_currents is not None:
        measured = _series('measured_currents', measured_currents, 2 * N_JOINTS)
        peak_measured = np.max(np.abs(measured), axis=0) if measured.size else nan10.copy()
    else:
        peak_measured = nan10.copy()
    torque_limited = np.zeros(N_JOINTS, dtype=bool)
    if torque_commands is not None:
        torques = _series('torque_commands', torque_commands, N_JOINTS)
        if torques.size:
            peak_torque = np.max(np.abs(torques), axis=0)
            torque_limited = peak_torque >= TORQUE_LIMIT_NM - TORQUE_TOLERANCE_NM
    peak_position = np.full(N_JOINTS, np.nan)
    hard_stop = np.zeros(N_JOINTS, dtype=bool)
    if positions is not None:
        q = _series('positions', positions, N_JOINTS)
        if q.size:
            peak_position = np.max(np.abs(q), axis=0)
            hard_stop = peak_position >= HARD_STOP_RAD - HARD_STOP_MARGIN_RAD
    return LimitReport(
        peak_command_a=peak_command,
        peak_measured_a=peak_measured,
        over_current_command=bool(np.nanmax(peak_command, initial=0.0)
                                  > CURRENT_LIMIT_A + CURRENT_TOLERANCE_A),
        over_current_measured=bool(np.nanmax(peak_measured, initial=0.0)
                                   > CURRENT_LIMIT_A + MEASURED_CURRENT_TOLERANCE_A),
        both_coils_commanded=bool(both.any()),
        both_coils_samples=int(both.sum()),
        torque_limited=torque_limited,
        hard_stop=hard_stop,
        peak_position_rad=peak_position,
        stale_events=int(stale_events),
    )
