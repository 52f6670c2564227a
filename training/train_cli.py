"""`sgnav train`: train a learned predictor on one leave-one-out split (or all of them)."""

from __future__ import annotations

import argparse
import itertools
import json
import multiprocessing as mp
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

from edge.perception.detector_config import DetectorConfig
from edge.replay.ethucy import SPLITS
from firmware_bridge.errors import ConfigError
from training.data.protocols import PROTOCOLS
from training.predictors.evaluate import parse_names

LEARNED_MODELS = ("lstm", "o-lstm", "s-lstm", "sg-lstm")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sgnav train", description=__doc__)
    p.add_argument("--model", required=True,
                   help=f"{', '.join(LEARNED_MODELS)}, a comma list, or 'all'; or 'detector'")
    p.add_argument("--split", default="all", help=f"{', '.join(SPLITS)}, a comma list, or 'all'")
    p.add_argument("--protocol", default="standard", help="standard, paper, or 'all'")
    p.add_argument("--epochs", type=int, help="override the number of epochs")
    p.add_argument("--max-steps", type=int, default=0, help="stop after this many optimiser steps (smoke runs)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--link-dv", type=float, metavar="M/S",
                   help="sg-lstm: detected group members form one entity only when their velocities differ by at "
                        "most this (default: the protocol's validated value, standard 0.5, paper 0.15)")
    p.add_argument("--out", type=Path, help="checkpoint folder (default: checkpoints/)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--jobs", type=int, default=1,
                   help="train this many runs side by side, one process and one thread each (2 on a 2-core machine)")
    p.add_argument("--json", type=Path, help="write a summary of the runs as JSON")
    p.add_argument("--calibrate-existing", action="store_true",
                   help="do not train: choose the residual scale on validation for existing checkpoints trained "
                        "before training did so (rewrites them; refuses calibrated ones)")
    d = p.add_argument_group("detector (--model detector)")
    d.add_argument("--data", type=Path, help="rendered dataset folder (default: runs/detector_data)")
    d.add_argument("--channels", type=int, choices=[3, 4], default=3,
                   help="3 = RGB, 4 = RGB-D")
    d.add_argument("--batch-size", type=int, default=16)
    d.add_argument("--threads", type=int, default=1, help="torch threads")
    d.add_argument("--init-from", type=Path, help="start from this detector_bn.pt (continue a short run)")
    d.add_argument("--lr", type=float, help="override the peak learning rate")
    d.add_argument("--spp-pools", help="comma list of odd SPP max-pool sizes (default: DetectorConfig's 5,9,13)")
    d.add_argument("--focal-per-class", action="store_true", help="normalise the heatmap loss per class")
    d.add_argument("--max-minutes", type=float, default=0.0, help="also stop after this much wall time")
    d.add_argument("--max-val-frames", type=int, default=0, help="validate on the first N frames only")
    return p


def train_detector_cli(args) -> int:
    """`sgnav train --model detector`: train the group/person detector on the rendered frames."""
    from training.detector.data import DatasetError  # deferred: pulls torch
    from training.detector.train import DATA_DIR, DetectorTrainConfig, train_detector  # deferred: pulls torch
    from training.models.detector import CHECKPOINT_DIR  # deferred: pulls torch

    kw = {"data": str(args.data or DATA_DIR), "seed": args.seed, "max_steps": args.max_steps,
          "batch_size": args.batch_size, "threads": args.threads, "in_channels": args.channels}
    if args.epochs:
        kw["epochs"] = args.epochs
    if args.init_from:
        kw["init_from"] = str(args.init_from)
    if args.focal_per_class:
        kw["focal_per_class"] = True
    if args.max_minutes:
        kw["max_minutes"] = args.max_minutes
    if args.max_val_frames:
        kw["max_val_frames"] = args.max_val_frames
    if args.lr:
        kw["lr"] = args.lr
    try:
        cfg = DetectorTrainConfig(**kw)
        arch = DetectorConfig(in_channels=cfg.in_channels)
        if args.spp_pools:
            pools = tuple(int(k) for k in args.spp_pools.split(","))
            arch = DetectorConfig(in_channels=cfg.in_channels, spp_pools=pools)
        res = train_detector(cfg, out=args.out or CHECKPOINT_DIR, progress=not args.no_progress, detector=arch)
    except (ConfigError, DatasetError, FileNotFoundError, ValueError) as exc:
        print(f"sgnav train: {exc}", file=sys.stderr)
        return 2
    print(f"detector C={cfg.in_channels}: best val person AP@0.5 {res['val']['person_ap50']:.3f}, "
          f"group AP@0.5 {res['val']['group_ap50']:.3f} (epoch {res['best_epoch']}, {res['steps']} steps, "
          f"{res['seconds']:.0f} s) -> {args.out or CHECKPOINT_DIR}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


def _calibrate_refusals(args) -> list[str]:
    """The training flags given with --calibrate-existing (which trains nothing, so takes none of them)."""
    return [flag for flag, on in (("--model detector", args.model == "detector"), ("--epochs", args.epochs),
                                  ("--max-steps", args.max_steps), ("--link-dv", args.link_dv is not None),
                                  ("--seed", args.seed != 0), ("--jobs", args.jobs != 1)) if on]


def _selection(args) -> tuple[list[str], list[str], list[str]] | None:
    """(models, splits, protocols) named on the command line, or None (said on stderr) when they, --link-dv
    or --jobs are invalid."""
    try:
        models = parse_names(args.model, LEARNED_MODELS, "model")
        splits = parse_names(args.split, SPLITS, "split")
        protocols = parse_names(args.protocol, PROTOCOLS, "protocol")
    except ValueError as exc:
        print(f"sgnav train: {exc}", file=sys.stderr)
        return None
    if args.link_dv is not None:
        from training.predictors.train import check_link_dv  # deferred: pulls torch

        try:
            check_link_dv(args.link_dv)
        except ValueError as exc:
            print(f"sgnav train: --link-dv: {exc}", file=sys.stderr)
            return None
    if args.jobs < 1:
        print("sgnav train: --jobs must be at least 1", file=sys.stderr)
        return None
    return models, splits, protocols


def _calibrate_all(protocols: list[str], models: list[str], splits: list[str], out: Path) -> int:
    """`--calibrate-existing`: calibrate every selected checkpoint (skipping calibrated ones); 1 on a refusal."""
    from training.predictors.train import AlreadyCalibrated, calibrate_existing  # deferred: pulls torch

    for protocol, model, split in itertools.product(protocols, models, splits):
        try:
            cal = calibrate_existing(model, split, protocol, Path(out))
        except AlreadyCalibrated:
            print(f"{protocol:8s} {model:8s} {split:6s} already calibrated: skipped", flush=True)
            continue
        except (ValueError, FileNotFoundError) as exc:
            print(f"sgnav train: {exc}", file=sys.stderr)
            return 1
        ades = ", ".join(f"{k}: {v:.4f}" for k, v in cal["val_ade"].items())
        print(f"{protocol:8s} {model:8s} {split:6s} residual scale {cal['scale']} (val ADE {ades})", flush=True)
    return 0


def _run_kwargs(args, protocols: list[str], models: list[str], splits: list[str]) -> list[dict]:
    """TrainConfig keywords of every run, protocol-major."""
    runs = []
    for protocol in protocols:
        for model in models:
            for split in splits:
                kw = {"model": model, "split": split, "protocol": protocol, "seed": args.seed,
                      "max_steps": args.max_steps}
                if args.epochs:
                    kw["epochs"] = args.epochs
                if args.link_dv is not None and model == "sg-lstm":  # the others do not form entities
                    kw["group_link_dv_mps"] = args.link_dv
                runs.append(kw)
    return runs


def _train_all(runs: list[dict], out, jobs: int, no_progress: bool) -> list[dict]:
    """Train the runs (in this process, or `jobs` spawned processes side by side), printing a line as each
    finishes; the summary rows, in the order they finished."""
    summary = []

    def report(kw, res):
        print(f"{kw['protocol']:8s} {kw['model']:8s} {kw['split']:6s} best val ADE {res['best_val_ade']:.4f} "
              f"(epoch {res['best_epoch']}; residual scale {res.get('residual_scale', 1.0)}) in "
              f"{res['seconds']:.0f} s -> {res['paths']['weights']}", flush=True)
        summary.append({"protocol": kw["protocol"], "model": kw["model"], "split": kw["split"], **res})

    if jobs == 1 or len(runs) == 1:
        for kw in runs:
            report(kw, _run_one(kw, str(out), not no_progress))
    else:
        from tqdm import tqdm  # optional dep (the train extra)

        with ProcessPoolExecutor(jobs, mp_context=mp.get_context("spawn")) as pool:
            futures = {pool.submit(_run_one, kw, str(out), False): kw for kw in runs}
            bar = tqdm(total=len(runs), desc="training runs", unit="run", disable=no_progress)
            for fut in as_completed(futures):
                report(futures[fut], fut.result())
                bar.update(1)
            bar.close()
    return summary


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.calibrate_existing:
        given = _calibrate_refusals(args)
        if given:
            print(f"sgnav train: --calibrate-existing trains nothing; it does not take {', '.join(given)}",
                  file=sys.stderr)
            return 2
    if args.model == "detector":
        return train_detector_cli(args)
    selection = _selection(args)
    if selection is None:
        return 2
    models, splits, protocols = selection
    from training.predictors.train import CHECKPOINTS  # deferred: pulls torch

    out = args.out or CHECKPOINTS
    if args.calibrate_existing:
        return _calibrate_all(protocols, models, splits, out)
    runs = _run_kwargs(args, protocols, models, splits)
    t0 = time.perf_counter()
    summary = _train_all(runs, out, args.jobs, args.no_progress)
    print(f"trained {len(summary)} model(s) in {time.perf_counter() - t0:.0f} s with {args.jobs} job(s)")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + "\n")
    return 0


def _run_one(kw: dict, out: str, progress: bool) -> dict:
    import torch  # optional heavy dep (the train extra)

    from training.predictors.train import TrainConfig, train  # deferred: pulls torch

    torch.set_num_threads(1)  # one thread per process is fastest on a shared 2-core machine
    return train(TrainConfig(**kw), out_root=Path(out), progress=progress)
