"""Projection error on real renders of a real crowd replay, with ground-truth or plugged-in boxes."""

import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from edge.perception.detector_config import Detections  # noqa: E402
from edge.perception.projection import GROUP, PERSON, BoxProjector, box_owner  # noqa: E402
from edge.perception.tracker import Tracker  # noqa: E402
from sim.robot.world import Go2World  # noqa: E402
from sim.sensors.camera import RgbdCamera  # noqa: E402
from sim.sensors.camera_config import CameraConfig  # noqa: E402
from sim.sensors.perception_check import (  # noqa: E402
    box_iou,
    check_frames,
    ground_truth_boxes,
    measure_position_error,
    pinhole_camera,
)

SMALL = dict(scenes=("zara02",), episodes_per_scene=1, frames_per_episode=4, frame_spacing_s=1.5)


def test_the_edge_pinhole_matches_the_sim_camera():
    cfg = CameraConfig(pitch_down_deg=5.0)
    with RgbdCamera(Go2World(camera=cfg)) as cam:
        k = cam.intrinsics
    pin = pinhole_camera(cfg)
    assert (pin.width_px, pin.height_px) == (k.width_px, k.height_px)
    assert pin.f_px == pytest.approx(k.f_px) and (pin.cx_px, pin.cy_px) == (k.cx_px, k.cy_px)
    assert pin.mount_m == cfg.pos_body_m and pin.pitch_down_rad == pytest.approx(math.radians(5.0))


def test_box_iou():
    a = np.array([[0, 0, 10, 10], [0, 0, 4, 4]])
    b = np.array([[5, 0, 15, 10], [20, 20, 30, 30]])
    iou = box_iou(a, b)
    assert iou.shape == (2, 2)
    assert iou[0, 0] == pytest.approx(50 / 150) and iou[0, 1] == 0.0 and iou[1, 1] == 0.0


def test_ground_truth_boxes_project_within_the_target_and_groups_are_unions_of_members():
    seen = []

    def spy(frame):
        seen.append(frame)
        return ground_truth_boxes(frame)

    r = measure_position_error(spy, **SMALL)
    assert r["frames"] == len(seen) == 4 and r["no_depth"] == 0 and r["unmatched"] == 0
    assert r["person"]["n"] > 5 and r["group"]["n"] >= 1
    assert r["n"] == r["person"]["n"] + r["group"]["n"]
    assert r["median"] <= 0.25 and r["person"]["median"] <= 0.25 and r["group"]["median"] <= 0.25
    assert r["p90"] >= r["median"]
    for frame in seen:
        t = frame.truth
        assert frame.depth_m.shape == (240, 320) and frame.rgb.shape == (240, 320, 3)
        persons = {t.member_ids[i][0]: i for i in np.flatnonzero(t.classes == PERSON)}
        for g in np.flatnonzero(t.classes == GROUP):
            rows = [persons[m] for m in t.member_ids[g]]
            assert len(rows) >= 2
            b = t.boxes_px[rows]
            assert t.boxes_px[g].tolist() == [b[:, 0].min(), b[:, 1].min(), b[:, 2].max(), b[:, 3].max()]
            assert np.allclose(t.positions_m[g], t.positions_m[rows].mean(axis=0))


@pytest.mark.slow
def test_plugged_in_boxes_are_what_gets_scored():
    truth = measure_position_error(**SMALL)

    def shifted(frame):  # every box moved right by 30 % of its width: still IoU > 0.5, bearing off
        boxes = frame.truth.boxes_px.astype(np.float32).copy()
        dx = np.round(0.3 * (boxes[:, 2] - boxes[:, 0]))
        boxes[:, 0] += dx
        boxes[:, 2] += dx
        return Detections(boxes, np.ones(len(boxes), np.float32), frame.truth.classes)

    off = measure_position_error(shifted, **SMALL)
    assert off["n"] > 0.8 * truth["n"]
    assert off["median"] > truth["median"] + 0.05

    none = measure_position_error(lambda frame: Detections.empty(), **SMALL)
    assert none["n"] == 0 and math.isnan(none["median"]) and none["boxes"] == 0
    with pytest.raises(TypeError, match="boxes_for must return"):
        measure_position_error(lambda frame: None, **SMALL)
    with pytest.raises(ValueError, match="min_iou"):
        measure_position_error(min_iou=0.0, **SMALL)


def test_projected_boxes_through_the_tracker_follow_the_true_people():
    """The chain the edge runtime runs: boxes -> projection -> box_owner -> tracker, at 10 Hz on real renders."""
    projector = BoxProjector(pinhole_camera(CameraConfig()))
    tracker = Tracker()
    seen_ids: set[int] = set()
    errors = []
    group_frames = reported_groups = 0
    for f in check_frames(("zara02",), 1, 30, 0.1, speed_mps=0.5, yaw_jitter_rad=0.0):
        t = f.truth
        proj = projector.project(t.boxes_px, t.classes, f.depth_m)
        near = proj.range_m <= 8.0
        p_rows = np.flatnonzero(near & (proj.classes == PERSON))
        g_rows = np.flatnonzero(near & (proj.classes == GROUP))
        owner = box_owner(t.boxes_px[proj.box_index[p_rows]], t.boxes_px[proj.box_index[g_rows]])
        ents = tracker.update(f.t_s, f.robot_pose, proj.positions_m[p_rows], proj.positions_m[g_rows], owner)
        seen_ids.update(t.member_ids[i][0] for i in np.flatnonzero(t.classes == PERSON))
        group_frames += bool(g_rows.size)
        reported_groups += any(e.kind == "group" for e in ents)
        x, y, yaw = f.robot_pose
        c, s = math.cos(yaw), math.sin(yaw)
        truth_world = t.positions_m @ np.array([[c, s], [-s, c]]) + [x, y]  # (k, 2) robot -> scene frame
        for e in ents:  # the tracker's odometry frame is the scene frame here (the pose is the scene pose)
            errors.append(np.min(np.hypot(*(truth_world - e.position_m).T)))
    assert len(errors) > 50
    assert np.median(errors) < 0.25
    assert tracker.stats.person_births <= 1.5 * len(seen_ids)  # few spurious tracks or identity breaks
    assert group_frames >= 10  # this stretch of zara02 has groups in view ...
    assert reported_groups >= group_frames - 5  # ... and, after birth, the tracker reports them as groups
