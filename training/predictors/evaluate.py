"""ADE/FDE of named predictors over the leave-one-out test splits.

A predictor is a callable `(WindowSet) -> (n_samples, pred_len, 2)` mean
prediction. Classical predictors are always available; learned ones register
themselves in `LEARNED` (resolved lazily so that torch is imported only when
a learned model is asked for).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Iterable

import numpy as np

from edge.predict.classical import CLASSICAL
from edge.predict.metrics import displacement_errors
from edge.replay.ethucy import SPLITS, load_split_tables
from training.data.agents import label_source
from training.data.protocols import SGAN_MIN_PEDS, Protocol, WindowSet, get_protocol, sample_windows

Predictor = Callable[[WindowSet], np.ndarray]

# learned model name -> "module:factory"; factory(split, protocol, runtime) -> Predictor
LEARNED: dict[str, str] = {
    "lstm": "training.predictors.checkpoints:load_trained_predictor",
    "o-lstm": "training.predictors.checkpoints:load_trained_predictor",
    "s-lstm": "training.predictors.checkpoints:load_trained_predictor",
    "sg-lstm": "training.predictors.checkpoints:load_trained_predictor",
}


def _classical(name: str) -> Predictor:
    fn = CLASSICAL[name]
    return lambda ws: fn(ws.obs_m, ws.protocol.pred_len)


def known_models() -> list[str]:
    return list(CLASSICAL) + list(LEARNED)


def resolve_predictor(name: str, split: str, protocol: Protocol, runtime: str = "torch") -> Predictor:
    if name in CLASSICAL:
        return _classical(name)
    if name in LEARNED:
        module_name, func = LEARNED[name].split(":")
        factory = getattr(importlib.import_module(module_name), func)
        return factory(name, split, protocol, runtime)
    raise ValueError(f"unknown predictor {name!r}; choose from {', '.join(known_models())}")


def parse_names(text: str, allowed: Iterable[str], what: str) -> list[str]:
    allowed = list(allowed)
    names = [n.strip() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return allowed
    unknown = [n for n in names if n not in allowed]
    if unknown or not names:
        raise ValueError(f"unknown {what} {', '.join(unknown) or '(none given)'}; choose from {', '.join(allowed)}")
    return names


def evaluate(
    models: list[str],
    protocol_name: str,
    splits: list[str] | None = None,
    min_peds: int = SGAN_MIN_PEDS,
    runtime: str = "torch",
) -> dict:
    """Returns the `sgnav eval --json` document."""
    splits = list(SPLITS) if splits is None else splits
    protocol = get_protocol(protocol_name)
    results: dict[str, dict] = {m: {} for m in models}
    windows: dict[str, dict] = {}
    for split in splits:
        ws = sample_windows(load_split_tables(split, "test"), protocol, min_peds=min_peds)
        windows[split] = {"windows": ws.n_windows, "samples": ws.n_samples, "group_source": label_source(ws)}
        for model in models:
            pred = resolve_predictor(model, split, protocol, runtime)(ws)
            ade, fde = displacement_errors(pred, ws.fut_m)
            results[model][split] = {"ade": float(ade.mean()), "fde": float(fde.mean()), "n": int(ws.n_samples)}
    for model in models:
        per = [results[model][s] for s in splits]
        results[model]["mean"] = {
            "ade": float(np.mean([r["ade"] for r in per])),
            "fde": float(np.mean([r["fde"] for r in per])),
        }
    return {
        "protocol": protocol.name,
        "obs_len": protocol.obs_len,
        "pred_len": protocol.pred_len,
        "sampling": "social-gan (>= 2 pedestrians per window)" if min_peds == SGAN_MIN_PEDS
        else f"UNFILTERED (>= {min_peds} pedestrian per window)",
        "runtime": runtime,
        "windows": windows,
        "results": results,
    }


def format_table(doc: dict, markdown: bool = False) -> str:
    """ADE/FDE per split and the mean of the splits, one row per model."""
    splits = list(doc["windows"])
    head = ["model"] + splits + ["mean"]
    rows = []
    for model, per in doc["results"].items():
        cells = [model] + [f"{per[s]['ade']:.3f} / {per[s]['fde']:.3f}" for s in splits]
        cells.append(f"{per['mean']['ade']:.3f} / {per['mean']['fde']:.3f}")
        rows.append(cells)
    rows.append(["samples"] + [str(doc["windows"][s]["samples"]) for s in splits] + [""])
    notes = []
    if "sg-lstm" in doc["results"]:
        for s in splits:
            src = doc["windows"][s].get("group_source", {})
            notes.append(f"sg-lstm groups on {s}: " + ", ".join(f"{k} <- {v}" for k, v in src.items()))
    title = (f"protocol {doc['protocol']} (observe {doc['obs_len']}, predict {doc['pred_len']}), "
             f"ADE / FDE in metres, sampling: {doc['sampling']}, learned models run on: {doc['runtime']}")
    if markdown:
        lines = [f"*{title}*", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines + ([""] + [f"- {n}" for n in notes] if notes else []))
    widths = [max(len(r[i]) for r in [head] + rows) for i in range(len(head))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [title, fmt.format(*head), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*r) for r in rows]
    return "\n".join(out + notes)
