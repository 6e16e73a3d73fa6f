"""The MCU's side of ``hw_bridge``'s lifecycle, ROS-free: the serial link while configured,
whether the bridge is active, and the frames each change sends (docs/hw_bridge.md,
"Lifecycle"): CONFIG + ENABLE 1 on activate and on every reopen while active, a zero
SETPOINT + ENABLE 0 on deactivate and on a stop.

Writes may come from the executor or the link's reader thread (a reopen); one lock keeps the
active flag and the frames that go with it together."""

from __future__ import annotations

import threading
from collections.abc import Callable

from spine_control.core.params import N_COILS
from spine_hw_bridge.bridge_status import BridgeStatus
from spine_hw_bridge.commands import setpoint_from_command
from spine_hw_bridge.protocol import Config, Enable, Message
from spine_hw_bridge.serial_link import SerialLink
from spine_hw_bridge.timing import LoopLatency


class McuSession:
    """The link, the active flag and the enable/disable frames.

    Args:
        status: notes each CONFIG sent (:meth:`BridgeStatus.config_sent`).
        latency: cleared on activation (set-points of an earlier one give no samples).
        config: the CONFIG to send now (from the current parameters).

    Attributes:
        link: the serial link while configured (set and cleared by the owner).
    """

    def __init__(self, status: BridgeStatus, latency: LoopLatency,
                 config: Callable[[], Config]) -> None:
        self.link: SerialLink | None = None
        self._status = status
        self._latency = latency
        self._config = config
        self._lock = threading.Lock()
        self._active = False

    @property
    def active(self) -> bool:
        """True between :meth:`activate` and :meth:`deactivate` / :meth:`stop`."""
        return self._active

    def send(self, message: Message,
             on_seq: Callable[[int], None] | None = None) -> int | None:
        """:meth:`SerialLink.send` on the current link; None without one."""
        link = self.link
        return None if link is None else link.send(message, on_seq)

    def activate(self) -> None:
        """Active from now: CONFIG + ENABLE 1."""
        with self._lock:
            self._active = True
            self._latency.clear()
            self._enable()

    def deactivate(self) -> None:
        """Inactive from now: zero SETPOINT + ENABLE 0."""
        with self._lock:
            self._active = False
            self._disable(zero_setpoint=True)

    def stop(self) -> None:
        """Inactive from now: zero SETPOINT (if it was active) + ENABLE 0, when there is a
        link (idempotent)."""
        with self._lock:
            was_active, self._active = self._active, False
            if self.link is not None:
                self._disable(zero_setpoint=was_active)

    def config_changed(self) -> None:
        """A CONFIG parameter changed: re-send CONFIG while active."""
        with self._lock:
            if self._active:
                self._send_config()

    def reopened(self) -> None:
        """The link reopened the port (reader thread): CONFIG + ENABLE 1 again while active."""
        with self._lock:
            if self._active:
                self._enable()

    def _enable(self) -> None:
        self._send_config()
        self.send(Enable(True))

    def _disable(self, zero_setpoint: bool) -> None:
        if zero_setpoint:
            self.send(setpoint_from_command([0.0] * N_COILS))
        self.send(Enable(False))

    def _send_config(self) -> None:
        self._status.config_sent(self.send(self._config()))
