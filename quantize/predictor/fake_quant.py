"""PyTorch fake-quant reference of an edge model file, for parity tests only.

It mirrors `edge.int8_scheme` (dequantised weights scale * Wq; in int8 mode
each site's activation rounded to its int8 grid and back) on the network of
`training.models.backbone`, written the PyTorch way: all ordered pairs of a
scene (`scene_pairs`), the dense (n, cells, H + 5) social grid built with
`index_add_`, then one `pool_embed` product. It shares no code with the NumPy
runtime beyond the file, so agreement tests the runtime's sparse grid, its
re-ordered and folded weights and its frame handling. Geometry is float64 here
as there (which cell a neighbour falls into must not depend on rounding); the
network runs in float32.
"""

from __future__ import annotations

import numpy as np
import torch

from edge.int8_scheme import QMAX, dequantize_weight, inverse_scale
from edge.model_file import ModelFile
from edge.predict.config import MOTION_FEATURES, NetConfig
from training.models.backbone import scene_pairs


class FakeQuantNet(torch.nn.Module):
    def __init__(self, mf: ModelFile):
        super().__init__()
        self.cfg = cfg = NetConfig.from_dict(mf.meta["backbone"], mf.path)
        self.activations = mf.meta["quant"]["activations"]
        scales = mf.meta["quant"]["activation_scales"]
        self.site = {k: (torch.tensor(float(np.float32(v))), torch.tensor(float(inverse_scale(np.float32(v)))))
                     for k, v in scales.items()}
        t = mf.tensors

        def deq(prefix: str) -> torch.Tensor:
            if prefix.startswith("lstm."):
                return torch.from_numpy(dequantize_weight(t[f"{prefix}_q"], t[f"{prefix}_scale"]))
            return torch.from_numpy(dequantize_weight(t[f"{prefix}.weight_q"], t[f"{prefix}.weight_scale"]))

        A, H, C = cfg.pool_embed_dim, cfg.hidden_dim, cfg.n_cells
        self.w_embed, self.b_embed = deq("embed"), torch.from_numpy(t["embed.bias"].copy())
        if cfg.pooling == "social":
            parts = [deq("pool.hidden").reshape(A, C, H)]
            if cfg.pool_motion:
                parts.append(deq("pool.motion").reshape(A, C, MOTION_FEATURES))
            self.w_pool = torch.cat(parts, dim=2).reshape(A, -1)  # (A, C * F): the torch pool_embed layout
        elif cfg.pooling == "occupancy":
            self.w_pool = deq("pool.occupancy")
        if cfg.pooling != "none":
            self.b_pool = torch.from_numpy(t["pool.bias"].copy())
        self.w_ih, self.w_hh = deq("lstm.w_ih"), deq("lstm.w_hh")
        self.b_lstm = torch.from_numpy(t["lstm.bias"].copy())
        self.w_head, self.b_head = deq("head"), torch.from_numpy(t["head.bias"].copy())

    def fq(self, x: torch.Tensor, site: str) -> torch.Tensor:
        """The int8 grid of one site (identity with float activations)."""
        if self.activations != "int8":
            return x
        s, inv = self.site[site]
        return torch.clamp(torch.round(x * inv), -QMAX, QMAX) * s

    @staticmethod
    def rotations(obs: torch.Tensor, min_disp_m: float) -> torch.Tensor:
        last = obs[:, -1] - obs[:, -2]
        whole = obs[:, -1] - obs[:, 0]
        use_last = torch.sqrt(last[:, 0] * last[:, 0] + last[:, 1] * last[:, 1]) >= min_disp_m
        d = torch.where(use_last[:, None], last, whole)
        norm = torch.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1])
        ok = norm >= min_disp_m
        safe = torch.clamp(norm, min=1e-9)
        cos = torch.where(ok, d[:, 0] / safe, torch.ones_like(norm))
        sin = torch.where(ok, d[:, 1] / safe, torch.zeros_like(norm))
        return torch.stack([torch.stack([cos, sin], -1), torch.stack([-sin, cos], -1)], dim=1)

    def grid(self, h, pos, vel, rot, pi, pj):
        """Dense grid of every agent at one step: (n, cells) counts or (n, cells * (H + 5)) social."""
        cfg = self.cfg
        n, C = pos.shape[0], cfg.n_cells
        off = pos[pj] - pos[pi]  # (P, 2) float64
        r = rot[pi]
        lx = r[:, 0, 0] * off[:, 0] + r[:, 0, 1] * off[:, 1]
        ly = r[:, 1, 0] * off[:, 0] + r[:, 1, 1] * off[:, 1]
        half = cfg.grid_size / 2.0
        bx, by = torch.floor(lx / cfg.cell_m + half), torch.floor(ly / cfg.cell_m + half)
        inside = (bx >= 0) & (bx < cfg.grid_size) & (by >= 0) & (by < cfg.grid_size)
        cell = (bx * cfg.grid_size + by).long()[inside]
        pi_in, pj_in, r_in = pi[inside], pj[inside], r[inside]
        index = pi_in * C + cell
        if cfg.pooling == "occupancy":
            grid = torch.zeros(n * C, dtype=torch.float64)
            grid.index_add_(0, index, torch.ones(index.shape[0], dtype=torch.float64))
            return grid.view(n, C).float()
        grid_h = torch.zeros(n * C, cfg.hidden_dim)
        grid_h.index_add_(0, index, self.fq(h, "h")[pj_in])
        parts = [grid_h.view(n, C, -1)]
        if cfg.pool_motion:
            v = vel[pj_in]
            feats = torch.stack([lx[inside] / cfg.cell_m, ly[inside] / cfg.cell_m,
                                 (r_in[:, 0, 0] * v[:, 0] + r_in[:, 0, 1] * v[:, 1]) / cfg.disp_scale_m,
                                 (r_in[:, 1, 0] * v[:, 0] + r_in[:, 1, 1] * v[:, 1]) / cfg.disp_scale_m,
                                 torch.ones_like(lx[inside])], dim=-1)
            grid_m = torch.zeros(n * C, MOTION_FEATURES, dtype=torch.float64)
            grid_m.index_add_(0, index, feats)
            parts.append(grid_m.view(n, C, -1).float())
        return torch.cat(parts, dim=2).reshape(n, -1)

    @torch.no_grad()
    def forward(self, obs_m, scene) -> dict[str, torch.Tensor]:
        """obs_m (n, T, 2) float64 world positions, scene (n,) long.

        Returns float64 mu (n, L, 2), sigma (n, L, 2), rho (n, L) in each agent's frame, and rot (n, 2, 2).
        """
        cfg = self.cfg
        obs = torch.as_tensor(obs_m, dtype=torch.float64)
        scene = torch.as_tensor(scene, dtype=torch.long)
        n, T, _ = obs.shape
        H, L = cfg.hidden_dim, cfg.pred_len
        rot = self.rotations(obs, cfg.min_heading_disp_m)
        disp = obs[:, 1:] - obs[:, :-1]  # (n, T-1, 2)
        dl = torch.stack([rot[:, None, 0, 0] * disp[..., 0] + rot[:, None, 0, 1] * disp[..., 1],
                          rot[:, None, 1, 0] * disp[..., 0] + rot[:, None, 1, 1] * disp[..., 1]], -1)
        dl = dl / cfg.disp_scale_m
        x = dl.float()
        pi, pj = scene_pairs(scene)
        h = torch.zeros(n, H)
        c = torch.zeros(n, H)
        for t in range(T - 1):
            e = self.fq(torch.relu(x[:, t] @ self.w_embed.T + self.b_embed), "e")
            inp = [e]
            if cfg.pooling != "none":
                g = self.grid(h, obs[:, t + 1], disp[:, t], rot, pi, pj)
                inp.append(self.fq(torch.relu(g @ self.w_pool.T + self.b_pool), "a"))
            gates = torch.cat(inp, -1) @ self.w_ih.T + self.fq(h, "h") @ self.w_hh.T + self.b_lstm
            i, f, gg, o = gates.chunk(4, dim=1)
            c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(gg)
            h = torch.sigmoid(o) * torch.tanh(c)
        out = (self.fq(h, "h") @ self.w_head.T + self.b_head).view(n, L, 5).double()
        base = dl[:, -1] if cfg.residual_cv else torch.zeros(n, 2, dtype=torch.float64)
        k = torch.arange(1, L + 1, dtype=torch.float64)[None, :, None]
        mu = (k * base[:, None, :] + out[..., :2]) * cfg.disp_scale_m
        sigma = torch.exp(torch.clamp(out[..., 2:4], -6.0, 6.0)) * cfg.disp_scale_m
        rho = torch.tanh(out[..., 4]) * 0.95
        return {"mu": mu, "sigma": sigma, "rho": rho, "rot": rot}

    def predict_world(self, obs_m, scene) -> np.ndarray:
        """(n, L, 2) float64 world-frame means."""
        res = self.forward(obs_m, scene)
        last = torch.as_tensor(obs_m, dtype=torch.float64)[:, -1]
        return (last[:, None, :] + torch.einsum("nba,ntb->nta", res["rot"], res["mu"])).numpy()
