"""`sgnav sim --record DIR --scenario NAME`: a recorded RGB-D sequence (edge/replay/recording.py) from a sim run.

The robot drives the scenario under the edge pipeline (ground-truth perception, the chosen
predictor, GVO, the firmware over CAN, lockstep in sim time, as `edge-run --sim`), and every
perception frame is written as it was captured: the head camera's RGB (PNG) and ray depth
(16-bit PNG in millimetres, or float32 NPY), the firmware's odometry at capture, and the
ground-truth people in the odometry frame (people.csv), so `edge-run --replay DIR` can run
either the detector or ground-truth perception on it. With `lidar` (`--lidar`), the head
LiDAR's sweeps too (sim.sensors.lidar, 10 Hz: scans.csv and scans.f32), each with the frame
that first carried it, for the `lidar` and `sensors` perceptions.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from edge.replay.crowd import HELD_OUT_SPLIT
from edge.replay.recording import ReplayWriter
from edge.runtime.build import PipelineConfig, build_pipeline, load_parts
from sim.crowd.scenario import Scenario
from sim.episodes.episode import EpisodeConfig, run_episode


@dataclass(frozen=True)
class RecordResult:
    frames: int
    sim_s: float
    out_dir: Path
    sweeps: int = 0


def record_scenario(
    scenario: Scenario,
    out_dir: Path,
    fps: float = 30.0,
    duration_s: float = 0.0,
    depth: str = "png16",
    predictor: str = "cv",
    model_path: Path | None = None,
    lidar: bool = False,
) -> RecordResult:
    """Drive `scenario` and write every frame to `out_dir`; duration_s 0: the scenario's time limit;
    lidar: the head LiDAR's sweeps too."""
    config = PipelineConfig(
        predictor=predictor, split=HELD_OUT_SPLIT[scenario.scene], model_file=str(model_path or ""), fps=fps
    )
    parts = load_parts(config)  # a bad model file fails before anything is written
    cfg = EpisodeConfig(fps=fps, duration_s=duration_s, render=True, lidar=lidar)
    writer_box: dict = {}

    def make(sink):
        return build_pipeline(config, sink, parts=parts)

    def on_frame(result) -> None:
        frame = result.frame
        if frame is None or frame.rgb is None:
            return
        if "w" not in writer_box:
            h, w = frame.rgb.shape[:2]
            writer_box["w"] = ReplayWriter(out_dir, w, h, fps, depth=depth, goal_m=None, source=f"sim:{scenario.name}")
        writer_box["w"].write(frame)

    try:
        result = run_episode(scenario, make, cfg, on_frame=on_frame)
    finally:
        if "w" in writer_box:
            writer_box["w"].close()
    n = writer_box["w"].n if "w" in writer_box else 0
    if n:
        _set_goal(out_dir, result.goal_odom_m)
    return RecordResult(n, result.metrics.sim_s, out_dir, writer_box["w"].n_scans if n else 0)


def _set_goal(out_dir: Path, goal_m: tuple[float, float]) -> None:
    """The goal is known in the odometry frame only once the run has set it up: add it to the index."""
    index = out_dir / "index.json"
    meta = json.loads(index.read_text())
    meta["goal_m"] = [float(goal_m[0]), float(goal_m[1])]
    index.write_text(json.dumps(meta, indent=2) + "\n")
