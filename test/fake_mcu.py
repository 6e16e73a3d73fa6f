"""The scripted fake MCU of the hw_bridge node tests, on a pseudo-terminal, and the helpers
that drive a bridge against it.

The fake MCU (:class:`FakeMcu`) is a few lines of firmware behaviour on top of the codec: it
streams STATE at a fixed rate, answers CONFIG/ENABLE with ACK OK, HEARTBEAT with
HEARTBEAT_ACK and SETPOINT while disabled with ACK DISABLED, and records every frame it
receives, so the tests inspect the exact bytes the bridge sends. The bridge opens the pty
through a symlink that the tests re-point to simulate an unplug/replug (:func:`point`).
The ``mcus`` fixture (test/conftest.py) closes every MCU a test made with :func:`new_mcu`.
"""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
import tty
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from cobs import cobs
from diagnostic_msgs.msg import DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from ros_harness import RosHarness, diagnostic_status, diagnostic_values
from sensor_msgs.msg import JointState

from spine_control.nodes.common import COIL_LABELS
from spine_hw_bridge.hw_bridge_node import HwBridgeNode
from spine_hw_bridge.protocol import (
    HOST_TO_MCU,
    Ack,
    AckStatus,
    Config,
    Enable,
    FaultFlags,
    Frame,
    FrameDecoder,
    Heartbeat,
    HeartbeatAck,
    Setpoint,
    SetpointAt,
    State,
    encode_frame,
)

NODE = '/spine/hw_bridge'
STATE_RATE_HZ = 200
LENIENT_TIMEOUT_S = 1.0
"""link_timeout_s of the tests that are not about link loss (a loaded CI machine must not
trigger a reconnect that re-sends CONFIG + ENABLE in the middle of a byte comparison)."""


# ------------------------------------------------------------------------------ fake MCU


class FakeMcu:
    """Firmware stand-in on the master side of a fresh pty (raw mode)."""

    def __init__(self, rate_hz: int = STATE_RATE_HZ) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.slave)  # no echo / CR mapping before the bridge configures the port
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        self.period_us = round(1e6 / rate_hz)
        self.decoder = FrameDecoder(accept=HOST_TO_MCU)
        self.lock = threading.Lock()
        self.frames: list[Frame] = []
        self.enabled = False
        self.seq = 0
        self.time_us = 0
        self.last_setpoint_seq = 0
        self.slack_us = 0
        self.timed: list[tuple[int, int, int]] = []  # (release µs, seq, slack µs)
        self.counts: Sequence[int] = [2048] * 6
        self.counts_at: Callable[[float], Sequence[int]] | None = None
        self.currents: Sequence[float] = [0.0] * 12
        self.streaming = True
        self._inject: list[bytes] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    # -------------------------------------------------------------- test API

    def messages(self, kind: type | None = None) -> list[Any]:
        with self.lock:
            return [f.message for f in self.frames if kind is None or isinstance(f.message, kind)]

    def clear(self) -> None:
        with self.lock:
            self.frames.clear()

    def inject(self, data: bytes) -> None:
        """Write ``data`` between two STATE frames."""
        with self.lock:
            self._inject.append(data)

    def skip_seq(self) -> None:
        """Consume one STATE sequence number without sending it."""
        with self.lock:
            self.seq = (self.seq + 1) % 65536

    def corrupted_state_frame(self) -> bytes:
        """The next STATE with one body byte inverted before COBS: valid framing, bad CRC
        (its sequence number is used up)."""
        with self.lock:
            payload = bytearray(cobs.decode(self._state_frame()[:-1]))
        payload[8] ^= 0xFF
        return cobs.encode(bytes(payload)) + b'\x00'

    def close(self) -> None:
        """Stop and close both pty ends: the port vanishes."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        for fd in (self.master, self.slave):
            with contextlib.suppress(OSError):
                os.close(fd)

    # -------------------------------------------------------------- firmware

    def _write(self, data: bytes) -> None:
        # Buffer full / nobody reading: a UART just transmits into the void.
        with contextlib.suppress(OSError):
            os.write(self.master, data)

    def _state_frame(self) -> bytes:
        self.time_us = (self.time_us + self.period_us) % (1 << 32)
        while self.timed and self.timed[0][0] <= self.time_us:  # SETPOINT_ATs now due
            _, self.last_setpoint_seq, self.slack_us = self.timed.pop(0)
        counts = self.counts_at(self.time_us * 1e-6) if self.counts_at else self.counts
        faults = FaultFlags.ENABLED if self.enabled else FaultFlags(0)
        state = State(self.time_us, tuple(counts), tuple(self.currents), 48.0, int(faults),
                      self.last_setpoint_seq, self.slack_us)
        frame = encode_frame(state, self.seq)
        self.seq = (self.seq + 1) % 65536
        return frame

    def _reply(self, message: Any) -> None:
        self._write(encode_frame(message, self.seq))
        self.seq = (self.seq + 1) % 65536

    def _handle(self, frame: Frame) -> None:
        message = frame.message
        self.frames.append(frame)
        if isinstance(message, Config):
            ok = not message.mcu_range_errors()
            self._reply(Ack(frame.seq, int(frame.type), AckStatus.OK if ok else AckStatus.RANGE))
        elif isinstance(message, Enable):
            self.enabled = bool(message.enabled)
            self._reply(Ack(frame.seq, int(frame.type), AckStatus.OK))
        elif isinstance(message, Heartbeat):
            self._reply(HeartbeatAck(message.host_time_us, self.time_us))
        elif isinstance(message, Setpoint):
            if self.enabled:
                self.last_setpoint_seq, self.slack_us, self.timed = frame.seq, 0, []
            else:
                self._reply(Ack(frame.seq, int(frame.type), AckStatus.DISABLED))
        elif isinstance(message, SetpointAt):
            ahead = message.release_mcu_time_us - self.time_us  # no wrap in these tests
            # STATE's i16 saturates, as the firmware's does (a loaded host answers > 33 ms late)
            ahead = min(0x7FFF, max(-0x8000, ahead))
            if not self.enabled:
                self._reply(Ack(frame.seq, int(frame.type), AckStatus.DISABLED))
            elif ahead <= 0:
                self.last_setpoint_seq, self.slack_us = frame.seq, ahead
            else:
                self.timed = [t for t in self.timed if t[0] < message.release_mcu_time_us]
                self.timed.append((message.release_mcu_time_us, frame.seq, ahead))

    def _run(self) -> None:
        period = self.period_us * 1e-6
        next_t = time.monotonic()
        while not self._stop.is_set():
            timeout = max(0.0, min(next_t - time.monotonic(), 0.01))
            readable, _, _ = select.select([self.master], [], [], timeout)
            if readable:
                try:
                    data = os.read(self.master, 4096)
                except OSError:
                    data = b''
                with self.lock:
                    for frame in self.decoder.feed(data):
                        self._handle(frame)
            now = time.monotonic()
            if now >= next_t:
                next_t = max(next_t + period, now - 0.05)
                with self.lock:
                    if self.streaming:
                        self._write(self._state_frame())
                    for data in self._inject:
                        self._write(data)
                    self._inject.clear()


# ------------------------------------------------------------------------------ helpers


def point(link: Path, target: str) -> None:
    """Atomically (re-)point the symlink ``link`` at ``target``."""
    tmp = link.with_suffix('.tmp')
    if tmp.is_symlink():
        tmp.unlink()
    tmp.symlink_to(target)
    os.replace(tmp, link)


def new_mcu(mcus: list[FakeMcu], link: Path | None = None) -> FakeMcu:
    mcu = FakeMcu()
    mcus.append(mcu)
    if link is not None:
        point(link, mcu.path)
    return mcu


def bridge(ros: RosHarness, port: str, **parameters: Any) -> HwBridgeNode:
    values = {'port': port, 'autostart': False, 'state_rate_hz': STATE_RATE_HZ,
              'link_timeout_s': LENIENT_TIMEOUT_S}
    values.update(parameters)
    return ros.add_node(HwBridgeNode(**ros.node_kwargs(**values)))


def transition(ros: RosHarness, transition_id: int) -> bool:
    request = ChangeState.Request(transition=Transition(id=transition_id))
    return bool(ros.call(ChangeState, f'{NODE}/change_state', request).success)


def lifecycle_state(ros: RosHarness) -> int:
    return int(ros.call(GetState, f'{NODE}/get_state', GetState.Request()).current_state.id)


def last_status(diagnostics: Any) -> DiagnosticStatus | None:
    statuses = list(diagnostic_status(diagnostics, NODE))
    return statuses[-1] if statuses else None


def wait_diag(ros: RosHarness, diagnostics: Any, predicate: Callable[[DiagnosticStatus,
              dict[str, str]], bool], timeout: float = 5.0, message: str = '') -> DiagnosticStatus:
    def check() -> DiagnosticStatus | None:
        status = last_status(diagnostics)
        if status is not None and predicate(status, diagnostic_values(status)):
            return status
        return None
    return ros.spin_until(check, timeout, message or 'diagnostics')


def activate(ros: RosHarness) -> None:
    assert transition(ros, Transition.TRANSITION_CONFIGURE)
    assert transition(ros, Transition.TRANSITION_ACTIVATE)


def coil_command(currents: Sequence[float], stamp: Any = None,
                 names: Sequence[str] = COIL_LABELS) -> JointState:
    """A ``coil_current_command``: ``effort`` = ``currents`` (A) of the coils ``names``,
    stamped with ``stamp`` (default zero: a command that answers no state)."""
    msg = JointState(name=list(names), effort=[float(value) for value in currents])
    if stamp is not None:
        msg.header.stamp = stamp
    return msg


def answer_states(ros: RosHarness, currents: Sequence[float],
                  timeout: float = 5.0) -> list[int]:
    """Make the probe answer every joint_states with a command stamped like it (what the
    allocator does), once the bridge subscribes; returns the list of answered stamps, ns."""
    publisher = ros.publisher(JointState, '/spine/coil_current_command')
    answered: list[int] = []

    def answer(state: JointState) -> None:
        answered.append(state.header.stamp.sec * 1_000_000_000 + state.header.stamp.nanosec)
        publisher.publish(coil_command(currents, state.header.stamp))

    ros.probe.create_subscription(JointState, '/spine/joint_states', answer, 10)
    ros.wait_for_subscribers(publisher, timeout=timeout)
    return answered


def setpoint_of(currents: Sequence[float]) -> Setpoint:
    """The SETPOINT the bridge sends for the 10 graph ``currents`` (module 6 at 0 A)."""
    return Setpoint((*currents, 0.0, 0.0))
