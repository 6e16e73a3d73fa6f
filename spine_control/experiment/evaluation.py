"""Evaluation of a recorded run, ROS-free: one motion's tracking error, limits and loop
latency (:func:`analyse_motion`), its text and JSON summaries."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from spine_control.core import metrics
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import N_JOINTS
from spine_control.experiment.motions import Motion

TARGET_RMS_PERCENT = 5.0
"""Issue target: per-joint RMS tracking error after the start ramp, % of the amplitude."""

STALE_WORDS = ('stale', 'timeout', 'timed out')
"""A diagnostics message at ERROR level containing one of these counts as a stale input (the
demo's observer and ``spine_analyze report`` count them so; the report also counts every status
of level STALE)."""



@dataclass
class MotionResult:
    """Analysis of one motion of the run.

    Attributes:
        motion: the motion.
        command_sim_s: plant time at which it was commanded, s.
        start_s: when its reference started moving, s.
        tracking: error over its full-amplitude part (the whole motion when it is all
            ramp, :func:`analysis_ramp_cycles`).
        limits: limits reached from the start to the end of the motion.
        stale: stale-input reports ``(time s, node, message)`` during it.
        loop_latency_ms: median and maximum of the plant's ``loop_latency`` samples during
            the motion, ms; ``None`` when none was received.
    """

    motion: Motion
    command_sim_s: float
    start_s: float
    tracking: metrics.TrackingMetrics
    limits: metrics.LimitReport
    stale: list[tuple[float, str, str]] = field(default_factory=list)
    loop_latency_ms: tuple[float, float] | None = None

    @property
    def meets_target(self) -> bool:
        """Per-joint RMS < 5 % of the amplitude, no over-current, never both coils."""
        return bool(
            np.all(self.tracking.rms_error_percent < TARGET_RMS_PERCENT)
            and not self.limits.over_current_command
            and not self.limits.over_current_measured
            and not self.limits.both_coils_commanded
        )


CLOCK_MISMATCH_S = 0.5
"""References stamped further than this from the states received with them are on another
clock than the plant's, s (on one clock: a period or two; an observer busy with one topic
delays it by up to its queue, 1 s, but not all the time)."""


def analysis_ramp_cycles(cycles: float, ramp_cycles: float) -> float:
    """The ramp (periods) a wave's tracking window leaves out at each end: the generator's
    ``ramp_cycles``, or 0 for a motion that is all ramp (``0 < cycles <= 2 · ramp_cycles``:
    its full-amplitude part is at most an instant), which is then measured as a whole.

    ``spine_analyze report`` applies the same rule to the motions of a bag.
    """
    return 0.0 if 0.0 < cycles <= 2.0 * ramp_cycles else ramp_cycles


def reference_lead_s(data: dict[str, np.ndarray], after_s: float) -> float:
    """How far ahead of the plant's stamps the generator stamps its references, s: of the
    references received after the state stamped ``after_s``, the ``ref_t − ref_state_t``
    (reference stamp minus the stamp of the state received just before it) closest to zero.

    A period or less when both stamp the same time; the observer falling behind on one
    topic makes single samples look further apart, never all of them. Seconds when they
    are on two clocks: e.g. a paced ``sim_plant`` whose stamps fall behind the wall clock by
    every step it dropped, while the generator stamps wall time. 0 without such references.
    """
    after = data['ref_state_t'] >= after_s
    lead = (data['ref_t'] - data['ref_state_t'])[after]
    return float(lead[np.argmin(np.abs(lead))]) if lead.size else 0.0


def _between(t: np.ndarray, values: np.ndarray, begin: float, end: float) -> np.ndarray:
    inside = (t >= begin) & (t <= end)
    return values[inside]


def analyse_motion(
    data: dict[str, np.ndarray],
    motion: Motion,
    command_sim_s: float,
    stale: list[tuple[float, str, str]] | None = None,
) -> MotionResult:
    """Tracking error over the motion's full-amplitude window (the whole motion when it is
    all ramp), limits and loop latency over the motion.

    ``data`` holds the series of :meth:`GraphRecorder.arrays` (``latency_t`` / ``latency``
    optional), all on the plant's clock: sim time from 0 in lockstep, wall time in paced mode.

    With ``ref_state_t`` in ``data`` (the observer's), references stamped on another clock
    than the states (:func:`reference_lead_s`) are refused: compared by their stamps, they
    would give numbers that mean nothing.

    Raises:
        ValueError: the reference and the states are on two clocks, the reference never
            moved after the command, or no data in the window.
    """
    lead = reference_lead_s(data, command_sim_s) if 'ref_state_t' in data else 0.0
    if abs(lead) > CLOCK_MISMATCH_S:
        raise ValueError(
            f'{motion.name}: joint_reference is stamped {lead:+.3f} s from the joint_states '
            'received with it: the generator and the plant stamp two clocks, so their samples '
            'cannot be compared (a paced sim_plant stamps wall time less the steps it '
            "dropped: see dropped_steps on its /diagnostics; lockstep, or a machine that "
            'keeps up, has one clock)')
    found = metrics.wave_tracking(data['state_t'], data['state_position'], data['ref_t'],
                                  data['ref_position'], data['ref_velocity'], command_sim_s,
                                  motion.command,
                                  analysis_ramp_cycles(motion.cycles, motion.ramp_cycles))
    if found is None:
        raise ValueError(f'{motion.name}: the reference never moved after the command')
    start, tracking = found
    begin, end = start, start + motion.duration_s
    limits = metrics.limit_report(
        _between(data['command_t'], data['command'], begin, end),
        _between(data['current_t'], data['current'], begin, end),
        _between(data['torque_t'], data['torque'], begin, end),
        _between(data['state_t'], data['state_position'], begin, end),
        stale_events=len(stale or []),
    )
    latency = (_between(data['latency_t'], data['latency'], begin, end) if 'latency' in data
               else np.empty(0))
    latency_ms = ((float(np.median(latency)) * 1e3, float(latency.max()) * 1e3)
                  if latency.size else None)
    return MotionResult(motion, command_sim_s, start, tracking, limits, list(stale or []),
                        latency_ms)


def format_result(result: MotionResult) -> str:
    """The human-readable summary of one motion."""
    motion, tracking, limits = result.motion, result.tracking, result.limits
    begin, end = tracking.window_s
    lines = [
        f'{motion.name}: {math.degrees(motion.amplitude_rad):.2f} deg at '
        f'{motion.frequency_hz:g} Hz, phase {math.degrees(motion.phase_shift_rad):.0f} deg, '
        f'{motion.cycles:g} cycles (started at sim t = {result.start_s:.3f} s; error over '
        f'{begin - result.start_s:.2f}..{end - result.start_s:.2f} s after the start, '
        f'{tracking.samples} samples)',
        '  joint     RMS error          peak error',
    ]
    for j in range(N_JOINTS):
        lines.append(
            f'  joint_{j + 1}  {tracking.rms_error_deg[j]:7.4f} deg '
            f'{tracking.rms_error_percent[j]:6.2f} %  {tracking.peak_error_deg[j]:7.4f} deg '
            f'{tracking.peak_error_percent[j]:6.2f} %'
        )
    commanded = ' '.join(
        f'{label}={value:.2f}'
        for label, value in zip(COIL_LAYOUT, limits.peak_command_a, strict=True)
    )
    measured = ' '.join(
        f'{label}={value:.2f}'
        for label, value in zip(COIL_LAYOUT, limits.peak_measured_a, strict=True)
    )
    lines.append(f'  peak coil current commanded, A: {commanded}')
    lines.append(f'  peak coil current measured,  A: {measured}')
    if result.loop_latency_ms is not None:
        median, peak = result.loop_latency_ms
        lines.append(f'  loop latency (state -> application, the plant\'s p90 per second): '
                     f'median {median:.2f} ms, max {peak:.2f} ms')
    hits = limits.describe()
    none = 'none (3 A, 1.5 N·m, ±4.5 deg, one coil per joint, no stale input)'
    lines.append('  limits hit: ' + ('; '.join(hits) if hits else none))
    verdict = 'yes' if result.meets_target else 'NO'
    lines.append(
        f'  target (RMS < {TARGET_RMS_PERCENT:g} % of amplitude on every joint, <= 3 A, '
        f'one coil): {verdict}'
    )
    return '\n'.join(lines)
