"""Ground-truth boxes -> the detector head's training targets (the contract of edge.perception.detector_config).

    t = box_targets(boxes_px, classes, config)   # one frame
    t.heatmap   (2, Hg, Wg) float32  per class: 1 at each box's centre cell, an elliptical Gaussian around it
    t.reg       (8, Hg, Wg) float32  head channels 2..9: person/group centre offset in cells, log(size / stride)
    t.reg_mask  (2, Hg, Wg) bool     per class: the cells whose offset/size are trained (box centre cells)

Box of class c with centre (cx, cy) px and size (w, h) px, stride s: centre cell (gx, gy) =
floor(cx / s, cy / s) (clipped to the grid), offset = (cx / s - gx, cy / s - gy), size =
(log(w / s), log(h / s)). The Gaussian is centred on the centre cell (peak exactly 1 there) with
sigma = max(size_cells / 6, 0.5) per axis (TTFNet-style: a tall person gets a tall blob). When two
boxes of one class share a centre cell, the smaller box owns its offset/size (drawn last).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.perception.detector_config import CLASSES, HEATMAP, OFFSET, SIZE, DetectorConfig

MIN_SIGMA_CELLS = 0.5
REG_FIRST_CHANNEL = HEATMAP.stop  # reg[k] is head channel k + 2 (heatmaps come first)


@dataclass(frozen=True)
class HeadTargets:
    heatmap: np.ndarray  # (2, Hg, Wg) float32
    reg: np.ndarray  # (8, Hg, Wg) float32
    reg_mask: np.ndarray  # (2, Hg, Wg) bool


def _reg_rows(sl: slice) -> slice:
    return slice(sl.start - REG_FIRST_CHANNEL, sl.stop - REG_FIRST_CHANNEL)


def box_targets(boxes_px: np.ndarray, classes: np.ndarray, config: DetectorConfig) -> HeadTargets:
    """boxes_px (n, 4) x0, y0, x1, y1 (x1, y1 exclusive), classes (n,) index into CLASSES -> HeadTargets."""
    boxes_px = np.asarray(boxes_px, np.float64).reshape(-1, 4)
    classes = np.asarray(classes, np.int64).reshape(-1)
    if classes.shape[0] != boxes_px.shape[0]:
        raise ValueError(f"box_targets: {boxes_px.shape[0]} boxes but {classes.shape[0]} classes")
    if classes.size and (classes.min() < 0 or classes.max() >= len(CLASSES)):
        raise ValueError(f"box_targets: classes must be in 0..{len(CLASSES) - 1}, got {np.unique(classes)}")
    w_px = boxes_px[:, 2] - boxes_px[:, 0]
    h_px = boxes_px[:, 3] - boxes_px[:, 1]
    if np.any(~np.isfinite(boxes_px)) or np.any(w_px <= 0) or np.any(h_px <= 0):
        raise ValueError("box_targets: every box needs finite edges with x1 > x0 and y1 > y0")
    hg, wg = config.grid_hw
    s = float(config.stride)
    heatmap = np.zeros((len(CLASSES), hg, wg), np.float32)
    reg = np.zeros((8, hg, wg), np.float32)
    mask = np.zeros((len(CLASSES), hg, wg), bool)
    gy_all = np.arange(hg, dtype=np.float64)[:, None]  # (Hg, 1)
    gx_all = np.arange(wg, dtype=np.float64)[None, :]  # (1, Wg)
    for i in np.argsort(-(w_px * h_px), kind="stable").tolist():  # largest first: the smaller box wins a cell
        c = int(classes[i])
        name = CLASSES[c]
        u = 0.5 * (boxes_px[i, 0] + boxes_px[i, 2]) / s
        v = 0.5 * (boxes_px[i, 1] + boxes_px[i, 3]) / s
        gx = min(max(int(np.floor(u)), 0), wg - 1)
        gy = min(max(int(np.floor(v)), 0), hg - 1)
        sx = max(w_px[i] / s / 6.0, MIN_SIGMA_CELLS)
        sy = max(h_px[i] / s / 6.0, MIN_SIGMA_CELLS)
        blob = np.exp(-0.5 * (((gx_all - gx) / sx) ** 2 + ((gy_all - gy) / sy) ** 2))  # (Hg, Wg), 1 at (gy, gx)
        np.maximum(heatmap[c], blob.astype(np.float32), out=heatmap[c])
        off = _reg_rows(OFFSET[name])
        size = _reg_rows(SIZE[name])
        reg[off, gy, gx] = (u - gx, v - gy)
        reg[size, gy, gx] = (np.log(w_px[i] / s), np.log(h_px[i] / s))
        mask[c, gy, gx] = True
    for c in range(len(CLASSES)):
        heatmap[c][mask[c]] = 1.0  # exact peaks even where a neighbour's blob rounded below 1
    return HeadTargets(heatmap, reg, mask)


def flip_boxes(boxes_px: np.ndarray, width_px: int) -> np.ndarray:
    """Boxes of the horizontally mirrored image: x0' = W - x1, x1' = W - x0; (n, 4)."""
    b = np.asarray(boxes_px).copy()
    b[:, 0] = width_px - boxes_px[:, 2]
    b[:, 2] = width_px - boxes_px[:, 0]
    return b


def batch_targets(boxes: list[np.ndarray], classes: list[np.ndarray], config: DetectorConfig) -> HeadTargets:
    """Targets of a batch stacked on a leading axis: heatmap (B, 2, Hg, Wg), reg (B, 8, ...), reg_mask (B, 2, ...)."""
    ts = [box_targets(b, c, config) for b, c in zip(boxes, classes, strict=True)]
    return HeadTargets(
        np.stack([t.heatmap for t in ts]), np.stack([t.reg for t in ts]), np.stack([t.reg_mask for t in ts])
    )
