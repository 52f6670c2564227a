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

Depth is the distance ALONG each pixel's ray (what sim.sensors.camera.RgbdCamera gives; a camera that reports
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

NumPy only. All boxes of a frame are batched (see BoxProjector): about 1 ms for a dense frame of 50
person and 10 group boxes on the shared 2-core dev box (the per-box version it replaced: 4-7 ms, mostly
fixed NumPy call overhead per box), with the same results to the last bit. A projector keeps scratch
buffers: one instance is not for two threads at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.perception.detector_config import CLASSES, Detections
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
    classes: np.ndarray  # (k,) int64 index into edge.perception.detector_config.CLASSES
    n_no_depth: int  # boxes dropped: no valid depth inside


# Sort keys of the person statistic. A positive float64's bit pattern, read as an int64, orders like the
# float. Forward distances in [2^-16, 2^16) m span 32 binades (5 exponent bits) over 52 mantissa bits, 57
# bits in all; the 6 bits above them hold the box's rank, so ONE integer sort orders up to 64 boxes' returns
# box by box and nearest first, and each value comes back exactly from its low 57 bits. A box with a return
# outside that range (below 15 um or beyond 65 km, or <= 0 under a steep pitch) is sorted on its own.
_KEY_BASE = (1023 - 16) << 52  # bit pattern of 2.0 ** -16
_KEY_VALUE_BITS = 57
_KEY_VALUE_MASK = (1 << _KEY_VALUE_BITS) - 1
_KEY_BOXES = 1 << (63 - _KEY_VALUE_BITS)  # boxes per sort: the rank must keep the int64 positive


class BoxProjector:
    """Projects pixel boxes with one camera; the per-pixel ray factors are computed once.

    All boxes of a frame are done together: the depth image becomes one (H, W) image of forward distances
    (+inf where there is no return), every person box's window is copied into one array whose valid
    returns one integer sort orders box by box, every group box's columns are copied as rows of one
    buffer and sorted along them; the layer and blob rules then run once on those arrays. Python loops
    only over boxes, one copy (and for groups one sort) each. The results are the per-box rules of the
    module docstring, bit for bit.
    """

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
        hw = c.height_px * c.width_px
        self._fwd_img = np.full((c.height_px, c.width_px), np.inf)  # (H, W) forward metres, +inf = no return
        self._valid = np.empty((c.height_px, c.width_px), dtype=bool)  # (H, W) scratch
        self._valid2 = np.empty((c.height_px, c.width_px), dtype=bool)
        self._columns = np.empty(hw)  # group box columns (sorted), grown when a frame needs more pixels
        self._window = np.empty(hw)  # person box windows, likewise

    def project_detections(self, detections: Detections, depth_m: np.ndarray) -> Projection:
        return self.project(detections.boxes_px, detections.classes, depth_m)

    def project(self, boxes_px: np.ndarray, classes: np.ndarray, depth_m: np.ndarray) -> Projection:
        """Positions of the boxes that have depth; boxes (n, 4) x0, y0, x1, y1 pixel edges (x1, y1 exclusive)."""
        boxes, classes, depth = self._check(boxes_px, classes, depth_m)
        n = boxes.shape[0]
        rng = np.empty(n)
        bearing = np.empty(n)
        keep = np.zeros(n, dtype=bool)
        inside = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])  # else nothing in the image: no depth
        persons = np.flatnonzero(inside & (classes == PERSON))
        groups = np.flatnonzero(inside & (classes != PERSON))
        used = np.flatnonzero(inside)
        if used.size:
            r0, r1 = self._rows(boxes[used, 1], boxes[used, 3])  # (u,) rows each box uses
            self._forward_image(depth, int(r0.min()), int(r1.max()))
            row_span = np.zeros((n, 2), dtype=np.int64)
            row_span[used, 0], row_span[used, 1] = r0, r1
            for rows, stage in ((persons, self._persons), (groups, self._groups)):
                if rows.size:
                    got, r, b = stage(boxes[rows], row_span[rows, 0], row_span[rows, 1])
                    keep[rows[got]] = True
                    rng[rows[got]], bearing[rows[got]] = r, b
        idx = np.flatnonzero(keep)
        r, b = rng[idx], bearing[idx]
        xy = np.stack([r * np.cos(b), r * np.sin(b)], axis=1) + self._mount_xy  # (k, 2)
        return Projection(xy, r, b, idx.astype(np.int64), classes[idx], int(n - idx.size))

    # ---- all boxes of a frame at once -------------------------------------------------------------------
    def _forward_image(self, depth: np.ndarray, row0: int, row1: int) -> None:
        """Fill rows row0..row1 of self._fwd_img: horizontal forward distance, +inf where there is no return."""
        fwd, valid, finite = self._fwd_img[row0:row1], self._valid[row0:row1], self._valid2[row0:row1]
        depth = depth[row0:row1]
        np.multiply(depth, self._forward[row0:row1], out=fwd)
        np.greater(depth, 0.0, out=valid)  # 0 = no return; NaN compares false
        np.less(depth, np.inf, out=finite)
        np.logical_and(valid, finite, out=valid)
        np.logical_not(valid, out=finite)
        np.copyto(fwd, np.inf, where=finite)

    def _rows(self, y0: np.ndarray, y1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(k,) first and end rows used of boxes spanning rows y0..y1 (y1 > y0)."""
        trim = (self.config.trim_rows_frac * (y1 - y0)).astype(np.int64)
        r0 = y0 + trim
        r1 = np.maximum(y1 - trim, r0 + 1)
        if self.config.above_horizon_only:  # no floor above the horizon: only bodies, background, sky
            r1 = np.where(self._horizon_row - r0 >= 2, np.minimum(r1, self._horizon_row), r1)
        return r0, r1

    def _persons(self, boxes: np.ndarray, r0: np.ndarray, r1: np.ndarray) -> tuple[np.ndarray, ...]:
        """Person boxes (m, 4) using rows r0..r1 (m,) -> (rows of boxes with depth, range_m, bearing_rad)."""
        cfg = self.config
        x0, x1 = boxes[:, 0], boxes[:, 2]
        margin = (0.5 * (1.0 - cfg.central_width_frac) * (x1 - x0)).astype(np.int64)
        c0 = x0 + margin
        c1 = np.maximum(x1 - margin, c0 + 1)
        h, w = r1 - r0, c1 - c0  # (m,) window of the central columns
        area = h * w
        start = np.cumsum(area) - area  # (m,) first pixel of each box in vals
        vals = self._central_windows(start, area, r0, r1, c0, c1)
        sorted_depths = self._ranked_depths(vals, start, area)
        if sorted_depths is None:
            empty = np.zeros(0, dtype=np.int64)
            return empty, np.zeros(0), np.zeros(0)
        seg_box, ranked, seg_n = sorted_depths
        a, b = self._main_layers(ranked, seg_n)
        forward_m = 0.5 * (ranked[a + (b - a - 1) // 2] + ranked[a + (b - a) // 2])  # (s,) median of the layer
        if self._sin_p:  # the row matters when pitched: the mean row of the layer's returns
            v_m = self._layer_rows(vals, start, area, h, w, r0, seg_box, ranked, a, b)
        else:
            v_m = np.zeros(seg_box.size)
        u_b = (0.5 * (x0 + x1)[seg_box] - self.camera.cx_px) / self.camera.f_px
        ahead = self._cos_p - v_m * self._sin_p
        surface = cfg.surface_to_centre_m
        out_r, out_b = [], []
        for f, u, ah in zip(forward_m.tolist(), u_b.tolist(), ahead.tolist(), strict=True):
            bearing = math.atan2(-u, ah)  # math, not np.arctan2: the pinhole bearing to the last bit
            out_r.append(f / math.cos(bearing) + surface)
            out_b.append(bearing)
        return seg_box, np.array(out_r), np.array(out_b)

    def _central_windows(self, start: np.ndarray, area: np.ndarray, r0: np.ndarray, r1: np.ndarray,
                         c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
        """The forward depths of each box's window (rows r0..r1, columns c0..c1), box by box and each
        window row-major, in the reused buffer: (N,) with box i at start[i] : start[i] + area[i]."""
        n_px = int(start[-1] + area[-1])
        if self._window.size < n_px:
            self._window = np.empty(n_px)
        vals = self._window[:n_px]  # (N,) box by box, each window row-major
        spans = zip(start.tolist(), r0.tolist(), r1.tolist(), c0.tolist(), c1.tolist(), strict=True)
        for o, lo, hi, a, e in spans:
            vals[o : o + (hi - lo) * (e - a)].reshape(hi - lo, e - a)[...] = self._fwd_img[lo:hi, a:e]
        return vals

    def _ranked_depths(self, vals: np.ndarray, start: np.ndarray, area: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The valid depths of each box with enough of them, sorted nearest first: (box of each segment (s,),
        the segments' depths end to end (sum n,), their lengths (s,)); None when no box has depth.

        Boxes whose depths all fit the integer key sort together (the box's rank in the key's high bits,
        up to _KEY_BOXES per sort); the others are sorted one by one."""
        valid = vals != np.inf
        rel = vals.view(np.int64) - _KEY_BASE  # (N,) wraps for negative values: out of range like them
        in_key = rel.view(np.uint64) < np.uint64(1 << _KEY_VALUE_BITS)
        n_valid = np.add.reduceat(valid, start, dtype=np.int64)  # (m,)
        has_depth = n_valid >= self.config.min_valid_pixels
        fast = has_depth & (np.add.reduceat(in_key, start, dtype=np.int64) == n_valid)
        slow = np.flatnonzero(has_depth & ~fast)
        boxes_f = np.flatnonzero(fast)
        seg_box = np.concatenate((boxes_f, slow))  # (s,) box of each sorted segment
        if seg_box.size == 0:
            return None
        keys = rel[in_key if boxes_f.size == area.size else in_key & np.repeat(fast, area)]  # (n_fast,) box-major
        keys |= np.repeat((np.arange(boxes_f.size) % _KEY_BOXES) << _KEY_VALUE_BITS, n_valid[boxes_f])  # rank
        ends = np.cumsum(n_valid[boxes_f])
        for k in range(0, boxes_f.size, _KEY_BOXES):  # one sort for up to 64 boxes
            lo = int(ends[k - 1]) if k else 0
            keys[lo : int(ends[min(k + _KEY_BOXES, boxes_f.size) - 1])].sort()
        parts = [((keys & _KEY_VALUE_MASK) + _KEY_BASE).view(np.float64)]
        for i in slow.tolist():
            own = vals[start[i] : start[i] + area[i]]
            parts.append(np.sort(own[own != np.inf]))
        ranked = np.concatenate(parts) if len(parts) > 1 else parts[0]  # (sum n_valid,) each box nearest first
        return seg_box, ranked, n_valid[seg_box]

    def _main_layers(self, ranked: np.ndarray, seg_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per segment, the depth layer that stands for the person: the nearest with at least min_layer_share
        of the box's returns, else the largest. Depth layers start at each segment start and at each gap
        over cluster_gap_m. -> (first, end) index into ranked of that layer (s,) each."""
        cfg = self.config
        seg_start = np.cumsum(seg_n) - seg_n
        first = np.zeros(ranked.size, dtype=bool)
        first[1:] = np.diff(ranked) > cfg.cluster_gap_m
        first[seg_start] = True
        layer_start = np.flatnonzero(first)  # (L,)
        layer_n = np.diff(np.append(layer_start, ranked.size))
        seg_layer0 = np.searchsorted(layer_start, seg_start)  # (s,) first layer of each segment
        new_seg = np.zeros(layer_start.size, dtype=np.int64)
        new_seg[seg_layer0] = 1
        layer_seg = np.cumsum(new_seg) - 1  # (L,) segment of each layer
        share = layer_n / seg_n[layer_seg]  # (L,) nearest first within each box
        index = np.arange(layer_start.size)
        big = np.minimum.reduceat(np.where(share >= cfg.min_layer_share, index, layer_start.size), seg_layer0)
        top = np.maximum.reduceat(share, seg_layer0)  # (s,) the largest share
        largest = np.minimum.reduceat(np.where(share == top[layer_seg], index, layer_start.size), seg_layer0)
        layer = np.where(big < layer_start.size, big, largest)  # (s,)
        a = layer_start[layer]
        return a, a + layer_n[layer]

    def _layer_rows(self, vals: np.ndarray, start: np.ndarray, area: np.ndarray, h: np.ndarray, w: np.ndarray,
                    r0: np.ndarray, seg_box: np.ndarray, ranked: np.ndarray, a: np.ndarray, b: np.ndarray
                    ) -> np.ndarray:
        """The normalised image row v (s,) of each segment's layer: the mean row of its returns."""
        lo_box = np.full(area.size, np.inf)
        hi_box = np.full(area.size, -np.inf)
        lo_box[seg_box], hi_box[seg_box] = ranked[a], ranked[b - 1]  # a layer is a range of values
        in_layer = (vals >= np.repeat(lo_box, area)) & (vals <= np.repeat(hi_box, area))  # (N,)
        row_local = np.arange(int(h.sum())) - np.repeat(np.cumsum(h) - h, h)  # (R,) row within its box
        row_of_px = np.repeat(row_local, np.repeat(w, h))  # (N,)
        row_sum = np.add.reduceat(np.where(in_layer, row_of_px, 0), start)  # (m,)
        mean_row = row_sum[seg_box] / (b - a)
        return self._v[r0[seg_box] + (mean_row + 0.5).astype(np.int64)]

    def _groups(self, boxes: np.ndarray, r0: np.ndarray, r1: np.ndarray) -> tuple[np.ndarray, ...]:
        """Group boxes (m, 4) using rows r0..r1 (m,) -> (rows of boxes with a position, range_m, bearing_rad)."""
        cfg, cam = self.config, self.camera
        x0, x1 = boxes[:, 0], boxes[:, 2]
        w, h = x1 - x0, r1 - r0
        area = w * h
        at = np.cumsum(area) - area  # (m,) where each box's (w, h) block starts in the column buffer
        if self._columns.size < int(area.sum()):
            self._columns = np.empty(int(area.sum()))
        buf = self._columns
        spans = zip(at.tolist(), x0.tolist(), x1.tolist(), r0.tolist(), r1.tolist(), strict=True)
        for o, a, e, lo, hi in spans:  # one box: its columns as rows, each sorted nearest first, +inf last
            block = buf[o : o + (e - a) * (hi - lo)].reshape(e - a, hi - lo)
            block[...] = self._fwd_img[lo:hi, a:e].T
            block.sort(axis=1)
        col_start = np.cumsum(w) - w  # (m,) first column of each box
        col_box = np.repeat(np.arange(w.size), w)  # (C,)
        col_at = at[col_box] + (np.arange(col_box.size) - col_start[col_box]) * h[col_box]  # (C,) in buf
        count = np.add.reduceat(buf[: int(area.sum())] != np.inf, col_at, dtype=np.int64)  # (C,) valid returns
        box_ok = np.add.reduceat(count, col_start) >= cfg.min_valid_pixels  # (m,)
        kc = np.flatnonzero((count >= 2) & box_ok[col_box])  # (K,) columns that count: two returns or more
        empty = np.zeros(0, dtype=np.int64)
        if kc.size == 0:
            return empty, np.zeros(0), np.zeros(0)
        pick = np.floor(0.01 * cfg.group_column_percentile * (count[kc] - 1)).astype(np.int64)  # (K,)
        col_m = buf[col_at[kc] + pick]  # (K,) each column's low percentile (lower rank)
        box = col_box[kc]
        local = kc - col_start[box]  # (K,) column within its box
        breaks = (np.abs(np.diff(col_m)) > cfg.blob_jump_m) | (np.diff(kc) > 1) | (np.diff(box) != 0)
        starts = np.concatenate(([0], np.flatnonzero(breaks) + 1))  # (n_blobs,) runs of similar columns
        width = np.diff(np.append(starts, kc.size))
        blob_m = np.add.reduceat(col_m, starts) / width  # (n_blobs,) mean range of each blob
        keep = width >= cfg.min_blob_columns
        if not np.any(keep):
            return empty, np.zeros(0), np.zeros(0)
        starts, width, forward_m = starts[keep], width[keep], blob_m[keep]  # (b,)
        bb = box[starts]  # (b,) box of each blob, ascending
        centre_col = 0.5 * (local[starts] + local[starts + width - 1] + 1) + x0[bb]  # (b,)
        u_b = (centre_col - cam.cx_px) / cam.f_px
        v_m = self._v[(r0 + r1) // 2][bb]
        bearing = np.arctan2(-u_b, self._cos_p - v_m * self._sin_p)  # (b,)
        rng = forward_m / np.cos(bearing) + cfg.surface_to_centre_m
        # The box is the union of its members' boxes, so the outermost blobs are members; an inner blob
        # is a member too unless it lies outside their depth span by more than group_depth_margin_m.
        new_box = np.concatenate(([True], np.diff(bb) != 0))
        first = np.flatnonzero(new_box)  # (g,) first blob of each box that has one
        last = np.append(first[1:] - 1, bb.size - 1)
        which = np.cumsum(new_box) - 1  # (b,) index into first
        lo = np.minimum(rng[first], rng[last]) - cfg.group_depth_margin_m
        hi = np.maximum(rng[first], rng[last]) + cfg.group_depth_margin_m
        member = (rng >= lo[which]) & (rng <= hi[which])
        n_member = np.bincount(which[member], minlength=first.size)  # (g,) >= 1: the outer blobs
        x = np.bincount(which[member], weights=(rng * np.cos(bearing))[member], minlength=first.size) / n_member
        y = np.bincount(which[member], weights=(rng * np.sin(bearing))[member], minlength=first.size) / n_member
        out_b = np.array([math.atan2(yy, xx) for xx, yy in zip(x.tolist(), y.tolist(), strict=True)])
        return bb[first], np.hypot(x, y), out_b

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
