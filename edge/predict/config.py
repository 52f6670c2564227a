"""What an edge predictor file holds: the network's frozen config and its exact tensor layout.

One definition for the writer (`quantize/`) and the reader (`edge.predict.predictor`).
The config mirrors `training.models.backbone.BackboneConfig` field for field;
the file must carry every field and nothing else (an unknown or missing key is
a `ModelFileError`), so a model trained with a hyperparameter this runtime does
not know is refused rather than run wrongly.

Tensors, in file order (E embed, A pool embed, H hidden, C = grid cells, L = pred_len):

    embed.weight_q        int8    (E, 2)         embed.weight_scale    float32 (E,)   embed.bias  float32 (E,)
    pool.hidden.weight_q  int8    (A, C*H)       social only; column c*H + k = hidden unit k of cell c
    pool.hidden.weight_scale float32 (A,)
    pool.motion.weight_q  int8    (A, C*5)       social with pool_motion; column c*5 + f, f = (x, y, vx, vy, 1)
    pool.motion.weight_scale float32 (A,)
    pool.occupancy.weight_q int8  (A, C)         occupancy only
    pool.occupancy.weight_scale float32 (A,)
    pool.bias             float32 (A,)           any pooling
    lstm.w_ih_q           int8    (4H, E [+ A])  gate rows in torch order i, f, g, o
    lstm.w_ih_scale       float32 (4H,)
    lstm.w_hh_q           int8    (4H, H)        lstm.w_hh_scale float32 (4H,)
    lstm.bias             float32 (4H,)          b_ih + b_hh
    head.weight_q         int8    (5L, H)        row 5k + f, f = (dmu_x, dmu_y, log_sx, log_sy, rho_raw)
    head.weight_scale     float32 (5L,)          head.bias float32 (5L,)
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from edge.int8_scheme import ACTIVATION_MODES, INT8_SITES, QMAX
from edge.model_file import ModelFileError, Schema, check_meta
from edge.paths import MODEL_SUFFIX

LAYOUT = "sgnav-trajectory-lstm"  # meta["layout"]: what the tensors below mean
LAYOUT_VERSION = 1
QUANT_SCHEME = "int8-symmetric-per-output-channel"
MODEL_POOLING = {"lstm": "none", "o-lstm": "occupancy", "s-lstm": "social", "sg-lstm": "social"}
ENTITY_MODELS = ("sg-lstm",)  # models that run on group entities (groups + singles)
MOTION_FEATURES = 5  # per social cell: rel x / cell_m, rel y / cell_m, vx / disp_scale, vy / disp_scale, count
FILE_SUFFIX = MODEL_SUFFIX


@dataclass(frozen=True)
class NetConfig:
    """The backbone's hyperparameters as the file carries them (all required, no others)."""

    pooling: str
    embed_dim: int
    hidden_dim: int
    pool_embed_dim: int
    grid_size: int
    cell_m: float
    disp_scale_m: float
    residual_cv: bool
    min_heading_disp_m: float
    pool_motion: bool
    decoder: str
    pred_len: int
    group_link_m: float
    group_link_dv_mps: float

    @classmethod
    def from_dict(cls, d: object, where: str = "<model file>") -> NetConfig:
        if not isinstance(d, dict):
            raise ModelFileError(f"{where}: meta backbone is a {type(d).__name__}, expected an object")
        fields = {f.name: f.type for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(fields))
        if unknown:
            raise ModelFileError(f"{where}: meta backbone has unknown key(s) {', '.join(unknown)} this runtime "
                                 "does not implement; update sgnav or re-export the model")
        missing = sorted(set(fields) - set(d))
        if missing:
            raise ModelFileError(f"{where}: meta backbone is missing key(s) {', '.join(missing)}")
        for name, kind in fields.items():
            value = d[name]
            ok = {"str": isinstance(value, str), "bool": isinstance(value, bool),
                  "int": isinstance(value, int) and not isinstance(value, bool),
                  "float": isinstance(value, int | float) and not isinstance(value, bool)}[kind]
            if not ok:
                raise ModelFileError(f"{where}: meta backbone.{name} is {value!r}, expected {kind}")
        cfg = cls(**d)
        cfg.check(where)
        return cfg

    def check(self, where: str) -> None:
        def bad(name: str, why: str) -> ModelFileError:
            return ModelFileError(f"{where}: meta backbone.{name} is {getattr(self, name)!r}: {why}")

        if self.pooling not in ("none", "occupancy", "social"):
            raise bad("pooling", "expected none, occupancy or social")
        if self.decoder != "direct":
            raise bad("decoder", "the edge runtime implements only the 'direct' decoder")
        for name in ("embed_dim", "hidden_dim", "pool_embed_dim", "grid_size", "pred_len"):
            if not 1 <= getattr(self, name) <= 4096:
                raise bad(name, "expected an int in [1, 4096]")
        for name in ("cell_m", "disp_scale_m", "group_link_m", "group_link_dv_mps"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise bad(name, "expected a finite number > 0")
        if not (math.isfinite(self.min_heading_disp_m) and self.min_heading_disp_m >= 0):
            raise bad("min_heading_disp_m", "expected a finite number >= 0")

    @property
    def n_cells(self) -> int:
        return self.grid_size * self.grid_size

    @property
    def lstm_in_dim(self) -> int:
        return self.embed_dim + (self.pool_embed_dim if self.pooling != "none" else 0)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def tensor_layout(cfg: NetConfig) -> dict[str, tuple[str, tuple[int, ...]]]:
    """name -> (dtype, shape), in the order the writer writes them."""
    E, A, H, C, L = cfg.embed_dim, cfg.pool_embed_dim, cfg.hidden_dim, cfg.n_cells, cfg.pred_len
    out: dict[str, tuple[str, tuple[int, ...]]] = {}

    def linear(name: str, rows: int, cols: int) -> None:
        out[f"{name}.weight_q"] = ("int8", (rows, cols))
        out[f"{name}.weight_scale"] = ("float32", (rows,))

    linear("embed", E, 2)
    out["embed.bias"] = ("float32", (E,))
    if cfg.pooling == "social":
        linear("pool.hidden", A, C * H)
        if cfg.pool_motion:
            linear("pool.motion", A, C * MOTION_FEATURES)
    elif cfg.pooling == "occupancy":
        linear("pool.occupancy", A, C)
    if cfg.pooling != "none":
        out["pool.bias"] = ("float32", (A,))
    out["lstm.w_ih_q"] = ("int8", (4 * H, cfg.lstm_in_dim))
    out["lstm.w_ih_scale"] = ("float32", (4 * H,))
    out["lstm.w_hh_q"] = ("int8", (4 * H, H))
    out["lstm.w_hh_scale"] = ("float32", (4 * H,))
    out["lstm.bias"] = ("float32", (4 * H,))
    linear("head", 5 * L, H)
    out["head.bias"] = ("float32", (5 * L,))
    return out


# meta keys every predictor file carries (checked by the loader with the Schema)
META_TYPES: dict[str, type] = {
    "layout": str,
    "layout_version": int,
    "model": str,
    "obs_len": int,
    "pred_len": int,
    "dt_s": float,
    "backbone": dict,
    "input_norm": dict,
    "input_norm.frame": str,
    "input_norm.disp_scale_m": float,
    "quant": dict,
    "quant.scheme": str,
    "quant.activations": str,
    "quant.activation_scales": dict,
    "source": dict,
    "source.checkpoint_sha256": str,
    "source.train_data_sha256": str,
}


def check_meta_types(meta: dict, where: str) -> None:
    """The meta keys and types of META_TYPES, checked before the tensor layout is derived from them
    (the same rules as `Schema.meta`: `float` accepts an int, `int` never a bool)."""
    if isinstance(meta.get("layout"), str) and meta["layout"] != LAYOUT:  # e.g. a detector file
        raise ModelFileError(f"{where}: meta layout is {meta['layout']!r}, this loader reads {LAYOUT!r} files")
    check_meta(meta, META_TYPES, where)


def file_schema(cfg: NetConfig) -> Schema:
    return Schema(tensors=tensor_layout(cfg), meta=META_TYPES)


def check_quant_meta(quant: dict, where: str) -> tuple[str, dict[str, float]]:
    """(activation mode, activation scales) from meta quant, refused with a message naming the field."""
    if quant["scheme"] != QUANT_SCHEME:
        raise ModelFileError(f"{where}: meta quant.scheme is {quant['scheme']!r}, expected {QUANT_SCHEME!r}")
    mode = quant["activations"]
    if mode not in ACTIVATION_MODES:
        raise ModelFileError(f"{where}: meta quant.activations is {mode!r}, expected one of "
                             f"{', '.join(ACTIVATION_MODES)}")
    scales = quant["activation_scales"]
    want = set(INT8_SITES) if mode == "int8" else set()
    if set(scales) != want:
        raise ModelFileError(f"{where}: meta quant.activation_scales has keys {sorted(scales)}, expected "
                             f"{sorted(want)} for activations {mode!r}")
    for site, value in scales.items():
        if isinstance(value, bool) or not isinstance(value, int | float) or not (math.isfinite(value) and value > 0):
            raise ModelFileError(f"{where}: meta quant.activation_scales.{site} is {value!r}, expected a "
                                 "finite number > 0")
    return mode, {k: float(v) for k, v in scales.items()}


def example_model(model: str = "sg-lstm", obs_len: int = 8, pred_len: int = 12, seed: int = 0,
                  activations: str = "float32", **backbone) -> tuple[dict, dict]:
    """(tensors, meta) of a random but well-formed predictor file (tests and benchmarks without torch).

    Weights are random int8 with scales that keep activations in a trained model's range.
    """
    defaults = {"pooling": MODEL_POOLING[model], "embed_dim": 32, "hidden_dim": 64, "pool_embed_dim": 32,
                "grid_size": 4, "cell_m": 1.5, "disp_scale_m": 0.4, "residual_cv": True,
                "min_heading_disp_m": 0.05, "pool_motion": True, "decoder": "direct", "pred_len": pred_len,
                "group_link_m": 2.5, "group_link_dv_mps": 0.15}
    defaults.update(backbone)
    cfg = NetConfig.from_dict(defaults, "<example>")
    rng = np.random.default_rng(seed)
    tensors: dict[str, np.ndarray] = {}
    for name, (dtype, shape) in tensor_layout(cfg).items():
        if dtype == "int8":
            tensors[name] = rng.integers(-QMAX, QMAX + 1, size=shape).astype(np.int8)
        elif name.endswith("scale"):  # follows its int8 matrix in the layout
            fan_in = tensors[name[: -len("scale")] + "q"].shape[1]
            tensors[name] = (rng.uniform(0.5, 1.5, size=shape) * 1.5 / QMAX / np.sqrt(fan_in)).astype(np.float32)
        else:
            tensors[name] = rng.normal(0.0, 0.05, size=shape).astype(np.float32)
    scales = {"e": 1.5 / QMAX, "a": 2.0 / QMAX, "h": 1.0 / QMAX} if activations == "int8" else {}
    meta = {
        "layout": LAYOUT, "layout_version": LAYOUT_VERSION, "model": model, "split": "example",
        "protocol": "example", "obs_len": obs_len, "pred_len": pred_len, "dt_s": 0.4, "backbone": cfg.to_dict(),
        "input_norm": {"frame": "agent", "disp_scale_m": cfg.disp_scale_m},
        "quant": {"scheme": QUANT_SCHEME, "activations": activations, "activation_scales": scales},
        "source": {"checkpoint_sha256": "0" * 64, "train_data_sha256": "0" * 64},
    }
    return tensors, meta
