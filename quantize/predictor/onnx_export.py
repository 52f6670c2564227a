"""The same trained models as ONNX graphs, float32 and int8 QDQ (`sgnav quantize --onnx`).

Written node by node with `onnx.helper` from the weights (no tracer: the
PyTorch model's neighbour pairs come from a Python loop, and the TorchScript
exporter is deprecated in this torch). The graph is the PyTorch formulation,
dense: every ordered pair of the scene, the (n, cells * features) grid built
with ScatterND(reduction="add"), then the pooling product; the encoder steps
are unrolled (obs_len is fixed per model).

    inputs   obs      float32 (n, obs_len, 2) world positions of the agents (entities for SG-LSTM)
             pair_i   int64   (P,)  all ordered pairs (i, j), i != j, of agents that see each other:
             pair_j   int64   (P,)  data-dependent, so computed outside (`scene_pair_indices`)
    outputs  pred     float32 (n, pred_len, 2) world-frame mean
             sigma    float32 (n, pred_len, 2) agent frame, as the PyTorch model
             rho      float32 (n, pred_len)

The social pooling product is split in two (hidden-state cells | motion
features of cells) so that each half has its own per-output-channel weight
scales, exactly as in the edge model file. int8 (QDQ): every weight is the
model file's int8 tensor behind a per-axis DequantizeLinear; the inputs of
the embedding-to-LSTM, grid, recurrent and head products get a per-tensor
QuantizeLinear/DequantizeLinear pair with scales calibrated on the training
data, so ONNX Runtime can fuse them into integer kernels. The 2-wide
displacement input stays float (K = 2).
"""

from __future__ import annotations

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from edge.int8_scheme import dequantize_weight
from edge.predict.config import MOTION_FEATURES, NetConfig
from quantize.predictor.convert import state_to_tensors  # the same split and names as the int8 file

OPSET = 21
IR_VERSION = 10


def scene_pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs (i, j), i != j, of one scene of n agents, i-major (like scene_pairs)."""
    i, j = np.nonzero(~np.eye(n, dtype=bool))
    return i.astype(np.int64), j.astype(np.int64)


class Graph:
    """Nodes and initializers of an ONNX graph under construction, with unique generated names (also used
    by `quantize.detector.onnx_export`)."""

    def __init__(self):
        self.nodes: list[onnx.NodeProto] = []
        self.inits: list[onnx.TensorProto] = []
        self._count = 0

    def name(self, hint: str) -> str:
        self._count += 1
        return f"{hint}_{self._count}"

    def const(self, value, hint: str = "c", dtype=np.float32) -> str:
        name = self.name(hint)
        self.inits.append(numpy_helper.from_array(np.asarray(value, dtype=dtype), name))
        return name

    def op(self, op_type: str, inputs: list[str], hint: str | None = None, n_out: int = 1, **attrs):
        outs = [self.name(hint or op_type.lower()) for _ in range(n_out)]
        self.nodes.append(helper.make_node(op_type, inputs, outs, name=outs[0], **attrs))
        return outs[0] if n_out == 1 else outs


class _Weights:
    """Weight matrices as (in, out) inputs of MatMul: float initialisers or int8 + per-axis DequantizeLinear."""

    def __init__(self, g: Graph, tensors: dict[str, np.ndarray], int8: bool):
        self.g, self.t, self.int8 = g, tensors, int8

    def matrix(self, prefix: str, rows: slice | None = None, cols: slice | None = None) -> str:
        """W^T of the file's (out, in) `prefix` matrix, optionally a block of it."""
        if prefix.startswith("lstm."):
            q, s = self.t[f"{prefix}_q"], self.t[f"{prefix}_scale"]
        else:
            q, s = self.t[f"{prefix}.weight_q"], self.t[f"{prefix}.weight_scale"]
        rows = rows or slice(None)
        cols = cols or slice(None)
        q, s = q[rows, cols], s[rows]
        if not self.int8:
            return self.g.const(np.ascontiguousarray(dequantize_weight(q, s).T), prefix)
        qt = self.g.const(np.ascontiguousarray(q.T), prefix + "_q", np.int8)  # (in, out)
        st = self.g.const(s.astype(np.float32), prefix + "_scale")
        zp = self.g.const(np.zeros(s.shape, np.int8), prefix + "_zp", np.int8)
        return self.g.op("DequantizeLinear", [qt, st, zp], prefix + "_deq", axis=1)


def float_tensors(state: dict, cfg: NetConfig) -> dict[str, np.ndarray]:
    """The float checkpoint in the file's layout but unquantised: weight_q = W, weight_scale = 1."""
    q = state_to_tensors(state, cfg)
    out = dict(q)
    A, H, C = cfg.pool_embed_dim, cfg.hidden_dim, cfg.n_cells

    def raw(name):
        v = state[name]
        return (v.detach().cpu().numpy() if hasattr(v, "detach") else np.asarray(v)).astype(np.float32)

    def put(prefix, w):
        key_q = f"{prefix}_q" if prefix.startswith("lstm.") else f"{prefix}.weight_q"
        key_s = f"{prefix}_scale" if prefix.startswith("lstm.") else f"{prefix}.weight_scale"
        out[key_q], out[key_s] = w, np.ones(w.shape[0], np.float32)

    put("embed", raw("embed.weight"))
    if cfg.pooling == "social":
        feat = H + (MOTION_FEATURES if cfg.pool_motion else 0)
        w = raw("pool_embed.weight").reshape(A, C, feat)
        put("pool.hidden", np.ascontiguousarray(w[:, :, :H]).reshape(A, C * H))
        if cfg.pool_motion:
            put("pool.motion", np.ascontiguousarray(w[:, :, H:]).reshape(A, C * MOTION_FEATURES))
    elif cfg.pooling == "occupancy":
        put("pool.occupancy", raw("pool_embed.weight"))
    put("lstm.w_ih", raw("cell.weight_ih"))
    put("lstm.w_hh", raw("cell.weight_hh"))
    put("head", raw("head.weight"))
    return out


class _PredictorGraph:
    """`build_onnx`'s graph, stage by stage: heading frames, agent-frame inputs, the unrolled encoder (with
    its social or occupancy pooling) and the head. Nodes are added in the order of the formulation, so
    the generated names (and the serialised model) do not depend on how the stages are split."""

    def __init__(self, tensors: dict[str, np.ndarray], cfg: NetConfig, obs_len: int,
                 act_scales: dict[str, float] | None):
        self.g = g = Graph()
        self.tensors, self.cfg, self.obs_len, self.act_scales = tensors, cfg, obs_len, act_scales
        self.int8 = act_scales is not None
        self.W = _Weights(g, tensors, self.int8)
        self.T1 = obs_len - 1

    # -------------------------------------------------------------- node helpers

    def qdq(self, x: str, site: str) -> str:
        """x through a per-tensor QuantizeLinear/DequantizeLinear pair at `site` (int8 only)."""
        if not self.int8:
            return x
        g = self.g
        s = g.const(np.float32(self.act_scales[site]), f"s_{site}")
        zp = g.const(np.int8(0), f"zp_{site}", np.int8)
        return g.op("DequantizeLinear", [g.op("QuantizeLinear", [x, s, zp], f"q_{site}"), s, zp], f"dq_{site}")

    def lin(self, x: str, w: str, b: str | None) -> str:
        """x @ w (+ b)."""
        y = self.g.op("MatMul", [x, w])
        return self.g.op("Add", [y, b]) if b is not None else y

    def col(self, x: str, k: int, axis: int) -> str:
        """x[..., k] keeping the axis (Slice)."""
        g = self.g
        return g.op("Slice", [x, g.const([k], "s", np.int64), g.const([k + 1], "e", np.int64),
                              g.const([axis], "ax", np.int64)])

    def squeeze(self, x: str, axis: int) -> str:
        return self.g.op("Squeeze", [x, self.g.const([axis], "ax", np.int64)])

    def unsqueeze(self, x: str, axis: int) -> str:
        return self.g.op("Unsqueeze", [x, self.g.const([axis], "ax", np.int64)])

    def norm(self, v: str) -> str:
        """Euclidean norm of (n, 2) rows -> (n, 1)."""
        g = self.g
        return g.op("Sqrt", [g.op("ReduceSum", [g.op("Mul", [v, v]), g.const([1], "ax", np.int64)], keepdims=1)])

    def zeros_of_shape(self, shape: str) -> str:
        return self.g.op("ConstantOfShape", [shape], value=numpy_helper.from_array(np.zeros(1, np.float32)))

    def rows_times_cells(self, width: int, hint: str) -> str:
        """The shape (n * C, width) of a scattered grid."""
        g = self.g
        return g.op("Concat", [g.op("Mul", [self.n_vec, g.const([self.cfg.n_cells], "c", np.int64)]),
                               g.const([width], hint, np.int64)], axis=0)

    def rotate(self, cos: str, sin: str, x: str, y: str, scale: str | None = None) -> tuple[str, str]:
        """(x, y) into the frame of heading (cos, sin): (cos x + sin y, cos y - sin x), each times scale."""
        g = self.g
        rx = g.op("Add", [g.op("Mul", [cos, x]), g.op("Mul", [sin, y])])
        if scale is not None:
            rx = g.op("Mul", [rx, scale])
        ry = g.op("Sub", [g.op("Mul", [cos, y]), g.op("Mul", [sin, x])])
        if scale is not None:
            ry = g.op("Mul", [ry, scale])
        return rx, ry

    # -------------------------------------------------------------- stages

    def heading_frames(self) -> None:
        """cos, sin (n, 1) of each agent's heading, from its last (or, if too short, whole-window) step."""
        g, cfg, obs_len = self.g, self.cfg, self.obs_len
        self.one, self.zero = g.const(1.0, "one"), g.const(0.0, "zero")
        min_disp = g.const(cfg.min_heading_disp_m, "min_disp")
        self.last_pos = last_pos = self.squeeze(self.col("obs", obs_len - 1, 1), 1)  # (n, 2)
        prev_pos = self.squeeze(self.col("obs", obs_len - 2, 1), 1)
        first_pos = self.squeeze(self.col("obs", 0, 1), 1)
        last = g.op("Sub", [last_pos, prev_pos])
        whole = g.op("Sub", [last_pos, first_pos])
        d = g.op("Where", [g.op("GreaterOrEqual", [self.norm(last), min_disp]), last, whole])
        dn = self.norm(d)
        ok = g.op("GreaterOrEqual", [dn, min_disp])
        safe = g.op("Max", [dn, g.const(1e-9, "eps")])
        self.cos = g.op("Where", [ok, g.op("Div", [self.col(d, 0, 1), safe]), self.one])  # (n, 1)
        self.sin = g.op("Where", [ok, g.op("Div", [self.col(d, 1, 1), safe]), self.zero])

    def agent_frame_inputs(self) -> None:
        """disp (n, T1, 2) world displacements and x_all (n, T1, 2): them in the agent frame / disp_scale."""
        g, obs_len = self.g, self.obs_len
        ends = g.const([obs_len], "e", np.int64)
        self.disp = disp = g.op("Sub", [
            g.op("Slice", ["obs", g.const([1], "s", np.int64), ends, g.const([1], "ax", np.int64)]),
            g.op("Slice", ["obs", g.const([0], "s", np.int64), g.const([obs_len - 1], "e", np.int64),
                           g.const([1], "ax", np.int64)])])
        dxw, dyw = self.squeeze(self.col(disp, 0, 2), 2), self.squeeze(self.col(disp, 1, 2), 2)  # (n, T1)
        self.inv_ds = inv_ds = g.const(1.0 / self.cfg.disp_scale_m, "inv_ds")
        # note: Mul by the reciprocal differs from torch's division by < 1 ulp
        dlx, dly = self.rotate(self.cos, self.sin, dxw, dyw, inv_ds)
        self.x_all = g.op("Concat", [self.unsqueeze(dlx, 2), self.unsqueeze(dly, 2)], axis=2)  # (n, T1, 2)

    def initial_state(self) -> tuple[str, str]:
        """n_vec (the scene's agent count as a 1-vector) and zero h, c (n, H)."""
        g = self.g
        self.n_vec = g.op("Slice", [g.op("Shape", ["obs"]), g.const([0], "s", np.int64), g.const([1], "e", np.int64)])
        h = self.zeros_of_shape(g.op("Concat", [self.n_vec, g.const([self.cfg.hidden_dim], "hd", np.int64)], axis=0))
        return h, h

    def weights(self) -> None:
        """The embedding, LSTM and pooling matrices and biases."""
        g, W, t, pooling = self.g, self.W, self.tensors, self.cfg.pooling
        self.w_embed, self.b_embed = W.matrix("embed"), g.const(t["embed.bias"], "b_embed")
        self.w_ie = W.matrix("lstm.w_ih", cols=slice(0, self.cfg.embed_dim))
        self.w_ia = W.matrix("lstm.w_ih", cols=slice(self.cfg.embed_dim, None)) if pooling != "none" else None
        self.w_hh, self.b_lstm = W.matrix("lstm.w_hh"), g.const(t["lstm.bias"], "b_lstm")
        if pooling != "none":
            self.b_pool = g.const(t["pool.bias"], "b_pool")
        if pooling == "social":
            self.w_ph = W.matrix("pool.hidden")
            self.w_pm = W.matrix("pool.motion") if self.cfg.pool_motion else None
        elif pooling == "occupancy":
            self.w_po = W.matrix("pool.occupancy")

    def pool_constants(self) -> None:
        """Per-pair heading frames and the grid constants every encoder step's pooling uses."""
        g, cfg = self.g, self.cfg
        pi = "pair_i"
        self.cos_i, self.sin_i = g.op("Gather", [self.cos, pi], axis=0), g.op("Gather", [self.sin, pi], axis=0)
        self.half = g.const(cfg.grid_size / 2.0, "half")
        self.inv_cell = g.const(1.0 / cfg.cell_m, "inv_cell")
        self.gmax = g.const(float(cfg.grid_size), "gmax")
        self.nc_shape = g.op("Concat", [g.op("Mul", [self.n_vec, g.const([cfg.n_cells], "c", np.int64)]),
                                        g.const([1], "one", np.int64)], axis=0)
        self.pi_c = g.op("Mul", [pi, g.const(cfg.n_cells, "c", np.int64)])

    def grid_cells(self, t: int) -> tuple[str, str, str, str]:
        """At input step t: each pair's offset in i's frame (lx, ly (P, 1)), whether it falls in i's grid
        (inside (P,)) and the grid rows i * C + cell of the pairs inside (idx_in (P_in, 1))."""
        g, zero, gmax = self.g, self.zero, self.gmax
        pi, pj = "pair_i", "pair_j"
        pos = self.squeeze(self.col("obs", t + 1, 1), 1)  # (n, 2)
        off = g.op("Sub", [g.op("Gather", [pos, pj], axis=0), g.op("Gather", [pos, pi], axis=0)])  # (P, 2)
        lx, ly = self.rotate(self.cos_i, self.sin_i, self.col(off, 0, 1), self.col(off, 1, 1))  # (P, 1)
        bx = g.op("Floor", [g.op("Add", [g.op("Mul", [lx, self.inv_cell]), self.half])])
        by = g.op("Floor", [g.op("Add", [g.op("Mul", [ly, self.inv_cell]), self.half])])
        inside = g.op("And", [g.op("And", [g.op("GreaterOrEqual", [bx, zero]), g.op("Less", [bx, gmax])]),
                              g.op("And", [g.op("GreaterOrEqual", [by, zero]), g.op("Less", [by, gmax])])])
        inside = self.squeeze(inside, 1)  # (P,)
        cell = g.op("Cast", [g.op("Add", [g.op("Mul", [bx, gmax]), by])], to=TensorProto.INT64)
        index = g.op("Add", [self.pi_c, self.squeeze(cell, 1)])  # (P,) i * C + cell
        idx_in = self.unsqueeze(g.op("Compress", [index, inside], axis=0), 1)  # (P_in, 1)
        return lx, ly, inside, idx_in

    def occupancy_pool(self, inside: str, idx_in: str) -> str:
        """Relu(pool(count of neighbours per cell)) (n, A)."""
        g, C = self.g, self.cfg.n_cells
        ones = g.op("Compress", [g.op("Cast", [self.unsqueeze(inside, 1)], to=TensorProto.FLOAT), inside],
                    axis=0)  # (P_in, 1)
        grid = g.op("ScatterND", [self.zeros_of_shape(self.nc_shape), idx_in, ones], reduction="add")  # (n*C, 1)
        grid = g.op("Reshape", [grid, g.const([-1, C], "shape", np.int64)])
        return g.op("Relu", [self.lin(self.qdq(grid, "occ"), self.w_po, self.b_pool)])

    def social_pool(self, t: int, h: str, lx: str, ly: str, inside: str, idx_in: str) -> str:
        """Relu(pool(neighbours' hidden states per cell [+ their motion features])) (n, A)."""
        g, C, H = self.g, self.cfg.n_cells, self.cfg.hidden_dim
        pj_in = g.op("Compress", ["pair_j", inside], axis=0)
        feats_h = g.op("Gather", [h, pj_in], axis=0)  # (P_in, H)
        grid_h = g.op("ScatterND", [self.zeros_of_shape(self.rows_times_cells(H, "hd")), idx_in, feats_h],
                      reduction="add")  # (n*C, H)
        grid_h = g.op("Reshape", [grid_h, g.const([-1, C * H], "shape", np.int64)])
        pre = self.lin(self.qdq(grid_h, "grid_h"), self.w_ph, self.b_pool)
        if self.cfg.pool_motion:
            pre = g.op("Add", [pre, self.lin(self.qdq(self.motion_grid(t, lx, ly, inside, idx_in), "grid_m"),
                                             self.w_pm, None)])
        return g.op("Relu", [pre])

    def motion_grid(self, t: int, lx: str, ly: str, inside: str, idx_in: str) -> str:
        """Per cell, the sums of the neighbours' (x, y) / cell_m, (vx, vy) / disp_scale in i's frame and
        count: (n, C * MOTION_FEATURES)."""
        g, C = self.g, self.cfg.n_cells
        vel = self.squeeze(self.col(self.disp, t, 1), 1)  # (n, 2)
        v = g.op("Gather", [vel, "pair_j"], axis=0)
        rvx, rvy = self.rotate(self.cos_i, self.sin_i, self.col(v, 0, 1), self.col(v, 1, 1), self.inv_ds)
        ones = g.op("Cast", [self.unsqueeze(inside, 1)], to=TensorProto.FLOAT)
        motion = g.op("Concat", [g.op("Mul", [lx, self.inv_cell]), g.op("Mul", [ly, self.inv_cell]), rvx, rvy,
                                 ones], axis=1)  # (P, 5)
        motion = g.op("Compress", [motion, inside], axis=0)
        grid_m = g.op("ScatterND", [self.zeros_of_shape(self.rows_times_cells(MOTION_FEATURES, "mf")), idx_in,
                                    motion], reduction="add")
        return g.op("Reshape", [grid_m, g.const([-1, C * MOTION_FEATURES], "shape", np.int64)])

    def encoder_step(self, t: int, h: str, c: str) -> tuple[str, str]:
        """One LSTM step on input step t (embedding, pooling, gates): the new h, c."""
        g, pooling = self.g, self.cfg.pooling
        x_t = self.squeeze(self.col(self.x_all, t, 1), 1)  # (n, 2)
        e = self.qdq(g.op("Relu", [self.lin(x_t, self.w_embed, self.b_embed)]), "e")
        gates = self.lin(e, self.w_ie, None)
        if pooling != "none":
            lx, ly, inside, idx_in = self.grid_cells(t)
            if pooling == "occupancy":
                a = self.occupancy_pool(inside, idx_in)
            else:
                a = self.social_pool(t, h, lx, ly, inside, idx_in)
            gates = g.op("Add", [gates, self.lin(self.qdq(a, "a"), self.w_ia, None)])
        hq = self.qdq(h, "h")
        gates = g.op("Add", [g.op("Add", [gates, self.lin(hq, self.w_hh, None)]), self.b_lstm])
        gi, gf, gg, go = g.op("Split", [gates], "gate", n_out=4, axis=1, num_outputs=4)
        c = g.op("Add", [g.op("Mul", [g.op("Sigmoid", [gf]), c]),
                         g.op("Mul", [g.op("Sigmoid", [gi]), g.op("Tanh", [gg])])])
        h = g.op("Mul", [g.op("Sigmoid", [go]), g.op("Tanh", [c])])
        return h, c

    def head(self, h: str) -> tuple[str, str, str]:
        """pred (world frame), sigma, rho from the last hidden state."""
        g, cfg, L = self.g, self.cfg, self.cfg.pred_len
        out = self.lin(self.qdq(h, "h"), self.W.matrix("head"), g.const(self.tensors["head.bias"], "b_head"))
        out = g.op("Reshape", [out, g.const([0, L, 5], "shape", np.int64)])  # (n, L, 5)

        def feat(lo, hi):
            return g.op("Slice", [out, g.const([lo], "s", np.int64), g.const([hi], "e", np.int64),
                                  g.const([2], "ax", np.int64)])

        ds = g.const(cfg.disp_scale_m, "ds")
        base = self.squeeze(self.col(self.x_all, self.T1 - 1, 1), 1) if cfg.residual_cv else None  # (n, 2)
        k = g.const(np.arange(1, L + 1, dtype=np.float32).reshape(1, L, 1), "k")
        dmu = feat(0, 2)
        mu = g.op("Mul", [g.op("Add", [g.op("Mul", [k, self.unsqueeze(base, 1)]), dmu])
                          if base is not None else dmu, ds])  # (n, L, 2)
        sigma = g.op("Mul", [g.op("Exp", [g.op("Clip", [feat(2, 4), g.const(-6.0, "lo"), g.const(6.0, "hi")])]), ds])
        rho = g.op("Mul", [g.op("Tanh", [self.squeeze(feat(4, 5), 2)]), g.const(0.95, "rho_lim")])
        cos3 = self.unsqueeze(self.cos, 2)  # (n, 1, 1)
        sin3 = self.unsqueeze(self.sin, 2)
        mux, muy = self.col(mu, 0, 2), self.col(mu, 1, 2)  # (n, L, 1)
        wx = g.op("Sub", [g.op("Mul", [cos3, mux]), g.op("Mul", [sin3, muy])])
        wy = g.op("Add", [g.op("Mul", [sin3, mux]), g.op("Mul", [cos3, muy])])
        pred = g.op("Add", [self.unsqueeze(self.last_pos, 1), g.op("Concat", [wx, wy], axis=2)])
        return pred, sigma, rho

    def model(self, name: str, pred: str, sigma: str, rho: str) -> onnx.ModelProto:
        """The checked model: the graph's named outputs, inputs and opset."""
        g, L = self.g, self.cfg.pred_len
        g.nodes.append(helper.make_node("Identity", [pred], ["pred"]))
        g.nodes.append(helper.make_node("Identity", [sigma], ["sigma"]))
        g.nodes.append(helper.make_node("Identity", [rho], ["rho"]))
        inputs = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["n", self.obs_len, 2])]
        if self.cfg.pooling != "none":
            inputs += [helper.make_tensor_value_info("pair_i", TensorProto.INT64, ["P"]),
                       helper.make_tensor_value_info("pair_j", TensorProto.INT64, ["P"])]
        outputs = [helper.make_tensor_value_info("pred", TensorProto.FLOAT, ["n", L, 2]),
                   helper.make_tensor_value_info("sigma", TensorProto.FLOAT, ["n", L, 2]),
                   helper.make_tensor_value_info("rho", TensorProto.FLOAT, ["n", L])]
        graph = helper.make_graph(g.nodes, name, inputs, outputs, g.inits)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)],
                                  producer_name="sgnav quantize", producer_version="1")
        model.ir_version = IR_VERSION
        onnx.checker.check_model(model)
        return model


def build_onnx(tensors: dict[str, np.ndarray], cfg: NetConfig, obs_len: int, name: str,
               act_scales: dict[str, float] | None = None) -> onnx.ModelProto:
    """tensors: the model file's (int8 when act_scales is given) or `float_tensors` (float).

    act_scales (int8 QDQ only): per-tensor scales of sites e, a, h, grid_h, grid_m, occ.
    """
    b = _PredictorGraph(tensors, cfg, obs_len, act_scales)
    b.heading_frames()
    b.agent_frame_inputs()
    h, c = b.initial_state()
    b.weights()
    if cfg.pooling != "none":
        b.pool_constants()
    for t in range(b.T1):
        h, c = b.encoder_step(t, h, c)
    return b.model(name, *b.head(h))
