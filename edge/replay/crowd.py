"""Crowd replays: the real ETH/UCY scenes on a regular 0.4 s grid, the crossings drawn through them, and
the episode rules every crowd loop scores by (the car-model bench and the MuJoCo sim alike).

NumPy only (no torch, no mujoco): the sim, training and a bare install all read it.

Replay. A raw scene (obsmat at 0.4 s, `edge.replay.ethucy.load_raw_scene`) is put on a regular 0.4 s
grid (frames with nobody annotated become empty steps). Pedestrians are present from their first to
their last annotation. They do not react to the robot.

Episodes, per scene (`select_episodes`): start instants at the busiest periods (most people present
over the next 12 s, starts >= 4 s apart), crossings 10-15 m long through the middle of that crowd,
across its main direction of flow (+-30 deg), from a start no pedestrian is within 1.5 m of (first
1.2 s) to a goal nobody stands on (someone within 1.0 m for at most 10% of the time allowed: a goal
inside a standing group is no crossing); seeded and deterministic.

Rules shared by the loops that score episodes: a robot "moves" above MOVING_MPS; a collision is at
fault only with a pedestrian visible for at least AT_FAULT_VISIBLE_S; a robot-caused group split is
the robot's centre crossing the segment joining two members of one labelled group that are both
present, in one linked part (links <= 2.5 m at that instant) and at most SPLIT_PAIR_MAX_M apart
(`split_crossings`, one count per group part and step). HELD_OUT_SPLIT names, per scene, the
leave-one-out split whose test set holds it (the model a loop over that scene must use).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.grouping.linking import DEFAULT_LINK_M, link_groups
from edge.replay.ethucy import RAW_DT_S, load_raw_scene

SCENES: tuple[str, ...] = ("eth", "hotel", "zara01", "zara02", "students03")
MOVING_MPS = 0.05
AT_FAULT_VISIBLE_S = 0.8
SPLIT_PAIR_MAX_M = 3.0
START_CLEAR_M = 1.5  # nobody this close to the start during the first 1.2 s
GOAL_CLEAR_M = 1.0  # a goal counts as occupied while someone is this close ...
GOAL_OCCUPIED_MAX = 0.1  # ... and may be so for at most this fraction of the time allowed

# scene -> the leave-one-out split it is held out in (its test set)
HELD_OUT_SPLIT: dict[str, str] = {
    "eth": "eth",
    "hotel": "hotel",
    "zara01": "zara1",
    "zara02": "zara2",
    "students03": "univ",
}


@dataclass(frozen=True)
class Replay:
    """One scene's tracks on a regular 0.4 s grid."""

    scene: str
    dt_s: float
    positions_m: np.ndarray  # (n_steps, n_peds, 2) float64, NaN where absent
    ped_ids: np.ndarray  # (n_peds,) int64
    labels: np.ndarray  # (n_peds,) group label, -1 when ungrouped
    first_step: np.ndarray  # (n_peds,) first annotated step

    @property
    def n_steps(self) -> int:
        return int(self.positions_m.shape[0])

    @property
    def present(self) -> np.ndarray:  # (n_steps, n_peds) bool
        return ~np.isnan(self.positions_m[..., 0])


def load_replay(scene: str, root: Path | None = None) -> Replay:
    table = load_raw_scene(scene, root)
    frames = table.frames
    step = float(np.min(np.diff(frames)))
    # Steps between annotated frames; a gap whose length is no multiple of the
    # step (eth, twice) is rounded, which is exact as long as nobody spans it.
    gaps = np.rint(np.diff(frames) / step).astype(np.int64)
    index = np.concatenate([[0], np.cumsum(gaps)])  # (n_frames,)
    pos = np.full((int(index[-1]) + 1, table.ped_ids.size, 2), np.nan)
    pos[index] = table.positions_m
    present = ~np.isnan(pos[..., 0])
    first = np.argmax(present, axis=0)
    return Replay(scene, RAW_DT_S, pos, table.ped_ids.astype(np.int64), table.labels(), first)


@dataclass(frozen=True)
class Episode:
    scene: str
    index: int
    start_step: int  # replay step of the robot's start (an observation instant)
    start_m: tuple[float, float]
    goal_m: tuple[float, float]

    @property
    def length_m(self) -> float:
        return math.dist(self.start_m, self.goal_m)


def select_episodes(
    replay: Replay, n: int, seed: int, speed_max_mps: float, time_limit_factor: float, length_m=(10.0, 15.0)
) -> list[Episode]:
    """n crossings through the busiest periods of one scene (deterministic for a seed)."""
    rng = np.random.default_rng([seed, SCENES.index(replay.scene) if replay.scene in SCENES else 99])
    present = replay.present
    window = 30  # 12 s
    need = int(math.ceil(time_limit_factor * length_m[1] / speed_max_mps / replay.dt_s)) + 1
    last = replay.n_steps - max(window, need)
    if last <= 0:
        raise ValueError(f"{replay.scene}: replay of {replay.n_steps} steps is too short for an episode")
    count = present.sum(axis=1).astype(np.float64)  # (n_steps,)
    busy = np.convolve(count, np.ones(window) / window, mode="full")[window - 1 :][: last]  # mean over [k, k+window)
    order = np.argsort(-busy, kind="stable")
    starts: list[int] = []
    min_sep = 10  # 4 s
    for sep in (min_sep, min_sep // 2, 1):
        for k in order.tolist():
            if len(starts) == n:
                break
            if all(abs(k - s) >= sep for s in starts):
                starts.append(k)
        if len(starts) == n:
            break
    episodes = []
    for i, k in enumerate(sorted(starts)):
        episodes.append(_episode_geometry(replay, i, k, window, need, rng, length_m))
    return episodes


def _episode_geometry(replay: Replay, index: int, k: int, window: int, need: int, rng, length_m) -> Episode:
    pos = replay.positions_m[k : k + window]  # (window, n_peds, 2)
    pts = pos[~np.isnan(pos[..., 0])]
    centre = np.median(pts, axis=0)
    step = pos[1:] - pos[:-1]
    step = step[~np.isnan(step[..., 0])]  # (n, 2) per-step displacements
    if step.shape[0] >= 2 and np.any(step):
        _, _, vt = np.linalg.svd(step, full_matrices=False)  # main axis of motion, either way along it
        flow = vt[0]
    else:
        flow = np.array([1.0, 0.0])
    during = replay.positions_m[k : k + need]  # (need, n_peds, 2) the whole time allowed
    best = None
    for _ in range(200):
        angle = math.atan2(flow[1], flow[0]) + rng.choice([-1.0, 1.0]) * math.pi / 2 + rng.uniform(-1, 1) * math.pi / 6
        direction = np.array([math.cos(angle), math.sin(angle)])
        length = rng.uniform(*length_m)
        offset = rng.uniform(-1.0, 1.0) * np.array([-direction[1], direction[0]])
        start = centre + offset - 0.5 * length * direction
        goal = start + length * direction
        near = pos[:3] - start  # the first 1.2 s
        start_clear_m = np.nanmin(np.hypot(near[..., 0], near[..., 1]), initial=np.inf)
        at_goal = during - goal
        goal_dist = np.hypot(at_goal[..., 0], at_goal[..., 1])  # (need, n_peds)
        occupied = float(np.mean(np.nanmin(np.where(np.isnan(goal_dist), np.inf, goal_dist), axis=1) < GOAL_CLEAR_M))
        score = (start_clear_m >= START_CLEAR_M, -occupied, start_clear_m)
        if best is None or score > best[0]:
            best = (score, start, goal)
        if start_clear_m >= START_CLEAR_M and occupied <= GOAL_OCCUPIED_MAX:
            break
    _, start, goal = best
    return Episode(replay.scene, index, k, (float(start[0]), float(start[1])), (float(goal[0]), float(goal[1])))


def split_crossings(replay: Replay, pos0: np.ndarray, pos1: np.ndarray, r0, r1) -> int:
    """Group parts whose member segment the robot's centre crossed during this step."""
    lab = replay.labels
    both = ~np.isnan(pos0[:, 0]) & ~np.isnan(pos1[:, 0]) & (lab >= 0)
    idx = np.flatnonzero(both)
    if idx.size < 2:
        return 0
    part = link_groups(pos1[idx], lab[idx], DEFAULT_LINK_M)
    ii, jj = np.triu_indices(idx.size, k=1)
    same = part[ii] == part[jj]
    ii, jj = ii[same], jj[same]
    if ii.size == 0:
        return 0
    a0, b0, a1, b1 = pos0[idx[ii]], pos0[idx[jj]], pos1[idx[ii]], pos1[idx[jj]]  # (n_pairs, 2) each
    close = np.hypot(b1[:, 0] - a1[:, 0], b1[:, 1] - a1[:, 1]) <= SPLIT_PAIR_MAX_M
    side0 = _cross(b0 - a0, r0 - a0)  # which side of the member line the robot is on
    side1 = _cross(b1 - a1, r1 - a1)
    flip = np.flatnonzero(close & (side0 * side1 < 0.0))
    if flip.size == 0:
        return 0
    lam = (side0[flip] / (side0[flip] - side1[flip]))[:, None]  # (n_flip, 1) instant of the crossing
    a = a0[flip] + lam * (a1[flip] - a0[flip])
    b = b0[flip] + lam * (b1[flip] - b0[flip])
    r = r0 + lam * (r1 - r0)
    ab = b - a
    u = np.sum((r - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    crossed = flip[(u >= 0.0) & (u <= 1.0)]
    return int(np.unique(part[ii[crossed]]).size)


def _cross(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z of the 2-D cross product, row-wise: (n, 2) x (n, 2) -> (n,)."""
    return u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
