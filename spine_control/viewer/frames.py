"""Link frames of the spine for given joint angles (forward kinematics of the chain model).

Built from :class:`spine_sim.chain_model.ChainGeometry`, the one geometry of the MuJoCo plant
and the URDF: each body's frame sits at its joint, at ``joint_origin_m`` in its parent's
frame, rotated by the joint angle about :data:`spine_sim.chain_model.JOINT_AXIS` (the URDF
convention: origin first, then the joint's motion). Frame names are the URDF link names
(``base_module``, ``link_1`` .. ``link_5``, ``top_core``), so the transforms drive the URDF
in Foxglove's 3-D panel (and are what robot_state_publisher would compute on a full ROS
install). Units: m and rad; rotations as unit quaternions ``(x, y, z, w)``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from spine_sim.chain_model import JOINT_AXIS, ChainGeometry

Vector3 = tuple[float, float, float]
Quaternion = tuple[float, float, float, float]
"""``(x, y, z, w)``, unit length."""

ROOT_FRAME = 'base_module'
"""The grounded bottom module: the root of the URDF tree (joint 1 at its origin)."""

IDENTITY: Quaternion = (0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class FrameTransform:
    """The pose of ``child`` in ``parent``: a point p in child coordinates is
    ``rotate(rotation, p) + translation_m`` in parent coordinates."""

    parent: str
    child: str
    translation_m: Vector3
    rotation: Quaternion


def axis_angle_quaternion(axis: Vector3, angle_rad: float) -> Quaternion:
    """Unit quaternion of a rotation by ``angle_rad`` about the unit vector ``axis``."""
    half = 0.5 * angle_rad
    s = math.sin(half)
    return (axis[0] * s, axis[1] * s, axis[2] * s, math.cos(half))


def quaternion_multiply(a: Quaternion, b: Quaternion) -> Quaternion:
    """Hamilton product ``a ⊗ b`` (rotation ``b`` first, then ``a``)."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
        aw * bw - ax * bx - ay * by - az * bz,
    )


def rotate(q: Quaternion, v: Vector3) -> Vector3:
    """``v`` rotated by the unit quaternion ``q``."""
    x, y, z, w = q
    # v' = v + 2w (u × v) + 2 u × (u × v), u = (x, y, z)
    cx, cy, cz = y * v[2] - z * v[1], z * v[0] - x * v[2], x * v[1] - y * v[0]
    dx, dy, dz = y * cz - z * cy, z * cx - x * cz, x * cy - y * cx
    return (v[0] + 2.0 * (w * cx + dx), v[1] + 2.0 * (w * cy + dy), v[2] + 2.0 * (w * cz + dz))


class LinkFrames:
    """Forward kinematics of a :class:`ChainGeometry`.

    Args:
        geometry: the chain (with or without the top core).
    """

    def __init__(self, geometry: ChainGeometry) -> None:
        self.geometry = geometry
        self.joint_names = geometry.actuated_joint_names
        self.frames: tuple[str, ...] = tuple(body.name for body in geometry.bodies)
        """Child frame of each transform, in :meth:`transforms` order (root excluded)."""

    def transforms(self, angles_rad: Sequence[float]) -> list[FrameTransform]:
        """One transform per body, parent → child, bottom to top, for joint angles
        ``angles_rad`` (joint_1..joint_5, rad).

        Raises:
            ValueError: not one finite angle per actuated joint.
        """
        if len(angles_rad) != len(self.joint_names):
            raise ValueError(f'angles: expected {len(self.joint_names)} values, '
                             f'got {len(angles_rad)}')
        out = []
        index = 0
        for body in self.geometry.bodies:
            rotation = IDENTITY
            if body.joint_type == 'revolute':
                angle = float(angles_rad[index])
                index += 1
                if not math.isfinite(angle):
                    raise ValueError(f'angles[{index - 1}]: not a finite number ({angle})')
                rotation = axis_angle_quaternion(JOINT_AXIS, angle)
            out.append(FrameTransform(body.parent, body.name, body.joint_origin_m, rotation))
        return out


def pose_in(transforms: Sequence[FrameTransform], frame: str,
            root: str = ROOT_FRAME) -> tuple[Vector3, Quaternion]:
    """The pose (position m, orientation) of ``frame`` in ``root``, composed along the parent
    chain of ``transforms`` (any order).

    Raises:
        KeyError: ``frame`` is not connected to ``root`` by ``transforms``.
    """
    by_child = {transform.child: transform for transform in transforms}
    position: Vector3 = (0.0, 0.0, 0.0)
    orientation: Quaternion = IDENTITY
    current = frame
    while current != root:
        if current not in by_child:
            raise KeyError(f'frame {current!r} has no transform towards {root!r}')
        step = by_child[current]
        # pose_in_parent = step ∘ pose_in_step.child
        moved = rotate(step.rotation, position)
        position = (moved[0] + step.translation_m[0], moved[1] + step.translation_m[1],
                    moved[2] + step.translation_m[2])
        orientation = quaternion_multiply(step.rotation, orientation)
        current = step.parent
    return position, orientation
