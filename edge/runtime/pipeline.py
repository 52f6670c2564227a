"""The per-frame pipeline: capture -> detector -> projection -> tracker -> grouping -> SG-LSTM -> GVO -> command.

    pipeline = Pipeline(perception, predictor, controller, sink, scheduler, goal_m)
    result = pipeline.run_frame(source.read)        # one frame, every stage timed

Stages and what each hands on (everything in the odometry frame, metres):

    capture     source.read() -> Frame (RGB-D, robot odometry, time; ground truth in the sim)
    detector    perception.detect(frame) -> detections (boxes; `TruthPerception`: the sim's people)
    projection  perception.project(frame, detections) -> Observations (n, 2) positions + ids/labels
    tracker     perception.track(t_s, observations | None) -> Tracks (per-person histories 0.4 s apart)
    grouping    Tracks -> partition: entity index per track (labelled members linked within 2.5 m now)
    predictor   entities (people and groups) -> SG-LSTM mean + sigma per entity (cached for GVO)
    gvo         Controller.step -> (u_s, u_phi), with the space the sensors covered lately (free_space:
                edge.plan.free_space, fed with each trusted frame's sweep and camera view; None for truth)
    command     sink.set_setpoint(u_s, u_phi): the host streams it on its own period

Perception is pluggable (`Perception`): `TruthPerception` feeds ground-truth positions
(the sim's, or a replay's) through the same tracker/grouping/predictor/GVO stages;
the camera detector, projection and tracker modules plug in as `DetectorPerception`.

Overrun fallbacks (`edge.runtime.scheduler.FALLBACKS`), when the scheduler says a stage does not run:
detector -> no new detections (projection does not run either; the tracker extrapolates);
predictor -> constant-velocity predictions; grouping -> the previous frame's partition by
track id. A fallback's cost is part of the frame's end-to-end time, not of the stage.
NumPy only.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from edge.entities import GROUP_ENTITY_BASE, PERSON_RADIUS_M, Entity, group_entity
from edge.grouping.linking import link_groups
from edge.grouping.online import OnlineGrouper
from edge.perception.projection import box_owner
from edge.perception.scan import LaserScan, ScanError, check_scan
from edge.plan.free_space import FreeSpaceMap
from edge.plan.gvo import Command, Controller
from edge.plan.kinematics import RobotState
from edge.predict.registry import ConstantVelocityPredictor, Predictor
from edge.runtime.scheduler import FrameReport, Scheduler

TRACK_COAST_S = 0.8  # an unseen person is extrapolated this long, then dropped (edge.perception.tracker's max_coast_s)
PERCEPTION_HOLD_S = 0.5  # no trusted frame this long: command a stop until one arrives
MIN_VALID_DEPTH_FRACTION = 0.05  # a forward camera in a room sees something
MIN_RGB_MEAN = 2.0  # darker than this (of 255) is a dead sensor, not a dark room
SCAN_MAX_AGE_S = 0.25  # no sweep newer than this (10 Hz: one missed sweep passes, two do not): refused
MAX_SCAN_NAN_FRACTION = 0.5  # NaN on more of a sweep's beams than this is a dead LiDAR, not dropouts


class PipelineError(RuntimeError):
    """A stage produced something the next stage cannot use; the message names the stage."""


@dataclass(frozen=True, eq=False)
class Frame:
    """One captured frame; the robot's odometry at capture time."""

    t_s: float  # odometry clock
    x_m: float
    y_m: float
    yaw_rad: float
    speed_mps: float
    rgb: np.ndarray | None = None  # (H, W, 3) uint8
    depth_m: np.ndarray | None = None  # (H, W) float32 metres, 0 = no return
    truth_xy_m: np.ndarray | None = None  # (n, 2) people, odometry frame (sim / annotated replay)
    truth_ids: np.ndarray | None = None  # (n,) int64
    truth_labels: np.ndarray | None = None  # (n,) int64 group label, -1 = alone
    image_t_s: float | None = None  # the camera's own stamp of rgb/depth (a repeated stamp: a frozen sensor)
    scan: Any = None  # the LiDAR's latest sweep (edge.perception.scan.LaserScan); its stamp tells a new one
    truth_static_xy_m: np.ndarray | None = None  # (k, 2) static obstacles (clutter) as disks, odometry frame (sim)
    truth_static_radius_m: np.ndarray | None = None  # (k,) their radii
    truth_visible: np.ndarray | None = None  # (n,) bool: the LiDAR returned from this person lately (sim scoring)


@dataclass(frozen=True, eq=False)
class Observations:
    """People seen in one frame, odometry frame."""

    xy_m: np.ndarray  # (n, 2)
    ids: np.ndarray | None = None  # (n,) int64 track ids when the source knows them (ground truth)
    labels: np.ndarray | None = None  # (n,) int64 group labels, -1 = alone, when known
    person_group: np.ndarray | None = None  # detector path: (n_person,) group detection owning each person row


@dataclass(frozen=True, eq=False)
class Tracks:
    """Confirmed tracks at time t_s: per-person histories, rows dt_s apart, the last at t_s."""

    t_s: float
    dt_s: float
    ids: np.ndarray  # (n,) int64
    xy_m: np.ndarray  # (n, 2) now
    histories_m: list[np.ndarray]  # n arrays (rows_i >= 1, 2), oldest first
    labels: np.ndarray | None = None  # (n,) int64 group labels, -1 = alone; None: nothing known
    entities: list[Entity] | None = None  # a tracker that forms groups itself hands its entities on

    @staticmethod
    def empty(t_s: float, dt_s: float) -> Tracks:
        return Tracks(t_s, dt_s, np.zeros(0, np.int64), np.zeros((0, 2)), [], np.zeros(0, np.int64))


class Perception(Protocol):
    name: str
    groups_from_tracks: bool  # True: the grouping stage finds groups from the tracks' motion (TrackGrouper)

    def detect(self, frame: Frame) -> Any: ...

    def project(self, frame: Frame, detections: Any) -> Observations: ...

    def track(self, frame: Frame, observations: Observations | None) -> Tracks: ...

    # Optional: static_obstacles(frame) -> (centres (k, 2), radii (k,)) odometry frame, or (None, None):
    # the clutter GVO avoids as obstacles that do not move (`Pipeline._plan`).


class CommandSink(Protocol):
    def set_setpoint(self, speed_mps: float, steer_rad: float) -> None: ...


class DryRunSink:
    """`--dry-run`: commands go nowhere but are counted."""

    def __init__(self) -> None:
        self.count = 0
        self.last: tuple[float, float] | None = None

    def set_setpoint(self, speed_mps: float, steer_rad: float) -> None:
        self.count += 1
        self.last = (float(speed_mps), float(steer_rad))


class FrameHistory:
    """Per-id positions over the last frames, resampled dt_s apart (vectorised over ids).

    A ring of the last `n_frames` frame times and a (capacity, n_frames, 2) position
    buffer (NaN where an id was not seen); a history is the rows at t, t - dt, ...
    (linear between frames), only as far back as the id was seen without a gap.
    """

    def __init__(self, obs_len: int, dt_s: float, fps: float, capacity: int = 512) -> None:
        if obs_len < 2 or not (dt_s > 0 and fps > 0) or capacity < 1:
            raise ValueError(f"FrameHistory: need obs_len >= 2, dt_s > 0, fps > 0, got {obs_len}, {dt_s}, {fps}")
        self.obs_len, self.dt_s = int(obs_len), float(dt_s)
        self.n_frames = int(math.ceil((obs_len - 1) * dt_s * fps)) + 3
        self.capacity = int(capacity)
        self._t = np.full(self.n_frames, -np.inf)  # (n_frames,) ring of frame times
        self._xy = np.full((self.capacity, self.n_frames, 2), np.nan)  # (capacity, n_frames, 2)
        self._head = -1
        self._slot_of: dict[int, int] = {}
        self._id_of = np.full(self.capacity, -1, dtype=np.int64)
        self._last_seen = np.full(self.capacity, -np.inf)
        self._lags = np.arange(self.obs_len - 1, -1, -1, dtype=np.float64) * self.dt_s  # (obs_len,) oldest first

    def _slot(self, track_id: int, t_s: float) -> int:
        slot = self._slot_of.get(track_id)
        if slot is not None:
            return slot
        free = np.flatnonzero(self._id_of < 0)
        if free.size:
            slot = int(free[0])
        else:  # reuse the longest-unseen slot
            slot = int(np.argmin(self._last_seen))
            del self._slot_of[int(self._id_of[slot])]
        self._id_of[slot] = track_id
        self._slot_of[track_id] = slot
        self._xy[slot] = np.nan
        return slot

    def update(self, t_s: float, ids: np.ndarray, xy_m: np.ndarray) -> list[np.ndarray]:
        """Add one frame; returns each given id's history (rows_i, 2), oldest first."""
        if self._head >= 0 and t_s <= self._t[self._head]:
            raise PipelineError(f"tracker: frame time {t_s} s does not move forward (last {self._t[self._head]} s)")
        self._head = (self._head + 1) % self.n_frames
        self._t[self._head] = t_s
        self._xy[:, self._head] = np.nan
        slots = np.array([self._slot(int(i), t_s) for i in ids.tolist()], dtype=np.int64)  # (n,)
        if slots.size == 0:
            return []
        self._xy[slots, self._head] = xy_m
        self._last_seen[slots] = t_s
        order = (self._head + 1 + np.arange(self.n_frames)) % self.n_frames  # oldest frame first
        times = self._t[order]  # (n_frames,) ascending, -inf where unfilled
        query = t_s - self._lags  # (obs_len,)
        hi = np.clip(np.searchsorted(times, query, side="left"), 1, self.n_frames - 1)  # (obs_len,)
        lo = hi - 1
        with np.errstate(invalid="ignore"):  # -inf (unfilled ring slots) minus -inf
            span = times[hi] - times[lo]
            valid = np.isfinite(span) & (span > 0)
            w = np.where(valid, (query - times[lo]) / np.where(valid, span, 1.0), 1.0)
        w = np.clip(w, 0.0, 1.0)
        too_old = query < times[np.isfinite(times)][0] - 1e-9  # before the oldest frame kept
        buf = self._xy[slots][:, order]  # (n, n_frames, 2)
        a, b = buf[:, lo], buf[:, hi]  # (n, obs_len, 2) the frames either side of each row
        mixed = a + w[None, :, None] * (b - a)
        rows = np.where((w >= 1.0 - 1e-6)[None, :, None], b, np.where((w <= 1e-6)[None, :, None], a, mixed))
        rows[:, too_old] = np.nan
        rows[:, -1] = xy_m  # exactly now
        ok = ~np.isnan(rows[..., 0])  # (n, obs_len)
        run = np.cumprod(ok[:, ::-1], axis=1).sum(axis=1)  # (n,) contiguous rows up to now
        return [rows[j, self.obs_len - r :] for j, r in enumerate(run.tolist())]


class TruthPerception:
    """Ground-truth people (the sim's, or an annotated replay's) as the detector stage's output.

    detect: the frame's truth positions; project: nothing to do (already metric, odometry
    frame); track: per-id histories 0.4 s apart. A person not in this frame's observations
    (the detector skipped, the frame refused, nobody reported) is coasted as a tracker coasts a
    confirmed track: moved on from their last MEASURED position at their measured velocity, for
    at most `coast_s` since that measurement, then dropped.

    Velocities come from measurements only: the difference between two measured positions of the
    same id over their time apart. A coasted position is a guess and never enters a velocity
    (a velocity taken against a coasted position feeds its own error back, and with uneven
    frame spacing, as overruns make it, that error grows geometrically into positions
    hundreds of kilometres away).
    """

    name = "truth"
    groups_from_tracks = False  # ground truth carries group labels

    def __init__(self, obs_len: int, dt_s: float, fps: float, coast_s: float = TRACK_COAST_S) -> None:
        self.history = FrameHistory(obs_len, dt_s, fps)
        self.dt_s = float(dt_s)
        self.coast_s = float(coast_s)
        self.coasted = 0  # track-frames reported from a coasted position
        # per id: last measured time, position (2,), velocity (2,), group label
        self._last: dict[int, tuple[float, np.ndarray, np.ndarray, int]] = {}

    def detect(self, frame: Frame) -> Observations:
        if frame.truth_xy_m is None or frame.truth_ids is None:
            raise PipelineError("detector (truth): this frame carries no ground-truth people")
        xy = np.asarray(frame.truth_xy_m, dtype=np.float64).reshape(-1, 2)
        keep = np.all(np.isfinite(xy), axis=1)
        ids = np.asarray(frame.truth_ids, dtype=np.int64)[keep]
        labels = None if frame.truth_labels is None else np.asarray(frame.truth_labels, dtype=np.int64)[keep]
        return Observations(xy[keep], ids, labels)

    def project(self, frame: Frame, detections: Observations) -> Observations:
        return detections

    def static_obstacles(self, frame: Frame) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The frame's true clutter disks (an oracle, like its people): centres (k, 2), radii (k,); or Nones."""
        return frame.truth_static_xy_m, frame.truth_static_radius_m

    def track(self, frame: Frame, observations: Observations | None) -> Tracks:
        t_s = frame.t_s
        if observations is None:
            observations = Observations(np.zeros((0, 2)), np.zeros(0, np.int64), np.zeros(0, np.int64))
        elif observations.ids is None:
            raise PipelineError("tracker (truth): observations need ids")
        self._measure(t_s, observations)
        ids, xy, labels = self._with_coasted(t_s, observations)
        hist = self.history.update(t_s, ids, xy)
        return Tracks(t_s, self.dt_s, ids, xy, hist, labels)

    def _measure(self, t_s: float, observations: Observations) -> None:
        """Each measured id's velocity since its last measurement (0 when it has none, or no time passed)."""
        labels = observations.labels
        for k, i in enumerate(observations.ids.tolist()):
            xy = observations.xy_m[k].copy()
            vel = np.zeros(2)
            last = self._last.get(i)
            if last is not None and t_s > last[0]:
                vel = (xy - last[1]) / (t_s - last[0])
            self._last[i] = (t_s, xy, vel, -1 if labels is None else int(labels[k]))

    def _with_coasted(self, t_s: float, observations: Observations) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """The observations plus every recently measured id they miss, at its coasted position."""
        seen = set(observations.ids.tolist())
        rows, gone = [], []
        for i, (t0, xy, vel, label) in self._last.items():
            if i in seen:
                continue
            if t_s - t0 > self.coast_s + 1e-9:
                gone.append(i)
            else:
                rows.append((i, xy + vel * (t_s - t0), label))
        for i in gone:
            del self._last[i]
        if not rows:
            return observations.ids, observations.xy_m, observations.labels
        self.coasted += len(rows)
        ids = np.concatenate([observations.ids, np.array([r[0] for r in rows], np.int64)])
        xy = np.concatenate([observations.xy_m.reshape(-1, 2), np.array([r[1] for r in rows])])
        if observations.labels is None:  # a source that labels nobody: none for the coasted either
            return ids, xy, None
        return ids, xy, np.concatenate([observations.labels, np.array([r[2] for r in rows], np.int64)])


class TrackGrouper:
    """Groups from the tracks' own motion, for perception that labels nobody (the camera path).

    `edge.grouping.online.OnlineGrouper` (the trajectory group detector scored in `sgnav groups`) over every
    track's observed window, obs_len rows dt_s apart (a shorter history is extended backward at its
    first velocity, a single row stands still). The grouper's evidence is per predictor step, so it
    is updated once per dt_s of frame time, not every frame; between updates each track keeps the
    label it got (a track born since is alone until the next update).
    """

    def __init__(self, obs_len: int, dt_s: float) -> None:
        self.obs_len, self.dt_s = int(obs_len), float(dt_s)
        self.grouper = OnlineGrouper()
        self._t_s = -math.inf
        self._label_of: dict[int, int] = {}
        self.updates = 0

    def window(self, tracks: Tracks) -> np.ndarray:
        """(n, obs_len, 2) every track's observed window, oldest first."""
        out = np.empty((tracks.ids.shape[0], self.obs_len, 2))
        for row, h in enumerate(tracks.histories_m):
            h = h[-self.obs_len :]
            n = h.shape[0]
            step = h[1] - h[0] if n > 1 else np.zeros(2)
            back = np.arange(self.obs_len - n, 0, -1, dtype=np.float64)[:, None]  # (obs_len - n, 1)
            out[row, : self.obs_len - n] = h[0] - back * step
            out[row, self.obs_len - n :] = h
        return out

    def labels(self, tracks: Tracks) -> np.ndarray:
        """(n,) int64 group labels of the tracks, -1 = alone."""
        ids = tracks.ids
        if tracks.t_s - self._t_s >= self.dt_s - 1e-9:
            labels = self.grouper.update(ids, self.window(tracks) if ids.size else np.zeros((0, 2, 2)))
            self._label_of = dict(zip(ids.tolist(), labels.tolist(), strict=True))
            self._t_s = tracks.t_s
            self.updates += 1
            return np.asarray(labels, dtype=np.int64)
        return np.array([self._label_of.get(i, -1) for i in ids.tolist()], dtype=np.int64)


def partition_tracks(tracks: Tracks, link_m: float, grouper: TrackGrouper | None = None) -> np.ndarray:
    """(n,) entity index per track: members of one label linked within link_m now.

    Labels come from the tracks (ground truth) or, when they carry none, from `grouper`."""
    n = tracks.ids.shape[0]
    if tracks.entities is not None:  # the tracker formed the groups
        return np.arange(n, dtype=np.int64)
    if tracks.labels is not None:
        labels = tracks.labels
    elif grouper is not None:
        labels = grouper.labels(tracks)
    else:
        labels = np.full(n, -1, np.int64)
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    return link_groups(tracks.xy_m, labels, link_m)


def reuse_partition(tracks: Tracks, prev_ids: np.ndarray, prev_part: np.ndarray) -> np.ndarray:
    """The previous frame's partition for the tracks still present; new tracks are alone."""
    key: dict[int, int] = {int(i): int(p) for i, p in zip(prev_ids.tolist(), prev_part.tolist(), strict=True)}
    base = int(prev_part.max()) + 1 if prev_part.size else 0
    raw = np.array([key.get(int(i), base + k) for k, i in enumerate(tracks.ids.tolist())], dtype=np.int64)
    _, part = np.unique(raw, return_inverse=True)
    return part.astype(np.int64)


def entities_from_tracks(tracks: Tracks, part: np.ndarray) -> list[Entity]:
    """People and groups (a linked part of two or more is ONE group entity) from tracks and a partition."""
    out: list[Entity] = []
    if part.size == 0:
        return out
    for p in range(int(part.max()) + 1):
        members = np.flatnonzero(part == p)
        if members.size == 0:
            continue
        if members.size == 1:
            j = int(members[0])
            out.append(
                Entity(int(tracks.ids[j]), "person", 1, tracks.histories_m[j], PERSON_RADIUS_M, tracks.t_s, tracks.dt_s)
            )
            continue
        rows = min(tracks.histories_m[j].shape[0] for j in members.tolist())
        stacked = np.stack([tracks.histories_m[j][-rows:] for j in members.tolist()])  # (n_members, rows, 2)
        gid = GROUP_ENTITY_BASE + int(tracks.ids[members].min())
        out.append(group_entity(gid, stacked, tracks.t_s, tracks.dt_s, PERSON_RADIUS_M))
    return out


def predictor_input(entities: Sequence[Entity], obs_len: int) -> np.ndarray:
    """(n_known, obs_len, 2): the observed window of every entity with a velocity, as GVO builds it
    (a short history extended backward at its first velocity)."""
    known = [e for e in entities if e.history_m.shape[0] > 1]
    obs = np.empty((len(known), obs_len, 2))
    for row, ent in enumerate(known):
        h = ent.history_m
        n = h.shape[0]
        if n >= obs_len:
            obs[row] = h[n - obs_len :]
        else:
            back = np.arange(obs_len - n, 0, -1, dtype=np.float64)[:, None]  # (obs_len - n, 1)
            obs[row, : obs_len - n] = h[0] - back * (h[1] - h[0])
            obs[row, obs_len - n :] = h
    return obs


class PlannedPredictions:
    """The GVO controller's predictor: hands back the predictor stage's output for the same input.

    Anything else (which would mean the two stages disagree on the input) is predicted with
    constant velocity and counted in `mismatches`.
    """

    def __init__(self, obs_len: int, pred_len: int, dt_s: float, name: str) -> None:
        self.obs_len, self.pred_len, self.dt_s, self.name = obs_len, pred_len, dt_s, name
        self._fallback = ConstantVelocityPredictor(obs_len=obs_len, pred_len=pred_len, dt_s=dt_s)
        self._obs: np.ndarray | None = None
        self._mean = self._sigma = np.zeros((0, pred_len, 2))
        self.mismatches = 0

    def set(self, obs_m: np.ndarray, mean_m: np.ndarray, sigma_m: np.ndarray) -> None:
        self._obs, self._mean, self._sigma = obs_m, mean_m, sigma_m

    def predict(self, obs_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self._obs is not None and obs_m.shape == self._obs.shape and np.array_equal(obs_m, self._obs):
            return self._mean, self._sigma
        self.mismatches += 1
        return self._fallback.predict(obs_m)


@dataclass
class FrameResult:
    report: FrameReport
    frame: Frame | None
    command: Command | None
    entities: list[Entity] = field(default_factory=list)
    mode: str = ""  # the controller's decision mode
    tracks: Tracks | None = None  # the person tracks this frame's entities were formed from
    partition: np.ndarray | None = None  # (n tracks,) the entity each track went into (the groups found)


class FrameGate:
    """What the edge refuses to plan on, and how long it plans without a trusted frame.

    `check(frame)` returns why a frame cannot be trusted ("" when it can): with an image required
    (the camera path, or a sim that checks its camera), a missing image, an image whose stamp did
    not advance (a frozen sensor), NaN or inf depth anywhere, depth returns on under 5 % of the
    pixels, or an all-black image. With a scan required (a perception that reads the LiDAR, or a sim
    that checks it), the frame's latest sweep (a frame carries the newest sweep until the next; a
    sweep seen before is not checked again): none ("no scan"), not a valid LaserScan ("malformed
    scan"), none newer than `scan_max_age_s` ("stale scan": the LiDAR stopped, or repeats its stamp),
    a new sweep that does not advance the stamp or repeats the last one's ranges exactly (a real
    sweep's noise never does: "frozen scan"), or NaN on more than half its beams ("unreadable
    scan": a dead sensor, not dropouts; a blinded sector passes, for the free-space rule). A refused
    frame's people are not used: the tracker coasts.
    `holding(t_s)`: no trusted frame for `hold_s` (or none yet): the pipeline commands a stop.
    """

    def __init__(
        self,
        require_image: bool = False,
        hold_s: float = PERCEPTION_HOLD_S,
        require_scan: bool = False,
        scan_max_age_s: float = SCAN_MAX_AGE_S,
    ) -> None:
        self.require_image = bool(require_image)
        self.require_scan = bool(require_scan)
        self.hold_s = float(hold_s)
        self.scan_max_age_s = float(scan_max_age_s)
        self.refused: dict[str, int] = {}
        self.stops = 0  # frames on which the gate commanded a stop
        self._last_ok_s = -math.inf
        self._last_stamp_s = -math.inf
        self._scan: LaserScan | None = None  # the newest sweep accepted

    def problem(self, frame: Frame) -> str:
        return self._image_problem(frame) or self._scan_problem(frame)

    def _scan_problem(self, frame: Frame) -> str:
        if not self.require_scan:
            return ""
        scan = frame.scan
        if scan is None:
            return "no scan"
        if scan is not self._scan:  # a sweep this gate has not accepted before
            if not isinstance(scan, LaserScan):
                return "malformed scan"
            try:
                check_scan(scan)
            except ScanError:
                return "malformed scan"
            last = self._scan
            if last is not None and scan.stamp_s <= last.stamp_s:
                return "frozen scan"
            if last is not None and np.array_equal(scan.ranges_m, last.ranges_m, equal_nan=True):
                return "frozen scan"
            if np.count_nonzero(np.isnan(scan.ranges_m)) > MAX_SCAN_NAN_FRACTION * scan.ranges_m.size:
                return "unreadable scan"
            self._scan = scan
        if frame.t_s - scan.stamp_s > self.scan_max_age_s + 1e-9:
            return "stale scan"
        return ""

    def _image_problem(self, frame: Frame) -> str:
        if not self.require_image and frame.rgb is None and frame.depth_m is None:
            return ""  # a source without a camera (truth replay): nothing to check
        if frame.rgb is None or frame.depth_m is None:
            return "no image"
        if frame.image_t_s is not None:
            if frame.image_t_s <= self._last_stamp_s:
                return "frozen image"
            self._last_stamp_s = frame.image_t_s
        depth = np.asarray(frame.depth_m)
        if not np.all(np.isfinite(depth)):
            return "non-finite depth"
        if np.count_nonzero(depth > 0) < MIN_VALID_DEPTH_FRACTION * depth.size:
            return "no depth returns"
        if float(np.asarray(frame.rgb).mean()) < MIN_RGB_MEAN:
            return "black image"
        return ""

    def check(self, frame: Frame) -> str:
        """problem(frame), counted; a trusted frame restarts the hold clock."""
        problem = self.problem(frame)
        if problem:
            self.refused[problem] = self.refused.get(problem, 0) + 1
        else:
            self._last_ok_s = frame.t_s
        return problem

    def holding(self, t_s: float) -> bool:
        return t_s - self._last_ok_s > self.hold_s + 1e-9

    @property
    def refused_total(self) -> int:
        return sum(self.refused.values())


class Pipeline:
    def __init__(
        self,
        perception: Perception,
        predictor: Predictor,
        controller: Controller,
        sink: CommandSink,
        scheduler: Scheduler,
        goal_m: Sequence[float],
        link_m: float = 2.5,
        gate: FrameGate | None = None,
        free_space: FreeSpaceMap | None = None,
    ) -> None:
        self.perception = perception
        self.predictor = predictor
        self.controller = controller
        self.sink = sink
        self.scheduler = scheduler
        self.goal_m = np.asarray(goal_m, dtype=np.float64).reshape(2)
        self.link_m = float(link_m)
        self.gate = gate or FrameGate()
        self.free_space = free_space  # what the sensors covered lately (edge.plan.free_space); None: truth
        self.free_space_limited = 0  # frames on which the free-space rule forbade a control
        self.files: dict[str, str] = {}  # the model files it was built from (edge.runtime.build)
        self.planned = PlannedPredictions(predictor.obs_len, predictor.pred_len, predictor.dt_s, predictor.name)
        self.cv = ConstantVelocityPredictor(obs_len=predictor.obs_len, pred_len=predictor.pred_len, dt_s=predictor.dt_s)
        controller.predictor = self.planned
        self.steer_rad = 0.0
        self.commands_sent = 0
        self.entities_max = self.groups_max = self.people_max = 0  # most seen in one frame
        self._prev_ids = np.zeros(0, np.int64)
        self._prev_part = np.zeros(0, np.int64)
        # perception that labels nobody (the camera path, groups from tracks) gets the trajectory grouper
        self.grouper = (
            TrackGrouper(predictor.obs_len, predictor.dt_s)
            if getattr(perception, "groups_from_tracks", False)
            else None
        )

    def run_frame(self, read: Callable[[], Frame | None], capture_ns: int | None = None) -> FrameResult:
        """One frame through every stage; `read` returns None at the end of the input (no command then).

        A stage that raises aborts the frame (counted by the scheduler, no command) and the error
        propagates to the caller's one handler; the host keeps streaming the previous setpoint.
        """
        self.scheduler.begin_frame(capture_ns)
        try:
            return self._run_frame(read)
        except BaseException:
            self.scheduler.abort_frame()
            raise

    def _run_frame(self, read: Callable[[], Frame | None]) -> FrameResult:
        s = self.scheduler
        frame = s.run("capture", read)
        if frame is None:
            return FrameResult(s.end_frame(), None, None)
        p = self.perception
        refused = bool(self.gate.check(frame))
        if self.free_space is not None and not refused:  # what this trusted frame's sensors covered
            self.free_space.add(frame.t_s, (frame.x_m, frame.y_m, frame.yaw_rad), frame.scan, frame.rgb is not None)
        if not refused and s.should_run("detector"):
            detections = s.run("detector", p.detect, frame)
            observations = s.run("projection", p.project, frame, detections)
        else:
            observations = None  # no new detections: the tracker extrapolates
        tracks = s.run("tracker", p.track, frame, observations)
        if s.should_run("grouping"):
            part = s.run("grouping", partition_tracks, tracks, self.link_m, self.grouper)
        else:
            part = reuse_partition(tracks, self._prev_ids, self._prev_part)
        self._prev_ids, self._prev_part = tracks.ids, part
        if s.should_run("predictor"):
            entities = s.run("predictor", self._predict, tracks, part, self.predictor)
        else:
            entities = self._predict(tracks, part, self.cv)
        state = RobotState(frame.x_m, frame.y_m, frame.yaw_rad, max(frame.speed_mps, 0.0), self.steer_rad, frame.t_s)
        if self.gate.holding(frame.t_s):  # nothing trusted for too long: stop and wait for a good frame
            self.gate.stops += 1
            command, mode = Command(0.0, 0.0), "perception_hold"
        else:
            command = s.run("gvo", self._plan, state, entities, frame)
            debug = self.controller.debug
            mode = debug.mode if debug is not None else ""
        s.run("command", self.sink.set_setpoint, command.speed_mps, command.steer_rad)
        self.steer_rad = command.steer_rad
        self.commands_sent += 1
        self.entities_max = max(self.entities_max, len(entities))
        self.groups_max = max(self.groups_max, sum(e.kind == "group" for e in entities))
        self.people_max = max(self.people_max, sum(e.member_count for e in entities))
        return FrameResult(s.end_frame(), frame, command, entities, mode, tracks, part)

    def _plan(self, state: RobotState, entities: list[Entity], frame: Frame) -> Command:
        """GVO, with the static obstacles (clutter disks) of a perception that reports them, and the space its
        sensors covered lately (`free_space`, edge.plan.free_space)."""
        static = getattr(self.perception, "static_obstacles", None)
        xy, radius = static(frame) if static is not None else (None, None)
        free = self.free_space.at(frame.t_s) if self.free_space is not None else None
        command = self.controller.step(
            state, entities, self.goal_m, static_xy_m=xy, static_radius_m=radius, free_space=free
        )
        unseen = self.controller.debug.unseen if self.controller.debug is not None else None
        self.free_space_limited += int(unseen is not None and bool(unseen.any()))
        return command

    def _predict(self, tracks: Tracks, part: np.ndarray, model: Predictor) -> list[Entity]:
        entities = tracks.entities if tracks.entities is not None else entities_from_tracks(tracks, part)
        obs = predictor_input(entities, model.obs_len)  # (n_known, obs_len, 2)
        if obs.shape[0]:
            mean_m, sigma_m = model.predict(obs)
        else:
            mean_m = sigma_m = np.zeros((0, model.pred_len, 2))
        self.planned.set(obs, mean_m, sigma_m)
        return entities


class DetectorPerception:
    """The camera path: `edge.perception.detector.Detector` -> `edge.perception.projection.BoxProjector` ->
    `edge.perception.tracker.Tracker`.

    detect: boxes of people and groups from RGB (+ depth for an RGB-D model); project: boxes +
    depth -> positions in the base frame (a frame without depth projects nothing and is counted
    in `frames_without_depth`: with no depth there is no range); track: base frame -> odometry
    frame with the frame's pose, tracks and group entities (coasting when the detector is skipped).

    Groups (`group_source`): "tracks" (default) hands the tracker person detections only and lets
    the grouping stage find groups from the tracks' motion (`TrackGrouper`); "boxes" uses the
    detector's group boxes (the tracker's group tracks). The default is "tracks" because a single
    frame of people hardly shows who walks with whom (perfect person boxes clustered by true
    distance reach a group AP@0.5 of only about 0.55). Measured since (`sgnav eval --detector`,
    README): the groups this path forms score lower still, 0.36 / 0.33 (float / int8) against 0.53
    for the group boxes on the same clips, precise but with low recall. In the closed loop the default still
    wins (`sgnav sim --suite --perception detector --group-source ...`, 10 episodes each, README):
    7 at-fault collisions against 14 with the group boxes, and 1.4 s against 4.5 s in groups' space.
    """

    name = "detector"

    GROUP_SOURCES = ("tracks", "boxes")

    def __init__(self, detector: Any, projector: Any, tracker: Any, group_source: str = "tracks") -> None:
        if group_source not in self.GROUP_SOURCES:
            raise PipelineError(f"group_source must be one of {', '.join(self.GROUP_SOURCES)}, got {group_source!r}")
        self.detector, self.projector, self.tracker = detector, projector, tracker
        self.group_source = group_source
        self.groups_from_tracks = group_source == "tracks"
        self.dt_s = float(tracker.config.dt_s)
        self.frames_without_depth = 0

    def detect(self, frame: Frame) -> Any:
        if frame.rgb is None:
            raise PipelineError("detector: this frame has no RGB image")
        uses_depth = getattr(self.detector.config, "in_channels", 3) == 4
        return self.detector.detect(frame.rgb, frame.depth_m if uses_depth else None)

    def project(self, frame: Frame, detections: Any) -> Observations:
        if frame.depth_m is None:
            self.frames_without_depth += 1
            return Observations(np.zeros((0, 2)), labels=np.zeros(0, np.int64))
        proj = self.projector.project_detections(detections, frame.depth_m)
        cls = proj.classes.astype(np.int64)  # (k,) class per projected row: 0 person, 1 group
        boxes = np.asarray(detections.boxes_px)[proj.box_index]  # (k, 4) the boxes that got a position
        owner = box_owner(boxes[cls == 0], boxes[cls == 1])  # (n_person,) index among the group rows
        return Observations(proj.positions_m, labels=cls, person_group=owner)

    def track(self, frame: Frame, observations: Observations | None) -> Tracks:
        pose = (frame.x_m, frame.y_m, frame.yaw_rad)
        owner = None
        if observations is None:
            people = groups = np.zeros((0, 2))
        else:
            cls = observations.labels if observations.labels is not None else np.zeros(len(observations.xy_m))
            people, groups = observations.xy_m[cls == 0], observations.xy_m[cls == 1]
            owner = observations.person_group
        if self.groups_from_tracks:  # person tracks only; the grouping stage groups them by their motion
            groups, owner = np.zeros((0, 2)), None
        entities = self.tracker.update(frame.t_s, pose, people, groups, owner)
        ids = np.array([e.entity_id for e in entities], dtype=np.int64)
        xy = np.array([e.position_m for e in entities], dtype=np.float64).reshape(-1, 2)
        if self.groups_from_tracks:
            return Tracks(frame.t_s, self.dt_s, ids, xy, [e.history_m for e in entities])
        return Tracks(frame.t_s, self.dt_s, ids, xy, [e.history_m for e in entities], None, entities)
