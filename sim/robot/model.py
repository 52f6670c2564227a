"""Builds the MuJoCo model of one scene: the copied Go2 + floor, plus what the sim adds.

Added with MjSpec (the copied XML stays untouched): IMU sensors on the `imu`
site (orientation, gyro, accelerometer), a touch-sensor volume around each foot
(foot force), the forward RGB-D camera on the head, mocap capsules for people
(no physical contact: replayed people do not react, so they must not push)
and static boxes for walls. Rendering defaults are set for a cheap robot
camera: no anti-aliasing samples, an offscreen buffer large enough for it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from sim.robot import constants as K
from sim.robot.mujoco_gl import mujoco
from sim.robot.world_objects import PersonBody, StaticBox
from sim.sensors.camera_config import CameraConfig

FOOT_TOUCH_RADIUS_M = 0.032  # > foot radius 0.022: holds the contact point under the foot


def person_body_name(person_id: int) -> str:
    return f"person_{person_id}"


def build_spec(
    camera: CameraConfig,
    physics_dt_s: float,
    persons: Sequence[PersonBody] = (),
    boxes: Sequence[StaticBox] = (),
) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(K.SCENE_XML))
    spec.option.timestep = physics_dt_s
    spec.visual.quality.offsamples = 0
    spec.visual.global_.offwidth = max(spec.visual.global_.offwidth, camera.width_px)
    spec.visual.global_.offheight = max(spec.visual.global_.offheight, camera.height_px)
    for light in spec.lights:
        light.castshadow = False

    sensors = (
        (K.SENSOR_QUAT, mujoco.mjtSensor.mjSENS_FRAMEQUAT),
        (K.SENSOR_GYRO, mujoco.mjtSensor.mjSENS_GYRO),
        (K.SENSOR_ACCEL, mujoco.mjtSensor.mjSENS_ACCELEROMETER),
    )
    for name, kind in sensors:
        spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=K.IMU_SITE)
    for calf, foot, site, sensor in zip(K.CALF_BODIES, K.FOOT_GEOMS, K.FOOT_SITES, K.SENSOR_FOOT, strict=True):
        foot_pos = np.array(spec.geom(foot).pos)
        spec.body(calf).add_site(name=site, pos=foot_pos, size=[FOOT_TOUCH_RADIUS_M, 0, 0], group=5)
        spec.add_sensor(name=sensor, type=mujoco.mjtSensor.mjSENS_TOUCH, objtype=mujoco.mjtObj.mjOBJ_SITE, objname=site)

    pitch = math.radians(camera.pitch_down_deg)
    cam = spec.body(K.BASE_BODY).add_camera(name=K.HEAD_CAMERA, pos=list(camera.pos_body_m), fovy=camera.fovy_deg)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = [0.0, -1.0, 0.0, math.sin(pitch), 0.0, math.cos(pitch)]  # looks along base +x

    for p in persons:
        body = spec.worldbody.add_body(name=person_body_name(p.person_id), mocap=True, pos=[p.x_m, p.y_m, 0.0])
        body.add_geom(
            name=f"{person_body_name(p.person_id)}_capsule",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            size=[p.radius_m, 0.5 * p.height_m - p.radius_m, 0.0],
            pos=[0.0, 0.0, 0.5 * p.height_m],
            rgba=list(p.rgba),
            group=K.PERSON_GEOM_GROUP,
            contype=0,  # people are ghosts to the physics: replayed, they would shove the robot
            conaffinity=0,  # with infinite mass; touching is measured geometrically (crowd_contact)
        )
    for b in boxes:
        half_yaw = 0.5 * b.yaw_rad
        spec.worldbody.add_geom(
            name=b.name,
            type=mujoco.mjtGeom.mjGEOM_BOX,
            pos=list(b.center_m),
            size=list(b.half_size_m),
            quat=[math.cos(half_yaw), 0.0, 0.0, math.sin(half_yaw)],
            rgba=list(b.rgba),
            group=K.WORLD_GEOM_GROUP,
        )
    return spec


def compile_model(spec: mujoco.MjSpec, camera: CameraConfig) -> mujoco.MjModel:
    model = spec.compile()
    extent = model.stat.extent
    model.vis.map.znear = camera.znear_m / extent
    model.vis.map.zfar = camera.zfar_m / extent
    return model
