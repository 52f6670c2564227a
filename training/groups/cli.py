"""`sgnav groups`: score the online trajectory group detector, leave one scene out.

For each held-out scene the detector's weights, threshold, prior weight and
closure limits are fitted here, on the other four scenes only, then the online
grouper runs over the held-out scene window by window. Printed beside it: the
same fitted model without memory (one window, `GroupDetector`) and the plain
threshold baseline (mean distance < 1.5 m and mean velocity difference
< 0.5 m/s over the window), which needs no fit.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from edge.grouping.online import DEFAULT_CONFIG, GroupingConfig
from edge.replay.ethucy import DataFormatError, load_raw_scene
from training.groups.scoring import SCENES, WINDOW_FRAMES, Counts, SceneRun, count, fit_config, run_scene

COLUMNS = (("detector", "online detector (LOSO fit)"), ("window_only", "same fit, no memory"),
           ("baseline", "threshold baseline"))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sgnav groups", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--scenes", default="all", help=f"comma-separated held-out scenes ({', '.join(SCENES)}) "
                   "or 'all'; fitting always uses the other scenes of all five")
    p.add_argument("--json", type=Path, help="also write the figures as JSON here")
    p.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    p.add_argument("--fit-all", action="store_true",
                   help="also fit on all five scenes and print the config (the defaults in edge/grouping/online.py)")
    return p


def _figures(c: Counts, n_pairs: int) -> dict:
    return {"precision": round(c.precision, 4), "recall": round(c.recall, 4), "f1": round(c.f1, 4),
            "pairs": n_pairs}


def _mean(rows: dict[str, dict]) -> dict:
    return {
        "precision": round(float(np.mean([r["precision"] for r in rows.values()])), 4),
        "recall": round(float(np.mean([r["recall"] for r in rows.values()])), 4),
        "f1": round(float(np.mean([r["f1"] for r in rows.values()])), 4),
        "pairs": int(sum(r["pairs"] for r in rows.values())),
    }


def score(held_out: list[str], log=print) -> tuple[dict, dict[str, GroupingConfig], dict[str, SceneRun]]:
    """Returns (figures by column and scene, fitted config per held-out scene, collection runs)."""
    tables = {s: load_raw_scene(s) for s in SCENES}
    # One pass per scene with any weights collects the evidence the fit needs:
    # accumulated evidence does not depend on the weights.
    runs = {s: run_scene(tables[s], DEFAULT_CONFIG) for s in SCENES}
    figures: dict[str, dict] = {key: {} for key, _ in COLUMNS}
    configs: dict[str, GroupingConfig] = {}
    for scene in held_out:
        fit = fit_config([runs[s] for s in SCENES if s != scene], DEFAULT_CONFIG)
        configs[scene] = fit.config
        scored = run_scene(tables[scene], fit.config)  # the online grouper, fitted without this scene
        figures["detector"][scene] = _figures(count(scored.detected, scored.truth), scored.n_pairs)
        figures["window_only"][scene] = _figures(count(scored.window_only, scored.truth), scored.n_pairs)
        figures["baseline"][scene] = _figures(count(scored.baseline, scored.truth), scored.n_pairs)
        log(f"  {scene}: fitted on {', '.join(s for s in SCENES if s != scene)} "
            f"(train mean F1 {fit.train_mean_f1:.3f}), held-out F1 {figures['detector'][scene]['f1']:.3f}")
    for key, _ in COLUMNS:
        figures[key]["mean"] = _mean(figures[key])
    return figures, configs, runs


def format_table(figures: dict, markdown: bool = False) -> str:
    scenes = [s for s in figures["detector"] if s != "mean"] + ["mean"]
    head = ["scene", "pair-windows"] + [f"{title} P / R / F1" for _, title in COLUMNS]
    rows = []
    for s in scenes:
        row = [s, str(figures["detector"][s]["pairs"])]
        for key, _ in COLUMNS:
            f = figures[key][s]
            row.append(f"{f['precision']:.3f} / {f['recall']:.3f} / {f['f1']:.3f}")
        rows.append(row)
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(r[k]) for r in [head] + rows) for k in range(len(head))]

    def fmt(row: list[str]) -> str:
        cells = zip(row, widths, strict=True)
        return "  ".join(c.ljust(w) if k == 0 else c.rjust(w) for k, (c, w) in enumerate(cells))

    return "\n".join([fmt(head), "  ".join("-" * w for w in widths)] + [fmt(r) for r in rows])


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.scenes == "all":
        held_out = list(SCENES)
    else:
        held_out = [s.strip() for s in args.scenes.split(",") if s.strip()]
        unknown = [s for s in held_out if s not in SCENES]
        if unknown or not held_out:
            what = ", ".join(unknown) or "(none)"
            print(f"sgnav groups: unknown scene(s) {what}; choose from {', '.join(SCENES)}", file=sys.stderr)
            return 2
    t0 = time.perf_counter()
    log = (lambda *a: None) if args.markdown else print
    log(f"sgnav groups: windows of {WINDOW_FRAMES} annotated frames (0.4 s), every pair present in all of "
        "them; truth = same merged group (groups.txt)")
    try:
        figures, configs, runs = score(held_out, log=log)
    except (ValueError, DataFormatError, FileNotFoundError) as exc:
        print(f"sgnav groups: {exc}", file=sys.stderr)
        return 2
    print(format_table(figures, markdown=args.markdown))
    if args.fit_all:
        fit = fit_config([runs[s] for s in SCENES], DEFAULT_CONFIG)
        print(f"fit on all five scenes (train mean F1 {fit.train_mean_f1:.3f}):")
        print(json.dumps(fit.config.to_dict(), indent=2))
    if args.json:
        doc = dict(figures["detector"])
        doc["baseline"] = figures["baseline"]
        doc["window_only"] = figures["window_only"]
        doc["fitted"] = {s: c.to_dict() for s, c in configs.items()}
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
        log(f"wrote {args.json}")
    log(f"({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
