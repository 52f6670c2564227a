"""The shared LSTM backbone with optional grid pooling and a bivariate-Gaussian head.

Every agent (a pedestrian, or for SG-LSTM a group entity) is processed in its
own frame: origin at its last observed position, +x along its last observed
heading. Inputs are per-step displacements in that frame divided by
`disp_scale_m`. The head predicts, per future step, a displacement residual
over constant velocity plus the standard deviations and correlation of the
*position* at that step (bivariate Gaussian); the deterministic prediction is
the mean.

Per LSTM step t, for agent i:
    e_i  = relu(W_e x_i + b_e)                           x_i: (2,) normalised displacement
    g_i  = pooled neighbour grid of i (see below)
    a_i  = relu(W_a g_i + b_a)                           (only with pooling)
    h_i, c_i = LSTMCell([e_i, a_i], (h_i, c_i))
    out_i = W_o h_i + b_o                                (5,): dmu_x, dmu_y, log_sx, log_sy, rho_raw
Grid: grid_size x grid_size cells of cell_m metres centred on i, in i's frame;
neighbours j of the same scene fall into one cell by their offset at step t.
occupancy: g_i[c] = number of neighbours in cell c.
social:    g_i[c, :] = sum of neighbours' h_j from the previous step (Social-LSTM).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import torch
from torch import nn

POOLINGS = ("none", "occupancy", "social")


@dataclass(frozen=True)
class BackboneConfig:
    pooling: str = "social"
    embed_dim: int = 32
    hidden_dim: int = 64
    pool_embed_dim: int = 32
    grid_size: int = 4
    cell_m: float = 1.5
    disp_scale_m: float = 0.4
    residual_cv: bool = True
    min_heading_disp_m: float = 0.05  # below this the last step gives no heading; use the whole window
    pool_motion: bool = True  # social grid cells also sum neighbours' relative position and velocity
    decoder: str = "direct"  # "direct": one head for all future steps; "rollout": LSTM fed its own predictions
    pred_len: int = 12  # used by the direct decoder only
    # SG-LSTM entity formation at the last observed step (edge.grouping.linking.link_groups)
    group_link_m: float = 2.5
    group_link_dv_mps: float = 0.15  # detected labels only (annotated link by distance); training sets it per protocol

    def __post_init__(self):
        if self.pooling not in POOLINGS:
            raise ValueError(f"pooling must be one of {POOLINGS}, got {self.pooling!r}")
        for name in ("embed_dim", "hidden_dim", "pool_embed_dim", "grid_size"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"{name} must be a positive integer")
        if self.decoder not in ("rollout", "direct"):
            raise ValueError(f"decoder must be 'rollout' or 'direct', got {self.decoder!r}")
        if not (self.cell_m > 0 and self.disp_scale_m > 0):
            raise ValueError("cell_m and disp_scale_m must be positive")

    def replace(self, **kw) -> BackboneConfig:
        return dataclasses.replace(self, **kw)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> BackboneConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown backbone config keys: {', '.join(sorted(unknown))}")
        return cls(**d)

    @property
    def n_cells(self) -> int:
        return self.grid_size * self.grid_size


def heading_frames(obs: torch.Tensor, min_disp_m: float) -> torch.Tensor:
    """(n, obs_len, 2) observed positions -> (n, 2, 2) rotations world -> agent frame.

    The heading is the last observed displacement; when that is shorter than
    `min_disp_m` the whole observed displacement is used; when both are, identity.
    """
    last = obs[:, -1] - obs[:, -2]
    whole = obs[:, -1] - obs[:, 0]
    use_last = last.norm(dim=-1, keepdim=True) >= min_disp_m
    d = torch.where(use_last, last, whole)
    norm = d.norm(dim=-1, keepdim=True)
    ok = norm >= min_disp_m
    cos = torch.where(ok, d[:, :1] / norm.clamp_min(1e-9), torch.ones_like(norm))
    sin = torch.where(ok, d[:, 1:] / norm.clamp_min(1e-9), torch.zeros_like(norm))
    # rows: local_x = ( cos, sin) . v ; local_y = (-sin, cos) . v
    return torch.stack([torch.cat([cos, sin], -1), torch.cat([-sin, cos], -1)], dim=1)


def scene_pairs(scene: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """All ordered pairs (i, j), i != j, of agents in the same scene. scene: (n,) long."""
    n = scene.shape[0]
    if n == 0:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty
    order = torch.argsort(scene, stable=True)
    s_sorted = scene[order]
    _, counts = torch.unique_consecutive(s_sorted, return_counts=True)
    ii, jj = [], []
    start = 0
    for c in counts.tolist():
        if c > 1:
            idx = order[start : start + c]
            a = idx.repeat_interleave(c)
            b = idx.repeat(c)
            keep = a != b
            ii.append(a[keep])
            jj.append(b[keep])
        start += c
    if not ii:
        empty = torch.zeros(0, dtype=torch.long)
        return empty, empty
    return torch.cat(ii), torch.cat(jj)


def grid_cells(pos: torch.Tensor, rot: torch.Tensor, pi: torch.Tensor, pj: torch.Tensor,
               grid_size: int, cell_m: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Cell of neighbour j in i's grid for every pair.

    Returns cell (P,) long, inside (P,) bool, and the offset of j in i's frame (P, 2) metres.

    pos: (n, 2) world positions at this step; rot: (n, 2, 2) world -> agent frame.
    Cells are numbered row-major over (local x bin, local y bin), bins from -G/2 to G/2 cells.
    Many steps at once: pos (n, T, 2) gives cell and inside (P, T) and offsets (P, T, 2).
    """
    off = pos[pj] - pos[pi]  # (P, [T,] 2)
    local = torch.einsum("pab,p...b->p...a", rot[pi], off)
    half = grid_size / 2.0
    bx = torch.floor(local[..., 0] / cell_m + half)
    by = torch.floor(local[..., 1] / cell_m + half)
    inside = (bx >= 0) & (bx < grid_size) & (by >= 0) & (by < grid_size)
    cell = (bx.clamp(0, grid_size - 1) * grid_size + by.clamp(0, grid_size - 1)).long()
    return cell, inside, local


@dataclass(frozen=True)
class PoolPlan:
    """What T steps of grid pooling need that does not depend on the hidden state, computed in one pass.

    Per step t, the pairs inside i's grid in pair order: neighbour pj[t], flat grid row index[t]
    (i * n_cells + cell) and, for social pooling with pool_motion, motion[t] (rel x, rel y, rel vx,
    rel vy, 1). The same terms in the same order as masking the pairs step by step, so the sums
    and their gradients are bit-identical to that.
    """

    n: int
    pj: tuple[torch.Tensor, ...]
    index: tuple[torch.Tensor, ...]
    motion: tuple[torch.Tensor, ...] | None


class TrajectoryLSTM(nn.Module):
    def __init__(self, config: BackboneConfig):
        super().__init__()
        self.config = config
        c = config
        self.embed = nn.Linear(2, c.embed_dim)
        in_dim = c.embed_dim
        if c.pooling == "occupancy":
            self.pool_embed = nn.Linear(c.n_cells, c.pool_embed_dim)
            in_dim += c.pool_embed_dim
        elif c.pooling == "social":
            self.pool_embed = nn.Linear(c.n_cells * self.cell_features, c.pool_embed_dim)
            in_dim += c.pool_embed_dim
        self.cell = nn.LSTMCell(in_dim, c.hidden_dim)
        self.head = nn.Linear(c.hidden_dim, 5 * (c.pred_len if c.decoder == "direct" else 1))
        with torch.no_grad():  # start near constant velocity with moderate sigma
            self.head.weight.mul_(0.1)
            self.head.bias.zero_()

    @property
    def cell_features(self) -> int:
        """Features per social cell: hidden sum, plus (rel x, rel y, rel vx, rel vy, count) with pool_motion."""
        return self.config.hidden_dim + (5 if self.config.pool_motion else 0)

    def pool_plan(self, pos: torch.Tensor, rot: torch.Tensor, pi: torch.Tensor | None, pj: torch.Tensor | None,
                  vel: torch.Tensor | None) -> PoolPlan | None:
        """The plan of T steps (None without pooling: no pairs). pos, vel: (n, T, 2) world positions and this
        step's world displacements."""
        if pi is None:
            return None
        c = self.config
        n = pos.shape[0]
        cell, inside, local = grid_cells(pos, rot, pi, pj, c.grid_size, c.cell_m)  # (P, T), (P, T, 2)
        inside_t = inside.T.contiguous()  # (T, P): nonzero walks step-major, pairs in order
        kept = inside_t.reshape(-1).nonzero()[:, 0]
        n_pairs = max(pi.shape[0], 1)
        step, pair = kept // n_pairs, kept % n_pairs
        counts = inside_t.sum(1).tolist()
        index = (pi[pair] * c.n_cells + cell.T.reshape(-1)[kept]).split(counts)
        pj_kept = pj[pair]
        motion = None
        if c.pooling == "social" and c.pool_motion:
            rel_pos = local.transpose(0, 1).reshape(-1, 2)[kept] / c.cell_m
            # gather the kept pairs' velocities before rotating them (gradients then sum as masking would)
            vel_kept = vel.transpose(0, 1).reshape(-1, 2)[step * n + pj_kept]
            rel_vel = torch.einsum("pab,pb->pa", rot[pi[pair]], vel_kept) / c.disp_scale_m
            motion = torch.cat([rel_pos, rel_vel, torch.ones_like(rel_pos[:, :1])], dim=-1).split(counts)
        return PoolPlan(n, pj_kept.split(counts), index, motion)

    def pool_grid(self, h: torch.Tensor, pos: torch.Tensor, rot: torch.Tensor,
                  pi: torch.Tensor, pj: torch.Tensor, vel: torch.Tensor | None) -> torch.Tensor:
        """The grid each agent pools at one step: (n, n_cells) counts (occupancy) or (n, n_cells, cell_features)."""
        plan = self.pool_plan(pos[:, None], rot, pi, pj, None if vel is None else vel[:, None])
        return self._grid(h, plan, 0)

    def _grid(self, h: torch.Tensor, plan: PoolPlan, t: int) -> torch.Tensor:
        c = self.config
        n, index = plan.n, plan.index[t]
        if c.pooling == "occupancy":
            grid = torch.zeros(n * c.n_cells, dtype=h.dtype)
            grid.index_add_(0, index, torch.ones(index.shape[0], dtype=h.dtype))
            return grid.view(n, c.n_cells)
        feats = h[plan.pj[t]]
        if plan.motion is not None:
            feats = torch.cat([feats, plan.motion[t]], dim=-1)
        grid = torch.zeros(n * c.n_cells, self.cell_features, dtype=h.dtype)
        grid.index_add_(0, index, feats)
        return grid.view(n, c.n_cells, self.cell_features)

    def _step(self, x, h, cstate, plan: PoolPlan | None, t: int):
        """x: (n, 2) own normalised displacement in own frame; plan: pooling of this step (t of the plan)."""
        e = torch.relu(self.embed(x))
        if plan is not None:
            grid = self._grid(h, plan, t)
            e = torch.cat([e, torch.relu(self.pool_embed(grid.reshape(h.shape[0], -1)))], dim=-1)
        return self.cell(e, (h, cstate))

    def forward(self, obs: torch.Tensor, scene: torch.Tensor, pred_len: int) -> dict[str, torch.Tensor]:
        """obs: (n, obs_len, 2) world positions; scene: (n,) which agents see each other.

        Returns, in each agent's own frame and metres relative to its last observed position:
          mu (n, pred_len, 2), sigma (n, pred_len, 2), rho (n, pred_len); and in the world frame
          pred (n, pred_len, 2); plus rot (n, 2, 2).
        """
        c = self.config
        n, obs_len, _ = obs.shape
        if obs_len < 2:
            raise ValueError("need at least 2 observed positions")
        rot = heading_frames(obs, c.min_heading_disp_m)  # (n, 2, 2)
        pi, pj = scene_pairs(scene) if c.pooling != "none" else (None, None)
        disp = obs[:, 1:] - obs[:, :-1]  # (n, obs_len-1, 2) world
        disp_local = torch.einsum("nab,ntb->nta", rot, disp) / c.disp_scale_m
        plan = self.pool_plan(obs[:, 1:], rot, pi, pj, disp)
        h = obs.new_zeros(n, c.hidden_dim)
        cs = obs.new_zeros(n, c.hidden_dim)
        for t in range(obs_len - 1):
            h, cs = self._step(disp_local[:, t], h, cs, plan, t)
        base = disp_local[:, -1] if c.residual_cv else torch.zeros_like(disp_local[:, -1])
        if c.decoder == "direct":
            return self._direct(h, base, obs[:, -1], rot, pred_len)
        pos_world = obs[:, -1]
        rel = obs.new_zeros(n, 2)
        mus, sigmas, rhos, preds = [], [], [], []
        for k in range(pred_len):
            out = self.head(h)
            step_local = base + out[:, :2]  # normalised displacement
            rel = rel + step_local * c.disp_scale_m
            mus.append(rel)
            sigmas.append(torch.exp(out[:, 2:4].clamp(-6.0, 6.0)) * c.disp_scale_m)
            rhos.append(torch.tanh(out[:, 4]) * 0.95)
            step_world = torch.einsum("nba,nb->na", rot, step_local * c.disp_scale_m)  # rot^T
            pos_world = pos_world + step_world
            preds.append(pos_world)
            if k + 1 < pred_len:
                plan = self.pool_plan(pos_world[:, None], rot, pi, pj, step_world[:, None])
                h, cs = self._step(step_local, h, cs, plan, 0)
        return {
            "mu": torch.stack(mus, 1),
            "sigma": torch.stack(sigmas, 1),
            "rho": torch.stack(rhos, 1),
            "pred": torch.stack(preds, 1),
            "rot": rot,
        }

    def _direct(self, h, base, last_world, rot, pred_len):
        """All future steps from the last encoder state: position k = k * base + residual_k."""
        c = self.config
        if pred_len != c.pred_len:
            raise ValueError(f"this model predicts {c.pred_len} steps, asked for {pred_len}")
        out = self.head(h).view(h.shape[0], pred_len, 5)
        k = torch.arange(1, pred_len + 1, dtype=h.dtype)[None, :, None]
        mu = (k * base[:, None, :] + out[..., :2]) * c.disp_scale_m  # (n, pred_len, 2) local metres
        sigma = torch.exp(out[..., 2:4].clamp(-6.0, 6.0)) * c.disp_scale_m
        rho = torch.tanh(out[..., 4]) * 0.95
        pred = last_world[:, None, :] + torch.einsum("nba,ntb->nta", rot, mu)
        return {"mu": mu, "sigma": sigma, "rho": rho, "pred": pred, "rot": rot}


def bivariate_nll(target: torch.Tensor, mu: torch.Tensor, sigma: torch.Tensor, rho: torch.Tensor) -> torch.Tensor:
    """Negative log-likelihood per point of a bivariate Gaussian. target, mu, sigma: (..., 2); rho: (...)."""
    d = (target - mu) / sigma
    one_m = 1.0 - rho * rho
    z = d[..., 0] ** 2 + d[..., 1] ** 2 - 2.0 * rho * d[..., 0] * d[..., 1]
    return (math.log(2.0 * math.pi) + torch.log(sigma[..., 0]) + torch.log(sigma[..., 1])
            + 0.5 * torch.log(one_m) + z / (2.0 * one_m))
