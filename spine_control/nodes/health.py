"""Health of the spine nodes, the ROS side: ``/diagnostics``, the steady ROS clock, the
refusal warnings.

:class:`Diagnostics` publishes one DiagnosticStatus per node; :class:`RefusalLog` counts and
logs the input messages a node refuses. The ROS-free parts (input staleness, the safety
stop's start, the refusal count) are in :mod:`spine_control.core.input_health`.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.clock import Clock, ClockType
from rclpy.node import Node

from spine_control.core.input_health import RefusalCount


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


REFUSAL_TEXT = '{topic} refused ({count} refused so far): {error}'
"""The log line of a refused message (fields ``topic``, ``count``, ``error``)."""


class RefusalLog(RefusalCount):
    """:class:`~spine_control.core.input_health.RefusalCount` that also logs each refused
    message as a throttled warning of the node.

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
        super().__init__(groups)
        self._logger = node.get_logger()
        self._throttle_s = throttle_s
        self._text = text

    def refuse(self, topic: str, error: Exception) -> None:
        """Count, keep and log one refused message on ``topic``."""
        count = self.record(topic, error)
        self._logger.warning(self._text.format(topic=topic, count=count, error=error),
                             throttle_duration_sec=self._throttle_s)
