"""What an edge detector file holds: one definition of its tensors and meta for the writer and the reader.

The file is an `edge.model_file` file whose meta["layout"] is LAYOUT ("sgnav-detector"); a predictor
file (layout "sgnav-trajectory-lstm") is refused here and a detector file is refused by the predictor.

Tensors, in file order, for every conv of `edge.perception.detector_config.conv_layout(config)` (stem, stage1..,
extra0.., neck, head, out):

    {conv}.weight_q      int8    (C_out, k * k * C_in)  column (ky * k + kx) * C_in + c  (im2col row order)
    {conv}.weight_scale  float32 (C_out,)               symmetric per output channel (edge.int8_scheme)
    {conv}.bias          float32 (C_out,)               batch norm already folded in

Meta (all checked by the loader):

    layout, layout_version, model ("detector"),
    detector   every DetectorConfig field, nothing else
    decode     every DecodeConfig field, nothing else (the runtime's defaults, overridable at load)
    input_norm rgb_scale (1/255), depth_scale_m
    quant      scheme, activations ("float32" | "int8"), activation_scales {conv name: s_x} for the input
               of every conv but the stem in int8 mode ({} in float32 mode)
    source     checkpoint_sha256, config_sha256
"""

from __future__ import annotations

import dataclasses
import math

from edge.int8_scheme import ACTIVATION_MODES, MAX_EXACT_K
from edge.model_file import ModelFileError, Schema
from edge.model_file import check_meta as check_meta_types  # this module's check_meta reads the whole meta
from edge.paths import MODEL_SUFFIX
from edge.perception.detector_config import DetectorConfig, conv_layout
from edge.perception.detector_decode import DecodeConfig

LAYOUT = "sgnav-detector"
LAYOUT_VERSION = 1
MODEL = "detector"
QUANT_SCHEME = "int8-symmetric-per-output-channel"
FILE_SUFFIX = MODEL_SUFFIX

META_TYPES: dict[str, type] = {
    "layout": str,
    "layout_version": int,
    "model": str,
    "detector": dict,
    "decode": dict,
    "input_norm": dict,
    "input_norm.rgb_scale": float,
    "input_norm.depth_scale_m": float,
    "quant": dict,
    "quant.scheme": str,
    "quant.activations": str,
    "quant.activation_scales": dict,
    "source": dict,
    "source.checkpoint_sha256": str,
    "source.config_sha256": str,
}


def tensor_layout(config: DetectorConfig) -> dict[str, tuple[str, tuple[int, ...]]]:
    """name -> (dtype, shape), in the order the writer writes them."""
    out: dict[str, tuple[str, tuple[int, ...]]] = {}
    for spec in conv_layout(config):
        out[f"{spec.name}.weight_q"] = ("int8", (spec.out_channels, spec.k_in))
        out[f"{spec.name}.weight_scale"] = ("float32", (spec.out_channels,))
        out[f"{spec.name}.bias"] = ("float32", (spec.out_channels,))
    return out


def int8_sites(config: DetectorConfig) -> tuple[str, ...]:
    """Convs whose input is quantised in int8-activation mode: all but the stem (its input is the image)."""
    return tuple(spec.name for spec in conv_layout(config)[1:])


def file_schema(config: DetectorConfig) -> Schema:
    return Schema(tensors=tensor_layout(config), meta=META_TYPES)


def _exact_config(cls, data: dict, what: str, where: str):
    """A FrozenConfig from meta[what] carrying every field and nothing else (refusals as ModelFileError)."""
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown, missing = sorted(set(data) - fields), sorted(fields - set(data))
    if unknown:
        raise ModelFileError(
            f"{where}: meta {what} has unknown key(s) {', '.join(unknown)} this runtime does not implement; "
            "update sgnav or re-export the model"
        )
    if missing:
        raise ModelFileError(f"{where}: meta {what} is missing key(s) {', '.join(missing)}")
    try:
        return cls.from_dict(data)
    except ValueError as e:  # ConfigError is a ValueError
        raise ModelFileError(f"{where}: meta {what} is invalid: {e}") from None


def check_meta(meta: dict, where: str) -> tuple[DetectorConfig, DecodeConfig, str, dict[str, float]]:
    """(config, decode config, activation mode, activation scales) from a detector file's meta, or a
    ModelFileError naming the field. Checked before the tensor layout is derived from the config."""
    if meta.get("layout") != LAYOUT:
        raise ModelFileError(
            f"{where}: meta layout is {meta.get('layout')!r}, this loader reads detector files ({LAYOUT!r})"
        )
    check_meta_types(meta, META_TYPES, where)
    if meta["layout_version"] != LAYOUT_VERSION or meta["model"] != MODEL:
        raise ModelFileError(
            f"{where}: meta layout_version {meta['layout_version']} / model {meta['model']!r}, this runtime "
            f"reads version {LAYOUT_VERSION} of model {MODEL!r}"
        )
    config = _exact_config(DetectorConfig, meta["detector"], "detector", where)
    decode_config = _exact_config(DecodeConfig, meta["decode"], "decode", where)
    norm = meta["input_norm"]
    if norm["depth_scale_m"] != config.depth_scale_m:
        raise ModelFileError(
            f"{where}: meta input_norm.depth_scale_m {norm['depth_scale_m']} differs from "
            f"detector.depth_scale_m {config.depth_scale_m}"
        )
    if not math.isclose(norm["rgb_scale"], 1.0 / 255.0, rel_tol=1e-6):
        raise ModelFileError(f"{where}: meta input_norm.rgb_scale is {norm['rgb_scale']}, this runtime uses 1/255")
    quant = meta["quant"]
    if quant["scheme"] != QUANT_SCHEME:
        raise ModelFileError(f"{where}: meta quant.scheme is {quant['scheme']!r}, expected {QUANT_SCHEME!r}")
    mode = quant["activations"]
    if mode not in ACTIVATION_MODES:
        raise ModelFileError(
            f"{where}: meta quant.activations is {mode!r}, expected one of {', '.join(ACTIVATION_MODES)}"
        )
    scales = quant["activation_scales"]
    want = set(int8_sites(config)) if mode == "int8" else set()
    if set(scales) != want:
        raise ModelFileError(
            f"{where}: meta quant.activation_scales has keys {sorted(scales)}, expected {sorted(want)} "
            f"for activations {mode!r}"
        )
    for site, value in scales.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not (math.isfinite(value) and value > 0):
            raise ModelFileError(
                f"{where}: meta quant.activation_scales.{site} is {value!r}, expected a finite number > 0"
            )
    if mode == "int8":
        for spec in conv_layout(config)[1:]:
            if spec.k_in > MAX_EXACT_K:
                raise ModelFileError(
                    f"{where}: conv {spec.name} has K = {spec.k_in} > {MAX_EXACT_K}: int8 activations would "
                    "not be exact in float32; re-export with --activations float32"
                )
    return config, decode_config, mode, {k: float(v) for k, v in scales.items()}


def build_meta(
    config: DetectorConfig,
    decode_config: DecodeConfig,
    activations: str,
    activation_scales: dict[str, float],
    checkpoint_sha256: str,
    config_sha256: str,
    extra: dict | None = None,
) -> dict:
    """The meta of a detector file (the writer's side of `check_meta`); `extra` adds descriptive keys."""
    meta = {
        "layout": LAYOUT,
        "layout_version": LAYOUT_VERSION,
        "model": MODEL,
        "detector": {k: list(v) if isinstance(v, tuple) else v for k, v in config.to_dict().items()},
        "decode": decode_config.to_dict(),
        "input_norm": {
            "rgb_scale": 1.0 / 255.0,
            "depth_scale_m": config.depth_scale_m,
            "rule": "channels RGB * rgb_scale, then (RGB-D) depth_m / depth_scale_m, non-finite or <= 0 depth = 0",
        },
        "outputs": "(10, H/stride, W/stride): edge.detector_config head channels, decoded by edge.detector_decode",
        "quant": {
            "scheme": QUANT_SCHEME,
            "weights": "int8, scale per output channel = max|w| / 127, round half to even",
            "biases": "float32",
            "activations": activations,
            "activation_scales": dict(activation_scales),
        },
        "source": {"checkpoint_sha256": checkpoint_sha256, "config_sha256": config_sha256},
    }
    for key, value in (extra or {}).items():
        if key in META_TYPES or key in meta:
            meta[key] = {**meta[key], **value} if isinstance(meta.get(key), dict) else value
        else:
            meta[key] = value
    return meta
