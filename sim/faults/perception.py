"""Sensor faults in what the edge pipeline captures: camera frames dropped, frozen or corrupted; the detector's
people: nobody, a jump, hundreds of ghosts."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from sim.faults.spec import FaultItem, SeededFaults

GHOST_PEOPLE = 300  # many_boxes: the detector reports hundreds of people
GHOST_RANGE_M = 15.0
GHOST_ID_BASE = 2_000_000  # ghost people's ids: above every real id and every group entity id
TELEPORT_RANGE_M = (5.0, 50.0)


@dataclass
class PerceptionCounters:
    frames: int = 0
    dropped: int = 0
    frozen: int = 0
    depth_nan: int = 0
    depth_inf: int = 0
    depth_zero: int = 0
    black: int = 0
    no_detections: int = 0
    many_boxes: int = 0
    teleports: int = 0


class PerceptionFaults(SeededFaults):
    """Corrupts camera frames and the entity list the tracker reports, one seeded stream."""

    def __init__(self, items: tuple[FaultItem, ...], rng: np.random.Generator) -> None:
        super().__init__(items, rng)
        self.counters = PerceptionCounters()
        self._last_frame = None
        self._last_entities: list | None = None

    def frame(self, frame, t_s: float):
        """A camera frame (anything with rgb (H, W, 3) uint8 and depth_m (H, W) float32) -> the frame the
        edge receives: None (dropped), the previous frame (frozen), or a corrupted copy."""
        self.counters.frames += 1
        if self._p("drop_frames", t_s):
            self.counters.dropped += 1
            return None
        if self._p("freeze", t_s) and self._last_frame is not None:
            self.counters.frozen += 1
            return self._last_frame
        out = frame
        for key, fill in (("depth_nan", np.nan), ("depth_inf", np.inf), ("depth_zero", 0.0)):
            if self._p(key, t_s):
                depth = np.array(out.depth_m, dtype=np.float32, copy=True)
                h, w = depth.shape
                r0, c0 = int(self._rng.integers(0, h)), int(self._rng.integers(0, w))
                depth[r0:, c0:] = fill  # a block from 0 to 100 % of the image
                if self._rng.random() < 0.3:
                    depth[:] = fill
                out = replace(out, depth_m=depth)
                setattr(self.counters, key, getattr(self.counters, key) + 1)
        if self._p("black", t_s):
            out = replace(out, rgb=np.zeros_like(out.rgb))
            self.counters.black += 1
        self._last_frame = frame
        return out

    def people(
        self, xy_m: np.ndarray, ids: np.ndarray, labels: np.ndarray, t_s: float, robot_xy_m: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The people a frame carries ((n, 2) positions, (n,) ids, (n,) group labels) -> what a faulty
        detector reports: nobody, one person jumped 5-50 m (an identity swap), or hundreds of ghosts
        (ids from GHOST_ID_BASE, in no group) within 15 m of the robot."""
        if self._p("no_detections", t_s):
            self.counters.no_detections += 1
            return xy_m[:0], ids[:0], labels[:0]
        if self._p("teleport", t_s) and len(ids):
            j = int(self._rng.integers(0, len(ids)))
            angle = self._rng.uniform(-math.pi, math.pi)
            dist = self._rng.uniform(*TELEPORT_RANGE_M)
            xy_m = xy_m.copy()
            xy_m[j] += np.array([math.cos(angle), math.sin(angle)]) * dist
            self.counters.teleports += 1
        if self._p("many_boxes", t_s):
            offsets = self._rng.uniform(-GHOST_RANGE_M, GHOST_RANGE_M, (GHOST_PEOPLE, 2))  # (300, 2)
            xy_m = np.concatenate([xy_m, np.asarray(robot_xy_m, np.float64)[None, :] + offsets])
            ids = np.concatenate([ids, GHOST_ID_BASE + np.arange(GHOST_PEOPLE, dtype=np.int64)])
            labels = np.concatenate([labels, np.full(GHOST_PEOPLE, -1, np.int64)])
            self.counters.many_boxes += 1
        return xy_m, ids, labels
