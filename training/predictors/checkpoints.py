"""Learned predictors for `sgnav eval`: trained checkpoints, run in PyTorch or the edge runtime."""

from __future__ import annotations

import os
from pathlib import Path

from training.data.protocols import Protocol, WindowSet
from training.predictors.edge_eval import load_edge_predictor

CHECKPOINT_ROOT_ENV = "SGNAV_CHECKPOINTS"


def load_trained_predictor(name: str, split: str, protocol: Protocol, runtime: str = "torch", root: Path | None = None):
    if runtime == "edge":  # the int8 model file through the NumPy runtime: no torch
        return load_edge_predictor(name, split, protocol)
    import torch  # optional heavy dep (the train extra)

    from training.predictors.train import CHECKPOINTS, load_checkpoint, predict_windows  # deferred: pulls torch

    torch.set_num_threads(1)
    root = root or Path(os.environ.get(CHECKPOINT_ROOT_ENV, CHECKPOINTS))
    if runtime != "torch":
        raise ValueError(f"unknown runtime {runtime!r}; use torch or edge")
    net, meta = load_checkpoint(name, split, protocol.name, root)
    if (meta["obs_len"], meta["pred_len"]) != (protocol.obs_len, protocol.pred_len):
        raise ValueError(f"checkpoint {name}/{split} was trained for observe {meta['obs_len']} / predict "
                         f"{meta['pred_len']}, not protocol {protocol.name}")

    def predict(ws: WindowSet):
        return predict_windows(net, ws, name)

    return predict
