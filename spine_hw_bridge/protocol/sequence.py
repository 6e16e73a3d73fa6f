"""Wire protocol v1 sequence numbers: u16, wrapping, with loss/order bookkeeping."""

from __future__ import annotations

from enum import Enum

from spine_hw_bridge.protocol.constants import SEQ_MODULUS
from spine_hw_bridge.protocol.fixed_point import to_int


class SeqResult(Enum):
    """Classification of a received sequence number by :meth:`SequenceTracker.update`."""

    FIRST = 'first'              # first frame since reset: accepted
    IN_ORDER = 'in_order'        # last + 1: accepted
    GAP = 'gap'                  # ahead by 2..32768: accepted, the skipped ones counted lost
    DUPLICATE = 'duplicate'      # == last: stale, discard
    OUT_OF_ORDER = 'out_of_order'  # behind last by 1..reorder_window: stale, discard
    RESTART = 'restart'          # behind by more than reorder_window: sender restarted, accepted

    @property
    def is_new(self) -> bool:
        """True if the frame is newer than every frame seen (process it)."""
        return self in (SeqResult.FIRST, SeqResult.IN_ORDER, SeqResult.GAP, SeqResult.RESTART)


class SequenceTracker:
    """Loss/order bookkeeping of one direction's u16 sequence numbers (serial-number
    arithmetic modulo 2¹⁶, so 65535 → 0 is in order).

    With ``d = (seq − last) mod 65536``: ``d == 0`` duplicate; ``1 ≤ d ≤ 32767`` newer
    (``d − 1`` frames counted as dropped); otherwise behind by ``b = 65536 − d``: out of order
    if ``b ≤ reorder_window``, else a sender restart (accepted, nothing counted as lost).
    A late frame already counted as dropped is also counted in ``out_of_order`` (``dropped``
    is not decremented).

    Counters: ``received`` (every update), ``accepted``, ``dropped``, ``out_of_order``,
    ``duplicates``, ``restarts``.
    """

    def __init__(self, reorder_window: int = 256) -> None:
        if not 0 <= reorder_window < SEQ_MODULUS // 2:
            raise ValueError(f'reorder_window: {reorder_window} outside 0..32767')
        self.reorder_window = reorder_window
        self.last: int | None = None
        self.received = 0
        self.accepted = 0
        self.dropped = 0
        self.out_of_order = 0
        self.duplicates = 0
        self.restarts = 0

    def reset(self) -> None:
        """Forget the last sequence number (counters are kept): the next one is FIRST."""
        self.last = None

    def update(self, seq: int) -> SeqResult:
        """Account for a received sequence number (0..65535) and classify it."""
        seq = to_int('seq', seq, 0, 0xFFFF)
        self.received += 1
        if self.last is None:
            result = SeqResult.FIRST
        else:
            d = (seq - self.last) % SEQ_MODULUS
            if d == 0:
                self.duplicates += 1
                return SeqResult.DUPLICATE
            if d < SEQ_MODULUS // 2:
                result = SeqResult.IN_ORDER if d == 1 else SeqResult.GAP
                self.dropped += d - 1
            elif SEQ_MODULUS - d <= self.reorder_window:
                self.out_of_order += 1
                return SeqResult.OUT_OF_ORDER
            else:
                self.restarts += 1
                result = SeqResult.RESTART
        self.last = seq
        self.accepted += 1
        return result


def next_seq(seq: int) -> int:
    """The sequence number after ``seq`` (wraps 65535 → 0)."""
    return (seq + 1) % SEQ_MODULUS
