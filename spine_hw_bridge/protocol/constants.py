"""Wire protocol v1: its constants (sizes, rates, the MCU's CONFIG ranges, power-up defaults
and fault thresholds) and enums (message types, ACK status, the STATE fault word)."""

from __future__ import annotations

from collections.abc import Iterable
from enum import IntEnum, IntFlag

PROTOCOL_VERSION = 1
"""Value of payload byte 0."""

HEADER_SIZE = 4
"""version (1) + type (1) + seq (2), bytes."""

CRC_SIZE = 4
"""CRC-32 trailer, bytes."""

MAX_ENCODED_FRAME_LEN = 256
"""Longest COBS-encoded frame (delimiter excluded) a receiver buffers, bytes. A run of more
non-zero bytes is discarded up to the next ``0x00`` and counted as one framing error. The
longest v1 frame (STATE) is 57 bytes encoded."""

DEFAULT_BAUD = 921_600
"""Default UART rate, baud (8N1)."""

BITS_PER_BYTE = 10
"""UART 8N1: start bit + 8 data bits + stop bit."""

NUM_COILS = 12
"""Coil channels in SETPOINT/STATE: module 1 coil 1, module 1 coil 2, ..., module 6 coil 2."""

NUM_JOINTS = 6
"""Encoder channels in STATE: joints 1..6."""

ADC_MAX = 4095
"""Largest 12-bit ADC count."""

SEQ_MODULUS = 1 << 16
"""Sequence numbers are u16 and wrap from 65535 to 0."""

# Ranges the MCU accepts in CONFIG (outside → ACK status RANGE, whole CONFIG refused).
MCU_MAX_CURRENT_LIMIT_A = 3.0
MCU_WATCHDOG_RANGE_S = (0.001, 1.0)
MCU_STATE_RATE_RANGE_HZ = (1, 2000)

# Firmware defaults at power-up (before any CONFIG).
DEFAULT_CURRENT_LIMIT_A = 3.0
DEFAULT_PI_KP_V_PER_A = 45.0
DEFAULT_PI_KI_V_PER_A_S = 6000.0
DEFAULT_WATCHDOG_S = 0.050
DEFAULT_STATE_RATE_HZ = 1000

# Firmware fault thresholds (compile-time constants of the firmware, documented values).
OVER_CURRENT_MARGIN_A = 0.5
OVER_CURRENT_FILTER_S = 0.001
UNDER_VOLTAGE_V = 40.0
UNDER_VOLTAGE_CLEAR_V = 42.0
ENCODER_RAIL_TIME_S = 0.005
ENCODER_FROZEN_TIME_S = 0.100


class MessageType(IntEnum):
    """Payload byte 1. Host → MCU types are 0x01..0x7F, MCU → host types 0x81..0xFF."""

    SETPOINT = 0x01
    ENABLE = 0x02
    HEARTBEAT = 0x03
    CONFIG = 0x04
    SETPOINT_AT = 0x05
    STATE = 0x81
    ACK = 0x82
    HEARTBEAT_ACK = 0x83


HOST_TO_MCU = frozenset(
    {MessageType.SETPOINT, MessageType.ENABLE, MessageType.HEARTBEAT, MessageType.CONFIG,
     MessageType.SETPOINT_AT})
"""Types the MCU accepts."""

MCU_TO_HOST = frozenset({MessageType.STATE, MessageType.ACK, MessageType.HEARTBEAT_ACK})
"""Types the host accepts."""


class AckStatus(IntEnum):
    """ACK status byte."""

    OK = 0
    LIMIT = 1      # SETPOINT refused: a value above the configured current limit
    RANGE = 2      # CONFIG refused: a field outside the MCU's accepted range
    BAD_TYPE = 3   # a well-formed frame (CRC ok, version 1) of a type the MCU does not accept
    DISABLED = 4   # SETPOINT refused: power stage disabled
    BOTH_COILS = 5  # SETPOINT refused: both coils of one module non-zero (never both)


class FaultFlags(IntFlag):
    """STATE fault/status word (u16)."""

    OVER_CURRENT = 1 << 0    # measured |current| > limit + margin; stage latched off
    WATCHDOG = 1 << 1        # no valid SETPOINT within the watchdog period; currents zeroed
    UNDER_VOLTAGE = 1 << 2   # bus voltage < 40 V; outputs held at zero
    ENCODER = 1 << 3         # any of ENCODER_J1..ENCODER_J6
    ENABLED = 1 << 4         # power stage enabled
    ENCODER_J1 = 1 << 8
    ENCODER_J2 = 1 << 9
    ENCODER_J3 = 1 << 10
    ENCODER_J4 = 1 << 11
    ENCODER_J5 = 1 << 12
    ENCODER_J6 = 1 << 13

    @staticmethod
    def encoder_joint(joint: int) -> FaultFlags:
        """Per-joint encoder fault bit of ``joint`` (1..6)."""
        if not 1 <= joint <= NUM_JOINTS:
            raise ValueError(f'joint: {joint} outside 1..{NUM_JOINTS}')
        return FaultFlags(1 << (7 + joint))

    @staticmethod
    def encoder_fault_joints(faults: int) -> list[int]:
        """Joints (1..6) whose per-joint encoder fault bit is set in ``faults``."""
        return [j for j in range(1, NUM_JOINTS + 1) if faults & (1 << (7 + j))]

    @staticmethod
    def from_encoder_mask(mask: Iterable[bool]) -> FaultFlags:
        """Per-joint bits (plus ENCODER if any) from a per-joint boolean fault mask."""
        flags = FaultFlags(0)
        for j, bad in enumerate(mask, start=1):
            if bad:
                flags |= FaultFlags.encoder_joint(j) | FaultFlags.ENCODER
        return flags
