"""`sgnav eval`: ADE/FDE tables on the leave-one-out splits."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from edge.paths import DETECTOR_FILE
from edge.perception.detector import Detector
from edge.replay.ethucy import SPLITS, DataFormatError
from training.data.protocols import PROTOCOLS
from training.detector.evaluate import detector_report
from training.predictors.evaluate import evaluate, format_table, known_models, parse_names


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
    d.add_argument("--model-file", type=Path, default=DETECTOR_FILE, help="int8 detector file")
    d.add_argument("--part", default="test", choices=["train", "val", "test"], help="which frames to score")
    d.add_argument("--no-tracks", action="store_true",
                   help="skip the group AP through the runtime path (renders test-scene clips: minutes)")
    d.add_argument("--tracks-clips", type=int, default=32, metavar="N",
                   help="clips rendered for the runtime-path group AP (default 32, 10 s each at 10 Hz)")
    return p


def _cell(v) -> str:
    return "     -" if v is None else f"{v:6.3f}"


def _brief_position_error(r: dict) -> dict:
    """The JSON block of one `measure_position_error` result: its headline figures and provenance."""
    keep = ("median", "p90", "n")
    return {
        **{k: r[k] for k in keep if k in r},
        "person": {k: r["person"][k] for k in keep if k in r["person"]},
        "group": {k: r["group"][k] for k in keep if k in r["group"]},
        "boxes": r.get("boxes"),
        "unmatched": r.get("unmatched"),
        "no_depth": r.get("no_depth"),
        "max_range_m": r.get("max_range_m"),
        "scenes": r.get("scenes"),
    }


def _add_position_errors(doc: dict, model_file: Path) -> None:
    """Position error of projected boxes (robot frame, within 8 m) on fresh renders of the test scenes:
    the int8 detector's boxes (what the robot runs), and ground-truth boxes for reference."""
    from sim.sensors.perception_check import ground_truth_boxes, measure_position_error  # deferred: pulls mujoco

    detector = Detector.load(model_file)
    uses_depth = detector.config.in_channels == 4

    def detector_boxes(frame):
        return detector.detect(frame.rgb, frame.depth_m if uses_depth else None)

    doc["position_error_m"] = {**_brief_position_error(measure_position_error(detector_boxes)),
                               "boxes_from": "int8 detector"}
    doc["position_error_ground_truth_boxes_m"] = _brief_position_error(measure_position_error(ground_truth_boxes))


def _add_tracks(doc: dict, checkpoint: Path, model_file: Path, clips: int) -> dict:
    """Group AP@0.5 of the boxes edge-run's camera path implies (person detections -> tracker -> trajectory
    grouping) on rendered test-scene clips, beside the single-frame figures on the same frames; added to
    doc, the full report returned. Raises TracksEvalError, FileNotFoundError or ValueError."""
    from training.detector.tracks_eval import TracksEvalConfig, detector_tracks_report, summary  # deferred: pulls torch

    tracks = detector_tracks_report(checkpoint, model_file, TracksEvalConfig(clips=clips))
    doc.update(summary(tracks))
    doc["details"]["tracks"] = tracks
    return tracks


def _print_frame_ap(doc: dict) -> None:
    """The single-frame AP table (float and int8), per-scene float AP and the proximity oracle."""
    det = doc["details"]
    print(f"detector AP@0.5 on {det['part']} frames ({det['frames']}, scenes {', '.join(det['scenes'])})")
    print(f"{'':14s} {'float':>6s} {'int8':>6s}")
    for key in ("group_ap50", "person_ap50"):
        print(f"{key:14s} {_cell(doc[key]['float'])} {_cell(doc[key]['int8'])}")
    for scene, r in det["runs"]["float"]["per_scene"].items():
        print(f"  float {scene:10s} group {r['group']['ap']:.3f} ({r['group']['positives']} boxes)  "
              f"person {r['person']['ap']:.3f} ({r['person']['positives']} boxes)")
    oracle = ", ".join(f"{m} m: {r['ap']:.3f}" for m, r in det["proximity_oracle"].items())
    print(f"  group AP@0.5 of true positions linked by distance (no detector, no labels): {oracle}")
    if det["int8_note"]:
        print(f"int8: {det['int8_note']}")


def _print_position_error(doc: dict) -> None:
    """The position errors of the int8 detector's and the ground-truth boxes (or why they are missing)."""
    pe = doc["position_error_m"]
    if pe is None:
        print("position error: not measured (no int8 model file)")
        return
    reference = doc["position_error_ground_truth_boxes_m"]
    for label, r in (("int8 detector boxes", pe), ("ground-truth boxes", reference)):
        print(
            f"position error, {label} (robot frame, <= {r['max_range_m']:g} m, scenes {', '.join(r['scenes'])}): "
            f"median {r['median']:.3f} m, p90 {r['p90']:.3f} m; persons {r['person']['median']:.3f} / "
            f"{r['person']['p90']:.3f} m (n {r['person']['n']}), groups {r['group']['median']:.3f} / "
            f"{r['group']['p90']:.3f} m (n {r['group']['n']}); unmatched boxes {r['unmatched']}"
        )


def _print_tracks(doc: dict, tracks: dict) -> None:
    """The runtime-path group AP beside the single-frame figures on the same frames, per run and scene."""
    cell = _cell
    t = doc["group_ap50_tracks"]
    sf, nb = doc["single_frame_ap50_on_tracks_frames"], doc["no_burn_in_ap50_on_tracks_frames"]
    cfg = tracks["config"]
    print(f"group AP@0.5 through the runtime path (detector persons -> tracker -> trajectory grouping), "
          f"{t['clips']} clips / {t['frames']} frames")
    print(f"  scenes {', '.join(cfg['scenes'])}, {cfg['clip_s']:g} s clips at {t['fps']:g} Hz, burn-in "
          f"{t['burn_in_s']:g} s per clip; runtime decode score > {tracks['runtime_decode']['score_threshold']:g}; "
          f"group box = union of >= 2 members matched this frame, score = their mean")
    print(f"  {'':36s} {'float':>6s} {'int8':>6s}")
    print(f"  {'group AP, runtime path (tracks)':36s} {cell(t['float'])} {cell(t['int8'])}")
    print(f"  {'group AP, single frame, same frames':36s} {cell(sf['group']['float'])} {cell(sf['group']['int8'])}")
    print(f"  {'person AP, single frame, same frames':36s} {cell(sf['person']['float'])} "
          f"{cell(sf['person']['int8'])}")
    print(f"  no burn-in ({nb['frames']} frames): group tracks {cell(nb['tracks_group']['float'])} "
          f"{cell(nb['tracks_group']['int8'])}, group single frame {cell(nb['single_frame_group']['float'])} "
          f"{cell(nb['single_frame_group']['int8'])}, person single frame "
          f"{cell(nb['single_frame_person']['float'])} {cell(nb['single_frame_person']['int8'])}")
    for name in ("float", "int8"):
        r = tracks["runs"].get(name)
        if r is None:
            continue
        g = r["tracks"]["group"]
        scenes = "; ".join(
            f"{scene} tracks {s['tracks']['group']['ap']:.3f} / single frame {s['single_frame']['group']['ap']:.3f}"
            for scene, s in r["per_scene"].items()
        )
        print(f"  {name:5s} runtime groups: precision {g['precision']:.3f}, max recall {g['max_recall']:.3f} "
              f"({g['detections']} boxes, {g['positives']} true groups); per scene group AP: {scenes}")
    ref = doc.get("group_ap50_tracks_truth_boxes")
    if ref is not None:
        print(f"  ground-truth person boxes through the same projection, tracker and grouping: group AP "
              f"{ref['ap']:.3f} (one score for all: precision {ref['precision']:.3f}, recall "
              f"{ref['max_recall']:.3f})")
    print(f"  ({tracks['frames_total']} frames rendered, {tracks['frames_camera_in_person']} with the camera "
          f"inside a person not scored; {tracks['seconds']:.0f} s)")


def _write_json(path: Path, doc: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n")
    print(f"wrote {path}")


def eval_detector(args) -> int:
    """`sgnav eval --detector`: group and person AP@0.5, float PyTorch beside int8 NumPy."""
    from training.detector.data import DatasetError  # deferred: pulls torch
    from training.detector.train import DATA_DIR  # deferred: pulls torch
    from training.models.detector import CHECKPOINT_DIR  # deferred: pulls torch

    if not args.no_tracks and args.tracks_clips < 1:
        print(f"sgnav eval: --tracks-clips must be >= 1, got {args.tracks_clips}", file=sys.stderr)
        return 2
    try:
        doc = detector_report(args.data or DATA_DIR, args.checkpoint or CHECKPOINT_DIR, args.model_file, args.part)
    except (DatasetError, FileNotFoundError, ValueError) as exc:
        print(f"sgnav eval: {exc}", file=sys.stderr)
        return 2
    if args.model_file is not None and Path(args.model_file).is_file():
        _add_position_errors(doc, args.model_file)
    tracks = None
    if not args.no_tracks:
        from training.detector.tracks_eval import TracksEvalError  # deferred: pulls torch

        try:
            tracks = _add_tracks(doc, args.checkpoint or CHECKPOINT_DIR, args.model_file, args.tracks_clips)
        except (TracksEvalError, FileNotFoundError, ValueError) as exc:
            print(f"sgnav eval: runtime-path group AP: {exc}", file=sys.stderr)
            return 2
    _print_frame_ap(doc)
    _print_position_error(doc)
    if tracks is not None:
        _print_tracks(doc, tracks)
    if args.json:
        _write_json(args.json, doc)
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
        _write_json(args.json, doc)
    return 0
