"""Camera + LiDAR into one tracker: fusion, coverage, and an id kept all around the robot."""

import math

import numpy as np
from scan_cast import cast

from edge.perception.range_detector import RangeDetector
from edge.perception.tracker import Tracker, TrackerConfig
from edge.runtime.build import tracker as build_tracker
from edge.runtime.pipeline import Frame, Observations
from edge.runtime.sensor_perception import LIDAR_SIGMA_M, RANGE_TRACKING, RangePerception, fuse, scan_coverage

HFOV = math.radians(74.0)


class FakeCamera:
    """The camera path's detect/project, seeing every given person inside its field of view (base frame)."""

    def __init__(self, people_of_t):
        self.people_of_t = people_of_t
        self.calls = 0

    def detect(self, frame):
        self.calls += 1
        xy = np.asarray(self.people_of_t(frame.t_s), dtype=np.float64).reshape(-1, 2)
        return xy[np.abs(np.arctan2(xy[:, 1], xy[:, 0])) <= 0.5 * HFOV]

    def project(self, frame, boxes):
        return Observations(boxes, labels=np.zeros(len(boxes), np.int64))


def _frame(t_s, scan=None, rgb=True):
    img = np.zeros((2, 2, 3), np.uint8) if rgb else None
    return Frame(t_s, 0.0, 0.0, 0.0, 0.0, img, np.ones((2, 2), np.float32) if rgb else None, scan=scan)


def _run(perception, frames):
    out = []
    for f in frames:
        obs = perception.project(f, perception.detect(f))
        out.append(perception.track(f, obs))
    return out


def test_a_pair_is_one_person_at_the_lidars_position_and_unpaired_rows_stay_with_their_noise():
    cam = np.array([[8.0, 0.3], [2.0, -3.0]])
    lid = np.array([[8.2, 0.0], [-4.0, 0.0]])
    fused, std, n = fuse(cam, lid, fuse_m=0.5)
    assert n == 1 and fused.shape == (3, 2)
    np.testing.assert_allclose(fused, [[8.2, 0.0], [-4.0, 0.0], [2.0, -3.0]])
    # the camera-only person at 3.6 m: 0.1 + 0.01 r^2 = 0.23 m; LiDAR rows their own noise
    np.testing.assert_allclose(std, [LIDAR_SIGMA_M, LIDAR_SIGMA_M, 0.1 + 0.01 * 13.0])
    far = fuse(np.array([[0.5, 0.0]]), np.zeros((0, 2)), 0.5)[1]
    assert far[0] == LIDAR_SIGMA_M  # a camera row is never given less noise than a LiDAR row


def test_coverage_of_a_sweep_stops_at_the_first_return():
    scan = cast(cylinders=[(2.0, 0.0, 0.22, 1.7)])
    covered = scan_coverage(scan)
    pts = np.array([[1.5, 0.0], [4.0, 0.0], [0.0, 5.0], [-20.0, 0.0], [-40.0, 0.0]])
    # in front of the person, behind them, free space to the left, free space behind within 30 m, beyond it
    np.testing.assert_array_equal(covered(pts), [True, False, True, True, False])


def test_an_id_survives_leaving_the_camera_view_while_the_lidar_sees_the_person():
    """A person walks from ahead of the robot round to its side at 1 m/s (out of the camera's view at
    about 1.5 s); frames at 30 fps, sweeps at 10 Hz. The one track keeps its id the whole way."""

    def person(t_s):
        a = math.radians(-10.0) + t_s * 1.0 / 3.0  # on a 3 m circle, counter-clockwise
        return [(3.0 * math.cos(a), 3.0 * math.sin(a))]

    tracker = build_tracker(8, 0.4, 30.0, **RANGE_TRACKING)
    perception = RangePerception(RangeDetector(), tracker, camera=FakeCamera(person))
    frames = []
    for k in range(int(4.0 * 30)):
        t = k / 30.0
        scan = cast(cylinders=[(*person(t)[0], 0.22, 1.7)], stamp_s=round(t * 10) / 10) if k % 3 == 0 else None
        frames.append(_frame(t, scan if scan is not None else (frames[-1].scan if frames else None)))
    tracks = _run(perception, frames)
    ids = {int(i) for tr in tracks[10:] for i in tr.ids}
    assert len(ids) == 1  # one person, one id, camera view or not
    assert all(len(tr.ids) == 1 for tr in tracks[10:])
    last = tracks[-1].xy_m[0]
    assert math.dist(last, person(frames[-1].t_s)[0]) < 0.3
    # the camera looked at every sweep, but where the LiDAR saw the person its row is not used
    assert perception.sweeps == 40 and perception.camera.calls == 40 and perception.fused == 0


def test_the_camera_adds_people_only_where_the_lidar_could_not_see():
    """Someone 1 m ahead hides a person 2.5 m ahead from the LiDAR; the camera sees both, and calls a lamp
    post a person too. The hidden person is tracked from the camera; the post, which the sweep reached
    and found thin and tall, is not; nor is a camera person beyond the camera's 3 m."""
    near, hidden, post, far = (1.0, 0.0), (2.5, 0.0), (2.0, 1.2), (0.0, 4.5)
    camera = FakeCamera(lambda t: [near, hidden, post, (4.5, 0.1)])  # the last: hidden too, but 4.5 m off
    perception = RangePerception(RangeDetector(), build_tracker(8, 0.4, 30.0, **RANGE_TRACKING), camera=camera)
    frames = []
    for k in range(30):
        t = k / 30.0
        scan = cast(cylinders=[(*near, 0.25, 1.7), (*hidden, 0.22, 1.7), (*post, 0.05, 4.0), (*far, 0.22, 1.7),
                               (4.5, 0.1, 0.22, 1.7)], stamp_s=round(t * 10) / 10) if k % 3 == 0 else None
        frames.append(_frame(t, scan if scan is not None else (frames[-1].scan if frames else None)))
    last = _run(perception, frames)[-1]
    found = [tuple(np.round(p, 1)) for p in last.xy_m]
    def tracked(xy):
        return any(math.dist(xy, p) < 0.35 for p in last.xy_m)
    assert tracked(near) and tracked(hidden) and tracked(far), found  # far: to the left, out of the camera's view
    assert not tracked(post) and not tracked((4.5, 0.1)), found
    assert len(last.ids) == 3, found


def test_the_lidar_alone_keeps_people_all_around_and_clutter_apart():
    tracker = Tracker(TrackerConfig(dt_s=0.4, obs_len=8, max_frame_hz=60.0))
    perception = RangePerception(RangeDetector(), tracker)
    people = [(3.0, 0.0), (0.0, 3.0), (-3.0, 0.0), (0.0, -3.0)]
    frames = []
    for k in range(30):
        scan = cast(cylinders=[(x, y, 0.22, 1.7) for x, y in people] + [(2.0, 2.0, 0.05, 2.0)], stamp_s=k / 10)
        frames.append(_frame(k / 10, scan, rgb=False))
    tracks = _run(perception, frames)
    assert len(tracks[-1].ids) == 4
    np.testing.assert_allclose(np.sort(tracks[-1].xy_m, axis=0), np.sort(np.array(people), axis=0), atol=0.15)
    assert perception.clutter_xy_m.shape == (1, 2) and math.dist(perception.clutter_xy_m[0], (2.0, 2.0)) < 0.1


def test_the_detectors_run_once_per_sweep_and_nobody_is_missed_between_sweeps():
    """Frames at 30 fps, sweeps at 10 Hz: the camera's detector runs on the sweep frames only, and the two
    frames between sweeps predict the tracks without missing any: a person seen on every sweep is
    confirmed after birth_hits sweeps and never dropped. Were the frames between sweeps counted as looks
    that saw nobody, the tentative track would die before its second sweep, every time."""
    person = (-3.0, 0.5)  # behind the robot, where the camera cannot see
    camera = FakeCamera(lambda t: [person])
    perception = RangePerception(RangeDetector(), build_tracker(8, 0.4, 30.0, **RANGE_TRACKING), camera=camera)
    frames, scan = [], None
    for k in range(30):
        if k % 3 == 0:
            scan = cast(cylinders=[(*person, 0.22, 1.7)], stamp_s=k / 30)
        frames.append(_frame(k / 30, scan))
    tracks = _run(perception, frames)
    assert camera.calls == 10 and perception.sweeps == 10
    first = next(k for k, tr in enumerate(tracks) if len(tr.ids))
    assert first == 3 * (RANGE_TRACKING["birth_hits"] - 1)  # confirmed on the birth_hits-th sweep
    assert all(len(tr.ids) == 1 and tr.ids[0] == tracks[first].ids[0] for tr in tracks[first:])


def test_someone_hidden_behind_a_nearer_person_keeps_their_id():
    """Two people on one line of sight: the far one walks behind the near one for 1.5 s (the LiDAR sees
    only the near one) and comes out the other side. Hidden, the far one's track is not missed (nothing
    could see them) and coasts; found again, it keeps its id."""

    def far(t_s):
        return (5.0, -1.5 + 1.0 * t_s)  # crossing the robot's forward line at 1 m/s

    perception = RangePerception(RangeDetector(), build_tracker(8, 0.4, 30.0, **RANGE_TRACKING))
    hidden, frames = 0, []
    for k in range(31):  # sweeps only, 3 s
        t = k / 10
        people = [(2.0, 0.0, 0.3, 1.7), (*far(t), 0.22, 1.7)]
        scan = cast(cylinders=people, stamp_s=t)
        hidden += int(not scan_coverage(scan)(np.array([far(t)]))[0])
        frames.append(_frame(t, scan, rgb=False))
    tracks = _run(perception, frames)
    assert hidden >= 5  # the far person was out of the LiDAR's sight for half a second or more

    def far_id(tr, t):
        d = np.hypot(*(tr.xy_m - np.array(far(t))).T)
        return int(tr.ids[d.argmin()]) if d.size and d.min() < 0.5 else None

    before, after = far_id(tracks[3], 0.3), far_id(tracks[-1], 3.0)
    assert before is not None and after == before
