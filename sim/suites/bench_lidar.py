"""`sgnav sim --bench lidar`: what one LiDAR sweep costs the sim, per beam pattern.

The world is the busiest step of students03 (every person present then, as a
capsule, around a robot at the crowd's centre) with the detector check's clutter
around it (`sim.sensors.range_check.CLUTTER`: two poles, a bin, a bench, a wall).
Each pattern casts `sweeps` sweeps with noise and dropouts; the figures are the
wall time of `Lidar.scan` per sweep (p50 and p99), per ray, and the share of one
core at the sensor's rate. One thread, measured side by side in one process.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from edge.provenance import provenance
from edge.replay.crowd import load_replay
from sim.robot.world import Go2World
from sim.robot.world_objects import PersonBody
from sim.sensors.lidar import Lidar, LidarConfig
from sim.sensors.range_check import CLUTTER

PATTERNS: dict[str, LidarConfig] = {
    "default (5 x 432)": LidarConfig(),
    "2D slice (1 x 720)": LidarConfig(beams=720, elevations_deg=(2.0,)),
    "dense (8 x 1440)": LidarConfig(beams=1440, elevations_deg=(-4.0, -1.0, 2.0, 5.0, 8.0, 11.0, 14.0, 17.0)),
}


@dataclass(frozen=True)
class LidarBenchRow:
    pattern: str
    rays: int
    people: int
    p50_ms: float
    p99_ms: float
    us_per_ray: float
    core_share_at_rate: float  # p50 x rate_hz / 1000


def busiest_world(scene: str = "students03") -> tuple[Go2World, int]:
    """The scene's step with the most people, centred on the robot (at the origin), plus clutter; (world, people)."""
    replay = load_replay(scene)
    step = int(np.argmax(replay.present.sum(axis=1)))
    xy = replay.positions_m[step]
    here = ~np.isnan(xy[:, 0])
    centre = np.nanmedian(xy[here], axis=0)
    persons = [
        PersonBody(int(pid), int(pid), x_m=float(p[0] - centre[0]), y_m=float(p[1] - centre[1]))
        for pid, p in zip(replay.ped_ids[here], xy[here], strict=True)
        if np.hypot(*(p - centre)) > 0.6  # keep the robot's own spot free
    ]
    return Go2World(persons=persons, boxes=CLUTTER), len(persons)


def busiest_sweeps(n: int = 20, seed: int = 0) -> tuple[list, int]:
    """n noisy sweeps of the default pattern in `busiest_world` (edge.perception.scan.LaserScan, 0.1 s apart):
    the range detector's worst real case; (sweeps, people)."""
    world, people = busiest_world()
    lidar = Lidar(world, seed=seed)
    return [lidar.scan(0.1 * i) for i in range(n)], people


def run_lidar_bench(sweeps: int = 200, patterns: dict[str, LidarConfig] | None = None) -> list[LidarBenchRow]:
    world, people = busiest_world()
    rows = []
    for name, config in (patterns or PATTERNS).items():
        lidar = Lidar(world, config, seed=0)
        lidar.scan(0.0)  # warm-up
        t = np.empty(sweeps)
        for i in range(sweeps):
            t0 = time.perf_counter()
            lidar.scan(float(i))
            t[i] = time.perf_counter() - t0
        p50 = float(np.percentile(t, 50)) * 1e3
        rows.append(
            LidarBenchRow(
                name, config.n_rays, people, round(p50, 3), round(float(np.percentile(t, 99)) * 1e3, 3),
                round(p50 * 1e3 / config.n_rays, 3), round(p50 * config.rate_hz / 1e3, 4),
            )
        )
    return rows


def print_rows(rows: list[LidarBenchRow]) -> None:
    print(f"LiDAR sweep cost, students03's busiest step ({rows[0].people} people) + clutter, one thread")
    print(f"{'pattern':<22} {'rays':>6} {'p50 ms':>8} {'p99 ms':>8} {'us/ray':>7} {'core at 10 Hz':>14}")
    for r in rows:
        print(
            f"{r.pattern:<22} {r.rays:>6d} {r.p50_ms:>8.3f} {r.p99_ms:>8.3f} {r.us_per_ray:>7.3f} "
            f"{100 * r.core_share_at_rate:>13.1f}%"
        )


def print_quality(quality: dict) -> None:
    """The range detector's precision and recall per range band (sim.sensors.range_check)."""
    print(f"\nrange detector on {quality['sweeps']} sweeps of the five scenes' crowds, clutter around the robot")
    print(
        f"{'band m':<8} {'precision':>9} {'recall':>7} {'recall_all':>10} {'detections':>10} {'visible':>8} "
        f"{'people':>7}"
    )
    for (lo, hi), f in zip(quality["bands_m"], quality["per_band"], strict=True):
        def pct(v):
            return "-" if v is None else f"{100 * v:.1f}%"

        print(
            f"{f'{lo:g}-{hi:g}':<8} {pct(f['precision']):>9} {pct(f['recall']):>7} {pct(f['recall_all']):>10} "
            f"{f['detections']:>10d} {f['visible_people']:>8d} {f['people']:>7d}"
        )
    print("recall: of the people at least 3 beams touched; recall_all: of everyone in the band, hidden ones too")


def write_json(rows: list[LidarBenchRow], path: Path, quality: dict | None = None) -> None:
    doc = {**provenance(), "rows": [asdict(r) for r in rows], "detector": quality}
    Path(path).write_text(json.dumps(doc, indent=2) + "\n")
