"""A simulated host around the MCU emulator's firmware (:class:`Host`, an injected clock, s)
and frame helpers, shared by the test_mcu_emulator*.py files."""

from __future__ import annotations

import struct
import zlib

from cobs import cobs

from spine_hw_bridge.mcu_emulator import FirmwareOptions, McuFirmware
from spine_hw_bridge.protocol import (
    MCU_TO_HOST,
    Ack,
    AckStatus,
    Enable,
    FrameDecoder,
    HeartbeatAck,
    MessageType,
    SequenceTracker,
    Setpoint,
    State,
    encode_frame,
)

MS = 1e-3


def currents(**channels: float) -> tuple[float, ...]:
    """12 set-points, A, from ``c0=1.0`` style keyword arguments (channel index)."""
    values = [0.0] * 12
    for name, value in channels.items():
        values[int(name[1:])] = value
    return tuple(values)


class Host:
    """A simulated host around a firmware with an injected clock (s)."""

    def __init__(self, options: FirmwareOptions | None = None) -> None:
        self.fw = McuFirmware(options=options)
        self.t = 0.0
        self.seq = 0
        self.decoder = FrameDecoder(accept=MCU_TO_HOST)
        self.tracker = SequenceTracker()
        self.states: list[State] = []
        self.acks: list[Ack] = []
        self.heartbeat_acks: list[HeartbeatAck] = []
        self.seqs: list[int] = []
        self.fw.tick(self.t)

    def send(self, message, seq: int | None = None) -> int:
        """Send one frame now; return its seq."""
        seq = self.seq if seq is None else seq
        self.seq = (seq + 1) & 0xFFFF
        self.fw.receive(encode_frame(message, seq), self.t)
        self.collect()
        return seq

    def send_raw(self, data: bytes) -> None:
        self.fw.receive(data, self.t)
        self.collect()

    def collect(self) -> None:
        for frame in self.decoder.feed(self.fw.tick(self.t)):
            self.tracker.update(frame.seq)
            self.seqs.append(frame.seq)
            message = frame.message
            if isinstance(message, State):
                self.states.append(message)
            elif isinstance(message, Ack):
                self.acks.append(message)
            else:
                self.heartbeat_acks.append(message)

    def run(self, duration_s: float, setpoint: tuple[float, ...] | None = None,
            step_s: float = MS) -> None:
        """Advance ``duration_s``, sending ``setpoint`` every ``step_s`` if given."""
        end = self.t + duration_s
        while self.t < end - 1e-9:
            self.t = min(end, self.t + step_s)
            if setpoint is not None:
                self.send(Setpoint(setpoint))
            else:
                self.collect()

    @property
    def last(self) -> State:
        return self.states[-1]

    def enable(self) -> None:
        seq = self.send(Enable(True))
        assert self.acks[-1] == Ack(seq, MessageType.ENABLE, AckStatus.OK)


def raw_frame(version: int, msg_type: int, seq: int, body: bytes) -> bytes:
    """A wire frame with arbitrary header fields and a valid CRC."""
    head = struct.pack('<BBH', version, msg_type, seq) + body
    return cobs.encode(head + struct.pack('<I', zlib.crc32(head))) + b'\x00'
