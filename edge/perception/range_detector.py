"""People in range data: segment each ring, join rings into blobs, keep the person-shaped ones (NumPy).

One call per sweep (`RangeDetector.detect(scan, pose)`), all vectorised:

1. Points. Every return of every ring (`edge.perception.scan`), in the
   sensor frame, with its height above the ground (the mount's height plus
   r sin(elevation): the robot's roll and pitch, about a degree in a trot,
   are ignored). Returns lower than `ground_clearance_m` (the floor, kerbs)
   or higher than `top_m`, and farther than `max_range_m` in the plane, are
   dropped.
2. Segments. Along each ring, neighbouring beams belong to one segment while
   their ranges differ by less than `jump_m` plus what the beam spacing
   itself spreads at that range. A gap of one dropped beam is bridged.
3. Blobs. Segments of different rings whose centroids lie within `merge_m`
   of each other in the plane are one object (connected components).
4. Shape. A blob's width is its extent across the line of sight, its depth
   the extent along it, its top the highest return. A blob wider than
   `split_width_m` is split across the line of sight into as many parts as
   `person_width_m` fits (two people shoulder to shoulder, far away).
5. Person or not. A person is `min_width_m`..`max_width_m` wide, no deeper
   than `max_depth_m` (a wall or a bench seen end-on is long), round (its
   returns spread at least `min_curve_m` off their best-fit line: a flat
   face does not), and tall: its
   top reaches `person_top_m` wherever a ring crosses that high at its range
   (a bin or a bench stops below it), else the highest ring's crossing (close
   by, every ring passes below a bin's top; only motion tells them apart, and
   the tracker sees it). A blob cut by a nearer one (a segment of it ends
   where the next beam returns nearer) shows less of itself: it is a person
   when it is no larger than one and, within `occluded_top_slack_m`, tall
   enough. Blobs that fail are returned too, as clutter, for the controller
   to avoid as obstacles.

A person's centre is the blob's visible centroid moved back along the line of
sight by `body_offset_m` (a laser sees the front arc of a body). Positions go
into the odometry frame with the pose at the scan's stamp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.perception.scan import LaserScan
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError


@dataclass(frozen=True)
class RangeDetectorConfig(FrozenConfig):
    mount_height_m: float = 0.37  # the sensor above the ground
    ground_clearance_m: float = 0.12
    top_m: float = 2.3
    max_range_m: float = 15.0
    jump_m: float = 0.12
    merge_m: float = 0.3
    min_width_m: float = 0.12  # a pole is thinner
    max_width_m: float = 0.8
    max_depth_m: float = 0.7
    min_curve_m: float = 0.03  # a body is round: its returns spread this much off their best line (a wall's do not)
    split_width_m: float = 0.85
    max_split_width_m: float = 2.0  # wider than this is never a row of people
    person_width_m: float = 0.5
    person_top_m: float = 1.2
    body_offset_m: float = 0.12
    occluded_top_slack_m: float = 0.3  # a blob cut by a nearer one may show this much less of its top

    def __post_init__(self) -> None:
        require_positive(
            "RangeDetectorConfig", mount_height_m=self.mount_height_m, top_m=self.top_m,
            max_range_m=self.max_range_m, jump_m=self.jump_m, merge_m=self.merge_m, min_width_m=self.min_width_m,
            max_width_m=self.max_width_m, max_depth_m=self.max_depth_m, min_curve_m=self.min_curve_m,
            split_width_m=self.split_width_m, max_split_width_m=self.max_split_width_m,
            person_width_m=self.person_width_m, person_top_m=self.person_top_m,
        )
        if not 0.0 <= self.ground_clearance_m < self.top_m:
            raise ConfigError(
                f"RangeDetectorConfig: need 0 <= ground_clearance_m < top_m, got {self.ground_clearance_m}"
            )
        if self.min_width_m >= self.max_width_m:
            raise ConfigError("RangeDetectorConfig: min_width_m must be below max_width_m")
        if not (self.body_offset_m >= 0.0 and math.isfinite(self.body_offset_m)):
            raise ConfigError(f"RangeDetectorConfig.body_offset_m must be >= 0, got {self.body_offset_m}")


@dataclass(frozen=True, eq=False)
class RangeDetections:
    """One sweep's blobs; rows of every array line up. Positions: odometry frame."""

    stamp_s: float
    xy_m: np.ndarray  # (n, 2) centres (people: moved back by the body offset)
    width_m: np.ndarray  # (n,) across the line of sight
    depth_m: np.ndarray  # (n,) along it
    top_m: np.ndarray  # (n,) highest return above the ground
    n_points: np.ndarray  # (n,) int64
    is_person: np.ndarray  # (n,) bool

    @property
    def people_xy_m(self) -> np.ndarray:
        return self.xy_m[self.is_person]

    @property
    def clutter_xy_m(self) -> np.ndarray:
        return self.xy_m[~self.is_person]


class RangeDetector:
    def __init__(self, config: RangeDetectorConfig | None = None) -> None:
        self.config = config or RangeDetectorConfig()

    def detect(self, scan: LaserScan, pose: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> RangeDetections:
        """pose: the robot's (x_m, y_m, yaw_rad) in the odometry frame at the scan's stamp."""
        pts, ring, beam = self._points(scan)
        seg = _segments(pts, ring, beam, scan, self.config)
        blob = _blobs(pts, seg, self.config.merge_m)
        blob, shape = _split_wide(pts, blob, self.config)
        occluded = _occluded(scan, pts, ring, beam, seg, blob, self.config.jump_m)
        return self._describe(scan, pts, blob, occluded, pose, shape)

    def _points(self, scan: LaserScan) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(n, 3) [x, y, height above ground] in the sensor frame, ring and beam index of each, sorted."""
        c = self.config
        sensor, where = scan.points_m()
        height = sensor[:, 2] + c.mount_height_m
        flat = np.hypot(sensor[:, 0], sensor[:, 1])
        keep = (height >= c.ground_clearance_m) & (height <= c.top_m) & (flat <= c.max_range_m)
        pts = np.column_stack([sensor[keep, 0], sensor[keep, 1], height[keep]])
        return pts, where[keep, 0], where[keep, 1]

    def _describe(self, scan, pts, blob, occluded, pose, shape=None) -> RangeDetections:
        c = self.config
        n = int(blob.max()) + 1 if blob.size else 0
        if n == 0:
            z = np.zeros(0)
            return RangeDetections(scan.stamp_s, np.zeros((0, 2)), z, z, z, np.zeros(0, np.int64), np.zeros(0, bool))
        count, cx, cy, ux, uy, width, depth, curve = shape if shape is not None else _shape(pts, blob, n)
        rng = np.hypot(cx, cy)
        order, starts = _runs(blob, n)
        top = np.maximum.reduceat(pts[order, 2], starts)
        highest_ring = c.mount_height_m + rng * math.tan(float(scan.elevations_rad[-1]))
        need_top = np.minimum(c.person_top_m, highest_ring) - 0.1
        fits = (width <= c.max_width_m) & (depth <= c.max_depth_m)
        person = fits & (width >= c.min_width_m) & (curve >= c.min_curve_m) & (top >= need_top)
        # half hidden behind someone nearer: narrower, flatter and lower than it is; only its size is known
        person |= fits & occluded & (count >= 3) & (top >= need_top - c.occluded_top_slack_m)
        off = np.where(person, c.body_offset_m, 0.0)
        sx, sy = cx + off * ux, cy + off * uy  # sensor frame
        bx, by = sx + scan.mount_m[0], sy + scan.mount_m[1]  # base frame
        x0, y0, yaw = pose
        cos, sin = math.cos(yaw), math.sin(yaw)
        xy = np.column_stack([x0 + cos * bx - sin * by, y0 + sin * bx + cos * by])
        return RangeDetections(scan.stamp_s, xy, width, depth, top, count.astype(np.int64), person)


def _shape(pts: np.ndarray, blob: np.ndarray, n: int) -> tuple[np.ndarray, ...]:
    """Per blob (n,) each: point count, plane centroid (cx, cy), line of sight (ux, uy), width across it,
    depth along it, and the spread off the blob's best-fit line (the smaller principal axis, one sigma)."""
    count = np.bincount(blob, minlength=n)
    cx = np.bincount(blob, pts[:, 0], n) / count
    cy = np.bincount(blob, pts[:, 1], n) / count
    rng = np.maximum(np.hypot(cx, cy), 1e-6)
    ux, uy = cx / rng, cy / rng
    along = pts[:, 0] * ux[blob] + pts[:, 1] * uy[blob]
    across = -pts[:, 0] * uy[blob] + pts[:, 1] * ux[blob]
    dx, dy = pts[:, 0] - cx[blob], pts[:, 1] - cy[blob]
    sxx = np.bincount(blob, dx * dx, n) / count
    syy = np.bincount(blob, dy * dy, n) / count
    sxy = np.bincount(blob, dx * dy, n) / count
    minor = 0.5 * (sxx + syy) - np.sqrt(0.25 * (sxx - syy) ** 2 + sxy * sxy)
    curve = np.sqrt(np.maximum(minor, 0.0))
    return count, cx, cy, ux, uy, _extent(across, blob, n), _extent(along, blob, n), curve


def _extent(values: np.ndarray, label: np.ndarray, n: int) -> np.ndarray:
    """Per label 0..n-1 (every one present) max - min of `values`: sorted once, reduced per run."""
    order, starts = _runs(label, n)
    v = values[order]
    return np.maximum.reduceat(v, starts) - np.minimum.reduceat(v, starts)


def _runs(label: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The order that sorts `label` (labels 0..n-1, each present) and where each label's run starts."""
    order = np.argsort(label, kind="stable")
    return order, np.searchsorted(label[order], np.arange(n))


def _segments(pts, ring, beam, scan: LaserScan, c: RangeDetectorConfig) -> np.ndarray:
    """(n,) segment label of each point: breaks where the ring, a gap of more than one beam, or a range jump
    comes between neighbours. Points are sorted by (ring, beam) (`LaserScan.points_m` order)."""
    n = pts.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    r = np.hypot(pts[:, 0], pts[:, 1])
    same_ring = ring[1:] == ring[:-1]
    gap = beam[1:] - beam[:-1]
    spread = r[1:] * scan.angle_increment_rad * gap
    near = np.hypot(pts[1:, 0] - pts[:-1, 0], pts[1:, 1] - pts[:-1, 1]) < c.jump_m + 1.5 * spread
    joined = same_ring & (gap <= 2) & near
    label = np.concatenate([[0], np.cumsum(~joined)])
    # a ring's last and first beams are neighbours round the turn (points are sorted by ring)
    ends = np.flatnonzero(~same_ring)
    for first, last in zip(np.concatenate([[0], ends + 1]).tolist(), np.concatenate([ends, [n - 1]]).tolist(),
                           strict=True):
        if label[first] == label[last]:
            continue
        wraps = beam[first] + scan.n_beams - beam[last] <= 2
        d = math.hypot(pts[first, 0] - pts[last, 0], pts[first, 1] - pts[last, 1])
        if wraps and d < c.jump_m + 1.5 * r[first] * scan.angle_increment_rad * 2:
            label[label == label[last]] = label[first]
    return label


def _occluded(scan: LaserScan, pts, ring, beam, seg, blob, jump_m: float) -> np.ndarray:
    """(n_blobs,) bool: some segment of the blob ends where the next beam of its ring returns nearer (by
    more than jump_m): something in front cuts it."""
    n = int(blob.max()) + 1 if blob.size else 0
    out = np.zeros(n, dtype=bool)
    if n == 0:
        return out
    flat_all = scan.ranges_m.astype(np.float64) * np.cos(scan.elevations_rad)[:, None]  # (rings, beams)
    flat_all = np.where(np.isfinite(flat_all), flat_all, np.inf)
    flat = np.hypot(pts[:, 0], pts[:, 1])
    ends = np.flatnonzero(np.diff(seg) != 0)
    first = np.concatenate([[0], ends + 1])
    last = np.concatenate([ends, [seg.size - 1]])
    for idx, step in ((first, -1), (last, 1)):
        other = flat_all[ring[idx], (beam[idx] + step) % scan.n_beams]
        np.logical_or.at(out, blob[idx], other < flat[idx] - jump_m)
    return out


def _blobs(pts: np.ndarray, seg: np.ndarray, merge_m: float) -> np.ndarray:
    """(n,) blob label of each point, 0..n_blobs-1: segments whose plane centroids are within merge_m join."""
    if seg.size == 0:
        return seg
    seg = _dense(seg)
    m = int(seg.max()) + 1
    count = np.bincount(seg, minlength=m)
    cx = np.bincount(seg, pts[:, 0], m) / count
    cy = np.bincount(seg, pts[:, 1], m) / count
    dx, dy = cx[:, None] - cx[None, :], cy[:, None] - cy[None, :]
    a, b = np.nonzero(np.triu(dx * dx + dy * dy < merge_m * merge_m, 1))  # the joined pairs, a < b
    # connected components by label propagation over the pairs: each segment takes the smallest label
    # of its partners, then of its label's label (pointer jumping), until nothing changes
    lab = np.arange(m)
    while a.size:
        nxt = lab.copy()
        np.minimum.at(nxt, a, lab[b])
        np.minimum.at(nxt, b, lab[a])
        nxt = nxt[nxt]
        if np.array_equal(nxt, lab):
            break
        lab = nxt
    return _dense(lab)[seg]


def _dense(label: np.ndarray) -> np.ndarray:
    """Labels renumbered 0..k-1 in their order (non-negative ints; gaps closed)."""
    used = np.zeros(int(label.max()) + 1, dtype=np.int64)
    used[label] = 1
    return (np.cumsum(used) - 1)[label]


def _split_wide(pts: np.ndarray, blob: np.ndarray, c: RangeDetectorConfig) -> tuple[np.ndarray, tuple | None]:
    """Blobs wider than split_width_m (and no deeper than a person) cut across the line of sight into
    round(width / person_width_m) equal parts; (labels, the blobs' `_shape` when nothing was cut, else None)."""
    if blob.size == 0:
        return blob, None
    n = int(blob.max()) + 1
    shape = _shape(pts, blob, n)
    _, cx, cy, ux, uy, width, depth, curve = shape
    across = -pts[:, 0] * uy[blob] + pts[:, 1] * ux[blob]
    wide = (width > c.split_width_m) & (width <= c.max_split_width_m) & (depth <= c.max_depth_m)
    wide = np.flatnonzero(wide & (curve >= c.min_curve_m))
    if wide.size == 0:
        return blob, shape
    out = blob.copy()
    next_label = n
    for b in wide.tolist():
        idx = np.flatnonzero(blob == b)
        parts = max(2, int(round(width[b] / c.person_width_m)))
        lo = across[idx].min()
        part = np.minimum(((across[idx] - lo) / width[b] * parts).astype(np.int64), parts - 1)
        for p in range(1, parts):
            out[idx[part == p]] = next_label
            next_label += 1
    return _dense(out), None
