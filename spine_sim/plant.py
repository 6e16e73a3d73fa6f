"""ROS-free simulated spine: MuJoCo multibody, coil current loops and encoders.

:class:`SpinePlant` is the plant of docs/model.md, "The plant model". It is built from the same
:class:`~spine_sim.chain_model.ChainGeometry` as the URDF and contains:

* **Multibody** (MuJoCo, :func:`~spine_sim.chain_model.build_mjcf`): six links (the I-core
  of module 6 welded to link 5, i.e. joint 6 held at 0), Table I torsion springs as joint
  stiffness with spring reference 0, the pin damping, and hard stops at ±``joint_range_deg``
  (steel pins: rigid, see below). Integrator ``implicitfast``, step
  :attr:`PlantConfig.physics_timestep_s` (default 0.5 ms).
* **Hard stops**: rigid MuJoCo limit rows whose margins the plant sets before every physics
  step (:func:`_stop_margins`), so that a joint due to reach its stop within the step lands
  on it at the end of that step instead of travelling one step beyond (MuJoCo instantiates
  a limit only once it is violated). A step with a joint near a stop gets a second
  constraint pass (:meth:`SpinePlant._secured_physics_step`) for a joint pushed in through
  the chain by another stop's impulse. The stop takes energy out and never puts it in
  (perfectly inelastic). Measured: ≤ 0.012 deg beyond ±range for impacts up to 31 rad/s
  (3 A from the opposite stop), ≤ 0.021 deg at 30-41 rad/s in an unstable closed loop
  slamming the stops (the previous stiff-spring stops: 0.17-0.44 and 0.9-1.3 deg), a joint
  held by 3 A sits 2e-5 to 1.5e-4 deg in.
* **Actuator torque** from the full 2-D :class:`~spine_control.core.actuator.TorqueMap`
  (angle × current, including its saturation region), applied through ``qfrc_applied``:
  ``τ_j = map.torque(1, θ_j, i_j1) + map.torque(2, θ_j, i_j2)``. Within a physics step the
  torque uses the joint angle at the start of the step and the coil currents averaged over
  the step's electrical sub-steps. The map is evaluated by a scalar re-implementation of
  :meth:`TorqueGrid.interpolate <spine_control.core.actuator.TorqueGrid.interpolate>` with
  the same arithmetic (:func:`_grid_torque`; the test checks equality with ``map.torque``).
* **Coil current loops** (the F28379D's PI loop per coil feeding a buck converter), one per
  coil, simulated at :attr:`CurrentLoopConfig.rate_hz` (default 20 kHz, i.e. 10 electrical
  sub-steps per physics step) — see :class:`CurrentLoopConfig` for the model.
* **Encoders**: Gaussian noise, ADC quantisation and a low-pass filtered finite-difference
  velocity, sampled once per physics step — see :class:`EncoderConfig`.

Safety: every coil set-point is clamped to ``params.current_limit_a`` (3 A, the firmware
limit) before it reaches the current loop, in both the modelled and the ideal-current mode,
and the modelled converter trips at that current (:class:`CurrentLoopConfig`).

Implementation note. Everything of a physics step but MuJoCo itself (set-point checks, the
10 × 10 electrical sub-steps, the torque map, the stop margins, the encoder) runs in numba-
compiled kernels (``cache=True``: compiled once per machine, then loaded from
``__pycache__``), on one float64 state vector and one parameter vector, with MuJoCo's
arrays passed as zero-copy views: one kernel call and one ``mj_step`` per physics step, and
one kernel call per :meth:`SpinePlant.measure`. The kernels keep the arithmetic of the
earlier plain-Python loops (identical results to the last bit over a 4 s closed-loop swing,
measured). Idle coils (zero set-point, current and integrator, which provably stay zero)
are skipped and a free-wheeling coil (PI output ≤ 0 all step) is advanced in closed form.
Measured (``tools/benchmark_plant.py``, this 2-vCPU VM shared with other jobs): a 1 ms step
(2 physics steps) + ``measure()`` on a closed-loop swing with switching coils costs 19-28 µs
of CPU (real-time factor 35-50), about 3× the 6.5-10 µs of its two ``mj_step`` calls alone;
the plain-Python loops took 185-267 µs. The kernels are compiled once per machine and per
edit of this file (4.4-6.9 s), then loaded from the cache when a plant is first built and
stepped (0.45 s; importing numba adds 0.5 s). The test module cross-checks the current
loops against an independent vectorised numpy implementation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, NamedTuple

import mujoco
import numba
import numpy as np
from numpy.typing import ArrayLike, NDArray

from spine_control.core.actuator import ReluctanceModel, TorqueMap
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import N_JOINTS, ConfigError, SpineParams
from spine_sim.chain_model import build_mjcf

N_COILS = len(COIL_LAYOUT)
"""Coils of the spine, two per joint, in :data:`COIL_LAYOUT` order."""

HARD_STOP_TOLERANCE_RAD = math.radians(0.01)
"""A joint counts as at its hard stop when its true angle is within this of ±range, rad.
The rigid stops hold a pressed joint within 2e-4 deg of ±range; 0.01 deg also covers the
few thousandths of a degree the links above can lift a held joint off its stop while they
still swing after an impact (measured up to 0.008 deg), so that is not counted as a new hit."""

CURRENT_FLOOR_A = 1e-9
"""A coil with zero set-point and integrator whose current has decayed below this (A) is set
to exactly zero, so that idle coils are skipped. 1 nA: 9 orders below the 3 A limit."""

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
    """Numerical and sensor options of :class:`SpinePlant`.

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


# --- measurement ------------------------------------------------------------------------------


class PlantMeasurement(NamedTuple):
    """One encoder-modelled sample of the plant, immutable (arrays are read-only:
    :meth:`SpinePlant.measure` gives views of one read-only snapshot and shared read-only flag
    arrays). A named tuple because the plant makes one per step (a frozen dataclass took
    2.5× as long to build); compared by identity, as a sample of arrays has no useful ``==``.

    Attributes:
        time_s: simulation time of the sample, s.
        positions_rad: measured joint angles 1..5 (noise + quantisation), rad, shape (5,).
        velocities_rad_s: filtered finite-difference velocity estimate, rad/s, shape (5,).
        effort_nm: net coil torque applied to each joint over the last physics step, N·m,
            shape (5,) (the ``joint_states`` effort, README "The node graph"; springs, damping
            and stops excluded).
        coil_currents_a: coil currents at ``time_s``, A, shape (10,), :data:`COIL_LAYOUT`
            order (the current sensors are modelled as exact).
        at_hard_stop: per joint, True when its true angle is within
            :data:`HARD_STOP_TOLERANCE_RAD` of (or beyond) ±range, shape (5,).
    """

    time_s: float
    positions_rad: NDArray[np.float64]
    velocities_rad_s: NDArray[np.float64]
    effort_nm: NDArray[np.float64]
    coil_currents_a: NDArray[np.float64]
    at_hard_stop: NDArray[np.bool_]

    __eq__ = object.__eq__
    __ne__ = object.__ne__
    __hash__ = object.__hash__


def _read_only_flags(mask: int) -> NDArray[np.bool_]:
    flags = np.array([bool(mask >> joint & 1) for joint in range(N_JOINTS)])
    flags.flags.writeable = False
    return flags


_AT_HARD_STOP_PATTERNS = tuple(_read_only_flags(mask) for mask in range(1 << N_JOINTS))
"""Every possible ``PlantMeasurement.at_hard_stop`` (index = bit mask), read-only, shared."""


# --- compiled kernels -------------------------------------------------------------------------
#
# The plant's numerical state lives in one float64 vector (layout below) and its constants in
# another, so that each kernel call crosses the Python/numba boundary with a handful of
# arrays (numba's dispatch costs ~0.1 µs per array argument). The MuJoCo arrays (qpos, qvel,
# qacc, qfrc_applied, jnt_margin) are passed as the bindings' zero-copy views.

# State vector. The first _MEASUREMENT_SIZE entries are what measure() snapshots.
_ENC_POS = 0
"""Encoder positions, rad (5)."""
_ENC_VEL = 5
"""Filtered velocity estimate, rad/s (5)."""
_TORQUE = 10
"""Coil torque applied over the last physics step, N·m (5)."""
_CURRENT = 15
"""Coil currents, A (10)."""
_MEASUREMENT_SIZE = 25
_INTEGRATOR = 30
"""PI integrators, V (10)."""
_VOLTAGE = 40
"""PI output of the last electrical sub-step, V (10)."""
_SETPOINT = 50
"""Set-points of the current step(), clamped to the limit, A (10)."""
_CLAMPED = 60
"""1.0 where the set-point was above the limit (10)."""
_MEAN = 70
"""Mean coil current over the physics step, A (10): what the torque map is evaluated at."""
_NOISE_INDEX = 80
"""Next unused row of the encoder noise block."""
_PENDING = 81
"""1.0 while the encoder has not sampled the state after the last physics step."""
_NOISE = 82
"""Standard-normal encoder noise, NOISE_ROWS × 5, drawn in blocks by the plant's generator."""
NOISE_ROWS = 1024
"""Rows of the encoder noise block (one generator call per 1024 samples)."""
_STATE_SIZE = _NOISE + NOISE_ROWS * N_JOINTS

# Parameter vector.
_KP, _KI_DT, _VBUS, _DT_E, _N_SUB, _LIMIT = 0, 1, 2, 3, 4, 5
_GAP, _L0, _L_SIGMA, _RESISTANCE, _SIN_RANGE, _COIL_RANGE = 6, 7, 8, 9, 10, 11
_H, _RANGE, _SIGMA, _RESOLUTION, _ALPHA, _IDEAL = 12, 13, 14, 15, 16, 17
_GRIDS = 18
"""Torque grids: per grid g (0 = coil 1, 1 = coil 2 when the map has one) a header of six
(angles, currents, zero-at-zero-current flag, then the offsets of the angle, current and
row-major table data), then coil 2's grid index and sign, then the data."""
_GRID_HEADER = 6
_COIL2_GRID = _GRIDS + 2 * _GRID_HEADER
_COIL2_SIGN = _COIL2_GRID + 1
_GRID_DATA = _COIL2_SIGN + 1

# Status bits returned by the kernels.
_NEAR_STOP = 1
"""(_begin_physics_step) A joint may reach its hard stop within this physics step: secure
the stops (second constraint pass)."""
_STOP_MASK = (1 << N_JOINTS) - 1
"""(_finish_sample) Bit j set: joint j + 1 at its hard stop."""
_REFILL = 1 << N_JOINTS
"""The encoder noise block is used up: draw the next one before the next kernel call."""

STOP_RECOVERY = 0.25
"""Fraction of a hard-stop penetration removed per physics step (only an unpredicted push
penetrates, see :func:`_stop_margins`)."""

STOP_CONTACT_ZONE_RAD = 1e-5
"""A joint this close to (or beyond) its stop keeps its stop constraint active, rad, so that
a push through the chain in the same step cannot drive it in."""

STOP_NEAR_ZONE_RAD = math.radians(1.0)
"""Distance from a stop within which a physics step is secured by the predicting second
constraint pass, on top of one step of travel, rad. Covers one step of acceleration up to
h⁻²·1 deg = 7e4 rad/s² (the strongest coil on the lightest mode reaches 6e4 rad/s²)."""

_STOP_EPSILON_RAD = 1e-9
"""Margin above the landing target that makes MuJoCo instantiate a stop row, rad."""


@numba.njit(cache=True)
def _bisect_right(values: NDArray[np.float64], start: int, count: int, x: float) -> int:
    """``bisect.bisect_right`` on ``values[start:start + count]``."""
    low, high = 0, count
    while low < high:
        middle = (low + high) // 2
        if x < values[start + middle]:
            high = middle
        else:
            low = middle + 1
    return low


@numba.njit(cache=True)
def _grid_torque(params: NDArray[np.float64], grid: int, theta: float, current: float) -> float:
    """:class:`~spine_control.core.actuator.ScalarTorqueGrid` of grid ``grid`` in ``params``:
    the same clamping, bracketing and arithmetic as ``TorqueGrid.interpolate``, N·m."""
    header = _GRIDS + _GRID_HEADER * grid
    n_angles, n_currents = int(params[header]), int(params[header + 1])
    angles, currents = int(params[header + 3]), int(params[header + 4])
    table = int(params[header + 5])
    if theta < params[angles]:
        theta = params[angles]
    elif theta > params[angles + n_angles - 1]:
        theta = params[angles + n_angles - 1]
    if current < 0.0:
        current = -current
    if current < params[currents]:
        current = params[currents]
    elif current > params[currents + n_currents - 1]:
        current = params[currents + n_currents - 1]
    row = min(max(_bisect_right(params, angles, n_angles, theta) - 1, 0), n_angles - 2)
    col = min(max(_bisect_right(params, currents, n_currents, current) - 1, 0), n_currents - 2)
    low_angle, low_current = params[angles + row], params[currents + col]
    u = (theta - low_angle) / (params[angles + row + 1] - low_angle)
    v = (current - low_current) / (params[currents + col + 1] - low_current)
    lower = table + row * n_currents + col
    upper = lower + n_currents
    low = (1.0 - v) * params[lower] + v * params[lower + 1]
    high = (1.0 - v) * params[upper] + v * params[upper + 1]
    return (1.0 - u) * low + u * high


@numba.njit(cache=True)
def _coil_torques(
    params: NDArray[np.float64],
    theta: NDArray[np.float64],
    currents: NDArray[np.float64],
    torque: NDArray[np.float64],
) -> None:
    """Net coil torque per joint (N·m) into ``torque`` (5,), for angles (5,) and currents (10,):
    ``τ_j = map.torque(1, θ_j, i_j1) + map.torque(2, θ_j, i_j2)``."""
    coil2_grid, coil2_sign = int(params[_COIL2_GRID]), params[_COIL2_SIGN]
    for joint in range(N_JOINTS):
        torque[joint] = 0.0
    for coil in range(N_COILS):
        current = currents[coil]
        grid, sign = (coil2_grid, coil2_sign) if coil & 1 else (0, 1.0)
        if current == 0.0 and params[_GRIDS + _GRID_HEADER * grid + 2] != 0.0:
            continue
        joint = coil >> 1
        torque[joint] += sign * _grid_torque(params, grid, sign * theta[joint], current)


@numba.njit(cache=True)
def _electrical(
    state: NDArray[np.float64],
    params: NDArray[np.float64],
    theta: NDArray[np.float64],
    omega: NDArray[np.float64],
) -> None:
    """Advance every coil's PI loop over one physics step (:class:`CurrentLoopConfig`); the
    mean currents go to ``state[_MEAN:]``. Idle coils (zero set-point, integrator and
    current, which provably stay zero) are skipped; a free-wheeling coil (PI output ≤ 0 all
    step) is advanced in closed form."""
    kp, ki_dt, vbus = params[_KP], params[_KI_DT], params[_VBUS]
    dt, n_sub, limit = params[_DT_E], int(params[_N_SUB]), params[_LIMIT]
    gap, l0, l_sigma = params[_GAP], params[_L0], params[_L_SIGMA]
    resistance, sin_range, coil_range = params[_RESISTANCE], params[_SIN_RANGE], params[_COIL_RANGE]
    for index in range(N_COILS):
        target = state[_SETPOINT + index]
        current = state[_CURRENT + index]
        integral = state[_INTEGRATOR + index]
        if target == 0.0 and integral == 0.0 and current <= CURRENT_FLOOR_A:
            state[_CURRENT + index] = 0.0
            state[_VOLTAGE + index] = 0.0
            state[_MEAN + index] = 0.0
            continue
        joint = index >> 1
        sign = -1.0 if index & 1 else 1.0
        angle = sign * theta[joint]  # clamped: a stop impact may overshoot the range
        if angle > coil_range:
            angle = coil_range
        elif angle < -coil_range:
            angle = -coil_range
        gamma = 1.0 - gap * math.sin(angle) / sin_range
        inductance = l_sigma + l0 / gamma
        slope = sign * l0 * gap * math.cos(angle) / (sin_range * gamma * gamma)  # dL/dθ_j
        r_eff = resistance + slope * omega[joint]
        x = r_eff * dt / inductance
        decay = math.exp(-x)
        if decay < 1.0 and kp * (target - current * decay ** float(n_sub - 1)) + integral <= 0.0:
            # The PI output stays <= 0 for the whole step (it rises as the current decays,
            # so its last sample is its largest): v = 0, the integrator is frozen
            # (error <= 0) and the current decays freely, i_k = decay^k·i_0, closed form.
            power = decay ** float(n_sub)
            state[_MEAN + index] = current * decay * (1.0 - power) / (1.0 - decay) / n_sub
            state[_CURRENT + index] = current * power
            state[_VOLTAGE + index] = 0.0
            continue
        gain = -math.expm1(-x) / r_eff if abs(x) > 1e-12 else dt / inductance
        total = 0.0
        voltage = 0.0
        for _ in range(n_sub):
            error = target - current
            output = kp * error + integral
            if 0.0 < output < vbus:
                new = decay * current + gain * output
                if new <= limit:  # linear region: the common case, kept short
                    current = new
                    voltage = output
                    integral += ki_dt * error
                    if integral < 0.0:
                        integral = 0.0
                    elif integral > vbus:
                        integral = vbus
                    total += current
                    continue
            if output <= 0.0:
                voltage = 0.0
                current *= decay
                if error > 0.0:
                    integral += ki_dt * error
                    if integral > vbus:
                        integral = vbus
            else:
                voltage = output if output < vbus else vbus
                new = decay * current + gain * voltage
                if new > limit:  # over-current trip: the PWM is cut at the limit
                    free = decay * current
                    if free >= limit:
                        voltage, new = 0.0, free
                    else:
                        voltage, new = (limit - free) / gain, limit
                    saturated = True
                else:
                    saturated = output >= vbus
                current = new
                if not saturated or error < 0.0:
                    integral += ki_dt * error
                    if integral < 0.0:
                        integral = 0.0
                    elif integral > vbus:
                        integral = vbus
            total += current
        state[_CURRENT + index] = current
        state[_INTEGRATOR + index] = integral
        state[_VOLTAGE + index] = voltage
        state[_MEAN + index] = total / n_sub


@numba.njit(cache=True)
def _sample_encoder(
    state: NDArray[np.float64], params: NDArray[np.float64], theta: NDArray[np.float64],
    filter_velocity: bool,
) -> None:
    """One encoder reading of the true angles (:class:`EncoderConfig`): noise, ADC
    quantisation, then (``filter_velocity``) the low-passed finite-difference velocity."""
    sigma, step = params[_SIGMA], params[_RESOLUTION]
    alpha, rate = params[_ALPHA], 1.0 / params[_H]
    row = _NOISE + N_JOINTS * int(state[_NOISE_INDEX])
    if sigma > 0.0:
        state[_NOISE_INDEX] += 1.0
    for joint in range(N_JOINTS):
        value = theta[joint]
        if sigma > 0.0:
            value = value + sigma * state[row + joint]
        if step != 0.0:
            value = step * math.floor(value / step + 0.5)
        if filter_velocity:
            velocity = state[_ENC_VEL + joint]
            state[_ENC_VEL + joint] = velocity + alpha * (
                (value - state[_ENC_POS + joint]) * rate - velocity
            )
        state[_ENC_POS + joint] = value


@numba.njit(cache=True)
def _stop_margins(
    params: NDArray[np.float64],
    qpos: NDArray[np.float64],
    qvel: NDArray[np.float64],
    margin: NDArray[np.float64],
) -> bool:
    """Per-step MuJoCo limit margins of the hard stops (speculative stops); True when a joint
    is near enough to a stop for the step to be secured by :func:`_secure_stops`.

    The stop rows use ``solref = (−1/h², 0)`` with a constant impedance
    (:func:`~spine_sim.chain_model.build_mjcf`), so an active row with violation
    ``r = dist − margin < 0`` demands a separating acceleration of at least ``−r/h²``: the
    joint must end the (semi-implicit Euler) step no further in than ``dist − h·v_c − r``.
    Choosing ``margin = h·v_c + T`` makes that bound the landing target ``T``: the stop
    itself (``T = 0``) for a joint outside it, ``(1 − STOP_RECOVERY)·dist`` for one inside.
    The row exists exactly when the joint's current velocity would carry it past the target
    within the step (``dist < margin``), and the solver pushes only as much as needed
    (MuJoCo limit rows are inequalities): a joint due to hit its stop lands on it at the end
    of the step instead of one step of travel beyond, at any speed below range/h. Only the
    nearer stop of each joint is watched (the margin is capped at the range, the other stop
    being at least that far)."""
    step, limit = params[_H], params[_RANGE]
    near = False
    for joint in range(N_JOINTS):
        side = 1.0 if qpos[joint] >= 0.0 else -1.0
        distance = limit - side * qpos[joint]
        closing = side * qvel[joint]
        value = step * closing + (1.0 - STOP_RECOVERY) * min(distance, 0.0) + _STOP_EPSILON_RAD
        if distance < STOP_CONTACT_ZONE_RAD:
            value = max(value, distance + _STOP_EPSILON_RAD)
        margin[joint] = min(value, limit)
        if distance < step * max(closing, 0.0) + STOP_NEAR_ZONE_RAD:
            near = True
    return near


@numba.njit(cache=True)
def _secure_stops(
    params: NDArray[np.float64],
    qpos: NDArray[np.float64],
    qvel: NDArray[np.float64],
    qacc: NDArray[np.float64],
    margin: NDArray[np.float64],
) -> bool:
    """Second pass of a step near a stop, after ``mj_forward`` with :func:`_stop_margins`:
    a joint without a stop row whose predicted end-of-step position (``qacc`` includes what
    the other constraints do to it through the chain) passes its landing target gets a row
    (``margin = dist + ε``: no acceleration towards the stop in this step). True when a row
    was added (``mj_forward`` must run again)."""
    step, limit = params[_H], params[_RANGE]
    added = False
    for joint in range(N_JOINTS):
        side = 1.0 if qpos[joint] >= 0.0 else -1.0
        distance = limit - side * qpos[joint]
        if distance < margin[joint]:
            continue
        closing = side * (qvel[joint] + step * qacc[joint])
        target = (1.0 - STOP_RECOVERY) * min(distance, 0.0)
        if distance - step * closing < target - _STOP_EPSILON_RAD:
            margin[joint] = min(distance + _STOP_EPSILON_RAD, limit)
            added = True
    return added


@numba.njit(cache=True)
def _load_setpoints(
    state: NDArray[np.float64], params: NDArray[np.float64], setpoints: NDArray[np.float64]
) -> int:
    """Clamp and store the set-points of a ``step()``; return the index of the first
    invalid one (not finite or negative: nothing is stored) or −1."""
    for index in range(N_COILS):
        value = setpoints[index]
        if not (math.isfinite(value) and value >= 0.0):
            return index
    limit = params[_LIMIT]
    for index in range(N_COILS):
        value = setpoints[index]
        state[_CLAMPED + index] = 1.0 if value > limit else 0.0
        state[_SETPOINT + index] = min(value, limit)
    return -1


@numba.njit(cache=True)
def _begin_physics_step(
    state: NDArray[np.float64],
    params: NDArray[np.float64],
    setpoints: NDArray[np.float64],
    qpos: NDArray[np.float64],
    qvel: NDArray[np.float64],
    qfrc_applied: NDArray[np.float64],
    margin: NDArray[np.float64],
) -> int:
    """Everything of one physics step but the multibody: the set-points (as
    :func:`_load_setpoints`; an invalid one returns ``−1 − index`` with the state untouched),
    the encoder sample of the previous step (if pending), the current loops (or ideal
    currents), the coil torque into ``qfrc_applied`` (angle at the start of the step, mean
    currents over it) and the stop margins. Returns the status bits (_NEAR_STOP, _REFILL)."""
    bad = _load_setpoints(state, params, setpoints)
    if bad >= 0:
        return -1 - bad
    if state[_PENDING] != 0.0:
        _sample_encoder(state, params, qpos, True)
    if params[_IDEAL] != 0.0:
        for index in range(N_COILS):
            state[_CURRENT + index] = state[_SETPOINT + index]
            state[_MEAN + index] = state[_SETPOINT + index]
    else:
        _electrical(state, params, qpos, qvel)
    _coil_torques(params, qpos, state[_MEAN:_MEAN + N_COILS], state[_TORQUE:_TORQUE + N_JOINTS])
    for joint in range(N_JOINTS):
        qfrc_applied[joint] = state[_TORQUE + joint]
    status = _NEAR_STOP if _stop_margins(params, qpos, qvel, margin) else 0
    state[_PENDING] = 1.0
    if state[_NOISE_INDEX] >= NOISE_ROWS:
        status |= _REFILL
    return status


@numba.njit(cache=True)
def _finish_sample(
    state: NDArray[np.float64], params: NDArray[np.float64], qpos: NDArray[np.float64]
) -> int:
    """Bring the measurement part of ``state`` up to date (the pending encoder sample).
    Returns the hard-stop flags (_STOP_MASK bits: true angle within HARD_STOP_TOLERANCE_RAD
    of, or beyond, ±range) and the _REFILL bit."""
    if state[_PENDING] != 0.0:
        _sample_encoder(state, params, qpos, True)
        state[_PENDING] = 0.0
    at_stop = params[_RANGE] - HARD_STOP_TOLERANCE_RAD
    status = _REFILL if state[_NOISE_INDEX] >= NOISE_ROWS else 0
    for joint in range(N_JOINTS):
        if abs(qpos[joint]) >= at_stop:
            status |= 1 << joint
    return status


@numba.njit(cache=True)
def _restart_encoder(
    state: NDArray[np.float64], params: NDArray[np.float64], qpos: NDArray[np.float64]
) -> None:
    """Encoder after a reset: one sample of the rest pose, velocity estimate 0."""
    _sample_encoder(state, params, qpos, False)
    for joint in range(N_JOINTS):
        state[_ENC_VEL + joint] = 0.0
    state[_PENDING] = 0.0


def _pack_grids(torque_map: TorqueMap) -> list[float]:
    """The torque grids as the ``params[_GRIDS:]`` block read by :func:`_grid_torque`."""
    grids = [torque_map.coil1] if torque_map.coil2 is None else [torque_map.coil1,
                                                                 torque_map.coil2]
    header = [0.0] * (_GRID_DATA - _GRIDS)
    data: list[float] = []
    for index, grid in enumerate(grids):
        n_angles, n_currents = grid.angles_rad.size, grid.currents_a.size
        zero = grid.currents_a[0] == 0.0 and not np.any(grid.torque_nm[:, 0])
        start = _GRID_DATA + len(data)
        header[_GRID_HEADER * index:_GRID_HEADER * (index + 1)] = [
            n_angles, n_currents, float(zero), start, start + n_angles,
            start + n_angles + n_currents,
        ]
        data += [*grid.angles_rad.tolist(), *grid.currents_a.tolist(),
                 *grid.torque_nm.ravel().tolist()]
    # Coil 2: its own grid, or coil 1's mirrored, tau_2(theta, i) = -tau_1(-theta, i).
    header[_COIL2_GRID - _GRIDS:] = [1.0, 1.0] if torque_map.coil2 is not None else [0.0, -1.0]
    return header + data


# --- plant ------------------------------------------------------------------------------------


class SpinePlant:
    """The simulated spine (module docstring): set-points in, encoder samples out.

    Args:
        params: machine parameters (geometry, masses, springs, damping, range, 3 A limit).
        torque_map: actuator map used for the coil torque (full 2-D, with saturation).
        config: numerical and sensor options.
        coil_model: source of ``L(θ)`` and ``R`` for the current loops (default
            :class:`ReluctanceModel` with its documented estimates).

    Raises:
        ValueError: ``config.initial_positions_rad`` outside ±``joint_range_deg``.

    Not thread-safe; one caller steps and measures.
    """

    def __init__(
        self,
        params: SpineParams,
        torque_map: TorqueMap,
        config: PlantConfig = _DEFAULT,
        coil_model: ReluctanceModel | None = None,
    ) -> None:
        self.params = params
        self.torque_map = torque_map
        self.config = config
        self.coil_model = coil_model if coil_model is not None else ReluctanceModel()
        self.model = mujoco.MjModel.from_xml_string(
            build_mjcf(
                params,
                include_top_core=True,
                springs=True,
                damping=True,
                joint_limits=True,
                timestep=config.physics_timestep_s,
            )
        )
        self.data = mujoco.MjData(self.model)
        self._h = config.physics_timestep_s
        self._range = params.joint_range_rad
        self._limit = params.current_limit_a
        loop, coil, enc = config.current_loop, self.coil_model, config.encoder
        n_sub = config.electrical_substeps
        self._dt_e = self._h / n_sub
        values = [0.0] * _GRIDS
        values[_KP] = loop.kp_v_per_a
        values[_KI_DT] = loop.ki_v_per_a_s * self._dt_e
        values[_VBUS] = loop.bus_voltage_v
        values[_DT_E] = self._dt_e
        values[_N_SUB] = n_sub
        values[_LIMIT] = self._limit
        values[_GAP] = coil.gap_coefficient
        values[_L0] = coil.l0_h
        values[_L_SIGMA] = coil.l_sigma_h
        values[_RESISTANCE] = coil.resistance_ohm
        values[_SIN_RANGE] = math.sin(math.radians(coil.range_deg))
        values[_COIL_RANGE] = math.radians(coil.range_deg)
        values[_H] = self._h
        values[_RANGE] = self._range
        values[_SIGMA] = enc.noise_std_rad
        values[_RESOLUTION] = enc.resolution_rad
        values[_ALPHA] = -math.expm1(-2.0 * math.pi * enc.velocity_cutoff_hz * self._h)
        values[_IDEAL] = float(config.ideal_current)
        self._params = np.array(values + _pack_grids(torque_map))
        self._state = np.zeros(_STATE_SIZE)
        self._noise = self._state[_NOISE:]
        # Zero-copy views of the MuJoCo arrays the kernels read and write (valid for the
        # lifetime of model and data; mj_resetData does not reallocate).
        self._qpos = self.data.qpos
        self._qvel = self.data.qvel
        self._qacc = self.data.qacc
        self._qfrc = self.data.qfrc_applied
        self._margin = self.model.jnt_margin
        self._measurement: PlantMeasurement | None = None
        self.reset()

    # --- public API ---------------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulation time, s (physics steps × timestep, no accumulated rounding)."""
        return self._steps * self._h

    @property
    def physics_timestep_s(self) -> float:
        """MuJoCo integration step, s."""
        return self._h

    @property
    def coil_voltages_v(self) -> NDArray[np.float64]:
        """PI output voltage of each coil in the last electrical sub-step, V, shape (10,);
        always in ``[0, bus_voltage_v]``; zeros in ideal-current mode."""
        return self._state[_VOLTAGE:_VOLTAGE + N_COILS].copy()

    @property
    def current_limited(self) -> NDArray[np.bool_]:
        """Per coil, True where the last ``step()`` set-point exceeded the current limit and
        was clamped to it, shape (10,)."""
        return self._state[_CLAMPED:_CLAMPED + N_COILS] != 0.0

    @property
    def coil_currents_a(self) -> list[float]:
        """Coil currents at the end of the last ``step()``, A, 10 values in COIL_LAYOUT order
        (exact: no sensor noise)."""
        return self._state[_CURRENT:_CURRENT + N_COILS].tolist()

    @property
    def joint_positions_rad(self) -> list[float]:
        """True joint angles 1..5, rad (no encoder model)."""
        return self._qpos.tolist()

    @property
    def current_loop_gains(self) -> tuple[float, float, float]:
        """The PI loop in effect (after :meth:`set_current_loop`): ``(kp V/A, ki V/(A·s),
        bus voltage V)``."""
        params = self._params
        return float(params[_KP]), float(params[_KI_DT]) / self._dt_e, float(params[_VBUS])

    def set_current_loop(
        self,
        kp_v_per_a: float | None = None,
        ki_v_per_a_s: float | None = None,
        bus_voltage_v: float | None = None,
    ) -> None:
        """Change the PI current loops (all coils) and the bus from the next ``step()``.

        What the MCU's CONFIG and its bus supply change on the running firmware; ``None``
        keeps a value. The bus voltage is the PI output clamp; values below 1 V are taken as
        1 V (a converter below that does nothing useful; the MCU's under-voltage rule acts
        long before).

        Raises:
            ValueError: a negative or non-finite gain or bus voltage (names it).
        """
        for name, value in (('kp_v_per_a', kp_v_per_a), ('ki_v_per_a_s', ki_v_per_a_s),
                            ('bus_voltage_v', bus_voltage_v)):
            if value is not None and not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name}: must be a finite number >= 0, got {value}')
        if kp_v_per_a is not None:
            self._params[_KP] = kp_v_per_a
        if ki_v_per_a_s is not None:
            self._params[_KI_DT] = ki_v_per_a_s * self._dt_e
        if bus_voltage_v is not None:
            self._params[_VBUS] = max(1.0, bus_voltage_v)

    def reset_current_loops(self) -> None:
        """Zero the PI integrators of every coil (the firmware's PI reset on disable)."""
        self._state[_INTEGRATOR:_INTEGRATOR + N_COILS] = 0.0

    def reset(self, positions_rad: ArrayLike | None = None) -> None:
        """Restart at time 0, at rest, coils de-energised, encoder noise sequence restarted.

        Args:
            positions_rad: joint angles 1..5, rad, within ±range; ``None`` uses
                ``config.initial_positions_rad`` (straight if that is ``None`` too).

        Raises:
            ValueError: wrong length, non-finite or out-of-range angle (names the joint).
        """
        if positions_rad is None:
            positions_rad = self.config.initial_positions_rad
        positions = (
            [0.0] * N_JOINTS if positions_rad is None else self._check_positions(positions_rad)
        )
        mujoco.mj_resetData(self.model, self.data)
        self._margin[:] = 0.0
        self._qpos[:] = positions
        mujoco.mj_forward(self.model, self.data)
        self._steps = 0
        self._state[:] = 0.0
        self._rng = np.random.default_rng(self.config.encoder.seed)
        self._rng.standard_normal(out=self._noise)
        _restart_encoder(self._state, self._params, self._qpos)
        self._measurement = None

    def step(self, current_setpoints_a: ArrayLike, duration_s: float) -> None:
        """Apply coil current set-points for ``duration_s`` of simulation time.

        Args:
            current_setpoints_a: 10 set-points, A, :data:`COIL_LAYOUT` order, finite, ≥ 0;
                each is clamped to ``params.current_limit_a`` (see :attr:`current_limited`).
                Both coils of a joint may be set; their torques add, as in the hardware.
            duration_s: finite, ≥ 0; the plant advances ``round(duration_s / timestep)``
                physics steps (so 1 ms = 2 steps by default; less than half a step = none).

        Raises:
            ValueError: a bad ``duration_s``; wrong length, or an element that is not a
                finite number ≥ 0 (the message names the element and its coil label). The
                plant state is unchanged.
        """
        if isinstance(duration_s, bool) or not isinstance(duration_s, (int, float)):
            raise ValueError(f'duration_s: expected a number of seconds, got {duration_s!r}')
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f'duration_s: must be finite and >= 0, got {duration_s!r}')
        setpoints = self._as_setpoints(current_setpoints_a)
        state, params = self._state, self._params
        count = round(duration_s / self._h)
        if count == 0:
            self._raise_bad_setpoint(setpoints, _load_setpoints(state, params, setpoints))
            return
        model, data = self.model, self.data
        qpos, qvel, qfrc, margin = self._qpos, self._qvel, self._qfrc, self._margin
        for _ in range(count):
            status = _begin_physics_step(state, params, setpoints, qpos, qvel, qfrc, margin)
            if status:
                if status < 0:  # first step only: nothing has changed yet
                    self._raise_bad_setpoint(setpoints, -1 - status)
                if status & _REFILL:
                    self._refill_noise()
                if status & _NEAR_STOP:
                    self._secured_physics_step()
                    continue
            mujoco.mj_step(model, data)
        self._measurement = None
        self._steps += count

    def measure(self) -> PlantMeasurement:
        """Encoder-modelled sample at :attr:`time_s` (the last physics step's sample).

        Cheap: one compiled call and one copy; repeated calls between steps return the
        same (immutable) measurement."""
        if self._measurement is None:
            status = _finish_sample(self._state, self._params, self._qpos)
            if status & _REFILL:
                self._refill_noise()
            values = self._state[:_MEASUREMENT_SIZE].copy()
            values.setflags(write=False)
            self._measurement = PlantMeasurement(
                self._steps * self._h,
                values[_ENC_POS:_ENC_POS + N_JOINTS],
                values[_ENC_VEL:_ENC_VEL + N_JOINTS],
                values[_TORQUE:_TORQUE + N_JOINTS],
                values[_CURRENT:_CURRENT + N_COILS],
                _AT_HARD_STOP_PATTERNS[status & _STOP_MASK],
            )
        return self._measurement

    def true_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Exact joint angles (rad) and velocities (rad/s) 1..5, copies, shape (5,) each."""
        return self._qpos.copy(), self._qvel.copy()

    def coil_torques(self, theta: ArrayLike, currents_a: ArrayLike) -> NDArray[np.float64]:
        """Net coil torque per joint, N·m, shape (5,), for angles (5,) and currents (10,),
        exactly as the plant applies it (no clamping here)."""
        torque = np.zeros(N_JOINTS)
        _coil_torques(
            self._params,
            np.ascontiguousarray(theta, dtype=np.float64).reshape(N_JOINTS),
            np.ascontiguousarray(currents_a, dtype=np.float64).reshape(N_COILS),
            torque,
        )
        return torque

    # --- internals ----------------------------------------------------------------------------

    def _check_positions(self, values: ArrayLike) -> list[float]:
        array = np.asarray(values, dtype=float)
        if array.shape != (N_JOINTS,):
            raise ValueError(f'positions_rad: expected {N_JOINTS} angles, got shape {array.shape}')
        for index, value in enumerate(array.tolist()):
            if not (math.isfinite(value) and abs(value) <= self._range):
                raise ValueError(
                    f'positions_rad[{index}] (joint_{index + 1}): must be finite and within '
                    f'±{math.degrees(self._range):g} deg, got {value!r} rad'
                )
        return array.tolist()

    @staticmethod
    def _as_setpoints(values: ArrayLike) -> NDArray[np.float64]:
        try:
            array = np.ascontiguousarray(values, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(
                f'current_setpoints_a: expected {N_COILS} numbers (A), got {values!r}'
            ) from None
        if array.shape != (N_COILS,):
            raise ValueError(
                f'current_setpoints_a: expected {N_COILS} set-points in the order '
                f'{", ".join(COIL_LAYOUT)}, got shape {array.shape}'
            )
        return array

    @staticmethod
    def _raise_bad_setpoint(setpoints: NDArray[np.float64], index: int) -> None:
        """Raise the ValueError for ``setpoints[index]`` (nothing when ``index`` < 0)."""
        if index >= 0:
            raise ValueError(
                f'current_setpoints_a[{index}] ({COIL_LAYOUT[index]}): must be a finite '
                f'current >= 0 A (coils carry only positive current), got '
                f'{float(setpoints[index])!r}'
            )

    def _refill_noise(self) -> None:
        """Draw the next block of encoder noise (the sequence continues the generator's)."""
        self._rng.standard_normal(out=self._noise)
        self._state[_NOISE_INDEX] = 0.0

    def _secured_physics_step(self) -> None:
        """A physics step with a joint near its stop: ``mj_forward`` with the stop margins,
        then, while a joint without a stop row is predicted past its stop (pushed through
        the chain by another stop, or by a large acceleration), add its row and solve again;
        then integrate (``mj_implicit``, the model's ``implicitfast``: ``mj_step`` is
        ``mj_forward`` + ``mj_implicit``). Each pass adds a row, so at most one pass per
        joint is added."""
        model, data = self.model, self.data
        for _ in range(N_JOINTS + 1):
            mujoco.mj_forward(model, data)
            if not _secure_stops(self._params, self._qpos, self._qvel, self._qacc, self._margin):
                break
        mujoco.mj_implicit(model, data)
