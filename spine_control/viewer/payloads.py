"""What ``spine_viewer`` serves, as plain data: the newest-sample downsampler and the
payloads of its JSON channels and its log/status entries.

The viewer's ROS callbacks only store the newest serialized message per topic
(:meth:`LatestSamples.put`, a dict assignment); a timer at ``rate_hz`` takes what is new
(:meth:`LatestSamples.take`) and decodes and sends only that, so the viewer's work is
bounded by its own rate (50 Hz by default), not the 1 kHz of the loop.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

MIN_RATE_HZ = 1.0
MAX_RATE_HZ = 500.0
DEFAULT_RATE_HZ = 50.0
"""Default rate of everything the viewer sends, Hz."""


def period_s(rate_hz: float) -> float:
    """The send period of ``rate_hz``, s.

    Raises:
        ValueError: ``rate_hz`` not finite or outside [:data:`MIN_RATE_HZ`,
            :data:`MAX_RATE_HZ`].
    """
    if not (math.isfinite(rate_hz) and MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ):
        raise ValueError(f'rate_hz: {rate_hz!r} is outside [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}]')
    return 1.0 / rate_hz


class LatestSamples:
    """Newest value per key since the last :meth:`take` (the downsampler).

    ``put`` is the only thing a hot-path callback does; ``received`` counts every put (for
    the viewer's own statistics).
    """

    def __init__(self) -> None:
        self._new: dict[str, Any] = {}
        self.received: dict[str, int] = {}

    def put(self, key: str, value: Any) -> None:
        """Keep ``value`` as the newest of ``key`` (replacing an older one not yet taken)."""
        self._new[key] = value
        self.received[key] = self.received.get(key, 0) + 1

    def take(self) -> dict[str, Any]:
        """The newest value of every key put since the last take; forgets them."""
        new, self._new = self._new, {}
        return new


def tracking_payload(stamp_s: float, reference_rad: Sequence[float],
                     measured_rad: Sequence[float]) -> dict[str, Any]:
    """``/spine/tracking``: reference, measured angle and tracking error (reference −
    measured) per joint, in rad and deg; ``stamp_s`` the measured state's stamp, s.

    Raises:
        ValueError: the two vectors differ in length.
    """
    if len(reference_rad) != len(measured_rad):
        raise ValueError(f'reference has {len(reference_rad)} joints, measured '
                         f'{len(measured_rad)}')
    reference = [float(value) for value in reference_rad]
    measured = [float(value) for value in measured_rad]
    error = [r - m for r, m in zip(reference, measured, strict=True)]
    return {
        'stamp_s': float(stamp_s),
        'reference_rad': reference,
        'measured_rad': measured,
        'error_rad': error,
        'reference_deg': [math.degrees(value) for value in reference],
        'measured_deg': [math.degrees(value) for value in measured],
        'error_deg': [math.degrees(value) for value in error],
    }


def vector_payload(stamp_s: float, key: str, values: Sequence[float],
                   names: Sequence[str]) -> dict[str, Any]:
    """A JSON channel's message ``{stamp_s, <key>: [...], names: [...]}`` (e.g. ``current_a``
    of the ten coils ``j1c1..j5c2``, ``torque_nm`` of the five joints).

    Raises:
        ValueError: ``values`` and ``names`` differ in length.
    """
    if len(values) != len(names):
        raise ValueError(f'{key}: {len(values)} values for {len(names)} names')
    return {'stamp_s': float(stamp_s), key: [float(value) for value in values],
            'names': list(names)}


def vector_schema(key: str, unit: str) -> dict[str, Any]:
    """JSON schema of a :func:`vector_payload` channel."""
    return {
        'type': 'object',
        'properties': {
            'stamp_s': {'type': 'number', 'description': 'stamp of the ROS message, s'},
            key: {'type': 'array', 'items': {'type': 'number'}, 'description': unit},
            'names': {'type': 'array', 'items': {'type': 'string'}},
        },
    }


TRACKING_SCHEMA: dict[str, Any] = {
    'type': 'object',
    'properties': {
        'stamp_s': {'type': 'number', 'description': 'stamp of the measured state, s'},
        **{f'{what}_{unit}': {'type': 'array', 'items': {'type': 'number'},
                              'description': f'{what} per joint, {unit}'}
           for what in ('reference', 'measured', 'error') for unit in ('rad', 'deg')},
    },
}
"""JSON schema of :func:`tracking_payload`."""

STRING_SCHEMA: dict[str, Any] = {'type': 'object', 'properties': {'data': {'type': 'string'}}}
"""JSON schema of a std_msgs/String (the URDF channel)."""


# ---------------------------------------------------------------------- diagnostics

LEVEL_NAMES = {0: 'info', 1: 'warning', 2: 'error', 3: 'warning'}
"""diagnostic_msgs/DiagnosticStatus level (OK, WARN, ERROR, STALE) → log level name."""


@dataclass(frozen=True)
class LogEntry:
    """One line of the viewer's log channel: a node's diagnostics status that changed.

    ``level`` is ``'info'``, ``'warning'`` or ``'error'``; ``status_id`` is the id of the
    status the viewer shows (warning and error) or clears (info) in the Foxglove client.
    """

    name: str
    level: str
    message: str

    @property
    def status_id(self) -> str:
        return f'diagnostics:{self.name}'


class DiagnosticsLog:
    """Turns the ``/diagnostics`` stream (every node, 2 Hz each) into log entries: one per
    change of a node's (level, message), so the log shows events, not a 2 Hz repetition."""

    def __init__(self) -> None:
        self._last: dict[str, tuple[int, str]] = {}
        self._entries: dict[str, LogEntry] = {}

    def update(self, name: str, level: int, message: str) -> LogEntry | None:
        """The entry for status ``name`` at ``level`` (DiagnosticStatus level) with
        ``message``, or ``None`` when it is the same as that node's previous one."""
        key = (int(level), str(message))
        if self._last.get(name) == key:
            return None
        self._last[name] = key
        entry = LogEntry(name, LEVEL_NAMES.get(int(level), 'warning'), str(message))
        self._entries[name] = entry
        return entry

    def current(self) -> list[LogEntry]:
        """The latest entry of every node (for a client that subscribes later)."""
        return list(self._entries.values())


class WaitingNotice:
    """When to say again that the viewer still waits for the graph: the first call, then
    every ``every_s`` seconds, until :meth:`arrived`.

    Args:
        every_s: repeat period, s.
    """

    def __init__(self, every_s: float) -> None:
        self.every_s = every_s
        self._next = -math.inf
        self.waiting = True

    def due(self, now_s: float) -> bool:
        """Whether to say it now (steady time ``now_s``, s)."""
        if not self.waiting or now_s < self._next:
            return False
        self._next = now_s + self.every_s
        return True

    def arrived(self) -> None:
        """The graph is there: no more notices."""
        self.waiting = False
