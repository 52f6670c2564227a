import json
from pathlib import Path

import numpy as np
import pytest

from edge.grouping.online import DEFAULT_CONFIG
from edge.replay.ethucy import TrackTable, load_raw_scene
from training.groups.scoring import (
    SCENES,
    Counts,
    count,
    fit_config,
    fit_logistic,
    offline_decisions,
    run_scene,
    windows,
)

pytestmark = pytest.mark.slow  # module fixtures render or train: over the make check budget

DT_S = 0.4


def table(tracks: dict[int, np.ndarray], groups: list[set[int]]) -> TrackTable:
    """A TrackTable from {ped id: (n_frames, 2) positions, NaN where absent}."""
    ids = np.array(sorted(tracks), dtype=np.int64)
    pos = np.stack([tracks[i] for i in ids], axis=1)  # (n_frames, n_peds, 2)
    frames = np.arange(pos.shape[0]) * 10
    return TrackTable("toy", Path("toy"), frames, ids, pos, DT_S, [frozenset(g) for g in groups])


def walk(start_m, vel_mps, n_frames=8):
    return np.asarray(start_m, float) + (np.arange(n_frames)[:, None] * DT_S) * np.asarray(vel_mps, float)


def test_two_walkers_and_a_stranger_exact_counts():
    t = table({1: walk([0, 0], [1.2, 0]), 2: walk([0, 0.7], [1.2, 0]), 3: walk([9, 3], [-1.3, 0])}, [{1, 2}])
    run = run_scene(t, DEFAULT_CONFIG)
    assert run.n_pairs == 3  # one window, three pairs
    assert run.truth.tolist() == [True, False, False]
    for decisions in (run.detected, run.window_only, run.baseline):
        assert count(decisions, run.truth) == Counts(tp=1, fp=0, fn=0)


def test_stranger_walking_alongside_is_a_false_positive_and_a_split_group_a_false_negative():
    # 1 and 2 are a group but 2.6 m apart and diverging; 3 walks beside 1 but is a stranger.
    tracks = {1: walk([0, 0], [1.2, 0]), 2: walk([0, 2.6], [1.2, 0.5]), 3: walk([0, 0.8], [1.2, 0])}
    t = table(tracks, [{1, 2}])
    run = run_scene(t, DEFAULT_CONFIG)
    assert run.truth.tolist() == [True, False, False]  # pairs (1,2), (1,3), (2,3)
    assert run.baseline.tolist() == [False, True, False]
    assert count(run.baseline, run.truth) == Counts(tp=0, fp=1, fn=1)
    c = count(run.baseline, run.truth)
    assert (c.precision, c.recall, c.f1) == (0.0, 0.0, 0.0)


def test_windows_slide_by_one_frame_and_need_all_frames():
    track = walk([0, 0], [1, 0], n_frames=10)
    late = walk([0, 0.6], [1, 0], n_frames=10)
    late[0] = np.nan  # absent from the first frame: only in windows starting at 1 and 2
    t = table({1: track, 2: track + [0, 5.0], 3: late}, [{1, 3}])
    got = [(w, t.ped_ids[cols].tolist(), xy.shape) for w, cols, xy in windows(t)]
    assert got == [(0, [1, 2], (2, 8, 2)), (1, [1, 2, 3], (3, 8, 2)), (2, [1, 2, 3], (3, 8, 2))]
    run = run_scene(t, DEFAULT_CONFIG)
    assert run.n_pairs == 1 + 3 + 3
    assert int(run.truth.sum()) == 2  # (1, 3) in windows 1 and 2
    assert count(run.baseline, run.truth) == Counts(tp=2, fp=0, fn=0)


def test_scene_without_a_pair_window_is_an_error():
    t = table({1: walk([0, 0], [1, 0], n_frames=9)}, [])
    with pytest.raises(ValueError, match="no window of 8 frames holds two pedestrians"):
        run_scene(t, DEFAULT_CONFIG)


def test_counts_without_positives_or_decisions():
    assert Counts(0, 0, 0).f1 == 0.0 and Counts(0, 0, 3).precision == 0.0
    assert count(np.array([True, False]), np.array([True, True])) == Counts(1, 0, 1)
    with pytest.raises(ValueError, match="shape"):
        count(np.zeros(2, bool), np.zeros(3, bool))


def test_logistic_fit_finds_the_separating_direction():
    rng = np.random.default_rng(1)
    x = rng.normal(size=(2000, 2))
    y = (x[:, 0] - 2 * x[:, 1] + 0.5 > 0).astype(float)
    beta = fit_logistic(x, y, np.ones(2000), l2=1e-3)
    direction = beta[:2] / np.linalg.norm(beta[:2])
    assert direction == pytest.approx(np.array([1, -2]) / np.sqrt(5), abs=0.05)
    assert beta[2] / np.linalg.norm(beta[:2]) == pytest.approx(0.5 / np.sqrt(5), abs=0.05)


# Real data: one collection pass over the five scenes (a few seconds).

@pytest.fixture(scope="module")
def runs():
    return {s: run_scene(load_raw_scene(s), DEFAULT_CONFIG) for s in SCENES}


def test_baseline_reproduces_the_issue_figures(runs):
    # Issue 2, item 7: F1 0.71 / 0.72 / 0.85 / 0.71 / 0.80.
    expected = {"eth": 0.71, "hotel": 0.72, "zara01": 0.85, "zara02": 0.71, "students03": 0.80}
    got = {s: round(count(runs[s].baseline, runs[s].truth).f1, 2) for s in SCENES}
    assert got == expected
    assert {s: runs[s].n_pairs for s in SCENES} == {
        "eth": 21541, "hotel": 10019, "zara01": 10915, "zara02": 34356, "students03": 345118}


def test_offline_decisions_equal_the_online_grouper(runs):
    for s in SCENES:
        np.testing.assert_array_equal(offline_decisions(runs[s], DEFAULT_CONFIG), runs[s].detected)


def test_students03_held_out_meets_the_target(runs):
    # The weakest scene, fitted on the other four only (the full table: `sgnav groups`).
    fit = fit_config([runs[s] for s in SCENES if s != "students03"], DEFAULT_CONFIG)
    assert set(fit.train_f1) == {"eth", "hotel", "zara01", "zara02"}
    assert count(offline_decisions(runs["students03"], fit.config), runs["students03"].truth).f1 >= 0.75


def test_cli_table_and_json(tmp_path, monkeypatch, capsys):
    from training.groups import cli as groups_cli

    figures = {key: {s: {"precision": 0.5, "recall": 0.5, "f1": 0.5, "pairs": 10} for s in ("eth", "mean")}
               for key, _ in groups_cli.COLUMNS}
    fake = lambda held_out, log=print: (figures, {"eth": DEFAULT_CONFIG}, {})  # noqa: E731
    monkeypatch.setattr(groups_cli, "score", fake)
    out = tmp_path / "g.json"
    assert groups_cli.main(["--scenes", "eth", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["eth"] == {"precision": 0.5, "recall": 0.5, "f1": 0.5, "pairs": 10} and "mean" in doc
    assert doc["baseline"]["eth"]["f1"] == 0.5 and doc["fitted"]["eth"]["weights"]
    assert "0.500 / 0.500 / 0.500" in capsys.readouterr().out
    assert groups_cli.main(["--scenes", "nowhere"]) == 2
