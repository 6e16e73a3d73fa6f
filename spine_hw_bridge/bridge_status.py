"""What ``hw_bridge`` knows about its link, the MCU and the commands it forwarded, ROS-free:
counters and last errors, the MCU's latest status, the HEARTBEAT round trips, and from them
the /diagnostics level, message and key values (docs/hw_bridge.md, "Topics")."""

from __future__ import annotations

import collections
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from spine_control.core.params import N_JOINTS
from spine_hw_bridge.commands import fault_names
from spine_hw_bridge.protocol import (
    Ack,
    AckStatus,
    FaultFlags,
    HeartbeatAck,
    MessageType,
    State,
)
from spine_hw_bridge.serial_link import LinkEvent
from spine_hw_bridge.timing import U32_MODULUS

OK, WARN, ERROR = 0, 1, 2
"""Levels of a diagnostic status (``diagnostic_msgs/DiagnosticStatus``)."""

HEARTBEAT_WINDOW = 100
"""HEARTBEAT round trips kept for the p50/max round trip on /diagnostics (10 s at 10 Hz)."""

LINK_COUNTERS = {
    'states_received': 'states',
    'crc_errors': 'crc_errors',
    'framing_errors': 'framing_errors',
    'bytes_discarded': 'bytes_discarded',
    'dropped_frames': 'dropped',
    'out_of_order_frames': 'out_of_order',
    'duplicate_frames': 'duplicates',
    'mcu_restarts': 'restarts',
    'link_losses': 'losses',
    'reconnects': 'reconnects',
    'reopen_failures': 'open_failures',
    'frames_sent': 'frames_sent',
}
"""/diagnostics key of each :meth:`SerialLink.snapshot` counter reported as it is."""


@dataclass
class McuStatus:
    """Latest MCU state seen by the executor (for /diagnostics)."""

    faults: int = 0
    bus_voltage_v: float = math.nan
    mcu_time_us: int = 0
    last_setpoint_seq: int = 0
    joint6_counts: int = 0


class BridgeStatus:
    """The bridge's bookkeeping for /diagnostics.

    Attributes:
        counts: event counters by name (``commands_received``, ``commands_refused``,
            ``autostart_attempts``, …; a missing name reads 0).
        mcu: the latest :class:`McuStatus` (replaced whole by the reader thread).
        link_state: ``'closed'``, ``'connecting'``, ``'up'`` or ``'down'``.
        link_reason: why the link is in that state.
        port_error: why the last configure failed ('' when it did not).
        config_status: ``'not sent'``, ``'pending'``, ``'acked'`` or ``'refused: <status>'``.
        rx_overflows: frames/events the reader thread's queue dropped.
    """

    def __init__(self, now_s: float) -> None:
        self.counts = collections.Counter[str]()
        self.mcu = McuStatus()
        self.link_state = 'closed'
        self.link_reason = 'unconfigured'
        self.port_error = ''
        self.config_seq: int | None = None
        self.config_status = 'not sent'
        self.last_ack_error = 'none'
        self.last_refusal = ''
        self.rx_overflows = 0
        self._rtts_ms: collections.deque[float] = collections.deque(maxlen=HEARTBEAT_WINDOW)
        self._fps = 0.0
        self._fps_mark = (now_s, 0)

    def set_link(self, state: str, reason: str) -> None:
        """Note the link state and its reason."""
        self.link_state = state
        self.link_reason = reason

    def link_event(self, event: LinkEvent, active: bool) -> tuple[str, str] | None:
        """Note a link change; returns how to log it, ``(severity, text)`` with severity
        ``'info'``, ``'error'`` (a loss of a link that was up) or ``'warning'`` (to
        throttle), None for an unknown kind. ``active``: whether a reopen re-sent CONFIG +
        ENABLE."""
        if event.kind == 'up':
            self.set_link('up', 'receiving STATE')
            return 'info', 'link up'
        if event.kind == 'down':
            self.set_link('down', event.reason)
            text = f'link down: {event.reason}; reopening in {event.delay_s:g} s'
            return ('error' if event.was_up else 'warning'), text
        if event.kind == 'reopened':
            self.set_link('connecting', 'port reopened, waiting for STATE')
            return 'info', 'port reopened' + (', CONFIG + ENABLE re-sent' if active else '')
        if event.kind == 'retry':
            self.link_reason = f'cannot reopen: {event.reason}'
            return 'warning', (f'cannot reopen the port ({event.reason}); retrying in '
                               f'{event.delay_s:g} s')
        return None

    def mcu_state(self, state: State) -> list[str] | None:
        """Note the MCU status of ``state``. Returns None while the fault word is unchanged,
        else the names of the faults newly set (sorted; empty when faults only cleared)."""
        previous = self.mcu.faults
        self.mcu = McuStatus(int(state.faults), state.bus_voltage_v, state.mcu_time_us,
                             state.last_setpoint_seq, state.encoder_counts[N_JOINTS])
        if state.faults == previous:
            return None
        return sorted(set(fault_names(state.faults)) - set(fault_names(previous)))

    def config_sent(self, seq: int | None) -> None:
        """A CONFIG went out as ``seq`` (None: it was not written)."""
        self.config_seq = seq
        self.config_status = 'pending' if seq is not None else 'not sent'

    def refused(self, reason: str) -> int:
        """Count a refused command; returns how many were refused so far."""
        self.counts['commands_refused'] += 1
        self.last_refusal = reason
        return self.counts['commands_refused']

    def ack(self, ack: Ack) -> str | None:
        """Account for an ACK; returns what the MCU refused (e.g. ``'CONFIG seq 3: RANGE'``),
        None for an ACK OK."""
        is_config = ack.acked_type == MessageType.CONFIG and ack.seq == self.config_seq
        status = ack.status.name if isinstance(ack.status, AckStatus) else str(ack.status)
        if is_config:
            self.config_status = 'acked' if ack.status == AckStatus.OK else f'refused: {status}'
        if ack.status == AckStatus.OK:
            return None
        self.counts['ack_errors'] += 1
        try:
            what = MessageType(ack.acked_type).name
        except ValueError:
            what = f'type 0x{ack.acked_type:02X}'
        self.last_ack_error = f'{what} seq {ack.seq}: {status}'
        return self.last_ack_error

    def heartbeat_ack(self, ack: HeartbeatAck, t_mono_s: float) -> None:
        """Note the round trip of a HEARTBEAT read back at steady time ``t_mono_s``."""
        rtt_us = (round(t_mono_s * 1e6) - ack.host_time_us) % U32_MODULUS
        self._rtts_ms.append(rtt_us * 1e-3)

    def level(self, lifecycle_state: str, port_open: bool) -> tuple[int, str]:
        """Diagnostic level and message of the bridge in ``lifecycle_state``."""
        state = lifecycle_state
        if not port_open:
            if self.port_error:
                return ERROR, f'{state}: {self.port_error}'
            return WARN, f'{state}: port closed'
        if self.link_state == 'down':
            return ERROR, f'link down: {self.link_reason}'
        if self.link_state != 'up':
            return WARN, f'{state}: link {self.link_state} ({self.link_reason})'
        faults = fault_names(self.mcu.faults)
        if faults:
            return ERROR, f'{state}, link up; MCU faults: {", ".join(faults)}'
        if self.config_status.startswith('refused'):
            return ERROR, f'{state}, link up; CONFIG {self.config_status}'
        if state == 'active' and not self.mcu.faults & FaultFlags.ENABLED:
            return WARN, 'active, link up; MCU power stage not enabled (yet)'
        return OK, f'{state}, link up'

    def values(self, now_s: float, link_stats: Mapping[str, int],
               latency: Mapping[str, Any], playout_ms: float) -> dict[str, Any]:
        """The /diagnostics key values (after ``port`` and ``lifecycle_state``), updating the
        STATE rate from the link's ``states`` count since the previous call at steady time
        ``now_s``.

        Args:
            now_s: steady time, s.
            link_stats: :meth:`SerialLink.snapshot` (empty without a link).
            latency: :meth:`LoopLatency.summary`.
            playout_ms: the playout, ms (NaN without the playout).
        """
        stats = link_stats
        mark_t, mark_n = self._fps_mark
        states = stats.get('states', mark_n)
        if now_s > mark_t and states >= mark_n:
            self._fps = (states - mark_n) / (now_s - mark_t)
        self._fps_mark = (now_s, states)
        rtts = sorted(self._rtts_ms)
        counts = self.counts
        return dict(
            link=self.link_state,
            link_reason=self.link_reason,
            state_fps=self._fps if self.link_state == 'up' else 0.0,
            **{key: stats.get(name, 0) for key, name in LINK_COUNTERS.items()},
            tx_errors=stats.get('tx_errors', 0) + stats.get('tx_timeouts', 0),
            rx_queue_overflows=self.rx_overflows,
            mcu_faults=', '.join(fault_names(self.mcu.faults)) or 'none',
            mcu_enabled=bool(self.mcu.faults & FaultFlags.ENABLED),
            bus_voltage_v=self.mcu.bus_voltage_v,
            mcu_time_us=self.mcu.mcu_time_us,
            last_setpoint_seq_applied=self.mcu.last_setpoint_seq,
            **latency,
            heartbeat_rtt_p50_ms=float(np.median(rtts)) if rtts else math.nan,
            heartbeat_rtt_max_ms=rtts[-1] if rtts else math.nan,
            heartbeat_rtt_samples=len(rtts),
            config=self.config_status,
            ack_errors=counts['ack_errors'],
            last_ack_error=self.last_ack_error,
            commands_received=counts['commands_received'],
            commands_refused=counts['commands_refused'],
            both_coils_commands=counts['both_coils_commands'],
            unstamped_commands=counts['unstamped_commands'],
            last_refusal=self.last_refusal or 'none',
            currents_clamped=counts['currents_clamped'],
            commands_ignored_inactive=counts['commands_ignored_inactive'],
            setpoints_sent=counts['setpoints_sent'],
            timed_setpoints_sent=counts['timed_setpoints_sent'],
            playout_ms=playout_ms,
            setpoints_not_sent=counts['setpoints_not_sent'],
            autostart_attempts=counts['autostart_attempts'],
            port_error=self.port_error or 'none',
        )
