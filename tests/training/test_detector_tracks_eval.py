"""Runtime-path group AP: the group-box rule, the AP wiring, the runtime cut, one tiny real render."""

import numpy as np
import pytest

from edge.paths import DETECTOR_FILE
from edge.perception.detector_config import Detections
from edge.perception.detector_decode import DecodeConfig
from firmware_bridge.errors import ConfigError
from training.detector.data import FrameLabels
from training.detector.evaluate import EvalConfig
from training.detector.tracks_eval import (
    TRUTH_BOXES,
    SequenceFrames,
    TracksEvalConfig,
    TracksEvalError,
    check_cut_is_runtime,
    eval_decode_config,
    render_clips,
    runtime_cut,
    score_frames,
    summary,
    tracked_group_boxes,
    tracks_report,
)

MODEL = DETECTOR_FILE


def test_a_group_box_is_the_union_of_its_members_matched_this_frame_scored_by_their_mean():
    track_ids = np.array([10, 11, 12, 13, 14, 15])
    part = np.array([0, 0, 0, 1, 1, 2])  # a group of three, a group of two, one alone
    det_track = np.array([11, -1, 10, 13, 15])  # 12 coasts, 14 unmatched, row 1 is a tentative track
    boxes = np.array([[50, 20, 70, 90], [0, 0, 5, 5], [10, 30, 40, 100], [200, 10, 230, 80], [300, 0, 320, 60]])
    scores = np.array([0.9, 0.99, 0.5, 0.8, 0.7])
    g_boxes, g_scores, members = tracked_group_boxes(track_ids, part, det_track, boxes, scores)
    # group 0: members 10 (row 2) and 11 (row 0) matched, 12 coasting adds nothing; group 1 has one matched
    assert g_boxes.shape == (1, 4) and g_scores.shape == (1,)
    assert g_boxes[0].tolist() == [10, 20, 70, 100]
    assert g_scores[0] == pytest.approx(0.7)
    assert sorted(members[0]) == [10, 11]
    # once 14 is matched too, group 1 forms; 15 stays alone whatever its detection
    g_boxes, g_scores, _ = tracked_group_boxes(track_ids, part, np.array([11, 14, 10, 13, 15]), boxes, scores)
    assert g_boxes.shape == (2, 4)
    assert g_boxes[1].tolist() == [0, 0, 230, 80] and g_scores[1] == pytest.approx(0.895)


def test_group_boxes_need_two_matched_members_and_consistent_input():
    b, s, m = tracked_group_boxes(np.array([1, 2]), np.array([0, 0]), np.array([1]), np.zeros((1, 4)), np.ones(1))
    assert b.shape == (0, 4) and s.shape == (0,) and m == []
    b, _, _ = tracked_group_boxes(np.zeros(0), np.zeros(0), np.zeros(0), np.zeros((0, 4)), np.zeros(0))
    assert b.shape == (0, 4)
    with pytest.raises(TracksEvalError, match="matched two detections"):
        tracked_group_boxes(np.array([1, 2]), np.array([0, 0]), np.array([1, 1]), np.zeros((2, 4)), np.ones(2))
    with pytest.raises(TracksEvalError, match="part indices"):
        tracked_group_boxes(np.array([1, 2]), np.array([0]), np.zeros(0), np.zeros((0, 4)), np.zeros(0))
    with pytest.raises(TracksEvalError, match="scores"):
        tracked_group_boxes(np.array([1]), np.array([0]), np.array([1]), np.zeros((1, 4)), np.ones(2))


def _labels(person_boxes, group_boxes, group_xy=None) -> FrameLabels:
    p = np.asarray(person_boxes, np.int32).reshape(-1, 4)
    g = np.asarray(group_boxes, np.int32).reshape(-1, 4)
    n, k = p.shape[0], g.shape[0]
    xy = np.tile([[3.0, 0.0]], (k, 1)) if group_xy is None else np.asarray(group_xy, np.float32)
    return FrameLabels(
        person_ids=np.arange(n), person_boxes_px=p, person_pixels=np.full(n, 500),
        person_xy_robot_m=np.tile(np.float32([[3.0, 0.0]]), (n, 1)), group_ids=np.arange(k), group_boxes_px=g,
        group_visible=np.full(k, 2), group_xy_robot_m=xy.astype(np.float32).reshape(-1, 2),
    )


def _frames(labels: list[FrameLabels]) -> SequenceFrames:
    frames = SequenceFrames()
    for lab in labels:
        frames.tables.append({k: getattr(lab, k) for k in FrameLabels.__dataclass_fields__})
        frames.scenes.append("zara02")
    return frames


def test_perfect_group_boxes_score_one_no_groups_score_zero_and_far_groups_do_not_count():
    people = [[10, 20, 40, 120], [45, 22, 80, 118], [200, 30, 230, 110]]
    labels = [
        _labels(people, [[10, 20, 80, 120]]),
        # a near group and one beyond max_range_m (10 m): difficult, counts neither way
        _labels(people, [[10, 20, 80, 120], [150, 40, 170, 80]], [[3.0, 0.0], [12.0, 1.0]]),
        _labels(people[:1], []),
    ]
    frames = _frames(labels)
    cfg = EvalConfig()
    perfect = [(lab.group_boxes_px[:1].astype(float), np.array([0.8])) for lab in labels[:2]] + [(np.zeros((0, 4)), [])]
    person_dets = [
        Detections(lab.person_boxes_px.astype(np.float32), np.full(len(lab.person_boxes_px), 0.9, np.float32),
                   np.zeros(len(lab.person_boxes_px), np.int64))
        for lab in labels
    ]
    r = score_frames(perfect, person_dets, frames, cfg)
    assert r["tracks"]["group"]["ap"] == pytest.approx(1.0)
    assert r["tracks"]["group"]["positives"] == 2  # the far group is not a positive
    assert r["single_frame"]["person"]["ap"] == pytest.approx(1.0)
    assert r["single_frame"]["group"]["ap"] == 0.0  # the person-only detector finds no group
    none = [(np.zeros((0, 4)), np.zeros(0))] * 3
    assert score_frames(none, None, frames, cfg)["tracks"]["group"]["ap"] == 0.0
    # a box in the wrong place ranked above the right one: FP, TP, TP -> precision 2/3 on both recall steps
    shifted = [(np.array([[150.0, 20, 230, 120], [10, 20, 80, 120]]), np.array([0.9, 0.5]))] + perfect[1:]
    assert score_frames(shifted, None, frames, cfg)["tracks"]["group"]["ap"] == pytest.approx(2 / 3)


def test_runtime_cut_keeps_what_the_runtime_decoder_keeps_and_refuses_what_it_cannot_reproduce():
    boxes = np.arange(20, dtype=np.float32).reshape(5, 4) + np.float32([0, 0, 10, 10])
    dets = Detections(boxes, np.float32([0.9, 0.6, 0.31, 0.3, 0.05]), np.array([0, 1, 0, 0, 1]))
    cut = runtime_cut(dets, DecodeConfig(score_threshold=0.3, max_detections=2))
    assert cut.scores.tolist() == pytest.approx([0.9, 0.6]) and cut.classes.tolist() == [0, 1]
    assert runtime_cut(dets, DecodeConfig(score_threshold=0.3)).scores.size == 3  # > threshold, as decode
    with pytest.raises(TracksEvalError, match="sorted"):
        runtime_cut(Detections(dets.boxes_px, dets.scores[::-1].copy(), dets.classes), DecodeConfig())
    ap_decode = eval_decode_config(EvalConfig())
    check_cut_is_runtime(DecodeConfig(), ap_decode)
    with pytest.raises(TracksEvalError, match="nms_iou"):
        check_cut_is_runtime(DecodeConfig(nms_iou=0.6), ap_decode)
    with pytest.raises(ConfigError, match="training scene"):
        TracksEvalConfig(scenes=("eth",))
    with pytest.raises(ConfigError, match="burn_in_s"):
        TracksEvalConfig(clip_s=2.0, burn_in_s=2.0)


@pytest.mark.slow
@pytest.mark.skipif(not MODEL.is_file(), reason="no int8 detector file models/detector.sgm")
def test_a_tiny_real_clip_through_the_int8_runtime_path(monkeypatch):
    pytest.importorskip("mujoco")
    from edge.perception.detector import Detector

    monkeypatch.setenv("MUJOCO_GL", "egl")
    cfg = TracksEvalConfig(clips=1, clip_s=1.2, burn_in_s=0.5, fps=10.0)
    (clip,) = list(render_clips(cfg))
    (again,) = list(render_clips(cfg))
    assert len(clip) == 12 and all(f.scene == "zara02" for f in clip)
    assert all(np.array_equal(a.rgb, b.rgb) and a.pose == b.pose for a, b in zip(clip, again, strict=True))
    f = clip[-1]
    assert f.rgb.shape == (240, 320, 3) and f.rgb.dtype == np.uint8 and f.depth_m.shape == (240, 320)
    assert [round(x.t_s, 6) for x in clip[:3]] == [0.0, 0.1, 0.2]
    assert np.hypot(clip[-1].pose[0] - clip[0].pose[0], clip[-1].pose[1] - clip[0].pose[1]) > 0.2  # it walks
    runtime = Detector.load(MODEL)
    low = Detector.load(MODEL, eval_decode_config(EvalConfig()))
    for x in clip:  # the cut of the low-threshold decode is exactly what edge-run's detector returns
        want, got = runtime.detect(x.rgb, x.depth_m), runtime_cut(low.detect(x.rgb, x.depth_m), runtime.decode_config)
        assert np.array_equal(want.boxes_px, got.boxes_px) and np.array_equal(want.classes, got.classes)
    report = tracks_report(
        {"int8": (low.detect, low.config), TRUTH_BOXES: (None, low.config)}, runtime.decode_config, cfg,
        progress=False,
    )
    assert report["clips"] == 1 and report["frames_total"] == 12
    clear = [x for x in clip if x.camera_clear]
    assert report["frames_no_burn_in"] == len(clear)
    assert report["frames"] == sum(x.t_s >= 0.5 - 1e-9 for x in clear) > 0
    int8 = report["runs"]["int8"]
    for key in ("tracks", "single_frame", "no_burn_in", "per_scene"):
        assert key in int8
    assert int8["single_frame"]["person"]["positives"] > 0
    assert 0.0 <= int8["single_frame"]["person"]["ap"] <= 1.0
    assert set(report["runs"][TRUTH_BOXES]) >= {"tracks", "no_burn_in"}
    assert "single_frame" not in report["runs"][TRUTH_BOXES]
    doc = summary(report)
    assert set(doc["group_ap50_tracks"]) == {"float", "int8", "frames", "clips", "burn_in_s", "fps"}
    assert doc["group_ap50_tracks"]["float"] is None and doc["group_ap50_tracks"]["frames"] == report["frames"]
    assert doc["group_ap50_tracks"]["burn_in_s"] == 0.5 and doc["group_ap50_tracks"]["clips"] == 1
    assert doc["single_frame_ap50_on_tracks_frames"]["person"]["int8"] == int8["single_frame"]["person"]["ap"]
    assert set(doc["no_burn_in_ap50_on_tracks_frames"]) == {
        "frames", "tracks_group", "single_frame_group", "single_frame_person"
    }
    assert set(doc["group_ap50_tracks_truth_boxes"]) == {"ap", "precision", "max_recall"}
