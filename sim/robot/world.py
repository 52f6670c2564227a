"""The Go2 world: MuJoCo model + data, name-based index maps, ground truth, people.

`Go2World` is hardware and world only: it applies joint torques, steps the
physics and reports what sensors and ground truth say. Motor drivers
(`motor_driver`) and the LowLevel interface (`lowlevel`) sit on top.

Index maps (all in motor-slot order FR, FL, RR, RL x hip, thigh, calf):
    actuator_ids  actuator of each slot, found by name
    qpos_adr      qpos address of the joint each actuator drives (actuator_trnid -> jnt_qposadr)
    dof_adr       qvel address of that joint (actuator_trnid -> jnt_dofadr)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from firmware_bridge.protocol.messages import Odometry
from sim.robot import constants as K
from sim.robot.model import build_spec, compile_model, person_body_name
from sim.robot.mujoco_gl import mujoco
from sim.robot.world_objects import PersonBody, StaticBox
from sim.sensors.camera_config import CameraConfig


@dataclass(frozen=True)
class WorldConfig(FrozenConfig):
    physics_dt_s: float = 0.002
    fall_height_m: float = 0.16  # base origin below this: fallen
    fall_tilt_rad: float = 0.8  # base z axis tilted further than this from vertical: fallen

    def __post_init__(self) -> None:
        require_positive(
            "WorldConfig",
            physics_dt_s=self.physics_dt_s,
            fall_height_m=self.fall_height_m,
            fall_tilt_rad=self.fall_tilt_rad,
        )
        if self.physics_dt_s > 0.002:
            raise ConfigError(f"WorldConfig.physics_dt_s must be <= 0.002 s (500 Hz control), got {self.physics_dt_s}")


class Go2World:
    def __init__(
        self,
        config: WorldConfig | None = None,
        camera: CameraConfig | None = None,
        persons: Sequence[PersonBody] = (),
        boxes: Sequence[StaticBox] = (),
    ) -> None:
        self.config = config or WorldConfig()
        self.camera_config = camera or CameraConfig()
        ids = [p.person_id for p in persons]
        if len(set(ids)) != len(ids):
            raise ConfigError(f"Go2World: person ids must be unique, got {ids}")
        self.persons = tuple(persons)
        self.spec = build_spec(self.camera_config, self.config.physics_dt_s, persons, boxes)
        self.model = compile_model(self.spec, self.camera_config)
        self.data = mujoco.MjData(self.model)
        m = self.model
        name2id = mujoco.mj_name2id
        self.actuator_ids = np.array(
            [self._need(name2id(m, mujoco.mjtObj.mjOBJ_ACTUATOR, n), "actuator", n) for n in K.ACTUATOR_NAMES]
        )  # (12,)
        joint_ids = m.actuator_trnid[self.actuator_ids, 0]  # (12,)
        for jid, want in zip(joint_ids, K.JOINT_NAMES, strict=True):
            got = mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, int(jid))
            if got != want:
                raise ConfigError(f"Go2World: actuator for {want} drives joint {got}")
        self.joint_ids = joint_ids
        self.qpos_adr = m.jnt_qposadr[joint_ids].copy()  # (12,)
        self.dof_adr = m.jnt_dofadr[joint_ids].copy()  # (12,)
        self.base_body = self._need(name2id(m, mujoco.mjtObj.mjOBJ_BODY, K.BASE_BODY), "body", K.BASE_BODY)
        self.home_key = self._need(name2id(m, mujoco.mjtObj.mjOBJ_KEY, K.HOME_KEY), "keyframe", K.HOME_KEY)
        self.camera_id = self._need(name2id(m, mujoco.mjtObj.mjOBJ_CAMERA, K.HEAD_CAMERA), "camera", K.HEAD_CAMERA)
        self._quat_adr = self._sensor_adr(K.SENSOR_QUAT)
        self._gyro_adr = self._sensor_adr(K.SENSOR_GYRO)
        self._accel_adr = self._sensor_adr(K.SENSOR_ACCEL)
        self._foot_adr = np.array([self._sensor_adr(n) for n in K.SENSOR_FOOT])  # (4,)
        self.foot_geom_ids = np.array(
            [self._need(name2id(m, mujoco.mjtObj.mjOBJ_GEOM, n), "geom", n) for n in K.FOOT_GEOMS]
        )  # (4,)
        self.robot_body_mask = self._subtree_mask(self.base_body)  # (nbody,) bool
        names = [person_body_name(p.person_id) for p in persons]
        bodies = np.array([self._need(name2id(m, mujoco.mjtObj.mjOBJ_BODY, n), "body", n) for n in names], dtype=int)
        self.person_mocap_ids = m.body_mocapid[bodies].astype(int)  # (n_persons,)
        body_person = np.full(m.nbody, -1, dtype=np.int64)  # (nbody,) index into persons, -1 none
        body_person[bodies] = np.arange(bodies.size)
        self.geom_person = body_person[m.geom_bodyid]  # (ngeom,) the person each geom belongs to, -1 none
        self.ctrl_min = m.actuator_ctrlrange[self.actuator_ids, 0].copy()  # (12,)
        self.ctrl_max = m.actuator_ctrlrange[self.actuator_ids, 1].copy()  # (12,)
        self.robot_qpos = 7 + len(K.JOINT_NAMES)  # the free joint + 12 hinges come first in qpos
        self.robot_dof = 6 + len(K.JOINT_NAMES)
        if m.nq != self.robot_qpos or m.nv != self.robot_dof:
            raise ConfigError(f"Go2World: expected only the robot's joints (nq {self.robot_qpos}), got nq {m.nq}")
        self._start_xy = np.zeros(2)
        self._start_yaw = 0.0
        self.reset()

    # ---- construction helpers ------------------------------------------------------------------------
    @staticmethod
    def _need(index: int, kind: str, name: str) -> int:
        if index < 0:
            raise ConfigError(f"Go2World: the model has no {kind} named '{name}'")
        return int(index)

    def _sensor_adr(self, name: str) -> int:
        sid = self._need(mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SENSOR, name), "sensor", name)
        return int(self.model.sensor_adr[sid])

    def _subtree_mask(self, root: int) -> np.ndarray:
        m = self.model
        mask = np.zeros(m.nbody, dtype=bool)
        mask[root] = True
        for b in range(root + 1, m.nbody):
            mask[b] = mask[m.body_parentid[b]]
        return mask

    # ---- state -------------------------------------------------------------------------------------
    def reset(self, x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0) -> None:
        """Home keyframe (crouched, feet in the floor by 1.8 cm as copied) at (x, y, yaw)."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.home_key)
        self.data.qpos[0:2] = (x_m, y_m)
        self.data.qpos[3:7] = (np.cos(0.5 * yaw_rad), 0.0, 0.0, np.sin(0.5 * yaw_rad))
        for p, mocap in zip(self.persons, self.person_mocap_ids, strict=True):
            self.data.mocap_pos[mocap] = (p.x_m, p.y_m, 0.0)
        self._start_xy = np.array([x_m, y_m])
        self._start_yaw = float(yaw_rad)
        self.data.ctrl[:] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def rehome(self, x_m: float, y_m: float, yaw_rad: float) -> None:
        """Put the robot back in the home pose at (x, y, yaw) at rest; time, people and odometry origin stay."""
        key_qpos = self.model.key_qpos[self.home_key]
        n = self.robot_qpos
        self.data.qpos[:n] = key_qpos[:n]
        self.data.qpos[0:2] = (x_m, y_m)
        self.data.qpos[3:7] = (np.cos(0.5 * yaw_rad), 0.0, 0.0, np.sin(0.5 * yaw_rad))
        self.data.qvel[: self.robot_dof] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def step(self, tau_nm: np.ndarray) -> None:
        """One physics step with joint torques `tau_nm` (12,) in slot order (clipped to the motor range)."""
        self.data.ctrl[self.actuator_ids] = tau_nm
        mujoco.mj_step(self.model, self.data)

    @property
    def time_s(self) -> float:
        return float(self.data.time)

    def joint_q_rad(self) -> np.ndarray:
        return self.data.qpos[self.qpos_adr]  # (12,) slot order

    def joint_dq_radps(self) -> np.ndarray:
        return self.data.qvel[self.dof_adr]  # (12,) slot order

    def joint_tau_nm(self) -> np.ndarray:
        return self.data.actuator_force[self.actuator_ids]  # (12,) applied (after clipping)

    def imu(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Quaternion (4,) w,x,y,z, gyro (3,) rad/s body, accelerometer (3,) m/s^2 body."""
        s = self.data.sensordata
        return (
            s[self._quat_adr : self._quat_adr + 4],
            s[self._gyro_adr : self._gyro_adr + 3],
            s[self._accel_adr : self._accel_adr + 3],
        )

    def foot_force_n(self) -> np.ndarray:
        return self.data.sensordata[self._foot_adr]  # (4,) FR, FL, RR, RL normal force

    def base_pos_m(self) -> np.ndarray:
        return self.data.qpos[0:3]  # (3,) world

    def base_rot(self) -> np.ndarray:
        return self.data.xmat[self.base_body].reshape(3, 3)  # (3, 3) body -> world

    def base_vel_world_mps(self) -> np.ndarray:
        return self.data.qvel[0:3]  # (3,) free joint: linear velocity, world frame

    def base_vel_body_mps(self) -> np.ndarray:
        return self.base_rot().T @ self.data.qvel[0:3]  # (3,)

    def base_omega_world_rps(self) -> np.ndarray:
        return self.base_rot() @ self.data.qvel[3:6]  # free joint angular velocity is in the body frame

    def base_yaw_rad(self) -> float:
        r = self.base_rot()
        return float(np.arctan2(r[1, 0], r[0, 0]))

    def forward_speed_mps(self) -> float:
        """Base velocity along the heading (yaw-aligned x), the quantity vx commands."""
        r = self.base_rot()
        hx, hy = r[0, 0], r[1, 0]
        v = self.data.qvel
        return float((hx * v[0] + hy * v[1]) / max(np.hypot(hx, hy), 1e-9))

    def fallen(self) -> bool:
        c = self.config
        return bool(self.data.qpos[2] < c.fall_height_m or self.base_rot()[2, 2] < np.cos(c.fall_tilt_rad))

    def odometry(self) -> Odometry:
        """Ground-truth pose and twist in the frame the robot started in (what a perfect odometry says)."""
        c, s = np.cos(self._start_yaw), np.sin(self._start_yaw)
        dx, dy = self.data.qpos[0:2] - self._start_xy
        yaw = self.base_yaw_rad() - self._start_yaw
        return Odometry(
            x_m=float(c * dx + s * dy),
            y_m=float(-s * dx + c * dy),
            yaw_rad=float(np.arctan2(np.sin(yaw), np.cos(yaw))),
            vx_mps=self.forward_speed_mps(),
            yaw_rate_rps=float(self.base_omega_world_rps()[2]),
        )

    # ---- people ------------------------------------------------------------------------------------
    def set_person_xy(self, xy_m: np.ndarray) -> None:
        """Move every person (mocap) to `xy_m` (n_persons, 2), in the order given at construction."""
        xy_m = np.asarray(xy_m, dtype=float)
        if xy_m.shape != (len(self.persons), 2):
            raise ValueError(f"set_person_xy: expected shape ({len(self.persons)}, 2), got {xy_m.shape}")
        self.data.mocap_pos[self.person_mocap_ids, 0:2] = xy_m
