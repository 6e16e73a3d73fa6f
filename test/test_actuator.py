"""Tests of the actuator torque map, its CSV format and the reluctance model behind it."""

from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from spine_control.core.actuator import (
    TorqueGrid,
    TorqueMap,
    default_torque_map,
    load_torque_map_csv,
    scalar_unit_current_torques,
    write_torque_map_csv,
)
from spine_control.core.params import TABLE_I_NM_PER_DEG, ConfigError
from spine_control.core.reluctance import ReluctanceModel
from spine_control.core.resources import config_path

REPO = Path(__file__).resolve().parent.parent
RANGE_RAD = math.radians(4.5)
JOINT_1_SPRING_NM_PER_DEG = TABLE_I_NM_PER_DEG[0]  # 0.1538 Nm/deg, Fig. 7(b)


def _load_generator():
    spec = importlib.util.spec_from_file_location(
        'generate_torque_map', REPO / 'tools' / 'generate_torque_map.py'
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _random_map(seed: int = 0) -> TorqueMap:
    """A non-separable, non-symmetric positive table on an uneven grid, growing with the
    current (as the CSV loader requires)."""
    rng = np.random.default_rng(seed)
    angles = np.radians([-4.5, -3.0, -0.5, 1.0, 4.5])
    currents = np.array([0.0, 0.4, 1.0, 2.5, 3.0, 6.0])
    table = np.cumsum(rng.uniform(0.01, 0.5, size=(angles.size, currents.size)), axis=1)
    return TorqueMap.from_arrays(angles, currents, table)


# --- the default map against the calibration checks of docs/model.md -------------------------


def test_unit_current_curve_ends_match_design():
    """docs/model.md: tau(theta, 1 A) ≈ 0.019 Nm at -4.5 deg and ≈ 0.34 Nm at +4.5 deg.

    Tolerance ±5 % of the stated value (the statement itself has two significant digits).
    """
    torque_map = default_torque_map()
    low, high = torque_map.unit_current_torque(1, [-RANGE_RAD, RANGE_RAD])
    assert low == pytest.approx(0.019, rel=0.05)
    assert high == pytest.approx(0.34, rel=0.05)
    # ...and the whole curve grows monotonically as coil 1 closes its gap.
    curve = torque_map.unit_current_torque(1, torque_map.angles_rad)
    assert np.all(np.diff(curve) > 0.0)


def _net_capability(torque_map: TorqueMap, coil: int, theta: float, k_nm_per_deg: float) -> float:
    """Net torque capability with the joint spring, N·m, signed.

    The spring's torque on the joint is restoring, ``-k·theta`` (k in Nm/deg, theta in deg).
    At the coil's maximum airgap (coil 1 at -4.5 deg) the spring pushes the same way as the
    coil and adds to it; at the minimum airgap (+4.5 deg) it pushes against the coil. The net
    capability is therefore ``tau_coil(theta, 3 A) - k·theta_deg``: the torque the joint gets
    in the coil's direction when the coil is at the 3 A limit (Fig. 7(b) vs 7(a)).
    """
    coil_torque = float(torque_map.capability(coil, theta, 3.0))
    return coil_torque - k_nm_per_deg * math.degrees(theta)


@pytest.mark.parametrize('coil', [1, 2])
def test_spring_improves_capability_5x_at_max_gap_and_costs_25_percent_at_min_gap(coil):
    """Fig. 7 text: 0.1538 Nm/deg gives 5× at maximum airgap and -25 % at minimum airgap.

    Tolerances: ratio 5 ± 0.25 (±5 %); change -25 % ± 2.5 percentage points. The default map
    measures 5.00× and -24.9 % (both coils, by the mirror symmetry).
    """
    torque_map = default_torque_map()
    sign = 1.0 if coil == 1 else -1.0
    max_gap, min_gap = -sign * RANGE_RAD, sign * RANGE_RAD
    k = JOINT_1_SPRING_NM_PER_DEG

    coil_at_max_gap = float(torque_map.capability(coil, max_gap))
    ratio = _net_capability(torque_map, coil, max_gap, k) / coil_at_max_gap
    assert ratio == pytest.approx(5.0, abs=0.25)

    coil_at_min_gap = float(torque_map.capability(coil, min_gap))
    change = _net_capability(torque_map, coil, min_gap, k) / coil_at_min_gap - 1.0
    assert change == pytest.approx(-0.25, abs=0.025)


def test_coil2_capability_at_plus_range_is_below_the_2hz_swing_requirement():
    """docs/model.md: at +4.5 deg, 3 A gives coil 2 only ≈ 0.17 Nm, short of the ≈ 0.29 Nm the
    4.5 deg / 2 Hz swing needs on joint 1 (tolerance ±5 % on 0.17 Nm)."""
    available = float(default_torque_map().capability(2, RANGE_RAD, 3.0))
    assert available < 0.0
    assert -available == pytest.approx(0.17, rel=0.05)
    assert -available < 0.29


def test_default_map_matches_the_model_on_its_grid():
    torque_map = default_torque_map()
    model = ReluctanceModel()
    theta = torque_map.angles_rad[:, None]
    current = torque_map.currents_a[None, :]
    expected = model.torque(theta, current)
    # The CSV holds 6 significant digits.
    np.testing.assert_allclose(torque_map.coil1.torque_nm, expected, rtol=1e-5, atol=1e-9)
    assert torque_map.mirrored


def test_shipped_csv_equals_generator_output(tmp_path):
    generator = _load_generator()
    out = tmp_path / 'map.csv'
    assert generator.main(['--out', str(out)]) == 0
    assert out.read_bytes() == config_path('torque_map_coil1.csv').read_bytes()


def test_generator_cli_help_and_bad_grid(tmp_path, capsys):
    generator = _load_generator()
    with pytest.raises(SystemExit) as exit_info:
        generator.main(['--help'])
    assert exit_info.value.code == 0
    assert '--out' in capsys.readouterr().out
    out = tmp_path / 'bad.csv'
    assert generator.main(['--out', str(out), '--angle-step-deg', '0.7']) == 2
    assert 'does not divide' in capsys.readouterr().err
    assert not out.exists()


def test_generator_grid_options(tmp_path):
    generator = _load_generator()
    out = tmp_path / 'coarse.csv'
    args = ['--out', str(out), '--angle-step-deg', '1.5', '--current-max-a', '4']
    assert generator.main(args) == 0
    loaded = load_torque_map_csv(out)
    np.testing.assert_allclose(np.degrees(loaded.angles_rad), np.arange(-4.5, 4.51, 1.5))
    np.testing.assert_allclose(loaded.currents_a, np.arange(0.0, 4.01, 0.25))


# --- interpolation -----------------------------------------------------------------------------


def test_bilinear_is_exact_on_grid_points():
    torque_map = _random_map()
    theta, current = np.meshgrid(torque_map.angles_rad, torque_map.currents_a, indexing='ij')
    np.testing.assert_array_equal(torque_map.torque(1, theta, current), torque_map.coil1.torque_nm)


@settings(max_examples=200, deadline=None)
@given(
    row=st.integers(0, 3),
    col=st.integers(0, 4),
    u=st.floats(0.0, 1.0),
    v=st.floats(0.0, 1.0),
)
def test_bilinear_is_linear_along_each_axis_inside_a_cell(row, col, u, v):
    torque_map = _random_map()
    a, c, t = torque_map.angles_rad, torque_map.currents_a, torque_map.coil1.torque_nm
    theta = a[row] + u * (a[row + 1] - a[row])
    current = c[col] + v * (c[col + 1] - c[col])
    # Along angle at a grid current: the straight line between the two nodes.
    along_angle = (1 - u) * t[row, col] + u * t[row + 1, col]
    assert float(torque_map.torque(1, theta, c[col])) == pytest.approx(along_angle, rel=1e-12)
    # Along current at a grid angle.
    along_current = (1 - v) * t[row, col] + v * t[row, col + 1]
    assert float(torque_map.torque(1, a[row], current)) == pytest.approx(along_current, rel=1e-12)
    # Inside the cell: linear in each coordinate with the other fixed (bilinear).
    corners = (
        (1 - u) * (1 - v) * t[row, col]
        + u * (1 - v) * t[row + 1, col]
        + (1 - u) * v * t[row, col + 1]
        + u * v * t[row + 1, col + 1]
    )
    assert float(torque_map.torque(1, theta, current)) == pytest.approx(corners, rel=1e-12)


def test_out_of_grid_angles_and_currents_clamp_to_the_edge():
    torque_map = _random_map()
    a, c = torque_map.angles_rad, torque_map.currents_a
    for beyond, edge in ((a[-1] + 0.1, a[-1]), (a[0] - 3.0, a[0])):
        assert torque_map.torque(1, beyond, 2.0) == torque_map.torque(1, edge, 2.0)
        assert torque_map.unit_current_torque(1, beyond) == torque_map.unit_current_torque(1, edge)
    assert torque_map.torque(1, 0.01, c[-1] + 10.0) == torque_map.torque(1, 0.01, c[-1])
    # Reluctance torque ignores the current's sign.
    assert torque_map.torque(1, 0.01, -2.0) == torque_map.torque(1, 0.01, 2.0)


def test_torque_is_vectorised_over_joints():
    torque_map = default_torque_map()
    theta = np.radians([-4.5, -1.0, 0.0, 2.2, 4.5])
    current = np.array([0.3, 1.0, 2.0, 2.9, 3.0])
    vector = torque_map.torque(1, theta, current)
    assert vector.shape == (5,)
    for k in range(5):
        assert vector[k] == torque_map.torque(1, theta[k], current[k])


def test_unit_current_torque_interpolates_when_1a_is_not_a_grid_current():
    angles = np.radians([-4.5, 4.5])
    currents = np.array([0.0, 0.8, 1.6])
    table = np.array([[0.0, 0.2, 0.6], [0.0, 1.0, 3.0]])
    torque_map = TorqueMap.from_arrays(angles, currents, table)
    # 1 A is a quarter of the way from 0.8 A to 1.6 A.
    low = 0.75 * 0.2 + 0.25 * 0.6
    high = 0.75 * 1.0 + 0.25 * 3.0
    assert float(torque_map.unit_current_torque(1, angles[0])) == pytest.approx(low)
    assert float(torque_map.unit_current_torque(1, 0.0)) == pytest.approx((low + high) / 2)
    assert float(torque_map.unit_current_torque(2, angles[0])) == pytest.approx(high)


@settings(max_examples=200, deadline=None)
@given(theta=st.floats(-0.2, 0.2), current=st.floats(-8.0, 8.0))
def test_coil2_is_the_mirror_of_coil1(theta, current):
    torque_map = default_torque_map()
    mirrored = -float(torque_map.torque(1, -theta, current))
    assert float(torque_map.torque(2, theta, current)) == mirrored
    assert float(torque_map.capability(2, theta, current)) == mirrored
    assert float(torque_map.unit_current_torque(2, theta)) == pytest.approx(
        float(torque_map.unit_current_torque(1, -theta)), rel=1e-12
    )
    assert float(torque_map.torque(2, theta, current)) <= 0.0


def test_separate_coil2_grid_is_used_and_must_be_negative():
    base = _random_map(1)
    coil2 = TorqueGrid(base.angles_rad, base.currents_a, -2.0 * base.coil1.torque_nm)
    torque_map = TorqueMap(base.coil1, coil2)
    assert not torque_map.mirrored
    assert float(torque_map.torque(2, 0.02, 1.7)) == pytest.approx(
        -2.0 * float(base.torque(1, 0.02, 1.7))
    )
    with pytest.raises(ConfigError, match=r'coil 2.*< 0'):
        TorqueMap(base.coil1, TorqueGrid(base.angles_rad, base.currents_a, base.coil1.torque_nm))


def test_bad_coil_number_is_refused():
    with pytest.raises(ValueError, match='coil must be 1 or 2'):
        default_torque_map().torque(3, 0.0, 1.0)


def _unit_curve_maps() -> dict[str, TorqueMap]:
    base = _random_map(4)
    shifted = base.angles_rad[1:] + 0.003  # coil 2 on its own grid, not a mirror image
    coil2 = TorqueGrid(shifted, base.currents_a, -1.5 * base.coil1.torque_nm[1:])
    return {'default': default_torque_map(), 'random': base, 'separate coil 2': TorqueMap(
        base.coil1, coil2)}


UNIT_CURVE_MAPS = _unit_curve_maps()


@pytest.mark.parametrize('name', list(UNIT_CURVE_MAPS))
@settings(max_examples=300, deadline=None)
@given(
    theta=st.one_of(
        st.floats(-0.2, 0.2),
        st.floats(allow_nan=False),
        st.sampled_from([0.0, -0.0, math.inf, -math.inf]),
    )
)
def test_scalar_unit_curves_equal_unit_current_torque_bit_for_bit(name, theta):
    torque_map = UNIT_CURVE_MAPS[name]
    curves = scalar_unit_current_torques(torque_map)
    for coil in (1, 2):
        expected = float(torque_map.unit_current_torque(coil, theta))
        actual = curves[coil - 1](theta)
        assert type(actual) is float
        assert actual == expected  # same arithmetic, not merely close


@pytest.mark.parametrize('name', list(UNIT_CURVE_MAPS))
def test_scalar_unit_curves_on_every_grid_angle_and_nan(name):
    torque_map = UNIT_CURVE_MAPS[name]
    curves = scalar_unit_current_torques(torque_map)
    grids = [torque_map.coil1.angles_rad]
    if torque_map.coil2 is not None:
        grids.append(torque_map.coil2.angles_rad)
    angles = np.concatenate([grid for grid in grids] + [-grid for grid in grids])
    for coil in (1, 2):
        expected = torque_map.unit_current_torque(coil, angles)
        assert [curves[coil - 1](angle) for angle in angles.tolist()] == expected.tolist()
        assert math.isnan(curves[coil - 1](math.nan))


# --- CSV ---------------------------------------------------------------------------------------


def test_csv_round_trip(tmp_path):
    original = _random_map(2)
    path = tmp_path / 'map.csv'
    write_torque_map_csv(original, path)
    loaded = load_torque_map_csv(path)
    np.testing.assert_allclose(loaded.angles_rad, original.angles_rad, rtol=1e-15, atol=1e-17)
    np.testing.assert_array_equal(loaded.currents_a, original.currents_a)
    np.testing.assert_array_equal(loaded.coil1.torque_nm, original.coil1.torque_nm)
    assert loaded.mirrored


def test_csv_round_trip_with_separate_coil2(tmp_path):
    base = _random_map(3)
    coil2 = TorqueGrid(base.angles_rad[1:], base.currents_a, -base.coil1.torque_nm[1:] * 0.5)
    original = TorqueMap(base.coil1, coil2)
    with pytest.raises(ValueError, match='coil2_path'):
        write_torque_map_csv(original, tmp_path / 'lost.csv')
    write_torque_map_csv(original, tmp_path / 'c1.csv', coil2_path=tmp_path / 'c2.csv')
    loaded = load_torque_map_csv(tmp_path / 'c1.csv', tmp_path / 'c2.csv')
    assert loaded.coil2 is not None
    np.testing.assert_array_equal(loaded.coil2.torque_nm, original.coil2.torque_nm)
    assert float(loaded.torque(2, 0.01, 2.0)) == pytest.approx(float(original.torque(2, 0.01, 2.0)))


GOOD_HEADER = 'angle_deg,0,1,2\n'
GOOD_ROWS = '-4.5,0,0.02,0.08\n4.5,0,0.34,1.36\n'
ROW_LOW = '-4.5,0,0.02,0.08\n'
ROW_HIGH = '4.5,0,0.34,1.36\n'
BAD_CSV_CASES = [
    ('', r'empty file'),
    ('\n\n', r'empty file'),
    ('angle_deg,0,1,1\n' + GOOD_ROWS, r'line 1, column 4.*currents must be strictly increasing'),
    (GOOD_HEADER + ROW_HIGH + ROW_LOW, r'line 3, column 1.*angles must be strictly increasing'),
    (GOOD_HEADER + ROW_LOW + ROW_LOW, r'line 3.*strictly increasing'),
    (GOOD_HEADER + '-4.5,0,nan,0.08\n' + ROW_HIGH, r'line 2, column 3.*finite'),
    (GOOD_HEADER + ROW_LOW + '4.5,0,0.34,inf\n', r'line 3, column 4.*finite'),
    ('angle_deg,0,NaN,2\n' + GOOD_ROWS, r'line 1, column 3.*finite'),
    (GOOD_HEADER + '-4.5,0,0.02\n' + ROW_HIGH, r'line 2: ragged row: 3 cells.*header has 4'),
    (GOOD_HEADER + '-4.5,0,0.02,0.08,9\n' + ROW_HIGH, r'line 2: ragged row: 5 cells'),
    (GOOD_HEADER + '-4.5,0,abc,0.08\n' + ROW_HIGH, r"line 2, column 3.*not a number: 'abc'"),
    (GOOD_HEADER + 'low,0,0.02,0.08\n' + ROW_HIGH, r'line 2, column 1 \(angle.*not a number'),
    ('angle_deg,0,1A,2\n' + GOOD_ROWS, r'line 1, column 3 \(header current, A\).*not a number'),
    (GOOD_HEADER + ROW_LOW, r'at least 2 angle rows, got 1'),
    ('angle_deg,1\n-4.5,0.02\n4.5,0.34\n', r'at least 2 currents'),
    ('angle_deg,2,3\n-4.5,0.08,0.2\n4.5,1.36,3\n', r'must span 1.0 A'),
    (GOOD_HEADER + '-4.5,0,0,0.08\n' + ROW_HIGH, r'coil 1.*> 0'),
    (GOOD_HEADER + '-4.5,0,-0.02,0.08\n' + ROW_HIGH,
     r'line 2, column 3 \(torque at 1 A\): -0.02 N·m has the wrong sign.*coil 1 torques'),
    (GOOD_HEADER + ROW_LOW + '4.5,0,0.34,0.3\n',
     r'line 3, column 4 \(torque at 2 A\).*less than \|0.34\| N·m at 1 A'),
]


@pytest.mark.parametrize(('content', 'expected'), BAD_CSV_CASES)
def test_bad_csv_raises_config_error_naming_file_and_problem(tmp_path, content, expected):
    path = tmp_path / 'bad_map.csv'
    path.write_text(content)
    with pytest.raises(ConfigError, match=expected) as error:
        load_torque_map_csv(path)
    assert 'bad_map.csv' in str(error.value)


def test_missing_file_raises_config_error(tmp_path):
    with pytest.raises(ConfigError, match='cannot read'):
        load_torque_map_csv(tmp_path / 'nope.csv')


def test_csv_tolerates_blank_lines_spaces_and_bom(tmp_path):
    path = tmp_path / 'map.csv'
    path.write_text('\ufeffangle_deg, 0, 1, 2\n\n-4.5, 0, 0.02, 0.08\n4.5,0,0.34,1.36\n\n')
    torque_map = load_torque_map_csv(path)
    assert float(torque_map.unit_current_torque(1, RANGE_RAD)) == pytest.approx(0.34)


# --- reluctance model --------------------------------------------------------------------------


def test_model_is_quadratic_below_the_knee_and_continuous_at_it():
    model = ReluctanceModel()
    for theta in np.radians([-4.5, 0.0, 3.0, 4.5]):
        knee = float(model.knee_current(theta))
        k = float(model.torque_constant(theta))
        assert float(model.torque(theta, 0.5 * knee)) == pytest.approx(k * (0.5 * knee) ** 2)
        eps = 1e-7
        below, above = model.torque(theta, knee - eps), model.torque(theta, knee + eps)
        assert float(above - below) == pytest.approx(2 * k * knee * 2 * eps, rel=1e-3)
        # The knee torque is ≈ 1.5 N·m at every angle (docs/model.md).
        assert k * knee**2 == pytest.approx(1.5, rel=0.01)
        # Saturation: less torque than the square law would promise.
        assert float(model.torque(theta, 1.5 * knee)) < k * (1.5 * knee) ** 2


def test_model_inductance_is_consistent_with_its_torque():
    """Co-energy: 0.5·i²·dL/dθ is the unsaturated torque, so 0.5·dL/dθ ≈ K(θ) (L0 is an
    estimate given to three digits: 0.5 % tolerance)."""
    model = ReluctanceModel()
    h = 1e-6
    for theta in np.radians([-4.5, -2.0, 0.0, 2.0, 4.5]):
        slope = (model.inductance(theta + h) - model.inductance(theta - h)) / (2 * h)
        assert 0.5 * float(slope) == pytest.approx(float(model.torque_constant(theta)), rel=5e-3)
    assert float(model.inductance(0.0)) == pytest.approx(model.l_sigma_h + model.l0_h)
    assert model.resistance_ohm > 0.0


def test_model_rejects_angles_where_its_gap_closes():
    with pytest.raises(ValueError, match='airgap'):
        ReluctanceModel().torque(math.radians(30.0), 1.0)


def test_a_coil2_csv_with_a_positive_torque_is_refused(tmp_path):
    (tmp_path / 'c1.csv').write_text(GOOD_HEADER + GOOD_ROWS)
    (tmp_path / 'c2.csv').write_text(GOOD_HEADER + '-4.5,0,-1.36,-2\n4.5,0,0.02,-0.08\n')
    with pytest.raises(ConfigError, match=r'c2.csv: line 3, column 3.*coil 2 torques are ≤ 0'):
        load_torque_map_csv(tmp_path / 'c1.csv', tmp_path / 'c2.csv')
