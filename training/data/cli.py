"""`sgnav data`: what data the project ships, loaded and checked."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from edge.paths import RUNS_DIR
from edge.replay.ethucy import RAW_SCENES, SPLITS, DataFormatError, data_root, load_raw_scene, load_split_tables
from training.data.protocols import PROTOCOLS, sample_windows


def inventory() -> dict:
    doc: dict = {"root": str(data_root()), "raw": {}, "splits": {}}
    for scene in RAW_SCENES:
        t = load_raw_scene(scene)
        doc["raw"][scene] = {"pedestrians": int(t.ped_ids.size), "frames": int(t.frames.size),
                             "rows": int(t.present.sum()), "groups": len(t.groups), "dt_s": t.dt_s}
    for split in SPLITS:
        entry = {}
        for part in ("train", "val", "test"):
            tables = load_split_tables(split, part)
            entry[part] = {"files": [t.name for t in tables]}
            for name, proto in PROTOCOLS.items():
                ws = sample_windows(tables, proto)
                entry[part][name] = {"windows": ws.n_windows, "samples": ws.n_samples}
        doc["splits"][split] = entry
    return doc


def render_detector_data(args) -> int:
    """`sgnav data --detector --out DIR --frames N`: render the detector's labelled RGB-D frames."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from training.detector.data import DatasetConfig, DatasetError, render_dataset  # deferred: pulls torch

    try:
        cfg = DatasetConfig(frames=args.frames, seed=args.seed)
        manifest = render_dataset(args.out, cfg, progress=not args.no_progress)
    except (ValueError, DatasetError) as exc:
        print(f"sgnav data: {exc}", file=sys.stderr)
        return 2
    print(f"detector dataset in {args.out}: {manifest['bytes'] / 1e6:.0f} MB, {manifest['render_seconds']:.0f} s")
    print(f"{'part':5s} {'scenes':28s} {'episodes':>8s} {'frames':>6s} {'persons':>7s} {'groups':>6s}")
    for part, e in manifest["split"].items():
        print(f"{part:5s} {','.join(e['scenes']):28s} {e['episodes']:8d} {e['frames']:6d} "
              f"{e['person_boxes']:7d} {e['group_boxes']:6d}")
    if args.json:
        args.json.write_text(json.dumps(manifest["split"], indent=2) + "\n")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="sgnav data", description=__doc__)
    p.add_argument("--json", type=Path)
    p.add_argument("--detector", action="store_true",
                   help="render the detector's labelled RGB-D frames from crowd replays (needs mujoco)")
    p.add_argument("--out", type=Path, default=RUNS_DIR / "detector_data", help="with --detector: dataset folder")
    p.add_argument("--frames", type=int, default=7000, help="with --detector: frames to plan (about 2/3 are kept)")
    p.add_argument("--seed", type=int, default=0, help="with --detector: random seed")
    p.add_argument("--no-progress", action="store_true", help="with --detector: no progress bar")
    args = p.parse_args(argv)
    if args.detector:
        return render_detector_data(args)
    try:
        doc = inventory()
    except DataFormatError as exc:
        print(f"sgnav data: {exc}", file=sys.stderr)
        return 2
    print(f"data root: {doc['root']}")
    print(f"{'raw scene':12s} {'peds':>5s} {'frames':>6s} {'rows':>6s} {'groups':>6s}  dt")
    for s, r in doc["raw"].items():
        print(f"{s:12s} {r['pedestrians']:5d} {r['frames']:6d} {r['rows']:6d} {r['groups']:6d}  {r['dt_s']} s")
    print(f"\n{'split':6s} {'part':5s} " + " ".join(f"{n + ' windows/samples':>26s}" for n in PROTOCOLS))
    for split, parts in doc["splits"].items():
        for part, e in parts.items():
            cells = " ".join(f"{e[n]['windows']:>12d} / {e[n]['samples']:<11d}" for n in PROTOCOLS)
            print(f"{split:6s} {part:5s} {cells}")
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 0
