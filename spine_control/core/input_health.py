"""ROS-free input health of the spine nodes: how old an input is, since when the output has
been all zeros (both on the steady, monotonic clock, s), and the count of refused input
messages. The ROS glue (``/diagnostics``, the steady ROS clock, the refusal warnings) is in
:mod:`spine_control.nodes.health`.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol, TypeVar

from spine_control.core.errors import MessageError

T = TypeVar('T')


class StaleInput:
    """Tracks the age of an input on the steady (monotonic) clock.

    Steady time is used on purpose, also under ``use_sim_time``: a paused or dead simulator
    stops ``/clock``, and the safety stop must still fire.
    """

    def __init__(self, timeout_s: float, clock: Callable[[], float] = time.monotonic) -> None:
        self.timeout_s = timeout_s
        self._clock = clock
        self._last: float | None = None

    def mark(self) -> None:
        """Record that a good message has just arrived."""
        self._last = self._clock()

    def age_s(self) -> float:
        """Seconds since the last good message; infinity before the first one."""
        return math.inf if self._last is None else self._clock() - self._last

    @property
    def is_stale(self) -> bool:
        return self.age_s() > self.timeout_s


class ZeroOutputSince:
    """Since when a node's output has been all zeros, on the steady clock (s): the node's own
    record of when its safety stop began, reported on ``/diagnostics`` as
    ``zero_output_since_s`` (-1 while the last output was not all zeros), so the stop can be
    timed without the delivery delay to whoever observes the output."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._since: float | None = None

    def note(self, nonzero: bool) -> None:
        """Record one published output: whether any of its values was non-zero."""
        if nonzero:
            self._since = None
        elif self._since is None:
            self._since = self._clock()

    def report(self) -> str:
        """Steady time of the first of the current run of all-zero outputs, s, to the
        microsecond (``.6g`` would round a steady time of hours to 0.1 s); '-1' if none."""
        return '-1' if self._since is None else f'{self._since:.6f}'


class MessageReader(Protocol[T]):
    """A decoder of one raw (serialized) message, raising :class:`MessageError` on a bad one."""

    def read(self, data: bytes) -> T: ...


class RefusalCount:
    """The input messages a node refuses (malformed, NaN, a missing field): counted per
    topic, the last reason kept (``'topic: reason'``).

    Args:
        groups: topic → group for the count :meth:`record` returns (topics not named share
            one group; ``None``: every topic is counted together).
    """

    def __init__(self, groups: Mapping[str, str] | None = None) -> None:
        self._groups = dict(groups or {})
        self._counts: dict[str, int] = {}
        self._last = ''

    @property
    def last(self) -> str:
        """``'topic: reason'`` of the last refused message, '' before the first."""
        return self._last

    def count(self, *topics: str) -> int:
        """Messages refused on ``topics`` (all topics when none is named)."""
        if not topics:
            return sum(self._counts.values())
        return sum(self._counts.get(topic, 0) for topic in topics)

    def record(self, topic: str, error: Exception) -> int:
        """Count and keep one refused message on ``topic``; returns the messages refused so
        far on the topics of its group."""
        self._counts[topic] = self._counts.get(topic, 0) + 1
        self._last = f'{topic}: {error}'
        group = self._groups.get(topic, '')
        return sum(value for name, value in self._counts.items()
                   if self._groups.get(name, '') == group)

    def refuse(self, topic: str, error: Exception) -> None:
        """Refuse one message on ``topic`` (here: :meth:`record` it)."""
        self.record(topic, error)

    def read(self, reader: MessageReader[T], data: bytes, topic: str) -> T | None:
        """``reader.read(data)``, or ``None`` with the message refused (MessageError)."""
        try:
            return reader.read(data)
        except MessageError as error:
            self.refuse(topic, error)
            return None

    def attempt(self, topic: str, action: Callable[..., object], *args: Any,
                errors: tuple[type[Exception], ...] = (MessageError,)) -> None:
        """Run ``action(*args)``; the message is refused if it raises one of ``errors``."""
        try:
            action(*args)
        except errors as error:
            self.refuse(topic, error)
