"""``spine_analyze report`` without ROS: the acceleration estimate, the model-only report
against independent inverse dynamics, and the tracking of each motion of a run."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from spine_control.analysis import analyze, numerics, recorded, report
from spine_control.analysis.report_plots import find_line
from spine_control.core.actuator import default_torque_map
from spine_control.core.dynamics import ExactModel, PaperModel
from spine_control.core.params import load_spine_params
from spine_control.core.trajectory import WaveMotion
from spine_control.recording.run_data import RunData

PARAMS = load_spine_params()
TORQUE_MAP = default_torque_map()


# --------------------------------------------------------------------------- numerics


def test_acceleration_estimate_is_exact_for_linear_velocity_and_known_for_a_sine():
    t = np.arange(2001) / 1000.0
    linear = np.outer(0.3 + 2.5 * t, np.arange(1, 6))
    velocity, acceleration = numerics.estimate_acceleration(t, linear, 0.1)
    np.testing.assert_allclose(acceleration, np.tile(2.5 * np.arange(1, 6), (t.size, 1)),
                               rtol=1e-9)
    np.testing.assert_allclose(velocity, linear, rtol=1e-9)
    omega = 2 * math.pi
    sine = np.tile(np.sin(omega * t)[:, None], (1, 5))
    _, acceleration = numerics.estimate_acceleration(t, sine, 0.1)
    x = math.pi * 0.1
    gain = 3 * (math.sin(x) - x * math.cos(x)) / x**3  # documented attenuation (0.990)
    interior = slice(60, -60)
    np.testing.assert_allclose(acceleration[interior, 0],
                               gain * omega * np.cos(omega * t[interior]), rtol=0, atol=2e-3)


# --------------------------------------------------------------------------- model report


def test_model_report_multibody_agrees_with_the_exact_chain(tmp_path):
    result = report.model_report(PARAMS, TORQUE_MAP, tmp_path / 'model')
    exact = ExactModel(PARAMS, include_top_core=True)
    paper = PaperModel(PARAMS)
    assert set(result.requirements) == {'swing_4p5deg_2hz', 'phase_4p5deg_2hz'}
    for column, requirement in enumerate(result.requirements.values()):
        q = requirement.positions_rad
        omega = 2 * math.pi * 2.0
        t = requirement.times_s
        phase_shift = (0.0, math.pi / 3)[column]
        phase = omega * t[:, None] - phase_shift * np.arange(5)
        np.testing.assert_allclose(q, math.radians(4.5) * np.sin(phase), atol=1e-15)
        dq = math.radians(4.5) * omega * np.cos(phase)
        ddq = -math.radians(4.5) * omega**2 * np.sin(phase)
        # MuJoCo's mj_inverse (the report's multibody) vs our analytic chain: two engines.
        np.testing.assert_allclose(requirement.torque_exact_nm, exact.inverse_dynamics(q, dq, ddq),
                                   rtol=0, atol=1e-9)
        np.testing.assert_allclose(requirement.torque_paper_nm, paper.inverse_dynamics(q, dq, ddq),
                                   rtol=0, atol=1e-12)
        # The Fig. 10 figure plots exactly these series.
        figure = result.figures['fig10_model_vs_multibody']
        for j in range(1, 6):
            np.testing.assert_array_equal(
                find_line(figure, f'{column}_dashed_{j}').get_ydata(),
                requirement.torque_exact_nm[:, j - 1])
            np.testing.assert_array_equal(
                find_line(figure, f'{column}_solid_{j}').get_xdata(), np.degrees(q[:, j - 1]))
        traces = result.figures['fig4_torque_traces']
        np.testing.assert_array_equal(find_line(traces, f'{column}_model_1').get_ydata(),
                                      requirement.torque_paper_nm[:, 0])
        capability = result.figures['fig11_capability']
        np.testing.assert_allclose(
            find_line(capability, f'{column}_solid_1').get_ydata(),
            requirement.torque_exact_nm[:, 0] + q[:, 0] * PARAMS.spring_rates_nm_per_rad[0])
    swing = result.summary['motions'][0]
    # The paper: the model's torque is "marginally lower than simulation" on every joint.
    assert all(value > 0 for value in swing['peak_model_below_multibody_percent'])
    assert swing['peak_torque_multibody_nm'][0] == pytest.approx(1.077, abs=5e-4)
    assert swing['multibody_vs_exact_max_nm'] < 1e-9
    assert swing['feasible'] is False and result.summary['motions'][1]['feasible'] is True


def test_model_only_cli_writes_its_figures(tmp_path, capsys):
    out = tmp_path / 'model_cli'
    assert analyze.main(['report', '--out', str(out), '--json']) == 0
    summary = json.loads(capsys.readouterr().out)
    for name in ('fig4_torque_traces', 'fig10_model_vs_multibody', 'fig11_capability',
                 'requirement_swing_4p5deg_2hz', 'requirement_phase_4p5deg_2hz'):
        png = out / f'{name}.png'
        assert png.stat().st_size > 10_000 and summary['figures'][name] == str(png)
    assert (out / 'summary.txt').read_text().startswith('Model-only report')


# --------------------------------------------------------------------------- motion tracking


def _run_with_motions(commands: list[tuple[float, list[float]]], error_fraction: float,
                      duration_s: float = 10.0) -> RunData:
    """1 kHz states following the WaveMotions of ``commands`` (time, motion_command) with a
    constant error of ``error_fraction`` of each motion's amplitude on every joint."""
    t = np.arange(round(duration_s * 1000)) / 1000.0
    reference = np.zeros((t.size, 5))
    velocity = np.zeros((t.size, 5))
    error = np.zeros(t.size)
    for index, (at, (amplitude, frequency, phase, cycles)) in enumerate(commands):
        if not 0.0 < amplitude <= math.radians(4.5):  # to rest, or refused by the generator
            continue
        until = commands[index + 1][0] if index + 1 < len(commands) else duration_s
        wave = WaveMotion(amplitude, frequency, phase, cycles=cycles, start_time=at)
        inside = (t >= at) & (t < until)
        for k in np.flatnonzero(inside):
            sample = wave.sample(t[k])
            reference[k], velocity[k] = sample.positions, sample.velocities
        error[inside] = error_fraction * amplitude
    empty = np.empty((0, 5))
    return RunData(
        source=Path('synthetic'), start_stamp_s=0.0, times_s=t,
        positions_rad=reference - error[:, None], velocities_rad_s=velocity,
        efforts_nm=np.full((t.size, 5), np.nan), references_rad=reference,
        reference_times_s=t, reference_positions_rad=reference,
        reference_velocities_rad_s=velocity, torque_times_s=np.empty(0),
        torque_commands_nm=empty, current_command_times_s=np.empty(0),
        current_commands_a=np.empty((0, 10)), current_times_s=np.empty(0),
        currents_a=np.empty((0, 10)), diagnostics_times_s=np.empty(0),
        diagnostics_levels=np.empty(0, dtype=np.int64), diagnostics_names=(),
        diagnostics_messages=(),
        motion_command_times_s=np.array([at for at, _ in commands]),
        motion_commands=np.array([command for _, command in commands], dtype=float),
    )


def test_motion_tracking_reports_each_wave_over_its_full_amplitude_part():
    amplitude = math.radians(3.0)
    data = _run_with_motions([
        (1.0, [amplitude, 1.0, 0.0, 3.0]),          # finite: full amplitude 2..3 s
        (4.5, [0.0, 1.0, 0.0, 1.0]),                # amplitude 0 (to rest): no window
        (5.0, [amplitude / 2, 2.0, 1.0472, 0.0]),   # until stopped: 5.5 s .. the next command
        (8.0, [math.radians(9.0), 1.0, 0.0, 1.0]),  # refused by the generator: never moved
    ], error_fraction=0.02)
    first, second = recorded.motion_tracking(data)
    # The quintic ramp leaves zero velocity slowly: the start is found a few ms late.
    assert first.start_s == pytest.approx(1.0, abs=0.01)
    assert first.tracking.window_s == pytest.approx((2.0, 3.0), abs=0.01)
    np.testing.assert_allclose(first.tracking.rms_error_percent, 2.0, rtol=1e-9)
    assert second.describe() == '1.50 deg at 2 Hz, phase 60 deg, until stopped'
    assert second.tracking.window_s == pytest.approx((5.5, 8.0), abs=0.01)
    np.testing.assert_allclose(second.tracking.rms_error_percent, 2.0, rtol=1e-3)
    text = report.format_bag_summary({**_minimal_summary(),
                                      'motions': [first.as_dict(), second.as_dict()]})
    assert '1. 3.00 deg at 1 Hz, phase 0 deg, 3 cycles' in text
    assert '2. 1.50 deg at 2 Hz' in text


def test_a_motion_command_the_recorder_received_late_gives_the_same_window():
    """A busy recorder may receive the motion_command after the generator started the
    motion (its recorded time then follows the start): the start is found all the same; a
    reference moving for longer than a recorder's lag, or since before the previous command,
    is not taken for it."""
    from dataclasses import replace

    amplitude = math.radians(3.0)
    on_time = _run_with_motions([(1.0, [amplitude, 1.0, 0.0, 3.0]),
                                 (5.0, [amplitude, 1.0, 0.0, 0.0]),
                                 (6.5, [amplitude / 2, 1.0, 0.0, 2.0])], error_fraction=0.02)
    [first, second, third] = recorded.motion_tracking(on_time)
    late = replace(on_time, motion_command_times_s=np.add(on_time.motion_command_times_s,
                                                          [0.05, 0.0, 0.1]))
    # (The quintic ramp leaves rest slowly: its last rest sample is a few ms after 1 s.)
    assert recorded.command_time(late, 1.05) == pytest.approx(first.start_s, abs=1e-12)
    # Not further back than RECEIVE_LAG_S, nor than the previous command or motion.
    assert recorded.command_time(late, 1.5) == 1.5
    assert recorded.command_time(late, 1.05, floor_s=1.02) == 1.05
    again = recorded.motion_tracking(late)
    assert again[0].start_s == first.start_s and again[0].tracking.samples == (
        first.tracking.samples)
    np.testing.assert_array_equal(again[0].tracking.rms_error_rad, first.tracking.rms_error_rad)
    assert [motion.start_s for motion in again[1:]] == [second.start_s, third.start_s]
    # The third one is all ramp (2 cycles): measured over its whole length.
    assert third.tracking.window_s == pytest.approx((6.5, 8.5), abs=0.01)


def _minimal_summary() -> dict:
    tracking = {'window_s': [0.0, 1.0], 'samples': 1, 'amplitude_rad': 0.05,
                'rms_error_deg': [0.0] * 5, 'rms_error_percent': [0.0] * 5,
                'peak_error_deg': [0.0] * 5, 'peak_error_percent': [0.0] * 5}
    requirement = {'smoothing_s': 0.1, 'peak_required_torque_paper_nm': [0.0] * 5,
                   'peak_required_torque_exact_nm': [0.0] * 5,
                   'peak_actuator_torque_nm': [0.0] * 5, 'capability_margin_nm': [0.0] * 5}
    return {'source': 'synthetic', 'duration_s': 1.0, 'joint_states': 1, 'tracking': tracking,
            'peak_current_command_a': {}, 'peak_current_measured_a': {},
            'torque_requirement': requirement, 'limits_hit': [], 'out_dir': 'x', 'figures': {}}
