"""`sgnav quantize parity`: the int8 edge runtime against its fake-quant reference and the float model.

For every (protocol, model, split) with a model file, over the whole test split:
  - max |edge int8 - PyTorch fake-quant reference| of every predicted position (limit 1e-4 m);
  - mean ADE and FDE of the edge int8 runtime vs the float PyTorch checkpoint, and their relative
    difference (limit 1 %).
The edge runtime runs one window at a time through `Int8Predictor.predict` (entities formed by the
runtime); the reference and the float model run batched on `training.data.agents.build_agents`.
Exit status 1 when a limit is exceeded.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from edge.model_file import read_model_file
from edge.paths import MODELS_DIR, model_path
from edge.predict.metrics import displacement_errors
from edge.predict.predictor import Int8Predictor
from edge.replay.ethucy import load_split_tables
from quantize.predictor.convert import LEARNED, PROTOCOLS, SPLITS, parse_list
from training.data.agents import build_agents
from training.data.protocols import get_protocol, sample_windows
from training.predictors.edge_eval import predict_windows_edge

PARITY_LIMIT_M = 1e-4
RELATIVE_LIMIT = 0.01


def reference_predictions(fq, model: str, ws, chunk_windows: int = 64) -> np.ndarray:
    """Fake-quant means for every sample, batched over windows."""
    agents = build_agents(model, ws, fq.cfg)
    a_start = np.concatenate([[0], np.cumsum(np.bincount(agents.scene, minlength=ws.n_windows))])
    pred_agents = np.zeros((agents.obs_m.shape[0], fq.cfg.pred_len, 2))
    for lo in range(0, ws.n_windows, chunk_windows):
        hi = min(ws.n_windows, lo + chunk_windows)
        sl = slice(int(a_start[lo]), int(a_start[hi]))
        pred_agents[sl] = fq.predict_world(agents.obs_m[sl], agents.scene[sl])
    return pred_agents[agents.sample_agent] + agents.sample_offset_m[:, None, :]


def parity_one(model: str, split: str, protocol: str, models_root: Path, checkpoint_root: Path) -> dict:
    import torch  # optional heavy dep (the train extra)

    from quantize.predictor.fake_quant import FakeQuantNet  # deferred: pulls torch
    from training.predictors.train import load_checkpoint, predict_windows  # deferred: pulls torch

    torch.set_num_threads(1)
    path = model_path(model, split, protocol, models_root)
    ws = sample_windows(load_split_tables(split, "test"), get_protocol(protocol))
    t0 = time.perf_counter_ns()
    edge = predict_windows_edge(Int8Predictor.load(path), ws)
    edge_s = (time.perf_counter_ns() - t0) / 1e9
    ref = reference_predictions(FakeQuantNet(read_model_file(path)), model, ws)
    net, _ = load_checkpoint(model, split, protocol, checkpoint_root)
    flt = predict_windows(net, ws, model)
    ade_e, fde_e = displacement_errors(edge, ws.fut_m)
    ade_f, fde_f = displacement_errors(flt, ws.fut_m)
    row = {"protocol": protocol, "model": model, "split": split, "samples": int(ws.n_samples),
           "max_abs_vs_reference_m": float(np.abs(edge - ref).max()) if ws.n_samples else 0.0,
           "max_abs_vs_float_m": float(np.abs(edge - flt).max()) if ws.n_samples else 0.0,
           "ade_int8": float(ade_e.mean()), "fde_int8": float(fde_e.mean()),
           "ade_float": float(ade_f.mean()), "fde_float": float(fde_f.mean()), "edge_seconds": edge_s}
    row["ade_rel"] = abs(row["ade_int8"] - row["ade_float"]) / row["ade_float"]
    row["fde_rel"] = abs(row["fde_int8"] - row["fde_float"]) / row["fde_float"]
    row["ok"] = (row["max_abs_vs_reference_m"] <= PARITY_LIMIT_M and row["ade_rel"] <= RELATIVE_LIMIT
                 and row["fde_rel"] <= RELATIVE_LIMIT)
    return row


def main(argv: list[str] | None = None) -> int:
    from training.predictors.train import CHECKPOINTS  # deferred: pulls torch

    p = argparse.ArgumentParser(prog="sgnav quantize parity", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", default="all")
    p.add_argument("--splits", default="all")
    p.add_argument("--protocols", default="all")
    p.add_argument("--models-dir", type=Path, default=MODELS_DIR)
    p.add_argument("--checkpoints", type=Path, default=CHECKPOINTS)
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    try:
        models = parse_list(args.models, LEARNED, "model")
        splits = parse_list(args.splits, SPLITS, "split")
        protocols = parse_list(args.protocols, PROTOCOLS, "protocol")
    except ValueError as exc:
        print(f"sgnav quantize parity: {exc}", file=sys.stderr)
        return 2
    rows = []
    print(f"{'protocol':8s} {'model':8s} {'split':6s} {'samples':>7s} {'|int8-ref| m':>12s} {'|int8-float| m':>14s} "
          f"{'ADE float':>9s} {'ADE int8':>9s} {'rel':>7s} {'FDE float':>9s} {'FDE int8':>9s} {'rel':>7s}")
    for protocol in protocols:
        for model in models:
            for split in splits:
                if not model_path(model, split, protocol, args.models_dir).is_file():
                    print(f"{protocol:8s} {model:8s} {split:6s} no model file (sgnav quantize)")
                    continue
                r = parity_one(model, split, protocol, args.models_dir, args.checkpoints)
                rows.append(r)
                print(f"{protocol:8s} {model:8s} {split:6s} {r['samples']:7d} {r['max_abs_vs_reference_m']:12.2e} "
                      f"{r['max_abs_vs_float_m']:14.2e} {r['ade_float']:9.4f} {r['ade_int8']:9.4f} "
                      f"{100 * r['ade_rel']:6.3f}% {r['fde_float']:9.4f} {r['fde_int8']:9.4f} "
                      f"{100 * r['fde_rel']:6.3f}%" + ("" if r["ok"] else "  FAIL"), flush=True)
    ok = all(r["ok"] for r in rows)
    if rows:
        print(f"max |int8 - reference| {max(r['max_abs_vs_reference_m'] for r in rows):.2e} m (limit "
              f"{PARITY_LIMIT_M:g}); max relative ADE {100 * max(r['ade_rel'] for r in rows):.3f} %, FDE "
              f"{100 * max(r['fde_rel'] for r in rows):.3f} % (limit {100 * RELATIVE_LIMIT:g} %): "
              + ("PASS" if ok else "FAIL"))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"rows": rows, "limits": {"parity_m": PARITY_LIMIT_M,
                                                                  "relative": RELATIVE_LIMIT}, "ok": ok},
                                        indent=2) + "\n")
    return 0 if ok else 1
