"""Camera + LiDAR into one tracker: fusion, coverage, and an id kept all around the robot."""

import math

import numpy as np
from scan_cast import cast

from edge.perception.range_detector import RangeDetector
from edge.perception.tracker import Tracker, TrackerConfig
from edge.runtime.pipeline import Frame, Observations
from edge.runtime.sensor_perception import RangePerception, camera_coverage, fuse, scan_coverage

HFOV = math.radians(74.0)


class FakeCamera:
    """The camera path's detect/project, seeing every given person inside its field of view (base frame)."""

    def __init__(self, people_of_t):
        self.people_of_t = people_of_t
        self.covered = camera_coverage(HFOV, 12.0, (0.0, 0.0, 0.0))

    def detect(self, frame):
        xy = np.asarray(self.people_of_t(frame.t_s), dtype=np.float64).reshape(-1, 2)
        return xy[self.covered(xy)]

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


def test_fusion_weights_the_lidar_far_away_and_keeps_unpaired_rows():
    cam = np.array([[8.0, 0.3], [2.0, -3.0]])
    lid = np.array([[8.2, 0.0], [-4.0, 0.0]])
    fused, n = fuse(cam, lid, fuse_m=0.5)
    assert n == 1 and fused.shape == (3, 2)
    # at 8 m the camera's sigma is 0.74 m against the LiDAR's 0.05 m: the fused row sits on the LiDAR's
    assert np.hypot(*(fused[0] - lid[0])) < 0.01
    assert any(np.allclose(r, [2.0, -3.0]) for r in fused) and any(np.allclose(r, [-4.0, 0.0]) for r in fused)


def test_coverage_of_a_sweep_stops_at_the_first_return_and_the_camera_at_its_view():
    scan = cast(cylinders=[(2.0, 0.0, 0.22, 1.7)])
    covered = scan_coverage(scan)
    pts = np.array([[1.5, 0.0], [4.0, 0.0], [0.0, 5.0], [-20.0, 0.0], [-40.0, 0.0]])
    # in front of the person, behind them, free space to the left, free space behind within 30 m, beyond it
    np.testing.assert_array_equal(covered(pts), [True, False, True, True, False])
    cam = camera_coverage(HFOV, 12.0, (0.0, 0.0, 0.0))
    np.testing.assert_array_equal(cam(np.array([[3.0, 0.0], [3.0, 3.0], [-3.0, 0.0], [13.0, 0.0]])),
                                  [True, False, False, False])


def test_an_id_survives_leaving_the_camera_view_while_the_lidar_sees_the_person():
    """A person walks from ahead of the robot round to its side at 1 m/s (out of the camera's view at
    about 1.5 s); frames at 30 fps, sweeps at 10 Hz. The one track keeps its id the whole way."""

    def person(t_s):
        a = math.radians(-10.0) + t_s * 1.0 / 3.0  # on a 3 m circle, counter-clockwise
        return [(3.0 * math.cos(a), 3.0 * math.sin(a))]

    tracker = Tracker(TrackerConfig(dt_s=0.4, obs_len=8, max_frame_hz=60.0))
    view = (HFOV, 12.0, (0.0, 0.0, 0.0))
    perception = RangePerception(RangeDetector(), tracker, camera=FakeCamera(person), camera_view=view)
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
    assert perception.sweeps == 40 and perception.fused > 0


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


def test_someone_only_the_lidar_sees_is_confirmed_between_sweeps():
    """A person behind the robot, outside the camera's view: born on a sweep, they are not missed on the two
    camera frames before the next one (the camera could not have seen them), so their track is confirmed
    after birth_hits sweeps. If every frame counted as a look (no coverage), the tentative track would die
    on the first camera frame, every time."""
    behind = [(-3.0, 0.5)]
    for covered in (True, False):
        tracker = Tracker(TrackerConfig(dt_s=0.4, obs_len=8, max_frame_hz=60.0))
        view = (HFOV, 12.0, (0.0, 0.0, 0.0))
        perception = RangePerception(RangeDetector(), tracker, camera=FakeCamera(lambda t: behind), camera_view=view)
        if not covered:
            perception.camera_covered = lambda xy: np.ones(len(xy), dtype=bool)  # pretend the camera sees all round
        frames, scan = [], None
        for k in range(30):
            if k % 3 == 0:
                scan = cast(cylinders=[(-3.0, 0.5, 0.22, 1.7)], stamp_s=k / 30)
            frames.append(_frame(k / 30, scan))
        tracks = _run(perception, frames)
        assert (len(tracks[-1].ids) == 1) is covered
