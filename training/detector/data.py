"""Labelled RGB-D frames for the group/person detector, rendered from the robot camera in crowd replays.

    manifest = render_dataset(Path("runs/detector_data"), DatasetConfig(frames=6000))
    frames = DetectorFrames.load(Path("runs/detector_data"), "train")   # in memory, torch Dataset

Episodes. Each episode is one real ETH/UCY scene (`sim.crowd.car_loop`) from a start step drawn
with weight ~ people present (busy periods are likelier), replayed as mocap capsules
(`sim.crowd.replay.CrowdReplay`). The robot is placed kinematically (no physics, no gait): it starts 1-9 m
from a person present at the start, heads roughly toward them, walks at 0-1.3 m/s with a random yaw
rate, and bobs in height / roll / pitch a little as a trotting base does. One frame every
`frame_spacing_s` (jittered). Frames where the camera sits inside a person are skipped; frames with
nobody in view are kept with probability `empty_keep`.

Appearance (so colour never identifies a group): every person gets a random colour (uniform hue,
random saturation and value) and a random radius and height per episode, independent of the group
label; the headlight, the directional light and the floor tint are random per episode.

Labels per frame (pixel boxes x0, y0, x1, y1 with x1, y1 exclusive, as `sim.sensors.camera`):
- persons: every person with a box from the segmentation render (`RgbdCamera.ground_truth_boxes`);
- groups: the people who walk together NOW: labelled members present at that instant linked within
  2.5 m (`edge.grouping.linking.link_groups` on current positions); a part of >= 2 members with >= 2 of
  them visible is a group, box = union of its visible members' boxes;
- true positions in the robot (base) frame, x forward, y left: a person's capsule axis; a group's
  centroid of its visible members; plus the robot's world pose (x, y, z, yaw).

Splits: train and val come from `train_scenes` (val = the last `val_fraction` of each scene's
steps, disjoint in time from train), test from `test_scenes`: no test scene is ever seen in
training. The split and every setting go into manifest.json.

Storage: one compressed .npz per episode (rgb uint8, depth in mm uint16, label tables).
"""

from __future__ import annotations

import colorsys
import hashlib
import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from edge.entities import GROUP_ENTITY_BASE
from edge.grouping.linking import DEFAULT_LINK_M, link_groups
from edge.replay.crowd import SCENES, load_replay
from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError
from sim.crowd.replay import CrowdReplay, parked

FORMAT_VERSION = 1
PARTS = ("train", "val", "test")
CAMERA_CLEAR_M = 0.35  # a person's axis closer than radius + this to the camera: frame skipped


class DatasetError(ValueError):
    """The dataset folder or a file in it is missing, of another version, or inconsistent."""


@dataclass(frozen=True)
class DatasetConfig(FrozenConfig):
    frames: int = 6000  # total over all parts (approximate: whole episodes)
    frames_per_episode: int = 16
    frame_spacing_s: float = 0.5  # mean time between frames of an episode (jittered +-50%)
    train_scenes: tuple[str, ...] = ("eth", "zara01", "students03")
    test_scenes: tuple[str, ...] = ("zara02", "hotel")
    val_fraction: float = 0.2  # last part of each train scene's time, for validation
    test_share: float = 0.2  # share of all frames rendered for test
    val_share: float = 0.12  # share of all frames rendered for validation
    empty_keep: float = 0.1  # probability to keep a frame with nobody visible
    robot_speed_mps: tuple[float, float] = (0.0, 1.3)
    start_distance_m: tuple[float, float] = (1.0, 9.0)
    base_height_m: tuple[float, float] = (0.27, 0.36)
    radius_m: tuple[float, float] = (0.17, 0.27)
    height_m: tuple[float, float] = (1.50, 1.95)
    seed: int = 0

    def __post_init__(self) -> None:
        require_positive(
            "DatasetConfig",
            frames=self.frames,
            frames_per_episode=self.frames_per_episode,
            frame_spacing_s=self.frame_spacing_s,
        )
        for name in ("train_scenes", "test_scenes"):
            for s in getattr(self, name):
                if s not in SCENES:
                    raise ConfigError(f"DatasetConfig.{name}: unknown scene {s!r}; choose from {', '.join(SCENES)}")
        if not self.train_scenes or not self.test_scenes:
            raise ConfigError("DatasetConfig: need at least one train scene and one test scene")
        both = set(self.train_scenes) & set(self.test_scenes)
        if both:
            raise ConfigError(f"DatasetConfig: scenes {sorted(both)} are in both train and test")
        for name in ("val_fraction", "test_share", "val_share", "empty_keep"):
            v = getattr(self, name)
            if not 0.0 <= v < 1.0:
                raise ConfigError(f"DatasetConfig.{name} must be in [0, 1), got {v}")
        if self.test_share + self.val_share >= 1.0:
            raise ConfigError("DatasetConfig: test_share + val_share must leave frames for training")
        for name in ("robot_speed_mps", "start_distance_m", "base_height_m", "radius_m", "height_m"):
            lo, hi = getattr(self, name)
            if not 0.0 <= lo <= hi:
                raise ConfigError(f"DatasetConfig.{name} must be a range (lo, hi) with 0 <= lo <= hi, got {lo, hi}")
        if 2 * self.radius_m[1] >= self.height_m[0]:
            raise ConfigError("DatasetConfig: the tallest radius must leave a capsule shorter than the shortest person")

    def to_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


# ---- labels of one frame ---------------------------------------------------------------------------
@dataclass(frozen=True)
class FrameLabels:
    person_ids: np.ndarray  # (n,) int64
    person_boxes_px: np.ndarray  # (n, 4) int32
    person_pixels: np.ndarray  # (n,) int64 visible pixels
    person_xy_robot_m: np.ndarray  # (n, 2) float32 true position, robot frame
    group_ids: np.ndarray  # (g,) int64
    group_boxes_px: np.ndarray  # (g, 4) int32
    group_visible: np.ndarray  # (g,) int64 visible members
    group_xy_robot_m: np.ndarray  # (g, 2) float32 centroid of the visible members, robot frame


def world_to_robot(xy_m: np.ndarray, robot_xy_m: np.ndarray, yaw_rad: float) -> np.ndarray:
    """(n, 2) world positions -> (n, 2) in the robot frame (x forward, y left)."""
    d = np.asarray(xy_m, np.float64) - np.asarray(robot_xy_m, np.float64)
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def frame_labels(
    person_ids: np.ndarray,
    person_boxes_px: np.ndarray,
    person_pixels: np.ndarray,
    all_ids: np.ndarray,
    all_xy_m: np.ndarray,
    all_labels: np.ndarray,
    robot_xy_m: np.ndarray,
    robot_yaw_rad: float,
    link_m: float = DEFAULT_LINK_M,
) -> FrameLabels:
    """Person and group labels of one frame.

    person_*: the visible persons (camera ground truth); all_ids (n,), all_xy_m (n, 2) world positions
    (NaN when absent), all_labels (n,) group labels (-1 = none) of everyone in the scene at that instant.
    Groups: present labelled people linked within `link_m` now; a part with >= 2 visible members.
    """
    all_ids = np.asarray(all_ids, np.int64)
    present = ~np.isnan(all_xy_m[:, 0])
    index_of = {int(p): i for i, p in enumerate(all_ids.tolist())}
    vis_index = np.array([index_of[int(p)] for p in person_ids.tolist()], np.int64)  # (n,) into all_*
    if not np.all(present[vis_index]):
        raise ValueError("frame_labels: a visible person has no position at this instant")
    part = np.full(all_ids.size, -1, np.int64)
    idx = np.flatnonzero(present)
    if idx.size:
        part[idx] = link_groups(all_xy_m[idx], np.asarray(all_labels)[idx], link_m)
    person_xy = world_to_robot(all_xy_m[vis_index], robot_xy_m, robot_yaw_rad).reshape(-1, 2)
    vis_part = part[vis_index]  # (n,)
    g_ids, g_boxes, g_vis, g_xy = [], [], [], []
    sizes = np.bincount(part[part >= 0], minlength=1)
    for p in np.unique(vis_part).tolist():
        if sizes[p] < 2:
            continue
        members = np.flatnonzero(vis_part == p)
        if members.size < 2:
            continue
        b = person_boxes_px[members]
        g_boxes.append([b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()])
        g_ids.append(GROUP_ENTITY_BASE + int(all_ids[part == p].min()))
        g_vis.append(members.size)
        g_xy.append(person_xy[members].mean(axis=0))
    return FrameLabels(
        person_ids=np.asarray(person_ids, np.int64),
        person_boxes_px=np.asarray(person_boxes_px, np.int32).reshape(-1, 4),
        person_pixels=np.asarray(person_pixels, np.int64),
        person_xy_robot_m=person_xy.astype(np.float32),
        group_ids=np.asarray(g_ids, np.int64),
        group_boxes_px=np.asarray(g_boxes, np.int32).reshape(-1, 4),
        group_visible=np.asarray(g_vis, np.int64),
        group_xy_robot_m=np.asarray(g_xy, np.float32).reshape(-1, 2),
    )


# ---- appearance ------------------------------------------------------------------------------------
def random_appearance(
    rng: np.random.Generator, n: int, cfg: DatasetConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-person rgba (n, 4), radius (n,), height (n,), drawn independently of any group label."""
    hue = rng.uniform(0.0, 1.0, n)
    sat = rng.uniform(0.0, 0.9, n)
    val = rng.uniform(0.15, 0.95, n)
    rgba = np.ones((n, 4))
    for i in range(n):
        rgba[i, :3] = colorsys.hsv_to_rgb(hue[i], sat[i], val[i])
    radius = rng.uniform(*cfg.radius_m, n)
    height = rng.uniform(*cfg.height_m, n)
    return rgba, radius, height


def randomise_lighting(model, rng: np.random.Generator) -> None:
    """Random headlight, directional light and floor tint on a compiled MjModel (rendering only)."""
    model.vis.headlight.ambient[:] = rng.uniform(0.1, 0.45)
    model.vis.headlight.diffuse[:] = rng.uniform(0.25, 0.8) * rng.uniform(0.85, 1.0, 3)
    for light in range(model.nlight):
        model.light_diffuse[light] = rng.uniform(0.2, 0.9) * rng.uniform(0.8, 1.0, 3)
        model.light_ambient[light] = rng.uniform(0.0, 0.3)
        d = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), -1.0])
        model.light_dir[light] = d / np.linalg.norm(d)
    for mat in range(model.nmat):
        model.mat_rgba[mat, :3] = rng.uniform(0.5, 1.6, 3).clip(0.0, 1.0) if rng.uniform() < 0.7 else 1.0


# ---- episodes --------------------------------------------------------------------------------------
def part_steps(n_steps: int, part: str, cfg: DatasetConfig) -> tuple[int, int]:
    """Replay step range [lo, hi) one part may use from a scene (train and val are disjoint in time)."""
    cut = int(round(n_steps * (1.0 - cfg.val_fraction)))
    if part == "train":
        return 0, cut
    if part == "val":
        return cut, n_steps
    return 0, n_steps


def _episode_window(replay, part: str, cfg: DatasetConfig, rng: np.random.Generator) -> tuple[int, int]:
    """(first step, length in steps) of the episode's replay window inside the part, drawn weighted by how
    many people are present at its start."""
    lo, hi = part_steps(replay.n_steps, part, cfg)
    span_steps = int(math.ceil(cfg.frames_per_episode * cfg.frame_spacing_s * 1.5 / replay.dt_s)) + 2
    if hi - lo <= span_steps + 1:
        raise DatasetError(f"{replay.scene} {part}: steps [{lo}, {hi}) are too few for an episode of {span_steps}")
    count = replay.present[lo : hi - span_steps].sum(axis=1).astype(np.float64)  # (k,)
    k0 = lo + int(rng.choice(count.size, p=(count + 0.5) / (count + 0.5).sum()))
    return k0, span_steps


def _robot_start(replay, crowd, k0: int, span_steps: int, cfg: DatasetConfig, rng: np.random.Generator):
    """The robot's start near someone present at the window's start (else the crowd's median), facing
    roughly toward them, and its motion. -> (xy (2,), yaw, speed, yaw rate, base height)."""
    now = crowd.positions_at(k0 * replay.dt_s)
    here = np.flatnonzero(~np.isnan(now[:, 0]))
    if here.size:
        anchor = now[rng.choice(here)]
    else:
        anchor = np.nanmedian(replay.positions_m[k0 : k0 + span_steps].reshape(-1, 2), axis=0)
        if np.isnan(anchor).any():
            anchor = np.zeros(2)
    dist = rng.uniform(*cfg.start_distance_m)
    bearing = rng.uniform(-math.pi, math.pi)
    xy = anchor + dist * np.array([math.cos(bearing), math.sin(bearing)])
    yaw = bearing + math.pi + rng.normal(0.0, math.radians(25.0))
    speed = rng.uniform(*cfg.robot_speed_mps)
    yaw_rate = rng.normal(0.0, 0.12)
    base_z = rng.uniform(*cfg.base_height_m)
    return xy, yaw, speed, yaw_rate, base_z


def _shoot(world, camera, crowd, people: np.ndarray, xy: np.ndarray, z: float, yaw: float, q, cfg: DatasetConfig,
           rng: np.random.Generator):
    """Robot at (xy, z, yaw) with orientation q, people at their positions: (frame, labels) rendered when
    the camera sees someone (a frame with nobody only with probability empty_keep), else None."""
    from sim.robot.mujoco_gl import mujoco  # deferred: pulls mujoco

    world.data.qpos[0:3] = (xy[0], xy[1], z)
    world.data.qpos[3:7] = q
    world.set_person_xy(parked(people))
    mujoco.mj_forward(world.model, world.data)
    gt = camera.ground_truth_boxes()
    if not (gt.person_ids.size or rng.uniform() < cfg.empty_keep):
        return None
    frame = camera.render()
    labels = frame_labels(
        gt.person_ids, gt.person_boxes_px, gt.person_pixels, crowd.ped_ids, people, crowd.labels, xy, yaw
    )
    return frame, labels


class _EpisodeFrames:
    """The kept frames of one episode and their label rows, gathered for the .npz."""

    def __init__(self) -> None:
        self.rgbs, self.depths, self.poses, self.times = [], [], [], []
        self.tables: dict[str, list] = {k: [] for k in FrameLabels.__dataclass_fields__}
        self.frame_of: dict[str, list] = {"person": [], "group": []}

    def add(self, frame, labels: FrameLabels, pose: tuple[float, float, float, float], t: float) -> None:
        i = len(self.rgbs)
        self.rgbs.append(frame.rgb.copy())
        self.depths.append(np.clip(np.rint(frame.depth_m * 1000.0), 0, 65535).astype(np.uint16))
        self.poses.append(pose)
        self.times.append(t)
        for k in self.tables:
            self.tables[k].append(getattr(labels, k))
        self.frame_of["person"].append(np.full(labels.person_ids.size, i, np.int64))
        self.frame_of["group"].append(np.full(labels.group_ids.size, i, np.int64))

    def arrays(self) -> dict | None:
        """The .npz arrays (None when no frame was kept)."""
        if not self.rgbs:
            return None
        out = {
            "rgb": np.stack(self.rgbs),  # (f, H, W, 3) uint8
            "depth_mm": np.stack(self.depths),  # (f, H, W) uint16, 0 = no return
            "robot_pose": np.asarray(self.poses, np.float64),  # (f, 4) x, y, z, yaw (world)
            "t_s": np.asarray(self.times, np.float64),  # (f,) replay time
            "person_frame": np.concatenate(self.frame_of["person"]),  # (n,) frame index of each person row
            "group_frame": np.concatenate(self.frame_of["group"]),
        }
        for k, rows in self.tables.items():
            out[k] = np.concatenate(rows)
        return out


def render_episode(replay, part: str, episode: int, cfg: DatasetConfig) -> dict | None:
    """Render one episode: dict of arrays for the .npz (None when no frame was kept)."""
    from sim.robot.world import Go2World  # deferred: pulls mujoco
    from sim.sensors.camera import RgbdCamera  # deferred: pulls mujoco

    rng = np.random.default_rng([cfg.seed, SCENES.index(replay.scene), PARTS.index(part), episode])
    k0, span_steps = _episode_window(replay, part, cfg, rng)
    crowd = CrowdReplay.window(replay, k0, k0 + span_steps)
    rgba, radius, height = random_appearance(rng, crowd.n_people, cfg)
    world = Go2World(persons=crowd.person_bodies(rgba=rgba, radius_m=radius, height_m=height))
    randomise_lighting(world.model, rng)
    camera = RgbdCamera(world)
    t = k0 * replay.dt_s
    xy, yaw, speed, yaw_rate, base_z = _robot_start(replay, crowd, k0, span_steps, cfg, rng)
    cam_x = world.camera_config.pos_body_m[0]
    kept = _EpisodeFrames()
    for _ in range(cfg.frames_per_episode):
        dt = cfg.frame_spacing_s * rng.uniform(0.5, 1.5)
        people = crowd.positions_at(t)  # (n, 2)
        roll, pitch = rng.normal(0.0, math.radians(1.5), 2)
        z = base_z + rng.normal(0.0, 0.01)
        q = _quat_from_rpy(roll, pitch, yaw)
        cam_xy = xy + cam_x * np.array([math.cos(yaw), math.sin(yaw)])
        gap = np.hypot(people[:, 0] - cam_xy[0], people[:, 1] - cam_xy[1]) - radius
        inside = bool(np.any(np.nan_to_num(gap, nan=np.inf) < CAMERA_CLEAR_M))
        if not inside:
            shot = _shoot(world, camera, crowd, people, xy, z, yaw, q, cfg, rng)
            if shot is not None:
                kept.add(*shot, (xy[0], xy[1], z, yaw), t)
        t += dt
        yaw += yaw_rate * dt
        xy = xy + speed * dt * np.array([math.cos(yaw), math.sin(yaw)])
        if t >= crowd.t_end_s - replay.dt_s:
            break
    camera.close()
    return kept.arrays()


def _quat_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _plan(cfg: DatasetConfig) -> list[tuple[str, str, int]]:
    """(part, scene, episode index) for every episode, spread over each part's scenes in turn."""
    shares = {"test": cfg.test_share, "val": cfg.val_share, "train": 1.0 - cfg.test_share - cfg.val_share}
    plan = []
    for part in PARTS:
        scenes = cfg.test_scenes if part == "test" else cfg.train_scenes
        n_ep = max(len(scenes), int(round(cfg.frames * shares[part] / cfg.frames_per_episode)))
        plan += [(part, scenes[e % len(scenes)], e) for e in range(n_ep)]
    return plan


def render_dataset(out: Path, cfg: DatasetConfig, progress: bool = True) -> dict:
    """Render every episode into `out` (one .npz each) and write out/manifest.json; returns the manifest."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    plan = _plan(cfg)
    replays = {s: load_replay(s) for s in sorted({scene for _, scene, _ in plan})}
    episodes = []
    t0 = time.perf_counter()
    bar = None
    if progress:
        from tqdm import tqdm  # optional dep (the train extra)

        bar = tqdm(total=len(plan), desc="render detector data", unit="episode")
    for part, scene, e in plan:
        arrays = render_episode(replays[scene], part, e, cfg)
        if bar is not None:
            bar.update(1)
        if arrays is None:
            continue
        name = f"{part}/{scene}_{e:04d}.npz"
        path = out / name
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, **arrays)
        episodes.append(
            {
                "file": name,
                "part": part,
                "scene": scene,
                "frames": int(arrays["rgb"].shape[0]),
                "persons": int(arrays["person_ids"].size),
                "groups": int(arrays["group_ids"].size),
                "sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
            }
        )
    if bar is not None:
        bar.close()
    parts = {}
    for part in PARTS:
        eps = [e for e in episodes if e["part"] == part]
        scenes = cfg.test_scenes if part == "test" else cfg.train_scenes
        parts[part] = {
            "scenes": list(scenes),
            "steps": {s: list(part_steps(replays[s].n_steps, part, cfg)) for s in scenes if s in replays},
            "episodes": len(eps),
            "frames": sum(e["frames"] for e in eps),
            "person_boxes": sum(e["persons"] for e in eps),
            "group_boxes": sum(e["groups"] for e in eps),
        }
    manifest = {
        "format_version": FORMAT_VERSION,
        "config": cfg.to_json(),
        "split": parts,
        "split_rule": "train/val from train_scenes (val = last val_fraction of each scene's steps); test scenes unseen",
        "image": {"width_px": 320, "height_px": 240, "rgb": "uint8", "depth": "uint16 mm along the ray, 0 = none"},
        "episodes": episodes,
        "render_seconds": round(time.perf_counter() - t0, 1),
        "bytes": sum((out / e["file"]).stat().st_size for e in episodes),
    }
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2) + "\n")
    return manifest


# ---- reading ---------------------------------------------------------------------------------------
def read_manifest(root: Path) -> dict:
    path = Path(root) / "manifest.json"
    if not path.is_file():
        raise DatasetError(f"{path}: no detector dataset here (render one with `sgnav data --detector --out DIR`)")
    manifest = json.loads(path.read_text())
    if manifest.get("format_version") != FORMAT_VERSION:
        raise DatasetError(f"{path}: format_version {manifest.get('format_version')} != {FORMAT_VERSION}")
    return manifest


def _torch_dataset_base():
    try:
        from torch.utils.data import Dataset  # optional heavy dep (the train extra)
    except ModuleNotFoundError:  # the reader works without torch, as a plain sequence
        return object
    return Dataset


class DetectorFrames(_torch_dataset_base()):
    """All frames of one part in memory; item i -> dict(rgb, depth_m, boxes_px (n, 4) float32, classes (n,))."""

    def __init__(self, rgb, depth_mm, boxes, classes, tables, scenes):
        self.rgb = rgb  # (N, H, W, 3) uint8
        self.depth_mm = depth_mm  # (N, H, W) uint16
        self.boxes = boxes  # N x (n_i, 4) float32, persons then groups
        self.classes = classes  # N x (n_i,) int64 index into CLASSES
        self.tables = tables  # N label tables (see frame_table)
        self.scenes = scenes  # (N,) scene name per frame

    @classmethod
    def load(cls, root: Path, part: str, max_frames: int = 0) -> DetectorFrames:
        if part not in PARTS:
            raise DatasetError(f"unknown part {part!r}; choose one of {', '.join(PARTS)}")
        manifest = read_manifest(root)
        files = [e for e in manifest["episodes"] if e["part"] == part]
        if not files:
            raise DatasetError(f"{root}: no {part} episodes in the manifest")
        rgbs, depths, boxes, classes, tables, scenes = [], [], [], [], [], []
        total = 0
        for e in files:
            path = Path(root) / e["file"]
            if not path.is_file():
                raise DatasetError(f"{path}: listed in the manifest but missing")
            with np.load(path) as z:
                arrays = {k: z[k] for k in z.files}
            n = arrays["rgb"].shape[0]
            if max_frames:
                n = min(n, max_frames - total)
            rgbs.append(arrays["rgb"][:n])
            depths.append(arrays["depth_mm"][:n])
            for i in range(n):
                table = frame_table(arrays, i)
                tables.append(table)
                scenes.append(e["scene"])
                b = np.concatenate([table["person_boxes_px"], table["group_boxes_px"]]).astype(np.float32)
                n_p, n_g = len(table["person_boxes_px"]), len(table["group_boxes_px"])
                boxes.append(b.reshape(-1, 4))
                classes.append(np.r_[np.zeros(n_p, np.int64), np.ones(n_g, np.int64)])
            total += n
            if max_frames and total >= max_frames:
                break
        return cls(np.concatenate(rgbs), np.concatenate(depths), boxes, classes, tables, np.asarray(scenes))

    def __len__(self) -> int:
        return int(self.rgb.shape[0])

    def select(self, index: np.ndarray) -> DetectorFrames:
        """The frames at `index` (e.g. one scene: frames.select(np.flatnonzero(frames.scenes == "hotel")))."""
        index = np.asarray(index, np.int64)
        pick = index.tolist()
        return DetectorFrames(
            self.rgb[index],
            self.depth_mm[index],
            [self.boxes[i] for i in pick],
            [self.classes[i] for i in pick],
            [self.tables[i] for i in pick],
            self.scenes[index],
        )

    def depth_m(self, i: int) -> np.ndarray:
        return self.depth_mm[i].astype(np.float32) * np.float32(0.001)  # (H, W)

    def __getitem__(self, i: int) -> dict:
        return {"rgb": self.rgb[i], "depth_m": self.depth_m(i), "boxes_px": self.boxes[i], "classes": self.classes[i]}


def frame_table(arrays: dict, i: int) -> dict:
    """The label rows of frame i of an episode's arrays (persons and groups), plus its pose and time."""
    p = arrays["person_frame"] == i
    g = arrays["group_frame"] == i
    table = {k: arrays[k][p] for k in ("person_ids", "person_boxes_px", "person_pixels", "person_xy_robot_m")}
    table.update({k: arrays[k][g] for k in ("group_ids", "group_boxes_px", "group_visible", "group_xy_robot_m")})
    table["robot_pose"] = arrays["robot_pose"][i]
    table["t_s"] = float(arrays["t_s"][i])
    return table
