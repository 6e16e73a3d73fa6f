"""Link faults: dropped, corrupted and delayed frames, and the UART wire's byte timing.

Part of :mod:`spine_hw_bridge.mcu_emulator` (its docstring describes the whole emulator)."""

from __future__ import annotations

import math
import random
from collections import deque
from typing import Any

from cobs import cobs

from spine_hw_bridge.protocol import (
    MessageType,
)


def split_frames(data: bytes) -> list[bytes]:
    """Split concatenated wire frames into frames, each ending with its ``0x00``."""
    parts = data.split(b'\x00')
    return [p + b'\x00' for p in parts[:-1] if p]


def corrupt_frame(frame: bytes, rng: random.Random) -> bytes:
    """Flip one random bit of the payload and re-encode (COBS + delimiter): the receiver sees a
    well-framed payload of the right length whose CRC fails, i.e. exactly one CRC error
    (CRC-32 detects every single-bit error)."""
    payload = bytearray(cobs.decode(frame[:-1]))
    index = rng.randrange(len(payload))
    payload[index] ^= 1 << rng.randrange(8)
    return cobs.encode(bytes(payload)) + b'\x00'


def frame_type(frame: bytes) -> int | None:
    """Message type octet of a wire frame (None if it does not COBS-decode)."""
    # Version and type are never 0, so in a well-formed frame the first COBS block holds
    # both (code byte >= 3): the type is then the frame's third byte, no decoding needed.
    if len(frame) > 3 and 3 <= frame[0] < len(frame):
        return frame[2]
    try:
        payload = cobs.decode(frame[:-1])
    except cobs.DecodeError:
        return None
    return payload[1] if len(payload) > 1 else None


class FaultInjector:
    """Outgoing link faults: drop and corrupt fractions of frames, latency with jitter.

    Args:
        drop_fraction: probability that a STATE frame is dropped (never written; its seq is
            used, so the host counts it as a gap), 0..1.
        corrupt_fraction: probability that a frame is corrupted with :func:`corrupt_frame`,
            0..1 (a frame is first considered for dropping, then for corruption).
        latency_s: delay of every outgoing frame, s, ≥ 0.
        jitter_s: uniform ± jitter on each write's delay, s, in [0, ``latency_s``]; frames
            stay in order (a write is never released before the one before it).
        all_types: apply drop/corrupt to every frame type, not only STATE (ACK and
            HEARTBEAT_ACK are spared by default so configuration handshakes still work).
        seed: seed of the fault generator.

    Counters: ``dropped``, ``corrupted``, ``frames`` (seen: the 0x00 delimiters pushed).
    """

    def __init__(self, drop_fraction: float = 0.0, corrupt_fraction: float = 0.0,
                 latency_s: float = 0.0, all_types: bool = False, seed: int = 0,
                 jitter_s: float = 0.0) -> None:
        for name, value in (('drop_fraction', drop_fraction),
                            ('corrupt_fraction', corrupt_fraction)):
            if not 0.0 <= value <= 1.0:
                raise ValueError(f'{name}: {value} outside 0..1')
        if latency_s < 0:
            raise ValueError(f'latency_s: {latency_s} s must be >= 0')
        if not 0.0 <= jitter_s <= latency_s:
            raise ValueError(f'jitter_s: {jitter_s} s must be in [0, latency_s = {latency_s}]')
        self.drop_fraction = drop_fraction
        self.corrupt_fraction = corrupt_fraction
        self.latency_s = latency_s
        self.jitter_s = jitter_s
        self._last_due = -math.inf
        self.all_types = all_types
        self._rng = random.Random(seed)
        self._queue: deque[tuple[float, bytes]] = deque()
        self.dropped = 0
        self.corrupted = 0
        self.frames = 0

    def push(self, data: bytes, now: float) -> None:
        """Queue the frames of ``data`` (sent at ``now``, s) through the faults."""
        due = now + self.latency_s
        if self.jitter_s:
            due = max(due + self._rng.uniform(-self.jitter_s, self.jitter_s), self._last_due)
            self._last_due = due
        if not (self.drop_fraction or self.corrupt_fraction):  # delay only: no per-frame work
            self.frames += data.count(0)
            self._queue.append((due, data))
            return
        for frame in split_frames(data):
            self.frames += 1
            eligible = self.all_types or frame_type(frame) == MessageType.STATE
            if eligible and self.drop_fraction and self._rng.random() < self.drop_fraction:
                self.dropped += 1
                continue
            if eligible and self.corrupt_fraction and self._rng.random() < self.corrupt_fraction:
                frame = corrupt_frame(frame, self._rng)
                self.corrupted += 1
            self._queue.append((due, frame))

    def pop_due(self, now: float) -> bytes:
        """Frames whose latency has elapsed at ``now`` (s), concatenated."""
        out = []
        while self._queue and self._queue[0][0] <= now:
            out.append(self._queue.popleft()[1])
        return b''.join(out)

    def next_due(self) -> float | None:
        """Release time of the oldest queued frame, s, or None."""
        return self._queue[0][0] if self._queue else None

    def clear(self) -> int:
        """Drop every queued frame (disconnect); return how many."""
        n = len(self._queue)
        self._queue.clear()
        return n


class UartWire:
    """The time a UART at ``baud`` (8N1, 10 bit times per octet) takes to carry the bytes.

    A pty or a TCP socket moves bytes as fast as the processes run; a real serial line does
    not. One :class:`UartWire` per direction delays each chunk until its last bit would have
    arrived: a chunk handed over at ``now`` starts when the wire is free (``max(now,
    free_at)``) and is delivered ``10·len/baud`` later. Transmit side only (the firmware's
    STATE stream): a STATE still waiting for the wire when a newer STATE arrives is replaced
    by it, the firmware's §7.10 rule (``replaced``), so a stream faster than the wire
    degrades to the wire's rate instead of building a backlog.

    Args:
        baud: line rate, baud (> 0).
        replace_states: apply the replacement rule (the MCU → host direction).
    """

    BITS_PER_OCTET = 10

    def __init__(self, baud: float, replace_states: bool = False) -> None:
        if not (math.isfinite(baud) and baud > 0):
            raise ValueError(f'baud: must be > 0, got {baud}')
        self.baud = float(baud)
        self.replace_states = replace_states
        self._queue: deque[list[Any]] = deque()  # [start_s, due_s, bytes, is_state]
        self._free_at = 0.0
        self.replaced = 0
        self.octets = 0

    def octet_time_s(self, n: int) -> float:
        """Time on the wire of ``n`` octets, s."""
        return n * self.BITS_PER_OCTET / self.baud

    def push(self, data: bytes, now: float) -> None:
        """Hand ``data`` to the wire at ``now`` (s)."""
        chunks = split_frames(data) if self.replace_states else [data]
        for chunk in chunks:
            if not chunk:
                continue
            is_state = self.replace_states and frame_type(chunk) == MessageType.STATE
            if is_state and self._replace_waiting_state(chunk, now):
                continue
            start = max(now, self._free_at)
            self._free_at = start + self.octet_time_s(len(chunk))
            self._queue.append([start, self._free_at, chunk, is_state])
            self.octets += len(chunk)

    def _replace_waiting_state(self, frame: bytes, now: float) -> bool:
        for entry in reversed(self._queue):
            if entry[3] and entry[0] > now and len(entry[2]) == len(frame):
                entry[2] = frame
                self.replaced += 1
                return True
        return False

    def pop_due(self, now: float) -> bytes:
        """Bytes fully across the wire at ``now`` (s), concatenated."""
        out = []
        while self._queue and self._queue[0][1] <= now:
            out.append(self._queue.popleft()[2])
        return b''.join(out)

    def next_due(self) -> float | None:
        """Delivery time of the oldest chunk on the wire, s, or None."""
        return self._queue[0][1] if self._queue else None

    def clear(self) -> int:
        """Drop everything on the wire (disconnect); return how many chunks."""
        n = len(self._queue)
        self._queue.clear()
        self._free_at = 0.0
        return n
