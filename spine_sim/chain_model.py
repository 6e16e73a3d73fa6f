"""Geometry of the spine chain and its MuJoCo MJCF model.

:class:`ChainGeometry` is the single description of the multibody (bodies, joints,
inertias, visuals) computed from :class:`~spine_control.core.params.SpineParams`; the MJCF
builder here and any URDF builder read only it, so the two cannot drift apart.

Frames: the chain stands in the world x-z plane, z up, gravity along −z. Joint 1 is at the
world origin on top of the grounded bottom module. Every hinge axis is ``-y`` so that, seen
from the front (x right, z up, viewer on the −y side), a positive angle is counter-clockwise
as in the paper's Fig. 3: a positive θ tilts the spine towards −x, which is the paper plane's
−x as used by :class:`spine_control.core.dynamics.ExactModel` (paper y = world z).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal
from xml.sax.saxutils import quoteattr

from spine_control.core.params import N_JOINTS, SpineParams

JOINT_AXIS = (0.0, -1.0, 0.0)
"""Hinge axis of every joint in its parent frame (unit vector)."""

MODULE_WIDTH_X_M = 0.07
"""Module extent across the bending plane, m (paper Sec. IV: 0.07 × 0.03 × 0.262 m³)."""

MODULE_DEPTH_Y_M = 0.03
"""Module extent along the joint axes, m."""

DEFAULT_TIMESTEP_S = 5e-4
"""Default MuJoCo integration step, s: two steps per 1 kHz control cycle."""

JOINT_VELOCITY_LIMIT_RAD_S = 2.0
"""Joint speed limit written to the URDF, rad/s. Not enforced anywhere; informative. About
twice the fastest reference the paper considers (4.5 deg at 2 Hz peaks at 0.99 rad/s)."""

HARD_STOP_SOLIMP = (0.9999, 0.9999, 0.001)
"""MuJoCo ``solimplimit`` of the hard stops: a constant impedance of 0.9999 (MuJoCo's maximum),
i.e. a rigid constraint: an active stop row gets 99.99 % of the acceleration it asks for."""

HARD_STOP_SOLREF_STIFFNESS_STEPS = 1.0
"""Hard-stop ``solreflimit`` in direct form ``(−k/h², 0)`` with this ``k``: stiffness
``1/h²``, no damping, so an active row with violation ``r`` demands a separating acceleration
of ``−r/h²``, i.e. it removes the violation in one semi-implicit step. With the per-step
margins of :class:`spine_sim.plant.SpinePlant` this lands a joint on its stop at the end of
the step in which it arrives and holds it there (measured: ≤ 0.012 deg beyond ±range for
impacts up to 31 rad/s; the previous critically damped ``solref = (2h, 1)`` let a joint
travel about one step beyond, 0.5-1.3 deg at the 30-45 rad/s the light upper joints reach
when the spine slams its stops). Without those margins (another user of this MJCF) a
penetrating joint is returned to the surface in one step."""

Vector3 = tuple[float, float, float]


@dataclass(frozen=True)
class BodyGeometry:
    """One rigid body of the chain and the joint that connects it to its parent.

    Attributes:
        name: body (URDF link) name.
        parent: parent body name; the base is ``'base_module'``, grounded.
        joint_name: name of the joint to the parent.
        joint_type: ``'revolute'`` (about :data:`JOINT_AXIS`) or ``'fixed'``.
        joint_origin_m: joint position in the parent body's frame, m. A body's frame sits
            at its joint, with z along the link in the straight pose.
        com_m: centre of mass in the body frame, m.
        mass_kg: mass.
        inertia_kgm2: principal inertias ``(ixx, iyy, izz)`` about the COM, kg·m². Only
            ``iyy`` (about the hinge axes) affects planar motion; ``ixx = izz = iyy`` keeps
            the tensor physical.
        visual_size_m: full box extents ``(x, y, z)`` for display, m.
        visual_center_m: box centre in the body frame, m.
    """

    name: str
    parent: str
    joint_name: str
    joint_type: Literal['revolute', 'fixed']
    joint_origin_m: Vector3
    com_m: Vector3
    mass_kg: float
    inertia_kgm2: Vector3
    visual_size_m: Vector3
    visual_center_m: Vector3


@dataclass(frozen=True)
class ChainGeometry:
    """Bodies of the spine from the grounded base up, plus per-joint passive properties.

    Attributes:
        base_size_m: full box extents of the grounded bottom module, m; its top face is at
            joint 1 (the world origin).
        bodies: ``link_1`` .. ``link_5`` (revolute ``joint_1`` .. ``joint_5``) and, when
            the top core is included, ``top_core`` on the fixed ``joint_6``.
        joint_range_rad: half-range of joints 1..5, rad.
        spring_rates_nm_per_rad: torsion spring rate of joints 1..5 (Table I), N·m/rad.
        damping_nms_per_rad: viscous pin damping of joints 1..5, N·m·s/rad.
        joint_effort_limit_nm: actuator torque limit of joints 1..5 (URDF ``effort``), N·m.
        joint_velocity_limit_rad_s: URDF ``velocity`` limit of joints 1..5, rad/s
            (:data:`JOINT_VELOCITY_LIMIT_RAD_S`).
    """

    base_size_m: Vector3
    bodies: tuple[BodyGeometry, ...]
    joint_range_rad: float
    spring_rates_nm_per_rad: tuple[float, ...]
    damping_nms_per_rad: float
    joint_effort_limit_nm: float = 1.5
    joint_velocity_limit_rad_s: float = JOINT_VELOCITY_LIMIT_RAD_S

    @property
    def actuated_joint_names(self) -> tuple[str, ...]:
        """Names of the revolute joints, bottom to top."""
        return tuple(b.joint_name for b in self.bodies if b.joint_type == 'revolute')

    @classmethod
    def from_params(cls, params: SpineParams, *, include_top_core: bool = True) -> ChainGeometry:
        """Compute the chain geometry from the machine parameters (SI units)."""
        length = params.link_length_m
        module_size = (MODULE_WIDTH_X_M, MODULE_DEPTH_Y_M, length)
        inertia = params.link_inertia_kgm2
        bodies = []
        for index in range(N_JOINTS):
            bodies.append(
                BodyGeometry(
                    name=f'link_{index + 1}',
                    parent='base_module' if index == 0 else f'link_{index}',
                    joint_name=f'joint_{index + 1}',
                    joint_type='revolute',
                    joint_origin_m=(0.0, 0.0, 0.0 if index == 0 else length),
                    com_m=(0.0, 0.0, params.com_distance_m),
                    mass_kg=params.module_mass_kg,
                    inertia_kgm2=(inertia, inertia, inertia),
                    visual_size_m=module_size,
                    visual_center_m=(0.0, 0.0, 0.5 * length),
                )
            )
        if include_top_core:
            core_inertia = params.top_core_inertia_kgm2
            core_height = 2.0 * params.top_core_com_distance_m
            bodies.append(
                BodyGeometry(
                    name='top_core',
                    parent=f'link_{N_JOINTS}',
                    joint_name='joint_6',
                    joint_type='fixed',
                    joint_origin_m=(0.0, 0.0, length),
                    com_m=(0.0, 0.0, params.top_core_com_distance_m),
                    mass_kg=params.top_core_mass_kg,
                    inertia_kgm2=(core_inertia, core_inertia, core_inertia),
                    visual_size_m=(MODULE_WIDTH_X_M, MODULE_DEPTH_Y_M, max(core_height, 1e-3)),
                    visual_center_m=(0.0, 0.0, 0.5 * max(core_height, 1e-3)),
                )
            )
        return cls(
            base_size_m=module_size,
            bodies=tuple(bodies),
            joint_range_rad=params.joint_range_rad,
            spring_rates_nm_per_rad=tuple(float(k) for k in params.spring_rates_nm_per_rad),
            damping_nms_per_rad=params.pin_damping_nms_per_rad,
            joint_effort_limit_nm=params.torque_limit_nm,
        )


def _vec(values: tuple[float, ...]) -> str:
    return ' '.join(repr(float(v)) for v in values)


def build_mjcf(
    params: SpineParams,
    *,
    include_top_core: bool = True,
    springs: bool = False,
    damping: bool = False,
    joint_limits: bool = False,
    timestep: float = DEFAULT_TIMESTEP_S,
) -> str:
    """MuJoCo MJCF XML of the spine chain.

    Args:
        params: machine parameters.
        include_top_core: add the top I-core welded to link 5 (joint 6 held at 0, so the
            MJCF has no ``joint_6``: a MuJoCo body without a joint is rigidly attached).
        springs: give joints 1..5 their Table I torsion stiffness (N·m/rad), spring
            reference 0 (straight).
        damping: give joints 1..5 the pin damping ``pin_damping_nms_per_rad``.
        joint_limits: limit joints 1..5 to ±``joint_range_deg`` (hard stops: rigid limit
            rows, :data:`HARD_STOP_SOLIMP` and :data:`HARD_STOP_SOLREF_STIFFNESS_STEPS`; the
            plant drives their margins step by step).
        timestep: integration step, s.

    Returns:
        The XML text; load with ``mujoco.MjModel.from_xml_string``. Joints are named
        ``joint_1`` .. ``joint_5`` and ``qpos`` follows that order. Every body has an
        explicit ``inertial`` element, so geoms (visual only, no contacts) carry no mass.
        Integrator ``implicitfast`` (joint damping implicit: stable for any pin damping);
        collision detection is disabled (the geoms are visual only).
    """
    if not (math.isfinite(timestep) and timestep > 0.0):
        raise ValueError(f'timestep: must be a positive number of seconds, got {timestep!r}')
    limit_solref = (-HARD_STOP_SOLREF_STIFFNESS_STEPS / timestep**2, 0.0)
    geometry = ChainGeometry.from_params(params, include_top_core=include_top_core)
    lines = [
        '<mujoco model="spine">',
        '  <compiler angle="radian" autolimits="true" inertiafromgeom="false"/>',
        f'  <option timestep="{timestep!r}" gravity="0 0 {-params.gravity_mps2!r}"'
        ' integrator="implicitfast">',
        '    <flag contact="disable"/>',
        '  </option>',
        '  <default>',
        '    <geom type="box" contype="0" conaffinity="0" rgba="0.6 0.6 0.65 1"/>',
        '  </default>',
        '  <worldbody>',
        f'    <geom name="base_module" size="{_vec(tuple(0.5 * s for s in geometry.base_size_m))}"'
        f' pos="0 0 {-0.5 * geometry.base_size_m[2]!r}" rgba="0.3 0.3 0.35 1"/>',
    ]
    depth = 2
    for index, body in enumerate(geometry.bodies):
        indent = '  ' * depth
        lines.append(
            f'{indent}<body name={quoteattr(body.name)} pos="{_vec(body.joint_origin_m)}">'
        )
        if body.joint_type == 'revolute':
            attributes = [
                f'name={quoteattr(body.joint_name)}',
                'type="hinge"',
                f'axis="{_vec(JOINT_AXIS)}"',
                'pos="0 0 0"',
            ]
            if springs:
                stiffness = geometry.spring_rates_nm_per_rad[index]
                attributes += [f'stiffness="{stiffness!r}"', 'springref="0"']
            if damping:
                attributes.append(f'damping="{geometry.damping_nms_per_rad!r}"')
            if joint_limits:
                limit = geometry.joint_range_rad
                attributes += [
                    'limited="true"',
                    f'range="{-limit!r} {limit!r}"',
                    f'solreflimit="{_vec(limit_solref)}"',
                    f'solimplimit="{_vec(HARD_STOP_SOLIMP)}"',
                ]
            lines.append(f'{indent}  <joint {" ".join(attributes)}/>')
        lines.append(
            f'{indent}  <inertial pos="{_vec(body.com_m)}" mass="{body.mass_kg!r}"'
            f' diaginertia="{_vec(body.inertia_kgm2)}"/>'
        )
        half = tuple(0.5 * s for s in body.visual_size_m)
        lines.append(
            f'{indent}  <geom name={quoteattr(body.name + "_visual")} size="{_vec(half)}"'
            f' pos="{_vec(body.visual_center_m)}"/>'
        )
        depth += 1
    for level in range(depth - 1, 1, -1):
        lines.append('  ' * level + '</body>')
    lines += ['  </worldbody>', '</mujoco>', '']
    return '\n'.join(lines)
