"""Per-episode metrics of a closed-loop run, with the GVO issue's definitions.

- collision: a robot geom (body or legs) touches a person's capsule; counted
  once per person per episode, classified at the first contact: at fault when
  the robot moves (> 0.05 m/s) toward the person (velocity . direction to the
  person > 0) and the person has been visible (since their first annotation)
  for at least 0.8 s; else "other". The GVO issue wrote this for a car model;
  a trotting base sways by +-0.05-0.1 m/s at zero command, and stepping in
  place drifts it (up to 0.12 m/s over a trot cycle measured in the fault
  suite with the firmware's output at exactly 0 for 4 s), so in MuJoCo "the
  robot moves toward the person" needs both: the base velocity averaged over the
  last trot cycle (`TrotConfig.period_s`, 0.34 s; its locomotion, not its
  sway) > 0.05 m/s toward the person, and the robot driving: the firmware's
  forward velocity output (what the gait tracks, the car model's speed)
  averaged over the same cycle > 0.05 m/s. Two older counts are kept beside
  it so every rule can be read: `at_fault_base` (the base velocity test
  alone) and `at_fault_instantaneous` (the instantaneous base velocity,
  sway included);
- robot-caused group split: while the robot moves, its centre crosses the
  segment joining two members of one labelled group that are both present, in
  one linked part (links <= 2.5 m now) and at most 3 m apart (the bench's own
  check, `sim.crowd.car_loop`), sampled per control period;
- group space: time the robot's centre spends inside a linked group's convex
  hull inflated by one body radius (`PERSON_RADIUS_M`);
- clutter contact: a robot geom touches one of the scene's static boxes (poles, bins, benches,
  walls; sim.crowd.clutter), counted once per box per episode. Clutter never moves, so every
  such contact is the robot's doing: there is no "other" kind;
- min distance: smallest robot-centre to person-centre distance;
- time ratio (successes): time to goal / (straight-line length / top speed);
- success: the goal reached in time, no at-fault collision, no clutter contact, no fall.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from edge.entities import PERSON_RADIUS_M
from edge.grouping.linking import link_groups
from edge.replay.crowd import AT_FAULT_VISIBLE_S, MOVING_MPS, split_crossings
from firmware_bridge.gait.trot import TrotConfig

GROUP_SPACE_INFLATE_M = PERSON_RADIUS_M
GAIT_WINDOW_S = TrotConfig().period_s  # the at-fault test's velocity: the base's mean over one trot cycle
TICK_S = 0.002  # the recorder's on_tick rate (500 Hz control)


@dataclass
class EpisodeMetrics:
    name: str
    scene: str
    success: bool = False
    reached: bool = False
    fell: bool = False
    time_s: float = 0.0  # from setting off to the goal (or the end)
    straight_s: float = 0.0
    at_fault_collisions: int = 0
    other_collisions: int = 0
    clutter_contacts: int = 0  # static boxes touched (each once)
    at_fault_base: int = 0  # the same contacts judged by the trot-cycle base velocity alone (drift included)
    at_fault_instantaneous: int = 0  # ... and by the instantaneous base velocity (sway included)
    group_splits: int = 0
    group_space_s: float = 0.0
    min_distance_m: float = math.inf
    sim_s: float = 0.0  # simulated, stand-up included
    wall_s: float = 0.0
    realtime_factor: float = 0.0
    controller_ms_p50: float = 0.0
    controller_ms_p99: float = 0.0
    camera_frames: int = 0
    events: list[str] = field(default_factory=list)

    def finish_timing(self, sim_s: float, wall_s: float, warmup_s: float) -> None:
        """Simulated and wall time of the whole episode; an episode that never reached the goal ends now."""
        self.sim_s = sim_s
        self.wall_s = wall_s
        self.realtime_factor = sim_s / max(wall_s, 1e-9)
        if not self.reached:
            self.time_s = max(sim_s - warmup_s, 0.0)

    @property
    def time_ratio(self) -> float | None:
        return self.time_s / self.straight_s if self.success and self.straight_s > 0 else None

    def to_json(self) -> dict:
        out = asdict(self)
        out["time_ratio"] = self.time_ratio
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in out.items()}


def _bearing(to_xy: np.ndarray, yaw_rad: float) -> float:
    """Angle of the vector to_xy (2,) from the heading yaw_rad, in (-pi, pi] (left positive)."""
    return math.remainder(math.atan2(float(to_xy[1]), float(to_xy[0])) - yaw_rad, math.tau)


class _Labels:
    """The one attribute `split_crossings` reads from a replay."""

    def __init__(self, labels: np.ndarray) -> None:
        self.labels = labels


class MetricsRecorder:
    def __init__(
        self,
        metrics: EpisodeMetrics,
        ped_ids: np.ndarray,
        labels: np.ndarray,
        seen_from_s: np.ndarray,
        *,
        tick_s: float = TICK_S,
        window_s: float = GAIT_WINDOW_S,
        clutter_names: tuple[str, ...] = (),
    ):
        self.m = metrics
        self.clutter_names = tuple(clutter_names)  # the static boxes, in the order on_clutter's mask has them
        self._clutter_hit = np.zeros(len(self.clutter_names), dtype=bool)
        self.ped_ids = ped_ids  # (n,)
        self.labels = labels  # (n,)
        self.seen_from_s = seen_from_s  # (n,)
        self._collided = np.zeros(ped_ids.size, dtype=bool)
        self._was_touching = np.zeros(ped_ids.size, dtype=bool)
        self._adapter = _Labels(labels)
        n_window = max(1, round(window_s / tick_s))
        self._vel = np.zeros((n_window, 2))  # ring of the last trot cycle's base velocities
        self._drive = np.zeros(n_window)  # ... and of the firmware's forward velocity outputs
        self._n_vel = 0

    def on_tick(
        self,
        t_s: float,
        episode_t_s: float,
        robot_xy: np.ndarray,
        robot_vel: np.ndarray,
        people_xy: np.ndarray,
        touching: np.ndarray,
        drive_mps: float,
        yaw_rad: float | None = None,
    ) -> None:
        """Every control tick (500 Hz): distances and contacts. Arrays: (2,), (2,), (n, 2), (n,);
        drive_mps: the firmware's forward velocity output this tick (0 when stopped or tripped);
        yaw_rad: the base's heading, for the bearing of each contact in its event line (only read when some
        person is touching: callers may pass None otherwise)."""
        ring = self._vel
        ring[self._n_vel % ring.shape[0]] = robot_vel
        self._drive[self._n_vel % ring.shape[0]] = drive_mps
        self._n_vel += 1
        here = ~np.isnan(people_xy[:, 0])
        if here.any():
            d = np.hypot(people_xy[here, 0] - robot_xy[0], people_xy[here, 1] - robot_xy[1])
            self.m.min_distance_m = min(self.m.min_distance_m, float(d.min()))
        new = touching & ~self._was_touching & ~self._collided
        self._was_touching[:] = touching
        if not new.any():
            return
        filled = min(self._n_vel, ring.shape[0])
        mean_vel = ring[:filled].mean(axis=0)  # (2,) over the last trot cycle
        drive_mean = float(self._drive[:filled].mean())
        driving = drive_mean > MOVING_MPS
        for j in np.flatnonzero(new).tolist():
            self._collided[j] = True
            to_person = people_xy[j] - robot_xy
            visible_s = t_s - float(self.seen_from_s[j])
            visible = visible_s >= AT_FAULT_VISIBLE_S - 1e-9
            speed = float(np.hypot(mean_vel[0], mean_vel[1]))
            toward = float(mean_vel @ to_person) > 0.0
            base_fault = speed > MOVING_MPS and toward and visible
            fault = base_fault and driving
            self.m.at_fault_base += int(base_fault)
            inst_speed = float(np.hypot(robot_vel[0], robot_vel[1]))
            if inst_speed > MOVING_MPS and float(robot_vel @ to_person) > 0.0 and visible:
                self.m.at_fault_instantaneous += 1
            if fault:
                self.m.at_fault_collisions += 1
            else:
                self.m.other_collisions += 1
            self.m.events.append(
                f"t={episode_t_s:5.1f} s {'AT-FAULT' if fault else 'other'} collision with ped "
                f"{int(self.ped_ids[j])}: robot {speed:.2f} m/s over the last trot cycle "
                f"({inst_speed:.2f} m/s now) {'toward' if toward else 'away'}, "
                f"{'driving' if driving else 'not driving'} (firmware {drive_mean:.2f} m/s), "
                f"visible {visible_s:.1f} s"
                + (f", bearing {math.degrees(_bearing(to_person, yaw_rad)):+.0f} deg" if yaw_rad is not None else "")
            )

    def on_clutter(self, episode_t_s: float, touching: np.ndarray, speed_mps: float) -> int:
        """Every control tick with clutter: touching (n_boxes,) bool now; returns how many boxes were
        touched for the first time (each counts once per episode)."""
        new = touching & ~self._clutter_hit
        if not new.any():
            return 0
        self._clutter_hit |= new
        for k in np.flatnonzero(new).tolist():
            self.m.clutter_contacts += 1
            self.m.events.append(
                f"t={episode_t_s:5.1f} s CLUTTER contact with {self.clutter_names[k]}: robot {speed_mps:.2f} m/s"
            )
        return int(new.sum())

    def on_control(
        self,
        episode_t_s: float,
        dt_s: float,
        r0: np.ndarray,
        r1: np.ndarray,
        speed_mps: float,
        pos0: np.ndarray,
        pos1: np.ndarray,
    ) -> None:
        """Every control period: the robot moved r0 -> r1 (2,) while people moved pos0 -> pos1 (n, 2)."""
        if speed_mps > MOVING_MPS:
            crossed = split_crossings(self._adapter, pos0, pos1, r0, r1)
            if crossed:
                self.m.group_splits += crossed
                self.m.events.append(f"t={episode_t_s:5.1f} s group split x{crossed}: robot {speed_mps:.2f} m/s")
        if self._in_group_space(r1, pos1):
            self.m.group_space_s += dt_s

    def _in_group_space(self, robot_xy: np.ndarray, pos: np.ndarray) -> bool:
        idx = np.flatnonzero(~np.isnan(pos[:, 0]) & (self.labels >= 0))
        if idx.size < 2:
            return False
        near = np.hypot(pos[idx, 0] - robot_xy[0], pos[idx, 1] - robot_xy[1]) < 6.0
        if np.count_nonzero(near) < 1:
            return False
        part = link_groups(pos[idx], self.labels[idx])
        for p in np.unique(part[near]).tolist():
            members = pos[idx[part == p]]
            if members.shape[0] >= 2 and point_hull_distance(robot_xy, members) <= GROUP_SPACE_INFLATE_M:
                return True
        return False


def point_hull_distance(p: np.ndarray, pts: np.ndarray) -> float:
    """Distance from p (2,) to the convex hull of pts (k, 2); 0 inside."""
    hull = _convex_hull(pts)
    if hull.shape[0] == 1:
        return float(np.hypot(*(p - hull[0])))
    if hull.shape[0] >= 3:
        edges = np.roll(hull, -1, axis=0) - hull  # (h, 2) counter-clockwise
        rel = p - hull
        if np.all(edges[:, 0] * rel[:, 1] - edges[:, 1] * rel[:, 0] >= 0.0):
            return 0.0
    a = hull
    b = np.roll(hull, -1, axis=0) if hull.shape[0] >= 3 else hull[::-1]
    ab = b - a
    t = np.clip(np.sum((p - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-12), 0.0, 1.0)
    closest = a + t[:, None] * ab
    return float(np.min(np.hypot(closest[:, 0] - p[0], closest[:, 1] - p[1])))


def _convex_hull(pts: np.ndarray) -> np.ndarray:
    """Andrew's monotone chain; (h, 2) counter-clockwise, collinear points dropped."""
    pts = np.unique(pts, axis=0)
    if pts.shape[0] <= 2:
        return pts

    def turn(o, a, b) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[np.ndarray] = []
    for q in pts:
        while len(lower) >= 2 and turn(lower[-2], lower[-1], q) <= 0:
            lower.pop()
        lower.append(q)
    upper: list[np.ndarray] = []
    for q in pts[::-1]:
        while len(upper) >= 2 and turn(upper[-2], upper[-1], q) <= 0:
            upper.pop()
        upper.append(q)
    hull = np.array(lower[:-1] + upper[:-1])
    return hull if hull.shape[0] >= 1 else pts[:1]
