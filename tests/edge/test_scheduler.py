"""The frame scheduler's overrun policy, in simulated time (no sleeping, no wall-clock thresholds)."""

from __future__ import annotations

import heapq

import numpy as np
import pytest

from edge.runtime.scheduler import (
    NOT_RUN,
    SKIP_ORDER,
    STAGE_INDEX,
    STAGES,
    FrameTicker,
    LatencyLog,
    Scheduler,
    SchedulerConfig,
    percentiles_ms,
)
from firmware_bridge.errors import ConfigError

MS = 1_000_000


class SimTime:
    """A clock that only moves when told to, firing periodic callbacks at their exact due times.

    A stage that "runs" for 40 ms advances this clock by 40 ms; a 50 Hz command stream
    registered with `every` still fires at each 20 ms boundary inside that interval, as
    the host's own thread does while the perception thread is busy.
    """

    def __init__(self) -> None:
        self.t_ns = 0
        self._queue: list[tuple[int, int, int, object]] = []
        self._n = 0

    def now(self) -> int:
        return self.t_ns

    def every(self, period_ns: int, fn) -> None:
        heapq.heappush(self._queue, (self.t_ns, self._n, period_ns, fn))
        self._n += 1

    def advance(self, dt_ns: int) -> None:
        target = self.t_ns + int(dt_ns)
        while self._queue and self._queue[0][0] <= target:
            due, n, period, fn = heapq.heappop(self._queue)
            self.t_ns = due
            fn(due)
            heapq.heappush(self._queue, (due + period, n, period, fn))
        self.t_ns = target

    def sleep_s(self, seconds: float) -> None:
        self.advance(round(seconds * 1e9))


class CommandStream:
    """What a firmware sees: the latest setpoint every period, whatever perception is doing."""

    def __init__(self) -> None:
        self.setpoint = (0.0, 0.0)
        self.sent_ns: list[int] = []
        self.values: list[tuple[float, float]] = []
        self.set_ns: list[int] = []  # when each frame's setpoint was handed over

    def tick(self, t_ns: int) -> None:
        self.sent_ns.append(t_ns)
        self.values.append(self.setpoint)


def run_sim(costs_ms: dict[str, float], seconds: float, config: SchedulerConfig | None = None, slow=None):
    """Frames at config.fps on simulated time; every stage advances the clock by its cost.

    slow: optional {frame index: {stage: ms}} overrides for single frames.
    Returns (scheduler, reports, command stream, capture ticks).
    """
    cfg = config or SchedulerConfig()
    sim = SimTime()
    stream = CommandStream()
    sim.every(round(1e9 / cfg.command_hz), stream.tick)
    sched = Scheduler(cfg, clock_ns=sim.now)
    ticker = FrameTicker(round(1e9 / cfg.fps), clock_ns=sim.now, sleep_s=sim.sleep_s)
    reports, ticks = [], []
    frame = 0
    while sim.now() < seconds * 1e9:
        tick = ticker.wait()
        ticks.append(tick)
        sched.begin_frame(tick)
        override = (slow or {}).get(frame, {})
        for stage in STAGES:
            if stage == "projection" and "detector" in sched._skipped:
                continue  # nothing new to project (the pipeline does the same)
            if not sched.should_run(stage):
                continue
            t0 = sim.now()
            sim.advance(round(override.get(stage, costs_ms.get(stage, 0.1)) * MS))
            sched.record(stage, sim.now() - t0)
        stream.setpoint = (0.1 * frame, 0.0)
        stream.set_ns.append(sim.now())
        reports.append(sched.end_frame())
        frame += 1
    sched.dropped_frames = ticker.dropped  # as edge-run does
    return sched, reports, stream, ticks


def test_config_refuses_budgets_over_the_deadline():
    with pytest.raises(ConfigError, match="add up to"):
        SchedulerConfig(fps=100.0)  # 22.5 ms of budgets > 10 ms
    with pytest.raises(ConfigError, match="gvo_ms"):
        SchedulerConfig(gvo_ms=-1.0)
    with pytest.raises(ConfigError, match="unknown key"):
        SchedulerConfig.from_dict({"fps": 30.0, "detektor_ms": 3.0})
    assert SchedulerConfig(fps=20.0).frame_deadline_ms == pytest.approx(50.0)
    assert SchedulerConfig(deadline_ms=25.0).frame_deadline_ms == 25.0


def test_fast_stages_skip_nothing_and_miss_nothing():
    sched, reports, stream, _ = run_sim({}, 2.0)
    assert sched.frames == len(reports) >= 59
    assert sched.log.misses() == 0
    assert all(not r.skipped for r in reports)
    assert sched.skips == dict.fromkeys(SKIP_ORDER, 0)
    assert sched.dropped_frames == 0
    assert all(int(r.stage_ns[STAGE_INDEX["detector"]]) == round(0.1 * MS) for r in reports)


def test_slow_detector_is_skipped_counted_and_the_command_stream_has_no_gap():
    cfg = SchedulerConfig()
    sched, reports, stream, ticks = run_sim({"detector": 40.0}, 3.0, cfg)
    det = STAGE_INDEX["detector"]
    ran = [int(r.stage_ns[det]) != NOT_RUN for r in reports]
    # The first frame runs the detector (40 ms > 33 ms: a miss); then it is skipped until its retry is due.
    assert ran[0] and reports[0].missed
    assert not ran[1] and not ran[2] and "detector" in reports[1].skipped
    period = cfg.retry_after_frames + 1
    assert ran == [k % period == 0 for k in range(len(reports))]
    # Every miss is counted, and only frames that ran the slow detector missed.
    assert sched.log.misses() == sum(ran) == sum(r.missed for r in reports)
    assert sched.skips["detector"] == len(reports) - sum(ran)
    assert all(r.e2e_ns <= sched.deadline_ns for r, did in zip(reports, ran, strict=True) if not did)
    # The stream runs on its own period: never a gap, whatever the frames did.
    gaps = np.diff(stream.sent_ns)
    assert gaps.max() == gaps.min() == round(1e9 / cfg.command_hz)
    # and every send carries the newest setpoint handed over before it (a late frame delays only its own)
    set_ns = np.array(stream.set_ns)
    for t_ns, value in zip(stream.sent_ns, stream.values, strict=True):
        k = int(np.searchsorted(set_ns, t_ns, side="left")) - 1
        assert value == ((0.1 * k, 0.0) if k >= 0 else (0.0, 0.0))


def test_overruns_drop_frames_instead_of_queueing_them():
    cfg = SchedulerConfig()
    period = round(1e9 / cfg.fps)
    # GVO (never skipped) takes 80 ms on frame 5 (capture at 5 periods, done at ~247 ms): the tick at
    # 200 ms is dropped, and the next frame is the newest due one (233 ms), processed at once.
    sched, reports, _, ticks = run_sim({}, 1.0, cfg, slow={5: {"gvo": 80.0}})
    assert reports[5].missed and sched.log.misses() == 1
    steps = np.diff(ticks) // period
    assert steps.tolist().count(2) == 1 and set(steps.tolist()) == {1, 2}
    assert ticks[6] == 7 * period
    assert sched.dropped_frames == 1
    # GVO cannot give way, so the next frames give up what can: the detector first.
    assert reports[6].skipped and reports[6].skipped[0] == "detector"


def test_late_skip_inside_a_frame_keeps_the_deadline():
    # The tracker (not skippable) takes 25 ms once: grouping still fits (25.3 + 1 + 5.5 ms of GVO and
    # command budgets), the predictor's 4 ms no longer does.
    sched, reports, _, _ = run_sim({}, 1.0, slow={3: {"tracker": 25.0}})
    assert reports[3].skipped == ("predictor",)
    assert not reports[3].missed
    assert int(reports[3].stage_ns[STAGE_INDEX["predictor"]]) == NOT_RUN
    assert not reports[2].skipped


def test_slow_predictor_alone_is_skipped_in_order_after_the_detector():
    # A predictor at 30 ms: the detector (first in SKIP_ORDER) is given up first, then the predictor.
    sched, reports, _, _ = run_sim({"predictor": 30.0}, 2.0)
    assert sched.skips["detector"] > 0 and sched.skips["predictor"] > 0
    first_skip = next(r for r in reports if r.skipped)
    assert first_skip.skipped[0] == "detector"


def test_frame_ticker_returns_the_newest_due_tick():
    sim = SimTime()
    ticker = FrameTicker(10 * MS, clock_ns=sim.now, sleep_s=sim.sleep_s)
    assert ticker.wait() == 0
    assert ticker.wait() == 10 * MS  # slept until then
    assert sim.now() == 10 * MS
    sim.advance(35 * MS)  # a long frame: 20 and 30 ms passed, 40 is due
    assert ticker.wait() == 40 * MS
    assert ticker.dropped == 2
    with pytest.raises(ConfigError):
        FrameTicker(0)


def test_latency_log_grows_and_reports_percentiles():
    log = LatencyLog(capacity=16)
    for k in range(100):
        row = np.full(len(STAGES), NOT_RUN, dtype=np.int64)
        row[STAGE_INDEX["gvo"]] = (k + 1) * MS
        log.append(row, (k + 1) * MS, k >= 98)
    assert log.n == 100 and log.misses() == 2
    assert log.stage_ms("gvo").size == 100 and log.stage_ms("detector").size == 0
    p = percentiles_ms(log.e2e_ms())
    assert p["max"] == 100.0 and p["p50"] == pytest.approx(50.5)
    assert percentiles_ms(log.stage_ms("detector")) == {"p50": None, "p99": None, "max": None}


def test_scheduler_misuse_is_an_error():
    sched = Scheduler(SchedulerConfig(), clock_ns=lambda: 0)
    with pytest.raises(RuntimeError, match="outside a frame"):
        sched.should_run("detector")
    sched.begin_frame()
    with pytest.raises(KeyError, match="unknown stage"):
        sched.should_run("detektor")
    with pytest.raises(RuntimeError, match="twice"):
        sched.begin_frame()
