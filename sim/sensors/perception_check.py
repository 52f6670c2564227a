"""Position error of box -> robot-frame projection on real renders of real crowd replays.

    from sim.sensors.perception_check import measure_position_error, ground_truth_boxes, check_frames
    figures = measure_position_error()                     # ground-truth boxes, scenes zara02 and hotel
    figures = measure_position_error(boxes_for=my_detector) # boxes_for(frame) -> (boxes_px, classes) or Detections
    figures["median"], figures["p90"]                      # metres, persons and groups together
    figures["person"]["median"], figures["group"]["p90"]   # per class, with counts
    for frame in check_frames(...): ...                    # the rendered frames themselves, with truth

The robot is placed kinematically (home pose, no gait) along crossings of the busiest periods of each
scene, drawn like the closed-loop suite's (`edge.replay.crowd.select_episodes`), at `speed_mps` along
the path with a random heading jitter so people appear at every bearing; the crowd is the real replay at
the matching replay time. Each frame is rendered with `sim.sensors.camera.RgbdCamera` (ray depth, 0 = no return).

Ground truth per frame: a person box per visible person (the camera's segmentation boxes) with the truth
at the person's centre; groups as the detector's labels define them (`training.detector.data`): the
labelled people present now linked within 2.5 m (`edge.grouping.linking.link_groups`, over everyone present,
seen or not); a linked part with two or more VISIBLE members is a group, its box the union of their
boxes and its truth the centroid of those visible members. Truth is moved to the robot (base) frame with
the base's true pose.

Scoring: the boxes from `boxes_for` (ground truth by default) are projected with `edge.perception.projection`; each
is matched to the ground-truth box of its class with the highest IoU (>= `min_iou`, each truth used once,
best IoU first), and its error is the distance between the projected and the true position. Errors count
for truth within `max_range_m` (8 m) of the camera, horizontally. Boxes that got no depth, and boxes that
matched no truth, are counted, not scored.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from edge.grouping.linking import DEFAULT_LINK_M, link_groups
from edge.perception.detector_config import CLASSES, Detections
from edge.perception.projection import GROUP, PERSON, BoxProjector, PinholeCamera, ProjectionConfig
from edge.replay.crowd import load_replay, select_episodes
from sim.crowd.replay import CrowdReplay, parked
from sim.robot.world import Go2World
from sim.sensors.camera import RgbdCamera
from sim.sensors.camera_config import CameraConfig

DEFAULT_SCENES: tuple[str, ...] = ("zara02", "hotel")  # the detector's held-out test scenes


def pinhole_camera(config: CameraConfig) -> PinholeCamera:
    """The edge-side pinhole model of the sim's head camera (the same intrinsics RgbdCamera uses)."""
    return PinholeCamera.from_fov(
        config.width_px, config.height_px, config.fovy_deg, config.pos_body_m, config.pitch_down_deg
    )


@dataclass(frozen=True)
class TruthBoxes:
    """Ground truth of one frame: boxes (pixel edges, x1 and y1 exclusive) and robot-frame positions."""

    boxes_px: np.ndarray  # (k, 4) int32
    classes: np.ndarray  # (k,) int64 index into CLASSES
    positions_m: np.ndarray  # (k, 2) robot frame: person centre, or centroid of the group's visible members
    range_m: np.ndarray  # (k,) horizontal distance from the camera
    member_ids: tuple[tuple[int, ...], ...]  # person ids in each box


@dataclass(frozen=True)
class CheckFrame:
    """What `boxes_for` is given: the rendered frame, its ground truth, and where it came from."""

    scene: str
    t_s: float  # replay time
    rgb: np.ndarray  # (H, W, 3) uint8
    depth_m: np.ndarray  # (H, W) float32 metres along the ray, 0 = no return
    truth: TruthBoxes
    robot_pose: tuple[float, float, float]  # base x_m, y_m, yaw_rad in the scene (world) frame


def ground_truth_boxes(frame: CheckFrame) -> tuple[np.ndarray, np.ndarray]:
    """The default `boxes_for`: the ground-truth boxes themselves."""
    return frame.truth.boxes_px, frame.truth.classes


def check_frames(
    scenes: Sequence[str] = DEFAULT_SCENES,
    episodes_per_scene: int = 4,
    frames_per_episode: int = 10,
    frame_spacing_s: float = 1.0,
    speed_mps: float = 1.0,
    yaw_jitter_rad: float = 0.6,
    seed: int = 0,
    camera: CameraConfig | None = None,
) -> Iterator[CheckFrame]:
    """Rendered frames with ground truth, episode after episode (see the module docstring).

    The heading jitter is drawn per frame, uniform in +-yaw_jitter_rad (0: face along the path).
    """
    if episodes_per_scene < 1 or frames_per_episode < 1 or frame_spacing_s <= 0 or speed_mps < 0:
        raise ValueError(
            "check_frames: need episodes_per_scene >= 1, frames_per_episode >= 1, "
            f"frame_spacing_s > 0, speed_mps >= 0; got {episodes_per_scene}, {frames_per_episode}, "
            f"{frame_spacing_s}, {speed_mps}"
        )
    cam_cfg = camera or CameraConfig()
    rng = np.random.default_rng(seed)
    for scene in scenes:
        replay = load_replay(scene)
        duration_s = (frames_per_episode - 1) * frame_spacing_s
        for ep in select_episodes(replay, episodes_per_scene, seed, max(speed_mps, 0.5), 3.0):
            k0 = ep.start_step
            k1 = k0 + int(math.ceil(duration_s / replay.dt_s)) + 1
            crowd = CrowdReplay.window(replay, k0, min(k1, replay.n_steps - 1))
            world = Go2World(camera=cam_cfg, persons=crowd.person_bodies())
            heading = math.atan2(ep.goal_m[1] - ep.start_m[1], ep.goal_m[0] - ep.start_m[0])
            with RgbdCamera(world) as cam:
                for j in range(frames_per_episode):
                    tau = j * frame_spacing_s
                    t_s = k0 * replay.dt_s + tau
                    if t_s > crowd.t_end_s:
                        break
                    s = min(speed_mps * tau, ep.length_m)
                    x = ep.start_m[0] + s * math.cos(heading)
                    y = ep.start_m[1] + s * math.sin(heading)
                    yaw = heading + (rng.uniform(-yaw_jitter_rad, yaw_jitter_rad) if yaw_jitter_rad else 0.0)
                    people = crowd.positions_at(t_s)  # (n, 2) world, NaN = absent
                    world.set_person_xy(parked(people))
                    world.rehome(x, y, yaw)  # runs mj_forward: mocap and camera poses up to date
                    rendered = cam.render(rgb=True, depth=True)
                    truth = _truth(world, cam, crowd, people)
                    yield CheckFrame(
                        scene, t_s, rendered.rgb.copy(), rendered.depth_m.copy(), truth, (x, y, world.base_yaw_rad())
                    )


def measure_position_error(
    boxes_for: Callable[[CheckFrame], object] = ground_truth_boxes,
    scenes: Sequence[str] = DEFAULT_SCENES,
    episodes_per_scene: int = 4,
    frames_per_episode: int = 10,
    frame_spacing_s: float = 1.0,
    speed_mps: float = 1.0,
    max_range_m: float = 8.0,
    min_iou: float = 0.5,
    seed: int = 0,
    camera: CameraConfig | None = None,
    projection: ProjectionConfig | None = None,
) -> dict:
    """Median and p90 projection error (metres) for persons, groups and both; see the module docstring."""
    if not 0.0 < min_iou <= 1.0 or max_range_m <= 0:
        raise ValueError(
            f"measure_position_error: need 0 < min_iou <= 1 and max_range_m > 0, got {min_iou}, {max_range_m}"
        )
    cam_cfg = camera or CameraConfig()
    projector = BoxProjector(pinhole_camera(cam_cfg), projection)
    errors = {PERSON: [], GROUP: []}
    counts = {"frames": 0, "boxes": 0, "no_depth": 0, "unmatched": 0, "out_of_range": 0}
    frames = check_frames(
        scenes, episodes_per_scene, frames_per_episode, frame_spacing_s, speed_mps, seed=seed, camera=cam_cfg
    )
    for frame in frames:
        boxes, classes = _as_boxes(boxes_for(frame))
        counts["frames"] += 1
        counts["boxes"] += int(boxes.shape[0])
        _score(projector, frame, boxes, classes, min_iou, max_range_m, errors, counts)
    out: dict = {"max_range_m": max_range_m, "scenes": list(scenes), **counts}
    both = np.array(errors[PERSON] + errors[GROUP])
    out.update(_stats(both))
    for cls in (PERSON, GROUP):
        out[CLASSES[cls]] = _stats(np.array(errors[cls]))
    return out


def _stats(err: np.ndarray) -> dict:
    if err.size == 0:
        return {"median": float("nan"), "p90": float("nan"), "n": 0}
    return {"median": float(np.median(err)), "p90": float(np.percentile(err, 90)), "n": int(err.size)}


def _as_boxes(result) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(result, Detections):
        return np.asarray(result.boxes_px), np.asarray(result.classes)
    if not (isinstance(result, tuple) and len(result) == 2):
        raise TypeError(f"boxes_for must return Detections or (boxes_px (n, 4), classes (n,)), got {type(result)}")
    return np.asarray(result[0]).reshape(-1, 4), np.asarray(result[1]).reshape(-1).astype(np.int64)


def _truth(world: Go2World, cam: RgbdCamera, crowd: CrowdReplay, people_world: np.ndarray) -> TruthBoxes:
    gt = cam.ground_truth_boxes()
    index = np.searchsorted(crowd.ped_ids, gt.person_ids) if np.all(np.diff(crowd.ped_ids) > 0) else None
    if index is None:
        lookup = {int(p): i for i, p in enumerate(crowd.ped_ids.tolist())}
        index = np.array([lookup[int(p)] for p in gt.person_ids], dtype=np.int64)
    xy_world = people_world[index]  # (n, 2) visible persons
    base = world.base_pos_m()[0:2]
    yaw = world.base_yaw_rad()
    c, s = math.cos(yaw), math.sin(yaw)
    d = xy_world - base
    xy = np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)  # (n, 2) robot frame
    boxes = [gt.person_boxes_px]
    classes = [np.full(gt.person_ids.size, PERSON, dtype=np.int64)]
    positions = [xy]
    members: list[tuple[int, ...]] = [(int(p),) for p in gt.person_ids]
    if gt.person_ids.size >= 2:
        present = np.flatnonzero(~np.isnan(people_world[:, 0]))  # link over everyone there, seen or not
        part_all = np.full(crowd.n_people, -1, dtype=np.int64)
        part_all[present] = link_groups(people_world[present], crowd.labels[present], DEFAULT_LINK_M)
        part = part_all[index]  # (n,) linked part of each visible person
        for p in np.unique(part).tolist():
            rows = np.flatnonzero(part == p)
            if rows.size < 2:
                continue
            b = gt.person_boxes_px[rows]
            boxes.append(np.array([[b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()]], dtype=np.int32))
            classes.append(np.array([GROUP], dtype=np.int64))
            positions.append(xy[rows].mean(axis=0, keepdims=True))
            members.append(tuple(int(q) for q in gt.person_ids[rows]))
    pos = np.concatenate(positions).reshape(-1, 2)
    mount = np.array(world.camera_config.pos_body_m[:2])
    return TruthBoxes(
        boxes_px=np.concatenate(boxes).reshape(-1, 4).astype(np.int32),
        classes=np.concatenate(classes),
        positions_m=pos,
        range_m=np.hypot(pos[:, 0] - mount[0], pos[:, 1] - mount[1]),
        member_ids=tuple(members),
    )


def box_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n, m) IoU of pixel boxes a (n, 4) and b (m, 4), edges x0, y0, x1, y1 (x1, y1 exclusive)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    w = np.clip(np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]), 0, None)
    h = np.clip(np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]), 0, None)
    inter = w * h
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def _score(projector, frame, boxes, classes, min_iou, max_range_m, errors, counts) -> None:
    truth = frame.truth
    proj = projector.project(boxes, classes, frame.depth_m)
    counts["no_depth"] += proj.n_no_depth
    used = np.zeros(truth.classes.size, dtype=bool)
    iou = box_iou(boxes[proj.box_index], truth.boxes_px)  # (k, t)
    iou[proj.classes[:, None] != truth.classes[None, :]] = 0.0
    order = np.argsort(-iou.max(axis=1, initial=0.0), kind="stable")  # best-overlapping boxes pick first
    for i in order.tolist():
        cand = np.where(used, 0.0, iou[i])
        j = int(np.argmax(cand)) if cand.size else -1
        if j < 0 or cand[j] < min_iou:
            counts["unmatched"] += 1
            continue
        used[j] = True
        if truth.range_m[j] > max_range_m:
            counts["out_of_range"] += 1
            continue
        err = float(np.hypot(*(proj.positions_m[i] - truth.positions_m[j])))
        errors[int(proj.classes[i])].append(err)
