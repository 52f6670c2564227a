"""Frame-budget scheduler: per-stage budgets, the overrun policy, and every miss counted.

A frame runs the stages of `STAGES` in order. Each has a budget (`SchedulerConfig`,
milliseconds) and the frame a deadline (default: the frame period). Stage compute is
measured with the injected clock (`time.perf_counter_ns` unless a test gives another),
and the policy acts on those measurements:

1. Planned skips (at the start of a frame): each stage's expected cost is the larger of
   its budget and its last measured cost. If the expected frame does not fit the
   deadline, the skippable stages are dropped in the fixed order `SKIP_ORDER` until it
   does: first the detector (the previous detections are kept and the tracker
   extrapolates its tracks; projection has nothing new to do), then the predictor
   (constant-velocity predictions instead of SG-LSTM), then grouping (the previous
   frame's groups).
2. Late skips (inside a frame): before a skippable stage, if the time already spent plus
   its expected cost plus the budgets of the stages that cannot be skipped after it
   would pass the deadline, it is skipped too.
3. A stage skipped `retry_after_frames` frames in a row runs on the next frame whatever
   its estimate, so a stage that was slow once is measured again.
4. GVO and the command are never skipped. A frame whose end-to-end time (capture to
   command) passes the deadline is a deadline miss. Frames are never queued:
   `FrameTicker` drops the ticks that passed during an overrun and counts them.

The command stream to the firmware is not a stage: it runs on its own period and only
ever reads the newest setpoint, so nothing here can delay it.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError

STAGES: tuple[str, ...] = ("capture", "detector", "projection", "tracker", "grouping", "predictor", "gvo", "command")
SKIP_ORDER: tuple[str, ...] = ("detector", "predictor", "grouping")
FALLBACKS: dict[str, str] = {
    "detector": "keep the previous detections, the tracker extrapolates its tracks",
    "predictor": "constant-velocity predictions instead of SG-LSTM",
    "grouping": "keep the previous frame's groups",
}
STAGE_INDEX = {name: i for i, name in enumerate(STAGES)}
NOT_RUN = -1  # latency log entry of a stage that did not run in a frame


@dataclass(frozen=True)
class SchedulerConfig(FrozenConfig):
    fps: float = 30.0
    command_hz: float = 50.0  # the host's stream (its own thread or the sim clock), for reports
    deadline_ms: float = 0.0  # capture -> command; 0: the frame period
    capture_ms: float = 2.0
    detector_ms: float = 8.0
    projection_ms: float = 1.0
    tracker_ms: float = 1.0
    grouping_ms: float = 1.0
    predictor_ms: float = 4.0
    gvo_ms: float = 5.0
    command_ms: float = 0.5
    retry_after_frames: int = 2

    def __post_init__(self) -> None:
        require_positive("SchedulerConfig", fps=self.fps, command_hz=self.command_hz)
        for stage in STAGES:
            value = getattr(self, f"{stage}_ms")
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"SchedulerConfig.{stage}_ms must be a finite number > 0, got {value!r}")
        if not (math.isfinite(self.deadline_ms) and self.deadline_ms >= 0):
            raise ConfigError(f"SchedulerConfig.deadline_ms must be >= 0 (0: the frame period), got {self.deadline_ms}")
        if self.retry_after_frames < 1:
            raise ConfigError(f"SchedulerConfig.retry_after_frames must be >= 1, got {self.retry_after_frames}")
        total = sum(self.budgets_ms)
        if total > self.frame_deadline_ms + 1e-9:
            raise ConfigError(
                f"SchedulerConfig: the stage budgets add up to {total:.2f} ms, more than the "
                f"{self.frame_deadline_ms:.2f} ms deadline"
            )

    @property
    def period_ms(self) -> float:
        return 1000.0 / self.fps

    @property
    def frame_deadline_ms(self) -> float:
        return self.deadline_ms if self.deadline_ms > 0 else self.period_ms

    @property
    def budgets_ms(self) -> tuple[float, ...]:
        return tuple(getattr(self, f"{stage}_ms") for stage in STAGES)


@dataclass(frozen=True)
class FrameReport:
    index: int
    e2e_ns: int  # capture start -> command handed to the host
    missed: bool
    skipped: tuple[str, ...]  # skippable stages the policy skipped (SKIP_ORDER names)
    stage_ns: np.ndarray  # (n_stages,) int64, NOT_RUN where a stage did not run


class LatencyLog:
    """Per-frame stage and end-to-end times, preallocated and grown by doubling (never per frame)."""

    def __init__(self, capacity: int = 4096) -> None:
        self._rows = np.full((max(capacity, 16), len(STAGES) + 1), NOT_RUN, dtype=np.int64)  # (cap, stages + e2e)
        self._missed = np.zeros(self._rows.shape[0], dtype=bool)
        self.n = 0

    def append(self, stage_ns: np.ndarray, e2e_ns: int, missed: bool) -> None:
        if self.n == self._rows.shape[0]:
            grow = self._rows.shape[0]
            self._rows = np.vstack([self._rows, np.full((grow, self._rows.shape[1]), NOT_RUN, np.int64)])
            self._missed = np.concatenate([self._missed, np.zeros(grow, dtype=bool)])
        self._rows[self.n, :-1] = stage_ns
        self._rows[self.n, -1] = e2e_ns
        self._missed[self.n] = missed
        self.n += 1

    def stage_ms(self, stage: str) -> np.ndarray:
        """(k,) float64 ms of the frames where `stage` ran."""
        col = self._rows[: self.n, STAGE_INDEX[stage]]
        return col[col != NOT_RUN].astype(np.float64) / 1e6

    def e2e_ms(self) -> np.ndarray:
        return self._rows[: self.n, -1].astype(np.float64) / 1e6

    def misses(self) -> int:
        return int(self._missed[: self.n].sum())


def percentiles_ms(values_ms: np.ndarray) -> dict[str, float | None]:
    """p50 / p99 / max of a sample (None for an empty one), rounded to microseconds."""
    if values_ms.size == 0:
        return {"p50": None, "p99": None, "max": None}
    p50, p99 = np.percentile(values_ms, [50, 99])
    return {"p50": round(float(p50), 3), "p99": round(float(p99), 3), "max": round(float(values_ms.max()), 3)}


class Scheduler:
    """One frame at a time: begin_frame, should_run / run each stage, end_frame."""

    def __init__(self, config: SchedulerConfig | None = None, clock_ns: Callable[[], int] = time.perf_counter_ns):
        self.config = config or SchedulerConfig()
        self.clock_ns = clock_ns
        self._budget_ns = np.array([round(b * 1e6) for b in self.config.budgets_ms], dtype=np.int64)  # (n_stages,)
        self._estimate_ns = self._budget_ns.copy()  # max(budget, last measured)
        self._deadline_ns = round(self.config.frame_deadline_ms * 1e6)
        self._skip_streak = dict.fromkeys(SKIP_ORDER, 0)
        self._stage_ns = np.full(len(STAGES), NOT_RUN, dtype=np.int64)  # (n_stages,) this frame
        self._planned: set[str] = set()
        self._skipped: list[str] = []
        self._start_ns = 0
        self._in_frame = False
        self.frames = 0
        self.dropped_frames = 0  # ticks that passed during overruns (never processed)
        self.aborted_frames = 0  # frames a stage raised on (no command from them)
        self.skips = dict.fromkeys(SKIP_ORDER, 0)
        self.log = LatencyLog()

    @property
    def deadline_ns(self) -> int:
        return self._deadline_ns

    def begin_frame(self, capture_ns: int | None = None) -> None:
        """Start a frame; `capture_ns` (same clock) is when its data was captured, default now."""
        if self._in_frame:
            raise RuntimeError("Scheduler.begin_frame called twice without end_frame")
        self._in_frame = True
        self._start_ns = self.clock_ns() if capture_ns is None else int(capture_ns)
        self._stage_ns[:] = NOT_RUN
        self._skipped = []
        planned: set[str] = set()
        expected = int(self._estimate_ns.sum())
        for stage in SKIP_ORDER:
            if expected <= self._deadline_ns:
                break
            if self._skip_streak[stage] >= self.config.retry_after_frames:
                continue  # due for a retry: it runs this frame
            planned.add(stage)
            expected -= int(self._estimate_ns[STAGE_INDEX[stage]])
        self._planned = planned

    def should_run(self, stage: str) -> bool:
        """Whether `stage` runs now (False: the caller applies FALLBACKS[stage]); counts the skip."""
        if not self._in_frame:
            raise RuntimeError("Scheduler.should_run outside a frame")
        if stage not in self._skip_streak:
            if stage not in STAGE_INDEX:
                raise KeyError(f"unknown stage {stage!r}; stages are {', '.join(STAGES)}")
            return True
        run = True
        if stage in self._planned:
            run = False
        elif self._skip_streak[stage] < self.config.retry_after_frames:
            i = STAGE_INDEX[stage]
            after = [j for j in range(i + 1, len(STAGES)) if STAGES[j] not in self._skip_streak]
            need = int(self._estimate_ns[i]) + int(self._budget_ns[after].sum())
            run = self.clock_ns() - self._start_ns + need <= self._deadline_ns
        if run:
            self._skip_streak[stage] = 0
            return True
        self._skip_streak[stage] += 1
        self.skips[stage] += 1
        self._skipped.append(stage)
        return False

    def record(self, stage: str, elapsed_ns: int) -> None:
        """Record one stage's measured compute (also updates its estimate)."""
        i = STAGE_INDEX[stage]
        self._stage_ns[i] = max(int(elapsed_ns), 0)
        self._estimate_ns[i] = max(self._budget_ns[i], self._stage_ns[i])

    def run(self, stage: str, fn: Callable, *args):
        """Time `fn(*args)` as `stage` and return its result."""
        t0 = self.clock_ns()
        out = fn(*args)
        self.record(stage, self.clock_ns() - t0)
        return out

    def end_frame(self) -> FrameReport:
        if not self._in_frame:
            raise RuntimeError("Scheduler.end_frame without begin_frame")
        self._in_frame = False
        e2e_ns = self.clock_ns() - self._start_ns
        missed = e2e_ns > self._deadline_ns
        self.log.append(self._stage_ns, e2e_ns, missed)
        report = FrameReport(self.frames, e2e_ns, missed, tuple(self._skipped), self._stage_ns.copy())
        self.frames += 1
        return report

    def abort_frame(self) -> None:
        """Drop the frame in progress (a stage raised): nothing is logged for it, it is counted."""
        if self._in_frame:
            self._in_frame = False
            self.aborted_frames += 1

    def summary(self) -> dict:
        """Per-stage and end-to-end p50/p99/max (ms), misses, skips and dropped frames."""
        log = self.log
        misses = log.misses()
        return {
            "frames": self.frames,
            "fps": self.config.fps,
            "deadline_ms": round(self.config.frame_deadline_ms, 3),
            "e2e_ms": percentiles_ms(log.e2e_ms()),
            "stages_ms": {
                s: {**percentiles_ms(log.stage_ms(s)), "budget": b}
                for s, b in zip(STAGES, self.config.budgets_ms, strict=True)
            },
            "deadline_misses": misses,
            "miss_rate": misses / self.frames if self.frames else 0.0,
            "skips": dict(self.skips),
            "dropped_frames": self.dropped_frames,
            "aborted_frames": self.aborted_frames,
        }


class FrameTicker:
    """Fixed-rate frame ticks on a clock; ticks that passed while a frame overran are dropped, never queued.

    wait() sleeps until the next tick and returns its time; if one or more ticks were
    missed it returns the newest due tick at once and adds the others to `dropped`.
    """

    def __init__(
        self,
        period_ns: int,
        clock_ns: Callable[[], int] = time.monotonic_ns,
        sleep_s: Callable[[float], None] = time.sleep,
    ) -> None:
        if period_ns <= 0:
            raise ConfigError(f"FrameTicker: period_ns must be > 0, got {period_ns}")
        self.period_ns = int(period_ns)
        self.clock_ns = clock_ns
        self.sleep_s = sleep_s
        self._next_ns: int | None = None
        self.dropped = 0

    def wait(self) -> int:
        now = self.clock_ns()
        if self._next_ns is None:
            self._next_ns = now
        if now < self._next_ns:
            self.sleep_s((self._next_ns - now) * 1e-9)
        else:
            late = (now - self._next_ns) // self.period_ns  # whole ticks already past
            self.dropped += int(late)
            self._next_ns += int(late) * self.period_ns
        tick = self._next_ns
        self._next_ns += self.period_ns
        return tick
