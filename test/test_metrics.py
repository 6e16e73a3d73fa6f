"""Unit tests of spine_control.core.metrics (run analysis, ROS-free)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spine_control.core import metrics
from spine_control.core.trajectory import WaveMotion

AMPLITUDE = math.radians(3.0)


def _wave(t: np.ndarray, phase: float = 0.0) -> np.ndarray:
    lags = np.arange(5) * phase
    return AMPLITUDE * np.sin(2.0 * math.pi * t[:, None] - lags[None, :])


def test_wave_window_is_the_full_amplitude_part() -> None:
    assert metrics.wave_window(2.0, 1.0, 5.0) == pytest.approx((3.0, 6.0))
    assert metrics.wave_window(0.0, 2.0, 4.0, ramp_time_s=0.25) == pytest.approx((0.25, 1.75))
    # A motion shorter than two ramps: the ramp is halved, like WaveMotion does.
    begin, end = metrics.wave_window(0.0, 1.0, 1.0)
    assert begin == pytest.approx(end)
    with pytest.raises(ValueError):
        metrics.wave_window(0.0, 0.0, 1.0)


def test_wave_window_matches_wave_motion_envelope() -> None:
    motion = WaveMotion(AMPLITUDE, 1.0, 0.0, cycles=4.0, start_time=1.0)
    begin, end = metrics.wave_window(1.0, 1.0, 4.0)
    t = np.linspace(begin, end, 401)
    positions = np.array([motion.sample(float(x)).positions for x in t])
    assert positions[:, 0] == pytest.approx(_wave(t - 1.0)[:, 0], abs=1e-12)
    # Just before the window the envelope is still below one.
    early = motion.sample(begin - 0.3).positions[0]
    assert abs(early) < abs(_wave(np.array([begin - 0.3 - 1.0]))[0, 0])


def test_perfect_tracking_has_zero_error_and_interpolates_the_reference() -> None:
    t_state = np.arange(0.0, 3.0, 1e-3)
    t_ref = np.arange(0.0, 3.002, 2e-3)  # reference at 500 Hz, states at 1 kHz
    result = metrics.tracking_error(
        t_state, _wave(t_state), t_ref, _wave(t_ref), (1.0, 2.0), AMPLITUDE
    )
    # Linear interpolation of a 1 Hz sine at 2 ms spacing: error <= A·(ω·h)²/8.
    bound = AMPLITUDE * (2.0 * math.pi * 2e-3) ** 2 / 8.0
    assert np.all(result.peak_error_rad <= bound * 1.01)
    assert result.samples == 1001
    assert result.window_s == (1.0, 2.0)


def test_known_offset_and_lag_errors() -> None:
    t = np.arange(0.0, 4.0, 1e-3)
    reference = _wave(t)
    measured = reference.copy()
    measured[:, 0] -= 0.1 * AMPLITUDE  # constant offset: RMS = peak = 10 %
    lag = 0.01  # 10 ms lag on joint 2: error amplitude 2·A·sin(π·f·lag)
    measured[:, 1] = AMPLITUDE * np.sin(2.0 * math.pi * (t - lag))
    result = metrics.tracking_error(t, measured, t, reference, (1.0, 3.0), AMPLITUDE)
    assert result.rms_error_percent[0] == pytest.approx(10.0, rel=1e-9)
    assert result.peak_error_percent[0] == pytest.approx(10.0, rel=1e-9)
    peak = 2.0 * AMPLITUDE * math.sin(math.pi * lag)
    assert result.peak_error_rad[1] == pytest.approx(peak, rel=1e-3)
    assert result.rms_error_rad[1] == pytest.approx(peak / math.sqrt(2.0), rel=1e-3)
    assert result.rms_error_rad[2:] == pytest.approx(np.zeros(3), abs=1e-15)
    assert result.rms_error_deg[0] == pytest.approx(0.3, rel=1e-9)


def test_window_excludes_the_start_transient() -> None:
    t = np.arange(0.0, 3.0, 1e-3)
    measured = _wave(t)
    measured[t < 1.0] += 0.5  # a large start-up transient before the window
    result = metrics.tracking_error(t, measured, t, _wave(t), (1.0, 2.9), AMPLITUDE)
    assert np.all(result.rms_error_rad == 0.0)
    whole = metrics.tracking_error(t, measured, t, _wave(t), (0.0, 2.9), AMPLITUDE)
    assert np.all(whole.rms_error_rad > 0.1)


def test_tracking_error_refuses_bad_input() -> None:
    t = np.arange(0.0, 1.0, 1e-3)
    q = _wave(t)
    with pytest.raises(ValueError, match='no measured samples'):
        metrics.tracking_error(t, q, t, q, (2.0, 3.0), AMPLITUDE)
    with pytest.raises(ValueError, match='reference covers'):
        metrics.tracking_error(t, q, t[:500], q[:500], (0.2, 0.9), AMPLITUDE)
    with pytest.raises(ValueError, match='amplitude'):
        metrics.tracking_error(t, q, t, q, (0.2, 0.9), 0.0)
    with pytest.raises(ValueError, match='positions'):
        metrics.tracking_error(t, q[:, :4], t, q, (0.2, 0.9), AMPLITUDE)


def test_detect_motion_start() -> None:
    t = np.arange(0.0, 2.0, 2e-3)
    velocity = np.zeros((t.size, 5))
    velocity[t > 0.7, 3] = 1e-3
    start = metrics.detect_motion_start(t, velocity, after_s=0.5)
    assert start == pytest.approx(0.7, abs=2.1e-3)
    assert metrics.detect_motion_start(t, np.zeros((t.size, 5)), after_s=0.0) is None
    # Motion long before `after_s` (beyond the look-back) is ignored.
    assert metrics.detect_motion_start(t, velocity, after_s=1.5) == pytest.approx(1.5, abs=2.1e-3)
    # A command time seen late (a recorder that received motion_command after the generator
    # started): the same start as from the time it was sent, exactly.
    for late in (0.701, 0.73, 1.0, 0.7 + metrics.MOTION_START_LOOKBACK_S):
        assert metrics.detect_motion_start(t, velocity, after_s=late) == start


def _commands(n: int = 100) -> np.ndarray:
    commands = np.zeros((n, 10))
    commands[:, 0] = np.linspace(0.0, 2.5, n)  # joint 1 coil 1
    commands[:, 3] = 1.0  # joint 2 coil 2
    return commands


def test_limit_report_clean_run() -> None:
    report = metrics.limit_report(
        _commands(),
        measured_currents=_commands() * 1.01,
        torque_commands=np.full((10, 5), 0.4),
        positions=np.full((10, 5), math.radians(3.0)),
    )
    assert not report.any_limit
    assert report.describe() == []
    assert report.peak_command_a[0] == pytest.approx(2.5)
    assert report.peak_command_a[3] == pytest.approx(1.0)
    assert report.peak_measured_a[0] == pytest.approx(2.525)
    assert np.degrees(report.peak_position_rad) == pytest.approx(np.full(5, 3.0))
    assert report.as_dict()['limits_hit'] == []


@pytest.mark.parametrize(
    ('change', 'expected'),
    [
        ('over_current', 'commanded current above'),
        ('both_coils', 'both coils'),
        ('torque', 'joint_3: torque limit'),
        ('hard_stop', 'joint_5: hard stop'),
        ('stale', 'stale input reported 2 times'),
        ('measured', 'measured current above'),
    ],
)
def test_limit_report_detects_each_limit(change: str, expected: str) -> None:
    commands = _commands()
    measured = commands.copy()
    torques = np.full((10, 5), 0.4)
    positions = np.zeros((10, 5))
    stale = 0
    if change == 'over_current':
        commands[5, 4] = 3.0 + 1e-6
    elif change == 'both_coils':
        commands[7, 1] = 0.2  # joint 1 coil 2 while coil 1 is on
    elif change == 'torque':
        torques[3, 2] = -1.5
    elif change == 'hard_stop':
        positions[4, 4] = -math.radians(4.5)
    elif change == 'stale':
        stale = 2
    elif change == 'measured':
        measured[2, 8] = 3.2
    report = metrics.limit_report(commands, measured, torques, positions, stale_events=stale)
    assert report.any_limit
    assert any(expected in line for line in report.describe()), report.describe()


def test_limit_report_exactly_at_current_limit_is_allowed() -> None:
    commands = np.zeros((3, 10))
    commands[1, 0] = 3.0
    report = metrics.limit_report(commands)
    assert not report.over_current_command
    assert np.isnan(report.peak_measured_a).all()
    assert not report.over_current_measured


def test_wave_tracking_finds_the_start_and_the_window_of_a_command() -> None:
    t = np.arange(6000) / 1000.0
    wave = WaveMotion(AMPLITUDE, 1.0, 0.0, cycles=0.0, start_time=1.0)  # until stopped
    samples = [wave.sample(x) for x in t]
    reference = np.array([s.positions for s in samples])
    velocity = np.array([s.velocities for s in samples])
    positions = reference - 0.03 * AMPLITUDE
    found = metrics.wave_tracking(t, positions, t, reference, velocity, 0.5,
                                  (AMPLITUDE, 1.0, 0.0, 0.0))
    assert found is not None
    start, tracking = found
    assert start == pytest.approx(1.0, abs=0.01)
    assert tracking.window_s == pytest.approx((start + 1.0, t[-1]), abs=1e-3)  # to the end
    np.testing.assert_allclose(tracking.rms_error_percent, 3.0, rtol=1e-9)
    _, cut = metrics.wave_tracking(t, positions, t, reference, velocity, 0.5,
                                   (AMPLITUDE, 1.0, 0.0, 0.0), until_s=4.0)
    assert cut.window_s[1] == pytest.approx(4.0, abs=1e-3)
    # Commanded after the reference stopped moving: nothing to report.
    at_rest = np.zeros_like(velocity)
    assert metrics.wave_tracking(t, positions, t, reference, at_rest, 0.5,
                                 (AMPLITUDE, 1.0, 0.0, 0.0)) is None


def test_a_sample_on_a_window_edge_is_inside_in_any_time_base() -> None:
    # 2.3 - 1.3 is 0.9999999999999998 in floating point: a window 1.3 + 1.0 computed from a
    # re-based start must still take the sample at 2.3.
    times = np.array([1.299, 1.3, 2.3, 2.301])
    assert metrics.in_window(times, (0.3 + 1.0, 1.3 + 1.0)).tolist() == [False, True, True, False]
    assert metrics.in_window(times - 0.1, (1.2, (1.3 - 0.1) + 1.0)).tolist() == [
        False, True, True, False]
