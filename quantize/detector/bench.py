"""The detector in `sgnav bench runtime --detector`: the edge runtime against PyTorch and ONNX Runtime.

One call = one camera frame -> Detections: input tensor, network, decoding + NMS (edge.perception.detector_decode,
the same NumPy code for every runtime), on the same weights:

    edge-int8      edge.Detector on the int8 detector file (models/detector.sgm if made from this checkpoint,
                   else the same bytes built in memory), float activations (the shipped mode)
    edge-int8-act  the same int8 weights with int8 activations (calibrated scales)
    edge-fp32      edge.Detector on the float checkpoint's weights
    torch-fp32     the PyTorch DetectorNet (BN folded), eager, NCHW
    torch-fp32-cl  the same, channels_last (weights and input), often 2-4x faster on CPU
    ort-fp32       ONNX Runtime on quantize.detector.onnx_export's float graph
    ort-int8       ONNX Runtime on the int8 QDQ graph (the file's int8 weights, calibrated activations)

Frames: the first test frames of the detector dataset (real peaks for the decoder), cycled; random frames
when there is no dataset (said in the output). Timed round-robin, rep by rep (order reversed every other
rep), so background load falls on all runtimes alike. Rows carry "model": "detector".
"""

from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np

from edge.model_file import ModelFile, decode_model_bytes
from edge.perception.detector import Detector
from edge.perception.detector_config import conv_layout
from edge.perception.detector_decode import decode
from edge.perception.detector_input import preprocess_into
from quantize.detector.convert import (
    DEFAULT_CHECKPOINT,
    DEFAULT_DATASET,
    DEFAULT_OUT,
    calibrate,
    calibration_frames,
    config_path,
    file_sha256,
    float_tensors,
    load_float_net,
    net_bytes,
    read_config,
)
from quantize.predictor.runtimes import matmul_paths, ort_session

RUNTIMES = ("edge-int8", "edge-int8-act", "edge-fp32", "torch-fp32", "torch-fp32-cl", "ort-fp32", "ort-int8")
EDGE_RUNTIMES = ("edge-int8", "edge-int8-act", "edge-fp32")
WARMUP = 5
SCENE = "frame"


def conv_gflop(config) -> float:
    """Multiply-adds x 2 of one forward pass (convs only; pools and decoding are not counted)."""
    total, h, w = 0, config.height_px, config.width_px
    for spec in conv_layout(config):
        h, w = h // spec.stride, w // spec.stride
        total += 2 * h * w * spec.k_in * spec.out_channels
    return total / 1e9


def bench_frames(dataset: Path, config, n: int) -> tuple[np.ndarray, np.ndarray | None, str]:
    try:
        from training.detector.data import DatasetError, DetectorFrames  # deferred: pulls torch

        frames = DetectorFrames.load(Path(dataset), "test", max_frames=n)
        rgb = np.ascontiguousarray(frames.rgb[:n])
        depth = np.stack([frames.depth_m(i) for i in range(len(rgb))])
        what = f"{len(rgb)} test frames of {Path(dataset).name}"
    except (DatasetError, OSError):
        rng = np.random.default_rng(0)
        rgb = rng.integers(0, 256, (n, config.height_px, config.width_px, 3), dtype=np.uint8)
        depth = rng.uniform(0.3, 12.0, (n, config.height_px, config.width_px)).astype(np.float32)
        what = f"{n} random frames (no detector dataset at {dataset})"
    if rgb.shape[1:3] != (config.height_px, config.width_px):
        raise ValueError(
            f"dataset frames are {rgb.shape[1:3]}, the detector takes {config.height_px}x{config.width_px}"
        )
    return rgb, (depth if config.in_channels == 4 else None), what


def _calibration_scales(net, config, dataset: Path, frames_rgb, frames_depth) -> tuple[dict, str]:
    """Activation scales for the int8-activation runtimes, calibrated on the dataset's frames (or, with no
    dataset, on the bench frames), and what they were calibrated on."""
    from training.detector.data import DatasetError  # deferred: pulls torch

    try:
        calib_rgb, calib_depth, calib_what = calibration_frames(dataset, 200)
    except (DatasetError, OSError) as e:  # no dataset: calibrate on the bench frames (said in the output)
        calib_rgb, calib_depth, calib_what = frames_rgb, frames_depth, f"the bench frames ({type(e).__name__})"
    scales, _ = calibrate(net, calib_rgb, calib_depth if config.in_channels == 4 else None, 99.99)
    return scales, calib_what


def _int8_detector_file(net, checkpoint: Path, shipped: Path, ck_sha: str):
    """The int8 detector file: the shipped one when it was made from this checkpoint (float activations),
    else the same bytes built in memory. -> (where it came from, ModelFile)."""
    in_memory = net_bytes(net, "float32", {}, ck_sha, file_sha256(config_path(checkpoint)))
    source, blob = "in memory (same bytes as `sgnav quantize --detector` writes)", in_memory
    if shipped.is_file():
        det = Detector.load(shipped)
        if det.meta["source"]["checkpoint_sha256"] == ck_sha and det.activations == "float32":
            source, blob = str(shipped), shipped.read_bytes()
    return source, decode_model_bytes(blob, where=source)


def _edge_detectors(net, int8_file, scales: dict) -> dict:
    """The edge runtime's detectors: the int8 file, its weights with int8 activations, float weights."""
    return {
        "edge-int8": Detector(int8_file),
        "edge-int8-act": Detector(decode_model_bytes(net_bytes(net, "int8", scales), where="<int8 activations>")),
        "edge-fp32": Detector(
            ModelFile(meta=int8_file.meta, tensors=float_tensors(net), sha256="", version=1, path="<float32 weights>")
        ),
    }


def _torch_factories(net, config, dcfg) -> dict:
    """torch-fp32 (NCHW) and torch-fp32-cl (channels_last weights and input): threads -> run(rgb, depth)."""
    import torch  # optional heavy dep (the train extra)

    from training.models.detector import preprocess_torch  # deferred: pulls torch

    def torch_run(rgb, depth):
        with torch.no_grad():
            d = torch.from_numpy(depth[None]) if depth is not None else None
            head = net(preprocess_torch(torch.from_numpy(rgb[None]), d, config))[0].numpy()
        return decode(head, config, dcfg)

    net_cl = copy.deepcopy(net).to(memory_format=torch.channels_last)

    def torch_cl_run(rgb, depth):
        with torch.no_grad():
            d = torch.from_numpy(depth[None]) if depth is not None else None
            x = preprocess_torch(torch.from_numpy(rgb[None]), d, config).contiguous(memory_format=torch.channels_last)
            head = net_cl(x)[0].contiguous().numpy()
        return decode(head, config, dcfg)

    return {"torch-fp32": lambda threads: torch_run, "torch-fp32-cl": lambda threads: torch_cl_run}


def _ort_factory(graph_bytes: bytes, config, dcfg):
    """threads -> run(rgb, depth) on an ONNX Runtime session of the graph (one session per thread count)."""
    sessions = {}

    def for_threads(threads: int):
        if threads not in sessions:
            sessions[threads] = ort_session(graph_bytes, threads)
        sess = sessions[threads]
        x = np.empty((1, config.in_channels, config.height_px, config.width_px), np.float32)

        def run(rgb, depth):
            preprocess_into(rgb, depth, config, x[0])
            return decode(sess.run(["head"], {"x": x})[0][0], config, dcfg)

        return run

    return for_threads


def build_detector_runtimes(
    checkpoint: Path | None, models_root: Path | None, dataset: Path, frames_rgb, frames_depth, which=RUNTIMES
):
    """-> (factories {runtime: threads -> callable(rgb, depth) -> Detections}, info dict)."""
    from quantize.detector.onnx_export import build_detector_onnx  # deferred: pulls onnx

    checkpoint = Path(checkpoint or DEFAULT_CHECKPOINT)
    shipped = Path(models_root) / "detector.sgm" if models_root else DEFAULT_OUT
    net, config = load_float_net(checkpoint)
    ck_sha = file_sha256(checkpoint)
    scales, calib_what = _calibration_scales(net, config, dataset, frames_rgb, frames_depth)
    source, int8_file = _int8_detector_file(net, checkpoint, shipped, ck_sha)
    edge = _edge_detectors(net, int8_file, scales)
    dcfg = edge["edge-int8"].decode_config
    factories = {name: (lambda d: lambda threads: d.detect)(det) for name, det in edge.items()}
    factories.update(_torch_factories(net, config, dcfg))
    factories["ort-fp32"] = _ort_factory(build_detector_onnx(float_tensors(net), config).SerializeToString(),
                                         config, dcfg)
    factories["ort-int8"] = _ort_factory(
        build_detector_onnx(dict(int8_file.tensors), config, act_scales=scales).SerializeToString(), config, dcfg
    )
    info = {
        "checkpoint": str(checkpoint),
        "edge_int8_file": source,
        "calibration": calib_what,
        "config": config,
        "edge": edge,
        "gflop": conv_gflop(config),
    }
    return {k: v for k, v in factories.items() if k in which}, info


def _time_runtimes(fns: dict, runtimes: tuple[str, ...], rgb, depth, reps: int) -> dict[str, list[float]]:
    """WARMUP untimed calls of each runtime, then reps timed rounds (ms), round-robin over the runtimes
    (order reversed every other rep), cycling through the frames."""
    times = {name: [] for name in runtimes}
    for k in range(WARMUP):
        for fn in fns.values():
            fn(rgb[k % len(rgb)], None if depth is None else depth[k % len(rgb)])
    for r in range(reps):
        i = r % len(rgb)
        d = None if depth is None else depth[i]
        for name in runtimes if r % 2 == 0 else runtimes[::-1]:
            t0 = time.perf_counter_ns()
            fns[name](rgb[i], d)
            times[name].append((time.perf_counter_ns() - t0) / 1e6)
    return times


def _thread_rows(times: dict[str, list[float]], runtimes: tuple[str, ...], threads: int, config, gflop: float,
                 peaks: dict[int, float] | None) -> list[dict]:
    """One row per runtime at this thread count: percentiles, GFLOP/s, ratio to the fastest non-edge peer."""
    peers = [float(np.median(times[n])) for n in runtimes if n not in EDGE_RUNTIMES]
    best = min(peers) if peers else None
    rows = []
    for name in runtimes:
        t = np.asarray(times[name])
        p50 = float(np.median(t))
        row = {
            "model": "detector",
            "scene": SCENE,
            "n": 1,
            "threads": threads,
            "runtime": name,
            "p50_ms": p50,
            "p99_ms": float(np.percentile(t, 99)),
            "min_ms": float(t.min()),
            "width_px": config.width_px,
            "height_px": config.height_px,
            "dense_gflop": gflop,
            "gflops": gflop / (p50 / 1e3),
            "ratio_to_fastest_peer": p50 / best if best else None,
        }
        if peaks and threads in peaks:
            row["peak_fraction"] = row["gflops"] / peaks[threads]
        rows.append(row)
    return rows


def _bench_doc(what: str, info: dict, config, decode_ms: dict) -> dict:
    """The "detector" block: frames, files, calibration, decode time and the matmul paths at the largest conv."""
    biggest = max(conv_layout(config), key=lambda s: s.k_in)
    hg, wg = config.grid_hw
    return {
        "frames": what,
        "checkpoint": info["checkpoint"],
        "edge_int8_file": info["edge_int8_file"],
        "calibration": info["calibration"],
        "dense_gflop": info["gflop"],
        "decode_ms_p50": decode_ms,
        "config": {k: list(v) if isinstance(v, tuple) else v for k, v in config.to_dict().items()},
        "matmul_paths": matmul_paths(hg * wg, biggest.k_in, biggest.out_channels, reps=10),
        "notes": "one call = frame -> Detections (input tensor, net, decode + NMS); ratio = p50 / fastest "
        "peer's p50 (peers: torch-fp32, torch-fp32-cl, ort-fp32, ort-int8); matmul paths at the largest conv",
    }


def run_detector_bench(
    threads_list: list[int],
    reps: int,
    checkpoint: Path | None = None,
    models_root: Path | None = None,
    dataset: Path | None = None,
    n_frames: int = 20,
    runtimes: tuple[str, ...] = RUNTIMES,
    peaks: dict[int, float] | None = None,
    progress=print,
) -> dict:
    """-> {"rows": [...], "detector": {...}} (rows in the predictor bench's row format, "model": "detector")."""
    import torch  # optional heavy dep (the train extra)
    from threadpoolctl import threadpool_limits  # optional dep (the dev extra)

    dataset = Path(dataset or DEFAULT_DATASET)
    config = read_config(config_path(Path(checkpoint or DEFAULT_CHECKPOINT)))
    rgb, depth, what = bench_frames(dataset, config, n_frames)
    factories, info = build_detector_runtimes(checkpoint, models_root, dataset, rgb, depth, runtimes)
    rows, decode_ms = [], {}
    torch_threads = torch.get_num_threads()
    for threads in threads_list:
        torch.set_num_threads(threads)
        with threadpool_limits(limits=threads, user_api="blas"):
            fns = {name: factories[name](threads) for name in runtimes}
            times = _time_runtimes(fns, runtimes, rgb, depth, reps)
            if "edge-int8" in runtimes:
                decode_ms[str(threads)] = _decode_time(info["edge"]["edge-int8"], rgb, depth, reps)
        rows += _thread_rows(times, runtimes, threads, config, info["gflop"], peaks)
        progress(f"  detector, {threads} thread(s) done")
    torch.set_num_threads(torch_threads)
    return {"rows": rows, "detector": _bench_doc(what, info, config, decode_ms)}


def _decode_time(det, rgb, depth, reps: int) -> float:
    heads = [det.forward(rgb[i], None if depth is None else depth[i]).copy() for i in range(len(rgb))]
    ts = []
    for r in range(reps):
        t0 = time.perf_counter_ns()
        decode(heads[r % len(heads)], det.config, det.decode_config)
        ts.append((time.perf_counter_ns() - t0) / 1e6)
    return float(np.median(ts))


def format_detector_report(rows: list[dict], doc: dict) -> str:
    rows = [r for r in rows if r["model"] == "detector"]
    if not rows:
        return ""
    names = [n for n in RUNTIMES if any(r["runtime"] == n for r in rows)]
    c = doc["config"]
    lines = [
        f"detector {c['width_px']}x{c['height_px']}, in_channels {c['in_channels']}, "
        f"{doc['dense_gflop'] * 1e3:.0f} MFLOP (convs); frames: {doc['frames']}",
        f"edge-int8 file: {doc['edge_int8_file']}; int8 activations calibrated on {doc['calibration']}",
        "p50 ms (p99 ms) per frame -> Detections, GFLOP/s at p50, min ms (the least loaded rep);",
        "ratio = p50 / fastest peer's p50 (peers: torch-fp32[-cl], ort-fp32, ort-int8)",
    ]
    head = f"{'thr':>3s} " + " ".join(f"{n:>17s}" for n in names)
    lines += ["", head, "-" * len(head)]
    for threads in sorted({r["threads"] for r in rows}):
        g = {r["runtime"]: r for r in rows if r["threads"] == threads}
        lines.append(
            f"{threads:3d} " + " ".join(f"{g[n]['p50_ms']:6.2f} ({g[n]['p99_ms']:6.2f})".rjust(17) for n in names)
        )
        lines.append(
            f"{'':3s} "
            + " ".join(
                (f"x{g[n]['ratio_to_fastest_peer']:.2f}" if g[n]["ratio_to_fastest_peer"] else "-").rjust(17)
                for n in names
            )
        )
        lines.append(f"{'':3s} " + " ".join(f"{g[n]['gflops']:6.1f} GFLOP/s".rjust(17) for n in names))
        lines.append(f"{'':3s} " + " ".join(f"min {g[n]['min_ms']:6.2f}".rjust(17) for n in names))
    lines.append(
        "decode + NMS alone (edge, p50 ms): "
        + ", ".join(f"{v:.3f} on {t} thread(s)" for t, v in doc["decode_ms_p50"].items())
    )
    lines.append("matmul path at the largest conv (1 thread):")
    for m in doc["matmul_paths"]:
        exact = "" if m["exact"] is None else ("  exact" if m["exact"] else "  NOT exact")
        lines.append(f"  {m['path']:38s} {m['shape']}  {m['us']:8.1f} us  {m['gop_s']:7.1f} GOP/s{exact}")
    return "\n".join(lines)
