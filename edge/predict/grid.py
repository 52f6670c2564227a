"""Frames and the sparse neighbour grid of the edge predictors (NumPy only, float64 geometry).

Mirrors `training.models.backbone` (heading_frames, grid_cells, pool_grid) in
float64: the network itself runs in float32, but the geometry that decides
which cell a neighbour falls into is computed once, exactly, here.

The social grid of agent i at encoder step t has G x G cells of `cell_m`
metres centred on i in i's heading frame. Instead of the dense
(n, cells, features) tensor (about 2.5 neighbours per person in dense ETH/UCY
frames, so > 90 % zeros) the grid is kept as the list of in-range triples
(t, i, j, cell), sorted by (t, i), built for all steps at once:

    1. candidate pairs: the bounding boxes of the two tracks (over all steps) come within a
       cell corner's distance; one (n, n) test instead of one per step;
    2. exact float64 rotation into i's frame and cell binning of the candidates at every step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


def heading_rotations(obs_m: np.ndarray, min_disp_m: float) -> np.ndarray:
    """(n, obs_len, 2) float64 positions -> (n, 2, 2) float64 rotations world -> agent frame.

    The heading is the last observed displacement; when it is shorter than `min_disp_m` the
    whole observed displacement; when that is too, the identity.
    """
    last = obs_m[:, -1] - obs_m[:, -2]  # (n, 2)
    whole = obs_m[:, -1] - obs_m[:, 0]  # (n, 2)
    last_norm = np.sqrt(last[:, 0] * last[:, 0] + last[:, 1] * last[:, 1])  # (n,)
    d = np.where((last_norm >= min_disp_m)[:, None], last, whole)  # (n, 2)
    norm = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])  # (n,)
    ok = norm >= min_disp_m
    safe = np.maximum(norm, 1e-9)
    cos = np.where(ok, d[:, 0] / safe, 1.0)
    sin = np.where(ok, d[:, 1] / safe, 0.0)
    rot = np.empty((obs_m.shape[0], 2, 2))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = cos, sin, -sin, cos
    return rot


@dataclass(frozen=True)
class GridPairs:
    """In-range (step, i, j, cell) triples of one scene, sorted by (step, i)."""

    step_start: np.ndarray  # (n_steps + 1,) int64: triples of step t are [step_start[t], step_start[t+1])
    step: np.ndarray  # (P,) int64 the step of each triple
    i: np.ndarray  # (P,) int64 the agent whose grid it is
    j: np.ndarray  # (P,) int64 the neighbour
    cell: np.ndarray  # (P,) int64 row-major (local x bin, local y bin)
    motion: np.ndarray  # (P, 5) float64 (x / cell_m, y / cell_m, vx / disp_scale, vy / disp_scale, 1)

    @property
    def n_pairs(self) -> int:
        return int(self.i.shape[0])


def grid_pairs(pos_m: np.ndarray, vel_m: np.ndarray, rot: np.ndarray, grid_size: int, cell_m: float,
               disp_scale_m: float) -> GridPairs:
    """Every neighbour inside every agent's grid at every step.

    pos_m: (n_steps, n, 2) world positions at each encoder step; vel_m: (n_steps, n, 2) the world
    displacement of that step (the neighbour's motion feature); rot: (n, 2, 2) world -> agent frames.
    """
    n_steps, n, _ = pos_m.shape
    half = grid_size / 2.0
    reach_m = half * cell_m * math.sqrt(2.0) * (1.0 + 1e-9) + 1e-9  # a cell corner's distance, a little more
    # 1. pairs whose track boxes (over all steps) come within reach: (n, n) once, not per step
    lo, hi = pos_m.min(axis=0), pos_m.max(axis=0)  # (n, 2)
    gap_x = np.maximum(lo[None, :, 0] - hi[:, None, 0], lo[:, None, 0] - hi[None, :, 0])  # (n, n)
    near = gap_x <= reach_m
    gap_y = np.maximum(lo[None, :, 1] - hi[:, None, 1], lo[:, None, 1] - hi[None, :, 1])
    near &= gap_y <= reach_m
    np.fill_diagonal(near, False)
    pi, pj = np.nonzero(near)  # (Q,) ordered candidate pairs, sorted by (i, j)
    # 2. exact float64 cell of every candidate at every step: (n_steps, Q), flattened step-major
    offx = pos_m[:, pj, 0] - pos_m[:, pi, 0]  # (n_steps, Q)
    offy = pos_m[:, pj, 1] - pos_m[:, pi, 1]
    cos, sin = rot[pi, 0, 0], rot[pi, 0, 1]  # (Q,): rows (cos, sin), (-sin, cos)
    lx = cos * offx + sin * offy
    ly = -sin * offx + cos * offy
    bx = np.floor(lx / cell_m + half)
    by = np.floor(ly / cell_m + half)
    inside = (bx >= 0) & (bx < grid_size) & (by >= 0) & (by < grid_size)
    flat = np.flatnonzero(inside)  # sorted by (t, i, j)
    t, q = np.divmod(flat, max(pi.shape[0], 1))
    i, j = pi[q], pj[q]
    cell = (bx.ravel()[flat] * grid_size + by.ravel()[flat]).astype(np.int64)
    lx, ly = lx.ravel()[flat], ly.ravel()[flat]
    cos, sin = cos[q], sin[q]
    vx, vy = vel_m[t, j, 0], vel_m[t, j, 1]
    motion = np.empty((t.shape[0], 5))
    motion[:, 0] = lx / cell_m
    motion[:, 1] = ly / cell_m
    motion[:, 2] = (cos * vx + sin * vy) / disp_scale_m
    motion[:, 3] = (-sin * vx + cos * vy) / disp_scale_m
    motion[:, 4] = 1.0
    step_start = np.searchsorted(t, np.arange(n_steps + 1)).astype(np.int64)
    return GridPairs(step_start, t.astype(np.int64), i.astype(np.int64), j.astype(np.int64), cell, motion)


def dense_grid(pairs: GridPairs, h_steps: np.ndarray, grid_size: int) -> np.ndarray:
    """Reference only (tests): the dense social grid the PyTorch model builds.

    h_steps: (n_steps, n, H) the hidden state each step pools. Returns (n_steps, n, cells, H + 5).
    """
    n_steps, n, hidden = h_steps.shape
    cells = grid_size * grid_size
    grid = np.zeros((n_steps, n, cells, hidden + 5))
    for t in range(n_steps):
        for p in range(int(pairs.step_start[t]), int(pairs.step_start[t + 1])):
            i, j, c = pairs.i[p], pairs.j[p], pairs.cell[p]
            grid[t, i, c, :hidden] += h_steps[t, j]
            grid[t, i, c, hidden:] += pairs.motion[p]
    return grid
