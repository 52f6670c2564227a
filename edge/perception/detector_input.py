"""The detector's input tensor from a camera frame: one definition (training/models/detector.py mirrors it).

    x = preprocess(rgb, depth_m, config)        # (C_in, H, W) float32
    preprocess_into(rgb, depth_m, config, out)  # same, into a preallocated buffer

channel 0..2 = RGB * RGB_SCALE (= 1/255 as float32); channel 3 (RGB-D only) = depth_m * (1 / depth_scale_m)
as float32, where depth that is not finite or not > 0 is no return (0). Products in float32, never
divisions, so NumPy and PyTorch give the same bits.
"""

from __future__ import annotations

import numpy as np

from edge.perception.detector_config import DetectorConfig

RGB_SCALE = np.float32(1.0 / 255.0)


class DetectorInputError(ValueError):
    """A frame of the wrong shape or dtype for this detector (drop the frame; perception skips a tick)."""


def depth_scale(config: DetectorConfig) -> np.float32:
    """Multiplier that maps depth in metres to the depth channel."""
    return np.float32(1.0 / config.depth_scale_m)


def check_frame(rgb: np.ndarray, depth_m: np.ndarray | None, config: DetectorConfig) -> None:
    """Raise DetectorInputError naming what is wrong with a frame."""
    shape = (config.height_px, config.width_px, 3)
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.shape != shape:
        got = f"{rgb.shape} {rgb.dtype}" if isinstance(rgb, np.ndarray) else type(rgb).__name__
        raise DetectorInputError(f"detector: rgb must be {shape} uint8, got {got}")
    if config.in_channels == 3:
        return
    if depth_m is None:
        raise DetectorInputError("detector: this model takes RGB-D (in_channels 4) but depth_m is None")
    if not isinstance(depth_m, np.ndarray) or depth_m.dtype != np.float32 or depth_m.shape != shape[:2]:
        got = f"{depth_m.shape} {depth_m.dtype}" if isinstance(depth_m, np.ndarray) else type(depth_m).__name__
        raise DetectorInputError(f"detector: depth_m must be {shape[:2]} float32, got {got}")


def preprocess_into(rgb: np.ndarray, depth_m: np.ndarray | None, config: DetectorConfig, out: np.ndarray) -> np.ndarray:
    """Write the input tensor into out (C_in, H, W) float32 and return it. Depth is ignored for RGB models."""
    check_frame(rgb, depth_m, config)
    np.multiply(rgb.transpose(2, 0, 1), RGB_SCALE, out=out[:3], dtype=np.float32)
    if config.in_channels == 4:
        d = out[3]
        np.multiply(depth_m, depth_scale(config), out=d)
        d[~(np.isfinite(depth_m) & (depth_m > 0))] = 0.0
    return out


def preprocess(rgb: np.ndarray, depth_m: np.ndarray | None, config: DetectorConfig) -> np.ndarray:
    """(H, W, 3) uint8 + (H, W) float32 metres or None -> (C_in, H, W) float32."""
    out = np.empty((config.in_channels, config.height_px, config.width_px), np.float32)
    return preprocess_into(rgb, depth_m, config, out)
