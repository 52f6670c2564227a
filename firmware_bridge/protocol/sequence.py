"""Sequence counters: classify each received counter against the previous one."""

from __future__ import annotations


class SequenceTracker:
    """Tracks one sender's counter modulo `modulus`.

    `update(seq)` returns the signed step from the previous counter, in
    [-modulus/2, modulus/2): 1 is in order, 0 a repeat, > 1 a gap (frames lost),
    < 0 out of order. The first counter seen returns 1. A repeat or an
    out-of-order counter does not move the tracker back: after 0, 1, 3, 2
    the next expected counter is still 4 (one swapped pair costs two
    errors, the gap and the late frame, not a third for the frame after).
    """

    def __init__(self, modulus: int) -> None:
        if modulus < 2:
            raise ValueError(f"sequence modulus must be >= 2, got {modulus}")
        self.modulus = modulus
        self._last: int | None = None

    def update(self, seq: int) -> int:
        seq %= self.modulus
        last = self._last
        if last is None:
            self._last = seq
            return 1
        half = self.modulus // 2
        delta = (seq - last + half) % self.modulus - half
        if delta > 0:
            self._last = seq
        return delta

    def reset(self) -> None:
        self._last = None
