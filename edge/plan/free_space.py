"""What the robot's sensors covered lately: per bearing, how far space is known to be free.

    space = FreeSpaceMap(FreeSpaceConfig(), scans=True, camera_view=(hfov_rad, range_m, mount_m))
    space.add(frame_t_s, (x_m, y_m, yaw_rad), scan, image=True)    # each trusted frame (the pipeline)
    free = space.at(t_s)                                            # FreeSpace: the views still recent
    ok = free.known_free(points_m, centre_m, footprint_m)           # (n,) bool, odometry frame

The controller (`edge.plan.gvo.Controller.step(..., free_space=free)`) forbids a moving control
whose stopping path leaves known-free space toward a bearing nobody saw (docs/DESIGN.md section
3.4, "What no sensor covered"). Space no sensor covered recently is not assumed free.

One view is one sensor's look from one pose, polar around the sensor, in bins of `bin_deg`
(coarser than the beams, so that scattered single-beam dropouts do not matter). Each bin is
unknown, or known with a free distance and whether that distance ends at a return:

- a sweep (`view_from_scan`), on its lowest `rings` rings (the ones at torso height): a return at
  range r is free to r, flat (r cos elevation), and ends at an obstacle ("blocked"); no return
  (+inf) is free to range_max, open beyond. A dropout (NaN), a return inside the blind zone
  (-inf, or finite below range_min) and a return nearer the sensor than `near_m` (the window
  itself: a smudge, a blinded segment; nothing of the world stands there) read nothing. A bin where
  more than `unknown_fraction` of its beams read nothing is unknown; otherwise it is free to its
  nearest reading (blocked when that reading is a return);
- the camera (`view_from_camera`, at most one view per `camera_every_s`): its horizontal field of
  view, free to its depth range, open beyond; outside the view, unknown.

A point is known free when it is inside the robot's own footprint (the robot stands there), or
when the newest view that knows the point's bearing says so: nearer than the bin's free distance,
or anywhere along a blocked bin. Beyond a return lies an obstacle, and obstacles are other
stages' business (people: the tracker and the predictor; clutter: the static obstacles), so a
blocked bin never forbids anything here; the rule bites only where what lies beyond is unknown.
A bin one sweep cannot read falls back to an earlier view still within `hold_s`; with none, only
the footprint is known. Views carry the robot's pose when they were taken, so an earlier sweep
is asked in its own frame as the robot moves and turns. `FreeSpace.all_round` says whether the
map reads sweeps, which see right beside the robot (the controller then checks the body's
leading arc too; a forward camera never sees beside the robot).

NumPy only.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError

EDGE_M = 1e-9  # a point exactly at a bin's free distance is free

__all__ = ["FreeSpace", "FreeSpaceConfig", "FreeSpaceMap", "SensorView", "view_from_camera", "view_from_scan"]


@dataclass(frozen=True)
class FreeSpaceConfig(FrozenConfig):
    bin_deg: float = 5.0  # bins round the sensor: 6 beams of a 432-beam ring each
    rings: int = 2  # a sweep's lowest rings (2 and 8 deg: 0.4-1.1 m up within 5 m) make the map
    unknown_fraction: float = 0.5  # a bin is unknown when more than this share of its beams read nothing
    near_m: float = 0.15  # a return nearer the sensor than this is the sensor's window, not the world
    hold_s: float = 0.35  # a view counts this long (3 sweeps at 10 Hz): unreadable bins fall back to it
    camera_every_s: float = 0.1  # at most one camera view this often (a 30 Hz camera would give 11 in the hold)

    def __post_init__(self) -> None:
        require_positive(
            "FreeSpaceConfig", bin_deg=self.bin_deg, hold_s=self.hold_s, camera_every_s=self.camera_every_s
        )
        n = 360.0 / self.bin_deg
        if abs(n - round(n)) > 1e-9 or round(n) < 4:
            raise ConfigError(f"FreeSpaceConfig.bin_deg must divide 360 into at least 4 bins, got {self.bin_deg}")
        if isinstance(self.rings, bool) or not isinstance(self.rings, int) or self.rings < 1:
            raise ConfigError(f"FreeSpaceConfig.rings must be an int >= 1, got {self.rings!r}")
        if not 0.0 <= self.unknown_fraction < 1.0:
            raise ConfigError(f"FreeSpaceConfig.unknown_fraction must be in [0, 1), got {self.unknown_fraction}")
        if not (math.isfinite(self.near_m) and self.near_m >= 0.0):
            raise ConfigError(f"FreeSpaceConfig.near_m must be a finite number >= 0, got {self.near_m!r}")

    @property
    def n_bins(self) -> int:
        return int(round(360.0 / self.bin_deg))


@dataclass(frozen=True, eq=False)
class SensorView:
    """One sensor's look from one pose: bins from angle_min_rad counter-clockwise in the sensor's frame
    (which turns with the robot), bin_rad wide; a full turn or a field of view."""

    t_s: float
    sensor_xy_m: np.ndarray  # (2,) the sensor in the odometry frame when it looked
    yaw_rad: float  # the robot's heading then (the sensor turns with it)
    angle_min_rad: float
    bin_rad: float
    free_m: np.ndarray  # (n_bins,) distance from the sensor known free, flat (0 where unknown)
    blocked: np.ndarray  # (n_bins,) bool: the free distance ends at a return (an obstacle)
    known: np.ndarray  # (n_bins,) bool: the bin was read
    full_turn: bool

    def look(self, points_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """points_m (n, 2) odometry frame -> (known (n,): this view read the point's bearing, free (n,):
        it saw the point free, or an obstacle before it)."""
        n_bins = self.free_m.shape[0]
        rel = points_m - self.sensor_xy_m  # (n, 2)
        dist = np.hypot(rel[:, 0], rel[:, 1])
        turn = np.mod(np.arctan2(rel[:, 1], rel[:, 0]) - self.yaw_rad - self.angle_min_rad, 2.0 * math.pi)
        idx = np.floor(turn / self.bin_rad).astype(np.int64)
        if self.full_turn:
            idx %= n_bins
        inside = idx < n_bins
        idx = np.minimum(idx, n_bins - 1)
        known = inside & self.known[idx]
        free = (dist <= self.free_m[idx] + EDGE_M) | self.blocked[idx]
        return known, free


def _sensor_xy(pose: tuple[float, float, float], mount_m) -> np.ndarray:
    x, y, yaw = (float(v) for v in pose)
    c, s = math.cos(yaw), math.sin(yaw)
    mx, my = float(mount_m[0]), float(mount_m[1])
    return np.array([x + c * mx - s * my, y + s * mx + c * my])


def view_from_scan(scan, pose: tuple[float, float, float], config: FreeSpaceConfig) -> SensorView:
    """A sweep (edge.perception.scan.LaserScan) taken at the robot's pose (x_m, y_m, yaw_rad) -> its view."""
    rings = min(config.rings, scan.n_rings)
    n_bins = config.n_bins
    bin_rad = 2.0 * math.pi / n_bins
    r = scan.ranges_m[:rings].astype(np.float64)  # (rings, beams)
    cos_el = np.cos(scan.elevations_rad[:rings])[:, None]  # (rings, 1)
    finite = np.isfinite(r)
    hit = finite & (r >= max(scan.range_min_m, config.near_m)) & (r <= scan.range_max_m)  # a return
    open_ = np.isposinf(r) | (finite & (r > scan.range_max_m))  # nothing within range
    flat = np.where(hit, r, np.where(open_, scan.range_max_m, np.inf)) * cos_el  # (rings, beams), inf: unread
    beam_all = flat.min(axis=0)  # (beams,) nearest reading over the rings
    beam_hit = np.where(hit, flat, np.inf).min(axis=0)  # (beams,) nearest return
    beam_read = (hit | open_).sum(axis=0)  # (beams,) rings that read something
    turn = np.mod(scan.angles_rad() + math.pi, 2.0 * math.pi)  # bins start behind the sensor (-pi)
    idx = np.floor(turn / bin_rad).astype(np.int64) % n_bins  # (beams,)
    order = np.argsort(idx, kind="stable")
    count = np.bincount(idx, minlength=n_bins)  # (n_bins,) beams per bin
    has = count > 0
    starts = np.searchsorted(idx[order], np.flatnonzero(has))
    nearest = np.full(n_bins, np.inf)
    nearest_hit = np.full(n_bins, np.inf)
    read = np.zeros(n_bins, dtype=np.int64)
    if starts.size:
        nearest[has] = np.minimum.reduceat(beam_all[order], starts)
        nearest_hit[has] = np.minimum.reduceat(beam_hit[order], starts)
        read[has] = np.add.reduceat(beam_read[order], starts)
    total = count * rings
    known = has & (total - read <= config.unknown_fraction * total)
    return SensorView(
        t_s=float(scan.stamp_s),
        sensor_xy_m=_sensor_xy(pose, scan.mount_m),
        yaw_rad=float(pose[2]),
        angle_min_rad=-math.pi,
        bin_rad=bin_rad,
        free_m=np.where(known, nearest, 0.0),
        blocked=known & (nearest_hit <= nearest),
        known=known,
        full_turn=True,
    )


def view_from_camera(
    t_s: float, pose: tuple[float, float, float], hfov_rad: float, range_m: float, mount_m, config: FreeSpaceConfig
) -> SensorView:
    """The camera's look at time t_s from the robot's pose: its field of view, free to its depth range."""
    if not (0.0 < hfov_rad < 2.0 * math.pi and range_m > 0.0):
        raise ConfigError(f"camera view: need 0 < hfov_rad < 2 pi and range_m > 0, got {hfov_rad}, {range_m}")
    n_bins = max(1, math.ceil(hfov_rad / math.radians(config.bin_deg)))
    return SensorView(
        t_s=float(t_s),
        sensor_xy_m=_sensor_xy(pose, mount_m),
        yaw_rad=float(pose[2]),
        angle_min_rad=-0.5 * hfov_rad,
        bin_rad=hfov_rad / n_bins,
        free_m=np.full(n_bins, float(range_m)),
        blocked=np.zeros(n_bins, dtype=bool),
        known=np.ones(n_bins, dtype=bool),
        full_turn=False,
    )


@dataclass(frozen=True, eq=False)
class FreeSpace:
    """The views recent at t_s, newest first: what the controller asks. all_round: the map reads sweeps,
    which see all round the robot, right beside it included (a forward camera never does)."""

    t_s: float
    views: tuple[SensorView, ...]
    all_round: bool = True

    def clear_within(self, centre_m, radius_m: float) -> bool:
        """Whether every point within radius_m of centre_m is known free: the newest view reads a full turn,
        and every bin of it is blocked or free past that disk (the usual sweep: a shortcut for the controller)."""
        if not self.views or not self.views[0].full_turn:
            return False
        view = self.views[0]
        far_m = float(np.hypot(*(np.asarray(centre_m, dtype=np.float64) - view.sensor_xy_m))) + radius_m
        return bool(np.all(view.known & (view.blocked | (view.free_m >= far_m))))

    def known_free(self, points_m: np.ndarray, centre_m, footprint_m: float) -> np.ndarray:
        """points_m (n, 2) odometry frame -> (n,) bool: inside the footprint (a disk of footprint_m around
        centre_m, the robot now), or free by the newest view that read the point's bearing."""
        pts = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
        centre = np.asarray(centre_m, dtype=np.float64).reshape(2)
        free = np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1]) <= footprint_m + EDGE_M
        todo = np.flatnonzero(~free)
        for view in self.views:
            if todo.size == 0:
                break
            known, ok = view.look(pts[todo])
            free[todo[known]] = ok[known]
            todo = todo[~known]
        return free


class FreeSpaceMap:
    """The recent views of the sensors a perception reads: sweeps (`scans`) and the camera's view
    (`camera_view`: hfov_rad, range_m, mount_m in the base frame; None: no camera)."""

    def __init__(
        self,
        config: FreeSpaceConfig | None = None,
        scans: bool = True,
        camera_view: tuple[float, float, tuple[float, float, float]] | None = None,
    ) -> None:
        self.config = config if config is not None else FreeSpaceConfig()
        if not isinstance(self.config, FreeSpaceConfig):
            raise TypeError(f"config must be a FreeSpaceConfig, got {type(self.config).__name__}")
        if not scans and camera_view is None:
            raise ConfigError("FreeSpaceMap: needs sweeps, a camera view or both")
        self.scans = bool(scans)
        self.camera_view = camera_view
        self._views: deque[SensorView] = deque()  # oldest first
        self._last_scan_s = self._last_image_s = -math.inf
        self.sweeps = self.images = 0  # views added

    def add(self, t_s: float, pose: tuple[float, float, float], scan=None, image: bool = False) -> None:
        """A trusted frame at t_s with the robot at pose (x_m, y_m, yaw_rad): its sweep, when it carries one
        not added before, and (image=True) the camera's look, when the last was camera_every_s ago."""
        if self.scans and scan is not None and scan.stamp_s > self._last_scan_s:
            self._last_scan_s = float(scan.stamp_s)
            self._views.append(view_from_scan(scan, pose, self.config))
            self.sweeps += 1
        if self.camera_view is not None and image and t_s - self._last_image_s >= self.config.camera_every_s - 1e-9:
            self._last_image_s = float(t_s)
            hfov_rad, range_m, mount_m = self.camera_view
            self._views.append(view_from_camera(t_s, pose, hfov_rad, range_m, mount_m, self.config))
            self.images += 1

    def at(self, t_s: float) -> FreeSpace:
        """The views taken within hold_s before t_s, newest first (older ones are forgotten)."""
        hold = self.config.hold_s + 1e-9
        while self._views and t_s - self._views[0].t_s > hold:
            self._views.popleft()
        recent = sorted((v for v in self._views if t_s - v.t_s <= hold), key=lambda v: v.t_s, reverse=True)
        return FreeSpace(float(t_s), tuple(recent), all_round=self.scans)
