"""The serial link to the MCU, ROS-free: opening the port, the reader thread (decoding,
sequence tracking, supervision, reopening with back-off) and serialised writes
(docs/hw_bridge.md, "Link supervision" and "Threading")."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import serial

from spine_hw_bridge.protocol import (
    MCU_TO_HOST,
    Frame,
    FrameDecoder,
    Message,
    MessageType,
    SequenceTracker,
    encode_frame,
    next_seq,
)


@dataclass(frozen=True)
class LinkSettings:
    """How :class:`SerialLink` opens and supervises the port.

    Attributes:
        port: device path, pty path or pyserial URL.
        baud_rate: UART rate, baud (ignored by ptys and sockets).
        read_timeout_s: longest blocking read of the reader thread, s; bounds how quickly a
            timeout or stop is noticed.
        write_timeout_s: longest blocking write, s; a timed-out write is counted, dropped and
            the next frame is preceded by a ``0x00`` so the MCU resynchronises at once.
        link_timeout_s: no valid STATE for this long while up → link down, s.
        connect_timeout_s: after an open, the first STATE may take this long before the
            attempt counts as failed (port closed, back-off), s. The loss is already
            reported, so a longer wait delays no report; it only avoids reopen churn with
            an MCU that is slow to (re)start.
        reconnect_min_s: first reopen delay after a loss, s.
        reconnect_max_s: longest reopen delay (doubling per failed attempt), s.
    """

    port: str
    baud_rate: int = 921_600
    read_timeout_s: float = 0.01
    write_timeout_s: float = 0.01
    link_timeout_s: float = 0.05
    connect_timeout_s: float = 0.5
    reconnect_min_s: float = 0.05
    reconnect_max_s: float = 2.0


@dataclass(frozen=True)
class LinkEvent:
    """A link change reported by the reader thread: ``up`` after the first STATE since an
    open, ``down`` (with ``reason``) on a loss, ``reopened`` after a successful reopen,
    ``retry`` after a failed reopen (``reason`` = the error, ``delay_s`` = next wait)."""

    kind: str
    reason: str = ''
    delay_s: float = 0.0
    was_up: bool = False


def open_serial(settings: LinkSettings) -> serial.SerialBase:
    """Open ``settings.port`` with pyserial (paths exclusively; URLs as given).

    Raises:
        serial.SerialException / OSError / ValueError: the port cannot be opened.
    """
    kwargs: dict[str, Any] = {
        'baudrate': settings.baud_rate,
        'timeout': settings.read_timeout_s,
        'write_timeout': settings.write_timeout_s,
    }
    if '://' not in settings.port:
        kwargs['exclusive'] = True
    return serial.serial_for_url(settings.port, **kwargs)


class SerialLink:
    """The port, its reader thread and its supervision — ROS-free.

    The reader thread reads ``port.read(port.in_waiting or 1)`` with ``read_timeout_s``,
    feeds a :class:`FrameDecoder` (MCU → host types only), discards stale STATEs through a
    :class:`SequenceTracker`, and calls ``on_frame(frame, t_monotonic)`` for every new STATE
    and every ACK / HEARTBEAT_ACK, and ``on_event(LinkEvent)`` on link changes, both from
    the reader thread (keep them short and thread-safe). After a reopen it calls
    ``on_reopen()`` (from the reader thread) so the owner can re-enable the MCU.

    Args:
        settings: port and timing.
        on_frame: frame sink (reader thread).
        on_event: link event sink (reader thread).
        on_reopen: called after each successful *re*open, before any read (reader thread).
        opener: opens the port (tests inject failures); default :func:`open_serial`.
    """

    def __init__(
        self,
        settings: LinkSettings,
        on_frame: Callable[[Frame, float], None],
        on_event: Callable[[LinkEvent], None],
        on_reopen: Callable[[], None] = lambda: None,
        opener: Callable[[LinkSettings], serial.SerialBase] = open_serial,
    ) -> None:
        self.settings = settings
        self._on_frame = on_frame
        self._on_event = on_event
        self._on_reopen = on_reopen
        self._opener = opener
        self._tx_lock = threading.Lock()
        self._stats_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._port: serial.SerialBase | None = None
        self._seq = 0
        self._resync = False
        self._write_failure = ''
        self._delay_s = settings.reconnect_min_s
        self._up = False
        self._opened_at = 0.0
        self._last_state_at = 0.0
        self.decoder = FrameDecoder(accept=MCU_TO_HOST)
        self.tracker = SequenceTracker()
        # Counters (read with snapshot()).
        self.bytes_received = 0
        self.states = 0
        self.reconnects = 0
        self.open_failures = 0
        self.losses = 0
        self.frames_sent = 0
        self.tx_errors = 0
        self.tx_timeouts = 0
        self.tx_dropped = 0
        self.last_error = ''

    # ------------------------------------------------------------------ control

    @property
    def is_open(self) -> bool:
        """True while a port is open (reconnecting: False)."""
        return self._port is not None

    @property
    def is_up(self) -> bool:
        """True from the first STATE after an open until the link is lost."""
        return self._up

    def open(self) -> None:
        """Open the port in the calling thread (the first open, from configure).

        Raises:
            serial.SerialException / OSError / ValueError: it cannot be opened.
        """
        port = self._opener(self.settings)
        self._install(port)

    def start(self) -> None:
        """Start the reader thread (after :meth:`open`)."""
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f'hw_bridge reader '
                                        f'{self.settings.port}', daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the reader thread and close the port (idempotent; returns within about
        ``read_timeout_s``)."""
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None and thread is not threading.current_thread():
            thread.join(timeout=self.settings.read_timeout_s + 2.0)
        self._close()
        self._up = False

    def send(self, message: Message,
             on_seq: Callable[[int], None] | None = None) -> int | None:
        """Encode ``message`` with the next host sequence number and write it.

        Args:
            message: the frame to send.
            on_seq: called with the sequence number just before the write (under the
                transmit lock, so before any reply to it can be read); not called when the
                port is closed.

        Returns:
            The sequence number used, or ``None`` when it was not written (port closed,
            write error or timeout; counted). A write error marks the link lost; the
            reader thread then closes and reopens the port.
        """
        with self._tx_lock:
            port = self._port
            if port is None:
                self.tx_dropped += 1
                return None
            seq = self._seq
            self._seq = next_seq(seq)
            data = encode_frame(message, seq)
            if on_seq is not None:
                on_seq(seq)
            if self._resync:
                data = b'\x00' + data
            try:
                port.write(data)
            except serial.SerialTimeoutException:
                self.tx_timeouts += 1
                self._resync = True
                return None
            except (OSError, ValueError, TypeError, AttributeError) as error:
                self.tx_errors += 1
                self._write_failure = f'write failed: {error}'
                return None
            self._resync = False
            self.frames_sent += 1
            return seq

    def snapshot(self) -> dict[str, Any]:
        """Counters of the link, the decoder and the sequence tracking."""
        with self._stats_lock:
            decoder, tracker = self.decoder, self.tracker
            return {
                'bytes_received': self.bytes_received,
                'states': self.states,
                'frames_ok': decoder.frames_ok,
                'crc_errors': decoder.crc_errors,
                'framing_errors': decoder.framing_errors,
                'bytes_discarded': decoder.bytes_discarded,
                'dropped': tracker.dropped,
                'out_of_order': tracker.out_of_order,
                'duplicates': tracker.duplicates,
                'restarts': tracker.restarts,
                'reconnects': self.reconnects,
                'open_failures': self.open_failures,
                'losses': self.losses,
                'frames_sent': self.frames_sent,
                'tx_errors': self.tx_errors,
                'tx_timeouts': self.tx_timeouts,
                'tx_dropped': self.tx_dropped,
            }

    # ------------------------------------------------------------------ reader thread

    def _install(self, port: serial.SerialBase) -> None:
        """Make ``port`` current: fresh decoder state, seq 0, a lone 0x00 to flush the MCU."""
        now = time.monotonic()
        with self._tx_lock, self._stats_lock:
            self.decoder.reset()
            self.tracker.reset()
            self._seq = 0
            self._resync = True  # the first frame written is preceded by a lone 0x00
            self._write_failure = ''
            self._opened_at = now
            self._last_state_at = now
            self._up = False
            self._port = port

    def _close(self) -> None:
        with self._tx_lock:
            port, self._port = self._port, None
        if port is not None:
            with contextlib.suppress(OSError, ValueError, TypeError, AttributeError):
                port.close()

    def _run(self) -> None:
        while not self._stop.is_set():
            if self._port is None:
                self._reopen()
                continue
            self._read_once()

    def _read_once(self) -> None:
        port = self._port
        assert port is not None
        try:
            data = port.read(port.in_waiting or 1)
        except (OSError, ValueError, TypeError, AttributeError) as error:
            self._lose(f'read failed: {error}')
            return
        now = time.monotonic()
        if data:
            with self._stats_lock:
                self.bytes_received += len(data)
                frames = self.decoder.feed(data)
            for frame in frames:
                self._dispatch(frame, now)
        timeout = (self.settings.link_timeout_s if self._up else
                   max(self.settings.link_timeout_s, self.settings.connect_timeout_s))
        if self._write_failure:
            self._lose(self._write_failure)
        elif now - self._last_state_at > timeout:
            age_ms = (now - self._last_state_at) * 1e3
            self._lose(f'no STATE for {age_ms:.0f} ms' + ('' if self._up else ' after opening'))

    def _dispatch(self, frame: Frame, now: float) -> None:
        # One MCU sequence counter covers every frame type (protocol §5); only a stale STATE
        # is discarded, ACK and HEARTBEAT_ACK are always delivered.
        with self._stats_lock:
            fresh = self.tracker.update(frame.seq).is_new
            is_state = frame.type is MessageType.STATE
            if is_state and fresh:
                self.states += 1
        if is_state:
            if not fresh:
                return
            self._last_state_at = now
            if not self._up:
                self._up = True
                self._delay_s = self.settings.reconnect_min_s
                self._emit(LinkEvent('up'))
        self._on_frame(frame, now)

    def _lose(self, reason: str) -> None:
        """The link is lost: close, report (once per connection) and wait the back-off."""
        self._close()
        with self._stats_lock:
            self.losses += 1
            self.last_error = reason
        was_up, self._up = self._up, False
        self._emit(LinkEvent('down', reason, self._delay_s, was_up))
        self._stop.wait(self._delay_s)
        self._delay_s = min(self._delay_s * 2.0, self.settings.reconnect_max_s)

    def _reopen(self) -> None:
        try:
            port = self._opener(self.settings)
        except (OSError, ValueError) as error:
            with self._stats_lock:
                self.open_failures += 1
                self.last_error = f'cannot open: {error}'
            self._emit(LinkEvent('retry', str(error), self._delay_s))
            self._stop.wait(self._delay_s)
            self._delay_s = min(self._delay_s * 2.0, self.settings.reconnect_max_s)
            return
        if self._stop.is_set():
            port.close()
            return
        self._install(port)
        with self._stats_lock:
            self.reconnects += 1
        self._emit(LinkEvent('reopened'))
        self._on_reopen()

    def _emit(self, event: LinkEvent) -> None:
        # A failing sink must not kill the reader thread.
        with contextlib.suppress(Exception):
            self._on_event(event)
