"""Recorded RGB-D (and LiDAR) sequences: `sgnav sim --record DIR` writes one, `edge-run --replay DIR` reads it.

    DIR/index.json    {"format": "sgnav-rgbd", "version": 2, "width_px", "height_px",
                       "depth": "png16" | "npy" | "none", "depth_unit_m" (png16: metres per count),
                       "fps", "goal_m": [x, y] | null, "source": "...",
                       "lidar": null | {"beams", "elevations_rad": [...], "mount_m": [x, y, z],
                                        "frame_id"}}
    DIR/frames.csv    index,t_s,x_m,y_m,yaw_rad,speed_mps,rgb,depth
                      one row per frame, t_s strictly increasing (odometry clock), the robot's
                      odometry at capture; rgb / depth: file names relative to DIR ("" = none)
    DIR/people.csv    frame,id,label,x_m,y_m   (optional) ground-truth people per frame in the
                      odometry frame, label -1 = alone; `--perception truth` needs it
    DIR/rgb/NNNNNN.png     8-bit RGB (stored BGR by OpenCV as PNG always is)
    DIR/depth/NNNNNN.png   16-bit depth, count * depth_unit_m metres, 0 = no return; or .npy float32 metres
    DIR/scans.csv     sweep,frame,stamp_s,angle_min_rad,angle_increment_rad,range_min_m,range_max_m
                      (with "lidar") one row per LiDAR sweep (edge.perception.scan.LaserScan), in
                      order: the frame that carried it first (frames from there to the next sweep's
                      carry it, as `Frame.scan`), its stamp (strictly increasing, odometry clock, not
                      after that frame), its angles and range limits
    DIR/scans.f32     the sweeps' ranges, one after another, each (rings, beams) row-major, float32
                      little-endian, REP 117 values (+inf no return, -inf blind zone, NaN a bad beam)

Version 2 added the LiDAR; version 1 sequences (no "lidar", no scans) still load. The
sweeps' ring elevations, beam count, mount and frame id are the index's "lidar" (one sensor
per sequence); everything else a LaserScan holds is per sweep.

`ReplayReader(DIR)` validates the index, every row of the CSVs, every sweep and that every
named file exists before the first frame is read, and raises one `ReplayError` naming the
file and the problem (a bad PNG is found when its frame is read). NumPy + OpenCV only.
"""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from edge.perception.scan import LaserScan, ScanError
from edge.runtime.pipeline import Frame

FORMAT = "sgnav-rgbd"
VERSION = 2  # what the writer writes
READ_VERSIONS = (1, 2)  # 1: no LiDAR
DEPTH_KINDS = ("png16", "npy", "none")
FRAME_COLUMNS = ("index", "t_s", "x_m", "y_m", "yaw_rad", "speed_mps", "rgb", "depth")
PEOPLE_COLUMNS = ("frame", "id", "label", "x_m", "y_m")
SCAN_COLUMNS = ("sweep", "frame", "stamp_s", "angle_min_rad", "angle_increment_rad", "range_min_m", "range_max_m")
LIDAR_KEYS = {"beams", "elevations_rad", "mount_m", "frame_id"}
SCANS_FILE = "scans.f32"
SCAN_DTYPE = np.dtype("<f4")
INDEX_KEYS = {
    "format", "version", "width_px", "height_px", "depth", "depth_unit_m", "fps", "goal_m", "source", "lidar",
}
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
DEFAULT_DEPTH_UNIT_M = 0.001  # png16: millimetres, up to 65.535 m


class ReplayError(ValueError):
    """A recorded sequence is unusable; the message names the file and what is wrong with it."""


def _number(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def _check_lidar(path: Path, lidar) -> None:
    """The index's "lidar": the one sensor's beam count, ring elevations, mount and frame id."""
    if not isinstance(lidar, dict) or set(lidar) != LIDAR_KEYS:
        got = sorted(lidar) if isinstance(lidar, dict) else type(lidar).__name__
        raise ReplayError(
            f"{path}: lidar must be null or an object with keys {', '.join(sorted(LIDAR_KEYS))}, got {got}"
        )
    beams, elev, mount = lidar["beams"], lidar["elevations_rad"], lidar["mount_m"]
    if isinstance(beams, bool) or not isinstance(beams, int) or not 1 <= beams <= 65536:
        raise ReplayError(f"{path}: lidar.beams must be an int in [1, 65536], got {beams!r}")
    if not isinstance(elev, list) or not 1 <= len(elev) <= 256 or not all(_number(e) for e in elev):
        raise ReplayError(f"{path}: lidar.elevations_rad must be a list of 1 to 256 finite numbers, got {elev!r}")
    if not isinstance(mount, list) or len(mount) != 3 or not all(_number(v) for v in mount):
        raise ReplayError(f"{path}: lidar.mount_m must be [x, y, z] (finite numbers), got {mount!r}")
    if not isinstance(lidar["frame_id"], str):
        raise ReplayError(f"{path}: lidar.frame_id must be a string, got {lidar['frame_id']!r}")


def _csv_records(path: Path, columns: tuple[str, ...]) -> list[tuple[str, list[str]]]:
    """Every data line of a CSV file with the header `columns`, as (where, fields): where names the file
    and line for errors. A wrong header, a line with the wrong number of fields or an unreadable file
    raises ReplayError naming it."""
    out: list[tuple[str, list[str]]] = []
    try:
        with path.open(newline="") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None or tuple(header) != columns:
                raise ReplayError(f"{path}: header must be {','.join(columns)}, got {header}")
            for line_no, rec in enumerate(reader, start=2):
                where = f"{path} line {line_no}"
                if len(rec) != len(columns):
                    raise ReplayError(f"{where}: {len(rec)} fields, expected {len(columns)}")
                out.append((where, rec))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise ReplayError(f"{path}: not readable ({exc})") from exc
    return out


def lidar_meta(scan: LaserScan) -> dict:
    """What every sweep of one sensor shares: the index's "lidar"."""
    return {
        "beams": scan.n_beams,
        "elevations_rad": [float(e) for e in scan.elevations_rad],
        "mount_m": [float(v) for v in scan.mount_m],
        "frame_id": str(scan.frame_id),
    }


def _cv2():
    import cv2  # the camera-input dependency of edge (DESIGN.md section 2)

    return cv2


class ReplayReader:
    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise ReplayError(f"{self.root}: not a directory (a recorded sequence is a folder with index.json)")
        self.meta = self._read_index(self.root / "index.json")
        self.width_px = self.meta["width_px"]
        self.height_px = self.meta["height_px"]
        self.depth_kind = self.meta["depth"]
        self.depth_unit_m = float(self.meta.get("depth_unit_m", DEFAULT_DEPTH_UNIT_M))
        self.goal_m = tuple(self.meta["goal_m"]) if self.meta.get("goal_m") is not None else None
        self.rows = self._read_frames(self.root / "frames.csv")
        self.times_s = np.array([r[1] for r in self.rows], dtype=np.float64)  # (n_frames,)
        self.people = self._read_people(self.root / "people.csv")
        self.scans, self.scan_frames = self._read_scans(self.root / "scans.csv", self.root / SCANS_FILE)

    def __len__(self) -> int:
        return len(self.rows)

    @property
    def has_people(self) -> bool:
        return self.people is not None

    @property
    def has_scans(self) -> bool:
        return bool(self.scans)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1] - self.times_s[0])

    # ---- validation ---------------------------------------------------------------------------------
    def _read_index(self, path: Path) -> dict:
        if not path.is_file():
            raise ReplayError(f"{path}: missing (every recorded sequence has an index.json)")
        try:
            meta = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ReplayError(f"{path}: not readable JSON ({exc})") from exc
        if not isinstance(meta, dict):
            raise ReplayError(f"{path}: must hold a JSON object")
        unknown = sorted(set(meta) - INDEX_KEYS)
        if unknown:
            raise ReplayError(f"{path}: unknown key(s) {', '.join(unknown)}")
        if meta.get("format") != FORMAT:
            raise ReplayError(f"{path}: format must be {FORMAT!r}, got {meta.get('format')!r}")
        if meta.get("version") not in READ_VERSIONS:
            raise ReplayError(
                f"{path}: version {meta.get('version')!r} is not supported (this reader: "
                f"{', '.join(map(str, READ_VERSIONS))})"
            )
        for key in ("width_px", "height_px"):
            v = meta.get(key)
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= 8192:
                raise ReplayError(f"{path}: {key} must be an int in [1, 8192], got {v!r}")
        if meta.get("depth") not in DEPTH_KINDS:
            raise ReplayError(f"{path}: depth must be one of {', '.join(DEPTH_KINDS)}, got {meta.get('depth')!r}")
        unit = meta.get("depth_unit_m", DEFAULT_DEPTH_UNIT_M)
        if isinstance(unit, bool) or not isinstance(unit, int | float) or not (math.isfinite(unit) and unit > 0):
            raise ReplayError(f"{path}: depth_unit_m must be a number > 0, got {unit!r}")
        fps = meta.get("fps")
        if isinstance(fps, bool) or not isinstance(fps, int | float) or not (math.isfinite(fps) and fps > 0):
            raise ReplayError(f"{path}: fps must be a number > 0, got {fps!r}")
        goal = meta.get("goal_m")
        if goal is not None and (
            not isinstance(goal, list)
            or len(goal) != 2
            or not all(isinstance(g, int | float) and not isinstance(g, bool) and math.isfinite(g) for g in goal)
        ):
            raise ReplayError(f"{path}: goal_m must be [x, y] (finite numbers) or null, got {goal!r}")
        if meta.get("lidar") is not None:
            if meta["version"] < 2:
                raise ReplayError(f"{path}: lidar needs version 2, the index says version {meta['version']}")
            _check_lidar(path, meta["lidar"])
        return meta

    def _read_frames(self, path: Path) -> list[tuple]:
        if not path.is_file():
            raise ReplayError(f"{path}: missing (one row per frame: {','.join(FRAME_COLUMNS)})")
        rows: list[tuple] = []
        for where, rec in _csv_records(path, FRAME_COLUMNS):
            rows.append(self._frame_row(where, rec, len(rows), rows[-1][1] if rows else None))
        if not rows:
            raise ReplayError(f"{path}: no frames")
        return rows

    def _frame_row(self, where: str, rec: list[str], expect: int, prev_t: float | None) -> tuple:
        try:
            index = int(rec[0])
            t_s, x, y, yaw, v = (float(s) for s in rec[1:6])
        except ValueError as exc:
            raise ReplayError(f"{where}: {exc}") from exc
        if index != expect:
            raise ReplayError(f"{where}: frame index {index}, expected {expect} (rows in order, from 0)")
        if not all(math.isfinite(a) for a in (t_s, x, y, yaw, v)):
            raise ReplayError(f"{where}: t_s and odometry must be finite")
        if prev_t is not None and t_s <= prev_t:
            raise ReplayError(f"{where}: t_s {t_s} does not increase (previous {prev_t})")
        rgb, depth = rec[6], rec[7]
        for name, kind in ((rgb, "rgb"), (depth, "depth")):
            if name and not (self.root / name).is_file():
                raise ReplayError(f"{where}: {kind} file {self.root / name} is missing")
        if self.depth_kind == "none" and depth:
            raise ReplayError(f"{where}: the index says depth none, but this row names {depth}")
        return (index, t_s, x, y, yaw, v, rgb, depth)

    def _read_people(self, path: Path) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]] | None:
        if not path.exists():
            return None
        per_frame: list[list[tuple[int, int, float, float]]] = [[] for _ in self.rows]
        for where, rec in _csv_records(path, PEOPLE_COLUMNS):
            try:
                k, pid, label = int(rec[0]), int(rec[1]), int(rec[2])
                x, y = float(rec[3]), float(rec[4])
            except ValueError as exc:
                raise ReplayError(f"{where}: {exc}") from exc
            if not 0 <= k < len(self.rows):
                raise ReplayError(f"{where}: frame {k} is not in frames.csv (0..{len(self.rows) - 1})")
            if not (math.isfinite(x) and math.isfinite(y)) or label < -1:
                raise ReplayError(f"{where}: positions must be finite and label >= -1")
            per_frame[k].append((pid, label, x, y))
        out = []
        for k, people in enumerate(per_frame):
            ids = np.array([p[0] for p in people], dtype=np.int64)
            if np.unique(ids).size != ids.size:
                raise ReplayError(f"{path}: frame {k} lists a person id twice")
            labels = np.array([p[1] for p in people], dtype=np.int64)
            xy = np.array([(p[2], p[3]) for p in people], dtype=np.float64).reshape(-1, 2)
            out.append((ids, labels, xy))
        return out

    def _read_scans(self, csv_path: Path, data_path: Path) -> tuple[list[LaserScan], np.ndarray]:
        """The sweeps (LaserScan, checked) and the frame that first carried each, (n_sweeps,) int64."""
        lidar = self.meta.get("lidar")
        if lidar is None:
            if csv_path.exists() or data_path.exists():
                raise ReplayError(f"{csv_path.parent}: scans are present but index.json has no lidar")
            return [], np.zeros(0, dtype=np.int64)
        for path in (csv_path, data_path):
            if not path.is_file():
                raise ReplayError(f"{path}: missing (index.json has a lidar)")
        rows = self._scan_rows(csv_path)
        rings, beams = len(lidar["elevations_rad"]), lidar["beams"]
        size = data_path.stat().st_size
        if size != len(rows) * rings * beams * SCAN_DTYPE.itemsize:
            raise ReplayError(
                f"{data_path}: {size} bytes, but scans.csv lists {len(rows)} sweeps of {rings} x {beams} float32 "
                f"({len(rows) * rings * beams * SCAN_DTYPE.itemsize} bytes)"
            )
        try:
            ranges = np.fromfile(data_path, dtype=SCAN_DTYPE).astype(np.float32).reshape(len(rows), rings, beams)
        except (OSError, ValueError) as exc:
            raise ReplayError(f"{data_path}: not readable ({exc})") from exc
        elevations = np.asarray(lidar["elevations_rad"], dtype=np.float64)  # (rings,) shared, read-only
        mount = tuple(float(v) for v in lidar["mount_m"])
        scans = []
        for (k, _, stamp, a0, da, r0, r1), r in zip(rows, ranges, strict=True):
            try:
                scans.append(LaserScan(stamp, a0, da, r0, r1, elevations, r, mount, lidar["frame_id"]))
            except ScanError as exc:
                raise ReplayError(f"{data_path}: sweep {k}: {exc}") from exc
        return scans, np.array([row[1] for row in rows], dtype=np.int64)

    def _scan_rows(self, path: Path) -> list[tuple]:
        rows: list[tuple] = []
        for where, rec in _csv_records(path, SCAN_COLUMNS):
            rows.append(self._scan_row(where, rec, len(rows), rows[-1] if rows else None))
        return rows

    def _scan_row(self, where: str, rec: list[str], expect: int, prev: tuple | None) -> tuple:
        try:
            k, frame = int(rec[0]), int(rec[1])
            stamp, a0, da, r0, r1 = (float(v) for v in rec[2:])
        except ValueError as exc:
            raise ReplayError(f"{where}: {exc}") from exc
        if k != expect:
            raise ReplayError(f"{where}: sweep {k}, expected {expect} (rows in order, from 0)")
        if not 0 <= frame < len(self.rows):
            raise ReplayError(f"{where}: frame {frame} is not in frames.csv (0..{len(self.rows) - 1})")
        if not all(math.isfinite(v) for v in (stamp, a0, da, r0, r1)):
            raise ReplayError(f"{where}: stamp, angles and range limits must be finite")
        if prev is not None and (frame <= prev[1] or stamp <= prev[2]):
            raise ReplayError(f"{where}: frame and stamp_s must increase (previous sweep: frame {prev[1]}, "
                              f"{prev[2]} s; this one: frame {frame}, {stamp} s)")
        if stamp > self.rows[frame][1] + 1e-6:
            raise ReplayError(
                f"{where}: stamped {stamp} s, after frame {frame} that carried it ({self.rows[frame][1]} s)"
            )
        return (k, frame, stamp, a0, da, r0, r1)

    # ---- frames -------------------------------------------------------------------------------------
    def sweep_at(self, k: int) -> int:
        """The sweep frame k carries: the newest one first carried at or before it (-1: none yet)."""
        return int(np.searchsorted(self.scan_frames, k, side="right")) - 1

    def index_at(self, t_rel_s: float, tolerance_s: float = 0.0) -> int:
        """The newest frame captured at or before t_rel_s (+ tolerance_s) after the first one (-1: none yet).

        Play a sequence at its own frame rate with tolerance_s = half a frame period: recorded stamps
        jitter (a simulator's 2 ms ticks give 32/34 ms for 30 Hz), and without it a third of the
        frames would land just after their tick and be skipped."""
        t = t_rel_s + tolerance_s + 1e-9
        return int(np.searchsorted(self.times_s - self.times_s[0], t, side="right")) - 1

    def frame(self, k: int, load_images: bool = True) -> Frame:
        if not 0 <= k < len(self.rows):
            raise ReplayError(f"{self.root}: frame {k} is out of range (0..{len(self.rows) - 1})")
        _, t_s, x, y, yaw, v, rgb_name, depth_name = self.rows[k]
        rgb = depth = None
        if load_images and rgb_name:
            rgb = self._read_rgb(self.root / rgb_name)
        if load_images and depth_name:
            depth = self._read_depth(self.root / depth_name)
        ids = labels = xy = None
        if self.people is not None:
            ids, labels, xy = self.people[k]
        sweep = self.sweep_at(k)
        scan = self.scans[sweep] if sweep >= 0 else None
        return Frame(t_s, x, y, yaw, v, rgb, depth, xy, ids, labels, scan=scan)

    def _read_rgb(self, path: Path) -> np.ndarray:
        cv2 = _cv2()
        data = self._png_bytes(path, bit_depth=8, colour_types=(2, 6))
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise ReplayError(f"{path}: not a readable image")
        if img.shape != (self.height_px, self.width_px, 3):
            raise ReplayError(f"{path}: image is {img.shape}, the index says ({self.height_px}, {self.width_px}, 3)")
        return np.ascontiguousarray(img[:, :, ::-1])  # (H, W, 3) RGB

    def _read_depth(self, path: Path) -> np.ndarray:
        shape = (self.height_px, self.width_px)
        if self.depth_kind == "npy":
            try:
                depth = np.load(path, allow_pickle=False)
            except Exception as exc:  # noqa: BLE001 - a corrupt header can raise OSError, ValueError, SyntaxError,
                # tokenize.TokenError, EOFError...: whatever it is, this frame's file is unreadable
                raise ReplayError(f"{path}: not a readable .npy ({type(exc).__name__}: {exc})") from exc
            if depth.shape != shape or depth.dtype != np.float32:
                raise ReplayError(f"{path}: depth must be float32 {shape}, got {depth.dtype} {depth.shape}")
            if not np.all(np.isfinite(depth)) or depth.min() < 0:
                raise ReplayError(f"{path}: depth must be finite metres >= 0 (0 = no return)")
            return depth
        cv2 = _cv2()
        data = self._png_bytes(path, bit_depth=16, colour_types=(0,))
        raw = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if raw is None:
            raise ReplayError(f"{path}: not a readable image")
        if raw.dtype != np.uint16 or raw.shape != shape:
            raise ReplayError(f"{path}: depth PNG must be 16-bit single-channel {shape}, got {raw.dtype} {raw.shape}")
        return raw.astype(np.float32) * np.float32(self.depth_unit_m)


    def _png_bytes(self, path: Path, bit_depth: int, colour_types: tuple[int, ...]) -> bytes:
        """The file's bytes after a structural check of the PNG (signature, chunk lengths, IHDR size and
        format, IEND), so a corrupt file is refused at once instead of reaching the decoder (a bad chunk
        length can keep a decoder busy for seconds)."""
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ReplayError(f"{path}: cannot read ({exc})") from exc
        if data[:8] != PNG_SIGNATURE:
            raise ReplayError(f"{path}: not a PNG file (bad signature)")
        pos, first, seen_end = 8, True, False
        while pos + 8 <= len(data):
            length = int.from_bytes(data[pos : pos + 4], "big")
            kind = data[pos + 4 : pos + 8]
            end = pos + 12 + length  # length, type, data, CRC
            if length > 2**31 - 1 or end > len(data):
                raise ReplayError(f"{path}: PNG chunk {kind!r} at byte {pos} runs past the end of the file")
            if first:
                if kind != b"IHDR" or length != 13:
                    raise ReplayError(f"{path}: PNG does not start with an IHDR chunk")
                w = int.from_bytes(data[pos + 8 : pos + 12], "big")
                h = int.from_bytes(data[pos + 12 : pos + 16], "big")
                depth, colour = data[pos + 16], data[pos + 17]
                if (w, h) != (self.width_px, self.height_px):
                    raise ReplayError(f"{path}: PNG is {w}x{h}, the index says {self.width_px}x{self.height_px}")
                if depth != bit_depth or colour not in colour_types:
                    raise ReplayError(
                        f"{path}: PNG has bit depth {depth}, colour type {colour}; expected {bit_depth}-bit, "
                        f"colour type {' or '.join(map(str, colour_types))}"
                    )
                first = False
            if kind == b"IEND":
                seen_end = True
                break
            pos = end
        if first or not seen_end:
            raise ReplayError(f"{path}: PNG is truncated (no IEND chunk)")
        return data


class ReplayWriter:
    """Writes a sequence frame by frame; `close()` (or the context manager) finishes the CSVs."""

    def __init__(
        self,
        root: str | Path,
        width_px: int,
        height_px: int,
        fps: float,
        depth: str = "png16",
        goal_m: tuple[float, float] | None = None,
        source: str = "",
        depth_unit_m: float = DEFAULT_DEPTH_UNIT_M,
    ) -> None:
        if depth not in DEPTH_KINDS:
            raise ReplayError(f"depth must be one of {', '.join(DEPTH_KINDS)}, got {depth!r}")
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        (self.root / "rgb").mkdir(exist_ok=True)
        if depth != "none":
            (self.root / "depth").mkdir(exist_ok=True)
        self.width_px, self.height_px, self.depth, self.depth_unit_m = width_px, height_px, depth, depth_unit_m
        self._meta = {
            "format": FORMAT,
            "version": VERSION,
            "width_px": int(width_px),
            "height_px": int(height_px),
            "depth": depth,
            "depth_unit_m": float(depth_unit_m),
            "fps": float(fps),
            "goal_m": None if goal_m is None else [float(goal_m[0]), float(goal_m[1])],
            "source": source,
            "lidar": None,  # set by the first sweep
        }
        self._write_index()
        self._frames = (self.root / "frames.csv").open("w", newline="")
        self._people = (self.root / "people.csv").open("w", newline="")
        self._fw = csv.writer(self._frames)
        self._pw = csv.writer(self._people)
        self._fw.writerow(FRAME_COLUMNS)
        self._pw.writerow(PEOPLE_COLUMNS)
        self.n = 0
        self.n_scans = 0
        self._last_t: float | None = None
        self._last_scan_s: float | None = None
        self._scans = self._scan_data = self._sw = None

    def _write_index(self) -> None:
        (self.root / "index.json").write_text(json.dumps(self._meta, indent=2) + "\n")

    def write(self, frame: Frame) -> None:
        """One frame; its `scan`, when new (a later stamp than the last one written), as the next sweep."""
        if self._last_t is not None and frame.t_s <= self._last_t:
            raise ReplayError(f"{self.root}: frame time {frame.t_s} does not increase (previous {self._last_t})")
        k = self.n
        scan = self._new_scan(k, frame)
        cv2 = _cv2()
        rgb_name = depth_name = ""
        if frame.rgb is not None:
            if frame.rgb.shape != (self.height_px, self.width_px, 3) or frame.rgb.dtype != np.uint8:
                raise ReplayError(f"frame {k}: rgb must be uint8 ({self.height_px}, {self.width_px}, 3)")
            rgb_name = f"rgb/{k:06d}.png"
            cv2.imwrite(str(self.root / rgb_name), np.ascontiguousarray(frame.rgb[:, :, ::-1]))
        if frame.depth_m is not None and self.depth != "none":
            d = np.asarray(frame.depth_m, dtype=np.float32)
            if d.shape != (self.height_px, self.width_px):
                raise ReplayError(f"frame {k}: depth must be ({self.height_px}, {self.width_px})")
            if self.depth == "npy":
                depth_name = f"depth/{k:06d}.npy"
                np.save(self.root / depth_name, d)
            else:
                depth_name = f"depth/{k:06d}.png"
                counts = np.clip(np.round(d / self.depth_unit_m), 0, 65535).astype(np.uint16)
                cv2.imwrite(str(self.root / depth_name), counts)
        self._fw.writerow(
            [
                k,
                repr(float(frame.t_s)),
                repr(frame.x_m),
                repr(frame.y_m),
                repr(frame.yaw_rad),
                repr(frame.speed_mps),
                rgb_name,
                depth_name,
            ]
        )
        if frame.truth_xy_m is not None and frame.truth_ids is not None:
            labels = frame.truth_labels if frame.truth_labels is not None else np.full(len(frame.truth_ids), -1)
            for pid, label, (x, y) in zip(
                frame.truth_ids.tolist(), labels.tolist(), frame.truth_xy_m.tolist(), strict=True
            ):
                self._pw.writerow([k, int(pid), int(label), repr(float(x)), repr(float(y))])
        if scan is not None:
            self._write_scan(k, scan)
        self.n += 1
        self._last_t = frame.t_s

    def _new_scan(self, k: int, frame: Frame) -> LaserScan | None:
        """The frame's sweep if it is one not written yet (checked before anything of the frame is written)."""
        scan = frame.scan
        if scan is None or (self._last_scan_s is not None and scan.stamp_s == self._last_scan_s):
            return None  # no LiDAR, or the sweep the previous frames carried
        if self._last_scan_s is not None and scan.stamp_s < self._last_scan_s:
            raise ReplayError(f"frame {k}: scan stamp {scan.stamp_s} goes back (previous sweep {self._last_scan_s})")
        if scan.stamp_s > frame.t_s + 1e-6:
            raise ReplayError(f"frame {k}: scan stamped {scan.stamp_s} s, after the frame ({frame.t_s} s)")
        lidar = self._meta["lidar"]
        if lidar is not None and lidar_meta(scan) != lidar:
            raise ReplayError(f"frame {k}: the sweep's beams, rings, mount or frame id differ from the first sweep's")
        return scan

    def _write_scan(self, k: int, scan: LaserScan) -> None:
        if self._scans is None:
            self._meta["lidar"] = lidar_meta(scan)
            self._write_index()
            self._scans = (self.root / "scans.csv").open("w", newline="")
            self._scan_data = (self.root / SCANS_FILE).open("wb")
            self._sw = csv.writer(self._scans)
            self._sw.writerow(SCAN_COLUMNS)
        self._sw.writerow([
            self.n_scans, k, *(repr(float(v)) for v in (scan.stamp_s, scan.angle_min_rad, scan.angle_increment_rad,
                                                         scan.range_min_m, scan.range_max_m)),
        ])
        self._scan_data.write(np.ascontiguousarray(scan.ranges_m, dtype=SCAN_DTYPE).tobytes())
        self.n_scans += 1
        self._last_scan_s = scan.stamp_s

    def close(self) -> None:
        if not self._frames.closed:
            self._frames.close()
            self._people.close()
        if self._scans is not None and not self._scans.closed:
            self._scans.close()
            self._scan_data.close()

    def __enter__(self) -> ReplayWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
