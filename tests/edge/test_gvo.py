"""GVO controller: hand-checkable geometry, the two known traps.

Most cases use a car with (practically) instant speed and steering changes
and predictions without sigma, so every planned path is the closed-form arc
and every pedestrian a disk on a straight line, and the answers can be
worked out by hand.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from edge.entities import PERSON_RADIUS_M, Entity, group_entity
from edge.plan.config import CarConfig, GVOConfig
from edge.plan.gvo import Controller, preferred_control
from edge.plan.kinematics import RobotState, Rollout, arc_displacement, car_step
from edge.predict.registry import ConstantVelocityPredictor

DT_S = 0.4
INSTANT = CarConfig(speed_max_mps=1.2, accel_max_mps2=1e4, brake_max_mps2=1e4, steer_rate_max_radps=1e4)
EXACT_CV = ConstantVelocityPredictor(sigma0_m=0.0, growth_still_mps=0.0, growth_moving_mps=0.0)


def walker(entity_id: int, now_xy, vel_mps, stamp_s: float = 0.0) -> Entity:
    """A person observed twice, DT_S apart, at constant velocity, last seen at now_xy."""
    now = np.asarray(now_xy, dtype=np.float64)
    history = np.stack([now - DT_S * np.asarray(vel_mps, dtype=np.float64), now])
    return Entity(entity_id, "person", 1, history, PERSON_RADIUS_M, stamp_s, DT_S)


def arc_clearance_m(speed, steer, ped_xy, ped_vel, radius_m, horizon_s, wheelbase_m) -> float:
    """Brute force: min over 1 ms samples of |robot - ped| - radius, robot on the closed-form arc."""
    t = np.arange(0.0, horizon_s + 1e-9, 1e-3)
    dx, dy, _ = arc_displacement(speed, steer, t, wheelbase_m)
    px = ped_xy[0] + ped_vel[0] * t
    py = ped_xy[1] + ped_vel[1] * t
    return float(np.min(np.hypot(dx - px, dy - py)) - radius_m)


def test_straight_arc_is_speed_times_time():
    for t_s in (0.0, 0.7, 2.5):
        dx, dy, dh = arc_displacement(1.3, 0.0, t_s, 0.4)
        assert (float(dx), float(dy), float(dh)) == pytest.approx((1.3 * t_s, 0.0, 0.0), abs=1e-15)
    # the limit u_phi -> 0 is smooth: no division blow-up on either side of zero
    for steer in (1e-12, -1e-12, 1e-7):
        dx, dy, _ = arc_displacement(1.3, steer, 2.5, 0.4)
        # small curvature k: x = s - k^2 s^3 / 6, y = k s^2 / 2 (s = 3.25 m)
        kappa = math.tan(steer) / 0.4
        assert float(dx) == pytest.approx(3.25 - kappa**2 * 3.25**3 / 6, abs=1e-12)
        assert float(dy) == pytest.approx(0.5 * kappa * 3.25**2, rel=1e-9, abs=1e-20)
    # the planner's rollout of a straight control from a moving state, heading 30 deg
    state = RobotState(1.0, 2.0, math.radians(30.0), 0.8, 0.0)
    pos, heading = Rollout(INSTANT, 0.2, 10, 2).run(state, np.array([0.8]), np.array([0.0]))
    t = np.arange(11) * 0.2
    np.testing.assert_allclose(pos[:, 0, 0], 0.8 * t * math.cos(math.radians(30.0)), atol=1e-5)
    np.testing.assert_allclose(pos[:, 0, 1], 0.8 * t * math.sin(math.radians(30.0)), atol=1e-5)
    np.testing.assert_allclose(heading[:, 0], math.radians(30.0), atol=1e-6)


def test_quarter_circle_lands_where_the_closed_form_says():
    wheelbase_m, steer, speed = 0.4, 0.3, 0.9
    radius_m = wheelbase_m / math.tan(steer)  # 1.2934 m
    t_quarter = 0.5 * math.pi * radius_m / speed
    dx, dy, dh = arc_displacement(speed, steer, t_quarter, wheelbase_m)
    assert (float(dx), float(dy), float(dh)) == pytest.approx((radius_m, radius_m, 0.5 * math.pi), abs=1e-12)
    # the same quarter turn to the right, driven by the car model in 0.01 s steps from rest at the control
    state = RobotState(0.0, 0.0, 0.0, speed, -steer)
    for _ in range(round(t_quarter / 0.001)):
        state = car_step(state, speed, -steer, 0.001, INSTANT)
    assert (state.x_m, state.y_m, state.heading_rad) == pytest.approx((radius_m, -radius_m, -0.5 * math.pi), abs=2e-3)


def test_head_on_pedestrian_blocks_straight_and_leaves_a_side_control():
    config = GVOConfig(car=INSTANT, margin_m=0.1)
    ctl = Controller(config, EXACT_CV)
    robot = RobotState(0.0, 0.0, 0.0, 1.0, 0.0)
    ped = walker(1, (5.0, 0.0), (-1.0, 0.0))
    cmd = ctl.step(robot, [ped], (10.0, 0.0))
    d = ctl.debug
    combined = config.car.radius_m + PERSON_RADIUS_M + config.margin_m + ctl.pad_m
    straight = (d.controls[:, 0] == config.car.speed_max_mps) & (d.controls[:, 1] == 0.0)
    # by hand: closing at 2.2 m/s from 5 m, contact at (5 - 0.71) / 2.2 = 1.95 s < 3 s horizon
    assert not d.feasible[straight][0]
    contact_s = (5.0 - combined) / 2.2
    assert contact_s - config.plan_dt_s <= d.ttc_s[straight][0] <= contact_s  # never late, within a sample
    # a side control: 0.9 m/s at +0.28 rad turns on a 1.38 m radius, away from the walker's line
    side = np.flatnonzero(np.isclose(d.controls[:, 0], 0.9) & np.isclose(d.controls[:, 1], 0.3, atol=0.02))[0]
    assert d.feasible[side]
    assert arc_clearance_m(*d.controls[side], (5.0, 0.0), (-1.0, 0.0), combined, 3.0, 0.4) > 1.0
    assert d.mode == "feasible" and cmd.steer_rad != 0.0 and cmd.speed_mps > 0.0


def test_crossing_pedestrian_makes_exactly_the_colliding_controls_infeasible():
    config = GVOConfig(car=INSTANT, margin_m=0.1)
    ctl = Controller(config, EXACT_CV)
    robot = RobotState(0.0, 0.0, 0.0, 0.6, 0.0)
    ped_xy, ped_vel = (3.0, -2.0), (0.0, 1.0)  # crosses the robot's line at x = 3 m at t = 2 s
    ctl.step(robot, [walker(1, ped_xy, ped_vel)], (10.0, 0.0))
    d = ctl.debug
    combined = config.car.radius_m + PERSON_RADIUS_M + config.margin_m + ctl.pad_m

    # by hand, straight at u: d(t)^2 = (u t - 3)^2 + (t - 2)^2, smallest at t* = (3u + 2) / (u^2 + 1)
    def straight_min(u):
        t = min((3 * u + 2) / (u * u + 1), config.horizon_s)
        return math.hypot(u * t - 3, t - 2)

    for u, feasible in ((1.2, False), (1.05, False), (0.9, True), (0.3, True), (0.0, True)):
        k = np.flatnonzero(np.isclose(d.controls[:, 0], u) & (d.controls[:, 1] == 0.0))[0]
        assert (straight_min(u) > combined) == feasible == bool(d.feasible[k]), u
    # every control: the check agrees with a 1 ms brute force on the exact arcs, except within
    # 5 cm of the boundary (the car model's first step averages the old and new speed, ~2 cm here,
    # and the chord allowance adds 1.2 cm)
    clearance = np.array([arc_clearance_m(u, s, ped_xy, ped_vel, combined, 3.0, 0.4) for u, s in d.controls])
    clear = np.abs(clearance) > 0.05
    assert clear.sum() > 0.9 * clearance.size
    np.testing.assert_array_equal(d.feasible[clear], clearance[clear] > 0)
    assert 0 < d.feasible.sum() < d.feasible.size


def test_stopping_margin_takes_a_tight_gap_slowly():
    """A person standing 18 cm outside the straight path's combined radius, 0.4 m ahead. A control at
    speed v needs v * 0.1 s + v^2 / 4 m/s^2 more room while it could still stop (0.1 s + v / 2 m/s^2):
    straight on is feasible up to 0.6 m/s (15 cm) and not from 0.75 m/s (22 cm); without the margin,
    all of it is."""
    car = CarConfig(speed_max_mps=1.2, accel_max_mps2=1e4, brake_max_mps2=2.0, steer_rate_max_radps=1e4)
    config = GVOConfig(car=car, margin_m=0.1)
    ctl = Controller(config, EXACT_CV)
    combined = config.car.radius_m + PERSON_RADIUS_M + config.margin_m + ctl.pad_m
    robot = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    standing = walker(1, (0.4, combined + 0.18), (0.0, 0.0))
    ctl.step(robot, [standing], (10.0, 0.0))
    straight = ctl.debug.controls[:, 1] == 0.0
    speeds = ctl.debug.controls[straight, 0]
    np.testing.assert_array_equal(ctl.debug.feasible[straight], speeds <= 0.6 + 1e-9)
    off = Controller(replace(config, stop_margin_gain=0.0), EXACT_CV)
    off.step(robot, [standing], (10.0, 0.0))
    assert off.debug.feasible[straight].all()
    # the margin lasts only while the control could stop: the same person 3 m ahead leaves it all open
    ctl.step(robot, [walker(1, (3.0, combined + 0.18), (0.0, 0.0))], (10.0, 0.0))
    assert ctl.debug.feasible[straight].all()
    # someone already inside the margin behind the robot: driving away at full speed stays feasible
    behind = walker(2, (-0.6, 0.0), (0.0, 0.0))
    ctl.step(robot, [behind], (10.0, 0.0))
    full = straight & (ctl.debug.controls[:, 0] == config.car.speed_max_mps)
    assert ctl.debug.feasible[full].all()


def _drive(ctl, robot, goal, entities_at, seconds, dt_s=0.1):
    """Closed loop with the car model; entities_at(t_s) -> entity list. Returns the robot path (n, 2)."""
    path = [(robot.x_m, robot.y_m)]
    for i in range(round(seconds / dt_s)):
        cmd = ctl.step(robot, entities_at(i * dt_s), goal)
        robot = car_step(robot, cmd.speed_mps, cmd.steer_rad, dt_s, ctl.config.car)
        path.append((robot.x_m, robot.y_m))
        if math.dist(path[-1], goal) < 0.3:
            break
    return np.asarray(path)


def _crosses(path, a_of_t, b_of_t, dt_s=0.1) -> bool:
    """Whether the path crosses the moving segment a(t) b(t) between members."""
    for i in range(len(path) - 1):
        a0, b0, a1, b1 = a_of_t(i * dt_s), b_of_t(i * dt_s), a_of_t((i + 1) * dt_s), b_of_t((i + 1) * dt_s)
        s0 = (b0[0] - a0[0]) * (path[i][1] - a0[1]) - (b0[1] - a0[1]) * (path[i][0] - a0[0])
        s1 = (b1[0] - a1[0]) * (path[i + 1][1] - a1[1]) - (b1[1] - a1[1]) * (path[i + 1][0] - a1[0])
        if s0 * s1 < 0:
            lam = s0 / (s0 - s1)
            a, b = a0 + lam * (a1 - a0), b0 + lam * (b1 - b0)
            p = path[i] + lam * (path[i + 1] - path[i])
            u = np.dot(p - a, b - a) / np.dot(b - a, b - a)
            if 0.0 <= u <= 1.0:
                return True
    return False


def test_group_walking_side_by_side_is_never_split():
    # Two people 1.2 m apart walk toward the robot. A small robot with no margin would fit
    # through the 0.7 m gap between them, and does when they are two persons; as one group
    # it goes around.
    car = CarConfig(radius_m=0.2)
    config = GVOConfig(car=car, margin_m=0.0, sigma_gain=0.0, comfort_m=0.0)
    vel = np.array([-0.5, 0.0])

    def member(y, t_s):
        return np.array([9.0, y]) + vel * t_s

    def tracks(t_s):
        stamp = math.floor(t_s / DT_S) * DT_S  # observed at 2.5 Hz
        return [np.stack([member(y, stamp - DT_S), member(y, stamp)]) for y in (-0.6, 0.6)], stamp

    def as_group(t_s):
        hist, stamp = tracks(t_s)
        return [group_entity(7, np.stack(hist), stamp, DT_S)]

    def as_persons(t_s):
        hist, stamp = tracks(t_s)
        return [Entity(i, "person", 1, h, PERSON_RADIUS_M, stamp, DT_S) for i, h in enumerate(hist)]

    goal = (16.0, 0.0)
    start = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    a_of_t, b_of_t = (lambda t: member(-0.6, t)), (lambda t: member(0.6, t))
    ctl = Controller(config)
    path = _drive(ctl, start, goal, as_persons, 25.0)
    assert _crosses(path, a_of_t, b_of_t)  # the scenario is a real test: individuals get split
    ctl = Controller(config)
    ctl.step(start, as_group(0.0), goal)
    assert set(ctl.debug.obstacle_entity.tolist()) == {0}  # one obstacle (a hull of rows) for the group
    path = _drive(ctl, start, goal, as_group, 25.0)
    assert not _crosses(path, a_of_t, b_of_t)
    assert math.dist(path[-1], goal) < 0.3  # and it still gets there, around the group
    t = np.arange(len(path)) * 0.1
    gaps = [np.min(np.hypot(*(path - np.array([member(y, ti) for ti in t])).T)) for y in (-0.6, 0.6)]
    assert min(gaps) > car.radius_m + PERSON_RADIUS_M


def test_trap_nothing_feasible_breaks_ties_toward_slowing():
    # People close in on the robot from all sides at 1 m/s, 0.9 m away: every control collides
    # within the first interval, so every time to collision ties. "Longest time to collision,
    # ties to the preferred control" would drive on at full speed.
    config = GVOConfig()
    ctl = Controller(config)
    robot = RobotState(0.0, 0.0, 0.0, 1.0, 0.0)
    angles = np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False)
    ring = [walker(i, 0.9 * np.array([math.cos(a), math.sin(a)]), -np.array([math.cos(a), math.sin(a)]))
            for i, a in enumerate(angles)]
    cmd = ctl.step(robot, ring, (10.0, 0.0))
    d = ctl.debug
    assert d.mode == "fallback" and not d.feasible.any()
    tied = d.ttc_s >= d.ttc_s.max() - config.tie_ttc_s
    pref_dist = (d.controls[:, 0] - d.preferred.speed_mps) ** 2 + (d.controls[:, 1] - d.preferred.steer_rad) ** 2
    naive = int(np.argmin(np.where(tied, pref_dist, np.inf)))
    assert d.controls[naive, 0] == config.car.speed_max_mps  # the trap is real here
    assert cmd.speed_mps == 0.0 == d.controls[tied, 0].min()


def test_trap_fallback_does_not_speed_up_into_a_crowd():
    """In a corridor of people with a wall of walkers coming from ahead and one runner from behind,
    nothing is feasible and driving ahead at full speed has the longest time to collision. Taken,
    it brakes into the wall a moment later (the braking contacts of the MuJoCo fault suite). The
    fallback keeps to controls up to fallback_speed_max_mps. (The stopping margin, off here, makes fast
    controls collide sooner and so defends against the same trap; it is on in the last check.)"""
    people = [walker(0, (-2.0, 0.0), (1.8, 0.0))]
    people += [walker(1 + i, (4.0, y), (-1.2, 0.0)) for i, y in enumerate(np.linspace(-4.0, 4.0, 17))]
    people += [
        walker(30 + 2 * i + (side > 0), (x, 1.2 * side), (0.0, 0.0))
        for i, x in enumerate(np.linspace(-1.0, 4.0, 8))
        for side in (-1, 1)
    ]
    robot, goal = RobotState(0.0, 0.0, 0.0, 0.6, 0.0), (10.0, 0.0)
    config = replace(GVOConfig(), stop_margin_gain=0.0)
    uncapped = Controller(replace(config, fallback_speed_max_mps=config.car.speed_max_mps))
    fast = uncapped.step(robot, people, goal)
    assert uncapped.debug.mode == "fallback" and fast.speed_mps == config.car.speed_max_mps  # the trap is real
    ctl = Controller(config)
    cmd = ctl.step(robot, people, goal)
    assert ctl.debug.mode == "fallback"
    assert cmd.speed_mps <= config.fallback_speed_max_mps
    default = Controller(GVOConfig())
    assert default.step(robot, people, goal).speed_mps <= config.fallback_speed_max_mps
    slow = ctl.controls[:, 0] <= config.fallback_speed_max_mps
    assert ctl.debug.ttc_s[ctl.debug.chosen] >= ctl.debug.ttc_s[slow].max() - config.tie_ttc_s


def test_trap_goal_straight_behind_turns_around_instead_of_driving_away():
    config = GVOConfig()
    robot = RobotState(0.0, 0.0, 0.0, 0.0, 0.0)
    goal = (-6.0, 0.0)
    pref = preferred_control(robot, np.array(goal), config.car, config.goal_tolerance_m)
    assert abs(pref.steer_rad) == config.car.steer_max_rad  # pure pursuit would give 0 here
    ctl = Controller(config)
    cmd = ctl.step(robot, [], goal)
    assert abs(cmd.steer_rad) > 0.5 * config.car.steer_max_rad
    path = _drive(Controller(config), robot, goal, lambda t: [], 20.0)
    assert math.dist(path[-1], goal) < 0.3
    assert np.max(path[:, 0]) < 2.0  # it turned around, it did not drive off


def test_sg_lstm_model_file_plugs_into_the_controller():
    """The shipped int8 SG-LSTM file behind the GVO predictor interface: finite, shaped, used by step()."""
    from edge.paths import model_path
    from edge.predict.registry import make_predictor

    path = model_path("sg-lstm", "eth", "standard")
    predictor = make_predictor("sg-lstm", model_path=str(path))
    assert (predictor.obs_len, predictor.pred_len) == (8, 12)
    obs = np.stack([np.stack([np.arange(8) * 0.5, np.full(8, y)], axis=1) for y in (0.0, 3.0)])  # (2, 8, 2)
    mean, sigma = predictor.predict(obs)
    assert mean.shape == (2, 12, 2) and sigma.shape == (2, 12, 2)
    assert np.all(np.isfinite(mean)) and np.all(sigma > 0)
    assert mean[0, -1, 0] > obs[0, -1, 0]  # a walker keeps walking forward


def test_bad_gvo_configs_are_refused_with_the_field_named():
    from edge.plan.config import ConfigError

    for data, field in (
        ({"horizon_s": 1e308}, "plan segments"),  # found by sgnav bench fuzz: an OverflowError before
        ({"horizon_s": 3.1}, "whole multiple"),
        ({"margin_m": -1.0}, "margin_m"),
        ({"no_such_key": 1}, "no_such_key"),
    ):
        with pytest.raises(ConfigError, match=field):
            GVOConfig.from_dict(data)
    with pytest.raises(ConfigError):
        GVOConfig.from_dict([1, 2])
