"""One live status line on a terminal: fps, per-stage ms, misses, entities, command.

Rewritten in place (carriage return) at most `every_s` of wall time apart, and only when
the stream is a TTY; on a pipe or a file nothing is written until `finish()` (no-op).
"""

from __future__ import annotations

import sys
import time
from collections import deque
from typing import TextIO

from edge.runtime.scheduler import NOT_RUN, STAGES, FrameReport

SHORT = {
    "capture": "cap",
    "detector": "det",
    "projection": "prj",
    "tracker": "trk",
    "grouping": "grp",
    "predictor": "sgl",
    "gvo": "gvo",
    "command": "cmd",
}


def format_status(
    fps: float, report: FrameReport, misses: int, n_entities: int, speed_mps: float, steer_rad: float
) -> str:
    parts = [f"{fps:5.1f} fps"]
    for i, stage in enumerate(STAGES):
        ns = int(report.stage_ns[i])
        parts.append(f"{SHORT[stage]} {'-' if ns == NOT_RUN else f'{ns / 1e6:.1f}'}")
    parts.append(f"e2e {report.e2e_ns / 1e6:.1f} ms")
    parts.append(f"miss {misses}")
    parts.append(f"ent {n_entities}")
    parts.append(f"cmd {speed_mps:+.2f} m/s {steer_rad:+.2f} rad")
    return " | ".join(parts)


class StatusLine:
    def __init__(self, stream: TextIO | None = None, every_s: float = 0.25) -> None:
        self.stream = stream if stream is not None else sys.stdout
        isatty = getattr(self.stream, "isatty", None)
        self.enabled = bool(isatty and isatty())
        self.every_s = every_s
        self._last = -float("inf")
        self._width = 0
        self._frames: deque[float] = deque(maxlen=64)

    def note_frame(self) -> float:
        """Count one processed frame; returns the measured frame rate over the recent ones."""
        self._frames.append(time.monotonic())
        if len(self._frames) < 2 or self._frames[-1] <= self._frames[0]:
            return 0.0
        return (len(self._frames) - 1) / (self._frames[-1] - self._frames[0])

    def update(self, text: str) -> bool:
        """Show `text` if enabled and due; returns whether it was written."""
        if not self.enabled:
            return False
        now = time.monotonic()
        if now - self._last < self.every_s:
            return False
        self._last = now
        pad = max(self._width - len(text), 0)
        self._width = len(text)
        self.stream.write("\r" + text + " " * pad)
        self.stream.flush()
        return True

    def finish(self) -> None:
        if self.enabled and self._width:
            self.stream.write("\n")
            self.stream.flush()
            self._width = 0
