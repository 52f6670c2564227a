"""Track scoring through py-motmetrics: the oracle scores 1, a miss, a false track and a switch cost."""

import numpy as np

from edge.runtime.pipeline import Frame, Tracks
from sim.episodes.tracking import TrackingLog, score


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
