"""Multi-object tracker: robot-frame detections -> persistent person and group tracks -> entities.

    tracker = Tracker(TrackerConfig())
    entities = tracker.update(t_s, (x_m, y_m, yaw_rad), person_xy_m, group_xy_m, person_group)
        t_s           frame time, odometry clock, strictly increasing
        pose          the robot's odometry pose at t_s
        person_xy_m   (n, 2) person detections, robot (base) frame, x forward, y left (edge.perception.projection)
        group_xy_m    (g, 2) group detections, same frame
        person_group  (n,) int: the group detection that owns each person detection (its box holds the
                      person: edge.perception.projection.box_owner), -1 = none; optional (all -1)
    -> list[edge.entities.Entity], as the pipeline forms them from tracks: persons not in a group as
       kind "person", each group as ONE group entity; odometry frame, history rows config.dt_s apart
       (the predictor's step), oldest first, last row at t_s, up to obs_len rows.
    tracker.group_members() -> {group id: (person ids,)}: who each reported group holds now.
    tracker.last_person_track_ids  (n,) int64, read-only: per person detection row of the last update (rows
                      as given), the id of the REPORTED (confirmed) track it updated or started; -1 when the
                      row was dropped (non-finite), went to a still-tentative track, or found no free slot.
    tracker.stats: counters (frames, non-finite detections dropped, births, deletions, capacity drops).

Detections are moved to the odometry frame with the pose first, so tracks (and the predictor) see world
motion, not ego motion.

Per class (persons, groups) one table of tracks in preallocated arrays: a constant-velocity Kalman filter
per track (`edge.perception.kalman`), gating on the squared Mahalanobis distance (`gate_chi2`) and on plain distance
(`gate_max_m`), then optimal assignment (`edge.perception.assignment`, Hungarian). A track is born tentative from
an unmatched detection and confirmed after `birth_hits` matched frames; a tentative track that misses
once is deleted. A confirmed track that misses is EXTRAPOLATED: the filter keeps predicting, it stays
in the output at its predicted position for up to `max_coast_s` since it was last matched, then it is
deleted. Only confirmed tracks are reported. With `covered` (what this update's sensors could see), a
track out of every sensor's view is not missed: a tentative one waits, a confirmed one coasts up to
`max_hidden_s` since it was last matched (someone hidden behind a nearer person, to be found again
with the same id), reported for the first `max_report_coast_s` of it. `person_std_m` gives each
detection its own position noise (sensors of different accuracy) for gating, update and birth.
Ids: persons 0, 1, 2, ... and groups GROUP_ID_BASE + 0,
1, ...; an id is never reused.

Group membership. A group detection owns the person tracks matched to the person detections it owns
(`person_group`). Group detections are matched to group tracks first by shared members (the pairing that
keeps the most members, Hungarian), then the rest by position like persons. Then:
- a matched group detection that owns members replaces its track's member set (members that left
  become persons); one with no member seen keeps the old set; a coasting group keeps its set;
- SPLIT: the part that keeps the most old members keeps the group id (a tie goes to the part holding
  the oldest person track, the smallest id); every other part is a new group with a new id, confirmed at
  once when it owns two confirmed person tracks;
- MERGE: the merged detection keeps the id of the group it shares the most members with (a tie goes to
  the oldest group, the smallest id); a group whose members now all belong to another group ends at once;
- person tracks keep their ids through all of this: membership never touches the person tables.
A reported group with two or more reported members is `edge.entities.group_entity` of its members'
histories (centroid, radius covering them). One with fewer (members hidden from the person detector) is
reported from its own track: member_count 2, radius `unresolved_group_radius_m`, and its lone member is
not reported separately.

History: every frame each live track's filtered position is written to a ring of frames (sized for
`max_frame_hz`; faster frames shorten the history), and entities get rows resampled from it by linear
interpolation at t_s - k dt_s, as far back as the track exists. Bad input raises TrackerError naming
it; non-finite detection rows are dropped and counted. NumPy only. Cost measured on the shared 2-core
dev box: 50 persons + 10 groups at 15 Hz, p50 ~1.2 ms per update (CPU), of which ~0.45 ms is building
and validating the edge.entities.Entity objects (every entity's rows move with t_s each frame).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edge.entities import GROUP_ENTITY_BASE, PERSON_RADIUS_M, Entity, group_entity
from edge.perception import kalman
from edge.perception.assignment import assign
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError

GROUP_ID_BASE = GROUP_ENTITY_BASE  # groups: base + the tracker's own group counter


def _in_base_frame(covered: Callable[[np.ndarray], np.ndarray], pose: tuple[float, float, float]):
    """The coverage test on odometry-frame positions: moved into the base frame at `pose` first."""
    x0, y0, yaw = (float(v) for v in pose)
    c, s = math.cos(yaw), math.sin(yaw)

    def test(xy_odom: np.ndarray) -> np.ndarray:
        dx, dy = xy_odom[:, 0] - x0, xy_odom[:, 1] - y0
        return np.asarray(covered(np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)), dtype=bool)

    return test


class TrackerError(ValueError):
    """Bad input to the tracker; the message names the argument and the problem."""


@dataclass(frozen=True)
class TrackerConfig(FrozenConfig):
    dt_s: float = 0.4  # entity history row spacing: the predictor's step
    obs_len: int = 8  # most history rows per entity
    max_frame_hz: float = 60.0  # sizes the frame ring: obs_len rows of history at up to this frame rate
    meas_std_m: float = 0.15  # projected person position noise per axis
    group_meas_std_m: float = 0.3  # a group box's position is rougher (blobs of members, occlusion)
    accel_std_mps2: float = 1.5  # white acceleration noise of the constant-velocity model
    init_speed_std_mps: float = 1.0  # velocity uncertainty of a new track
    gate_chi2: float = 13.8  # squared Mahalanobis gate (99.9 % for 2 dof)
    gate_max_m: float = 1.5  # and never farther than this
    birth_hits: int = 3  # matched frames before a track is confirmed (reported)
    max_coast_s: float = 0.8  # a confirmed track missed in view this long is deleted; until then extrapolated
    max_hidden_s: float = 0.8  # ... and one out of every sensor's view (`covered`) this long
    max_report_coast_s: float = 0.8  # a coasting track is reported this long; kept (to re-find) until deleted
    person_capacity: int = 256
    group_capacity: int = 64
    unresolved_group_radius_m: float = 0.6  # a group whose members the person detector does not see

    def __post_init__(self) -> None:
        require_positive(
            "TrackerConfig",
            dt_s=self.dt_s,
            max_frame_hz=self.max_frame_hz,
            meas_std_m=self.meas_std_m,
            group_meas_std_m=self.group_meas_std_m,
            accel_std_mps2=self.accel_std_mps2,
            init_speed_std_mps=self.init_speed_std_mps,
            gate_chi2=self.gate_chi2,
            gate_max_m=self.gate_max_m,
            max_coast_s=self.max_coast_s,
            max_hidden_s=self.max_hidden_s,
            max_report_coast_s=self.max_report_coast_s,
            unresolved_group_radius_m=self.unresolved_group_radius_m,
        )
        for name, low in (("obs_len", 1), ("birth_hits", 1), ("person_capacity", 1), ("group_capacity", 1)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"TrackerConfig.{name} must be an int >= {low}, got {value!r}")
        if self.unresolved_group_radius_m < PERSON_RADIUS_M:
            raise ConfigError(
                f"TrackerConfig.unresolved_group_radius_m must cover one person ({PERSON_RADIUS_M} m), "
                f"got {self.unresolved_group_radius_m}"
            )

    @property
    def ring_frames(self) -> int:
        return int(math.ceil((self.obs_len - 1) * self.dt_s * self.max_frame_hz)) + 2


@dataclass
class TrackerStats:
    frames: int = 0
    nonfinite_dropped: int = 0  # detection rows with NaN/inf, dropped
    person_births: int = 0
    group_births: int = 0
    person_deletions: int = 0
    group_deletions: int = 0
    groups_merged: int = 0  # group tracks ended because another group took all their members
    capacity_dropped: int = 0  # detections not tracked because the table was full


class _Members(list):
    """Per group detection the person slots it owns (a list of arrays), plus the same flat."""

    def __init__(self, lists: list[np.ndarray], slots: np.ndarray, dets: np.ndarray, bounds: np.ndarray) -> None:
        super().__init__(lists)
        self.slots = slots  # (j,) person slots, grouped by detection
        self.dets = dets  # (j,) the detection of each
        self.bounds = bounds  # (g + 1,) detection d owns slots[bounds[d]:bounds[d + 1]]


class _Table:
    """One class of tracks in preallocated arrays, indexed by slot."""

    def __init__(self, capacity: int, ring_frames: int, id_base: int, meas_std_m: float) -> None:
        self.capacity = capacity
        self.id_base = id_base
        self.meas_std_m = meas_std_m
        self.alive = np.zeros(capacity, dtype=bool)
        self.confirmed = np.zeros(capacity, dtype=bool)
        self.ids = np.full(capacity, -1, dtype=np.int64)
        self.hits = np.zeros(capacity, dtype=np.int64)
        self.last_seen_s = np.zeros(capacity)
        self.x = np.zeros((capacity, 4))  # (capacity, 4) x, y, vx, vy odometry frame
        self.p = np.tile(np.eye(4), (capacity, 1, 1))  # (capacity, 4, 4)
        self.ring = np.full((capacity, ring_frames, 2), np.nan)  # (capacity, ring_frames, 2) filtered xy
        self.next_id = 0

    def reset(self) -> None:
        self.alive[:] = False
        self.confirmed[:] = False
        self.ids[:] = -1
        self.hits[:] = 0
        self.ring[:] = np.nan
        self.next_id = 0


class Tracker:
    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.config = cfg = config or TrackerConfig()
        if not isinstance(cfg, TrackerConfig):
            raise TrackerError(f"config must be a TrackerConfig, got {type(cfg).__name__}")
        ring = cfg.ring_frames
        self._persons = _Table(cfg.person_capacity, ring, 0, cfg.meas_std_m)
        self._groups = _Table(cfg.group_capacity, ring, GROUP_ID_BASE, cfg.group_meas_std_m)
        self._owner = np.full(cfg.person_capacity, -1, dtype=np.int64)  # group slot owning each person slot
        self._times = np.zeros(ring)  # (ring,) frame times
        self.reset()

    def reset(self) -> None:
        self._persons.reset()
        self._groups.reset()
        self._owner[:] = -1
        self._times[:] = 0.0
        self._frames = 0
        self._col = -1
        self._t_s: float | None = None
        self._covered = None  # this update's coverage test (odometry frame), when the caller gave one
        self._last_person_ids = np.zeros(0, dtype=np.int64)
        self._last_person_ids.flags.writeable = False
        self.stats = TrackerStats()

    # ---- the one entry point -------------------------------------------------------------------------
    def update(
        self,
        t_s: float,
        pose: tuple[float, float, float],
        person_xy_m: np.ndarray,
        group_xy_m: np.ndarray | None = None,
        person_group: np.ndarray | None = None,
        covered: Callable[[np.ndarray], np.ndarray] | None = None,
        person_std_m: np.ndarray | None = None,
    ) -> list[Entity]:
        """covered: given (k, 2) positions in the robot's base frame, whether this update's sensors could see
        them (bool (k,)); a person track they could not see is not missed (None: every track could be seen).
        person_std_m: (n,) the position noise of each person detection (per axis, metres), for a tracker
        fed by sensors of different accuracy (None: config.meas_std_m for every one)."""
        person_w, group_w, owner_det, person_kept = self._check(t_s, pose, person_xy_m, group_xy_m, person_group)
        person_std = self._std(person_std_m, person_kept)
        self._covered = None if covered is None else _in_base_frame(covered, pose)
        cfg = self.config
        dt = 0.0 if self._t_s is None else t_s - self._t_s
        self._t_s = float(t_s)
        self._col = (self._col + 1) % self._times.size
        self._times[self._col] = t_s
        self._frames += 1
        self.stats.frames += 1
        for table in (self._persons, self._groups):
            live = np.flatnonzero(table.alive)
            if live.size and dt > 0.0:  # in place on the slots up to the last live one (births fill the
                end = int(live[-1]) + 1  # lowest free slots): a free slot's state is reset at its birth
                kalman.predict(table.x[:end], table.p[:end], dt, cfg.accel_std_mps2)

        person_slot = self._associate(self._persons, person_w, t_s, None, None, std=person_std)  # (n,) per detection
        members = self._split_members(person_slot, owner_det, group_w.shape[0])
        pre_rows, pre_cols = self._match_by_members(members)
        group_slot = self._associate(self._groups, group_w, t_s, pre_rows, pre_cols, members)
        self._update_membership(group_slot, members)
        self._record_person_ids(person_slot, person_kept)
        for table in (self._persons, self._groups):
            col = table.ring[:, self._col]
            col[:] = np.nan
            col[table.alive] = table.x[table.alive, 0:2]
        return self._entities(t_s)

    def group_members(self) -> dict[int, tuple[int, ...]]:
        """Reported group id -> the ids of the reported person tracks it owns (ascending)."""
        persons, groups = self._persons, self._groups
        out = {}
        for slot in np.flatnonzero(groups.confirmed).tolist():
            mine = np.flatnonzero((self._owner == slot) & persons.confirmed)
            out[int(groups.ids[slot])] = tuple(sorted(int(i) for i in persons.ids[mine]))
        return out

    @property
    def last_person_track_ids(self) -> np.ndarray:
        """(n,) int64 read-only, n = person detection rows given to the last update (0 before any): the id of
        the confirmed (reported) track each row updated or started, -1 = dropped (non-finite), tentative
        track, or no free slot. The tracker's own non-writeable array: the next update replaces it, never edits it."""
        return self._last_person_ids

    def _record_person_ids(self, person_slot: np.ndarray, person_kept: np.ndarray) -> None:
        """Set last_person_track_ids from the slot of each kept person row (person_slot (k,); person_kept (n,)
        bool over the input rows, k of them True)."""
        persons = self._persons
        ids = np.full(person_kept.size, -1, dtype=np.int64)  # (n,) input rows
        ok = person_slot >= 0
        slots = person_slot[ok]
        ids[np.flatnonzero(person_kept)[ok]] = np.where(persons.confirmed[slots], persons.ids[slots], -1)
        ids.flags.writeable = False
        self._last_person_ids = ids

    # ---- association -----------------------------------------------------------------------------------
    def _associate(
        self,
        table: _Table,
        z: np.ndarray,
        t_s: float,
        pre_rows: np.ndarray | None,
        pre_cols: np.ndarray | None,
        members: _Members | None = None,
        std: np.ndarray | None = None,
    ) -> np.ndarray:
        """Match detections z (n, 2) (position noise std (n,), None: the table's) to the table's tracks, update,
        birth, delete; (n,) slot per detection."""
        cfg = self.config
        std = np.full(z.shape[0], table.meas_std_m) if std is None else std
        n = z.shape[0]
        det_slot = np.full(n, -1, dtype=np.int64)
        live = np.flatnonzero(table.alive)  # (k,)
        matched = np.zeros(table.capacity, dtype=bool)
        if pre_rows is not None and pre_rows.size:
            det_slot[pre_cols] = pre_rows
            matched[pre_rows] = True
        if members is not None:  # groups whose members all went to matched groups: merged, end now
            self._end_merged(live, matched, det_slot, members)
            live = np.flatnonzero(table.alive)
        free_tracks = live[~matched[live]]
        free_dets = np.flatnonzero(det_slot < 0)
        if free_tracks.size and free_dets.size:
            d2, dist = kalman.mahalanobis2(table.x[free_tracks], table.p[free_tracks], z[free_dets], std[free_dets])
            gate = (d2 <= cfg.gate_chi2) & (dist <= cfg.gate_max_m)
            rows, cols = assign(d2, gate, warm_start=True)  # continuous costs: the optimum is unique
            det_slot[free_dets[cols]] = free_tracks[rows]
            matched[free_tracks[rows]] = True
        hit = np.flatnonzero(det_slot >= 0)
        if hit.size:
            slots = det_slot[hit]
            xs, ps = table.x[slots], table.p[slots]
            kalman.update(xs, ps, z[hit], std[hit])
            table.x[slots], table.p[slots] = xs, ps
            table.hits[slots] += 1
            table.last_seen_s[slots] = t_s
            table.confirmed[slots] |= table.hits[slots] >= cfg.birth_hits
        missed = live[~matched[live]]
        could_see = np.ones(missed.size, dtype=bool)
        if members is None and self._covered is not None and missed.size:
            could_see = self._covered(table.x[missed, 0:2])
        age = t_s - table.last_seen_s[missed]
        gone = missed[
            (could_see & ~table.confirmed[missed])  # a tentative track dies at its first miss in view
            | (could_see & (age > cfg.max_coast_s + 1e-9))  # a confirmed one unseen in view too long
            | (age > cfg.max_hidden_s + 1e-9)  # a hidden one coasts longer, not for ever
        ]
        self._delete(table, gone)
        self._birth(table, z, std, np.flatnonzero(det_slot < 0), det_slot, t_s, members)
        return det_slot

    def _birth(
        self,
        table: _Table,
        z: np.ndarray,
        std: np.ndarray,
        new: np.ndarray,
        det_slot: np.ndarray,
        t_s: float,
        members: _Members | None,
    ) -> None:
        if new.size == 0:
            return
        free = np.flatnonzero(~table.alive)
        if free.size < new.size:
            self.stats.capacity_dropped += int(new.size - free.size)
            new = new[: free.size]
        slots = free[: new.size]
        cfg = self.config
        table.alive[slots] = True
        table.ids[slots] = table.id_base + table.next_id + np.arange(slots.size)
        table.next_id += int(slots.size)
        table.hits[slots] = 1
        table.confirmed[slots] = cfg.birth_hits <= 1
        table.last_seen_s[slots] = t_s
        table.x[slots, 0:2] = z[new]
        table.x[slots, 2:4] = 0.0
        table.p[slots] = kalman.initial_covariance(slots.size, std[new], cfg.init_speed_std_mps)
        table.ring[slots] = np.nan
        det_slot[new] = slots
        if members is None:
            self.stats.person_births += int(slots.size)
            return
        self.stats.group_births += int(slots.size)
        persons = self._persons
        for det, slot in zip(new.tolist(), slots.tolist(), strict=True):  # a split part with known members
            if np.count_nonzero(persons.confirmed[members[det]]) >= 2:
                table.confirmed[slot] = True
                table.hits[slot] = max(int(table.hits[slot]), cfg.birth_hits)

    def _delete(self, table: _Table, slots: np.ndarray) -> None:
        if slots.size == 0:
            return
        table.alive[slots] = False
        table.confirmed[slots] = False
        if table is self._persons:
            self._owner[slots] = -1
            self.stats.person_deletions += int(slots.size)
        else:
            self._owner[np.isin(self._owner, slots)] = -1
            self.stats.group_deletions += int(slots.size)

    @staticmethod
    def _split_members(person_slot: np.ndarray, owner_det: np.ndarray, n_groups: int) -> _Members:
        """The person track slots each group detection owns, in detection order."""
        take = np.flatnonzero((owner_det >= 0) & (person_slot >= 0))
        take = take[np.argsort(owner_det[take], kind="stable")]  # grouped by detection, detection order kept
        det, slot = owner_det[take], person_slot[take]
        bounds = np.searchsorted(det, np.arange(n_groups + 1))  # (g + 1,)
        lists = [slot[a:b] for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True)]
        return _Members(lists, slot, det, bounds)

    def _match_by_members(self, members: _Members) -> tuple[np.ndarray, np.ndarray]:
        """Group track slots and group detections paired by shared member person tracks."""
        groups = self._groups
        live = np.flatnonzero(groups.alive)
        empty = np.zeros(0, dtype=np.int64)
        if live.size == 0 or not members:
            return empty, empty
        row_of = np.full(groups.capacity, -1, dtype=np.int64)
        row_of[live] = np.arange(live.size)
        overlap = np.zeros((live.size, len(members)))  # (k, g) members shared
        own = self._owner[members.slots]  # (j,) group slot of each detection member
        ok = own >= 0
        np.add.at(overlap, (row_of[own[ok]], members.dets[ok]), 1.0)
        if not np.any(overlap):
            return empty, empty
        # Ties: the detection holding the oldest person (smallest id), then the oldest group (smallest id).
        oldest = np.full(len(members), float(np.iinfo(np.int64).max))  # (g,)
        lo, hi = members.bounds[:-1], members.bounds[1:]
        some = hi > lo
        if np.any(some):
            oldest[some] = np.minimum.reduceat(self._persons.ids[members.slots], lo[some])
        det_rank = np.argsort(np.argsort(oldest, kind="stable"), kind="stable") / len(members)  # (g,) in [0, 1)
        track_rank = np.argsort(np.argsort(groups.ids[live], kind="stable"), kind="stable") / live.size  # (k,)
        scale = 1.0 / (2.0 * (min(overlap.shape) + 1))  # all tie terms together stay below one member
        cost = -overlap + scale * (det_rank[None, :] + track_rank[:, None])
        rows, cols = assign(cost, overlap > 0)
        return live[rows], cols

    def _end_merged(self, live: np.ndarray, matched: np.ndarray, det_slot: np.ndarray, members: _Members) -> None:
        """Unmatched group tracks whose every member now sits in another matched group's detection."""
        claimed = np.zeros(self.config.person_capacity, dtype=bool)
        claimed[members.slots[det_slot[members.dets] >= 0]] = True
        owned = self._owner >= 0  # (person capacity,)
        n_groups = self._groups.capacity
        members_of = np.bincount(self._owner[owned], minlength=n_groups)  # (group capacity,)
        unclaimed = np.bincount(self._owner[owned & ~claimed], minlength=n_groups)
        unmatched = live[~matched[live]]
        ended = unmatched[(members_of[unmatched] > 0) & (unclaimed[unmatched] == 0)]
        if ended.size:
            self.stats.groups_merged += int(ended.size)
            self._delete(self._groups, ended.astype(np.int64))

    def _update_membership(self, group_slot: np.ndarray, members: _Members) -> None:
        owner = self._owner
        refresh = (group_slot >= 0) & (members.bounds[1:] > members.bounds[:-1])  # (g,) matched, owns someone
        if np.any(refresh):
            refreshed = np.zeros(self._groups.capacity, dtype=bool)
            refreshed[group_slot[refresh]] = True
            owner[(owner >= 0) & refreshed[np.maximum(owner, 0)]] = -1  # members that left their group's detection
            mine = refresh[members.dets]  # (j,) a person is in one detection at most: no order to keep
            owner[members.slots[mine]] = group_slot[members.dets[mine]]
        owner[~self._persons.alive] = -1

    # ---- output ---------------------------------------------------------------------------------------
    def _resampling(self, t_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Ring columns and weights of the history rows at t_s - k dt_s, the same for every track.

        Returns the columns before (L,) and after (L,) each row, the weight of the one after (L,), and
        which rows fall before the first frame (L,) bool.
        """
        cfg = self.config
        size = self._times.size
        n_frames = min(self._frames, size)
        order = (self._col - n_frames + 1 + np.arange(n_frames)) % size  # ring columns, oldest first
        times = self._times[order]  # (F,)
        target = t_s - cfg.dt_s * np.arange(cfg.obs_len - 1, -1, -1)  # (L,) oldest first, last = t_s
        pos = np.searchsorted(times, target + 1e-9, side="right") - 1  # (L,) frame at or before each row
        i0 = np.clip(pos, 0, n_frames - 1)
        i1 = np.minimum(i0 + 1, n_frames - 1)
        span = times[i1] - times[i0]
        w = np.where(span > 0, np.clip((target - times[i0]) / np.where(span > 0, span, 1.0), 0.0, 1.0), 0.0)
        return order[i0], order[i1], w, pos < 0

    def _histories(self, table: _Table, slots: np.ndarray, resampling: tuple) -> tuple[np.ndarray, np.ndarray]:
        """Resampled histories (k, obs_len, 2) and how many trailing rows of each are valid (k,)."""
        col0, col1, w, before = resampling
        a = table.ring[slots[:, None], col0[None, :]]  # (k, L, 2)
        b = table.ring[slots[:, None], col1[None, :]]
        hist = np.where((w > 0)[None, :, None], a + w[None, :, None] * (b - a), a)
        hist[:, before] = np.nan
        ok = np.isfinite(hist[..., 0])  # (k, L)
        rows = np.cumprod(ok[:, ::-1], axis=1).sum(axis=1)  # (k,)
        return hist, rows

    def _entities(self, t_s: float) -> list[Entity]:
        cfg = self.config
        dt_s, obs_len = cfg.dt_s, cfg.obs_len
        persons, groups = self._persons, self._groups
        p_slots = np.flatnonzero(persons.confirmed & (t_s - persons.last_seen_s <= cfg.max_report_coast_s + 1e-9))
        g_slots = np.flatnonzero(groups.confirmed)
        resampling = self._resampling(t_s)
        p_hist, p_rows = self._histories(persons, p_slots, resampling)
        owner = self._owner[p_slots]  # (k,)
        reported_group = np.zeros(groups.capacity, dtype=bool)
        reported_group[g_slots] = True
        in_group = (owner >= 0) & reported_group[np.maximum(owner, 0)]
        p_ids, p_n = persons.ids[p_slots].tolist(), p_rows.tolist()
        out = [
            Entity(p_ids[i], "person", 1, p_hist[i, obs_len - p_n[i] :], PERSON_RADIUS_M, t_s, dt_s)
            for i in np.flatnonzero(~in_group).tolist()
        ]
        if g_slots.size == 0:
            return out
        g_hist, g_rows = self._histories(groups, g_slots, resampling)
        # members of each reported group: reported persons sorted by owner slot, ascending within it
        grouped = np.flatnonzero(in_group)
        grouped = grouped[np.argsort(owner[grouped], kind="stable")]  # (j,)
        bounds = np.searchsorted(owner[grouped], np.stack([g_slots, g_slots + 1]))  # (2, g)
        g_ids, g_n = groups.ids[g_slots].tolist(), g_rows.tolist()
        for j, (lo, hi) in enumerate(zip(bounds[0].tolist(), bounds[1].tolist(), strict=True)):
            if hi - lo >= 2:
                mine = grouped[lo:hi]
                n = int(p_rows[mine].min())
                out.append(group_entity(g_ids[j], p_hist[mine, obs_len - n :], t_s, dt_s, PERSON_RADIUS_M))
            else:
                hist = g_hist[j, obs_len - g_n[j] :]
                out.append(Entity(g_ids[j], "group", 2, hist, cfg.unresolved_group_radius_m, t_s, dt_s))
        return out

    # ---- validation -----------------------------------------------------------------------------------
    def _check(self, t_s, pose, person_xy_m, group_xy_m, person_group) -> tuple[np.ndarray, ...]:
        if isinstance(t_s, bool) or not isinstance(t_s, int | float | np.floating) or not math.isfinite(t_s):
            raise TrackerError(f"t_s must be a finite number, got {t_s!r}")
        if self._t_s is not None and not t_s > self._t_s:
            raise TrackerError(f"t_s must increase: got {t_s} after {self._t_s}")
        pose_a = np.asarray(pose, dtype=np.float64)
        if pose_a.shape != (3,) or not np.all(np.isfinite(pose_a)):
            raise TrackerError(f"pose must be 3 finite numbers (x_m, y_m, yaw_rad), got {pose!r}")
        persons = self._points("person_xy_m", person_xy_m)
        groups = self._points("group_xy_m", np.zeros((0, 2)) if group_xy_m is None else group_xy_m)
        n, g = persons.shape[0], groups.shape[0]
        if person_group is None:
            owner = np.full(n, -1, dtype=np.int64)
        else:
            owner = np.asarray(person_group)
            if owner.shape != (n,) or (n and not np.issubdtype(owner.dtype, np.integer)):
                raise TrackerError(f"person_group must be ({n},) ints, got {owner.dtype} {owner.shape}")
            if n and (owner.min() < -1 or owner.max() >= g):
                raise TrackerError(f"person_group values must be -1 or a group row 0..{g - 1}, got {owner.tolist()}")
            owner = owner.astype(np.int64)
        good_p = np.all(np.isfinite(persons), axis=1)  # (n,)
        good_g = np.all(np.isfinite(groups), axis=1)  # (g,)
        self.stats.nonfinite_dropped += int(n - good_p.sum() + g - good_g.sum())
        if g:  # renumber owners to the kept group rows; a dropped group owns nobody
            new_index = np.cumsum(good_g) - 1  # (g,)
            safe = np.maximum(owner, 0)
            owner = np.where((owner >= 0) & good_g[safe], new_index[safe], -1)
        c, s = math.cos(pose_a[2]), math.sin(pose_a[2])
        rot = np.array([[c, -s], [s, c]])
        return (
            persons[good_p] @ rot.T + pose_a[:2],
            groups[good_g] @ rot.T + pose_a[:2],
            owner[good_p],
            good_p,  # (n,) bool: which input person rows were kept
        )

    def _std(self, std_m, kept: np.ndarray) -> np.ndarray | None:
        """person_std_m checked and cut to the kept person rows (kept: (n,) bool over the input rows)."""
        if std_m is None:
            return None
        a = np.asarray(std_m)
        if a.shape != kept.shape or not np.issubdtype(a.dtype, np.number):
            raise TrackerError(f"person_std_m must be ({kept.size},) numbers, one per person row, "
                               f"got {a.dtype} {a.shape}")
        a = a.astype(np.float64)[kept]
        if a.size and not (np.all(np.isfinite(a)) and a.min() > 0.0):
            raise TrackerError(f"person_std_m must be finite and > 0 for every kept row, got {a.tolist()}")
        return a

    @staticmethod
    def _points(name: str, xy) -> np.ndarray:
        a = np.asarray(xy)
        if a.size == 0:
            return np.zeros((0, 2))
        if a.ndim != 2 or a.shape[1] != 2 or not np.issubdtype(a.dtype, np.number):
            raise TrackerError(f"{name} must be (n, 2) numbers, robot frame metres, got {a.dtype} {a.shape}")
        return a.astype(np.float64)
