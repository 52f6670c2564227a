"""The sim LiDAR against geometry worked out by hand: a wall, a person's capsule, the robot's own body."""

import math

import numpy as np
import pytest

from edge.perception.scan import LaserScan, ScanError
from firmware_bridge.errors import ConfigError
from sim.robot.world import Go2World
from sim.robot.world_objects import PersonBody, StaticBox
from sim.sensors.lidar import Lidar, LidarConfig
from sim.sensors.range_check import BandCounts, add_sweep, match, run_range_check
from sim.suites.bench_lidar import run_lidar_bench

EXACT = LidarConfig(noise_m=0.0, dropout=0.0)


def _ray(lidar: Lidar, ring: int, beam: int) -> tuple[np.ndarray, np.ndarray]:
    """World origin and unit direction of one beam, from the base pose the sim holds now."""
    d = lidar.world.data
    rot = d.xmat[lidar.world.base_body].reshape(3, 3)
    origin = d.xpos[lidar.world.base_body] + rot @ np.asarray(lidar.config.mount_m)
    el = lidar.elevations_rad[ring]
    az = lidar.angle_min_rad + lidar.angle_increment_rad * beam
    return origin, rot @ np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])


def _beam_at(lidar: Lidar, azimuth_rad: float) -> int:
    return int(round((azimuth_rad - lidar.angle_min_rad) / lidar.angle_increment_rad)) % lidar.config.beams


def test_ranges_to_a_wall_and_a_capsule_within_a_centimetre():
    wall = StaticBox("wall", center_m=(3.1, 0.0, 2.0), half_size_m=(0.1, 2.0, 2.0))  # its face at x = 3.0, 4 m tall
    person = PersonBody(7, 7, x_m=0.28, y_m=1.0, radius_m=0.22, height_m=1.95)  # beside the mount
    lidar = Lidar(Go2World(persons=[person], boxes=[wall]), EXACT)
    dist, _ = lidar.cast()
    for ring in range(len(EXACT.elevations_deg)):
        origin, vec = _ray(lidar, ring, _beam_at(lidar, 0.0))
        t_wall = (3.0 - origin[0]) / vec[0]  # plane x = 3.0
        assert dist[ring, _beam_at(lidar, 0.0)] == pytest.approx(t_wall, abs=0.01)
        origin, vec = _ray(lidar, ring, _beam_at(lidar, math.pi / 2))
        # the capsule's cylinder in the plane: |o + t v - c|_xy = r, nearer root
        ox, oy = origin[0] - 0.28, origin[1] - 1.0
        a = vec[0] ** 2 + vec[1] ** 2
        b = 2 * (ox * vec[0] + oy * vec[1])
        c = ox * ox + oy * oy - 0.22**2
        t_cyl = (-b - math.sqrt(b * b - 4 * a * c)) / (2 * a)
        z = origin[2] + t_cyl * vec[2]
        assert 0.22 < z < 1.95 - 0.22  # on the straight part
        assert dist[ring, _beam_at(lidar, math.pi / 2)] == pytest.approx(t_cyl, abs=0.01)


def test_the_robot_never_sees_itself_and_empty_space_is_no_return():
    lidar = Lidar(Go2World(), EXACT)
    dist, geom = lidar.cast()
    assert np.all(dist == -1.0) and np.all(geom == -1)  # nothing but the robot (and the floor, below every ring)
    scan = lidar.scan(1.5)
    assert np.all(np.isposinf(scan.ranges_m)) and scan.valid().sum() == 0
    assert scan.stamp_s == 1.5 and scan.ranges_m.shape == (len(EXACT.elevations_deg), EXACT.beams)


def test_noise_dropouts_and_the_blind_zone_follow_rep_117():
    wall = StaticBox("wall", center_m=(1.1, 0.0, 1.0), half_size_m=(0.1, 30.0, 1.0))
    pole = StaticBox("pole", center_m=(-0.2, 0.0, 0.5), half_size_m=(0.02, 0.02, 0.5))  # 0.46 m behind the mount
    world = Go2World(boxes=[wall, pole])
    exact, _ = Lidar(world, EXACT).cast()
    config = LidarConfig(noise_m=0.02, dropout=0.1, range_min_m=0.7)
    scans = [Lidar(world, config, seed=s).scan(0.0) for s in range(20)]
    r = np.stack([s.ranges_m for s in scans]).astype(np.float64)  # (20, rings, beams)
    hit = np.broadcast_to(exact >= 0.0, r.shape)
    assert abs(np.isnan(r).mean() - 0.1) < 0.01  # dropouts
    near = hit & (np.broadcast_to(exact, r.shape) < 0.6) & ~np.isnan(r)
    assert near.any() and np.all(np.isneginf(r[near]))  # the pole, inside the blind zone
    far = hit & (np.broadcast_to(exact, r.shape) > 0.8) & np.isfinite(r)
    err = (r - exact)[far]
    assert abs(err.mean()) < 0.002 and err.std() == pytest.approx(0.02, rel=0.1)
    assert np.all(np.isposinf(r[~hit & ~np.isnan(r)]))


def test_points_come_back_where_the_wall_is():
    wall = StaticBox("wall", center_m=(3.1, 0.0, 1.0), half_size_m=(0.1, 5.0, 1.0))
    lidar = Lidar(Go2World(boxes=[wall]), EXACT)
    pts, where = lidar.scan(0.0).points_base_m()
    assert len(pts) > 100 and where.shape == (len(pts), 2)
    base_x = lidar.world.data.xpos[lidar.world.base_body][0]
    # the base is level to within the home pose's small tilt: points lie on x = 3.0 within 2 cm
    np.testing.assert_allclose(pts[:, 0] + base_x, 3.0, atol=0.02)


def test_bad_configs_and_scans_are_refused_by_name():
    for bad, word in (
        (dict(beams=4), "beams"), (dict(elevations_deg=(5.0, 2.0)), "elevations_deg"),
        (dict(dropout=1.0), "dropout"), (dict(range_min_m=40.0), "range_min_m"), (dict(noise_m=-1.0), "noise_m"),
    ):
        with pytest.raises(ConfigError, match=word):
            LidarConfig(**bad)
    good = dict(stamp_s=0.0, angle_min_rad=-math.pi, angle_increment_rad=2 * math.pi / 8, range_min_m=0.05,
                range_max_m=30.0, elevations_rad=np.zeros(1), ranges_m=np.ones((1, 8), dtype=np.float32))
    LaserScan(**good)
    for change, word in (
        (dict(ranges_m=np.ones(8, dtype=np.float32)), "ranges_m"),
        (dict(ranges_m=np.ones((1, 8), dtype=np.int32)), "floating"),
        (dict(ranges_m=-np.ones((1, 8), dtype=np.float32)), "negative"),
        (dict(elevations_rad=np.zeros(2)), "elevations_rad"),
        (dict(angle_increment_rad=1.0), "full turn"),
        (dict(stamp_s=float("nan")), "stamp_s"),
        (dict(range_max_m=0.01), "range_min_m < range_max_m"),
    ):
        with pytest.raises(ScanError, match=word):
            LaserScan(**{**good, **change})


def test_the_cost_bench_reports_every_pattern_it_casts():
    rows = run_lidar_bench(sweeps=3, patterns={"one ring": LidarConfig(beams=90, elevations_deg=(2.0,))})
    (row,) = rows
    assert row.rays == 90 and row.people > 30  # students03's busiest step
    assert 0 < row.p50_ms <= row.p99_ms
    assert row.us_per_ray == pytest.approx(row.p50_ms * 1e3 / 90, rel=0.01)


def test_the_detector_check_counts_by_band_and_matches_each_side_once():
    det = np.array([[1.0, 0.0], [1.1, 0.0], [4.0, 0.0], [8.0, 0.0]])
    truth = np.array([[1.05, 0.0], [4.2, 0.1], [7.0, 0.0], [3.0, 3.0]])
    md, mt = match(det, truth)
    np.testing.assert_array_equal(md, [True, False, True, False])  # 1.1 loses to 1.0; 8.0 is 1 m off
    np.testing.assert_array_equal(mt, [True, True, False, False])
    counts = [BandCounts() for _ in range(3)]
    add_sweep(counts, np.zeros(2), det, truth, visible=np.array([True, True, True, False]))
    near, mid, far = (c.figures() for c in counts)
    assert near["precision"] == 0.5 and near["recall"] == 1.0  # two detections at 1 m, one person
    assert mid["precision"] == 1.0 and mid["recall"] == 1.0 and mid["recall_all"] == 0.5  # (3, 3) hidden
    assert far["precision"] == 0.0 and far["recall"] == 0.0


def test_the_detector_check_runs_on_a_real_scene():
    out = run_range_check(scenes=("zara01",), steps=3)
    assert out["sweeps"] == 3 and len(out["per_band"]) == 3
    near = out["per_band"][1]  # 2-5 m: the band every zara01 crowd fills
    assert near["visible_people"] > 0 and near["recall"] > 0.5 and near["precision"] > 0.5


def test_persons_hit_names_the_people_some_beam_returned_from():
    near = PersonBody(3, 3, x_m=2.0, y_m=0.0, radius_m=0.22, height_m=1.7)  # in the open
    behind = PersonBody(4, 4, x_m=4.0, y_m=0.0, radius_m=0.2, height_m=1.6)  # straight behind it: hidden
    side = PersonBody(5, 5, x_m=0.0, y_m=-3.0, radius_m=0.2, height_m=1.7)
    lidar = Lidar(Go2World(persons=[near, behind, side]), EXACT)
    lidar.scan(0.0)
    assert lidar.persons_hit().tolist() == [0, 2]
