"""`sgnav bench runtime`: the edge runtime against PyTorch and ONNX Runtime on the same trained model.

One full prediction = SG-LSTM entity formation + observe + predict for every
pedestrian of one scene (`quantize.predictor.runtimes`: edge-int8, edge-fp32,
torch-fp32, torch-dynamic-int8, ort-fp32, ort-int8). Scenes: synthetic scenes
of 10, 50, 100, 200 pedestrians (40 % in groups of 2-4,
`training.studies.scenes_synthetic`) and the densest real univ test windows (labels
from the online detector on the observed window, computed outside the timed
call). Runtimes are timed round-robin, rep by rep, so background load falls
on all of them alike; BLAS threads are set with threadpoolctl, torch with
set_num_threads, ONNX Runtime per session (intra-op spinning off).

Prints median / p99 ms, each runtime's median over the fastest peer's
(peers = the four non-edge runtimes), achieved GFLOP/s of the dense
formulation's nominal FLOPs against the measured sgemm peak, the SG-LSTM /
S-LSTM time ratio, the matmul-path study (float32 BLAS on int8-valued data vs
integer np.matmul) and the int8-activation variant of the edge runtime.
Benchmarks print; tests never assert times.

`--detector` adds the detector (`quantize.detector.bench`: one 320x240 frame -> Detections, edge int8 /
int8-activation / fp32 NumPy, PyTorch eager fp32, ONNX Runtime fp32 and int8 QDQ on the same weights) as
rows with "model": "detector" in the same row list; alone it times only the detector (pass --models too
for both).

The range detector (`quantize.bench_range`: one LiDAR sweep of students03's busiest step -> people, one
thread, p50 against its 1 ms target) runs with the models (a few seconds; `--no-range` leaves it out) and
goes to the JSON's "range_detector"; `--range` alone times only it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from edge.grouping.online import detect_window_labels
from edge.int8_scheme import INT8_SITES
from edge.model_file import decode_model_bytes, encode_model_bytes
from edge.paths import MODELS_DIR, model_path
from edge.predict.predictor import Int8Predictor, form_entities
from quantize.bench_range import format_range_report, run_range_bench
from quantize.detector.bench import format_detector_report, run_detector_bench
from quantize.predictor.runtimes import EDGE_RUNTIMES, RUNTIMES, build_runtimes, matmul_paths
from training.data.protocols import get_protocol
from training.studies.bench_predictors import above_floor, densest_univ_windows
from training.studies.scenes_synthetic import synthetic_scene

SYNTHETIC_N = (10, 50, 100, 200)
WARMUP = 3


def sgemm_peak_gflops(threads: int, size: int = 1024, reps: int = 5) -> float:
    from threadpoolctl import threadpool_limits  # optional dep (the dev extra)

    a = np.random.default_rng(0).standard_normal((size, size)).astype(np.float32)
    b = np.random.default_rng(1).standard_normal((size, size)).astype(np.float32)
    out = np.empty_like(a)
    best = np.inf
    with threadpool_limits(limits=threads, user_api="blas"):
        np.matmul(a, b, out=out)
        for _ in range(reps):
            t0 = time.perf_counter_ns()
            np.matmul(a, b, out=out)
            best = min(best, time.perf_counter_ns() - t0)
    return 2.0 * size**3 / best


def _scenes(obs_len: int, sizes: list[int], dense_windows: int):
    scenes = []  # (kind, obs, labels)
    for obs in densest_univ_windows(obs_len, dense_windows) if dense_windows else []:
        scenes.append(("univ-dense", obs, detect_window_labels(obs)))
    for n in sizes:
        obs, labels = synthetic_scene(n, obs_len, seed=n)
        scenes.append(("synthetic", obs, labels))
    return scenes


def _time_group(fns: dict, obs, labels, dt_s: float, reps: int) -> dict:
    """Round-robin timing of every callable on one scene (order reversed every other rep): key -> ms per rep."""
    out = {name: [] for name in fns}
    for _ in range(WARMUP):
        for fn in fns.values():
            fn(obs, labels, dt_s)
    for r in range(reps):
        names = list(fns) if r % 2 == 0 else list(fns)[::-1]
        for name in names:
            t0 = time.perf_counter_ns()
            fns[name](obs, labels, dt_s)
            out[name].append((time.perf_counter_ns() - t0) / 1e6)
    return out


def _int8_activation_predictor(mr, split: str, protocol: str, calib_windows: int):
    """The same int8 weights as an edge file with int8 activations (scales calibrated on training data)."""
    from quantize.predictor.calibrate import calibrate, training_windows  # deferred: pulls torch

    scales, record = calibrate(mr.net, mr.model, training_windows(split, protocol), calib_windows, 99.99)
    meta = dict(mr.int8_file.meta)
    meta["quant"] = dict(meta["quant"], activations="int8", activation_scales={k: scales[k] for k in INT8_SITES},
                         calibration={"windows": record["windows"], "percentile": record["percentile"]})
    return Int8Predictor(decode_model_bytes(encode_model_bytes(dict(mr.int8_file.tensors), meta),
                                        where="<int8 activations, in memory>"))


def run_bench(models: list[str], protocol: str, split: str, threads_list: list[int], reps: int, sizes: list[int],
              dense_windows: int, runtimes: tuple[str, ...], checkpoint_root: Path | None = None,
              models_root: Path | None = None, activation_study: bool = True, progress=print,
              calib_windows: int = 500) -> dict:
    import torch  # optional heavy dep (the train extra)
    from threadpoolctl import threadpool_limits  # optional dep (the dev extra)

    proto = get_protocol(protocol)
    scenes = _scenes(proto.obs_len, sizes, dense_windows)
    peaks = {t: sgemm_peak_gflops(t) for t in threads_list}
    rows, sources = [], {}
    activation_rows = []
    built = {}
    for model in models:
        mr = build_runtimes(model, split, protocol, checkpoint_root, models_root, which=runtimes,
                            calib_windows=calib_windows)
        built[model] = mr
        sources[model] = {"weights": mr.weights, "edge_int8_file": mr.edge_source}
    agents = {m: [mr.agents(obs, labels, 0.4) for _, obs, labels in scenes] for m, mr in built.items()}
    combos = [(m, r) for m in models for r in runtimes]
    for threads in threads_list:
        torch.set_num_threads(threads)
        with threadpool_limits(limits=threads, user_api="blas"):
            # every (model, runtime) in one round-robin per scene: load changes hit all of them alike
            fns = {(m, r): built[m].factories[r](threads) for m, r in combos}
            buckets: dict[tuple[str, int], dict] = {}  # (scene kind, n or -1 for univ-dense) -> times
            for s_idx, (kind, obs, labels) in enumerate(scenes):
                r = max(reps // max(dense_windows, 1), 5) if kind == "univ-dense" else reps
                times = _time_group(fns, obs, labels, 0.4, r)
                b = buckets.setdefault((kind, obs.shape[0] if kind == "synthetic" else -1),
                                       {"times": {c: [] for c in combos}, "n": [], "scenes": []})
                b["n"].append(obs.shape[0])
                b["scenes"].append(s_idx)
                for c in combos:
                    b["times"][c] += times[c]
            for (kind, _), b in buckets.items():
                n = int(round(np.mean(b["n"])))
                for model, name in combos:
                    mr = built[model]
                    n_agents = float(np.mean([agents[model][k] for k in b["scenes"]]))
                    gflop = float(np.mean([mr.dense_gflop(agents[model][k]) for k in b["scenes"]]))
                    t = np.asarray(b["times"][(model, name)])
                    p50 = float(np.median(t))
                    rows.append({"model": model, "scene": kind, "n": n, "threads": threads, "runtime": name,
                                 "p50_ms": p50, "p99_ms": float(np.percentile(t, 99)), "agents": n_agents,
                                 "dense_gflop": gflop, "gflops": gflop / (p50 / 1e3),
                                 "peak_fraction": gflop / (p50 / 1e3) / peaks[threads]})
        progress(f"  {threads} thread(s) done")
    if activation_study and 1 in threads_list and "edge-int8" in runtimes:
        fns = {}
        for model, mr in built.items():
            p8 = _int8_activation_predictor(mr, split, protocol, calib_windows)
            fns[(model, "edge-int8")] = mr.factories["edge-int8"](1)
            fns[(model, "edge-int8-activations")] = (lambda pr: (lambda o, lab, dt: pr.predict(o, lab, dt)[0]))(p8)
        with threadpool_limits(limits=1, user_api="blas"):
            for kind, obs, labels in scenes:
                if kind == "synthetic":
                    times = _time_group(fns, obs, labels, 0.4, reps)
                    for (model, name), t in times.items():
                        activation_rows.append({"model": model, "scene": kind, "n": obs.shape[0], "threads": 1,
                                                "runtime": name, "p50_ms": float(np.median(t)),
                                                "p99_ms": float(np.percentile(t, 99))})
    _add_ratios(rows)
    entity_study = _entity_study(built, scenes, reps, _plain_lstm(split, protocol, models_root)) \
        if {"sg-lstm", "s-lstm"} <= set(built) and "edge-int8" in runtimes else None
    return {"entity_study": entity_study,"rows": rows, "sgemm_peak_gflops": peaks[threads_list[0]],
            "sgemm_peak_gflops_by_threads": {str(t): v for t, v in peaks.items()},
            "protocol": protocol, "split": split, "sources": sources, "matmul_paths": matmul_paths(),
            "int8_activation_rows": activation_rows,
            "env": {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OPENBLAS_CORETYPE")},
            "notes": "peers run the model's dense formulation (all ordered pairs, dense grid); ratio = p50 / "
                     "fastest peer's p50 (peers: torch-fp32, torch-dynamic-int8, ort-fp32, ort-int8)"}


def _plain_lstm(split: str, protocol: str, models_root: Path | None):
    """The shipped plain LSTM (no pooling) edge file of this split, for its per-call floor; None if absent."""
    path = model_path("lstm", split, protocol, Path(models_root or MODELS_DIR))
    return Int8Predictor.load(path) if path.is_file() else None


def _entity_study(built: dict, scenes: list, reps: int, plain=None) -> dict | None:
    """univ-dense: entities per pedestrian and the edge SG / S time ratio under the model's linking rule
    (detected labels must also move together, group_link_dv_mps) and under distance-only linking; plus each
    model's per-call floor (two people of a dense window, one label: every stage runs on almost no work)
    and the SG / S ratio of the time above it."""
    from threadpoolctl import threadpool_limits  # optional dep (the dev extra)

    dense = [(obs, labels) for kind, obs, labels in scenes if kind == "univ-dense"]
    if not dense:
        return None
    sg, s = built["sg-lstm"].edge["edge-int8"], built["s-lstm"].edge["edge-int8"]
    cfg = sg.config
    peds = sum(o.shape[0] for o, _ in dense)
    count = {}
    for rule, dv in (("model", cfg.group_link_dv_mps), ("distance_only", np.inf)):
        count[rule] = int(sum(int(form_entities(o, lab, 0.4, cfg.group_link_m, dv)[0].max()) + 1 for o, lab in dense))

    def all_windows(p, annotated):
        return lambda _o, _l, _dt: [p.predict(o, lab, 0.4, annotated=annotated) for o, lab in dense]

    pair, one_label = dense[0][0][:2], np.zeros(2, np.int64)

    def floor(p):
        return lambda _o, _l, _dt: [p.predict(pair, one_label, 0.4) for _ in dense]

    fns = {"s": all_windows(s, False), "sg_model_rule": all_windows(sg, False),
           "sg_distance_only": all_windows(sg, True), "s_floor": floor(s), "sg_floor": floor(sg)}
    if plain is not None:  # the LSTM steps alone: no grid, no pooling
        fns["lstm_floor"] = floor(plain)
    with threadpool_limits(limits=1, user_api="blas"):
        times = _time_group(fns, None, None, 0.4, max(reps // 4, 5))
    med = {k: float(np.median(v)) for k, v in times.items()}
    per_window = {k: v / len(dense) for k, v in med.items()}
    return {"windows": len(dense), "pedestrians": peds, "entities_model_rule": count["model"],
            "entities_distance_only": count["distance_only"], "link_dv_mps": cfg.group_link_dv_mps,
            "sg_over_s_model_rule": med["sg_model_rule"] / med["s"],
            "sg_over_s_distance_only": med["sg_distance_only"] / med["s"],
            "floor_ms": {"s-lstm": per_window["s_floor"], "sg-lstm": per_window["sg_floor"],
                         **({"lstm": per_window["lstm_floor"]} if plain is not None else {})},
            "window_ms": {"s-lstm": per_window["s"], "sg-lstm": per_window["sg_model_rule"]},
            "sg_over_s_above_floor": above_floor(med["s"], med["sg_model_rule"], med["s_floor"], med["sg_floor"])[0]}


def _add_ratios(rows: list[dict]) -> None:
    groups: dict[tuple, list[dict]] = {}
    for r in rows:
        groups.setdefault((r["model"], r["scene"], r["n"], r["threads"]), []).append(r)
    for group in groups.values():
        peers = [r["p50_ms"] for r in group if r["runtime"] not in EDGE_RUNTIMES]
        best = min(peers) if peers else None
        for r in group:
            r["ratio_to_fastest_peer"] = r["p50_ms"] / best if best else None


def format_report(doc: dict) -> str:
    rows = [r for r in doc["rows"] if r["model"] != "detector"]  # the detector has its own table
    runtimes = [r for r in RUNTIMES if any(x["runtime"] == r for x in rows)]
    lines = [f"protocol {doc['protocol']}, weights of split {doc['split']}; sgemm peak "
             + ", ".join(f"{v:.0f} GFLOP/s on {t} thread(s)" for t, v in doc["sgemm_peak_gflops_by_threads"].items()),
             "p50 ms (p99 ms) per full prediction; ratio = p50 / fastest peer; GFLOP/s of the dense formulation"]
    head = f"{'model':8s} {'scene':10s} {'n':>4s} {'thr':>3s} " + " ".join(f"{r:>19s}" for r in runtimes)
    lines += ["", head, "-" * len(head)]
    groups: dict[tuple, dict[str, dict]] = {}
    for r in rows:
        groups.setdefault((r["model"], r["scene"], r["n"], r["threads"]), {})[r["runtime"]] = r
    for (model, scene, n, threads), g in groups.items():
        cells = [f"{g[r]['p50_ms']:7.2f} ({g[r]['p99_ms']:7.2f})".rjust(19) for r in runtimes]
        lines.append(f"{model:8s} {scene:10s} {n:4d} {threads:3d} " + " ".join(cells))
        ratios = [(f"x{g[r]['ratio_to_fastest_peer']:.2f}" if g[r]["ratio_to_fastest_peer"] else "-").rjust(19)
                  for r in runtimes]
        lines.append(f"{'':8s} {'ratio':10s} {'':4s} {'':3s} " + " ".join(ratios))
        gf = [f"{g[r]['gflops']:6.1f} GF/s {100 * g[r]['peak_fraction']:4.1f}%".rjust(19) for r in runtimes]
        lines.append(f"{'':8s} {'GFLOP/s':10s} {'':4s} {'':3s} " + " ".join(gf))
    models = {r["model"] for r in rows}
    if {"sg-lstm", "s-lstm"} <= models:
        lines.append("")
        for (model, scene, n, threads), g in groups.items():
            if model != "sg-lstm":
                continue
            s = groups.get(("s-lstm", scene, n, threads))
            if s:
                for rt in ("edge-int8", "torch-fp32"):
                    if rt in g and rt in s:
                        lines.append(f"SG-LSTM / S-LSTM median, {rt}, {scene} n={n}, {threads} thread(s): "
                                     f"{g[rt]['p50_ms'] / s[rt]['p50_ms']:.2f}")
    es = doc.get("entity_study")
    if es:
        lines.append(f"univ-dense ({es['windows']} windows, {es['pedestrians']} pedestrians): SG-LSTM entities "
                     f"{es['entities_model_rule']} with the model's rule (detected labels within "
                     f"{es['link_dv_mps']} m/s), {es['entities_distance_only']} linked by distance only; edge "
                     f"SG / S time {es['sg_over_s_model_rule']:.2f} and {es['sg_over_s_distance_only']:.2f} (1 thread)")
        lines.append(f"per-call floor (2 people, 1 thread): S-LSTM {es['floor_ms']['s-lstm']:.2f} ms, SG-LSTM "
                     f"{es['floor_ms']['sg-lstm']:.2f} ms, against {es['window_ms']['s-lstm']:.2f} / "
                     f"{es['window_ms']['sg-lstm']:.2f} ms per dense window; SG / S of the time above the floor "
                     f"{es['sg_over_s_above_floor']:.2f}")
        if "lstm" in es["floor_ms"]:
            _, need = above_floor(es["window_ms"]["s-lstm"], es["window_ms"]["sg-lstm"], es["floor_ms"]["s-lstm"],
                                  es["floor_ms"]["sg-lstm"])
            lines.append(f"plain LSTM floor (no grid, no pooling): {es['floor_ms']['lstm']:.2f} ms; SG / S = 0.6 "
                         f"would need a common floor of {need:.2f} ms")
    lines += ["", "matmul path for int8 x int8 data (LSTM gate product, 1 thread):"]
    for m in doc["matmul_paths"]:
        exact = "" if m["exact"] is None else ("  exact" if m["exact"] else "  NOT exact")
        lines.append(f"  {m['path']:38s} {m['shape']}  {m['us']:8.1f} us  {m['gop_s']:7.1f} GOP/s{exact}")
    if doc["int8_activation_rows"]:
        lines += ["", "edge runtime, float vs int8 activations (1 thread, p50 ms):"]
        act: dict[tuple, dict[str, float]] = {}
        for r in doc["int8_activation_rows"]:
            act.setdefault((r["model"], r["n"]), {})[r["runtime"]] = r["p50_ms"]
        for (model, n), v in act.items():
            lines.append(f"  {model:8s} n={n:4d}  float activations {v['edge-int8']:6.2f}  int8 activations "
                         f"{v['edge-int8-activations']:6.2f}  (x{v['edge-int8-activations'] / v['edge-int8']:.2f})")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sgnav bench runtime", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--protocol", default="standard", choices=["standard", "paper"])
    p.add_argument("--split", default="eth", help="whose checkpoint to time (weights do not change timing)")
    p.add_argument("--models", default=None,
                   help="comma-separated: lstm, o-lstm, s-lstm, sg-lstm (default sg-lstm,s-lstm; none with --detector)")
    p.add_argument("--runtimes", default=",".join(RUNTIMES), help="comma-separated subset of " + ", ".join(RUNTIMES))
    p.add_argument("--threads", default="1,2", help="comma-separated thread counts")
    p.add_argument("--reps", type=int, default=40, help="timed predictions per synthetic scene and runtime")
    p.add_argument("--sizes", default=",".join(map(str, SYNTHETIC_N)), help="synthetic scene sizes")
    p.add_argument("--dense-windows", type=int, default=10, help="how many of the densest univ test windows")
    p.add_argument("--no-activation-study", action="store_true", help="skip the int8-activation edge variant")
    p.add_argument("--calib-windows", type=int, default=500, help="training windows calibrating int8 activations")
    p.add_argument("--checkpoints", type=Path, help="checkpoint root (default: checkpoints/)")
    p.add_argument("--models-dir", type=Path, help="edge model files (default: models/)")
    p.add_argument("--json", type=Path)
    p.add_argument("--detector", action="store_true",
                   help="time the detector (quantize.detector.bench) on <checkpoints>/detector/detector.pt")
    p.add_argument("--detector-reps", type=int, default=100, help="timed frames per detector runtime")
    p.add_argument("--dataset", type=Path, help="detector dataset for frames/calibration (default runs/detector_data)")
    p.add_argument("--range", action="store_true",
                   help="time the range detector on sim LiDAR sweeps (alone: only it; it also runs with the models)")
    p.add_argument("--no-range", action="store_true", help="leave the range detector out")
    p.add_argument("--range-reps", type=int, default=1000, help="timed sweeps of the range detector")
    args = p.parse_args(argv)
    runtimes = tuple(r.strip() for r in args.runtimes.split(",") if r.strip())
    unknown = [r for r in runtimes if r not in RUNTIMES]
    if unknown or not runtimes:
        print(f"sgnav bench runtime: unknown runtime(s) {unknown}; choose from {', '.join(RUNTIMES)}", file=sys.stderr)
        return 2
    alone = args.detector or args.range
    models_arg = args.models if args.models is not None else ("" if alone else "sg-lstm,s-lstm")
    models = [m.strip() for m in models_arg.split(",") if m.strip()]
    threads_list = [int(t) for t in args.threads.split(",")]
    if not models:
        doc = {"rows": [], "sgemm_peak_gflops_by_threads": {str(t): sgemm_peak_gflops(t) for t in threads_list},
               "env": {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "OPENBLAS_CORETYPE")}}
    else:
        doc = run_bench(models, args.protocol, args.split, threads_list, args.reps,
                        [int(n) for n in args.sizes.split(",") if n.strip()], args.dense_windows, runtimes,
                        args.checkpoints, args.models_dir, activation_study=not args.no_activation_study,
                        progress=lambda msg: print(msg, file=sys.stderr, flush=True), calib_windows=args.calib_windows)
        print(format_report(doc))
    if args.detector:
        checkpoint = args.checkpoints / "detector" / "detector.pt" if args.checkpoints else None
        peaks = {int(t): v for t, v in doc["sgemm_peak_gflops_by_threads"].items()}
        det = run_detector_bench(threads_list, args.detector_reps, checkpoint, args.models_dir, args.dataset,
                                 peaks=peaks, progress=lambda msg: print(msg, file=sys.stderr, flush=True))
        doc["rows"] += det["rows"]
        doc["detector"] = det["detector"]
        print(format_detector_report(doc["rows"], doc["detector"]))
    if not args.no_range and (args.range or models):
        print("  range detector ...", file=sys.stderr, flush=True)
        doc["range_detector"] = run_range_bench(reps=max(args.range_reps, 1))
        print(("\n" if models or args.detector else "") + format_range_report(doc["range_detector"]))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
