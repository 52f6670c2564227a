"""Track scoring through py-motmetrics: the oracle scores 1, a miss, a false track and a switch cost; group
pairs scored on the tracked people."""

import numpy as np

from edge.runtime.pipeline import Frame, Tracks
from sim.episodes.tracking import TrackingLog, group_score, score


def _frame(t, truth_xy, truth_ids, robot=(0.0, 0.0)):
    return Frame(t, robot[0], robot[1], 0.0, 0.0, truth_xy_m=np.asarray(truth_xy, float),
                 truth_ids=np.asarray(truth_ids, np.int64))


def _tracks(t, xy, ids):
    xy = np.asarray(xy, float).reshape(-1, 2)
    return Tracks(t, 0.4, np.asarray(ids, np.int64), xy, [p[None] for p in xy])


def _log(make_tracks, n=30):
    log = TrackingLog(every=1)
    for k in range(n):
        truth = [(2.0 + 0.1 * k, 0.0), (0.0, 3.0), (20.0, 0.0)]  # the third is beyond 8 m: never scored
        log.add(_frame(k / 10, truth, [1, 2, 3]), make_tracks(k, truth))
    return log


def test_perfect_tracks_score_one_and_people_beyond_the_radius_do_not_count():
    out = score([_log(lambda k, truth: _tracks(k / 10, truth, [7, 8, 9]))])
    assert out["mota"] == 1.0 and out["idf1"] == 1.0 and out["num_objects"] == 60 and out["frames"] == 30


def test_misses_false_tracks_and_switches_lower_the_scores():
    def switching(k, truth):
        ids = [7, 8] if k < 15 else [8, 7]  # the two tracks trade people half way
        return _tracks(k / 10, truth[:2], ids)

    def missing_and_false(k, truth):
        return _tracks(k / 10, [truth[0], (5.0, 5.0)], [7, 99])  # person 2 never tracked, a ghost at (5, 5)

    sw = score([_log(switching)])
    assert sw["num_switches"] == 2 and sw["mota"] < 1.0 and sw["idf1"] < 0.6
    mf = score([_log(missing_and_false)])
    assert mf["num_misses"] == 30 and mf["num_false_positives"] == 30
    assert mf["mota"] == 0.0  # (30 misses + 30 false) / 60 objects
    # two episodes in one accumulator: their ids never mix
    both = score([_log(lambda k, t: _tracks(k / 10, t, [7, 8, 9])), _log(lambda k, t: _tracks(k / 10, t, [7, 8, 9]))])
    assert both["mota"] == 1.0 and both["num_switches"] == 0 and both["frames"] == 60


def test_nothing_to_score_is_none():
    assert score([TrackingLog()]) == {"mota": None, "idf1": None, "frames": 0}


def test_group_pairs_are_scored_on_the_tracked_people_only():
    """Truth: people 1 and 2 walk together (label 5), 3 alone, 4 with 1 and 2 too but never tracked. The
    partition puts 1 and 2 together and, wrongly, 3 with them on half the frames."""
    log = TrackingLog(every=1)
    truth = np.array([(2.0, 0.0), (2.0, 0.6), (4.0, -2.0), (3.0, 3.0)])
    for k in range(10):
        frame = Frame(k / 10, 0.0, 0.0, 0.0, 0.0, truth_xy_m=truth, truth_ids=np.array([1, 2, 3, 4]),
                      truth_labels=np.array([5, 5, -1, 5]))
        tracks = _tracks(k / 10, truth[:3] + 0.05, [10, 11, 12])  # person 4 is not tracked
        part = np.array([0, 0, 0 if k < 5 else 1])
        log.add(frame, tracks, part)
    assert log.pairs == [10, 10, 0]  # (1, 2) found on all 10 frames; (1, 3) and (2, 3) wrongly on 5 each
    out = group_score({"zara01": [log], "eth": [TrackingLog()]})
    z = out["per_scene"]["zara01"]
    assert z["precision"] == 0.5 and z["recall"] == 1.0
    assert out["mean_f1"] == z["f1"] and out["per_scene"]["eth"]["f1"] is None  # a scene with no pairs: not scored


def test_visible_score_leaves_out_people_no_sensor_saw_and_ignores_tracks_on_them():
    # person 1 seen, person 2 hidden behind others (no LiDAR return lately); a track follows each, and a ghost
    log = TrackingLog(every=1)
    for k in range(20):
        truth = [(2.0, 0.1 * k), (4.0, 0.0)]
        frame = Frame(k / 10, 0.0, 0.0, 0.0, 0.0, truth_xy_m=np.asarray(truth, float),
                      truth_ids=np.array([1, 2]), truth_visible=np.array([True, False]))
        log.add(frame, _tracks(k / 10, [truth[0], truth[1], (5.0, 5.0)], [7, 8, 9]))
    every = score([log])
    assert every["num_objects"] == 40 and every["num_false_positives"] == 20 and every["num_misses"] == 0
    seen = score([log], visible=True)
    # only person 1 counts; the track on hidden person 2 is neither true nor false; the ghost stays false
    assert seen["num_objects"] == 20 and seen["num_false_positives"] == 20 and seen["num_misses"] == 0
    assert seen["mota"] == 0.0 and every["mota"] == 0.5
    # a frame with no visibility (a real recording, a faulted truth) adds nothing to the visible score
    bare = TrackingLog(every=1)
    bare.add(_frame(0.0, [(2.0, 0.0)], [1]), _tracks(0.0, [(2.0, 0.0)], [7]))
    assert score([bare], visible=True)["frames"] == 0 and score([bare])["frames"] == 1
