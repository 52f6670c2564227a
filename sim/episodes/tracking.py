"""How well an episode's person tracks follow the people, scored with py-motmetrics (CLEAR MOT and IDF1).

    log = TrackingLog(radius_m=8.0)
    log.add(frame, tracks)          # each perception frame: the sim's truth and the pipeline's tracks
    score([log, ...])               # one accumulator over every episode's frames -> {"mota", "idf1", ...}

Every `every`-th frame (10 Hz at 30 fps) the people within `radius_m` of the robot are the ground truth
and the tracks within `radius_m` the hypotheses, matched within `match_m` (squared distances to
motmetrics, NaN beyond). The truth is the sim's (every person, seen or hidden); truth perception's tracks
score as an oracle. Episodes are kept apart in the one accumulator: frame and object ids are offset per
episode. The metric is motmetrics' own; this module only hands it distances.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

TRACK_RADIUS_M = 8.0
MATCH_M = 0.5
ID_STRIDE = 10_000_000  # object and hypothesis ids of episode k: k * ID_STRIDE + id


@dataclass
class TrackingLog:
    radius_m: float = TRACK_RADIUS_M
    every: int = 3
    frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)  # (gt ids, hyp ids, d2)
    _n: int = 0

    def add(self, frame, tracks) -> None:
        """frame: edge.runtime.pipeline.Frame (its truth, odometry frame); tracks: its Tracks (or None)."""
        self._n += 1
        if (self._n - 1) % self.every or frame is None or frame.truth_xy_m is None or frame.truth_ids is None:
            return
        here = np.array([frame.x_m, frame.y_m])
        gt_xy = np.asarray(frame.truth_xy_m, dtype=np.float64).reshape(-1, 2)
        near = np.hypot(*(gt_xy - here).T) <= self.radius_m if gt_xy.size else np.zeros(0, bool)
        gt_ids, gt_xy = np.asarray(frame.truth_ids, dtype=np.int64)[near], gt_xy[near]
        if tracks is None or len(tracks.ids) == 0:
            hyp_ids, hyp_xy = np.zeros(0, np.int64), np.zeros((0, 2))
        else:
            hyp_xy = np.asarray(tracks.xy_m, dtype=np.float64).reshape(-1, 2)
            keep = np.hypot(*(hyp_xy - here).T) <= self.radius_m
            hyp_ids, hyp_xy = np.asarray(tracks.ids, dtype=np.int64)[keep], hyp_xy[keep]
        d2 = ((gt_xy[:, None, :] - hyp_xy[None, :, :]) ** 2).sum(axis=2)  # (n_gt, n_hyp)
        d2 = np.where(d2 <= MATCH_M**2, d2, np.nan)
        self.frames.append((gt_ids, hyp_ids, d2))


def score(logs: list[TrackingLog]) -> dict:
    """MOTA, IDF1 and their counts over all the logs' frames (None when there was nothing to score)."""
    import motmetrics as mm  # optional dep (the sim extra): only the suites score tracks

    acc = mm.MOTAccumulator(auto_id=True)
    n = 0
    for k, log in enumerate(logs):
        for gt_ids, hyp_ids, d2 in log.frames:
            acc.update((k * ID_STRIDE + gt_ids).tolist(), (k * ID_STRIDE + hyp_ids).tolist(), d2)
            n += 1
    if n == 0:
        return {"mota": None, "idf1": None, "frames": 0}
    names = ["mota", "idf1", "num_objects", "num_misses", "num_false_positives", "num_switches"]
    row = mm.metrics.create().compute(acc, metrics=names, name="all").iloc[0]
    out = {k: float(row[k]) for k in ("mota", "idf1")}
    out.update({k: int(row[k]) for k in names[2:]})
    out["frames"] = n
    return out
