"""State prediction over the loop latency (delay compensation), ROS-free.

A command computed from the state measured at ``t_s`` acts on the spine only from
``t_s + L``, the loop latency (the controller, the allocator, the transport and the plant's
or MCU's next step). The joint controller therefore controls the state *predicted* for
``t_s + L``: :class:`StatePredictor` integrates the exact chain model (the same
:class:`~spine_control.core.dynamics.ScalarExactModel` the controller uses, so one model for
controller and prediction) from the measured state over the commands still in flight, the
ones sent during the last ``L``, each held for one loop period as the plant holds it.

The actuator torque of an in-flight command is evaluated at the *predicted* angle from the
full torque map, ``τ = τ₁(θ, i₁) + τ₂(θ, i₂)`` for the currents the allocator makes of it:
the coil torque grows steeply as the airgap closes (``d ln τ / dθ`` ≈ 27 /rad at 3 deg with
the default map), a negative stiffness that exceeds the spring at the swing's peaks and that
only an allocation at the right angle cancels. That is why the controller sends the predicted
angle with its torque (``joint_torque_command`` position) for the allocator's look-up, and
why delaying that angle, not the PD gains, limits the latency a loop without prediction
tolerates (``docs/control.md``).

Model: ``M(θ)θ̈ + c(θ, θ̇) + g(θ) = τ_coils(θ, i) − K·θ − b·θ̇`` (springs of Table I, the
pin damping ``b`` of the model file), semi-implicit Euler with sub-steps of at most
``substep_s``. The damping matters more than its size suggests: without it the prediction of
the lightly damped upper-joint modes over 10 ms overshoots, and the π/3 wave at 10 ms latency
fails (6-136 % RMS error instead of 1-3 %; half or twice the damping: 1-3.3 %). The coil currents are taken as their set-points (the current loops are ≈ 500 Hz;
their slower turn-off, the coil's L/R decay, is not modelled: measured to change the tracking
error by < 0.1 percentage points at 1 kHz).

Cost: one ``forward_dynamics`` (≈ 14 µs) and five map look-ups per sub-step, i.e. ≈ 20 µs per
millisecond of latency at the default 1 ms sub-step.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

from spine_control.core.actuator import (
    TorqueMap,
    scalar_coil_torques,
    scalar_unit_current_torques,
)
from spine_control.core.allocation import allocate_currents
from spine_control.core.dynamics import ScalarExactModel
from spine_control.core.params import N_JOINTS, SpineParams

DEFAULT_SUBSTEP_S = 1e-3
"""Longest integration sub-step of the prediction, s."""

MAX_HORIZON_S = 0.1
"""Longest latency the predictor accepts, s (a longer one is clamped to it)."""


class StatePredictor:
    """Predicts the joint state at the time a new command takes effect.

    Args:
        params: the spine model (springs, pin damping, chain; the chain includes the top
            I-core).
        torque_map: the actuator map the allocator and the plant use.
        substep_s: longest integration sub-step, s, > 0.

    Usage, once per control step: ``predict(theta, dtheta, period_s, horizon_s)``, compute
    the command at the predicted state, then :meth:`record` the currents it allocates to.
    """

    def __init__(
        self,
        params: SpineParams,
        torque_map: TorqueMap,
        *,
        substep_s: float = DEFAULT_SUBSTEP_S,
    ) -> None:
        if not (math.isfinite(substep_s) and substep_s > 0.0):
            raise ValueError(f'substep_s: must be finite and > 0, got {substep_s!r}')
        self._damping = float(params.pin_damping_nms_per_rad)
        self._model = ScalarExactModel(params, include_top_core=True)
        self._springs = tuple(float(value) for value in params.spring_rates_nm_per_rad)
        self._coil1, self._coil2 = scalar_coil_torques(torque_map)
        self._substep_s = float(substep_s)
        self._in_flight: deque[tuple[float, ...]] = deque(
            maxlen=math.ceil(MAX_HORIZON_S / 1e-4))

    @property
    def in_flight(self) -> int:
        """Commands recorded (the newest are the ones still in flight)."""
        return len(self._in_flight)

    def clear(self) -> None:
        """Forget the recorded commands (after a stop: nothing is in flight any more)."""
        self._in_flight.clear()

    def record(self, currents: Sequence[float]) -> None:
        """The 10 coil set-points (A, wire layout ``[j1c1, j1c2, …]``) of the command just
        sent; it is in flight until the latency has passed."""
        self._in_flight.append(tuple(currents))

    def coil_torques(self, theta: Sequence[float], currents: Sequence[float]) -> list[float]:
        """Net coil torque per joint, N·m, at angles ``theta`` (rad) for 10 currents (A)."""
        coil1, coil2 = self._coil1, self._coil2
        out = [0.0] * N_JOINTS
        for joint in range(N_JOINTS):
            torque = 0.0
            current = currents[2 * joint]
            if current > 0.0:
                torque += coil1(theta[joint], current)
            current = currents[2 * joint + 1]
            if current > 0.0:
                torque += coil2(theta[joint], current)
            out[joint] = torque
        return out

    def predict(
        self,
        theta: Sequence[float],
        dtheta: Sequence[float],
        period_s: float,
        horizon_s: float,
    ) -> tuple[list[float], list[float]]:
        """The state (rad, rad/s) ``horizon_s`` after the measured ``theta``, ``dtheta``.

        The horizon is rounded to whole loop periods ``period_s`` (the plant applies a
        command at its next step); each of the newest that many recorded commands acts for
        one period, oldest first (fewer recorded: the missing ones count as zero current).
        A horizon below half a period returns the measured state.
        """
        steps = min(round(min(horizon_s, MAX_HORIZON_S) / period_s), len(self._in_flight))
        position = list(theta)
        velocity = list(dtheta)
        start = len(self._in_flight) - steps
        for index in range(start, start + steps):
            self.advance(position, velocity, self._in_flight[index], period_s)
        return position, velocity

    def applied(self, horizon_s: float, period_s: float) -> tuple[float, ...] | None:
        """The recorded command that acted during the last period, for a latency of
        ``horizon_s``: the one before the commands still in flight (``None`` if unknown)."""
        steps = round(min(horizon_s, MAX_HORIZON_S) / period_s)
        index = len(self._in_flight) - steps - 1
        return self._in_flight[index] if index >= 0 else None

    def advance(
        self,
        position: list[float],
        velocity: list[float],
        currents: Sequence[float],
        period_s: float,
    ) -> None:
        """Integrate the model in place over one period ``period_s`` with the coil currents
        ``currents`` (A, wire layout) held."""
        substeps = max(1, math.ceil(period_s / self._substep_s - 1e-9))
        dt = period_s / substeps
        springs, damping = self._springs, self._damping
        forward = self._model.forward_dynamics
        for _ in range(substeps):
            torque = self.coil_torques(position, currents)
            for joint in range(N_JOINTS):
                torque[joint] -= springs[joint] * position[joint] + damping * velocity[joint]
            acceleration = forward(position, velocity, torque)
            for joint in range(N_JOINTS):
                velocity[joint] += acceleration[joint] * dt
                position[joint] += velocity[joint] * dt


DEFAULT_POSITION_GAIN = 0.5
"""Observer: share of the position innovation taken per sample (α of an α-β filter)."""

DEFAULT_VELOCITY_GAIN = 0.1
"""Observer: velocity correction per sample, as β·innovation / period."""

GAP_TOLERANCE = 0.5
"""A state whose stamp is not one period (± this share of it) after the last restarts the
observer from the measurement (a skipped sample, a stall, a restarted plant)."""


class DelayCompensator:
    """The state a command computed now will act on: observer + :class:`StatePredictor`.

    Every loop period: :meth:`predict` with the measured state, compute the command at the
    predicted state (reference taken ``horizon`` after the state's stamp), then
    :meth:`commit` the command, which allocates it exactly as the allocator will (Eq. 6 at
    the predicted angle) and records the currents as in flight.

    The estimate of the state at the stamp comes from a model-based α-β observer rather than
    from the measured velocity: the model advanced by the command that acted over the last
    period, corrected by ``position_gain`` (α) and ``velocity_gain`` (β / period) of the
    measured position's innovation. The encoder velocity is a low-pass filtered difference
    (100 Hz in the plant model, on the MCU alike), 1.6 ms late; started from it, predictions
    of the upper joints' 20-50 Hz modes over 10 ms were wrong enough that the π/3 wave failed
    at 250 and 500 Hz (15-165 % RMS error); with the observer 1.2-2.5 %.

    Args:
        params: the spine model.
        torque_map: the actuator map (the allocator's).
        current_limit_a: the allocator's current limit, A.
        torque_limit_nm: the allocator's torque limit, N·m.
        position_gain: α, in (0, 1].
        velocity_gain: β, in [0, 1].
        substep_s: longest integration sub-step, s.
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
    ) -> None:
        if not 0.0 < position_gain <= 1.0:
            raise ValueError(f'position_gain: must be in (0, 1], got {position_gain!r}')
        if not 0.0 <= velocity_gain <= 1.0:
            raise ValueError(f'velocity_gain: must be in [0, 1], got {velocity_gain!r}')
        self._predictor = StatePredictor(params, torque_map, substep_s=substep_s)
        self._curves = scalar_unit_current_torques(torque_map)
        self._current_limit_a = float(current_limit_a)
        self._torque_limit_nm = float(torque_limit_nm)
        self._alpha = float(position_gain)
        self._beta = float(velocity_gain)
        self._position: list[float] | None = None
        self._velocity: list[float] = [0.0] * N_JOINTS
        self._stamp_s = 0.0
        self._horizon_s = 0.0
        self._currents = [0.0] * (2 * N_JOINTS)
        self.restarts = 0
        """Times the observer restarted from a measurement (the first state included)."""

    @property
    def currents(self) -> list[float]:
        """The coil currents (A, wire layout) of the last committed command."""
        return self._currents

    def reset(self) -> None:
        """Forget the estimate and the commands in flight (after a stop: none is acting)."""
        self._position = None
        self._predictor.clear()

    def predict(
        self,
        stamp_s: float,
        theta: Sequence[float],
        dtheta: Sequence[float],
        period_s: float,
        latency_s: float,
    ) -> tuple[list[float], list[float], float]:
        """Estimate the state at ``stamp_s`` from the measurement and predict it over the
        latency.

        Args:
            stamp_s: the measured state's stamp, s.
            theta: measured positions, rad.
            dtheta: measured velocities, rad/s (used only to start the observer).
            period_s: the loop period, s, > 0.
            latency_s: state → application latency, s, >= 0; rounded to whole periods.

        Returns:
            Predicted positions (rad) and velocities (rad/s), and the horizon (s, whole
            periods) they are predicted for: the reference goes with ``stamp_s + horizon``.
        """
        predictor = self._predictor
        horizon = round(min(latency_s, MAX_HORIZON_S) / period_s) * period_s
        gap = stamp_s - self._stamp_s
        if self._position is None or abs(gap - period_s) > GAP_TOLERANCE * period_s:
            self._position, self._velocity = list(theta), list(dtheta)
            self.restarts += 1
        else:
            applied = predictor.applied(self._horizon_s, period_s)
            position, velocity = self._position, self._velocity
            if applied is not None:
                predictor.advance(position, velocity, applied, period_s)
            alpha, beta = self._alpha, self._beta / period_s
            for joint in range(N_JOINTS):
                innovation = theta[joint] - position[joint]
                position[joint] += alpha * innovation
                velocity[joint] += beta * innovation
        self._stamp_s = stamp_s
        self._horizon_s = horizon
        predicted = predictor.predict(self._position, self._velocity, period_s, horizon)
        return predicted[0], predicted[1], horizon

    def commit(self, torque: Sequence[float], angle: Sequence[float]) -> list[float]:
        """Allocate the command ``torque`` (N·m) at ``angle`` (rad) as the allocator does and
        record its currents as in flight; returns them (A, wire layout)."""
        allocate_currents(torque, angle, self._curves, self._currents,
                          current_limit_a=self._current_limit_a,
                          torque_limit_nm=self._torque_limit_nm)
        self._predictor.record(self._currents)
        return self._currents
