"""`sgnav quantize`: float checkpoints -> int8 edge model files (and ONNX); `sgnav quantize parity`.

    sgnav quantize                          every checkpoint in checkpoints/ -> models/<protocol>/<model>_<split>.sgm
    sgnav quantize --models sg-lstm --splits eth --protocols standard
    sgnav quantize --onnx                   also <onnx-dir>/<protocol>/<model>_<split>.{fp32,int8}.onnx
    sgnav quantize parity                   edge int8 vs fake-quant reference vs float, every test split
    sgnav quantize --detector               checkpoints/detector/detector.pt -> models/detector.sgm (<= 1 MB)
    sgnav quantize --detector --onnx        also <onnx-dir>/detector.{fp32,int8}.onnx

The same checkpoints give bit-identical files (see quantize.predictor.convert).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from edge.model_file import read_model_file
from edge.paths import CHECKPOINTS_DIR, MODELS_DIR, RUNS_DIR
from edge.predict.config import NetConfig
from quantize.detector.convert import DEFAULT_DATASET, DetectorQuantizeOptions, quantize_detector
from quantize.predictor.convert import LEARNED, PROTOCOLS, SPLITS, QuantizeOptions, parse_list, quantize_checkpoint
from quantize.predictor.parity import main as parity_main

SG_MAX_FILE_BYTES = 150 * 1024  # the budget of one shipped SG-LSTM file
ONNX_DIR = RUNS_DIR / "onnx"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="sgnav quantize", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--models", default="all", help=f"comma-separated ({', '.join(LEARNED)}) or all")
    p.add_argument("--splits", default="all", help=f"comma-separated ({', '.join(SPLITS)}) or all")
    p.add_argument("--protocols", default="all", help="standard, paper or all")
    p.add_argument("--checkpoints", type=Path, help="checkpoint root (default: checkpoints/)")
    p.add_argument("--out", type=Path, default=MODELS_DIR, help="model file root (default: models/)")
    p.add_argument("--activations", default="float32", choices=["float32", "int8"],
                   help="float32 (shipped; see quantize.predictor.convert) or int8 with scales calibrated on "
                   "training data")
    p.add_argument("--calib-windows", type=int, default=QuantizeOptions.calib_windows)
    p.add_argument("--onnx", action="store_true", help="also export ONNX float32 and int8 QDQ graphs")
    p.add_argument("--onnx-dir", type=Path, default=ONNX_DIR)
    p.add_argument("--skip-missing", action="store_true", help="skip checkpoints that do not exist")
    p.add_argument("--json", type=Path, help="write the summary as JSON")
    p.add_argument("--detector", action="store_true",
                   help="quantise the detector instead: <checkpoints>/detector/detector.pt -> <out>/detector.sgm")
    p.add_argument("--calib-frames", type=int, default=200, help="with --detector: dataset frames calibrating int8")
    p.add_argument("--dataset", type=Path, help="with --detector: detector dataset (default: runs/detector_data)")
    return p


def main_detector(args) -> int:
    """`sgnav quantize --detector`: see quantize.detector.convert."""
    ck_root = args.checkpoints or CHECKPOINTS_DIR
    checkpoint = ck_root / "detector" / "detector.pt"
    out = args.out / "detector.sgm"
    try:
        options = DetectorQuantizeOptions(activations=args.activations, calib_frames=args.calib_frames,
                                          dataset=args.dataset or DEFAULT_DATASET)
        row = quantize_detector(checkpoint, out, options)
        if args.onnx:
            from quantize.detector.onnx_export import export_detector_onnx  # deferred: pulls onnx

            row["onnx"] = export_detector_onnx(checkpoint, out, args.onnx_dir, options)
    except (FileNotFoundError, ValueError) as exc:
        print(f"sgnav quantize --detector: {exc}", file=sys.stderr)
        return 2 if isinstance(exc, FileNotFoundError) else 1
    print(f"detector {row['bytes']:7d} B  sha256 {row['sha256'][:16]}  activations {row['activations']}  -> "
          f"{row['path']}" + ("  (+ onnx fp32, int8)" if args.onnx else ""))
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"files": [row]}, indent=2) + "\n")
    return 0


def export_onnx(model: str, split: str, protocol: str, checkpoint_root: Path, model_file: Path, onnx_dir: Path,
                calib_windows: int) -> dict:
    import onnx  # optional heavy dep (the dev extra)

    from quantize.predictor.calibrate import calibrate, training_windows  # deferred: pulls torch
    from quantize.predictor.onnx_export import build_onnx, float_tensors  # deferred: pulls onnx
    from training.predictors.train import load_checkpoint  # deferred: pulls torch

    net, meta = load_checkpoint(model, split, protocol, checkpoint_root)
    cfg = NetConfig.from_dict(net.config.to_dict())
    scales, _ = calibrate(net, model, training_windows(split, protocol), calib_windows, 99.99)
    out = {}
    target = onnx_dir / protocol
    target.mkdir(parents=True, exist_ok=True)
    graphs = {"fp32": build_onnx(float_tensors(net.state_dict(), cfg), cfg, meta["obs_len"], f"{model}_{split}"),
              "int8": build_onnx(dict(read_model_file(model_file).tensors), cfg, meta["obs_len"],
                                 f"{model}_{split}_int8", act_scales=scales)}
    for kind, graph in graphs.items():
        path = target / f"{model}_{split}.{kind}.onnx"
        onnx.save_model(graph, path)
        out[kind] = {"path": str(path), "bytes": path.stat().st_size}
    return out


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:1] == ["parity"]:
        return parity_main(argv[1:])
    args = build_parser().parse_args(argv)
    if args.detector:
        return main_detector(args)
    try:
        models = parse_list(args.models, LEARNED, "model")
        splits = parse_list(args.splits, SPLITS, "split")
        protocols = parse_list(args.protocols, PROTOCOLS, "protocol")
        options = QuantizeOptions(activations=args.activations, calib_windows=args.calib_windows)
    except ValueError as exc:
        print(f"sgnav quantize: {exc}", file=sys.stderr)
        return 2
    from training.predictors.train import CHECKPOINTS, checkpoint_paths  # deferred: pulls torch

    ck_root = args.checkpoints or CHECKPOINTS
    todo, missing = [], []
    for protocol in protocols:
        for model in models:
            for split in splits:
                have = checkpoint_paths(model, split, protocol, ck_root)["weights"].is_file()
                (todo if have else missing).append((protocol, model, split))
    if missing:
        names = [f"{p}/{m}_{s}" for p, m, s in missing]
        msg = f"no checkpoint for {len(names)} model(s): {', '.join(names[:6])}{' ...' if len(names) > 6 else ''}"
        if not args.skip_missing:
            print(f"sgnav quantize: {msg}; train them (make train) or pass --skip-missing", file=sys.stderr)
            return 2
        print(f"skipped: {msg}", file=sys.stderr)
    rows = []
    for protocol, model, split in todo:
        row = quantize_checkpoint(model, split, protocol, ck_root, args.out, options)
        if model == "sg-lstm" and row["bytes"] > SG_MAX_FILE_BYTES:
            print(f"sgnav quantize: {row['path']} is {row['bytes']} bytes, over the SG-LSTM budget of "
                  f"{SG_MAX_FILE_BYTES}", file=sys.stderr)
            return 1
        if args.onnx:
            row["onnx"] = export_onnx(model, split, protocol, ck_root, Path(row["path"]), args.onnx_dir,
                                      args.calib_windows)
        rows.append(row)
        print(f"{protocol:8s} {model:8s} {split:6s} {row['bytes']:7d} B  sha256 {row['sha256'][:16]}  "
              f"-> {row['path']}" + ("  (+ onnx fp32, int8)" if args.onnx else ""), flush=True)
    print(f"wrote {len(rows)} model file(s), activations {args.activations}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"files": rows, "missing": [list(m) for m in missing]}, indent=2) + "\n")
    return 0
