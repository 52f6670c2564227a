"""The proximity oracle: groups from true positions alone, scored like detections."""

from types import SimpleNamespace

import numpy as np

from training.detector.evaluate import EvalConfig, proximity_oracle


def _table(person_boxes, person_xy, group_boxes, group_xy):
    return {
        "person_boxes_px": np.array(person_boxes, np.int32).reshape(-1, 4),
        "person_xy_robot_m": np.array(person_xy, np.float32).reshape(-1, 2),
        "group_boxes_px": np.array(group_boxes, np.int32).reshape(-1, 4),
        "group_xy_robot_m": np.array(group_xy, np.float32).reshape(-1, 2),
    }


def test_oracle_finds_a_close_pair_and_is_fooled_by_strangers_standing_close():
    pair = _table(
        [[100, 60, 120, 160], [125, 60, 145, 160], [250, 80, 262, 140]],
        [[4.0, 0.3], [4.0, -0.3], [7.0, -3.0]],
        [[100, 60, 145, 160]],
        [[4.0, 0.0]],
    )
    strangers = _table(  # two people 0.4 m apart who are NOT a group: the oracle calls them one
        [[40, 60, 60, 160], [62, 60, 82, 160]],
        [[4.0, 1.5], [4.0, 1.1]],  # tighter than the real pair: ranked first
        [],
        [],
    )
    frames = SimpleNamespace(tables=[pair])
    assert proximity_oracle(frames, EvalConfig(), link_m=1.0)["ap"] == 1.0
    empty = _table([], [], [], [])
    alone = _table([[10, 60, 30, 160]], [[5.0, 2.0]], [], [])
    frames = SimpleNamespace(tables=[pair, strangers, empty, alone])
    r = proximity_oracle(frames, EvalConfig(), link_m=1.0)
    assert r["detections"] == 2 and r["positives"] == 1 and abs(r["ap"] - 0.5) < 1e-9
    assert proximity_oracle(frames, EvalConfig(), link_m=0.3)["detections"] == 0  # nobody within 0.3 m
