"""Head output -> Detections: heatmap peaks, boxes, per-class NMS, a top-k cap (NumPy only).

    dets = decode(head, config, DecodeConfig())   # head (OUT_CHANNELS, Hg, Wg) float32 raw net output

Per class c (edge.perception.detector_config.CLASSES):
    score   = sigmoid(head[c])
    peaks   = cells whose logit equals the max of its 3x3 neighbourhood and whose score > score_threshold;
              at most `max_candidates` best of them go on (sigmoid is monotonic: peaks are found on logits)
    box     = centre ((gx + off_x) * stride, (gy + off_y) * stride), size (exp(lw) * stride, exp(lh) * stride),
              clipped to the image [0, W] x [0, H]; boxes left with no area are dropped
    NMS     = greedy, best score first, drops a box whose IoU with a kept box of its class > nms_iou
Then all classes together, best score first, at most `max_detections`: a noisy head can never
hand hundreds of boxes to projection.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.perception.detector_config import CLASSES, HEATMAP, OFFSET, OUT_CHANNELS, SIZE, Detections, DetectorConfig
from firmware_bridge.config import FrozenConfig
from firmware_bridge.errors import ConfigError

MAX_LOG_SIZE = 20.0  # exp() argument cap: a garbage size logit gives a huge (then clipped) box, never inf


@dataclass(frozen=True)
class DecodeConfig(FrozenConfig):
    score_threshold: float = 0.3
    nms_iou: float = 0.5
    max_candidates: int = 100  # per class, before NMS
    max_detections: int = 50  # after NMS, all classes

    def __post_init__(self) -> None:
        if not 0.0 <= self.score_threshold < 1.0:
            raise ConfigError(f"DecodeConfig.score_threshold must be in [0, 1), got {self.score_threshold}")
        if not 0.0 <= self.nms_iou <= 1.0:
            raise ConfigError(f"DecodeConfig.nms_iou must be in [0, 1], got {self.nms_iou}")
        if self.max_candidates < 1 or self.max_detections < 1:
            raise ConfigError(
                f"DecodeConfig: max_candidates and max_detections must be >= 1, "
                f"got {self.max_candidates}, {self.max_detections}"
            )


def max3x3(x: np.ndarray) -> np.ndarray:
    """(..., H, W) -> the max over each cell's 3x3 neighbourhood (cells outside the grid never win)."""
    pad = np.full(x.shape[:-2] + (x.shape[-2] + 2, x.shape[-1] + 2), -np.inf, dtype=x.dtype)
    pad[..., 1:-1, 1:-1] = x
    rows = np.maximum(np.maximum(pad[..., :-2, :], pad[..., 1:-1, :]), pad[..., 2:, :])  # (..., H, W + 2)
    return np.maximum(np.maximum(rows[..., :-2], rows[..., 1:-1]), rows[..., 2:])


def box_iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one box (4,) with boxes (n, 4), both x0, y0, x1, y1 -> (n,)."""
    return iou_matrix(np.asarray(box)[None], boxes)[0]


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """IoU of every box of a (n, 4) with every box of b (m, 4) -> (n, m); empty boxes have IoU 0."""
    w = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0.0, None)
    h = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0.0, None)
    inter = w * h  # (n, m)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])  # (n,)
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])  # (m,)
    return inter / np.maximum(area_a[:, None] + area_b[None, :] - inter, np.finfo(np.float32).tiny)


def nms(boxes: np.ndarray, scores: np.ndarray, iou_threshold: float, max_keep: int | None = None) -> np.ndarray:
    """Greedy NMS: boxes (n, 4), scores (n,) -> indices kept (at most max_keep), best score first
    (ties: lower index first). A box is dropped when its IoU with a kept, better box > iou_threshold."""
    order = np.argsort(-scores, kind="stable")
    over = iou_matrix(boxes[order], boxes[order]) > iou_threshold  # (n, n) in score order
    cap = len(order) if max_keep is None else max_keep
    suppressed = np.zeros(len(order), dtype=bool)
    keep: list[int] = []
    for i in range(len(order)):
        if suppressed[i]:
            continue
        keep.append(i)
        if len(keep) >= cap:
            break
        suppressed |= over[i]
    return order[np.asarray(keep, dtype=np.int64)]


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return (1.0 / (1.0 + np.exp(-x.astype(np.float64)))).astype(np.float32)


def decode(head: np.ndarray, config: DetectorConfig, decode_config: DecodeConfig) -> Detections:
    """head (OUT_CHANNELS, Hg, Wg) raw net output -> Detections in input-image pixels."""
    hg, wg = config.grid_hw
    if not isinstance(head, np.ndarray) or head.shape != (OUT_CHANNELS, hg, wg):
        got = head.shape if isinstance(head, np.ndarray) else type(head).__name__
        raise ValueError(f"decode: head must be ({OUT_CHANNELS}, {hg}, {wg}) for this detector, got {got}")
    stride = float(config.stride)
    thr = decode_config.score_threshold
    logit_thr = -math.inf if thr == 0.0 else math.log(thr / (1.0 - thr))
    logits = head[HEATMAP]  # (2, Hg, Wg)
    peaks = (logits == max3x3(logits)) & (logits > logit_thr)  # (2, Hg, Wg)
    all_boxes, all_scores, all_classes = [], [], []
    for c, name in enumerate(CLASSES):
        gy, gx = np.nonzero(peaks[c])
        if gy.size == 0:
            continue
        cand_logits = logits[c, gy, gx]
        if gy.size > decode_config.max_candidates:
            top = np.argpartition(-cand_logits, decode_config.max_candidates - 1)[: decode_config.max_candidates]
            gy, gx, cand_logits = gy[top], gx[top], cand_logits[top]
        scores = _sigmoid(cand_logits)
        off = head[OFFSET[name]][:, gy, gx].astype(np.float64)  # (2, n)
        log_size = np.minimum(head[SIZE[name]][:, gy, gx].astype(np.float64), MAX_LOG_SIZE)  # (2, n)
        cx = (gx + off[0]) * stride
        cy = (gy + off[1]) * stride
        half_w = 0.5 * np.exp(log_size[0]) * stride
        half_h = 0.5 * np.exp(log_size[1]) * stride
        boxes = np.stack([cx - half_w, cy - half_h, cx + half_w, cy + half_h], axis=1)  # (n, 4)
        boxes[:, 0::2] = np.clip(boxes[:, 0::2], 0.0, config.width_px)
        boxes[:, 1::2] = np.clip(boxes[:, 1::2], 0.0, config.height_px)
        valid = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1]) & np.isfinite(boxes).all(axis=1)
        boxes, scores = boxes[valid], scores[valid]
        keep = nms(boxes, scores, decode_config.nms_iou, decode_config.max_detections)
        all_boxes.append(boxes[keep])
        all_scores.append(scores[keep])
        all_classes.append(np.full(keep.size, c, dtype=np.int64))
    if not all_boxes:
        return Detections.empty()
    boxes = np.concatenate(all_boxes)
    scores = np.concatenate(all_scores)
    classes = np.concatenate(all_classes)
    order = np.argsort(-scores, kind="stable")[: decode_config.max_detections]
    return Detections(boxes[order].astype(np.float32), scores[order], classes[order])
