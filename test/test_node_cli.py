"""The node executables refuse what they cannot honour: unknown options, ROS arguments
without ``--ros-args``, a missing or malformed ``--params-file`` (exit 2, naming the cause),
and warn about parameter-file keys that match no parameter of theirs."""

from __future__ import annotations

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from ros_harness import RosHarness, domain_id_for, isolated_environment

from spine_control.core.parameter_spec import (
    RCLPY_PARAMETERS,
    find,
    value_problem,
)
from spine_control.core.params_file import ParamsFileError, read_params_file
from spine_control.core.resources import config_path
from spine_control.nodes.parameter_tables import TABLES
from spine_control.nodes.parameters import undeclared_parameters
from spine_hw_bridge.bridge_params import HW_BRIDGE
from spine_sim.plant_parameters import SIM_PLANT

DOMAIN_ID = domain_id_for(__file__)
NODE_MODULES = {
    'joint_controller': 'spine_control.nodes.joint_controller',
    'trajectory_generator': 'spine_control.nodes.trajectory_generator',
    'current_allocator': 'spine_control.nodes.current_allocator',
    'sim_plant': 'spine_sim.sim_plant_node',
    'hw_bridge': 'spine_hw_bridge.hw_bridge_node',
}
EXTRA_MODULES = {
    'robot_description': 'spine_control.nodes.robot_description',
    'spine_viewer': 'spine_control.nodes.spine_viewer',
}
"""Nodes outside the params file (no section in config/spine.yaml)."""
TABLE_MODULES = {
    **{name: NODE_MODULES[name] for name in
       ('joint_controller', 'trajectory_generator', 'current_allocator')},
    **EXTRA_MODULES,
    'bag_recorder': 'spine_control.nodes.bag_recorder',
    'hw_bridge': NODE_MODULES['hw_bridge'],
    'sim_plant': NODE_MODULES['sim_plant'],
}
"""The nodes whose parameters are a table."""
ALL_TABLES = {**TABLES, 'hw_bridge': HW_BRIDGE, 'sim_plant': SIM_PLANT}
"""Every node's table: spine_control's (nodes.parameter_tables), the bridge's, the plant's."""
SHIPPED = str(config_path('spine.yaml'))


def run(module: str, *args: str, timeout_s: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', module, *args], capture_output=True,
                          text=True, timeout=timeout_s, env=isolated_environment(DOMAIN_ID))


@pytest.mark.parametrize('node', sorted({**NODE_MODULES, **EXTRA_MODULES}))
def test_an_unknown_option_exits_2_naming_it(node: str) -> None:
    result = run({**NODE_MODULES, **EXTRA_MODULES}[node], '--bogus-flag')
    assert result.returncode == 2, result
    assert 'unrecognized arguments: --bogus-flag' in result.stderr


@pytest.mark.parametrize('node', sorted(EXTRA_MODULES))
def test_help_names_topics_and_parameters(node: str) -> None:
    result = run(EXTRA_MODULES[node], '--help')
    assert result.returncode == 0, result
    assert 'usage' in result.stdout and 'parameters' in result.stdout
    assert 'robot_description' in result.stdout


def test_ros_arguments_without_ros_args_exit_2_and_say_what_was_meant() -> None:
    result = run(NODE_MODULES['joint_controller'], '--params-file', SHIPPED)
    assert result.returncode == 2, result
    assert f'did you mean --ros-args --params-file {SHIPPED}?' in result.stderr


def test_a_malformed_or_missing_params_file_exits_2_naming_the_file(tmp_path: Path) -> None:
    broken = tmp_path / 'broken.yaml'
    broken.write_text('/**/current_allocator:\n  ros__parameters:\n    current_limit_a: [1,\n')
    result = run(NODE_MODULES['current_allocator'], '--ros-args', '--params-file', str(broken))
    assert result.returncode == 2, result
    assert f'--params-file {broken}: not valid YAML at line 4' in result.stderr
    missing = tmp_path / 'missing.yaml'
    result = run(NODE_MODULES['current_allocator'], '--ros-args', '--params-file', str(missing))
    assert result.returncode == 2, result
    assert f'--params-file {missing}: cannot read it (No such file or directory)' in result.stderr
    not_sections = tmp_path / 'list.yaml'
    not_sections.write_text('- current_limit_a: 1.0\n')
    result = run(NODE_MODULES['current_allocator'], '--ros-args', '--params-file',
                 str(not_sections))
    assert result.returncode == 2, result
    assert 'expected a mapping of node names' in result.stderr


def test_a_params_file_key_no_parameter_matches_is_warned_about(tmp_path: Path) -> None:
    typo = tmp_path / 'typo.yaml'
    typo.write_text('/**/current_allocator:\n  ros__parameters:\n    current_limit: 2.0\n'
                    '    input_timeout_s: 0.05\n/**/joint_controller:\n  ros__parameters:\n'
                    '    kp_typo: 1.0\n')
    process = subprocess.Popen(
        [sys.executable, '-m', NODE_MODULES['current_allocator'], '--ros-args', '-r',
         '__ns:=/spine', '--params-file', str(typo)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        env=isolated_environment(DOMAIN_ID))
    lines: list[str] = []
    try:
        deadline = time.monotonic() + 60.0
        assert process.stdout is not None
        while time.monotonic() < deadline:
            line = process.stdout.readline()
            if not line:
                break
            lines.append(line)
            if 'matches no parameter' in line:
                break
        process.send_signal(signal.SIGINT)
        rest, _ = process.communicate(timeout=20.0)
    finally:
        if process.poll() is None:
            process.kill()
            process.wait()
    output = ''.join(lines) + rest
    assert 'matches no parameter of this node: /**/current_allocator: current_limit' in output
    assert 'kp_typo' not in output  # another node's section
    assert process.returncode == 0, output


def test_the_shipped_params_file_names_only_declared_parameters_with_valid_values() -> None:
    """Every key of config/spine.yaml is a parameter its node declares (no warning at start),
    and its value is valid for the parameter's spec in the node's table (type, range, list
    length)."""
    from spine_control.nodes.current_allocator import CurrentAllocatorNode
    from spine_control.nodes.joint_controller import JointControllerNode
    from spine_control.nodes.trajectory_generator import TrajectoryGeneratorNode
    from spine_hw_bridge.hw_bridge_node import HwBridgeNode
    from spine_sim.sim_plant_node import SimPlantNode

    sections = read_params_file(SHIPPED)
    named = {pattern.rsplit('/', 1)[-1] for pattern in sections}
    assert named == set(NODE_MODULES), named
    with RosHarness(DOMAIN_ID) as ros:
        for node_class in (CurrentAllocatorNode, JointControllerNode, TrajectoryGeneratorNode,
                           HwBridgeNode, SimPlantNode):
            node = node_class(**ros.node_kwargs())
            try:
                assert undeclared_parameters(node, sections) == [], node.get_name()
                table = ALL_TABLES[node.get_name()]
                for pattern, values in sections.items():
                    if pattern.rsplit('/', 1)[-1] != node.get_name():
                        continue
                    for key, value in values.items():
                        assert value_problem(find(table, key), value) == '', (pattern, key)
            finally:
                node.destroy_node()


def test_help_lists_every_declared_parameter(tmp_path: Path) -> None:
    """Each table node's ``--help`` names every parameter the node declares."""
    from spine_control.nodes.bag_recorder import BagRecorderNode
    from spine_control.nodes.current_allocator import CurrentAllocatorNode
    from spine_control.nodes.joint_controller import JointControllerNode
    from spine_control.nodes.robot_description import RobotDescriptionNode
    from spine_control.nodes.spine_viewer import SpineViewerNode
    from spine_control.nodes.trajectory_generator import TrajectoryGeneratorNode
    from spine_hw_bridge.hw_bridge_node import HwBridgeNode
    from spine_sim.sim_plant_node import SimPlantNode

    nodes = {
        'joint_controller': (JointControllerNode, {}),
        'trajectory_generator': (TrajectoryGeneratorNode, {}),
        'current_allocator': (CurrentAllocatorNode, {}),
        'bag_recorder': (BagRecorderNode, {'output': str(tmp_path / 'bag')}),
        'robot_description': (RobotDescriptionNode, {}),
        'spine_viewer': (SpineViewerNode, {'port': 0}),
        'hw_bridge': (HwBridgeNode, {'autostart': False}),
        'sim_plant': (SimPlantNode, {}),
    }
    assert set(nodes) == set(ALL_TABLES)
    declared: dict[str, list[str]] = {}
    with RosHarness(DOMAIN_ID) as ros:
        for name, (node_class, overrides) in nodes.items():
            node = node_class(**ros.node_kwargs(**overrides))
            try:
                declared[name] = list(node.list_parameters([], 0).names)
            finally:
                node.destroy_node()
    for name, names in declared.items():
        rclpy_names = {rclpy_name for rclpy_name, _ in RCLPY_PARAMETERS}
        assert {spec.name for spec in ALL_TABLES[name]} | rclpy_names == set(names), name
        result = run(TABLE_MODULES[name], '--help')
        assert result.returncode == 0, result
        listed = set(re.findall(r'^  ([\w.]+)[ =]', result.stdout.split('\nparameters', 1)[1],
                                re.MULTILINE))
        assert set(names) <= listed, (name, set(names) - listed)


def test_params_file_reader_flattens_nesting_and_names_bad_sections(tmp_path: Path) -> None:
    nested = tmp_path / 'nested.yaml'
    nested.write_text('spine:\n  sim_plant:\n    ros__parameters:\n      current_loop:\n'
                      '        kp_v_per_a: 40.0\n')
    assert read_params_file(str(nested)) == {'/spine/sim_plant': {'current_loop.kp_v_per_a': 40.0}}
    bad = tmp_path / 'bad.yaml'
    bad.write_text('/**/sim_plant:\n  ros__parameters: 3\n')
    with pytest.raises(ParamsFileError, match=r"'/\*\*/sim_plant/ros__parameters' must be a"):
        read_params_file(str(bad))


def test_spine_bringup_refuses_a_malformed_params_file_before_starting_anything(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from spine_control.launch.bringup import main

    broken = tmp_path / 'broken.yaml'
    broken.write_text('/**/joint_controller:\n  ros__parameters:\n    kp: [1.0,\n')
    with pytest.raises(SystemExit) as exit_info:
        main(['--params-file', str(broken)])
    assert exit_info.value.code == 2
    assert f'--params-file {broken}: not valid YAML at line 4' in capsys.readouterr().err
