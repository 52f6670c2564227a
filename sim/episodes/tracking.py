"""How well an episode's person tracks follow the people, scored with py-motmetrics (CLEAR MOT and IDF1).

    log = TrackingLog(radius_m=8.0)
    log.add(frame, tracks, partition)  # each perception frame: the sim's truth, the pipeline's tracks and
                                       # the groups it found in them (the entity of each track)
    score([log, ...])               # one accumulator over every episode's frames -> {"mota", "idf1", ...}
    group_score({scene: [log, ...]})  # pairwise group F1 on the tracked people, per scene and the mean

Every `every`-th frame (10 Hz at 30 fps) the people within `radius_m` of the robot are the ground truth
and the tracks within `radius_m` the hypotheses, matched within `match_m` (squared distances to
motmetrics, NaN beyond). The truth is the sim's (every person, seen or hidden); truth perception's tracks
score as an oracle. `score(logs, visible=True)` scores on the people the sensors could have tracked:
those a LiDAR beam returned from within the last `sim.episodes.episode.VISIBLE_S` (`Frame.truth_visible`,
from the sim's ray hits), as nuScenes drops boxes no LiDAR point falls in; a track on a person hidden
that long (and within `match_m` of no one seen) is ignored, as MOTChallenge ignores tracks on its
ignored boxes. Both are reported; the first counts everyone, hidden behind others or not.
Episodes are kept apart in the one accumulator: frame and object ids are offset per episode. The
metric is motmetrics' own; this module only hands it distances.

Groups, by the rule of the group detector's scoring on the raw scenes (training.groups.scoring): pairs
of people, "same group" or not, counted over frames. Here the people are the ones the sensors track:
on each scored frame, every truth person within `radius_m` matched to a track within `match_m`
(nearest pairs first); for every two of them the truth is "same labelled group" (the scene's
groups.txt labels) and the decision is "their tracks went into the same entity". Precision, recall and
F1 count pair-frames; `group_score` gives F1 per scene and the mean over the scenes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from edge.perception.assignment import nearest_pairs

TRACK_RADIUS_M = 8.0
MATCH_M = 0.5
ID_STRIDE = 10_000_000  # object and hypothesis ids of episode k: k * ID_STRIDE + id


@dataclass
class TrackingLog:
    radius_m: float = TRACK_RADIUS_M
    every: int = 3
    frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)  # (gt ids, hyp ids, d2)
    visible_frames: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=list)  # the same, seen
    pairs: list[int] = field(default_factory=lambda: [0, 0, 0])  # group pair-frames: tp, fp, fn
    _n: int = 0

    def add(self, frame, tracks, partition: np.ndarray | None = None) -> None:
        """frame: edge.runtime.pipeline.Frame (its truth, odometry frame); tracks: its Tracks (or None);
        partition: (n tracks,) the entity each track went into (None: groups not scored)."""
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
        if partition is not None and frame.truth_labels is not None and d2.size:
            part = np.asarray(partition, dtype=np.int64)[keep]
            self._add_pairs(np.asarray(frame.truth_labels, dtype=np.int64)[near], part, d2)
        d2 = np.where(d2 <= MATCH_M**2, d2, np.nan)
        self.frames.append((gt_ids, hyp_ids, d2))
        if frame.truth_visible is not None:
            seen = np.asarray(frame.truth_visible, dtype=bool)[near]
            close = ~np.isnan(d2)  # (n_gt, n_hyp) within MATCH_M
            # a track on a person no sensor saw lately (and on no one seen) is ignored, neither true nor false
            ignored = close[~seen].any(axis=0) & ~close[seen].any(axis=0)
            self.visible_frames.append((gt_ids[seen], hyp_ids[~ignored], d2[seen][:, ~ignored]))

    def _add_pairs(self, labels: np.ndarray, part: np.ndarray, d2: np.ndarray) -> None:
        """Group pair counts of one frame: labels (n_gt,) truth groups (-1 alone), part (n_hyp,) entities."""
        gi, hi = nearest_pairs(np.sqrt(d2), MATCH_M)
        if gi.size < 2:
            return
        lab, ent = labels[gi], part[hi]
        iu = np.triu_indices(gi.size, k=1)
        truth = (lab[iu[0]] == lab[iu[1]]) & (lab[iu[0]] >= 0)
        found = ent[iu[0]] == ent[iu[1]]
        self.pairs[0] += int(np.count_nonzero(truth & found))
        self.pairs[1] += int(np.count_nonzero(~truth & found))
        self.pairs[2] += int(np.count_nonzero(truth & ~found))


def score(logs: list[TrackingLog], visible: bool = False) -> dict:
    """MOTA, IDF1 and their counts over all the logs' frames (None when there was nothing to score);
    visible: over the people the LiDAR saw lately only (`Frame.truth_visible`), tracks on the others
    ignored."""
    import motmetrics as mm  # optional dep (the sim extra): only the suites score tracks

    acc = mm.MOTAccumulator(auto_id=True)
    n = 0
    for k, log in enumerate(logs):
        for gt_ids, hyp_ids, d2 in log.visible_frames if visible else log.frames:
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


def group_score(logs_by_scene: dict[str, list[TrackingLog]]) -> dict:
    """Pairwise group precision, recall and F1 per scene (over its logs' pair-frames), and the mean F1
    over the scenes that had a true or a found pair (None when none had)."""
    per = {}
    for scene, logs in logs_by_scene.items():
        tp, fp, fn = (sum(log.pairs[i] for log in logs) for i in range(3))
        p = tp / (tp + fp) if tp + fp else 0.0
        r = tp / (tp + fn) if tp + fn else 0.0
        f1 = 2 * p * r / (p + r) if p + r else 0.0
        per[scene] = {"f1": f1 if tp + fp + fn else None, "precision": p, "recall": r, "tp": tp, "fp": fp, "fn": fn}
    scored = [v["f1"] for v in per.values() if v["f1"] is not None]
    return {"mean_f1": sum(scored) / len(scored) if scored else None, "per_scene": per}
