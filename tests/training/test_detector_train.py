"""Detector targets, losses, AP scoring and a tiny training run (budgets of a few steps)."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from edge.perception.detector_config import CLASSES, HEATMAP, OFFSET, OUT_CHANNELS, SIZE, Detections, DetectorConfig
from edge.perception.detector_decode import DecodeConfig, decode
from training.detector.evaluate import EvalConfig, FrameTruth, class_ap, evaluate_detect, voc_ap
from training.detector.targets import box_targets, flip_boxes
from training.detector.train import DetectorTrainConfig, focal_loss, head_losses, train_detector
from training.models.detector import load_detector

pytestmark = pytest.mark.slow  # module fixtures render or train: over the make check budget

os.environ.setdefault("MUJOCO_GL", "egl")
CFG = DetectorConfig()


def _head_from_targets(boxes, classes, config=CFG):
    """A head output that says exactly what the targets say (logit +-20 at / off the centre cells)."""
    t = box_targets(boxes, classes, config)
    head = np.zeros((OUT_CHANNELS,) + config.grid_hw, np.float32)
    head[HEATMAP] = np.where(t.reg_mask, 20.0, -20.0)
    head[HEATMAP.stop :] = t.reg
    return head, t


def test_targets_decode_back_to_the_boxes():
    boxes = np.array([[30, 40, 62, 150], [100, 60, 123, 171], [28, 38, 125, 172], [250, 10, 318, 239]], np.float32)
    classes = np.array([0, 0, 1, 1])
    head, t = _head_from_targets(boxes, classes)
    dets = decode(head, CFG, DecodeConfig(score_threshold=0.5))
    assert dets.boxes_px.shape == (4, 4)
    for c in range(len(CLASSES)):
        got = dets.boxes_px[dets.classes == c]
        want = boxes[classes == c]
        got = got[np.lexsort(got.T[::-1])]
        want = want[np.lexsort(want.T[::-1])]
        np.testing.assert_allclose(got, want, atol=1e-3)


def test_target_peak_offset_and_size_follow_the_contract():
    s = CFG.stride
    box = np.array([[41.0, 20.0, 61.0, 100.0]])  # centre (51, 60) px -> cell (6, 7), offset (0.375, 0.5)
    t = box_targets(box, np.array([1]), CFG)
    assert t.heatmap[1].max() == 1.0 and t.heatmap[1, 7, 6] == 1.0 and t.heatmap[0].max() == 0.0
    assert np.argwhere(t.reg_mask[1]).tolist() == [[7, 6]] and not t.reg_mask[0].any()
    r = OFFSET["group"].start - HEATMAP.stop
    np.testing.assert_allclose(t.reg[r : r + 2, 7, 6], [51 / s - 6, 60 / s - 7])
    r = SIZE["group"].start - HEATMAP.stop
    np.testing.assert_allclose(t.reg[r : r + 2, 7, 6], np.log([20 / s, 80 / s]), rtol=1e-6)
    # a tall box makes a tall blob: falls off slower along y than along x
    assert t.heatmap[1, 8, 6] > t.heatmap[1, 7, 7]


def test_bad_boxes_are_refused():
    with pytest.raises(ValueError, match="x1 > x0"):
        box_targets(np.array([[10, 10, 10, 20]]), np.array([0]), CFG)
    with pytest.raises(ValueError, match="classes must be"):
        box_targets(np.array([[10, 10, 20, 20]]), np.array([2]), CFG)


def test_flip_mirrors_boxes_and_is_its_own_inverse():
    b = np.array([[10.0, 5.0, 30.0, 50.0]])
    f = flip_boxes(b, 320)
    assert f.tolist() == [[290.0, 5.0, 310.0, 50.0]]
    np.testing.assert_array_equal(flip_boxes(f, 320), b)


def test_focal_loss_prefers_the_right_heatmap():
    boxes, classes = np.array([[30, 40, 62, 150]]), np.array([0])
    good, t = _head_from_targets(boxes, classes)
    target = torch.from_numpy(t.heatmap)[None]
    right = focal_loss(torch.from_numpy(good[HEATMAP])[None] / 4, target)
    wrong = focal_loss(-torch.from_numpy(good[HEATMAP])[None] / 4, target)
    flat = focal_loss(torch.zeros_like(target), target)
    assert float(right) < float(flat) < float(wrong)
    terms = head_losses(
        torch.from_numpy(good)[None], target, torch.from_numpy(t.reg)[None], torch.from_numpy(t.reg_mask)[None]
    )
    assert float(terms["offset"]) == 0.0 and float(terms["size"]) == 0.0


def test_voc_ap_by_hand():
    # 2 positives; scores 0.9 TP, 0.8 FP, 0.7 TP: precision 1, 1/2, 2/3 at recall 1/2, 1/2, 1
    truth = [FrameTruth(np.array([[0, 0, 10, 10], [20, 0, 30, 10]], float), np.array([False, False]))]
    dets = [(np.array([[0, 0, 10, 10], [50, 50, 60, 60], [20, 0, 30, 10]], float), np.array([0.9, 0.8, 0.7]))]
    r = class_ap(dets, truth, 0.5)
    assert r["ap"] == pytest.approx(0.5 * 1.0 + 0.5 * (2 / 3))
    assert r["positives"] == 2 and r["max_recall"] == 1.0
    assert voc_ap(np.array([0.5, 1.0]), np.array([1.0, 1.0])) == pytest.approx(1.0)


def test_duplicates_are_false_positives_and_difficult_boxes_are_ignored():
    box = np.array([[0, 0, 10, 10]], float)
    truth = [FrameTruth(np.vstack([box, [[40, 0, 50, 10]]]), np.array([False, True]))]
    dets = [(np.array([[0, 0, 10, 10], [0, 0, 10, 9], [40, 0, 50, 10]], float), np.array([0.9, 0.8, 0.95]))]
    r = class_ap(dets, truth, 0.5)
    assert r["positives"] == 1 and r["detections"] == 2  # the match on the difficult box does not count
    assert r["ap"] == pytest.approx(1.0)  # the duplicate comes after full recall
    miss_first = (np.array([[60, 60, 70, 70], [0, 0, 10, 10]], float), np.array([0.9, 0.5]))
    assert class_ap([miss_first], truth, 0.5)["ap"] == pytest.approx(0.5)  # precision 1/2 at recall 1


class _Frames:
    """A DetectorFrames stand-in: two frames with known boxes."""

    def __init__(self):
        self.rgb = np.zeros((2, 240, 320, 3), np.uint8)
        self.tables = [
            {
                "person_boxes_px": np.array([[30, 40, 62, 150]]),
                "person_xy_robot_m": np.array([[4.0, 0.5]]),
                "group_boxes_px": np.zeros((0, 4)),
                "group_xy_robot_m": np.zeros((0, 2)),
            },
            {
                "person_boxes_px": np.array([[100, 60, 123, 171], [140, 60, 163, 171]]),
                "person_xy_robot_m": np.array([[3.0, 0.0], [3.0, -0.6]]),
                "group_boxes_px": np.array([[100, 60, 163, 171]]),
                "group_xy_robot_m": np.array([[3.0, -0.3]]),
            },
        ]

    def __len__(self):
        return 2

    def depth_m(self, i):
        return np.zeros((240, 320), np.float32)


def test_evaluate_detect_scores_an_oracle_and_a_blind_detector():
    frames = _Frames()
    calls = iter(range(2))

    def oracle(rgb, depth):
        t = frames.tables[next(calls)]
        b = np.vstack([t["person_boxes_px"], t["group_boxes_px"]]).astype(np.float32)
        c = np.r_[np.zeros(len(t["person_boxes_px"])), np.ones(len(t["group_boxes_px"]))].astype(np.int64)
        return Detections(b, np.linspace(0.9, 0.5, len(c)).astype(np.float32), c)

    r = evaluate_detect(oracle, frames)
    assert r["person"]["ap"] == 1.0 and r["group"]["ap"] == 1.0 and r["person"]["positives"] == 3
    r = evaluate_detect(lambda rgb, depth: Detections.empty(), frames)
    assert r["person"]["ap"] == 0.0 and r["group"]["ap"] == 0.0
    far = evaluate_detect(lambda rgb, depth: Detections.empty(), frames, EvalConfig(max_range_m=3.5))
    assert far["person"]["positives"] == 2  # the person at 4 m is beyond range: difficult
    with pytest.raises(TypeError, match="must return Detections"):
        evaluate_detect(lambda rgb, depth: None, frames)


@pytest.fixture(scope="module")
def tiny_data(tmp_path_factory):
    from training.detector.data import DatasetConfig, render_dataset

    root = tmp_path_factory.mktemp("det_train_data")
    render_dataset(root, DatasetConfig(frames=30, frames_per_episode=5, val_share=0.3, seed=1), progress=False)
    return root


def test_training_lowers_the_loss_and_writes_a_loadable_checkpoint(tiny_data, tmp_path):
    cfg = DetectorTrainConfig(
        data=str(tiny_data),
        epochs=25,
        patience=0,
        batch_size=2,
        max_train_frames=2,  # one step per epoch: the log has one row per step
        max_val_frames=2,
        lr=3e-3,
        warmup_steps=5,
        flip=False,
        colour_jitter=False,
    )
    res = train_detector(cfg, out=tmp_path, progress=False)
    log = json.loads((tmp_path / "detector_log.json").read_text())
    assert res["steps"] == 25 and len(log["train_loss"]) == 25
    assert np.mean(log["train_loss"][-5:]) < 0.5 * np.mean(log["train_loss"][:5])  # it learns the two frames
    for name in ("detector.pt", "detector_bn.pt", "detector.json", "detector_loss.png"):
        assert (tmp_path / name).is_file()
    net = load_detector(tmp_path)
    assert not net.batch_norm
    out = net(torch.zeros(1, 3, 240, 320))
    assert out.shape == (1, OUT_CHANNELS, *CFG.grid_hw)
    assert json.loads((tmp_path / "detector.json").read_text())["best_epoch"] == res["best_epoch"]


def test_init_from_needs_the_batch_norm_state(tiny_data, tmp_path):
    from firmware_bridge.errors import ConfigError
    from training.models.detector import DetectorNet

    torch.save(DetectorNet(CFG).state_dict(), tmp_path / "plain.pt")
    cfg = DetectorTrainConfig(
        data=str(tiny_data),
        epochs=1,
        max_steps=1,
        batch_size=2,
        max_train_frames=2,
        max_val_frames=2,
        init_from=str(tmp_path / "plain.pt"),
    )
    with pytest.raises(ConfigError, match="batch-norm training state"):
        train_detector(cfg, out=tmp_path, progress=False)


def test_cli_trains_a_tiny_rgbd_detector(tiny_data, tmp_path):
    from training.train_cli import main

    rc = main(
        [
            "--model",
            "detector",
            "--data",
            str(tiny_data),
            "--channels",
            "4",
            "--max-steps",
            "2",
            "--epochs",
            "1",
            "--batch-size",
            "2",
            "--out",
            str(tmp_path),
            "--no-progress",
        ]
    )
    assert rc == 0
    meta = json.loads((tmp_path / "detector.json").read_text())
    assert meta["detector"]["in_channels"] == 4 and meta["steps"] == 2
    assert (
        main(
            [
                "--model",
                "detector",
                "--data",
                str(tmp_path / "none"),
                "--max-steps",
                "1",
                "--out",
                str(tmp_path),
                "--no-progress",
            ]
        )
        == 2
    )


def test_eval_cli_reports_float_ap_and_says_why_int8_is_missing(tiny_data, tmp_path):
    from training.eval_cli import main as eval_main
    from training.train_cli import main as train_main

    ckpt = tmp_path / "ckpt"
    assert (
        train_main(
            [
                "--model",
                "detector",
                "--data",
                str(tiny_data),
                "--max-steps",
                "1",
                "--epochs",
                "1",
                "--batch-size",
                "2",
                "--out",
                str(ckpt),
                "--no-progress",
            ]
        )
        == 0
    )
    out = tmp_path / "eval.json"
    rc = eval_main(
        [
            "--detector",
            "--data",
            str(tiny_data),
            "--checkpoint",
            str(ckpt),
            "--model-file",
            str(tmp_path / "absent.sgm"),
            "--no-tracks",  # that block renders 32 clips (minutes); test_detector_tracks_eval covers it
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    doc = json.loads(out.read_text())
    assert set(doc) >= {"group_ap50", "person_ap50", "position_error_m"}
    assert 0.0 <= doc["person_ap50"]["float"] <= 1.0 and doc["person_ap50"]["int8"] is None
    assert "absent.sgm" in doc["details"]["int8_note"]
    assert doc["details"]["scenes"] == ["zara02", "hotel"]
