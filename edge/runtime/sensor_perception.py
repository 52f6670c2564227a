"""The robot's own senses: the head LiDAR alone, or the LiDAR and the head camera into one tracker.

    RangePerception(range_detector, tracker)                 --perception lidar
    RangePerception(range_detector, tracker, camera=...)     --perception sensors (camera + LiDAR)

detect: the range detector on a sweep the frame carries for the first time (a sweep arrives at the
LiDAR's rate, 10 Hz, and frames at 30 fps), and the camera's detector on every frame that has an image;
project: the camera's boxes to positions with depth (the camera path's projector); both in the base
frame. Then one tracker update per frame, fused:

- A camera person and a LiDAR person within `fuse_m` of each other (nearest pairs first) are one
  measurement, the mean weighted by each sensor's variance: the LiDAR's range noise is about 2 cm,
  the depth camera's grows with the square of the range (`camera_sigma_m`), so near the robot the two
  agree and far away the LiDAR's position wins. Unpaired detections of either sensor stay.
- What each update could have seen (`covered`, the tracker's miss rule): on a frame with a new sweep,
  every place whose beam returned from at least that far (or found nothing within range); on the
  frames between sweeps, the camera's field of view out to its depth range. A track nobody could see
  is not missed, so a person walking out of the camera's view keeps their id while the LiDAR sees
  them, and one hidden behind someone nearer coasts instead of dying.

The LiDAR's clutter (blobs that are not people: poles, bins, walls) is kept in `clutter_xy_m` for
the controller. NumPy only.
"""

from __future__ import annotations

import math

import numpy as np

from edge.perception.assignment import nearest_pairs
from edge.perception.range_detector import RangeDetections, RangeDetector
from edge.perception.scan import LaserScan
from edge.runtime.pipeline import DetectorPerception, Frame, Observations, PipelineError, Tracks

LIDAR_SIGMA_M = 0.05  # a LiDAR person's centre: range noise plus where on the body the beams landed


def camera_sigma_m(range_m: np.ndarray) -> np.ndarray:
    """One-sigma error of a depth-camera person position at `range_m`: stereo depth error grows with r^2."""
    return 0.1 + 0.01 * np.asarray(range_m, dtype=np.float64) ** 2


def fuse(camera_xy: np.ndarray, lidar_xy: np.ndarray, fuse_m: float) -> tuple[np.ndarray, int]:
    """Base-frame people of both sensors -> one row per person, and how many pairs were fused."""
    if camera_xy.shape[0] == 0 or lidar_xy.shape[0] == 0:
        return np.concatenate([lidar_xy, camera_xy]).reshape(-1, 2), 0
    d = np.hypot(camera_xy[:, None, 0] - lidar_xy[None, :, 0], camera_xy[:, None, 1] - lidar_xy[None, :, 1])
    ci, li = nearest_pairs(d, fuse_m)
    wc = 1.0 / camera_sigma_m(np.hypot(camera_xy[ci, 0], camera_xy[ci, 1]))[:, None] ** 2  # (k, 1)
    wl = 1.0 / LIDAR_SIGMA_M**2
    fused = ((wc * camera_xy[ci] + wl * lidar_xy[li]) / (wc + wl)).reshape(-1, 2)
    rest_l = np.setdiff1d(np.arange(lidar_xy.shape[0]), li)
    rest_c = np.setdiff1d(np.arange(camera_xy.shape[0]), ci)
    return np.concatenate([fused, lidar_xy[rest_l], camera_xy[rest_c]]), int(ci.size)


def scan_coverage(scan: LaserScan, slack_m: float = 0.5):
    """A coverage test from one sweep: (k, 2) base-frame points -> bool (k,), True where the lowest two
    rings' beam toward the point returned from at least its range minus `slack_m`, or found nothing
    within range (free space). Dropouts, blinded beams and everything behind a nearer return are not
    covered."""
    rings = min(2, scan.n_rings)
    r = scan.ranges_m[:rings].astype(np.float64) * np.cos(scan.elevations_rad[:rings])[:, None]
    seen = np.where(np.isposinf(r), scan.range_max_m, np.where(np.isfinite(r), r, -np.inf)).max(axis=0)
    mx, my = scan.mount_m[0], scan.mount_m[1]

    def covered(xy: np.ndarray) -> np.ndarray:
        dx, dy = xy[:, 0] - mx, xy[:, 1] - my
        beam = np.round((np.arctan2(dy, dx) - scan.angle_min_rad) / scan.angle_increment_rad).astype(np.int64)
        return seen[beam % scan.n_beams] >= np.hypot(dx, dy) - slack_m

    return covered


def camera_coverage(hfov_rad: float, range_m: float, mount_m: tuple[float, float, float]):
    """The camera's view as a coverage test on base-frame points."""

    def covered(xy: np.ndarray) -> np.ndarray:
        dx, dy = xy[:, 0] - mount_m[0], xy[:, 1] - mount_m[1]
        return (np.abs(np.arctan2(dy, dx)) <= 0.5 * hfov_rad) & (np.hypot(dx, dy) <= range_m)

    return covered


def _nothing_covered(xy: np.ndarray) -> np.ndarray:
    return np.zeros(len(xy), dtype=bool)


class RangePerception:
    """See the module docstring. `camera`: the camera path (a DetectorPerception) whose detector and
    projector this one runs; its own tracker is not used."""

    groups_from_tracks = True

    def __init__(
        self,
        range_detector: RangeDetector,
        tracker,
        camera: DetectorPerception | None = None,
        camera_view: tuple[float, float, tuple[float, float, float]] | None = None,
        fuse_m: float = 0.5,
    ) -> None:
        self.range_detector, self.tracker, self.camera = range_detector, tracker, camera
        self.name = "sensors" if camera is not None else "lidar"
        if camera is not None and camera_view is None:
            raise PipelineError("sensors: the camera's view (hfov_rad, range_m, mount_m) is needed for coverage")
        self.camera_covered = None if camera_view is None else camera_coverage(*camera_view)
        self.fuse_m = float(fuse_m)
        self.dt_s = float(tracker.config.dt_s)
        self._last_scan_s = -math.inf
        self.last_range: RangeDetections | None = None
        self.clutter_xy_m = np.zeros((0, 2))  # odometry frame, from the last sweep
        self.sweeps = 0
        self.fused = 0

    def _new_scan(self, frame: Frame) -> LaserScan | None:
        scan = frame.scan
        if scan is None or not scan.stamp_s > self._last_scan_s:
            return None
        return scan

    def detect(self, frame: Frame):
        scan = self._new_scan(frame)
        ranged = None if scan is None else self.range_detector.detect(scan)  # base frame (pose 0)
        boxes = None
        if self.camera is not None and frame.rgb is not None:
            boxes = self.camera.detect(frame)
        return scan, ranged, boxes

    def project(self, frame: Frame, detections) -> Observations:
        scan, ranged, boxes = detections
        lidar = np.zeros((0, 2)) if ranged is None else ranged.people_xy_m
        camera = np.zeros((0, 2))
        if boxes is not None and frame.depth_m is not None:
            obs = self.camera.project(frame, boxes)
            cls = obs.labels if obs.labels is not None else np.zeros(len(obs.xy_m), np.int64)
            camera = obs.xy_m[cls == 0]
        people, n_fused = fuse(camera, lidar, self.fuse_m)
        self.fused += n_fused
        if scan is not None:
            self._last_scan_s = scan.stamp_s
            self.sweeps += 1
            self.last_range = ranged
            c, s = math.cos(frame.yaw_rad), math.sin(frame.yaw_rad)
            cl = ranged.clutter_xy_m
            self.clutter_xy_m = np.column_stack([frame.x_m + c * cl[:, 0] - s * cl[:, 1],
                                                 frame.y_m + s * cl[:, 0] + c * cl[:, 1]])
        self._covered = scan_coverage(scan) if scan is not None else self.camera_covered
        return Observations(people, labels=np.zeros(len(people), np.int64))

    def track(self, frame: Frame, observations: Observations | None) -> Tracks:
        pose = (frame.x_m, frame.y_m, frame.yaw_rad)
        if observations is None:  # the detector stages were skipped: nothing was looked at
            people, covered = np.zeros((0, 2)), _nothing_covered
        else:  # no sweep and no camera view this frame: nothing was looked at either
            people, covered = observations.xy_m, self._covered or _nothing_covered
        entities = self.tracker.update(frame.t_s, pose, people, None, None, covered)
        ids = np.array([e.entity_id for e in entities], dtype=np.int64)
        xy = np.array([e.position_m for e in entities], dtype=np.float64).reshape(-1, 2)
        return Tracks(frame.t_s, self.dt_s, ids, xy, [e.history_m for e in entities])
