"""Typed frozen configs whose unknown keys are errors.

Every config in the bridge is a frozen dataclass deriving from `FrozenConfig`:
`Cfg.from_dict({...})` refuses keys the dataclass does not define and values
of the wrong type, naming the key and what it expected.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Mapping
from typing import Any, Self

from firmware_bridge.errors import ConfigError


def _accepts(expected: Any, value: Any) -> bool:
    if expected is Any:
        return True
    origin = typing.get_origin(expected)
    if origin in (typing.Union, types.UnionType):
        return any(_accepts(arg, value) for arg in typing.get_args(expected))
    if expected is type(None):
        return value is None
    if expected is float:
        return isinstance(value, int | float) and not isinstance(value, bool)
    if expected is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if origin is not None:
        return isinstance(value, origin)
    return isinstance(value, expected)


@dataclasses.dataclass(frozen=True)
class FrozenConfig:
    """Base of every config: frozen, typed, unknown keys rejected."""

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Self:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{cls.__name__}: expected a mapping, got {type(data).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - set(fields))
        if unknown:
            raise ConfigError(
                f"{cls.__name__}: unknown key(s) {', '.join(unknown)}; valid keys are {', '.join(fields)}"
            )
        hints = typing.get_type_hints(cls)
        values: dict[str, Any] = {}
        for name, value in data.items():
            expected = hints[name]
            if not _accepts(expected, value):
                raise ConfigError(
                    f"{cls.__name__}.{name}: expected {getattr(expected, '__name__', expected)}, "
                    f"got {type(value).__name__} {value!r}"
                )
            values[name] = float(value) if expected is float else value
        return cls(**values)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def require_positive(owner: str, **values: float) -> None:
    """Raise ConfigError naming the first value that is not a finite number > 0."""
    for name, value in values.items():
        if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
            raise ConfigError(f"{owner}.{name} must be a finite number > 0, got {value!r}")
