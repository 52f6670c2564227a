"""Static obstacles: rectangles and range blobs as disks, and the controller going round them."""

import math

import numpy as np
import pytest

from edge.entities import PERSON_RADIUS_M, Entity
from edge.plan.config import GVOConfig
from edge.plan.gvo import Controller
from edge.plan.kinematics import RobotState, Rollout, car_step
from edge.plan.obstacles import build_obstacles
from edge.plan.static_obstacles import blob_disks, escape_ttc_s, rectangle_disks
from edge.predict.registry import ConstantVelocityPredictor


def _covered(points: np.ndarray, xy: np.ndarray, r: np.ndarray) -> np.ndarray:
    d = np.hypot(points[:, None, 0] - xy[None, :, 0], points[:, None, 1] - xy[None, :, 1])
    return np.any(d <= r[None, :] + 1e-9, axis=1)


def test_rectangle_disks_cover_the_rectangle_with_a_chain_along_its_long_side():
    yaw = 0.7
    xy, r = rectangle_disks(np.array([[1.0, -2.0]]), np.array([[1.25, 0.1]]), np.array([yaw]))
    assert xy.shape == (5, 2) and r.shape == (5,)  # a 2.5 m wall: five pieces of 0.5 m
    np.testing.assert_allclose(r, math.hypot(0.25, 0.1))
    u, v = np.meshgrid(np.linspace(-1.25, 1.25, 101), np.linspace(-0.1, 0.1, 11))
    c, s = math.cos(yaw), math.sin(yaw)
    pts = np.column_stack([1.0 + c * u.ravel() - s * v.ravel(), -2.0 + s * u.ravel() + c * v.ravel()])
    assert _covered(pts, xy, r).all()
    # a pole is one disk through its corners; the long side may be y
    xy, r = rectangle_disks(np.array([[0.0, 0.0], [3.0, 0.0]]), np.array([[0.05, 0.05], [0.1, 0.9]]), np.zeros(2))
    assert r[0] == pytest.approx(math.hypot(0.05, 0.05)) and xy.shape == (5, 2)
    np.testing.assert_allclose(xy[1:, 0], 3.0)  # the bench along y: its chain runs along y
    with pytest.raises(ValueError, match="centres"):
        rectangle_disks(np.zeros((2, 2)), np.zeros((1, 2)), np.zeros(2))


def test_blob_disks_span_width_across_and_depth_along_the_line_of_sight():
    # a blob 2 m wide straight ahead at 4 m: its chain runs across the line of sight (along y)
    xy, r = blob_disks(np.array([[4.0, 0.0]]), np.array([2.0]), np.array([0.1]), (0.0, 0.0))
    assert xy.shape == (4, 2)
    np.testing.assert_allclose(xy[:, 0], 4.0, atol=1e-12)
    assert xy[:, 1].min() == pytest.approx(-0.75) and xy[:, 1].max() == pytest.approx(0.75)
    # one beam wide still has a body
    _, r = blob_disks(np.array([[0.0, 3.0]]), np.array([0.0]), np.array([0.0]), (0.0, 0.0))
    assert r[0] == pytest.approx(math.hypot(0.05, 0.05))


def test_static_rows_stay_put_with_the_robot_radius_in_their_contact():
    cfg = GVOConfig()
    times = np.arange(16) * 0.2
    person = Entity(7, "person", 1, np.array([[5.0, 5.0], [5.0, 5.4]]), PERSON_RADIUS_M, 0.0, 0.4)
    obst = build_obstacles(
        [person], ConstantVelocityPredictor(), np.array([1.0, 0.0]), 0.0, times, cfg, 0.0,
        np.array([[3.0, 0.0], [1.0, 4.0]]), np.array([0.1, 0.3]),
    )
    assert obst.count == 3
    np.testing.assert_array_equal(obst.entity_index, [0, -1, -1])
    np.testing.assert_allclose(obst.centres_m[1], np.tile([2.0, 0.0], (16, 1)))  # relative to the robot
    np.testing.assert_allclose(obst.contact_m[1:], cfg.car.radius_m + np.array([0.1, 0.3]))
    np.testing.assert_allclose(obst.radii_m[1:], (cfg.car.radius_m + np.array([[0.1], [0.3]]) + cfg.margin_m)
                               * np.ones((1, 16)))
    with pytest.raises(ValueError, match="static_radius_m"):
        build_obstacles([], ConstantVelocityPredictor(), np.zeros(2), 0.0, times, cfg, 0.0, np.zeros((2, 2)), None)
    with pytest.raises(ValueError, match="finite"):
        build_obstacles([], ConstantVelocityPredictor(), np.zeros(2), 0.0, times, cfg, 0.0,
                        np.array([[np.nan, 0.0]]), np.array([0.1]))


def _drive_past(ctl, static_xy, static_r, goal=(8.0, 0.0), seconds=30.0):
    """Closed loop with the car model from the origin, facing +x; -> the path (n, 2)."""
    robot = RobotState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    path = [(robot.x_m, robot.y_m)]
    for _ in range(round(seconds / 0.1)):
        cmd = ctl.step(robot, [], goal, static_xy_m=static_xy, static_radius_m=static_r)
        robot = car_step(robot, cmd.speed_mps, cmd.steer_rad, 0.1, ctl.config.car)
        path.append((robot.x_m, robot.y_m))
        if math.dist(path[-1], goal) < 0.3:
            break
    return np.asarray(path)


def _clearance_m(path, static_xy, static_r) -> float:
    d = np.hypot(path[:, None, 0] - static_xy[None, :, 0], path[:, None, 1] - static_xy[None, :, 1])
    return float((d - static_r[None, :]).min())


def test_a_pole_on_the_straight_line_makes_the_robot_go_round_it():
    ctl = Controller(GVOConfig())
    goal = (8.0, 0.0)
    pole_xy, pole_r = np.array([[3.0, 0.0]]), np.array([math.hypot(0.05, 0.05)])
    path = _drive_past(ctl, pole_xy, pole_r, goal)
    assert math.dist(path[-1], goal) < 0.3, "the robot never reached the goal"
    clearance = _clearance_m(path, pole_xy, pole_r)
    assert clearance > ctl.config.car.radius_m, f"the robot touched the pole (clearance {clearance:.2f} m)"
    assert np.abs(path[:, 1]).max() > 0.3  # it left the straight line
    # without the pole, the same controller drives straight through where it stands
    ctl.reset()
    cmd = ctl.step(RobotState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0), [], goal)
    assert cmd.steer_rad == 0.0


@pytest.mark.parametrize("kind", ["bench", "wall"])
def test_a_bench_or_a_wall_across_the_path_is_no_dead_end(kind):
    """Held controls that creep straight at it stay feasible for the horizon until only standing is left;
    the escape rule keeps a full-lock turn away open, so the robot goes round instead of stopping there."""
    half = (0.9, 0.25) if kind == "bench" else (1.25, 0.1)
    xy, r = rectangle_disks(np.array([[3.0, 0.3]]), np.array([half]), np.array([0.5 * math.pi]))
    ctl = Controller(GVOConfig())
    path = _drive_past(ctl, xy, r)
    assert math.dist(path[-1], (8.0, 0.0)) < 0.3, f"stuck at {path[-1]} before the {kind}"
    assert _clearance_m(path, xy, r) > ctl.config.car.radius_m


def test_escape_rule_flags_standing_too_close_ahead_never_abeam():
    car = GVOConfig().car
    times = np.arange(16) * 0.2
    speeds, steers = np.array([1.0, 0.0, 0.5]), np.array([0.0, 0.0, car.steer_max_rad])
    rel, heading = Rollout(car, 0.2, 15, 2).run(RobotState(0.0, 0.0, 0.0, 1.0, 0.0, 0.0), speeds, steers)
    r_min, radius = car.turn_radius_min_m, 0.6
    ahead = escape_ttc_s(rel, heading, np.array([[3.0, 0.0]]), np.array([radius]), r_min, times)
    room_m = math.sqrt(radius**2 + 2.0 * r_min * radius)  # 1.03 m: the least distance to stand with it dead ahead
    # straight on at 1 m/s: flagged at the first sample closer than that room, long before any contact
    first = float(np.flatnonzero(3.0 - rel[:, 0, 0] < room_m)[0]) * 0.2
    assert ahead[0] == pytest.approx(first) and ahead[0] < 2.4
    assert math.isinf(ahead[1])  # braking to a stop 0.25 m on leaves all the room it needs
    abeam = escape_ttc_s(rel, heading, np.array([[1.5, 0.7]]), np.array([0.1]), r_min, times)
    assert math.isinf(abeam[0])  # passing beside it: the turn away stays open


def test_stopped_at_the_margin_beside_clutter_the_robot_gets_past_after_patience():
    """A fallback can leave the robot standing just outside a bin's margin with the bin ahead to its right:
    every forward arc closes in on the margin, and clutter never moves off. After patience_s it moves on
    with the static rows at their hard floor (robot + disk + tight margin), without touching."""
    cfg = GVOConfig()
    bin_r = math.hypot(0.25, 0.25)
    ctl = Controller(cfg)
    margin_radius = cfg.car.radius_m + bin_r + cfg.margin_m + ctl.pad_m
    bearing = math.radians(-70.0)
    xy = np.array([[(margin_radius + 0.005) * math.cos(bearing), (margin_radius + 0.005) * math.sin(bearing)]])
    robot = RobotState(0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    first = ctl.step(robot, [], (6.0, 0.0), static_xy_m=xy, static_radius_m=np.array([bin_r]))
    assert first.speed_mps == 0.0  # no way on at the full margin
    path = _drive_past(ctl, xy, np.array([bin_r]), goal=(6.0, 0.0))
    assert math.dist(path[-1], (6.0, 0.0)) < 0.3
    floor = cfg.car.radius_m + bin_r + cfg.tight_margin_m
    centre_m = float(np.hypot(path[:, 0] - xy[0, 0], path[:, 1] - xy[0, 1]).min())
    assert floor - 0.01 < centre_m < margin_radius  # it crossed the margin, never the floor
