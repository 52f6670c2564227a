"""`sgnav train`: train a learned predictor on one leave-one-out split (or all of them)."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from training.data import SPLITS
from training.evaluate import parse_names
from training.protocols import PROTOCOLS

LEARNED_MODELS = ("lstm", "o-lstm", "s-lstm", "sg-lstm")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sgnav train", description=__doc__)
    p.add_argument("--model", required=True, help=f"{', '.join(LEARNED_MODELS)}, a comma list, or 'all'")
    p.add_argument("--split", default="all", help=f"{', '.join(SPLITS)}, a comma list, or 'all'")
    p.add_argument("--protocol", default="standard", help="standard, paper, or 'all'")
    p.add_argument("--epochs", type=int, help="override the number of epochs")
    p.add_argument("--max-steps", type=int, default=0, help="stop after this many optimiser steps (smoke runs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, help="checkpoint folder (default: checkpoints/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--jobs", type=int, default=1,
                   help="train this many runs side by side, one process and one thread each (2 on a 2-core machine)")
    p.add_argument("--json", type=Path, help="write a summary of the runs as JSON")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        models = parse_names(args.model, LEARNED_MODELS, "model")
        splits = parse_names(args.split, SPLITS, "split")
        protocols = parse_names(args.protocol, PROTOCOLS, "protocol")
    except ValueError as exc:
        print(f"sgnav train: {exc}", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print("sgnav train: --jobs must be at least 1", file=sys.stderr)
        return 2
    from training.train import CHECKPOINTS

    out = args.out or CHECKPOINTS
    runs = []
    for protocol in protocols:
        for model in models:
            for split in splits:
                kw = {"model": model, "split": split, "protocol": protocol, "seed": args.seed,
                      "max_steps": args.max_steps}
                if args.epochs:
                    kw["epochs"] = args.epochs
                runs.append(kw)
    summary = []
    t0 = time.perf_counter()

    def report(kw, res):
        print(f"{kw['protocol']:8s} {kw['model']:8s} {kw['split']:6s} best val ADE {res['best_val_ade']:.4f} "
              f"(epoch {res['best_epoch']}) in {res['seconds']:.0f} s -> {res['paths']['weights']}", flush=True)
        summary.append({"protocol": kw["protocol"], "model": kw["model"], "split": kw["split"], **res})

    if args.jobs == 1 or len(runs) == 1:
        for kw in runs:
            report(kw, _run_one(kw, str(out), not args.no_progress))
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        from tqdm import tqdm

        with ProcessPoolExecutor(args.jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(_run_one, kw, str(out), False): kw for kw in runs}
            bar = tqdm(total=len(runs), desc="training runs", unit="run", disable=args.no_progress)
            for fut in as_completed(futures):
                report(futures[fut], fut.result())
                bar.update(1)
            bar.close()
    print(f"trained {len(summary)} model(s) in {time.perf_counter() - t0:.0f} s with {args.jobs} job(s)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


def _run_one(kw: dict, out: str, progress: bool) -> dict:
    import torch

    from training.train import TrainConfig, train

    torch.set_num_threads(1)  # one thread per process is fastest on a shared 2-core machine
    return train(TrainConfig(**kw), out_root=Path(out), progress=progress)
