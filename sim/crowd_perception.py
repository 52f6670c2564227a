"""Ground-truth perception: what a perfect tracker on the robot reports, until the detector lands.

Every person within `sense_range_m` of the robot at the sim's own (smoothly
interpolated) positions, with a history of rows 0.4 s apart (the predictor's
step) going back only as far as the track exists, stamped with replay time.
Groups as the edge runtime forms them (`edge.group_linking.link_groups`:
labelled members linked within 2.5 m now); each linked part of two or more is
ONE group entity (`edge.entities.group_entity`), id GROUP_ENTITY_BASE +
smallest member id, like the GVO bench's tracker model.
"""

from __future__ import annotations

import numpy as np

from edge.entities import PERSON_RADIUS_M, Entity, group_entity
from edge.group_linking import link_groups
from sim.crowd import CrowdReplay

GROUP_ENTITY_BASE = 1_000_000


class GroundTruthTracker:
    def __init__(self, crowd: CrowdReplay, sense_range_m: float = 10.0, obs_len: int = 8) -> None:
        if sense_range_m <= 0 or obs_len < 2:
            raise ValueError(
                f"GroundTruthTracker: need sense_range_m > 0 and obs_len >= 2, got {sense_range_m}, {obs_len}"
            )
        self.crowd = crowd
        self.sense_range_m = sense_range_m
        self.obs_len = obs_len

    def observe(self, t_s: float, robot_xy_m: np.ndarray) -> list[Entity]:
        """Entities at replay time `t_s` for a robot at `robot_xy_m` (2,), world frame."""
        crowd = self.crowd
        now = crowd.positions_at(t_s)  # (n, 2)
        d = np.hypot(now[:, 0] - robot_xy_m[0], now[:, 1] - robot_xy_m[1])
        idx = np.flatnonzero(~np.isnan(now[:, 0]) & (d <= self.sense_range_m))
        if idx.size == 0:
            return []
        rows = [crowd.positions_at(t_s - j * crowd.dt_s)[idx] for j in range(self.obs_len)][::-1]
        window = np.stack(rows)  # (obs_len, k, 2), oldest first
        ok = ~np.isnan(window[..., 0])
        run = np.cumprod(ok[::-1], axis=0).sum(axis=0)  # (k,) contiguous rows up to now
        hist = [window[self.obs_len - r :, j] for j, r in enumerate(run.tolist())]
        part = link_groups(now[idx], crowd.labels[idx])  # (k,) entity index per person
        entities: list[Entity] = []
        for p in range(int(part.max()) + 1):
            members = np.flatnonzero(part == p)
            if members.size == 1:
                j = int(members[0])
                pid = int(crowd.ped_ids[idx[j]])
                entities.append(Entity(pid, "person", 1, hist[j], PERSON_RADIUS_M, t_s, crowd.dt_s))
                continue
            n_rows = min(hist[j].shape[0] for j in members.tolist())
            stacked = np.stack([hist[j][-n_rows:] for j in members.tolist()])  # (n_members, rows, 2)
            gid = GROUP_ENTITY_BASE + int(crowd.ped_ids[idx[members]].min())
            entities.append(group_entity(gid, stacked, t_s, crowd.dt_s, PERSON_RADIUS_M))
        return entities
