"""The car-model crowd loop of the GVO bench: a replayed crowd (`edge.replay.crowd`), a car-model robot, the metrics.

NumPy only (no torch, no mujoco), so the bench runs on a bare install.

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
2.5 m (`edge.grouping.linking`), and each linked part of two or more becomes ONE
group entity (centroid history over the rows all its members have, radius
covering every member, member offsets for the hull footprint).

Robot. The car model of `edge.plan.kinematics` (speed, braking 2 m/s^2 and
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

Episodes: `edge.replay.crowd.select_episodes`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from edge.entities import GROUP_ENTITY_BASE, PERSON_RADIUS_M, Entity, group_entity
from edge.grouping.linking import link_groups
from edge.plan.gvo import Controller
from edge.plan.kinematics import RobotState, car_step
from edge.replay.crowd import AT_FAULT_VISIBLE_S, MOVING_MPS, Episode, Replay, split_crossings

SIM_DT_S = 0.1
SUBSTEPS_PER_OBS = 4  # 0.4 s annotations / 0.1 s sim step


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
        gid = GROUP_ENTITY_BASE + int(replay.ped_ids[idx[members]].min())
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


class _Tally:
    """Contacts, collisions (at fault or not), robot-caused group splits and events over one episode."""

    def __init__(self, n_people: int) -> None:
        self.collided: set[int] = set()
        self.at_fault = self.other = self.splits = 0
        self.min_dist = math.inf
        self.events: list[str] = []
        self.in_contact = np.zeros(n_people, dtype=bool)

    def contacts(self, replay: Replay, k0: int, i: int, new: RobotState, r1, pos_next, touching, mode: str) -> None:
        """First contacts this step: at fault when the robot was moving toward someone it had seen long enough."""
        for j in np.flatnonzero(touching & ~self.in_contact).tolist():
            if j in self.collided:
                continue
            self.collided.add(j)
            t_s = (k0 * replay.dt_s) + (i + 1) * SIM_DT_S
            visible_s = t_s - replay.first_step[j] * replay.dt_s
            vel = new.speed_mps * np.array([math.cos(new.heading_rad), math.sin(new.heading_rad)])
            toward = float(vel @ (pos_next[j] - r1)) > 0.0
            fault = new.speed_mps > MOVING_MPS and toward and visible_s >= AT_FAULT_VISIBLE_S - 1e-9
            if fault:
                self.at_fault += 1
            else:
                self.other += 1
            self.events.append(
                f"t={t_s - k0 * replay.dt_s:5.1f} s {'AT-FAULT' if fault else 'other'} collision with ped "
                f"{int(replay.ped_ids[j])}: robot {new.speed_mps:.2f} m/s {'toward' if toward else 'away'}, "
                f"visible {visible_s:.1f} s, controller {mode}"
            )
        self.in_contact = touching


def _distances(r0, r1, pos_prev, pos_next) -> tuple[np.ndarray, np.ndarray]:
    """(n,) closest approach over the step to everyone present (inf: absent) and who is present now."""
    here = ~np.isnan(pos_next[:, 0])
    was = here & ~np.isnan(pos_prev[:, 0])
    dist = np.full(pos_next.shape[0], np.inf)
    dist[was] = _segment_min_dist(r0, r1, pos_prev[was], pos_next[was])
    fresh = here & ~was
    dist[fresh] = np.hypot(pos_next[fresh, 0] - r1[0], pos_next[fresh, 1] - r1[1])
    return dist, here


def run_car_episode(replay: Replay, episode: Episode, controller: Controller, config: RunConfig) -> EpisodeResult:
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
    tally = _Tally(replay.ped_ids.size)
    blocked = 0
    entities: list[Entity] = []
    step_ns: list[int] = []
    n_entities: list[int] = []
    reached = False
    time_s = limit_steps * SIM_DT_S
    pos_prev = replay.positions_m[k0]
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
        mode = controller.debug.mode if controller.debug is not None else "?"
        blocked += controller.debug is not None and mode != "feasible"
        new = car_step(robot, cmd.speed_mps, cmd.steer_rad, SIM_DT_S, car)
        pos_next = _interp(replay, k + (sub + 1) // SUBSTEPS_PER_OBS, ((sub + 1) % SUBSTEPS_PER_OBS) / SUBSTEPS_PER_OBS)
        r0, r1 = np.array([robot.x_m, robot.y_m]), np.array([new.x_m, new.y_m])
        dist, here = _distances(r0, r1, pos_prev, pos_next)
        if np.any(here):
            tally.min_dist = min(tally.min_dist, float(dist[here].min()))
        tally.contacts(replay, k0, i, new, r1, pos_next, dist < contact_m, mode)
        if max(robot.speed_mps, new.speed_mps) > MOVING_MPS:
            crossed = split_crossings(replay, pos_prev, pos_next, r0, r1)
            if crossed:
                tally.splits += crossed
                tally.events.append(f"t={(i + 1) * SIM_DT_S:5.1f} s group split x{crossed}: robot "
                                    f"{new.speed_mps:.2f} m/s, controller {mode}")
        robot, pos_prev = new, pos_next
        if math.hypot(robot.x_m - goal[0], robot.y_m - goal[1]) <= config.goal_radius_m:
            reached = True
            time_s = (i + 1) * SIM_DT_S
            break
    return EpisodeResult(
        scene=episode.scene,
        index=episode.index,
        success=reached and tally.at_fault == 0,
        reached=reached,
        time_s=time_s,
        straight_s=straight_s,
        at_fault=tally.at_fault,
        other=tally.other,
        splits=tally.splits,
        min_distance_m=tally.min_dist,
        blocked_steps=int(blocked),
        step_ns=step_ns,
        n_entities=n_entities,
        events=tally.events,
    )
