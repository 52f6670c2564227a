"""One trained model, six runtimes, one call signature (for `sgnav bench runtime` and its tests).

Every runtime is a callable `(obs_m (n, obs_len, 2) float64, labels (n,), dt_s) -> mean_m (n, pred_len, 2)`
doing one full prediction of a scene: SG-LSTM's entity formation
(`edge.predict.predictor.form_entities`, the same NumPy code for all), the network on
every agent, and each member's prediction. All use the same trained weights:

    edge-int8           edge.Int8Predictor on the int8 model file (models/, or the same bytes built in memory)
    edge-fp32           edge.Int8Predictor on the float checkpoint's weights (unit scales)
    torch-fp32          the PyTorch model, eager
    torch-dynamic-int8  torch.ao.quantization.quantize_dynamic(Linear, LSTMCell -> qint8)
    ort-fp32            ONNX Runtime on `quantize.predictor.onnx_export` float graph
    ort-int8            ONNX Runtime on the int8 QDQ graph (model-file weights, calibrated activations)

The peers run the model's own formulation: every ordered pair of the scene
and the dense grid (ONNX Runtime gets the pair indices as inputs, computed in
NumPy inside the timed call).
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.model_file import ModelFile, decode_model_bytes, encode_model_bytes
from edge.paths import MODELS_DIR, model_path
from edge.predict.config import MODEL_POOLING, NetConfig
from edge.predict.predictor import Int8Predictor, form_entities
from quantize.predictor.convert import build_meta, file_sha256, state_to_tensors
from training.data.protocols import get_protocol

RUNTIMES = ("edge-int8", "edge-fp32", "torch-fp32", "torch-dynamic-int8", "ort-fp32", "ort-int8")
EDGE_RUNTIMES = ("edge-int8", "edge-fp32")

Runtime = Callable[[np.ndarray, np.ndarray, float], np.ndarray]


@dataclass
class ModelRuntimes:
    model: str
    config: NetConfig
    obs_len: int
    pred_len: int
    weights: str  # "trained" or "untrained"
    edge_source: str  # where edge-int8's file came from
    factories: dict[str, Callable[[int], Runtime]]  # runtime name -> (threads -> Runtime)
    edge: dict[str, Int8Predictor]
    int8_file: ModelFile  # what edge-int8 runs
    net: object  # the float torch.nn.Module

    def agents(self, obs_m: np.ndarray, labels: np.ndarray, dt_s: float) -> int:
        """How many agents the network runs on for this scene (entities for SG-LSTM)."""
        if self.model != "sg-lstm":
            return obs_m.shape[0]
        _, centroid, _ = form_entities(obs_m, labels, dt_s, self.config.group_link_m, self.config.group_link_dv_mps)
        return obs_m.shape[0] if centroid is None else centroid.shape[0]

    def dense_gflop(self, n_agents: int) -> float:
        """Multiply-adds x 2 of one prediction in the dense formulation (the model's nominal cost)."""
        c = self.config
        per_step = 2 * n_agents * (2 * c.embed_dim + c.lstm_in_dim * 4 * c.hidden_dim + c.hidden_dim * 4 * c.hidden_dim)
        if c.pooling == "social":
            per_step += 2 * n_agents * c.n_cells * (c.hidden_dim + (5 if c.pool_motion else 0)) * c.pool_embed_dim
        elif c.pooling == "occupancy":
            per_step += 2 * n_agents * c.n_cells * c.pool_embed_dim
        head = 2 * n_agents * c.hidden_dim * 5 * c.pred_len
        return ((self.obs_len - 1) * per_step + head) / 1e9


def ort_session(graph: bytes, threads: int):
    """An ONNX Runtime CPU session as every peer comparison runs it: `threads` intra-op threads, one
    inter-op, no spinning (a spinning pool would steal the other runtimes' cores), errors only."""
    import onnxruntime as ort  # optional heavy dep (the dev extra)

    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.log_severity_level = 3
    return ort.InferenceSession(graph, so, providers=["CPUExecutionProvider"])


def _members(model: str, cfg: NetConfig, obs_m, labels, dt_s):
    """(agents (n_a, T, 2), ent (n,) or None, offset (n, 2) or None)."""
    if model != "sg-lstm":
        return obs_m, None, None
    ent, centroid, offset = form_entities(obs_m, labels, dt_s, cfg.group_link_m, cfg.group_link_dv_mps)
    if centroid is None:
        return obs_m, None, None
    return centroid, ent, offset


def _expand(pred: np.ndarray, ent, offset) -> np.ndarray:
    return pred if ent is None else pred[ent] + offset[:, None, :]


def edge_file_bytes(net, ck_meta: dict, checkpoint_sha256: str, config_sha256: str, dt_s: float) -> bytes:
    cfg = NetConfig.from_dict(net.config.to_dict())
    meta = build_meta(ck_meta, cfg, checkpoint_sha256, config_sha256, "float32", {}, None, dt_s)
    return encode_model_bytes(state_to_tensors(net.state_dict(), cfg), meta)


def _load_net(model: str, split: str, protocol: str, checkpoint_root: Path):
    """The trained checkpoint, or (none there) a seeded untrained model of the protocol's horizon.
    -> (net, checkpoint meta, "trained" | "untrained", weights sha256, config sha256)."""
    import torch  # optional heavy dep (the train extra)

    from training.models import BackboneConfig, build_model  # deferred: pulls torch
    from training.predictors.train import checkpoint_paths, load_checkpoint  # deferred: pulls torch

    proto = get_protocol(protocol)
    try:
        net, ck_meta = load_checkpoint(model, split, protocol, checkpoint_root)
        weights = "trained"
        paths = checkpoint_paths(model, split, protocol, checkpoint_root)
        ck_sha, cfg_sha = file_sha256(paths["weights"]), file_sha256(paths["config"])
    except FileNotFoundError:
        torch.manual_seed(0)
        net = build_model(model, BackboneConfig(pooling=MODEL_POOLING[model], pred_len=proto.pred_len)).eval()
        ck_meta = {"model": model, "split": split, "protocol": protocol, "obs_len": proto.obs_len,
                   "pred_len": proto.pred_len, "train_data_sha256": "0" * 64}
        weights, ck_sha, cfg_sha = "untrained", "0" * 64, "0" * 64
    return net, ck_meta, weights, ck_sha, cfg_sha


def _int8_model_file(net, ck_meta: dict, ck_sha: str, cfg_sha: str, shipped: Path, trained: bool, where: str
                     ) -> tuple[ModelFile, ModelFile, str]:
    """The int8 model file edge-int8 runs: the shipped one when it was made from this checkpoint, else the
    same bytes built in memory (with a warning when a shipped file is from another checkpoint).
    -> (the in-memory file, the file to run, where it came from)."""
    in_memory = decode_model_bytes(edge_file_bytes(net, ck_meta, ck_sha, cfg_sha, 0.4),
                                   where=f"<{where} int8, in memory>")
    int8_file, edge_source = in_memory, "in memory (same bytes as `sgnav quantize` writes)"
    if shipped.is_file() and trained:
        loaded = Int8Predictor.load(shipped)
        if loaded.meta["source"]["checkpoint_sha256"] == ck_sha:
            int8_file, edge_source = decode_model_bytes(shipped.read_bytes(), where=str(shipped)), str(shipped)
        else:
            warnings.warn(f"{shipped} was made from another checkpoint; timing the in-memory int8 model",
                          stacklevel=3)  # the caller of build_runtimes
    return in_memory, int8_file, edge_source


def _edge_factory(pr: Int8Predictor) -> Callable[[int], Runtime]:
    return lambda threads: (lambda obs, labels, dt: pr.predict(obs, labels, dt)[0])


def _torch_factory(module, model: str, cfg: NetConfig, pred_len: int) -> Callable[[int], Runtime]:
    """The PyTorch module (float or dynamically quantised) on the scene's agents or entities."""
    import torch  # optional heavy dep (the train extra)

    def run(obs, labels, dt):
        agents, ent, offset = _members(model, cfg, obs, labels, dt)
        with torch.no_grad():
            out = module(torch.from_numpy(agents.astype(np.float32)),
                         torch.zeros(agents.shape[0], dtype=torch.long), pred_len)
        return _expand(out["pred"].numpy().astype(np.float64), ent, offset)
    return lambda threads: run


def _dynamic_int8(net):
    """torch.ao.quantization.quantize_dynamic of Linear and LSTMCell to qint8 (its deprecation warnings muted)."""
    import torch  # optional heavy dep (the train extra)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        from torch.ao.quantization import quantize_dynamic  # optional heavy dep (the train extra)

        return quantize_dynamic(net, {torch.nn.Linear, torch.nn.LSTMCell}, dtype=torch.qint8)


def _ort_factory(blob: bytes, model: str, cfg: NetConfig) -> Callable[[int], Runtime]:
    """ONNX Runtime on the serialised graph (one session per thread count), the pair indices computed in
    NumPy inside the call."""
    from quantize.predictor.onnx_export import scene_pair_indices  # deferred: pulls onnx

    sessions: dict[int, object] = {}

    def for_threads(threads: int) -> Runtime:
        if threads not in sessions:
            sessions[threads] = ort_session(blob, threads)
        sess = sessions[threads]

        def run(obs, labels, dt):
            agents, ent, offset = _members(model, cfg, obs, labels, dt)
            feeds = {"obs": agents.astype(np.float32)}
            if cfg.pooling != "none":
                feeds["pair_i"], feeds["pair_j"] = scene_pair_indices(agents.shape[0])
            pred = sess.run(["pred"], feeds)[0]
            return _expand(pred.astype(np.float64), ent, offset)
        return run
    return for_threads


def _ort_int8_scales(net, model: str, split: str, protocol: str, trained: bool, calib_windows: int) -> dict:
    """Activation scales of the int8 QDQ graph: calibrated on training windows (trained weights), else 1/127."""
    from quantize.predictor.calibrate import calibrate, training_windows  # deferred: pulls torch

    if trained:
        scales, _ = calibrate(net, model, training_windows(split, protocol), calib_windows, 99.99)
        return scales
    return {k: 1.0 / 127 for k in ("e", "a", "h", "grid_h", "grid_m", "occ")}


def build_runtimes(model: str, split: str, protocol: str, checkpoint_root: Path | None = None,
                   models_root: Path | None = None, which: tuple[str, ...] = RUNTIMES,
                   calib_windows: int = 500) -> ModelRuntimes:
    from quantize.predictor.onnx_export import build_onnx, float_tensors  # deferred: pulls onnx
    from training.predictors.train import CHECKPOINTS  # deferred: pulls torch

    checkpoint_root = Path(checkpoint_root or CHECKPOINTS)
    models_root = Path(models_root or MODELS_DIR)
    proto = get_protocol(protocol)
    net, ck_meta, weights, ck_sha, cfg_sha = _load_net(model, split, protocol, checkpoint_root)
    trained = weights == "trained"
    cfg = NetConfig.from_dict(net.config.to_dict())
    in_memory, int8_file, edge_source = _int8_model_file(
        net, ck_meta, ck_sha, cfg_sha, model_path(model, split, protocol, models_root), trained, f"{model}_{split}")
    float_file = ModelFile(meta=in_memory.meta, tensors=float_tensors(net.state_dict(), cfg), sha256="",
                           version=in_memory.version, path=f"<{model}_{split} float32 weights>")
    edge = {"edge-int8": Int8Predictor(int8_file), "edge-fp32": Int8Predictor(float_file)}
    factories: dict[str, Callable[[int], Runtime]] = {name: _edge_factory(edge[name]) for name in EDGE_RUNTIMES}
    factories["torch-fp32"] = _torch_factory(net, model, cfg, proto.pred_len)
    if "torch-dynamic-int8" in which:
        factories["torch-dynamic-int8"] = _torch_factory(_dynamic_int8(net), model, cfg, proto.pred_len)
    if "ort-fp32" in which:
        graph = build_onnx(float_tensors(net.state_dict(), cfg), cfg, proto.obs_len, f"{model}_fp32")
        factories["ort-fp32"] = _ort_factory(graph.SerializeToString(), model, cfg)
    if "ort-int8" in which:
        scales = _ort_int8_scales(net, model, split, protocol, trained, calib_windows)
        graph = build_onnx(dict(int8_file.tensors), cfg, proto.obs_len, f"{model}_int8", act_scales=scales)
        factories["ort-int8"] = _ort_factory(graph.SerializeToString(), model, cfg)
    factories = {k: v for k, v in factories.items() if k in which}
    return ModelRuntimes(model, cfg, proto.obs_len, proto.pred_len, weights, edge_source, factories, edge,
                         int8_file, net)


def matmul_paths(n: int = 100, k: int = 96, m: int = 256, reps: int = 200) -> list[dict]:
    """The LSTM gate product at n agents: which kernel NumPy would run for int8 x int8 data."""
    from threadpoolctl import threadpool_limits  # optional dep (the dev extra)

    rng = np.random.default_rng(0)
    xq = rng.integers(-127, 128, (n, k)).astype(np.int8)
    wq = rng.integers(-127, 128, (k, m)).astype(np.int8)
    exact = xq.astype(np.int64) @ wq.astype(np.int64)
    cases = {
        "float32 sgemm on int8 values (BLAS)": (xq.astype(np.float32), wq.astype(np.float32)),
        "float32 sgemm, float data (BLAS)": (rng.standard_normal((n, k)).astype(np.float32),
                                             rng.standard_normal((k, m)).astype(np.float32)),
        "int32 np.matmul (no BLAS)": (xq.astype(np.int32), wq.astype(np.int32)),
        "int16 np.matmul (no BLAS, wraps)": (xq.astype(np.int16), wq.astype(np.int16)),
        "float64 dgemm on int8 values (BLAS)": (xq.astype(np.float64), wq.astype(np.float64)),
    }
    rows = []
    with threadpool_limits(limits=1, user_api="blas"):
        for name, (a, b) in cases.items():
            out = a @ b
            ts = []
            for _ in range(reps):
                t0 = time.perf_counter_ns()
                np.matmul(a, b, out=out)
                ts.append(time.perf_counter_ns() - t0)
            us = float(np.median(ts)) / 1e3
            same = bool(np.array_equal(out.astype(np.int64), exact)) if "float data" not in name else None
            rows.append({"path": name, "shape": [n, k, m], "us": us, "gop_s": 2.0 * n * k * m / us / 1e3,
                         "exact": same})
    return rows
