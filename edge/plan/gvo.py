"""Generalized Velocity Obstacles for a car-like robot among predicted, group-aware entities.

Wilkie, van den Berg, Manocha (IROS 2009): a control u = (u_s, u_phi) held
for the horizon is infeasible when the robot's trajectory under it comes
within the combined radius of any obstacle's predicted trajectory; choose the
feasible control nearest the preferred one.

One `Controller.step(robot_state, entities, goal)`:
1. roll out K = n_speeds x n_steers held controls with the car model the
   firmware enforces (speed, braking and steering-rate limits; see
   `plan.kinematics`), sampled every plan_dt_s over horizon_s;
2. turn entities into obstacles (`plan.obstacles`): predicted mean + a margin
   growing with sigma, growing disks for new entities, one footprint per
   group (its members' inflated hull); static obstacles (clutter disks,
   `static_xy_m`/`static_radius_m`) are rows that stay put, without the
   stopping margin (they cannot change at once), and a control that takes
   the robot where its full-lock turn away from one no longer clears it
   collides there (`plan.static_obstacles.escape_ttc_s`: no dead ends); a
   robot that stood patience_s with no moving control takes the static rows
   at their hard floor, robot + disk radius + tight_margin_m (clutter never
   moves off, so waiting would not help);
3. time to collision of every control, with the exact minimum distance
   inside every sample interval (`plan.check`); with someone already inside
   the margin, a control that moves toward them at once collides now. A
   control at speed v carries a stopping margin of its own,
   stop_margin_gain * (v reaction_s + v^2 / (2 brake_max)), added to every
   radius (not to rows that already contain the robot) at the samples after
   now within its stopping time reaction_s + v / brake_max: passing people
   fast needs the room to stop should they, or what perception reports of
   them, change (a pair standing still that becomes a group closes the gap
   between them at once), so narrow gaps are taken slowly. With `free_space`
   (`plan.free_space`: what the sensors covered lately), a moving control
   whose stopping path (the first reaction_s + braking from
   max(v, speed now) along its rollout, led by the body's front edge and
   leading arc) leaves known-free space toward a bearing nobody saw
   collides now too;
   stopping is always allowed, and returns are obstacles for the other rows,
   never this rule's;
4. among the feasible controls (no collision within the horizon) minimise

       cost = w.preferred * ((u_s - u*_s) / v_max)^2 + ((u_phi - u*_phi) / (2 phi_max))^2
            + w.time_to_collision * (1 - min(t_comfort, T) / T)
            - w.progress * (h(now) - min over the path of h) / (v_max T)

   where u* is the preferred control (below), t_comfort the first time the
   control comes within the comfort zone (radius + comfort_m), and
   h = distance to goal + r_min |bearing of the goal| a car's cost-to-go
   (a goal behind costs the half turn it needs) -> mode "feasible";
5. if nothing is feasible, the same rows with only tight_margin_m (no sigma
   growth) for controls up to tight_speed_max_mps, still never toward anyone
   inside the full margin: the cheapest of those -> mode "tight" (dense
   crowds leave gaps narrower than the margins; creeping through them slowly
   beats waiting for a non-reactive crowd to part);
6. if even that is empty, take the longest time to collision (without the
   stopping margin) among the controls up to fallback_speed_max_mps; controls within tie_ttc_s of it
   are ties, broken toward the lowest speed (then the cost), so "nothing is
   safe" never means "full speed into the crowd" -> mode "fallback". (The
   cap: escaping ahead at full speed often has the longest time to
   collision in a closing crowd, and the next step then brakes into
   someone; in the MuJoCo fault suite that was the at-fault contact);
7. if a walking group has walked into the robot (its disk overlaps the
   group's footprint now), brake to a stop whatever was chosen -> mode
   "group_hold": moving then could cut between members.

Preferred control: pure pursuit to the goal (curvature 2 sin(alpha) / d),
except that with the goal behind (|alpha| > 90 deg, where pure pursuit's
steering goes to zero and the car would drive away) it steers at full lock
toward the goal's side at half speed, and with the goal inside the tightest
turning circle it drives straight to make room. Speed falls off as
sqrt(2 b d) near the goal so the robot can stop there.

Bad input: a robot state or goal that is not finite gives a stop command
(speed 0, steering held) and debug.mode == "invalid_input" with the reason;
it does not raise, because the caller is the control loop and stopping is the
safe action. Contract violations (an entity that is not an `Entity`, a goal
that is not 2 numbers) raise `TypeError`/`ValueError`. Entities are validated
when they are built (`edge.entities`), and an entity whose prediction is not
finite is treated as new (a growing disk), never ignored.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from edge.entities import Entity
from edge.plan.check import CollisionCheck, path_clearance_m
from edge.plan.config import CarConfig, GVOConfig
from edge.plan.free_space import FreeSpace
from edge.plan.kinematics import RobotState, Rollout
from edge.plan.obstacles import build_obstacles
from edge.plan.static_obstacles import escape_ttc_s
from edge.predict.registry import ConstantVelocityPredictor, Predictor

STOPPED_MPS = 0.05  # at or below this speed the robot counts as standing still
STOP_PATH_POINTS = 4  # points along a control's stopping path where the body's front edge must be known free
SHOULDER_RAD = (math.radians(30.0), math.radians(60.0))  # ... and its leading arc, either side, where a stop ends

__all__ = ["Command", "Controller", "StepDebug", "preferred_control"]


@dataclass(frozen=True)
class Command:
    """The paper's control pair for a car with wheelbase L (DESIGN.md section 3)."""

    speed_mps: float
    steer_rad: float


@dataclass(frozen=True, eq=False)
class StepDebug:
    """What one step saw and chose, for the sim, plots and logs (arrays are fresh per step)."""

    mode: str  # "feasible" | "tight" | "fallback" | "group_hold" | "invalid_input"
    reason: str
    command: Command
    preferred: Command
    controls: np.ndarray  # (K, 2) [speed_mps, steer_rad] of every sampled control (shared, read-only)
    feasible: np.ndarray  # (K,) bool: no collision within the horizon
    ttc_s: np.ndarray  # (K,) time to collision, inf when none within the horizon
    cost: np.ndarray  # (K,)
    chosen: int  # index into controls, -1 for invalid input
    min_clearance_m: float  # chosen path: min over horizon of centre distance - contact, rows within reach (else inf)
    times_s: np.ndarray  # (S+1,) plan times from now
    path_m: np.ndarray  # (S+1, 2) chosen control's predicted path, odometry frame
    obstacle_centres_m: np.ndarray  # (M, S+1, 2) odometry frame
    obstacle_radii_m: np.ndarray  # (M, S+1) combined radii
    obstacle_entity: np.ndarray  # (M,) index into the entities of each row (a group hull has several; -1 static)
    n_checked: int  # obstacle rows left after the reach filter
    unseen: np.ndarray | None = None  # (K,) bool: forbidden by the free-space rule (None: no free space given)

    @property
    def feasible_controls(self) -> np.ndarray:  # (n_feasible, 2)
        return self.controls[self.feasible]


def preferred_control(state: RobotState, goal_m: np.ndarray, car: CarConfig, goal_tolerance_m: float) -> Command:
    """Pure pursuit toward the goal, with the goal-behind and inside-the-turning-circle cases."""
    dx, dy = float(goal_m[0]) - state.x_m, float(goal_m[1]) - state.y_m
    c, s = math.cos(state.heading_rad), math.sin(state.heading_rad)
    gx, gy = c * dx + s * dy, -s * dx + c * dy  # goal in the robot frame
    dist_m = math.hypot(gx, gy)
    alpha = math.atan2(gy, gx)
    side = 1.0 if alpha >= 0.0 else -1.0
    r_min = car.turn_radius_min_m
    if dist_m <= goal_tolerance_m:
        return Command(0.0, 0.0)
    if math.hypot(gx, gy - side * r_min) < r_min:
        steer = 0.0  # unreachable on the tightest circle: straighten out to make room
    elif abs(alpha) > math.pi / 2:
        steer = side * car.steer_max_rad  # pure pursuit would steer ~0 here and drive away
    else:
        steer = math.atan(2.0 * car.wheelbase_m * math.sin(alpha) / dist_m)
        steer = max(-car.steer_max_rad, min(car.steer_max_rad, steer))
    speed = car.speed_max_mps if abs(alpha) <= math.pi / 2 else 0.5 * car.speed_max_mps
    speed = min(speed, math.sqrt(2.0 * car.brake_max_mps2 * (dist_m - goal_tolerance_m)))
    return Command(speed, steer)


def _checked_input(robot_state: RobotState, entities: Sequence[Entity], goal: Sequence[float]) -> np.ndarray:
    """The goal as (2,) float64; a wrong type or shape of any argument raises, naming it."""
    goal_m = np.asarray(goal, dtype=np.float64).reshape(-1)
    if goal_m.shape != (2,):
        raise ValueError(f"goal must be 2 numbers (x_m, y_m), got shape {np.shape(goal)}")
    for ent in entities:
        if not isinstance(ent, Entity):
            raise TypeError(f"entities must be edge.entities.Entity, got {type(ent).__name__}")
    if not isinstance(robot_state, RobotState):
        raise TypeError(f"robot_state must be a RobotState, got {type(robot_state).__name__}")
    return goal_m


class Controller:
    """GVO over a fixed grid of held controls; see the module docstring."""

    def __init__(self, config: GVOConfig | None = None, predictor: Predictor | None = None) -> None:
        self.config = config if config is not None else GVOConfig()
        if not isinstance(self.config, GVOConfig):
            raise TypeError(f"config must be a GVOConfig, got {type(self.config).__name__}")
        self.predictor = predictor if predictor is not None else ConstantVelocityPredictor()
        cfg, car = self.config, self.config.car
        speeds = np.linspace(0.0, car.speed_max_mps, cfg.n_speeds)
        steers = np.linspace(-car.steer_max_rad, car.steer_max_rad, cfg.n_steers)
        controls = np.stack([np.repeat(speeds, steers.size), np.tile(steers, speeds.size)], axis=1)  # (K, 2)
        controls.setflags(write=False)
        self.controls = controls
        self.times_s = np.arange(cfg.n_segments + 1, dtype=np.float64) * cfg.plan_dt_s  # (S+1,)
        self.times_s.setflags(write=False)
        # The robot's arc leaves its chord between samples by at most the sagitta c^2 k / 8.
        chord_m = car.speed_max_mps * cfg.plan_dt_s
        self.pad_m = chord_m * chord_m * math.tan(car.steer_max_rad) / car.wheelbase_m / 8.0
        # Stopping margin of each control: what it travels before it can stand (reaction, then braking),
        # at the samples after now until it could have stopped (S+1, K).
        ks = controls[:, 0]
        stop_m = cfg.stop_margin_gain * (ks * cfg.reaction_s + ks * ks / (2.0 * car.brake_max_mps2))  # (K,)
        stop_s = cfg.reaction_s + ks / car.brake_max_mps2  # (K,)
        last = np.ceil(stop_s / cfg.plan_dt_s - 1e-9)  # (K,) the last sample inside the stopping time
        s_idx = np.arange(self.times_s.size)[:, None]
        self.stop_margin_m = np.where((s_idx >= 1) & (s_idx <= last[None, :]), stop_m[None, :], 0.0)
        self.stop_margin_m.setflags(write=False)
        self._rollout = Rollout(car, cfg.plan_dt_s, cfg.n_segments, cfg.rollout_substeps)
        self._check = CollisionCheck(self.times_s.size, controls.shape[0])
        self.debug: StepDebug | None = None
        # The only state kept between steps: since when the robot stands, until when it must go.
        self._stopped_since_s: float | None = None
        self._go_until_s = -math.inf

    def reset(self) -> None:
        """Forget the stop timers (a new episode or a relocalised robot)."""
        self._stopped_since_s = None
        self._go_until_s = -math.inf

    def step(
        self,
        robot_state: RobotState,
        entities: Sequence[Entity],
        goal: Sequence[float],
        *,
        static_xy_m: np.ndarray | None = None,
        static_radius_m: np.ndarray | None = None,
        free_space: FreeSpace | None = None,
    ) -> Command:
        """One control decision; the debug record of it is left in `self.debug`.

        robot_state: pose, speed and steering now (its stamp_s is the clock entities are stamped on);
        entities: what the tracker reports; goal: (x_m, y_m) in the odometry frame;
        static_xy_m (k, 2), static_radius_m (k,): static obstacles as disks in the odometry frame
        (clutter, `edge.plan.static_obstacles`), obstacle rows that do not move; None: none.
        free_space: what the sensors covered lately (`edge.plan.free_space`, step 3); None: no such rule.
        """
        cfg, car = self.config, self.config.car
        goal_m = _checked_input(robot_state, entities, goal)
        if not robot_state.is_finite() or not np.all(np.isfinite(goal_m)):
            return self._invalid("robot state or goal is not finite", robot_state)

        times = self.times_s
        speeds, steers = self.controls[:, 0], self.controls[:, 1]
        robot_rel, heading = self._rollout.run(robot_state, speeds, steers)  # (S+1, K, 2), (S+1, K)
        robot_xy = np.array([robot_state.x_m, robot_state.y_m])
        obst = build_obstacles(
            entities, self.predictor, robot_xy, robot_state.stamp_s, times, cfg, self.pad_m,
            static_xy_m, static_radius_m,
        )
        # The stopping margin is for what can change at once (people, and what perception makes of them); a
        # static obstacle cannot. A row that already contains the robot is the approach rule's (below).
        stop_rows = ~obst.inside & (obst.entity_index >= 0)
        ttc, soft_ttc, n_checked = self._check.run(
            robot_rel, obst.centres_m, obst.radii_m, cfg.comfort_m, times, self.stop_margin_m, stop_rows
        )
        near = self._check.kept  # rows within reach: the only ones the chosen path's clearance can hinge on
        ttc, approach, unseen = self._forbidden(ttc, obst, robot_state, robot_rel, heading, free_space)
        static = obst.entity_index < 0
        if static.any():  # never into a dead end at clutter: a full-lock turn away must stay open
            escape = escape_ttc_s(
                robot_rel, heading, obst.centres_m[static, 0], obst.radii_m[static, 0], car.turn_radius_min_m, times
            )
            ttc = np.minimum(ttc, escape)

        pref = preferred_control(robot_state, goal_m, car, cfg.goal_tolerance_m)
        cost = self._cost(pref, goal_m - robot_xy, robot_rel, heading, soft_ttc)

        feasible = np.isinf(ttc)
        must_move = self._patience(robot_state)
        unstuck = must_move and static.any() and not (feasible & (speeds > 0.0)).any()
        if unstuck:  # stood beside clutter with no way on: the static rows at their hard floor
            ttc = self._static_floor_ttc(obst, static, approach, robot_rel, heading)
            feasible = np.isinf(ttc)
        chosen, mode, reason = self._select(feasible, must_move, cost, ttc, approach, obst, robot_rel)
        if unstuck and mode == "feasible":
            reason = "stood beside clutter with no way on: past it at its hard floor"
        command = Command(float(speeds[chosen]), float(steers[chosen]))
        path_rel = robot_rel[:, chosen]  # (S+1, 2)
        self.debug = StepDebug(
            mode=mode,
            reason=reason,
            command=command,
            preferred=pref,
            controls=self.controls,
            feasible=feasible,
            ttc_s=ttc,
            cost=cost,
            chosen=chosen,
            min_clearance_m=path_clearance_m(path_rel, obst.centres_m[near], obst.contact_m[near]),
            times_s=times,
            path_m=path_rel + robot_xy,
            obstacle_centres_m=obst.centres_m + robot_xy,
            obstacle_radii_m=obst.radii_m,
            obstacle_entity=obst.entity_index,
            n_checked=n_checked, unseen=unseen,
        )
        return command

    def _cost(
        self, pref: Command, goal_rel: np.ndarray, robot_rel: np.ndarray, heading: np.ndarray, soft_ttc: np.ndarray
    ) -> np.ndarray:
        """Step 4's cost of every control (K,): goal_rel (2,) the goal from the robot; robot_rel, heading
        (S+1, K, 2), (S+1, K) the rollouts; soft_ttc (K,) the first time in the comfort zone."""
        cfg, car = self.config, self.config.car
        speeds, steers = self.controls[:, 0], self.controls[:, 1]
        horizon = cfg.horizon_s
        # Cost-to-go of a car: distance to the goal plus the arc it needs to face it,
        # h = d + r_min |bearing|. Progress is its best (smallest) value along the path, so a
        # path that reaches the goal early is not penalised for running past it, and a loop
        # that turns a car around toward a goal behind it beats standing still. It is never
        # negative: moving aside scores like standing, which in a stream of people who do not
        # yield is the better of the two (scored on the end value instead: 88-95% success, not 95-96%).
        gdx, gdy = goal_rel[0] - robot_rel[..., 0], goal_rel[1] - robot_rel[..., 1]  # (S+1, K)
        bearing = np.remainder(np.arctan2(gdy, gdx) - heading + np.pi, 2.0 * np.pi) - np.pi
        to_go = np.hypot(gdx, gdy) + car.turn_radius_min_m * np.abs(bearing)  # (S+1, K)
        progress = (to_go[0] - to_go.min(axis=0)) / (car.speed_max_mps * horizon)  # (K,) in [0, ~1]
        pref_dist = ((speeds - pref.speed_mps) / car.speed_max_mps) ** 2 + (
            (steers - pref.steer_rad) / (2.0 * car.steer_max_rad)
        ) ** 2
        return (
            cfg.cost.preferred * pref_dist
            + cfg.cost.time_to_collision * (1.0 - np.minimum(soft_ttc, horizon) / horizon)
            - cfg.cost.progress * progress
        )  # (K,)

    def _forbidden(
        self, ttc, obst, state: RobotState, robot_rel: np.ndarray, heading: np.ndarray, free_space
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """Step 3's two rules on the times to collision ttc (K,): (ttc with the forbidden controls at 0, approach
        (K,): toward someone inside the margin or into space nobody saw, unseen (K,) or None without free_space).
        Neither kind of control is taken by the tight or the fallback stage either."""
        approach = np.zeros(ttc.shape, dtype=bool)  # (K,)
        if obst.inside.any():
            # Someone is already within the margin: moving toward them now is a collision in the making
            # (the prediction is least reliable this close), whatever the predicted paths say.
            approach = np.any(robot_rel[1] @ obst.centres_m[obst.inside, 0].T > 1e-9, axis=1)
        unseen = None
        if free_space is not None:
            unseen = self._unseen(free_space, state, robot_rel, heading, np.array([state.x_m, state.y_m]))
            approach = approach | unseen
        return np.where(approach, 0.0, ttc), approach, unseen

    def _unseen(
        self, free_space: FreeSpace, state: RobotState, robot_rel: np.ndarray, heading: np.ndarray,
        robot_xy: np.ndarray,
    ) -> np.ndarray:
        """(K,) bool: the moving controls whose stopping path leaves known-free space (step 3).

        The stopping path of a control at speed v: reaction_s at max(v, speed now), then braking at
        brake_max, v' reaction_s + v'^2 / (2 brake_max) along the control's rollout (robot_rel, heading
        (S+1, K, 2), (S+1, K)); at STOP_PATH_POINTS points along it, the body's front edge (radius_m ahead
        of the centre) must be known free; with sensors that see all round (free_space.all_round), so must its
        leading arc at SHOULDER_RAD either side of the heading where the path ends, or where a stop from top speed
        would end if that is farther (so a slow control needs the same room beside the body as a fast one).
        Speed-0 controls are never forbidden: stopping is always allowed.
        """
        if not isinstance(free_space, FreeSpace):
            raise TypeError(f"free_space must be an edge.plan.free_space.FreeSpace, got {type(free_space).__name__}")
        cfg, car = self.config, self.config.car
        speeds = self.controls[:, 0]
        moving = np.flatnonzero(speeds > 0.0)  # (K',) stopping is always allowed
        k = moving.size
        v = np.maximum(speeds[moving], max(state.speed_mps, 0.0))  # (K',)
        stop_m = v * cfg.reaction_s + v * v / (2.0 * car.brake_max_mps2)  # (K',)
        v_max = car.speed_max_mps
        shoulder_m = np.maximum(stop_m, v_max * cfg.reaction_s + v_max * v_max / (2.0 * car.brake_max_mps2))
        unseen = np.zeros(speeds.size, dtype=bool)
        if free_space.clear_within(robot_xy, float(shoulder_m.max()) + car.radius_m):
            return unseen  # the newest sweep saw everything any stopping path can reach (the usual case)
        rel, hd = robot_rel[:, moving], heading[:, moving]  # (S+1, K', 2), (S+1, K')
        step = rel[1:] - rel[:-1]  # (S, K', 2)
        arc = np.zeros(hd.shape)  # (S+1, K') arc length along each rollout
        np.cumsum(np.hypot(step[..., 0], step[..., 1]), axis=0, out=arc[1:])
        rows = [stop_m * (np.arange(1, STOP_PATH_POINTS + 1) / STOP_PATH_POINTS)[:, None]]
        if free_space.all_round:  # the leading arc too, where a sensor sees beside the robot (not a camera alone)
            rows += [shoulder_m] * (2 * len(SHOULDER_RAD))
        along = np.vstack(rows)  # (P (+ 2 n_shoulders), K') arc length of each point
        seg = np.clip(np.count_nonzero(arc[None] <= along[:, None], axis=1) - 1, 0, arc.shape[0] - 2)  # (P, K')
        i0 = (seg * k + np.arange(k)).ravel()  # (rows K',) flat [sample, control] of each point's interval start
        i1 = i0 + k
        arc_f, hd_f, rel_f = arc.ravel(), hd.ravel(), rel.reshape(-1, 2)
        a0, span = arc_f[i0], arc_f[i1] - arc_f[i0]
        w = np.where(span > 1e-9, (along.ravel() - a0) / np.maximum(span, 1e-9), 0.0)  # past the end: its last chord
        h = hd_f[i0] + w * (hd_f[i1] - hd_f[i0])
        if free_space.all_round:  # the shoulder rows: the leading arc either side of the heading
            h[STOP_PATH_POINTS * k :] += np.repeat([a * side for a in SHOULDER_RAD for side in (1.0, -1.0)], k)
        p0 = rel_f[i0]
        edge = p0 + w[:, None] * (rel_f[i1] - p0)  # (rows K', 2) centre, then the body's edge, odometry frame
        edge[:, 0] += car.radius_m * np.cos(h) + robot_xy[0]
        edge[:, 1] += car.radius_m * np.sin(h) + robot_xy[1]
        free = free_space.known_free(edge, robot_xy, car.radius_m).reshape(-1, k)
        unseen[moving] = ~free.all(axis=0)
        return unseen

    def _patience(self, state: RobotState) -> bool:
        """Whether the robot has stood still long enough that it must take a moving control."""
        if state.speed_mps > STOPPED_MPS:
            self._stopped_since_s = None
        elif self._stopped_since_s is None:
            self._stopped_since_s = state.stamp_s
        elif state.stamp_s - self._stopped_since_s >= self.config.patience_s:
            self._go_until_s = state.stamp_s + self.config.patience_s  # stood long enough: go, for a while
        return state.stamp_s < self._go_until_s

    def _static_floor_ttc(self, obst, static, approach, robot_rel: np.ndarray, heading: np.ndarray) -> np.ndarray:
        """Times to collision (K,) with the static rows (static (M,) bool) at their hard floor (robot + disk
        radius + tight_margin_m, `plan.obstacles`) instead of the full margin, people as they are. A car
        that stopped at the margin with a pole ahead (after a fallback, or as perception redrew the pole)
        must close in a little to turn away; waiting never helps, since clutter does not move."""
        radii = obst.radii_m.copy()
        radii[static] = np.minimum(radii[static], obst.floor_m[static, None])
        ttc, _, _ = self._check.run(
            robot_rel, obst.centres_m, radii, 0.0, self.times_s, self.stop_margin_m, ~obst.inside & ~static
        )
        escape = escape_ttc_s(
            robot_rel, heading, obst.centres_m[static, 0], radii[static, 0], self.config.car.turn_radius_min_m,
            self.times_s,
        )
        return np.minimum(np.where(approach, 0.0, ttc), escape)

    def _select(self, feasible, must_move, cost, ttc, approach, obst, robot_rel) -> tuple[int, str, str]:
        """Steps 4-7 of the module docstring: (chosen index, mode, reason)."""
        cfg = self.config
        speeds, steers = self.controls[:, 0], self.controls[:, 1]
        if feasible.any():
            choice = feasible
            moving = feasible & (speeds > 0.0)
            if must_move and moving.any():
                choice = moving
            chosen, mode, reason = int(np.argmin(np.where(choice, cost, np.inf))), "feasible", ""
        else:
            tight_ok = np.zeros_like(feasible)
            if cfg.tight_speed_max_mps > 0:
                tight = obst.reinflated(cfg.tight_margin_m, 0.0, 0.0)
                # no stopping margin here: creeping through a gap is this stage's point, at tight_speed_max_mps
                tight_ttc, _, _ = self._check.run(robot_rel, tight.centres_m, tight.radii_m, 0.0, self.times_s)
                tight_ok = np.isinf(tight_ttc) & (speeds <= cfg.tight_speed_max_mps + 1e-9) & ~approach
            if tight_ok.any():
                chosen = int(np.argmin(np.where(tight_ok, cost, np.inf)))
                mode, reason = "tight", "no control clears the margins: slow, clear of contact"
            else:
                # ranked by when each control would touch, without the stopping margin (which is about
                # keeping the room to stop, not about who touches first: with it every control near
                # anyone ties at 0 and the robot stands where it will be walked into)
                ttc, _, _ = self._check.run(robot_rel, obst.centres_m, obst.radii_m, 0.0, self.times_s)
                ttc = np.where(approach, 0.0, ttc)
                slow = speeds <= max(cfg.fallback_speed_max_mps, 0.0) + 1e-9
                best = float(ttc[slow].max())
                tied = slow & (ttc >= best - cfg.tie_ttc_s)
                pick = tied & (speeds <= speeds[tied].min() + 1e-9)  # ties go to the slowest
                chosen = int(np.argmin(np.where(pick, cost, np.inf)))
                mode, reason = "fallback", f"no feasible control; longest time to collision {best:.2f} s"
        if obst.inside_group:
            # Members walked into the robot: any motion now may cut between them. Brake (keep the
            # chosen steering) until the group has passed.
            chosen = int(np.flatnonzero((speeds == 0.0) & (steers == steers[chosen]))[0])
            mode, reason = "group_hold", "a walking group has walked into the robot: holding still"
        return chosen, mode, reason

    def _invalid(self, reason: str, state: RobotState) -> Command:
        steer = state.steer_rad if math.isfinite(state.steer_rad) else 0.0
        steer = max(-self.config.car.steer_max_rad, min(self.config.car.steer_max_rad, steer))
        command = Command(0.0, float(steer))
        k, s1 = self.controls.shape[0], self.times_s.size
        self.debug = StepDebug(
            mode="invalid_input",
            reason=reason,
            command=command,
            preferred=command,
            controls=self.controls,
            feasible=np.zeros(k, dtype=bool),
            ttc_s=np.zeros(k),
            cost=np.full(k, np.inf),
            chosen=-1,
            min_clearance_m=float("nan"),
            times_s=self.times_s,
            path_m=np.full((s1, 2), np.nan),
            obstacle_centres_m=np.zeros((0, s1, 2)),
            obstacle_radii_m=np.zeros((0, s1)),
            obstacle_entity=np.zeros(0, dtype=np.int64),
            n_checked=0,
        )
        return command
