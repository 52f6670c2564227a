"""The budget bench's recorded input: a looped recording hands each LiDAR sweep on once per pass, restamped,
and the sensor perceptions' detectors are timed call by call inside the detector stage (no timings asserted)."""

import math

import numpy as np

from edge.perception.scan import LaserScan, full_turn
from edge.replay.recording import ReplayReader, ReplayWriter
from edge.runtime.build import PipelineConfig, make_perception
from edge.runtime.pipeline import Frame
from sim.suites.bench_budget import ReplayFrames, substage_timers

FPS = 15.0


def _sweep(stamp_s: float, rng: np.random.Generator) -> LaserScan:
    a0, da = full_turn(540)
    r = rng.uniform(0.5, 20.0, (4, 540)).astype(np.float32)
    return LaserScan(stamp_s, a0, da, 0.05, 30.0, np.radians([2.0, 6.0, 11.0, 17.0]), r, mount_m=(0.28, 0.0, 0.1))


def _recording(root, n_frames: int = 9, every: int = 3):
    rng = np.random.default_rng(0)
    with ReplayWriter(root, 8, 6, FPS, depth="none", goal_m=(5.0, 0.0), source="test") as w:
        for k in range(n_frames):
            t = k / FPS
            if k % every == 0:
                scan = _sweep(t, rng)
            w.write(Frame(t, 0.1 * k, 0.0, 0.0, 0.5, truth_xy_m=np.array([[2.0, 1.0]]), truth_ids=np.array([7]),
                          truth_labels=np.array([-1]), scan=scan))
    return ReplayReader(root)


def test_a_looped_recording_hands_each_sweep_on_once_per_pass(tmp_path):
    reader = _recording(tmp_path)
    frames = ReplayFrames(reader, FPS, images=False)
    last, new = -math.inf, []
    for loop in range(3):
        for k in range(len(frames)):
            f = frames.frame(k, loop)
            assert f.scan is not None and f.scan.stamp_s <= f.t_s + 1e-9
            if f.scan.stamp_s > last:  # what the sensor perceptions take as a new sweep
                new.append((loop, k))
                last = f.scan.stamp_s
            assert f.truth_ids.tolist() == [7 + loop * 1_000_000]
    assert new == [(loop, k) for loop in range(3) for k in (0, 3, 6)]
    f = frames.frame(4, 2)
    assert f.scan is frames.frame(5, 2).scan  # restamped once per sweep and pass
    assert f.scan.stamp_s == reader.scans[1].stamp_s + 2 * frames.loop_s
    assert f.scan.ranges_m.tobytes() == reader.scans[1].ranges_m.tobytes()


def test_the_range_detector_is_timed_inside_the_detector_stage(tmp_path):
    reader = _recording(tmp_path)
    perception, _ = make_perception(PipelineConfig(predictor="cv", perception="lidar"), 8, 0.4)
    timers = substage_timers(perception)
    assert set(timers) == {"range_detector"}
    for k in range(len(reader)):
        frame = reader.frame(k, load_images=False)
        perception.project(frame, perception.detect(frame))  # a sweep is taken once (project marks it)
    fig = timers["range_detector"].figures()
    assert fig["calls"] == len(reader.scans) and fig["p50"] is not None
    truth, _ = make_perception(PipelineConfig(predictor="cv", perception="truth"), 8, 0.4)
    assert substage_timers(truth) == {}
