"""ROS-free simulated spine: MuJoCo multibody, coil current loops and encoders.

:class:`SpinePlant` is the plant of docs/model.md, "The plant model" (how it steps:
"How the plant steps" there). It is built from the same
:class:`~spine_sim.chain_model.ChainGeometry` as the URDF and contains the six-link
multibody (:func:`~spine_sim.chain_model.build_mjcf`: Table I springs, pin damping, rigid
hard stops at ±``joint_range_deg``; step
:attr:`~spine_sim.plant_config.PlantConfig.physics_timestep_s`, default 0.5 ms), the
actuator torque of the full 2-D :class:`~spine_control.core.actuator.TorqueMap`
(``τ_j = map.torque(1, θ_j, i_j1) + map.torque(2, θ_j, i_j2)``, N·m), one PI current loop
per coil (:class:`~spine_sim.plant_config.CurrentLoopConfig`, A, V) and the encoders
(:class:`~spine_sim.plant_config.EncoderConfig`, rad, rad/s). The inner loops are the numba
kernels of :mod:`spine_sim.plant_kernels`.

Safety: every coil set-point is clamped to ``params.current_limit_a`` (3 A, the firmware
limit) before it reaches the current loop, in both the modelled and the ideal-current mode,
and the modelled converter trips at that current
(:class:`~spine_sim.plant_config.CurrentLoopConfig`).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np
from numpy.typing import ArrayLike, NDArray

from spine_control.core.actuator import TorqueMap
from spine_control.core.allocation import COIL_LAYOUT
from spine_control.core.params import N_COILS, N_JOINTS, SpineParams
from spine_control.core.reluctance import ReluctanceModel
from spine_sim.chain_model import build_mjcf
from spine_sim.plant_config import PlantConfig
from spine_sim.plant_kernels import (
    _CLAMPED,
    _CURRENT,
    _ENC_POS,
    _ENC_VEL,
    _INTEGRATOR,
    _KI_DT,
    _KP,
    _MEASUREMENT_SIZE,
    _NEAR_STOP,
    _NOISE,
    _NOISE_INDEX,
    _REFILL,
    _STATE_SIZE,
    _STOP_MASK,
    _TORQUE,
    _VBUS,
    _VOLTAGE,
    _begin_physics_step,
    _coil_torques,
    _finish_sample,
    _load_setpoints,
    _restart_encoder,
    _secure_stops,
    pack_params,
)

_DEFAULT = PlantConfig()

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
            :data:`~spine_sim.plant_kernels.HARD_STOP_TOLERANCE_RAD` of (or beyond) ±range,
            shape (5,).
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
        self._dt_e = self._h / config.electrical_substeps
        self._params = pack_params(config, self.coil_model, self._range,
                                   params.current_limit_a, torque_map)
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
