"""Clutter that is not people: poles, bins, benches and wall segments, placed where no replayed person walks.

A scenario's clutter (`Scenario.clutter`, the `clutter` list of a scenario file) is static boxes in
the scene (world) frame. Each item names a kind, its centre and its yaw:

    {"kind": "pole", "xy_m": [4.58, 9.15], "yaw_rad": -1.76}

and the kind fixes its size (`KINDS`, half sizes in metres):

    pole   0.05 x 0.05 x 2.00   a 0.1 m post, 4 m tall (a lamp post: thinner and taller than any person)
    bin    0.25 x 0.25 x 0.45   0.9 m tall (lower than the 1.2 m a person reaches)
    bench  0.90 x 0.25 x 0.22   long and low
    wall   1.25 x 0.10 x 1.50   a 2.5 m segment, 3 m tall, flat

In the world they are MuJoCo boxes (`Clutter.box`): the LiDAR and the camera see them, and the
robot's legs and body collide with them (the people are ghosts and never do).

The placement rule (`place_clutter`, deterministic, no random draw) works in the crossing's own
frame: `a` along the straight line from the start toward the goal, `d` to its left. `TEMPLATE`
asks for a pole on the line 2 m past the start and another 2 m before the goal (the robot must go
round them), a bin and a bench beside the line, a wall segment along it and a pole off it. Each
item takes the first spot, nearest its wish first (a 0.25 m grid up to `SEARCH_M` away, ties in a
fixed order), whose footprint (the rotated rectangle) is

- at least `PERSON_CLEAR_M` from every replayed person's centre (the Catmull-Rom path the sim
  replays, sampled every `SAMPLE_S`) over the episode's time allowed plus `SLACK_S`, so a person
  (radius at most 0.27 m) never passes through it;
- at least `ENDS_CLEAR_M` from the start and the goal;
- at least `GAP_M` from every item placed before it (the robot passes between any two at ease).

An item with no such spot is left out: a scene gets fewer. Crossings run through the busiest
part of a scene, where people walk everywhere over half a minute, so the clutter ends up where
the robot enters and leaves the crowd. Coordinates are rounded to the millimetre.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.plan.static_obstacles import rectangle_disks
from edge.replay.crowd import Replay
from firmware_bridge.config import FrozenConfig
from firmware_bridge.errors import ConfigError
from sim.crowd.replay import CrowdReplay
from sim.robot.world_objects import StaticBox

KINDS: dict[str, tuple[tuple[float, float, float], tuple[float, float, float, float]]] = {
    "pole": ((0.05, 0.05, 2.00), (0.35, 0.35, 0.38, 1.0)),
    "bin": ((0.25, 0.25, 0.45), (0.20, 0.45, 0.25, 1.0)),
    "bench": ((0.90, 0.25, 0.22), (0.55, 0.38, 0.22, 1.0)),
    "wall": ((1.25, 0.10, 1.50), (0.75, 0.72, 0.68, 1.0)),
}
# (kind, anchor "start" or "goal", a_m from the anchor along the line, d_m to its left, yaw from the line)
TEMPLATE: tuple[tuple[str, str, float, float, float], ...] = (
    ("pole", "start", 2.0, 0.0, 0.0),
    ("pole", "goal", -2.0, 0.0, 0.0),
    ("bin", "start", 3.0, 2.2, 0.0),
    ("bench", "goal", -3.5, -2.2, 0.0),
    ("wall", "start", 1.5, -2.5, 0.0),
    ("pole", "goal", -1.0, 2.0, 0.0),
)
PERSON_CLEAR_M = 0.5  # footprint to any person's centre
ENDS_CLEAR_M = 1.2  # footprint to the start and to the goal
GAP_M = 2.0  # footprint to footprint: a passage the robot takes without squeezing
SEARCH_M = 2.5  # how far from its wish an item may move
GRID_M = 0.25
SAMPLE_S = 0.05
SLACK_S = 5.0  # past the time allowed


@dataclass(frozen=True)
class Clutter(FrozenConfig):
    kind: str
    xy_m: tuple[float, float]  # scene (world) frame
    yaw_rad: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"Clutter.kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if len(self.xy_m) != 2 or not all(math.isfinite(v) for v in (*self.xy_m, self.yaw_rad)):
            raise ConfigError(f"Clutter {self.kind}: xy_m needs 2 finite values and yaw_rad a finite one")

    @property
    def half_size_m(self) -> tuple[float, float, float]:
        return KINDS[self.kind][0]

    def box(self, name: str) -> StaticBox:
        """The MuJoCo box standing on the floor."""
        half, rgba = KINDS[self.kind]
        return StaticBox(name, (self.xy_m[0], self.xy_m[1], half[2]), half, self.yaw_rad, rgba)

    @classmethod
    def from_json(cls, data: dict) -> Clutter:
        values = dict(data)
        if isinstance(values.get("xy_m"), list):
            values["xy_m"] = tuple(float(v) for v in values["xy_m"])
        return cls.from_dict(values)


def clutter_boxes(clutter: tuple[Clutter, ...]) -> tuple[StaticBox, ...]:
    """The world's boxes, named clutter_00_pole, clutter_01_bin, ... in the scenario's order."""
    return tuple(c.box(f"clutter_{i:02d}_{c.kind}") for i, c in enumerate(clutter))


def clutter_disks(clutter: tuple[Clutter, ...]) -> tuple[np.ndarray, np.ndarray]:
    """The footprints as the disks the controller avoids (scene frame): centres (n, 2), radii (n,)
    (edge.plan.static_obstacles.rectangle_disks: a pole or a bin one disk, a bench or a wall a chain)."""
    if not clutter:
        return np.zeros((0, 2)), np.zeros(0)
    return rectangle_disks(
        np.array([c.xy_m for c in clutter]), np.array([c.half_size_m[:2] for c in clutter]),
        np.array([c.yaw_rad for c in clutter]),
    )


def footprint_distance_m(points_m: np.ndarray, item: Clutter) -> np.ndarray:
    """(n,) distance in the plane from each point (n, 2) to the item's footprint (0 inside)."""
    hx, hy, _ = item.half_size_m
    c, s = math.cos(item.yaw_rad), math.sin(item.yaw_rad)
    dx, dy = points_m[:, 0] - item.xy_m[0], points_m[:, 1] - item.xy_m[1]
    u, v = c * dx + s * dy, -s * dx + c * dy  # in the item's frame
    return np.hypot(np.maximum(np.abs(u) - hx, 0.0), np.maximum(np.abs(v) - hy, 0.0))


def corners_m(item: Clutter) -> np.ndarray:
    """(4, 2) the footprint's corners, counter-clockwise, scene frame."""
    hx, hy, _ = item.half_size_m
    c, s = math.cos(item.yaw_rad), math.sin(item.yaw_rad)
    local = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    return np.column_stack([item.xy_m[0] + c * local[:, 0] - s * local[:, 1],
                            item.xy_m[1] + s * local[:, 0] + c * local[:, 1]])


def _outline_m(item: Clutter, step_m: float = 0.1) -> np.ndarray:
    """(q, 2) points on the footprint's edge, at most step_m apart."""
    hx, hy, _ = item.half_size_m
    corners = np.array([[hx, hy], [-hx, hy], [-hx, -hy], [hx, -hy]])
    pts = []
    for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True):
        n = max(1, math.ceil(float(np.hypot(*(b - a))) / step_m))
        pts.append(a + np.arange(n)[:, None] / n * (b - a))
    local = np.concatenate(pts)
    c, s = math.cos(item.yaw_rad), math.sin(item.yaw_rad)
    return np.column_stack([item.xy_m[0] + c * local[:, 0] - s * local[:, 1],
                            item.xy_m[1] + s * local[:, 0] + c * local[:, 1]])


def footprint_gap_m(a: Clutter, b: Clutter) -> float:
    """Distance between two footprints (0 when they overlap), to the outline sampling."""
    return float(min(footprint_distance_m(_outline_m(a), b).min(), footprint_distance_m(_outline_m(b), a).min()))


def walked_points_m(replay: Replay, start_step: int, window_s: float, sample_s: float = SAMPLE_S) -> np.ndarray:
    """(n, 2) every replayed person's centre, as the sim moves them, every sample_s over
    [start_step, start_step + window_s] (the warm-up shows the start step's positions)."""
    last = start_step + int(math.ceil(window_s / replay.dt_s)) + 1
    crowd = CrowdReplay.window(replay, start_step, last)
    t0 = start_step * replay.dt_s
    times = t0 + np.arange(0.0, window_s + 1e-9, sample_s)
    pts = np.concatenate([crowd.positions_at(float(t)) for t in times]) if crowd.n_people else np.zeros((0, 2))
    return pts[~np.isnan(pts[:, 0])]


def _candidates() -> np.ndarray:
    """(c, 2) offsets on the search grid, nearest first (then by angle, then x: a fixed order)."""
    n = int(round(SEARCH_M / GRID_M))
    g = np.arange(-n, n + 1) * GRID_M
    xy = np.stack(np.meshgrid(g, g, indexing="ij"), axis=-1).reshape(-1, 2)
    r = np.round(np.hypot(xy[:, 0], xy[:, 1]), 9)
    keep = r <= SEARCH_M + 1e-9
    xy, r = xy[keep], r[keep]
    ang = np.round(np.arctan2(xy[:, 1], xy[:, 0]), 9)
    return xy[np.lexsort((xy[:, 0], ang, r))]


def place_clutter(
    start_m: tuple[float, float], goal_m: tuple[float, float], walked_m: np.ndarray,
    template: tuple[tuple[str, str, float, float, float], ...] = TEMPLATE,
) -> tuple[Clutter, ...]:
    """The template's items for one crossing (scene frame), each clear of `walked_m` (n, 2), the ends and
    the items before it; see the module docstring."""
    start, goal = np.asarray(start_m, np.float64), np.asarray(goal_m, np.float64)
    length = float(np.hypot(*(goal - start)))
    if length <= 0.0:
        raise ConfigError("place_clutter: start and goal coincide")
    along = (goal - start) / length
    left = np.array([-along[1], along[0]])
    line_yaw = math.atan2(along[1], along[0])
    ends = np.stack([start, goal])
    offsets = _candidates()
    placed: list[Clutter] = []
    for kind, anchor, a_m, d_m, yaw in template:
        wish = (start if anchor == "start" else goal) + a_m * along + d_m * left
        yaw_rad = round(math.remainder(line_yaw + yaw, math.tau), 3)
        reach = float(np.hypot(*KINDS[kind][0][:2])) + SEARCH_M + PERSON_CLEAR_M
        near = walked_m[np.hypot(walked_m[:, 0] - wish[0], walked_m[:, 1] - wish[1]) <= reach]
        for off in offsets:
            xy = wish + off[0] * along + off[1] * left
            item = Clutter(kind, (round(float(xy[0]), 3), round(float(xy[1]), 3)), yaw_rad)
            if footprint_distance_m(ends, item).min() < ENDS_CLEAR_M:
                continue
            if near.shape[0] and footprint_distance_m(near, item).min() < PERSON_CLEAR_M:
                continue
            if any(footprint_gap_m(item, other) < GAP_M for other in placed):
                continue
            placed.append(item)
            break
    return tuple(placed)


def scenario_clutter(
    replay: Replay, start_step: int, start_m: tuple[float, float], goal_m: tuple[float, float], time_allowed_s: float
) -> tuple[Clutter, ...]:
    """The rule's clutter for a crossing that sets off at `start_step` with `time_allowed_s` to reach its goal."""
    return place_clutter(start_m, goal_m, walked_points_m(replay, start_step, time_allowed_s + SLACK_S))
