import subprocess
import sys

import numpy as np
import pytest

from edge.grouping.online import (
    DEFAULT_CONFIG,
    FEATURE_NAMES,
    N_WEIGHTS,
    GroupDetector,
    GroupingConfig,
    GroupingError,
    OnlineGrouper,
    ThresholdBaseline,
    connected_components,
    detect_window_labels,
    labels_from_roots,
    pair_features,
)

DT_S = 0.4


def walk(start_m, vel_mps, n_frames=8, t0=0):
    """(n_frames, 2) straight walk sampled every 0.4 s from step t0."""
    t_s = (np.arange(n_frames) + t0)[:, None] * DT_S
    return np.asarray(start_m, float) + t_s * np.asarray(vel_mps, float)


def test_pair_walking_together_is_grouped_and_stranger_is_not():
    window = np.stack([
        walk([0.0, 0.0], [1.2, 0.0]),
        walk([0.0, 0.7], [1.2, 0.0]),  # side by side, 0.7 m apart
        walk([8.0, 3.0], [-1.3, 0.0]),  # the other way, 2.3-3 m off to the side
    ])  # (3, 8, 2)
    det = GroupDetector()
    pairs = det.pairs(window)
    assert pairs.shape == (3, 3) and pairs.dtype == bool
    assert pairs[0, 1] and pairs[1, 0]
    assert not pairs[0, 2] and not pairs[1, 2] and not pairs.diagonal().any()
    assert det.labels(window).tolist() == [0, 0, -1]
    assert detect_window_labels(window).tolist() == [0, 0, -1]


def test_two_crossing_strangers_are_not_grouped():
    # Perpendicular paths that meet in the middle of the window.
    window = np.stack([walk([-2.1, 0.0], [1.3, 0.0]), walk([0.0, -2.1], [0.0, 1.3])])
    assert not GroupDetector().pairs(window)[0, 1]
    grouper = OnlineGrouper()
    assert grouper.update([7, 9], window).tolist() == [-1, -1]


def test_following_in_single_file_is_grouped():
    window = np.stack([walk([0.0, 0.0], [1.1, 0.1]), walk([-0.9, -0.1], [1.1, 0.1])])
    assert GroupDetector().pairs(window)[0, 1]


def test_memory_keeps_a_walking_pair_linked_while_it_stops():
    grouper = OnlineGrouper()
    for step in range(12):  # walk together
        pair = np.stack([walk([0, 0], [1.2, 0], t0=step), walk([0, 0.6], [1.2, 0], t0=step)])
        labels = grouper.update([1, 2], pair)
    assert labels.tolist() == [0, 0]
    stand = np.stack([np.full((8, 2), [20.0, 0.0]), np.full((8, 2), [20.0, 0.6])])
    for _ in range(20):  # then stand side by side
        labels = grouper.update([1, 2], stand)
    assert labels.tolist() == [0, 0]
    # The same standing pair seen without that past is not a group: standing
    # still carries no velocity or heading coherence.
    assert GroupDetector().labels(stand).tolist() == [-1, -1]
    assert OnlineGrouper().update([1, 2], stand).tolist() == [-1, -1]


def test_online_decisions_use_only_the_past():
    rng = np.random.default_rng(0)
    base = np.cumsum(rng.normal(0, 0.3, (40, 4, 2)), axis=0)  # (frames, peds, 2)
    other = base.copy()
    other[25:] += rng.normal(0, 2.0, (15, 4, 2))  # a different future from frame 25 on
    a, b = OnlineGrouper(), OnlineGrouper()
    for w in range(40 - 7):
        la = a.update([1, 2, 3, 4], base[w : w + 8].transpose(1, 0, 2))
        lb = b.update([1, 2, 3, 4], other[w : w + 8].transpose(1, 0, 2))
        if w + 7 < 25:  # windows that end before the futures differ
            assert la.tolist() == lb.tolist()
            np.testing.assert_array_equal(a.last_evidence.score, b.last_evidence.score)


def test_empty_and_single_pedestrian():
    det = GroupDetector()
    assert det.pairs(np.zeros((0, 8, 2))).shape == (0, 0)
    assert det.labels(np.zeros((0, 8, 2))).shape == (0,)
    assert det.pairs(np.zeros((1, 8, 2))).tolist() == [[False]]
    assert det.labels(np.ones((1, 8, 2))).tolist() == [-1]
    grouper = OnlineGrouper()
    assert grouper.update([], np.zeros((0, 8, 2))).shape == (0,)
    assert grouper.update(np.array([], dtype=np.int64), []).shape == (0,)
    assert grouper.update([5], np.zeros((1, 8, 2))).tolist() == [-1]
    assert grouper.last_pairs.shape == (1, 1)
    assert grouper.time_s == pytest.approx(2 * DT_S)


def test_bad_windows_raise_clear_errors():
    det = GroupDetector()
    window = np.zeros((2, 8, 2))
    window[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match="finite.*row 1"):
        det.pairs(window)
    with pytest.raises(GroupingError, match=r"\(n_peds, T >= 2, 2\)"):
        det.labels(np.zeros((3, 8)))
    with pytest.raises(GroupingError, match=r"T >= 2"):
        det.labels(np.zeros((3, 1, 2)))
    grouper = OnlineGrouper()
    with pytest.raises(GroupingError, match="unique"):
        grouper.update([1, 1], np.zeros((2, 8, 2)))
    with pytest.raises(GroupingError, match="2 track ids but 3 window rows"):
        grouper.update([1, 2], np.zeros((3, 8, 2)))
    with pytest.raises(GroupingError, match="ints"):
        grouper.update([1.5, 2.5], np.zeros((2, 8, 2)))


def test_capacity_reuses_the_longest_absent_slot():
    grouper = OnlineGrouper(capacity=2)
    still = np.zeros((2, 8, 2))
    still[1] += 0.5
    grouper.update([1, 2], still)
    grouper.update([1], still[:1])
    grouper.update([1, 3], still)  # 3 takes 2's slot
    with pytest.raises(GroupingError, match="3 tracks in one window, more than capacity=2"):
        grouper.update([1, 3, 4], np.zeros((3, 8, 2)))
    with pytest.raises(GroupingError, match="capacity"):
        OnlineGrouper(capacity=1)


def test_arrival_gap_is_measured_from_first_sighting():
    grouper = OnlineGrouper()
    first = walk([0, 0], [1, 0])
    grouper.update([1], first[None])
    grouper.update([1], first[None])
    grouper.update([1, 2], np.stack([first, first + 0.5]))  # 2 arrives two steps after 1
    gap_col = FEATURE_NAMES.index("log_arrival_gap")
    ev = grouper.last_evidence
    assert ev.accum[0, gap_col] / ev.weight_sum[0] == pytest.approx(np.log1p(2.0))


def test_pair_features_shapes_and_far_gate():
    window = np.stack([walk([0, 0], [1, 0]), walk([0, 0.5], [1, 0]), walk([0, 10], [1, 0])])
    f = pair_features(window, np.zeros(3), DEFAULT_CONFIG)
    assert f.i.tolist() == [0, 0, 1] and f.j.tolist() == [1, 2, 2]
    assert f.x.shape == (3, len(FEATURE_NAMES)) and np.all(np.isfinite(f.x))
    far = FEATURE_NAMES.index("far")
    assert f.x[:, far].tolist() == [0.0, 1.0, 1.0]
    assert np.all(f.x[1:, :far] == 0.0)
    assert f.x[0, 0] == pytest.approx(np.log(0.5))
    assert np.all((f.weight >= DEFAULT_CONFIG.weight_min) & (f.weight <= 1.0))


def test_components_and_labels():
    root = connected_components(6, np.array([4, 1, 2]), np.array([5, 3, 3]))
    assert root.tolist() == [0, 1, 1, 1, 4, 4]
    assert labels_from_roots(root).tolist() == [-1, 0, 0, 0, 1, 1]
    assert connected_components(3, np.array([], int), np.array([], int)).tolist() == [0, 1, 2]
    chain = connected_components(5, np.array([3, 2, 1, 0]), np.array([4, 3, 2, 1]))
    assert chain.tolist() == [0] * 5


def test_long_chain_does_not_pair_its_ends():
    # Five people in a line 1 m apart, all walking together: one component, but
    # the ends (4 m apart) are beyond closure_max_dist_m when it is 3.5 m.
    window = np.stack([walk([0.0, y], [1.2, 0.0]) for y in range(5)])
    cfg = GroupingConfig(closure_max_dist_m=3.5)
    det = GroupDetector(cfg)
    assert det.labels(window).tolist() == [0] * 5
    pairs = det.pairs(window)
    assert pairs[0, 1] and pairs[0, 3] and not pairs[0, 4]


def test_threshold_baseline():
    window = np.stack([walk([0, 0], [1, 0]), walk([0, 1.4], [1, 0]), walk([0, 1.6], [1, 0]),
                       walk([0, -1.0], [1.6, 0])])
    pairs = ThresholdBaseline().pairs(window)
    assert pairs[0, 1] and not pairs[0, 2] and pairs[1, 2] and not pairs[0, 3]
    with pytest.raises(GroupingError, match="max_mean_dist_m"):
        ThresholdBaseline(max_mean_dist_m=0.0)


def test_config_is_frozen_and_strict():
    cfg = GroupingConfig.from_dict(DEFAULT_CONFIG.to_dict())
    assert cfg == DEFAULT_CONFIG
    with pytest.raises(GroupingError, match="unknown keys bogus"):
        GroupingConfig.from_dict({"bogus": 1})
    with pytest.raises(GroupingError, match=f"weights must hold {N_WEIGHTS}"):
        GroupingConfig(weights=(1.0, 2.0))
    with pytest.raises(GroupingError, match="dt_s must be > 0"):
        GroupingConfig(dt_s=0)
    with pytest.raises(GroupingError, match="near_m must be a finite number"):
        GroupingConfig(near_m=float("nan"))
    with pytest.raises(AttributeError):
        cfg.dt_s = 1.0  # type: ignore[misc]


def test_imports_without_torch_or_mujoco():
    code = ("import sys; sys.modules['torch'] = None; sys.modules['mujoco'] = None; "
            "import edge.grouping.online as g; print(g.N_WEIGHTS)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == str(N_WEIGHTS)
