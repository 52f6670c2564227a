"""Group AP@0.5 of the boxes the robot's camera path implies: detector persons -> tracker -> trajectory grouping.

    report = tracks_report({"int8": detect}, runtime_decode, TracksEvalConfig(clips=32))
    report["runs"]["int8"]["tracks"]["group"]["ap"]            # group AP through the runtime path
    report["runs"]["int8"]["single_frame"]["group"]["ap"]      # the detector's own group boxes, same frames
    doc = detector_tracks_report(checkpoint, model_file)       # float PyTorch and int8 NumPy, as `sgnav eval`

Why. The detector's single-frame group boxes score AP@0.5 ~0.55 on the held-out test scenes: one frame
shows who is near whom, not who walks with whom. `edge-run`'s camera path therefore does not use them
(`edge.runtime.pipeline.DetectorPerception`, group_source "tracks"): person boxes ->
`edge.perception.projection.BoxProjector` -> `edge.perception.tracker.Tracker` (person detections only, odometry
frame) -> `edge.runtime.pipeline.partition_tracks` with the `edge.runtime.pipeline.TrackGrouper` (trajectory
grouping, `edge.grouping.online.OnlineGrouper`, linked within 2.5 m now). This module measures the group boxes that
path implies, with the same VOC AP as the single-frame
figures (`training.detector.evaluate.class_ap`, IoU 0.5, the same "difficult" rules).

Sequences (`render_clips`). The detector's test scenes only (zara02, hotel: `DatasetConfig.test_scenes`),
never seen in training. Clips start at the busiest periods of each scene and follow the crossings the
closed-loop suite walks (`edge.replay.crowd.select_episodes`, as `sim.sensors.perception_check`), `clips`
clips in all, spread over the scenes in turn, `clip_s` seconds each, rendered with `sim.sensors.camera.RgbdCamera`
at `fps`. The robot is placed kinematically (home pose, `Go2World.rehome`: no gait) on a plausible path:
it walks at a speed drawn per clip (`speed_mps`), its heading sweeping smoothly around the crossing's
direction (amplitude `sweep_rad`, period `sweep_period_s`, so people appear at every bearing and the
ego-motion has a turn in it), and it slows down to a stop when someone is less than `yield_m` in front
(measured from the camera, so a robot that stopped still sees; the crowd is a replay: people do not
yield to it, and some walk into the camera). Appearance as the detector's training renders: a
random colour, radius and height per person independent of the group label, random lights and floor
tint (`training.detector.data.random_appearance`, `randomise_lighting`), per clip from the seed.

Frame rate: 10 Hz by default. The tracker and the grouper work in seconds, not frames: the grouper is
updated once per predictor step (dt 0.4 s, `TrackGrouper`), the tracker's coast limit is 0.8 s and its
history rows are resampled 0.4 s apart; only the birth (`birth_hits` = 3 frames: 0.3 s at 10 Hz, 0.1 s at
`edge-run`'s nominal 30 Hz) and the per-frame motion inside the gate (0.13 m at 1.3 m/s) depend on the
rate. 10 Hz gives 4 tracker frames per grouper step, a detector rate the 2-core board sustains beside
the predictor and GVO (the scheduler skips detector frames under load), and a third of the render cost.

Ground truth per frame exactly as the detector dataset (`training.detector.data`): person boxes from the
camera's segmentation render (`RgbdCamera.ground_truth_boxes`), groups and true positions from
`frame_labels` (labelled people present now linked within 2.5 m; a part with >= 2 visible members is a
group, box = union of its visible members' boxes). Frames where the camera sits inside a person (the
dataset skips those: `CAMERA_CLEAR_M`) still go through the tracker but are not scored. Unlike the
dataset, frames with nobody in view are all kept (a sequence has no gaps); that is the same for every
figure here, so the single-frame and the runtime figures stay comparable.

The runtime path per clip and detector (fresh `Tracker`, `DetectorPerception`, `TrackGrouper` per clip,
built by `edge.runtime.build.camera_perception`, as edge-run builds it):
    perception.detect   the detect function at the AP threshold (`EvalConfig.score_threshold`, so the
                        single-frame AP sees the whole PR curve), cut to what the runtime's decoder keeps
                        (`runtime_cut`: score > the model file's threshold, at most its max_detections;
                        the same boxes as `Detector.detect` with the file's DecodeConfig, since peaks, NMS
                        and caps keep the best-first order: tested)
    perception.project  BoxProjector on the depth image
    perception.track    Tracker.update with person detections only, pose = the robot's (odometry) pose
    partition_tracks    TrackGrouper labels, linked within 2.5 m now
Group boxes (`tracked_group_boxes`): every part of >= 2 reported tracks of which >= 2 were matched to a
person detection in THIS frame (`Tracker.last_person_track_ids`) is one box, the union of those members'
detection boxes; members that coast (not matched this frame) add nothing. Its score is the MEAN of those
members' detection scores. A group of the runtime is only ever made of detections above the runtime
threshold (0.3), so its PR curve ends where the runtime's recall ends.

Burn-in: the first `burn_in_s` (2.8 s = 7 grouper steps, the predictor's full observed window of 8 rows)
of every clip are not scored: the tracker needs `birth_hits` frames before a track is reported and the
grouper a few windows of shared motion before a pair's evidence outweighs its prior. Every figure is also
reported with no burn-in. The single-frame figures are computed on exactly the same scored frames.

Reference run "truth_boxes" (optional): the ground-truth person boxes (score 1) through the same
projection, tracker and grouper, i.e. a perfect person detector: what the grouping itself allows. With one
score for every box its AP is a single operating point (see its precision and max_recall).

Seeded and deterministic (rendering on one machine is bit-stable; the detectors are). NumPy, MuJoCo
(sim), and torch only for the float detector.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edge.grouping.linking import DEFAULT_LINK_M
from edge.perception.detector import Detector
from edge.perception.detector_config import CLASSES, Detections
from edge.perception.detector_decode import DecodeConfig, decode
from edge.perception.projection import PERSON, BoxProjector
from edge.replay.crowd import SCENES, load_replay, select_episodes
from edge.runtime.build import CV_HORIZON, camera_perception
from edge.runtime.pipeline import Frame, TrackGrouper, partition_tracks
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from sim.crowd.replay import CrowdReplay, parked
from sim.sensors.camera_config import CameraConfig
from training.detector.data import (
    CAMERA_CLEAR_M,
    DatasetConfig,
    FrameLabels,
    frame_labels,
    random_appearance,
    randomise_lighting,
    world_to_robot,
)
from training.detector.evaluate import EvalConfig, class_ap, evaluate_detections, frame_truths, torch_detect

DetectFn = Callable[[np.ndarray, np.ndarray | None], Detections]  # detect(rgb (H, W, 3) uint8, depth_m (H, W) | None)
TRUTH_BOXES = "truth_boxes"  # name of the reference run fed with the ground-truth person boxes


class TracksEvalError(ValueError):
    """Bad input to the runtime-path evaluation, or the runtime stages disagree; the message names it."""


@dataclass(frozen=True)
class TracksEvalConfig(FrozenConfig):
    scenes: tuple[str, ...] = DatasetConfig().test_scenes  # the detector's held-out test scenes
    clips: int = 32  # in all, spread over the scenes in turn
    clip_s: float = 10.0
    fps: float = 10.0
    burn_in_s: float = 2.8  # not scored at the start of each clip (see the module docstring)
    speed_mps: tuple[float, float] = (0.5, 1.2)  # the robot's walking speed, drawn per clip
    sweep_rad: tuple[float, float] = (0.1, 0.5)  # amplitude of the heading sweep, drawn per clip
    sweep_period_s: tuple[float, float] = (4.0, 9.0)
    yield_m: float = 1.5  # slow down (linearly, to a stop at yield_stop_m) for someone this near the camera, ahead
    yield_stop_m: float = 0.5
    link_m: float = DEFAULT_LINK_M  # edge.runtime.pipeline.Pipeline's link distance
    seed: int = 0

    def __post_init__(self) -> None:
        require_positive(
            "TracksEvalConfig", clips=self.clips, clip_s=self.clip_s, fps=self.fps, link_m=self.link_m,
            yield_m=self.yield_m,
        )
        if not self.scenes:
            raise ConfigError("TracksEvalConfig.scenes must name at least one scene")
        test = DatasetConfig().test_scenes
        for s in self.scenes:
            if s not in SCENES:
                raise ConfigError(f"TracksEvalConfig.scenes: unknown scene {s!r}; choose from {', '.join(SCENES)}")
            if s not in test:
                raise ConfigError(
                    f"TracksEvalConfig.scenes: {s!r} is a training scene of the detector; held-out: {', '.join(test)}"
                )
        if not 0.0 <= self.burn_in_s < self.clip_s:
            raise ConfigError(f"TracksEvalConfig.burn_in_s must be in [0, clip_s={self.clip_s}), got {self.burn_in_s}")
        if not 0.0 <= self.yield_stop_m < self.yield_m:
            raise ConfigError("TracksEvalConfig: need 0 <= yield_stop_m < yield_m")
        for name in ("speed_mps", "sweep_rad", "sweep_period_s"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ConfigError(f"TracksEvalConfig.{name} must be a range (lo, hi) with 0 <= lo <= hi, got {lo, hi}")
        if self.sweep_period_s[0] <= 0.0:
            raise ConfigError("TracksEvalConfig.sweep_period_s must be > 0")

    @property
    def frames_per_clip(self) -> int:
        return int(math.floor(self.clip_s * self.fps + 1e-9))


# ---- sequences -------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class ClipFrame:
    """One rendered frame of a clip with its ground truth (as the detector dataset labels it)."""

    clip: int
    scene: str
    t_s: float  # clip time = the odometry clock (0 at the clip's first frame)
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32 metres along the ray, 0 = no return
    pose: tuple[float, float, float]  # base x_m, y_m, yaw_rad; the scene frame is the odometry frame
    speed_mps: float
    labels: FrameLabels
    camera_clear: bool  # False: the camera sits inside a person (tracked, not scored)


@dataclass(eq=False)
class SequenceFrames:
    """Label tables of scored frames, in the shape `training.detector.evaluate` reads (`frames.tables`)."""

    tables: list[dict] = field(default_factory=list)
    scenes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.tables)

    def add(self, frame: ClipFrame) -> None:
        labels = frame.labels
        self.tables.append({k: getattr(labels, k) for k in FrameLabels.__dataclass_fields__})
        self.scenes.append(frame.scene)


def _clip_plan(cfg: TracksEvalConfig) -> list[tuple[str, int]]:
    """(scene, clip index within the scene) of every clip, scenes in turn."""
    per_scene = {s: 0 for s in cfg.scenes}
    plan = []
    for c in range(cfg.clips):
        s = cfg.scenes[c % len(cfg.scenes)]
        plan.append((s, per_scene[s]))
        per_scene[s] += 1
    return plan


def render_clips(cfg: TracksEvalConfig) -> Iterator[list[ClipFrame]]:
    """Every clip of `cfg`, one list of ClipFrame per clip, in order."""
    from sim.robot.world import Go2World  # deferred: pulls mujoco
    from sim.sensors.camera import RgbdCamera  # deferred: pulls mujoco

    plan = _clip_plan(cfg)
    appearance_cfg = DatasetConfig()
    replays, episodes = {}, {}
    for scene in cfg.scenes:
        n = sum(1 for s, _ in plan if s == scene)
        if n:
            replays[scene] = load_replay(scene)
            episodes[scene] = select_episodes(replays[scene], n, cfg.seed, max(cfg.speed_mps[1], 0.5), 1.5)
    n_frames = cfg.frames_per_clip
    for clip, (scene, k) in enumerate(plan):
        replay, ep = replays[scene], episodes[scene][k]
        rng = np.random.default_rng([cfg.seed, SCENES.index(scene), k, 7])
        k0 = ep.start_step
        k1 = min(k0 + int(math.ceil(cfg.clip_s / replay.dt_s)) + 1, replay.n_steps - 1)
        crowd = CrowdReplay.window(replay, k0, k1)
        rgba, radius, height = random_appearance(rng, crowd.n_people, appearance_cfg)
        world = Go2World(persons=crowd.person_bodies(rgba=rgba, radius_m=radius, height_m=height))
        randomise_lighting(world.model, rng)
        heading = math.atan2(ep.goal_m[1] - ep.start_m[1], ep.goal_m[0] - ep.start_m[0])
        speed = rng.uniform(*cfg.speed_mps)
        amp = rng.uniform(*cfg.sweep_rad) * rng.choice([-1.0, 1.0])
        period = rng.uniform(*cfg.sweep_period_s)
        phase = rng.uniform(0.0, 2.0 * math.pi)
        cam_x = world.camera_config.pos_body_m[0]
        xy = np.array(ep.start_m, np.float64)
        dt = 1.0 / cfg.fps
        frames: list[ClipFrame] = []
        with RgbdCamera(world) as cam:
            for j in range(n_frames):
                tau = j * dt
                t_s = k0 * replay.dt_s + tau
                if t_s > crowd.t_end_s:
                    break
                yaw = heading + amp * math.sin(2.0 * math.pi * tau / period + phase)
                people = crowd.positions_at(t_s)  # (n, 2) world, NaN = absent
                here = ~np.isnan(people[:, 0])
                cam_xy = xy + cam_x * np.array([math.cos(yaw), math.sin(yaw)])
                gap = np.hypot(people[here, 0] - cam_xy[0], people[here, 1] - cam_xy[1]) - radius[here]
                v = speed * _yield_factor(cam_xy, yaw, people[here], radius[here], cfg)
                world.set_person_xy(parked(people))
                world.rehome(float(xy[0]), float(xy[1]), yaw)  # mj_forward: mocap and camera poses up to date
                rendered = cam.render(rgb=True, depth=True)
                gt = cam.ground_truth_boxes()
                labels = frame_labels(
                    gt.person_ids, gt.person_boxes_px, gt.person_pixels, crowd.ped_ids, people, crowd.labels, xy, yaw
                )
                frames.append(
                    ClipFrame(
                        clip=clip,
                        scene=scene,
                        t_s=tau,
                        rgb=rendered.rgb.copy(),
                        depth_m=rendered.depth_m.copy(),
                        pose=(float(xy[0]), float(xy[1]), float(yaw)),
                        speed_mps=float(v),
                        labels=labels,
                        camera_clear=not bool(np.any(gap < CAMERA_CLEAR_M)),
                    )
                )
                xy = xy + v * dt * np.array([math.cos(yaw), math.sin(yaw)])
        yield frames


def _yield_factor(xy: np.ndarray, yaw: float, people: np.ndarray, radius: np.ndarray, cfg: TracksEvalConfig) -> float:
    """Speed factor in [0, 1]: 0 with someone's surface within yield_stop_m in front of xy (the camera, +-45 deg),
    1 from yield_m. people (n, 2) world, radius (n,)."""
    if people.shape[0] == 0:
        return 1.0
    rel = world_to_robot(people, xy, yaw)  # (n, 2) in the camera's frame
    ahead, side = rel[:, 0], rel[:, 1]
    front = (ahead > 0.0) & (np.abs(side) < ahead + radius)  # within the 45 deg cone, a body radius wider
    if not np.any(front):
        return 1.0
    near = float(np.min(np.hypot(ahead[front], side[front]) - radius[front]))
    return float(np.clip((near - cfg.yield_stop_m) / (cfg.yield_m - cfg.yield_stop_m), 0.0, 1.0))


# ---- the runtime path ------------------------------------------------------------------------------
def eval_decode_config(eval_cfg: EvalConfig) -> DecodeConfig:
    """The decoding `training.detector.evaluate` scores AP with (low threshold, 100 boxes)."""
    return DecodeConfig(score_threshold=eval_cfg.score_threshold, max_detections=eval_cfg.max_detections)


def runtime_cut(detections: Detections, runtime: DecodeConfig) -> Detections:
    """What a decoder with `runtime`'s threshold and cap keeps of detections decoded at a lower threshold.

    detections: best score first (as edge.perception.detector_decode.decode returns them), boxes (n, 4), scores (n,),
    classes (n,). Keeps score > runtime.score_threshold, then the first runtime.max_detections.
    """
    scores = np.asarray(detections.scores)
    if scores.size > 1 and np.any(np.diff(scores) > 0):
        raise TracksEvalError("runtime_cut: detections must be sorted best score first")
    keep = np.flatnonzero(scores > runtime.score_threshold)[: runtime.max_detections]
    return Detections(detections.boxes_px[keep], detections.scores[keep], detections.classes[keep])


def check_cut_is_runtime(runtime: DecodeConfig, eval_decode: DecodeConfig) -> None:
    """Raise unless cutting eval_decode's output with `runtime_cut` gives what `runtime` decodes itself."""
    same = (runtime.nms_iou == eval_decode.nms_iou, runtime.max_candidates == eval_decode.max_candidates)
    if not all(same) or runtime.score_threshold < eval_decode.score_threshold:
        raise TracksEvalError(
            f"runtime decode {runtime} cannot be reproduced from the AP decode {eval_decode}: they must share "
            "nms_iou and max_candidates, and the runtime threshold must not be the lower"
        )
    if runtime.max_detections > eval_decode.max_detections:
        raise TracksEvalError(
            f"runtime max_detections {runtime.max_detections} > the AP decode's {eval_decode.max_detections}"
        )


class _FrameDetector:
    """The `detector` DetectorPerception holds: the AP-threshold detect function, cut to the runtime decode.

    `last` keeps the uncut detections of the latest frame (the single-frame AP's input); with detect=None
    the current frame's ground-truth person boxes (score 1) stand in for the detector (set `frame` first).
    """

    def __init__(self, detect: DetectFn | None, config, runtime: DecodeConfig) -> None:
        self._detect = detect
        self.config = config  # .in_channels: DetectorPerception passes depth to a 4-channel model only
        self.runtime = runtime
        self.frame: ClipFrame | None = None
        self.last = Detections.empty()

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray | None) -> Detections:
        if self._detect is None:
            boxes = np.asarray(self.frame.labels.person_boxes_px, np.float32).reshape(-1, 4)
            n = boxes.shape[0]
            self.last = Detections(boxes, np.ones(n, np.float32), np.zeros(n, np.int64))
            return self.last
        d = self._detect(rgb, depth_m)
        if not isinstance(d, Detections):
            raise TracksEvalError(f"detect() must return Detections, got {type(d).__name__}")
        self.last = d
        return runtime_cut(d, self.runtime)


class _RecordingProjector:
    """The projector DetectorPerception holds: the edge's BoxProjector, keeping its latest projection
    (`last`: box_index ties each projected row to its detection row)."""

    def __init__(self, inner) -> None:
        self.inner = inner
        self.last = None

    def project_detections(self, detections: Detections, depth_m: np.ndarray):
        self.last = self.inner.project_detections(detections, depth_m)
        return self.last


def tracked_group_boxes(
    track_ids: np.ndarray,
    part: np.ndarray,
    det_track_ids: np.ndarray,
    det_boxes_px: np.ndarray,
    det_scores: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, list[tuple[int, ...]]]:
    """Group boxes of one frame from the tracks' partition and this frame's person detections.

    track_ids (n,) reported tracks; part (n,) their entity index (`partition_tracks`: a part of >= 2 is a
    group); det_track_ids (k,) the reported track each person detection of this frame updated, -1 = none
    (`Tracker.last_person_track_ids`); det_boxes_px (k, 4), det_scores (k,) those detections.
    Returns boxes (g, 4) float64 = union of the matched members' detection boxes, scores (g,) = mean of
    their detection scores, and the member track ids of each; only parts with >= 2 matched members.
    """
    track_ids = np.asarray(track_ids, np.int64).reshape(-1)
    part = np.asarray(part, np.int64).reshape(-1)
    det_track_ids = np.asarray(det_track_ids, np.int64).reshape(-1)
    det_boxes_px = np.asarray(det_boxes_px, np.float64).reshape(-1, 4)
    det_scores = np.asarray(det_scores, np.float64).reshape(-1)
    if part.shape != track_ids.shape:
        raise TracksEvalError(f"tracked_group_boxes: {track_ids.size} tracks but {part.size} part indices")
    if not det_track_ids.size == det_boxes_px.shape[0] == det_scores.size:
        raise TracksEvalError(
            f"tracked_group_boxes: {det_track_ids.size} detection track ids, {det_boxes_px.shape[0]} boxes, "
            f"{det_scores.size} scores"
        )
    matched = det_track_ids[det_track_ids >= 0]
    if np.unique(matched).size != matched.size:
        raise TracksEvalError("tracked_group_boxes: a track matched two detections in one frame")
    row_of = {int(t): r for r, t in enumerate(det_track_ids.tolist()) if t >= 0}
    boxes, scores, members = [], [], []
    for p in np.unique(part).tolist():
        ids = track_ids[part == p]
        if ids.size < 2:
            continue
        rows = [row_of[int(t)] for t in ids.tolist() if int(t) in row_of]
        if len(rows) < 2:
            continue
        b = det_boxes_px[rows]
        boxes.append([b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()])
        scores.append(float(det_scores[rows].mean()))
        members.append(tuple(int(det_track_ids[r]) for r in rows))
    return np.asarray(boxes, np.float64).reshape(-1, 4), np.asarray(scores, np.float64), members


@dataclass
class ClipRun:
    """One detector's output over one clip, frame by frame."""

    detections: list[Detections] = field(default_factory=list)  # uncut (AP threshold)
    group_boxes: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)  # ((g, 4), (g,)) per frame
    tracks_reported: int = 0  # sum over frames of reported person tracks


def run_clip(frames: list[ClipFrame], detect: DetectFn | None, config, runtime: DecodeConfig,
             cfg: TracksEvalConfig) -> ClipRun:
    """The runtime path over one clip (fresh tracker and grouper); detect=None: ground-truth person boxes.

    config: the detector's config (`in_channels` decides whether depth is passed); the edge-side camera is
    the sim camera's (`sim.sensors.perception_check.pinhole_camera`).
    """
    from sim.sensors.perception_check import pinhole_camera  # deferred: pulls mujoco

    camera = pinhole_camera(CameraConfig())
    obs_len, _, dt_s = CV_HORIZON  # the predictors' window (models/standard: observe 8, 0.4 s), as edge-run
    source = _FrameDetector(detect, config, runtime)
    projector = _RecordingProjector(BoxProjector(camera))
    perception = camera_perception(source, projector, obs_len, dt_s, cfg.fps, "tracks")
    tracker = perception.tracker
    grouper = TrackGrouper(obs_len, dt_s)
    out = ClipRun()
    for f in frames:
        source.frame = f
        frame = Frame(f.t_s, f.pose[0], f.pose[1], f.pose[2], f.speed_mps, f.rgb, f.depth_m)
        dets = perception.detect(frame)
        obs = perception.project(frame, dets)
        proj = projector.last  # the projection `project` made, for box_index
        person = proj.classes == PERSON
        person_det = proj.box_index[person]  # (k,) detection row of each person row handed to the tracker
        tracks = perception.track(frame, obs)
        part = partition_tracks(tracks, cfg.link_m, grouper)
        det_track = tracker.last_person_track_ids  # (k,)
        if det_track.size != person_det.size:
            raise TracksEvalError(f"tracker saw {det_track.size} person rows, projection gave {person_det.size}")
        boxes, scores, _ = tracked_group_boxes(
            tracks.ids, part, det_track, dets.boxes_px[person_det], dets.scores[person_det]
        )
        out.detections.append(source.last)
        out.group_boxes.append((boxes, scores))
        out.tracks_reported += int(tracks.ids.size)
    return out


# ---- scoring ---------------------------------------------------------------------------------------
def _with_precision(r: dict) -> dict:
    """class_ap's figures plus the precision at the last detection (all detections kept)."""
    p = r["positives"] * r["max_recall"] / r["detections"] if r["detections"] and r["positives"] else float("nan")
    return {**r, "precision": float(p)}


def score_frames(
    group_boxes: list[tuple[np.ndarray, np.ndarray]],
    detections: list[Detections] | None,
    frames: SequenceFrames,
    eval_cfg: EvalConfig,
) -> dict:
    """AP@0.5 of the runtime group boxes ("tracks") and of the detector's own boxes ("single_frame")."""
    truth = frame_truths(frames, eval_cfg)
    out = {"tracks": {"group": _with_precision(class_ap(group_boxes, truth["group"], eval_cfg.iou_threshold))}}
    if detections is not None:
        single = evaluate_detections(detections, frames, eval_cfg)
        out["single_frame"] = {c: _with_precision(single[c]) for c in CLASSES}
    return out


@dataclass
class _Collected:
    """What `tracks_report` gathers over the clips: the frames it scores, and per detector its output on them."""

    scored: SequenceFrames = field(default_factory=SequenceFrames)  # camera clear, past the burn-in
    unburnt: SequenceFrames = field(default_factory=SequenceFrames)  # camera clear (no burn-in)
    runs: dict[str, dict[str, list]] = field(default_factory=dict)  # name -> boxes, dets (scored), *_all (unburnt)
    counts: dict[str, list[int]] = field(default_factory=dict)  # name -> [tracks reported, group boxes], all frames
    total: int = 0  # frames rendered
    inside: int = 0  # frames with the camera inside a person


def _collect_clip(acc: _Collected, frames: list[ClipFrame], detects: Mapping[str, tuple[DetectFn | None, object]],
                  runtime: DecodeConfig, cfg: TracksEvalConfig) -> None:
    """Keep one clip's scorable frames and run every detector through the runtime path over the clip."""
    keep = [f.camera_clear and f.t_s >= cfg.burn_in_s - 1e-9 for f in frames]
    keep_all = [f.camera_clear for f in frames]
    acc.total += len(frames)
    acc.inside += sum(not k for k in keep_all)
    for f, k, ka in zip(frames, keep, keep_all, strict=True):
        if k:
            acc.scored.add(f)
        if ka:
            acc.unburnt.add(f)
    for name, (detect, config) in detects.items():
        run = run_clip(frames, detect, config, runtime, cfg)
        r = acc.runs[name]
        for i, (k, ka) in enumerate(zip(keep, keep_all, strict=True)):
            if k:
                r["boxes"].append(run.group_boxes[i])
                r["dets"].append(run.detections[i])
            if ka:
                r["boxes_all"].append(run.group_boxes[i])
                r["dets_all"].append(run.detections[i])
        acc.counts[name][0] += run.tracks_reported
        acc.counts[name][1] += sum(sc.size for _, sc in run.group_boxes)


def _score_run(acc: _Collected, name: str, real: bool, eval_cfg: EvalConfig) -> dict:
    """One detector's scores: on the scored frames, with no burn-in, per scene, and its per-frame counts."""
    r, scored = acc.runs[name], acc.scored
    doc = score_frames(r["boxes"], r["dets"] if real else None, scored, eval_cfg)
    doc["no_burn_in"] = score_frames(r["boxes_all"], r["dets_all"] if real else None, acc.unburnt, eval_cfg)
    doc["per_scene"] = {}
    for scene in sorted(set(scored.scenes)):
        idx = [i for i, s in enumerate(scored.scenes) if s == scene]
        sub = SequenceFrames([scored.tables[i] for i in idx], [scene] * len(idx))
        doc["per_scene"][scene] = score_frames(
            [r["boxes"][i] for i in idx], [r["dets"][i] for i in idx] if real else None, sub, eval_cfg
        )
    doc["tracks_reported_per_frame"] = acc.counts[name][0] / max(acc.total, 1)
    doc["group_boxes_per_frame"] = acc.counts[name][1] / max(acc.total, 1)
    return doc


def tracks_report(
    detects: Mapping[str, tuple[DetectFn | None, object]],
    runtime: DecodeConfig,
    cfg: TracksEvalConfig | None = None,
    eval_cfg: EvalConfig | None = None,
    progress: bool = True,
) -> dict:
    """Render the clips once and run every detector through the runtime path on them; score everything.

    detects: name -> (detect function at the AP threshold, or None for the ground-truth person boxes;
    its detector config, for in_channels). runtime: the decoder the runtime uses (the model file's).
    Returns {"config", "eval_config", "runtime_decode", "clips", "frames", "frames_no_burn_in",
    "frames_total", "frames_camera_in_person", "burn_in_s", "fps", "seconds", "runs": {name: {"tracks":
    {"group": ..}, "single_frame": {"group": .., "person": ..}, "no_burn_in": {same}, "per_scene":
    {scene: {same}}, "tracks_reported_per_frame", "group_boxes_per_frame"}}}.
    """
    cfg = cfg or TracksEvalConfig()
    eval_cfg = eval_cfg or EvalConfig()
    check_cut_is_runtime(runtime, eval_decode_config(eval_cfg))
    t0 = time.perf_counter()
    n_clips = len(_clip_plan(cfg))
    keys = ("boxes", "dets", "boxes_all", "dets_all")  # per scored frame; *_all: with no burn-in
    acc = _Collected(runs={name: {k: [] for k in keys} for name in detects}, counts={name: [0, 0] for name in detects})
    bar = None
    if progress:
        from tqdm import tqdm  # optional dep (the train extra)

        bar = tqdm(total=n_clips, desc="runtime-path group AP", unit="clip")
    for frames in render_clips(cfg):
        _collect_clip(acc, frames, detects, runtime, cfg)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    if len(acc.scored) == 0:
        raise TracksEvalError("no frame was scored: clips too short for the burn-in, or the camera always blocked")
    out_runs = {name: _score_run(acc, name, detects[name][0] is not None, eval_cfg) for name in acc.runs}
    return {
        "config": cfg.to_dict(),
        "eval_config": eval_cfg.to_dict(),
        "runtime_decode": runtime.to_dict(),
        "clips": n_clips,
        "frames": len(acc.scored),
        "frames_no_burn_in": len(acc.unburnt),
        "frames_total": acc.total,
        "frames_camera_in_person": acc.inside,
        "burn_in_s": cfg.burn_in_s,
        "fps": cfg.fps,
        "group_rule": "union of the >= 2 members matched this frame; score = mean member detection score",
        "seconds": round(time.perf_counter() - t0, 1),
        "runs": out_runs,
    }


def detector_tracks_report(
    checkpoint,
    model_file=None,
    cfg: TracksEvalConfig | None = None,
    eval_cfg: EvalConfig | None = None,
    progress: bool = True,
) -> dict:
    """`tracks_report` of the float PyTorch detector (checkpoint folder) and the int8 NumPy runtime
    (`model_file`, when it exists), plus the ground-truth-box reference; the runtime decode is the model
    file's (DecodeConfig() defaults without one)."""
    from training.models.detector import load_detector  # deferred: requires torch (optional in this module)

    eval_cfg = eval_cfg or EvalConfig()
    net = load_detector(Path(checkpoint))
    detects: dict[str, tuple[DetectFn | None, object]] = {"float": (torch_detect(net, eval_cfg), net.config)}
    runtime = DecodeConfig()
    if model_file is not None and Path(model_file).is_file():
        int8 = Detector.load(Path(model_file))
        runtime = int8.decode_config  # what edge-run decodes with; AP is scored at the eval decode
        eval_decode = eval_decode_config(eval_cfg)
        detects["int8"] = (lambda rgb, depth: decode(int8.forward(rgb, depth), int8.config, eval_decode), int8.config)
    detects[TRUTH_BOXES] = (None, net.config)
    return tracks_report(detects, runtime, cfg, eval_cfg, progress)


def summary(report: dict) -> dict:
    """The top-level figures `sgnav eval --detector` writes (keys below; None where a run is missing)."""
    runs = report["runs"]

    def ap(path: tuple[str, ...]) -> dict:
        out = {}
        for name in ("float", "int8"):
            r = runs.get(name)
            for key in path:
                r = None if r is None else r.get(key)
            out[name] = None if r is None else r["ap"]
        return out

    doc = {
        "group_ap50_tracks": {
            **ap(("tracks", "group")),
            "frames": report["frames"],
            "clips": report["clips"],
            "burn_in_s": report["burn_in_s"],
            "fps": report["fps"],
        },
        "single_frame_ap50_on_tracks_frames": {
            "group": ap(("single_frame", "group")),
            "person": ap(("single_frame", "person")),
        },
        "no_burn_in_ap50_on_tracks_frames": {
            "frames": report["frames_no_burn_in"],
            "tracks_group": ap(("no_burn_in", "tracks", "group")),
            "single_frame_group": ap(("no_burn_in", "single_frame", "group")),
            "single_frame_person": ap(("no_burn_in", "single_frame", "person")),
        },
    }
    truth = runs.get(TRUTH_BOXES)
    if truth is not None:
        g = truth["tracks"]["group"]
        doc["group_ap50_tracks_truth_boxes"] = {k: g[k] for k in ("ap", "precision", "max_recall")}
    return doc
