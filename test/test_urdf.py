"""Tests of the URDF generator (spine_sim.urdf) and the shipped urdf/spine.urdf."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET

import pytest

from spine_control.core.params import load_spine_params
from spine_control.core.resources import urdf_path
from spine_sim.chain_model import JOINT_AXIS, ChainGeometry
from spine_sim.urdf import build_urdf, main

PARAMS = load_spine_params()
GEOMETRY = ChainGeometry.from_params(PARAMS)


def floats(text: str) -> tuple[float, ...]:
    return tuple(float(value) for value in text.split())


@pytest.fixture(scope='module')
def robot() -> ET.Element:
    return ET.parse(urdf_path('spine.urdf')).getroot()


def test_shipped_urdf_is_the_generated_one():
    assert urdf_path('spine.urdf').read_text(encoding='utf-8') == build_urdf(PARAMS), (
        'urdf/spine.urdf is stale: python -m spine_sim.urdf --out urdf/spine.urdf'
    )


def test_urdf_tree_links_and_joints(robot):
    assert robot.tag == 'robot'
    links = [link.get('name') for link in robot.iter('link')]
    assert links == ['base_module', 'link_1', 'link_2', 'link_3', 'link_4', 'link_5', 'top_core']
    joints = {joint.get('name'): joint for joint in robot.iter('joint')}
    assert list(joints) == [f'joint_{i}' for i in range(1, 7)]
    assert joints['joint_6'].get('type') == 'fixed'
    assert joints['joint_6'].find('limit') is None
    children = {joint.find('child').get('link') for joint in joints.values()}
    roots = set(links) - children
    assert roots == {'base_module'}  # one tree, grounded base as root
    assert robot.find("link[@name='base_module']/inertial") is None  # KDL: no root inertia
    for index in range(1, 6):
        joint = joints[f'joint_{index}']
        assert joint.get('type') == 'revolute'
        assert floats(joint.find('axis').get('xyz')) == JOINT_AXIS
        limit = joint.find('limit')
        assert float(limit.get('lower')) == -math.radians(4.5)
        assert float(limit.get('upper')) == math.radians(4.5)
        assert float(limit.get('effort')) == 1.5
        assert float(limit.get('velocity')) > 0.99  # the fastest paper reference, rad/s


def test_urdf_masses_inertias_and_origins_equal_the_chain_geometry(robot):
    joints = {joint.get('name'): joint for joint in robot.iter('joint')}
    for body in GEOMETRY.bodies:
        link = robot.find(f"link[@name='{body.name}']")
        inertial = link.find('inertial')
        assert float(inertial.find('mass').get('value')) == body.mass_kg
        assert floats(inertial.find('origin').get('xyz')) == body.com_m
        inertia = inertial.find('inertia')
        assert (
            float(inertia.get('ixx')),
            float(inertia.get('iyy')),
            float(inertia.get('izz')),
        ) == body.inertia_kgm2
        assert all(float(inertia.get(k)) == 0.0 for k in ('ixy', 'ixz', 'iyz'))
        box = link.find('visual/geometry/box')
        assert floats(box.get('size')) == body.visual_size_m
        joint = joints[body.joint_name]
        assert joint.find('parent').get('link') == body.parent
        assert joint.find('child').get('link') == body.name
        assert floats(joint.find('origin').get('xyz')) == body.joint_origin_m
    total = sum(float(m.get('value')) for m in robot.iter('mass'))
    assert total == pytest.approx(5 * PARAMS.module_mass_kg + PARAMS.top_core_mass_kg)


def test_cli_writes_the_same_file(tmp_path, capsys):
    out = tmp_path / 'spine.urdf'
    assert main(['--out', str(out)]) == 0
    assert out.read_text(encoding='utf-8') == build_urdf(PARAMS)
    bad = tmp_path / 'bad.yaml'
    bad.write_text('module_mass_kg: -1\n')
    assert main(['--model', str(bad), '--out', str(out)]) == 1
    assert 'module_mass_kg' in capsys.readouterr().err
