"""`edge-run --sim`'s loop when the frame budget is overrun: the crash an outside test found, reproduced.

On a loaded board the scheduler skips the detector and drops frames. With ground-truth perception the
tracker then coasts; its velocities were taken against its own coasted positions, so with the uneven
spacing of an overrun (detect, drop, coast, coast, detect, ...) the error tripled every cycle, and
within seconds the predictor was handed positions 1e5 m away and raised. Here the overrun is made
deterministic: the detector stage costs 34 ms on the scheduler's clock (over the 33 ms frame), which
gives exactly that pattern, through the real MuJoCo loop, firmware, CAN bus and SG-LSTM model file.
"""

from __future__ import annotations

import time

import pytest

from edge.paths import model_path
from edge.plan.config import GVOConfig
from edge.plan.gvo import Controller
from edge.predict.registry import EdgeModelPredictor
from edge.runtime.pipeline import Pipeline, TruthPerception
from edge.runtime.scheduler import Scheduler, SchedulerConfig
from sim.crowd.scenario import load_scenario
from sim.episodes.episode import EpisodeConfig, run_episode

SLOW_DETECTOR_NS = 34_000_000


class SlowDetectorClock:
    """perf_counter_ns plus the time a slow detector would have taken."""

    def __init__(self) -> None:
        self.extra_ns = 0

    def __call__(self) -> int:
        return time.perf_counter_ns() + self.extra_ns


@pytest.mark.slow
def test_overruns_with_truth_perception_keep_positions_sane():
    clock = SlowDetectorClock()
    predictor = EdgeModelPredictor(str(model_path("sg-lstm", "univ", "standard")))
    perception = TruthPerception(predictor.obs_len, predictor.dt_s, 30.0)
    real_detect = perception.detect

    def slow_detect(frame):
        clock.extra_ns += SLOW_DETECTOR_NS
        return real_detect(frame)

    perception.detect = slow_detect
    holder = {}

    def make(sink):
        scheduler = Scheduler(SchedulerConfig(fps=30.0), clock_ns=clock)
        holder["p"] = Pipeline(perception, predictor, Controller(GVOConfig()), sink, scheduler, (0.0, 0.0))
        return holder["p"]

    result = run_episode(load_scenario("students03_00"), make, EpisodeConfig(fps=30.0, duration_s=6.0))
    assert result.error == "", result.error_traceback
    sched = holder["p"].scheduler
    assert sched.skips["detector"] > 40 and sched.dropped_frames > 20  # the overrun pattern really ran
    assert sched.frames > 60 and sched.aborted_frames == 0
    assert not result.metrics.fell and result.host.estops_sent >= 1
