"""core.stamps: ROS time stamps as numbers."""

from types import SimpleNamespace

from spine_control.core.stamps import NS_PER_S, stamp_to_seconds


def test_stamp_to_seconds_adds_the_nanoseconds() -> None:
    assert stamp_to_seconds(SimpleNamespace(sec=12, nanosec=500_000_000)) == 12.5
    assert stamp_to_seconds(SimpleNamespace(sec=0, nanosec=1)) == 1e-9
    assert isinstance(stamp_to_seconds(SimpleNamespace(sec=3, nanosec=0)), float)


def test_ns_per_s() -> None:
    assert NS_PER_S == 10**9
