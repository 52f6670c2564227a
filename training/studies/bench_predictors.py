"""`sgnav bench predictors`: time of one full prediction per model in PyTorch eager.

One full prediction = entity formation (SG-LSTM) + observe + predict for every
pedestrian of one scene. Scenes: the most crowded observation windows of the
real univ test files (students001/003; group labels from the online detector
on the observed window) and synthetic scenes of 10, 50, 100, 200 pedestrians
with 40 % in groups of 2-4. Prints median and p99 ms and the SG-LSTM / S-LSTM
ratio. Benchmarks print; tests never assert times.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from edge.grouping.online import detect_window_labels
from edge.replay.ethucy import load_split_tables
from training.data.agents import build_agents
from training.data.protocols import Protocol, WindowSet, get_protocol
from training.studies.scenes_synthetic import synthetic_scene

MODELS = ("lstm", "o-lstm", "s-lstm", "sg-lstm")
SYNTHETIC_N = (10, 50, 100, 200)


def densest_univ_windows(obs_len: int, count: int) -> list[np.ndarray]:
    """The `count` observation windows of the univ test files with the most fully observed pedestrians."""
    found = []
    for table in load_split_tables("univ", "test", with_groups=False):
        present = table.present.astype(np.int32)
        csum = np.concatenate([np.zeros((1, present.shape[1]), np.int32), np.cumsum(present, axis=0)])
        full = (csum[obs_len:] - csum[:-obs_len]) == obs_len  # (n_starts, n_peds)
        n_full = full.sum(axis=1)
        for s in np.argsort(-n_full, kind="stable")[: count * 4]:
            found.append((int(n_full[s]), table.name, int(s), table.positions_m[s : s + obs_len, full[s]]))
    found.sort(key=lambda f: -f[0])
    chosen, used = [], []
    for _n, name, s, obs in found:  # distinct windows: at least obs_len frames apart
        if all(name != u[0] or abs(s - u[1]) >= obs_len for u in used):
            chosen.append(obs.transpose(1, 0, 2).copy())
            used.append((name, s))
        if len(chosen) == count:
            break
    return chosen


def one_window_set(obs: np.ndarray, labels: np.ndarray, pred_len: int, dt_s: float = 0.4):
    n = obs.shape[0]
    return WindowSet(Protocol("bench", obs.shape[1], pred_len), obs, np.zeros((n, pred_len, 2)), np.arange(n),
                     labels, np.array([0, n]), np.array([0]), np.array([0.0]), np.array([dt_s]), ("bench",),
                     (True,), 1)


def load_or_init(name: str, protocol: str, split: str):
    """A trained checkpoint when there is one (timing does not depend on the weights), else a fresh model."""
    from training.models import BackboneConfig, build_model  # deferred: pulls torch
    from training.predictors.train import load_checkpoint  # deferred: pulls torch

    try:
        net, _ = load_checkpoint(name, split, protocol)
        return net, "trained"
    except FileNotFoundError:
        proto = get_protocol(protocol)
        return build_model(name, BackboneConfig(decoder="direct", pred_len=proto.pred_len)).eval(), "untrained"


def time_prediction(net, name: str, ws, reps: int, warmup: int = 3) -> np.ndarray:
    import torch  # optional heavy dep (the train extra)

    times = np.zeros(reps)
    with torch.no_grad():
        for r in range(reps + warmup):
            t0 = time.perf_counter_ns()
            agents = build_agents(name, ws, net.config)
            out = net(torch.from_numpy(agents.obs_m.astype(np.float32)), torch.from_numpy(agents.scene),
                      ws.protocol.pred_len)
            pred = out["pred"][torch.from_numpy(agents.sample_agent)] + torch.from_numpy(
                agents.sample_offset_m.astype(np.float32))[:, None, :]
            _ = pred.numpy()
            if r >= warmup:  # warm-up excluded
                times[r - warmup] = (time.perf_counter_ns() - t0) / 1e6
    return times


def above_floor(s_ms: float, sg_ms: float, s_floor_ms: float, sg_floor_ms: float,
                target: float = 0.6) -> tuple[float, float]:
    """SG / S of the time above each model's per-call floor, and the common floor f at which
    (SG above + f) / (S above + f) would equal `target` (negative: not even with no floor)."""
    above_s, above_sg = s_ms - s_floor_ms, sg_ms - sg_floor_ms
    return above_sg / above_s, (target * above_s - above_sg) / (1.0 - target)


def floor_study(nets: dict, dense: list, reps: int) -> dict:
    """Round-robin, 1 thread: S-LSTM and SG-LSTM on the dense windows, and each model's per-call floor: the
    first two people of `dense[0]` (the densest window, as `densest_univ_windows` orders them) under one
    label, so every stage runs on almost no work. SG-LSTM merges that pair into one entity when it links,
    so its floor is one entity's cost and S-LSTM's two agents'; the plain LSTM's floor has no grid at all.
    Returns per-window p50 ms, SG / S of the time above the floor and the common per-call overhead at or
    below which SG / S would be 0.6 (negative: not even with none)."""
    import torch  # optional heavy dep (the train extra)

    pair = one_window_set(dense[0].obs_m[:2], np.zeros(2, np.int64), dense[0].protocol.pred_len)
    jobs = {"s-lstm": ("s-lstm", dense), "sg-lstm": ("sg-lstm", dense),
            "s-lstm floor": ("s-lstm", [pair]), "sg-lstm floor": ("sg-lstm", [pair]), "lstm floor": ("lstm", [pair])}
    times: dict[str, list[float]] = {k: [] for k in jobs}
    torch.set_num_threads(1)
    for model, sets in jobs.values():  # warm every model on every scene once, not before each timing
        for ws in sets:
            time_prediction(nets[model][0], model, ws, 1)
    for _ in range(reps):
        for key, (model, sets) in jobs.items():
            # one timed prediction per window, the window set's median: comparable per window
            times[key].append(float(np.median([time_prediction(nets[model][0], model, ws, 1, warmup=0)[0]
                                               for ws in sets])))
    med = {k: float(np.median(v)) for k, v in times.items()}
    ratio, need = above_floor(med["s-lstm"], med["sg-lstm"], med["s-lstm floor"], med["sg-lstm floor"])
    return {"threads": 1, "reps": reps, "p50_ms": med, "sg_over_s": med["sg-lstm"] / med["s-lstm"],
            "sg_over_s_above_floor": ratio, "common_floor_for_0.6_ms": need}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sgnav bench predictors", description=__doc__)
    p.add_argument("--protocol", default="standard", choices=["standard", "paper"])
    p.add_argument("--split", default="eth", help="whose checkpoints to time (weights do not change timing)")
    p.add_argument("--threads", default="1,2", help="comma-separated torch thread counts")
    p.add_argument("--reps", type=int, default=50, help="timed predictions per scene")
    p.add_argument("--dense-windows", type=int, default=10, help="how many of the densest univ windows")
    p.add_argument("--floor-reps", type=int, default=30, help="round-robin rounds of the floor study (0: skip)")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)
    import torch  # optional heavy dep (the train extra)

    proto = get_protocol(args.protocol)
    scenes = []  # (scene name, WindowSet)
    for obs in densest_univ_windows(proto.obs_len, args.dense_windows):
        scenes.append(("univ-dense", one_window_set(obs, detect_window_labels(obs), proto.pred_len)))
    for n in SYNTHETIC_N:
        obs, labels = synthetic_scene(n, proto.obs_len, seed=n)
        scenes.append(("synthetic", one_window_set(obs, labels, proto.pred_len)))
    nets = {m: load_or_init(m, args.protocol, args.split) for m in MODELS}
    rows = []
    for threads in [int(t) for t in args.threads.split(",")]:
        torch.set_num_threads(threads)
        for model in MODELS:
            net, origin = nets[model]
            dense = [time_prediction(net, model, ws, max(args.reps // args.dense_windows, 5))
                     for name, ws in scenes if name == "univ-dense"]
            n_dense = int(np.mean([ws.n_samples for name, ws in scenes if name == "univ-dense"]))
            t = np.concatenate(dense)
            rows.append({"model": model, "scene": "univ-dense", "n": n_dense, "threads": threads,
                         "runtime": "torch", "p50_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99)),
                         "weights": origin})
            for name, ws in scenes:
                if name == "synthetic":
                    t = time_prediction(net, model, ws, args.reps)
                    rows.append({"model": model, "scene": "synthetic", "n": ws.n_samples, "threads": threads,
                                 "runtime": "torch", "p50_ms": float(np.median(t)),
                                 "p99_ms": float(np.percentile(t, 99)), "weights": origin})
    print(f"PyTorch eager, protocol {proto.name} (observe {proto.obs_len}, predict {proto.pred_len}); "
          f"univ-dense = mean of the {args.dense_windows} densest univ test windows")
    print(f"{'model':8s} {'scene':11s} {'n':>4s} {'thr':>3s} {'p50 ms':>8s} {'p99 ms':>8s}")
    for r in rows:
        print(f"{r['model']:8s} {r['scene']:11s} {r['n']:4d} {r['threads']:3d} {r['p50_ms']:8.2f} {r['p99_ms']:8.2f}")
    for threads in sorted({r["threads"] for r in rows}):
        for scene, n in sorted({(r["scene"], r["n"]) for r in rows}, key=lambda x: (x[0], x[1])):
            sel = {r["model"]: r for r in rows if r["threads"] == threads and r["scene"] == scene and r["n"] == n}
            ratio = sel["sg-lstm"]["p50_ms"] / sel["s-lstm"]["p50_ms"]
            print(f"SG-LSTM / S-LSTM median time, {scene} n={n}, {threads} thread(s): {ratio:.2f}")
    doc = {"rows": rows}
    if args.floor_reps > 0:
        study = floor_study(nets, [ws for name, ws in scenes if name == "univ-dense"], args.floor_reps)
        doc["floor_study"] = study
        m = study["p50_ms"]
        print(f"floor study, 1 thread, round-robin ({study['reps']} rounds, p50 per window): S-LSTM "
              f"{m['s-lstm']:.2f} ms, SG-LSTM {m['sg-lstm']:.2f} ms (SG / S {study['sg_over_s']:.2f}); per-call "
              f"floor (2 people) S-LSTM {m['s-lstm floor']:.2f}, SG-LSTM {m['sg-lstm floor']:.2f}, plain LSTM "
              f"{m['lstm floor']:.2f} ms")
        need = study["common_floor_for_0.6_ms"]
        print(f"SG / S of the time above the floor: {study['sg_over_s_above_floor']:.2f}; SG / S = 0.6 would need "
              f"a common floor of {need:.2f} ms" + (" (negative: not even with no floor)" if need < 0 else
                                                     f" (the plain LSTM's alone is {m['lstm floor']:.2f} ms)"))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
