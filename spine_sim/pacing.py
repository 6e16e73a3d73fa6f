"""Simulation time of the ``sim_plant`` node, ROS-free: the stamps of the published states
and the paced catch-up clock.

Stamps are ``origin + steps × period`` in integer nanoseconds. Lockstep time starts at 0;
paced, the origin is the system clock when pacing starts (a whole number of periods), so that
nodes on wall time and nodes on ``/clock`` see the same stamps. A paced tick advances as many
steps as wall time × ``real_time_factor`` asks, at most :data:`MAX_CATCH_UP_STEPS`; a longer
backlog is dropped: its time is skipped (the origin moves on), not simulated, so the stamps
stay on the wall clock.
"""

from __future__ import annotations

from spine_control.core.params import ConfigError
from spine_control.core.stamps import NS_PER_S

MAX_CATCH_UP_STEPS = 10
"""Paced mode: most steps one late timer tick may take to catch up with wall time."""


def steps_per_period(rate_hz: int, physics_timestep_s: float) -> int:
    """Physics steps in one period 1/``rate_hz``; the period must be a whole multiple.

    Raises:
        ConfigError: naming ``rate_hz`` and ``physics_timestep_s`` when it is not.
    """
    ratio = 1.0 / (rate_hz * physics_timestep_s)
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-6 * ratio:
        raise ConfigError(
            f'rate_hz: the period 1/{rate_hz} s must be a whole multiple of '
            f'physics_timestep_s = {physics_timestep_s:g} s (e.g. rate_hz '
            f'{", ".join(str(round(1 / (k * physics_timestep_s))) for k in (1, 2, 4))}, or '
            'change physics_timestep_s)'
        )
    return steps


class SimClock:
    """Steps, stamps and the paced catch-up of the simulated plant.

    Args:
        rate_hz: steps per second of simulated time, Hz (the period is
            ``round(1e9 / rate_hz)`` ns).

    Times passed in: ``now_s`` the steady clock, s; ``wall_ns`` the system clock, ns.
    """

    def __init__(self, rate_hz: int) -> None:
        self.period_ns = round(NS_PER_S / rate_hz)
        self.period_s = self.period_ns / NS_PER_S
        self.steps = 0
        """Steps advanced so far (monotonic across plant resets)."""
        self.origin_ns = 0
        """Stamp of step 0, ns (paced: set when pacing starts, see :meth:`start_pacing`)."""
        self.dropped_steps = 0
        """Paced steps skipped because a tick was more than MAX_CATCH_UP_STEPS late."""
        self._pace_origin_s = 0.0
        self._pace_origin_steps = 0
        self._real_time_factor = 1.0

    @property
    def stamp_ns(self) -> int:
        """Stamp of the current state (the time the next step starts from), ns."""
        return self.origin_ns + self.steps * self.period_ns

    @property
    def sim_time_s(self) -> float:
        """Current simulation time, s (steps × period; monotonic across resets)."""
        return self.steps * self.period_ns / NS_PER_S

    def advance(self) -> None:
        """Count one step taken."""
        self.steps += 1

    def start_pacing(self, now_s: float, wall_ns: int, real_time_factor: float) -> None:
        """(Re)start pacing at ``real_time_factor`` sim s per wall s from ``now_s``: the
        current state is "now" on the wall clock (the start-up time is not carried over as
        an offset; stamps never go back)."""
        self._pace_origin_s = now_s
        self._pace_origin_steps = self.steps
        self._real_time_factor = real_time_factor
        now_ns = wall_ns // self.period_ns * self.period_ns
        self.origin_ns = max(self.origin_ns, now_ns - self.steps * self.period_ns)

    def due_steps(self, now_s: float) -> int:
        """Steps to take now to bring sim time to where wall time × real_time_factor puts it
        (0 when ahead), at most :data:`MAX_CATCH_UP_STEPS`: the rest is dropped, counted in
        :attr:`dropped_steps`, and its time skipped (the stamps jump over it)."""
        sim_elapsed_s = (now_s - self._pace_origin_s) * self._real_time_factor
        due = self._pace_origin_steps + int(sim_elapsed_s / self.period_s) - self.steps
        if due <= 0:
            return 0
        if due > MAX_CATCH_UP_STEPS:
            # Skipped, not simulated: the stamps stay on the wall clock (and sim time never
            # falls behind wall time).
            skipped = due - MAX_CATCH_UP_STEPS
            self.dropped_steps += skipped
            self.origin_ns += skipped * self.period_ns
            self._pace_origin_steps -= skipped
            due = MAX_CATCH_UP_STEPS
        return due
