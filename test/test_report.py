"""``spine_analyze report`` on a bag: the run report's figures and summary from the data of
the synthetic bag (test/synthetic_bag.py), and the error paths of a missing or corrupt
bag."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from synthetic_bag import (
    ANGLE_OFFSET,
    AT_3A_INDEX,
    COUNT,
    LATENCY_EVERY,
    expected_commands,
    latency_value,
)

from spine_control.analysis import analyze, plots, report
from spine_control.analysis.report_plots import find_line
from spine_control.core.actuator import default_torque_map
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.dynamics import ExactModel, PaperModel
from spine_control.core.params import load_spine_params
from spine_control.recording.reader import load_run

PARAMS = load_spine_params()
TORQUE_MAP = default_torque_map()


# --------------------------------------------------------------------------- bag report


def test_report_cli_writes_figures_and_a_summary_from_the_data(bag, run_data, tmp_path,
                                                                capsys):
    out = tmp_path / 'report'
    assert analyze.main(['report', str(bag), '--out', str(out), '--json']) == 0
    summary = json.loads(capsys.readouterr().out)
    for name in ('joint_positions', 'coil_currents_module1', 'torque_vs_position',
                 'tracking_error', 'limits', 'loop_latency'):
        png = out / f'{name}.png'
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b'\x89PNG'
        assert summary['figures'][name] == str(png)
    latencies = [latency_value(k) for k in range(0, COUNT, LATENCY_EVERY)]
    assert summary['loop_latency_ms'] == {'samples': len(latencies),
                                          'median': pytest.approx(1e3 * np.median(latencies)),
                                          'max': pytest.approx(1e3 * max(latencies))}
    assert json.loads((out / 'summary.json').read_text()) == summary
    assert str(out) in (out / 'summary.txt').read_text()
    # Tracking error: an independent numpy computation on what was written.
    error = run_data['reference'] - run_data['position']
    np.testing.assert_allclose(summary['tracking']['rms_error_deg'],
                               np.degrees(np.sqrt(np.mean(error**2, axis=0))), rtol=1e-12)
    np.testing.assert_allclose(summary['tracking']['peak_error_deg'],
                               np.degrees(np.max(np.abs(error), axis=0)), rtol=1e-12)
    assert summary['tracking']['samples'] == COUNT
    assert summary['duration_s'] == pytest.approx(2.0)
    # Peaks per coil and the limit hits.
    assert summary['peak_current_measured_a'] == dict(zip(
        COIL_LAYOUT, np.max(run_data['current'], axis=0).tolist(), strict=True))
    assert summary['peak_current_command_a']['j1c1'] == pytest.approx(2.0, abs=1e-4)
    hits = summary['limit_hits']
    at_3a = hits['current_measured_at_limit']
    assert at_3a['samples'] == 1 and at_3a['which'] == ['j3c2']
    assert at_3a['first_time_s'] == pytest.approx(run_data['t'][AT_3A_INDEX], abs=1e-9)
    assert hits['current_command_at_limit']['samples'] == 0
    assert hits['torque_at_limit']['samples'] == 1 and hits['torque_at_limit']['which'] == [2]
    assert hits['hard_stop']['samples'] == 0
    stale = hits['stale_diagnostics']
    assert stale['count'] == 1 and stale['names'] == ['/spine/joint_controller']
    assert stale['first_time_s'] == pytest.approx(run_data['t'][600], abs=1e-9)
    assert any('j3c2' in line and '3 A' in line for line in summary['limits_hit'])


def test_report_text_names_the_figures(bag, tmp_path, capsys):
    out = tmp_path / 'text'
    assert analyze.main(['report', str(bag), '--out', str(out)]) == 0
    text = capsys.readouterr().out
    assert f'Figures in {out}' in text and str(out / 'joint_positions.png') in text
    assert 'measured coil current at/above 3 A: 1 samples' in text


def test_plotted_series_are_the_bag_data(bag, run_data, tmp_path):
    data = load_run(bag, progress=False)
    result = report.bag_report(data, PARAMS, TORQUE_MAP, tmp_path / 'figs')
    figures = result.figures
    t = run_data['t']
    for j in range(1, 6):
        measured = find_line(figures['joint_positions'], f'measured_{j}')
        np.testing.assert_allclose(measured.get_xdata(), t, atol=2e-9)
        np.testing.assert_array_equal(measured.get_ydata(),
                                      np.degrees(run_data['position'][:, j - 1]))
        reference = find_line(figures['joint_positions'], f'reference_{j}')
        np.testing.assert_allclose(reference.get_ydata(),
                                   np.degrees(run_data['reference'][:, j - 1]), atol=1e-12)
        error = find_line(figures['tracking_error'], f'error_{j}')
        np.testing.assert_allclose(error.get_ydata(), np.degrees(run_data['error'][:, j - 1]),
                                   atol=1e-12)
    commands = expected_commands(run_data)
    for coil in ('j1c1', 'j1c2'):
        column = COIL_LAYOUT.index(coil)
        line = find_line(figures['coil_currents_module1'], f'measured_{coil}')
        np.testing.assert_array_equal(line.get_ydata(), run_data['current'][:, column])
        line = find_line(figures['coil_currents_module1'], f'command_{coil}')
        np.testing.assert_array_equal(line.get_ydata(), commands['command'][:, column])
        np.testing.assert_allclose(line.get_xdata(), commands['times'], rtol=0, atol=2e-9)
    # The recorded torque commands at their look-up angles (the measured angle at the time
    # of the stale zeros, which carry none).
    zeros = np.isnan(commands['angles'][:, 0])
    for j in range(1, 6):
        dots = find_line(figures['torque_vs_position'], f'commanded_{j}')
        np.testing.assert_array_equal(dots.get_ydata(), commands['torque'][:, j - 1])
        angles = np.where(zeros, np.interp(commands['times'], t, run_data['position'][:, j - 1]),
                          commands['angles'][:, j - 1])
        np.testing.assert_allclose(dots.get_xdata(), np.degrees(angles), rtol=0, atol=1e-9)
        assert np.all(np.abs(dots.get_xdata()[~zeros]
                             - np.degrees(run_data['position'][:, j - 1] + ANGLE_OFFSET)) < 1e-9)
    latency = find_line(figures['loop_latency'], 'loop_latency')
    np.testing.assert_allclose(latency.get_xdata(), t[::LATENCY_EVERY], atol=2e-9)
    np.testing.assert_allclose(latency.get_ydata(),
                               [1e3 * latency_value(k) for k in range(0, COUNT, LATENCY_EVERY)])
    # Fig. 10/11 view: x = recorded position; y = the paper model at the recorded motion.
    acceleration = result.extra['acceleration_rad_s2']
    velocity = result.extra['velocity_rad_s']
    paper = PaperModel(PARAMS).inverse_dynamics(run_data['position'], velocity, acceleration)
    exact = ExactModel(PARAMS, include_top_core=True).inverse_dynamics(
        run_data['position'], velocity, acceleration)
    actuator = exact + run_data['position'] * PARAMS.spring_rates_nm_per_rad
    analytic = PaperModel(PARAMS).inverse_dynamics(run_data['position'], run_data['velocity'],
                                                   run_data['acceleration'])
    view = figures['torque_vs_position']
    for j in range(1, 6):
        model = find_line(view, f'model_{j}')
        np.testing.assert_array_equal(model.get_xdata(), np.degrees(run_data['position'][:, j - 1]))
        np.testing.assert_allclose(model.get_ydata(), paper[:, j - 1], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(find_line(view, f'multibody_{j}').get_ydata(),
                                   exact[:, j - 1], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(find_line(view, f'actuator_{j}').get_ydata(),
                                   actuator[:, j - 1], rtol=1e-12, atol=1e-15)
        # The estimated acceleration reproduces the true motion's torque (interior samples;
        # the 3 Hz error component is attenuated by the fit, hence the tolerance).
        interior = slice(50, -50)
        peak = np.max(np.abs(analytic[:, j - 1]))
        np.testing.assert_allclose(model.get_ydata()[interior], analytic[interior, j - 1],
                                   rtol=0, atol=0.05 * peak + 1e-4)
    angles, positive, negative = plots.capability_curves_deg(TORQUE_MAP, PARAMS)
    np.testing.assert_array_equal(find_line(view, 'capability_coil1').get_ydata(), positive)
    np.testing.assert_array_equal(find_line(view, 'capability_coil2').get_ydata(), negative)
    np.testing.assert_array_equal(find_line(view, 'capability_coil2').get_xdata(), angles)
    # Limit hits: the one 3 A sample is marked at its time and value.
    marks = find_line(figures['limits'], 'hits_current_measured')
    np.testing.assert_allclose(marks.get_xdata(), [t[AT_3A_INDEX]], atol=1e-9)
    np.testing.assert_allclose(marks.get_ydata(), [3.0])
    np.testing.assert_allclose(find_line(figures['limits'], 'hits_stale').get_xdata(),
                               [t[600]], atol=1e-9)
    np.testing.assert_allclose(find_line(figures['limits'], 'current_measured').get_ydata(),
                               np.max(run_data['current'], axis=1))


def test_window_option_restricts_the_tracking_summary(bag, run_data, tmp_path, capsys):
    out = tmp_path / 'window'
    assert analyze.main(['report', str(bag), '--out', str(out), '--json',
                         '--window', '0.5', '1.5']) == 0
    summary = json.loads(capsys.readouterr().out)
    inside = (run_data['t'] >= 0.5 - 1e-9) & (run_data['t'] <= 1.5 + 1e-9)
    error = run_data['error'][inside]
    assert summary['tracking']['samples'] == int(inside.sum())
    np.testing.assert_allclose(summary['tracking']['rms_error_deg'],
                               np.degrees(np.sqrt(np.mean(error**2, axis=0))), rtol=1e-9)


# --------------------------------------------------------------------------- errors


def test_missing_bag_is_a_clear_error(tmp_path, capsys):
    missing = tmp_path / 'no_such_bag'
    assert analyze.main(['report', str(missing), '--out', str(tmp_path / 'o')]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and 'no such bag' in err and 'metadata.yaml' in err
    assert not (tmp_path / 'o').exists()


def test_corrupt_bag_is_a_clear_error(tmp_path, bag, capsys):
    garbage = tmp_path / 'garbage'
    garbage.mkdir()
    (garbage / 'metadata.yaml').write_text('rosbag2_bagfile_information: [not, a, bag\n')
    assert analyze.main(['report', str(garbage)]) == 2
    err = capsys.readouterr().err
    assert str(garbage) in err and 'cannot read the bag' in err and 'recover' in err

    broken = tmp_path / 'broken'
    shutil.copytree(bag, broken)
    for mcap in broken.glob('*.mcap'):
        mcap.write_bytes(b'\x89MCAP0\r\n' + b'\x00garbage' * 64)
    assert analyze.main(['report', str(broken)]) == 2
    err = capsys.readouterr().err
    assert str(broken) in err and ('corrupt' in err or 'cannot read' in err)

    no_metadata = tmp_path / 'crashed'
    no_metadata.mkdir()
    assert analyze.main(['report', str(no_metadata)]) == 2
    err = capsys.readouterr().err
    assert 'no metadata.yaml' in err and 'spine_control.recording recover' in err
