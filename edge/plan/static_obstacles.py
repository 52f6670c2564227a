"""Static obstacles (clutter: poles, bins, benches, walls) as the disks the controller avoids.

The controller takes static obstacles as disks, centres (k, 2) and radii (k,) in the odometry
frame (`Controller.step(..., static_xy_m=, static_radius_m=)`); they become obstacle rows whose
centre stays put over the horizon (`edge.plan.obstacles`). Two ways to get the disks:

- `rectangle_disks`: a rectangle (a box's footprint: centre, half sizes, yaw) covered by a chain
  of disks along its longer side, at most `spacing_m` apart. Each of the n equal pieces of the
  long side gets the disk through the piece's corners, radius sqrt((s/2)^2 + h^2) for a piece of
  length s and a half width h, so the union covers the rectangle; a pole or a bin is one disk,
  a 2.5 m wall five of radius 0.27 m instead of one of 1.25 m.
- `blob_disks`: a range blob seen from a point (`edge.perception.range_detector`: its centre,
  its width across the line of sight and depth along it) as the rectangle of that width and
  depth, aligned with the line of sight (at least `MIN_HALF_M` each way: a blob one beam wide
  still has a body). A wall seen obliquely becomes its bounding rectangle: larger than the wall,
  never smaller than what was seen.

A car that cannot back up or turn on the spot can still drive into a dead end at a static
obstacle: standing just outside its combined radius R with it ahead, every forward arc closes
in. `escape_ttc_s` keeps the robot out of such states. From a state at distance d from the
obstacle, at bearing b off the heading, the full-lock circle turning away from it (radius r,
the tightest turn) has its centre at sqrt(d^2 + r^2 + 2 d r |sin b|) from the obstacle; while
that is at least r + R the whole circle clears it, and every state on the circle keeps the same
circle. So a control is held "inside" the dead end from the first sample at which the circle no
longer clears (or, for an obstacle the robot is already too close to, clears worse than now).
It asks for 1 m of room to stand with a pole dead ahead (R 0.57 m, r 0.58 m) and none abeam.

NumPy only.
"""

from __future__ import annotations

import math

import numpy as np

SPACING_M = 0.5  # longest piece of a rectangle's long side per disk
MIN_HALF_M = 0.05  # a blob's half width and half depth at least


def rectangle_disks(
    centres_m: np.ndarray, half_sizes_m: np.ndarray, yaw_rad: np.ndarray, spacing_m: float = SPACING_M
) -> tuple[np.ndarray, np.ndarray]:
    """Disks covering each rectangle: centres (k, 2), half sizes (k, 2) along the rectangle's own x and
    y, yaw (k,) of its x axis -> (centres (n, 2), radii (n,)), the rectangles' disks in order."""
    centres = np.asarray(centres_m, dtype=np.float64).reshape(-1, 2)
    half = np.asarray(half_sizes_m, dtype=np.float64).reshape(-1, 2)
    yaw = np.asarray(yaw_rad, dtype=np.float64).reshape(-1)
    if not (centres.shape[0] == half.shape[0] == yaw.shape[0]):
        raise ValueError(
            f"rectangle_disks: {centres.shape[0]} centres, {half.shape[0]} half sizes, {yaw.shape[0]} yaws"
        )
    if not (spacing_m > 0 and math.isfinite(spacing_m)) or np.any(half < 0):
        raise ValueError("rectangle_disks: spacing_m must be > 0 and half sizes >= 0")
    xy_out, r_out = [], []
    for (cx, cy), (hx, hy), a in zip(centres.tolist(), half.tolist(), yaw.tolist(), strict=True):
        if hy > hx:  # the chain runs along the longer side
            hx, hy, a = hy, hx, a + 0.5 * math.pi
        n = max(1, math.ceil(2.0 * hx / spacing_m - 1e-9))
        piece = 2.0 * hx / n
        along = -hx + piece * (np.arange(n) + 0.5)  # (n,) piece centres along the long side
        c, s = math.cos(a), math.sin(a)
        xy_out.append(np.column_stack([cx + c * along, cy + s * along]))
        r_out.append(np.full(n, math.hypot(0.5 * piece, hy)))
    if not xy_out:
        return np.zeros((0, 2)), np.zeros(0)
    return np.concatenate(xy_out), np.concatenate(r_out)


def blob_disks(
    xy_m: np.ndarray, width_m: np.ndarray, depth_m: np.ndarray, seen_from_m: tuple[float, float],
    spacing_m: float = SPACING_M,
) -> tuple[np.ndarray, np.ndarray]:
    """Range blobs (centres (k, 2), width (k,) across and depth (k,) along the line of sight from
    `seen_from_m` (x, y)) -> disks (centres (n, 2), radii (n,)) covering the rectangles they span."""
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    bearing = np.arctan2(xy[:, 1] - seen_from_m[1], xy[:, 0] - seen_from_m[0])  # (k,)
    half = np.maximum(0.5 * np.column_stack([np.asarray(width_m, np.float64), np.asarray(depth_m, np.float64)]),
                      MIN_HALF_M)  # (k, 2): x across the line of sight, y along it
    return rectangle_disks(xy, half, bearing + 0.5 * math.pi, spacing_m)


def escape_ttc_s(
    robot_rel_m: np.ndarray, heading_rad: np.ndarray, centres_m: np.ndarray, radii_m: np.ndarray,
    turn_radius_m: float, times_s: np.ndarray,
) -> np.ndarray:
    """(K,) first plan time at which each control leaves the robot where its full-lock turn away from a
    static obstacle no longer clears it (inf: never within the horizon); see the module docstring.

    robot_rel_m (S+1, K, 2) and heading_rad (S+1, K): the rollouts, relative to the robot now (sample 0,
    now, is the same for every control and the reference, never a violation); centres_m (k, 2) relative
    to the robot now and radii_m (k,) combined radii of the static rows; times_s (S+1,)."""
    n_controls = robot_rel_m.shape[1]
    out = np.full(n_controls, np.inf)
    if centres_m.shape[0] == 0:
        return out
    r = float(turn_radius_m)
    # rows no rollout comes near enough to matter: past the reach, every circle clears (d^2 >= R^2 + 2 r R)
    reach = float(np.sqrt(np.max(np.sum(robot_rel_m[-1] ** 2, axis=1))))  # the rollouts end farthest out
    d0 = np.hypot(centres_m[:, 0], centres_m[:, 1])  # (k,)
    near = d0 <= reach + np.sqrt(radii_m**2 + 2.0 * r * radii_m) + 1e-9
    if not near.any():
        return out
    cen, need = centres_m[near], (r + radii_m[near]) ** 2  # (k, 2), (k,)
    h0 = float(heading_rad[0, 0])
    now = d0[near] ** 2 + r * r + 2.0 * r * np.abs(math.cos(h0) * cen[:, 1] - math.sin(h0) * cen[:, 0])  # (k,)
    floor = np.minimum(now, need) - 1e-9  # the need, or what the robot has now where that is less
    # squared distance from each obstacle to the far full-lock circle's centre at each later sample:
    # |c - p|^2 + r^2 + 2 r |lateral|, lateral = (-sin h, cos h) . (c - p)
    p = robot_rel_m[1:]  # (S, K, 2)
    h = heading_rad[1:]  # (S, K)
    normal = np.stack([-np.sin(h), np.cos(h)], axis=-1)  # (S, K, 2)
    lateral = normal @ cen.T - np.sum(normal * p, axis=-1, keepdims=True)  # (S, K, k)
    clear2 = np.sum(p * p, axis=-1, keepdims=True) - 2.0 * (p @ cen.T) + np.sum(cen * cen, axis=1)
    clear2 += r * r + 2.0 * r * np.abs(lateral)
    bad = np.any(clear2 < floor, axis=2)  # (S, K)
    first = np.argmax(bad, axis=0)  # (K,)
    hit = bad[first, np.arange(n_controls)]
    out[hit] = times_s[1:][first[hit]]
    return out
