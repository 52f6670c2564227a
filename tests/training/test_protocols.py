"""Window sampling: a toy scene by hand, and the published test counts on real data."""

from pathlib import Path

import numpy as np
import pytest

from edge.replay.ethucy import SPLITS, TrackTable, load_split_tables
from training.data.protocols import Protocol, get_protocol, sample_windows


def toy_table() -> TrackTable:
    """3 pedestrians over frames 0..5: A in all, B in 0..3, C in 2..5."""
    frames = np.arange(6) * 10.0
    pos = np.full((6, 3, 2), np.nan)
    pos[:, 0] = np.stack([np.arange(6), np.zeros(6)], 1)
    pos[0:4, 1] = [[0, 1]] * 4
    pos[2:6, 2] = [[5, 5]] * 4
    return TrackTable("toy", Path("toy"), frames, np.array([7, 8, 9]), pos, 0.4)


def test_toy_windows_keep_only_fully_present_pedestrians():
    proto = Protocol("toy", 2, 1)  # windows of 3 frames: starts 0..3
    ws = sample_windows([toy_table()], proto)
    # start 0: A,B   start 1: A,B   start 2: A,C (B ends at 3, C starts at 2)   start 3: A,C
    assert ws.n_windows == 4
    assert ws.ped_id.tolist() == [7, 8, 7, 8, 7, 9, 7, 9]
    assert ws.window_start.tolist() == [0, 2, 4, 6, 8]
    np.testing.assert_array_equal(ws.obs_m[0], [[0, 0], [1, 0]])
    np.testing.assert_array_equal(ws.fut_m[0], [[2, 0]])


def test_toy_min_peds_filter_and_unfiltered_variant():
    proto = Protocol("toy", 3, 2)  # 5 frames: starts 0, 1; B never spans 5 frames, C neither
    assert sample_windows([toy_table()], proto).n_windows == 0
    ws = sample_windows([toy_table()], proto, min_peds=1)
    assert ws.n_windows == 2 and ws.ped_id.tolist() == [7, 7]


def test_windows_do_not_cross_files():
    t = toy_table()
    ws = sample_windows([t, t], Protocol("toy", 2, 1))
    assert ws.n_windows == 8 and ws.window_table.tolist() == [0] * 4 + [1] * 4


STANDARD_TEST_COUNTS = {"eth": (70, 181), "hotel": (301, 1053), "univ": (947, 24334),
                        "zara1": (602, 2253), "zara2": (921, 5833)}
PAPER_TEST_SAMPLES = {"eth": 2248, "hotel": 3215, "univ": 32183, "zara1": 3789, "zara2": 7856}
UNFILTERED_STANDARD = {"eth": 364, "hotel": 1197, "univ": 24334, "zara1": 2356, "zara2": 5910}


@pytest.mark.parametrize("split", SPLITS)
def test_published_test_counts(split):
    tables = load_split_tables(split, "test")
    ws = sample_windows(tables, get_protocol("standard"))
    assert (ws.n_windows, ws.n_samples) == STANDARD_TEST_COUNTS[split]
    assert sample_windows(tables, get_protocol("paper")).n_samples == PAPER_TEST_SAMPLES[split]
    assert sample_windows(tables, get_protocol("standard"), min_peds=1).n_samples == UNFILTERED_STANDARD[split]


def test_eth_groups_attach_to_samples():
    ws = sample_windows(load_split_tables("eth", "test"), get_protocol("standard"))
    assert ws.has_groups == (True,)
    assert (ws.group >= 0).sum() > 0
