"""Exceptions shared by the core and the nodes, ROS-free."""

from __future__ import annotations


class MessageError(ValueError):
    """An incoming message is refused; the text names the field and what is wrong."""


class TrajectoryError(ValueError):
    """A trajectory request is invalid. The message starts with the offending field."""
