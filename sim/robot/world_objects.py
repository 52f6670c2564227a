"""What a scene adds to the Go2 world besides the robot: people (mocap capsules) and static boxes.

Persons carry the ids perception is scored on: `person_id` (unique) and
`group_id` (members of one group share it, and a colour; a person alone is a
group of one). The crowd replay moves them by setting mocap positions
(`Go2World.set_person_xy`); the camera's segmentation render maps their geoms
back to these ids for ground-truth boxes.
"""

from __future__ import annotations

from dataclasses import dataclass

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError


@dataclass(frozen=True)
class PersonBody(FrozenConfig):
    person_id: int
    group_id: int
    x_m: float = 0.0
    y_m: float = 0.0
    radius_m: float = 0.22
    height_m: float = 1.70
    rgba: tuple[float, float, float, float] = (0.8, 0.4, 0.2, 1.0)

    def __post_init__(self) -> None:
        require_positive("PersonBody", radius_m=self.radius_m, height_m=self.height_m)
        if self.height_m <= 2 * self.radius_m:
            raise ConfigError(f"PersonBody {self.person_id}: height_m must exceed 2 radius_m")
        if self.person_id < 0 or self.group_id < 0:
            raise ConfigError(f"PersonBody: person_id and group_id must be >= 0, got {self.person_id}, {self.group_id}")


@dataclass(frozen=True)
class StaticBox(FrozenConfig):
    name: str
    center_m: tuple[float, float, float]
    half_size_m: tuple[float, float, float]
    yaw_rad: float = 0.0
    rgba: tuple[float, float, float, float] = (0.7, 0.7, 0.7, 1.0)

    def __post_init__(self) -> None:
        if len(self.center_m) != 3 or len(self.half_size_m) != 3 or min(self.half_size_m) <= 0:
            raise ConfigError(f"StaticBox {self.name}: center_m needs 3 values and half_size_m 3 values > 0")
