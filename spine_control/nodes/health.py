"""Health of the spine nodes: input staleness, the safety stop's start, ``/diagnostics``.

:class:`StaleInput` and :class:`ZeroOutputSince` run on the steady (monotonic) clock, also
under ``use_sim_time``; :class:`Diagnostics` publishes one DiagnosticStatus per node;
:class:`RefusalLog` counts and logs the input messages a node refuses.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping
from typing import Any, Protocol, TypeVar

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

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


class Diagnostics:
    """Publishes one DiagnosticStatus for the node on ``/diagnostics`` at a fixed rate.

    Call :meth:`update` from callbacks with the current level, message and key values; the
    periodic publish keeps the last update, so it reflects the node's state even when idle.
    """

    OK = DiagnosticStatus.OK
    WARN = DiagnosticStatus.WARN
    ERROR = DiagnosticStatus.ERROR
    STALE = DiagnosticStatus.STALE

    def __init__(
        self,
        node: Node,
        hardware_id: str = 'spine',
        period_s: float = 0.5,
        refresh: Callable[[], None] | None = None,
    ) -> None:
        self._node = node
        self._hardware_id = hardware_id
        self._publisher = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._level = DiagnosticStatus.OK
        self._message = 'starting'
        self._values: dict[str, str] = {}
        self._refresh = refresh
        # Steady clock: diagnostics keep flowing when /clock stops (a dead simulator).
        self._timer = node.create_timer(period_s, self.publish, clock=steady_clock())

    def update(self, level: bytes | int, message: str, **values: Any) -> None:
        self._level = level if isinstance(level, bytes) else bytes([level])
        self._message = message
        self._values.update({key: _format_value(value) for key, value in values.items()})

    def publish(self) -> None:
        """Publish the current status; calls ``refresh`` first (if given) to update it.

        ``refresh`` lets a node keep cheap counters in its hot path and format them only here,
        at the diagnostics rate, instead of on every message.
        """
        if self._refresh is not None:
            self._refresh()
        status = DiagnosticStatus(
            level=self._level,
            name=f'{self._node.get_fully_qualified_name()}',
            message=self._message,
            hardware_id=self._hardware_id,
            values=[KeyValue(key=key, value=value) for key, value in sorted(self._values.items())],
        )
        array = DiagnosticArray(status=[status])
        array.header.stamp = self._node.get_clock().now().to_msg()
        self._publisher.publish(array)


def _format_value(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    if isinstance(value, np.ndarray | list | tuple):
        return '[' + ', '.join(_format_value(item) for item in value) + ']'
    return str(value)


def steady_clock() -> Clock:
    """A steady (monotonic) clock for watchdog timers: it runs on also under ``use_sim_time``."""
    return Clock(clock_type=ClockType.STEADY_TIME)


class _Reader(Protocol[T]):
    def read(self, data: bytes) -> T: ...


REFUSAL_TEXT = '{topic} refused ({count} refused so far): {error}'
"""The log line of a refused message (fields ``topic``, ``count``, ``error``)."""


class RefusalLog:
    """The input messages a node refuses (malformed, NaN, a missing field): counted per
    topic, the last reason kept (``'topic: reason'``), each logged as a throttled warning.

    Args:
        node: whose logger warns.
        throttle_s: least time between two warnings, s.
        text: the warning, formatted with ``topic``, ``error`` and ``count``: the messages
            refused so far on the topics of the same group.
        groups: topic → group for ``count`` (topics not named share one group; ``None``:
            every topic is counted together).
    """

    def __init__(self, node: Node, throttle_s: float, text: str = REFUSAL_TEXT,
                 groups: Mapping[str, str] | None = None) -> None:
        self._logger = node.get_logger()
        self._throttle_s = throttle_s
        self._text = text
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

    def refuse(self, topic: str, error: Exception) -> None:
        """Count, keep and log one refused message on ``topic``."""
        self._counts[topic] = self._counts.get(topic, 0) + 1
        self._last = f'{topic}: {error}'
        group = self._groups.get(topic, '')
        count = sum(value for name, value in self._counts.items()
                    if self._groups.get(name, '') == group)
        self._logger.warning(self._text.format(topic=topic, count=count, error=error),
                             throttle_duration_sec=self._throttle_s)

    def read(self, reader: _Reader[T], data: bytes, topic: str) -> T | None:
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
