"""The head RGB-D camera's configuration (the model builder needs it as much as the renderer)."""

from __future__ import annotations

from dataclasses import dataclass

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from firmware_bridge.robot import HEAD_CAMERA_FOVY_DEG, HEAD_CAMERA_MOUNT_M, HEAD_CAMERA_SIZE_PX


@dataclass(frozen=True)
class CameraConfig(FrozenConfig):
    width_px: int = HEAD_CAMERA_SIZE_PX[0]
    height_px: int = HEAD_CAMERA_SIZE_PX[1]
    fovy_deg: float = HEAD_CAMERA_FOVY_DEG  # vertical field of view (RealSense D435 depth: 58 deg)
    pos_body_m: tuple[float, float, float] = HEAD_CAMERA_MOUNT_M  # in front of the head, base frame
    pitch_down_deg: float = 0.0
    znear_m: float = 0.02
    zfar_m: float = 40.0
    max_range_m: float = 12.0  # depth beyond this (and sky) reads 0: no return, as RealSense reports it
    min_box_pixels: int = 12  # a person needs this many visible pixels to get a box

    def __post_init__(self) -> None:
        require_positive(
            "CameraConfig",
            width_px=self.width_px,
            height_px=self.height_px,
            fovy_deg=self.fovy_deg,
            znear_m=self.znear_m,
            max_range_m=self.max_range_m,
        )
        if not self.fovy_deg < 170.0:
            raise ConfigError(f"CameraConfig.fovy_deg must be < 170, got {self.fovy_deg}")
        if not self.znear_m < self.max_range_m < self.zfar_m:
            raise ConfigError("CameraConfig: need znear_m < max_range_m < zfar_m")
        if len(self.pos_body_m) != 3:
            raise ConfigError(f"CameraConfig.pos_body_m must have 3 values, got {self.pos_body_m}")
