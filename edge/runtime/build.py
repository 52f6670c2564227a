"""The one assembly point of the edge pipeline: a typed config in, a `Pipeline` out.

    config = PipelineConfig(predictor="sg-lstm", split="univ", perception="truth", fps=30)
    pipeline = build_pipeline(config, sink)          # fresh perception state, models loaded and checked

`edge-run`, the budget bench, the MuJoCo suites (clean, faults, soak, perception comparison) and
the detector evaluation all build their pipeline here, so what they measure is what the robot runs.
A model file that is missing or refused is a `StartupError` naming the file and the problem.

Predictors by name: `cv` (constant velocity, no file) or a learned model (`lstm`, `o-lstm`,
`s-lstm`, `sg-lstm`) read from its int8 file: `model_file`, or else the shipped one for `split`
and `protocol` (`edge.paths.model_path`). Perception: `truth` (ground-truth people carried by the
frame) or `detector` (the head camera's RGB-D through the int8 detector, projection and tracker).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from edge.model_file import ModelFileError
from edge.paths import DETECTOR_FILE, model_path
from edge.perception.range_detector import RangeDetector
from edge.plan.config import GVOConfig
from edge.plan.free_space import FreeSpaceMap
from edge.plan.gvo import Controller
from edge.predict.registry import ConstantVelocityPredictor, EdgeModelPredictor, Predictor
from edge.runtime.errors import StartupError
from edge.runtime.pipeline import DetectorPerception, FrameGate, Perception, Pipeline, TruthPerception
from edge.runtime.scheduler import Scheduler, SchedulerConfig
from edge.runtime.sensor_perception import RANGE_TRACKING, RangePerception
from firmware_bridge.robot import HEAD_CAMERA_FOVY_DEG, HEAD_CAMERA_MOUNT_M

LEARNED_PREDICTORS = ("lstm", "o-lstm", "s-lstm", "sg-lstm")
PREDICTOR_NAMES = ("cv", *LEARNED_PREDICTORS)
CAMERA_RANGE_M = 12.0  # the depth camera reads no return beyond this (sim.sensors.camera_config)
CAMERA_PERCEPTIONS = ("detector", "sensors")  # the ones that read the head camera
LIDAR_PERCEPTIONS = ("lidar", "sensors")  # the ones that read the head LiDAR
PERCEPTIONS = ("truth", "detector", "lidar", "sensors")  # truth: an oracle, for comparison only
GROUP_SOURCES = DetectorPerception.GROUP_SOURCES
CV_HORIZON = (8, 12, 0.4)  # obs_len, pred_len, dt_s: the learned models' windows


@dataclass(frozen=True)
class PipelineConfig:
    predictor: str = "sg-lstm"
    split: str = "univ"  # the held-out split whose model a learned predictor loads (no model_file)
    protocol: str = "standard"
    model_file: str = ""  # a learned predictor's int8 file; "": the shipped one for split/protocol
    perception: str = "truth"
    detector_file: str = str(DETECTOR_FILE)
    group_source: str = "tracks"  # detector perception: groups from the tracks' motion or the boxes
    fps: float = 30.0
    camera: dict | None = None  # detector perception: {"fovy_deg", "mount_m", "pitch_down_deg"}
    require_image: bool = False  # refuse frames without a trustworthy camera image (edge.runtime.pipeline.FrameGate)
    require_scan: bool = False  # refuse frames without a trustworthy LiDAR sweep (always with lidar and sensors)
    gvo: GVOConfig = field(default_factory=GVOConfig)

    def __post_init__(self) -> None:
        if self.predictor not in PREDICTOR_NAMES:
            raise StartupError(f"unknown predictor {self.predictor!r}; choose from {', '.join(PREDICTOR_NAMES)}")
        if self.perception not in PERCEPTIONS:
            raise StartupError(f"unknown perception {self.perception!r}; choose from {', '.join(PERCEPTIONS)}")
        if self.group_source not in GROUP_SOURCES:
            raise StartupError(f"group source must be one of {', '.join(GROUP_SOURCES)}, got {self.group_source!r}")
        if not self.fps > 0:
            raise StartupError(f"fps must be > 0, got {self.fps}")

    def model_path(self) -> Path | None:
        """The learned predictor's int8 file (None for cv)."""
        if self.predictor == "cv":
            return None
        if self.model_file:
            return Path(self.model_file)
        return model_path(self.predictor, self.split, self.protocol)


def predictor_from_config(config: PipelineConfig) -> tuple[Predictor, str]:
    """The predictor and the file it came from ("" for cv)."""
    path = config.model_path()
    if path is None:
        obs_len, pred_len, dt_s = CV_HORIZON
        return ConstantVelocityPredictor(obs_len=obs_len, pred_len=pred_len, dt_s=dt_s), ""
    if not path.is_file():
        raise StartupError(f"model file {path} does not exist (make quantize writes models/)")
    try:
        return EdgeModelPredictor(str(path)), str(path)
    except (ModelFileError, ValueError) as exc:
        raise StartupError(f"model file {path}: {exc}") from exc


def make_perception(config: PipelineConfig, obs_len: int, dt_s: float) -> tuple[Perception, str]:
    """Fresh perception state and the detector file it loaded ("" for truth and lidar)."""
    if config.perception == "truth":
        return TruthPerception(obs_len, dt_s, config.fps), ""
    if config.perception == "lidar":
        return RangePerception(RangeDetector(), tracker(obs_len, dt_s, config.fps, **RANGE_TRACKING)), ""
    camera, path = _camera_path(config, obs_len, dt_s)
    if config.perception == "sensors":
        # one tracker for both sensors, with the LiDAR paths' settings (the camera path's own is not used)
        return RangePerception(RangeDetector(), tracker(obs_len, dt_s, config.fps, **RANGE_TRACKING), camera), path
    return camera, path


def camera_view(config: PipelineConfig, detector_config) -> tuple[float, float, tuple[float, float, float]]:
    """The head camera's view (hfov_rad, range_m, mount_m in the base frame) for a detector's input size."""
    spec = config.camera or {}
    fovy = math.radians(float(spec.get("fovy_deg", HEAD_CAMERA_FOVY_DEG)))
    hfov = 2.0 * math.atan(math.tan(0.5 * fovy) * detector_config.width_px / detector_config.height_px)
    return hfov, CAMERA_RANGE_M, tuple(spec.get("mount_m", HEAD_CAMERA_MOUNT_M))


def free_space_map(config: PipelineConfig, perception: Perception) -> FreeSpaceMap | None:
    """What the perception's sensors cover, for the controller's free-space rule (edge.plan.free_space): the
    LiDAR's sweeps and the camera's view. None for truth: ground truth sees everything."""
    if config.perception == "truth":
        return None
    camera = perception if isinstance(perception, DetectorPerception) else getattr(perception, "camera", None)
    view = camera_view(config, camera.detector.config) if camera is not None else None
    return FreeSpaceMap(scans=config.perception in LIDAR_PERCEPTIONS, camera_view=view)


def tracker(obs_len: int, dt_s: float, fps: float, **settings):
    """The person tracker, keeping the predictor's window at `fps`; settings: other TrackerConfig fields."""
    try:  # a stage of the sensor paths, an optional part of a robot build
        from edge.perception.tracker import (  # optional: a robot build may leave the camera stages out
            Tracker,
            TrackerConfig,
        )
    except ImportError as exc:
        raise StartupError(f"the detector stages are not in this build ({exc}); use --perception truth") from exc
    return Tracker(TrackerConfig(dt_s=dt_s, obs_len=obs_len, max_frame_hz=max(60.0, fps), **settings))


def _camera_path(config: PipelineConfig, obs_len: int, dt_s: float) -> tuple[DetectorPerception, str]:
    """The camera path (detector, projector, tracker) and the detector file it loaded."""
    try:  # the camera path's stages are an optional part of a robot build
        from edge.perception.detector import Detector  # optional: a robot build may leave the camera stages out
        from edge.perception.projection import (  # optional: a robot build may leave the camera stages out
            BoxProjector,
            PinholeCamera,
        )
    except ImportError as exc:
        raise StartupError(f"the detector stages are not in this build ({exc}); use --perception truth") from exc
    path = Path(config.detector_file)
    if not path.is_file():
        raise StartupError(f"detector model {path} does not exist")
    try:
        detector = Detector.load(path)
    except (ModelFileError, ValueError) as exc:
        raise StartupError(f"detector model {path}: {exc}") from exc
    spec = config.camera or {}
    camera = PinholeCamera.from_fov(
        detector.config.width_px,
        detector.config.height_px,
        float(spec.get("fovy_deg", HEAD_CAMERA_FOVY_DEG)),
        tuple(spec.get("mount_m", HEAD_CAMERA_MOUNT_M)),
        float(spec.get("pitch_down_deg", 0.0)),
    )
    return camera_perception(detector, BoxProjector(camera), obs_len, dt_s, config.fps, config.group_source), str(path)


def camera_perception(
    detector, projector, obs_len: int, dt_s: float, fps: float, group_source: str = "tracks"
) -> DetectorPerception:
    """The camera path as edge-run configures it: `detector` (anything with detect(rgb, depth) and a config),
    `projector` (BoxProjector, or a wrapper of one), the tracker keeping the predictor's window at `fps`.
    The detector evaluation builds its perception here too, with its own detect functions."""
    return DetectorPerception(detector, projector, tracker(obs_len, dt_s, fps), group_source)


@dataclass
class Parts:
    """What a pipeline is built from, loaded (and checked) before anything is opened; used once."""

    predictor: Predictor
    perception: Perception
    model_file: str  # "" for cv
    detector_file: str  # "" for truth


def load_parts(config: PipelineConfig, predictor: Predictor | None = None) -> Parts:
    """Load and check the model files; `predictor` replaces the configured one (e.g. a float model)."""
    model_file = ""
    if predictor is None:
        predictor, model_file = predictor_from_config(config)
    perception, detector_file = make_perception(config, predictor.obs_len, predictor.dt_s)
    return Parts(predictor, perception, model_file, detector_file)


def build_pipeline(
    config: PipelineConfig,
    sink,
    goal_m: tuple[float, float] = (0.0, 0.0),
    parts: Parts | None = None,
) -> Pipeline:
    """A ready pipeline: the predictor, fresh perception (or `parts` loaded before the sink was opened),
    the GVO controller with the free-space map of the perception's sensors, the scheduler at config.fps and
    the frame gate (camera images checked with the detector, sweeps with the LiDAR)."""
    parts = parts or load_parts(config)
    require_image = config.require_image or config.perception == "detector"
    require_scan = config.require_scan or config.perception in LIDAR_PERCEPTIONS
    pipeline = Pipeline(
        parts.perception,
        parts.predictor,
        Controller(config.gvo),
        sink,
        Scheduler(SchedulerConfig(fps=config.fps)),
        goal_m,
        gate=FrameGate(require_image=require_image, require_scan=require_scan),
        free_space=free_space_map(config, parts.perception),
    )
    pipeline.files = {"model": parts.model_file, "detector": parts.detector_file}
    return pipeline
