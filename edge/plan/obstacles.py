"""Entities -> obstacles on the planner's time grid: predicted centres and combined radii.

Motion. An entity with a known velocity follows the predictor's mean
trajectory, interpolated linearly between prediction steps (and extended
along the last step past the end), offset by how stale its observation is.
A new entity (one observation, no velocity) stays where it was seen.

Footprint. A person (or a group without member positions, or a compact one
whose members all stand within HULL_SPACING_M of the centroid) is one disk of
robot radius + entity radius. A wider group with member positions is ONE obstacle
whose footprint is the inflated convex hull of its members, carried rigidly
along the centroid's predicted path: its boundary ring is covered by disks
(rows) no more than HULL_SPACING_M apart, each of radius sqrt(R^2 + (s/2)^2)
for an inflation R and spacing s, so their union contains the hull's ring
inflated by R. A robot outside can only reach the inside by crossing that
ring, so it never plans between members; and the footprint of a long pair
is a capsule, not the disk around it (a pair 2.5 m apart: 1.5 m^2 of people
instead of a 7 m^2 disk).

Inflation R = robot radius + body radius + margin_m (+ group_margin_m for a
group: its space is more than its bodies) + pad_m + uncertainty,
where uncertainty is min(sigma_gain * sigma(t), sigma_margin_max_m) with
sigma(t) the larger per-axis predicted sigma (0 at the observation), or, for
a new entity, walking-speed growth since it was seen (at most
new_entity_growth_max_s of it).

An obstacle row whose radius already contains the robot would make every
control infeasible, including moving away; its radius is capped just below
the current distance, so controls that open the distance stay feasible and
those that close it do not (`inside` marks those rows; the controller also
forbids moving toward them at all). `inside_group` reports a robot whose disk
overlaps the footprint of a walking group now (members walked into it): the
controller then holds still until they have passed rather than move among
them.

Static obstacles (clutter, `edge.plan.static_obstacles`: disks of centre and radius) are rows of
their own after the entities' rows: their centre stays put over the horizon, their touching
distance is robot radius + disk radius, and they are inflated like a person (margin_m + pad_m,
no sigma, no growth); `entity_index` is -1 on them. They are never marked `inside`: the rule never
to move toward a row inside the margin is for people, who move off; at a pole it would hold the
robot for good, since a car at the margin with the pole ahead must close in a little to turn away.
A static row that contains the robot is capped instead at its hard floor, robot radius + disk
radius + tight_margin_m (+ pad_m), or just below the current distance when that is less: the
robot may cross the margin, never the floor (a cap at the current distance alone would let it
close in by a little on every step).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from edge.entities import Entity
from edge.plan.config import GVOConfig
from edge.predict.registry import Predictor

HULL_SPACING_M = 0.5
GROUP_WALKING_MPS = 0.3  # a group predicted to move at least this fast is walking
_INSIDE_EPS_M = 0.01


@dataclass(frozen=True)
class Obstacles:
    centres_m: np.ndarray  # (M, S+1, 2) float64, relative to the robot's position now
    radii_m: np.ndarray  # (M, S+1) float64, combined radius (robot + body + margins)
    contact_m: np.ndarray  # (M,) touching distance of each row (robot + body, hull coverage included)
    entity_index: np.ndarray  # (M,) int64 index into the entity sequence (a group hull has several rows)
    inside_group: bool  # the robot's disk overlaps a walking group's footprint now
    inside: np.ndarray  # (M,) bool: an entity row's combined radius contained the robot (radius capped)
    # what the radii are made of, to inflate the same rows differently (`reinflated`)
    body_m: np.ndarray = field(repr=False)  # (M,) robot + body radius
    coverage2_m2: np.ndarray = field(repr=False)  # (M,) (half hull spacing)^2
    sigma_m: np.ndarray = field(repr=False)  # (M, S+1) predicted sigma (0 for new entities)
    growth_m: np.ndarray = field(repr=False)  # (M, S+1) new-entity growth (0 for the others)
    group_extra_m: np.ndarray = field(repr=False)  # (M,) group_margin_m on group rows, else 0
    floor_m: np.ndarray = field(repr=False)  # (M,) a static row's cap when it contains the robot (inf: entity rows)
    pad_m: float = field(repr=False, default=0.0)

    @property
    def count(self) -> int:
        return int(self.radii_m.shape[0])

    def reinflated(self, margin_m: float, sigma_gain: float, sigma_margin_max_m: float) -> Obstacles:
        """The same rows with another margin and sigma gain."""
        radii, inside = _inflate(self, margin_m, sigma_gain, sigma_margin_max_m)
        return replace(self, radii_m=radii, inside=inside)


def _inflate(rows: Obstacles, margin_m: float, sigma_gain: float, sigma_margin_max_m: float):
    """Combined radii (M, S+1) with the inside-the-robot cap, and which entity rows were capped (M,)."""
    extra = margin_m + rows.pad_m + np.minimum(sigma_gain * rows.sigma_m, sigma_margin_max_m) + rows.growth_m
    extra += rows.group_extra_m[:, None]
    radii = np.sqrt((rows.body_m[:, None] + extra) ** 2 + rows.coverage2_m2[:, None])  # (M, S+1)
    dist0 = np.hypot(rows.centres_m[:, 0, 0], rows.centres_m[:, 0, 1])  # (M,)
    inside = dist0 < radii[:, 0]
    if np.any(inside):
        cap = np.minimum(np.maximum(dist0[inside] - _INSIDE_EPS_M, 0.0), rows.floor_m[inside])[:, None]
        radii[inside] = np.minimum(radii[inside], cap)
    return radii, inside & (rows.entity_index >= 0)


def _padded_history(history_m: np.ndarray, obs_len: int, out: np.ndarray) -> None:
    """Last obs_len rows of a history; a shorter one is extended backward at its first velocity."""
    n = history_m.shape[0]
    if n >= obs_len:
        out[:] = history_m[n - obs_len :]
        return
    first_step = history_m[1] - history_m[0]  # (2,)
    back = np.arange(obs_len - n, 0, -1, dtype=np.float64)[:, None]  # (obs_len - n, 1)
    out[: obs_len - n] = history_m[0] - back * first_step
    out[obs_len - n :] = history_m


def hull_ring(points_m: np.ndarray, spacing_m: float) -> tuple[np.ndarray, float]:
    """Points on the boundary of the convex hull of points_m (m, 2), <= spacing_m apart.

    Returns (ring (q, 2), half of the largest spacing used). Degenerate hulls (one point,
    collinear points) give the point or the segment. Plain Python: groups have few members.
    """
    points = np.asarray(points_m, dtype=np.float64)
    if points.shape[0] == 2:  # a pair, the common group: its segment
        length = math.hypot(*(points[1] - points[0]).tolist())
        n_seg = max(1, math.ceil(length / spacing_m))
        frac = np.arange(n_seg + 1, dtype=np.float64)[:, None] / n_seg
        return points[0] + frac * (points[1] - points[0]), 0.5 * length / n_seg
    pts = sorted({(round(x, 9), round(y, 9)) for x, y in points.tolist()})
    if len(pts) == 1:
        return np.array(pts), 0.0

    def chain(seq: list[tuple[float, float]]) -> list[tuple[float, float]]:
        out: list[tuple[float, float]] = []
        for p in seq:  # keep strict left turns only (Andrew's monotone chain)
            while len(out) >= 2 and (out[-1][0] - out[-2][0]) * (p[1] - out[-2][1]) - (out[-1][1] - out[-2][1]) * (
                p[0] - out[-2][0]
            ) <= 1e-12:
                out.pop()
            out.append(p)
        return out

    corners = chain(pts)[:-1] + chain(pts[::-1])[:-1]  # counter-clockwise
    closed = len(corners) > 2  # two corners: a segment, walked once
    edges = list(zip(corners, corners[1:] + corners[:1], strict=True)) if closed else [(corners[0], corners[1])]
    ring: list[tuple[float, float]] = []
    half_spacing = 0.0
    for (ax, ay), (bx, by) in edges:
        n_seg = max(1, math.ceil(math.hypot(bx - ax, by - ay) / spacing_m))
        half_spacing = max(half_spacing, 0.5 * math.hypot(bx - ax, by - ay) / n_seg)
        ring.extend((ax + (bx - ax) * i / n_seg, ay + (by - ay) * i / n_seg) for i in range(n_seg))
    if not closed:
        ring.append(corners[1])
    return np.array(ring), half_spacing


FAR_ENTITY_M = 1.0e4  # beyond this from the robot an entity is not predicted (it cannot matter to a plan)


def _predict_known(
    entities: Sequence[Entity], predictor: Predictor, robot_xy_m: np.ndarray, known: np.ndarray
) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
    """The predictor's mean and sigma (k, P, 2) for the entities with a velocity, with their padded
    histories (k, obs_len, 2) and indices (k,). Tracks far from the robot and faulty predictions are
    demoted to new in `known` (updated in place); the arrays are None when no entity is known."""
    idx_known = np.flatnonzero(known)
    if not idx_known.size:
        return idx_known, None, None, None
    obs_len, dt_s = predictor.obs_len, predictor.dt_s
    obs = np.empty((idx_known.size, obs_len, 2))  # (n_known, obs_len, 2)
    for row, i in enumerate(idx_known.tolist()):
        ent = entities[i]
        if abs(ent.dt_s - dt_s) > 1e-6:
            raise ValueError(
                f"entity {ent.entity_id}: history spacing {ent.dt_s} s differs from the predictor's {dt_s} s"
            )
        _padded_history(ent.history_m, obs_len, obs[row])
    # A track far outside any planning range (a garbage detection, a teleported track) is not predicted:
    # predictors refuse positions they cannot represent; it stays an obstacle as a new entity, where it is.
    far = np.abs(obs - np.asarray(robot_xy_m, np.float64)).max(axis=(1, 2)) > FAR_ENTITY_M  # (n_known,)
    if np.any(far):
        known[idx_known[far]] = False
        idx_known, obs = idx_known[~far], obs[~far]
    if obs.shape[0]:
        mean_m, sigma_m = predictor.predict(obs)  # (n_known, P, 2) each
    else:  # every one was far
        mean_m = sigma_m = np.zeros((0, 1, 2))
    mean_m, sigma_m = np.asarray(mean_m, np.float64), np.abs(np.asarray(sigma_m, np.float64))
    if mean_m.ndim != 3 or mean_m.shape[0] != obs.shape[0] or mean_m.shape[2] != 2 or sigma_m.shape != mean_m.shape:
        raise ValueError(
            f"predictor {getattr(predictor, 'name', '?')!r} returned mean {mean_m.shape} and sigma "
            f"{sigma_m.shape}; both must be ({obs.shape[0]}, pred_len, 2)"
        )
    bad = ~(np.all(np.isfinite(mean_m), axis=(1, 2)) & np.all(np.isfinite(sigma_m), axis=(1, 2)))
    if np.any(bad):  # a faulty prediction is no licence to ignore the entity: treat it as new
        known[idx_known[bad]] = False
        keep = ~bad
        idx_known, obs, mean_m, sigma_m = idx_known[keep], obs[keep], mean_m[keep], sigma_m[keep]
    return idx_known, obs, mean_m, sigma_m


def _follow_predictions(
    centres: np.ndarray,
    sigma_t: np.ndarray,
    idx_known: np.ndarray,
    obs: np.ndarray,
    mean_m: np.ndarray,
    sigma_m: np.ndarray,
    lead_s: np.ndarray,
    dt_s: float,
) -> None:
    """Fill the known entities' rows of centres (n, S+1, 2) and sigma_t (n, S+1): the mean trajectory
    (step 0 = the last observation) and its isotropic sigma, interpolated at lead_s (k, S+1) = staleness
    + plan time, extended along the last step past the end."""
    n_pred = mean_m.shape[1]
    seq = np.concatenate([obs[:, -1:], mean_m], axis=1)  # (n_known, P+1, 2), step 0 = last observation
    sig = np.zeros((idx_known.size, n_pred + 1))
    sig[:, 1:] = np.max(sigma_m, axis=2)  # (n_known, P) isotropic sigma
    lead = lead_s / dt_s  # (n_known, S+1) in prediction steps
    i0 = np.minimum(np.floor(lead), n_pred - 1).astype(np.int64)
    frac = lead - i0  # >= 0; > 1 only past the last step (linear extension)
    rows = np.arange(idx_known.size)[:, None]
    p0 = seq[rows, i0]  # (n_known, S+1, 2)
    centres[idx_known] = p0 + frac[..., None] * (seq[rows, i0 + 1] - p0)
    s0 = sig[rows, i0]
    sigma_t[idx_known] = s0 + frac * (sig[rows, i0 + 1] - s0)  # (n_known, S+1)


def _hull_footprints(
    entities: Sequence[Entity], is_group: np.ndarray, radius: np.ndarray, car_radius_m: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[int, np.ndarray]]:
    """Rows per entity: one per person or compact group, a hull ring per wide group with member positions.
    Returns the row counts (n,), robot + body radius of each entity's rows (n,), half the ring spacing (n,)
    and the rings {entity index: offsets from the centroid (q, 2)}."""
    n = len(entities)
    counts = np.ones(n, dtype=np.int64)
    body = car_radius_m + radius  # (n,) robot + body radius of the entity's rows
    half_spacing = np.zeros(n)
    rings: dict[int, np.ndarray] = {}
    for i in np.flatnonzero(is_group).tolist():
        ent = entities[i]
        # A compact group (every member within HULL_SPACING_M of the centroid) keeps its disk:
        # its hull would cover nearly as much with many more rows.
        if ent.member_offsets_m is not None and ent.radius_m - ent.member_radius_m > HULL_SPACING_M:
            ring, half_spacing[i] = hull_ring(ent.member_offsets_m, HULL_SPACING_M)
            rings[i] = ring
            counts[i] = ring.shape[0]
            body[i] = car_radius_m + ent.member_radius_m
    return counts, body, half_spacing, rings


def _row_offsets(owner: np.ndarray, counts: np.ndarray, rings: dict[int, np.ndarray]) -> np.ndarray:
    """Each row's offset (M, 2) from its entity's centre: the ring points of hull rows, else 0."""
    offsets = np.zeros((owner.size, 2))
    if rings:
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        for i, ring in rings.items():
            offsets[starts[i] : starts[i] + ring.shape[0]] = ring
    return offsets


def _inside_walking_group(
    centres: np.ndarray, is_group: np.ndarray, owner: np.ndarray, dist0: np.ndarray, contact: np.ndarray,
    horizon_s: float,
) -> bool:
    """A walking group that has walked into the robot: hold still until it has passed. A standing
    one will not pass; the radius caps let the robot back out of it without cutting through."""
    if not centres.shape[0]:
        return False
    walk = np.hypot(*(centres[:, -1] - centres[:, 0]).T) >= GROUP_WALKING_MPS * horizon_s
    walking_group = is_group & walk
    return bool(np.any(walking_group[owner] & (dist0 < contact)))


def build_obstacles(
    entities: Sequence[Entity],
    predictor: Predictor,
    robot_xy_m: np.ndarray,
    now_s: float,
    times_s: np.ndarray,
    config: GVOConfig,
    pad_m: float,
    static_xy_m: np.ndarray | None = None,
    static_radius_m: np.ndarray | None = None,
) -> Obstacles:
    """Obstacles for all entities at the plan times times_s (S+1,) from now_s, then the static disks
    (centres (k, 2), radii (k,), odometry frame; see `static_input`)."""
    n_t = times_s.shape[0]
    n = len(entities)
    centres = np.empty((n, n_t, 2))  # per entity (a group: its centroid)
    sigma_t = np.zeros((n, n_t))  # predicted isotropic sigma, per entity
    growth = np.zeros((n, n_t))  # new-entity growth, per entity
    stale_s = np.maximum(now_s - np.array([ent.stamp_s for ent in entities], dtype=np.float64), 0.0)  # (n,)
    known = np.array([ent.history_m.shape[0] > 1 for ent in entities], dtype=bool)  # (n,) not new
    is_group = np.array([ent.member_count > 1 for ent in entities], dtype=bool)
    radius = np.array([ent.radius_m for ent in entities], dtype=np.float64)

    # Motion: known entities follow their predictions, new ones stay where they were seen (and grow).
    idx_known, obs, mean_m, sigma_m = _predict_known(entities, predictor, robot_xy_m, known)
    if idx_known.size:
        lead_s = stale_s[idx_known, None] + times_s[None, :]
        _follow_predictions(centres, sigma_t, idx_known, obs, mean_m, sigma_m, lead_s, predictor.dt_s)
    idx_new = np.flatnonzero(~known)
    if idx_new.size:
        for i in idx_new.tolist():
            centres[i] = entities[i].position_m
        age_s = stale_s[idx_new, None] + times_s[None, :]  # (n_new, S+1)
        growth[idx_new] = config.new_entity_speed_mps * np.minimum(age_s, config.new_entity_growth_max_s)
    centres -= np.asarray(robot_xy_m, dtype=np.float64)

    # Footprints: one row per person, a ring of rows per wide group's hull.
    counts, body, half_spacing, rings = _hull_footprints(entities, is_group, radius, config.car.radius_m)
    owner = np.repeat(np.arange(n, dtype=np.int64), counts)  # (M,)
    row_centres = centres[owner] + _row_offsets(owner, counts, rings)[:, None, :]  # (M, S+1, 2)
    hs2 = (half_spacing * half_spacing)[owner]  # (M,)
    contact = np.sqrt(body[owner] ** 2 + hs2)  # (M,)
    dist0 = np.hypot(row_centres[:, 0, 0], row_centres[:, 0, 1])  # (M,)
    rows = Obstacles(
        centres_m=row_centres,
        radii_m=np.empty((owner.size, n_t)),
        contact_m=contact,
        entity_index=owner,
        inside_group=_inside_walking_group(centres, is_group, owner, dist0, contact, times_s[-1]),
        inside=np.zeros(owner.size, dtype=bool),
        body_m=body[owner],
        coverage2_m2=hs2,
        sigma_m=sigma_t[owner],
        growth_m=growth[owner],
        group_extra_m=np.where(is_group[owner], config.group_margin_m, 0.0),
        floor_m=np.full(owner.size, np.inf),
        pad_m=pad_m,
    )
    static_xy, static_r = static_input(static_xy_m, static_radius_m)
    if static_r.size:
        rel = static_xy - np.asarray(robot_xy_m, dtype=np.float64)
        rows = _with_static(rows, rel, static_r, config.car.radius_m, config.tight_margin_m + pad_m)
    return rows.reinflated(config.margin_m, config.sigma_gain, config.sigma_margin_max_m)


def static_input(xy_m: np.ndarray | None, radius_m: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """Checked static disks: (centres (k, 2), radii (k,)); both None: none. Shapes that disagree, a
    value that is not finite or a negative radius raise ValueError (a contract violation)."""
    if xy_m is None and radius_m is None:
        return np.zeros((0, 2)), np.zeros(0)
    if xy_m is None or radius_m is None:
        raise ValueError("static obstacles need both static_xy_m (k, 2) and static_radius_m (k,), or neither")
    xy = np.asarray(xy_m, dtype=np.float64)
    r = np.asarray(radius_m, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2 or r.shape != (xy.shape[0],):
        raise ValueError(f"static_xy_m must be (k, 2) and static_radius_m (k,), got {xy.shape} and {r.shape}")
    if not (np.all(np.isfinite(xy)) and np.all(np.isfinite(r))) or np.any(r < 0):
        raise ValueError("static obstacles must be finite, with radii >= 0")
    return xy, r


def _with_static(
    rows: Obstacles, rel_xy: np.ndarray, radius: np.ndarray, car_radius_m: float, floor_extra_m: float
) -> Obstacles:
    """rows plus one row per static disk (centre rel_xy (k, 2) from the robot, fixed over the horizon);
    floor_extra_m: what the hard floor adds to robot + disk radius."""
    k, n_t = radius.size, rows.centres_m.shape[1]
    body = car_radius_m + radius  # (k,)
    zeros_t = np.zeros((k, n_t))
    return replace(
        rows,
        centres_m=np.concatenate([rows.centres_m, np.broadcast_to(rel_xy[:, None, :], (k, n_t, 2))]),
        radii_m=np.concatenate([rows.radii_m, zeros_t]),
        contact_m=np.concatenate([rows.contact_m, body]),
        entity_index=np.concatenate([rows.entity_index, np.full(k, -1, dtype=np.int64)]),
        inside=np.concatenate([rows.inside, np.zeros(k, dtype=bool)]),
        body_m=np.concatenate([rows.body_m, body]),
        coverage2_m2=np.concatenate([rows.coverage2_m2, np.zeros(k)]),
        sigma_m=np.concatenate([rows.sigma_m, zeros_t]),
        growth_m=np.concatenate([rows.growth_m, zeros_t]),
        group_extra_m=np.concatenate([rows.group_extra_m, np.zeros(k)]),
        floor_m=np.concatenate([rows.floor_m, body + floor_extra_m]),
    )
