"""The robot's forward RGB-D camera, rendered headless, plus ground-truth boxes of people and groups.

    cam = RgbdCamera(world)                 # 320x240 by default (world.camera_config)
    frame = cam.render()                    # CameraFrame: rgb (H, W, 3) uint8, depth_m (H, W) float32
    boxes = cam.ground_truth_boxes()        # GroundTruthBoxes from a segmentation render

Cheap settings (NOTES: ~4 ms RGB + ~2 ms depth at 320x240): no shadows, no
reflections, no multisampling (set in the model), and the robot's own geoms
(group 3) are never drawn, so it cannot see its head or legs.

Depth: MuJoCo's depth buffer gives planar z along the optical axis; this
returns the distance along each pixel's ray, ray = z sqrt(1 + ((u-cx)/f)^2 +
((v-cy)/f)^2) with f = (H/2) / tan(fovy/2), pixel centres at (col + 0.5,
row + 0.5). Sky and anything beyond `max_range_m` read 0 (no return).

Ground truth: every geom of a person's body maps to that person (by body, so
a person made of several geoms still counts once); a person with at least
`min_box_pixels` visible pixels gets the pixel box of what is visible, and a
group's box is the union of its visible members' boxes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.robot import constants as K
from sim.robot.mujoco_gl import mujoco
from sim.robot.world import Go2World


@dataclass(frozen=True)
class CameraIntrinsics:
    width_px: int
    height_px: int
    f_px: float  # square pixels: fx = fy
    cx_px: float
    cy_px: float


@dataclass(frozen=True)
class CameraFrame:
    t_s: float
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32, metres along the ray, 0 = no return


@dataclass(frozen=True)
class GroundTruthBoxes:
    """Pixel boxes (x0, y0, x1, y1): column/row edges, x1 and y1 exclusive."""

    person_ids: np.ndarray  # (n,) int64
    person_group_ids: np.ndarray  # (n,) int64
    person_boxes_px: np.ndarray  # (n, 4) int32
    person_pixels: np.ndarray  # (n,) int64 visible pixels
    group_ids: np.ndarray  # (g,) int64
    group_boxes_px: np.ndarray  # (g, 4) int32
    group_visible_members: np.ndarray  # (g,) int64


class RgbdCamera:
    def __init__(self, world: Go2World) -> None:
        self.world = world
        self.config = c = world.camera_config
        m = world.model
        self._renderer = mujoco.Renderer(m, c.height_px, c.width_px)
        flags = self._renderer.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        self._option = mujoco.MjvOption()
        self._option.geomgroup[:] = 0
        for group in (K.WORLD_GEOM_GROUP, K.PERSON_GEOM_GROUP, 2):
            self._option.geomgroup[group] = 1  # never ROBOT_GEOM_GROUP
        self._option.sitegroup[:] = 0
        f = 0.5 * c.height_px / math.tan(math.radians(0.5 * c.fovy_deg))
        self.intrinsics = CameraIntrinsics(c.width_px, c.height_px, f, 0.5 * c.width_px, 0.5 * c.height_px)
        u = (np.arange(c.width_px) + 0.5 - 0.5 * c.width_px) / f  # (W,)
        v = (np.arange(c.height_px) + 0.5 - 0.5 * c.height_px) / f  # (H,)
        self._ray_factor = np.sqrt(1.0 + u[None, :] ** 2 + v[:, None] ** 2).astype(np.float32)  # (H, W)
        self._rgb = np.empty((c.height_px, c.width_px, 3), dtype=np.uint8)
        self._depth = np.empty((c.height_px, c.width_px), dtype=np.float32)
        self._seg = np.empty((c.height_px, c.width_px, 2), dtype=np.int32)
        self._geom_person = np.append(world.geom_person, -1)  # (ngeom + 1,) person index; [-1] for background
        self._person_ids = np.array([p.person_id for p in world.persons], dtype=np.int64)  # (n_persons,)
        self._person_groups = np.array([p.group_id for p in world.persons], dtype=np.int64)

    def close(self) -> None:
        self._renderer.close()

    def __enter__(self) -> RgbdCamera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _update(self) -> None:
        self._renderer.update_scene(self.world.data, camera=self.world.camera_id, scene_option=self._option)

    def render(self, rgb: bool = True, depth: bool = True) -> CameraFrame:
        """One frame of the current world state (arrays are reused: copy them to keep them)."""
        r = self._renderer
        self._update()
        if rgb:
            r.render(out=self._rgb)
        if depth:
            r.enable_depth_rendering()
            try:
                r.render(out=self._depth)
            finally:
                r.disable_depth_rendering()
            d = self._depth
            d *= self._ray_factor
            d[d >= self.config.max_range_m] = 0.0
        return CameraFrame(self.world.time_s, self._rgb, self._depth)

    def ground_truth_boxes(self) -> GroundTruthBoxes:
        """Boxes of every visible person and group, from a segmentation render of the current state."""
        c = self.config
        r = self._renderer
        self._update()
        r.enable_segmentation_rendering()
        try:
            r.render(out=self._seg)
        finally:
            r.disable_segmentation_rendering()
        obj = self._seg[:, :, 0]
        is_geom = self._seg[:, :, 1] == int(mujoco.mjtObj.mjOBJ_GEOM)
        person = self._geom_person[np.where(is_geom, obj, -1)]  # (H, W) person index or -1
        flat = person.ravel()
        hit = np.flatnonzero(flat >= 0)  # (k,) pixel indices showing a person
        empty = np.zeros(0, dtype=np.int64)
        if hit.size == 0:
            return GroundTruthBoxes(
                empty, empty, np.zeros((0, 4), np.int32), empty, empty, np.zeros((0, 4), np.int32), empty
            )
        who = flat[hit]
        order = np.argsort(who, kind="stable")
        who, pix = who[order], hit[order]
        starts = np.flatnonzero(np.r_[True, who[1:] != who[:-1]])  # (n,)
        rows, cols = np.divmod(pix, c.width_px)
        counts = np.diff(np.r_[starts, who.size])
        boxes = np.stack(
            [
                np.minimum.reduceat(cols, starts),
                np.minimum.reduceat(rows, starts),
                np.maximum.reduceat(cols, starts) + 1,
                np.maximum.reduceat(rows, starts) + 1,
            ],
            axis=1,
        ).astype(np.int32)  # (n, 4)
        keep = counts >= c.min_box_pixels
        index = who[starts][keep]
        boxes, counts = boxes[keep], counts[keep]
        groups = self._person_groups[index]
        group_ids, inverse = np.unique(groups, return_inverse=True)
        g = group_ids.size
        group_boxes = np.empty((g, 4), dtype=np.int32)
        group_boxes[:, 0:2] = np.iinfo(np.int32).max
        group_boxes[:, 2:4] = np.iinfo(np.int32).min
        np.minimum.at(group_boxes[:, 0], inverse, boxes[:, 0])
        np.minimum.at(group_boxes[:, 1], inverse, boxes[:, 1])
        np.maximum.at(group_boxes[:, 2], inverse, boxes[:, 2])
        np.maximum.at(group_boxes[:, 3], inverse, boxes[:, 3])
        return GroundTruthBoxes(
            person_ids=self._person_ids[index],
            person_group_ids=groups,
            person_boxes_px=boxes,
            person_pixels=counts,
            group_ids=group_ids,
            group_boxes_px=group_boxes,
            group_visible_members=np.bincount(inverse, minlength=g).astype(np.int64),
        )
