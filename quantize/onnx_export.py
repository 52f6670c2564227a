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
from edge.predictor_config import MOTION_FEATURES, NetConfig

OPSET = 21
IR_VERSION = 10


def scene_pair_indices(n: int) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs (i, j), i != j, of one scene of n agents, i-major (like scene_pairs)."""
    i, j = np.nonzero(~np.eye(n, dtype=bool))
    return i.astype(np.int64), j.astype(np.int64)


class Graph:
    """Nodes and initializers of an ONNX graph under construction, with unique generated names (also used
    by `quantize.detector_onnx`)."""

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
    from quantize.convert import state_to_tensors  # the same split and names as the int8 file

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


def build_onnx(tensors: dict[str, np.ndarray], cfg: NetConfig, obs_len: int, name: str,
               act_scales: dict[str, float] | None = None) -> onnx.ModelProto:
    """tensors: the model file's (int8 when act_scales is given) or `float_tensors` (float).

    act_scales (int8 QDQ only): per-tensor scales of sites e, a, h, grid_h, grid_m, occ.
    """
    g = Graph()
    int8 = act_scales is not None
    W = _Weights(g, tensors, int8)
    E, H, C, L = cfg.embed_dim, cfg.hidden_dim, cfg.n_cells, cfg.pred_len
    T1 = obs_len - 1

    def qdq(x: str, site: str) -> str:
        if not int8:
            return x
        s = g.const(np.float32(act_scales[site]), f"s_{site}")
        zp = g.const(np.int8(0), f"zp_{site}", np.int8)
        return g.op("DequantizeLinear", [g.op("QuantizeLinear", [x, s, zp], f"q_{site}"), s, zp], f"dq_{site}")

    def lin(x: str, w: str, b: str | None) -> str:
        y = g.op("MatMul", [x, w])
        return g.op("Add", [y, b]) if b is not None else y

    def col(x: str, k: int, axis: int) -> str:  # x[..., k] keeping the axis (Slice)
        return g.op("Slice", [x, g.const([k], "s", np.int64), g.const([k + 1], "e", np.int64),
                              g.const([axis], "ax", np.int64)])

    def squeeze(x: str, axis: int) -> str:
        return g.op("Squeeze", [x, g.const([axis], "ax", np.int64)])

    one, zero = g.const(1.0, "one"), g.const(0.0, "zero")
    min_disp = g.const(cfg.min_heading_disp_m, "min_disp")
    # heading frames (n, 1): cos, sin
    last_pos = squeeze(col("obs", obs_len - 1, 1), 1)  # (n, 2)
    prev_pos = squeeze(col("obs", obs_len - 2, 1), 1)
    first_pos = squeeze(col("obs", 0, 1), 1)
    last = g.op("Sub", [last_pos, prev_pos])
    whole = g.op("Sub", [last_pos, first_pos])

    def norm(v):  # (n, 2) -> (n, 1)
        return g.op("Sqrt", [g.op("ReduceSum", [g.op("Mul", [v, v]), g.const([1], "ax", np.int64)], keepdims=1)])

    d = g.op("Where", [g.op("GreaterOrEqual", [norm(last), min_disp]), last, whole])
    dn = norm(d)
    ok = g.op("GreaterOrEqual", [dn, min_disp])
    safe = g.op("Max", [dn, g.const(1e-9, "eps")])
    cos = g.op("Where", [ok, g.op("Div", [col(d, 0, 1), safe]), one])  # (n, 1)
    sin = g.op("Where", [ok, g.op("Div", [col(d, 1, 1), safe]), zero])
    # displacements in the agent frame / disp_scale: (n, T1, 2)
    ends = g.const([obs_len], "e", np.int64)
    disp = g.op("Sub", [g.op("Slice", ["obs", g.const([1], "s", np.int64), ends, g.const([1], "ax", np.int64)]),
                        g.op("Slice", ["obs", g.const([0], "s", np.int64), g.const([obs_len - 1], "e", np.int64),
                                       g.const([1], "ax", np.int64)])])
    dxw, dyw = squeeze(col(disp, 0, 2), 2), squeeze(col(disp, 1, 2), 2)  # (n, T1)
    inv_ds = g.const(1.0 / cfg.disp_scale_m, "inv_ds")
    # note: Mul by the reciprocal differs from torch's division by < 1 ulp
    dlx = g.op("Mul", [g.op("Add", [g.op("Mul", [cos, dxw]), g.op("Mul", [sin, dyw])]), inv_ds])
    dly = g.op("Mul", [g.op("Sub", [g.op("Mul", [cos, dyw]), g.op("Mul", [sin, dxw])]), inv_ds])
    x_all = g.op("Concat", [g.op("Unsqueeze", [dlx, g.const([2], "ax", np.int64)]),
                            g.op("Unsqueeze", [dly, g.const([2], "ax", np.int64)])], axis=2)  # (n, T1, 2)
    n_vec = g.op("Slice", [g.op("Shape", ["obs"]), g.const([0], "s", np.int64), g.const([1], "e", np.int64)])
    h = g.op("ConstantOfShape", [g.op("Concat", [n_vec, g.const([H], "hd", np.int64)], axis=0)],
             value=numpy_helper.from_array(np.zeros(1, np.float32)))
    c = h
    w_embed, b_embed = W.matrix("embed"), g.const(tensors["embed.bias"], "b_embed")
    w_ie = W.matrix("lstm.w_ih", cols=slice(0, E))
    w_ia = W.matrix("lstm.w_ih", cols=slice(E, None)) if cfg.pooling != "none" else None
    w_hh, b_lstm = W.matrix("lstm.w_hh"), g.const(tensors["lstm.bias"], "b_lstm")
    if cfg.pooling != "none":
        b_pool = g.const(tensors["pool.bias"], "b_pool")
    if cfg.pooling == "social":
        w_ph = W.matrix("pool.hidden")
        w_pm = W.matrix("pool.motion") if cfg.pool_motion else None
    elif cfg.pooling == "occupancy":
        w_po = W.matrix("pool.occupancy")
    if cfg.pooling != "none":
        pi, pj = "pair_i", "pair_j"
        cos_i, sin_i = g.op("Gather", [cos, pi], axis=0), g.op("Gather", [sin, pi], axis=0)  # (P, 1)
        half = g.const(cfg.grid_size / 2.0, "half")
        inv_cell = g.const(1.0 / cfg.cell_m, "inv_cell")
        gmax = g.const(float(cfg.grid_size), "gmax")
        nc_shape = g.op("Concat", [g.op("Mul", [n_vec, g.const([C], "c", np.int64)]), g.const([1], "one", np.int64)],
                        axis=0)
        pi_c = g.op("Mul", [pi, g.const(C, "c", np.int64)])
    for t in range(T1):
        x_t = squeeze(col(x_all, t, 1), 1)  # (n, 2)
        e = qdq(g.op("Relu", [lin(x_t, w_embed, b_embed)]), "e")
        gates = lin(e, w_ie, None)
        if cfg.pooling != "none":
            pos = squeeze(col("obs", t + 1, 1), 1)  # (n, 2)
            off = g.op("Sub", [g.op("Gather", [pos, pj], axis=0), g.op("Gather", [pos, pi], axis=0)])  # (P, 2)
            ox, oy = col(off, 0, 1), col(off, 1, 1)  # (P, 1)
            lx = g.op("Add", [g.op("Mul", [cos_i, ox]), g.op("Mul", [sin_i, oy])])
            ly = g.op("Sub", [g.op("Mul", [cos_i, oy]), g.op("Mul", [sin_i, ox])])
            bx = g.op("Floor", [g.op("Add", [g.op("Mul", [lx, inv_cell]), half])])
            by = g.op("Floor", [g.op("Add", [g.op("Mul", [ly, inv_cell]), half])])
            inside = g.op("And", [g.op("And", [g.op("GreaterOrEqual", [bx, zero]), g.op("Less", [bx, gmax])]),
                                  g.op("And", [g.op("GreaterOrEqual", [by, zero]), g.op("Less", [by, gmax])])])
            inside = squeeze(inside, 1)  # (P,)
            cell = g.op("Cast", [g.op("Add", [g.op("Mul", [bx, gmax]), by])], to=TensorProto.INT64)
            index = g.op("Add", [pi_c, squeeze(cell, 1)])  # (P,) i * C + cell
            idx_in = g.op("Unsqueeze", [g.op("Compress", [index, inside], axis=0),
                                        g.const([1], "ax", np.int64)])  # (P_in, 1)
            if cfg.pooling == "occupancy":
                ones = g.op("Compress", [g.op("Cast", [g.op("Unsqueeze", [inside, g.const([1], "ax", np.int64)])],
                                              to=TensorProto.FLOAT), inside], axis=0)  # (P_in, 1)
                zeros = g.op("ConstantOfShape", [nc_shape], value=numpy_helper.from_array(np.zeros(1, np.float32)))
                grid = g.op("ScatterND", [zeros, idx_in, ones], reduction="add")  # (n*C, 1)
                grid = g.op("Reshape", [grid, g.const([-1, C], "shape", np.int64)])
                a = g.op("Relu", [lin(qdq(grid, "occ"), w_po, b_pool)])
            else:
                pj_in = g.op("Compress", [pj, inside], axis=0)
                feats_h = g.op("Gather", [h, pj_in], axis=0)  # (P_in, H)
                shape_h = g.op("Concat", [g.op("Mul", [n_vec, g.const([C], "c", np.int64)]),
                                          g.const([H], "hd", np.int64)], axis=0)
                zeros_h = g.op("ConstantOfShape", [shape_h], value=numpy_helper.from_array(np.zeros(1, np.float32)))
                grid_h = g.op("ScatterND", [zeros_h, idx_in, feats_h], reduction="add")  # (n*C, H)
                grid_h = g.op("Reshape", [grid_h, g.const([-1, C * H], "shape", np.int64)])
                pre = lin(qdq(grid_h, "grid_h"), w_ph, b_pool)
                if cfg.pool_motion:
                    vel = squeeze(col(disp, t, 1), 1)  # (n, 2)
                    v = g.op("Gather", [vel, pj], axis=0)
                    vx, vy = col(v, 0, 1), col(v, 1, 1)
                    rvx = g.op("Mul", [g.op("Add", [g.op("Mul", [cos_i, vx]), g.op("Mul", [sin_i, vy])]), inv_ds])
                    rvy = g.op("Mul", [g.op("Sub", [g.op("Mul", [cos_i, vy]), g.op("Mul", [sin_i, vx])]), inv_ds])
                    ones = g.op("Cast", [g.op("Unsqueeze", [inside, g.const([1], "ax", np.int64)])],
                                to=TensorProto.FLOAT)
                    motion = g.op("Concat", [g.op("Mul", [lx, inv_cell]), g.op("Mul", [ly, inv_cell]), rvx, rvy,
                                             ones], axis=1)  # (P, 5)
                    motion = g.op("Compress", [motion, inside], axis=0)
                    shape_m = g.op("Concat", [g.op("Mul", [n_vec, g.const([C], "c", np.int64)]),
                                              g.const([MOTION_FEATURES], "mf", np.int64)], axis=0)
                    zeros_m = g.op("ConstantOfShape", [shape_m],
                                   value=numpy_helper.from_array(np.zeros(1, np.float32)))
                    grid_m = g.op("ScatterND", [zeros_m, idx_in, motion], reduction="add")
                    grid_m = g.op("Reshape", [grid_m, g.const([-1, C * MOTION_FEATURES], "shape", np.int64)])
                    pre = g.op("Add", [pre, lin(qdq(grid_m, "grid_m"), w_pm, None)])
                a = g.op("Relu", [pre])
            gates = g.op("Add", [gates, lin(qdq(a, "a"), w_ia, None)])
        hq = qdq(h, "h")
        gates = g.op("Add", [g.op("Add", [gates, lin(hq, w_hh, None)]), b_lstm])
        gi, gf, gg, go = g.op("Split", [gates], "gate", n_out=4, axis=1, num_outputs=4)
        c = g.op("Add", [g.op("Mul", [g.op("Sigmoid", [gf]), c]),
                         g.op("Mul", [g.op("Sigmoid", [gi]), g.op("Tanh", [gg])])])
        h = g.op("Mul", [g.op("Sigmoid", [go]), g.op("Tanh", [c])])
    out = lin(qdq(h, "h"), W.matrix("head"), g.const(tensors["head.bias"], "b_head"))
    out = g.op("Reshape", [out, g.const([0, L, 5], "shape", np.int64)])  # (n, L, 5)

    def feat(lo, hi):
        return g.op("Slice", [out, g.const([lo], "s", np.int64), g.const([hi], "e", np.int64),
                              g.const([2], "ax", np.int64)])

    ds = g.const(cfg.disp_scale_m, "ds")
    base = squeeze(col(x_all, T1 - 1, 1), 1) if cfg.residual_cv else None  # (n, 2)
    k = g.const(np.arange(1, L + 1, dtype=np.float32).reshape(1, L, 1), "k")
    dmu = feat(0, 2)
    mu = g.op("Mul", [g.op("Add", [g.op("Mul", [k, g.op("Unsqueeze", [base, g.const([1], "ax", np.int64)])]), dmu])
                      if base is not None else dmu, ds])  # (n, L, 2)
    sigma = g.op("Mul", [g.op("Exp", [g.op("Clip", [feat(2, 4), g.const(-6.0, "lo"), g.const(6.0, "hi")])]), ds])
    rho = g.op("Mul", [g.op("Tanh", [squeeze(feat(4, 5), 2)]), g.const(0.95, "rho_lim")])
    cos3 = g.op("Unsqueeze", [cos, g.const([2], "ax", np.int64)])  # (n, 1, 1)
    sin3 = g.op("Unsqueeze", [sin, g.const([2], "ax", np.int64)])
    mux, muy = col(mu, 0, 2), col(mu, 1, 2)  # (n, L, 1)
    wx = g.op("Sub", [g.op("Mul", [cos3, mux]), g.op("Mul", [sin3, muy])])
    wy = g.op("Add", [g.op("Mul", [sin3, mux]), g.op("Mul", [cos3, muy])])
    pred = g.op("Add", [g.op("Unsqueeze", [last_pos, g.const([1], "ax", np.int64)]),
                        g.op("Concat", [wx, wy], axis=2)])
    g.nodes.append(helper.make_node("Identity", [pred], ["pred"]))
    g.nodes.append(helper.make_node("Identity", [sigma], ["sigma"]))
    g.nodes.append(helper.make_node("Identity", [rho], ["rho"]))
    inputs = [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["n", obs_len, 2])]
    if cfg.pooling != "none":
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
