"""The detector as ONNX graphs, float32 and int8 QDQ, of the same weights (peers in `sgnav bench runtime`).

    graph = build_detector_onnx(tensors, config)                       # float: Conv weights = scale * Wq
    graph = build_detector_onnx(tensors, config, act_scales=scales)    # int8 QDQ

Written node by node with `onnx.helper` from the detector file's tensors (edge.perception.detector_file layout);
float32 files (weight_q float, weight_scale 1) give the float checkpoint's graph. The graph is the
PyTorch formulation, NCHW:

    input  x     float32 (1, C_in, H, W)   the preprocessed frame (edge.perception.detector_input.preprocess)
    output head  float32 (1, 10, Hg, Wg)   raw head output

    Conv + Relu per conv of conv_layout; SPP = Concat(x, MaxPool_k(x) ...) between the backbone and neck.

int8 QDQ: every weight is the file's int8 tensor behind a per-output-channel DequantizeLinear; every conv
input but the stem's gets a per-tensor QuantizeLinear/DequantizeLinear pair with the calibrated scale
s_x (quantize.detector.convert.calibrate) and a uint8 zero point 0: post-ReLU values are >= 0, so this
is the edge runtime's grid clip(rint(x / s_x), 0, 127) (except that uint8 saturates at 255, not 127) and
lets ONNX Runtime drop the ReLU and fuse DQ -> Conv -> Q into QLinearConv (measured: 5 QLinearConv, a
QLinearConcat, uint8 max-pools). Biases are int32 on the accumulator's grid s_x * s_w, as QDQ tools
write them (a float bias blocks the fusion); the stem's input stays float.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from onnx import TensorProto, helper

from edge.int8_scheme import dequantize_weight
from edge.model_file import read_model_file
from edge.perception.detector_config import OUT_CHANNELS, ConvSpec, DetectorConfig, conv_layout
from quantize.detector.convert import calibrate, calibration_frames, float_tensors, load_float_net
from quantize.predictor.onnx_export import Graph

OPSET = 21
IR_VERSION = 10


def _weight(g: Graph, spec: ConvSpec, q: np.ndarray, s: np.ndarray, int8: bool) -> str:
    """(C_out, C_in, k, k) conv weight from the file's (C_out, k * k * C_in) im2col matrix."""
    k = spec.kernel

    def to_oihw(m: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray(m.reshape(spec.out_channels, k, k, spec.in_channels).transpose(0, 3, 1, 2))

    if not int8:
        return g.const(to_oihw(dequantize_weight(q, s)), spec.name + "_w")
    wq = g.const(to_oihw(np.asarray(q, np.int8)), spec.name + "_wq", np.int8)
    ws = g.const(np.asarray(s, np.float32), spec.name + "_ws")
    wz = g.const(np.zeros(spec.out_channels, np.int8), spec.name + "_wz", np.int8)
    return g.op("DequantizeLinear", [wq, ws, wz], spec.name + "_wdq", axis=0)


def _qdq(g: Graph, x: str, scale: float, hint: str) -> str:
    s = g.const(np.float32(scale), hint + "_s")
    z = g.const(np.uint8(0), hint + "_z", np.uint8)
    return g.op("DequantizeLinear", [g.op("QuantizeLinear", [x, s, z], hint + "_q"), s, z], hint + "_dq")


def build_detector_onnx(
    tensors: dict[str, np.ndarray],
    config: DetectorConfig,
    name: str = "detector",
    act_scales: dict[str, float] | None = None,
) -> onnx.ModelProto:
    """The detector graph; with `act_scales` ({conv name: s_x} for every conv but the stem) the int8 QDQ one."""
    int8 = act_scales is not None
    if int8 and any(tensors[f"{s.name}.weight_q"].dtype != np.int8 for s in conv_layout(config)):
        raise ValueError("build_detector_onnx: the int8 QDQ graph needs int8 weight tensors (a detector file's)")
    g = Graph()
    x = "x"
    specs = conv_layout(config)
    n_back = len(config.widths) + config.extra_convs
    for i, spec in enumerate(specs):
        if int8 and spec.name != "stem":
            x = _qdq(g, x, act_scales[spec.name], spec.name + "_in")
        w = _weight(g, spec, tensors[f"{spec.name}.weight_q"], tensors[f"{spec.name}.weight_scale"], int8)
        bias = np.asarray(tensors[f"{spec.name}.bias"], np.float32)
        if int8 and spec.name != "stem":  # int32 bias on the accumulator's grid s_x * s_w, as QDQ tools write it
            b_scale = (np.float32(act_scales[spec.name]) * tensors[f"{spec.name}.weight_scale"]).astype(np.float32)
            bq = g.const(np.rint(bias.astype(np.float64) / b_scale).astype(np.int32), spec.name + "_bq", np.int32)
            bz = g.const(np.zeros(spec.out_channels, np.int32), spec.name + "_bz", np.int32)
            b = g.op("DequantizeLinear", [bq, g.const(b_scale, spec.name + "_bs"), bz], spec.name + "_bdq", axis=0)
        else:
            b = g.const(bias, spec.name + "_b")
        p = spec.kernel // 2
        x = g.op("Conv", [x, w, b], spec.name, kernel_shape=[spec.kernel] * 2, strides=[spec.stride] * 2, pads=[p] * 4)
        if spec.relu:
            x = g.op("Relu", [x], spec.name + "_relu")
        if i == n_back - 1:
            src = _qdq(g, x, act_scales["neck"], "spp_in") if int8 else x
            branches = [src]
            for k in config.spp_pools:
                pool = g.op("MaxPool", [src], f"spp{k}", kernel_shape=[k, k], strides=[1, 1], pads=[k // 2] * 4)
                branches.append(_qdq(g, pool, act_scales["neck"], f"spp{k}") if int8 else pool)
            x = g.op("Concat", branches, "spp", axis=1)
    g.nodes.append(helper.make_node("Identity", [x], ["head"], name="head"))
    hg, wg = config.grid_hw
    graph = helper.make_graph(
        g.nodes,
        name,
        [
            helper.make_tensor_value_info(
                "x", TensorProto.FLOAT, [1, config.in_channels, config.height_px, config.width_px]
            )
        ],
        [helper.make_tensor_value_info("head", TensorProto.FLOAT, [1, OUT_CHANNELS, hg, wg])],
        initializer=g.inits,
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", OPSET)], producer_name="sgnav")
    model.ir_version = IR_VERSION
    onnx.checker.check_model(model)
    return model


def export_detector_onnx(checkpoint: Path, model_file: Path, onnx_dir: Path, options) -> dict:
    """Write <onnx_dir>/detector.fp32.onnx (the float checkpoint) and detector.int8.onnx (the model file's int8
    weights, activation scales calibrated on the dataset as `--activations int8` would); -> {kind: path, bytes}."""
    net, config = load_float_net(checkpoint)
    rgb, depth, _ = calibration_frames(options.dataset, options.calib_frames)
    scales, _ = calibrate(net, rgb, depth, options.calib_percentile)
    graphs = {
        "fp32": build_detector_onnx(float_tensors(net), config, "detector_fp32"),
        "int8": build_detector_onnx(
            dict(read_model_file(model_file).tensors), config, "detector_int8", act_scales=scales
        ),
    }
    onnx_dir = Path(onnx_dir)
    onnx_dir.mkdir(parents=True, exist_ok=True)
    out = {}
    for kind, graph in graphs.items():
        path = onnx_dir / f"detector.{kind}.onnx"
        onnx.save_model(graph, path)
        out[kind] = {"path": str(path), "bytes": path.stat().st_size}
    return out
