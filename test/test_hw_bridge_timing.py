"""hw_bridge's ROS-free loop timing (:class:`LoopLatency`, :class:`McuClock`,
:class:`PlayoutStep`) and the coil-current command check (``parse_current_command``)."""

from __future__ import annotations

import math
import re

import pytest

from spine_hw_bridge.commands import parse_current_command
from spine_hw_bridge.timing import PENDING_SETPOINTS, LoopLatency, McuClock, PlayoutStep


def test_parse_current_command_names_the_bad_element_and_clamps() -> None:
    currents, clamped = parse_current_command([0.5, 0.0, 4.0] + [0.0] * 6 + [3.5], 3.0)
    assert currents == [0.5, 0.0, 3.0] + [0.0] * 6 + [3.0] and clamped == 2
    assert parse_current_command([3.0] * 10, 3.0) == ([3.0] * 10, 0)  # the limit itself passes
    for data, where in (([0.0] * 9, 'effort: expected 10'),
                        ([0.0, math.nan] + [0.0] * 8, 'effort[1] (j1c2): not a finite'),
                        ([0.0] * 9 + [math.inf], 'effort[9] (j5c2): not a finite'),
                        ([0.0] * 4 + [-0.1] + [0.0] * 5, 'effort[4] (j3c1): negative')):
        with pytest.raises(ValueError, match=re.escape(where)):
            parse_current_command(data, 3.0)


def test_loop_latency_pairs_each_setpoint_with_the_first_state_reporting_it() -> None:
    ms = 1_000_000  # ns
    latency = LoopLatency()
    latency.sent(10, 100 * ms)
    assert latency.applied(9, 101 * ms) is None  # an older set-point is still the applied one
    assert latency.applied(10, 103 * ms) == pytest.approx(0.003)
    assert latency.applied(10, 104 * ms) is None  # reported again: no second sample
    # 11 and 12 sent, the first STATE reports 12: 12's sample; 11 is forgotten unsampled.
    latency.sent(11, 104 * ms)
    latency.sent(12, 105 * ms)
    assert latency.applied(12, 106 * ms) == pytest.approx(0.001)
    assert latency.applied(13, 107 * ms) is None  # an unstamped set-point: never sent()
    latency.sent(65535, 200 * ms)  # across the u16 wrap
    latency.sent(0, 201 * ms)
    assert latency.applied(65535, 202 * ms) == pytest.approx(0.002)
    assert latency.applied(0, 204 * ms) == pytest.approx(0.003)
    latency.sent(1, 210 * ms)
    latency.clear()  # a new link reuses the sequence numbers: forget the old ones
    assert latency.applied(1, 211 * ms) is None
    summary = latency.summary()
    assert summary['latency_samples'] == 4
    assert summary['latency_max_ms'] == pytest.approx(3.0)
    assert 1.0 <= summary['latency_p50_ms'] <= summary['latency_p99_ms'] <= 3.0


def test_timed_setpoints_give_exact_samples_and_the_playout_from_their_arrival_ages() -> None:
    """SETPOINT_AT: the sample is release − state time (or arrival − state time when it came
    late, slack < 0), in MCU µs; the playout is the p90 of the arrival ages (release − slack
    − state time) rounded up to whole periods, 0 before any."""
    latency = LoopLatency()
    assert latency.playout_us(1000) == 0
    state_us = 5_000_000
    for k in range(10):  # arrival ages 18.2, 18.4, ..., 20.0 ms; released 21 ms after
        seq = 100 + k
        latency.sent(seq, 1 + k, release_us=state_us + 21_000, state_mcu_us=state_us)
        slack = 21_000 - (18_200 + 200 * k)
        assert latency.applied(seq, 10**9, slack_us=slack) == pytest.approx(0.021)
    assert latency.playout_us(1000) == 20_000  # p90 20.0 ms → 20 periods
    # Late (it arrived 2 ms after its release time): acted on arrival, 23 ms after its state.
    latency.sent(200, 50, release_us=state_us + 21_000, state_mcu_us=state_us)
    assert latency.applied(200, 10**9, slack_us=-2000) == pytest.approx(0.023)
    # Across the u32 wrap of MCU time.
    latency.sent(201, 60, release_us=5000, state_mcu_us=(1 << 32) - 15_000)
    assert latency.applied(201, 10**9, slack_us=1000) == pytest.approx(0.020)
    assert latency.playout_us(3000) == 21_000  # p90 of the 12 ages 20.0 ms, in 3 ms periods


def test_loop_latency_memory_is_bounded_and_recent_p90_covers_the_last_second() -> None:
    latency = LoopLatency()
    assert latency.recent_p90() is None and latency.summary()['latency_samples'] == 0
    for seq in range(PENDING_SETPOINTS + 1):  # never confirmed: the oldest is forgotten
        latency.sent(seq, 1)
    assert latency.applied(0, 2) is None
    assert latency.applied(PENDING_SETPOINTS, 3) == pytest.approx(2e-9)
    # 20 samples of 50 ms, then, a second later, 20 of 1..20 ms: p90 of the last second only.
    seq, ns = PENDING_SETPOINTS + 1, 1_000_000_000
    for k in range(20):
        latency.sent(seq, ns + k * 10_000_000)
        latency.applied(seq, ns + k * 10_000_000 + 50_000_000)
        seq += 1
    ns += 2_000_000_000
    for k in range(20):
        latency.sent(seq, ns + k * 10_000_000)
        latency.applied(seq, ns + k * 10_000_000 + (k + 1) * 1_000_000)
        seq += 1
    assert latency.recent_p90() == pytest.approx(0.019)  # nearest rank above 90 %, as sim_plant
    assert latency.summary()['latency_max_ms'] == pytest.approx(50.0)


def test_mcu_clock_unwraps_and_never_runs_backwards_over_a_new_link() -> None:
    clock = McuClock()
    near_wrap = (1 << 32) - 1500
    assert clock.update(near_wrap) == 0  # the first STATE is time 0
    assert clock.update(near_wrap + 1000) == 1000
    assert clock.update((near_wrap + 2000) % (1 << 32)) == 2000  # across the wrap
    assert clock.update((near_wrap + 2000) % (1 << 32)) == 2001  # a repeat: +1 µs
    clock.restart()  # a reset MCU starts again at 0 µs: the time goes on
    assert clock.update(0) == 2002
    assert clock.update(1000) == 3002
    assert clock.update(500) == 3003  # backwards on one link: +1 µs


def test_the_playout_is_taken_whole_first_then_moves_one_period_at_a_time() -> None:
    """:class:`PlayoutStep`: the first target at once (every command acted on arrival until
    then); later up by one period per update, down by one period at most once a second."""
    step = PlayoutStep()
    assert step.update(0, 1000, 0.0) == 0  # nothing known yet: act on arrival
    assert step.update(21_000, 1000, 0.1) == 21_000
    assert step.update(25_000, 1000, 0.2) == 22_000
    assert step.update(25_000, 1000, 0.3) == 23_000
    assert step.update(10_000, 1000, 0.4) == 23_000  # lowered 0.2 s ago (the first): wait
    assert step.update(10_000, 1000, 1.1) == 22_000
    assert step.update(10_000, 1000, 1.5) == 22_000
    assert step.update(10_000, 1000, 2.1) == 21_000
    assert step.playout_us == 21_000
