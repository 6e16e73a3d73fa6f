"""Wire protocol v1: the message dataclasses (SI values) and their body codecs, the decoded
:class:`Frame`, and field dictionaries for test vectors and logs."""

from __future__ import annotations

import struct
from dataclasses import dataclass, fields
from enum import IntEnum, IntFlag
from typing import Any, ClassVar

import numpy as np

from spine_hw_bridge.protocol.constants import (
    ADC_MAX,
    DEFAULT_CURRENT_LIMIT_A,
    DEFAULT_PI_KI_V_PER_A_S,
    DEFAULT_PI_KP_V_PER_A,
    DEFAULT_STATE_RATE_HZ,
    DEFAULT_WATCHDOG_S,
    MCU_MAX_CURRENT_LIMIT_A,
    MCU_STATE_RATE_RANGE_HZ,
    MCU_WATCHDOG_RANGE_S,
    NUM_COILS,
    NUM_JOINTS,
    AckStatus,
    FaultFlags,
    MessageType,
)
from spine_hw_bridge.protocol.fixed_point import (
    CENTI_U16_V,
    KI_FIXED,
    KP_FIXED,
    MILLI_I16,
    MILLI_U16,
    WATCHDOG_FIXED,
    as_tuple,
    to_int,
    to_ints,
)


class FrameError(Exception):
    """A received frame is invalid. ``kind`` is one of ``'cobs'``, ``'short'``, ``'crc'``,
    ``'version'``, ``'type'``, ``'length'``, ``'value'``; only ``'crc'`` counts as a CRC
    error, the others as framing errors."""

    def __init__(self, kind: str, message: str, *, seq: int | None = None,
                 msg_type: int | None = None) -> None:
        super().__init__(message)
        self.kind = kind
        self.seq = seq
        self.msg_type = msg_type


@dataclass(frozen=True)
class Setpoint:
    """SETPOINT (0x01, host → MCU, body 24 B): coil current set-points.

    Attributes:
        currents_a: 12 set-points, A, each 0..65.535 (u16, 1 mA/LSB), order module 1 coil 1,
            module 1 coil 2, ..., module 6 coil 2 (the host keeps module 6 at 0). The MCU
            refuses the whole frame if any value exceeds its current limit (ACK LIMIT) or
            both coils of a module are non-zero (ACK BOTH_COILS).
    """

    currents_a: tuple[float, ...]
    TYPE: ClassVar[MessageType] = MessageType.SETPOINT
    STRUCT: ClassVar[struct.Struct] = struct.Struct('<12H')

    def __post_init__(self) -> None:
        object.__setattr__(self, 'currents_a', as_tuple('currents_a', self.currents_a, NUM_COILS))

    def pack(self) -> bytes:
        return self.STRUCT.pack(*MILLI_U16.to_raws('currents_a', self.currents_a))

    @classmethod
    def unpack(cls, body: bytes) -> Setpoint:
        return cls(tuple([r / 1000 for r in cls.STRUCT.unpack(body)]))


@dataclass(frozen=True)
class SetpointAt:
    """SETPOINT_AT (0x05, host → MCU, body 28 B): coil current set-points that act from a
    given MCU time (a jitter buffer on the MCU, docs/wire_protocol.md §7.4).

    Attributes:
        release_mcu_time_us: MCU time (u32 µs, the clock of STATE ``mcu_time_us``; wraps)
            from which the set-points act. One already past acts at once.
        currents_a: 12 set-points, A, as :class:`Setpoint`.
    """

    release_mcu_time_us: int
    currents_a: tuple[float, ...]
    TYPE: ClassVar[MessageType] = MessageType.SETPOINT_AT
    STRUCT: ClassVar[struct.Struct] = struct.Struct('<I12H')

    def __post_init__(self) -> None:
        object.__setattr__(self, 'currents_a', as_tuple('currents_a', self.currents_a, NUM_COILS))

    def pack(self) -> bytes:
        return self.STRUCT.pack(
            to_int('release_mcu_time_us', self.release_mcu_time_us, 0, 0xFFFFFFFF, 'µs'),
            *MILLI_U16.to_raws('currents_a', self.currents_a))

    @classmethod
    def unpack(cls, body: bytes) -> SetpointAt:
        raw = cls.STRUCT.unpack(body)
        return cls(raw[0], tuple([r / 1000 for r in raw[1:]]))


@dataclass(frozen=True)
class Enable:
    """ENABLE (0x02, host → MCU, body 1 B): u8 1 = enable the power stage, 0 = disable
    (currents zero, PI integrators reset). Any other byte value is a malformed frame."""

    enabled: bool
    TYPE: ClassVar[MessageType] = MessageType.ENABLE
    STRUCT: ClassVar[struct.Struct] = struct.Struct('<B')

    def pack(self) -> bytes:
        if not isinstance(self.enabled, bool | np.bool_ | int) or self.enabled not in (0, 1):
            raise ValueError(f'enabled: {self.enabled!r} is not a bool')
        return self.STRUCT.pack(1 if self.enabled else 0)

    @classmethod
    def unpack(cls, body: bytes) -> Enable:
        (value,) = cls.STRUCT.unpack(body)
        if value not in (0, 1):
            raise FrameError('value', f'enabled: byte {value} is neither 0 nor 1')
        return cls(bool(value))


@dataclass(frozen=True)
class Heartbeat:
    """HEARTBEAT (0x03, host → MCU, body 4 B). Does not feed the set-point watchdog.

    Attributes:
        host_time_us: host timestamp, µs, u32 (the host sends its clock modulo 2³²); echoed
            in :class:`HeartbeatAck` for the round-trip latency.
    """

    host_time_us: int
    TYPE: ClassVar[MessageType] = MessageType.HEARTBEAT
    STRUCT: ClassVar[struct.Struct] = struct.Struct('<I')

    def pack(self) -> bytes:
        return self.STRUCT.pack(to_int('host_time_us', self.host_time_us, 0, 0xFFFFFFFF, 'µs'))

    @classmethod
    def unpack(cls, body: bytes) -> Heartbeat:
        return cls(*cls.STRUCT.unpack(body))


@dataclass(frozen=True)
class Config:
    """CONFIG (0x04, host → MCU, body 12 B). Applied whole (ACK OK) or refused whole (ACK
    RANGE) — see :meth:`mcu_range_errors` for the ranges the MCU accepts.

    Attributes:
        current_limit_a: set-point limit, A (u16, 1 mA/LSB; MCU accepts 0..3.000).
        pi_kp_v_per_a: current-loop proportional gain, V/A (u16, 1 mV/A per LSB, 0..65.535).
        pi_ki_v_per_a_s: current-loop integral gain, V/(A·s) (u32, 1 mV/(A·s) per LSB).
        watchdog_s: set-point watchdog period, s (u16, 1 ms/LSB; MCU accepts 0.001..1.000).
        state_rate_hz: STATE streaming rate, Hz (u16; MCU accepts 1..2000).
    """

    current_limit_a: float = DEFAULT_CURRENT_LIMIT_A
    pi_kp_v_per_a: float = DEFAULT_PI_KP_V_PER_A
    pi_ki_v_per_a_s: float = DEFAULT_PI_KI_V_PER_A_S
    watchdog_s: float = DEFAULT_WATCHDOG_S
    state_rate_hz: int = DEFAULT_STATE_RATE_HZ
    TYPE: ClassVar[MessageType] = MessageType.CONFIG
    STRUCT: ClassVar[struct.Struct] = struct.Struct('<HHIHH')

    def pack(self) -> bytes:
        return self.STRUCT.pack(
            MILLI_U16.to_raw('current_limit_a', self.current_limit_a),
            KP_FIXED.to_raw('pi_kp_v_per_a', self.pi_kp_v_per_a),
            KI_FIXED.to_raw('pi_ki_v_per_a_s', self.pi_ki_v_per_a_s),
            WATCHDOG_FIXED.to_raw('watchdog_s', self.watchdog_s),
            to_int('state_rate_hz', self.state_rate_hz, 0, 0xFFFF, 'Hz'),
        )

    @classmethod
    def unpack(cls, body: bytes) -> Config:
        limit, kp, ki, wd, rate = cls.STRUCT.unpack(body)
        return cls(MILLI_U16.to_si(limit), KP_FIXED.to_si(kp), KI_FIXED.to_si(ki),
                   WATCHDOG_FIXED.to_si(wd), rate)

    def mcu_range_errors(self) -> list[str]:
        """Reasons the MCU would refuse this CONFIG with ACK RANGE (empty list: accepted).

        Checked on the values as they go on the wire (after rounding to the LSB).
        """
        wire = Config.unpack(self.pack())
        errors = []
        if wire.current_limit_a > MCU_MAX_CURRENT_LIMIT_A:
            errors.append(f'current_limit_a: {wire.current_limit_a} A outside 0..'
                          f'{MCU_MAX_CURRENT_LIMIT_A} A')
        lo, hi = MCU_WATCHDOG_RANGE_S
        if not lo <= wire.watchdog_s <= hi:
            errors.append(f'watchdog_s: {wire.watchdog_s} s outside {lo}..{hi} s')
        lo_r, hi_r = MCU_STATE_RATE_RANGE_HZ
        if not lo_r <= wire.state_rate_hz <= hi_r:
            errors.append(f'state_rate_hz: {wire.state_rate_hz} Hz outside {lo_r}..{hi_r} Hz')
        return errors


@dataclass(frozen=True)
class State:
    """STATE (0x81, MCU → host, body 48 B), streamed at ``state_rate_hz``.

    Attributes:
        mcu_time_us: MCU time of the sample, µs, u32 (wraps every 2³² µs ≈ 71.6 min).
        encoder_counts: 6 raw 12-bit ADC counts (0..4095) of the sinusoidal magnetic sensors,
            joints 1..6 (u16 each).
        coil_currents_a: 12 measured coil currents, A (i16, 1 mA/LSB, −32.768..32.767), coil
            order as :class:`Setpoint`.
        bus_voltage_v: bus voltage, V (u16, 10 mV/LSB, 0..655.35).
        faults: :class:`FaultFlags` word (u16).
        last_setpoint_seq: sequence number of the last SETPOINT applied (u16; 0 before any).
        setpoint_slack_us: for a SETPOINT_AT applied as ``last_setpoint_seq``, its release
            time minus the MCU time it arrived, µs (i16, saturated; negative: it arrived late
            and acted on arrival); 0 for a plain SETPOINT. The host's measure of how early its
            timed set-points arrive.
    """

    mcu_time_us: int
    encoder_counts: tuple[int, ...]
    coil_currents_a: tuple[float, ...]
    bus_voltage_v: float
    faults: int
    last_setpoint_seq: int
    setpoint_slack_us: int = 0
    TYPE: ClassVar[MessageType] = MessageType.STATE
    STRUCT: ClassVar[struct.Struct] = struct.Struct('<I6H12hHHHh')

    def __post_init__(self) -> None:
        object.__setattr__(self, 'encoder_counts',
                           as_tuple('encoder_counts', self.encoder_counts, NUM_JOINTS))
        object.__setattr__(self, 'coil_currents_a',
                           as_tuple('coil_currents_a', self.coil_currents_a, NUM_COILS))

    def pack(self) -> bytes:
        return self.STRUCT.pack(
            to_int('mcu_time_us', self.mcu_time_us, 0, 0xFFFFFFFF, 'µs'),
            *to_ints('encoder_counts', self.encoder_counts, 0, ADC_MAX),
            *MILLI_I16.to_raws('coil_currents_a', self.coil_currents_a),
            CENTI_U16_V.to_raw('bus_voltage_v', self.bus_voltage_v),
            to_int('faults', self.faults, 0, 0xFFFF),
            to_int('last_setpoint_seq', self.last_setpoint_seq, 0, 0xFFFF),
            to_int('setpoint_slack_us', self.setpoint_slack_us, -0x8000, 0x7FFF, 'µs'),
        )

    @classmethod
    def unpack(cls, body: bytes) -> State:
        raw = cls.STRUCT.unpack(body)
        return cls(
            mcu_time_us=raw[0],
            encoder_counts=tuple(raw[1:7]),
            coil_currents_a=tuple([r / 1000 for r in raw[7:19]]),
            bus_voltage_v=raw[19] / 100,
            faults=FaultFlags(raw[20]),
            last_setpoint_seq=raw[21],
            setpoint_slack_us=raw[22],
        )


@dataclass(frozen=True)
class Ack:
    """ACK (0x82, MCU → host, body 4 B).

    Attributes:
        seq: sequence number of the acknowledged host frame (u16).
        acked_type: its message type (u8; a :class:`MessageType`, or the raw value for
            BAD_TYPE of an unknown type).
        status: :class:`AckStatus` (u8; an unknown value is kept as int).
    """

    seq: int
    acked_type: int
    status: int
    TYPE: ClassVar[MessageType] = MessageType.ACK
    STRUCT: ClassVar[struct.Struct] = struct.Struct('<HBB')

    def pack(self) -> bytes:
        return self.STRUCT.pack(to_int('seq', self.seq, 0, 0xFFFF),
                                to_int('acked_type', self.acked_type, 0, 0xFF),
                                to_int('status', self.status, 0, 0xFF))

    @classmethod
    def unpack(cls, body: bytes) -> Ack:
        seq, acked_type, status = cls.STRUCT.unpack(body)
        return cls(seq, _enum_or_int(MessageType, acked_type), _enum_or_int(AckStatus, status))


@dataclass(frozen=True)
class HeartbeatAck:
    """HEARTBEAT_ACK (0x83, MCU → host, body 8 B).

    Attributes:
        host_time_us: the HEARTBEAT's host timestamp, µs, echoed unchanged (u32).
        mcu_time_us: MCU time when the HEARTBEAT was processed, µs (u32).
    """

    host_time_us: int
    mcu_time_us: int
    TYPE: ClassVar[MessageType] = MessageType.HEARTBEAT_ACK
    STRUCT: ClassVar[struct.Struct] = struct.Struct('<II')

    def pack(self) -> bytes:
        return self.STRUCT.pack(
            to_int('host_time_us', self.host_time_us, 0, 0xFFFFFFFF, 'µs'),
            to_int('mcu_time_us', self.mcu_time_us, 0, 0xFFFFFFFF, 'µs'))

    @classmethod
    def unpack(cls, body: bytes) -> HeartbeatAck:
        return cls(*cls.STRUCT.unpack(body))


Message = Setpoint | SetpointAt | Enable | Heartbeat | Config | State | Ack | HeartbeatAck

MESSAGE_CLASSES: dict[MessageType, type] = {
    cls.TYPE: cls for cls in (Setpoint, SetpointAt, Enable, Heartbeat, Config, State, Ack,
                              HeartbeatAck)}
"""Message class per type."""

BODY_SIZES: dict[MessageType, int] = {t: c.STRUCT.size for t, c in MESSAGE_CLASSES.items()}
"""Body size per type, bytes."""


def _enum_or_int(enum: type[IntEnum], value: int) -> int:
    try:
        return enum(value)
    except ValueError:
        return value


@dataclass(frozen=True)
class Frame:
    """A decoded frame: its sequence number (u16) and message."""

    seq: int
    message: Message

    @property
    def type(self) -> MessageType:
        return self.message.TYPE



def message_to_fields(message: Message) -> dict[str, Any]:
    """JSON-friendly fields of ``message`` (tuples → lists, enums/flags → int)."""
    out: dict[str, Any] = {}
    for item in fields(message):
        name = item.name
        value = getattr(message, name)
        if isinstance(value, tuple):
            value = list(value)
        elif isinstance(value, bool):
            pass
        elif isinstance(value, IntEnum | IntFlag):
            value = int(value)
        out[name] = value
    return out


def message_from_fields(message_type: str | int, values: dict[str, Any]) -> Message:
    """Build a message from its type (name such as ``'STATE'`` or number) and fields."""
    msg_type = MessageType[message_type] if isinstance(message_type, str) else MessageType(
        message_type)
    kwargs = {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}
    return MESSAGE_CLASSES[msg_type](**kwargs)
