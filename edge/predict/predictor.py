"""The edge predictor: an int8 model file run with NumPy alone, one whole scene per call.

    p = Int8Predictor.load("models/standard/sg-lstm_eth.sgm")
    mean_m, sigma_m, rho = p.predict(obs_m, labels, dt_s=0.4)
    # obs_m (n, obs_len, 2) odometry-frame positions, oldest first; labels (n,) group labels or None
    # mean_m (n, pred_len, 2) world positions 1..pred_len steps after the last observation
    # sigma_m (n, pred_len, 2) per world axis, rho (n, pred_len): the bivariate Gaussian of each position

It serves every learned model of `training.models` (lstm, o-lstm, s-lstm,
sg-lstm: one class, the file says which). SG-LSTM forms its entities here, as
training does (`edge.grouping.linking.link_groups` at the last observed step with
velocity coherence; entity track = members' centroid; each member = the
entity's prediction + its offset from the centroid at the last observed step).

How a prediction runs (float activations, the shipped mode):
  - geometry in float64: heading frames, normalised displacements, and the
    sparse social grid for all encoder steps at once (`edge.predict.grid`);
  - activations are kept transposed, one column per agent, so every gate and
    state slice is one contiguous block;
  - everything that does not depend on the recurrent state is computed before
    the loop in one (batched) matrix product each: the input embedding and its
    LSTM contribution for every step, the occupancy grid's embedding, the
    social grid's motion-feature term (per-cell sums by one bincount);
  - per LSTM step, for all agents at once: P = h^T W_pool_h, (n, cells * A),
    i.e. every agent's contribution to every cell it could occupy; each agent
    then sums the rows of its in-range (neighbour, cell) pairs (one padded
    gather + sum; the grid is mostly empty, so this replaces the dense
    n x cells*(H+5) grid and its product) and adds the precomputed motion term;
    then one product W [a; h] for all four gates; sigmoid as
    0.5 tanh(x / 2) + 0.5 with the halving folded into the weights, so one
    tanh covers every gate;
  - the head, the constant-velocity residual and the frame change back to the
    world in float64.
Weights are dequantised once at load (scale * Wq, exactly the reference's
values); every product is a float32 BLAS sgemm (float32 activations times
int8-valued weights; integer np.matmul has no BLAS and is ~50x slower).
Buffers are allocated at load for `max_agents` and grown (doubled) when a
scene is larger.

int8 activations (files written with `--activations int8`) quantise e, a and h
per tensor and multiply integer-valued float32 arrays (exact, K*127^2 < 2^24),
then rescale per output channel: the one definition in `edge.int8_scheme`.

Bad input is refused with a ValueError naming the problem (never a NaN out):
non-finite or wrong-shaped positions, |position| > MAX_ABS_POSITION_M, labels
of the wrong shape. The outputs are checked finite before they are returned.
"""

from __future__ import annotations

import math
import os

import numpy as np

from edge.grouping.linking import link_roots, number_by_first
from edge.int8_scheme import MAX_EXACT_K, dequantize_weight, inverse_scale, quantize_activation
from edge.model_file import ModelFile, ModelFileError, decode_model_bytes, read_model_bytes
from edge.predict.config import (
    ENTITY_MODELS,
    LAYOUT,
    LAYOUT_VERSION,
    MODEL_POOLING,
    MOTION_FEATURES,
    NetConfig,
    check_meta_types,
    check_quant_meta,
    file_schema,
)
from edge.predict.grid import GridPairs, grid_pairs, heading_rotations

MAX_ABS_POSITION_M = 1.0e5  # odometry frames are metres from the start; beyond this float32 offsets lose cm
DT_RATIO_RANGE = (0.5, 2.0)  # accepted observation step relative to the model's training step
DEFAULT_MAX_AGENTS = 256
RHO_LIMIT = 0.95


class Int8Predictor:
    """One learned edge predictor (see the module docstring)."""

    def __init__(self, model_file: ModelFile, max_agents: int = DEFAULT_MAX_AGENTS):
        """From a decoded file; its meta is checked here, its tensor set by `load` / `from_bytes`."""
        where = model_file.path
        meta = model_file.meta
        check_meta_types(meta, where)
        if meta["layout"] != LAYOUT or meta["layout_version"] != LAYOUT_VERSION:
            raise ModelFileError(f"{where}: meta layout is {meta['layout']!r} v{meta['layout_version']}, this "
                                 f"runtime reads {LAYOUT!r} v{LAYOUT_VERSION}")
        cfg = NetConfig.from_dict(meta["backbone"], where)
        if meta["model"] not in MODEL_POOLING or MODEL_POOLING[meta["model"]] != cfg.pooling:
            raise ModelFileError(f"{where}: meta model is {meta['model']!r} with pooling {cfg.pooling!r}; "
                                 f"known models: {MODEL_POOLING}")
        if not (2 <= meta["obs_len"] <= 64) or meta["pred_len"] != cfg.pred_len:
            raise ModelFileError(f"{where}: meta obs_len {meta['obs_len']} must be in [2, 64] and pred_len "
                                 f"{meta['pred_len']} must equal backbone.pred_len {cfg.pred_len}")
        if not (math.isfinite(meta["dt_s"]) and 0 < meta["dt_s"] <= 10):
            raise ModelFileError(f"{where}: meta dt_s is {meta['dt_s']!r}, expected a step in (0, 10] s")
        if meta["input_norm"]["disp_scale_m"] != cfg.disp_scale_m:
            raise ModelFileError(f"{where}: meta input_norm.disp_scale_m {meta['input_norm']['disp_scale_m']} "
                                 f"differs from backbone.disp_scale_m {cfg.disp_scale_m}")
        self.activations, act_scales = check_quant_meta(meta["quant"], where)
        self.config = cfg
        self.name = str(meta["model"])
        self.obs_len = int(meta["obs_len"])
        self.pred_len = int(meta["pred_len"])
        self.dt_s = float(meta["dt_s"])
        self.meta = meta
        self.sha256 = model_file.sha256
        self.path = where
        self.uses_entities = self.name in ENTITY_MODELS
        self._prepare_weights(model_file.tensors, act_scales, where)
        self._max_agents = 0
        self._allocate(max(1, int(max_agents)))

    @classmethod
    def load(cls, path: str | os.PathLike, max_agents: int = DEFAULT_MAX_AGENTS) -> Int8Predictor:
        """Read, validate (format, meta, exact tensor set and shapes) and prepare a model file."""
        return cls.from_bytes(read_model_bytes(path), where=os.fspath(path), max_agents=max_agents)

    @classmethod
    def from_bytes(cls, blob: bytes, where: str = "<bytes>", max_agents: int = DEFAULT_MAX_AGENTS) -> Int8Predictor:
        """Validate a model file's bytes: the format, then the meta keys and types, then the exact tensor
        set and shapes that the meta's backbone implies; every refusal is a ModelFileError."""
        head = decode_model_bytes(blob, where=where, expect=None)
        check_meta_types(head.meta, where)
        cfg = NetConfig.from_dict(head.meta["backbone"], where)
        return cls(decode_model_bytes(blob, where=where, expect=file_schema(cfg)), max_agents=max_agents)

    # ------------------------------------------------------------------ setup

    def _prepare_weights(self, t: dict[str, np.ndarray], act_scales: dict[str, float], where: str) -> None:
        """Weights as left factors W (out, in) of column-major activations X^T (in, n)."""
        cfg = self.config
        E, A, H, C, L = cfg.embed_dim, cfg.pool_embed_dim, cfg.hidden_dim, cfg.n_cells, cfg.pred_len
        int8 = self.activations == "int8"
        if int8 and max(E, A, H) > MAX_EXACT_K:  # the K of every int8 x int8 product
            raise ModelFileError(f"{where}: a matrix with K = {max(E, A, H)} > {MAX_EXACT_K} cannot run with int8 "
                                 "activations exactly in float32; re-export with --activations float32")
        # gate rows reordered from torch (i, f, g, o) to (i, f, o, g); i, f, o halved for the tanh form
        order = np.concatenate([np.arange(0, 2 * H), np.arange(3 * H, 4 * H), np.arange(2 * H, 3 * H)])
        half = np.concatenate([np.full(3 * H, 0.5, np.float32), np.ones(H, np.float32)])[:, None]  # (4H, 1)

        def deq(name: str) -> np.ndarray:  # (out, in) float32, scale * Wq
            if name.startswith("lstm."):
                return dequantize_weight(t[f"{name}_q"], t[f"{name}_scale"])
            return dequantize_weight(t[f"{name}.weight_q"], t[f"{name}.weight_scale"])

        def ints(name: str) -> np.ndarray:  # (out, in) float32 holding the int8 values
            return t[name].astype(np.float32)

        def col(v: np.ndarray) -> np.ndarray:  # (k,) -> (k, 1) float32
            return np.ascontiguousarray(np.asarray(v, np.float32)[:, None])

        self.w_embed = deq("embed")  # (E, 2)
        self.b_embed = col(t["embed.bias"])  # (E, 1)
        self.b_lstm = (col(t["lstm.bias"][order]) * half).astype(np.float32)  # (4H, 1)
        self.b_head = col(t["head.bias"])  # (5L, 1)
        if not int8:
            w_ih = (deq("lstm.w_ih")[order] * half).astype(np.float32)  # (4H, E [+ A])
            w_hh = (deq("lstm.w_hh")[order] * half).astype(np.float32)  # (4H, H)
            self.w_ie = np.ascontiguousarray(w_ih[:, :E])  # (4H, E)
            self.w_ah = np.ascontiguousarray(np.concatenate([w_ih[:, E:], w_hh], axis=1))  # (4H, A + H)
            self.w_head = deq("head")  # (5L, H)
        else:
            s_e, s_a, s_h = (np.float32(act_scales[k]) for k in ("e", "a", "h"))
            self.inv_e, self.inv_a, self.inv_h = inverse_scale(s_e), inverse_scale(s_a), inverse_scale(s_h)
            ih_q = ints("lstm.w_ih_q")[order]  # (4H, E [+ A])
            ih_s = col(t["lstm.w_ih_scale"][order])  # (4H, 1)
            self.wq_ie = np.ascontiguousarray(ih_q[:, :E])  # (4H, E)
            self.r_ie = (s_e * ih_s * half).astype(np.float32)  # (4H, 1) rescale after the integer product
            self.wq_ia = np.ascontiguousarray(ih_q[:, E:])  # (4H, A)
            self.r_ia = (s_a * ih_s * half).astype(np.float32)
            self.wq_hh = np.ascontiguousarray(ints("lstm.w_hh_q")[order])  # (4H, H)
            self.r_hh = (s_h * col(t["lstm.w_hh_scale"][order]) * half).astype(np.float32)
            self.wq_head = ints("head.weight_q")  # (5L, H)
            self.r_head = (s_h * col(t["head.weight_scale"])).astype(np.float32)  # (5L, 1)
        if cfg.pooling == "social":
            # (A, C*H) -> (H, C*A): P = h @ w_pool_h holds, per neighbour j and cell c, its term P[j, c, :]
            if int8:
                wh = ints("pool.hidden.weight_q")
                self.r_pool = (s_h * t["pool.hidden.weight_scale"]).astype(np.float32)  # (A,)
            else:
                wh = deq("pool.hidden")
            self.w_pool_h = np.ascontiguousarray(wh.reshape(A, C, H).transpose(2, 1, 0).reshape(H, C * A))
            self.w_pool_m = deq("pool.motion") if cfg.pool_motion else None  # (A, C*5)
        elif cfg.pooling == "occupancy":
            self.w_occ = deq("pool.occupancy")  # (A, C)
        if cfg.pooling != "none":
            self.b_pool = col(t["pool.bias"])  # (A, 1)
        self._steps = np.arange(1, L + 1, dtype=np.float64)[None, :, None]  # (1, L, 1)

    def _allocate(self, max_agents: int) -> None:
        """Run-state buffers for up to `max_agents` agents, allocated once (llama2.c style).

        Activations are kept transposed, one column per agent, so that every gate and state
        slice is one contiguous block; each call takes contiguous views of the first n columns.
        """
        cfg = self.config
        A, H, C, L = cfg.pool_embed_dim, cfg.hidden_dim, cfg.n_cells, cfg.pred_len
        T1 = self.obs_len - 1
        a_dim = A if cfg.pooling != "none" else 0
        m = max_agents
        self._buf = {
            "ah": np.zeros((a_dim + H) * m, np.float32),  # (A + H, n): [pooled embedding a ; hidden h]
            "c": np.zeros(H * m, np.float32),  # (H, n) cell state
            "tmp": np.zeros(H * m, np.float32),  # (H, n)
            "gates": np.zeros(4 * H * m, np.float32),  # (4H, n) rows (i, f, o, g)
            "pre": np.zeros(T1 * 4 * H * m, np.float32),  # (T1, 4H, n) input-embedding term of every step
            "pool_pre": np.zeros(T1 * max(a_dim, 1) * m, np.float32),  # (T1, A, n) grid terms without h
            "head": np.zeros(5 * L * m, np.float32),  # (5L, n)
        }
        if cfg.pooling == "social":
            self._buf["p"] = np.zeros(m * C * A + A, np.float32)  # (n*C + 1, A): h @ W_pool_h + a zero row
            self._buf["gather"] = np.zeros(m * 8 * A, np.float32)  # (K, n, A); grows with K
            self._buf["psum"] = np.zeros(m * A, np.float32)  # (n, A) the gathered rows summed
        if self.activations == "int8":
            self._buf["qh"] = np.zeros(H * m, np.float32)  # (H, n) int8 values
            self._buf["qa"] = np.zeros(max(a_dim, 1) * m, np.float32)  # (A, n) int8 values
            self._buf["g2"] = np.zeros(4 * H * m, np.float32)  # (4H, n)
        self._max_agents = max_agents

    def _view(self, name: str, *shape: int) -> np.ndarray:
        """A contiguous view of the first prod(shape) floats of a run-state buffer."""
        size = math.prod(shape)
        buf = self._buf[name]
        if buf.size < size:  # only the gather buffer grows beyond max_agents (its K varies)
            buf = self._buf[name] = np.zeros(2 * size, np.float32)
        return buf[:size].reshape(shape)

    # ------------------------------------------------------------------ public

    def predict(self, obs_m: np.ndarray, labels: np.ndarray | None = None, dt_s: float | None = None,
                annotated: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One scene: (mean_m (n, pred_len, 2), sigma_m (n, pred_len, 2), rho (n, pred_len)), world frame.

        labels: (n,) int group labels (-1 = none) for SG-LSTM's entities; None = everyone alone.
        Ignored by the other models. dt_s: the observation step (default: the model's); SG-LSTM
        uses it for the velocity-coherence test of its entities. annotated: the labels are
        ground-truth annotations (groups.txt), linked by distance alone, as training does; labels
        from a detector (the robot's case, the default) must also move together (group_link_dv_mps).
        """
        obs = self._check_obs(obs_m)
        n = obs.shape[0]
        dt_s = self.dt_s if dt_s is None else float(dt_s)
        lo, hi = DT_RATIO_RANGE
        if not (math.isfinite(dt_s) and lo * self.dt_s <= dt_s <= hi * self.dt_s):
            raise ValueError(f"{self.name}: dt_s {dt_s!r} is outside [{lo * self.dt_s:g}, {hi * self.dt_s:g}] s "
                             f"(the model was trained at {self.dt_s:g} s steps)")
        if n == 0:
            return np.zeros((0, self.pred_len, 2)), np.zeros((0, self.pred_len, 2)), np.zeros((0, self.pred_len))
        if not self.uses_entities:
            return self._agents(obs)
        if labels is None:
            labels = np.full(n, -1, np.int64)
        labels = np.asarray(labels)
        if labels.shape != (n,) or labels.dtype.kind not in "iu":
            raise ValueError(f"{self.name}: labels must be ({n},) integers (-1 = no group), got "
                             f"{labels.shape} {labels.dtype}")
        dv_mps = np.inf if annotated else self.config.group_link_dv_mps
        ent, centroid, offset = form_entities(obs, labels, dt_s, self.config.group_link_m, dv_mps)
        if centroid is None:  # nobody linked: every pedestrian is an entity
            return self._agents(obs)
        mean, sigma, rho = self._agents(centroid)
        return mean[ent] + offset[:, None, :], sigma[ent], rho[ent]

    def predict_agents(self, obs_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The network on the given agents of one scene (no entity formation); same outputs as predict."""
        return self._agents(self._check_obs(obs_m))

    def _agents(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        n = obs.shape[0]
        if n == 0:
            return np.zeros((0, self.pred_len, 2)), np.zeros((0, self.pred_len, 2)), np.zeros((0, self.pred_len))
        rot = heading_rotations(obs, self.config.min_heading_disp_m)  # (n, 2, 2)
        mu, sig, rho_l = self._run(obs, rot)
        return _to_world(obs[:, -1], rot, mu, sig, rho_l)

    def predict_local(self, obs_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(mu (n, L, 2), sigma (n, L, 2), rho (n, L), rot (n, 2, 2)) in each agent's frame (parity tests)."""
        obs = self._check_obs(obs_m)
        rot = heading_rotations(obs, self.config.min_heading_disp_m)
        return (*self._run(obs, rot), rot)

    # ------------------------------------------------------------------ core

    def _check_obs(self, obs_m: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs_m, dtype=np.float64)
        if obs.ndim != 3 or obs.shape[1:] != (self.obs_len, 2):
            raise ValueError(f"{self.name}: observed positions must be (n, {self.obs_len}, 2), got {obs.shape}")
        if not np.all(np.isfinite(obs)):
            bad = np.flatnonzero(~np.isfinite(obs).all(axis=(1, 2)))
            raise ValueError(f"{self.name}: observed positions of agent(s) {bad[:8].tolist()} are NaN or inf; "
                             "drop those tracks before predicting")
        if obs.size and np.abs(obs).max() > MAX_ABS_POSITION_M:
            raise ValueError(f"{self.name}: positions must be within +-{MAX_ABS_POSITION_M:g} m of the odometry "
                             f"origin, got {np.abs(obs).max():.3g} m")
        return obs

    def _grow(self, n: int) -> None:
        if n > self._max_agents:
            size = self._max_agents
            while size < n:
                size *= 2
            self._allocate(size)

    def _run(self, obs: np.ndarray, rot: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """obs (n, T, 2) float64, rot (n, 2, 2) -> local mu (n, L, 2), sigma (n, L, 2), rho (n, L), float64."""
        cfg = self.config
        n, T, _ = obs.shape
        T1 = T - 1
        self._grow(n)
        A, H, L = cfg.pool_embed_dim, cfg.hidden_dim, cfg.pred_len
        pooled = cfg.pooling != "none"
        int8 = self.activations == "int8"
        disp = obs[:, 1:] - obs[:, :-1]  # (n, T1, 2) world displacements
        dl = np.empty_like(disp)  # rot @ disp / disp_scale: normalised displacements in the agent frame
        dl[..., 0] = (rot[:, None, 0, 0] * disp[..., 0] + rot[:, None, 0, 1] * disp[..., 1]) / cfg.disp_scale_m
        dl[..., 1] = (rot[:, None, 1, 0] * disp[..., 0] + rot[:, None, 1, 1] * disp[..., 1]) / cfg.disp_scale_m
        x = np.ascontiguousarray(dl.transpose(1, 2, 0), dtype=np.float32)  # (T1, 2, n) network input
        # the input embedding and its gate term, every step at once
        e = np.matmul(self.w_embed, x)  # (T1, E, n)
        e += self.b_embed
        np.maximum(e, 0.0, out=e)
        pre = self._view("pre", T1, 4 * H, n)
        if int8:
            np.matmul(self.wq_ie, quantize_activation(e, self.inv_e, out=e), out=pre)
            pre *= self.r_ie
        else:
            np.matmul(self.w_ie, e, out=pre)
        pre += self.b_lstm
        index = None
        if pooled:
            pairs = grid_pairs(obs[:, 1:].transpose(1, 0, 2), disp.transpose(1, 0, 2), rot, cfg.grid_size,
                               cfg.cell_m, cfg.disp_scale_m)
            self._grid_terms(pairs, n, T1)
            if cfg.pooling == "social":
                index = self._social_index(pairs, n, T1)  # (T1, K, n)
        ah = self._view("ah", (A if pooled else 0) + H, n)
        ah.fill(0.0)
        a = ah[:A] if pooled else None  # (A, n)
        h = ah[A:] if pooled else ah  # (H, n)
        c = self._view("c", H, n)
        c.fill(0.0)
        tmp, gates = self._view("tmp", H, n), self._view("gates", 4 * H, n)
        pool_pre = self._view("pool_pre", T1, A, n) if pooled else None
        social = cfg.pooling == "social"
        views = self._social_views(n, index.shape[1]) if social else None
        for t in range(T1):
            if social:
                if t == 0:  # h is zero before the first step: only the motion term and the bias
                    np.maximum(pool_pre[0], 0.0, out=a)
                else:
                    self._social_pool(index[t], h, a, pool_pre[t], views)
            elif cfg.pooling == "occupancy":
                np.copyto(a, pool_pre[t])
            if int8:
                self._gates_int8(a, h, gates)
            else:
                np.matmul(self.w_ah, ah, out=gates)  # (4H, n)
            gates += pre[t]
            np.tanh(gates, out=gates)
            sig = gates[: 3 * H]  # sigmoid(x) = 0.5 tanh(x / 2) + 0.5, the halving is in the weights
            sig *= 0.5
            sig += 0.5
            np.multiply(c, gates[H : 2 * H], out=c)  # f * c
            np.multiply(gates[:H], gates[3 * H :], out=tmp)  # i * g
            c += tmp
            np.tanh(c, out=tmp)
            np.multiply(gates[2 * H : 3 * H], tmp, out=h)  # o * tanh(c)
        out = self._view("head", 5 * L, n)
        if int8:
            np.matmul(self.wq_head, quantize_activation(h, self.inv_h, out=self._view("qh", H, n)), out=out)
            out *= self.r_head
        else:
            np.matmul(self.w_head, h, out=out)
        out += self.b_head
        o = out.T.astype(np.float64).reshape(n, L, 5)  # (n, L, 5)
        base = dl[:, -1] if cfg.residual_cv else np.zeros((n, 2))  # (n, 2)
        mu = (self._steps * base[:, None, :] + o[..., :2]) * cfg.disp_scale_m  # (n, L, 2) local metres
        sigma = np.exp(np.clip(o[..., 2:4], -6.0, 6.0)) * cfg.disp_scale_m
        rho = np.tanh(o[..., 4]) * RHO_LIMIT
        return mu, sigma, rho

    def _grid_terms(self, pairs: GridPairs, n: int, T1: int) -> None:
        """Pooled-grid pre-activation terms that do not depend on h, every step at once -> pool_pre (T1, A, n).

        social: W_motion @ (per-cell sums of the motion features) + b; occupancy: the whole
        relu(W_occ @ counts + b). Sums are float64 bincounts into the transposed (T1, C*f, n) grid.
        """
        cfg = self.config
        C, A = cfg.n_cells, cfg.pool_embed_dim
        pool_pre = self._view("pool_pre", T1, A, n)
        t = pairs.step  # (P,)
        if cfg.pooling == "occupancy":
            flat = (t * C + pairs.cell) * n + pairs.i  # (P,) into (T1, C, n)
            counts = np.bincount(flat, minlength=T1 * C * n).astype(np.float32).reshape(T1, C, n)
            np.matmul(self.w_occ, counts, out=pool_pre)
            pool_pre += self.b_pool
            np.maximum(pool_pre, 0.0, out=pool_pre)
            return
        if not cfg.pool_motion:
            pool_pre[...] = self.b_pool
            return
        f = np.arange(MOTION_FEATURES)
        flat = ((((t * C + pairs.cell) * MOTION_FEATURES)[:, None] + f) * n + pairs.i[:, None]).ravel()  # (P*5,)
        size = T1 * C * MOTION_FEATURES * n
        grid = np.bincount(flat, weights=pairs.motion.ravel(), minlength=size).astype(np.float32)
        np.matmul(self.w_pool_m, grid.reshape(T1, C * MOTION_FEATURES, n), out=pool_pre)
        pool_pre += self.b_pool

    def _social_index(self, pairs: GridPairs, n: int, T1: int) -> np.ndarray:
        """(T1, K, n) rows of P (flat (n*C + 1, A)) each agent sums per step: its in-range (neighbour, cell)
        pairs, padded with row n*C (kept zero) up to K = the largest neighbour count of any agent and step.
        Laid out (K, n) so that the sum over an agent's pairs adds K contiguous (n, A) slabs."""
        C = self.config.n_cells
        key = pairs.step * n + pairs.i  # (P,) sorted: t * n + i
        degree = np.bincount(key, minlength=T1 * n)  # (T1 * n,)
        k_max = int(degree.max()) if key.size else 0
        index = np.full((T1, max(k_max, 1), n), n * C, np.int64)  # (T1, K, n)
        if key.size:
            start = np.cumsum(degree) - degree  # (T1 * n,) first pair of each agent and step
            index[pairs.step, np.arange(key.size) - start[key], pairs.i] = pairs.j * C + pairs.cell
        return index

    def _social_views(self, n: int, k: int) -> tuple[np.ndarray, ...]:
        """The social pool's buffers for n agents with up to k pairs each, viewed once per call:
        p_flat (n*C + 1, A) = h @ W_pool_h per (neighbour, cell) and a zero pad row, p_rows its (n, C*A)
        view, gathered (k, n, A), psum (n, A), qh (H, n) the quantised h (int8 activations only)."""
        A, C, H = self.config.pool_embed_dim, self.config.n_cells, self.config.hidden_dim
        p_flat = self._view("p", n * C + 1, A)
        p_flat[n * C] = 0.0
        qh = self._view("qh", H, n) if self.activations == "int8" else None
        return p_flat, p_flat[: n * C].reshape(n, C * A), self._view("gather", k, n, A), self._view("psum", n, A), qh

    def _social_pool(self, index: np.ndarray, h: np.ndarray, a: np.ndarray, pool_pre: np.ndarray,
                     views: tuple[np.ndarray, ...]) -> None:
        """a (A, n) <- relu(sum over in-range neighbours j of W_pool_h[cell] h_j + motion term + b).

        index (K, n): one step of `_social_index`; views: `_social_views`."""
        p_flat, p_rows, gathered, psum, qh = views
        hq = quantize_activation(h, self.inv_h, out=qh) if qh is not None else h
        np.matmul(hq.T, self.w_pool_h, out=p_rows)  # (n, C*A): every agent's term for every cell it could occupy
        np.take(p_flat, index, axis=0, out=gathered)  # (K, n, A) each agent's pairs, padded with the zero row
        np.sum(gathered, axis=0, out=psum)  # K contiguous (n, A) slabs
        if qh is not None:
            psum *= self.r_pool
        np.add(psum.T, pool_pre, out=a)
        np.maximum(a, 0.0, out=a)

    def _gates_int8(self, a: np.ndarray | None, h: np.ndarray, gates: np.ndarray) -> None:
        n = h.shape[1]
        np.matmul(self.wq_hh, quantize_activation(h, self.inv_h, out=self._view("qh", h.shape[0], n)), out=gates)
        gates *= self.r_hh
        if a is not None:
            g2 = self._view("g2", gates.shape[0], n)
            np.matmul(self.wq_ia, quantize_activation(a, self.inv_a, out=self._view("qa", a.shape[0], n)), out=g2)
            g2 *= self.r_ia
            gates += g2


def form_entities(obs_m: np.ndarray, labels: np.ndarray, dt_s: float, link_m: float,
                  link_dv_mps: float) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """SG-LSTM's entities of one scene, exactly as `training.data.agents.entity_agents` forms them.

    obs_m (n, T, 2) float64, labels (n,) ints (-1 = no group). Returns ent (n,) entity ids numbered
    by first member, centroid (n_entities, T, 2) and offset (n, 2) = member - centroid at the last
    step; centroid and offset are None when nobody links (every pedestrian is its own entity).
    Only labelled pedestrians can link, so the linking (`link_roots`, quadratic in them) runs on them alone.
    """
    n = obs_m.shape[0]
    grouped = np.flatnonzero(labels >= 0)  # (m,)
    if grouped.size < 2:
        return np.arange(n, dtype=np.int64), None, None
    vel = (obs_m[grouped, -1] - obs_m[grouped, -2]) / dt_s  # (m, 2) m/s at the last observed step
    root = link_roots(obs_m[grouped, -1], labels[grouped], link_m, vel, link_dv_mps)  # (m,) into grouped
    representative = np.arange(n)
    representative[grouped] = grouped[root]  # the first member (scene index) of each linked part
    ent = number_by_first(representative)
    n_ent = int(ent.max()) + 1
    if n_ent == n:
        return ent, None, None
    counts = np.bincount(ent, minlength=n_ent)  # (n_ent,)
    k = obs_m.shape[1] * 2  # members summed in scene order per entity, as np.add.at does
    flat = (ent[:, None] * k + np.arange(k)).ravel()
    centroid = np.bincount(flat, weights=obs_m.reshape(n * k), minlength=n_ent * k).reshape((n_ent,) + obs_m.shape[1:])
    centroid /= counts[:, None, None]  # (n_ent, T, 2)
    return ent, centroid, obs_m[:, -1] - centroid[ent, -1]


def _to_world(last_m: np.ndarray, rot: np.ndarray, mu: np.ndarray, sigma: np.ndarray,
              rho: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local (agent-frame) Gaussian -> world mean, per-axis sigma and correlation (Sigma_w = R^T Sigma_l R)."""
    c, s = rot[:, 0, 0][:, None], rot[:, 0, 1][:, None]  # (n, 1)
    mean = np.empty_like(mu)
    mean[..., 0] = last_m[:, None, 0] + c * mu[..., 0] - s * mu[..., 1]
    mean[..., 1] = last_m[:, None, 1] + s * mu[..., 0] + c * mu[..., 1]
    a, d = sigma[..., 0] ** 2, sigma[..., 1] ** 2
    b = rho * sigma[..., 0] * sigma[..., 1]
    cc, ss, cs = c * c, s * s, c * s
    vxx = cc * a - 2 * cs * b + ss * d
    vyy = ss * a + 2 * cs * b + cc * d
    vxy = cs * a + (cc - ss) * b - cs * d
    sig_w = np.empty_like(sigma)
    sig_w[..., 0] = np.sqrt(vxx)
    sig_w[..., 1] = np.sqrt(vyy)
    rho_w = np.clip(vxy / (sig_w[..., 0] * sig_w[..., 1]), -1.0, 1.0)  # |rho_w| < 1 up to rounding
    if not (np.isfinite(mean).all() and np.isfinite(sig_w).all() and np.isfinite(rho_w).all()):
        raise FloatingPointError("edge predictor produced a non-finite output; this is a bug, please report it")
    return mean, sig_w, rho_w
