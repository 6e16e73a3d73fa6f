"""The real-time runner: the firmware ticked at wall-clock speed (or slowed by
``--time-scale``), statistics.

Part of :mod:`spine_hw_bridge.mcu_emulator` (its docstring describes the whole emulator)."""

from __future__ import annotations

import json
import os
import select
import time
from collections import Counter
from pathlib import Path
from typing import Any

from spine_control.core.time_scale import check_time_scale
from spine_hw_bridge.mcu_emulator.firmware import McuFirmware
from spine_hw_bridge.mcu_emulator.link_faults import (
    FaultInjector,
    UartWire,
    frame_type,
    split_frames,
)
from spine_hw_bridge.mcu_emulator.settings import (
    LISTEN_PREFIX,
    STATS_PERIOD_S,
    STOP_DRAIN_S,
)
from spine_hw_bridge.mcu_emulator.transports import PtyTransport, TcpTransport
from spine_hw_bridge.protocol import (
    MessageType,
)


class EmulatorRunner:
    """Steady-clock loop: wait (select on the port) until the next STATE is due, a frame
    arrives, a delayed frame is released or a scheduled event; then read, run the firmware to
    ``time.monotonic()``, apply link faults and write.

    Args:
        firmware: the firmware.
        transport: a :class:`PtyTransport` or :class:`TcpTransport` (not yet opened).
        injector: outgoing link faults.
        disconnect_after_s: close the port at this time after start, s (None = never).
        reconnect_after_s: reopen this long after the disconnect, s (None = exit instead).
        duration_s: stop after this long, s (None = until a signal).
        stats_file: JSON file written every :data:`STATS_PERIOD_S` and at exit.
        baud: emulate a UART at this rate in both directions (:class:`UartWire`); ``None``
            moves bytes at pty/socket speed.
        time_scale: MCU seconds per wall second, in [:data:`MIN_TIME_SCALE`, 1] (1 = real
            time). Below 1 the firmware, and with it the spine, runs in slow motion: every
            MCU time (STATE rate, watchdog, current loops, physics) is stretched on the wall
            clock by ``1 / time_scale``, so a host's wall-clock latency is that much shorter
            in MCU time. The link (wire time, ``--latency-ms``, disconnect schedule) stays on
            the wall clock.
    """

    def __init__(self, firmware: McuFirmware, transport: PtyTransport | TcpTransport,
                 injector: FaultInjector, disconnect_after_s: float | None = None,
                 reconnect_after_s: float | None = None, duration_s: float | None = None,
                 stats_file: str | None = None, baud: float | None = None,
                 time_scale: float = 1.0) -> None:
        check_time_scale(time_scale)
        self.firmware = firmware
        self.time_scale = float(time_scale)
        self.baud = baud
        self.tx_wire = UartWire(baud, replace_states=True) if baud else None
        self.rx_wire = UartWire(baud) if baud else None
        self.transport = transport
        self.injector = injector
        self.disconnect_after_s = disconnect_after_s
        self.reconnect_after_s = reconnect_after_s
        self.duration_s = duration_s
        self.stats_file = stats_file
        self.stop_requested = False
        self.port_open = False
        self._frames_out: Counter[int | None] = Counter()
        self._readable = True
        self.bytes_out = 0
        self.frames_discarded = 0
        self.corruptions_written = 0
        self.disconnects = 0
        self._start = 0.0

    @property
    def frames_out(self) -> Counter[str]:
        """Frames written to the port, by message type name."""
        return Counter({_type_name(kind): count for kind, count in self._frames_out.items()})

    def request_stop(self, *_: Any) -> None:
        """Signal handler: finish the current iteration and exit."""
        self.stop_requested = True

    def _open(self) -> None:
        self.transport.open()
        self.port_open = True
        print(f'{LISTEN_PREFIX}{self.transport.address}', flush=True)

    def _close(self) -> None:
        self.transport.close()
        self.port_open = False
        self.frames_discarded += self.injector.clear()
        for wire in (self.tx_wire, self.rx_wire):
            if wire is not None:
                wire.clear()

    def run(self) -> None:
        """Run until a signal, ``duration_s`` or a final disconnect."""
        self._start = time.monotonic()
        self._open()
        next_stats = self._start
        reconnect_at: float | None = None
        try:
            while not self.stop_requested:
                now = time.monotonic()
                elapsed = now - self._start
                if self.duration_s is not None and elapsed >= self.duration_s:
                    break
                if self._disconnect_due(elapsed):
                    self._disconnect()
                    if self.reconnect_after_s is None:
                        break
                    reconnect_at = now + self.reconnect_after_s
                if reconnect_at is not None and now >= reconnect_at:
                    reconnect_at = None
                    self._open()
                self._iterate(now)
                if self.stats_file and now >= next_stats:
                    self.write_stats()
                    next_stats = now + STATS_PERIOD_S
                self._wait(next_stats, reconnect_at)
            if self.port_open:
                self._drain()
        finally:
            if self.port_open:
                self._close()
            if self.stats_file:
                self.write_stats()

    def mcu_clock(self, wall_s: float) -> float:
        """The firmware's clock at wall time ``wall_s`` (monotonic s): slowed by
        ``time_scale`` from the start of :meth:`run`."""
        return self._start + (wall_s - self._start) * self.time_scale

    def _disconnect_due(self, elapsed: float) -> bool:
        due = self.disconnect_after_s is not None and elapsed >= self.disconnect_after_s
        return due and self.disconnects == 0

    def _disconnect(self) -> None:
        self.disconnects += 1
        self._close()
        self.firmware.power_cycle()
        print('mcu_emulator: disconnected', flush=True)

    def _iterate(self, now: float) -> None:
        # Read when select() saw input; without a client, poll (the read notices one).
        poll = self.port_open and (self._readable or not self.transport.connected)
        data = self.transport.read() if poll else b''
        if self.rx_wire is not None:
            if data:
                self.rx_wire.push(data, now)
            data = self.rx_wire.pop_due(now)
        if data:
            self.firmware.receive(data, self.mcu_clock(now))
        out = self.firmware.tick(self.mcu_clock(now))
        if out and not (self.port_open and self.transport.connected):
            self.frames_discarded += out.count(0)
            out = b''
        if out:
            before = self.injector.corrupted
            self.injector.push(out, now)
            self.corruptions_written += self.injector.corrupted - before
        self._write_due(now)

    def _write_due(self, now: float) -> None:
        """Move the frames due by ``now`` through the link faults and the wire to the port."""
        due = self.injector.pop_due(now)
        if self.tx_wire is not None:
            if due:
                self.tx_wire.push(due, now)
            due = self.tx_wire.pop_due(now)
        if due and self.port_open:
            for frame in split_frames(due):
                self._frames_out[frame_type(frame)] += 1
            self.bytes_out += len(due)
            self.transport.write(due)

    def _drain(self) -> None:
        """Normal exit: no more STATEs; write the frames still queued as they come due and
        let the client read them (at most :data:`STOP_DRAIN_S`)."""
        deadline = time.monotonic() + STOP_DRAIN_S
        while True:
            now = time.monotonic()
            self._write_due(now)
            pending = [release for queue in (self.injector, self.tx_wire) if queue is not None
                       and (release := queue.next_due()) is not None]
            if not pending or now >= deadline:
                break
            time.sleep(max(0.0002, min(min(pending), deadline) - now))
        self.transport.flush(deadline)

    def _wait(self, next_stats: float, reconnect_at: float | None) -> None:
        now = time.monotonic()
        deadlines = [now + self.firmware.seconds_until_next_state(self.mcu_clock(now))
                     / self.time_scale]
        if self.stats_file:
            deadlines.append(next_stats)
        if reconnect_at is not None:
            deadlines.append(reconnect_at)
        for queue in (self.injector, self.tx_wire, self.rx_wire):
            release = queue.next_due() if queue is not None else None
            if release is not None:
                deadlines.append(release)
        if self.disconnect_after_s is not None and self.disconnects == 0:
            deadlines.append(self._start + self.disconnect_after_s)
        timeout = min(deadlines) - now
        fds = self.transport.read_fds() if self.port_open else []
        if self.port_open and not self.transport.connected:
            timeout = min(timeout, 0.005)  # poll for a client (a pty has no accept event)
        timeout = max(0.0002, min(timeout, 0.05))
        if fds:
            self._readable = bool(select.select(fds, [], [], timeout)[0])
        else:
            self._readable = False
            time.sleep(timeout)

    def stats(self) -> dict[str, Any]:
        """All counters: firmware, link faults, transport."""
        transport = self.transport
        out = {
            'uptime_s': round(time.monotonic() - self._start, 3),
            'address': transport.address,
            'connected': bool(self.port_open and transport.connected),
            'connections': transport.connections,
            'disconnects': self.disconnects,
            'frames_out': sum(self.frames_out.values()),
            'frames_out_by_type': dict(self.frames_out),
            'bytes_out': self.bytes_out,
            'frames_discarded_no_client': self.frames_discarded,
            'tx_overflow_frames': transport.tx.overflow_frames,
            'injected_drops': self.injector.dropped,
            'injected_corruptions': self.corruptions_written,
            'baud': self.baud,
            'wire_states_replaced': self.tx_wire.replaced if self.tx_wire else 0,
            'time_scale': self.time_scale,
        }
        out.update(self.firmware.stats())
        return out

    def write_stats(self) -> None:
        """Write :meth:`stats` to ``stats_file`` atomically."""
        if not self.stats_file:
            return
        path = Path(self.stats_file)
        tmp = path.with_name(path.name + '.tmp')
        tmp.write_text(json.dumps(self.stats(), indent=1, sort_keys=True) + '\n')
        os.replace(tmp, path)


def _type_name(kind: int | None) -> str:
    try:
        return MessageType(kind).name if kind is not None else 'INVALID'
    except ValueError:
        return f'0x{kind:02X}'
