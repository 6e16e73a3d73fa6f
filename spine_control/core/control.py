"""Joint-space position control of the spine: the paper's Eq. (7), ROS-free.

For every actuated joint k (1..5, bottom to top) the commanded actuator torque is

    τ_k = Kp_k·θe_k + Kd_k·θ̇e_k + g_k(θ) + K_k·θ_k  [+ (M·θ̈_ref)_k]

with θe = θ_ref − θ and θ̇e = θ̇_ref − θ̇. The gravity term g(θ) (Eq. 5) and the spring
term K·θ are evaluated at the *measured* θ; the spring term cancels the passive torsion
spring, which pulls the joint back with −K·θ. The bracketed inertial feed-forward is not in
the paper and is off by default. The sum is limited to ±torque_limit_nm (1.5 N·m, where
the actuator core starts to saturate).

Units: angles are deviations from straight in rad (the paper writes Eq. 7 in degrees, so its
K in N·m/deg is K·180/π in N·m/rad here), rates in rad/s, accelerations in rad/s², torques
in N·m, Kp in N·m/rad, Kd in N·m·s/rad.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spine_control.core.dynamics import (
    ZERO_CONFIGURATION_OFFSET_RAD,
    ExactModel,
    PaperModel,
)
from spine_control.core.params import N_JOINTS, SpineParams
from spine_control.core.scalar_dynamics import ScalarExactModel

FloatArray = NDArray[np.float64]

DEFAULT_TORQUE_LIMIT_NM = 1.5
"""Actuator torque limit of the paper (Sec. II-D), N·m."""

MAX_HORIZON_S = 0.1
"""Longest loop latency the delay compensation accepts, s (a longer one is clamped to it);
here, not in :mod:`~spine_control.core.prediction`, so the parameter tables can state it
without importing the compiled prediction."""


@runtime_checkable
class DynamicsModel(Protocol):
    """What the controller needs from a spine model (e.g. ``dynamics.PaperModel``)."""

    def mass_matrix(self) -> FloatArray:
        """Joint-space mass matrix M, kg·m², shape (5, 5)."""
        ...

    def gravity(self, theta: FloatArray) -> FloatArray:
        """Torque g(θ) that balances gravity at deviations θ (rad), N·m, shape (5,)."""
        ...


DYNAMICS_MODELS = ('paper', 'exact')
"""Names accepted by :func:`make_dynamics_model` (and the node parameter ``dynamics_model``)."""


def make_dynamics_model(params: SpineParams, name: str = 'paper') -> PaperModel | ExactModel:
    """The controller's model of the spine by name.

    ``'paper'``: :class:`~spine_control.core.dynamics.PaperModel` — Eq. 5 gravity and the
    constant Eq. 3 mass matrix, no I-core of module 6 (the paper's controller). ``'exact'``:
    :class:`~spine_control.core.dynamics.ExactModel` with ``include_top_core=True`` — the
    exact chain including the top I-core; :class:`JointController` then evaluates M(θ) and
    c(θ, θ̇) at every step for the feed-forward and the exact g(θ) for gravity compensation.

    Raises:
        ValueError: ``name`` is not one of :data:`DYNAMICS_MODELS`.
    """
    if name == 'paper':
        return PaperModel(params)
    if name == 'exact':
        return ExactModel(params, include_top_core=True)
    raise ValueError(f"dynamics_model: {name!r} is not one of {', '.join(DYNAMICS_MODELS)}")


def _readonly(array: FloatArray) -> FloatArray:
    array.setflags(write=False)
    return array


def as_joint_vector(name: str, value: ArrayLike) -> FloatArray:
    """Return ``value`` as a finite float vector of shape (5,), as a new array.

    Raises:
        ValueError: naming ``name`` (and the joint) if the value is not 5 finite numbers.
    """
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f'{name}: expected {N_JOINTS} numbers, got {value!r}') from None
    if array.shape != (N_JOINTS,):
        raise ValueError(f'{name}: expected shape ({N_JOINTS},), got {array.shape}')
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        index = int(bad[0])
        raise ValueError(
            f'{name}[{index}] (joint {index + 1}): must be finite, got {array[index]!r}'
        )
    return array


def _gain_tuple(name: str, value: Sequence[float]) -> tuple[float, ...]:
    if isinstance(value, str | bytes) or not isinstance(value, Sequence | np.ndarray):
        raise ValueError(f'{name}: expected a sequence of {N_JOINTS} gains, got {value!r}')
    if len(value) != N_JOINTS:
        raise ValueError(f'{name}: expected {N_JOINTS} gains (joints 1..5), got {len(value)}')
    out = []
    for index, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, int | float | np.floating | np.integer):
            raise ValueError(
                f'{name}[{index}] (joint {index + 1}): expected a number, got {item!r}'
            )
        number = float(item)
        if not math.isfinite(number) or number < 0.0:
            raise ValueError(
                f'{name}[{index}] (joint {index + 1}): must be finite and >= 0, got {number!r}'
            )
        out.append(number)
    return tuple(out)


@dataclass(frozen=True)
class Gains:
    """PD gains of joints 1..5.

    Attributes:
        kp: proportional gains, N·m/rad, five finite values >= 0.
        kd: derivative gains, N·m·s/rad, five finite values >= 0.

    Raises:
        ValueError: on construction, naming the field and joint of the first bad value.
    """

    kp: tuple[float, ...]
    kd: tuple[float, ...]

    def __post_init__(self) -> None:
        object.__setattr__(self, 'kp', _gain_tuple('kp', self.kp))
        object.__setattr__(self, 'kd', _gain_tuple('kd', self.kd))

    @classmethod
    def uniform(cls, kp: float, kd: float) -> Gains:
        """The same ``kp`` (N·m/rad) and ``kd`` (N·m·s/rad) on every joint."""
        return cls(kp=(kp,) * N_JOINTS, kd=(kd,) * N_JOINTS)

    def scaled(self, kp_factor: float = 1.0, kd_factor: float = 1.0) -> Gains:
        """These gains multiplied by dimensionless factors (validated like any gains)."""
        return Gains(
            kp=tuple(kp_factor * value for value in self.kp),
            kd=tuple(kd_factor * value for value in self.kd),
        )

    @property
    def kp_array(self) -> FloatArray:
        """``kp`` as a read-only array, N·m/rad, shape (5,)."""
        return _readonly(np.array(self.kp))

    @property
    def kd_array(self) -> FloatArray:
        """``kd`` as a read-only array, N·m·s/rad, shape (5,)."""
        return _readonly(np.array(self.kd))


DEFAULT_GAINS = Gains(
    kp=(5.0, 3.7, 2.4, 1.25, 0.4),
    kd=(0.03, 0.022, 0.014, 0.0075, 0.0024),
)
"""Default PD gains for the real machine (joints 1..5), N·m/rad and N·m·s/rad.

Structure: Kp_k ∝ Σ_j M_kj, the row sums of the paper's mass matrix (Eq. 3), i.e. the
in-phase swing torque each joint carries per rad/s² — this makes the all-joints swing an
eigenmode of the closed loop and gives every joint the same relative swing error — and
Kd = 6 ms · Kp.

Why so low. The limit is the stability of the *coupled* chain under a sampled, delayed loop,
not torque or noise. With the Eq. 3 matrix the inertia a joint sees while the others move
freely is only 1/(M⁻¹)_kk ≈ 0.6e-3 kg·m² at joint 1 and ≈ 1e-4 kg·m² at joints 2..5 (the
modes of M span 4.5e-5 .. 4.2e-2 kg·m²), far below the 0.024 kg·m² of joint 1 alone, and
spring compensation cancels the delay-free physical springs, so all stiffness comes from the
delayed Kp. A discrete-time model of the Eq. 3 chain (zero-order hold, backward-difference
velocity, 1 ms transport delay, no pin damping) is stable with these gains at 500 Hz and at
1 kHz, but only with small margins: doubling Kp, or Kd1 ≈ 0.15, or 1.5 ms delay at 500 Hz makes
it unstable. The slowest mode (the swing, ≈ 10 rad/s) is lightly damped (decay ≈ 0.2 s⁻¹);
real pin friction helps. Encoder noise of 0.01 deg rms moves the torque by < 0.02 N·m.

Consequence (reported, not hidden): PD alone — the paper's Eq. 7 — cannot meet the 3 deg /
1 Hz, RMS error < 5 % target under that delay: the swing needs ≈ 0.12 N·m of inertial torque
at joint 1, and the stiffness that would produce it from a 5 % error (Kp1 ≳ 45 N·m/rad) is
not stabilisable; these gains leave ≈ 64 % (swing) / ≈ 30 % (π/3) RMS error. Enable
``ControlOptions(inertial_feedforward=True)`` (τ_ff = M·θ̈_ref) for that target: the model
supplies the inertial torque and the PD corrects model error. With a plant inertia 5 % off
the model the steady-state error is ≈ 1.6 % (1 kHz) / 3.1 % (500 Hz); the lightly damped
swing mode still rings from the start-up ramp for seconds, and the RMS over seconds 6..8 of a
simulated swing is 3.3..4.9 % (test_control.py) — inside the target, with little margin.
Scale all gains together with :meth:`Gains.scaled` when retuning for a faster loop or less
delay.
"""


@dataclass(frozen=True)
class ControlOptions:
    """Switches of the control law.

    Attributes:
        gravity_compensation: add g(θ) at the measured θ.
        spring_compensation: add K·θ at the measured θ.
        inertial_feedforward: add M·θ̈_ref (not in the paper; off by default); with a
            configuration-dependent model (:class:`~spine_control.core.dynamics.ExactModel`)
            the term is M(θ)·θ̈_ref + c(θ, θ̇) at the measured state.
        torque_limit_nm: symmetric actuator torque limit, N·m, finite and > 0.
        swing_damping_ratio: damping ratio added to the slowest mode of the closed loop (the
            in-phase swing), in [0, 2]; 0 = none (the paper). Not in the paper: the PD gains
            leave that mode almost undamped (ζ ≈ 0.01 with the shipped Kd; higher Kd
            destabilises the faster modes), so a disturbance or a start keeps it ringing for
            seconds. Modal damping ``D = 2ζω₁·M·φ₁φ₁ᵀ·M`` (``φ₁`` the mass-normalised slowest
            mode of ``(diag(Kp), M)``) acts on that mode only.
    """

    gravity_compensation: bool = True
    spring_compensation: bool = True
    inertial_feedforward: bool = False
    torque_limit_nm: float = DEFAULT_TORQUE_LIMIT_NM
    swing_damping_ratio: float = 0.0

    def __post_init__(self) -> None:
        ratio = self.swing_damping_ratio
        if isinstance(ratio, bool) or not isinstance(ratio, int | float) or not (
                math.isfinite(ratio) and 0.0 <= ratio <= 2.0):
            raise ValueError(f'swing_damping_ratio: must be a number in [0, 2], got {ratio!r}')
        object.__setattr__(self, 'swing_damping_ratio', float(ratio))
        limit = self.torque_limit_nm
        if isinstance(limit, bool) or not isinstance(limit, int | float):
            raise ValueError(f'torque_limit_nm: expected a number, got {limit!r}')
        if not math.isfinite(limit) or limit <= 0.0:
            raise ValueError(f'torque_limit_nm: must be finite and > 0, got {limit!r}')
        object.__setattr__(self, 'torque_limit_nm', float(limit))


@dataclass(frozen=True)
class ControlOutput:
    """One evaluation of the control law. Every array has shape (5,), is read-only, N·m.

    ``torque_unlimited = feedback + gravity + spring + feedforward`` exactly; ``torque`` is
    it clipped to ±torque_limit_nm; ``limited[k]`` is True where the clip changed joint k.
    A disabled term is all zeros.
    """

    torque: FloatArray
    torque_unlimited: FloatArray
    limited: NDArray[np.bool_]
    feedback: FloatArray
    gravity: FloatArray
    spring: FloatArray
    feedforward: FloatArray = field(repr=False)

    @property
    def any_limited(self) -> bool:
        """True when at least one joint's torque was clipped."""
        return bool(self.limited.any())


_ZEROS = (0.0,) * N_JOINTS


def _swing_vector(mass: FloatArray, gains: Gains, ratio: float) -> tuple[float, ...] | None:
    """``w`` with ``w·wᵀ = 2ζω₁·M·φ₁φ₁ᵀ·M`` for the slowest mode ``φ₁`` (``φ₁ᵀMφ₁ = 1``) of the
    stiffness ``diag(kp)`` on ``mass`` (the modal damping is rank one); ``None`` for ``ratio``
    0 or no proportional gain (no mode to damp)."""
    kp = np.asarray(gains.kp)
    if ratio == 0.0 or not np.any(kp > 0.0):
        return None
    lower = np.linalg.cholesky(mass)
    inverse = np.linalg.inv(lower)
    omega_sq, vectors = np.linalg.eigh(inverse @ np.diag(kp) @ inverse.T)
    mode = inverse.T @ vectors[:, 0]  # mass-normalised, the smallest ω²
    scale = math.sqrt(2.0 * ratio * math.sqrt(max(omega_sq[0], 0.0)))
    return tuple((scale * (mass @ mode)).tolist())


@dataclass(frozen=True)
class _ScalarTerms:
    """The model terms of :meth:`JointController.torque_into` in plain floats."""

    springs: tuple[float, ...]
    mass_rows: tuple[tuple[float, ...], ...]
    exact: ScalarExactModel | None
    gravity: Callable[[Sequence[float]], list[float]]

    @classmethod
    def of(cls, model: DynamicsModel, springs: FloatArray, mass: FloatArray) -> _ScalarTerms:
        if isinstance(model, ExactModel):
            exact = ScalarExactModel(model.params, include_top_core=model.include_top_core)
            gravity = exact.gravity
        elif isinstance(model, PaperModel):
            exact, gravity = None, _paper_gravity(model)
        else:  # any other DynamicsModel: its own (NumPy) gravity
            exact = None

            def gravity(theta: Sequence[float]) -> list[float]:
                return as_joint_vector('model.gravity', model.gravity(np.asarray(theta))).tolist()

        return cls(tuple(springs.tolist()), tuple(tuple(row) for row in mass.tolist()), exact,
                   gravity)


def _paper_gravity(model: PaperModel) -> Callable[[Sequence[float]], list[float]]:
    """Eq. (5) of ``model`` for one state in plain floats."""
    weight = model.params.module_mass_kg * model.params.gravity_mps2
    length, lc = model.params.link_length_m, model.params.com_distance_m
    arms = [weight * ((N_JOINTS - 1 - k) * length + lc) for k in range(N_JOINTS)]
    cos = math.cos

    def gravity(theta: Sequence[float]) -> list[float]:
        phi = ZERO_CONFIGURATION_OFFSET_RAD
        sigma = []
        for arm, angle in zip(arms, theta, strict=True):
            phi += angle
            sigma.append(arm * cos(phi))
        tail, out = 0.0, [0.0] * N_JOINTS
        for k in range(N_JOINTS - 1, -1, -1):
            tail += sigma[k]
            out[k] = tail
        return out

    return gravity


class JointController:
    """The paper's per-joint PD with gravity and spring compensation (Eq. 7).

    Args:
        model: any :class:`DynamicsModel`; ``gravity`` is called on every
            :meth:`compute` (when enabled), ``mass_matrix`` once here (the paper's constant-M
            approximation, Eq. 2). An :class:`~spine_control.core.dynamics.ExactModel` is
            configuration dependent: its ``mass_matrix(θ)`` and ``coriolis(θ, θ̇)`` are
            evaluated at the measured state on every :meth:`compute` for the feed-forward
            (:attr:`mass_matrix` is then M at straight pose). See
            :func:`make_dynamics_model`.
        spring_rates_nm_per_rad: torsion spring rate K of joints 1..5, N·m/rad, finite >= 0
            (e.g. ``SpineParams().spring_rates_nm_per_rad``).
        gains: PD gains; :data:`DEFAULT_GAINS` when omitted.
        options: :class:`ControlOptions`; defaults when omitted.

    Raises:
        ValueError: on bad spring rates, a mass matrix that is not finite (5, 5), or a
            ``gains`` that is not a :class:`Gains`.
    """

    def __init__(
        self,
        model: DynamicsModel,
        spring_rates_nm_per_rad: ArrayLike,
        gains: Gains = DEFAULT_GAINS,
        options: ControlOptions | None = None,
    ) -> None:
        springs = as_joint_vector('spring_rates_nm_per_rad', spring_rates_nm_per_rad)
        negative = np.flatnonzero(springs < 0.0)
        if negative.size:
            index = int(negative[0])
            raise ValueError(
                f'spring_rates_nm_per_rad[{index}] (joint {index + 1}): must be >= 0, '
                f'got {springs[index]!r}'
            )
        self._state_dependent = isinstance(model, ExactModel)
        mass = np.array(
            model.mass_matrix(np.zeros(N_JOINTS)) if self._state_dependent
            else model.mass_matrix(),
            dtype=float,
        )
        if mass.shape != (N_JOINTS, N_JOINTS) or not np.all(np.isfinite(mass)):
            raise ValueError(
                f'model.mass_matrix(): expected a finite ({N_JOINTS}, {N_JOINTS}) matrix, '
                f'got shape {mass.shape}'
            )
        self._model = model
        self._springs = _readonly(springs)
        self._mass = _readonly(mass)
        self._options = options if options is not None else ControlOptions()
        self._gains = self._check_gains(gains)
        self._scalar = _ScalarTerms.of(model, springs, mass)
        self._set_swing_damping()

    @staticmethod
    def _check_gains(gains: object) -> Gains:
        if not isinstance(gains, Gains):
            raise ValueError(f'gains: expected a Gains, got {type(gains).__name__}')
        return gains

    @property
    def gains(self) -> Gains:
        """The PD gains in use."""
        return self._gains

    @property
    def options(self) -> ControlOptions:
        """The control-law switches in use."""
        return self._options

    @property
    def model(self) -> DynamicsModel:
        """The dynamics model in use."""
        return self._model

    @property
    def state_dependent(self) -> bool:
        """True when M(θ) and c(θ, θ̇) are evaluated at every step (an ExactModel)."""
        return self._state_dependent

    @property
    def spring_rates_nm_per_rad(self) -> FloatArray:
        """Spring rates K of joints 1..5, N·m/rad (read-only)."""
        return self._springs

    @property
    def mass_matrix(self) -> FloatArray:
        """The constant mass matrix used for feed-forward, kg·m² (read-only); for a
        configuration-dependent model, M at straight pose (the feed-forward uses M(θ))."""
        return self._mass

    def set_gains(self, gains: Gains) -> None:
        """Replace the gains in place (validated first; the old gains stay on error)."""
        self._gains = self._check_gains(gains)
        self._set_swing_damping()

    def _set_swing_damping(self) -> None:
        vector = _swing_vector(self._mass, self._gains, self._options.swing_damping_ratio)
        self._swing_vector = vector
        self._swing_damping = None if vector is None else np.outer(vector, vector)

    @property
    def swing_damping(self) -> FloatArray:
        """The modal damping matrix of ``swing_damping_ratio``, N·m·s/rad, (5, 5)."""
        damping = self._swing_damping
        return _readonly(np.zeros((N_JOINTS, N_JOINTS)) if damping is None else damping.copy())

    def torque_into(
        self,
        theta: Sequence[float],
        dtheta: Sequence[float],
        theta_ref: Sequence[float],
        dtheta_ref: Sequence[float],
        ddtheta_ref: Sequence[float] | None,
        out: list[float],
    ) -> int:
        """:meth:`compute` for the control-rate hot path, in plain floats.

        Writes the limited torques, N·m, into ``out`` (a list of 5) and returns the bit mask
        of the joints whose torque was clipped (bit k = joint k + 1). Arguments are sequences
        of 5 floats in the units of :meth:`compute`; they are not checked (the node checks a
        message once, on arrival). Equal to ``compute(...).torque`` to rounding (tested),
        about 15 µs with the exact model instead of over 100 µs.
        """
        gains, options, terms = self._gains, self._options, self._scalar
        kp, kd = gains.kp, gains.kd
        total = [kp[k] * (theta_ref[k] - theta[k]) + kd[k] * (dtheta_ref[k] - dtheta[k])
                 for k in range(N_JOINTS)]
        swing = self._swing_vector
        if swing is not None:  # D = w·wᵀ: D·(θ̇_ref − θ̇) = w·(w·(θ̇_ref − θ̇))
            modal = sum(w * (r - d) for w, r, d in zip(swing, dtheta_ref, dtheta, strict=True))
            total = [value + w * modal for value, w in zip(total, swing, strict=True)]
        feedforward = options.inertial_feedforward
        if feedforward and terms.exact is not None:
            inertial, gravity = terms.exact.feedforward_and_gravity(
                theta, dtheta, ddtheta_ref if ddtheta_ref is not None else _ZEROS)
            total = [a + b for a, b in zip(total, inertial, strict=True)]
        else:
            gravity = terms.gravity(theta) if options.gravity_compensation else None
            if feedforward and ddtheta_ref is not None:
                total = [value + sum(m * a for m, a in zip(row, ddtheta_ref, strict=True))
                         for value, row in zip(total, terms.mass_rows, strict=True)]
        if options.gravity_compensation:
            total = [a + b for a, b in zip(total, gravity, strict=True)]
        if options.spring_compensation:
            springs = terms.springs
            total = [value + springs[k] * theta[k] for k, value in enumerate(total)]
        limit = options.torque_limit_nm
        limited = 0
        for k, value in enumerate(total):
            if value > limit:
                value, limited = limit, limited | 1 << k
            elif value < -limit:
                value, limited = -limit, limited | 1 << k
            out[k] = value
        return limited

    def with_gains(self, gains: Gains) -> JointController:
        """A new controller identical to this one but with ``gains``."""
        return JointController(self._model, self._springs, self._check_gains(gains), self._options)

    def with_options(self, options: ControlOptions) -> JointController:
        """A new controller identical to this one but with ``options``."""
        return JointController(self._model, self._springs, self._gains, options)

    def compute(
        self,
        theta: ArrayLike,
        dtheta: ArrayLike,
        theta_ref: ArrayLike,
        dtheta_ref: ArrayLike,
        ddtheta_ref: ArrayLike | None = None,
    ) -> ControlOutput:
        """Evaluate Eq. 7 (plus the optional feed-forward) once.

        Args:
            theta: measured joint deviations from straight, rad, (5,).
            dtheta: measured joint rates, rad/s, (5,).
            theta_ref: reference positions, rad, (5,).
            dtheta_ref: reference rates, rad/s, (5,).
            ddtheta_ref: reference accelerations, rad/s², (5,); used only by the inertial
                feed-forward, where ``None`` counts as zero acceleration.

        Raises:
            ValueError: naming the argument (and joint) that is not 5 finite numbers, or
                ``model.gravity`` if the model returns something else.
        """
        theta_v = as_joint_vector('theta', theta)
        dtheta_v = as_joint_vector('dtheta', dtheta)
        theta_ref_v = as_joint_vector('theta_ref', theta_ref)
        dtheta_ref_v = as_joint_vector('dtheta_ref', dtheta_ref)
        ddtheta_ref_v = (
            as_joint_vector('ddtheta_ref', ddtheta_ref) if ddtheta_ref is not None else None
        )
        options = self._options
        gains = self._gains

        feedback = gains.kp_array * (theta_ref_v - theta_v) + gains.kd_array * (
            dtheta_ref_v - dtheta_v
        )
        if self._swing_damping is not None:
            feedback = feedback + self._swing_damping @ (dtheta_ref_v - dtheta_v)
        zeros = np.zeros(N_JOINTS)
        gravity = (
            as_joint_vector('model.gravity', self._model.gravity(theta_v))
            if options.gravity_compensation
            else zeros.copy()
        )
        spring = self._springs * theta_v if options.spring_compensation else zeros.copy()
        if options.inertial_feedforward and self._state_dependent:
            model = self._model
            feedforward = np.asarray(model.coriolis(theta_v, dtheta_v), dtype=float)
            if ddtheta_ref_v is not None:
                feedforward = model.mass_matrix(theta_v) @ ddtheta_ref_v + feedforward
        elif options.inertial_feedforward and ddtheta_ref_v is not None:
            feedforward = self._mass @ ddtheta_ref_v
        else:
            feedforward = zeros.copy()

        unlimited = feedback + gravity + spring + feedforward
        limit = options.torque_limit_nm
        torque = np.clip(unlimited, -limit, limit)
        return ControlOutput(
            torque=_readonly(torque),
            torque_unlimited=_readonly(unlimited),
            limited=_readonly(np.abs(unlimited) > limit),
            feedback=_readonly(feedback),
            gravity=_readonly(gravity),
            spring=_readonly(spring),
            feedforward=_readonly(feedforward),
        )
