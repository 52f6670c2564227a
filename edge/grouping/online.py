"""Online trajectory-based group detection: who walks (or stands) with whom.

The detector sees what a robot sees: for each pedestrian present, the last
`T` positions (the observed window, 0.4 s apart), and nothing of the future.
Two pedestrians are linked when the evidence of their shared past says they
are one group. Groups are the connected components of the links.

Evidence of one window, for a pair (i, j), is a vector x of seven features:

    log_mean_dist          log of the mean distance over the window
    rel_velocity_diff      mean |v_i - v_j| over the steps / (larger speed + 0.1 m/s)
    heading_incoherence    (1 - cos of the angle between net headings), scaled by
                           how clearly both walk (0 for people standing still)
    log_arrival_gap        log(1 + gap / dt): how far apart in time the two tracks
                           were first seen (groups arrive together)
    static_cluster         both stand still, share a near neighbour (a standing
                           circle of 3+), and arrived together
    static_isolated        both stand still and share no near neighbour
    far                    1 when the pair is farther than `far_m` (then the six
                           features above are 0)

Standing people show no velocity or heading coherence, so a window counts
with a weight that grows with how fast the pair moves (`weight_min` when both
stand, 1 from `weight_ref_mps`). The online form keeps, per pair of track ids,
the weighted sum of x over every window the two shared (the past only) and
the sum of weights, and scores

    score = w . [S_x, prior_weight] / (S_w + prior_weight) + bias

so a pair with little evidence stays near the prior and a pair that has walked
together keeps its link while it pauses. A pair is linked when score > 0. The
weights are fitted by logistic regression (`training.groups.scoring`, leave one
scene out when scored); the defaults below are the fit on all five scenes.

Linked pairs give components (a group of six in single file is linked through
its neighbours). Two members of one component are reported as a pair when
they are also within `closure_max_dist_m` and `closure_max_dv_mps` of each
other, so a long chain does not pair its two ends.

API:
    GroupDetector(config).pairs(window_xy) -> (n, n) bool   one window, no memory
    GroupDetector(config).labels(window_xy) -> (n,) int     group index, -1 = alone
    OnlineGrouper(config).update(track_ids, window_xy) -> (n,) labels, with memory
    detect_window_labels(window_xy)                         GroupDetector, default fit
    ThresholdBaseline().pairs(window_xy)                    mean dist < 1.5 m, mean dv < 0.5 m/s

window_xy is (n_peds, T, 2) metres, oldest first, T >= 2, finite. Labels
follow the project's convention (`TrackTable.labels`, `link_groups`): members
of a group of two or more share an index 0..k-1 numbered by first member; a
pedestrian alone is -1. NumPy only.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

FEATURE_NAMES: tuple[str, ...] = (
    "log_mean_dist",
    "rel_velocity_diff",
    "heading_incoherence",
    "log_arrival_gap",
    "static_cluster",
    "static_isolated",
    "far",
)
N_FEATURES = len(FEATURE_NAMES)
# Scoring columns: the seven accumulated features, then the prior column.
N_WEIGHTS = N_FEATURES + 1

# Fit on all five raw scenes (eth, hotel, zara01, zara02, students03) with
# `sgnav groups --fit-all`; `sgnav groups` scores refits that leave each scene out.
DEFAULT_WEIGHTS: tuple[float, ...] = (-3.4387, -3.9486, -0.3584, -0.4198, 11.7905, -7.1467, -9.2277, -7.1203)
DEFAULT_BIAS = 2.5717


class GroupingError(ValueError):
    """Bad input or configuration for the group detector; the message names what is wrong."""


@dataclass(frozen=True)
class GroupingConfig:
    """Every constant of the detector. Unknown keys in `from_dict` are errors."""

    dt_s: float = 0.4  # spacing of window rows
    min_dist_m: float = 0.05  # distance floor before the log
    speed_floor_mps: float = 0.1  # added to the larger speed in rel_velocity_diff
    heading_min_speed_mps: float = 0.2  # net speed both need for their headings to count
    moving_ref_mps: float = 0.5  # step speed of the slower one at which heading counts fully
    static_ref_mps: float = 0.3  # net speed of the faster one at which the pair no longer stands
    near_m: float = 1.5  # mean distance of a "near neighbour" (static_cluster)
    far_m: float = 3.0  # mean distance from which a pair carries only the far feature
    arrival_gap_scale_s: float = 0.4  # log_arrival_gap = log(1 + gap / scale)
    arrival_decay_s: float = 2.0  # static_cluster fades as exp(-gap / decay)
    weight_ref_mps: float = 0.7  # net speed of the faster one at which a window counts fully
    weight_min: float = 0.02  # weight of a window in which both stand
    prior_weight: float = 0.25  # pseudo-weight of the prior column
    weights: tuple[float, ...] = DEFAULT_WEIGHTS  # (N_WEIGHTS,) per FEATURE_NAMES, then prior
    bias: float = DEFAULT_BIAS
    closure_max_dist_m: float = 4.5  # 0 = report direct links only
    closure_max_dv_mps: float = 0.8
    forget_after_s: float = 60.0  # OnlineGrouper drops a track unseen this long

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "weights":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
                raise GroupingError(f"grouping config: {f.name} must be a finite number, got {value!r}")
            object.__setattr__(self, f.name, float(value))
        positive = ("dt_s", "min_dist_m", "speed_floor_mps", "moving_ref_mps", "static_ref_mps", "near_m",
                    "far_m", "arrival_gap_scale_s", "arrival_decay_s", "weight_ref_mps", "weight_min",
                    "prior_weight", "closure_max_dv_mps", "forget_after_s")
        for name in positive:
            if getattr(self, name) <= 0:
                raise GroupingError(f"grouping config: {name} must be > 0, got {getattr(self, name)}")
        for name in ("heading_min_speed_mps", "closure_max_dist_m"):
            if getattr(self, name) < 0:
                raise GroupingError(f"grouping config: {name} must be >= 0, got {getattr(self, name)}")
        if self.weight_min > 1:
            raise GroupingError(f"grouping config: weight_min must be <= 1, got {self.weight_min}")
        weights = tuple(self.weights)
        if len(weights) != N_WEIGHTS:
            raise GroupingError(
                f"grouping config: weights must hold {N_WEIGHTS} numbers "
                f"({', '.join(FEATURE_NAMES)}, prior), got {len(weights)}"
            )
        if not all(isinstance(w, int | float) and not isinstance(w, bool) and math.isfinite(w)
                   for w in weights):
            raise GroupingError(f"grouping config: weights must be finite numbers, got {weights!r}")
        object.__setattr__(self, "weights", tuple(float(w) for w in weights))

    @classmethod
    def from_dict(cls, values: dict) -> GroupingConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise GroupingError(f"grouping config: unknown keys {', '.join(unknown)}")
        return cls(**values)

    def to_dict(self) -> dict:
        out = asdict(self)
        out["weights"] = list(self.weights)
        return out


DEFAULT_CONFIG = GroupingConfig()


def check_window(window_xy: np.ndarray) -> np.ndarray:
    """Validated float64 copy of a (n_peds, T >= 2, 2) window; raises GroupingError."""
    xy = np.asarray(window_xy, dtype=np.float64)
    if xy.ndim != 3 or xy.shape[2] != 2 or xy.shape[1] < 2:
        raise GroupingError(f"window must be (n_peds, T >= 2, 2) positions in metres, got shape {xy.shape}")
    if not np.all(np.isfinite(xy)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(xy), axis=(1, 2)))[0])
        raise GroupingError(
            f"window positions must be finite: pedestrian row {bad} has NaN/inf "
            "(pass only pedestrians present in every frame of the window)"
        )
    return xy


@dataclass(frozen=True)
class PairFeatures:
    """Evidence of one window for every pair i < j of its pedestrians."""

    i: np.ndarray  # (n_pairs,) int64 row of the first pedestrian
    j: np.ndarray  # (n_pairs,) int64 row of the second, i < j
    x: np.ndarray  # (n_pairs, N_FEATURES) float64, per FEATURE_NAMES
    weight: np.ndarray  # (n_pairs,) float64 in [weight_min, 1]
    mean_dist_m: np.ndarray  # (n_pairs,)
    mean_dv_mps: np.ndarray  # (n_pairs,) mean over steps of |v_i - v_j|


def pair_features(window_xy: np.ndarray, first_seen_s: np.ndarray, config: GroupingConfig) -> PairFeatures:
    """Window evidence per pair. first_seen_s: (n,) time each track was first seen."""
    xy = check_window(window_xy)  # (n, T, 2)
    n, t_len = xy.shape[:2]
    first_seen_s = np.asarray(first_seen_s, dtype=np.float64)
    if first_seen_s.shape != (n,):
        raise GroupingError(f"first_seen_s must be ({n},), got {first_seen_s.shape}")
    c = config
    step_vel_mps = np.diff(xy, axis=1) / c.dt_s  # (n, T-1, 2)
    step_speed_mps = np.linalg.norm(step_vel_mps, axis=-1).mean(axis=1)  # (n,)
    net_vel_mps = (xy[:, -1] - xy[:, 0]) / ((t_len - 1) * c.dt_s)  # (n, 2)
    net_speed_mps = np.linalg.norm(net_vel_mps, axis=-1)  # (n,)
    i, j = np.triu_indices(n, k=1)
    i = i.astype(np.int64)
    j = j.astype(np.int64)

    mean_dist_m = np.linalg.norm(xy[i] - xy[j], axis=-1).mean(axis=1)  # (n_pairs,)
    mean_dv_mps = np.linalg.norm(step_vel_mps[i] - step_vel_mps[j], axis=-1).mean(axis=1)  # (n_pairs,)
    fast_step_mps = np.maximum(step_speed_mps[i], step_speed_mps[j])
    slow_step_mps = np.minimum(step_speed_mps[i], step_speed_mps[j])
    rel_dv = mean_dv_mps / (fast_step_mps + c.speed_floor_mps)

    heads = (net_speed_mps[i] > c.heading_min_speed_mps) & (net_speed_mps[j] > c.heading_min_speed_mps)
    dot = np.einsum("pk,pk->p", net_vel_mps[i], net_vel_mps[j])
    norm = np.maximum(net_speed_mps[i] * net_speed_mps[j], 1e-12)
    cos = np.where(heads, dot / norm, 0.0)
    walking = np.clip(slow_step_mps / c.moving_ref_mps, 0.0, 1.0)
    heading_incoherence = walking * (1.0 - cos)

    gap_s = np.abs(first_seen_s[i] - first_seen_s[j])
    log_gap = np.log1p(gap_s / c.arrival_gap_scale_s)
    fast_net_mps = np.maximum(net_speed_mps[i], net_speed_mps[j])
    standing = 1.0 - np.clip(fast_net_mps / c.static_ref_mps, 0.0, 1.0)

    near = np.zeros((n, n), dtype=np.float64)  # (n, n) 1 where mean distance < near_m
    close = mean_dist_m < c.near_m
    near[i[close], j[close]] = 1.0
    near[j[close], i[close]] = 1.0
    shared_neighbour = ((near @ near)[i, j] >= 1.0).astype(np.float64)  # a k != i, j near both
    static_cluster = standing * shared_neighbour * np.exp(-gap_s / c.arrival_decay_s)
    static_isolated = standing * (1.0 - shared_neighbour)

    far = mean_dist_m >= c.far_m
    x = np.stack(
        [
            np.log(np.maximum(mean_dist_m, c.min_dist_m)),
            rel_dv,
            heading_incoherence,
            log_gap,
            static_cluster,
            static_isolated,
            np.zeros_like(mean_dist_m),
        ],
        axis=1,
    )  # (n_pairs, N_FEATURES)
    x[far] = 0.0
    x[far, N_FEATURES - 1] = 1.0
    weight = np.clip(fast_net_mps / c.weight_ref_mps, c.weight_min, 1.0)
    return PairFeatures(i, j, x, weight, mean_dist_m, mean_dv_mps)


def link_scores(accum: np.ndarray, weight_sum: np.ndarray, config: GroupingConfig) -> np.ndarray:
    """(n_pairs,) link score from accumulated evidence: accum (n_pairs, N_FEATURES), weight_sum (n_pairs,)."""
    w = np.asarray(config.weights, dtype=np.float64)  # (N_WEIGHTS,)
    den = weight_sum + config.prior_weight  # (n_pairs,)
    return (accum @ w[:N_FEATURES] + w[N_FEATURES] * config.prior_weight) / den + config.bias


def connected_components(n_nodes: int, edge_a: np.ndarray, edge_b: np.ndarray) -> np.ndarray:
    """(n_nodes,) int64 component root (its smallest node index) for an undirected edge list.

    Min-label propagation with pointer jumping: vectorised, so the same function
    serves one window on the robot and every window of a scene at once in fitting.
    """
    root = np.arange(n_nodes, dtype=np.int64)
    a = np.asarray(edge_a, dtype=np.int64)
    b = np.asarray(edge_b, dtype=np.int64)
    if a.size == 0:
        return root
    while True:
        low = np.minimum(root[a], root[b])
        new = root.copy()
        np.minimum.at(new, a, low)
        np.minimum.at(new, b, low)
        new = new[new]
        if np.array_equal(new, root):
            return root
        root = new


def close_links(
    n: int,
    i: np.ndarray,
    j: np.ndarray,
    linked: np.ndarray,
    mean_dist_m: np.ndarray,
    mean_dv_mps: np.ndarray,
    config: GroupingConfig,
) -> tuple[np.ndarray, np.ndarray]:
    """Pairs reported together and component roots of the direct links.

    Returns (together (n_pairs,) bool, root (n,) int64).
    """
    root = connected_components(n, i[linked], j[linked])
    together = linked.copy()
    if config.closure_max_dist_m > 0:
        together |= (
            (root[i] == root[j])
            & (mean_dist_m < config.closure_max_dist_m)
            & (mean_dv_mps < config.closure_max_dv_mps)
        )
    return together, root


def labels_from_roots(root: np.ndarray) -> np.ndarray:
    """(n,) group index for components of two or more, -1 for singletons.

    root: (n,) component roots from `connected_components` (each the smallest
    member index), so sorting roots numbers groups by their first member.
    """
    n = root.shape[0]
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    grouped = np.bincount(root, minlength=n)[root] >= 2  # (n,)
    _, labels[grouped] = np.unique(root[grouped], return_inverse=True)
    return labels


def pair_matrix(n: int, i: np.ndarray, j: np.ndarray, together: np.ndarray) -> np.ndarray:
    """(n, n) symmetric bool matrix from pair decisions, False on the diagonal."""
    out = np.zeros((n, n), dtype=bool)
    out[i[together], j[together]] = True
    out[j[together], i[together]] = True
    return out


class GroupDetector:
    """One window, no memory: the online model after a single shared window, all tracks new."""

    def __init__(self, config: GroupingConfig = DEFAULT_CONFIG) -> None:
        if not isinstance(config, GroupingConfig):
            raise GroupingError(f"config must be a GroupingConfig, got {type(config).__name__}")
        self.config = config

    def _decide(self, window_xy: np.ndarray) -> tuple[int, PairFeatures, np.ndarray, np.ndarray]:
        xy = check_window(window_xy)
        n = xy.shape[0]
        feats = pair_features(xy, np.zeros(n), self.config)
        score = link_scores(feats.x * feats.weight[:, None], feats.weight, self.config)
        together, root = close_links(n, feats.i, feats.j, score > 0, feats.mean_dist_m, feats.mean_dv_mps,
                                     self.config)
        return n, feats, together, root

    def pairs(self, window_xy: np.ndarray) -> np.ndarray:
        """(n, n) bool: True where two pedestrians are in one group."""
        n, feats, together, _ = self._decide(window_xy)
        return pair_matrix(n, feats.i, feats.j, together)

    def labels(self, window_xy: np.ndarray) -> np.ndarray:
        """(n,) int64 group index, -1 for a pedestrian alone."""
        _, _, _, root = self._decide(window_xy)
        return labels_from_roots(root)


def detect_window_labels(window_xy: np.ndarray, config: GroupingConfig = DEFAULT_CONFIG) -> np.ndarray:
    """(n,) group labels of one observed window (n_peds, T, 2) with no memory; -1 = alone."""
    return GroupDetector(config).labels(window_xy)


class ThresholdBaseline:
    """The plain rule: mean distance < max_mean_dist_m and mean |v_i - v_j| < max_mean_dv_mps."""

    def __init__(self, max_mean_dist_m: float = 1.5, max_mean_dv_mps: float = 0.5, dt_s: float = 0.4) -> None:
        for name, value in (("max_mean_dist_m", max_mean_dist_m), ("max_mean_dv_mps", max_mean_dv_mps),
                            ("dt_s", dt_s)):
            if not math.isfinite(value) or value <= 0:
                raise GroupingError(f"threshold baseline: {name} must be a finite number > 0, got {value!r}")
        self.max_mean_dist_m = float(max_mean_dist_m)
        self.max_mean_dv_mps = float(max_mean_dv_mps)
        self.dt_s = float(dt_s)

    def pairs(self, window_xy: np.ndarray) -> np.ndarray:
        xy = check_window(window_xy)  # (n, T, 2)
        n = xy.shape[0]
        i, j = np.triu_indices(n, k=1)
        vel = np.diff(xy, axis=1) / self.dt_s  # (n, T-1, 2)
        mean_dist_m = np.linalg.norm(xy[i] - xy[j], axis=-1).mean(axis=1)
        mean_dv_mps = np.linalg.norm(vel[i] - vel[j], axis=-1).mean(axis=1)
        together = (mean_dist_m < self.max_mean_dist_m) & (mean_dv_mps < self.max_mean_dv_mps)
        return pair_matrix(n, i, j, together)


@dataclass(frozen=True)
class PairEvidence:
    """What OnlineGrouper.update saw and decided, per pair i < j of the rows it was given."""

    i: np.ndarray  # (n_pairs,) int64
    j: np.ndarray  # (n_pairs,) int64
    accum: np.ndarray  # (n_pairs, N_FEATURES) weighted feature sums over the pair's shared windows
    weight_sum: np.ndarray  # (n_pairs,) sum of window weights
    mean_dist_m: np.ndarray  # (n_pairs,) this window
    mean_dv_mps: np.ndarray  # (n_pairs,) this window
    score: np.ndarray  # (n_pairs,) link score; linked where > 0
    together: np.ndarray  # (n_pairs,) bool, reported pair


class OnlineGrouper:
    """Group detection with memory, keyed by track id.

    Call `update` once per observation step (every `config.dt_s`), in time
    order, with the tracks whose whole window is observed, also when there are
    none: the clock advances one step per call. Per pair of tracks it keeps the
    weighted evidence of every window the two have shared so far; nothing
    from the future is used. State lives in preallocated (capacity, capacity)
    arrays; a track unseen for `forget_after_s` gives its slot back, and when
    all slots are taken the longest-absent track is dropped.
    """

    def __init__(self, config: GroupingConfig = DEFAULT_CONFIG, capacity: int = 256) -> None:
        if not isinstance(config, GroupingConfig):
            raise GroupingError(f"config must be a GroupingConfig, got {type(config).__name__}")
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 2:
            raise GroupingError(f"capacity must be an int >= 2, got {capacity!r}")
        self.config = config
        self.capacity = capacity
        self._accum = np.zeros((capacity, capacity, N_FEATURES))  # [low slot, high slot] weighted sums
        self._weight_sum = np.zeros((capacity, capacity))
        self._first_seen_s = np.zeros(capacity)
        self._last_seen_s = np.full(capacity, -np.inf)
        self.reset()

    def reset(self) -> None:
        self._accum[:] = 0.0
        self._weight_sum[:] = 0.0
        self._first_seen_s[:] = 0.0
        self._last_seen_s[:] = -np.inf
        self._slot_of: dict[int, int] = {}
        self._track_of = np.full(self.capacity, -1, dtype=np.int64)
        self._step = -1
        self._last_pairs = np.zeros((0, 0), dtype=bool)
        self._last_evidence: PairEvidence | None = None

    @property
    def time_s(self) -> float:
        """Time of the latest update (0 for the first)."""
        return max(self._step, 0) * self.config.dt_s

    @property
    def last_pairs(self) -> np.ndarray:
        """(n, n) bool pair decisions of the latest update, rows as given."""
        return self._last_pairs

    @property
    def last_evidence(self) -> PairEvidence | None:
        return self._last_evidence

    def _free_slot(self, present: np.ndarray) -> int:
        free = np.flatnonzero(self._track_of < 0)
        if free.size:
            return int(free[0])
        absent = np.flatnonzero(~present)  # update() checked that one exists
        slot = int(absent[np.argmin(self._last_seen_s[absent])])
        self._release(slot)
        return slot

    def _release(self, slot: int) -> None:
        del self._slot_of[int(self._track_of[slot])]
        self._track_of[slot] = -1
        self._accum[slot, :] = 0.0
        self._accum[:, slot] = 0.0
        self._weight_sum[slot, :] = 0.0
        self._weight_sum[:, slot] = 0.0

    def update(self, track_ids, window_xy: np.ndarray) -> np.ndarray:
        """(n,) int64 group labels (-1 = alone) for the tracks of this step; also sets last_pairs."""
        ids = np.asarray(track_ids)
        if ids.ndim != 1 or (ids.size and not np.issubdtype(ids.dtype, np.integer)):
            raise GroupingError(f"track_ids must be a 1-D array of ints, got {ids.dtype} {ids.shape}")
        if ids.size == 0 and np.asarray(window_xy).size == 0:
            xy = np.zeros((0, 2, 2))  # nobody in view: the clock still advances
        else:
            xy = check_window(window_xy)
        n = ids.size
        if xy.shape[0] != n:
            raise GroupingError(f"{n} track ids but {xy.shape[0]} window rows")
        if np.unique(ids).size != n:
            raise GroupingError("track_ids must be unique within one update")
        known = [self._slot_of.get(int(t), -1) for t in ids]
        n_new = sum(1 for slot in known if slot < 0)
        if n_new > self.capacity - (n - n_new):
            raise GroupingError(f"{n} tracks in one window, more than capacity={self.capacity}")
        self._step += 1
        now_s = self._step * self.config.dt_s
        present = np.zeros(self.capacity, dtype=bool)  # (capacity,) slots of this window's tracks
        present[[slot for slot in known if slot >= 0]] = True
        stale = (self._track_of >= 0) & ~present & (now_s - self._last_seen_s > self.config.forget_after_s)
        for slot in np.flatnonzero(stale):
            self._release(int(slot))
        slots = np.empty(n, dtype=np.int64)  # (n,)
        for row, (track, slot) in enumerate(zip(ids.tolist(), known, strict=True)):
            if slot < 0:
                slot = self._free_slot(present)
                self._slot_of[track] = slot
                self._track_of[slot] = track
                self._first_seen_s[slot] = now_s
            present[slot] = True
            slots[row] = slot
        self._last_seen_s[slots] = now_s

        feats = pair_features(xy, self._first_seen_s[slots], self.config)
        lo = np.minimum(slots[feats.i], slots[feats.j])
        hi = np.maximum(slots[feats.i], slots[feats.j])
        self._accum[lo, hi] += feats.x * feats.weight[:, None]
        self._weight_sum[lo, hi] += feats.weight
        accum = self._accum[lo, hi]  # (n_pairs, N_FEATURES) copy
        weight_sum = self._weight_sum[lo, hi]  # (n_pairs,)
        score = link_scores(accum, weight_sum, self.config)
        together, root = close_links(n, feats.i, feats.j, score > 0, feats.mean_dist_m, feats.mean_dv_mps,
                                     self.config)
        self._last_pairs = pair_matrix(n, feats.i, feats.j, together)
        self._last_evidence = PairEvidence(feats.i, feats.j, accum, weight_sum, feats.mean_dist_m,
                                           feats.mean_dv_mps, score, together)
        return labels_from_roots(root)
