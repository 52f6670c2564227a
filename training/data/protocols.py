"""The two evaluation protocols and Social-GAN window sampling.

A window is `obs_len + pred_len` consecutive unique frames of one file. A
pedestrian is a sample of the window when present in every one of its frames;
Social-GAN keeps a window only when it has at least 2 such pedestrians
(`num_peds_considered > min_ped` with min_ped = 1). The unfiltered variant
(`min_peds=1`) keeps single-pedestrian windows too and is always labelled so.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.replay.ethucy import TrackTable


@dataclass(frozen=True)
class Protocol:
    name: str
    obs_len: int
    pred_len: int

    @property
    def seq_len(self) -> int:
        return self.obs_len + self.pred_len


PROTOCOLS: dict[str, Protocol] = {
    "standard": Protocol("standard", 8, 12),
    "paper": Protocol("paper", 5, 5),
}

SGAN_MIN_PEDS = 2


def get_protocol(name: str) -> Protocol:
    if name not in PROTOCOLS:
        raise ValueError(f"unknown protocol {name!r}; choose one of {', '.join(PROTOCOLS)}")
    return PROTOCOLS[name]


@dataclass(frozen=True)
class WindowSet:
    """Samples of many windows, flat, with window boundaries (Social-GAN's seq_start_end)."""

    protocol: Protocol
    obs_m: np.ndarray  # (n_samples, obs_len, 2)
    fut_m: np.ndarray  # (n_samples, pred_len, 2)
    ped_id: np.ndarray  # (n_samples,) int64 id in its file
    group: np.ndarray  # (n_samples,) int64 group label unique over the set, -1 when none known
    window_start: np.ndarray  # (n_windows + 1,) sample offsets; window w is [start[w], start[w+1])
    window_table: np.ndarray  # (n_windows,) index into `tables`
    window_frame: np.ndarray  # (n_windows,) first frame number of the window
    window_dt_s: np.ndarray  # (n_windows,) step of the window's file
    tables: tuple[str, ...]  # file stems
    has_groups: tuple[bool, ...]  # per table: labels from groups.txt available
    min_peds: int

    @property
    def n_samples(self) -> int:
        return int(self.obs_m.shape[0])

    @property
    def n_windows(self) -> int:
        return int(self.window_table.shape[0])

    @property
    def window_of_sample(self) -> np.ndarray:  # (n_samples,)
        return np.repeat(np.arange(self.n_windows), np.diff(self.window_start))

    def windows(self):
        """Yield (window index, slice of samples)."""
        for w in range(self.n_windows):
            yield w, slice(int(self.window_start[w]), int(self.window_start[w + 1]))


def sample_windows(tables: list[TrackTable], protocol: Protocol, min_peds: int = SGAN_MIN_PEDS) -> WindowSet:
    """Cut every table into sliding windows (skip 1) of `protocol.seq_len` frames."""
    if min_peds < 1:
        raise ValueError("min_peds must be at least 1")
    L = protocol.seq_len
    obs, fut, pid, grp, counts, w_table, w_frame, w_dt = [], [], [], [], [], [], [], []
    group_offset = 0
    for t_idx, table in enumerate(tables):
        n_frames = table.frames.size
        labels = table.labels()
        if n_frames >= L:
            present = table.present.astype(np.int32)  # (F, P)
            csum = np.concatenate([np.zeros((1, present.shape[1]), np.int32), np.cumsum(present, axis=0)])
            full = (csum[L:] - csum[:-L]) == L  # (F - L + 1, P): present in every frame of window s
            for s in np.flatnonzero(full.sum(axis=1) >= min_peds):
                peds = np.flatnonzero(full[s])
                track = table.positions_m[s : s + L, peds].transpose(1, 0, 2)  # (n, L, 2)
                obs.append(track[:, : protocol.obs_len])
                fut.append(track[:, protocol.obs_len :])
                pid.append(table.ped_ids[peds])
                lab = labels[peds]
                grp.append(np.where(lab >= 0, lab + group_offset, -1))
                counts.append(peds.size)
                w_table.append(t_idx)
                w_frame.append(table.frames[s])
                w_dt.append(table.dt_s)
        group_offset += len(table.groups)

    def cat(parts, shape, dtype):
        return np.concatenate(parts).astype(dtype) if parts else np.zeros(shape, dtype)

    return WindowSet(
        protocol=protocol,
        obs_m=cat(obs, (0, protocol.obs_len, 2), np.float64),
        fut_m=cat(fut, (0, protocol.pred_len, 2), np.float64),
        ped_id=cat(pid, (0,), np.int64),
        group=cat(grp, (0,), np.int64),
        window_start=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        window_table=np.asarray(w_table, np.int64),
        window_frame=np.asarray(w_frame, np.float64),
        window_dt_s=np.asarray(w_dt, np.float64),
        tables=tuple(t.name for t in tables),
        has_groups=tuple(bool(t.groups) for t in tables),
        min_peds=min_peds,
    )
