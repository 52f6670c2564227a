"""A range scan, modelled on ROS `sensor_msgs/LaserScan`, with elevation rings.

One `LaserScan` is one sweep of a spinning LiDAR: `n_rings` cones at fixed
elevations, each `n_beams` beams from `angle_min_rad` in steps of
`angle_increment_rad` (counter-clockwise, 0 = the sensor's +x, the robot's
forward). Ring 0 at elevation 0 is the ROS message itself; a 2D scanner is a
scan with one ring. Ranges follow ROS REP 117:

    finite in [range_min_m, range_max_m]   a return
    +inf                                   no return (nothing within range_max_m)
    -inf                                   too close (inside the blind zone)
    NaN                                    an erroneous beam (a dropout)

Points are in the sensor frame: x forward, y left, z up from the sensor.
The sensor pose on the robot is `mount_m` (x, y, z in the base frame, no
rotation but the robot's own); `points_base_m` gives points in the base
frame, `grid_m` every beam's return on the sweep's (ring, beam) grid. The
sines and cosines of a beam pattern are computed once and shared by all its
sweeps (`trig`). The whole sweep is stamped at `stamp_s` (the robot's
motion during one sweep, at most 0.1 m at 1 m/s and 10 Hz, is not modelled).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from firmware_bridge.errors import ConfigError


class ScanError(ValueError):
    """A scan that cannot be trusted: its shape, angles, limits or values are wrong."""


@dataclass(frozen=True, eq=False)
class LaserScan:
    stamp_s: float
    angle_min_rad: float
    angle_increment_rad: float
    range_min_m: float
    range_max_m: float
    elevations_rad: np.ndarray  # (n_rings,) float64, ascending
    ranges_m: np.ndarray  # (n_rings, n_beams) float32, REP 117 values
    mount_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame_id: str = "lidar"

    def __post_init__(self) -> None:
        check_scan(self)

    @property
    def n_rings(self) -> int:
        return int(self.ranges_m.shape[0])

    @property
    def n_beams(self) -> int:
        return int(self.ranges_m.shape[1])

    def angles_rad(self) -> np.ndarray:
        """(n_beams,) azimuth of each beam."""
        return self.angle_min_rad + self.angle_increment_rad * np.arange(self.n_beams)

    def valid(self) -> np.ndarray:
        """(n_rings, n_beams) bool: the beams with a return."""
        r = self.ranges_m
        return np.isfinite(r) & (r >= self.range_min_m) & (r <= self.range_max_m)

    def trig(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(cos, sin) of each ring's elevation (n_rings,) and of each beam's azimuth (n_beams,), read-only;
        computed once per beam pattern and shared by every sweep of that pattern."""
        cos_el, sin_el = _ring_trig(tuple(self.elevations_rad.tolist()))
        cos_az, sin_az = _beam_trig(self.angle_min_rad, self.angle_increment_rad, self.n_beams)
        return cos_el, sin_el, cos_az, sin_az

    def grid_m(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Every beam's return in the sensor frame, on the sweep's grid: x, y, z (n_rings, n_beams) float64,
        0 where the beam has none, and `valid()`."""
        ok = self.valid()
        r = np.where(ok, self.ranges_m.astype(np.float64), 0.0)  # (n_rings, n_beams)
        cos_el, sin_el, cos_az, sin_az = self.trig()
        flat = r * cos_el[:, None]
        return flat * cos_az, flat * sin_az, r * sin_el[:, None], ok

    def points_m(self, rings: slice | np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Returns in the sensor frame: ((n, 3) float64 points, (n, 2) int64 [ring, beam] of each), sorted by
        ring, then beam."""
        x, y, z, ok = self.grid_m()
        sel = None
        if rings is not None:
            sel = np.arange(self.n_rings)[rings]
            x, y, z, ok = x[sel], y[sel], z[sel], ok[sel]
        idx = np.flatnonzero(ok)
        ring_i = idx // self.n_beams
        beam_i = idx - ring_i * self.n_beams
        if sel is not None:
            ring_i = sel[ring_i]
        pts = np.stack([x.reshape(-1)[idx], y.reshape(-1)[idx], z.reshape(-1)[idx]], axis=1)
        return pts, np.stack([ring_i, beam_i], axis=1).astype(np.int64)

    def points_base_m(self, rings: slice | np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """As `points_m`, shifted into the robot's base frame by the mount."""
        pts, where = self.points_m(rings)
        return pts + np.asarray(self.mount_m, dtype=np.float64), where


def check_scan(scan: LaserScan) -> None:
    """Raise ScanError naming what is wrong; the arrays are made read-only."""
    for name in ("stamp_s", "angle_min_rad", "angle_increment_rad", "range_min_m", "range_max_m"):
        v = getattr(scan, name)
        if isinstance(v, bool) or not isinstance(v, int | float | np.floating) or not math.isfinite(v):
            raise ScanError(f"LaserScan.{name} must be a finite number, got {v!r}")
    if scan.angle_increment_rad <= 0:
        raise ScanError(f"LaserScan.angle_increment_rad must be > 0, got {scan.angle_increment_rad}")
    if not 0 <= scan.range_min_m < scan.range_max_m:
        raise ScanError(f"LaserScan: need 0 <= range_min_m < range_max_m, got {scan.range_min_m}, {scan.range_max_m}")
    ranges, elev = scan.ranges_m, scan.elevations_rad
    if not isinstance(ranges, np.ndarray) or ranges.ndim != 2 or ranges.shape[0] < 1 or ranges.shape[1] < 1:
        raise ScanError(f"LaserScan.ranges_m must be a (n_rings, n_beams) array, got {np.shape(ranges)}")
    if not np.issubdtype(ranges.dtype, np.floating):
        raise ScanError(f"LaserScan.ranges_m must be floating point, got {ranges.dtype}")
    if not isinstance(elev, np.ndarray) or elev.shape != (ranges.shape[0],):
        raise ScanError(
            f"LaserScan.elevations_rad must have one value per ring ({ranges.shape[0]}), got {np.shape(elev)}"
        )
    if not np.all(np.isfinite(elev)) or np.any(np.abs(elev) >= math.pi / 2) or np.any(np.diff(elev) <= 0):
        raise ScanError(f"LaserScan.elevations_rad must be finite, ascending and within +-90 deg, got {elev.tolist()}")
    if scan.angle_increment_rad * ranges.shape[1] > 2 * math.pi + 1e-6:
        raise ScanError(
            f"LaserScan: {ranges.shape[1]} beams x {scan.angle_increment_rad} rad cover more than a full turn"
        )
    if len(scan.mount_m) != 3 or not all(math.isfinite(float(v)) for v in scan.mount_m):
        raise ScanError(f"LaserScan.mount_m must be 3 finite numbers, got {scan.mount_m!r}")
    finite = ranges[np.isfinite(ranges)]
    if finite.size and (finite.min() < 0):
        raise ScanError(f"LaserScan.ranges_m has a negative range {float(finite.min())}")
    ranges.setflags(write=False)
    elev.setflags(write=False)


@functools.lru_cache(maxsize=16)
def _ring_trig(elevations_rad: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    el = np.asarray(elevations_rad, dtype=np.float64)
    return _read_only(np.cos(el)), _read_only(np.sin(el))


@functools.lru_cache(maxsize=16)
def _beam_trig(angle_min_rad: float, angle_increment_rad: float, n_beams: int) -> tuple[np.ndarray, np.ndarray]:
    az = angle_min_rad + angle_increment_rad * np.arange(n_beams)  # as LaserScan.angles_rad
    return _read_only(np.cos(az)), _read_only(np.sin(az))


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


def full_turn(n_beams: int) -> tuple[float, float]:
    """(angle_min_rad, angle_increment_rad) of n_beams evenly round a full turn, starting behind (-pi)."""
    if isinstance(n_beams, bool) or not isinstance(n_beams, int) or n_beams < 1:
        raise ConfigError(f"a full turn needs an int number of beams >= 1, got {n_beams!r}")
    return -math.pi, 2.0 * math.pi / n_beams
