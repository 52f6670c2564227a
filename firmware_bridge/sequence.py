"""Sequence counters: classify each received counter against the previous one."""

from __future__ import annotations


class SequenceTracker:
    """Tracks one sender's counter modulo `modulus`.

    `update(seq)` returns the signed step from the previous counter, in
    [-modulus/2, modulus/2): 1 is in order, 0 a repeat, > 1 a gap (frames lost),
    < 0 out of order. The first counter seen returns 1.
    """

    def __init__(self, modulus: int) -> None:
        if modulus < 2:
            raise ValueError(f"sequence modulus must be >= 2, got {modulus}")
        self.modulus = modulus
        self._last: int | None = None

    def update(self, seq: int) -> int:
        last, self._last = self._last, seq % self.modulus
        if last is None:
            return 1
        half = self.modulus // 2
        return (seq - last + half) % self.modulus - half

    def reset(self) -> None:
        self._last = None
