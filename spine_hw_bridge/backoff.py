"""Retrying with exponential back-off, ROS-free (``hw_bridge``'s autostart: a failed
configure is retried after ``min_s``, doubling up to ``max_s``)."""

from __future__ import annotations


class Backoff:
    """When the next attempt is due, on a steady clock (s).

    Args:
        min_s: delay after the first failure, s.
        now_s: steady time of the start; the first attempt is due at once.
    """

    def __init__(self, min_s: float, now_s: float) -> None:
        self.delay_s = float(min_s)
        self.next_s = now_s

    def due(self, now_s: float) -> bool:
        """True when an attempt may be made at ``now_s``."""
        return now_s >= self.next_s

    def failed(self, now_s: float, max_s: float) -> float:
        """An attempt at ``now_s`` failed: the next is due one delay later, and the delay
        doubles (at most ``max_s``). Returns the delay until the next attempt, s."""
        delay = self.delay_s
        self.next_s = now_s + delay
        self.delay_s = min(delay * 2.0, float(max_s))
        return delay
