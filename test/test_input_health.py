"""Tests of the ROS-free input health: input age, the zero-output start, the refusal count."""

from __future__ import annotations

import math

import pytest

from spine_control.core.errors import MessageError
from spine_control.core.input_health import RefusalCount, StaleInput, ZeroOutputSince


class FakeClock:
    """A steady clock the test sets by hand, s."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_stale_input_is_stale_before_the_first_message_and_after_the_timeout() -> None:
    clock = FakeClock()
    age = StaleInput(0.05, clock)
    assert age.age_s() == math.inf and age.is_stale
    age.mark()
    clock.now += 0.05
    assert age.age_s() == pytest.approx(0.05) and not age.is_stale
    clock.now += 0.001
    assert age.is_stale
    age.timeout_s = 1.0
    assert not age.is_stale


def test_zero_output_since_keeps_the_start_of_the_zero_run() -> None:
    clock = FakeClock()
    zero = ZeroOutputSince(clock)
    assert zero.report() == '-1'
    zero.note(False)
    clock.now += 2.5
    zero.note(False)
    assert zero.report() == '100.000000'
    zero.note(True)
    assert zero.report() == '-1'
    zero.note(False)
    assert zero.report() == '102.500000'


class Reader:
    def read(self, data: bytes) -> int:
        if not data:
            raise MessageError('empty message')
        return len(data)


def test_refusal_count_counts_per_topic_and_group_and_keeps_the_last() -> None:
    refusals = RefusalCount(groups={'a': 'x', 'b': 'x'})
    assert refusals.last == '' and refusals.count() == 0
    assert refusals.record('a', MessageError('bad a')) == 1
    assert refusals.record('b', MessageError('bad b')) == 2
    assert refusals.record('c', MessageError('bad c')) == 1
    assert refusals.count('a') == 1 and refusals.count('a', 'b') == 2 and refusals.count() == 3
    assert refusals.last == 'c: bad c'


def test_refusal_count_without_groups_counts_every_topic_together() -> None:
    refusals = RefusalCount()
    refusals.record('a', ValueError('one'))
    assert refusals.record('b', ValueError('two')) == 2


def test_read_and_attempt_refuse_what_raises() -> None:
    refusals = RefusalCount()
    assert refusals.read(Reader(), b'abc', 'topic') == 3
    assert refusals.read(Reader(), b'', 'topic') is None
    assert refusals.count('topic') == 1 and refusals.last == 'topic: empty message'

    def act(value: float) -> None:
        if math.isnan(value):
            raise ValueError('NaN')

    refusals.attempt('other', act, 1.0)
    refusals.attempt('other', act, math.nan, errors=(ValueError,))
    assert refusals.count('other') == 1 and refusals.last == 'other: NaN'
    with pytest.raises(ValueError):
        refusals.attempt('other', act, math.nan)
