"""Torque requirement and capability margin (paper Fig. 4, 10, 11)."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from spine_control.core.dynamics import ExactModel, PaperModel
from spine_control.core.params import N_JOINTS, load_spine_params
from spine_control.core.requirement import (
    SampledMotion,
    capability_margin,
    sinusoidal_motion,
    torque_requirement,
)

PARAMS = load_spine_params()
AMPLITUDE = math.radians(4.5)


def _static(theta: np.ndarray, count: int = 4):
    positions = np.tile(theta, (count, 1))
    zeros = np.zeros_like(positions)
    return np.arange(count) * 0.01, positions, zeros, zeros


def _arrays(motion: SampledMotion):
    return (
        motion.times_s,
        motion.positions_rad,
        motion.velocities_rad_s,
        motion.accelerations_rad_s2,
    )


def _constant(level):
    levels = np.broadcast_to(np.asarray(level, float), (N_JOINTS,))
    return (lambda theta: levels.copy()), (lambda theta: -levels.copy())


def test_static_pose_requirement_is_gravity():
    theta = np.array([0.05, -0.02, 0.03, 0.07, -0.04])
    report = torque_requirement(*_static(theta), PARAMS)
    paper = PaperModel(PARAMS).gravity(theta)
    np.testing.assert_allclose(report.torque_paper_nm, np.tile(paper, (4, 1)))
    exact = ExactModel(PARAMS, include_top_core=True).gravity(theta)
    np.testing.assert_allclose(report.torque_exact_nm, np.tile(exact, (4, 1)))
    for j, joint in enumerate(report.joints):
        assert joint.joint == j + 1
        assert joint.peak_required_torque_exact_nm == pytest.approx(abs(exact[j]))
    assert report.feasible is None and math.isnan(report.joints[0].capability_margin_nm)


def test_springs_shift_the_actuator_torque_by_k_theta():
    motion = sinusoidal_motion(AMPLITUDE, 2.0, phase_shift_rad=math.pi / 3)
    args = _arrays(motion)
    with_springs = torque_requirement(*args, PARAMS)
    without = torque_requirement(*args, PARAMS, spring_rates_nm_per_rad=np.zeros(N_JOINTS))
    np.testing.assert_allclose(without.actuator_torque_nm, without.torque_exact_nm)
    np.testing.assert_allclose(
        with_springs.actuator_torque_nm - without.actuator_torque_nm,
        motion.positions_rad * PARAMS.spring_rates_nm_per_rad,
        atol=1e-15,
    )
    paper = torque_requirement(*args, PARAMS, actuator_basis='paper')
    np.testing.assert_allclose(
        paper.actuator_torque_nm, paper.torque_paper_nm + paper.spring_torque_nm
    )


def test_springs_cancel_most_of_gravity_at_a_static_bend():
    theta = np.full(N_JOINTS, AMPLITUDE)
    report = torque_requirement(*_static(theta), PARAMS)
    # Table I exceeds the lower bound, so the springs over-compensate: the coil pushes back.
    assert np.all(report.actuator_torque_nm[0] > 0.0)
    assert np.all(report.torque_exact_nm[0] < 0.0)


def test_too_small_capability_is_infeasible_and_large_one_is_feasible():
    motion = sinusoidal_motion(AMPLITUDE, 2.0)
    args = _arrays(motion)
    small_pos, small_neg = _constant(0.01)
    small = torque_requirement(
        *args, PARAMS, positive_capability=small_pos, negative_capability=small_neg
    )
    assert small.feasible is False
    assert small.joints[0].capability_margin_nm < 0.0 and not small.joints[0].feasible
    big_pos, big_neg = _constant(1.5)
    big = torque_requirement(
        *args, PARAMS, positive_capability=big_pos, negative_capability=big_neg
    )
    assert big.feasible is True
    for joint in big.joints:
        assert joint.capability_margin_nm == pytest.approx(1.5 - joint.peak_actuator_torque_nm)


def test_margin_uses_the_bound_on_the_torque_side():
    # Coil 1 strong, coil 2 weak: a requirement that is mostly negative must fail.
    margin = capability_margin([0.4, -0.4, -0.05], [1.0, 1.0, 1.0], [-0.1, -0.1, -0.1])
    np.testing.assert_allclose(margin, [0.6, -0.3, 0.05])


def test_angle_dependent_capability_is_evaluated_at_each_sample():
    seen = []

    def positive(theta):
        seen.append(theta.copy())
        return 1.0 + theta

    def negative(theta):
        return -1.0 + 0 * theta

    motion = sinusoidal_motion(AMPLITUDE, 1.0, samples_per_cycle=20)
    report = torque_requirement(
        *_arrays(motion),
        PARAMS,
        positive_capability=positive,
        negative_capability=negative,
    )
    assert len(seen) == motion.times_s.size
    np.testing.assert_allclose(report.positive_bound_nm, 1.0 + motion.positions_rad)
    assert report.margin_nm.shape == motion.positions_rad.shape


def test_exact_model_with_top_core_needs_more_than_paper_model_on_the_swing():
    # Paper Sec. III: the analytical model is marginally lower than the multibody simulation.
    motion = sinusoidal_motion(AMPLITUDE, 2.0)
    report = torque_requirement(*_arrays(motion), PARAMS)
    for joint in report.joints:
        assert joint.peak_required_torque_exact_nm > joint.peak_required_torque_paper_nm
        assert joint.peak_required_torque_exact_nm < 1.3 * joint.peak_required_torque_paper_nm
    peaks = [joint.peak_required_torque_paper_nm for joint in report.joints]
    assert all(a > b for a, b in itertools.pairwise(peaks))


def test_sinusoidal_motion_derivatives_and_phase():
    motion = sinusoidal_motion(
        0.05, 2.0, phase_shift_rad=math.pi / 3, cycles=2, samples_per_cycle=4000
    )
    dt = np.diff(motion.times_s)[0]
    np.testing.assert_allclose(
        np.gradient(motion.positions_rad, dt, axis=0)[1:-1],
        motion.velocities_rad_s[1:-1],
        atol=1e-4,
    )
    np.testing.assert_allclose(
        np.gradient(motion.velocities_rad_s, dt, axis=0)[1:-1],
        motion.accelerations_rad_s2[1:-1],
        atol=1e-2,
    )
    assert motion.times_s[-1] == pytest.approx(1.0)
    # Joint 2 lags joint 1 by π/3: it reaches its peak 1/6 of a period later.
    peak_1 = motion.times_s[np.argmax(motion.positions_rad[:2000, 0])]
    peak_2 = motion.times_s[np.argmax(motion.positions_rad[:2000, 1])]
    assert peak_2 - peak_1 == pytest.approx(0.5 / 6, abs=1e-3)


def test_invalid_inputs_are_refused():
    times, positions, velocities, accelerations = _static(np.zeros(N_JOINTS))
    with pytest.raises(ValueError, match='positions'):
        torque_requirement(times, positions[:, :4], velocities, accelerations, PARAMS)
    with pytest.raises(ValueError, match='times'):
        torque_requirement(times[::-1], positions, velocities, accelerations, PARAMS)
    pos, _ = _constant(1.0)
    with pytest.raises(ValueError, match='both'):
        torque_requirement(
            times, positions, velocities, accelerations, PARAMS, positive_capability=pos
        )
    with pytest.raises(ValueError, match='negative_capability'):
        torque_requirement(
            times, positions, velocities, accelerations, PARAMS,
            positive_capability=pos, negative_capability=pos,
        )
    bad = positions.copy()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match='finite'):
        torque_requirement(times, bad, velocities, accelerations, PARAMS)
