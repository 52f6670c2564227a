"""Robot-pedestrian and robot-clutter touching.

People (`CrowdContact`) have no physical contact, so it is measured on the
geometry. Each control tick: a cheap planar prefilter (robot base to each
person's axis) and, for anyone within reach, MuJoCo's exact signed distance
between every robot geom (body and legs) and that person's capsule; touching
means a distance below zero.

Clutter (`ClutterContact`: the scene's static boxes, sim.crowd.clutter) is
solid: the physics pushes back, so touching is what the physics found, a
contact of this step between a robot geom and the box with a distance below
zero.
"""

from __future__ import annotations

from collections.abc import Sequence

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


class ClutterContact:
    """Which of the world's clutter boxes (by geom name, in the order given) a robot geom touches now."""

    def __init__(self, world: Go2World, names: Sequence[str]) -> None:
        self.world = world
        m = world.model
        self.names = tuple(names)
        self._index = np.full(m.ngeom, -1, dtype=np.int64)  # (ngeom,) clutter index of each geom, -1 none
        for k, name in enumerate(self.names):
            g = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, name)
            if g < 0:
                raise ValueError(f"ClutterContact: the world has no geom named {name!r}")
            self._index[g] = k
        self._robot = world.robot_body_mask[m.geom_bodyid]  # (ngeom,) bool
        self._touching = np.zeros(len(self.names), dtype=bool)

    def touching(self) -> np.ndarray:
        """(n_boxes,) bool: a contact of the last physics step with a distance below zero."""
        out = self._touching
        out[:] = False
        d = self.world.data
        if not self.names or d.ncon == 0:
            return out
        geom = d.contact.geom[: d.ncon]  # (ncon, 2)
        ia, ib = self._index[geom[:, 0]], self._index[geom[:, 1]]
        robot_box = ((ia >= 0) & self._robot[geom[:, 1]]) | ((ib >= 0) & self._robot[geom[:, 0]])
        hit = robot_box & (d.contact.dist[: d.ncon] < 0.0)
        out[np.maximum(ia, ib)[hit]] = True
        return out
