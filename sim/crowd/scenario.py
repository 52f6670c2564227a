"""Scenarios: which real scene, from which replay step, the robot's start and goal, the clutter.

A scenario file (`sim/scenarios/NAME.json`) holds one `Scenario`; unknown keys
are errors:

    name          the file's stem
    scene         one of edge.replay.crowd.SCENES
    start_step    replay step (0.4 s) at which the robot sets off
    start_m       [x, y] scene (world) frame; the robot starts facing the goal
    goal_m        [x, y]
    time_limit_s  0: time_limit_factor x the straight-line time at top speed
    clutter       static things that are not people, a list of
                  {"kind": "pole" | "bin" | "bench" | "wall", "xy_m": [x, y], "yaw_rad": yaw}
                  (sizes per kind: sim.crowd.clutter.KINDS); optional, default none

The five files' clutter was placed by the rule of `sim.crowd.clutter` (`with_clutter`: clear of
every replayed person over the time allowed at the default 3 x the straight-line time at 1 m/s,
plus 5 s); an edited list is used as it stands. The suite's scenarios are drawn the way the GVO
bench draws its episodes (`edge.replay.crowd.select_episodes`: crossings 10-15 m through the
busiest periods, across the main flow), deterministic for a seed, each with the rule's clutter.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, replace
from pathlib import Path

from edge.replay.crowd import SCENES, load_replay, select_episodes
from firmware_bridge.config import FrozenConfig
from firmware_bridge.errors import ConfigError
from sim.crowd.clutter import Clutter, scenario_clutter

SCENARIO_DIR = Path(__file__).resolve().parents[1] / "scenarios"  # sim/scenarios


@dataclass(frozen=True)
class Scenario(FrozenConfig):
    name: str
    scene: str  # one of edge.replay.crowd.SCENES
    start_step: int  # replay step (0.4 s) at which the robot sets off
    start_m: tuple[float, float]  # scene (world) frame; the robot faces the goal
    goal_m: tuple[float, float]
    time_limit_s: float = 0.0  # 0: time_limit_factor x the straight-line time at top speed
    clutter: tuple[Clutter, ...] = ()  # static boxes that are not people (sim.crowd.clutter)

    def __post_init__(self) -> None:
        if self.scene not in SCENES:
            raise ConfigError(f"Scenario {self.name}: scene must be one of {', '.join(SCENES)}, got {self.scene!r}")
        if self.start_step < 0 or self.time_limit_s < 0:
            raise ConfigError(f"Scenario {self.name}: start_step and time_limit_s must be >= 0")
        if len(self.start_m) != 2 or len(self.goal_m) != 2:
            raise ConfigError(f"Scenario {self.name}: start_m and goal_m need 2 values each")
        if self.length_m < 1.0:
            raise ConfigError(f"Scenario {self.name}: start and goal are only {self.length_m:.2f} m apart")
        bad = [c for c in self.clutter if not isinstance(c, Clutter)]
        if bad:
            raise ConfigError(f"Scenario {self.name}: clutter items must be sim.crowd.clutter.Clutter, got {bad[0]!r}")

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
        if isinstance(values.get("clutter"), list | tuple):
            values["clutter"] = tuple(
                Clutter.from_json(c) if isinstance(c, dict) else c for c in values["clutter"]
            )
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


def time_allowed_s(scenario: Scenario, speed_max_mps: float, time_limit_factor: float) -> float:
    """The episode's time limit (sim.episodes.episode): the scenario's own, else the factor x the straight line."""
    return scenario.time_limit_s or time_limit_factor * scenario.length_m / speed_max_mps


def with_clutter(
    scenario: Scenario, speed_max_mps: float = 1.0, time_limit_factor: float = 3.0, replay=None
) -> Scenario:
    """The scenario with the placement rule's clutter (sim.crowd.clutter) for its time allowed."""
    replay = replay if replay is not None else load_replay(scenario.scene)
    allowed = time_allowed_s(scenario, speed_max_mps, time_limit_factor)
    items = scenario_clutter(replay, scenario.start_step, scenario.start_m, scenario.goal_m, allowed)
    return replace(scenario, clutter=items)


def suite_scenarios(
    scenes: tuple[str, ...], per_scene: int, seed: int, speed_max_mps: float, time_limit_factor: float,
    clutter: bool = True,
) -> list[Scenario]:
    """`per_scene` crossings of each scene, as the GVO bench selects them; with `clutter`, the rule's."""
    out = []
    for scene in scenes:
        replay = load_replay(scene)
        for ep in select_episodes(replay, per_scene, seed, speed_max_mps, time_limit_factor):
            sc = Scenario(f"{scene}_{ep.index:02d}", scene, ep.start_step, ep.start_m, ep.goal_m)
            out.append(with_clutter(sc, speed_max_mps, time_limit_factor, replay) if clutter else sc)
    return out
