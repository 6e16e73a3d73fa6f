"""Physical parameters of the spine, loaded from YAML and validated.

The model file (``config/spine_model.yaml``) is plain YAML read without ROS. Every
value is checked on load; a bad file raises :class:`ConfigError` naming the field.
Lengths are in metres, masses in kilograms, inertias in kg·m², angles in the unit
their key names.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from spine_control.core.resources import config_path

N_JOINTS = 5
"""Actuated joints 1..5 (bottom to top). Joint 6 carries the I-core and is held at 0."""

N_COILS = 2 * N_JOINTS
"""Coils of the actuated joints, two per joint (wire layout ``[j1c1, j1c2, …, j5c2]``)."""

LBS_PER_IN_TO_N_PER_M = 4.4482216152605 / 0.0254
"""One pound-force per inch in newtons per metre."""

TABLE_I_NM_PER_DEG = (0.1538, 0.1232, 0.0927, 0.0612, 0.0306)
"""Equivalent torsion spring rates printed in the paper's Table I, joints 1..5."""


class ConfigError(ValueError):
    """A configuration file or value is malformed. The message names the field."""


@dataclass(frozen=True)
class SpringSpec:
    """Table I: extension springs acting as a torsion spring at each joint.

    ``k_t = (n1·k1 + n2·k2) · r²`` with linear rates ``k1``, ``k2`` in N/m and lever arm
    ``r`` in metres.
    """

    spring_1_rate_lbs_per_in: float = 14.2
    spring_2_rate_lbs_per_in: float = 4.69
    spring_1_count: tuple[int, ...] = (1, 1, 0, 0, 0)
    spring_2_count: tuple[int, ...] = (2, 1, 3, 2, 1)
    lever_arm_m: float | None = None

    def implied_lever_arm_m(self) -> float:
        """Lever arm (m) that makes one spring-2 unit give Table I's joint-5 rate."""
        k2 = self.spring_2_rate_lbs_per_in * LBS_PER_IN_TO_N_PER_M
        rate_per_rad = TABLE_I_NM_PER_DEG[-1] * 180.0 / math.pi
        return math.sqrt(rate_per_rad / k2)

    @property
    def effective_lever_arm_m(self) -> float:
        """The configured lever arm, or the one Table I implies when unset."""
        return self.lever_arm_m if self.lever_arm_m is not None else self.implied_lever_arm_m()

    def linear_rates_n_per_m(self) -> np.ndarray:
        """Summed linear spring rate at each joint, N/m, shape (5,)."""
        k1 = self.spring_1_rate_lbs_per_in * LBS_PER_IN_TO_N_PER_M
        k2 = self.spring_2_rate_lbs_per_in * LBS_PER_IN_TO_N_PER_M
        return k1 * np.asarray(self.spring_1_count, float) + k2 * np.asarray(
            self.spring_2_count, float
        )

    def rates_nm_per_rad(self) -> np.ndarray:
        """Equivalent torsion spring rate at each joint, N·m/rad, shape (5,)."""
        return self.linear_rates_n_per_m() * self.effective_lever_arm_m**2

    def rates_nm_per_deg(self) -> np.ndarray:
        """Equivalent torsion spring rate at each joint, N·m/deg, shape (5,)."""
        return self.rates_nm_per_rad() * math.pi / 180.0


@dataclass(frozen=True)
class SpineParams:
    """Everything the models need to know about the machine. SI units."""

    link_length_m: float = 0.042
    com_distance_m: float = 0.02208
    module_mass_kg: float = 0.31
    link_inertia_kgm2: float = 1.52e-4
    gravity_mps2: float = 9.81
    top_core_mass_kg: float = 0.04
    top_core_com_distance_m: float = 0.01
    top_core_inertia_kgm2: float = 1.0e-5
    joint_range_deg: float = 4.5
    current_limit_a: float = 3.0
    torque_limit_nm: float = 1.5
    springs: SpringSpec = field(default_factory=SpringSpec)
    pin_damping_nms_per_rad: float = 0.002

    n_joints = N_JOINTS

    @property
    def joint_range_rad(self) -> float:
        """Half-range of each joint, rad (the joint moves in ±joint_range_rad)."""
        return math.radians(self.joint_range_deg)

    @property
    def spring_rates_nm_per_rad(self) -> np.ndarray:
        """Torsion spring rate of joints 1..5, N·m/rad."""
        return self.springs.rates_nm_per_rad()

    @property
    def spring_rates_nm_per_deg(self) -> np.ndarray:
        """Torsion spring rate of joints 1..5, N·m/deg."""
        return self.springs.rates_nm_per_deg()


_POSITIVE = {
    'link_length_m',
    'com_distance_m',
    'module_mass_kg',
    'link_inertia_kgm2',
    'gravity_mps2',
    'top_core_mass_kg',
    'joint_range_deg',
    'current_limit_a',
    'torque_limit_nm',
}
_NON_NEGATIVE = {'top_core_com_distance_m', 'top_core_inertia_kgm2', 'pin_damping_nms_per_rad'}
PHYSICAL_LIMITS = {
    'current_limit_a': 3.0,
    'torque_limit_nm': 1.5,
    'joint_range_deg': 4.5,
}
"""Upper bounds of the actuator's ratings and the pins' travel (paper Sec. II-A, II-D): a model
file may lower them (a gentler test), never raise them, since the safety limits every node
enforces are these."""

_SPRING_KEYS = {
    'spring_1_rate_lbs_per_in',
    'spring_2_rate_lbs_per_in',
    'spring_1_count',
    'spring_2_count',
    'lever_arm_m',
}


def _number(name: str, value: Any, *, positive: bool) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f'{name}: expected a number, got {value!r}')
    value = float(value)
    if not math.isfinite(value):
        raise ConfigError(f'{name}: must be finite, got {value!r}')
    if positive and value <= 0.0:
        raise ConfigError(f'{name}: must be > 0, got {value!r}')
    if not positive and value < 0.0:
        raise ConfigError(f'{name}: must be >= 0, got {value!r}')
    return value


def _counts(name: str, value: Any) -> tuple[int, ...]:
    if not isinstance(value, list | tuple) or len(value) != N_JOINTS:
        raise ConfigError(f'{name}: expected a list of {N_JOINTS} spring counts, got {value!r}')
    out = []
    for index, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, int) or item < 0:
            raise ConfigError(f'{name}[{index}]: expected a non-negative integer, got {item!r}')
        out.append(item)
    return tuple(out)


def _springs_from_mapping(data: Any) -> SpringSpec:
    if not isinstance(data, Mapping):
        raise ConfigError(f'springs: expected a mapping, got {data!r}')
    unknown = set(data) - _SPRING_KEYS
    if unknown:
        first = sorted(unknown)[0]
        raise ConfigError(f'springs.{first}: unknown key (known: {sorted(_SPRING_KEYS)})')
    missing = sorted(_SPRING_KEYS - set(data))
    if missing:
        raise ConfigError(f'springs.{missing[0]}: missing (every key of the model file is '
                          'required; lever_arm_m may be null)')
    kwargs: dict[str, Any] = {}
    for key in ('spring_1_rate_lbs_per_in', 'spring_2_rate_lbs_per_in'):
        if key in data:
            kwargs[key] = _number(f'springs.{key}', data[key], positive=True)
    for key in ('spring_1_count', 'spring_2_count'):
        if key in data:
            kwargs[key] = _counts(f'springs.{key}', data[key])
    if data.get('lever_arm_m') is not None:
        kwargs['lever_arm_m'] = _number('springs.lever_arm_m', data['lever_arm_m'], positive=True)
    return SpringSpec(**kwargs)


def params_from_mapping(data: Any, source: str = '<mapping>') -> SpineParams:
    """Build :class:`SpineParams` from a parsed YAML mapping, validating every field.

    Raises:
        ConfigError: on a missing or unknown key, a non-number, NaN/inf, a non-positive mass
            or length, a current limit, torque limit or joint range above the spine's
            (:data:`PHYSICAL_LIMITS`), or a spring count list of the wrong length. The
            message starts with the source and the field name.
    """
    if not isinstance(data, Mapping):
        kind = type(data).__name__
        raise ConfigError(f'{source}: expected a YAML mapping at top level, got {kind}')
    known = _POSITIVE | _NON_NEGATIVE | {'springs'}
    kwargs: dict[str, Any] = {}
    try:
        for key, value in data.items():
            if key not in known:
                raise ConfigError(f'{key}: unknown key (known: {sorted(known)})')
            if key == 'springs':
                kwargs[key] = _springs_from_mapping(value)
            else:
                kwargs[key] = _number(key, value, positive=key in _POSITIVE)
                if key in PHYSICAL_LIMITS and kwargs[key] > PHYSICAL_LIMITS[key]:
                    raise ConfigError(
                        f'{key}: {kwargs[key]:g} is above the spine\'s {PHYSICAL_LIMITS[key]:g} '
                        f'(range (0, {PHYSICAL_LIMITS[key]:g}]; a model file may lower a '
                        'rating or the travel, not raise it)')
        missing = sorted(known - set(data))
        if missing:
            raise ConfigError(f'{missing[0]}: missing (every key of the model file is required; '
                              'the shipped config/spine_model.yaml lists them all)')
        params = SpineParams(**kwargs)
        if params.com_distance_m > params.link_length_m:
            raise ConfigError(
                f'com_distance_m: {params.com_distance_m} is beyond link_length_m '
                f'{params.link_length_m}'
            )
        if params.joint_range_deg >= 90.0:
            raise ConfigError(f'joint_range_deg: must be < 90, got {params.joint_range_deg}')
    except ConfigError as error:
        raise ConfigError(f'{source}: {error}') from None
    return params


def load_spine_params(path: str | Path | None = None) -> SpineParams:
    """Load and validate the spine model file; ``None`` loads the shipped default."""
    path = Path(path) if path is not None else config_path('spine_model.yaml')
    try:
        text = path.read_text()
    except OSError as error:
        raise ConfigError(f'{path}: cannot read model file: {error.strerror}') from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        raise ConfigError(f'{path}: malformed YAML: {error}') from None
    return params_from_mapping(data, source=str(path))
