"""Episodes as independent tasks: one `EpisodeTask` in, one `Outcome` out, run here, in local
processes (`workers=N`) or on a Ray cluster (`ray="auto"` or an address; the optional `ray` extra).

    outcomes = run_tasks(tasks, workers=2)           # in task order, whatever finished first

A task carries everything its episode needs (plain, picklable values): the scenario, the
pipeline's config (edge.runtime.build.PipelineConfig: SG-LSTM held out from the scene by default),
the fault spec and seed (the plan is built where the episode runs), the run folder. An episode
is deterministic given its task while the overrun policy never acted (`Outcome.overrun_acted`),
so a parallel run gives the serial run's per-episode results. Each worker process sets one
BLAS/OpenMP thread before NumPy loads, as edge-run does.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field, replace
from multiprocessing import get_context
from pathlib import Path

import cv2
import numpy as np

from edge.replay.crowd import HELD_OUT_SPLIT
from edge.runtime.build import CAMERA_PERCEPTIONS, LIDAR_PERCEPTIONS, PipelineConfig, build_pipeline, load_parts
from edge.runtime.run_folder import CAN_LOG
from sim.crowd.scenario import Scenario
from sim.episodes.episode import EpisodeConfig, EpisodeResult, run_episode
from sim.episodes.metrics import EpisodeMetrics
from sim.episodes.topdown import draw_topdown
from sim.episodes.tracking import TrackingLog
from sim.faults.plan import FaultPlan
from sim.faults.spec import parse_fault_spec

THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


@dataclass(frozen=True)
class EpisodeTask:
    scenario: Scenario
    pipeline: PipelineConfig
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)
    fault_spec: str = ""  # sim.faults.spec grammar; "": no faults
    fault_seed: int = 0
    out_dir: str = ""  # the run folder (metrics.json, can.log, topdown.png); "": none
    video: bool = False  # camera.mp4 of the head camera (renders every frame)


@dataclass
class Outcome:
    """What an episode hands back (picklable; the pipeline and the trace stay where it ran)."""

    name: str
    perception: str
    metrics: EpisodeMetrics
    timing: dict
    error: str = ""
    fault_report: dict | None = None
    overrun_acted: bool = False
    tracking: TrackingLog | None = None  # truth against the person tracks (scored over a suite)

    def per_episode(self) -> dict:
        """The figures a parallel run must reproduce (the serial run's, episode by episode)."""
        m = self.metrics
        return {
            "name": self.name, "perception": self.perception, "success": m.success, "reached": m.reached,
            "time_s": round(m.time_s, 3), "at_fault_collisions": m.at_fault_collisions,
            "other_collisions": m.other_collisions, "clutter_contacts": m.clutter_contacts,
            "group_splits": m.group_splits, "fell": m.fell,
            "min_distance_m": round(m.min_distance_m, 4), "error": self.error, "overrun_acted": self.overrun_acted,
        }


def verdict(metrics: EpisodeMetrics, error: str = "") -> str:
    """One word per episode: ok, ERROR (a stage or the sim raised), FALL or FAIL."""
    if metrics.success:
        return "ok"
    return "ERROR" if error else ("FALL" if metrics.fell else "FAIL")


def suite_task(
    scenario: Scenario,
    predictor: str,
    perception: str,
    fps: float = 30.0,
    group_source: str = "tracks",
    out_dir: str = "",
    fault_spec: str = "",
    fault_seed: int = 0,
    video: bool = False,
    **episode_options,
) -> EpisodeTask:
    """A task for the suites: the predictor held out from the scenario's scene; the head camera rendered
    for the detector perception. episode_options: the rest of EpisodeConfig (appearance_seed, ...)."""
    config = PipelineConfig(
        predictor=predictor, split=HELD_OUT_SPLIT[scenario.scene], perception=perception, fps=fps,
        group_source=group_source,
    )
    episode = EpisodeConfig(
        fps=fps, render=perception in CAMERA_PERCEPTIONS, lidar=perception in LIDAR_PERCEPTIONS, **episode_options
    )
    return EpisodeTask(scenario, config, episode, fault_spec, fault_seed, out_dir, video)


def run_task(task: EpisodeTask) -> Outcome:
    """One episode where this is called; writes its run folder when the task names one."""
    faults = FaultPlan(parse_fault_spec(task.fault_spec), seed=task.fault_seed) if task.fault_spec else None
    out_dir = Path(task.out_dir) if task.out_dir else None
    config = task.pipeline
    if faults is not None and faults.spec.needs_camera():
        config = replace(config, require_image=True)  # the edge checks every camera image it is given
    if faults is not None and faults.spec.needs_lidar():
        config = replace(config, require_scan=True)  # the edge checks every LiDAR sweep it is given
    loaded = [load_parts(config)]  # a bad model file fails before the episode starts

    def make(sink):  # a host_restart builds a fresh pipeline, from freshly loaded parts
        return build_pipeline(config, sink, parts=loaded.pop() if loaded else None)

    episode = task.episode
    writer = None
    if task.video and out_dir is not None:
        episode = replace(episode, render=True)
        writer = _VideoWriter(out_dir / "camera.mp4", episode.fps)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
    try:
        result = run_episode(
            task.scenario, make, episode, out_dir / CAN_LOG if out_dir is not None else None,
            on_frame=writer.on_frame if writer is not None else None,
            speed_max_mps=config.gvo.car.speed_max_mps, faults=faults,
        )
    finally:
        if writer is not None:
            writer.close()
    outcome = Outcome(
        task.scenario.name, config.perception, result.metrics, result.timing, result.error, result.fault_report,
        result.overrun_acted, None if faults is not None else result.tracking,
    )
    if out_dir is not None:
        write_episode_folder(out_dir, task, result)
    return outcome


def write_episode_folder(out_dir: Path, task: EpisodeTask, result: EpisodeResult) -> None:
    """metrics.json (metrics, timing, scenario, configs, faults, error) and topdown.png beside can.log."""
    m = result.metrics
    doc = {
        "metrics": m.to_json(), "timing": result.timing, "scenario": task.scenario.to_json(),
        "episode": task.episode.to_dict(), "predictor": task.pipeline.predictor,
        "perception": task.pipeline.perception, "model_files": result.pipeline.files,
        "faults": {"spec": task.fault_spec, "seed": task.fault_seed, "report": result.fault_report}
        if task.fault_spec else None,
        "error": result.error, "error_traceback": result.error_traceback, "overrun_acted": result.overrun_acted,
    }
    (out_dir / "metrics.json").write_text(json.dumps(doc, indent=2) + "\n")
    title = (
        f"{task.scenario.name}: {verdict(m, result.error)}  t={m.time_s:.1f}/{m.straight_s:.1f} s  "
        f"at-fault {m.at_fault_collisions} "
        f"other {m.other_collisions} clutter {m.clutter_contacts} splits {m.group_splits}  "
        f"min {m.min_distance_m:.2f} m"
    )
    sc = task.scenario
    draw_topdown(out_dir / "topdown.png", result.trace, sc.start_m, sc.goal_m, result.person_rgb, title)


def run_tasks(
    tasks: Sequence[EpisodeTask],
    workers: int = 1,
    ray: str = "",
    on_done: Callable[[int, Outcome], None] | None = None,
) -> list[Outcome]:
    """Every task's outcome, in task order; `on_done(index, outcome)` as each finishes."""
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    if ray:
        return _run_ray(tasks, ray, on_done)
    if workers == 1 or len(tasks) <= 1:
        out = []
        for i, task in enumerate(tasks):
            out.append(run_task(task))
            if on_done is not None:
                on_done(i, out[-1])
        return out
    results: list[Outcome | None] = [None] * len(tasks)
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"), initializer=_one_thread) as pool:
        pending = {pool.submit(run_task, t): i for i, t in enumerate(tasks)}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                i = pending.pop(f)
                results[i] = f.result()
                if on_done is not None:
                    on_done(i, results[i])
    return [r for r in results if r is not None]


def _run_ray(tasks: Sequence[EpisodeTask], address: str, on_done) -> list[Outcome]:
    try:
        import ray  # optional extra: pip install 'sgnav[ray]'
    except ImportError as exc:
        raise RuntimeError(f"--ray needs the ray package ({exc}): pip install 'sgnav[ray]'") from exc
    if not ray.is_initialized():
        env = {"env_vars": {v: "1" for v in THREAD_VARS}}
        if address == "local":
            ray.init(runtime_env=env, include_dashboard=False)
        else:
            ray.init(address=address, runtime_env=env)
    remote = ray.remote(run_task)
    refs = [remote.remote(t) for t in tasks]
    index = {r: i for i, r in enumerate(refs)}
    results: list[Outcome | None] = [None] * len(tasks)
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for r in done:
            results[index[r]] = ray.get(r)
            if on_done is not None:
                on_done(index[r], results[index[r]])
    return [r for r in results if r is not None]


def _one_thread() -> None:
    for v in THREAD_VARS:
        os.environ[v] = "1"


class _VideoWriter:
    """The head camera's frames as they reach the pipeline, into an MP4 (OpenCV)."""

    def __init__(self, path: Path, fps: float) -> None:
        self.path, self.fps, self.writer = path, fps, None

    def on_frame(self, result) -> None:
        frame = result.frame
        if frame is None or frame.rgb is None:
            return
        if self.writer is None:
            h, w = frame.rgb.shape[:2]
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps, (w, h))
        self.writer.write(np.ascontiguousarray(frame.rgb[:, :, ::-1]))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
