"""The range-data person detector on scans built by hand: upright cylinders and walls, cast analytically."""

import math

import numpy as np
import pytest
from scan_cast import cast

from edge.perception.range_detector import RangeDetector, RangeDetectorConfig
from firmware_bridge.errors import ConfigError


def test_two_people_half_a_metre_apart_are_two_detections():
    det = RangeDetector().detect(cast(cylinders=[(3.0, -0.25, 0.22, 1.7), (3.0, 0.25, 0.22, 1.7)]))
    people = det.people_xy_m[np.argsort(det.people_xy_m[:, 1])]
    assert people.shape == (2, 2) and (~det.is_person).sum() == 0
    np.testing.assert_allclose(people, [[3.0, -0.25], [3.0, 0.25]], atol=0.1)


def test_a_pole_a_bin_a_bench_and_a_wall_are_not_people():
    scan = cast(
        cylinders=[(2.0, 1.0, 0.05, 2.0), (4.0, -2.0, 0.3, 0.9), (-3.0, 0.0, 0.22, 1.75)],  # pole, bin, a person
        walls=[((-1.0, 2.5), (1.0, 2.5), 0.5), ((6.0, -3.0), (6.0, 3.0), 2.0)],  # bench, wall
    )
    det = RangeDetector().detect(scan)
    np.testing.assert_allclose(det.people_xy_m, [[-3.0, 0.0]], atol=0.1)
    clutter = det.clutter_xy_m
    for where in ((2.0, 1.0), (4.0, -2.0), (0.0, 2.5)):  # pole, bin, bench: one clutter blob each
        assert np.min(np.hypot(*(clutter - where).T)) < 0.5, where
    assert np.any(np.abs(clutter[:, 0] - 6.0) < 0.2)  # the wall


def test_detections_go_into_the_odometry_frame_with_the_pose():
    scan = cast(cylinders=[(2.0, 0.0, 0.22, 1.7)])
    det = RangeDetector().detect(scan, pose=(10.0, 5.0, math.pi / 2))  # facing +y: ahead is (10, 7)
    np.testing.assert_allclose(det.people_xy_m, [[10.0, 7.0]], atol=0.1)


def test_far_people_still_detected_and_nothing_from_an_empty_scan():
    det = RangeDetector().detect(cast(cylinders=[(8.0, 3.0, 0.22, 1.7)]))
    np.testing.assert_allclose(det.people_xy_m, [[8.0, 3.0]], atol=0.15)
    empty = RangeDetector().detect(cast())
    assert empty.xy_m.shape == (0, 2) and empty.is_person.shape == (0,)


def test_bad_configs_are_refused_by_name():
    for bad, word in ((dict(jump_m=0.0), "jump_m"), (dict(min_width_m=1.0), "min_width_m"),
                      (dict(ground_clearance_m=5.0), "ground_clearance_m"), (dict(body_offset_m=-1.0), "body_offset")):
        with pytest.raises(ConfigError, match=word):
            RangeDetectorConfig(**bad)


def test_a_person_half_hidden_behind_a_nearer_one_is_still_found():
    scan = cast(cylinders=[(2.0, 0.0, 0.22, 1.7), (4.0, 0.4, 0.22, 1.7)])
    det = RangeDetector().detect(scan)
    people = det.people_xy_m[np.argsort(det.people_xy_m[:, 0])]
    assert people.shape == (2, 2)
    np.testing.assert_allclose(people[0], [2.0, 0.0], atol=0.1)
    np.testing.assert_allclose(people[1], [4.0, 0.4], atol=0.2)  # only its uncovered edge is seen
    # the same sliver with nothing in front of it (a pole) stays clutter
    alone = RangeDetector().detect(cast(cylinders=[(4.0, 0.4, 0.04, 1.7)]))
    assert alone.is_person.sum() == 0 and len(alone.xy_m) == 1
