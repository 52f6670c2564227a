"""Crowd replays for the GVO bench: real ETH/UCY tracks, a car-model robot, and the metrics.

NumPy only (no torch, no mujoco), so the bench runs on a bare install.

Replay. A raw scene (obsmat at 0.4 s, `training.data.load_raw_scene`) is put
on a regular 0.4 s grid (frames with nobody annotated become empty steps).
Pedestrians are interpolated linearly between annotations for the 0.1 s sim
step and are present from their first to their last annotation. They do not
react to the robot.

Perception. A tracker on the robot reports at its own rate
(`observation_hz`, default 10 Hz, every sim step; 2.5 Hz reproduces the
annotation rate): every pedestrian within `sense_range_m` at their true
(interpolated) position now, with a history resampled 0.4 s apart for the
predictor (up to obs_len rows, only as far back as the track exists),
stamped with the observation time; between observations the controller plans
from the stale ones and extrapolates them itself. DESIGN's tracker runs at
the camera rate, so a fresh position every control step is what a real
tracker gives; the annotations' 2.5 Hz is a property of the data, not of a
tracker. Groups: labelled members present at that instant are linked within
2.5 m (`edge.group_linking`), and each linked part of two or more becomes ONE
group entity (centroid history over the rows all its members have, radius
covering every member, member offsets for the hull footprint).

Robot. The car model of `edge.gvo_kinematics` (speed, braking 2 m/s^2 and
steering-rate limits), the same one the planner rolls out; one controller
step per 0.1 s sim step.

Metrics, per episode:
- success: the robot's centre comes within goal_radius_m of the goal before
  time_limit_factor x the straight-line time at top speed, with no at-fault
  collision;
- collision: centre distance below robot radius + person radius (checked as
  the exact minimum over each sim step, both moving linearly), counted once
  per pedestrian per episode and classified at its first contact: at fault
  when the robot moves (> 0.05 m/s) toward the pedestrian (robot velocity .
  direction to the pedestrian > 0) and the pedestrian has been visible (since
  its first annotation) for at least 0.8 s; everything else is "other";
- robot-caused group split: while the robot moves (> 0.05 m/s) its centre
  crosses the segment joining two members of one labelled group that are both
  present, in one linked part (links <= 2.5 m at that instant) and at most
  3 m apart; one count per group part and sim step;
- min distance: the smallest robot-pedestrian centre distance;
- time ratio (successes): time to goal / (straight-line distance / v_max);
- controller step wall time (perf_counter_ns) and entity count per step.

Episodes: per scene, start instants at the busiest periods (most people
present over the next 12 s, starts >= 4 s apart), crossings 10-15 m long
through the middle of that crowd, across its main direction of flow
(+-30 deg), from a start no pedestrian is within 1.5 m of (first 1.2 s) to a
goal nobody stands on (someone within 1.0 m for at most 10% of the time
allowed: a goal inside a standing group is no crossing); seeded and
deterministic.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edge.entities import PERSON_RADIUS_M, Entity, group_entity
from edge.group_linking import DEFAULT_LINK_M, link_groups
from edge.gvo import Controller
from edge.gvo_kinematics import RobotState, car_step
from training.data import RAW_DT_S, load_raw_scene

SCENES: tuple[str, ...] = ("eth", "hotel", "zara01", "zara02", "students03")
SIM_DT_S = 0.1
SUBSTEPS_PER_OBS = 4  # 0.4 s annotations / 0.1 s sim step
MOVING_MPS = 0.05
AT_FAULT_VISIBLE_S = 0.8
SPLIT_PAIR_MAX_M = 3.0
GROUP_ID_BASE = 1_000_000  # group entity ids: GROUP_ID_BASE + smallest member id
START_CLEAR_M = 1.5  # nobody this close to the start during the first 1.2 s
GOAL_CLEAR_M = 1.0  # a goal counts as occupied while someone is this close ...
GOAL_OCCUPIED_MAX = 0.1  # ... and may be so for at most this fraction of the time allowed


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


@dataclass(frozen=True)
class RunConfig:
    """Bench settings that are not the controller's."""

    goal_radius_m: float = 0.5
    time_limit_factor: float = 3.0
    sense_range_m: float = 10.0
    obs_len: int = 8  # rows of history handed to the tracker's entities (>= the predictor's)
    observation_hz: float = 10.0  # tracker output rate: 10 (every sim step) down to 2.5 (the annotations)

    def __post_init__(self) -> None:
        for name in ("goal_radius_m", "time_limit_factor", "sense_range_m", "observation_hz"):
            value = getattr(self, name)
            if not isinstance(value, int | float) or not math.isfinite(value) or value <= 0:
                raise ValueError(f"RunConfig.{name} must be a finite number > 0, got {value!r}")
        if not 1.0 / (SIM_DT_S * SUBSTEPS_PER_OBS) <= self.observation_hz <= 1.0 / SIM_DT_S:
            raise ValueError(f"RunConfig.observation_hz must be within 2.5 and 10 Hz, got {self.observation_hz}")
        if isinstance(self.obs_len, bool) or not isinstance(self.obs_len, int) or self.obs_len < 2:
            raise ValueError(f"RunConfig.obs_len must be an int >= 2, got {self.obs_len!r}")


@dataclass
class EpisodeResult:
    scene: str
    index: int
    success: bool
    reached: bool
    time_s: float
    straight_s: float
    at_fault: int
    other: int
    splits: int
    min_distance_m: float
    blocked_steps: int  # steps where no control cleared the full margins (tight, fallback, group_hold)
    step_ns: list[int] = field(default_factory=list)
    n_entities: list[int] = field(default_factory=list)
    events: list[str] = field(default_factory=list)  # one line per collision or split, for --verbose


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


def _histories(replay: Replay, k: int, frac: float, idx: np.ndarray, obs_len: int) -> list[np.ndarray]:
    """Each pedestrian's contiguous history ending at step k + frac, rows 0.4 s apart (<= obs_len)."""
    rows = [_interp(replay, k - j, frac)[idx] for j in range(min(obs_len, k + 1))][::-1]
    window = np.stack(rows)  # (rows, n, 2), oldest first
    ok = ~np.isnan(window[..., 0])  # (rows, n)
    run = np.cumprod(ok[::-1], axis=0).sum(axis=0)  # (n,) rows present, counted from the newest
    return [window[window.shape[0] - r :, j] for j, r in enumerate(run.tolist())]


def observe(replay: Replay, k: int, frac: float, robot_xy: np.ndarray, config: RunConfig) -> list[Entity]:
    """Entities a tracker fed by the data reports at replay step k + frac (0 <= frac < 1)."""
    pos_k = _interp(replay, k, frac)  # (n_peds, 2)
    here = ~np.isnan(pos_k[:, 0])
    near = np.hypot(pos_k[:, 0] - robot_xy[0], pos_k[:, 1] - robot_xy[1]) <= config.sense_range_m
    idx = np.flatnonzero(here & near)
    if idx.size == 0:
        return []
    stamp_s = (k + frac) * replay.dt_s
    hist = _histories(replay, k, frac, idx, config.obs_len)
    part = link_groups(pos_k[idx], replay.labels[idx])  # (n,) entity index per person
    entities: list[Entity] = []
    for p in range(int(part.max()) + 1):
        members = np.flatnonzero(part == p)
        if members.size == 1:
            j = int(members[0])
            pid = int(replay.ped_ids[idx[j]])
            entities.append(Entity(pid, "person", 1, hist[j], PERSON_RADIUS_M, stamp_s, replay.dt_s))
            continue
        rows = min(hist[j].shape[0] for j in members.tolist())
        stacked = np.stack([hist[j][-rows:] for j in members.tolist()])  # (n_members, rows, 2)
        gid = GROUP_ID_BASE + int(replay.ped_ids[idx[members]].min())
        entities.append(group_entity(gid, stacked, stamp_s, replay.dt_s, PERSON_RADIUS_M))
    return entities


def _interp(replay: Replay, k: int, frac: float) -> np.ndarray:
    """(n_peds, 2) positions at step k + frac (0 <= frac < 1), NaN where absent."""
    if frac == 0.0:
        return replay.positions_m[k]
    return (1.0 - frac) * replay.positions_m[k] + frac * replay.positions_m[k + 1]


def _segment_min_dist(r0, r1, p0, p1) -> np.ndarray:
    """Exact minimum distance over one step, robot r0->r1 (2,) and people p0->p1 (n, 2) linear."""
    d0 = r0 - p0
    e = (r1 - r0) - (p1 - p0)
    ee = np.maximum(np.sum(e * e, axis=1), 1e-12)
    tau = np.clip(-np.sum(d0 * e, axis=1) / ee, 0.0, 1.0)[:, None]
    closest = d0 + tau * e
    return np.hypot(closest[:, 0], closest[:, 1])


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


def run_episode(replay: Replay, episode: Episode, controller: Controller, config: RunConfig) -> EpisodeResult:
    car = controller.config.car
    controller.reset()
    start = np.array(episode.start_m)
    goal = np.array(episode.goal_m)
    straight_s = episode.length_m / car.speed_max_mps
    limit_steps = int(math.ceil(config.time_limit_factor * straight_s / SIM_DT_S))
    observe_every = max(1, round(1.0 / (config.observation_hz * SIM_DT_S)))
    heading = math.atan2(goal[1] - start[1], goal[0] - start[0])
    k0 = episode.start_step
    robot = RobotState(float(start[0]), float(start[1]), heading, 0.0, 0.0, k0 * replay.dt_s)
    contact_m = car.radius_m + PERSON_RADIUS_M
    collided: set[int] = set()
    at_fault = other = splits = blocked = 0
    min_dist = math.inf
    entities: list[Entity] = []
    step_ns: list[int] = []
    n_entities: list[int] = []
    events: list[str] = []
    reached = False
    time_s = limit_steps * SIM_DT_S
    pos_prev = replay.positions_m[k0]
    in_contact = np.zeros(replay.ped_ids.size, dtype=bool)
    for i in range(limit_steps):
        k, sub = k0 + i // SUBSTEPS_PER_OBS, i % SUBSTEPS_PER_OBS
        if k + 1 >= replay.n_steps:
            break
        if i % observe_every == 0:
            entities = observe(replay, k, sub / SUBSTEPS_PER_OBS, np.array([robot.x_m, robot.y_m]), config)
        t0 = time.perf_counter_ns()
        cmd = controller.step(robot, entities, goal)
        step_ns.append(time.perf_counter_ns() - t0)
        n_entities.append(len(entities))
        if controller.debug is not None and controller.debug.mode != "feasible":
            blocked += 1
        new = car_step(robot, cmd.speed_mps, cmd.steer_rad, SIM_DT_S, car)
        pos_next = _interp(replay, k + (sub + 1) // SUBSTEPS_PER_OBS, ((sub + 1) % SUBSTEPS_PER_OBS) / SUBSTEPS_PER_OBS)
        r0, r1 = np.array([robot.x_m, robot.y_m]), np.array([new.x_m, new.y_m])
        here = ~np.isnan(pos_next[:, 0])
        was = here & ~np.isnan(pos_prev[:, 0])
        dist = np.full(replay.ped_ids.size, np.inf)
        dist[was] = _segment_min_dist(r0, r1, pos_prev[was], pos_next[was])
        fresh = here & ~was
        dist[fresh] = np.hypot(pos_next[fresh, 0] - r1[0], pos_next[fresh, 1] - r1[1])
        if np.any(here):
            min_dist = min(min_dist, float(dist[here].min()))
        touching = dist < contact_m
        for j in np.flatnonzero(touching & ~in_contact).tolist():
            if j in collided:
                continue
            collided.add(j)
            t_s = (k0 * replay.dt_s) + (i + 1) * SIM_DT_S
            visible_s = t_s - replay.first_step[j] * replay.dt_s
            vel = new.speed_mps * np.array([math.cos(new.heading_rad), math.sin(new.heading_rad)])
            toward = float(vel @ (pos_next[j] - r1)) > 0.0
            fault = new.speed_mps > MOVING_MPS and toward and visible_s >= AT_FAULT_VISIBLE_S - 1e-9
            if fault:
                at_fault += 1
            else:
                other += 1
            mode = controller.debug.mode if controller.debug is not None else "?"
            events.append(
                f"t={t_s - k0 * replay.dt_s:5.1f} s {'AT-FAULT' if fault else 'other'} collision with ped "
                f"{int(replay.ped_ids[j])}: robot {new.speed_mps:.2f} m/s {'toward' if toward else 'away'}, "
                f"visible {visible_s:.1f} s, controller {mode}"
            )
        in_contact = touching
        if max(robot.speed_mps, new.speed_mps) > MOVING_MPS:
            crossed = split_crossings(replay, pos_prev, pos_next, r0, r1)
            if crossed:
                splits += crossed
                mode = controller.debug.mode if controller.debug is not None else "?"
                events.append(f"t={(i + 1) * SIM_DT_S:5.1f} s group split x{crossed}: robot "
                              f"{new.speed_mps:.2f} m/s, controller {mode}")
        robot, pos_prev = new, pos_next
        if math.hypot(robot.x_m - goal[0], robot.y_m - goal[1]) <= config.goal_radius_m:
            reached = True
            time_s = (i + 1) * SIM_DT_S
            break
    return EpisodeResult(
        scene=episode.scene,
        index=episode.index,
        success=reached and at_fault == 0,
        reached=reached,
        time_s=time_s,
        straight_s=straight_s,
        at_fault=at_fault,
        other=other,
        splits=splits,
        min_distance_m=min_dist,
        blocked_steps=blocked,
        step_ns=step_ns,
        n_entities=n_entities,
        events=events,
    )
