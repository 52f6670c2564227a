"""Float detector checkpoint (.pt state dict + .json DetectorConfig) -> int8 edge detector file.

    blob = detector_bytes(Path("checkpoints/detector/detector.pt"))       # the file's bytes
    row = quantize_detector(Path("checkpoints/detector/detector.pt"), Path("models/detector.sgm"))

Batch norm (if the checkpoint has it) is folded into the convs first (training.models.detector), then
every conv weight, reordered to the runtime's im2col layout (C_out, ky, kx, C_in) -> (C_out, 9 * C_in),
is quantised symmetric per output channel in float64 (edge.int8_scheme); biases stay float32.

Activations: "float32" (shipped) or "int8" with one scale per conv input (all but the stem), the
`calib_percentile` of |input| over `calib_frames` training frames of the detector dataset. Measured on
the trained RGB-D checkpoint (841 held-out test frames, AP@0.5 person / group): float PyTorch
0.868 / 0.554, int8 weights + float activations 0.867 / 0.555, int8 activations 0.868 / 0.563 (both
within 0.01: a tie); `sgnav bench runtime --detector`, 1 thread: int8 activations ~10 % slower (the
extra rescale and rounding passes; the same sgemm). So float32 activations are shipped
(SHIPPED_ACTIVATIONS); the file is int8 either way.

Deterministic: the same checkpoint and options give the same bytes (float64 rounding half to even,
calibration on a fixed, evenly spaced frame subset on one thread, no time / host / absolute path in
the meta).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.int8_scheme import ACTIVATION_MODES, activation_scale, quantize_weight
from edge.model_file import decode_model_bytes, encode_model_bytes, write_model_file
from edge.paths import CHECKPOINTS_DIR, DETECTOR_FILE, RUNS_DIR
from edge.perception.detector import Detector
from edge.perception.detector_config import DetectorConfig, conv_layout
from edge.perception.detector_decode import DecodeConfig
from edge.perception.detector_file import build_meta, int8_sites, tensor_layout

DEFAULT_CHECKPOINT = CHECKPOINTS_DIR / "detector" / "detector.pt"
DEFAULT_OUT = DETECTOR_FILE
DEFAULT_DATASET = RUNS_DIR / "detector_data"
MAX_FILE_BYTES = 1 << 20  # the shipped detector file's budget
SHIPPED_ACTIVATIONS = "float32"


@dataclass(frozen=True)
class DetectorQuantizeOptions:
    activations: str = SHIPPED_ACTIVATIONS
    calib_frames: int = 200
    calib_percentile: float = 99.99
    dataset: Path = DEFAULT_DATASET

    def __post_init__(self):
        if self.activations not in ACTIVATION_MODES:
            raise ValueError(f"activations must be one of {', '.join(ACTIVATION_MODES)}, got {self.activations!r}")
        if self.calib_frames < 1 or not 50.0 <= self.calib_percentile <= 100.0:
            raise ValueError("calib_frames must be >= 1 and calib_percentile in [50, 100]")


def config_path(checkpoint: Path) -> Path:
    return Path(checkpoint).with_suffix(".json")


def read_config(path: Path) -> DetectorConfig:
    """The DetectorConfig of a checkpoint's .json: the config itself, or under a "config"/"detector" key."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"{path}: no detector config next to the checkpoint (train with `sgnav train --model detector`)"
        )
    data = json.loads(path.read_text())
    for key in ("detector", "config"):
        if isinstance(data, dict) and isinstance(data.get(key), dict):
            data = data[key]
            break
    return DetectorConfig.from_dict(data)


def load_float_net(checkpoint: Path, config: DetectorConfig | None = None):
    """(BN-folded DetectorNet in eval mode, its config) from a .pt state dict (or {"state_dict": ...})."""
    import torch  # optional heavy dep (the train extra)

    from training.models.detector import load_state_dict_folded  # deferred: pulls torch

    checkpoint = Path(checkpoint)
    if not checkpoint.is_file():
        raise FileNotFoundError(f"{checkpoint}: no detector checkpoint (train with `sgnav train --model detector`)")
    config = config or read_config(config_path(checkpoint))
    state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    if isinstance(state, dict) and isinstance(state.get("state_dict"), dict):
        state = state["state_dict"]
    return load_state_dict_folded(config, state), config


def conv_matrices(net) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """conv name -> (weight (C_out, k * k * C_in) float32 in im2col column order, bias (C_out,)) of a
    BN-free DetectorNet."""
    convs = [layer.conv for layer in net.layers] + [net.out]
    out = {}
    for spec, conv in zip(conv_layout(net.config), convs, strict=True):
        if getattr(net, "batch_norm", False):
            raise ValueError("conv_matrices needs a BN-folded net (training.models.detector.fold_batch_norm)")
        w = conv.weight.detach().cpu().numpy().astype(np.float32)  # (C_out, C_in, k, k)
        if w.shape != (spec.out_channels, spec.in_channels, spec.kernel, spec.kernel):
            raise ValueError(f"conv {spec.name}: weight shape {w.shape} does not match the layout {spec}")
        w = np.ascontiguousarray(w.transpose(0, 2, 3, 1)).reshape(spec.out_channels, spec.k_in)
        out[spec.name] = (w, conv.bias.detach().cpu().numpy().astype(np.float32))
    return out


def int8_tensors(net) -> dict[str, np.ndarray]:
    """The file's tensors (layout order) of a BN-free DetectorNet: int8 weights + scales, float32 biases."""
    out: dict[str, np.ndarray] = {}
    for name, (w, b) in conv_matrices(net).items():
        out[f"{name}.weight_q"], out[f"{name}.weight_scale"] = quantize_weight(w)
        out[f"{name}.bias"] = b
    _check_layout(out, net.config, int8=True)
    return out


def float_tensors(net) -> dict[str, np.ndarray]:
    """The same layout unquantised (weight_q = W float32, weight_scale = 1): the NumPy fp32 reference."""
    out: dict[str, np.ndarray] = {}
    for name, (w, b) in conv_matrices(net).items():
        out[f"{name}.weight_q"], out[f"{name}.weight_scale"] = w, np.ones(w.shape[0], np.float32)
        out[f"{name}.bias"] = b
    _check_layout(out, net.config, int8=False)
    return out


def _check_layout(tensors: dict[str, np.ndarray], config: DetectorConfig, int8: bool) -> None:
    layout = tensor_layout(config)
    if list(tensors) != list(layout):
        raise ValueError(f"tensor names {list(tensors)} differ from the layout {list(layout)}")
    for name, (dtype, shape) in layout.items():
        want = dtype if int8 or not name.endswith("weight_q") else "float32"
        if tensors[name].dtype.name != want or tensors[name].shape != shape:
            raise ValueError(f"tensor {name}: {tensors[name].dtype} {tensors[name].shape}, layout says {want} {shape}")


def calibration_frames(dataset: Path, n_frames: int) -> tuple[np.ndarray, np.ndarray, str]:
    """(rgb (n, H, W, 3) uint8, depth_m (n, H, W) float32, description) of n evenly spaced training frames."""
    from training.detector.data import DetectorFrames  # deferred: pulls torch

    frames = DetectorFrames.load(Path(dataset), "train")
    idx = np.unique(np.linspace(0, len(frames) - 1, min(n_frames, len(frames))).round().astype(np.int64))
    rgb = np.stack([frames.rgb[i] for i in idx])
    depth = np.stack([frames.depth_m(i) for i in idx])
    return rgb, depth, f"{len(idx)} evenly spaced train frames of {Path(dataset).name}"


def calibrate(net, rgb: np.ndarray, depth_m: np.ndarray | None, percentile: float) -> tuple[dict, dict]:
    """-> (scales {conv name: s_x} for every conv input but the stem's, amax {conv name: float}).

    The float net runs on the frames (batches of 8, one thread); each site's amax is the percentile of
    |input| over all frames, s_x = amax / 127 (edge.int8_scheme.activation_scale)."""
    import torch  # optional heavy dep (the train extra)

    from training.models.detector import preprocess_torch  # deferred: pulls torch

    config = net.config
    sites = int8_sites(config)
    modules = dict(zip([s.name for s in conv_layout(config)], [la.conv for la in net.layers] + [net.out], strict=True))
    values: dict[str, list[np.ndarray]] = {s: [] for s in sites}
    handles = []
    for site in sites:

        def hook(_module, inputs, site=site):
            values[site].append(np.abs(inputs[0].detach().numpy()).ravel())

        handles.append(modules[site].register_forward_pre_hook(hook))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with torch.no_grad():
            for lo in range(0, rgb.shape[0], 8):
                d = torch.from_numpy(depth_m[lo : lo + 8]) if config.in_channels == 4 else None
                net(preprocess_torch(torch.from_numpy(rgb[lo : lo + 8]), d, config))
    finally:
        for h in handles:
            h.remove()
        torch.set_num_threads(threads)
    amax = {s: float(np.percentile(np.concatenate(values[s]), percentile)) for s in sites}
    return {s: float(activation_scale(a)) for s, a in amax.items()}, amax


def file_sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def net_bytes(
    net,
    activations: str = "float32",
    scales: dict | None = None,
    checkpoint_sha256: str = "0" * 64,
    config_sha256: str = "0" * 64,
    decode_config: DecodeConfig | None = None,
    extra: dict | None = None,
) -> bytes:
    """The detector file of a BN-free float net, as bytes."""
    meta = build_meta(
        net.config,
        decode_config or DecodeConfig(),
        activations,
        scales or {},
        checkpoint_sha256,
        config_sha256,
        extra={"producer": "sgnav quantize --detector", **(extra or {})},
    )
    return encode_model_bytes(int8_tensors(net), meta)


def detector_bytes(
    checkpoint: Path = DEFAULT_CHECKPOINT, options: DetectorQuantizeOptions = DetectorQuantizeOptions()
) -> bytes:
    """The model file of a checkpoint, as bytes (what `quantize_detector` writes)."""
    import torch  # optional heavy dep (the train extra)

    torch.set_num_threads(1)
    checkpoint = Path(checkpoint)
    net, config = load_float_net(checkpoint)
    scales, quant_extra = {}, {}
    if options.activations == "int8":
        rgb, depth, what = calibration_frames(options.dataset, options.calib_frames)
        scales, amax = calibrate(net, rgb, depth, options.calib_percentile)
        quant_extra = {"calibration": {"frames": what, "percentile": options.calib_percentile, "amax": amax}}
    summary = json.loads(config_path(checkpoint).read_text())  # the training summary, when training wrote one
    source = {"checkpoint": f"{checkpoint.parent.name}/{checkpoint.name}"}
    if isinstance(summary, dict) and isinstance(summary.get("data_manifest_sha256"), str):
        source["train_data_sha256"] = summary["data_manifest_sha256"]
    if isinstance(summary, dict) and isinstance(summary.get("best_epoch"), int):
        source["best_epoch"] = summary["best_epoch"]
    extra = {"quant": quant_extra, "source": source}
    return net_bytes(
        net, options.activations, scales, file_sha256(checkpoint), file_sha256(config_path(checkpoint)), extra=extra
    )


def quantize_detector(
    checkpoint: Path = DEFAULT_CHECKPOINT,
    out: Path = DEFAULT_OUT,
    options: DetectorQuantizeOptions = DetectorQuantizeOptions(),
    max_bytes: int = MAX_FILE_BYTES,
) -> dict:
    """Write the detector file (atomically); refuses a file over `max_bytes`. Returns a summary row."""
    out = Path(out)
    blob = detector_bytes(checkpoint, options)
    if len(blob) > max_bytes:
        raise ValueError(f"{out}: the detector file would be {len(blob)} bytes, over the budget of {max_bytes}")
    Detector.from_bytes(blob, str(out))  # never write a file the runtime would refuse
    mf = decode_model_bytes(blob, where=str(out))
    out.parent.mkdir(parents=True, exist_ok=True)
    sha = write_model_file(out, dict(mf.tensors), mf.meta)
    return {
        "model": "detector",
        "path": str(out),
        "bytes": out.stat().st_size,
        "sha256": sha,
        "activations": options.activations,
    }
