"""Parameter tables (ROS-free): types, descriptor constraints, list checks, the --help text,
the check of parameter-file values."""

from __future__ import annotations

import subprocess
import sys

import pytest

from spine_control.core.parameter_spec import (
    ParameterSpec,
    find,
    format_value,
    list_lengths,
    list_ranges,
    render_help,
    value_problem,
)
from spine_control.nodes.parameter_tables import (
    JOINT_CONTROLLER,
    KD_RANGE,
    KP_RANGE,
    TABLES,
    TRAJECTORY_GENERATOR,
)

GAINS = ParameterSpec('kp', [1.0, 2.0], 'gains, N·m/rad', value_range=(0.0, 200.0), length=2)


def test_the_type_follows_the_default_or_the_kind():
    assert ParameterSpec('a', True, '').type_name == 'bool'
    assert ParameterSpec('a', 3, '').type_name == 'integer'
    assert ParameterSpec('a', 0.5, '').type_name == 'double'
    assert ParameterSpec('a', '', '').type_name == 'string'
    assert GAINS.type_name == 'double_array' and GAINS.is_list
    assert ParameterSpec('a', None, '', kind='string_array').type_name == 'string_array'
    with pytest.raises(ValueError, match='needs a kind'):
        ParameterSpec('a', None, '')
    with pytest.raises(ValueError, match='is not one of'):
        ParameterSpec('a', None, '', kind='matrix')


def test_a_list_range_is_stated_as_the_descriptors_additional_constraints():
    assert GAINS.additional_constraints == 'each element in [0.0, 200.0]'
    assert ParameterSpec('a', 0.5, '', value_range=(0.0, 1.0)).additional_constraints == ''
    given = ParameterSpec('a', None, '', kind='double_array', constraints='empty or 4 values')
    assert given.additional_constraints == 'empty or 4 values'


def test_list_ranges_and_lengths_come_from_the_table():
    assert list_ranges(JOINT_CONTROLLER) == {'kp': KP_RANGE, 'kd': KD_RANGE}
    assert list_lengths(JOINT_CONTROLLER) == {'kp': 5, 'kd': 5}
    assert list_ranges(TRAJECTORY_GENERATOR) == {}


@pytest.mark.parametrize(('spec', 'value', 'problem'), [
    (GAINS, [1.0, 3.0], ''),
    (GAINS, [1.0], 'kp: expected 2 values, got 1'),
    (GAINS, [1.0, 300.0], r'kp[1]: 300.0 outside [0.0, 200.0]'),
    (GAINS, [1, 2.0], 'kp[0]: expected a double, got 1'),
    (GAINS, 1.0, 'kp: expected a list of double, got 1.0'),
    (ParameterSpec('rate', 500.0, '', value_range=(10.0, 2000.0)), 500, 'rate: expected a double'),
    (ParameterSpec('rate', 500.0, '', value_range=(10.0, 2000.0)), 5.0, 'rate: 5.0 outside'),
    (ParameterSpec('rate', 500.0, '', value_range=(10.0, 2000.0)), float('nan'), 'outside'),
    (ParameterSpec('n', 1, '', value_range=(0, 9)), True, 'n: expected a integer, got True'),
    (ParameterSpec('on', False, ''), 'yes', "on: expected a bool, got 'yes'"),
    (ParameterSpec('file', '', ''), '/x.csv', ''),
    (ParameterSpec('motion', None, '', kind='double_array'), [], ''),
])
def test_value_problem_names_the_parameter_and_what_is_wrong(spec, value, problem):
    found = value_problem(spec, value)
    assert (found == '') if problem == '' else problem in found, found


def test_help_lists_every_parameter_with_default_range_and_read_only():
    text = render_help(JOINT_CONTROLLER, 'parameters')
    assert text.startswith('parameters:\n')
    for spec in JOINT_CONTROLLER:
        assert f'\n  {spec.name} = {format_value(spec.default)}' in text
    assert '  kp = [5.0, 3.7, 2.4, 1.25, 0.4]  each in [0, 200]  5 values\n' in text
    assert '  model_file = \'\'  read only\n' in text
    assert '  latency_s = -1.0  [-1, 0.1]\n' in text
    assert '\n  use_sim_time (rclpy): follow /clock\n' in text
    assert '\n  start_type_description_service (rclpy): ' in text
    start_motion = render_help(TRAJECTORY_GENERATOR)
    assert '  start_motion = unset  double list\n' in start_motion
    assert max(len(line) for line in start_motion.splitlines()) <= 92


def test_every_table_has_unique_names_and_a_description():
    for node, table in TABLES.items():
        names = [spec.name for spec in table]
        assert len(set(names)) == len(names), node
        assert all(spec.description for spec in table), node
        assert find(table, names[0]) is table[0]
        with pytest.raises(KeyError):
            find(table, 'no_such_parameter')


def test_the_tables_import_without_rclpy():
    code = ('import sys, spine_control.nodes.parameter_tables; '
            'sys.exit("rclpy" in sys.modules)')
    assert subprocess.run([sys.executable, '-c', code], check=False).returncode == 0
