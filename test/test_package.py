"""The package builds the way a ROS user builds it, and `ros2 run` can find every executable.

`ros2 run spine_control <name>` asks the ament index for the package prefix and runs
`<prefix>/lib/spine_control/<name>`; these tests make the same look-ups through
ament_index_python on a real `colcon build` install tree.
"""

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from catkin_pkg.package import parse_package

ROOT = Path(__file__).resolve().parent.parent


def _console_scripts() -> list[str]:
    tree = ast.parse((ROOT / 'setup.py').read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], 'id', '') == 'CONSOLE_SCRIPTS':
            return [ast.literal_eval(elt).split('=')[0].strip() for elt in node.value.elts]
    raise AssertionError('setup.py has no CONSOLE_SCRIPTS list')


EXECUTABLES = _console_scripts()


def test_package_xml_is_format_3_and_declares_ros_dependencies():
    package = parse_package(str(ROOT / 'package.xml'))
    assert package.name == 'spine_control'
    assert package.package_format == 3
    assert package.get_build_type() == 'ament_python'
    run_depends = {dep.name for dep in package.exec_depends}
    for needed in ('rclpy', 'sensor_msgs', 'std_msgs', 'trajectory_msgs', 'diagnostic_msgs'):
        assert needed in run_depends


@pytest.fixture(scope='module')
def install_tree(tmp_path_factory) -> Path:
    colcon = shutil.which('colcon') or str(Path(sys.executable).with_name('colcon'))
    base = tmp_path_factory.mktemp('colcon')
    source = base / 'src' / 'spine_control'
    shutil.copytree(
        ROOT,
        source,
        ignore=shutil.ignore_patterns('.venv', '.git', 'build', 'install', 'log', '*.egg-info',
                                      '__pycache__', 'output', '.hypothesis', '.*cache'),
    )
    result = subprocess.run(
        [colcon, '--log-base', str(base / 'log'), 'build', '--base-paths', str(base / 'src'),
         '--build-base', str(base / 'build'), '--install-base', str(base / 'install')],
        cwd=base, capture_output=True, text=True, timeout=300, check=False,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return base / 'install'


def _site_packages(install: Path) -> Path:
    return next((install / 'spine_control' / 'lib').glob('python3*/site-packages'))


def test_colcon_install_is_listed_in_the_ament_index(install_tree, monkeypatch):
    from ament_index_python.packages import (
        get_package_prefix,
        get_package_share_directory,
        get_packages_with_prefixes,
    )

    prefix = install_tree / 'spine_control'
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'{prefix}{os.pathsep}{sys.prefix}')
    assert 'spine_control' in get_packages_with_prefixes()
    assert Path(get_package_prefix('spine_control')) == prefix
    share = Path(get_package_share_directory('spine_control'))
    assert (share / 'package.xml').is_file()
    assert (share / 'config' / 'spine_model.yaml').is_file()


@pytest.mark.parametrize('name', EXECUTABLES)
def test_ros2_run_finds_and_runs_each_executable(install_tree, name, monkeypatch):
    from ament_index_python.packages import get_package_prefix

    prefix = install_tree / 'spine_control'
    monkeypatch.setenv('AMENT_PREFIX_PATH', f'{prefix}{os.pathsep}{sys.prefix}')
    executable = Path(get_package_prefix('spine_control')) / 'lib' / 'spine_control' / name
    assert executable.is_file() and os.access(executable, os.X_OK)
    env = dict(os.environ, PYTHONPATH=str(_site_packages(install_tree)))
    result = subprocess.run([str(executable), '--help'], env=env, cwd=install_tree,
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    assert 'usage' in result.stdout.lower()


@pytest.mark.parametrize('module', [
    'spine_control.nodes.bag_recorder', 'spine_control.nodes.robot_description',
    'spine_control.nodes.spine_viewer', 'spine_control.nodes.current_allocator',
    'spine_control.nodes.trajectory_generator', 'spine_control.nodes.parameter_tables',
])
def test_nodes_without_the_prediction_start_without_numba(module):
    """Only the nodes that run compiled kernels (joint_controller's prediction, the plant,
    the emulator) import numba: it costs the others ~0.4 s of start-up, which a recorder
    started just before a motion turns into a late first message."""
    code = f'import sys, {module}; print("numba" in sys.modules)'
    result = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                            timeout=60, check=True)
    assert result.stdout.strip() == 'False', f'{module} imports numba'
