"""The emulated firmware's fast paths of the codec: a STATE packed from its raw wire fields in
one struct call, and a lone whole SETPOINT/SETPOINT_AT frame decoded without the
``FrameDecoder``; both give exactly what :mod:`spine_hw_bridge.protocol` gives (tested).

Part of :mod:`spine_hw_bridge.mcu_emulator` (its docstring describes the whole emulator)."""

from __future__ import annotations

import struct
import zlib

from cobs import cobs

from spine_hw_bridge.protocol import (
    PROTOCOL_VERSION,
    MessageType,
    Setpoint,
    SetpointAt,
    State,
    wire_size,
)

_STATE_PAYLOAD = struct.Struct('<BBH' + State.STRUCT.format.lstrip('<'))
"""Header + body of a STATE payload (CRC excluded), packed in one call by
:func:`state_frame`."""

_CRC = struct.Struct('<I')

_SETPOINT_PAYLOAD = struct.Struct('<BBH' + Setpoint.STRUCT.format.lstrip('<') + 'I')
"""A whole SETPOINT payload (header, body, CRC): the fast receive path."""

_SETPOINT_WIRE_SIZE = wire_size(MessageType.SETPOINT)

_SETPOINT_AT_PAYLOAD = struct.Struct('<BBH' + SetpointAt.STRUCT.format.lstrip('<') + 'I')
"""A whole SETPOINT_AT payload: the fast receive path, as for SETPOINT."""

_SETPOINT_AT_WIRE_SIZE = wire_size(MessageType.SETPOINT_AT)


def state_frame(fields: tuple[int, ...], seq: int) -> bytes:
    """The wire frame of a STATE whose raw fields (in range by construction) are
    ``fields``: what ``encode_frame(State(...), seq)`` gives, without its per-field
    validation (one pack, one CRC, one COBS encode)."""
    head = _STATE_PAYLOAD.pack(PROTOCOL_VERSION, MessageType.STATE, seq, *fields)
    return cobs.encode(head + _CRC.pack(zlib.crc32(head))) + b'\x00'


def decode_setpoint_frame(data: bytes) -> tuple[MessageType, int, list[int]] | None:
    """``data`` as exactly one whole valid SETPOINT or SETPOINT_AT frame (delimiter
    included): its type, sequence number and raw body fields (mA; a SETPOINT_AT's release
    time first), checked as :func:`~spine_hw_bridge.protocol.decode_payload` checks (COBS,
    length, CRC, version, type). None for anything else."""
    size = len(data) if type(data) is bytes else 0
    if size == _SETPOINT_WIRE_SIZE:
        layout, expected = _SETPOINT_PAYLOAD, MessageType.SETPOINT
    elif size == _SETPOINT_AT_WIRE_SIZE:
        layout, expected = _SETPOINT_AT_PAYLOAD, MessageType.SETPOINT_AT
    else:
        return None
    if data.find(0) != size - 1:
        return None
    try:
        payload = cobs.decode(data[:-1])
    except cobs.DecodeError:
        return None
    if len(payload) != layout.size:
        return None
    version, kind, seq, *raw, crc = layout.unpack(payload)
    if (version != PROTOCOL_VERSION or kind != expected
            or zlib.crc32(payload[:-_CRC.size]) != crc):
        return None
    return expected, seq, raw
