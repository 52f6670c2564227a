"""How well the range detector finds people, by range band, on sweeps of the real scenes' crowds.

For each scene, `steps` annotated steps with at least `min_people` people present are drawn; the
people stand where the annotation has them (capsules), the robot at a free spot near their median,
facing a random way, with clutter around it (two poles, a bin, a bench, a wall segment) so that
not every blob is a person. One noisy sweep each (`LidarConfig`), one `RangeDetector.detect`.

A person detection matches the nearest unmatched person within `MATCH_M` (nearest pairs first).
Per range band of the person's (or the detection's) distance from the robot:
- precision: matched person detections / person detections;
- recall: matched visible people / visible people, where visible means at least `MIN_HITS` beams of
  the noise-free sweep landed on them (nobody can find a person no beam touches);
- recall_all: matched / every person in the band, hidden ones included.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.perception.assignment import nearest_pairs
from edge.perception.range_detector import RangeDetector
from edge.replay.crowd import SCENES, load_replay
from sim.crowd.replay import CrowdReplay, parked
from sim.robot.mujoco_gl import mujoco
from sim.robot.world import Go2World
from sim.robot.world_objects import StaticBox
from sim.sensors.lidar import Lidar, LidarConfig

BANDS_M: tuple[tuple[float, float], ...] = ((0.0, 2.0), (2.0, 5.0), (5.0, 10.0))
MATCH_M = 0.5
MIN_HITS = 3
CLUTTER: tuple[StaticBox, ...] = (  # placed relative to the robot at each step
    StaticBox("pole_a", (1.8, 1.2, 1.0), (0.05, 0.05, 1.0)),
    StaticBox("pole_b", (-2.5, -1.5, 1.0), (0.05, 0.05, 1.0)),
    StaticBox("bin", (1.2, -2.2, 0.45), (0.25, 0.25, 0.45)),
    StaticBox("bench", (-1.5, 2.2, 0.25), (0.9, 0.25, 0.25)),
    StaticBox("wall", (6.0, 0.0, 1.5), (0.15, 2.0, 1.5)),
)


@dataclass
class BandCounts:
    detections: int = 0
    matched_detections: int = 0
    people: int = 0
    visible: int = 0
    matched_visible: int = 0
    matched_all: int = 0

    def figures(self) -> dict:
        def ratio(a: int, b: int) -> float | None:
            return round(a / b, 4) if b else None

        return {
            "precision": ratio(self.matched_detections, self.detections),
            "recall": ratio(self.matched_visible, self.visible),
            "recall_all": ratio(self.matched_all, self.people),
            "detections": self.detections,
            "visible_people": self.visible,
            "people": self.people,
        }


def band_of(r_m: np.ndarray) -> np.ndarray:
    """(n,) index into BANDS_M of each distance, -1 beyond the last band."""
    out = np.full(np.shape(r_m), -1, dtype=np.int64)
    for b, (lo, hi) in enumerate(BANDS_M):
        out[(r_m >= lo) & (r_m < hi)] = b
    return out


def match(det_xy: np.ndarray, truth_xy: np.ndarray, within_m: float = MATCH_M) -> tuple[np.ndarray, np.ndarray]:
    """Nearest pairs first, each side once: (matched detection mask (d,), matched truth mask (t,))."""
    md, mt = np.zeros(len(det_xy), bool), np.zeros(len(truth_xy), bool)
    if len(det_xy) == 0 or len(truth_xy) == 0:
        return md, mt
    d = np.hypot(det_xy[:, None, 0] - truth_xy[None, :, 0], det_xy[:, None, 1] - truth_xy[None, :, 1])
    rows, cols = nearest_pairs(d, within_m)
    md[rows] = True
    mt[cols] = True
    return md, mt


def add_sweep(counts: list[BandCounts], robot_xy, det_xy, truth_xy, visible) -> None:
    """Count one sweep's people detections against its people (world frame, all (n, 2)) into `counts`."""
    md, mt = match(det_xy, truth_xy)
    db = band_of(np.hypot(*(det_xy - robot_xy).T)) if len(det_xy) else np.zeros(0, np.int64)
    tb = band_of(np.hypot(*(truth_xy - robot_xy).T)) if len(truth_xy) else np.zeros(0, np.int64)
    for b, c in enumerate(counts):
        c.detections += int(np.sum(db == b))
        c.matched_detections += int(np.sum(md & (db == b)))
        c.people += int(np.sum(tb == b))
        c.visible += int(np.sum(visible & (tb == b)))
        c.matched_visible += int(np.sum(mt & visible & (tb == b)))
        c.matched_all += int(np.sum(mt & (tb == b)))


def _free_spot(xy: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    centre = np.median(xy, axis=0)
    for _ in range(200):
        p = centre + rng.normal(0.0, 1.5, 2)
        if np.min(np.hypot(*(xy - p).T)) > 0.8:
            return p
    return centre + np.array([50.0, 50.0])  # nowhere free: stand outside the crowd


def run_range_check(
    scenes: tuple[str, ...] = SCENES, steps: int = 20, min_people: int = 5, seed: int = 0,
    lidar: LidarConfig | None = None,
) -> dict:
    """{"bands": [...], "per_band": [figures per band], "per_scene": {scene: [...]}, "sweeps": n}."""
    rng = np.random.default_rng(seed)
    detector = RangeDetector()
    total = [BandCounts() for _ in BANDS_M]
    per_scene: dict[str, list[dict]] = {}
    sweeps = 0
    for scene in scenes:
        replay = load_replay(scene)
        crowd = CrowdReplay.window(replay, 0, replay.n_steps - 1)
        world = Go2World(persons=crowd.person_bodies(), boxes=CLUTTER)
        clutter_ids = [mujoco.mj_name2id(world.model, mujoco.mjtObj.mjOBJ_GEOM, b.name) for b in CLUTTER]
        sensor = Lidar(world, lidar, seed=int(rng.integers(1 << 30)))
        counts = [BandCounts() for _ in BANDS_M]
        # the body of each person (for the beams that hit them), through its mocap index
        mocap_body = np.full(world.model.nmocap, -1, dtype=np.int64)
        has = world.model.body_mocapid >= 0
        mocap_body[world.model.body_mocapid[has]] = np.flatnonzero(has)
        person_body = mocap_body[world.person_mocap_ids]
        busy = np.flatnonzero(replay.present.sum(axis=1) >= min_people)
        for step in rng.choice(busy, size=min(steps, busy.size), replace=False).tolist():
            xy = crowd.positions_m[step - crowd.first_step]  # (n, 2) in the crowd's person order
            here = ~np.isnan(xy[:, 0])
            robot = _free_spot(xy[here], rng)
            yaw = float(rng.uniform(-math.pi, math.pi))
            world.set_person_xy(parked(xy))
            world.rehome(float(robot[0]), float(robot[1]), yaw)
            c, s = math.cos(yaw), math.sin(yaw)
            for gid, box in zip(clutter_ids, CLUTTER, strict=True):
                bx, by, bz = box.center_m
                world.model.geom_pos[gid] = (robot[0] + c * bx - s * by, robot[1] + s * bx + c * by, bz)
            mujoco.mj_kinematics(world.model, world.data)
            _, geom = sensor.cast()
            hits = np.bincount(world.model.geom_bodyid[geom[geom >= 0]], minlength=world.model.nbody)
            visible = hits[person_body] >= MIN_HITS
            det = detector.detect(sensor.scan(0.0), (float(robot[0]), float(robot[1]), yaw))
            add_sweep(counts, robot, det.people_xy_m, xy[here], visible[here])
            sweeps += 1
        for t, c in zip(total, counts, strict=True):
            for k in vars(t):
                setattr(t, k, getattr(t, k) + getattr(c, k))
        per_scene[scene] = [c.figures() for c in counts]
    return {"bands_m": [list(b) for b in BANDS_M], "per_band": [c.figures() for c in total],
            "per_scene": per_scene, "sweeps": sweeps}
