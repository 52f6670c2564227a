"""Scenarios: which real scene, from which replay step, the robot's start and goal.

A scenario file (`sim/scenarios/NAME.json`) holds one `Scenario`; unknown keys
are errors. The suite's scenarios are drawn the way the GVO bench draws its
episodes (`edge.replay.crowd.select_episodes`: crossings 10-15 m through
the busiest periods, across the main flow), deterministic for a seed.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from edge.replay.crowd import SCENES, load_replay, select_episodes
from firmware_bridge.config import FrozenConfig
from firmware_bridge.errors import ConfigError

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"  # sim/scenarios


@dataclass(frozen=True)
class Scenario(FrozenConfig):
    name: str
    scene: str  # one of edge.replay.crowd.SCENES
    start_step: int  # replay step (0.4 s) at which the robot sets off
    start_m: tuple[float, float]  # scene (world) frame; the robot faces the goal
    goal_m: tuple[float, float]
    time_limit_s: float = 0.0  # 0: time_limit_factor x the straight-line time at top speed

    def __post_init__(self) -> None:
        if self.scene not in SCENES:
            raise ConfigError(f"Scenario {self.name}: scene must be one of {', '.join(SCENES)}, got {self.scene!r}")
        if self.start_step < 0 or self.time_limit_s < 0:
            raise ConfigError(f"Scenario {self.name}: start_step and time_limit_s must be >= 0")
        if len(self.start_m) != 2 or len(self.goal_m) != 2:
            raise ConfigError(f"Scenario {self.name}: start_m and goal_m need 2 values each")
        if self.length_m < 1.0:
            raise ConfigError(f"Scenario {self.name}: start and goal are only {self.length_m:.2f} m apart")

    @property
    def length_m(self) -> float:
        return math.dist(self.start_m, self.goal_m)

    @property
    def start_yaw_rad(self) -> float:
        return math.atan2(self.goal_m[1] - self.start_m[1], self.goal_m[0] - self.start_m[0])

    @classmethod
    def from_json(cls, data: dict) -> Scenario:
        values = dict(data)
        for key in ("start_m", "goal_m"):
            if isinstance(values.get(key), list):
                values[key] = tuple(float(v) for v in values[key])
        return cls.from_dict(values)

    def to_json(self) -> dict:
        return self.to_dict()


def scenario_names() -> list[str]:
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.json"))


def load_scenario(name: str) -> Scenario:
    path = SCENARIO_DIR / f"{name}.json"
    if not path.is_file():
        raise ConfigError(f"no scenario named {name!r}; known: {', '.join(scenario_names()) or '(none)'}")
    scenario = Scenario.from_json(json.loads(path.read_text()))
    if scenario.name != name:
        raise ConfigError(f"{path}: its name is {scenario.name!r}, not {name!r}")
    return scenario


def suite_scenarios(
    scenes: tuple[str, ...], per_scene: int, seed: int, speed_max_mps: float, time_limit_factor: float
) -> list[Scenario]:
    """`per_scene` crossings of each scene, as the GVO bench selects them."""
    out = []
    for scene in scenes:
        replay = load_replay(scene)
        for ep in select_episodes(replay, per_scene, seed, speed_max_mps, time_limit_factor):
            out.append(Scenario(f"{scene}_{ep.index:02d}", scene, ep.start_step, ep.start_m, ep.goal_m))
    return out
