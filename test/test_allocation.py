"""Tests of the torque-to-current allocation (Fig. 6, Eq. 6)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from spine_control.core.actuator import (
    TorqueGrid,
    TorqueMap,
    default_torque_map,
    scalar_unit_current_torques,
)
from spine_control.core.allocation import (
    COIL_LAYOUT,
    TORQUE_DEAD_BAND_NM,
    allocate,
    allocate_currents,
    both_coils_text,
    enforce_output,
    flatten_currents,
    unflatten_currents,
)
from spine_control.core.params import N_JOINTS

RANGE_RAD = math.radians(4.5)
MAP = default_torque_map()

finite = st.floats(allow_nan=False, allow_infinity=False)
joint_vectors = st.lists(finite, min_size=N_JOINTS, max_size=N_JOINTS)
in_range_angles = st.floats(-RANGE_RAD, RANGE_RAD)


# --- safety properties over every finite input ------------------------------------------------


@settings(max_examples=500, deadline=None)
@given(
    torque=joint_vectors,
    theta=joint_vectors,
    current_limit=st.floats(0.01, 10.0),
    torque_limit=st.floats(0.01, 10.0),
)
def test_allocation_is_always_safe(torque, theta, current_limit, torque_limit):
    result = allocate(
        torque, theta, MAP, current_limit_a=current_limit, torque_limit_nm=torque_limit
    )
    currents = result.currents
    assert currents.shape == (N_JOINTS, 2)
    assert np.all(np.isfinite(currents))
    assert np.all(currents >= 0.0)
    assert np.all(currents <= current_limit)
    assert np.all((currents[:, 0] == 0.0) | (currents[:, 1] == 0.0)), 'both coils driven'
    assert np.all(np.abs(result.commanded_torque) <= torque_limit)
    # The coil follows the torque sign.
    torque = np.asarray(torque)
    assert np.all(currents[torque < 0.0, 0] == 0.0)
    assert np.all(currents[torque > 0.0, 1] == 0.0)
    # Limit flags say what happened.
    np.testing.assert_array_equal(result.torque_limited, np.abs(torque) > torque_limit)
    assert np.all(currents.max(axis=1)[result.current_limited] == current_limit)


@settings(max_examples=300, deadline=None)
@given(torque=joint_vectors, theta=st.lists(in_range_angles, min_size=5, max_size=5))
def test_eq6_holds_whenever_no_limit_is_hit(torque, theta):
    """Unlimited joints satisfy Eq. (6) exactly: tau_c(theta, 1 A)·i² = |tau|."""
    result = allocate(torque, theta, MAP)
    current = result.currents.max(axis=1)
    torque = np.asarray(torque)
    coil = np.where(torque > 0.0, 1, 2)
    for j in range(N_JOINTS):
        if result.current_limited[j] or abs(torque[j]) < TORQUE_DEAD_BAND_NM:
            continue
        unit = float(MAP.unit_current_torque(int(coil[j]), theta[j]))
        assert unit * current[j] ** 2 == pytest.approx(abs(result.commanded_torque[j]), rel=1e-9)


# --- the round trip through the map -----------------------------------------------------------

MIN_RESOLVED_CURRENT_A = 5.0 * float(np.max(np.diff(MAP.currents_a)))
"""Below ~5 current steps, linear interpolation of a square law errs by more than 1 %."""


def _in_square_law_cell(torque_map: TorqueMap, coil: int, theta: float, current: float) -> bool:
    """True when the map cell around (theta, current) is exactly ∝ i² at its four corners.

    Judged from the map's own data (not the model): each corner must equal its angle's 1 A
    value times the corner current squared (to the CSV's 6 digits). Cells that straddle or lie
    beyond the saturation knee fail this.
    """
    assert torque_map.mirrored
    grid = torque_map.coil1
    theta1 = min(max(theta if coil == 1 else -theta, grid.angles_rad[0]), grid.angles_rad[-1])
    row = np.searchsorted(grid.angles_rad, theta1, 'right') - 1
    row = int(np.clip(row, 0, grid.angles_rad.size - 2))
    col = np.searchsorted(grid.currents_a, current, 'right') - 1
    col = int(np.clip(col, 0, grid.currents_a.size - 2))
    unit = grid.unit_current_column()
    for r in (row, row + 1):
        for c in (col, col + 1):
            square_law = unit[r] * grid.currents_a[c] ** 2
            if not math.isclose(grid.torque_nm[r, c], square_law, rel_tol=1e-5, abs_tol=1e-9):
                return False
    return True


@settings(max_examples=400, deadline=None)
@given(
    theta=in_range_angles,
    target_current=st.floats(MIN_RESOLVED_CURRENT_A, 3.0),
    negative=st.booleans(),
)
def test_map_of_allocation_returns_the_torque_in_the_unsaturated_region(
    theta, target_current, negative
):
    """Evaluating the produced current through the same map gives the torque back within 1 %.

    Eq. (6) uses the 1 A curve with a square law, ``tau = tau(theta, 1 A)·i²``. The map equals
    that only where the torque really is ∝ i², i.e. below the saturation knee (above it the
    map's torque grows linearly in i and Eq. (6) under-drives: a known limitation the paper
    avoids with the 3 A / 1.5 N·m limits). Two further facts shape the property:

    - in angle both the 1 A curve and the map interpolate linearly between the same grid
      angles, so they agree exactly at any angle;
    - in current the map interpolates linearly between grid currents, while the truth is
      quadratic; the chord's relative error is at most (Δi / 2i)², which is ≤ 1 % only for
      i ≥ 5·Δi (1.25 A on the shipped 0.25 A grid). Below that the map itself, not the
      allocator, is the error source.

    So the property is asserted for unlimited allocations whose current is resolved by the
    grid and whose map cell is square-law at all four corners. The torque is drawn as the
    map's torque at a current in that range (uniform torques were mostly filtered out, and
    hypothesis's filter health check failed the test on a slow run).
    """
    coil = 2 if negative else 1
    magnitude = abs(float(MAP.torque(coil, theta, target_current)))
    assume(magnitude <= 1.5)  # the allocator's torque limit
    torque = -magnitude if negative else magnitude
    commanded = np.full(N_JOINTS, torque)
    angles = np.full(N_JOINTS, theta)
    result = allocate(commanded, angles, MAP)
    current = float(result.currents[0, coil - 1])
    assume(not result.current_limited[0])
    assume(current >= MIN_RESOLVED_CURRENT_A)
    assume(_in_square_law_cell(MAP, coil, theta, current))
    produced = float(MAP.torque(coil, theta, current))
    assert produced == pytest.approx(torque, rel=0.01)


def test_round_trip_is_exact_at_grid_currents_even_at_low_current():
    """At a grid current the map's chord error vanishes, so the round trip is exact up to the
    CSV's 6 significant digits (torque rel. 5e-7, hence current rel. 1e-5 is ample)."""
    for theta in np.radians([-4.5, -2.0, 0.0, 3.0, 4.5]):
        for current in (0.25, 0.5, 1.0, 1.5):
            for coil in (1, 2):
                torque = float(MAP.torque(coil, theta, current))
                result = allocate(np.full(N_JOINTS, torque), np.full(N_JOINTS, theta), MAP)
                assert result.currents[0, coil - 1] == pytest.approx(current, rel=1e-5)


# --- plain unit tests -------------------------------------------------------------------------


def test_positive_torque_drives_coil_1_negative_drives_coil_2():
    result = allocate([0.2, -0.2, 0.0, 0.05, -0.05], np.zeros(5), MAP)
    assert np.all(result.currents[[0, 3], 0] > 0.0)
    assert np.all(result.currents[[0, 3], 1] == 0.0)
    assert np.all(result.currents[[1, 4], 1] > 0.0)
    assert np.all(result.currents[[1, 4], 0] == 0.0)
    # At straight the coils are mirror images: equal currents for opposite torques.
    assert result.currents[0, 0] == pytest.approx(result.currents[1, 1])


@pytest.mark.parametrize('torque', [0.0, -0.0, 1e-12, -1e-9, 0.5 * TORQUE_DEAD_BAND_NM])
def test_zero_and_near_zero_torque_gives_zero_current(torque):
    result = allocate(np.full(5, torque), np.radians([-6.0, -4.5, 0.0, 4.5, 6.0]), MAP)
    np.testing.assert_array_equal(result.currents, np.zeros((5, 2)))
    assert not result.current_limited.any()
    assert not result.torque_limited.any()


def test_dead_band_edge_and_custom_dead_band():
    at_edge = allocate(np.full(5, TORQUE_DEAD_BAND_NM), np.zeros(5), MAP)
    assert np.all(at_edge.currents[:, 0] > 0.0)
    wide = allocate(np.full(5, 0.01), np.zeros(5), MAP, dead_band_nm=0.02)
    np.testing.assert_array_equal(wide.currents, np.zeros((5, 2)))


def test_range_ends_clamp_the_look_up_angle():
    edge = allocate(np.full(5, 0.3), np.full(5, RANGE_RAD), MAP)
    for beyond in (math.radians(4.6), math.radians(10.0), 1e6):
        past = allocate(np.full(5, 0.3), np.full(5, beyond), MAP)
        np.testing.assert_array_equal(past.currents, edge.currents)
        past_low = allocate(np.full(5, -0.3), np.full(5, -beyond), MAP)
        np.testing.assert_array_equal(past_low.currents[:, 1], edge.currents[:, 0])
    # At +4.5 deg coil 1 has its smallest gap: 0.3 N·m needs little current.
    expected = math.sqrt(0.3 / float(MAP.unit_current_torque(1, RANGE_RAD)))
    assert edge.currents[0, 0] == pytest.approx(expected)
    assert edge.currents[0, 0] < 1.0


def test_current_limit_at_the_weak_end():
    """At -4.5 deg coil 1's 1 A torque is ≈ 0.019 N·m: 1 N·m would need > 7 A, so 3 A."""
    result = allocate(np.full(5, 1.0), np.full(5, -RANGE_RAD), MAP)
    assert np.all(result.current_limited)
    np.testing.assert_array_equal(result.currents[:, 0], np.full(5, 3.0))
    lower = allocate(np.full(5, 1.0), np.full(5, -RANGE_RAD), MAP, current_limit_a=2.0)
    np.testing.assert_array_equal(lower.currents[:, 0], np.full(5, 2.0))


def test_torque_limit_clamps_before_conversion():
    result = allocate([2.0, -5.0, 1.5, -1.0, 1e300], np.full(5, RANGE_RAD / 2), MAP)
    np.testing.assert_array_equal(result.commanded_torque, [1.5, -1.5, 1.5, -1.0, 1.5])
    np.testing.assert_array_equal(result.torque_limited, [True, True, False, False, True])
    limited = allocate(np.full(5, 1.5), np.full(5, RANGE_RAD / 2), MAP)
    assert result.currents[0, 0] == limited.currents[0, 0]
    assert result.currents[4, 0] == limited.currents[0, 0]


@pytest.mark.parametrize('field', ['torque_nm', 'theta'])
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_input_is_refused_naming_joint_and_field(field, bad):
    values = {'torque_nm': np.full(5, 0.1), 'theta': np.zeros(5)}
    values[field][2] = bad
    with pytest.raises(ValueError, match=rf'{field}: joint 3 is not finite'):
        allocate(values['torque_nm'], values['theta'], MAP)


def test_bad_shapes_and_limits_are_refused():
    with pytest.raises(ValueError, match='differ in shape'):
        allocate(np.zeros(5), np.zeros(4), MAP)
    with pytest.raises(ValueError, match='1-D'):
        allocate(np.zeros((5, 1)), np.zeros((5, 1)), MAP)
    with pytest.raises(ValueError, match='current_limit_a'):
        allocate(np.zeros(5), np.zeros(5), MAP, current_limit_a=0.0)
    with pytest.raises(ValueError, match='torque_limit_nm'):
        allocate(np.zeros(5), np.zeros(5), MAP, torque_limit_nm=math.nan)


def test_allocation_arrays_are_read_only():
    result = allocate(np.full(5, 0.1), np.zeros(5), MAP)
    with pytest.raises(ValueError):
        result.currents[0, 0] = 9.0


# --- wire layout ------------------------------------------------------------------------------


def test_coil_layout_labels():
    assert len(COIL_LAYOUT) == 2 * N_JOINTS
    assert COIL_LAYOUT[:3] == ('j1c1', 'j1c2', 'j2c1')
    assert COIL_LAYOUT[-1] == f'j{N_JOINTS}c2'
    assert len(set(COIL_LAYOUT)) == len(COIL_LAYOUT)


@given(st.lists(st.floats(0.0, 3.0), min_size=10, max_size=10))
def test_flatten_and_unflatten_are_inverse_and_follow_the_labels(values):
    currents = unflatten_currents(values)
    assert currents.shape == (N_JOINTS, 2)
    assert flatten_currents(currents) == values
    for index, label in enumerate(COIL_LAYOUT):
        joint, coil = int(label[1]), int(label[3])
        assert currents[joint - 1, coil - 1] == values[index]


def test_flatten_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r'\(5, 2\)'):
        flatten_currents(np.zeros((2, 5)))
    with pytest.raises(ValueError, match='10 values'):
        unflatten_currents([0.0] * 9)


# --- the plain-float hot path against the reference ---------------------------------------------

CURVES = scalar_unit_current_torques(MAP)


def _separate_coil2_map() -> TorqueMap:
    """A map whose coil 2 has its own (coarser, shifted) grid and is not a mirror image."""
    angles = np.radians([-5.0, -2.0, 0.5, 4.0])
    currents = np.array([0.0, 1.0, 3.0])
    coil1 = TorqueGrid(angles, currents, [[0.0, 0.02, 0.2], [0.0, 0.05, 0.4], [0.0, 0.1, 0.9],
                                          [0.0, 0.3, 2.5]])
    coil2 = TorqueGrid(angles[1:] + 0.01, currents,
                       [[0.0, -0.4, -3.0], [0.0, -0.1, -0.8], [0.0, -0.03, -0.25]])
    return TorqueMap(coil1, coil2)


MAPS = {'default (mirrored)': MAP, 'separate coil 2': _separate_coil2_map()}

# Torques around every boundary: zero of both signs, the dead band, the limits, beyond them.
special_torques = st.sampled_from(
    [0.0, -0.0, TORQUE_DEAD_BAND_NM, -TORQUE_DEAD_BAND_NM, 0.5 * TORQUE_DEAD_BAND_NM,
     1.5, -1.5, math.nextafter(1.5, 2.0), 3.0, -1e300, 1e-300]
)
hot_torques = st.one_of(special_torques, st.floats(-3.0, 3.0), finite)
# Angles inside, on and beyond the grid (the default grid ends at ±4.5 deg).
hot_angles = st.one_of(
    st.sampled_from([0.0, -0.0, RANGE_RAD, -RANGE_RAD, math.radians(4.6), -1e300]),
    st.floats(-2 * RANGE_RAD, 2 * RANGE_RAD),
    finite,
)


def _masks(flags: np.ndarray) -> int:
    return sum(1 << joint for joint, flag in enumerate(flags) if flag)


@pytest.mark.parametrize('map_name', list(MAPS))
@settings(max_examples=1000, deadline=None)
@given(
    torque=st.lists(hot_torques, min_size=N_JOINTS, max_size=N_JOINTS),
    theta=st.lists(hot_angles, min_size=N_JOINTS, max_size=N_JOINTS),
    current_limit=st.one_of(st.just(3.0), st.floats(0.01, 10.0)),
    torque_limit=st.one_of(st.just(1.5), st.floats(0.001, 10.0)),
    dead_band=st.one_of(st.just(TORQUE_DEAD_BAND_NM), st.just(0.0), st.floats(0.0, 0.5)),
)
def test_allocate_currents_is_bit_identical_to_allocate(
    map_name, torque, theta, current_limit, torque_limit, dead_band
):
    torque_map = MAPS[map_name]
    limits = {'current_limit_a': current_limit, 'torque_limit_nm': torque_limit,
              'dead_band_nm': dead_band}
    reference = allocate(torque, theta, torque_map, **limits)
    out = [math.nan] * (2 * N_JOINTS)
    flags = allocate_currents(
        torque, theta, scalar_unit_current_torques(torque_map), out, **limits
    )
    expected = flatten_currents(reference.currents)
    assert all(type(value) is float for value in out)
    # Bit for bit, signed zeros included.
    assert np.array(out).tobytes() == np.array(expected).tobytes()
    assert flags == (_masks(reference.torque_limited), _masks(reference.current_limited))


def test_allocate_currents_flags_and_layout_by_hand():
    out = [9.0] * 10
    # Joint 1 beyond the torque limit at coil 1's strong end (1.5 N·m needs 2.1 A), joint 2 at
    # its weak end (current limited), joint 3 negative, joint 4 in the dead band, joint 5 zero.
    torque_limited, current_limited = allocate_currents(
        [2.0, 1.0, -0.2, 1e-9, 0.0], [RANGE_RAD, -RANGE_RAD, 0.0, 0.0, 0.0], CURVES, out
    )
    assert torque_limited == 0b00001
    assert current_limited == 0b00010
    assert out[2:4] == [3.0, 0.0]
    assert out[4] == 0.0 and out[5] == pytest.approx(math.sqrt(0.2 / CURVES[1](0.0)))
    assert out[6:] == [0.0] * 4
    assert out[0] == pytest.approx(math.sqrt(1.5 / CURVES[0](RANGE_RAD))) and out[1] == 0.0
    # A current exactly at the limit is not "limited" (allocate: wanted > limit).
    exact = math.sqrt(0.2 / CURVES[1](0.0))
    assert allocate_currents([-0.2] * 5, [0.0] * 5, CURVES, out, current_limit_a=exact) == (0, 0)
    assert out[1::2] == [exact] * 5
    assert not allocate([-0.2] * 5, [0.0] * 5, MAP, current_limit_a=exact).current_limited.any()


@pytest.mark.parametrize('field', ['torque_nm', 'theta'])
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_allocate_currents_refuses_non_finite_input_like_allocate(field, bad):
    values = {'torque_nm': [0.1] * 5, 'theta': [0.0] * 5}
    values[field][2] = bad
    with pytest.raises(ValueError, match=rf'^{field}: joint 3 is not finite'):
        allocate_currents(values['torque_nm'], values['theta'], CURVES, [0.0] * 10)


@pytest.mark.parametrize(
    ('kwargs', 'message'),
    [
        ({'theta': [0.0] * 4}, 'same length'),
        ({'torque_nm': [], 'theta': []}, 'same length'),
        ({'out': [0.0] * 9}, 'out: expected 10'),
        ({'current_limit_a': 0.0}, 'current_limit_a'),
        ({'torque_limit_nm': math.nan}, 'torque_limit_nm'),
        ({'dead_band_nm': -1e-9}, 'dead_band_nm'),
        ({'dead_band_nm': math.inf}, 'dead_band_nm'),
    ],
)
def test_allocate_currents_refuses_bad_shapes_and_limits(kwargs, message):
    arguments = {'torque_nm': [0.0] * 5, 'theta': [0.0] * 5, 'out': [0.0] * 10, **kwargs}
    out = arguments.pop('out')
    with pytest.raises(ValueError, match=message):
        allocate_currents(arguments.pop('torque_nm'), arguments.pop('theta'), CURVES, out,
                          **arguments)


def test_both_coils_text_names_the_first_joint_with_both_coils_on() -> None:
    assert both_coils_text([1.0, 0.0] * 5) is None
    assert both_coils_text([0.0] * 10) is None
    text = both_coils_text([0.0, 0.0, 0.0, 0.0, 0.5, 3.0, 1.0, 1.0, 0.0, 0.0])
    assert text is not None and text.startswith('effort[4], effort[5] (j3c1, j3c2)')
    assert 'joint 3' in text and '0.5 A, 3 A' in text


def test_enforce_output_clamps_and_never_drives_both_coils() -> None:
    currents = [4.0, 0.0, 0.5, 0.7, 0.0, -1.0, math.nan, 1.0, 0.0, 2.0]
    violations = enforce_output(currents, 3.0)
    assert currents == [3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 2.0]
    assert violations == 1


@settings(max_examples=200, deadline=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=10, max_size=10))
def test_enforce_output_leaves_nothing_both_coils_text_refuses(values: list[float]) -> None:
    currents = list(values)
    violations = enforce_output(currents, 3.0)
    assert both_coils_text(currents) is None
    assert all(0.0 <= current <= 3.0 for current in currents)
    assert violations == sum(values[k] > 0.0 and values[k + 1] > 0.0 for k in range(0, 10, 2))
