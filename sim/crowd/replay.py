"""Pedestrians replayed from the real ETH/UCY tracks, smoothly interpolated, as mocap capsules.

The tracks are the raw obsmat scenes through the project's one loader
(`edge.replay.crowd.load_replay`: a regular 0.4 s grid, NaN where a
person is not annotated, group labels from groups.txt). Between annotations
positions follow a cubic Hermite (Catmull-Rom) curve through them: it passes
through every annotated point and its velocity is continuous, where linear
interpolation would jerk every 0.4 s. A person is present between their first
and last annotation (a gap in a track is absence); people do not react to the
robot.

`CrowdReplay` holds one episode's window: only the people present in it. Time
is replay time in seconds (step k is at k * 0.4 s), the clock the tracker
stamps entities with.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edge.entities import GROUP_ENTITY_BASE, PERSON_RADIUS_M
from edge.replay.crowd import Replay
from sim.robot.world_objects import PersonBody

SOLO_GROUP_BASE = GROUP_ENTITY_BASE  # group id of a person in no labelled group: base + person id
PARKED_XY_M = (1.0e4, 1.0e4)  # where absent people wait, far outside any camera's range
PERSON_HEIGHT_M = 1.70
# Colours: members of one labelled group share a saturated colour; people alone are grey-blue.
_GROUP_PALETTE = (
    (0.90, 0.30, 0.20),
    (0.20, 0.60, 0.90),
    (0.95, 0.75, 0.15),
    (0.55, 0.30, 0.85),
    (0.20, 0.75, 0.35),
    (0.95, 0.45, 0.70),
    (0.10, 0.80, 0.80),
    (0.60, 0.45, 0.25),
)
_SOLO_RGBA = (0.55, 0.58, 0.65, 1.0)


@dataclass(frozen=True, eq=False)
class CrowdReplay:
    scene: str
    dt_s: float  # annotation spacing (0.4 s)
    first_step: int  # replay step of row 0
    positions_m: np.ndarray  # (n_steps, n, 2) annotated positions, NaN where absent
    tangents_m: np.ndarray  # (n_steps, n, 2) Catmull-Rom tangents, metres per step
    ped_ids: np.ndarray  # (n,) int64
    labels: np.ndarray  # (n,) group label, -1 when none
    seen_from_s: np.ndarray  # (n,) replay time of each person's first annotation in the whole scene

    @classmethod
    def window(cls, replay: Replay, first_step: int, last_step: int) -> CrowdReplay:
        """People present anywhere in replay steps [first_step, last_step] (one step of context each side)."""
        lo = max(first_step - 1, 0)
        hi = min(last_step + 2, replay.n_steps)
        pos = replay.positions_m[lo:hi]  # (steps, n_all, 2)
        keep = np.flatnonzero(~np.isnan(pos[..., 0]).all(axis=0))
        pos = pos[:, keep]
        prev = np.full_like(pos, np.nan)
        prev[1:] = pos[:-1]
        nxt = np.full_like(pos, np.nan)
        nxt[:-1] = pos[1:]
        has_p, has_n, here = ~np.isnan(prev[..., :1]), ~np.isnan(nxt[..., :1]), ~np.isnan(pos[..., :1])
        tangent = np.where(
            has_p & has_n,
            0.5 * (nxt - prev),
            np.where(has_n & here, nxt - pos, np.where(has_p & here, pos - prev, 0.0)),
        )
        tangent = np.nan_to_num(tangent)
        return cls(
            scene=replay.scene,
            dt_s=replay.dt_s,
            first_step=lo,
            positions_m=pos,
            tangents_m=tangent,
            ped_ids=replay.ped_ids[keep].astype(np.int64),
            labels=np.asarray(replay.labels)[keep].astype(np.int64),
            seen_from_s=replay.first_step[keep].astype(np.float64) * replay.dt_s,
        )

    @property
    def n_people(self) -> int:
        return int(self.ped_ids.size)

    @property
    def t_end_s(self) -> float:
        return (self.first_step + self.positions_m.shape[0] - 1) * self.dt_s

    def positions_at(self, t_s: float) -> np.ndarray:
        """(n, 2) positions at replay time `t_s`, NaN for anyone absent then."""
        s = t_s / self.dt_s - self.first_step
        n_steps = self.positions_m.shape[0]
        k = int(math.floor(s))
        if k < 0 or k >= n_steps:
            return np.full((self.n_people, 2), np.nan)
        u = s - k
        p0 = self.positions_m[k]
        if k + 1 >= n_steps or u < 1e-9:
            return p0.copy()
        p1 = self.positions_m[k + 1]
        m0, m1 = self.tangents_m[k], self.tangents_m[k + 1]
        u2, u3 = u * u, u * u * u
        return (
            (2 * u3 - 3 * u2 + 1) * p0 + (u3 - 2 * u2 + u) * m0 + (-2 * u3 + 3 * u2) * p1 + (u3 - u2) * m1
        )  # NaN unless present at both ends

    def group_ids(self) -> np.ndarray:
        """(n,) group id per person: the label, or a group of one."""
        return np.where(self.labels >= 0, self.labels, SOLO_GROUP_BASE + self.ped_ids)

    def person_bodies(
        self,
        rgba: np.ndarray | None = None,
        radius_m: np.ndarray | None = None,
        height_m: np.ndarray | None = None,
    ) -> list[PersonBody]:
        """One mocap capsule per person, parked until they appear; group members share a colour.

        Optional per-person appearance, independent of group (detector training data must not let colour
        identify a group): rgba (n, 4), radius_m (n,), height_m (n,) replace the group colour and the
        default size.
        """
        n = self.n_people
        for name, value, shape in (("rgba", rgba, (n, 4)), ("radius_m", radius_m, (n,)), ("height_m", height_m, (n,))):
            if value is not None and np.shape(value) != shape:
                raise ValueError(f"person_bodies: {name} must be {shape} (one per person), got {np.shape(value)}")
        bodies = []
        for i, (pid, label, gid) in enumerate(
            zip(self.ped_ids.tolist(), self.labels.tolist(), self.group_ids().tolist(), strict=True)
        ):
            colour = _SOLO_RGBA if label < 0 else (*_GROUP_PALETTE[label % len(_GROUP_PALETTE)], 1.0)
            if rgba is not None:
                colour = tuple(float(v) for v in rgba[i])
            bodies.append(
                PersonBody(
                    person_id=pid,
                    group_id=gid,
                    x_m=PARKED_XY_M[0],
                    y_m=PARKED_XY_M[1],
                    radius_m=PERSON_RADIUS_M if radius_m is None else float(radius_m[i]),
                    height_m=PERSON_HEIGHT_M if height_m is None else float(height_m[i]),
                    rgba=colour,
                )
            )
        return bodies


def parked(xy_m: np.ndarray) -> np.ndarray:
    """Positions for the mocap bodies: NaN (absent) replaced by the parking spot; (n, 2)."""
    return np.where(np.isnan(xy_m), np.array(PARKED_XY_M), xy_m)
