"""Delay compensation: the state a command computed now will act on, ROS-free.

A command computed from the state measured at ``t_s`` acts on the spine only from
``t_s + L``, the loop latency (the controller, the allocator, the transport and the plant's
or MCU's next step). :class:`DelayCompensator` therefore estimates the state at ``t_s``
with a model-based α-β observer and integrates the exact chain (the controller's model, with
the top I-core) from it over the commands still in flight, each acting from its state's
stamp + ``L``, to the state predicted for ``t_s + L``.

Model: ``M(θ)θ̈ + c(θ, θ̇) + g(θ) = τ_coils(θ, i) − K·θ − b·θ̇`` (springs of Table I, the pin
damping ``b`` of the model file), semi-implicit Euler with sub-steps of at most
``substep_s``, compiled (:mod:`spine_control.core.kernels`). The actuator torque is the full
torque map at the *predicted* angle, ``τ = τ₁(θ, i₁) + τ₂(θ, i₂)``, for the currents the
allocator makes of each command; the currents follow their set-points as the MCU's loops
make them (a rise within :data:`CURRENT_RISE_TIME_CONSTANT_S`, a fall with the coil's
``L(θ)/R`` decay of :class:`~spine_control.core.reluctance.ReluctanceModel`). Why each of
these is needed, with the measurements: docs/control.md, "Why the prediction is built this
way".
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from spine_control.core import kernels
from spine_control.core.actuator import TorqueMap, scalar_unit_current_torques
from spine_control.core.allocation import allocate_currents
from spine_control.core.control import MAX_HORIZON_S
from spine_control.core.params import N_COILS, N_JOINTS, SpineParams
from spine_control.core.reluctance import ReluctanceModel

DEFAULT_SUBSTEP_S = 5e-4
"""Longest integration sub-step of the prediction, s."""

MAX_GAP_S = 0.05
"""States further apart than this (or not after the last one) restart the observer from the
measurement (a stall, a restarted plant), s; a shorter gap (missed states) is bridged by the
model, in whole periods."""

DEFAULT_POSITION_GAIN = 0.5
"""Observer: share of the position innovation taken per millisecond (α of an α-β filter;
per sample of period ``T`` the share is ``1 − (1 − α)^(T / 1 ms)``: 0.75 at 500 Hz, 0.94 at
250 Hz)."""

OBSERVER_GAIN_PERIOD_S = 1e-3
"""The sample period :data:`DEFAULT_POSITION_GAIN` (and ``position_gain``) is given for, s."""

DEFAULT_VELOCITY_GAIN = 0.03
"""Observer: velocity correction per sample, as β·innovation / elapsed time. Kept small: the
correction passes the encoder's noise (≈ 1e-4 rad rms) into the velocity, which the
prediction multiplies by the latency; through the emulated serial path at 20 ms ± 1 ms,
β = 0.1 let bursts of the upper joints' 40 Hz mode reach 3.8 deg and once the stop (π/3
wave, 1 kHz), β = 0.03 kept them ≤ 3.2 deg (docs/control.md)."""

CURRENT_RISE_TIME_CONSTANT_S = 1.0 / (2.0 * math.pi * 500.0)
"""A coil current's rise toward a higher set-point, s: first order at the current loop's
bandwidth. ESTIMATE: the MCU's PI gains are not published; 500 Hz is the bandwidth of the
default (pole-zero cancelling) gains the plant model and the bridge's CONFIG use."""

_CAPACITY = 512
"""Commands kept (the newest); a full buffer drops its older half."""


class DelayCompensator:
    """Observer + prediction over the latency + the allocator's Eq. 6 (module docstring).

    Every loop period: :meth:`predict` with the measured state, compute the command at the
    predicted state (its reference taken ``horizon`` after the state's stamp), then
    :meth:`commit` the command: it is allocated exactly as the allocator will (Eq. 6 at the
    predicted angle) and its currents recorded as in flight from its state's stamp.

    Args:
        params: the spine model (springs, pin damping, chain with the top I-core).
        torque_map: the actuator map (the allocator's).
        current_limit_a: the allocator's current limit, A.
        torque_limit_nm: the allocator's torque limit, N·m.
        position_gain: α, share of the position innovation per millisecond, in (0, 1].
        velocity_gain: β, in [0, 1].
        substep_s: longest integration sub-step, s, > 0.
        coil_model: the coils' ``L(θ)`` and ``R`` for the currents' decay (default: the
            :class:`~spine_control.core.reluctance.ReluctanceModel` estimates the plant uses).

    Raises:
        ValueError: naming a gain or ``substep_s`` out of range.
    """

    def __init__(
        self,
        params: SpineParams,
        torque_map: TorqueMap,
        *,
        current_limit_a: float = 3.0,
        torque_limit_nm: float = 1.5,
        position_gain: float = DEFAULT_POSITION_GAIN,
        velocity_gain: float = DEFAULT_VELOCITY_GAIN,
        substep_s: float = DEFAULT_SUBSTEP_S,
        coil_model: ReluctanceModel | None = None,
    ) -> None:
        if not 0.0 < position_gain <= 1.0:
            raise ValueError(f'position_gain: must be in (0, 1], got {position_gain!r}')
        if not 0.0 <= velocity_gain <= 1.0:
            raise ValueError(f'velocity_gain: must be in [0, 1], got {velocity_gain!r}')
        if not (math.isfinite(substep_s) and substep_s > 0.0):
            raise ValueError(f'substep_s: must be finite and > 0, got {substep_s!r}')
        self._chain = kernels.pack_chain(params)
        self._torque_map = kernels.pack_torque_map(torque_map)
        self._springs = np.array(params.spring_rates_nm_per_rad, dtype=float)
        self._damping = float(params.pin_damping_nms_per_rad)
        self._coil_model = kernels.pack_coil_model(
            coil_model if coil_model is not None else ReluctanceModel(),
            CURRENT_RISE_TIME_CONSTANT_S)
        self._coils = np.zeros(N_COILS)  # the coil currents at the estimate's stamp, A
        self._predicted_coils = np.zeros(N_COILS)
        self._substep_s = float(substep_s)
        self._curves = scalar_unit_current_torques(torque_map)
        self._current_limit_a = float(current_limit_a)
        self._torque_limit_nm = float(torque_limit_nm)
        self._alpha = float(position_gain)
        self._beta = float(velocity_gain)
        self._stamps = np.zeros(_CAPACITY)
        self._commands = np.zeros((_CAPACITY, N_COILS))
        self._count = 0
        self._position = np.zeros(N_JOINTS)
        self._velocity = np.zeros(N_JOINTS)
        self._predicted_position = np.zeros(N_JOINTS)
        self._predicted_velocity = np.zeros(N_JOINTS)
        self._estimate_stamp_s: float | None = None
        self._latency_s = 0.0
        self._currents = [0.0] * N_COILS
        self.restarts = 0
        """Times the observer started from a measurement (the first state included)."""
        kernels.warm_up()

    @property
    def currents(self) -> list[float]:
        """The coil currents (A, wire layout) of the last committed command."""
        return self._currents

    @property
    def in_flight(self) -> int:
        """Commands recorded (the newest of them are the ones still in flight)."""
        return self._count

    def reset(self) -> None:
        """Forget the estimate and the recorded commands (after a stop: none is acting)."""
        self._estimate_stamp_s = None
        self._count = 0
        self._coils[:] = 0.0

    def predict(
        self,
        stamp_s: float,
        theta: Sequence[float],
        dtheta: Sequence[float],
        period_s: float,
        latency_s: float,
    ) -> tuple[list[float], list[float], float]:
        """Estimate the state at ``stamp_s`` from the measurement, predict it over the
        latency.

        Args:
            stamp_s: the measured state's stamp, s.
            theta: measured positions, rad (5).
            dtheta: measured velocities, rad/s (5); used only to start the observer.
            period_s: the loop period, s, > 0.
            latency_s: state → application latency, s, >= 0; rounded to whole periods
                (the plant applies a command at a step), clamped to :data:`MAX_HORIZON_S`.

        Returns:
            Predicted positions (rad) and velocities (rad/s), and the horizon (s, whole
            periods) they are predicted for: the command's reference is the one at
            ``stamp_s + horizon``. A horizon of 0 returns the observer's estimate.
        """
        horizon = round(min(max(latency_s, 0.0), MAX_HORIZON_S) / period_s) * period_s
        substeps = max(1, math.ceil(period_s / self._substep_s - 1e-9))
        position, velocity = self._position, self._velocity
        previous = self._estimate_stamp_s
        elapsed = stamp_s - previous if previous is not None else math.inf
        if not 0.0 < elapsed <= MAX_GAP_S:
            position[:] = theta
            velocity[:] = dtheta
            self.restarts += 1
        else:
            # Whole periods, at least one: a host stamps serial STATEs when it reads them,
            # and two read together come stamped a fraction of a period apart.
            elapsed = max(1, round(elapsed / period_s)) * period_s
            kernels.integrate(self._chain, self._torque_map, self._springs, self._damping,
                              self._coil_model, position, velocity, self._coils, previous,
                              elapsed, period_s, substeps, self._latency_s, self._stamps,
                              self._commands, self._count)
            # α is the share per millisecond: the same correction time constant at every
            # rate (at 250 Hz α = 0.5 per sample let the π/3 wave at 20 ms grow into the stops).
            alpha = 1.0 - (1.0 - self._alpha) ** (period_s / OBSERVER_GAIN_PERIOD_S)
            beta = self._beta / elapsed
            for joint in range(N_JOINTS):
                innovation = theta[joint] - position[joint]
                position[joint] += alpha * innovation
                velocity[joint] += beta * innovation
        self._estimate_stamp_s = stamp_s
        self._latency_s = horizon
        predicted_position, predicted_velocity = self._predicted_position, self._predicted_velocity
        predicted_position[:] = position
        predicted_velocity[:] = velocity
        if horizon > 0.0:
            predicted_coils = self._predicted_coils
            predicted_coils[:] = self._coils
            kernels.integrate(self._chain, self._torque_map, self._springs, self._damping,
                              self._coil_model, predicted_position, predicted_velocity,
                              predicted_coils, stamp_s, horizon, period_s, substeps, horizon,
                              self._stamps, self._commands, self._count)
        return predicted_position.tolist(), predicted_velocity.tolist(), horizon

    def commit(self, stamp_s: float, torque: Sequence[float],
               angle: Sequence[float]) -> list[float]:
        """Allocate the command ``torque`` (N·m) at ``angle`` (rad) as the allocator does
        and record its currents as acting from ``stamp_s`` + latency; returns the currents
        (A, wire layout)."""
        allocate_currents(torque, angle, self._curves, self._currents,
                          current_limit_a=self._current_limit_a,
                          torque_limit_nm=self._torque_limit_nm)
        if self._count and stamp_s <= self._stamps[self._count - 1]:
            self._count = 0  # time went back (a restarted plant): the old commands are void
        if self._count == _CAPACITY:
            half = _CAPACITY // 2
            self._stamps[:half] = self._stamps[half:]
            self._commands[:half] = self._commands[half:]
            self._count = half
        self._stamps[self._count] = stamp_s
        self._commands[self._count] = self._currents
        self._count += 1
        return self._currents
