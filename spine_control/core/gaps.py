"""Gaps in a message stream: stretches of time with no message on a topic that normally
streams (ROS-free; ``bag_recorder`` feeds it arrival times and reports it).

A topic counts as streaming once it has delivered ``min_messages`` messages; after that, any
silence longer than ``threshold_s`` between two arrivals is a gap (closed when the next
message arrives), and a silence still running at :meth:`GapDetector.open_gap_s` time is an
open gap. Times are steady-clock seconds (``time.monotonic()``), never ROS time: a cut
network link also stops ``/clock``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Gap:
    """One closed gap: the last arrival before it and the first after it, steady s."""

    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        """Length of the silence, s."""
        return self.end_s - self.start_s


@dataclass
class GapDetector:
    """Finds gaps in one topic's arrivals (see the module docstring).

    Args:
        threshold_s: a silence longer than this is a gap, s (> 0).
        min_messages: messages before the topic counts as streaming (≥ 1).
        keep: closed gaps kept in :attr:`gaps` (the newest; :attr:`count` counts all).

    Raises:
        ValueError: a non-positive or non-finite ``threshold_s``, ``min_messages`` < 1 or
            ``keep`` < 1.
    """

    threshold_s: float = 0.5
    min_messages: int = 10
    keep: int = 100
    gaps: list[Gap] = field(default_factory=list)
    count: int = 0
    longest_s: float = 0.0
    total_s: float = 0.0
    messages: int = 0
    last_s: float = math.nan

    def __post_init__(self) -> None:
        if not (math.isfinite(self.threshold_s) and self.threshold_s > 0):
            raise ValueError(f'threshold_s: must be a positive number of seconds, got '
                             f'{self.threshold_s!r}')
        if self.min_messages < 1:
            raise ValueError(f'min_messages: must be at least 1, got {self.min_messages}')
        if self.keep < 1:
            raise ValueError(f'keep: must be at least 1, got {self.keep}')

    def note(self, now_s: float) -> Gap | None:
        """One arrival at steady time ``now_s`` (s); returns the gap it closes, if any."""
        closed = None
        if (self.messages >= self.min_messages and now_s - self.last_s > self.threshold_s):
            closed = Gap(self.last_s, now_s)
            self.count += 1
            self.total_s += closed.duration_s
            self.longest_s = max(self.longest_s, closed.duration_s)
            self.gaps.append(closed)
            del self.gaps[:-self.keep]
        self.messages += 1
        self.last_s = now_s
        return closed

    @property
    def streaming(self) -> bool:
        """Whether enough messages arrived for silences to count."""
        return self.messages >= self.min_messages

    def open_gap_s(self, now_s: float) -> float:
        """The silence running at steady time ``now_s`` if it is a gap, else 0, s."""
        if not self.streaming:
            return 0.0
        silence = now_s - self.last_s
        return silence if silence > self.threshold_s else 0.0
