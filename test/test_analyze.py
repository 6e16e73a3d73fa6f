"""`spine_analyze` reports what the core computes, in text and JSON, and refuses bad input."""

import json
import math

import numpy as np
import pytest

from spine_control.analysis.analyze import main
from spine_control.core.actuator import default_torque_map
from spine_control.core.dynamics import PAPER_MASS_MATRIX, PaperModel
from spine_control.core.params import load_spine_params


def _json(capsys, *args: str) -> dict:
    assert main([*args, '--json']) == 0
    return json.loads(capsys.readouterr().out)


def test_model_json_reproduces_eq3_and_eq4(capsys):
    summary = _json(capsys, 'model')
    for key in ('mass_matrix_paper', 'mass_matrix_exact', 'mass_matrix_relative_error_percent',
                'spring_rates_nm_per_deg', 'spring_rate_lower_bound_nm_per_deg'):
        assert key in summary
    exact = np.array(summary['mass_matrix_exact'])
    assert np.array_equal(np.array(summary['mass_matrix_paper']), PAPER_MASS_MATRIX)
    assert np.max(np.abs(exact - PAPER_MASS_MATRIX)) <= 1e-4
    relative = np.array(summary['mass_matrix_relative_error_percent'])
    printed = np.array(summary['mass_matrix_relative_error_percent_paper'])
    assert np.max(np.abs(relative - printed)) <= 0.05
    rates = np.array(summary['spring_rates_nm_per_deg'])
    assert np.all(rates > np.array(summary['spring_rate_lower_bound_nm_per_deg']))


def _paper_peak_torque(amplitude_deg: float, frequency_hz: float, phase_deg: float) -> np.ndarray:
    """Independent evaluation of Eq. (2) over one cycle of the sinusoid."""
    model = PaperModel(load_spine_params())
    omega = 2 * math.pi * frequency_hz
    peaks = np.zeros(5)
    for t in np.linspace(0.0, 1.0 / frequency_hz, 801):
        phase = omega * t - math.radians(phase_deg) * np.arange(5)
        theta = math.radians(amplitude_deg) * np.sin(phase)
        ddtheta = -omega**2 * theta
        peaks = np.maximum(peaks, np.abs(PAPER_MASS_MATRIX @ ddtheta + model.gravity(theta)))
    return peaks


@pytest.mark.parametrize(('amplitude', 'frequency', 'phase'),
                         [(4.5, 2.0, 0.0), (4.5, 2.0, 60.0), (3.0, 1.0, 0.0), (3.0, 1.0, 60.0)])
def test_requirement_json_matches_eq2(capsys, amplitude, frequency, phase):
    summary = _json(capsys, 'requirement', '--amplitude-deg', str(amplitude),
                    '--frequency-hz', str(frequency), '--phase-deg', str(phase))
    expected = _paper_peak_torque(amplitude, frequency, phase)
    joints = summary['joints']
    assert [joint['joint'] for joint in joints] == [1, 2, 3, 4, 5]
    for joint, peak in zip(joints, expected, strict=True):
        assert joint['peak_required_torque_paper_nm'] == pytest.approx(peak, rel=2e-3)
        # The multibody chain carries the top core and M(theta): it needs more, as in Sec. III.
        assert joint['peak_required_torque_exact_nm'] > joint['peak_required_torque_paper_nm']
        assert joint['feasible'] == (joint['capability_margin_nm'] >= 0.0)
    assert summary['feasible'] == all(joint['feasible'] for joint in joints)


def test_the_paper_experiments_fit_and_the_2hz_swing_does_not_under_the_default_map(capsys):
    assert _json(capsys, 'requirement', '--amplitude-deg', '3', '--frequency-hz', '1')['feasible']
    assert _json(capsys, 'requirement', '--amplitude-deg', '3', '--frequency-hz', '1',
                 '--phase-deg', '60')['feasible']
    swing = _json(capsys, 'requirement', '--amplitude-deg', '4.5', '--frequency-hz', '2')
    assert not swing['joints'][0]['feasible']


def test_requirement_plot_is_written(capsys, tmp_path):
    path = tmp_path / 'fig11.png'
    assert main(['requirement', '--plot', str(path)]) == 0
    assert path.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    assert 'Plot written to' in capsys.readouterr().out


def test_allocate_json_gives_eq6_currents(capsys):
    angles = [0.0, 4.5, -4.5, 1.0, -2.0]
    torques = [0.1, -0.05, 0.02, 0.3, -0.2]
    summary = _json(capsys, 'allocate', '--angles-deg', *map(str, angles),
                    '--torques-nm', *map(str, torques))
    torque_map = default_torque_map()
    for joint, angle, torque in zip(summary['joints'], angles, torques, strict=True):
        coil = 1 if torque > 0 else 2
        current = joint[f'coil_{coil}_current_a']
        other = joint[f'coil_{3 - coil}_current_a']
        unit = float(torque_map.unit_current_torque(coil, math.radians(angle)))
        assert other == 0.0
        assert current == pytest.approx(math.sqrt(abs(torque) / unit), rel=1e-9)


def test_text_output_and_errors(capsys):
    assert main(['model']) == 0
    assert 'Eq. (3)' in capsys.readouterr().out
    assert main(['requirement', '--amplitude-deg', '6']) == 2
    assert '--amplitude-deg' in capsys.readouterr().err
    assert main(['allocate', '--angles-deg', '0', '1', '--torques-nm', '0.1']) == 2
    assert '--torques-nm' in capsys.readouterr().err


def _model_file(tmp_path, **changes) -> str:
    import yaml

    from spine_control.core.resources import config_path

    data = yaml.safe_load(config_path('spine_model.yaml').read_text())
    for key, value in changes.items():
        if value is None:
            del data[key]
        else:
            data[key] = value
    path = tmp_path / 'model.yaml'
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_model_files_beyond_the_spine_or_incomplete_are_refused_and_text_uses_the_values(
        capsys, tmp_path):
    """A 30 A current limit would turn the 4.5 deg / 2 Hz swing into "fits": refused, as is a
    model file missing a key; a lower limit is honoured and printed as loaded."""
    swing = ['requirement', '--amplitude-deg', '4.5', '--frequency-hz', '2']
    assert main(['--model-file', _model_file(tmp_path, current_limit_a=30), *swing]) == 2
    assert 'current_limit_a: 30 is above the spine\'s 3' in capsys.readouterr().err
    assert main(['--model-file', _model_file(tmp_path, module_mass_kg=None), *swing]) == 2
    assert 'module_mass_kg: missing' in capsys.readouterr().err
    assert main(['--model-file', _model_file(tmp_path, current_limit_a=2.0), 'requirement']) == 0
    assert 'within the 2 A capability' in capsys.readouterr().out
    assert main(['requirement']) == 0
    assert 'within the 3 A capability with springs (torque limit 1.5 N·m' in (
        capsys.readouterr().out)
