"""The Go2's head LiDAR in the sim: MuJoCo ray casting, shaped like a Unitree L1 sweep.

    lidar = Lidar(world)                    # LidarConfig() by default
    scan = lidar.scan(stamp_s)              # edge.perception.scan.LaserScan

The L1 (docs/DESIGN.md section 1.6) returns about 2,160 ranges per 0.1 s
over a 360 x 90 degree hemisphere. The default pattern spends them all: 5
rings of 432 beams (0.83 deg apart) at 2, 8, 16, 28 and 45 degrees of
elevation from a mount 0.37 m above the ground. At 4 m the rings cross 0.5,
0.9, 1.5, 2.5 and 4.4 m; at 1.2 m they cross 0.4, 0.5, 0.7, 1.0 and 1.6 m. So
at every range from 1 to 8 m one ring crosses between 0.9 and 1.5 m (a person,
1.5 to 1.95 m tall, returns there; a bin or a bench, below 1 m, does not), and
from about 1.7 m out one crosses above 2.1 m (a post or a wall returns there;
no person does). The lowest ring is
tilted up 2 degrees so that the trot's pitch (about 1 degree) does not put the
floor into it.

Rays start at the mount and turn with the base (the body's roll and pitch
included, as a LiDAR bolted to the head does). Only the world's and the
people's geom groups are cast against, so the robot's own body and legs
(group 3) never return. A beam reads, as REP 117 has it: the distance plus
Gaussian noise (`noise_m`), +inf with no hit within `range_max_m`, -inf
inside the blind zone (`range_min_m`), NaN for a dropout (`dropout` of the
beams, at random).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.perception.scan import LaserScan, full_turn
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from sim.robot import constants as K
from sim.robot.mujoco_gl import mujoco
from sim.robot.world import Go2World

LIDAR_MOUNT_M = (0.28, 0.0, 0.10)  # on top of the head, base frame (the base origin stands 0.27 m high)


@dataclass(frozen=True)
class LidarConfig(FrozenConfig):
    rate_hz: float = 10.0
    beams: int = 432  # per ring, evenly round a full turn (5 x 432 = the L1's 2,160 per sweep)
    elevations_deg: tuple[float, ...] = (2.0, 8.0, 16.0, 28.0, 45.0)
    range_min_m: float = 0.05  # the L1's blind zone
    range_max_m: float = 30.0
    noise_m: float = 0.02  # range noise, one sigma
    dropout: float = 0.01  # share of beams with no reading (NaN)
    mount_m: tuple[float, float, float] = LIDAR_MOUNT_M

    def __post_init__(self) -> None:
        require_positive("LidarConfig", rate_hz=self.rate_hz, range_max_m=self.range_max_m)
        if isinstance(self.beams, bool) or not isinstance(self.beams, int) or self.beams < 8:
            raise ConfigError(f"LidarConfig.beams must be an int >= 8, got {self.beams!r}")
        elev = tuple(float(e) for e in self.elevations_deg)
        ascending = all(b > a for a, b in zip(elev, elev[1:], strict=False))
        if not elev or any(not -89.0 <= e <= 89.0 for e in elev) or not ascending:
            raise ConfigError(f"LidarConfig.elevations_deg must be ascending, within +-89, got {self.elevations_deg}")
        if not 0.0 <= self.range_min_m < self.range_max_m:
            raise ConfigError(
                f"LidarConfig: need 0 <= range_min_m < range_max_m, got {self.range_min_m}, {self.range_max_m}"
            )
        if not (self.noise_m >= 0.0 and math.isfinite(self.noise_m)):
            raise ConfigError(f"LidarConfig.noise_m must be >= 0, got {self.noise_m}")
        if not 0.0 <= self.dropout < 1.0:
            raise ConfigError(f"LidarConfig.dropout must be in [0, 1), got {self.dropout}")
        if len(self.mount_m) != 3:
            raise ConfigError(f"LidarConfig.mount_m must have 3 values, got {self.mount_m}")

    @property
    def n_rays(self) -> int:
        return self.beams * len(self.elevations_deg)


class Lidar:
    """Casts one sweep per `scan()` from the robot's current pose."""

    def __init__(self, world: Go2World, config: LidarConfig | None = None, seed: int = 0) -> None:
        self.world = world
        self.config = config or LidarConfig()
        c = self.config
        self.angle_min_rad, self.angle_increment_rad = full_turn(c.beams)
        self.elevations_rad = np.radians(np.asarray(c.elevations_deg, dtype=np.float64))
        az = self.angle_min_rad + self.angle_increment_rad * np.arange(c.beams)
        el = self.elevations_rad[:, None]
        # (n_rings * n_beams, 3) unit directions in the base frame, ring-major
        self._dirs_base = np.stack(
            [np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el) * np.ones_like(az)], axis=-1
        ).reshape(-1, 3)
        self._geomgroup = np.zeros(6, dtype=np.uint8)
        self._geomgroup[[K.WORLD_GEOM_GROUP, K.PERSON_GEOM_GROUP]] = 1
        self._geomid = np.zeros(c.n_rays, dtype=np.int32)
        self._dist = np.zeros(c.n_rays, dtype=np.float64)
        self._rng = np.random.default_rng(seed)
        self._base = world.base_body
        self.last_geoms = np.full((len(c.elevations_deg), c.beams), -1, dtype=np.int32)  # of the last scan()

    def cast(self) -> tuple[np.ndarray, np.ndarray]:
        """Exact ray distances (n_rings, n_beams) float64 (-1: no hit) and the geom ids they hit."""
        d, m = self.world.data, self.world.model
        rot = d.xmat[self._base].reshape(3, 3)
        origin = d.xpos[self._base] + rot @ np.asarray(self.config.mount_m, dtype=np.float64)
        vec = (self._dirs_base @ rot.T).reshape(-1)
        mujoco.mj_multiRay(
            m, d, origin, vec, self._geomgroup, 1, -1, self._geomid, self._dist, None, self.config.n_rays,
            self.config.range_max_m,
        )
        shape = (len(self.config.elevations_deg), self.config.beams)
        return self._dist.reshape(shape).copy(), self._geomid.reshape(shape).copy()

    def persons_hit(self) -> np.ndarray:
        """Indices (into world.persons) of the people some returned beam of the last scan() hit: the truth
        of who the sensor saw, for scoring (`Frame.truth_visible`)."""
        g = self.last_geoms[self.last_geoms >= 0]
        who = self.world.geom_person[g]
        return np.unique(who[who >= 0])

    def scan(self, stamp_s: float) -> LaserScan:
        """One sweep with the sensor's noise, dropouts and limits (REP 117 values)."""
        c = self.config
        dist, geom = self.cast()
        hit = dist >= 0.0
        r = dist + (self._rng.normal(0.0, c.noise_m, dist.shape) if c.noise_m > 0 else 0.0)
        out = np.where(hit, r, np.inf)
        out = np.where(hit & (r > c.range_max_m), np.inf, out)
        out = np.where(hit & (r < c.range_min_m), -np.inf, out)
        if c.dropout > 0:
            out = np.where(self._rng.random(dist.shape) < c.dropout, np.nan, out)
        self.last_geoms = np.where(np.isfinite(out), geom, -1)  # what each returned beam hit (truth, for scoring)
        return LaserScan(
            stamp_s=float(stamp_s),
            angle_min_rad=self.angle_min_rad,
            angle_increment_rad=self.angle_increment_rad,
            range_min_m=c.range_min_m,
            range_max_m=c.range_max_m,
            elevations_rad=self.elevations_rad.copy(),
            ranges_m=out.astype(np.float32),
            mount_m=tuple(float(v) for v in c.mount_m),
        )
