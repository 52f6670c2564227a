"""The group/person detector in PyTorch, exactly the architecture of edge.perception.detector_config.

    net = DetectorNet(config)                      # conv + bias + ReLU everywhere (what the runtime runs)
    net = DetectorNet(config, batch_norm=True)     # conv + BN + ReLU for training
    plain = fold_batch_norm(net)                   # -> DetectorNet(config) with BN folded into conv weights
    x = preprocess_torch(rgb_u8, depth_m, config)  # (B, C_in, H, W), bit-identical to edge.perception.detector_input
    y = plain(x)                                   # (B, OUT_CHANNELS, Hg, Wg) raw head output

Parameter names (state dict) are stable: `layers.{i}.conv`, `layers.{i}.bn` (only with batch norm) for
every conv followed by ReLU in order (stem, stages, extra convs, neck, head), then `out` (the last 1x1).
`edge.perception.detector_config.conv_layout(config)` lists those convs with kernel, stride and channels: this
module, the converter and the NumPy runtime walk the same list.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from edge.paths import CHECKPOINTS_DIR
from edge.perception.detector_config import ConvSpec, DetectorConfig, conv_layout
from edge.perception.detector_input import RGB_SCALE, depth_scale

CHECKPOINT_DIR = CHECKPOINTS_DIR / "detector"  # the float detector's checkpoint folder


class ConvBlock(nn.Module):
    """conv (+ optional batch norm) + ReLU."""

    def __init__(self, spec: ConvSpec, batch_norm: bool):
        super().__init__()
        self.conv = nn.Conv2d(spec.in_channels, spec.out_channels, spec.kernel, spec.stride, spec.kernel // 2)
        self.bn = nn.BatchNorm2d(spec.out_channels) if batch_norm else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv(x)
        if self.bn is not None:
            x = self.bn(x)
        return F.relu(x)


def spp(x: torch.Tensor, pools: tuple[int, ...]) -> torch.Tensor:
    """concat(x, maxpool_k(x) for k in pools), stride 1, padding k // 2 (padding never wins a max)."""
    return torch.cat([x] + [F.max_pool2d(x, k, 1, k // 2) for k in pools], dim=1)


class DetectorNet(nn.Module):
    """forward(x (B, C_in, H, W) float32) -> (B, OUT_CHANNELS, H/stride, W/stride) raw head output."""

    def __init__(self, config: DetectorConfig, batch_norm: bool = False):
        super().__init__()
        self.config = config
        self.batch_norm = batch_norm
        specs = conv_layout(config)
        self.n_backbone = len(specs) - 3  # stem + stages + extra convs, before SPP
        self.layers = nn.ModuleList(ConvBlock(s, batch_norm) for s in specs[:-1])
        last = specs[-1]
        self.out = nn.Conv2d(last.in_channels, last.out_channels, last.kernel, last.stride, last.kernel // 2)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = self.config
        if x.ndim != 4 or x.shape[1:] != (c.in_channels, c.height_px, c.width_px):
            raise ValueError(
                f"DetectorNet: expected input (B, {c.in_channels}, {c.height_px}, {c.width_px}), got {tuple(x.shape)}"
            )
        for layer in self.layers[: self.n_backbone]:
            x = layer(x)
        x = spp(x, c.spp_pools)
        for layer in self.layers[self.n_backbone :]:
            x = layer(x)
        return self.out(x)


def fold_batch_norm(net: DetectorNet) -> DetectorNet:
    """A DetectorNet without batch norm computing what `net` computes in eval mode (BN folded into conv)."""
    plain = DetectorNet(net.config, batch_norm=False)
    with torch.no_grad():
        for src, dst in zip(net.layers, plain.layers, strict=True):
            weight = src.conv.weight.detach().double()  # (C_out, C_in, k, k)
            bias = src.conv.bias.detach().double()  # (C_out,)
            if src.bn is not None:
                bn = src.bn
                scale = bn.weight.double() / torch.sqrt(bn.running_var.double() + bn.eps)  # (C_out,)
                weight = weight * scale[:, None, None, None]
                bias = (bias - bn.running_mean.double()) * scale + bn.bias.double()
            dst.conv.weight.copy_(weight.float())
            dst.conv.bias.copy_(bias.float())
        plain.out.load_state_dict(net.out.state_dict())
    return plain.eval()


def load_state_dict_folded(config: DetectorConfig, state: dict[str, torch.Tensor]) -> DetectorNet:
    """Build the net a state dict belongs to (with or without batch norm) and return it BN-folded, in eval mode."""
    batch_norm = any(".bn." in key for key in state)
    net = DetectorNet(config, batch_norm=batch_norm)
    net.load_state_dict(state)
    return fold_batch_norm(net.eval())


def preprocess_torch(rgb: torch.Tensor, depth_m: torch.Tensor | None, config: DetectorConfig) -> torch.Tensor:
    """rgb (B, H, W, 3) uint8, depth_m (B, H, W) float32 metres or None -> (B, C_in, H, W) float32.

    Bit-identical to edge.perception.detector_input.preprocess: channel = value * float32 scale (a float32 product,
    so both sides round the same way); depth that is not finite or not > 0 is no return (0).
    """
    if rgb.dtype != torch.uint8 or rgb.ndim != 4 or rgb.shape[-1] != 3:
        raise ValueError(f"preprocess_torch: rgb must be (B, H, W, 3) uint8, got {tuple(rgb.shape)} {rgb.dtype}")
    x = rgb.permute(0, 3, 1, 2).to(torch.float32) * float(RGB_SCALE)
    if config.in_channels == 3:
        return x.contiguous()
    if depth_m is None or depth_m.shape != rgb.shape[:-1]:
        got = None if depth_m is None else tuple(depth_m.shape)
        raise ValueError(f"preprocess_torch: this detector takes depth (B, H, W) like rgb, got {got}")
    d = depth_m.to(torch.float32)
    d = torch.where(torch.isfinite(d) & (d > 0), d, torch.zeros_like(d))
    d = d * float(depth_scale(config))
    return torch.cat([x, d[:, None]], dim=1).contiguous()


def load_detector(path: Path = CHECKPOINT_DIR) -> DetectorNet:
    """The trained float detector (BN folded, eval mode) from a checkpoint folder."""
    path = Path(path)
    meta_path = path / "detector.json"
    if not meta_path.is_file():
        raise FileNotFoundError(
            f"{meta_path}: no detector checkpoint here (train one with `sgnav train --model detector`)"
        )
    meta = json.loads(meta_path.read_text())
    d = dict(meta["detector"])
    for k in ("widths", "spp_pools"):
        d[k] = tuple(d[k])
    config = DetectorConfig.from_dict(d)
    state = torch.load(path / "detector.pt", weights_only=True)
    return load_state_dict_folded(config, state)
