"""A ``coil_current_command`` on its way to the MCU, ROS-free: its set-points checked and
clamped, counted, and sent while the bridge is active as one SETPOINT, or with the playout as
a SETPOINT_AT released at the MCU time of the state it answers + the playout, with its latency
sample registered (docs/hw_bridge.md, "Playout" and "Latency")."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from spine_control.core.allocation import both_coils_text
from spine_control.core.errors import MessageError
from spine_hw_bridge.bridge_status import BridgeStatus
from spine_hw_bridge.commands import parse_current_command, setpoint_from_command
from spine_hw_bridge.joint_state import StateTimes
from spine_hw_bridge.protocol import Message, SetpointAt
from spine_hw_bridge.timing import LoopLatency, PlayoutStep

Send = Callable[[Message, Callable[[int], None] | None], int | None]
"""Writes a message (calling back with its sequence number); its sequence number, or None
when it was not written (:meth:`SerialLink.send`)."""


class CommandForwarder:
    """Checks and sends the set-points of ``coil_current_command``, counting in ``status``.

    Args:
        status: where the command counters go (``both_coils_commands``, ``currents_clamped``,
            ``commands_ignored_inactive``, ``unstamped_commands``, ``setpoints_sent``,
            ``timed_setpoints_sent``, ``setpoints_not_sent``).
        latency: takes the stamped set-points for their latency samples.
        state_times: the MCU times of the published states (for the playout).
        playout_step: the current playout.
        send: writes a message on the link.
    """

    def __init__(self, status: BridgeStatus, latency: LoopLatency, state_times: StateTimes,
                 playout_step: PlayoutStep, send: Send) -> None:
        self._counts = status.counts
        self._latency = latency
        self._state_times = state_times
        self._playout_step = playout_step
        self._send = send

    def check(self, effort: Sequence[float], limit_a: float) -> list[float]:
        """The 10 set-points of a command's ``effort``, A, clamped to ``limit_a``.

        Raises:
            MessageError: naming the bad element, or both coils of a module non-zero.
        """
        currents, clamped = parse_current_command(effort, limit_a)
        reason = both_coils_text(currents)
        if reason is not None:
            self._counts['both_coils_commands'] += 1
            raise MessageError(reason)
        self._counts['currents_clamped'] += clamped
        return currents

    def forward(self, currents: Sequence[float], stamp_ns: int, active: bool,
                playout: bool) -> None:
        """Send checked set-points (A) of a command stamped ``stamp_ns`` (0 = unstamped: a
        plain SETPOINT acting now) while ``active``; with ``playout`` a stamped one whose
        state is remembered goes as SETPOINT_AT."""
        counts = self._counts
        if not active:
            counts['commands_ignored_inactive'] += 1
            return
        if not stamp_ns:
            counts['unstamped_commands'] += 1
            sent = self._send(setpoint_from_command(currents), None)  # acts now (a stop, zeros)
        else:
            state_us = self._state_times.mcu_time(stamp_ns) if playout else None
            if state_us is None:
                sent = self._send(setpoint_from_command(currents),
                                  lambda seq: self._latency.sent(seq, stamp_ns))
            else:
                release_us = (state_us + self._playout_step.playout_us) & 0xFFFFFFFF
                sent = self._send(
                    SetpointAt(release_us, (*currents, 0.0, 0.0)),
                    lambda seq: self._latency.sent(seq, stamp_ns, release_us, state_us))
                counts['timed_setpoints_sent'] += sent is not None
        counts['setpoints_not_sent' if sent is None else 'setpoints_sent'] += 1
