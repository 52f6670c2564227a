"""Optimal one-to-one assignment under a gate: who (row) takes which (column) at least total cost.

    rows, cols = assign(cost, allowed)    # cost (n, m) float, allowed (n, m) bool
    rows, cols = assign(cost, allowed, warm_start=True)   # faster on many rows; see below

Returns the matched pairs (each row and each column at most once) that maximise the number of allowed
pairs matched and, among those, minimise the summed cost; pairs that are not allowed are never
returned. Rows are sorted ascending.

Method: the shortest-augmenting-path Hungarian algorithm with row and column potentials (Kuhn-Munkres
in the Jonker-Volgenant form, O(n^2 m)), the inner scan over columns vectorised. With
`warm_start=True` it starts from each row's cheapest column where no other row wants it, and only the
remaining rows are augmented (in tracking, the few in real conflict): the same optimum, but where
several assignments tie exactly it may return another of them than the cold start (which adds the
rows in order); callers whose costs are built to tie (edge.perception.tracker's member matching) keep the default.
Not-allowed pairs cost a penalty larger than any sum of allowed costs, so a solution with fewer allowed
matches always costs more. Before that, the easy part is taken directly: a row whose only allowed
column allows only that row is matched without search (in tracking with a sensible gate that is most
of them), and only the rows and columns left in conflict go through the Hungarian solve. NumPy only.
"""

from __future__ import annotations

import numpy as np


class AssignmentError(ValueError):
    """Bad cost or gate matrix; the message names what is wrong."""


def assign(
    cost: np.ndarray, allowed: np.ndarray | None = None, *, warm_start: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) int64 arrays of the optimal matched pairs; see the module docstring."""
    cost = np.asarray(cost, dtype=np.float64)
    if cost.ndim != 2:
        raise AssignmentError(f"cost must be a 2-D (rows, cols) matrix, got shape {cost.shape}")
    if allowed is None:
        allowed = np.ones(cost.shape, dtype=bool)
    allowed = np.asarray(allowed, dtype=bool)
    if allowed.shape != cost.shape:
        raise AssignmentError(f"allowed must match cost's shape {cost.shape}, got {allowed.shape}")
    if not np.all(np.isfinite(cost[allowed])):
        raise AssignmentError("cost must be finite wherever the pair is allowed")
    empty = np.zeros(0, dtype=np.int64)
    if not np.any(allowed):
        return empty, empty
    row_deg = allowed.sum(axis=1)  # (n,)
    col_deg = allowed.sum(axis=0)  # (m,)
    only_col = np.argmax(allowed, axis=1)  # (n,) the first allowed column of each row
    easy = (row_deg == 1) & (col_deg[only_col] == 1)  # (n,) an isolated allowed pair
    easy_rows = np.flatnonzero(easy)
    easy_cols = only_col[easy_rows]
    hard_rows = np.flatnonzero(~easy & (row_deg > 0))
    if hard_rows.size == 0:
        return easy_rows.astype(np.int64), easy_cols.astype(np.int64)
    taken = np.zeros(cost.shape[1], dtype=bool)
    taken[easy_cols] = True
    hard_cols = np.flatnonzero(~taken & (col_deg > 0))
    sub_allowed = allowed[np.ix_(hard_rows, hard_cols)]
    sub_cost = cost[np.ix_(hard_rows, hard_cols)]
    r, c = _hungarian_gated(sub_cost, sub_allowed, warm_start)
    rows = np.concatenate([easy_rows, hard_rows[r]])
    cols = np.concatenate([easy_cols, hard_cols[c]])
    order = np.argsort(rows, kind="stable")
    return rows[order].astype(np.int64), cols[order].astype(np.int64)


def _hungarian_gated(cost: np.ndarray, allowed: np.ndarray, warm_start: bool) -> tuple[np.ndarray, np.ndarray]:
    """Dense solve with a penalty on not-allowed pairs, which are then removed."""
    finite = cost[allowed]
    span = float(finite.max() - finite.min()) if finite.size else 0.0
    base = float(finite.min()) if finite.size else 0.0
    # Shift allowed costs to >= 0; a penalty above the largest possible sum of them.
    shifted = np.where(allowed, cost - base, 0.0)
    penalty = (span + 1.0) * (min(cost.shape) + 1)
    dense = np.where(allowed, shifted, penalty)
    transpose = dense.shape[0] > dense.shape[1]
    if transpose:
        dense = dense.T
    r, c = hungarian(dense, warm_start=warm_start)
    if transpose:
        r, c = c, r
    ok = allowed[r, c]
    return r[ok], c[ok]


def hungarian(cost: np.ndarray, *, warm_start: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-cost assignment of every row of a dense (n, m) cost matrix, n <= m, all entries finite.

    Returns (rows, cols): rows 0..n-1 ascending and the column given to each. `warm_start`: see the
    module docstring.
    """
    a = np.asarray(cost, dtype=np.float64)
    n, m = a.shape
    if n > m:
        raise AssignmentError(f"hungarian needs rows <= cols, got {n} x {m} (transpose it)")
    if not np.all(np.isfinite(a)):
        raise AssignmentError("hungarian needs a finite cost matrix")
    u = np.zeros(n + 1)  # row potentials, 1-based; index 0 is the virtual row
    v = np.zeros(m + 1)  # column potentials, 1-based; column 0 is the virtual start
    owner = np.zeros(m + 1, dtype=np.int64)  # owner[j]: row (1-based) holding column j, 0 = free
    way = np.zeros(m + 1, dtype=np.int64)  # previous column on the shortest path
    padded = np.zeros((n + 1, m + 1))
    padded[1:, 1:] = a
    todo = np.arange(1, n + 1)
    if warm_start:
        # u = each row's minimum and v = 0 keep every reduced cost >= 0, and a column that is the
        # cheapest of exactly one row goes to that row (a tight pair): a valid state of the
        # shortest-augmenting-path loop below, which then only adds the other rows.
        u[1:] = a.min(axis=1)
        cheapest = np.argmin(a, axis=1)  # (n,)
        lone = np.bincount(cheapest, minlength=m)[cheapest] == 1  # (n,)
        owner[cheapest[lone] + 1] = np.flatnonzero(lone) + 1
        todo = np.flatnonzero(~lone) + 1
    for i in todo.tolist():
        owner[0] = i
        j0 = 0
        min_to = np.full(m + 1, np.inf)  # (m + 1,) shortest reduced distance to each column
        used = np.zeros(m + 1, dtype=bool)
        while True:
            used[j0] = True
            i0 = owner[j0]
            free = ~used
            free[0] = False
            reduced = padded[i0] - u[i0] - v  # (m + 1,)
            better = free & (reduced < min_to)
            min_to[better] = reduced[better]
            way[better] = j0
            candidates = np.where(free, min_to, np.inf)
            j1 = int(np.argmin(candidates))
            delta = candidates[j1]
            u[owner[used]] += delta
            v[used] -= delta
            min_to[free] -= delta
            j0 = j1
            if owner[j0] == 0:
                break
        while j0:  # flip the alternating path back to the start
            j1 = way[j0]
            owner[j0] = owner[j1]
            j0 = j1
    cols = np.flatnonzero(owner[1:] > 0)  # 0-based columns that got a row
    rows = owner[1:][cols] - 1
    order = np.argsort(rows)
    return rows[order].astype(np.int64), cols[order].astype(np.int64)


def nearest_pairs(dist: np.ndarray, within: float) -> tuple[np.ndarray, np.ndarray]:
    """Greedy matching: the nearest pair first, each row and column once, none farther than `within`.
    dist (n, m); returns (rows, cols) int64 in the order taken. Cheaper than `assign` and not optimal:
    for pairing detections of one person seen twice, where the nearest pair is the right one."""
    dist = np.asarray(dist, dtype=np.float64)
    rows, cols = [], []
    if dist.size:
        used_r = np.zeros(dist.shape[0], dtype=bool)
        used_c = np.zeros(dist.shape[1], dtype=bool)
        for flat in np.argsort(dist, axis=None, kind="stable").tolist():
            i, j = divmod(flat, dist.shape[1])
            if dist[i, j] > within:
                break
            if not (used_r[i] or used_c[j]):
                used_r[i] = used_c[j] = True
                rows.append(i)
                cols.append(j)
    return np.array(rows, dtype=np.int64), np.array(cols, dtype=np.int64)
