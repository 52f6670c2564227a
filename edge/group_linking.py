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
    pos_m = np.asarray(pos_m, dtype=np.float64)
    labels = np.asarray(labels)
    n = pos_m.shape[0]
    if pos_m.shape != (n, 2) or labels.shape != (n,):
        raise ValueError(f"positions must be (n, 2) and labels (n,), got {pos_m.shape} and {labels.shape}")
    if not np.all(np.isfinite(pos_m)):
        raise ValueError("positions must be finite to link groups")
    parent = np.arange(n)
    if n > 1:
        dist = np.linalg.norm(pos_m[:, None, :] - pos_m[None, :, :], axis=-1)  # (n, n)
        same = (labels[:, None] == labels[None, :]) & (labels[:, None] >= 0)
        near = dist <= link_m
        if vel_mps is not None and np.isfinite(link_dv_mps):
            vel_mps = np.asarray(vel_mps, dtype=np.float64)
            if vel_mps.shape != (n, 2) or not np.all(np.isfinite(vel_mps)):
                raise ValueError(f"velocities must be finite and (n, 2), got {vel_mps.shape}")
            near &= np.linalg.norm(vel_mps[:, None, :] - vel_mps[None, :, :], axis=-1) <= link_dv_mps
        ii, jj = np.nonzero(np.triu(same & near, k=1))
        for i, j in zip(ii.tolist(), jj.tolist(), strict=True):
            ri, rj = i, j
            while parent[ri] != ri:
                ri = parent[ri]
            while parent[rj] != rj:
                rj = parent[rj]
            if ri != rj:
                parent[max(ri, rj)] = min(ri, rj)
        for i in range(n):  # flatten to roots
            r = i
            while parent[r] != r:
                r = parent[r]
            parent[i] = r
    _, entity = np.unique(parent, return_inverse=True)
    return entity.astype(np.int64)
