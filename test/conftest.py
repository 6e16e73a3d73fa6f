"""Suite-wide safety net: no process a test started outlives the test session; and the
test tiers (markers ``core``, ``node``, ``system``, by module: ``pytest -m core`` runs the
fast ROS-free tier alone); and the fixtures several test modules share (``ros``, ``mcus``
of test/fake_mcu.py, the report tests' ``run_data``/``bag``/``legacy_bag`` of
test/synthetic_bag.py).

Every child a test starts inherits ``SPINE_TEST_RUN`` (set here, once per pytest process);
after each test module any process still carrying this run's marker is killed and
reported, so one failing test cannot leave a graph running that slows down the rest.
"""

from __future__ import annotations

import contextlib
import os
import signal
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    import numpy as np
    from fake_mcu import FakeMcu

MARKER = 'SPINE_TEST_RUN'
os.environ.setdefault(MARKER, uuid.uuid4().hex)


def _marked_pids(marker: str) -> list[int]:
    needle = f'{MARKER}={marker}'.encode()
    pids = []
    for entry in Path('/proc').iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            if needle in (entry / 'environ').read_bytes().split(b'\0'):
                pids.append(int(entry.name))
        except OSError:
            continue
    return pids


@pytest.fixture(scope='module', autouse=True)
def _no_process_left_behind(request):
    """After each test module (its own fixtures torn down first), kill what it left."""
    yield
    leftovers = _marked_pids(os.environ[MARKER])
    for pid in leftovers:
        with contextlib.suppress(OSError):
            os.kill(pid, signal.SIGKILL)
    if leftovers:
        print(f'\n[conftest] {request.module.__name__} left {len(leftovers)} process(es) '
              f'running; killed: {leftovers}')


SYSTEM_MODULES = frozenset({
    'test_benchmark_graph', 'test_bringup', 'test_demo_bag', 'test_hw_graph', 'test_package',
    'test_realtime', 'test_system', 'test_two_hosts', 'test_viewer_graph',
})
"""Whole graphs of processes (and the package build): minutes, CPU-hungry."""
NODE_MODULES = frozenset({
    'test_bag_recorder', 'test_cdr', 'test_current_allocator_node', 'test_executor',
    'test_hw_bridge_lifecycle', 'test_hw_bridge_link', 'test_hw_bridge_node',
    'test_joint_controller_node', 'test_node_cli', 'test_report', 'test_report_loader',
    'test_robot_description', 'test_sim_plant_node', 'test_trajectory_generator_node',
})
"""One node (or rclpy itself) at a time. Every other module is ``core``: no ROS."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Mark every test with its tier (module docstring)."""
    for item in items:
        module = item.module.__name__.rsplit('.', 1)[-1] if item.module else ''
        tier = ('system' if module in SYSTEM_MODULES
                else 'node' if module in NODE_MODULES else 'core')
        item.add_marker(tier)


@pytest.fixture
def ros(request: pytest.FixtureRequest):
    """A :class:`ros_harness.RosHarness` in the test module's own ROS domain
    (``domain_id_for`` of its file); its probe node is named by the module's
    ``ROS_PROBE_NAME`` if it has one."""
    from ros_harness import RosHarness, domain_id_for

    probe = getattr(request.module, 'ROS_PROBE_NAME', None)
    kwargs = {'probe_name': probe} if probe else {}
    with RosHarness(domain_id_for(request.module.__file__), **kwargs) as harness:
        yield harness


@pytest.fixture
def mcus() -> Iterator[list[FakeMcu]]:
    """The :class:`fake_mcu.FakeMcu` s a test makes (``fake_mcu.new_mcu(mcus)``), closed
    after it."""
    created: list[FakeMcu] = []
    yield created
    for mcu in created:
        mcu.close()


@pytest.fixture(scope='module')
def run_data() -> dict[str, np.ndarray]:
    """The synthetic run of the report tests (``synthetic_bag.synthetic_run``)."""
    from synthetic_bag import synthetic_run

    return synthetic_run()


@pytest.fixture(scope='module')
def bag(tmp_path_factory: pytest.TempPathFactory, run_data: dict[str, np.ndarray]) -> Path:
    """``run_data`` as a rosbag2 MCAP bag (``synthetic_bag.write_bag``)."""
    from synthetic_bag import write_bag

    return write_bag(tmp_path_factory.mktemp('bags') / 'run', run_data)


@pytest.fixture(scope='module')
def legacy_bag(tmp_path_factory: pytest.TempPathFactory,
               run_data: dict[str, np.ndarray]) -> Path:
    """``run_data`` as a bag of the old Float64MultiArray commands."""
    from synthetic_bag import write_bag

    return write_bag(tmp_path_factory.mktemp('bags') / 'legacy', run_data, legacy=True)
