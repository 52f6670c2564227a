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
    d = p.add_argument_group("detector (--detector)")
    d.add_argument("--detector", action="store_true",
                   help="AP@0.5 of the group/person detector on the held-out test scenes (float and int8)")
    d.add_argument("--data", type=Path, help="rendered dataset folder (default: runs/detector_data)")
    d.add_argument("--checkpoint", type=Path, help="float checkpoint folder (default: checkpoints/detector)")
    d.add_argument("--model-file", type=Path, default=Path("models/detector.sgm"), help="int8 detector file")
    d.add_argument("--part", default="test", choices=["train", "val", "test"], help="which frames to score")
    return p


def eval_detector(args) -> int:
    """`sgnav eval --detector`: group and person AP@0.5, float PyTorch beside int8 NumPy."""
    from training.detector_data import DatasetError
    from training.detector_eval import detector_report
    from training.detector_train import CHECKPOINT_DIR, DATA_DIR

    try:
        doc = detector_report(args.data or DATA_DIR, args.checkpoint or CHECKPOINT_DIR, args.model_file, args.part)
    except (DatasetError, FileNotFoundError, ValueError) as exc:
        print(f"sgnav eval: {exc}", file=sys.stderr)
        return 2
    # Position error of projected boxes (robot frame, <= 8 m) is measured by sim/perception_check.py;
    # when it lands, put its {"median": .., "p90": ..} into doc["position_error_m"] here.
    det = doc["details"]
    print(f"detector AP@0.5 on {det['part']} frames ({det['frames']}, scenes {', '.join(det['scenes'])})")

    def cell(v):
        return "     -" if v is None else f"{v:6.3f}"

    print(f"{'':14s} {'float':>6s} {'int8':>6s}")
    for key in ("group_ap50", "person_ap50"):
        print(f"{key:14s} {cell(doc[key]['float'])} {cell(doc[key]['int8'])}")
    for scene, r in det["runs"]["float"]["per_scene"].items():
        print(f"  float {scene:10s} group {r['group']['ap']:.3f} ({r['group']['positives']} boxes)  "
              f"person {r['person']['ap']:.3f} ({r['person']['positives']} boxes)")
    if det["int8_note"]:
        print(f"int8: {det['int8_note']}")
    pe = doc["position_error_m"]
    print("position error: " + ("not measured here (sim/perception_check.py)" if pe is None
                                else f"median {pe['median']:.3f} m, p90 {pe['p90']:.3f} m"))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.detector:
        return eval_detector(args)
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
