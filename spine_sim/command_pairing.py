"""Which coil current command each step of the simulated plant applies, ROS-free.

``sim_plant`` (module docstring of :mod:`spine_sim.sim_plant_node`) pairs commands with the
states they answer: a command's stamp is the stamp of the ``joint_states`` it answers, or 0
for one that answers none (the stale-input zeros, a hand-made command).

* Lockstep: the command answering the current state is applied at once for one period
  (:meth:`CommandPairing.receive` returns True); commands answering no state or an older
  one do not advance the plant.
* Paced: stamped commands wait in a queue until their state's stamp + the playout latency
  (with ``command_playout``; without, until the next step) and the newest one due acts
  (:meth:`CommandPairing.next_command`); a command older than ``input_timeout_s`` (steady
  clock) is replaced by zero current.

It also keeps what ``/diagnostics`` reports of the commands: counters, the state →
application latencies (the step time − the stamp when a stamped command starts acting) and
the response times (a state's publication → the arrival of its answer, steady clock).

Times passed in (``now_s``) are the steady clock, s.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from spine_control.core.allocation import both_coils_text
from spine_control.core.coil_commands import coil_currents
from spine_control.core.errors import MessageError
from spine_control.core.params import N_COILS
from spine_control.core.stamps import NS_PER_S
from spine_sim.pacing import SimClock

CURRENT_TOLERANCE_A = 1e-9
"""Slack on the current limit so that a set-point clamped to exactly the limit passes."""
LATENCY_WINDOW = 20_000
"""Applied commands over which /diagnostics reports the latency percentiles (20 s at 1 kHz)."""
MAX_PLAYOUT_NS = 100_000_000
"""Arrival latencies beyond this (a stalled graph) do not count for the playout latency, ns."""


def parse_current_command(data: Sequence[float], limit_a: float) -> list[float]:
    """Validate the set-points of a ``coil_current_command`` (its ``effort``, in
    :data:`COIL_LAYOUT` order); return the 10 set-points, A.

    Raises:
        MessageError: naming the element (index and coil label) that is missing, not
            finite, negative or above ``limit_a``.
    """
    return coil_currents(data, limit_a=limit_a, tolerance_a=CURRENT_TOLERANCE_A)


def _p90(values: deque) -> float:
    """The 90th percentile of ``values`` (an element of them: no interpolation)."""
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(0.9 * len(ordered)))]


class CommandPairing:
    """The commands of a simulated plant: which one each step applies, and their counters.

    Args:
        clock: the plant's steps and stamps (read, never advanced here).
        lockstep: lockstep mode (else paced).
        playout: paced mode: stamped commands act at their state's stamp + the playout
            latency (``command_playout``).
        rate_hz: steps per second; sizes the one-second windows of the playout and of
            ``loop_latency``.
        current_limit_a: commands above this set-point are refused, A.
        now_s: steady time at construction (the first "last step").

    The counters are public attributes for ``/diagnostics``; only this class updates them.
    """

    def __init__(self, clock: SimClock, *, lockstep: bool, playout: bool, rate_hz: int,
                 current_limit_a: float, now_s: float) -> None:
        self._clock = clock
        self._lockstep = lockstep
        self._playout = playout
        self._current_limit_a = current_limit_a
        self.zero: list[float] = [0.0] * N_COILS
        # The command the steps apply and its stamp (0: it answers no state); paced, the
        # stamped commands wait in _pending for their playout time (see next_command).
        self._command: tuple[list[float], int] = (self.zero, 0)
        self._pending: deque[tuple[int, int, list[float]]] = deque()  # stamp, step, currents
        self._arrivals: deque[int] = deque(maxlen=max(1, rate_hz))  # state → arrival, ns
        self._responses_s: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._playout_ns = 0  # the playout latency beyond the next step, ns
        self._applied_stamp_ns = 0  # stamp of the command the last step applied
        self._last_command_s = -math.inf  # steady time of the last accepted command
        self._last_step_s = now_s  # steady time of the last advance or publish
        self._answered = False  # the current state got its answer
        self._last_answer_s = -math.inf  # steady time of the last answer
        self._latencies_s: deque[float] = deque(maxlen=LATENCY_WINDOW)
        self._recent_latencies_s: deque[float] = deque(maxlen=max(1, rate_hz))

        self.received = 0
        """Commands accepted."""
        self.unstamped = 0
        """Commands answering no state (stamp 0: watchdog zeros, CLI)."""
        self.late = 0
        """Commands answering a state already left behind."""
        self.unknown = 0
        """Stamps of no state this plant published (another plant's?)."""
        self.overwritten = 0
        """Stamped commands replaced by a newer one before acting."""
        self.unanswered = 0
        """States with no command before the next state was published."""
        self.refused = 0
        """Commands refused (bad message, bad set-point, both coils of a joint)."""
        self.last_refusal = ''
        """Why the last refused command was refused ('' before any)."""
        self.both_coils = 0
        """Commands refused because both coils of a joint were on."""
        self.idle_steps = 0
        """Lockstep steps taken with zero current because nothing answered."""
        self.stale_steps = 0
        """Paced steps taken with zero current because the command was too old."""

    # --------------------------------------------------------------------- commands in

    def validate(self, effort: Sequence[float]) -> list[float]:
        """The 10 set-points of a command's ``effort`` (A), checked.

        Raises:
            MessageError: as :func:`parse_current_command`, or both coils of a joint on
                (counted in :attr:`both_coils`).
        """
        currents = parse_current_command(effort, self._current_limit_a)
        reason = both_coils_text(currents)
        if reason is not None:
            self.both_coils += 1
            raise MessageError(reason)
        return currents

    def refuse(self, error: Exception) -> int:
        """Count a refused command; return how many were refused so far."""
        self.refused += 1
        self.last_refusal = str(error)
        return self.refused

    def receive(self, currents: list[float], stamp_ns: int, now_s: float) -> bool:
        """Account for an accepted command (set-points A, its stamp ns, 0: none) arriving at
        ``now_s``. True (lockstep only): it answers the current state, apply it now for one
        step (:meth:`apply` with ``stamp_ns``)."""
        self.received += 1
        self._last_command_s = now_s
        if not stamp_ns:
            # A stop or a hand-made command: it answers nothing and acts at the next step.
            self.unstamped += 1
            self._pending.clear()
            self._command = (currents, 0)
            return False
        current_ns = self._clock.stamp_ns
        if stamp_ns != current_ns:
            # Not the answer to the current state: a late one (applied, it is the newest
            # command) or a stamp this plant never published.
            if stamp_ns < current_ns and (current_ns - stamp_ns) % self._clock.period_ns == 0:
                self.late += 1
            else:
                self.unknown += 1
            if self._lockstep:
                return False
        elif self._answered:
            return False  # a second answer to one state (two controllers?): the first one counts
        else:
            self._answered = True
            self._last_answer_s = self._last_command_s
            self._responses_s.append(self._last_command_s - self._last_step_s)
        if self._lockstep:
            self._command = (currents, stamp_ns)
            return True
        if 0 <= current_ns - stamp_ns <= MAX_PLAYOUT_NS:
            self._arrivals.append(current_ns - stamp_ns)
        self._pending.append((stamp_ns, self._clock.steps, currents))
        return False

    def clear(self) -> None:
        """Forget every command (the plant was reset): zero current, nothing pending."""
        self._command = (self.zero, 0)
        self._pending.clear()
        self._last_command_s = -math.inf

    # --------------------------------------------------------------------- steps

    def is_stale(self, now_s: float, timeout_s: float) -> bool:
        """No command accepted within ``timeout_s`` before ``now_s`` (the paced watchdog)."""
        return now_s - self._last_command_s > timeout_s

    def check_stale(self, now_s: float, timeout_s: float, steps: int) -> bool:
        """Paced: before ``steps`` steps due at ``now_s``. True when the command is stale:
        those steps apply zero current (counted in :attr:`stale_steps`) and the pending
        commands are dropped."""
        stale = self.is_stale(now_s, timeout_s)
        if stale:
            self.stale_steps += steps
            self._pending.clear()
        return stale

    def next_command(self) -> tuple[list[float], int]:
        """The command for the step starting now: the newest pending one due by now (its
        stamp + the playout latency; without playout, any that arrived), else the last one.
        Commands passed over by a newer due one never act (``overwritten_commands``)."""
        pending = self._pending
        if not pending:
            return self._command
        limit = self._clock.stamp_ns - (self._playout_ns if self._playout else 0)
        steps = self._clock.steps
        chosen = None
        # A command that arrived while the current state was the newest arrived during the
        # interval this step integrates: it may act from the next step on, not back in time.
        while pending and pending[0][0] <= limit and pending[0][1] < steps:
            if chosen is not None:
                self.overwritten += 1
            chosen = pending.popleft()
        if chosen is not None:
            self._command = (chosen[2], chosen[0])
        return self._command

    def should_idle(self, now_s: float, idle_s: float, stall_tolerance_s: float) -> bool:
        """Lockstep: nothing advanced or was published for ``idle_s`` and no controller
        answered within ``stall_tolerance_s`` (one that did is stalled, not gone)."""
        if now_s - self._last_step_s < idle_s:
            return False
        return now_s - self._last_answer_s >= stall_tolerance_s

    def idle_step(self) -> list[float]:
        """Lockstep: count an idle step; return its set-points (zero current), A."""
        self.idle_steps += 1
        return self.zero

    def apply(self, stamp_ns: int) -> None:
        """A step applying the command stamped ``stamp_ns`` (0: none) starts now: record its
        state → application latency if the command starts acting with it."""
        if stamp_ns and stamp_ns != self._applied_stamp_ns:
            latency_s = (self._clock.stamp_ns - stamp_ns) / NS_PER_S
            self._latencies_s.append(latency_s)
            self._recent_latencies_s.append(latency_s)
        self._applied_stamp_ns = stamp_ns

    def begin_state(self) -> None:
        """A new state is about to be published: the previous one is answered or not."""
        if not self._answered and self.received:
            self.unanswered += 1
        self._answered = False

    def state_sent(self, now_s: float) -> None:
        """The new state went out at ``now_s``."""
        self._last_step_s = now_s

    # --------------------------------------------------------------------- latency

    def loop_latency_s(self) -> float | None:
        """Refresh the playout latency from the last second's arrivals (their 90th
        percentile + one period) and return the ``loop_latency`` to publish, s: with playout
        (paced) the playout latency (what every command on time gets), else the 90th
        percentile of the last second's state → application latencies; None before the
        first stamped command arrived."""
        if self._arrivals:
            # + one period: a command arriving during [t_k, t_k+1] can act from t_k+1.
            self._playout_ns = _p90(self._arrivals) + self._clock.period_ns
        if not self._lockstep and self._playout and self._arrivals:
            return self._playout_ns / NS_PER_S
        if self._recent_latencies_s:
            return _p90(self._recent_latencies_s)
        return None

    def latency_summary(self) -> dict[str, float]:
        """p50/p99/max of the state → application latency and of the response time, ms
        (NaN before any latency)."""
        if not self._latencies_s:
            nan = float('nan')
            return {'latency_samples': 0, 'latency_p50_ms': nan, 'latency_p99_ms': nan,
                    'latency_max_ms': nan}
        values = np.fromiter(self._latencies_s, float) * 1e3
        p50, p99 = np.percentile(values, (50.0, 99.0))
        summary = {'latency_samples': int(values.size), 'latency_p50_ms': float(p50),
                   'latency_p99_ms': float(p99), 'latency_max_ms': float(values.max())}
        if self._responses_s:
            responses = np.fromiter(self._responses_s, float) * 1e3
            p50, p99 = np.percentile(responses, (50.0, 99.0))
            summary |= {'response_p50_ms': float(p50), 'response_p99_ms': float(p99),
                        'response_max_ms': float(responses.max())}
        return summary
