"""Scoring and fitting of the online group detector on the raw ETH/UCY scenes.

Scoring rule (issue 2, item 7): for every window of `WINDOW_FRAMES`
consecutive annotated frames (sliding by one frame) and every pair of
pedestrians present in all of them, the truth is "same merged group"
(groups.txt after union-find); the detector decides from that window plus its
own online state from earlier windows. Precision, recall and F1 count
pair-windows.

Fitting (`fit_config`) never sees the scene it is scored on: the caller passes
the other scenes. Per prior weight it fits the link weights by logistic
regression on the accumulated evidence (each training scene weighs the same),
then picks the threshold and the closure limits that maximise the mean F1 over
the training scenes. NumPy only.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from edge.grouping.online import (
    GroupDetector,
    GroupingConfig,
    OnlineGrouper,
    ThresholdBaseline,
    connected_components,
    link_scores,
)
from edge.replay.ethucy import TrackTable

SCENES: tuple[str, ...] = ("eth", "hotel", "zara01", "zara02", "students03")
WINDOW_FRAMES = 8

# Search grid of the fit. Closure (max distance m, max velocity difference m/s);
# distance 0 = direct links only, 9 m/s = no velocity limit.
PRIOR_WEIGHTS: tuple[float, ...] = (0.25, 0.5, 1.0)
THRESHOLDS: tuple[float, ...] = tuple(np.linspace(-2.0, 2.0, 17).tolist())
CLOSURES: tuple[tuple[float, float], ...] = ((0.0, 0.8), (2.5, 9.0), (3.5, 0.6), (3.5, 0.8), (4.5, 0.8))
L2 = 1.0  # ridge on the standardised logistic weights


@dataclass(frozen=True)
class Counts:
    tp: int
    fp: int
    fn: int

    @property
    def precision(self) -> float:
        return self.tp / (self.tp + self.fp) if self.tp + self.fp else 0.0

    @property
    def recall(self) -> float:
        return self.tp / (self.tp + self.fn) if self.tp + self.fn else 0.0

    @property
    def f1(self) -> float:
        p, r = self.precision, self.recall
        return 2 * p * r / (p + r) if p + r else 0.0


def count(pred: np.ndarray, truth: np.ndarray) -> Counts:
    """TP/FP/FN of (m,) bool pair-window decisions against (m,) bool truth."""
    pred = np.asarray(pred, dtype=bool)
    truth = np.asarray(truth, dtype=bool)
    if pred.shape != truth.shape:
        raise ValueError(f"decisions {pred.shape} and truth {truth.shape} differ in shape")
    return Counts(int(np.sum(pred & truth)), int(np.sum(pred & ~truth)), int(np.sum(~pred & truth)))


def windows(table: TrackTable, window_frames: int = WINDOW_FRAMES):
    """Yield (window start, pedestrian columns present in all frames (n,), window (n, T, 2))."""
    present = table.present  # (n_frames, n_peds)
    for w in range(table.frames.size - window_frames + 1):
        cols = np.flatnonzero(present[w : w + window_frames].all(axis=0))
        yield w, cols, table.positions_m[w : w + window_frames, cols].transpose(1, 0, 2)


@dataclass(frozen=True, eq=False)
class SceneRun:
    """Every pair-window of one scene with the online grouper's evidence and decisions."""

    name: str
    window: np.ndarray  # (m,) int64 window start
    ped_a: np.ndarray  # (m,) int64 pedestrian column of the first member
    ped_b: np.ndarray  # (m,) int64 pedestrian column of the second
    truth: np.ndarray  # (m,) bool same merged group
    accum: np.ndarray  # (m, N_FEATURES) accumulated weighted evidence
    weight_sum: np.ndarray  # (m,)
    mean_dist_m: np.ndarray  # (m,)
    mean_dv_mps: np.ndarray  # (m,)
    detected: np.ndarray  # (m,) bool, online grouper with the config of the run
    window_only: np.ndarray  # (m,) bool, GroupDetector (no memory), same config
    baseline: np.ndarray  # (m,) bool, ThresholdBaseline

    @property
    def n_pairs(self) -> int:
        return int(self.truth.size)

    @cached_property
    def nodes(self) -> tuple[int, np.ndarray, np.ndarray]:
        """(n_nodes, node of ped_a (m,), node of ped_b (m,)): one node per (window, pedestrian)."""
        key_a = self.window * (1 << 20) + self.ped_a
        key_b = self.window * (1 << 20) + self.ped_b
        uniq, inv = np.unique(np.concatenate([key_a, key_b]), return_inverse=True)
        return int(uniq.size), inv[: self.n_pairs], inv[self.n_pairs :]


def run_scene(table: TrackTable, config: GroupingConfig, window_frames: int = WINDOW_FRAMES,
              baseline: ThresholdBaseline | None = None) -> SceneRun:
    """Run the online grouper over a scene window by window, in time order."""
    if table.ped_ids.size >= 1 << 20:
        raise ValueError(f"{table.name}: too many pedestrians ({table.ped_ids.size}) for the node key")
    baseline = baseline or ThresholdBaseline(dt_s=config.dt_s)
    labels = table.labels()  # (n_peds,) group index or -1
    grouper = OnlineGrouper(config, capacity=max(256, 2 * int(table.present.sum(axis=1).max())))
    detector = GroupDetector(config)
    parts: dict[str, list[np.ndarray]] = {k: [] for k in (
        "window", "a", "b", "truth", "accum", "wsum", "dist", "dv", "det", "win", "base")}
    for w, cols, xy in windows(table, window_frames):
        grouper.update(table.ped_ids[cols], xy)  # every step, empty ones too: the clock advances
        ev = grouper.last_evidence
        if ev.i.size == 0:
            continue
        a, b = cols[ev.i], cols[ev.j]
        parts["window"].append(np.full(ev.i.size, w, dtype=np.int64))
        parts["a"].append(a)
        parts["b"].append(b)
        parts["truth"].append((labels[a] == labels[b]) & (labels[a] >= 0))
        parts["accum"].append(ev.accum)
        parts["wsum"].append(ev.weight_sum)
        parts["dist"].append(ev.mean_dist_m)
        parts["dv"].append(ev.mean_dv_mps)
        parts["det"].append(ev.together)
        parts["win"].append(detector.pairs(xy)[ev.i, ev.j])
        parts["base"].append(baseline.pairs(xy)[ev.i, ev.j])
    if not parts["window"]:
        raise ValueError(f"{table.name}: no window of {window_frames} frames holds two pedestrians")
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return SceneRun(table.name, cat["window"], cat["a"].astype(np.int64), cat["b"].astype(np.int64),
                    cat["truth"], cat["accum"], cat["wsum"], cat["dist"], cat["dv"], cat["det"], cat["win"],
                    cat["base"])


def design(run: SceneRun, prior_weight: float) -> np.ndarray:
    """(m, N_FEATURES + 1) columns whose dot product with config.weights is the score less the bias."""
    den = run.weight_sum + prior_weight  # (m,)
    return np.concatenate([run.accum / den[:, None], (prior_weight / den)[:, None]], axis=1)


def fit_logistic(x: np.ndarray, y: np.ndarray, sample_weight: np.ndarray, l2: float = L2,
                 max_iter: int = 50) -> np.ndarray:
    """Weighted ridge logistic regression by Newton steps; returns (d + 1,) weights, bias last.

    The ridge applies to the d feature weights, not the bias.
    """
    n, d = x.shape
    xb = np.concatenate([x, np.ones((n, 1))], axis=1)  # (n, d + 1)
    beta = np.zeros(d + 1)
    ridge = np.full(d + 1, l2)
    ridge[-1] = 0.0
    for _ in range(max_iter):
        p = 1.0 / (1.0 + np.exp(-np.clip(xb @ beta, -30, 30)))
        grad = xb.T @ (sample_weight * (p - y)) + ridge * beta
        hess = (xb * (sample_weight * p * (1 - p))[:, None]).T @ xb + np.diag(ridge) + 1e-9 * np.eye(d + 1)
        step = np.linalg.solve(hess, grad)
        beta -= step
        if np.max(np.abs(step)) < 1e-8:
            break
    return beta


def decide(
    run: SceneRun, score: np.ndarray, root: np.ndarray | None, closure: tuple[float, float]
) -> np.ndarray:
    """(m,) reported pairs from link scores and (optionally precomputed) component roots."""
    linked = score > 0
    max_dist_m, max_dv_mps = closure
    if max_dist_m <= 0:
        return linked
    n_nodes, node_a, node_b = run.nodes
    if root is None:
        root = connected_components(n_nodes, node_a[linked], node_b[linked])
    same = root[node_a] == root[node_b]
    return linked | (same & (run.mean_dist_m < max_dist_m) & (run.mean_dv_mps < max_dv_mps))


@dataclass(frozen=True)
class Fit:
    config: GroupingConfig
    train_mean_f1: float
    train_f1: dict[str, float]


def fit_config(runs: list[SceneRun], base: GroupingConfig) -> Fit:
    """Fit weights, bias (threshold), prior weight and closure limits on `runs` (never the scored scene)."""
    if not runs:
        raise ValueError("fit_config needs at least one training scene")
    best: tuple[float, GroupingConfig, dict[str, float]] | None = None
    y = np.concatenate([r.truth for r in runs]).astype(np.float64)
    sample_weight = np.concatenate([np.full(r.n_pairs, 1.0 / r.n_pairs) for r in runs])
    sample_weight *= sample_weight.size / sample_weight.sum()
    for prior_weight in PRIOR_WEIGHTS:
        parts = [design(r, prior_weight) for r in runs]
        x = np.concatenate(parts)  # (m_total, N_FEATURES + 1)
        mu, sd = x.mean(axis=0), x.std(axis=0) + 1e-9
        beta = fit_logistic((x - mu) / sd, y, sample_weight)
        weights = beta[:-1] / sd  # raw-scale weights
        bias0 = beta[-1] - float(np.sum(beta[:-1] * mu / sd))
        raw = [p @ weights + bias0 for p in parts]  # (m,) per run
        for threshold in THRESHOLDS:
            roots = []
            for r, s in zip(runs, raw, strict=True):
                n_nodes, node_a, node_b = r.nodes
                linked = s > threshold
                roots.append(connected_components(n_nodes, node_a[linked], node_b[linked]))
            for closure in CLOSURES:
                f1 = {r.name: count(decide(r, s - threshold, root, closure), r.truth).f1
                      for r, s, root in zip(runs, raw, roots, strict=True)}
                mean_f1 = float(np.mean(list(f1.values())))
                if best is None or mean_f1 > best[0]:
                    cfg = replace(base, prior_weight=float(prior_weight), weights=tuple(weights.tolist()),
                                  bias=float(bias0 - threshold), closure_max_dist_m=float(closure[0]),
                                  closure_max_dv_mps=float(closure[1]))
                    best = (mean_f1, cfg, f1)
    assert best is not None
    return Fit(best[1], best[0], best[2])


def offline_decisions(run: SceneRun, config: GroupingConfig) -> np.ndarray:
    """(m,) the decisions the online grouper makes, recomputed from the run's evidence at once."""
    score = link_scores(run.accum, run.weight_sum, config)
    return decide(run, score, None, (config.closure_max_dist_m, config.closure_max_dv_mps))

