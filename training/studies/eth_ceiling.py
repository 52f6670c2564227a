"""`sgnav ceiling`: how far below constant velocity can a predictor get on the eth test file?

The paper claims SG-LSTM ADE/FDE 0.35 / 0.68 on eth under its 5 / 5 protocol; constant velocity (CV)
scores 0.411 / 0.736 there, so the claim is 15 % below CV. This study measures how far below CV what
we can try gets, with every advantage given to it (no line is a bound on every possible model):

1. **Held-out eth half, oracle stopping.** biwi_eth is cut at its middle frame into two halves
   (windows that cross the cut are dropped). For each half as the test set the model is trained on
   - `others`: the eth split's usual training files (the other scenes),
   - `others+eth`: those plus the other eth half (10 copies, so eth is not swamped),
   - `eth`: the other eth half alone (batches of 64, up to 40 epochs),
   and the epoch kept is the one with the best ADE on the *test half itself* (optimistic on purpose).
   ADE/FDE and CV's on the same samples are pooled over the two halves.
2. **In-sample linear fits.** The best map linear in the observed displacements (in each pedestrian's
   heading frame, plus a constant) to the future positions, fitted on every eth test sample and scored
   on the same samples: by least squares, and by least ADE (iteratively reweighted least squares). No
   predictor of that linear form does better than the least-ADE fit on this test set.

Prints a table and the ratio to CV of each line; `--json` writes it all. A few minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.predict.classical import predict_cv
from edge.predict.grid import heading_rotations
from edge.predict.metrics import displacement_errors
from edge.replay.ethucy import TrackTable, load_split_tables
from training.data.protocols import WindowSet, get_protocol, sample_windows
from training.predictors.evaluate import LEARNED, parse_names

PAPER_CLAIM = {"paper": (0.35, 0.68)}  # SG-LSTM on eth, the paper's table
VARIANTS = ("others", "others+eth", "eth")
ETH_COPIES = 10


def eth_halves(eth: TrackTable | None = None) -> list[TrackTable]:
    """biwi_eth (the eth split's test file, read unless given) cut at its middle frame: [first half, second]."""
    if eth is None:
        (eth,) = load_split_tables("eth", "test")
    mid = eth.frames.size // 2
    return [dataclasses.replace(eth, name=f"{eth.name}_{tag}", frames=eth.frames[sl], positions_m=eth.positions_m[sl])
            for tag, sl in (("a", slice(0, mid)), ("b", slice(mid, None)))]


def train_tables(variant: str, other_half: TrackTable, others: list[TrackTable]) -> list[TrackTable]:
    """The training tables of a variant; `others` are the eth split's usual training files."""
    if variant == "others":
        return others
    if variant == "others+eth":
        return others + [other_half] * ETH_COPIES
    if variant == "eth":
        return [other_half]
    raise ValueError(f"unknown variant {variant!r}; choose from {', '.join(VARIANTS)}")


@dataclass(frozen=True)
class Fold:
    """One held-out eth half: its windows and CV's errors on them, plus the other half to train with."""

    test_half: TrackTable
    other_half: TrackTable
    ws: WindowSet
    cv_ade: np.ndarray
    cv_fde: np.ndarray


def eth_folds(halves: list[TrackTable], protocol: str) -> list[Fold]:
    proto = get_protocol(protocol)
    folds = []
    for k in (0, 1):
        ws = sample_windows([halves[k]], proto)
        folds.append(Fold(halves[k], halves[1 - k], ws, *displacement_errors(predict_cv(ws.obs_m, proto.pred_len),
                                                                             ws.fut_m)))
    return folds


def in_domain(model: str, protocol: str, variant: str, folds: list[Fold], others: list[TrackTable],
              seed: int = 0, max_steps: int = 0) -> dict:
    """Both folds of one variant: pooled ADE/FDE of the model and of CV on the same test samples."""
    from training.predictors.train import TrainConfig, load_checkpoint, predict_windows, train  # deferred: pulls torch

    ade, fde, rows = [], [], []
    for fold in folds:
        extra = {"batch_agents": 64, "epochs": 40, "patience": 10} if variant == "eth" else {}
        cfg = TrainConfig(model=model, split="eth", protocol=protocol, seed=seed, max_steps=max_steps, **extra)
        with tempfile.TemporaryDirectory() as tmp:
            res = train(cfg, Path(tmp), progress=False,
                        tables={"train": train_tables(variant, fold.other_half, others), "val": [fold.test_half]})
            net, _ = load_checkpoint(model, "eth", protocol, root=Path(tmp))
        a, f = displacement_errors(predict_windows(net, fold.ws, model), fold.ws.fut_m)
        ade.append(a), fde.append(f)
        rows.append({"test": fold.test_half.name, "samples": int(fold.ws.n_samples), "ade": float(a.mean()),
                     "fde": float(f.mean()), "cv_ade": float(fold.cv_ade.mean()), "cv_fde": float(fold.cv_fde.mean()),
                     "best_epoch": res["best_epoch"], "seconds": res["seconds"]})
    cv_ade = np.concatenate([fold.cv_ade for fold in folds])
    cv_fde = np.concatenate([fold.cv_fde for fold in folds])
    return {"kind": "held-out eth half", "model": model, "variant": variant, "folds": rows,
            **_pooled(np.concatenate(ade), np.concatenate(fde), cv_ade, cv_fde)}


def linear_oracle(ws: WindowSet, objective: str = "ade", min_heading_disp_m: float = 0.05,
                  iterations: int = 100) -> np.ndarray:
    """The best map linear in the observed displacements (each pedestrian's heading frame, plus a constant)
    to the future positions in that frame, fitted on `ws` itself (in-sample). objective "mse": least
    squares; "ade": the sum of per-step Euclidean errors (what ADE averages), one map per future step,
    by iteratively reweighted least squares started from least squares. Returns world-frame predictions
    (n, pred_len, 2)."""
    if objective not in ("ade", "mse"):
        raise ValueError(f"objective must be 'ade' or 'mse', got {objective!r}")
    rot = heading_rotations(ws.obs_m, min_heading_disp_m)  # (n, 2, 2) world -> heading frame
    disp = np.einsum("nab,ntb->nta", rot, np.diff(ws.obs_m, axis=1))
    fut = np.einsum("nab,ntb->nta", rot, ws.fut_m - ws.obs_m[:, -1:])  # (n, pred_len, 2)
    x = np.concatenate([disp.reshape(ws.n_samples, -1), np.ones((ws.n_samples, 1))], axis=1)
    coef, *_ = np.linalg.lstsq(x, fut.reshape(ws.n_samples, -1), rcond=None)
    local = (x @ coef).reshape(fut.shape)
    if objective == "ade":
        for k in range(fut.shape[1]):
            y, c = fut[:, k], coef.reshape(x.shape[1], fut.shape[1], 2)[:, k]
            for _ in range(iterations):  # Weiszfeld-style: weight each sample by 1 / its current error
                w = 1.0 / np.maximum(np.linalg.norm(x @ c - y, axis=1), 1e-6)
                sw = np.sqrt(w)[:, None]
                c, *_ = np.linalg.lstsq(x * sw, y * sw, rcond=None)
            local[:, k] = x @ c
    return ws.obs_m[:, -1:] + np.einsum("nba,ntb->nta", rot, local)


def _pooled(ade, fde, cv_ade, cv_fde) -> dict:
    return {"samples": int(ade.size), "ade": float(ade.mean()), "fde": float(fde.mean()),
            "cv_ade": float(cv_ade.mean()), "cv_fde": float(cv_fde.mean()),
            "ade_over_cv": float(ade.mean() / cv_ade.mean()), "fde_over_cv": float(fde.mean() / cv_fde.mean())}


def study(models: list[str], protocol: str, variants: list[str], seed: int = 0, max_steps: int = 0,
          log=print) -> dict:
    proto = get_protocol(protocol)
    (eth,) = load_split_tables("eth", "test")
    ws = sample_windows([eth], proto)
    cv_a, cv_f = displacement_errors(predict_cv(ws.obs_m, proto.pred_len), ws.fut_m)
    rows = []
    for objective, kind in (("mse", "linear fit, least squares"), ("ade", "linear fit, least ADE")):
        lin_a, lin_f = displacement_errors(linear_oracle(ws, objective), ws.fut_m)
        rows.append({"kind": kind, "model": "linear", "variant": "all eth test (in-sample)",
                     **_pooled(lin_a, lin_f, cv_a, cv_f)})
        log(f"{kind}: ADE {lin_a.mean():.3f} FDE {lin_f.mean():.3f} (CV {cv_a.mean():.3f} / {cv_f.mean():.3f})")
    folds = eth_folds(eth_halves(eth), protocol)
    others = load_split_tables("eth", "train") if set(variants) - {"eth"} else []
    for model in models:
        for variant in variants:
            rows.append(in_domain(model, protocol, variant, folds, others, seed, max_steps))
            r = rows[-1]
            log(f"{model} {variant}: ADE {r['ade']:.3f} FDE {r['fde']:.3f} (CV {r['cv_ade']:.3f} / {r['cv_fde']:.3f})")
    claim = PAPER_CLAIM.get(protocol)
    doc = {"protocol": protocol, "seed": seed, "max_steps": max_steps, "eth_test_samples": int(ws.n_samples),
           "cv": {"ade": float(cv_a.mean()), "fde": float(cv_f.mean())}, "rows": rows}
    if claim:
        doc["paper_claim"] = {"ade": claim[0], "fde": claim[1], "ade_over_cv": claim[0] / float(cv_a.mean()),
                              "fde_over_cv": claim[1] / float(cv_f.mean())}
    return doc


def format_report(doc: dict) -> str:
    lines = [f"eth test, protocol {doc['protocol']} ({doc['eth_test_samples']} samples); CV "
             f"{doc['cv']['ade']:.3f} / {doc['cv']['fde']:.3f}. Held-out rows: two time halves of biwi_eth (windows "
             "across the cut dropped), each tested after training on the named data, epoch chosen on the test half "
             "itself; CV on the same samples.",
             "", f"{'line':28s} {'model':8s} {'trained on':24s} {'samples':>7s} {'ADE':>6s} {'FDE':>6s} "
             f"{'CV ADE':>6s} {'CV FDE':>6s} {'ADE/CV':>6s} {'FDE/CV':>6s}"]
    for r in doc["rows"]:
        lines.append(f"{r['kind']:28s} {r['model']:8s} {r['variant']:24s} {r['samples']:7d} {r['ade']:6.3f} "
                     f"{r['fde']:6.3f} {r['cv_ade']:6.3f} {r['cv_fde']:6.3f} {r['ade_over_cv']:6.3f} "
                     f"{r['fde_over_cv']:6.3f}")
    if "paper_claim" in doc:
        c = doc["paper_claim"]
        lines.append(f"{'paper claim (SG-LSTM)':28s} {'':8s} {'':24s} {'':7s} {c['ade']:6.3f} {c['fde']:6.3f} "
                     f"{doc['cv']['ade']:6.3f} {doc['cv']['fde']:6.3f} {c['ade_over_cv']:6.3f} {c['fde_over_cv']:6.3f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sgnav ceiling", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--protocol", default="paper", choices=["standard", "paper"])
    p.add_argument("--models", default="sg-lstm", help="comma-separated learned models")
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, from {', '.join(VARIANTS)}")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=0, help="> 0: stop each training after this many steps (tests)")
    p.add_argument("--json", type=Path)
    args = p.parse_args(argv)

    models = parse_names(args.models, LEARNED, "model")
    variants = parse_names(args.variants, VARIANTS, "variant")
    doc = study(models, args.protocol, variants, args.seed, args.max_steps)
    print(format_report(doc))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
