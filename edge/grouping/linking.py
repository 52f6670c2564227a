"""Turn time-free group labels into groups at one instant.

Group labels (groups.txt, or a detector's labels) carry no time: members of one
label can be 15 m apart at some moment. At a given instant a group entity is a
set of same-label members connected by links of at most `link_m` (single-
linkage), so one label may give several entities. Used by SG-LSTM training and
inference (entities at the last observed step), the GVO obstacles and the
group-split metric: one definition for all of them.
"""

from __future__ import annotations

import numpy as np

DEFAULT_LINK_M = 2.5


def link_groups(pos_m: np.ndarray, labels: np.ndarray, link_m: float = DEFAULT_LINK_M,
                vel_mps: np.ndarray | None = None, link_dv_mps: float = np.inf) -> np.ndarray:
    """Entity index per pedestrian.

    pos_m: (n, 2) positions at one instant; labels: (n,) int group label, -1 = no group.
    vel_mps: optional (n, 2) velocities; with it, two members link only when their
    velocities differ by at most `link_dv_mps` too (they move together now).
    Returns (n,) int64 entity ids 0..n_entities-1, numbered by first member, so a
    pedestrian alone (or with no same-label member within reach) is its own entity.
    """
    return number_by_first(link_roots(pos_m, labels, link_m, vel_mps, link_dv_mps))


def link_roots(pos_m: np.ndarray, labels: np.ndarray, link_m: float = DEFAULT_LINK_M,
               vel_mps: np.ndarray | None = None, link_dv_mps: float = np.inf) -> np.ndarray:
    """(n,) int64: each pedestrian's first (lowest-index) member of its linked part (see `link_groups`).

    Positions, and velocities when the velocity test is on, are checked whatever n (a malformed input is
    refused even when there is nobody to link)."""
    pos_m = np.asarray(pos_m, dtype=np.float64)
    labels = np.asarray(labels)
    n = pos_m.shape[0]
    if pos_m.shape != (n, 2) or labels.shape != (n,):
        raise ValueError(f"positions must be (n, 2) and labels (n,), got {pos_m.shape} and {labels.shape}")
    if not np.all(np.isfinite(pos_m)):
        raise ValueError("positions must be finite to link groups")
    check_vel = vel_mps is not None and np.isfinite(link_dv_mps)
    if check_vel:
        vel_mps = np.asarray(vel_mps, dtype=np.float64)
        if vel_mps.shape != (n, 2) or not np.all(np.isfinite(vel_mps)):
            raise ValueError(f"velocities must be finite and (n, 2), got {vel_mps.shape}")
    root = np.arange(n, dtype=np.int64)
    if n < 2:
        return root
    # candidate links: same-label pairs (i < j); then the distance (and velocity) test on those alone
    ii, jj = np.nonzero((labels[:, None] == labels[None, :]) & (labels[:, None] >= 0))
    keep = ii < jj
    ii, jj = ii[keep], jj[keep]
    keep = _distance(pos_m[ii], pos_m[jj]) <= link_m
    if check_vel:
        keep &= _distance(vel_mps[ii], vel_mps[jj]) <= link_dv_mps
    ii, jj = ii[keep], jj[keep]
    # single linkage: both ends of every link take the smaller root until nothing changes; after k rounds a
    # pedestrian holds the lowest index within k links, so this ends at its part's first member (rounds =
    # the longest chain in a group, 1-3 for real groups; no Python loop over pairs)
    while ii.size:
        low = np.minimum(root[ii], root[jj])
        nxt = root.copy()
        np.minimum.at(nxt, ii, low)
        np.minimum.at(nxt, jj, low)
        if not (nxt < root).any():  # roots only ever decrease
            break
        root = nxt
    return root


def number_by_first(root: np.ndarray) -> np.ndarray:
    """Roots (each index's first member, root[i] <= i) -> ids 0..k-1 numbered by first member."""
    first = root == np.arange(root.shape[0])
    rank = np.cumsum(first, dtype=np.int64)
    rank -= 1
    return rank[root]


def _distance(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise Euclidean distance of (k, 2) arrays, rounded as np.linalg.norm(a - b, axis=-1)."""
    d = a - b
    return np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
