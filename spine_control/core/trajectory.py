"""Reference trajectories for joints 1..5, ROS-free.

Every generator implements :class:`Trajectory`: ``sample(t)`` returns a
:class:`TrajectoryPoint` (positions rad, velocities rad/s, accelerations rad/s², each (5,),
angles as deviations from straight), ``end_time`` (s, or ``None`` while it runs until
stopped) and ``is_finished(t)`` (``t >= end_time``). Times are absolute seconds on the
caller's clock (ROS time in the nodes).

Sampling contract (all generators, tested):

- before ``start_time``: the start state is held — start positions, zero velocity and
  acceleration;
- from ``start_time`` to ``end_time``: the motion, continuous in position and velocity
  (WaveMotion and SetpointMove are C², with zero velocity and acceleration at both ends);
- at a waypoint's time (``start_time + time_from_start``): exactly that waypoint's
  positions (and velocities/accelerations where given); segments are half-open
  [t_i, t_{i+1});
- at and after ``end_time``: the final positions held with zero velocity and acceleration.

Sampled positions never leave ±``position_limit_rad`` (default the ±4.5 deg joint range):
inputs beyond it are refused with :class:`~spine_control.core.errors.TrajectoryError`, and
each generator is built so that it cannot overshoot (WaveMotion blends convexly; SetpointMove
and waypoint splines are checked on a fine grid).

Wave convention: joint k (k = 1..5, bottom to top) follows
``A·sin(2π·f·(t − t0) − (k − 1)·φ)``. φ = 0 is the in-phase swing; φ > 0 (the paper's π/3)
makes each joint lag the one below it, so joint 1 leads and the wave travels up the spine.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from spine_control.core.errors import TrajectoryError
from spine_control.core.params import N_JOINTS
from spine_control.core.splines import evaluate_quintic, quintic_coefficients, smoothstep
from spine_control.core.trajectory_checks import (
    RANGE_TOLERANCE_RAD,
    check_number,
    check_polynomial_range,
    check_position_limit,
    check_range,
    check_vector,
)

FloatArray = NDArray[np.float64]

DEFAULT_POSITION_LIMIT_RAD = math.radians(4.5)
"""Mechanical joint range of the paper (±4.5 deg), rad."""

DEFAULT_MAX_FREQUENCY_HZ = 2.0
"""Highest wave frequency accepted by default, Hz (the paper's simulated 2 Hz motions)."""

DEFAULT_MAX_VELOCITY_RAD_S = 0.2
"""Peak joint speed of a SetpointMove whose duration is derived, rad/s (≈ 11.5 deg/s)."""

DEFAULT_MAX_DECELERATION_RAD_S2 = 2.0
"""Deceleration that sizes a stop, rad/s² (about the 3 deg / 1 Hz swing's peak)."""

MIN_MOVE_DURATION_S = 0.05
"""Shortest derived SetpointMove / stop, s."""

@dataclass(frozen=True)
class TrajectoryPoint:
    """Reference state of joints 1..5 at one instant (read-only arrays of shape (5,)).

    Attributes:
        positions: rad, deviations from straight.
        velocities: rad/s.
        accelerations: rad/s².
    """

    positions: FloatArray
    velocities: FloatArray
    accelerations: FloatArray

    def __post_init__(self) -> None:
        for name in ('positions', 'velocities', 'accelerations'):
            array = check_vector(name, getattr(self, name))
            array.setflags(write=False)
            object.__setattr__(self, name, array)

    @classmethod
    def at_rest(cls, positions: ArrayLike) -> TrajectoryPoint:
        """``positions`` with zero velocity and acceleration."""
        return cls(np.asarray(positions, float), np.zeros(N_JOINTS), np.zeros(N_JOINTS))


class Trajectory(ABC):
    """Common interface of the reference generators."""

    @abstractmethod
    def sample(self, t: float) -> TrajectoryPoint:
        """Reference at absolute time ``t`` (s); defined for every finite ``t``."""

    @property
    @abstractmethod
    def end_time(self) -> float | None:
        """Time (s) from which the final state is held, or ``None`` if open-ended."""

    def is_finished(self, t: float) -> bool:
        """True at and after :attr:`end_time`."""
        end = self.end_time
        return end is not None and t >= end


# ----------------------------------------------------------------------------- motions


class WaveMotion(Trajectory):
    """Sinusoidal undulation started and stopped smoothly from rest.

    Joint k (k = 1..5) follows ``A·sin(2π f (t − t0) − (k − 1)·φ)`` times a C² envelope.
    Positions are ``(1 − u)·p0 + u·d·carrier`` where u (ramp-up) and d (ramp-down) are quintic
    smoothsteps over ``ramp_time``; both are convex weights, so |position| ≤ max(|p0|, A) and
    position, velocity and acceleration are continuous everywhere. The wave starts at ``p0``
    (``start_positions``, at rest) and ends straight (zero) at rest.

    Args:
        amplitude_rad: A, rad, in [0, position_limit_rad]. 0 just blends p0 to straight.
        frequency_hz: f, Hz, in (0, max_frequency_hz].
        phase_shift_rad: φ, rad, finite; 0 in-phase swing, π/3 the paper's phase shift.
        cycles: carrier periods from ``start_time`` to the end, >= 0 (may be fractional);
            0 runs until :meth:`stop`. The ramps lie inside these periods.
        start_time: t0, s.
        start_positions: p0, rad, (5,), within range; zeros when omitted.
        ramp_time: envelope ramp duration, s, > 0; one period (1/f) when omitted. For a
            finite motion shorter than two ramps it is shortened to half the motion.
        position_limit_rad: joint range, rad, > 0.
        max_frequency_hz: highest accepted frequency, Hz, > 0.

    Raises:
        TrajectoryError: naming the field for any invalid argument.
    """

    def __init__(
        self,
        amplitude_rad: float,
        frequency_hz: float,
        phase_shift_rad: float = 0.0,
        cycles: float = 0.0,
        start_time: float = 0.0,
        start_positions: ArrayLike | None = None,
        *,
        ramp_time: float | None = None,
        position_limit_rad: float = DEFAULT_POSITION_LIMIT_RAD,
        max_frequency_hz: float = DEFAULT_MAX_FREQUENCY_HZ,
    ) -> None:
        limit = check_position_limit(position_limit_rad)
        max_f = check_number('max_frequency_hz', max_frequency_hz, minimum=0.0, strict=True)
        amplitude = check_number('amplitude_rad', amplitude_rad, minimum=0.0)
        if amplitude > limit + RANGE_TOLERANCE_RAD:
            raise TrajectoryError(
                f'amplitude_rad: {math.degrees(amplitude):.3f} deg is beyond the joint range '
                f'±{math.degrees(limit):.3f} deg'
            )
        frequency = check_number('frequency_hz', frequency_hz, minimum=0.0, strict=True)
        if frequency > max_f:
            raise TrajectoryError(f'frequency_hz: must be <= {max_f} Hz, got {frequency!r}')
        self._phase = check_number('phase_shift_rad', phase_shift_rad)
        cycles_v = check_number('cycles', cycles, minimum=0.0)
        self._t0 = check_number('start_time', start_time)
        p0 = (
            np.zeros(N_JOINTS)
            if start_positions is None
            else check_vector('start_positions', start_positions)
        )
        check_range('start_positions', p0, limit)
        ramp = (
            1.0 / frequency
            if ramp_time is None
            else check_number('ramp_time', ramp_time, minimum=0.0, strict=True)
        )
        if cycles_v > 0.0:
            ramp = min(ramp, 0.5 * cycles_v / frequency)

        self._amplitude = amplitude
        self._frequency = frequency
        self._omega = 2.0 * math.pi * frequency
        self._cycles = cycles_v
        self._p0 = p0
        self._ramp = ramp
        self._lags = np.arange(N_JOINTS) * self._phase
        self._cancelled = False
        self._down_start: float | None = (
            self._t0 + cycles_v / frequency - ramp if cycles_v > 0.0 else None
        )

    @property
    def amplitude_rad(self) -> float:
        """A, rad."""
        return self._amplitude

    @property
    def frequency_hz(self) -> float:
        """f, Hz."""
        return self._frequency

    @property
    def phase_shift_rad(self) -> float:
        """φ, rad (joint k lags joint 1 by (k − 1)·φ)."""
        return self._phase

    @property
    def cycles(self) -> float:
        """Requested number of carrier periods (0 = until stopped)."""
        return self._cycles

    @property
    def start_time(self) -> float:
        """t0, s."""
        return self._t0

    @property
    def ramp_time(self) -> float:
        """Effective envelope ramp duration, s."""
        return self._ramp

    @property
    def end_time(self) -> float | None:
        if self._cancelled:
            return self._t0
        if self._down_start is None:
            return None
        return max(self._down_start, self._t0) + self._ramp

    def stop(self, t: float) -> float:
        """Request a smooth stop that begins at time ``t`` (s); returns the new end time.

        The envelope ramps down over ``ramp_time`` from ``t``; a stop later than an already
        scheduled ramp-down changes nothing. A stop at or before ``start_time`` cancels the
        motion: the start positions are held. ``t`` should not precede the last sampled time,
        or the reference already sent would jump.
        """
        t = check_number('t', t)
        if t <= self._t0:
            self._cancelled = True
        elif self._down_start is None or t < self._down_start:
            self._down_start = t
        end = self.end_time
        assert end is not None
        return end

    def sample(self, t: float) -> TrajectoryPoint:
        if self._cancelled or t <= self._t0:
            return TrajectoryPoint.at_rest(self._p0)
        tau = t - self._t0
        r = self._ramp
        u, du, ddu = smoothstep(tau / r)
        du, ddu = du / r, ddu / (r * r)
        if self._down_start is None:
            d, dd, ddd = 1.0, 0.0, 0.0
        else:
            s, ds, dds = smoothstep((t - self._down_start) / r)
            d, dd, ddd = 1.0 - s, -ds / r, -dds / (r * r)
        envelope = u * d
        d_envelope = du * d + u * dd
        dd_envelope = ddu * d + 2.0 * du * dd + u * ddd

        angle = self._omega * tau - self._lags
        carrier = self._amplitude * np.sin(angle)
        d_carrier = self._amplitude * self._omega * np.cos(angle)
        dd_carrier = -self._omega**2 * carrier

        positions = (1.0 - u) * self._p0 + envelope * carrier
        velocities = -du * self._p0 + d_envelope * carrier + envelope * d_carrier
        accelerations = (
            -ddu * self._p0
            + dd_envelope * carrier
            + 2.0 * d_envelope * d_carrier
            + envelope * dd_carrier
        )
        return TrajectoryPoint(positions, velocities, accelerations)


class SetpointMove(Trajectory):
    """Quintic move from a (possibly moving) start state to target positions, then hold.

    The profile matches the start positions and velocities with zero start acceleration and
    arrives with zero velocity and acceleration at ``start_time + duration``.

    Args:
        start_positions: rad, (5,), within range.
        start_velocities: rad/s, (5,).
        target_positions: rad, (5,), within range.
        start_time: s.
        duration: s, > 0; when omitted, the shortest duration (>= MIN_MOVE_DURATION_S) whose
            rest-to-rest peak speed 1.875·|Δ|/T stays within ``max_velocity``.
        max_velocity: rad/s, > 0 (only used to derive the duration).
        position_limit_rad: joint range, rad, > 0.

    Raises:
        TrajectoryError: naming the field for invalid input, or ``target_positions`` when the
            profile (e.g. because of a large start velocity) would leave the joint range.
    """

    def __init__(
        self,
        start_positions: ArrayLike,
        start_velocities: ArrayLike,
        target_positions: ArrayLike,
        start_time: float,
        duration: float | None = None,
        max_velocity: float = DEFAULT_MAX_VELOCITY_RAD_S,
        *,
        position_limit_rad: float = DEFAULT_POSITION_LIMIT_RAD,
    ) -> None:
        limit = check_position_limit(position_limit_rad)
        p0 = check_vector('start_positions', start_positions)
        v0 = check_vector('start_velocities', start_velocities)
        p1 = check_vector('target_positions', target_positions)
        check_range('start_positions', p0, limit)
        check_range('target_positions', p1, limit)
        self._t0 = check_number('start_time', start_time)
        v_max = check_number('max_velocity', max_velocity, minimum=0.0, strict=True)
        if duration is None:
            # 1.875 = peak of the quintic smoothstep's derivative.
            duration = max(MIN_MOVE_DURATION_S, 1.875 * float(np.max(np.abs(p1 - p0))) / v_max)
        self._duration = check_number('duration', duration, minimum=0.0, strict=True)
        zero = np.zeros(N_JOINTS)
        self._coefficients = quintic_coefficients(p0, v0, zero, p1, zero, zero, self._duration)
        check_polynomial_range('target_positions', self._coefficients, self._duration, limit)
        self._start = TrajectoryPoint.at_rest(p0)
        self._target = TrajectoryPoint.at_rest(p1)

    @property
    def duration(self) -> float:
        """Length of the move, s."""
        return self._duration

    @property
    def target_positions(self) -> FloatArray:
        """Held positions after the move, rad."""
        return self._target.positions

    @property
    def end_time(self) -> float:
        return self._t0 + self._duration

    def sample(self, t: float) -> TrajectoryPoint:
        if t < self._t0:
            return self._start
        if t >= self.end_time:
            return self._target
        return TrajectoryPoint(*evaluate_quintic(self._coefficients, t - self._t0))


class Hold(Trajectory):
    """Hold ``positions`` (rad, (5,), within range) at rest forever; finished at once."""

    def __init__(
        self, positions: ArrayLike, *, position_limit_rad: float = DEFAULT_POSITION_LIMIT_RAD
    ) -> None:
        p = check_vector('positions', positions)
        check_range('positions', p, check_position_limit(position_limit_rad))
        self._point = TrajectoryPoint.at_rest(p)

    @property
    def end_time(self) -> float:
        return -math.inf

    def sample(self, t: float) -> TrajectoryPoint:
        return self._point


_STOP_PEAK_DECEL_FACTOR = 1.5
"""Peak |acceleration|·T/|v0| of the quintic from v0 to rest at displacement v0·T/2."""


def stop_from(
    state: TrajectoryPoint,
    t: float,
    max_deceleration: float = DEFAULT_MAX_DECELERATION_RAD_S2,
    *,
    position_limit_rad: float = DEFAULT_POSITION_LIMIT_RAD,
) -> SetpointMove:
    """Decelerate from the sampled reference ``state`` at time ``t`` (s) to rest, then hold.

    Each joint comes to rest at ``p + v·T/2`` — the quintic from velocity v with that
    displacement is monotonic, so it never overshoots its rest point. T is the shortest
    duration (>= MIN_MOVE_DURATION_S) whose peak deceleration stays within
    ``max_deceleration`` (rad/s², > 0). Joints that would come to rest beyond the range make
    T shorter — staying in range wins over the deceleration limit; a joint so close to the
    limit that T would drop below MIN_MOVE_DURATION_S is held where it is (it is at the hard
    stop). Positions slightly beyond the range (measurement noise) are clamped into it first.

    Raises:
        TrajectoryError: naming the field for non-finite input or a bad ``max_deceleration``.
    """
    limit = check_position_limit(position_limit_rad)
    decel = check_number('max_deceleration', max_deceleration, minimum=0.0, strict=True)
    t = check_number('t', t)
    p = np.clip(check_vector('state.positions', state.positions), -limit, limit)
    v = check_vector('state.velocities', state.velocities).copy()
    duration = max(MIN_MOVE_DURATION_S, _STOP_PEAK_DECEL_FACTOR * float(np.max(np.abs(v))) / decel)
    gap = np.where(v > 0.0, limit - p, limit + p)
    speed = np.abs(v)
    with np.errstate(divide='ignore', invalid='ignore'):
        fit = np.where(speed > 0.0, 2.0 * gap / speed, np.inf)
    v[fit < MIN_MOVE_DURATION_S] = 0.0
    fit[fit < MIN_MOVE_DURATION_S] = np.inf
    duration = min(duration, float(np.min(fit)))
    target = np.clip(p + 0.5 * v * duration, -limit, limit)
    return SetpointMove(p, v, target, t, duration=duration, position_limit_rad=limit)
