"""Options of the simulated plant (:class:`~spine_sim.plant.SpinePlant`): the coil current
loops, the encoder model and the numerical options, validated, with the table of scalar
options (:data:`PLANT_CONFIG_FIELDS`) the ``sim_plant`` node declares as parameters."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

from spine_control.core.params import N_JOINTS, ConfigError

ADC_BITS = 12
"""Resolution of the F28379D ADC in its 12-bit mode (the default encoder model)."""

ENCODER_SPAN_RAD = 2.0 * math.radians(5.0)
"""Angle span mapped onto the full ADC input range by the encoder amplifier, rad. ESTIMATE:
the ±4.5 deg joint range plus 0.5 deg margin each side, within the sensor's linear region."""


def _number(name: str, value: Any, low: float, high: float) -> float:
    """``value`` as a float in ``[low, high]``, else :class:`ConfigError` naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f'{name}: expected a number, got {value!r}')
    value = float(value)
    if not (math.isfinite(value) and low <= value <= high):
        raise ConfigError(f'{name}: must be a finite number in [{low:g}, {high:g}], got {value!r}')
    return value


# --- configuration ----------------------------------------------------------------------------


@dataclass(frozen=True)
class CurrentLoopConfig:
    """PI current loop of one coil, as the MCU runs it (all coils share the gains).

    Model (per coil, coil 1 as written; coil 2 is its mirror with ``θ → −θ``)::

        L(θ)·di/dt = v − (R + θ̇·dL/dθ)·i          flux linkage λ = L(θ)·i, so
                                                    v = R·i + dλ/dt; the θ̇·dL/dθ·i term is
                                                    the motional back-EMF
        e_k = i*_k − i_k,  u_k = kp·e_k + z_k,      sampled PI at rate_hz, no computation
        v_k = clamp(u_k, 0, bus_voltage_v)          delay; a buck converter cannot reverse
        z_{k+1} = clamp(z_k + ki·Δt·e_k, 0, V_bus)  ... except while the output is saturated
                                                    in the direction e_k pushes (conditional
                                                    integration = anti-windup)
        i_{k+1} <= current_limit_a                  over-current trip: within the sub-step
                                                    the PWM is cut when the current reaches
                                                    the 3 A limit (cycle-by-cycle limit, ideal
                                                    comparator); counts as saturated

    The current therefore never exceeds ``params.current_limit_a`` through the converter
    (only motional back-EMF with the PWM already off could push it beyond — a buck cannot
    oppose that).

    ``v`` is held over the sub-step (PWM average) and the coil ODE is integrated exactly
    (``L``, ``dL/dθ``, ``θ̇`` frozen over the physics step). Since ``v ≥ 0`` the current is
    never negative, and with ``v = 0`` (the free-wheeling buck) it can only decay with the
    coil's ``L/R`` time constant (8 ms at straight to 19 ms at the closed airgap with the
    default coil model): switching a coil off is much slower than switching it on. ``L(θ)``,
    ``dL/dθ`` and ``R`` come from the plant's :class:`ReluctanceModel`, evaluated at the
    angle clamped to the model's ±range (a hard-stop impact can overshoot it briefly).

    Defaults (ESTIMATES, the paper gives no gains): pole-zero cancellation at straight pose,
    ``kp = L(0)·ω_c`` = 14.8 mH · 2π·500 Hz ≈ 45 V/A and ``ki = R·ω_c`` ≈ 6000 V/(A·s), so
    the small-signal loop is first order with a 500 Hz bandwidth at straight (200 Hz at the
    closed airgap, 720 Hz at the open one); ``kp·Δt/L ≤ 0.23`` keeps the sampled loop well
    damped. A large step is voltage-limited: 0 → 3 A takes 0.9 ms at straight and 2.2 ms at
    the closed airgap on 48 V.

    Attributes:
        kp_v_per_a: proportional gain, V/A, > 0.
        ki_v_per_a_s: integral gain, V/(A·s), ≥ 0.
        bus_voltage_v: converter input (paper: 48 V supply), V.
        rate_hz: PI sample rate, Hz; ``physics_timestep_s · rate_hz`` must be an integer.
    """

    kp_v_per_a: float = 45.0
    ki_v_per_a_s: float = 6000.0
    bus_voltage_v: float = 48.0
    rate_hz: float = 20000.0

    def __post_init__(self) -> None:
        _check_fields(self)


@dataclass(frozen=True)
class EncoderConfig:
    """Joint encoder model (magnetic sensor in its linear region, amplifier, MCU ADC).

    ``θ_meas = q·round((θ + n)/q)`` with ``n ~ N(0, noise_std_rad²)`` independent per joint
    and sample (seeded), ``q = resolution_rad`` (0 = no quantisation). Velocity: the finite
    difference of consecutive quantised samples, through a first-order low-pass
    ``ω̂_k = ω̂_{k−1} + α·((θ_k − θ_{k−1})/h − ω̂_{k−1})``, ``α = 1 − exp(−2π·f_c·h)``. The
    encoder is sampled once per physics step ``h`` (2 kHz by default); after a reset
    ``ω̂ = 0``.

    Defaults (ESTIMATES):

    * ``resolution_rad`` = 10 deg / 2¹² = 4.26e-5 rad (0.0024 deg): the F28379D 12-bit ADC
      over ±5 deg of sensor output (:data:`ENCODER_SPAN_RAD`).
    * ``noise_std_rad`` = 1e-4 rad (0.0057 deg, ≈ 2.3 LSB rms): ADC transition noise plus
      amplifier noise next to 20 kHz PWM converters.
    * ``velocity_cutoff_hz`` = 100 Hz: ≈ 7× the ≈ 15 Hz crossover of the default joint gains,
      so the filter adds only ≈ 9 deg of lag there; the resulting velocity noise is
      ``σ/h·α·sqrt(2/(2−α))`` ≈ 0.06 rad/s rms, ≈ 2e-3 N·m through the default joint-1 Kd.

    Attributes:
        noise_std_rad: Gaussian noise std of each position sample, rad, ≥ 0.
        resolution_rad: quantisation step, rad, ≥ 0.
        velocity_cutoff_hz: cutoff of the velocity low-pass, Hz, > 0.
        seed: seed of the noise generator (a reset restarts the sequence).
    """

    noise_std_rad: float = 1.0e-4
    resolution_rad: float = ENCODER_SPAN_RAD / 2**ADC_BITS
    velocity_cutoff_hz: float = 100.0
    seed: int = 0

    def __post_init__(self) -> None:
        _check_fields(self)


@dataclass(frozen=True)
class PlantConfig:
    """Numerical and sensor options of :class:`~spine_sim.plant.SpinePlant`.

    Attributes:
        physics_timestep_s: MuJoCo integration step, s (0.5 ms: two steps per 1 kHz cycle).
        current_loop: coil current loop model.
        encoder: encoder model.
        ideal_current: bypass the current loops: every coil current equals its (clamped)
            set-point at once.
        initial_positions_rad: joint angles 1..5 at construction and at ``reset()``, rad
            (``None`` = straight). Range-checked against the plant's joint range.
    """

    physics_timestep_s: float = 5e-4
    current_loop: CurrentLoopConfig = field(default_factory=CurrentLoopConfig)
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    ideal_current: bool = False
    initial_positions_rad: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        _check_fields(self)
        if not isinstance(self.current_loop, CurrentLoopConfig):
            raise ConfigError(
                f'current_loop: expected a CurrentLoopConfig, got {self.current_loop!r}'
            )
        if not isinstance(self.encoder, EncoderConfig):
            raise ConfigError(f'encoder: expected an EncoderConfig, got {self.encoder!r}')
        if not isinstance(self.ideal_current, bool):
            raise ConfigError(f'ideal_current: expected true or false, got {self.ideal_current!r}')
        ratio = self.physics_timestep_s * self.current_loop.rate_hz
        if abs(ratio - round(ratio)) > 1e-6 * ratio or round(ratio) < 1:
            raise ConfigError(
                f'current_loop.rate_hz: {self.current_loop.rate_hz:g} Hz must be a whole multiple '
                f'of the physics rate 1/physics_timestep_s = {1.0 / self.physics_timestep_s:g} Hz'
            )
        if self.initial_positions_rad is not None:
            values = self.initial_positions_rad
            if isinstance(values, str | bytes) or not isinstance(values, Sequence):
                raise ConfigError(
                    f'initial_positions_rad: expected {N_JOINTS} angles, got {values!r}'
                )
            if len(values) != N_JOINTS:
                raise ConfigError(
                    f'initial_positions_rad: expected {N_JOINTS} angles, got {len(values)}'
                )
            checked = tuple(
                _number(f'initial_positions_rad[{k}]', v, -math.pi / 2, math.pi / 2)
                for k, v in enumerate(values)
            )
            object.__setattr__(self, 'initial_positions_rad', checked)

    @property
    def electrical_substeps(self) -> int:
        """Current-loop samples per physics step."""
        return round(self.physics_timestep_s * self.current_loop.rate_hz)


@dataclass(frozen=True)
class ConfigField:
    """One scalar plant option, as a ROS parameter would declare it.

    Attributes:
        name: dotted name (``'current_loop.kp_v_per_a'``) as :func:`plant_config_from_mapping`
            accepts it and as nested YAML under ``ros__parameters`` produces it.
        default: default value (its Python type is the parameter type).
        description: what it is, with its unit.
        value_range: inclusive ``(low, high)``, or ``None`` for booleans and lists.
    """

    name: str
    default: Any
    description: str
    value_range: tuple[float, float] | None


_RANGES: dict[str, tuple[float, float]] = {
    'physics_timestep_s': (1e-5, 1e-2),
    'kp_v_per_a': (1e-3, 1e4),
    'ki_v_per_a_s': (0.0, 1e7),
    'bus_voltage_v': (1.0, 1000.0),
    'rate_hz': (100.0, 1e7),
    'noise_std_rad': (0.0, 0.01),
    'resolution_rad': (0.0, 0.01),
    'velocity_cutoff_hz': (0.1, 1e5),
    'seed': (0, 2**31 - 1),
}


def _check_fields(config: Any) -> None:
    for item in fields(config):
        if item.name not in _RANGES:
            continue
        low, high = _RANGES[item.name]
        value = getattr(config, item.name)
        if item.name == 'seed':
            if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
                raise ConfigError(f'seed: expected an integer in [{low}, {high}], got {value!r}')
            continue
        object.__setattr__(config, item.name, _number(item.name, value, low, high))


_DEFAULT = PlantConfig()

PLANT_CONFIG_FIELDS: tuple[ConfigField, ...] = (
    ConfigField(
        'physics_timestep_s',
        _DEFAULT.physics_timestep_s,
        'MuJoCo integration step, s',
        _RANGES['physics_timestep_s'],
    ),
    ConfigField(
        'ideal_current', False, 'bypass the coil current loops (current = set-point at once)', None
    ),
    ConfigField(
        'initial_positions_rad',
        [0.0] * N_JOINTS,
        'joint angles 1..5 at start and reset, rad (empty list = straight)',
        None,
    ),
    ConfigField(
        'current_loop.kp_v_per_a',
        _DEFAULT.current_loop.kp_v_per_a,
        'coil PI current loop proportional gain, V/A',
        _RANGES['kp_v_per_a'],
    ),
    ConfigField(
        'current_loop.ki_v_per_a_s',
        _DEFAULT.current_loop.ki_v_per_a_s,
        'coil PI current loop integral gain, V/(A*s)',
        _RANGES['ki_v_per_a_s'],
    ),
    ConfigField(
        'current_loop.bus_voltage_v',
        _DEFAULT.current_loop.bus_voltage_v,
        'buck converter supply voltage, V (coil voltage is clamped to [0, this])',
        _RANGES['bus_voltage_v'],
    ),
    ConfigField(
        'current_loop.rate_hz',
        _DEFAULT.current_loop.rate_hz,
        'current loop sample rate, Hz (a whole multiple of 1/physics_timestep_s)',
        _RANGES['rate_hz'],
    ),
    ConfigField(
        'encoder.noise_std_rad',
        _DEFAULT.encoder.noise_std_rad,
        'encoder Gaussian noise std, rad',
        _RANGES['noise_std_rad'],
    ),
    ConfigField(
        'encoder.resolution_rad',
        _DEFAULT.encoder.resolution_rad,
        'encoder quantisation step, rad (0 = none)',
        _RANGES['resolution_rad'],
    ),
    ConfigField(
        'encoder.velocity_cutoff_hz',
        _DEFAULT.encoder.velocity_cutoff_hz,
        'cutoff of the encoder velocity low-pass filter, Hz',
        _RANGES['velocity_cutoff_hz'],
    ),
    ConfigField(
        'encoder.seed',
        _DEFAULT.encoder.seed,
        'seed of the encoder noise generator',
        _RANGES['seed'],
    ),
)
"""Every option of :class:`PlantConfig` with its default, description and range."""


def plant_config_from_mapping(data: Mapping[str, Any]) -> PlantConfig:
    """Build a validated :class:`PlantConfig` from a mapping (e.g. ROS parameters).

    Keys are the :data:`PLANT_CONFIG_FIELDS` names, either dotted
    (``{'current_loop.kp_v_per_a': 40.0}``, as rclpy reports nested parameters) or nested
    (``{'current_loop': {'kp_v_per_a': 40.0}}``). Missing keys keep their defaults.
    ``initial_positions_rad`` may be ``None`` or an empty list (straight).

    Raises:
        ConfigError: on an unknown key, a wrong type, a value out of range or an
            inconsistent combination; the message starts with the dotted field name.
    """
    if not isinstance(data, Mapping):
        raise ConfigError(f'plant config: expected a mapping, got {type(data).__name__}')
    sections: dict[str, dict[str, Any]] = {'': {}, 'current_loop': {}, 'encoder': {}}
    for key, value in data.items():
        if key in ('current_loop', 'encoder') and isinstance(value, Mapping):
            for sub_key, sub_value in value.items():
                sections[key][str(sub_key)] = sub_value
            continue
        section, _, name = str(key).rpartition('.')
        if section not in sections:
            raise ConfigError(f'{key}: unknown plant option')
        sections[section][name] = value
    known = {item.name for item in PLANT_CONFIG_FIELDS}
    for section, values in sections.items():
        for name in values:
            dotted = f'{section}.{name}' if section else name
            if dotted not in known:
                raise ConfigError(f'{dotted}: unknown plant option (known: {sorted(known)})')
    try:
        loop = CurrentLoopConfig(**sections['current_loop'])
    except ConfigError as error:
        raise ConfigError(f'current_loop.{error}') from None
    try:
        encoder = EncoderConfig(**sections['encoder'])
    except ConfigError as error:
        raise ConfigError(f'encoder.{error}') from None
    top = dict(sections[''])
    if 'initial_positions_rad' in top and top['initial_positions_rad'] is not None:
        positions = top['initial_positions_rad']
        if isinstance(positions, Sequence) and not isinstance(positions, str) and not positions:
            top['initial_positions_rad'] = None
        elif isinstance(positions, Sequence) and not isinstance(positions, str):
            top['initial_positions_rad'] = tuple(positions)
    return PlantConfig(current_loop=loop, encoder=encoder, **top)

