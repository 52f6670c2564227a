"""Head RGB-D camera: metric ray depth against known geometry, ground-truth boxes from segmentation."""

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from sim.robot.world import Go2World  # noqa: E402
from sim.robot.world_objects import PersonBody, StaticBox  # noqa: E402
from sim.sensors.camera import RgbdCamera  # noqa: E402
from sim.sensors.camera_config import CameraConfig  # noqa: E402

WALL_DISTANCE_M = 2.5  # from the camera to the wall's face, along the optical axis


def camera_rays(world: Go2World, cam: RgbdCamera) -> tuple[np.ndarray, np.ndarray]:
    """Camera position (3,) and per-pixel ray directions (H, W, 3), world frame, scaled so the optical-axis
    component is 1; built from the camera pose and intrinsics, independently of the module's depth code."""
    k = cam.intrinsics
    cols = (np.arange(k.width_px) + 0.5 - k.cx_px) / k.f_px
    rows = (np.arange(k.height_px) + 0.5 - k.cy_px) / k.f_px
    d_cam = np.stack(np.broadcast_arrays(cols[None, :], -rows[:, None], -np.ones((1, 1))), axis=-1)  # (H, W, 3)
    xmat = world.data.cam_xmat[world.camera_id].reshape(3, 3)
    return world.data.cam_xpos[world.camera_id].copy(), d_cam @ xmat.T


def test_depth_is_metres_along_the_ray_for_a_wall_and_the_floor():
    cfg = CameraConfig()
    probe = Go2World(camera=cfg)
    cam_x = probe.data.cam_xpos[probe.camera_id][0]
    face_x = cam_x + WALL_DISTANCE_M
    wall = StaticBox(name="wall", center_m=(face_x + 0.05, 0.0, 1.5), half_size_m=(0.05, 6.0, 1.5))
    world = Go2World(camera=cfg, boxes=[wall])
    with RgbdCamera(world) as cam:
        frame = cam.render()
        assert frame.rgb.shape == (240, 320, 3) and frame.rgb.dtype == np.uint8
        assert frame.depth_m.shape == (240, 320) and frame.depth_m.dtype == np.float32
        assert np.all(np.isfinite(frame.depth_m))
        origin, rays = camera_rays(world, cam)
        assert np.allclose(rays[120, 160] / np.linalg.norm(rays[120, 160]), [1, 0, 0], atol=0.01)  # looks forward
        t_wall = (face_x - origin[0]) / rays[..., 0]
        with np.errstate(divide="ignore"):
            t_floor = np.where(rays[..., 2] < 0, -origin[2] / rays[..., 2], np.inf)
        expect = np.minimum(t_wall, t_floor) * np.linalg.norm(rays, axis=-1)  # (H, W) metres along the ray
        err = np.abs(frame.depth_m - expect)
        assert err.max() < 0.01, f"max depth error {err.max():.4f} m"
        centre = frame.depth_m[118:122, 158:162]
        assert np.all(np.abs(centre - WALL_DISTANCE_M) < 0.01)
        corner = frame.depth_m[0, 0]
        assert corner > WALL_DISTANCE_M + 0.3  # oblique rays are longer than the planar distance


def test_sky_reads_no_return_and_the_robot_is_invisible_to_itself():
    world = Go2World()
    with RgbdCamera(world) as cam:
        depth = cam.render().depth_m
        assert np.all(depth[0] == 0.0)  # top row: sky, no return
        bottom = depth[-1]
        assert np.all(bottom > 0.3)  # the floor ahead, not the robot's own head or legs
        boxes = cam.ground_truth_boxes()
        assert boxes.person_ids.size == 0 and boxes.group_boxes_px.shape == (0, 4)


def test_ground_truth_boxes_of_visible_people_and_groups():
    persons = [
        PersonBody(person_id=10, group_id=1, x_m=3.0, y_m=0.8),
        PersonBody(person_id=11, group_id=1, x_m=4.0, y_m=-1.0),
        PersonBody(person_id=12, group_id=2, x_m=9.0, y_m=0.0),  # behind the wall
        PersonBody(person_id=13, group_id=3, x_m=-3.0, y_m=0.0),  # behind the robot
    ]
    wall = StaticBox(name="wall", center_m=(6.0, 0.0, 1.0), half_size_m=(0.05, 0.8, 1.0))
    world = Go2World(persons=persons, boxes=[wall])
    with RgbdCamera(world) as cam:
        frame = cam.render()
        boxes = cam.ground_truth_boxes()
        assert boxes.person_ids.tolist() == [10, 11]
        assert boxes.person_group_ids.tolist() == [1, 1]
        assert boxes.group_ids.tolist() == [1] and boxes.group_visible_members.tolist() == [2]
        (x0, y0, x1, y1), (u0, v0, u1, v1) = boxes.person_boxes_px
        assert x1 <= u0  # person 10 (left, +y) is left of person 11 in the image
        np.testing.assert_array_equal(boxes.group_boxes_px[0], [x0, min(y0, v0), u1, max(y1, v1)])
        # each box sits where the capsule axis projects, and its pixels are at the capsule's depth
        origin, _ = camera_rays(world, cam)
        k = cam.intrinsics
        for (bx0, by0, bx1, by1), p in zip(boxes.person_boxes_px, persons[:2], strict=True):
            col = k.cx_px - k.f_px * (p.y_m - origin[1]) / (p.x_m - origin[0])
            assert bx0 < col < bx1
            centre_depth = frame.depth_m[(by0 + by1) // 2, (bx0 + bx1) // 2]
            assert abs(centre_depth - np.hypot(p.x_m - origin[0], p.y_m - origin[1])) < p.radius_m + 0.05
        # moving people (mocap) moves their boxes; out of view, no box
        world.set_person_xy(np.array([[3.0, -0.8], [-4.0, 0.0], [9.0, 0.0], [-3.0, 0.0]]))
        mujoco.mj_forward(world.model, world.data)
        moved = cam.ground_truth_boxes()
        assert moved.person_ids.tolist() == [10]
        assert moved.person_boxes_px[0, 0] > k.cx_px  # now on the right
