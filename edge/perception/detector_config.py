"""The group/person detector's architecture and output contract: one definition for training and the robot.

A single-stage, anchor-free (centre-point) detector with an SPP block:

    input   (C_in, 240, 320)  RGB / 255 (C_in = 3) or RGB / 255 + depth_m / depth_scale_m (C_in = 4)
    stem    conv 3x3 stride 2, widths[0], ReLU           -> (widths[0], 120, 160)
    stages  for w in widths[1:]: conv 3x3 stride 2, ReLU -> ... (widths[-1], H/stride, W/stride)
    extra   conv 3x3 stride 1, widths[-1], ReLU, `extra_convs` times
    spp     concat(x, maxpool_k(x) for k in spp_pools)  (stride 1, padding k // 2)
            -> ((1 + len(spp_pools)) * widths[-1], H/s, W/s)
    neck    conv 1x1 -> neck_width, ReLU
    head    conv 3x3 -> head_width, ReLU; conv 1x1 -> OUT_CHANNELS (no activation)

Every conv has a bias (batch norm, if training uses it, is folded in before export),
padding k // 2, and the grid stride is 2 ** len(widths).

Head channels at each grid cell (gx, gy), CLASSES = (person, group):

    0, 1    heatmap logits per class (sigmoid -> score); a box's centre cell is a peak
    2, 3    person centre offset inside the cell, in cells (target in [0, 1))
    4, 5    group centre offset inside the cell, in cells
    6, 7    person log(width_px / stride), log(height_px / stride)
    8, 9    group  log(width_px / stride), log(height_px / stride)

A decoded box of class c at cell (gx, gy): centre ((gx + off_x) * stride, (gy + off_y) * stride),
size (exp(lw) * stride, exp(lh) * stride), pixel edges x0, y0, x1, y1 (x1, y1 exclusive, as the
sim's ground-truth boxes).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Self

import numpy as np

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError

CLASSES = ("person", "group")
OUT_CHANNELS = 10
HEATMAP = slice(0, 2)
OFFSET = {"person": slice(2, 4), "group": slice(4, 6)}
SIZE = {"person": slice(6, 8), "group": slice(8, 10)}


@dataclass(frozen=True)
class DetectorConfig(FrozenConfig):
    in_channels: int = 3  # 3: RGB; 4: RGB + depth
    width_px: int = 320
    height_px: int = 240
    widths: tuple[int, ...] = (16, 32, 64)
    extra_convs: int = 1
    spp_pools: tuple[int, ...] = (5, 9, 13)
    neck_width: int = 64
    head_width: int = 64
    depth_scale_m: float = 10.0  # depth channel = depth_m / depth_scale_m (0 = no return)

    def __post_init__(self) -> None:
        require_positive(
            "DetectorConfig",
            width_px=self.width_px,
            height_px=self.height_px,
            neck_width=self.neck_width,
            head_width=self.head_width,
            depth_scale_m=self.depth_scale_m,
        )
        if self.in_channels not in (3, 4):
            raise ConfigError(f"DetectorConfig.in_channels must be 3 (RGB) or 4 (RGB-D), got {self.in_channels}")
        if not self.widths or any(not isinstance(w, int) or w <= 0 for w in self.widths):
            raise ConfigError(f"DetectorConfig.widths must be positive ints, got {self.widths}")
        if self.extra_convs < 0:
            raise ConfigError(f"DetectorConfig.extra_convs must be >= 0, got {self.extra_convs}")
        if any(not isinstance(k, int) or k < 1 or k % 2 == 0 for k in self.spp_pools):
            raise ConfigError(f"DetectorConfig.spp_pools must be odd ints >= 1, got {self.spp_pools}")
        s = self.stride
        if self.width_px % s or self.height_px % s:
            raise ConfigError(
                f"DetectorConfig: input {self.width_px}x{self.height_px} must be a multiple of the stride {s}"
            )

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Self:
        """As FrozenConfig.from_dict, also taking JSON lists for the tuple fields (widths, spp_pools)."""
        if isinstance(data, Mapping):
            data = {k: tuple(v) if k in ("widths", "spp_pools") and isinstance(v, list) else v for k, v in data.items()}
        return super().from_dict(data)

    @property
    def stride(self) -> int:
        return 2 ** len(self.widths)

    @property
    def grid_hw(self) -> tuple[int, int]:
        return self.height_px // self.stride, self.width_px // self.stride

    @property
    def spp_channels(self) -> int:
        return (1 + len(self.spp_pools)) * self.widths[-1]


@dataclass(frozen=True)
class ConvSpec:
    """One convolution of the detector (every one has a bias; all but `out` are followed by ReLU)."""

    name: str  # "stem", "stage1", ..., "extra0", ..., "neck", "head", "out"
    in_channels: int
    out_channels: int
    kernel: int
    stride: int
    relu: bool

    @property
    def k_in(self) -> int:
        """Length of one im2col row: kernel * kernel * in_channels."""
        return self.kernel * self.kernel * self.in_channels


def conv_layout(config: DetectorConfig) -> list[ConvSpec]:
    """Every conv in forward order; the parameter-free SPP sits between the last backbone conv and "neck"."""
    w = config.widths
    specs = [ConvSpec("stem", config.in_channels, w[0], 3, 2, True)]
    specs += [ConvSpec(f"stage{i}", w[i - 1], w[i], 3, 2, True) for i in range(1, len(w))]
    specs += [ConvSpec(f"extra{i}", w[-1], w[-1], 3, 1, True) for i in range(config.extra_convs)]
    specs.append(ConvSpec("neck", config.spp_channels, config.neck_width, 1, 1, True))
    specs.append(ConvSpec("head", config.neck_width, config.head_width, 3, 1, True))
    specs.append(ConvSpec("out", config.head_width, OUT_CHANNELS, 1, 1, False))
    return specs


@dataclass(frozen=True)
class Detections:
    """What the detector stage hands to projection: boxes after decoding and NMS, best score first."""

    boxes_px: np.ndarray  # (n, 4) float32 x0, y0, x1, y1 (x1, y1 exclusive)
    scores: np.ndarray  # (n,) float32 in [0, 1]
    classes: np.ndarray  # (n,) int64 index into CLASSES

    @staticmethod
    def empty() -> Detections:
        return Detections(np.zeros((0, 4), np.float32), np.zeros(0, np.float32), np.zeros(0, np.int64))
