"""Readers for the real ETH/UCY pedestrian data shipped in `data/`.

Two sources (see data/FORMAT.md):
- the Social-GAN leave-one-out split files (`frame<TAB>ped<TAB>x<TAB>y`), used for
  the published evaluation protocols;
- the raw BIWI/UCY `obsmat.txt` (8 columns, x = col 3, y = col 5) with
  `groups.txt` (one group per line, merged with union-find), used for group
  detection, crowd replays and the simulator.

NumPy only: nothing here imports torch, so the simulator and benchmarks can
read the data on a bare install. Every malformed input raises
`DataFormatError` naming the file and line.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from edge.paths import data_dir

SPLITS: tuple[str, ...] = ("eth", "hotel", "univ", "zara1", "zara2")
PARTS: tuple[str, ...] = ("train", "val", "test")

# raw scene name -> folder under data/, annotation interval
RAW_SCENES: dict[str, str] = {
    "eth": "biwi/eth",
    "hotel": "biwi/hotel",
    "zara01": "ucy/zara01",
    "zara02": "ucy/zara02",
    "students03": "ucy/students03",
}

RAW_DT_S = 0.4

# Social-GAN split file stem -> raw scene whose groups.txt shares its id space.
# students003 has its own id space (FORMAT.md section 4), so it has no entry.
SPLIT_STEM_GROUPS: dict[str, str] = {
    "biwi_eth": "eth",
    "biwi_hotel": "hotel",
    "crowds_zara01": "zara01",
    "crowds_zara02": "zara02",
}


class DataFormatError(ValueError):
    """A data file is missing, truncated or malformed. The message names file and line."""


def data_root() -> Path:
    """The project's data folder: $SGNAV_DATA, else the checkout's data/, else the installed copy (edge.paths)."""
    return data_dir()


def _read_lines(path: Path) -> list[str]:
    path = Path(path)
    if not path.is_file():
        raise DataFormatError(f"{path}: file not found")
    try:
        return path.read_text(encoding="ascii").splitlines()
    except UnicodeDecodeError as exc:
        raise DataFormatError(f"{path}: not an ASCII text file ({exc.reason} at byte {exc.start})") from exc


def _parse_rows(path: Path, n_cols: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """Parse a whitespace table; returns (values (n, n_cols) float64, line numbers (n,))."""
    rows: list[list[float]] = []
    line_nos: list[int] = []
    for line_no, line in enumerate(_read_lines(path), start=1):
        tokens = line.split()
        if not tokens:
            continue
        if len(tokens) != n_cols:
            raise DataFormatError(
                f"{path}:{line_no}: expected {n_cols} columns ({what}), found {len(tokens)}: {line.strip()!r}"
            )
        try:
            values = [float(t) for t in tokens]
        except ValueError as exc:
            raise DataFormatError(f"{path}:{line_no}: not a number: {line.strip()!r}") from exc
        if not all(math.isfinite(v) for v in values):
            raise DataFormatError(f"{path}:{line_no}: non-finite value: {line.strip()!r}")
        rows.append(values)
        line_nos.append(line_no)
    if not rows:
        raise DataFormatError(f"{path}: no data rows")
    return np.asarray(rows, dtype=np.float64), np.asarray(line_nos, dtype=np.int64)


def _check_ids_and_order(
    path: Path, frame: np.ndarray, ped: np.ndarray, line_nos: np.ndarray, sorted_by_frame: bool
) -> None:
    bad = np.flatnonzero((frame != np.round(frame)) | (ped != np.round(ped)) | (ped < 0))
    if bad.size:
        i = bad[0]
        raise DataFormatError(
            f"{path}:{line_nos[i]}: frame and pedestrian id must be non-negative integers, "
            f"got frame={frame[i]!r} ped={ped[i]!r}"
        )
    back = np.flatnonzero(np.diff(frame) < 0) if sorted_by_frame else np.zeros(0, np.int64)
    if back.size:
        i = back[0] + 1
        raise DataFormatError(f"{path}:{line_nos[i]}: frames must be sorted, frame {frame[i]:g} after {frame[i-1]:g}")
    order = np.lexsort((ped, frame))
    key = np.stack([frame[order], ped[order]], axis=1)
    dup = np.flatnonzero(np.all(key[1:] == key[:-1], axis=1))
    if dup.size:
        i = order[dup[0] + 1]
        raise DataFormatError(f"{path}:{line_nos[i]}: duplicate row for frame {frame[i]:g}, pedestrian {ped[i]:g}")


def read_split_file(path: Path) -> np.ndarray:
    """A Social-GAN split file -> (n_rows, 4) float64 [frame, ped, x_m, y_m]."""
    path = Path(path)
    values, line_nos = _parse_rows(path, 4, "frame ped x y")
    _check_ids_and_order(path, values[:, 0], values[:, 1], line_nos, sorted_by_frame=True)
    return values


def read_obsmat(path: Path) -> np.ndarray:
    """A BIWI/UCY obsmat.txt -> (n_rows, 6) float64 [frame, ped, x_m, y_m, vx_mps, vy_mps]."""
    path = Path(path)
    values, line_nos = _parse_rows(path, 8, "frame ped x z y vx vz vy")
    # BIWI files are sorted by frame, UCY ones by pedestrian: order is not checked here.
    _check_ids_and_order(path, values[:, 0], values[:, 1], line_nos, sorted_by_frame=False)
    return values[:, [0, 1, 2, 4, 5, 7]].copy()


def read_group_lines(path: Path) -> list[list[int]]:
    """groups.txt -> one list of pedestrian ids per non-empty line (duplicates within a line removed).

    A first line holding a single number equal to the count of the remaining
    non-empty lines is a header (students03) and is skipped.
    """
    path = Path(path)
    parsed: list[tuple[int, list[int]]] = []
    for line_no, line in enumerate(_read_lines(path), start=1):
        tokens = line.split()
        if not tokens:
            continue
        ids: list[int] = []
        for tok in tokens:
            try:
                value = float(tok)
            except ValueError as exc:
                raise DataFormatError(f"{path}:{line_no}: group member {tok!r} is not a pedestrian id") from exc
            if not math.isfinite(value) or value != round(value) or value < 0:
                raise DataFormatError(f"{path}:{line_no}: group member {tok!r} is not a pedestrian id")
            if int(value) not in ids:
                ids.append(int(value))
        parsed.append((line_no, ids))
    if parsed and len(parsed[0][1]) == 1 and parsed[0][1][0] == len(parsed) - 1:
        parsed = parsed[1:]
    return [ids for _, ids in parsed]


def merge_groups(lines: list[list[int]]) -> list[frozenset[int]]:
    """Union-find over group lines: lines that share an id are one group.

    Returns the merged groups with at least two members, sorted by smallest id.
    """
    parent: dict[int, int] = {}

    def find(a: int) -> int:
        root = a
        while parent[root] != root:
            root = parent[root]
        while parent[a] != root:  # path compression
            parent[a], a = root, parent[a]
        return root

    for ids in lines:
        for i in ids:
            parent.setdefault(i, i)
        for i in ids[1:]:
            ra, rb = find(ids[0]), find(i)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)
    members: dict[int, set[int]] = {}
    for i in parent:
        members.setdefault(find(i), set()).add(i)
    groups = [frozenset(m) for m in members.values() if len(m) >= 2]
    return sorted(groups, key=min)


def group_labels(groups: list[frozenset[int]], ped_ids: np.ndarray) -> np.ndarray:
    """(n_peds,) int64 label per pedestrian: index of its group, or -1 when ungrouped."""
    label_of = {p: g for g, members in enumerate(groups) for p in members}
    return np.asarray([label_of.get(int(p), -1) for p in ped_ids], dtype=np.int64)


@dataclass(frozen=True)
class TrackTable:
    """Tracks of one file on a dense grid of its unique frames.

    positions_m[f, p] is pedestrian `ped_ids[p]` at frame `frames[f]`, NaN when absent.
    """

    name: str
    source: Path
    frames: np.ndarray  # (n_frames,) sorted unique frame numbers
    ped_ids: np.ndarray  # (n_peds,) int64
    positions_m: np.ndarray  # (n_frames, n_peds, 2) float64, NaN where absent
    dt_s: float
    groups: list[frozenset[int]] = field(default_factory=list)

    @property
    def present(self) -> np.ndarray:  # (n_frames, n_peds) bool
        return ~np.isnan(self.positions_m[..., 0])

    def labels(self) -> np.ndarray:  # (n_peds,) group index or -1
        return group_labels(self.groups, self.ped_ids)


def _table_from_rows(name: str, source: Path, rows: np.ndarray, dt_s: float, groups=None) -> TrackTable:
    frames, f_idx = np.unique(rows[:, 0], return_inverse=True)
    ped_ids, p_idx = np.unique(rows[:, 1].astype(np.int64), return_inverse=True)
    pos = np.full((frames.size, ped_ids.size, 2), np.nan)
    pos[f_idx, p_idx] = rows[:, 2:4]
    return TrackTable(name, Path(source), frames, ped_ids, pos, dt_s, list(groups or []))


def split_files(split: str, part: str, root: Path | None = None) -> list[Path]:
    """The files of one leave-one-out split part, sorted by name."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {', '.join(SPLITS)}")
    if part not in PARTS:
        raise ValueError(f"unknown split part {part!r}; choose one of {', '.join(PARTS)}")
    folder = (root or data_root()) / "splits" / split / part
    files = sorted(folder.glob("*.txt"))
    if not files:
        raise DataFormatError(f"{folder}: no split files (is the data/ folder complete?)")
    return files


def split_stem(path: Path) -> str:
    """`crowds_zara01_train.txt` -> `crowds_zara01`."""
    stem = Path(path).stem
    for suffix in ("_train", "_val"):
        if stem.endswith(suffix):
            return stem[: -len(suffix)]
    return stem


def load_split_tables(split: str, part: str, root: Path | None = None, with_groups: bool = True) -> list[TrackTable]:
    """Every file of a split part as a TrackTable, with merged groups where the ids allow it."""
    tables = []
    for path in split_files(split, part, root):
        rows = read_split_file(path)
        stem = split_stem(path)
        # The eth split steps 10 frames of a 15 fps video: 0.667 s (FORMAT.md).
        dt_s = 10.0 / 15.0 if stem == "biwi_eth" else 0.4
        groups = []
        if with_groups and stem in SPLIT_STEM_GROUPS:
            groups = load_raw_groups(SPLIT_STEM_GROUPS[stem], root)
        tables.append(_table_from_rows(stem, path, np.round(rows, 4), dt_s, groups))
    return tables


def load_raw_groups(scene: str, root: Path | None = None) -> list[frozenset[int]]:
    if scene not in RAW_SCENES:
        raise ValueError(f"unknown raw scene {scene!r}; choose one of {', '.join(RAW_SCENES)}")
    return merge_groups(read_group_lines((root or data_root()) / RAW_SCENES[scene] / "groups.txt"))


def load_raw_scene(scene: str, root: Path | None = None) -> TrackTable:
    """Raw obsmat of one scene (0.4 s annotation) with its merged groups."""
    if scene not in RAW_SCENES:
        raise ValueError(f"unknown raw scene {scene!r}; choose one of {', '.join(RAW_SCENES)}")
    folder = (root or data_root()) / RAW_SCENES[scene]
    rows = read_obsmat(folder / "obsmat.txt")
    return _table_from_rows(scene, folder / "obsmat.txt", rows[:, :4], RAW_DT_S, load_raw_groups(scene, root))
