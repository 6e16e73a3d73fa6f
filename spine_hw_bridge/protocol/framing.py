"""Wire protocol v1 framing: ``COBS(payload) + b'\\x00'`` with the header and the CRC-32,
frame sizes and link utilisation, and the incremental receiver :class:`FrameDecoder`."""

from __future__ import annotations

import math
import struct
import zlib
from collections import Counter, deque
from collections.abc import Iterable

from cobs import cobs

from spine_hw_bridge.protocol.constants import (
    BITS_PER_BYTE,
    CRC_SIZE,
    DEFAULT_BAUD,
    HEADER_SIZE,
    MAX_ENCODED_FRAME_LEN,
    PROTOCOL_VERSION,
    MessageType,
)
from spine_hw_bridge.protocol.fixed_point import to_int
from spine_hw_bridge.protocol.messages import (
    BODY_SIZES,
    MESSAGE_CLASSES,
    Frame,
    FrameError,
    Message,
)


def crc32(data: bytes) -> int:
    """CRC-32/ISO-HDLC of ``data`` (poly 0x04C11DB7 reflected, init and xorout 0xFFFFFFFF)."""
    return zlib.crc32(data) & 0xFFFFFFFF


def encode_payload(message: Message, seq: int) -> bytes:
    """The payload before COBS: header, body, CRC-32 (LE). Raises ``ValueError`` naming the
    field when a value is out of range."""
    cls = MESSAGE_CLASSES.get(getattr(message, 'TYPE', None))
    if cls is None or not isinstance(message, cls):
        raise TypeError(f'not a protocol message: {message!r}')
    seq = to_int('seq', seq, 0, 0xFFFF)
    head = struct.pack('<BBH', PROTOCOL_VERSION, int(message.TYPE), seq) + message.pack()
    return head + struct.pack('<I', zlib.crc32(head))


def encode_frame(message: Message, seq: int) -> bytes:
    """``COBS(payload) + b'\\x00'``, ready to write to the port."""
    return cobs.encode(encode_payload(message, seq)) + b'\x00'


def wire_size(message_type: MessageType) -> int:
    """Bytes on the wire of one frame of ``message_type`` (COBS overhead + delimiter incl.)."""
    payload = HEADER_SIZE + BODY_SIZES[MessageType(message_type)] + CRC_SIZE
    return payload + max(1, math.ceil(payload / 254)) + 1


def link_utilisation(message_type: MessageType, rate_hz: float, baud: int = DEFAULT_BAUD) -> float:
    """Fraction of one UART direction's capacity (8N1) used by ``rate_hz`` frames/s."""
    return wire_size(message_type) * BITS_PER_BYTE * rate_hz / baud


def max_frame_rate_hz(message_type: MessageType, baud: int = DEFAULT_BAUD) -> float:
    """Highest rate of back-to-back frames of ``message_type`` one direction carries, Hz."""
    return baud / (wire_size(message_type) * BITS_PER_BYTE)


def decode_payload(payload: bytes, accept: Iterable[int] | None = None) -> Frame:
    """Check and decode one payload (after COBS decoding). Raises :class:`FrameError`.

    Check order: length ≥ 8 (``short``), CRC (``crc``), version (``version``), type known and
    in ``accept`` (``type``), body length (``length``), field values (``value``).
    """
    if len(payload) < HEADER_SIZE + CRC_SIZE:
        raise FrameError('short', f'payload of {len(payload)} bytes is shorter than 8')
    (received_crc,) = struct.unpack_from('<I', payload, len(payload) - CRC_SIZE)
    if zlib.crc32(payload[:-CRC_SIZE]) != received_crc:
        raise FrameError('crc', 'CRC mismatch')
    version, raw_type, seq = struct.unpack_from('<BBH', payload)
    if version != PROTOCOL_VERSION:
        raise FrameError('version', f'protocol version {version} (expected 1)', seq=seq,
                         msg_type=raw_type)
    try:
        msg_type = MessageType(raw_type)
    except ValueError:
        msg_type = None
    if msg_type is None or (accept is not None and msg_type not in accept):
        raise FrameError('type', f'message type 0x{raw_type:02X} not accepted', seq=seq,
                         msg_type=raw_type)
    body = payload[HEADER_SIZE:-CRC_SIZE]
    if len(body) != BODY_SIZES[msg_type]:
        raise FrameError('length', f'{msg_type.name} body of {len(body)} bytes '
                         f'(expected {BODY_SIZES[msg_type]})', seq=seq, msg_type=raw_type)
    message = MESSAGE_CLASSES[msg_type].unpack(body)
    return Frame(seq, message)


class FrameDecoder:
    """Incremental receiver: feed it whatever the port returned, get the complete valid frames.

    Never raises on any byte input; an invalid frame is dropped and counted, and decoding
    resumes after the next ``0x00``. Empty frames (consecutive delimiters) are ignored
    silently (a sender may send a lone ``0x00`` to flush a receiver).

    Counters (cumulative, ``reset_counters()`` zeroes them):
        frames_ok: frames yielded.
        crc_errors: frames with a CRC mismatch.
        framing_errors: bad COBS, payload shorter than 8 B, wrong body length, unknown or not
            accepted type, bad version, invalid field value, and runs of more than
            ``max_frame_len`` bytes without a delimiter (one error per run).
        bytes_discarded: encoded bytes of every rejected frame or over-long run (delimiters not
            counted), plus bytes still buffered when :meth:`reset` drops them.
        error_kinds: ``Counter`` of :attr:`FrameError.kind` (``'overflow'`` for over-long runs).
        rejected_types: recent ``(seq, type)`` of well-formed frames (CRC ok) with an unknown or
            not accepted type — what an MCU answers with ACK BAD_TYPE (at most 64 kept).

    Args:
        accept: message types to yield (e.g. :data:`HOST_TO_MCU` on the MCU side); others count
            as framing errors. ``None`` accepts every v1 type.
        max_frame_len: longest encoded frame buffered, bytes.
    """

    def __init__(self, accept: Iterable[int] | None = None,
                 max_frame_len: int = MAX_ENCODED_FRAME_LEN) -> None:
        self.accept = None if accept is None else frozenset(accept)
        self.max_frame_len = int(max_frame_len)
        self._buf = bytearray()
        self._overflow = False
        self.rejected_types: deque[tuple[int, int]] = deque(maxlen=64)
        self.reset_counters()

    def reset_counters(self) -> None:
        self.frames_ok = 0
        self.crc_errors = 0
        self.framing_errors = 0
        self.bytes_discarded = 0
        self.error_kinds: Counter[str] = Counter()

    def reset(self) -> None:
        """Drop any partial frame (e.g. after reopening the port); counters are kept."""
        self.bytes_discarded += len(self._buf)
        self._buf.clear()
        self._overflow = False

    @property
    def buffered(self) -> int:
        """Bytes of the incomplete frame held, bytes."""
        return len(self._buf)

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Consume ``data``; return the frames completed by it, in order."""
        data = bytes(data)
        frames: list[Frame] = []
        start = 0
        while True:
            end = data.find(0, start)
            if end < 0:
                self._append(data, start, len(data))
                return frames
            self._append(data, start, end)
            self._end_of_frame(frames)
            start = end + 1

    def _append(self, data: bytes, start: int, end: int) -> None:
        if start >= end:
            return
        if self._overflow:
            self.bytes_discarded += end - start
            return
        self._buf += data[start:end]
        if len(self._buf) > self.max_frame_len:
            self._reject('overflow', len(self._buf))
            self._buf.clear()
            self._overflow = True

    def _reject(self, kind: str, nbytes: int) -> None:
        if kind == 'crc':
            self.crc_errors += 1
        else:
            self.framing_errors += 1
        self.error_kinds[kind] += 1
        self.bytes_discarded += nbytes

    def _end_of_frame(self, frames: list[Frame]) -> None:
        if self._overflow:
            self._overflow = False
            return
        if not self._buf:
            return
        encoded = bytes(self._buf)
        self._buf.clear()
        try:
            payload = cobs.decode(encoded)
        except cobs.DecodeError:
            self._reject('cobs', len(encoded))
            return
        try:
            frame = decode_payload(payload, self.accept)
        except FrameError as err:
            if err.kind == 'type' and err.seq is not None and err.msg_type is not None:
                self.rejected_types.append((err.seq, err.msg_type))
            self._reject(err.kind, len(encoded))
            return
        except (ValueError, struct.error):  # defensive: never raise on input
            self._reject('value', len(encoded))
            return
        self.frames_ok += 1
        frames.append(frame)
