"""ROS-free simulated spine: MuJoCo multibody, coil current loops and encoders.

:class:`SpinePlant` is the plant of DESIGN.md §2 "Plant model". It is built from the same
:class:`~spine_sim.chain_model.ChainGeometry` as the URDF and contains:

* **Multibody** (MuJoCo, :func:`~spine_sim.chain_model.build_mjcf`): six links (the I-core
  of module 6 welded to link 5, i.e. joint 6 held at 0), Table I torsion springs as joint
  stiffness with spring reference 0, the pin damping, and hard stops at ±``joint_range_deg``
  as stiff MuJoCo joint limits. Integrator ``implicitfast``, step
  :attr:`PlantConfig.physics_timestep_s` (default 0.5 ms).
* **Actuator torque** from the full 2-D :class:`~spine_control.core.actuator.TorqueMap`
  (angle × current, including its saturation region), applied through ``qfrc_applied``:
  ``τ_j = map.torque(1, θ_j, i_j1) + map.torque(2, θ_j, i_j2)``. Within a physics step the
  torque uses the joint angle at the start of the step and the coil currents averaged over
  the step's electrical sub-steps. The map is evaluated by a scalar re-implementation of
  :meth:`TorqueGrid.interpolate <spine_control.core.actuator.TorqueGrid.interpolate>` with
  the same arithmetic (the test checks equality with ``map.torque``).
* **Coil current loops** (the F28379D's PI loop per coil feeding a buck converter), one per
  coil, simulated at :attr:`CurrentLoopConfig.rate_hz` (default 20 kHz, i.e. 10 electrical
  sub-steps per physics step) — see :class:`CurrentLoopConfig` for the model.
* **Encoders**: Gaussian noise, ADC quantisation and a low-pass filtered finite-difference
  velocity, sampled once per physics step — see :class:`EncoderConfig`.

Safety: every coil set-point is clamped to ``params.current_limit_a`` (3 A, the firmware
limit) before it reaches the current loop, in both the modelled and the ideal-current mode,
and the modelled converter trips at that current (:class:`CurrentLoopConfig`).

Implementation note. The electrical sub-steps and the map look-ups run as plain Python float
loops over the coils, skipping idle coils (zero set-point, current and integrator, which
provably stay zero) and advancing a free-wheeling coil (PI output ≤ 0 all step) in closed
form. A vectorised numpy sub-step loop was measured ≈ 3× slower here: on 10-element arrays
each numpy call costs ≈ 0.7 µs of overhead and a sub-step needs about ten of them. The test
module cross-checks the loop against an independent vectorised numpy implementation.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from spine_control.core.actuator import ReluctanceModel, ScalarTorqueGrid, TorqueMap
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import N_JOINTS, ConfigError, SpineParams
from spine_sim.chain_model import build_mjcf

N_COILS = len(COIL_LAYOUT)
"""Coils of the spine, two per joint, in :data:`COIL_LAYOUT` order."""

HARD_STOP_TOLERANCE_RAD = math.radians(0.01)
"""A joint counts as at its hard stop when its true angle is within this of ±range, rad."""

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


@dataclass(frozen=True, eq=False)
class PlantMeasurement:
    """One encoder-modelled sample of the plant (arrays are read-only).

    Attributes:
        time_s: simulation time of the sample, s.
        positions_rad: measured joint angles 1..5 (noise + quantisation), rad, shape (5,).
        velocities_rad_s: filtered finite-difference velocity estimate, rad/s, shape (5,).
        effort_nm: net coil torque applied to each joint over the last physics step, N·m,
            shape (5,) (the "net actuator torque" of DESIGN.md; springs, damping and stops
            excluded).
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

    def __post_init__(self) -> None:
        for name in (
            'positions_rad',
            'velocities_rad_s',
            'effort_nm',
            'coil_currents_a',
            'at_hard_stop',
        ):
            getattr(self, name).setflags(write=False)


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
        # Coil c drives joint c // 2; its torque is sign·grid(sign·θ, i) (mirror for coil 2).
        grid1 = ScalarTorqueGrid(torque_map.coil1)
        if torque_map.coil2 is None:
            self._coil_grids = [(grid1, 1.0), (grid1, -1.0)] * N_JOINTS
        else:
            self._coil_grids = [(grid1, 1.0), (ScalarTorqueGrid(torque_map.coil2), 1.0)] * N_JOINTS
        loop = config.current_loop
        self._n_sub = config.electrical_substeps
        self._dt_e = self._h / self._n_sub
        self._kp = loop.kp_v_per_a
        self._ki_dt = loop.ki_v_per_a_s * self._dt_e
        self._vbus = loop.bus_voltage_v
        coil = self.coil_model
        self._sin_range = math.sin(math.radians(coil.range_deg))
        self._coil_range = math.radians(coil.range_deg)
        enc = config.encoder
        self._sigma = enc.noise_std_rad
        self._resolution = enc.resolution_rad
        self._alpha = -math.expm1(-2.0 * math.pi * enc.velocity_cutoff_hz * self._h)
        self._noise_block: list[list[float]] = []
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
        return np.array(self._voltages)

    @property
    def current_limited(self) -> NDArray[np.bool_]:
        """Per coil, True where the last ``step()`` set-point exceeded the current limit and
        was clamped to it, shape (10,)."""
        return np.array(self._clamped, dtype=bool)

    @property
    def coil_currents_a(self) -> list[float]:
        """Coil currents at the end of the last ``step()``, A, 10 values in COIL_LAYOUT order
        (exact: no sensor noise)."""
        return list(self._currents)

    @property
    def joint_positions_rad(self) -> list[float]:
        """True joint angles 1..5, rad (no encoder model)."""
        return self.data.qpos[:N_JOINTS].tolist()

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
            self._kp = float(kp_v_per_a)
        if ki_v_per_a_s is not None:
            self._ki_dt = float(ki_v_per_a_s) * self._dt_e
        if bus_voltage_v is not None:
            self._vbus = max(1.0, float(bus_voltage_v))

    def reset_current_loops(self) -> None:
        """Zero the PI integrators of every coil (the firmware's PI reset on disable)."""
        self._integrators = [0.0] * N_COILS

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
        self.data.qpos[:] = positions
        mujoco.mj_forward(self.model, self.data)
        self._steps = 0
        self._currents = [0.0] * N_COILS
        self._integrators = [0.0] * N_COILS
        self._voltages = [0.0] * N_COILS
        self._clamped = [False] * N_COILS
        self._torque = [0.0] * N_JOINTS
        self._rng = np.random.default_rng(self.config.encoder.seed)
        self._noise_block = []
        self._noise_index = 0
        self._encoder_positions = self._sample(positions)
        self._encoder_velocities = [0.0] * N_JOINTS

    def step(self, current_setpoints_a: ArrayLike, duration_s: float) -> None:
        """Apply coil current set-points for ``duration_s`` of simulation time.

        Args:
            current_setpoints_a: 10 set-points, A, :data:`COIL_LAYOUT` order, finite, ≥ 0;
                each is clamped to ``params.current_limit_a`` (see :attr:`current_limited`).
                Both coils of a joint may be set; their torques add, as in the hardware.
            duration_s: finite, ≥ 0; the plant advances ``round(duration_s / timestep)``
                physics steps (so 1 ms = 2 steps by default; less than half a step = none).

        Raises:
            ValueError: wrong length, or an element that is not a finite number ≥ 0 (the
                message names the element and its coil label); a bad ``duration_s``. The
                plant state is unchanged.
        """
        setpoints = self._check_setpoints(current_setpoints_a)
        if isinstance(duration_s, bool) or not isinstance(duration_s, int | float):
            raise ValueError(f'duration_s: expected a number of seconds, got {duration_s!r}')
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f'duration_s: must be finite and >= 0, got {duration_s!r}')
        limit = self._limit
        self._clamped = [value > limit for value in setpoints]
        setpoints = [min(value, limit) for value in setpoints]
        for _ in range(round(duration_s / self._h)):
            self._physics_step(setpoints)

    def measure(self) -> PlantMeasurement:
        """Encoder-modelled sample at :attr:`time_s` (the last physics step's sample)."""
        true_positions = self.data.qpos
        return PlantMeasurement(
            time_s=self.time_s,
            positions_rad=np.array(self._encoder_positions),
            velocities_rad_s=np.array(self._encoder_velocities),
            effort_nm=np.array(self._torque),
            coil_currents_a=np.array(self._currents),
            at_hard_stop=np.abs(true_positions) >= self._range - HARD_STOP_TOLERANCE_RAD,
        )

    def true_state(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Exact joint angles (rad) and velocities (rad/s) 1..5, copies, shape (5,) each."""
        return self.data.qpos.copy(), self.data.qvel.copy()

    def coil_torques(self, theta: ArrayLike, currents_a: ArrayLike) -> NDArray[np.float64]:
        """Net coil torque per joint, N·m, shape (5,), for angles (5,) and currents (10,),
        exactly as the plant applies it (no clamping here)."""
        theta_list = np.asarray(theta, dtype=float).reshape(N_JOINTS).tolist()
        currents = np.asarray(currents_a, dtype=float).reshape(N_COILS).tolist()
        return np.array(self._torques(theta_list, currents))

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
    def _check_setpoints(values: ArrayLike) -> list[float]:
        try:
            array = np.asarray(values, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(
                f'current_setpoints_a: expected {N_COILS} numbers (A), got {values!r}'
            ) from None
        if array.shape != (N_COILS,):
            raise ValueError(
                f'current_setpoints_a: expected {N_COILS} set-points in the order '
                f'{", ".join(COIL_LAYOUT)}, got shape {array.shape}'
            )
        setpoints = array.tolist()
        for index, value in enumerate(setpoints):
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(
                    f'current_setpoints_a[{index}] ({COIL_LAYOUT[index]}): must be a finite '
                    f'current >= 0 A (coils carry only positive current), got {value!r}'
                )
        return setpoints

    def _next_noise(self) -> list[float]:
        if self._noise_index >= len(self._noise_block):
            # Drawn in blocks: one generator call per 1024 samples instead of per sample.
            self._noise_block = self._rng.standard_normal((1024, N_JOINTS)).tolist()
            self._noise_index = 0
        row = self._noise_block[self._noise_index]
        self._noise_index += 1
        return row

    def _torques(self, theta: list[float], currents: list[float]) -> list[float]:
        torque = [0.0] * N_JOINTS
        for coil, (grid, sign) in enumerate(self._coil_grids):
            current = currents[coil]
            if current == 0.0 and grid.zero_at_zero_current:
                continue
            joint = coil >> 1
            torque[joint] += sign * grid(sign * theta[joint], current)
        return torque

    def _electrical(
        self, setpoints: list[float], theta: list[float], omega: list[float]
    ) -> list[float]:
        """Advance every coil's PI loop over one physics step; return the mean currents."""
        coil = self.coil_model
        gap, l0, l_sigma, resistance = (
            coil.gap_coefficient,
            coil.l0_h,
            coil.l_sigma_h,
            coil.resistance_ohm,
        )
        sin_range, coil_range = self._sin_range, self._coil_range
        kp, ki_dt, vbus, dt, n_sub = self._kp, self._ki_dt, self._vbus, self._dt_e, self._n_sub
        limit = self._limit
        currents, integrators, voltages = self._currents, self._integrators, self._voltages
        mean = [0.0] * N_COILS
        for index in range(N_COILS):
            target, current, integral = setpoints[index], currents[index], integrators[index]
            if target == 0.0 and integral == 0.0 and current <= CURRENT_FLOOR_A:
                currents[index] = 0.0
                voltages[index] = 0.0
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
            gain = -math.expm1(-x) / r_eff if abs(x) > 1e-12 else dt / inductance
            if decay < 1.0 and kp * (target - current * decay ** (n_sub - 1)) + integral <= 0.0:
                # The PI output stays <= 0 for the whole step (it rises as the current decays,
                # so its last sample is its largest): v = 0, the integrator is frozen
                # (error <= 0) and the current decays freely, i_k = decay^k·i_0, closed form.
                power = decay**n_sub
                mean[index] = current * decay * (1.0 - power) / (1.0 - decay) / n_sub
                currents[index] = current * power
                voltages[index] = 0.0
                continue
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
            currents[index], integrators[index], voltages[index] = current, integral, voltage
            mean[index] = total / n_sub
        return mean

    def _physics_step(self, setpoints: list[float]) -> None:
        data = self.data
        theta = data.qpos.tolist()
        if self.config.ideal_current:
            self._currents = list(setpoints)
            mean = self._currents
        else:
            mean = self._electrical(setpoints, theta, data.qvel.tolist())
        self._torque = self._torques(theta, mean)
        data.qfrc_applied[:] = self._torque
        mujoco.mj_step(self.model, data)
        self._steps += 1
        self._sample_encoder(data.qpos.tolist())

    def _sample(self, theta: list[float]) -> list[float]:
        """One encoder reading of the true angles: noise, then ADC quantisation."""
        sigma, step = self._sigma, self._resolution
        if sigma > 0.0:
            noise = self._next_noise()
            theta = [value + sigma * n for value, n in zip(theta, noise, strict=True)]
        if step == 0.0:
            return theta
        return [step * math.floor(value / step + 0.5) for value in theta]

    def _sample_encoder(self, theta: list[float]) -> None:
        sample = self._sample(theta)
        previous, velocity = self._encoder_positions, self._encoder_velocities
        alpha, rate = self._alpha, 1.0 / self._h
        for joint in range(N_JOINTS):
            velocity[joint] += alpha * ((sample[joint] - previous[joint]) * rate - velocity[joint])
        self._encoder_positions = sample
