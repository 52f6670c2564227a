"""The per-frame pipeline: ground-truth perception through tracker, grouping, predictor, GVO and command."""

from __future__ import annotations

import io
import json
import sys

import numpy as np
import pytest

from edge.plan.config import GVOConfig
from edge.plan.gvo import Controller
from edge.predict.registry import ConstantVelocityPredictor
from edge.runtime.pipeline import (
    GROUP_ENTITY_BASE,
    PERCEPTION_HOLD_S,
    SCAN_MAX_AGE_S,
    TRACK_COAST_S,
    DryRunSink,
    Frame,
    FrameGate,
    FrameHistory,
    Observations,
    Pipeline,
    PipelineError,
    TrackGrouper,
    Tracks,
    TruthPerception,
    partition_tracks,
    predictor_input,
    reuse_partition,
)
from edge.runtime.run_folder import write_run_folder
from edge.runtime.scheduler import NOT_RUN, STAGE_INDEX, Scheduler, SchedulerConfig
from edge.runtime.status_line import StatusLine, format_status

FPS = 30.0


def scene_frame(k: int, fps: float = FPS) -> Frame:
    """Two walkers side by side (one group, label 7), one person alone walking the other way."""
    t = k / fps
    xy = np.array([[6.0 - 1.0 * t, 1.0], [6.0 - 1.0 * t, 1.6], [3.0 + 0.5 * t, -2.0]])
    return Frame(
        t, 0.0, 0.0, 0.0, 0.0, truth_xy_m=xy, truth_ids=np.array([10, 11, 12]), truth_labels=np.array([7, 7, -1])
    )


class CountingPredictor(ConstantVelocityPredictor):
    name = "counting"

    def __init__(self, clock=None, cost_ns: int = 0) -> None:
        super().__init__(obs_len=8, pred_len=12, dt_s=0.4)
        self.calls = 0
        self.clock, self.cost_ns = clock, cost_ns

    def predict(self, obs_m):
        self.calls += 1
        if self.clock is not None:
            self.clock.t += self.cost_ns  # a slow model, on the test's clock
        return super().predict(obs_m)


class FakeClock:
    def __init__(self) -> None:
        self.t = 0

    def __call__(self) -> int:
        self.t += 1000  # every reading costs 1 us
        return self.t


def make_pipeline(predictor, clock=None, **pipeline_kw) -> tuple[Pipeline, DryRunSink]:
    """A truth-perception pipeline toward (10, 0); pipeline_kw: other Pipeline arguments (gate, free_space)."""
    sink = DryRunSink()
    sched = Scheduler(SchedulerConfig(fps=FPS), clock_ns=clock) if clock else Scheduler(SchedulerConfig(fps=FPS))
    perception = TruthPerception(predictor.obs_len, predictor.dt_s, FPS)
    return Pipeline(perception, predictor, Controller(GVOConfig()), sink, sched, (10.0, 0.0), **pipeline_kw), sink


def test_frame_history_resamples_at_the_predictor_step():
    hist = FrameHistory(obs_len=8, dt_s=0.4, fps=FPS)
    for k in range(100):
        t = k / FPS
        ids = np.array([1, 2]) if k >= 60 else np.array([1])
        xy = np.array([[2.0 * t, 0.0], [0.0, -t]])[: ids.size]
        rows = hist.update(t, ids, xy)
    t_end = 99 / FPS
    assert rows[0].shape == (8, 2)
    np.testing.assert_allclose(rows[0][:, 0], 2.0 * (t_end - 0.4 * np.arange(7, -1, -1)), atol=1e-9)
    # id 2 was seen for 39 frames (1.3 s): rows now, -0.4, -0.8, -1.2 s
    assert rows[1].shape == (4, 2)
    np.testing.assert_allclose(rows[1][:, 1], -(t_end - 0.4 * np.arange(3, -1, -1)), atol=1e-9)
    with pytest.raises(PipelineError, match="does not move forward"):
        hist.update(t_end, np.array([1]), np.zeros((1, 2)))


def test_frame_history_cuts_a_track_at_its_gap():
    hist = FrameHistory(obs_len=8, dt_s=0.4, fps=FPS)
    for k in range(90):
        present = not 40 <= k < 50  # absent for 1/3 s
        rows = hist.update(
            k / FPS,
            np.array([5]) if present else np.zeros(0, np.int64),
            np.array([[k / FPS, 0.0]]) if present else np.zeros((0, 2)),
        )
    # back from frame 89 at 12 frames per row: 89, 77, 65, 53 are after the gap; 41 is inside it
    assert rows[0].shape == (4, 2)


def test_truth_pipeline_forms_groups_and_sends_a_command_every_frame():
    predictor = CountingPredictor()
    pipeline, sink = make_pipeline(predictor, FakeClock())  # the test's clock: no stage ever overruns
    results = [pipeline.run_frame(lambda k=k: scene_frame(k)) for k in range(45)]
    assert sink.count == 45 == pipeline.commands_sent
    last = results[-1]
    kinds = sorted((e.kind, e.member_count) for e in last.entities)
    assert kinds == [("group", 2), ("person", 1)]
    group = next(e for e in last.entities if e.kind == "group")
    assert group.entity_id == GROUP_ENTITY_BASE + 10
    np.testing.assert_allclose(group.position_m, [6.0 - 44 / FPS, 1.3], atol=1e-9)
    assert group.history_m.shape[0] == 4  # 1.5 s of frames: rows at 0, 0.4, 0.8, 1.2 s back
    # GVO planned with exactly what the predictor stage computed (one model call per frame)
    assert pipeline.planned.mismatches == 0
    assert predictor.calls == sum(1 for r in results if any(not e.is_new for e in r.entities))
    for stage in ("capture", "detector", "projection", "tracker", "grouping", "predictor", "gvo", "command"):
        assert int(last.report.stage_ns[STAGE_INDEX[stage]]) != NOT_RUN
    assert last.mode in ("feasible", "tight", "fallback", "group_hold")
    assert sink.last == (last.command.speed_mps, last.command.steer_rad)


def test_slow_predictor_is_replaced_by_constant_velocity_and_commands_continue():
    clock = FakeClock()
    predictor = CountingPredictor(clock, cost_ns=40_000_000)  # 40 ms per call: over the 33 ms frame
    pipeline, sink = make_pipeline(predictor, clock)
    reports = [pipeline.run_frame(lambda k=k: scene_frame(k)).report for k in range(30)]
    sched = pipeline.scheduler
    assert sink.count == 30  # a command every frame, skipped stage or not
    assert sched.skips["predictor"] > 0 and sched.skips["detector"] > 0  # the detector goes first
    ran = [int(r.stage_ns[STAGE_INDEX["predictor"]]) != NOT_RUN for r in reports]
    # from frame 12 (0.4 s) every entity has a velocity and the model is called whenever the stage runs
    assert all(ran[:12]) and predictor.calls == sum(ran[12:]) < 18
    assert sched.log.misses() == sum(r.missed for r in reports) == predictor.calls  # each slow call missed
    assert pipeline.planned.mismatches == 0  # GVO used the CV predictions the fallback made


def test_detector_skip_coasts_the_tracks_at_their_velocity():
    perc = TruthPerception(8, 0.4, FPS)
    f0, f1 = scene_frame(0), scene_frame(1)
    perc.track(f0, perc.detect(f0))
    perc.track(f1, perc.detect(f1))
    f2 = scene_frame(2)
    coasted = perc.track(f2, None)
    np.testing.assert_allclose(coasted.xy_m, f2.truth_xy_m, atol=1e-9)  # constant velocity: exact
    with pytest.raises(PipelineError, match="no ground-truth"):
        perc.detect(Frame(1.0, 0, 0, 0, 0))


def test_coasting_never_feeds_back_into_the_velocity():
    """Detector skipped on every other frame, with a dropped frame before each skip (what an overrun
    does): velocities come from detected frames only, so coasted positions stay on the walker's path.
    A velocity taken against the previous coasted position grew by 2x per cycle, to 1e16 m/s here."""
    perc = TruthPerception(8, 0.4, FPS)
    ids = np.array([1, 2])
    t, worst_m = 0.0, 0.0
    for k in range(120):
        t += (2.0 if k % 2 else 1.0) / FPS
        xy = np.array([[1.0 + t + 0.3 * np.sin(3.0 * t), 2.0], [3.0, 0.5 * t]])  # (2, 2) true positions
        frame = Frame(t, 0.0, 0.0, 0.0, 0.0, truth_xy_m=xy, truth_ids=ids, truth_labels=np.array([-1, -1]))
        tracks = perc.track(frame, None if k % 2 else perc.detect(frame))
        worst_m = max(worst_m, float(np.abs(tracks.xy_m - xy).max()))
        assert all(np.abs(h).max() < 20.0 for h in tracks.histories_m)
    assert worst_m < 0.25  # 2/30 s of coasting on a velocity 1/10 s old, acceleration <= 2.7 m/s^2


def test_a_person_nobody_reports_is_coasted_then_dropped():
    """A tracker keeps a confirmed track through a miss: at its measured velocity, for TRACK_COAST_S."""
    perc = TruthPerception(8, 0.4, FPS)
    for k in range(3):
        f = scene_frame(k)
        perc.track(f, perc.detect(f))
    k = 3
    while (k - 2) / FPS <= TRACK_COAST_S:  # person 12 is no longer reported from frame 3 on
        f = scene_frame(k)
        seen = Observations(f.truth_xy_m[:2], f.truth_ids[:2], f.truth_labels[:2])
        tracks = perc.track(f, seen)
        assert tracks.ids.tolist() == [10, 11, 12] and tracks.labels.tolist() == [7, 7, -1]
        np.testing.assert_allclose(tracks.xy_m[2], f.truth_xy_m[2], atol=1e-9)  # on its path
        k += 1
    f = scene_frame(k)
    tracks = perc.track(f, Observations(f.truth_xy_m[:2], f.truth_ids[:2], f.truth_labels[:2]))
    assert tracks.ids.tolist() == [10, 11] and perc.coasted == k - 3


def _camera_frame(t_s: float, stamp: float | None = None, rgb=None, depth=None) -> Frame:
    rng = np.random.default_rng(int(t_s * 1000))
    rgb = rng.integers(20, 200, (24, 32, 3), dtype=np.uint8) if rgb is None else rgb
    depth = rng.uniform(0.5, 8.0, (24, 32)).astype(np.float32) if depth is None else depth
    return Frame(t_s, 0.0, 0.0, 0.0, 0.0, rgb, depth, image_t_s=t_s if stamp is None else stamp)


def test_the_frame_gate_refuses_what_the_edge_must_not_trust():
    gate = FrameGate(require_image=True)
    good = _camera_frame(1.0)
    assert gate.check(good) == ""
    assert gate.check(_camera_frame(1.1, stamp=1.0)) == "frozen image"  # the sensor repeated its last image
    nan = good.depth_m.copy()
    nan[3, 4] = np.nan
    assert gate.check(_camera_frame(1.2, depth=nan)) == "non-finite depth"
    assert gate.check(_camera_frame(1.3, depth=np.full((24, 32), np.inf, np.float32))) == "non-finite depth"
    assert gate.check(_camera_frame(1.4, depth=np.zeros((24, 32), np.float32))) == "no depth returns"
    assert gate.check(_camera_frame(1.5, rgb=np.zeros((24, 32, 3), np.uint8))) == "black image"
    assert gate.check(Frame(1.6, 0.0, 0.0, 0.0, 0.0)) == "no image"
    assert gate.refused_total == 6 and not gate.holding(1.5) and gate.holding(1.0 + 0.5 + 0.01)
    assert FrameGate().check(Frame(1.0, 0.0, 0.0, 0.0, 0.0)) == ""  # no camera expected: nothing to check


def test_refused_frames_coast_the_tracks_then_the_pipeline_commands_a_stop():
    predictor = CountingPredictor()
    sink = DryRunSink()
    perception = TruthPerception(predictor.obs_len, predictor.dt_s, FPS)
    pipeline = Pipeline(
        perception, predictor, Controller(GVOConfig()), sink, Scheduler(SchedulerConfig(fps=FPS)), (10.0, 0.0),
        gate=FrameGate(require_image=True),
    )
    modes = []
    for k in range(30):
        truth = scene_frame(k)
        cam = _camera_frame(truth.t_s, rgb=np.zeros((24, 32, 3), np.uint8) if k >= 5 else None)  # dead from 5 on
        frame = Frame(truth.t_s, 0.0, 0.0, 0.0, 0.0, cam.rgb, cam.depth_m, truth.truth_xy_m, truth.truth_ids,
                      truth.truth_labels, cam.image_t_s)
        result = pipeline.run_frame(lambda frame=frame: frame)
        modes.append(result.mode)
        if result.mode == "perception_hold":
            assert sink.last == (0.0, 0.0)
    hold_from = next(k for k, m in enumerate(modes) if m == "perception_hold")
    assert (hold_from - 4) / FPS == pytest.approx(0.5, abs=1.5 / FPS)  # 0.5 s after the last trusted frame
    assert all(m == "perception_hold" for m in modes[hold_from:]) and pipeline.gate.stops == 30 - hold_from
    assert pipeline.gate.refused == {"black image": 25}


def test_grouping_fallback_keeps_the_previous_partition_by_id():
    tracks = Tracks(0.0, 0.4, np.array([3, 4, 9]), np.zeros((3, 2)), [np.zeros((1, 2))] * 3)
    part = reuse_partition(tracks, np.array([4, 3, 5]), np.array([0, 0, 1]))
    assert part[0] == part[1] and part[2] != part[0]  # 3 and 4 stay together; 9 is new and alone


def test_predictor_input_pads_short_histories_backward():
    tracks = Tracks(1.0, 0.4, np.array([1]), np.array([[1.0, 0.0]]), [np.array([[0.6, 0.0], [0.8, 0.0], [1.0, 0.0]])])
    from edge.runtime.pipeline import entities_from_tracks

    obs = predictor_input(entities_from_tracks(tracks, np.array([0])), 5)
    np.testing.assert_allclose(obs[0, :, 0], [0.2, 0.4, 0.6, 0.8, 1.0])
    assert Observations(np.zeros((0, 2))).ids is None


def test_a_stage_that_raises_aborts_only_its_frame():
    pipeline, sink = make_pipeline(CountingPredictor(), FakeClock())  # no overrun skips the detector
    pipeline.run_frame(lambda: scene_frame(0))
    with pytest.raises(PipelineError, match="no ground-truth"):
        pipeline.run_frame(lambda: Frame(0.5, 0, 0, 0, 0))  # a frame the truth detector cannot use
    result = pipeline.run_frame(lambda: scene_frame(2))  # the next frame runs normally
    assert result.command is not None and sink.count == 2
    assert pipeline.scheduler.aborted_frames == 1 and pipeline.scheduler.frames == 2


# ---- what edge-run shows and leaves: the status line and the run folder ------------------------------
class FakeTty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_status_line_only_on_a_terminal():
    pipeline, _ = make_pipeline(CountingPredictor())
    r = pipeline.run_frame(lambda: scene_frame(0))
    text = format_status(30.0, r.report, 0, len(r.entities), r.command.speed_mps, r.command.steer_rad)
    assert "30.0 fps" in text and "e2e" in text and "ent 2" in text and "miss 0" in text
    plain = io.StringIO()
    assert not StatusLine(plain).update(text) and plain.getvalue() == ""
    tty = FakeTty()
    line = StatusLine(tty, every_s=0.0)
    assert line.update(text) and tty.getvalue().startswith("\r" + text)
    line.finish()
    assert tty.getvalue().endswith("\n")


def test_run_folder_without_matplotlib_writes_the_summary_and_says_so(tmp_path, monkeypatch):
    pipeline, _ = make_pipeline(CountingPredictor())
    for k in range(5):
        pipeline.run_frame(lambda k=k: scene_frame(k))
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as on a bare robot install
    summary = write_run_folder(
        tmp_path,
        {"timing": pipeline.scheduler.summary(), "x": float("nan")},
        pipeline.scheduler.log,
        33.3,
        [(0.0, 0.0), (1.0, 0.0)],
        (10.0, 0.0),
    )
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert "matplotlib is not installed" in on_disk["plots_skipped"] and on_disk["plots"] == []
    assert on_disk["x"] is None and on_disk["timing"]["frames"] == 5 == summary["timing"]["frames"]
    assert not (tmp_path / "latency.png").exists()


class StubDetector:
    """Two people side by side inside one group box, every frame (what a detector would report)."""

    class config:  # noqa: N801 - the attribute the perception reads
        in_channels = 4

    def detect(self, rgb, depth_m):
        from edge.perception.detector_config import Detections

        boxes = np.array([[100, 80, 120, 160], [130, 80, 150, 160], [95, 75, 155, 165]], np.float32)
        return Detections(boxes, np.array([0.9, 0.9, 0.8], np.float32), np.array([0, 0, 1], np.int64))


def test_detector_path_hands_group_ownership_to_the_tracker():
    from edge.perception.projection import BoxProjector, PinholeCamera
    from edge.perception.tracker import Tracker, TrackerConfig
    from edge.runtime.pipeline import DetectorPerception

    depth = np.zeros((240, 320), np.float32)
    depth[200:, :] = 1.5  # the floor in front of the robot (a frame with almost no returns is refused)
    depth[80:160, 100:120] = 4.0
    depth[80:160, 130:150] = 4.2
    rgb = np.full((240, 320, 3), 90, np.uint8)
    camera = PinholeCamera.from_fov(320, 240, 58.0, (0.34, 0.0, 0.03))
    perception = DetectorPerception(StubDetector(), BoxProjector(camera), Tracker(TrackerConfig()), "boxes")
    pipeline = Pipeline(
        perception,
        CountingPredictor(),
        Controller(GVOConfig()),
        DryRunSink(),
        Scheduler(SchedulerConfig(fps=FPS), clock_ns=FakeClock()),  # the test's clock: nothing is skipped
        (10.0, 0.0),
    )
    for k in range(20):
        result = pipeline.run_frame(lambda k=k: Frame(k / FPS, 0.0, 0.0, 0.0, 0.0, rgb, depth))
    groups = [e for e in result.entities if e.kind == "group"]
    assert len(groups) == 1 and groups[0].member_count == 2 and len(result.entities) == 1
    assert 4.0 < groups[0].position_m[0] < 5.0  # ahead of the robot, at the depth of the two
    assert perception.frames_without_depth == 0
    # no depth: the frame gate refuses it before the detector runs, and counts it
    pipeline.run_frame(lambda: Frame(1.0, 0.0, 0.0, 0.0, 0.0, rgb, None))
    assert pipeline.gate.refused == {"no image": 1} and perception.frames_without_depth == 0


def walkers(k: int) -> Tracks:
    """Frame k at 30 fps: tracks 1 and 2 walk side by side (0.7 m apart), track 3 crosses the other way."""
    dt = 0.4
    t = k / FPS
    lags = np.arange(7, -1, -1) * dt  # (8,) oldest first
    rows = [t - lag for lag in lags if t - lag >= 0.0]
    tt = np.array(rows)[:, None]  # (rows, 1)
    h1 = np.hstack([1.2 * tt, np.full_like(tt, 1.0)])
    h2 = np.hstack([1.2 * tt, np.full_like(tt, 1.7)])
    h3 = np.hstack([8.0 - 1.2 * tt, np.full_like(tt, 2.6)])
    hist = [h1, h2, h3]
    return Tracks(t, dt, np.array([1, 2, 3]), np.array([h[-1] for h in hist]), hist)


def test_track_grouper_groups_walkers_by_motion_once_per_predictor_step():
    grouper = TrackGrouper(obs_len=8, dt_s=0.4)
    for k in range(int(4.0 * FPS)):  # 4 s of frames at 30 fps
        tracks = walkers(k)
        part = partition_tracks(tracks, 2.5, grouper)
    assert part[0] == part[1] != part[2]  # the pair is one entity, the crosser another
    assert grouper.updates == 10  # once per 0.4 s of frame time, not once per frame (120)
    window = grouper.window(walkers(3))  # 0.1 s in: one row only, standing still
    assert window.shape == (3, 8, 2) and np.allclose(window[:, 0], window[:, -1])
    # tracks that carry labels (ground truth) never consult the grouper
    labelled = Tracks(
        0.0, 0.4, np.array([1, 2]), np.array([[0.0, 0.0], [0.5, 0.0]]), [np.zeros((1, 2))] * 2, np.array([-1, -1])
    )
    assert partition_tracks(labelled, 2.5, grouper).tolist() == [0, 1]


def test_detector_perception_refuses_an_unknown_group_source():
    from edge.perception.tracker import Tracker, TrackerConfig
    from edge.runtime.pipeline import DetectorPerception

    with pytest.raises(PipelineError, match="group_source"):
        DetectorPerception(StubDetector(), None, Tracker(TrackerConfig()), "colour")


# ---- the LiDAR at the gate, and the free-space rule fed from trusted sweeps --------------------------------


def _sweep(stamp_s: float, nan_from_deg: float | None = None, nan_to_deg: float | None = None):
    """A sweep of an empty room at stamp_s with 2 cm noise (no two sweeps alike), NaN in a sector if given."""
    from dataclasses import replace

    from scan_cast import cast

    base = cast(walls=[((-6.0, -6.0), (-6.0, 6.0), 3.0), ((6.0, -6.0), (6.0, 6.0), 3.0)], stamp_s=stamp_s)
    rng = np.random.default_rng(int(stamp_s * 1000))
    r = np.asarray(base.ranges_m, dtype=np.float64) + rng.normal(0.0, 0.02, base.ranges_m.shape)
    if nan_from_deg is not None:
        turn = np.mod(base.angles_rad() - np.radians(nan_from_deg), 2.0 * np.pi)
        r[:, turn <= np.radians(nan_to_deg - nan_from_deg)] = np.nan
    return replace(base, ranges_m=r.astype(np.float32))


def test_the_frame_gate_refuses_lidar_sweeps_it_must_not_trust():
    from dataclasses import replace

    gate = FrameGate(require_scan=True)
    first = _sweep(0.0)
    assert [gate.check(Frame(t, 0.0, 0.0, 0.0, 0.0, scan=first)) for t in (0.0, 1 / 30, 2 / 30)] == [""] * 3
    assert gate.check(Frame(SCAN_MAX_AGE_S + 0.01, 0.0, 0.0, 0.0, 0.0, scan=first)) == "stale scan"  # it went quiet
    second = _sweep(0.3)
    assert gate.check(Frame(0.31, 0.0, 0.0, 0.0, 0.0, scan=second)) == ""
    restamped = replace(second, stamp_s=0.4, ranges_m=second.ranges_m.copy())  # a stuck driver, new stamps
    assert gate.check(Frame(0.41, 0.0, 0.0, 0.0, 0.0, scan=restamped)) == "frozen scan"
    assert gate.check(Frame(0.42, 0.0, 0.0, 0.0, 0.0, scan=_sweep(0.2))) == "frozen scan"  # an older sweep, anew
    dead = replace(_sweep(0.5), ranges_m=np.full_like(second.ranges_m, np.nan))
    assert gate.check(Frame(0.51, 0.0, 0.0, 0.0, 0.0, scan=dead)) == "unreadable scan"
    assert gate.check(Frame(0.52, 0.0, 0.0, 0.0, 0.0, scan=_sweep(0.52, 10.0, 100.0))) == ""  # blinded: the rule's
    assert gate.check(Frame(0.53, 0.0, 0.0, 0.0, 0.0, scan={"ranges": []})) == "malformed scan"
    assert gate.check(Frame(0.54, 0.0, 0.0, 0.0, 0.0)) == "no scan"
    assert FrameGate().check(Frame(0.55, 0.0, 0.0, 0.0, 0.0)) == ""  # no LiDAR expected: nothing to check
    assert gate.refused == {"stale scan": 1, "frozen scan": 2, "unreadable scan": 1, "malformed scan": 1,
                            "no scan": 1}


def _lidar_frame(t_s: float, scan) -> Frame:
    """A frame with a sweep and nobody around (ground truth)."""
    return Frame(t_s, 0.0, 0.0, 0.0, 0.0, truth_xy_m=np.zeros((0, 2)), truth_ids=np.zeros(0, np.int64),
                 truth_labels=np.zeros(0, np.int64), scan=scan)


def _lidar_pipeline(free_space=None) -> tuple[Pipeline, DryRunSink]:
    return make_pipeline(CountingPredictor(), gate=FrameGate(require_scan=True), free_space=free_space)


def test_a_silent_lidar_stops_the_robot_after_the_hold_and_it_goes_again_with_fresh_sweeps():
    pipeline, sink = _lidar_pipeline()
    modes, scan = [], None
    for k in range(60):  # sweeps at 10 Hz, none from frame 9 (0.3 s) to frame 39 (1.3 s)
        t = k / FPS
        if k % 3 == 0 and not 9 <= k < 39:
            scan = _sweep(t)
        modes.append(pipeline.run_frame(lambda t=t, scan=scan: _lidar_frame(t, scan)).mode)
    hold_from = next(k for k, m in enumerate(modes) if m == "perception_hold")
    assert hold_from / FPS == pytest.approx(0.2 + SCAN_MAX_AGE_S + PERCEPTION_HOLD_S, abs=1.5 / FPS)
    assert modes[39] != "perception_hold" and modes[38] == "perception_hold"  # the first fresh sweep: trusted
    assert pipeline.gate.refused == {"stale scan": 25}  # frames 14-38: more than 0.25 s after the sweep at 0.2 s


def test_the_pipeline_feeds_the_free_space_rule_from_trusted_sweeps():
    from edge.plan.free_space import FreeSpaceMap

    for blind, free_space, drives in ((False, FreeSpaceMap(), True), (True, FreeSpaceMap(), False),
                                      (True, None, True)):
        pipeline, sink = _lidar_pipeline(free_space)
        speeds = []
        for k in range(15):
            t = k / FPS
            if k % 3 == 0:  # a sweep at 10 Hz, carried by the frames until the next
                scan = _sweep(t, -45.0, 45.0) if blind else _sweep(t)
            pipeline.run_frame(lambda t=t, scan=scan: _lidar_frame(t, scan))
            speeds.append(sink.last[0])
        assert (max(speeds) > 0.5) == drives, (blind, free_space)
        assert pipeline.free_space_limited == (15 if blind and free_space is not None else 0)
