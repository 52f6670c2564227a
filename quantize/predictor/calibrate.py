"""Activation ranges of a float model on its training data (for `--activations int8`).

Sites (`edge.int8_scheme.INT8_SITES`): e = relu(embed(x)), a = relu(pool_embed(grid)),
h = the LSTM hidden state; for the ONNX QDQ graph also the dense grid itself
(`ONNX_SITES`: grid_h = the hidden-state cells, grid_m = the motion-feature
cells, occ = occupancy counts). The float model runs over a fixed, evenly spaced
subset of the split's training windows (agents as in training: entities for
SG-LSTM); each site's scale is a percentile of |activation| / 127.
Deterministic: same checkpoint, same windows, one thread.
"""

from __future__ import annotations

import numpy as np
import torch

from edge.int8_scheme import INT8_SITES, activation_scale
from edge.replay.ethucy import load_split_tables
from training.data.agents import build_agents
from training.data.protocols import WindowSet, get_protocol, sample_windows
from training.predictors.train import WindowBatches

ONNX_SITES = ("grid_h", "grid_m", "occ")


def training_windows(split: str, protocol: str) -> WindowSet:
    """The windows the model was trained on (every window, single pedestrians included)."""
    return sample_windows(load_split_tables(split, "train"), get_protocol(protocol), min_peds=1)


def calibrate(net, model_name: str, ws: WindowSet, n_windows: int, percentile: float) -> tuple[dict, dict]:
    """-> (scales {site: float} of INT8_SITES + ONNX_SITES, calibration record for the file's meta)."""
    chosen = np.unique(np.linspace(0, ws.n_windows - 1, min(n_windows, ws.n_windows)).round().astype(np.int64))
    wb = WindowBatches(ws, build_agents(model_name, ws, net.config))
    values: dict[str, list[np.ndarray]] = {k: [] for k in INT8_SITES + ONNX_SITES}
    cfg = net.config

    def keep(site):
        def hook(_module, _inputs, output):
            out = output[0] if isinstance(output, tuple) else output
            if site in ("e", "a"):
                out = torch.relu(out)
            values[site].append(out.detach().abs().reshape(-1).numpy().astype(np.float64))
        return hook

    def keep_grid(_module, inputs):
        grid = inputs[0].detach()
        if cfg.pooling == "occupancy":
            values["occ"].append(grid.abs().reshape(-1).numpy().astype(np.float64))
            return
        grid = grid.reshape(grid.shape[0], cfg.grid_size * cfg.grid_size, -1)
        values["grid_h"].append(grid[..., :cfg.hidden_dim].abs().reshape(-1).numpy().astype(np.float64))
        if cfg.pool_motion:
            values["grid_m"].append(grid[..., cfg.hidden_dim:].abs().reshape(-1).numpy().astype(np.float64))

    handles = [net.embed.register_forward_hook(keep("e")), net.cell.register_forward_hook(keep("h"))]
    if cfg.pooling != "none":
        handles.append(net.pool_embed.register_forward_hook(keep("a")))
        handles.append(net.pool_embed.register_forward_pre_hook(keep_grid))
    try:
        with torch.no_grad():
            for lo in range(0, chosen.size, 256):
                batch = wb.gather([int(w) for w in chosen[lo:lo + 256]])
                net(batch["obs"], batch["scene"], ws.protocol.pred_len)
    finally:
        for handle in handles:
            handle.remove()
    scales, record = {}, {"windows": int(chosen.size), "percentile": float(percentile), "amax": {}}
    for site in INT8_SITES + ONNX_SITES:
        if not values[site]:  # no pooling: the site does not exist; a unit range keeps the meta uniform
            amax = 1.0
        else:
            v = np.concatenate(values[site])
            amax = float(np.percentile(v, percentile)) if percentile < 100 else float(v.max())
        scales[site] = float(activation_scale(amax))
        record["amax"][site] = amax
    return scales, record
