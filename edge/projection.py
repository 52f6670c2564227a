"""Detector boxes -> positions in the robot (base) frame, from the depth image and a pinhole camera.

    camera = PinholeCamera.from_fov(320, 240, fovy_deg=58.0, mount_m=(0.34, 0.0, 0.03))
    projector = BoxProjector(camera)                      # ProjectionConfig() defaults
    out = projector.project(boxes_px, classes, depth_m)   # or projector.project_detections(dets, depth_m)
    out.positions_m   (k, 2) x forward, y left, metres, base frame (camera mounting offset included)
    out.range_m       (k,)   horizontal distance from the camera: apply the depth range limit (8 m) on it
    out.bearing_rad   (k,)   horizontal angle from the optical axis, positive to the left
    out.box_index     (k,)   row of the input box each position came from
    out.n_no_depth    boxes dropped because no valid depth fell inside them (never turned into a position)
    box_owner(person_boxes_px, group_boxes_px) -> (n,) the group box holding each person box, -1 = none
                      (the tracker's `person_group`, after mapping both through out.box_index)

Depth is the distance ALONG each pixel's ray (what sim.camera.RgbdCamera gives; a camera that reports
planar z, as RealSense does, needs depth * sqrt(1 + u^2 + v^2) first), 0 = no return; non-finite
values are ignored like 0. A pixel (col, row) looks along

    u = (col + 0.5 - c_x) / f,  v = (row + 0.5 - c_y) / f
    ray (base frame) = (cos p - v sin p, -u, -sin p - v cos p) / sqrt(1 + u^2 + v^2)      (p = pitch down)

so its horizontal forward distance from the camera is depth * (cos p - v sin p) / sqrt(1 + u^2 + v^2). For
a person (a vertical body) that forward distance is the same on every row of a column, which is why the
statistic is taken on it and not on the raw ray depth (that grows towards the top and bottom of the box).

Rows: each box loses `trim_rows_frac` at the top and bottom, and (`above_horizon_only`) keeps only the
rows above the horizon when at least two are left: the floor shows only below the horizon, above it
are bodies, background and sky (no return). Person box: the valid returns in the central
`central_width_frac` of the columns; sorted by forward distance they split into depth layers at gaps
over `cluster_gap_m` (the body, an occluder in front, background behind); the person is the nearest
layer holding at least `min_layer_share` of the returns (else the largest), and its range the median
of that layer. Bearing from the pinhole model at the box centre column x_b = (x0 + x1) / 2 (pixel edges):

    bearing = atan2(-(x_b - c_x) / f, cos p - v_m sin p)     (= -atan((x_b - c_x) / f) with no pitch)

with v_m the mean row of that layer, the minus because columns grow to the right and y to the left.
The paper writes phi_g = (x_b / w) * FOV: that angle is measured from the image's left edge, not from the
optical axis (0 at the left edge, FOV at the right), and it is linear in pixels where the pinhole angle is
an arctangent; shifting it by FOV / 2 still errs away from the centre (at 320 px, 58 deg vertical FOV, a
box centre 80 px off-axis: 18.2 deg linear vs 20.3 deg pinhole, about 0.3 m sideways at 8 m). We use the
pinhole form. The depth hits the body's front surface; `surface_to_centre_m` (a body radius) is added
along the bearing so the position is the person's centre, as a tracker reports it.

Group box: each column of the trimmed box gives a foreground range (its `group_column_percentile` of
valid returns); neighbouring columns whose ranges differ by less than `blob_jump_m` form one blob (a
member, or members overlapping in the image); each blob of at least `min_blob_columns` columns is one
point (mean range at its centre column's bearing, plus the surface offset). A group box is the union of
its members' boxes, so the outermost blobs (left and right) are members; an inner blob counts unless it
lies more than `group_depth_margin_m` outside their depth span (someone else seen between members). The
group's position is the mean of its blob points: an estimate of its visible members' centroid.

NumPy only; per box a few vectorised operations on the box's pixels (about 0.1 ms a box, mostly fixed
NumPy call overhead).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.detector_config import CLASSES, Detections
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError

PERSON = CLASSES.index("person")
GROUP = CLASSES.index("group")


class ProjectionError(ValueError):
    """Bad input to the projection (shapes, dtypes, classes); the message names what is wrong."""


@dataclass(frozen=True)
class PinholeCamera(FrozenConfig):
    """Intrinsics (square pixels) and the camera's pose on the base (no yaw or roll relative to it)."""

    width_px: int
    height_px: int
    f_px: float  # fx = fy
    cx_px: float  # principal point, in pixel-edge coordinates (the image centre is width_px / 2)
    cy_px: float
    mount_m: tuple[float, float, float] = (0.0, 0.0, 0.0)  # optical centre in the base frame, x fwd, y left, z up
    pitch_down_rad: float = 0.0

    def __post_init__(self) -> None:
        require_positive("PinholeCamera", width_px=self.width_px, height_px=self.height_px, f_px=self.f_px)
        for name in ("cx_px", "cy_px", "pitch_down_rad"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value):
                raise ConfigError(f"PinholeCamera.{name} must be a finite number, got {value!r}")
        if not abs(self.pitch_down_rad) < 0.5 * math.pi:
            raise ConfigError(f"PinholeCamera.pitch_down_rad must be within +-pi/2, got {self.pitch_down_rad}")
        if len(self.mount_m) != 3 or not all(math.isfinite(float(v)) for v in self.mount_m):
            raise ConfigError(f"PinholeCamera.mount_m must be 3 finite numbers, got {self.mount_m}")

    @classmethod
    def from_fov(
        cls,
        width_px: int,
        height_px: int,
        fovy_deg: float,
        mount_m: tuple[float, float, float] = (0.0, 0.0, 0.0),
        pitch_down_deg: float = 0.0,
    ) -> PinholeCamera:
        """A centred pinhole with vertical field of view `fovy_deg`: f = (H / 2) / tan(fovy / 2)."""
        if not (isinstance(fovy_deg, int | float) and 0.0 < fovy_deg < 180.0):
            raise ConfigError(f"PinholeCamera.from_fov: fovy_deg must be in (0, 180), got {fovy_deg!r}")
        f = 0.5 * height_px / math.tan(math.radians(0.5 * fovy_deg))
        return cls(
            width_px=width_px,
            height_px=height_px,
            f_px=f,
            cx_px=0.5 * width_px,
            cy_px=0.5 * height_px,
            mount_m=tuple(float(v) for v in mount_m),
            pitch_down_rad=math.radians(pitch_down_deg),
        )


@dataclass(frozen=True)
class ProjectionConfig(FrozenConfig):
    central_width_frac: float = 0.5  # person boxes: the central half of the columns
    trim_rows_frac: float = 0.15  # rows dropped at the top and at the bottom of every box
    cluster_gap_m: float = 0.3  # person boxes: sorted returns split into depth layers at gaps wider than this
    min_layer_share: float = 0.45  # the nearest layer holding this share of the returns is the person
    min_valid_pixels: int = 4  # fewer valid returns than this: no depth, the box is dropped
    above_horizon_only: bool = True  # use only rows above the horizon when the box reaches 2 rows above it
    surface_to_centre_m: float = 0.25  # depth hits the body's front; its centre is a body radius behind
    group_column_percentile: float = 25.0
    blob_jump_m: float = 0.4
    min_blob_columns: int = 2
    group_depth_margin_m: float = 1.0

    def __post_init__(self) -> None:
        require_positive(
            "ProjectionConfig",
            central_width_frac=self.central_width_frac,
            cluster_gap_m=self.cluster_gap_m,
            min_layer_share=self.min_layer_share,
            min_valid_pixels=self.min_valid_pixels,
            blob_jump_m=self.blob_jump_m,
            min_blob_columns=self.min_blob_columns,
            group_depth_margin_m=self.group_depth_margin_m,
        )
        if self.central_width_frac > 1.0:
            raise ConfigError(f"ProjectionConfig.central_width_frac must be <= 1, got {self.central_width_frac}")
        if not 0.0 <= self.trim_rows_frac < 0.5:
            raise ConfigError(f"ProjectionConfig.trim_rows_frac must be in [0, 0.5), got {self.trim_rows_frac}")
        if not 0.0 <= self.group_column_percentile <= 100.0:
            raise ConfigError(
                f"ProjectionConfig.group_column_percentile must be in [0, 100], got {self.group_column_percentile}"
            )
        if self.min_layer_share > 1.0:
            raise ConfigError(f"ProjectionConfig.min_layer_share must be <= 1, got {self.min_layer_share}")
        if not (math.isfinite(self.surface_to_centre_m) and self.surface_to_centre_m >= 0.0):
            raise ConfigError(f"ProjectionConfig.surface_to_centre_m must be >= 0, got {self.surface_to_centre_m}")


@dataclass(frozen=True)
class Projection:
    positions_m: np.ndarray  # (k, 2) float64 base frame, x forward, y left
    range_m: np.ndarray  # (k,) horizontal distance from the camera
    bearing_rad: np.ndarray  # (k,) from the optical axis, positive to the left
    box_index: np.ndarray  # (k,) int64 row of the input box
    classes: np.ndarray  # (k,) int64 index into edge.detector_config.CLASSES
    n_no_depth: int  # boxes dropped: no valid depth inside


class BoxProjector:
    """Projects pixel boxes with one camera; the per-pixel ray factors are computed once."""

    def __init__(self, camera: PinholeCamera, config: ProjectionConfig | None = None) -> None:
        if not isinstance(camera, PinholeCamera):
            raise ProjectionError(f"camera must be a PinholeCamera, got {type(camera).__name__}")
        self.camera = camera
        self.config = config or ProjectionConfig()
        c = camera
        cp, sp = math.cos(c.pitch_down_rad), math.sin(c.pitch_down_rad)
        self._u = (np.arange(c.width_px) + 0.5 - c.cx_px) / c.f_px  # (W,)
        v = (np.arange(c.height_px) + 0.5 - c.cy_px) / c.f_px  # (H,)
        self._v = v
        norm = np.sqrt(1.0 + self._u[None, :] ** 2 + v[:, None] ** 2)  # (H, W)
        self._forward = (cp - v[:, None] * sp) / norm  # (H, W) horizontal forward metres per metre of depth
        self._cos_p, self._sin_p = cp, sp
        self._mount_xy = np.array(c.mount_m[:2], dtype=np.float64)  # (2,)
        # first row whose ray points below the horizontal (v > -tan p): the floor can show from there down
        self._horizon_row = int(math.ceil(c.cy_px - c.f_px * math.tan(c.pitch_down_rad) - 0.5))

    def project_detections(self, detections: Detections, depth_m: np.ndarray) -> Projection:
        return self.project(detections.boxes_px, detections.classes, depth_m)

    def project(self, boxes_px: np.ndarray, classes: np.ndarray, depth_m: np.ndarray) -> Projection:
        """Positions of the boxes that have depth; boxes (n, 4) x0, y0, x1, y1 pixel edges (x1, y1 exclusive)."""
        boxes, classes, depth = self._check(boxes_px, classes, depth_m)
        n = boxes.shape[0]
        rng = np.empty(n)
        bearing = np.empty(n)
        keep = np.zeros(n, dtype=bool)
        for i in range(n):
            x0, y0, x1, y1 = boxes[i]
            if x1 <= x0 or y1 <= y0:
                continue  # nothing of it inside the image: no depth
            if classes[i] == PERSON:
                point = self._person(depth, x0, y0, x1, y1)
            else:
                point = self._group(depth, x0, y0, x1, y1)
            if point is None:
                continue
            keep[i] = True
            rng[i], bearing[i] = point
        idx = np.flatnonzero(keep)
        r, b = rng[idx], bearing[idx]
        xy = np.stack([r * np.cos(b), r * np.sin(b)], axis=1) + self._mount_xy  # (k, 2)
        return Projection(xy, r, b, idx.astype(np.int64), classes[idx], int(n - idx.size))

    # ---- one box -------------------------------------------------------------------------------------
    def _rows(self, y0: int, y1: int) -> tuple[int, int]:
        trim = int(self.config.trim_rows_frac * (y1 - y0))
        r0, r1 = y0 + trim, max(y1 - trim, y0 + trim + 1)
        if self.config.above_horizon_only and self._horizon_row - r0 >= 2:
            r1 = min(r1, self._horizon_row)  # no floor above the horizon: only bodies, background, sky
        return r0, r1

    def _person(self, depth: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> tuple[float, float] | None:
        cfg = self.config
        r0, r1 = self._rows(y0, y1)
        margin = int(0.5 * (1.0 - cfg.central_width_frac) * (x1 - x0))
        c0, c1 = x0 + margin, max(x1 - margin, x0 + margin + 1)
        d = depth[r0:r1, c0:c1]  # (rows, cols)
        valid = (d > 0.0) & np.isfinite(d)  # 0 = no return; NaN and inf ignored likewise
        if np.count_nonzero(valid) < cfg.min_valid_pixels:
            return None
        fwd = (d * self._forward[r0:r1, c0:c1])[valid]  # (k,) horizontal forward distance of each return
        order = np.argsort(fwd)
        ranked = fwd[order]
        cuts = np.flatnonzero(np.diff(ranked) > cfg.cluster_gap_m) + 1  # depth layers: body, occluder, background
        bounds = np.concatenate(([0], cuts, [ranked.size]))
        share = np.diff(bounds) / ranked.size  # (n_layers,) nearest first
        big = np.flatnonzero(share >= cfg.min_layer_share)
        layer = int(big[0]) if big.size else int(np.argmax(share))
        a, b = int(bounds[layer]), int(bounds[layer + 1])
        forward_m = 0.5 * float(ranked[a + (b - a - 1) // 2] + ranked[a + (b - a) // 2])  # median of the layer
        rows = np.nonzero(valid)[0][order[a:b]]  # rows of the layer's returns
        v_m = float(self._v[r0 + int(rows.mean() + 0.5)]) if self._sin_p else 0.0  # the row matters when pitched
        u_b = (0.5 * (x0 + x1) - self.camera.cx_px) / self.camera.f_px
        return self._point(forward_m, u_b, v_m)

    def _group(self, depth: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> tuple[float, float] | None:
        cfg = self.config
        r0, r1 = self._rows(y0, y1)
        d = depth[r0:r1, x0:x1]  # (rows, cols)
        valid = (d > 0.0) & np.isfinite(d)
        if np.count_nonzero(valid) < cfg.min_valid_pixels:
            return None
        fwd = np.where(valid, d * self._forward[r0:r1, x0:x1], np.inf)  # (rows, cols), no return sorts last
        count = valid.sum(axis=0)  # (cols,)
        cols = np.flatnonzero(count >= 2)  # a column needs two returns to count
        if cols.size == 0:
            return None
        ranked = np.sort(fwd[:, cols], axis=0)  # (rows, k) valid returns first, nearest first
        pick = np.floor(0.01 * cfg.group_column_percentile * (count[cols] - 1)).astype(np.int64)  # (k,)
        col_m = ranked[pick, np.arange(cols.size)]  # (k,) the column's low percentile (lower rank)
        breaks = np.flatnonzero((np.abs(np.diff(col_m)) > cfg.blob_jump_m) | (np.diff(cols) > 1)) + 1
        starts = np.concatenate(([0], breaks))  # (n_blobs,) runs of similar neighbouring columns
        width = np.diff(np.concatenate((starts, [cols.size])))
        keep = width >= cfg.min_blob_columns
        if not np.any(keep):
            return None
        forward_m = (np.add.reduceat(col_m, starts) / width)[keep]  # (b,) mean range of each blob
        centre_col = 0.5 * (cols[starts] + cols[starts + width - 1] + 1)[keep] + x0  # (b,)
        u_b = (centre_col - self.camera.cx_px) / self.camera.f_px
        v_m = float(self._v[(r0 + r1) // 2])
        bearing = np.arctan2(-u_b, self._cos_p - v_m * self._sin_p)  # (b,)
        pts = np.stack([forward_m / np.cos(bearing) + cfg.surface_to_centre_m, bearing], axis=1)  # column order
        # The box is the union of its members' boxes, so the outermost blobs are members; an inner blob
        # is a member too unless it lies outside their depth span by more than group_depth_margin_m.
        lo = min(pts[0, 0], pts[-1, 0]) - cfg.group_depth_margin_m
        hi = max(pts[0, 0], pts[-1, 0]) + cfg.group_depth_margin_m
        pts = pts[(pts[:, 0] >= lo) & (pts[:, 0] <= hi)]
        xy = np.stack([pts[:, 0] * np.cos(pts[:, 1]), pts[:, 0] * np.sin(pts[:, 1])], axis=1).mean(axis=0)
        return float(np.hypot(xy[0], xy[1])), float(math.atan2(xy[1], xy[0]))

    def _point(self, forward_m: float, u_b: float, v_m: float) -> tuple[float, float]:
        """(range, bearing) of a body whose front surface is `forward_m` ahead on pixel ray (u_b, v_m)."""
        ahead = self._cos_p - v_m * self._sin_p
        bearing = math.atan2(-u_b, ahead)
        return forward_m / math.cos(bearing) + self.config.surface_to_centre_m, bearing

    # ---- validation ----------------------------------------------------------------------------------
    def _check(self, boxes_px, classes, depth_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        c = self.camera
        depth = np.asarray(depth_m)
        if depth.shape != (c.height_px, c.width_px):
            raise ProjectionError(
                f"depth_m must be ({c.height_px}, {c.width_px}) like the camera, got shape {depth.shape}"
            )
        if not np.issubdtype(depth.dtype, np.floating):
            raise ProjectionError(f"depth_m must be floating-point metres, got dtype {depth.dtype}")
        boxes = np.asarray(boxes_px)
        if boxes.ndim != 2 or boxes.shape[1] != 4:
            raise ProjectionError(f"boxes_px must be (n, 4) x0, y0, x1, y1, got shape {boxes.shape}")
        cls = np.asarray(classes)
        if cls.shape != (boxes.shape[0],) or (cls.size and not np.issubdtype(cls.dtype, np.integer)):
            raise ProjectionError(f"classes must be ({boxes.shape[0]},) ints, got {cls.dtype} {cls.shape}")
        if cls.size and (cls.min() < 0 or cls.max() >= len(CLASSES)):
            raise ProjectionError(f"classes must index {CLASSES}, got values {np.unique(cls).tolist()}")
        if not np.all(np.isfinite(boxes)):
            raise ProjectionError("boxes_px must be finite")
        inverted = (boxes[:, 2] < boxes[:, 0]) | (boxes[:, 3] < boxes[:, 1])
        if np.any(inverted):
            row = int(np.flatnonzero(inverted)[0])
            raise ProjectionError(f"box {row} {boxes[row].tolist()} is inverted: need x0 <= x1 and y0 <= y1")
        # Round to pixel edges and clip to the image; a box left with no pixel is dropped as "no depth".
        b = np.rint(boxes).astype(np.int64)
        b[:, 0::2] = np.clip(b[:, 0::2], 0, c.width_px)
        b[:, 1::2] = np.clip(b[:, 1::2], 0, c.height_px)
        return b, cls.astype(np.int64), depth


def box_owner(person_boxes_px: np.ndarray, group_boxes_px: np.ndarray) -> np.ndarray:
    """(n,) int64: the group box that holds each person box's centre (the smallest, if several), -1 = none.

    What the tracker takes as `person_group`: a group detection owns the person detections inside it.
    Boxes are (n, 4) and (g, 4) pixel edges x0, y0, x1, y1 (x1, y1 exclusive).
    """
    p = np.asarray(person_boxes_px, dtype=np.float64).reshape(-1, 4)
    g = np.asarray(group_boxes_px, dtype=np.float64).reshape(-1, 4)
    if p.shape[0] == 0 or g.shape[0] == 0:
        return np.full(p.shape[0], -1, dtype=np.int64)
    cx = 0.5 * (p[:, 0] + p[:, 2])  # (n,)
    cy = 0.5 * (p[:, 1] + p[:, 3])
    inside = (
        (cx[:, None] >= g[None, :, 0])
        & (cx[:, None] < g[None, :, 2])
        & (cy[:, None] >= g[None, :, 1])
        & (cy[:, None] < g[None, :, 3])
    )  # (n, g)
    area = (g[:, 2] - g[:, 0]) * (g[:, 3] - g[:, 1])  # (g,)
    best = np.argmin(np.where(inside, area[None, :], np.inf), axis=1)
    return np.where(inside.any(axis=1), best, -1).astype(np.int64)
