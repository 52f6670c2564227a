"""Time sources. The firmware node only ever reads time through one of these.

Real runs use `MonotonicClock`; tests and the sim use `SimClock`, which
moves only when told to, so failsafe behaviour is checked without sleeping.
`WallClock` is the clock CAN receive timestamps are on (python-can stamps
`msg.timestamp` with the system time, in seconds); the firmware link reads it
only to turn a frame's timestamp into an age. All times are integer
nanoseconds (`t_ns`).
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    def now_ns(self) -> int: ...


class MonotonicClock:
    """Wall-clock monotonic time (time.monotonic_ns)."""

    def now_ns(self) -> int:
        return time.monotonic_ns()


class WallClock:
    """System time since the epoch (time.time_ns): what python-can's receive timestamps are on."""

    def now_ns(self) -> int:
        return time.time_ns()


class SimClock:
    """Simulated time: starts at `start_ns` and advances only by `advance`/`set`."""

    def __init__(self, start_ns: int = 0) -> None:
        self._t_ns = int(start_ns)

    def now_ns(self) -> int:
        return self._t_ns

    def advance(self, dt_ns: int) -> int:
        if dt_ns < 0:
            raise ValueError(f"simulated time cannot go backwards (dt_ns={dt_ns})")
        self._t_ns += int(dt_ns)
        return self._t_ns

    def set(self, t_ns: int) -> None:
        if t_ns < self._t_ns:
            raise ValueError(f"simulated time cannot go backwards ({t_ns} < {self._t_ns})")
        self._t_ns = int(t_ns)


def s_to_ns(t_s: float) -> int:
    return int(round(t_s * 1e9))
