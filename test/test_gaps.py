"""GapDetector: silences on a streaming topic (spine_control.core.gaps)."""

from __future__ import annotations

import pytest

from spine_control.core.gaps import Gap, GapDetector


def test_a_silence_longer_than_the_threshold_is_one_gap() -> None:
    detector = GapDetector(threshold_s=0.5, min_messages=3)
    for k in range(10):
        assert detector.note(0.1 * k) is None
    assert detector.open_gap_s(1.2) == 0.0  # 0.3 s of silence: not a gap
    assert detector.open_gap_s(2.0) == pytest.approx(1.1)  # a running gap
    closed = detector.note(2.9)
    assert closed == Gap(0.9, 2.9)
    assert closed.duration_s == pytest.approx(2.0)
    assert (detector.count, detector.longest_s) == (1, pytest.approx(2.0))
    assert detector.open_gap_s(3.0) == 0.0
    assert detector.note(3.0) is None


def test_no_gap_before_the_topic_streams() -> None:
    detector = GapDetector(threshold_s=0.5, min_messages=3)
    detector.note(0.0)
    detector.note(5.0)  # a latched message, then one much later: not streaming yet
    assert detector.count == 0 and detector.open_gap_s(20.0) == 0.0
    detector.note(5.1)
    assert detector.note(9.0) == Gap(5.1, 9.0)


def test_only_the_newest_gaps_are_kept_but_all_counted() -> None:
    detector = GapDetector(threshold_s=0.1, min_messages=1, keep=2)
    for k in range(5):
        detector.note(float(k))
    assert detector.count == 4 and len(detector.gaps) == 2
    assert detector.total_s == pytest.approx(4.0)


@pytest.mark.parametrize('kwargs', [{'threshold_s': 0.0}, {'threshold_s': float('nan')},
                                    {'min_messages': 0}, {'keep': 0}])
def test_bad_settings_are_refused(kwargs: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(kwargs))):
        GapDetector(**kwargs)
