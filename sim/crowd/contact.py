"""Robot-pedestrian touching, measured on the geometry (people have no physical contact).

Each control tick: a cheap planar prefilter (robot base to each person's
axis) and, for anyone within reach, MuJoCo's exact signed distance between
every robot geom (body and legs) and that person's capsule; touching means a
distance below zero.
"""

from __future__ import annotations

import numpy as np

from sim.robot.model import person_body_name
from sim.robot.mujoco_gl import mujoco
from sim.robot.world import Go2World

ROBOT_REACH_M = 0.5  # farther than any robot geom reaches from the base origin in the plane


class CrowdContact:
    def __init__(self, world: Go2World) -> None:
        self.world = world
        m = world.model
        self.robot_geoms = np.flatnonzero(world.robot_body_mask[m.geom_bodyid])  # (n_geoms,)
        self.person_geoms = np.array(
            [
                mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"{person_body_name(p.person_id)}_capsule")
                for p in world.persons
            ],
            dtype=np.int64,
        )  # (n_persons,)
        radii = np.array([p.radius_m for p in world.persons])
        self._reach_m = ROBOT_REACH_M + (radii.max() if radii.size else 0.0)
        self._touching = np.zeros(len(world.persons), dtype=bool)

    def touching(self, persons_xy_m: np.ndarray) -> np.ndarray:
        """(n_persons,) bool for the current state; `persons_xy_m` (n, 2), NaN for absent people."""
        w = self.world
        base = w.base_pos_m()
        d = np.hypot(persons_xy_m[:, 0] - base[0], persons_xy_m[:, 1] - base[1])
        out = self._touching
        out[:] = False
        for j in np.flatnonzero(d < self._reach_m).tolist():
            g = int(self.person_geoms[j])
            for r in self.robot_geoms.tolist():
                if mujoco.mj_geomDistance(w.model, w.data, r, g, 0.05, None) < 0.0:
                    out[j] = True
                    break
        return out
