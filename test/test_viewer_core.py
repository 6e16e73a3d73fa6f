"""The viewer's ROS-free core: link frames from the chain model (against MuJoCo's forward
kinematics of the MJCF built from the same geometry), the downsampler, the payloads."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from spine_control.core.params import load_spine_params
from spine_control.viewer.frames import ROOT_FRAME, LinkFrames, pose_in, rotate
from spine_control.viewer.payloads import (
    DiagnosticsLog,
    LatestSamples,
    WaitingNotice,
    period_s,
    tracking_payload,
    vector_payload,
)
from spine_sim.chain_model import ChainGeometry, build_mjcf

PARAMS = load_spine_params()
FRAMES = LinkFrames(ChainGeometry.from_params(PARAMS))


def mujoco_pose(angles: list[float], body: str) -> tuple[np.ndarray, np.ndarray]:
    """Position and rotation matrix of ``body`` in the world by MuJoCo (joint 1 at the
    origin, the world = the URDF's base_module frame)."""
    model = mujoco.MjModel.from_xml_string(build_mjcf(PARAMS))
    data = mujoco.MjData(model)
    data.qpos[:] = angles
    mujoco.mj_kinematics(model, data)
    index = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, body)
    return data.xpos[index].copy(), data.xmat[index].reshape(3, 3).copy()


def quaternion_matrix(q: tuple[float, float, float, float]) -> np.ndarray:
    return np.column_stack([rotate(q, axis) for axis in ((1, 0, 0), (0, 1, 0), (0, 0, 1))])


def test_frames_are_the_urdf_tree() -> None:
    transforms = FRAMES.transforms([0.0] * 5)
    assert [(t.parent, t.child) for t in transforms] == [
        ('base_module', 'link_1'), ('link_1', 'link_2'), ('link_2', 'link_3'),
        ('link_3', 'link_4'), ('link_4', 'link_5'), ('link_5', 'top_core')]
    top, orientation = pose_in(transforms, 'top_core')
    assert top == pytest.approx((0.0, 0.0, 5 * PARAMS.link_length_m), abs=1e-15)
    assert orientation == pytest.approx((0.0, 0.0, 0.0, 1.0))


@pytest.mark.parametrize('angles_deg', [
    [3.0, 3.0, 3.0, 3.0, 3.0],
    [-4.5, 2.0, 4.5, -1.0, 0.5],
    [1.0, -3.0, 0.0, 4.0, -4.5],
])
def test_every_frame_is_where_mujoco_puts_that_body(angles_deg: list[float]) -> None:
    angles = [math.radians(value) for value in angles_deg]
    transforms = FRAMES.transforms(angles)
    for frame in FRAMES.frames:
        position, orientation = pose_in(transforms, frame, ROOT_FRAME)
        want_position, want_rotation = mujoco_pose(angles, frame)
        np.testing.assert_allclose(position, want_position, atol=1e-12)
        np.testing.assert_allclose(quaternion_matrix(orientation), want_rotation, atol=1e-12)


def test_a_positive_angle_tilts_the_spine_towards_minus_x_in_closed_form() -> None:
    angle = math.radians(3.0)
    top, _ = pose_in(FRAMES.transforms([angle] * 5), 'top_core')
    length = PARAMS.link_length_m
    want_x = -length * sum(math.sin(k * angle) for k in range(1, 6))
    want_z = length * sum(math.cos(k * angle) for k in range(1, 6))
    assert top == pytest.approx((want_x, 0.0, want_z), abs=1e-14)


def test_bad_angles_are_refused_naming_the_element() -> None:
    with pytest.raises(ValueError, match='expected 5 values, got 4'):
        FRAMES.transforms([0.0] * 4)
    with pytest.raises(ValueError, match=r'angles\[2\]: not a finite'):
        FRAMES.transforms([0.0, 0.0, math.nan, 0.0, 0.0])
    with pytest.raises(KeyError, match='nowhere'):
        pose_in(FRAMES.transforms([0.0] * 5), 'nowhere')


def test_the_downsampler_keeps_only_the_newest_per_key() -> None:
    latest = LatestSamples()
    for index in range(20):
        latest.put('joint_states', index)
    latest.put('coil_currents', 'a')
    assert latest.take() == {'joint_states': 19, 'coil_currents': 'a'}
    assert latest.take() == {}
    assert latest.received == {'joint_states': 20, 'coil_currents': 1}


def test_the_rate_is_checked() -> None:
    assert period_s(50.0) == pytest.approx(0.02)
    for bad in (0.0, 0.5, 501.0, math.nan, math.inf):
        with pytest.raises(ValueError, match='rate_hz'):
            period_s(bad)


def test_tracking_payload_is_reference_minus_measured_in_rad_and_deg() -> None:
    payload = tracking_payload(1.5, [0.1, 0.0, 0, 0, 0], [0.05, 0.01, 0, 0, 0])
    assert payload['stamp_s'] == 1.5
    assert payload['error_rad'] == pytest.approx([0.05, -0.01, 0, 0, 0])
    assert payload['measured_deg'][0] == pytest.approx(math.degrees(0.05))
    assert payload['error_deg'][1] == pytest.approx(math.degrees(-0.01))
    with pytest.raises(ValueError, match='reference has 5 joints, measured 4'):
        tracking_payload(0.0, [0.0] * 5, [0.0] * 4)


def test_vector_payload_names_its_elements() -> None:
    payload = vector_payload(2.0, 'current_a', [1, 0.5], ['j1c1', 'j1c2'])
    assert payload == {'stamp_s': 2.0, 'current_a': [1.0, 0.5], 'names': ['j1c1', 'j1c2']}
    with pytest.raises(ValueError, match='current_a: 1 values for 2 names'):
        vector_payload(0.0, 'current_a', [1.0], ['j1c1', 'j1c2'])


def test_diagnostics_become_one_log_entry_per_change() -> None:
    log = DiagnosticsLog()
    first = log.update('/spine/joint_controller', 0, 'running')
    assert first is not None and first.level == 'info'
    assert log.update('/spine/joint_controller', 0, 'running') is None
    error = log.update('/spine/joint_controller', 2, 'joint_states stale')
    assert error is not None and error.level == 'error'
    assert error.status_id == 'diagnostics:/spine/joint_controller'
    assert log.update('/spine/sim_plant', 0, 'running') is not None  # another node
    assert log.update('/spine/joint_controller', 3, 'stale').level == 'warning'
    assert [(e.name, e.message) for e in log.current()] == [
        ('/spine/joint_controller', 'stale'), ('/spine/sim_plant', 'running')]


def test_the_waiting_notice_repeats_until_the_graph_arrives() -> None:
    notice = WaitingNotice(every_s=5.0)
    assert notice.due(100.0)
    assert not notice.due(104.9)
    assert notice.due(105.0)
    notice.arrived()
    assert not notice.due(1000.0)
