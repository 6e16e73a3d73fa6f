"""The ROS-free stepping logic of ``sim_plant``: the simulated clock and its paced catch-up
(spine_sim.pacing), the pairing of commands with steps (spine_sim.command_pairing) and the
plant event counters (spine_sim.plant_events)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from spine_control.core.errors import MessageError
from spine_control.core.params import N_COILS, N_JOINTS, ConfigError
from spine_sim.command_pairing import MAX_PLAYOUT_NS, CommandPairing, parse_current_command
from spine_sim.pacing import MAX_CATCH_UP_STEPS, SimClock, steps_per_period
from spine_sim.plant_events import PlantEvents

PERIOD_NS = 1_000_000
COIL_LABELS = ('j1c1', 'j1c2', 'j2c1', 'j2c2', 'j3c1', 'j3c2', 'j4c1', 'j4c2', 'j5c1', 'j5c2')


def currents(**values: float) -> list[float]:
    """10 set-points from keyword labels, e.g. ``currents(j1c1=2.0)``."""
    out = [0.0] * N_COILS
    for label, value in values.items():
        out[COIL_LABELS.index(label)] = value
    return out


# --------------------------------------------------------------------------- command parsing


def test_parse_current_command_names_the_bad_element():
    good = parse_current_command(currents(j1c1=3.0, j5c2=0.5), 3.0)
    assert good[0] == 3.0 and good[9] == 0.5
    cases = {
        'effort: expected 10': [0.0] * 9,
        'effort[3] (j2c2): not a finite number': currents(j2c2=math.nan),
        'effort[4] (j3c1): negative current': currents(j3c1=-0.1),
        'effort[9] (j5c2): 3.5 A above the 3 A limit': currents(j5c2=3.5),
        'effort[0] (j1c1): not a finite': currents(j1c1=math.inf),
    }
    for expected, data in cases.items():
        with pytest.raises(MessageError) as error:
            parse_current_command(data, 3.0)
        assert str(error.value).startswith(expected)


# --------------------------------------------------------------------------- clock


def test_the_period_must_be_a_whole_number_of_physics_steps():
    assert steps_per_period(1000, 5e-4) == 2
    assert steps_per_period(2000, 5e-4) == 1
    assert steps_per_period(250, 5e-4) == 8
    for rate_hz in (3000, 5000, 300):
        with pytest.raises(ConfigError, match='rate_hz'):
            steps_per_period(rate_hz, 5e-4)


def test_clock_stamps_are_whole_periods_from_the_origin():
    clock = SimClock(1000)
    assert (clock.period_ns, clock.period_s, clock.stamp_ns) == (PERIOD_NS, 1e-3, 0)
    for _ in range(3):
        clock.advance()
    assert (clock.steps, clock.stamp_ns, clock.sim_time_s) == (3, 3 * PERIOD_NS, 0.003)


def test_pacing_starts_on_the_wall_clock_and_never_goes_back():
    clock = SimClock(1000)
    clock.start_pacing(10.0, 5_000_000_700_000, 1.0)  # wall time rounded down to a period
    assert clock.origin_ns == 5_000_000_000_000
    clock.advance()
    clock.start_pacing(20.0, 1_000, 1.0)  # the system clock went back: the stamps do not
    assert clock.origin_ns == 5_000_000_000_000 and clock.stamp_ns == 5_000_001_000_000


def test_paced_catch_up_takes_the_due_steps_and_drops_a_long_backlog():
    clock = SimClock(1000)
    clock.start_pacing(100.0, 0, 2.0)  # two sim periods per wall period
    assert clock.due_steps(100.0) == 0
    assert clock.due_steps(100.00175) == 3
    for _ in range(3):
        clock.advance()
    assert clock.due_steps(100.00175) == 0  # caught up
    due = clock.due_steps(100.10025)  # 200 periods due at once
    assert due == MAX_CATCH_UP_STEPS
    assert clock.dropped_steps == 200 - 3 - MAX_CATCH_UP_STEPS
    assert clock.origin_ns == clock.dropped_steps * PERIOD_NS  # the stamps jump over them
    for _ in range(due):
        clock.advance()
    assert clock.due_steps(100.10025) == 0


# --------------------------------------------------------------------------- pairing


def make_pairing(lockstep: bool, playout: bool = True) -> tuple[SimClock, CommandPairing]:
    clock = SimClock(1000)
    pairing = CommandPairing(clock, lockstep=lockstep, playout=playout, rate_hz=1000,
                             current_limit_a=3.0, now_s=0.0)
    return clock, pairing


def step(clock: SimClock, pairing: CommandPairing, stamp_ns: int = 0, now_s: float = 0.0
         ) -> None:
    """What the node does for one step: apply, advance, publish the new state."""
    pairing.apply(stamp_ns)
    clock.advance()
    pairing.begin_state()
    pairing.state_sent(now_s)


def test_validate_refuses_both_coils_of_a_joint_and_counts_it():
    _, pairing = make_pairing(lockstep=True)
    assert pairing.validate(currents(j1c1=1.0, j2c2=1.0)) == currents(j1c1=1.0, j2c2=1.0)
    with pytest.raises(MessageError, match='both coils of joint 3'):
        pairing.validate(currents(j3c1=1.0, j3c2=0.5))
    assert pairing.both_coils == 1
    assert pairing.refuse(MessageError('bad')) == 1
    assert (pairing.refused, pairing.last_refusal) == (1, 'bad')


def test_lockstep_applies_the_answer_to_the_current_state_only():
    clock, pairing = make_pairing(lockstep=True)
    command = currents(j1c1=1.0)
    assert pairing.receive(command, 0, 0.001) is False  # stamp 0: unstamped
    assert pairing.unstamped == 1
    step(clock, pairing)  # state at 1 ms
    assert pairing.receive(command, PERIOD_NS, 0.002) is True
    assert pairing.receive(command, PERIOD_NS, 0.002) is False  # a second answer
    step(clock, pairing, PERIOD_NS, 0.003)
    assert pairing.receive(command, PERIOD_NS, 0.004) is False  # late now
    assert pairing.receive(command, PERIOD_NS + 1, 0.004) is False  # no such state
    assert (pairing.received, pairing.late, pairing.unknown) == (5, 1, 1)
    summary = pairing.latency_summary()
    assert summary['latency_samples'] == 1 and summary['latency_max_ms'] == 0.0
    assert summary['response_max_ms'] == pytest.approx(2.0)  # state at 0 s, answer at 2 ms
    assert pairing.loop_latency_s() == 0.0


def test_a_state_without_an_answer_is_counted_once_commands_flow():
    clock, pairing = make_pairing(lockstep=True)
    step(clock, pairing)
    assert pairing.unanswered == 0  # nothing received yet
    pairing.receive(currents(), 0, 0.0)
    step(clock, pairing)
    step(clock, pairing)
    assert pairing.unanswered == 2


def test_lockstep_idles_after_the_idle_time_but_not_soon_after_an_answer():
    clock, pairing = make_pairing(lockstep=True)
    assert not pairing.should_idle(0.05, 0.1, 1.0)
    assert pairing.should_idle(0.1, 0.1, 1.0)
    assert pairing.receive(currents(), 0, 0.2) is False  # unstamped
    step(clock, pairing, now_s=0.2)
    assert pairing.receive(currents(), PERIOD_NS, 0.25)
    step(clock, pairing, PERIOD_NS, 0.25)
    assert not pairing.should_idle(0.5, 0.1, 1.0)  # answered 0.25 s ago: stalled, not gone
    assert pairing.should_idle(1.25, 0.1, 1.0)
    assert pairing.idle_step() == [0.0] * N_COILS and pairing.idle_steps == 1


def test_paced_playout_holds_a_command_until_its_stamp_plus_the_playout_latency():
    clock, pairing = make_pairing(lockstep=False)
    for _ in range(10):
        step(clock, pairing)
    answer = currents(j2c1=2.0)
    # The answer to the state at 8 ms arrives at 10 ms: a 2 ms arrival latency.
    assert pairing.receive(answer, 8 * PERIOD_NS, 0.0) is False
    assert pairing.loop_latency_s() == pytest.approx(0.003)  # p90 arrival + one period
    assert pairing.next_command() == ([0.0] * N_COILS, 0)  # due at 8 + 3 ms
    step(clock, pairing)
    assert pairing.next_command() == (answer, 8 * PERIOD_NS)
    step(clock, pairing, 8 * PERIOD_NS)
    assert pairing.latency_summary()['latency_max_ms'] == pytest.approx(3.0)


def test_paced_without_playout_the_newest_arrived_command_acts_and_overwrites():
    clock, pairing = make_pairing(lockstep=False, playout=False)
    step(clock, pairing)
    first, second = currents(j1c1=1.0), currents(j1c1=2.0)
    pairing.receive(first, PERIOD_NS, 0.0)
    step(clock, pairing)
    pairing.receive(second, 2 * PERIOD_NS, 0.0)
    step(clock, pairing)
    assert pairing.next_command() == (second, 2 * PERIOD_NS)
    assert pairing.overwritten == 1
    assert pairing.loop_latency_s() is None  # nothing applied yet


def test_arrivals_beyond_the_playout_bound_do_not_count():
    clock, pairing = make_pairing(lockstep=False)
    for _ in range(MAX_PLAYOUT_NS // PERIOD_NS + 2):
        clock.advance()
    pairing.receive(currents(), PERIOD_NS, 0.0)
    assert pairing.loop_latency_s() is None


def test_a_stale_command_gives_zero_current_steps():
    _, pairing = make_pairing(lockstep=False)
    assert pairing.is_stale(1.0, 0.05)  # never a command
    pairing.receive(currents(j1c1=1.0), 0, 1.0)
    assert not pairing.check_stale(1.04, 0.05, 3)
    assert pairing.check_stale(1.06, 0.05, 3) and pairing.stale_steps == 3
    pairing.clear()
    assert pairing.next_command() == ([0.0] * N_COILS, 0) and pairing.is_stale(1.0, 0.05)


# --------------------------------------------------------------------------- plant events


def test_plant_events_count_arrivals_at_a_stop_and_voltage_limited_steps():
    events = PlantEvents(48.0)
    at = np.zeros(N_JOINTS, dtype=bool)
    at[2] = True
    low, high = np.full(N_COILS, 10.0), np.full(N_COILS, 48.0)
    events.record(at, low)
    events.record(at, high)  # still there: not a new hit
    events.record(np.zeros(N_JOINTS, dtype=bool), low)
    events.record(at, low)
    assert events.hard_stop_hits.tolist() == [0, 0, 2, 0, 0]
    assert events.voltage_limited_steps == 1
    events.reset()
    assert not events.at_hard_stop.any() and events.hard_stop_hits[2] == 2
