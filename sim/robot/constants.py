"""Every name and path the sim uses for the Go2 model, in one place.

Motor (actuator) order is Unitree's slot order FR, FL, RR, RL x hip, thigh, calf
(`firmware_bridge.protocol.lowlevel_structs.MOTOR_NAMES`); the model's qpos is in
body-tree order FL, FR, RL, RR, so everything is mapped by name.
"""

from __future__ import annotations

from pathlib import Path

from firmware_bridge.protocol.lowlevel_structs import LEGS, MOTOR_NAMES

ASSETS_DIR = Path(__file__).resolve().parents[1] / "assets"  # sim/assets
GO2_DIR = ASSETS_DIR / "unitree_go2"
GO2_XML = GO2_DIR / "go2.xml"
SCENE_XML = GO2_DIR / "scene.xml"  # go2.xml + floor, light, sky

BASE_BODY = "base"
HOME_KEY = "home"
FLOOR_GEOM = "floor"
IMU_SITE = "imu"

ACTUATOR_NAMES = MOTOR_NAMES  # (12,) "FR_hip", ... in slot order
JOINT_NAMES = tuple(f"{name}_joint" for name in MOTOR_NAMES)  # (12,) slot order
FOOT_GEOMS = LEGS  # foot spheres are named FR, FL, RR, RL
CALF_BODIES = tuple(f"{leg}_calf" for leg in LEGS)

# Added by sim.robot.model (not in the copied XML):
FOOT_SITES = tuple(f"{leg}_foot_touch" for leg in LEGS)  # touch-sensor volumes around each foot
SENSOR_QUAT = "imu_quat"
SENSOR_GYRO = "imu_gyro"
SENSOR_ACCEL = "imu_accel"
SENSOR_FOOT = tuple(f"{leg}_foot_force" for leg in LEGS)
HEAD_CAMERA = "head_rgbd"
ROBOT_GEOM_GROUP = 3  # the copied model's collision geoms; the head camera never renders this group
PERSON_GEOM_GROUP = 1
WORLD_GEOM_GROUP = 0
