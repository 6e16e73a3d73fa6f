"""ROS time stamps as numbers, ROS-free.

A ``builtin_interfaces/Time`` or ``Duration`` (a message, a rosbags-deserialised one or any
object with integer ``sec`` and ``nanosec``) is converted here, nowhere else.
"""

from __future__ import annotations

from typing import Protocol

NS_PER_S = 1_000_000_000
"""Nanoseconds per second."""


class Stamp(Protocol):
    """Anything shaped like ``builtin_interfaces/Time`` or ``Duration``."""

    @property
    def sec(self) -> int: ...

    @property
    def nanosec(self) -> int: ...


def stamp_to_seconds(stamp: Stamp) -> float:
    """``stamp`` (``sec`` s + ``nanosec`` ns) as float seconds."""
    return float(stamp.sec) + float(stamp.nanosec) * 1e-9
