"""The joint controller's reference handling, ROS-free: extrapolating the newest reference,
differencing its velocity, waiting for a state's reference, the loop period and the clock
check (the joint_controller node wires them to its topics and timers).

Times are seconds: stamps on the graph's clock, ``now_s`` on the steady clock.
"""

from __future__ import annotations

import collections
import math
import statistics
from collections.abc import Sequence
from typing import Generic, TypeVar

MAX_EXTRAPOLATION_S = 0.05
"""Upper clamp of the reference extrapolation interval, s."""
MAX_ACCELERATION_DT_S = 0.1
"""Consecutive references further apart than this give no acceleration estimate, s."""
REFERENCE_WAIT_S = 0.1
"""``wait_for_reference``: longest wait (steady clock) for a state's reference, s (and at most
half of ``input_timeout_s``)."""
REFERENCE_GAPS = 8
"""Recent reference-stamp gaps whose minimum is taken as the generator's period."""
STATE_GAPS = 15
"""Recent state-stamp gaps whose median is taken as the loop period."""
STAMP_TOLERANCE_S = 1e-6
"""Stamps closer than this count as equal, s."""
DEFAULT_PERIOD_S = 0.001
"""Loop period assumed until two joint_states have given it, s."""
CLOCK_AHEAD_S = 1.0
"""joint_states stamped this far ahead of the node's own clock are on another clock, s."""
CLOCK_BEHIND_S = 10.0
"""... or this far behind it: far beyond any lateness of a starved machine, s."""

Vector = Sequence[float]
T = TypeVar('T')


class ReferenceTrack:
    """The newest reference (position rad, velocity rad/s, stamp s) and its acceleration
    (rad/s², the difference of consecutive reference velocities over their stamps).

    Before the first reference, :meth:`hold` sets the first measured position as the
    reference (zero velocity), so the spine does not jump.
    """

    def __init__(self, n_joints: int) -> None:
        self._zeros = (0.0,) * n_joints
        self.position: Vector | None = None
        self.velocity: Vector = self._zeros
        self.acceleration: Vector = self._zeros
        self.stamp_s = 0.0
        self.from_generator = False
        """Whether a reference has arrived (else the held first position, or nothing)."""
        self._gaps: collections.deque[float] = collections.deque(maxlen=REFERENCE_GAPS)

    def update(self, position: Vector, velocity: Vector | None, stamp_s: float) -> None:
        """A new reference arrived (``velocity`` empty or ``None`` = zero)."""
        velocity = velocity or self._zeros
        if self.from_generator:
            dt = stamp_s - self.stamp_s
            if 0.0 < dt <= MAX_ACCELERATION_DT_S:
                self.acceleration = tuple(
                    (new - old) / dt for new, old in zip(velocity, self.velocity, strict=True))
            elif dt != 0.0:
                self.acceleration = self._zeros
            if dt > 0.0:
                self._gaps.append(dt)
        self.position = position
        self.velocity = velocity
        self.stamp_s = stamp_s
        self.from_generator = True

    def hold(self, position: Vector, stamp_s: float) -> None:
        """Without any reference yet: hold ``position`` (the first measured one)."""
        if self.position is None:
            self.position = position
            self.stamp_s = stamp_s

    def is_behind(self, stamp_s: float, stale: bool) -> bool:
        """Whether the generator has not yet published the reference for a state at
        ``stamp_s``: the newest reference is a whole reference period (the shortest recent
        gap between reference stamps) or more before it. Never while the reference is
        ``stale``."""
        if not (self.from_generator and self._gaps) or stale:
            return False
        return self.stamp_s + min(self._gaps) - STAMP_TOLERANCE_S < stamp_s

    def at(self, t: float, stale: bool) -> tuple[Vector, Vector, Vector]:
        """Reference position, velocity and acceleration at ``t`` (s), extrapolated from
        the newest reference, forward or back by at most MAX_EXTRAPOLATION_S: a
        plant's stamps trail the wall clock by its step and scheduling lag, so the newest
        reference can be newer than the time wanted, and using it as is would lead the
        motion (measured: a uniform 8 % RMS error in the real-time swing). A ``stale``
        reference is held at its position with zero velocity."""
        assert self.position is not None, 'no reference and no held position'
        if self.from_generator and stale:
            return self.position, self._zeros, self._zeros
        dt = min(max(t - self.stamp_s, -MAX_EXTRAPOLATION_S), MAX_EXTRAPOLATION_S)
        velocity, acceleration = self.velocity, self.acceleration
        position = [p + (v + 0.5 * a * dt) * dt
                    for p, v, a in zip(self.position, velocity, acceleration, strict=True)]
        velocity = [v + a * dt for v, a in zip(velocity, acceleration, strict=True)]
        return position, velocity, acceleration


class ReferenceWait(Generic[T]):
    """``wait_for_reference``: at most one state held until its reference arrives
    (:meth:`release`), or until it has waited :func:`wait_s` (:meth:`give_up`, counted in
    :attr:`timeouts`)."""

    def __init__(self) -> None:
        self._pending: T | None = None
        self._since_s = 0.0
        self.timeouts = 0
        """States answered without their reference (the wait ran out, or a newer state came)."""

    @property
    def pending(self) -> T | None:
        """The state waiting for its reference, if any."""
        return self._pending

    def hold(self, state: T, now_s: float) -> None:
        """Hold ``state`` from ``now_s`` (steady clock, s)."""
        self._pending, self._since_s = state, now_s

    def release(self) -> T:
        """The held state, now that its reference has arrived."""
        state = self._pending
        assert state is not None, 'no state held'
        self._pending = None
        return state

    def give_up(self) -> T:
        """The held state, to be answered on the extrapolated reference."""
        self.timeouts += 1
        return self.release()

    def overdue(self, now_s: float, input_timeout_s: float) -> bool:
        """Whether a state is held and has waited its longest wait by ``now_s``."""
        return self._pending is not None and now_s - self._since_s >= wait_s(input_timeout_s)


def wait_s(input_timeout_s: float) -> float:
    """Longest hold of a state for its reference (steady clock), s: well inside the
    stale-input stop, so a held state is never answered after its zeros began."""
    return min(REFERENCE_WAIT_S, 0.5 * input_timeout_s)


class LoopPeriod:
    """The loop period: the median of recent gaps between state stamps (a host stamps a
    serial STATE when it reads it, with jitter), :data:`DEFAULT_PERIOD_S` until known."""

    def __init__(self) -> None:
        self.period_s = DEFAULT_PERIOD_S
        self.last_stamp_s = -math.inf
        self._gaps: collections.deque[float] = collections.deque(maxlen=STATE_GAPS)

    def note(self, stamp_s: float) -> None:
        """A state stamped ``stamp_s`` arrived."""
        gap = stamp_s - self.last_stamp_s
        if 0.0 < gap <= MAX_EXTRAPOLATION_S:
            self._gaps.append(gap)
            self.period_s = statistics.median(self._gaps)
        self.last_stamp_s = stamp_s


def clock_mismatch(stamp_s: float, arrival_s: float, on_sim_time: bool) -> str:
    """A warning when a state stamped ``stamp_s`` arrived at ``arrival_s`` of the node's
    clock on another clock ('' when they agree): references and latency need one clock."""
    offset = arrival_s - stamp_s
    if -CLOCK_AHEAD_S <= offset <= CLOCK_BEHIND_S:
        return ''
    fix = ('run the plant on the same clock (sim_plant paced, or its /clock)' if on_sim_time
           else 'start this node with use_sim_time:=true')
    return (f'joint_states stamped {stamp_s:.3f} s but this node\'s clock '
            f'reads {arrival_s:.3f} s at their arrival ({offset:+.1f} s): another clock; '
            f'{fix}')
