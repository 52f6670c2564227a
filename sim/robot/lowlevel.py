"""The sim as the firmware sees it: `firmware_bridge.firmware.lowlevel.LowLevel` over a `Go2World`.

`send_lowcmd` packs the command into its wire bytes (CRC-32 included) and hands
them to the simulated motor drivers, exactly as a robot's DDS/serial link
would; `receive_lowcmd_bytes` is that wire end, so corrupted frames can be
injected. `step_control` advances one control period (500 Hz), recomputing the
motor PD at every physics step inside it. `read_lowstate` fills LowState from
the model's sensors: IMU (site `imu`), joints mapped by name, touch-sensor foot
forces and a millisecond tick.
"""

from __future__ import annotations

import numpy as np

from firmware_bridge.errors import ConfigError
from firmware_bridge.firmware.lowlevel import LowLevel
from firmware_bridge.protocol.lowlevel_structs import N_MOTOR_SLOTS, N_MOTORS, LowCmd, LowState, pack_lowcmd
from sim.robot.motor_driver import MotorDriverConfig, MotorDrivers
from sim.robot.world import Go2World

CONTROL_DT_S = 0.002  # Unitree low-level rate, 500 Hz


class SimLowLevel(LowLevel):
    def __init__(
        self, world: Go2World, drivers: MotorDriverConfig | None = None, control_dt_s: float = CONTROL_DT_S
    ) -> None:
        self.world = world
        self.drivers = MotorDrivers(drivers)
        ratio = control_dt_s / world.config.physics_dt_s
        self.substeps = int(round(ratio))
        if self.substeps < 1 or abs(ratio - self.substeps) > 1e-6:
            raise ConfigError(
                f"SimLowLevel: control_dt_s {control_dt_s} must be a whole multiple of "
                f"physics_dt_s {world.config.physics_dt_s}"
            )
        self.control_dt_s = control_dt_s
        self._q20 = np.zeros(N_MOTOR_SLOTS, dtype=np.float32)  # (20,) scratch
        self._dq20 = np.zeros(N_MOTOR_SLOTS, dtype=np.float32)
        self._tau20 = np.zeros(N_MOTOR_SLOTS, dtype=np.float32)
        self._mode20 = np.zeros(N_MOTOR_SLOTS, dtype=np.uint8)

    # ---- LowLevel --------------------------------------------------------------------------------
    def send_lowcmd(self, cmd: LowCmd) -> None:
        self.receive_lowcmd_bytes(pack_lowcmd(cmd))

    def read_lowstate(self) -> LowState:
        w = self.world
        quat, gyro, accel = w.imu()
        self._q20[:N_MOTORS] = w.joint_q_rad()
        self._dq20[:N_MOTORS] = w.joint_dq_radps()
        self._tau20[:N_MOTORS] = w.joint_tau_nm()
        self._mode20[:N_MOTORS] = self.drivers.motor_mode()
        return LowState(
            tick=self.tick_ms,
            quaternion_wxyz=quat,
            gyro_radps=gyro,
            accel_mps2=accel,
            motor_mode=self._mode20,
            q_rad=self._q20,
            dq_radps=self._dq20,
            tau_est_nm=self._tau20,
            foot_force_n=w.foot_force_n(),
        )

    # ---- the wire end and the clock ----------------------------------------------------------------
    def receive_lowcmd_bytes(self, data: bytes) -> bool:
        """One LowCmd frame off the wire; False when the drivers rejected it (bad CRC, length, range)."""
        return self.drivers.receive(data, self.world.time_s)

    @property
    def tick_ms(self) -> int:
        """Milliseconds since the sim started, like Unitree's LowState tick."""
        return int(round(self.world.time_s * 1000.0)) & 0xFFFFFFFF

    def step_control(self) -> None:
        """Advance one control period: the motor PD runs at every physics step inside it."""
        w = self.world
        drivers = self.drivers
        for _ in range(self.substeps):
            w.step(drivers.torque(w.joint_q_rad(), w.joint_dq_radps(), w.time_s))
