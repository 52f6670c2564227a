"""LiDAR faults in the sweeps the edge pipeline receives: sweeps that never arrive, a frozen sensor, phantom
returns, a blinded sector.

    faults = LidarFaults(spec.group("lidar"), rng)
    scan = faults.scan(lidar.scan(t_s), t_s)     # what arrives: None (dropped), the last one again, or altered

One call per sweep the sensor takes (10 Hz), one seeded stream:

    lidar_drop=P     the sweep never arrives (the edge keeps its last one, whose stamp then ages)
    lidar_freeze=P   the sensor repeats the sweep it delivered last: the same object (its stamp repeats), or
                     in half the cases the same ranges restamped now (a driver re-publishing a stuck buffer)
    lidar_phantom=P  phantom returns: one person-sized blob (0.4 m wide, every ring, 1-6 m away, at a random
                     bearing) and PHANTOM_POINTS single beams at 0.3-10 m, each nearer than what is there
    lidar_blind=DEG  a sector from BLIND_FROM_DEG (left of straight ahead) counter-clockwise, DEG wide, reads
                     NaN (a dead segment) or, in half the episodes (drawn once), a constant BLIND_NEAR_M (a
                     smudge on the window); every sweep of the window

What the edge does with each is in docs/safety.md (the fault model): the frame gate refuses stale and
frozen sweeps and stops after its hold (edge.runtime.pipeline.FrameGate); the free-space rule keeps the
robot out of the sector nobody sees (edge.plan.free_space).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sim.faults.spec import FaultItem, SeededFaults, active_value

PHANTOM_POINTS = 20
PHANTOM_BLOB_WIDTH_M = 0.4
PHANTOM_BLOB_RANGE_M = (1.0, 6.0)
PHANTOM_POINT_RANGE_M = (0.3, 10.0)
BLIND_FROM_DEG = 10.0  # the blinded sector starts here (0 = straight ahead, counter-clockwise = left)
BLIND_NEAR_M = 0.08  # a smudge's constant reading, inside edge.plan.free_space's near_m


@dataclass
class LidarCounters:
    sweeps: int = 0
    dropped: int = 0
    frozen: int = 0
    phantom: int = 0
    blinded: int = 0


class LidarFaults(SeededFaults):
    """Drops, freezes and alters LiDAR sweeps (edge.perception.scan.LaserScan), one seeded stream."""

    def __init__(self, items: tuple[FaultItem, ...], rng: np.random.Generator) -> None:
        super().__init__(items, rng)
        self.counters = LidarCounters()
        self._last = None  # the sweep delivered last
        self.blind_near = bool(rng.random() < 0.5)  # this episode's blinded sector: a smudge, else NaN

    def scan(self, scan, t_s: float):
        """A fresh sweep -> the sweep the edge receives (None: it never arrived)."""
        self.counters.sweeps += 1
        if self._p("lidar_drop", t_s):
            self.counters.dropped += 1
            return None
        if self._p("lidar_freeze", t_s) and self._last is not None:
            self.counters.frozen += 1
            if self._rng.random() < 0.5:
                return self._last  # the same sweep again: its stamp does not move
            return replace(self._last, stamp_s=scan.stamp_s, ranges_m=self._last.ranges_m.copy())
        out = scan
        if self._p("lidar_phantom", t_s):
            out = replace(out, ranges_m=self._phantoms(out))
            self.counters.phantom += 1
        width = active_value(self.items, "lidar_blind", t_s)
        if width > 0.0:
            out = replace(out, ranges_m=self._blinded(out, width))
            self.counters.blinded += 1
        self._last = out
        return out

    def _phantoms(self, scan) -> np.ndarray:
        """A copy of the ranges with a phantom blob and scattered phantom points (nearer than what is there)."""
        r = np.array(scan.ranges_m, dtype=np.float32, copy=True)  # (rings, beams)
        n_rings, n_beams = r.shape
        dist = self._rng.uniform(*PHANTOM_BLOB_RANGE_M)
        centre = int(self._rng.integers(0, n_beams))
        half = max(1, int(0.5 * PHANTOM_BLOB_WIDTH_M / dist / scan.angle_increment_rad))
        beams = (centre + np.arange(-half, half + 1)) % n_beams
        slant = (dist / np.cos(scan.elevations_rad))[:, None].astype(np.float32)  # (rings, 1)
        blob = r[:, beams]
        r[:, beams] = np.where(np.isfinite(blob) & (blob < slant), blob, slant)
        ring = self._rng.integers(0, n_rings, PHANTOM_POINTS)
        beam = self._rng.integers(0, n_beams, PHANTOM_POINTS)
        phantom = self._rng.uniform(*PHANTOM_POINT_RANGE_M, PHANTOM_POINTS).astype(np.float32)
        r[ring, beam] = np.fmin(r[ring, beam], phantom)  # dust, rain, a reflection: before the surface, not past it
        return r

    def _blinded(self, scan, width_deg: float) -> np.ndarray:
        """A copy of the ranges with the sector [BLIND_FROM_DEG, BLIND_FROM_DEG + width_deg] blinded."""
        r = np.array(scan.ranges_m, dtype=np.float32, copy=True)
        turn = np.mod(scan.angles_rad() - math.radians(BLIND_FROM_DEG), 2.0 * math.pi)
        sector = turn <= math.radians(width_deg) + 1e-9
        r[:, sector] = BLIND_NEAR_M if self.blind_near else np.nan
        return r
