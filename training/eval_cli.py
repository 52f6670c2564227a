"""`sgnav eval`: ADE/FDE tables on the leave-one-out splits."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from training.data import SPLITS, DataFormatError
from training.evaluate import evaluate, format_table, known_models, parse_names
from training.protocols import PROTOCOLS


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sgnav eval", description=__doc__)
    p.add_argument("--protocol", default="standard", choices=list(PROTOCOLS),
                   help="standard = observe 8 / predict 12; paper = observe 5 / predict 5")
    p.add_argument("--models", default="static,cv,linear",
                   help=f"comma-separated predictors ({', '.join(known_models())}) or 'all'")
    p.add_argument("--splits", default="all", help=f"comma-separated splits ({', '.join(SPLITS)}) or 'all'")
    p.add_argument("--unfiltered", action="store_true",
                   help="keep windows with a single pedestrian (NOT the Social-GAN protocol; labelled)")
    p.add_argument("--runtime", default="torch", choices=["torch", "edge"],
                   help="learned models: float PyTorch or the int8 NumPy edge runtime")
    p.add_argument("--json", type=Path, help="also write the figures as JSON here")
    p.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        models = parse_names(args.models, known_models(), "predictor")
        splits = parse_names(args.splits, SPLITS, "split")
        doc = evaluate(models, args.protocol, splits, min_peds=1 if args.unfiltered else 2, runtime=args.runtime)
    except (ValueError, DataFormatError, FileNotFoundError) as exc:
        print(f"sgnav eval: {exc}", file=sys.stderr)
        return 2
    print(format_table(doc, markdown=args.markdown))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0
