"""AP@0.5 of the group/person detector on held-out frames, for any `detect(rgb, depth_m) -> Detections`.

    ap = evaluate_detect(detect, frames)          # detect: float PyTorch, int8 NumPy, anything
    ap["group"]["ap"], ap["person"]["ap"]

Per class, VOC style: every detection of the class over all frames, best score first, is matched to
the unmatched ground-truth box of its frame with the highest IoU; IoU >= iou_threshold makes it a
true positive, otherwise (or when that box is taken) a false positive. AP is the area under the
precision/recall curve with all-point interpolation (precision made monotone from the right, summed
over every recall step), as the VOC devkit from 2010 on.

"Difficult" boxes, as VOC: a ground-truth box farther than `max_range_m` (person: its true position;
group: its centroid; in the robot frame) or shorter than `min_height_px` is not counted as a positive,
and a detection matching it is neither true nor false positive. max_range_m = 10 m is the tracker's
sensing range (and the camera's depth reads nothing past 12 m); min_height_px = 16 is a person at
~23 m.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.perception.detector_config import CLASSES, Detections
from edge.perception.detector_decode import DecodeConfig, decode
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError


@dataclass(frozen=True)
class EvalConfig(FrozenConfig):
    iou_threshold: float = 0.5
    max_range_m: float = 10.0
    min_height_px: int = 16
    score_threshold: float = 0.01  # decoding threshold for AP: low, so the whole PR curve is seen
    max_detections: int = 100

    def __post_init__(self) -> None:
        require_positive("EvalConfig", max_range_m=self.max_range_m, max_detections=self.max_detections)
        if not 0.0 < self.iou_threshold <= 1.0:
            raise ConfigError(f"EvalConfig.iou_threshold must be in (0, 1], got {self.iou_threshold}")
        if self.min_height_px < 0:
            raise ConfigError(f"EvalConfig.min_height_px must be >= 0, got {self.min_height_px}")


def voc_ap(recall: np.ndarray, precision: np.ndarray) -> float:
    """Area under a PR curve (recall ascending), all-point interpolation."""
    r = np.concatenate([[0.0], np.asarray(recall, np.float64), [1.0]])
    p = np.concatenate([[0.0], np.asarray(precision, np.float64), [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]  # precision at recall >= r, monotone
    steps = np.flatnonzero(r[1:] != r[:-1])
    return float(np.sum((r[steps + 1] - r[steps]) * p[steps + 1]))


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of boxes a (n, 4) with boxes b (m, 4), x0, y0, x1, y1 -> (n, m)."""
    a = np.asarray(a, np.float64).reshape(-1, 4)[:, None, :]
    b = np.asarray(b, np.float64).reshape(-1, 4)[None, :, :]
    w = np.clip(np.minimum(a[..., 2], b[..., 2]) - np.maximum(a[..., 0], b[..., 0]), 0.0, None)
    h = np.clip(np.minimum(a[..., 3], b[..., 3]) - np.maximum(a[..., 1], b[..., 1]), 0.0, None)
    inter = w * h
    area_a = (a[..., 2] - a[..., 0]) * (a[..., 3] - a[..., 1])
    area_b = (b[..., 2] - b[..., 0]) * (b[..., 3] - b[..., 1])
    return inter / np.maximum(area_a + area_b - inter, 1e-12)


@dataclass(frozen=True)
class FrameTruth:
    """One frame's ground truth of one class."""

    boxes_px: np.ndarray  # (n, 4)
    difficult: np.ndarray  # (n,) bool


def class_ap(
    detections: Sequence[tuple[np.ndarray, np.ndarray]], truth: Sequence[FrameTruth], iou_threshold: float
) -> dict:
    """VOC AP of one class. detections[f] = (boxes (d, 4), scores (d,)) of frame f; truth[f] its FrameTruth."""
    if len(detections) != len(truth):
        raise ValueError(f"class_ap: {len(detections)} frames of detections but {len(truth)} of ground truth")
    frame_of, scores, boxes = [], [], []
    for f, (b, s) in enumerate(detections):
        b = np.asarray(b, np.float64).reshape(-1, 4)
        s = np.asarray(s, np.float64).reshape(-1)
        if b.shape[0] != s.shape[0]:
            raise ValueError(f"class_ap: frame {f} has {b.shape[0]} boxes but {s.shape[0]} scores")
        frame_of.append(np.full(s.size, f, np.int64))
        scores.append(s)
        boxes.append(b)
    frame_of = np.concatenate(frame_of) if frame_of else np.zeros(0, np.int64)
    scores = np.concatenate(scores) if scores else np.zeros(0)
    boxes = np.concatenate(boxes) if boxes else np.zeros((0, 4))
    n_pos = int(sum(int((~t.difficult).sum()) for t in truth))
    order = np.argsort(-scores, kind="stable")
    taken = [np.zeros(t.difficult.size, bool) for t in truth]
    cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # frame -> (its detection indices, their IoU rows)
    tp = np.zeros(order.size, bool)
    fp = np.zeros(order.size, bool)
    for rank, d in enumerate(order.tolist()):
        f = int(frame_of[d])
        t = truth[f]
        if t.difficult.size == 0:
            fp[rank] = True
            continue
        if f not in cache:
            rows = np.flatnonzero(frame_of == f)
            cache[f] = (rows, iou_matrix(boxes[rows], t.boxes_px))
        rows, m = cache[f]
        row = m[int(np.searchsorted(rows, d))]
        free = np.where(taken[f] & ~t.difficult, -1.0, row)  # a taken box cannot match again
        j = int(np.argmax(free))
        if free[j] >= iou_threshold:
            if t.difficult[j]:
                continue  # neither true nor false positive
            taken[f][j] = True
            tp[rank] = True
        else:
            fp[rank] = True
    counted = tp | fp
    ctp = np.cumsum(tp[counted])
    cfp = np.cumsum(fp[counted])
    if n_pos == 0:
        return {"ap": float("nan"), "positives": 0, "detections": int(counted.sum()), "max_recall": float("nan")}
    recall = ctp / n_pos
    precision = ctp / np.maximum(ctp + cfp, 1)
    return {
        "ap": voc_ap(recall, precision),
        "positives": n_pos,
        "detections": int(counted.sum()),
        "max_recall": float(recall[-1]) if recall.size else 0.0,
    }


def frame_truths(frames, cfg: EvalConfig) -> dict[str, list[FrameTruth]]:
    """Per class, the ground truth of every frame of a DetectorFrames set, with difficult flags."""
    out: dict[str, list[FrameTruth]] = {c: [] for c in CLASSES}
    for table in frames.tables:
        for name in CLASSES:
            boxes = np.asarray(table[f"{name}_boxes_px"], np.float64).reshape(-1, 4)
            xy = np.asarray(table[f"{name}_xy_robot_m"], np.float64).reshape(-1, 2)
            far = np.hypot(xy[:, 0], xy[:, 1]) > cfg.max_range_m
            short = (boxes[:, 3] - boxes[:, 1]) < cfg.min_height_px
            out[name].append(FrameTruth(boxes, far | short))
    return out


def evaluate_detections(detections: Sequence[Detections], frames, cfg: EvalConfig | None = None) -> dict:
    """AP per class of one Detections per frame (in frame order) against a DetectorFrames set."""
    cfg = cfg or EvalConfig()
    if len(detections) != len(frames):
        raise ValueError(f"evaluate_detections: {len(detections)} detections for {len(frames)} frames")
    truth = frame_truths(frames, cfg)
    result = {}
    for c, name in enumerate(CLASSES):
        per_frame = [(d.boxes_px[d.classes == c], d.scores[d.classes == c]) for d in detections]
        result[name] = class_ap(per_frame, truth[name], cfg.iou_threshold)
    result["frames"] = len(frames)
    return result


def evaluate_detect(
    detect: Callable[[np.ndarray, np.ndarray], Detections], frames, cfg: EvalConfig | None = None
) -> dict:
    """AP per class of `detect(rgb (H, W, 3) uint8, depth_m (H, W) float32) -> Detections` over every frame."""
    dets = []
    for i in range(len(frames)):
        d = detect(frames.rgb[i], frames.depth_m(i))
        if not isinstance(d, Detections):
            raise TypeError(f"evaluate_detect: detect() must return Detections, got {type(d).__name__}")
        dets.append(d)
    return evaluate_detections(dets, frames, cfg)


def torch_detections(net, frames, cfg: EvalConfig | None = None, batch: int = 16) -> list[Detections]:
    """Float PyTorch detections of every frame (batched forward, NumPy decoding of edge.perception.detector_decode)."""
    import torch  # optional heavy dep (the train extra)

    from training.models.detector import preprocess_torch  # deferred: pulls torch

    cfg = cfg or EvalConfig()
    dcfg = DecodeConfig(score_threshold=cfg.score_threshold, max_detections=cfg.max_detections)
    config = net.config
    was_training = net.training
    net.eval()
    out = []
    with torch.no_grad():
        for lo in range(0, len(frames), batch):
            idx = range(lo, min(lo + batch, len(frames)))
            rgb = torch.from_numpy(frames.rgb[lo : idx.stop])
            depth = torch.from_numpy(np.stack([frames.depth_m(i) for i in idx])) if config.in_channels == 4 else None
            head = net(preprocess_torch(rgb, depth, config)).numpy()  # (b, 10, Hg, Wg)
            out += [decode(h, config, dcfg) for h in head]
    net.train(was_training)
    return out


def torch_detect(net, cfg: EvalConfig | None = None) -> Callable[[np.ndarray, np.ndarray], Detections]:
    """A detect(rgb, depth_m) callable of a float PyTorch DetectorNet (one frame at a time)."""
    import torch  # optional heavy dep (the train extra)

    from training.models.detector import preprocess_torch  # deferred: pulls torch

    cfg = cfg or EvalConfig()
    dcfg = DecodeConfig(score_threshold=cfg.score_threshold, max_detections=cfg.max_detections)
    net.eval()

    def detect(rgb: np.ndarray, depth_m: np.ndarray) -> Detections:
        with torch.no_grad():
            d = torch.from_numpy(depth_m[None]) if net.config.in_channels == 4 else None
            head = net(preprocess_torch(torch.from_numpy(rgb[None]), d, net.config))[0].numpy()
        return decode(head, net.config, dcfg)

    return detect


def _ap_table(detections: Sequence[Detections], frames, cfg: EvalConfig) -> dict:
    """AP per class on all frames and per scene."""
    whole = evaluate_detections(detections, frames, cfg)
    per_scene = {}
    for scene in sorted(set(frames.scenes.tolist())):
        idx = np.flatnonzero(frames.scenes == scene)
        per_scene[scene] = evaluate_detections([detections[i] for i in idx.tolist()], frames.select(idx), cfg)
    return {"all": whole, "per_scene": per_scene}


def proximity_oracle(frames, cfg: EvalConfig, link_m: float = 1.0) -> dict:
    """Group AP@0.5 of groups built from the TRUE positions of the visible people, with no labels.

    Per frame: the visible people (their ground-truth boxes and robot-frame positions) linked when
    within `link_m` of each other (single linkage); each linked part of two or more is a group box (the
    union of its members' boxes) scored by how tight it is (1 / mean member distance). A perfect person
    detector plus perfect depth gives exactly this, so it bounds what any single-frame grouping by
    proximity can reach: the image shows who is near whom, not who walks with whom.
    """
    truth = frame_truths(frames, cfg)["group"]
    per_frame = []
    for table in frames.tables:
        boxes = np.asarray(table["person_boxes_px"], np.float64).reshape(-1, 4)
        xy = np.asarray(table["person_xy_robot_m"], np.float64).reshape(-1, 2)
        n = xy.shape[0]
        if n < 2:  # nobody, or one person: no group can be formed
            per_frame.append((np.zeros((0, 4)), np.zeros(0)))
            continue
        dist = np.hypot(xy[:, None, 0] - xy[None, :, 0], xy[:, None, 1] - xy[None, :, 1])  # (n, n)
        part = np.arange(n)
        changed = True
        while changed:  # single linkage: every person takes the smallest part id within link_m
            linked = np.where(dist <= link_m, part[None, :], n)  # (n, n)
            new = np.minimum(part, linked.min(axis=1))
            changed = bool(np.any(new != part))
            part = new[new]
        out_boxes, scores = [], []
        for p in np.unique(part).tolist():
            members = np.flatnonzero(part == p)
            if members.size < 2:
                continue
            b = boxes[members]
            out_boxes.append([b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()])
            sub = dist[np.ix_(members, members)]
            scores.append(1.0 / (1e-3 + sub[sub > 0].mean()))
        per_frame.append((np.array(out_boxes).reshape(-1, 4), np.array(scores)))
    return {"link_m": link_m, **class_ap(per_frame, truth, cfg.iou_threshold)}


def detector_report(data, checkpoint, model_file=None, part: str = "test", cfg: EvalConfig | None = None) -> dict:
    """AP@0.5 of the float PyTorch detector (and of the int8 NumPy runtime when `model_file` exists) on `part`.

    Returns {"group_ap50": {"float": .., "int8": ..}, "person_ap50": {..}, "position_error_m": None,
    "details": {...}}; "int8" is None when the runtime or its model file is not there. The position error
    is measured elsewhere (projection of boxes with depth, sim/sensors/perception_check.py) and left None here.
    """
    from training.detector.data import DetectorFrames, read_manifest  # deferred: pulls torch
    from training.models.detector import load_detector  # deferred: pulls torch

    cfg = cfg or EvalConfig()
    frames = DetectorFrames.load(Path(data), part)
    manifest = read_manifest(Path(data))
    runs = {"float": _ap_table(torch_detections(load_detector(Path(checkpoint)), frames, cfg), frames, cfg)}
    int8_note = "not evaluated: "
    if model_file is not None and Path(model_file).is_file():
        try:
            from edge.perception.detector import Detector  # deferred: the int8 runtime may be absent (except below)
        except ModuleNotFoundError:
            int8_note += "edge/perception/detector.py is not there yet"
        else:
            runtime = Detector.load(Path(model_file))
            dcfg = DecodeConfig(score_threshold=cfg.score_threshold, max_detections=cfg.max_detections)
            depth = (lambda i: frames.depth_m(i)) if runtime.config.in_channels == 4 else (lambda i: None)
            dets = [decode(runtime.forward(frames.rgb[i], depth(i)), runtime.config, dcfg) for i in range(len(frames))]
            runs["int8"] = _ap_table(dets, frames, cfg)
            int8_note = ""
    else:
        int8_note += f"no model file {model_file}"
    doc: dict = {}
    for name in CLASSES:
        doc[f"{name}_ap50"] = {k: runs[k]["all"][name]["ap"] if k in runs else None for k in ("float", "int8")}
    doc = {"group_ap50": doc["group_ap50"], "person_ap50": doc["person_ap50"]}
    doc["position_error_m"] = None  # {"median": .., "p90": ..}: from sim/sensors/perception_check.py (projection)
    doc["details"] = {
        "part": part,
        "scenes": manifest["split"][part]["scenes"],
        "frames": len(frames),
        "eval_config": cfg.to_dict(),
        "runs": runs,
        "int8_note": int8_note,
        "proximity_oracle": {f"{m:g}": proximity_oracle(frames, cfg, m) for m in (0.8, 1.0, 1.5, 2.5)},
    }
    return doc
