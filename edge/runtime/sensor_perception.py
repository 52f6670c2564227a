"""The robot's own senses: the head LiDAR alone, or the LiDAR and the head camera into one tracker.

    RangePerception(range_detector, tracker)                 --perception lidar
    RangePerception(range_detector, tracker, camera=...)     --perception sensors (camera + LiDAR)

Perception runs at the LiDAR's rate. On a frame that carries a sweep for the first time (10 Hz; frames
come at 30 fps): the range detector on the sweep and, with a camera, the camera's detector on the
frame's image, its boxes projected to positions with depth (the camera path's projector); both in the
base frame, fused into one tracker update:

- Where the sweep looked, the LiDAR decides. A camera person counts only where the sweep could not
  see (`scan_coverage`: the beams toward it stopped nearer, at someone in front, or dropped out) and
  within `CAMERA_PEOPLE_RANGE_M`. Where the beams reached, the range detector's shape and height rules
  (a post is thin and taller than anyone, a wall flat, a bin low) decide better than the camera's
  detector, which calls posts and wall edges people. Counting every camera person was measured and
  tracked worse (see docs/DESIGN.md, range sensing).
- A camera person and a LiDAR person within `fuse_m` of each other (nearest pairs first) are one
  person at the LiDAR's position: the LiDAR measures range, the camera's position comes from a box and
  a depth patch (`camera_sigma_m` grows with the square of the range). Averaging the two was measured
  and tracked worse (more false tracks in crowds; the camera's box errors are heavy-tailed). Unpaired
  detections of either sensor stay, each with its own position noise for the tracker (`fuse`).
- What the update could have seen (`covered`, the tracker's miss rule): every place whose beam
  returned from at least that far (or found nothing within range). A track nobody could see is not
  missed: one hidden behind someone nearer coasts (up to the tracker's `max_hidden_s`) instead of
  dying, and a person walking out of the camera's view keeps their id while the LiDAR sees them.

Frames between sweeps update the tracker with nothing seen: the tracks are predicted forward, none is
missed. Running the camera at every frame and its field of view as the coverage of those frames was
measured and tracked worse (a camera miss between sweeps kills the LiDAR's tentative tracks), and it
cost the frame budget three camera passes per sweep. `RANGE_TRACKING` holds the tracker settings of
the LiDAR paths, tuned on sim sweeps of the five scenes (see docs/DESIGN.md, range sensing).

The LiDAR's clutter (blobs that are not people: poles, bins, walls) is kept in `clutter_xy_m`, and
as disks covering each blob's width and depth (`clutter_disks`) for the controller
(`static_obstacles`). NumPy only.
"""

from __future__ import annotations

import math

import numpy as np

from edge.perception.assignment import nearest_pairs
from edge.perception.range_detector import RangeDetections, RangeDetector
from edge.perception.scan import LaserScan
from edge.plan.static_obstacles import blob_disks
from edge.runtime.pipeline import DetectorPerception, Frame, Observations, Tracks

LIDAR_SIGMA_M = 0.15  # a LiDAR person's centre for the tracker: where on the body the beams landed
# (0.08 m across the line of sight on sim sweeps) and how far a walker strays from constant velocity
# between sweeps; a tighter value was measured to split tracks
CAMERA_PEOPLE_RANGE_M = 3.0  # camera people farther are not used (depth error grows as r^2); not the depth
# camera's own range (edge.runtime.build.CAMERA_RANGE_M, what the free-space map takes it to see)
RANGE_TRACKING = {  # TrackerConfig fields of the lidar and sensors paths (edge.perception.tracker)
    "birth_hits": 2,  # sweeps, 0.1 s apart: confirmed on the second
    "accel_std_mps2": 0.2,  # walkers in a crowd keep their velocity: smoother tracks coast truer
    "max_hidden_s": 4.0,  # a person hidden behind others is kept this long to be found again
    "max_report_coast_s": 1.6,  # ... and reported (to the predictor and GVO) for this long unseen
}


def camera_sigma_m(range_m: np.ndarray) -> np.ndarray:
    """One-sigma error of a depth-camera person position at `range_m`, for the tracker: stereo depth error
    grows with r^2; never below the LiDAR's."""
    return np.maximum(LIDAR_SIGMA_M, 0.1 + 0.01 * np.asarray(range_m, dtype=np.float64) ** 2)


def fuse(camera_xy: np.ndarray, lidar_xy: np.ndarray, fuse_m: float) -> tuple[np.ndarray, np.ndarray, int]:
    """Base-frame people of both sensors -> one row per person (k, 2), the position noise of each row (k,)
    for the tracker, and how many pairs were fused. A pair is one person at the LiDAR's position."""
    cam_std = camera_sigma_m(np.hypot(camera_xy[:, 0], camera_xy[:, 1])) if camera_xy.size else np.zeros(0)
    if camera_xy.shape[0] == 0 or lidar_xy.shape[0] == 0:
        xy = np.concatenate([lidar_xy, camera_xy]).reshape(-1, 2)
        return xy, np.concatenate([np.full(lidar_xy.shape[0], LIDAR_SIGMA_M), cam_std]), 0
    d = np.hypot(camera_xy[:, None, 0] - lidar_xy[None, :, 0], camera_xy[:, None, 1] - lidar_xy[None, :, 1])
    ci, li = nearest_pairs(d, fuse_m)
    rest_c = np.setdiff1d(np.arange(camera_xy.shape[0]), ci)
    xy = np.concatenate([lidar_xy, camera_xy[rest_c]])
    return xy, np.concatenate([np.full(lidar_xy.shape[0], LIDAR_SIGMA_M), cam_std[rest_c]]), int(ci.size)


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
        fuse_m: float = 0.5,
    ) -> None:
        self.range_detector, self.tracker, self.camera = range_detector, tracker, camera
        self.name = "sensors" if camera is not None else "lidar"
        self.fuse_m = float(fuse_m)
        self.dt_s = float(tracker.config.dt_s)
        self._last_scan_s = -math.inf
        self.last_range: RangeDetections | None = None
        self.clutter_xy_m = np.zeros((0, 2))  # odometry frame, from the last sweep
        self.clutter_disks = (np.zeros((0, 2)), np.zeros(0))  # the same as disks for GVO: centres (k, 2), radii (k,)
        self.sweeps = 0
        self.fused = 0
        self._covered = None
        self._std: np.ndarray | None = None  # the position noise of each row the last project gave

    def _new_scan(self, frame: Frame) -> LaserScan | None:
        scan = frame.scan
        if scan is None or not scan.stamp_s > self._last_scan_s:
            return None
        return scan

    def detect(self, frame: Frame):
        scan = self._new_scan(frame)
        if scan is None:
            return None  # between sweeps: nothing to look at
        ranged = self.range_detector.detect(scan)  # base frame (pose 0)
        boxes = None
        if self.camera is not None and frame.rgb is not None:
            boxes = self.camera.detect(frame)
        return scan, ranged, boxes

    def project(self, frame: Frame, detections) -> Observations:
        if detections is None:  # between sweeps
            self._covered, self._std = _nothing_covered, None
            return Observations(np.zeros((0, 2)), labels=np.zeros(0, np.int64))
        scan, ranged, boxes = detections
        lidar = ranged.people_xy_m
        covered = scan_coverage(scan)
        camera = np.zeros((0, 2))
        if boxes is not None and frame.depth_m is not None:
            obs = self.camera.project(frame, boxes)
            cls = obs.labels if obs.labels is not None else np.zeros(len(obs.xy_m), np.int64)
            camera = obs.xy_m[cls == 0]
            camera = camera[~covered(camera) & (np.hypot(camera[:, 0], camera[:, 1]) <= CAMERA_PEOPLE_RANGE_M)]
        people, self._std, n_fused = fuse(camera, lidar, self.fuse_m)
        self.fused += n_fused
        self._last_scan_s = scan.stamp_s
        self.sweeps += 1
        self.last_range = ranged
        c, s = math.cos(frame.yaw_rad), math.sin(frame.yaw_rad)
        cl = ranged.clutter_xy_m
        self.clutter_xy_m = np.column_stack([frame.x_m + c * cl[:, 0] - s * cl[:, 1],
                                             frame.y_m + s * cl[:, 0] + c * cl[:, 1]])
        mx, my, cut = scan.mount_m[0], scan.mount_m[1], ~ranged.is_person  # widths are as seen from the head
        self.clutter_disks = blob_disks(self.clutter_xy_m, ranged.width_m[cut], ranged.depth_m[cut],
                                        (frame.x_m + c * mx - s * my, frame.y_m + s * mx + c * my))
        self._covered = covered
        return Observations(people, labels=np.zeros(len(people), np.int64))

    def static_obstacles(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        """The last sweep's clutter as disks for GVO (edge.plan.static_obstacles.blob_disks)."""
        return self.clutter_disks

    def track(self, frame: Frame, observations: Observations | None) -> Tracks:
        pose = (frame.x_m, frame.y_m, frame.yaw_rad)
        if observations is None:  # the detector stages were skipped: nothing was looked at
            people, std, covered = np.zeros((0, 2)), None, _nothing_covered
        else:
            people, std, covered = observations.xy_m, self._std, self._covered or _nothing_covered
        self._std = None  # this frame's: used once
        entities = self.tracker.update(frame.t_s, pose, people, None, None, covered, std)
        ids = np.array([e.entity_id for e in entities], dtype=np.int64)
        xy = np.array([e.position_m for e in entities], dtype=np.float64).reshape(-1, 2)
        return Tracks(frame.t_s, self.dt_s, ids, xy, [e.history_m for e in entities])
