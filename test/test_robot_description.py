"""``robot_description`` publishes the URDF latched: a subscriber that starts after it still
receives it (transient local), and it is the shipped ``urdf/spine.urdf``."""

from __future__ import annotations

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from ros_harness import RosHarness, domain_id_for, interrupt, isolated_environment, poll_until
from std_msgs.msg import String

from spine_control.core.resources import urdf_path
from spine_control.nodes.robot_description import DESCRIPTION_QOS

DOMAIN_ID = domain_id_for(__file__)
MODULE = 'spine_control.nodes.robot_description'


def _canonical(text: str) -> str:
    return ET.canonicalize(text, strip_text=True)


def test_a_late_subscriber_receives_the_shipped_urdf(tmp_path: Path) -> None:
    log = tmp_path / 'robot_description.log'
    with log.open('w') as handle:
        process = subprocess.Popen(
            [sys.executable, '-m', MODULE, '--ros-args', '-r', '__ns:=/spine'],
            stdout=handle, stderr=subprocess.STDOUT, env=isolated_environment(DOMAIN_ID))
    try:
        # Late: the node has published (and says so) before the subscriber exists.
        poll_until(lambda: 'published the URDF' in log.read_text(), 60.0,
                   'robot_description to publish', check=lambda: _alive(process, log))
        with RosHarness(DOMAIN_ID) as ros:
            received = ros.record(String, '/spine/robot_description', DESCRIPTION_QOS)
            ros.spin_until(lambda: len(received) >= 1, 30.0, 'the latched URDF')
            text = received.last.data
    finally:
        code = interrupt(process)
    assert code == 0, log.read_text()
    shipped = urdf_path().read_text()
    assert text == shipped  # the same generator and model: the same bytes
    assert _canonical(text) == _canonical(shipped)
    root = ET.fromstring(text)
    assert root.tag == 'robot' and root.get('name') == 'spine'
    joints = [joint.get('name') for joint in root.iter('joint') if joint.get('type') == 'revolute']
    assert joints == [f'joint_{index}' for index in range(1, 6)]


def _alive(process: subprocess.Popen, log: Path) -> None:
    assert process.poll() is None, f'robot_description exited:\n{log.read_text()}'


def test_a_bad_model_file_exits_2_naming_it(tmp_path: Path) -> None:
    missing = tmp_path / 'missing.yaml'
    result = subprocess.run(
        [sys.executable, '-m', MODULE, '--ros-args', '-p', f'model_file:={missing}'],
        capture_output=True, text=True, timeout=60, env=isolated_environment(DOMAIN_ID))
    assert result.returncode == 2, result
    assert 'model_file' in result.stderr and str(missing) in result.stderr
