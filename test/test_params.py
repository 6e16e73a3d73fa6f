"""The spine model file loads, and every kind of bad value is refused naming its field."""

import math

import pytest
import yaml

from spine_control.core.params import (
    TABLE_I_NM_PER_DEG,
    ConfigError,
    load_spine_params,
    params_from_mapping,
)
from spine_control.core.resources import config_path


def _shipped() -> dict:
    return yaml.safe_load(config_path('spine_model.yaml').read_text())


def test_shipped_file_holds_the_paper_values():
    params = load_spine_params()
    assert params.link_length_m == pytest.approx(0.042)
    assert params.com_distance_m == pytest.approx(0.02208)
    assert params.module_mass_kg == pytest.approx(0.31)
    assert params.current_limit_a == pytest.approx(3.0)
    assert params.torque_limit_nm == pytest.approx(1.5)
    assert params.joint_range_rad == pytest.approx(math.radians(4.5))


def test_spring_rates_follow_from_counts_within_one_percent_of_table_i():
    rates = load_spine_params().spring_rates_nm_per_deg
    for joint, (rate, printed) in enumerate(zip(rates, TABLE_I_NM_PER_DEG, strict=True), 1):
        assert rate == pytest.approx(printed, rel=0.01), f'joint {joint}'


@pytest.mark.parametrize(
    ('key', 'value', 'message'),
    [
        ('module_mass_kg', -0.31, 'module_mass_kg: must be > 0'),
        ('module_mass_kg', float('nan'), 'module_mass_kg: must be finite'),
        ('link_length_m', 'long', 'link_length_m: expected a number'),
        ('gravity_mps2', True, 'gravity_mps2: expected a number'),
        ('pin_damping_nms_per_rad', -1.0, 'pin_damping_nms_per_rad: must be >= 0'),
        ('colour', 'red', 'colour: unknown key'),
        ('com_distance_m', 0.5, 'com_distance_m: 0.5 is beyond link_length_m'),
    ],
)
def test_bad_values_are_refused_naming_the_field(key, value, message):
    data = _shipped()
    data[key] = value
    with pytest.raises(ConfigError, match=message):
        params_from_mapping(data, source='spine_model.yaml')


@pytest.mark.parametrize(
    ('key', 'value', 'message'),
    [
        ('spring_2_count', [2, 1, 3, 2], r'springs.spring_2_count: expected a list of 5'),
        ('spring_1_count', [1, 1, 0, -1, 0], r'springs.spring_1_count\[3\]'),
        ('spring_1_rate_lbs_per_in', 0.0, 'springs.spring_1_rate_lbs_per_in: must be > 0'),
        ('stiffness', 3, 'springs.stiffness: unknown key'),
    ],
)
def test_bad_spring_values_are_refused_naming_the_field(key, value, message):
    data = _shipped()
    data['springs'][key] = value
    with pytest.raises(ConfigError, match=message):
        params_from_mapping(data)


def test_malformed_yaml_and_missing_file_name_the_file(tmp_path):
    bad = tmp_path / 'bad.yaml'
    bad.write_text('link_length_m: [0.042\n')
    with pytest.raises(ConfigError, match=r'bad\.yaml: malformed YAML'):
        load_spine_params(bad)
    with pytest.raises(ConfigError, match='cannot read model file'):
        load_spine_params(tmp_path / 'missing.yaml')
    top = tmp_path / 'list.yaml'
    top.write_text('- 1\n- 2\n')
    with pytest.raises(ConfigError, match='expected a YAML mapping'):
        load_spine_params(top)


@pytest.mark.parametrize(('key', 'message'), [
    ('module_mass_kg', 'module_mass_kg: missing'),
    ('pin_damping_nms_per_rad', 'pin_damping_nms_per_rad: missing'),
])
def test_every_key_of_the_model_file_is_required(key, message):
    data = _shipped()
    del data[key]
    with pytest.raises(ConfigError, match=message):
        params_from_mapping(data)
    data = _shipped()
    del data['springs']['lever_arm_m']
    with pytest.raises(ConfigError, match=r'springs\.lever_arm_m: missing'):
        params_from_mapping(data)


@pytest.mark.parametrize(('key', 'value'), [
    ('current_limit_a', 3.01), ('torque_limit_nm', 2.0), ('joint_range_deg', 6.0)])
def test_ratings_and_travel_may_be_lowered_not_raised(key, value):
    data = _shipped()
    data[key] = value
    with pytest.raises(ConfigError, match=f'{key}: {value:g} is above the spine'):
        params_from_mapping(data)
    data[key] = 0.5
    assert getattr(params_from_mapping(data), key) == 0.5
