"""The free-space rule: what the sensors covered lately, and a controller that does not drive into the rest."""

import math
from dataclasses import replace

import numpy as np
import pytest
from scan_cast import cast

from edge.entities import PERSON_RADIUS_M, Entity
from edge.perception.scan import LaserScan
from edge.plan.free_space import FreeSpace, FreeSpaceConfig, FreeSpaceMap, view_from_camera, view_from_scan
from edge.plan.gvo import Controller
from edge.plan.kinematics import RobotState
from firmware_bridge.errors import ConfigError

CFG = FreeSpaceConfig()
FOOTPRINT_M = 0.35
HFOV = math.radians(73.0)


def with_ranges(scan: LaserScan, ranges: np.ndarray, stamp_s: float | None = None) -> LaserScan:
    return replace(scan, ranges_m=np.asarray(ranges, dtype=np.float32),
                   stamp_s=scan.stamp_s if stamp_s is None else stamp_s)


def sector(scan: LaserScan, from_deg: float, to_deg: float) -> np.ndarray:
    """(n_beams,) bool: the beams from from_deg counter-clockwise to to_deg (sensor frame)."""
    turn = np.mod(scan.angles_rad() - math.radians(from_deg), 2.0 * math.pi)
    return turn <= math.radians((to_deg - from_deg) % 360.0)


def blinded(scan: LaserScan, from_deg: float, to_deg: float, value=np.nan, stamp_s=None) -> LaserScan:
    r = np.array(scan.ranges_m, copy=True)
    r[:, sector(scan, from_deg, to_deg)] = value
    return with_ranges(scan, r, stamp_s)


def dropouts(scan: LaserScan, share: float, seed: int = 0) -> LaserScan:
    r = np.array(scan.ranges_m, copy=True)
    r[np.random.default_rng(seed).random(r.shape) < share] = np.nan
    return with_ranges(scan, r)


def polar(bearing_deg: float, dist_m: float, origin=(0.0, 0.0)) -> np.ndarray:
    a = math.radians(bearing_deg)
    return np.array([[origin[0] + dist_m * math.cos(a), origin[1] + dist_m * math.sin(a)]])


def free(space: FreeSpace, point, centre=(0.0, 0.0)) -> bool:
    return bool(space.known_free(point, centre, FOOTPRINT_M)[0])


def one_sweep(scan: LaserScan, pose=(0.0, 0.0, 0.0)) -> FreeSpace:
    space = FreeSpaceMap(CFG)
    space.add(scan.stamp_s, pose, scan)
    return space.at(scan.stamp_s)


def test_a_sweep_is_known_all_round_despite_dropouts_and_ends_at_each_return():
    scan = dropouts(cast(cylinders=[(2.0, 0.0, 0.25, 1.7), (0.0, -3.0, 0.25, 1.7)]), 0.01)
    view = view_from_scan(scan, (0.0, 0.0, 0.0), CFG)
    assert view.known.all()  # 1 % single-beam dropouts never leave a 5-degree bin unread
    ahead = int((math.pi + 0.0) // view.bin_rad)  # the bin starting at bearing 0
    assert view.blocked[ahead] and view.free_m[ahead] == pytest.approx(1.75, abs=0.03)
    assert not view.blocked[ahead + 18] and view.free_m[ahead + 18] > 29.0  # left: nothing within range
    assert view.blocked.sum() == 6  # +-7.2 deg at 2 m: 4 bins, +-4.8 deg at 3 m: 2
    space = one_sweep(scan)
    assert free(space, polar(0.0, 1.5))  # before the person
    assert free(space, polar(0.0, 3.0))  # behind her: an obstacle's business (the tracker's), not this rule's
    assert free(space, polar(90.0, 5.0))


def test_an_unread_sector_is_unknown_unless_an_earlier_sweep_within_the_hold_read_it():
    clear = cast(stamp_s=1.0)
    blind = blinded(cast(stamp_s=1.1), 30.0, 90.0, stamp_s=1.1)
    alone = one_sweep(blind)
    assert not free(alone, polar(60.0, 1.0))
    assert free(alone, polar(60.0, 0.3))  # inside the robot's own footprint
    assert free(alone, polar(0.0, 1.0)) and free(alone, polar(120.0, 1.0))
    space = FreeSpaceMap(CFG)
    space.add(1.0, (0.0, 0.0, 0.0), clear)
    space.add(1.1, (0.0, 0.0, 0.0), blind)
    space.add(1.1, (0.0, 0.0, 0.0), blind)  # the same sweep again: not a new view
    assert space.sweeps == 2
    assert free(space.at(1.1), polar(60.0, 1.0))  # the earlier sweep, 0.1 s old, read it
    assert not free(space.at(1.0 + CFG.hold_s + 0.01), polar(60.0, 1.0))  # forgotten after the hold
    assert free(space.at(1.0 + CFG.hold_s + 0.01), polar(0.0, 1.0))  # the blind sweep is still recent


def test_an_earlier_sweep_is_asked_in_its_own_frame():
    # sweep A from the origin facing +x; sweep B after moving 1 m and turning left 90 deg, its 30-90 deg
    # sector unread: absolute bearings 120-180 deg from B
    a = cast(cylinders=[(-1.0, 3.0, 0.25, 1.7)], stamp_s=0.0)
    b = blinded(cast(stamp_s=0.1), 30.0, 90.0, stamp_s=0.1)
    space = FreeSpaceMap(CFG)
    space.add(0.0, (0.0, 0.0, 0.0), a)
    space.add(0.1, (1.0, 0.0, math.pi / 2), b)
    now = space.at(0.1)
    left_of_b = polar(150.0, 1.0, origin=(1.0, 0.0))  # B could not read it, A did (its sensor at the origin)
    assert free(now, left_of_b, centre=(1.0, 0.0))
    assert not free(FreeSpace(0.1, now.views[:1]), left_of_b, centre=(1.0, 0.0))
    assert free(now, polar(60.0, 2.0, origin=(1.0, 0.0)), centre=(1.0, 0.0))  # B's -30 deg: read


def test_a_smudge_reads_nothing_and_the_camera_covers_only_its_view():
    smudge = blinded(cast(), -20.0, 20.0, value=0.08)  # a constant reading nearer than near_m: the window
    assert not free(one_sweep(smudge), polar(0.0, 1.0))
    assert free(one_sweep(blinded(cast(), -20.0, 20.0, value=0.5)), polar(0.0, 1.0))  # a real return at 0.5 m
    camera = view_from_camera(0.0, (0.0, 0.0, 0.0), HFOV, 12.0, (0.34, 0.0, 0.03), CFG)
    assert camera.known.all() and not camera.blocked.any() and camera.free_m.max() == 12.0
    space = FreeSpace(0.0, (camera,))
    assert free(space, polar(0.0, 3.0)) and free(space, polar(30.0, 3.0))
    assert not free(space, polar(60.0, 3.0)) and not free(space, polar(0.0, 13.0))
    both = FreeSpaceMap(CFG, scans=True, camera_view=(HFOV, 12.0, (0.34, 0.0, 0.03)))
    both.add(0.0, (0.0, 0.0, 0.0), smudge, image=True)  # the camera sees through the LiDAR's smudge
    assert free(both.at(0.0), polar(0.0, 1.0)) and both.images == 1 and both.sweeps == 1


def test_free_space_configs_are_refused_by_name():
    for values, needle in (
        ({"bin_deg": 7.0}, "bin_deg"), ({"rings": 0}, "rings"), ({"unknown_fraction": 1.0}, "unknown_fraction"),
        ({"hold_s": 0.0}, "hold_s"), ({"near_m": -1.0}, "near_m"), ({"bins": 3}, "unknown key"),
    ):
        with pytest.raises(ConfigError, match=needle):
            FreeSpaceConfig.from_dict(values)
    with pytest.raises(ConfigError, match="sweeps, a camera view"):
        FreeSpaceMap(scans=False)
    with pytest.raises(TypeError, match="FreeSpace"):
        Controller().step(RobotState(0.0, 0.0, 0.0, 0.0, 0.0), [], (5.0, 0.0), free_space=object())


# ---- the controller ------------------------------------------------------------------------------------


def _step(controller: Controller, state: RobotState, goal, space=None, entities=()):
    cmd = controller.step(state, list(entities), goal, free_space=space)
    return cmd, controller.debug


def _head(scan: LaserScan) -> LaserScan:
    """The sweep as the Go2's head LiDAR would report it: from 0.28 m ahead of the base."""
    return replace(scan, mount_m=(0.28, 0.0, 0.37))


def test_the_robot_does_not_drive_into_a_sector_nobody_sees():
    ctl = Controller()
    ahead_blind = one_sweep(_head(blinded(cast(), -40.0, 40.0)))
    for speed in (0.0, 1.0):  # standing, it stays; driving at 1 m/s, it brakes
        cmd, dbg = _step(ctl, RobotState(0.0, 0.0, 0.0, speed, 0.0), (8.0, 0.0), ahead_blind)
        assert cmd.speed_mps == 0.0
        moving = dbg.controls[:, 0] > 0
        assert dbg.unseen[moving].all() and not dbg.unseen[~moving].any()  # stopping is always allowed
    # the goal ahead-left, the left front unread (10-100 deg): every way on takes the body's left side into
    # the sector, so it stands; the left side unread (45-135 deg): it turns away from the sector, or stands
    states = (RobotState(0.0, 0.0, 0.0, 0.0, 0.0), RobotState(0.0, 0.0, 0.0, 1.0, 0.0),
              RobotState(0.0, 0.0, 0.0, 0.5, 0.3))
    front_left_blind = one_sweep(_head(blinded(cast(), 10.0, 100.0)))
    left_blind = one_sweep(_head(blinded(cast(), 45.0, 135.0)))
    for state in states:
        free_cmd, _ = _step(ctl, state, (0.5, 2.0))
        assert free_cmd.steer_rad > 0.3 and free_cmd.speed_mps == 1.0
        cmd, dbg = _step(ctl, state, (0.5, 2.0), front_left_blind)
        assert cmd.speed_mps == 0.0
        cmd, dbg = _step(ctl, state, (0.5, 2.0), left_blind)
        assert dbg.unseen.any() and not dbg.unseen[dbg.chosen] and cmd.steer_rad < 0.0
    # what lies behind does not matter to a robot driving ahead
    state = RobotState(0.0, 0.0, 0.0, 0.8, 0.0)
    rear_cmd, dbg = _step(ctl, state, (8.0, 1.0), one_sweep(_head(blinded(cast(), 135.0, 225.0))))
    assert not dbg.unseen.any() and rear_cmd == _step(ctl, state, (8.0, 1.0))[0] and rear_cmd.speed_mps > 0.5


def _crowd(rng: np.random.Generator, n: int):
    """n people 1-5 m around the robot, walking at up to 1.2 m/s; their sweep with 1 % dropouts."""
    bearing = rng.uniform(-math.pi, math.pi, n)
    dist = rng.uniform(1.0, 5.0, n)
    xy = np.stack([dist * np.cos(bearing), dist * np.sin(bearing)], axis=1)
    vel = rng.uniform(-1.2, 1.2, (n, 2))
    entities = []
    for i in range(n):
        history = np.stack([xy[i] - 0.4 * vel[i], xy[i]])
        entities.append(Entity(i, "person", 1, history, PERSON_RADIUS_M, 0.0, 0.4))
    scan = dropouts(cast(cylinders=[(x, y, 0.22, 1.7) for x, y in xy]), 0.01, seed=int(rng.integers(1 << 30)))
    scan = _head(scan)  # cast from the base, reported from the head: returns 0.28 m off, and it matters not
    return entities, scan


def test_a_normal_sweep_with_people_around_leaves_gvo_choice_alone():
    rng = np.random.default_rng(4)
    same = limited = moving = 0
    trials = 40
    for _ in range(trials):
        entities, scan = _crowd(rng, int(rng.integers(4, 12)))
        state = RobotState(0.0, 0.0, 0.0, float(rng.uniform(0.0, 1.0)), 0.0)
        goal = (8.0, float(rng.uniform(-3.0, 3.0)))
        plain, _ = _step(Controller(), state, goal, None, entities)
        ruled, dbg = _step(Controller(), state, goal, one_sweep(scan), entities)
        same += ruled == plain
        limited += bool(dbg.unseen.any())
        moving += ruled.speed_mps > 0.0
    assert same >= trials - 1 and limited <= 1  # returns are the tracker's obstacles: the rule stays out of it
    assert moving >= trials // 2  # and the robot does not freeze among people


def test_a_camera_alone_keeps_the_robot_from_hard_turns_at_speed_only():
    space = FreeSpaceMap(CFG, scans=False, camera_view=(HFOV, 12.0, (0.34, 0.0, 0.03)))
    space.add(0.0, (0.0, 0.0, 0.0), None, image=True)
    free = space.at(0.0)
    assert not free.all_round  # a forward camera never sees beside the robot: the front edge alone is checked
    ctl = Controller()
    state = RobotState(0.0, 0.0, 0.0, 1.0, 0.0)
    cmd, dbg = _step(ctl, state, (8.0, 0.5), free)
    assert cmd == _step(ctl, state, (8.0, 0.5))[0] and not dbg.unseen.any()  # steering ramps: all in view
    turning = RobotState(0.0, 0.0, 0.0, 1.0, 0.5)  # already at 0.5 rad left
    _, dbg = _step(ctl, turning, (8.0, 0.5), free)
    speed, steer = dbg.controls[:, 0], dbg.controls[:, 1]
    assert dbg.unseen[(speed > 0) & (steer == steer.max())].all()  # full lock from 1 m/s: out of view
    assert not dbg.unseen[steer < 0.45].any()  # straighter: in view
    _, dbg = _step(ctl, RobotState(0.0, 0.0, 0.0, 0.25, 0.5), (8.0, 0.5), free)
    assert not dbg.unseen[speed <= 0.25].any()  # slowly, even full lock stays in view
