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
from typing import NamedTuple

import numpy as np

from edge.perception.scan import LaserScan
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError

RANGE_DETECTOR_TARGET_MS = 1.0  # p50 per sweep on one thread: `sgnav bench runtime`, `sgnav bench budget`


@dataclass(frozen=True)
class RangeDetectorConfig(FrozenConfig):
    mount_height_m: float = 0.37  # the sensor above the ground
    ground_clearance_m: float = 0.12
    top_m: float = 4.5  # returns above are dropped
    max_range_m: float = 15.0
    jump_m: float = 0.12
    merge_m: float = 0.3
    min_width_m: float = 0.12  # a pole is thinner
    near_width_m: float = 0.2  # close by, where beams are dense, a person shows at least this wide (less the
    # spread of `near_width_beams` beams at the blob's range; never below min_width_m)
    near_width_beams: float = 1.5
    occluded_min_width_m: float = 0.04  # a blob cut by a nearer one shows at least this wide (one beam's
    # column, a wall's edge, is not)
    max_width_m: float = 0.8
    max_depth_m: float = 0.7
    min_curve_m: float = 0.03  # a body is round: its returns spread this much off their best line (a wall's do not)
    split_width_m: float = 0.85
    max_split_width_m: float = 2.0  # wider than this is never a row of people
    person_width_m: float = 0.5
    person_top_m: float = 1.2
    shortest_person_m: float = 1.5  # a ring crossing below this at a blob's range must find a person there
    tallest_person_m: float = 2.1  # a blob with returns above this is a post, a wall or a sign, never a person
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
        c = self.config
        pts = self._points(scan)
        if pts.x.size == 0:
            z = np.zeros(0)
            return RangeDetections(scan.stamp_s, np.zeros((0, 2)), z, z, z, np.zeros(0, np.int64), np.zeros(0, bool))
        seg, n_seg = _segments(pts, scan, c)
        blob = _blobs(pts, seg, n_seg, c.merge_m)
        blob, shape = _split_wide(pts, blob, c)
        occluded = _occluded(scan, pts, seg, blob, shape.count.size, c.jump_m)
        return self._describe(scan, shape, occluded, pose)

    def _points(self, scan: LaserScan) -> _Points:
        """The returns kept (above the floor, below top_m, within max_range_m), sorted by (ring, beam)."""
        c = self.config
        x, y, z, ok = scan.grid_m()  # (n_rings, n_beams) each: filtered on the grid, gathered once
        height = z + c.mount_height_m
        flat = np.hypot(x, y)
        keep = np.flatnonzero(ok & (height >= c.ground_clearance_m) & (height <= c.top_m) & (flat <= c.max_range_m))
        ring = keep // scan.n_beams
        beam = keep - ring * scan.n_beams
        return _Points(x.reshape(-1)[keep], y.reshape(-1)[keep], height.reshape(-1)[keep], flat.reshape(-1)[keep],
                       ring, beam)

    def _describe(self, scan: LaserScan, shape: _Shape, occluded: np.ndarray, pose) -> RangeDetections:
        c = self.config
        count, width, depth, top = shape.count, shape.width, shape.depth, shape.top
        # the highest ring crossing below the shortest person at each blob's range: a person returns there
        crossing = c.mount_height_m + shape.range_m[:, None] * np.tan(scan.elevations_rad)[None, :]
        reach = np.where(crossing <= c.shortest_person_m, crossing, -np.inf).max(axis=1)
        need_top = np.minimum(c.person_top_m, reach) - 0.1
        fits = (width <= c.max_width_m) & (depth <= c.max_depth_m) & (top <= c.tallest_person_m)
        spread = c.near_width_beams * shape.range_m * scan.angle_increment_rad  # what a few beams span there
        min_width = np.maximum(c.min_width_m, c.near_width_m - spread)
        person = fits & (width >= min_width) & (shape.curve >= c.min_curve_m) & (top >= need_top)
        # half hidden behind someone nearer: narrower, flatter and lower than it is; only its size is known
        person |= (fits & occluded & (count >= 3) & (width >= c.occluded_min_width_m)
                   & (top >= need_top - c.occluded_top_slack_m))
        off = np.where(person, c.body_offset_m, 0.0)
        sx, sy = shape.cx + off * shape.ux, shape.cy + off * shape.uy  # sensor frame
        bx, by = sx + scan.mount_m[0], sy + scan.mount_m[1]  # base frame
        x0, y0, yaw = pose
        cos, sin = math.cos(yaw), math.sin(yaw)
        xy = np.column_stack([x0 + cos * bx - sin * by, y0 + sin * bx + cos * by])
        return RangeDetections(scan.stamp_s, xy, width, depth, top, count.astype(np.int64), person)


class _Points(NamedTuple):
    """A sweep's kept returns, (n,) each, sorted by (ring, beam): sensor-frame x and y, height above the
    ground, range in the plane, ring and beam index."""

    x: np.ndarray
    y: np.ndarray
    h: np.ndarray
    flat: np.ndarray
    ring: np.ndarray
    beam: np.ndarray


class _Shape(NamedTuple):
    """Per blob (n,) each: point count, plane centroid, its range and line of sight (ux, uy), width across
    it, depth along it, the spread off the best-fit line (the smaller principal axis, one sigma), the
    highest return; per point (n_points,) the offset across the line of sight; and the order that sorts
    the points by blob (a blob's points, ascending, are order[start:start + count])."""

    count: np.ndarray
    cx: np.ndarray
    cy: np.ndarray
    range_m: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    width: np.ndarray
    depth: np.ndarray
    curve: np.ndarray
    top: np.ndarray
    across: np.ndarray
    order: np.ndarray
    start: np.ndarray


def _shape(pts: _Points, blob: np.ndarray, n: int) -> _Shape:
    """The blobs' shapes; labels 0..n-1, each present."""
    count = np.bincount(blob, minlength=n)
    cx = np.bincount(blob, pts.x, n) / count
    cy = np.bincount(blob, pts.y, n) / count
    range_m = np.hypot(cx, cy)
    rng = np.maximum(range_m, 1e-6)
    ux, uy = cx / rng, cy / rng
    uxb, uyb = ux[blob], uy[blob]
    along = pts.x * uxb + pts.y * uyb
    across = -pts.x * uyb + pts.y * uxb
    dx, dy = pts.x - cx[blob], pts.y - cy[blob]
    sxx = np.bincount(blob, dx * dx, n) / count
    syy = np.bincount(blob, dy * dy, n) / count
    sxy = np.bincount(blob, dx * dy, n) / count
    minor = 0.5 * (sxx + syy) - np.sqrt(0.25 * (sxx - syy) ** 2 + sxy * sxy)
    curve = np.sqrt(np.maximum(minor, 0.0))
    # one sort by label serves every per-blob extreme: each label's points are one run of it
    order = np.argsort(blob, kind="stable")
    starts = count.cumsum() - count
    top = np.maximum.reduceat(pts.h[order], starts)
    width, depth = _extent(across, order, starts), _extent(along, order, starts)
    return _Shape(count, cx, cy, range_m, ux, uy, width, depth, curve, top, across, order, starts)


def _extent(values: np.ndarray, order: np.ndarray, starts: np.ndarray) -> np.ndarray:
    """Per label max - min of `values`, given the order that sorts the labels and where each run starts."""
    v = values[order]
    return np.maximum.reduceat(v, starts) - np.minimum.reduceat(v, starts)


def _segments(pts: _Points, scan: LaserScan, c: RangeDetectorConfig) -> tuple[np.ndarray, int]:
    """(n,) segment label of each point, 0..m-1, and m: breaks where the ring, a gap of more than one beam,
    or a range jump comes between neighbours. Points are sorted by (ring, beam) (the sweep's grid order)."""
    x, y, r, ring, beam = pts.x, pts.y, pts.flat, pts.ring, pts.beam
    n = x.size
    same_ring = ring[1:] == ring[:-1]
    gap = beam[1:] - beam[:-1]
    spread = r[1:] * scan.angle_increment_rad * gap
    near = np.hypot(x[1:] - x[:-1], y[1:] - y[:-1]) < c.jump_m + 1.5 * spread
    label = np.empty(n, dtype=np.int64)
    label[0] = 0
    np.cumsum(~(same_ring & (gap <= 2) & near), out=label[1:])  # nondecreasing: one label per run
    # a ring's last and first beams are neighbours round the turn (points are sorted by ring): its last
    # segment takes its first one's label when they meet there
    ends = np.flatnonzero(~same_ring)
    first, last = np.concatenate([[0], ends + 1]), np.concatenate([ends, [n - 1]])
    may = np.flatnonzero((label[first] != label[last]) & (beam[first] + scan.n_beams - beam[last] <= 2))
    if may.size == 0:
        return label, int(label[-1]) + 1
    first, last = first[may], last[may]
    limit = c.jump_m + 1.5 * r[first] * scan.angle_increment_rad * 2
    meet = [math.hypot(dx, dy) < t for dx, dy, t in zip(
        (x[first] - x[last]).tolist(), (y[first] - y[last]).tolist(), limit.tolist(), strict=True)]
    if not any(meet):
        return label, int(label[-1]) + 1
    remap = np.arange(int(label[-1]) + 1)
    remap[label[last[meet]]] = label[first[meet]]
    remap, m = _dense(remap)  # the joined labels' gaps closed
    return remap[label], m


def _occluded(scan: LaserScan, pts: _Points, seg, blob, n: int, jump_m: float) -> np.ndarray:
    """(n,) bool per blob: some segment of the blob ends where the next beam of its ring returns nearer (by
    more than jump_m): something in front cuts it."""
    out = np.zeros(n, dtype=bool)
    cos_el = scan.trig()[0]
    ranges = scan.ranges_m.reshape(-1)  # (n_rings * n_beams,)
    ends = np.flatnonzero(seg[1:] != seg[:-1])
    idx = np.concatenate([[0], ends + 1, ends, [seg.size - 1]])  # each segment's first points, then its last
    step = np.ones(idx.size, dtype=np.int64)
    step[: ends.size + 1] = -1  # the beam before a first point, after a last one
    ring = pts.ring[idx]
    other = ranges[ring * scan.n_beams + (pts.beam[idx] + step) % scan.n_beams].astype(np.float64)
    other *= cos_el[ring]  # the neighbour beam's range in the plane; no return (inf, NaN) never cuts
    cut = np.isfinite(other) & (other < pts.flat[idx] - jump_m)
    out[blob[idx[cut]]] = True
    return out


def _blobs(pts: _Points, seg: np.ndarray, m: int, merge_m: float) -> np.ndarray:
    """(n,) blob label of each point, 0..n_blobs-1: segments (labels 0..m-1) whose plane centroids are within
    merge_m join."""
    count = np.bincount(seg, minlength=m)
    cx = np.bincount(seg, pts.x, m) / count
    cy = np.bincount(seg, pts.y, m) / count
    a, b = _near_pairs(cx, cy, merge_m)
    # connected components by label propagation over the pairs: each segment takes the smallest label
    # of its partners, then of its label's label (pointer jumping), until nothing changes
    lab = np.arange(m)
    to, frm = np.concatenate([a, b]), np.concatenate([b, a])
    while to.size:
        nxt = lab.copy()
        np.minimum.at(nxt, to, lab[frm])
        nxt = nxt[nxt]
        if not (nxt != lab).any():
            break
        lab = nxt
    return _dense(lab)[0][seg]


def _near_pairs(cx: np.ndarray, cy: np.ndarray, within_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The pairs (a, b), a != b, each once, of points closer than within_m (dx^2 + dy^2 < within_m^2).
    Candidates come from a window along x (sorted once, with a micrometre to spare), so only neighbours
    in x are tested instead of every pair."""
    m = cx.size
    order = np.argsort(cx, kind="stable")
    xs = cx[order]
    hi = np.searchsorted(xs, xs + (within_m + 1e-6), side="right")  # (m,) end of each window
    n_cand = hi - np.arange(1, m + 1)  # (m,) partners after each in x order
    i = np.repeat(np.arange(m), n_cand)
    j = np.arange(i.size) - (n_cand.cumsum() - n_cand - np.arange(1, m + 1))[i]  # i + 1, i + 2, ... hi - 1
    a, b = order[i], order[j]
    dx, dy = cx[a] - cx[b], cy[a] - cy[b]
    close = dx * dx + dy * dy < within_m * within_m
    return a[close], b[close]


def _dense(label: np.ndarray) -> tuple[np.ndarray, int]:
    """Labels renumbered 0..k-1 in their order (non-negative ints; gaps closed), and k."""
    used = np.zeros(int(label.max()) + 1, dtype=np.int64)
    used[label] = 1
    rank = np.cumsum(used)
    return (rank - 1)[label], int(rank[-1])


def _split_wide(pts: _Points, blob: np.ndarray, c: RangeDetectorConfig) -> tuple[np.ndarray, _Shape]:
    """Blobs wider than split_width_m (and no deeper than a person) cut across the line of sight into
    round(width / person_width_m) equal parts; (labels, the blobs' shapes)."""
    n = int(blob.max()) + 1
    shape = _shape(pts, blob, n)
    width, across = shape.width, shape.across
    wide = (width > c.split_width_m) & (width <= c.max_split_width_m) & (shape.depth <= c.max_depth_m)
    wide = np.flatnonzero(wide & (shape.curve >= c.min_curve_m))
    if wide.size == 0:
        return blob, shape
    out = blob.copy()
    next_label = n  # new labels go to the parts with points, in order: no gaps
    for b in wide.tolist():
        idx = shape.order[shape.start[b] : shape.start[b] + shape.count[b]]  # the blob's points
        parts = max(2, int(round(width[b] / c.person_width_m)))
        lo = across[idx].min()
        part = np.minimum(((across[idx] - lo) / width[b] * parts).astype(np.int64), parts - 1)
        for p in range(1, parts):
            here = idx[part == p]
            if here.size:
                out[here] = next_label
                next_label += 1
    return out, _shape(pts, out, next_label)
