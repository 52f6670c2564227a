"""Float checkpoint -> int8 edge model file (tensors + meta), deterministic.

Activations: both modes of `edge.int8_scheme` are implemented and measured
(`sgnav quantize --activations int8`, `sgnav quantize parity`, `sgnav bench
runtime`); float32 is shipped. On the 40 trained models int8 weights with
float activations stay within 0.33 % of the float model's ADE/FDE and within
4e-7 m of the fake-quant reference; int8 activations are no more accurate,
run 1.1-1.2x slower in NumPy (quantisation passes, two products per gate
block instead of one) and match their reference only to ~2e-3 m (NumPy's and
PyTorch's tanh/sigmoid differ in the last bit, which moves values across
rounding boundaries). The file is int8 either way: 4x smaller weights.

The same checkpoint and options give the same bytes: weights are quantised in
float64 with round-half-to-even (`edge.int8_scheme`), calibration uses a fixed
subset of the training windows on one thread, and the meta holds no time,
host or absolute path.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.int8_scheme import ACTIVATION_MODES, INT8_SITES, quantize_weight
from edge.model_file import decode_model_bytes, encode_model_bytes, write_model_file
from edge.paths import MODELS_DIR, model_path
from edge.predict.config import (
    LAYOUT,
    LAYOUT_VERSION,
    MOTION_FEATURES,
    QUANT_SCHEME,
    NetConfig,
    tensor_layout,
)

LEARNED = ("lstm", "o-lstm", "s-lstm", "sg-lstm")
SPLITS = ("eth", "hotel", "univ", "zara1", "zara2")
PROTOCOLS = ("standard", "paper")
PRODUCER = "sgnav quantize"


@dataclass(frozen=True)
class QuantizeOptions:
    activations: str = "float32"  # "float32" | "int8" (edge.int8_scheme.ACTIVATION_MODES)
    calib_windows: int = 2000  # training windows used to calibrate int8 activation scales
    calib_percentile: float = 99.99  # of |activation| per site; 100 = the maximum

    def __post_init__(self):
        if self.activations not in ACTIVATION_MODES:
            raise ValueError(f"activations must be one of {', '.join(ACTIVATION_MODES)}, got {self.activations!r}")
        if self.calib_windows < 1 or not 50.0 <= self.calib_percentile <= 100.0:
            raise ValueError("calib_windows must be >= 1 and calib_percentile in [50, 100]")


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def state_to_tensors(state: dict, cfg: NetConfig) -> dict[str, np.ndarray]:
    """A TrajectoryLSTM state dict (torch tensors or arrays) -> the file's tensors, in layout order."""
    def arr(name: str) -> np.ndarray:
        value = state[name]
        value = value.detach().cpu().numpy() if hasattr(value, "detach") else np.asarray(value)
        return value.astype(np.float32)

    A, H, C = cfg.pool_embed_dim, cfg.hidden_dim, cfg.n_cells
    out: dict[str, np.ndarray] = {}

    def linear(name: str, w: np.ndarray) -> None:
        q, s = quantize_weight(w)
        out[f"{name}.weight_q"], out[f"{name}.weight_scale"] = q, s

    linear("embed", arr("embed.weight"))
    out["embed.bias"] = arr("embed.bias")
    if cfg.pooling == "social":
        feat = H + (MOTION_FEATURES if cfg.pool_motion else 0)
        w = arr("pool_embed.weight").reshape(A, C, feat)  # torch layout: column c * feat + f
        linear("pool.hidden", np.ascontiguousarray(w[:, :, :H]).reshape(A, C * H))
        if cfg.pool_motion:
            linear("pool.motion", np.ascontiguousarray(w[:, :, H:]).reshape(A, C * MOTION_FEATURES))
    elif cfg.pooling == "occupancy":
        linear("pool.occupancy", arr("pool_embed.weight"))
    if cfg.pooling != "none":
        out["pool.bias"] = arr("pool_embed.bias")
    out["lstm.w_ih_q"], out["lstm.w_ih_scale"] = quantize_weight(arr("cell.weight_ih"))
    out["lstm.w_hh_q"], out["lstm.w_hh_scale"] = quantize_weight(arr("cell.weight_hh"))
    out["lstm.bias"] = (arr("cell.bias_ih") + arr("cell.bias_hh")).astype(np.float32)
    linear("head", arr("head.weight"))
    out["head.bias"] = arr("head.bias")
    layout = tensor_layout(cfg)
    if list(out) != list(layout):
        raise ValueError(f"tensor names {list(out)} differ from the layout {list(layout)}")
    for name, (dtype, shape) in layout.items():
        if out[name].dtype.name != dtype or out[name].shape != shape:
            raise ValueError(f"tensor {name}: {out[name].dtype} {out[name].shape}, layout says {dtype} {shape}")
    return out


def build_meta(ck_meta: dict, cfg: NetConfig, checkpoint_sha256: str, config_sha256: str, activations: str,
               activation_scales: dict[str, float], calibration: dict | None, dt_s: float) -> dict:
    return {
        "layout": LAYOUT,
        "layout_version": LAYOUT_VERSION,
        "producer": PRODUCER,
        "model": ck_meta["model"],
        "split": ck_meta["split"],
        "protocol": ck_meta["protocol"],
        "obs_len": int(ck_meta["obs_len"]),
        "pred_len": int(ck_meta["pred_len"]),
        "dt_s": float(dt_s),
        "backbone": cfg.to_dict(),
        "input_norm": {
            "frame": "agent: origin at the last observed position, +x along the last observed heading",
            "inputs": "per-step displacements in the agent frame / disp_scale_m",
            "disp_scale_m": cfg.disp_scale_m,
            "min_heading_disp_m": cfg.min_heading_disp_m,
        },
        "entities": ("groups and singles: edge.group_linking.link_groups at the last observed step, "
                     "centroid tracks, members = entity + offset") if ck_meta["model"] == "sg-lstm"
        else "pedestrians",
        "outputs": "per step: mean = (k * last displacement + residual_k) * disp_scale_m in the agent frame; "
                   "sigma = exp(clip(log_s, -6, 6)) * disp_scale_m; rho = 0.95 tanh(rho_raw)",
        "quant": {
            "scheme": QUANT_SCHEME,
            "weights": "int8, scale per output channel = max|w| / 127, round half to even",
            "biases": "float32",
            "activations": activations,
            "activation_scales": activation_scales,
            "calibration": calibration or {},
        },
        "source": {
            "checkpoint": f"{ck_meta['protocol']}/{ck_meta['model']}_{ck_meta['split']}.pt",
            "checkpoint_sha256": checkpoint_sha256,
            "config_sha256": config_sha256,
            "train_data_sha256": ck_meta["train_data_sha256"],
            "best_epoch": int(ck_meta.get("best_epoch", -1)),
            "best_val_ade_m": float(ck_meta.get("best_val_ade", 0.0)),
        },
    }


def quantized_bytes(model: str, split: str, protocol: str, checkpoint_root: Path,
                    options: QuantizeOptions = QuantizeOptions()) -> bytes:
    """The model file of one checkpoint, as bytes (what `quantize_checkpoint` writes)."""
    import torch  # optional heavy dep (the train extra)

    from quantize.predictor.calibrate import calibrate, training_windows  # deferred: pulls torch
    from training.predictors.train import checkpoint_paths, load_checkpoint  # deferred: pulls torch

    torch.set_num_threads(1)
    paths = checkpoint_paths(model, split, protocol, Path(checkpoint_root))
    net, ck_meta = load_checkpoint(model, split, protocol, Path(checkpoint_root))
    cfg = NetConfig.from_dict(net.config.to_dict(), str(paths["config"]))
    tensors = state_to_tensors(net.state_dict(), cfg)
    train_ws = training_windows(split, protocol)
    dt_s = float(np.median(train_ws.window_dt_s)) if train_ws.n_windows else 0.4
    scales, calibration = {}, None
    if options.activations == "int8":
        scales, calibration = calibrate(net, model, train_ws, options.calib_windows, options.calib_percentile)
        scales = {k: scales[k] for k in INT8_SITES}
        calibration["amax"] = {k: calibration["amax"][k] for k in INT8_SITES}
    meta = build_meta(ck_meta, cfg, file_sha256(paths["weights"]), file_sha256(paths["config"]),
                      options.activations, scales, calibration, dt_s)
    return encode_model_bytes(tensors, meta, where=str(model_path(model, split, protocol)))


def quantize_checkpoint(model: str, split: str, protocol: str, checkpoint_root: Path, out_root: Path = MODELS_DIR,
                        options: QuantizeOptions = QuantizeOptions()) -> dict:
    """Quantise one checkpoint into `out_root/<protocol>/<model>_<split>.sgm`; returns a summary row."""
    blob = quantized_bytes(model, split, protocol, checkpoint_root, options)
    out = model_path(model, split, protocol, out_root)
    mf = decode_model_bytes(blob, where=str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    sha = write_model_file(out, dict(mf.tensors), mf.meta)
    return {"model": model, "split": split, "protocol": protocol, "path": str(out), "bytes": out.stat().st_size,
            "sha256": sha, "activations": options.activations}


def parse_list(text: str, allowed: tuple[str, ...], what: str) -> list[str]:
    names = [n.strip() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return list(allowed)
    unknown = [n for n in names if n not in allowed]
    if unknown or not names:
        raise ValueError(f"unknown {what} {', '.join(unknown) or '(none)'}; choose from {', '.join(allowed)} or all")
    return names
