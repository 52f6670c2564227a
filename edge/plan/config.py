"""Frozen, typed configuration of the GVO controller and the car model it plans for.

Every value has a unit in its name. `GVOConfig.from_dict` builds a config from
plain JSON-able dicts (nested for `car` and `cost`); an unknown key is an
error that names the key and lists the valid ones, and every value is checked
against its limit. `to_dict` is the inverse, so the values can travel inside a
model file or a run folder.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from firmware_bridge.errors import ConfigError  # the project's one configuration error (a ValueError)
from firmware_bridge.robot import WHEELBASE_M

MAX_SEGMENTS = 1000  # plan segments per rollout (horizon_s / plan_dt_s): the default is 15


def _check_positive(obj: object, names: tuple[str, ...], allow_zero: tuple[str, ...] = ()) -> None:
    cls = type(obj).__name__
    for name in names:
        value = getattr(obj, name)
        if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
            raise ConfigError(f"{cls}.{name} must be a finite number, got {value!r}")
        if value < 0 or (value == 0 and name not in allow_zero):
            limit = ">= 0" if name in allow_zero else "> 0"
            raise ConfigError(f"{cls}.{name} must be {limit}, got {value!r}")


def _build(cls: type, values: dict[str, Any] | None, where: str) -> Any:
    if values is not None and not isinstance(values, dict):
        raise ConfigError(f"{where}: expected a mapping of keys to values, got {type(values).__name__} {values!r}")
    values = dict(values or {})
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; valid keys: {', '.join(sorted(known))}")
    return cls(**values)


@dataclass(frozen=True)
class CarConfig:
    """Car-like robot: wheelbase L, body disk, and the limits the firmware enforces."""

    wheelbase_m: float = WHEELBASE_M
    radius_m: float = 0.35  # disk covering a Go2-class body (0.70 m x 0.31 m)
    speed_max_mps: float = 1.0  # a Go2 trots to 1.5 m/s; in crowds 1.0 keeps the braking distance at 0.25 m
    steer_max_rad: float = 0.6  # minimum turning radius L / tan(0.6) = 0.58 m
    steer_rate_max_radps: float = 1.5
    accel_max_mps2: float = 1.0
    brake_max_mps2: float = 2.0

    def __post_init__(self) -> None:
        _check_positive(self, tuple(f.name for f in fields(self)))
        if self.steer_max_rad >= math.pi / 2:
            raise ConfigError(f"CarConfig.steer_max_rad must be < pi/2, got {self.steer_max_rad!r}")

    @property
    def turn_radius_min_m(self) -> float:
        return self.wheelbase_m / math.tan(self.steer_max_rad)


@dataclass(frozen=True)
class CostWeights:
    """Named terms of the control cost (each term is dimensionless, about 0..1)."""

    preferred: float = 1.0  # squared normalised distance to the preferred control
    time_to_collision: float = 1.0  # 1 - (time to enter the comfort zone) / horizon
    progress: float = 2.0  # minus the closest approach to the goal within the horizon / (v_max * horizon)

    def __post_init__(self) -> None:
        _check_positive(self, tuple(f.name for f in fields(self)), allow_zero=tuple(f.name for f in fields(self)))


@dataclass(frozen=True)
class GVOConfig:
    car: CarConfig = field(default_factory=CarConfig)
    cost: CostWeights = field(default_factory=CostWeights)
    horizon_s: float = 3.0  # controls are held this long when checked
    plan_dt_s: float = 0.2  # sample spacing of the check; the minimum inside each interval is exact
    rollout_substeps: int = 2  # car-model integration steps per plan_dt_s (matches a 0.1 s sim step)
    n_speeds: int = 9  # speed samples in [0, speed_max_mps]
    n_steers: int = 35  # steering samples in [-steer_max_rad, steer_max_rad]
    margin_m: float = 0.15  # added to robot + entity radius
    group_margin_m: float = 0.0  # added again around groups (their space is more than their bodies)
    sigma_gain: float = 0.5  # margin grows by sigma_gain * predicted sigma ...
    sigma_margin_max_m: float = 0.3  # ... up to this much
    stop_margin_gain: float = 1.0  # a control at speed v adds gain * (v reaction_s + v^2 / (2 brake_max)) ...
    reaction_s: float = 0.1  # ... to every radius: the distance it needs to stop (0 gain turns it off)
    comfort_m: float = 0.3  # extra radius of the soft zone behind the time_to_collision cost term
    new_entity_speed_mps: float = 1.5  # a new entity's disk grows at walking speed ...
    new_entity_growth_max_s: float = 1.0  # ... for at most this long
    tie_ttc_s: float = 0.2  # fallback: times to collision this close to the best count as a tie
    fallback_speed_max_mps: float = 0.5  # fallback: only controls up to this speed
    tight_margin_m: float = 0.05  # nothing feasible: try this margin, without sigma growth, ...
    tight_speed_max_mps: float = 0.6  # ... for controls up to this speed (0 turns the tight stage off)
    goal_tolerance_m: float = 0.3  # preferred speed falls to 0 inside this distance of the goal
    patience_s: float = 2.0  # standing still this long with a feasible moving control: take it

    def __post_init__(self) -> None:
        if not isinstance(self.car, CarConfig):
            raise ConfigError(f"GVOConfig.car must be a CarConfig, got {type(self.car).__name__}")
        if not isinstance(self.cost, CostWeights):
            raise ConfigError(f"GVOConfig.cost must be a CostWeights, got {type(self.cost).__name__}")
        positive = ("horizon_s", "plan_dt_s", "new_entity_speed_mps")
        non_negative = (
            "margin_m", "group_margin_m", "stop_margin_gain", "reaction_s",
            "sigma_gain", "sigma_margin_max_m", "comfort_m", "new_entity_growth_max_s",
            "tie_ttc_s", "fallback_speed_max_mps", "tight_margin_m", "tight_speed_max_mps", "goal_tolerance_m",
            "patience_s",
        )
        _check_positive(self, positive + non_negative, allow_zero=non_negative)
        for name, low in (("rollout_substeps", 1), ("n_speeds", 2), ("n_steers", 3)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ConfigError(f"GVOConfig.{name} must be an int >= {low}, got {value!r}")
        n = self.horizon_s / self.plan_dt_s
        if not (math.isfinite(n) and n <= MAX_SEGMENTS):
            raise ConfigError(
                f"GVOConfig.horizon_s / plan_dt_s ({self.horizon_s} / {self.plan_dt_s}) must be at most "
                f"{MAX_SEGMENTS} plan segments"
            )
        if abs(n - round(n)) > 1e-9 or round(n) < 1:
            raise ConfigError(
                f"GVOConfig.horizon_s ({self.horizon_s}) must be a whole multiple of plan_dt_s ({self.plan_dt_s})"
            )

    @property
    def n_segments(self) -> int:
        return int(round(self.horizon_s / self.plan_dt_s))

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> GVOConfig:
        if values is not None and not isinstance(values, dict):
            raise ConfigError(f"GVOConfig: expected a mapping of keys to values, got {type(values).__name__}")
        values = dict(values or {})
        car = _build(CarConfig, values.pop("car", None), "GVOConfig.car")
        cost = _build(CostWeights, values.pop("cost", None), "GVOConfig.cost")
        return _build(cls, {**values, "car": car, "cost": cost}, "GVOConfig")

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)
