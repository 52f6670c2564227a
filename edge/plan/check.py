"""Collision check of K held controls against M obstacles over the horizon.

Robot and obstacle are sampled at the plan times t_0..t_S; between two
samples both move along straight chords (an obstacle's predicted path is
linear between samples; the robot's arc deviates from its chord by at most
the sagitta, which the caller adds to every radius). The distance inside an
interval is then a quadratic in time, whose minimum is exact:

    d(tau) = d0 + tau e,  tau in [0, 1],  tau* = clip(-d0.e / e.e, 0, 1).

Inside an interval the radius is the larger of its two endpoint radii.

Stage 1 (all K x M pairs, float32): squared distances at the samples as one
matrix product per sample, |p|^2 - 2 p.c + |c|^2 = [p_x, p_y, 1, |p|^2] .
[-2 c_x, -2 c_y, |c|^2, 1] (positions relative to the robot, so float32
loses nothing that matters: ~1e-5 m^2). A sample inside the radius is a
collision; an interval whose nearer endpoint lies within radius + half the
interval's relative motion *may* dip inside (every point of a segment is
within half its length of an endpoint), and only those intervals go to
stage 2, which computes tau* and the interval minimum exactly (float64).
The soft zone (radius + soft_extra_m) is checked at the samples only: it
feeds a cost term, not feasibility.

A control may carry an extra radius of its own at each sample (`extra_m`,
(S+1, K)): the controller's stopping margin, which grows with the control's
speed and lasts while the control could still stop. It is added to every row
that does not already contain the robot (`extra_rows`); inside an interval,
the smaller of its endpoints' extras applies.

Obstacles no control can reach (farther than the robot's reach plus the
obstacle's motion and radius) are dropped first. Buffers grow to the largest
obstacle count seen and are reused.
"""

from __future__ import annotations

import numpy as np


class CollisionCheck:
    def __init__(self, n_samples: int, n_controls: int, capacity: int = 64) -> None:
        self.n_samples = n_samples  # S + 1
        self.n_controls = n_controls  # K
        # rows [p_x, p_y, 1, |p|^2] per sample, against obstacle columns [-2 c_x, -2 c_y, |c|^2, 1]
        self._feat_robot = np.empty((n_samples, 4, n_controls), dtype=np.float32)  # (S+1, 4, K)
        self._feat_robot[:, 2] = 1.0
        self._alloc(capacity)
        self.kept = np.zeros(0, dtype=np.int64)

    def _alloc(self, capacity: int) -> None:
        self.capacity = capacity
        s1, k = self.n_samples, self.n_controls
        self._sq = np.empty(s1 * capacity * k, dtype=np.float32)  # (S+1, M, K) squared distances
        self._amin = np.empty((s1 - 1) * capacity * k, dtype=np.float32)  # (S, M, K) nearer endpoint
        self._mask = np.empty(s1 * capacity * k, dtype=bool)  # (S+1, M, K)
        self._mask2 = np.empty((s1 - 1) * capacity * k, dtype=bool)  # (S, M, K)

    def run(
        self,
        robot_rel_m: np.ndarray,
        centres_m: np.ndarray,
        radii_m: np.ndarray,
        soft_extra_m: float,
        times_s: np.ndarray,
        extra_m: np.ndarray | None = None,
        extra_rows: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """Times to collision.

        robot_rel_m: (S+1, K, 2) robot positions; centres_m: (M, S+1, 2) obstacle centres, both
        relative to the robot now; radii_m: (M, S+1) combined radii; times_s: (S+1,);
        extra_m: (S+1, K) radius added per sample and control (None: none); extra_rows: (M,) bool, the
        rows it is added to (None: all).
        Returns (ttc_s (K,), soft_ttc_s (K,), n_checked): when a control first comes within
        the radius (inf when never within the horizon; exact when it dips in between two
        samples, else the start of the interval it entered in, so never late), the
        first sample time it comes within radius + soft_extra_m, and how many obstacles
        survived the reach filter.
        """
        k = self.n_controls
        ttc = np.full(k, np.inf)
        soft = np.full(k, np.inf)
        self.kept = np.zeros(0, dtype=np.int64)  # rows that survived the reach filter, last run
        if centres_m.shape[0] == 0:
            return ttc, soft, 0
        robot_x, robot_y = robot_rel_m[..., 0], robot_rel_m[..., 1]  # (S+1, K)
        robot_sq = robot_x * robot_x + robot_y * robot_y
        reach_extra = 0.0 if extra_m is None else float(np.max(extra_m, initial=0.0))
        keep, cdist, cmove, rseg = self._reach_filter(robot_sq, centres_m, radii_m, soft_extra_m + reach_extra)
        self.kept = keep
        m = keep.size
        if m == 0:
            return ttc, soft, 0
        if m > self.capacity:
            self._alloc(max(m, 2 * self.capacity))
        cen = centres_m[keep]  # (m, S+1, 2)
        rad = radii_m[keep]  # (m, S+1)
        ex = ex_seg = None  # (S+1, m, K) and (S, m, K): the extra per sample (interval), row and control
        if reach_extra > 0.0:
            ex, ex_seg = _per_row(np.asarray(extra_m, dtype=np.float64), extra_rows, keep)
        sq = self._sample_distances(robot_x, robot_y, robot_sq, cen, cdist[keep])
        mask, hit_sample, soft_sample = self._sample_hits(sq, rad, soft_extra_m, ex)
        flat = self._candidate_intervals(robot_rel_m, sq, mask, rad, rseg[keep], cmove[keep], ex_seg)
        if flat.size:
            self._exact_interval_hits(flat, robot_rel_m, cen, rad, times_s, ttc, ex_seg)

        # A first hit at sample s entered during (t_{s-1}, t_s]: report the earliest possible time.
        any_hit = hit_sample.any(axis=0)
        entered_after = times_s[np.maximum(np.argmax(hit_sample, axis=0) - 1, 0)]
        ttc = np.where(any_hit, np.minimum(ttc, entered_after), ttc)
        any_soft = soft_sample.any(axis=0)
        soft = np.where(any_soft, times_s[np.argmax(soft_sample, axis=0)], soft)
        return ttc, soft, m

    @staticmethod
    def _reach_filter(
        robot_sq: np.ndarray, centres_m: np.ndarray, radii_m: np.ndarray, soft_extra_m: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The obstacles some control can reach in some interval (an obstacle farther than any control
        can get, in every interval, is dropped): their rows (m,), and for all M obstacles the centre
        distances (M, S+1), the centres' motion per interval (M, S) and the interval radii (M, S)."""
        reach = np.sqrt(robot_sq.max(axis=1))  # (S+1,)
        reach_seg = np.maximum(reach[:-1], reach[1:])  # (S,)
        cdist = np.hypot(centres_m[..., 0], centres_m[..., 1])  # (M, S+1)
        cstep = centres_m[:, 1:] - centres_m[:, :-1]  # (M, S, 2)
        cmove = np.hypot(cstep[..., 0], cstep[..., 1])  # (M, S)
        rseg = np.maximum(radii_m[:, :-1], radii_m[:, 1:])  # (M, S)
        gap = np.minimum(cdist[:, :-1], cdist[:, 1:]) - cmove - rseg - soft_extra_m - reach_seg[None, :]
        return np.flatnonzero(np.any(gap < 0.0, axis=1)), cdist, cmove, rseg

    def _sample_distances(
        self, robot_x: np.ndarray, robot_y: np.ndarray, robot_sq: np.ndarray, cen: np.ndarray, cdist: np.ndarray
    ) -> np.ndarray:
        """Stage 1: squared distances (S+1, m, K) float32 at every sample, one matrix product per sample
        (a view of the reused buffer)."""
        s1, k, m = self.n_samples, self.n_controls, cen.shape[0]
        fr = self._feat_robot
        fr[:, 0] = robot_x
        fr[:, 1] = robot_y
        fr[:, 3] = robot_sq
        fo = np.empty((s1, m, 4), dtype=np.float32)  # (S+1, m, 4)
        fo[..., 0:2] = -2.0 * cen.transpose(1, 0, 2)
        fo[..., 2] = (cdist**2).T
        fo[..., 3] = 1.0
        sq = self._sq[: s1 * m * k].reshape(s1, m, k)
        np.matmul(fo, fr, out=sq)  # (S+1, m, K)
        return sq

    def _sample_hits(
        self, sq: np.ndarray, rad: np.ndarray, soft_extra_m: float, ex: np.ndarray | None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Which controls are within the radius, and within radius + soft_extra_m, at each sample (S+1, K)
        each; also the (S+1, m, K) mask buffer, which holds the soft-zone test afterwards."""
        s1, k, m = self.n_samples, self.n_controls, rad.shape[0]
        mask = self._mask[: s1 * m * k].reshape(s1, m, k)
        np.less(sq, _squared(rad.T, ex), out=mask)
        hit_sample = np.logical_or.reduce(mask, axis=1)  # (S+1, K)
        np.less(sq, _squared(rad.T + soft_extra_m, ex), out=mask)
        soft_sample = np.logical_or.reduce(mask, axis=1)  # (S+1, K)
        return mask, hit_sample, soft_sample

    def _candidate_intervals(
        self, robot_rel_m: np.ndarray, sq: np.ndarray, mask: np.ndarray, rad: np.ndarray, rseg: np.ndarray,
        cmove: np.ndarray, ex: np.ndarray | None,
    ) -> np.ndarray:
        """Intervals whose endpoints are both outside but whose middle may dip inside: flat indices into
        (S, m, K). rseg, cmove (m, S) of the kept obstacles; mask is reused as the candidate buffer."""
        s1, k, m = self.n_samples, self.n_controls, rad.shape[0]
        rstep = robot_rel_m[1:] - robot_rel_m[:-1]  # (S, K, 2)
        chord = np.sqrt((rstep[..., 0] ** 2 + rstep[..., 1] ** 2).max(axis=1))  # (S,) longest robot chord
        rlow = np.minimum(rad[:, :-1], rad[:, 1:])  # (m, S)
        bound = rseg + 0.5 * (cmove + chord[None, :])  # (m, S)
        amin = self._amin[: (s1 - 1) * m * k].reshape(s1 - 1, m, k)
        np.minimum(sq[:-1], sq[1:], out=amin)
        cand = mask[:-1]
        np.less(amin, _squared(bound.T, ex), out=cand)
        outside = self._mask2[: (s1 - 1) * m * k].reshape(s1 - 1, m, k)
        np.greater_equal(amin, _squared(rlow.T, ex), out=outside)
        cand &= outside
        return np.flatnonzero(cand)

    def _exact_interval_hits(
        self, flat: np.ndarray, robot_rel_m: np.ndarray, cen: np.ndarray, rad: np.ndarray, times_s: np.ndarray,
        ttc: np.ndarray, ex: np.ndarray | None,
    ) -> None:
        """Stage 2: the exact minimum inside each candidate interval (float64); lowers ttc (K,) in place to
        the time a control dips inside."""
        k, m = self.n_controls, rad.shape[0]
        si, rest = np.divmod(flat, m * k)
        ji, ki = np.divmod(rest, k)
        p0 = robot_rel_m[si, ki]  # (c, 2)
        c0 = cen[ji, si]
        d0 = p0 - c0
        e = (robot_rel_m[si + 1, ki] - p0) - (cen[ji, si + 1] - c0)
        ee = np.maximum(np.einsum("ij,ij->i", e, e), 1e-12)
        tau = np.clip(-np.einsum("ij,ij->i", d0, e) / ee, 0.0, 1.0)
        dmin = d0 + tau[:, None] * e
        r_hit = np.maximum(rad[ji, si], rad[ji, si + 1])
        if ex is not None:
            r_hit = r_hit + ex[si, ji, ki]
        hit = np.einsum("ij,ij->i", dmin, dmin) < r_hit * r_hit
        if np.any(hit):
            dt_s = times_s[1] - times_s[0]
            np.minimum.at(ttc, ki[hit], times_s[si[hit]] + tau[hit] * dt_s)


def _per_row(
    extra_m: np.ndarray, extra_rows: np.ndarray | None, keep: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The per-control extra (S+1, K) spread over the kept rows: at the samples (S+1, m, K) and, the smaller
    of an interval's two ends, over the intervals (S, m, K). With every row taking it these are read-only
    broadcast views (the usual case: nobody inside the margin), else rows that do not take it read 0."""
    m = keep.size
    seg = np.minimum(extra_m[:-1], extra_m[1:])  # (S, K)
    if extra_rows is None or bool(np.all(np.asarray(extra_rows, dtype=bool)[keep])):
        s1, k = extra_m.shape
        return np.broadcast_to(extra_m[:, None, :], (s1, m, k)), np.broadcast_to(seg[:, None, :], (s1 - 1, m, k))
    rows = np.asarray(extra_rows, dtype=bool)[keep][None, :, None]  # (1, m, 1)
    return extra_m[:, None, :] * rows, seg[:, None, :] * rows


def _squared(radii_t: np.ndarray, ex: np.ndarray | None) -> np.ndarray:
    """Squared radii against the (S', m, K) distances: radii_t (S', m) alone as (S', m, 1), or plus the
    extra ex (S', m, K) as (S', m, K); float32 like the distances."""
    if ex is None:
        return (radii_t * radii_t).astype(np.float32)[:, :, None]
    r = radii_t[:, :, None] + ex
    return (r * r).astype(np.float32)


def path_clearance_m(path_rel_m: np.ndarray, centres_m: np.ndarray, contact_m: np.ndarray) -> float:
    """Smallest centre distance minus contact distance along one path (exact per interval).

    path_rel_m: (S+1, 2); centres_m: (M, S+1, 2); contact_m: (M,). inf when M == 0.
    """
    if centres_m.shape[0] == 0:
        return float("inf")
    d0 = path_rel_m[None, :-1] - centres_m[:, :-1]  # (M, S, 2)
    e = (path_rel_m[None, 1:] - path_rel_m[None, :-1]) - (centres_m[:, 1:] - centres_m[:, :-1])
    ee = np.maximum(np.sum(e * e, axis=2), 1e-12)
    tau = np.clip(-np.sum(d0 * e, axis=2) / ee, 0.0, 1.0)[..., None]
    closest = d0 + tau * e  # (M, S, 2)
    dist = np.hypot(closest[..., 0], closest[..., 1])  # (M, S)
    return float(np.min(dist - contact_m[:, None]))
