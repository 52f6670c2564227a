"""Tracked entities: what the tracker hands to the predictor and the GVO controller.

An entity is a person or a group (DESIGN.md section 3): an id, its kind, how
many people it holds, its position history in the odometry frame, and a
radius. A group's history is its members' centroid and its radius covers every
member, so a controller that avoids the entity never plans between members.
A person alone is a group of one (kind "person", member_count 1). A group
may also carry where its members stand relative to the centroid at the
latest row (`member_offsets_m`); the controller then uses the inflated
convex hull of the members as the group's footprint instead of the disk.

History rows are evenly spaced `dt_s` apart, oldest first; the last row was
observed at `stamp_s` (odometry clock, the same clock as the robot state). An
entity with a single row has been seen for less than one observation interval:
nothing is known of its motion yet (`is_new`).

Construction validates everything and raises `EntityError` naming the field,
so a malformed entity never reaches the controller. NumPy only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

GROUP_ENTITY_BASE = 1_000_000  # a group entity's id: this base + an id of its own (the smallest member id, or the
# tracker's group counter): above every person id, so ids of people and groups never meet

KINDS: tuple[str, ...] = ("person", "group")
PERSON_RADIUS_M = 0.25  # shoulder half-width of an adult, the body disk a tracker reports


class EntityError(ValueError):
    """An entity is malformed; the message names the entity and the field."""


@dataclass(frozen=True, eq=False)
class Entity:
    entity_id: int
    kind: str  # "person" | "group"
    member_count: int  # 1 for a person, >= 2 for a group
    history_m: np.ndarray  # (n_obs, 2) float64, odometry frame, oldest first, read-only
    radius_m: float  # person: body radius; group: covers every member around the centroid
    stamp_s: float  # time of history_m[-1]
    dt_s: float  # spacing of history_m rows
    member_offsets_m: np.ndarray | None = None  # (member_count, 2) groups: members relative to history_m[-1]
    member_radius_m: float = PERSON_RADIUS_M  # body radius of one member

    def __post_init__(self) -> None:
        who = f"entity {self.entity_id!r}"
        if isinstance(self.entity_id, bool) or not isinstance(self.entity_id, int | np.integer):
            raise EntityError(f"{who}: entity_id must be an int")
        if self.kind not in KINDS:
            raise EntityError(f"{who}: kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if isinstance(self.member_count, bool) or not isinstance(self.member_count, int | np.integer):
            raise EntityError(f"{who}: member_count must be an int")
        if self.kind == "person" and self.member_count != 1:
            raise EntityError(f"{who}: a person has member_count 1, got {self.member_count}")
        if self.kind == "group" and self.member_count < 2:
            raise EntityError(f"{who}: a group has member_count >= 2, got {self.member_count}")
        history = np.array(self.history_m, dtype=np.float64)  # a private copy
        if history.ndim != 2 or history.shape[1] != 2 or history.shape[0] < 1:
            raise EntityError(f"{who}: history_m must be (n_obs >= 1, 2), got shape {history.shape}")
        if not np.all(np.isfinite(history)):
            raise EntityError(f"{who}: history_m must be finite (drop or repair the track first)")
        history.setflags(write=False)
        object.__setattr__(self, "history_m", history)
        for name in ("radius_m", "dt_s"):
            value = getattr(self, name)
            if not isinstance(value, int | float | np.floating) or not math.isfinite(value) or value <= 0:
                raise EntityError(f"{who}: {name} must be a finite number > 0, got {value!r}")
            object.__setattr__(self, name, float(value))
        if not isinstance(self.stamp_s, int | float | np.floating) or not math.isfinite(self.stamp_s):
            raise EntityError(f"{who}: stamp_s must be a finite number, got {self.stamp_s!r}")
        object.__setattr__(self, "stamp_s", float(self.stamp_s))
        value = self.member_radius_m
        if not isinstance(value, int | float | np.floating) or not math.isfinite(value) or value <= 0:
            raise EntityError(f"{who}: member_radius_m must be a finite number > 0, got {value!r}")
        object.__setattr__(self, "member_radius_m", float(value))
        if self.member_offsets_m is not None:
            offsets = np.array(self.member_offsets_m, dtype=np.float64)
            if offsets.shape != (self.member_count, 2) or not np.all(np.isfinite(offsets)):
                raise EntityError(
                    f"{who}: member_offsets_m must be finite ({self.member_count}, 2), got shape {offsets.shape}"
                )
            spread_m = float(np.max(np.hypot(offsets[:, 0], offsets[:, 1])))
            if spread_m + self.member_radius_m > self.radius_m + 1e-9:
                raise EntityError(
                    f"{who}: radius_m {self.radius_m:.3f} does not cover its members "
                    f"(farthest {spread_m:.3f} m + member radius {self.member_radius_m:.3f} m)"
                )
            offsets.setflags(write=False)
            object.__setattr__(self, "member_offsets_m", offsets)

    @property
    def position_m(self) -> np.ndarray:  # (2,) latest observed position
        return self.history_m[-1]

    @property
    def is_new(self) -> bool:
        """Seen for less than one observation interval: no velocity is known."""
        return self.history_m.shape[0] < 2


def group_entity(
    entity_id: int,
    members_history_m: np.ndarray,
    stamp_s: float,
    dt_s: float,
    member_radius_m: float = PERSON_RADIUS_M,
) -> Entity:
    """One group entity from its members' aligned histories.

    members_history_m: (n_members >= 2, n_obs, 2), rows aligned in time, last row at stamp_s.
    The history is the members' centroid; the radius is the farthest member's
    distance from the centroid at the latest row plus one member radius, so the
    disk covers every member (and every segment between two members); the
    members' offsets from the centroid at the latest row travel along.
    """
    members = np.asarray(members_history_m, dtype=np.float64)
    if members.ndim != 3 or members.shape[0] < 2 or members.shape[2] != 2 or members.shape[1] < 1:
        raise EntityError(
            f"entity {entity_id!r}: members_history_m must be (n_members >= 2, n_obs >= 1, 2), got {members.shape}"
        )
    centroid = members.mean(axis=0)  # (n_obs, 2)
    offsets = members[:, -1] - centroid[-1]  # (n_members, 2)
    spread_m = float(np.max(np.hypot(offsets[:, 0], offsets[:, 1])))
    return Entity(
        entity_id=entity_id,
        kind="group",
        member_count=int(members.shape[0]),
        history_m=centroid,
        radius_m=spread_m + member_radius_m,
        stamp_s=stamp_s,
        dt_s=dt_s,
        member_offsets_m=offsets,
        member_radius_m=member_radius_m,
    )
