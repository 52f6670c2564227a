"""Detector training data: labels of a frame, splits, and a tiny rendered dataset read back."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest

from firmware_bridge.errors import ConfigError
from training.detector.data import (
    GROUP_ENTITY_BASE,
    DatasetConfig,
    DatasetError,
    DetectorFrames,
    frame_labels,
    part_steps,
    random_appearance,
    world_to_robot,
)

pytestmark = pytest.mark.slow  # module fixtures render or train: over the make check budget

os.environ.setdefault("MUJOCO_GL", "egl")


def test_world_to_robot_rotates_into_the_heading_frame():
    # robot at (1, 2) facing +y: a point 3 m further along +y is 3 m ahead; one at +x is to the right
    xy = world_to_robot(np.array([[1.0, 5.0], [2.0, 2.0]]), np.array([1.0, 2.0]), math.pi / 2)
    np.testing.assert_allclose(xy, [[3.0, 0.0], [0.0, -1.0]], atol=1e-12)


def _boxes(*rows):
    return np.array(rows, np.int32).reshape(-1, 4)


def test_groups_are_members_linked_now_and_visible_twice():
    ids = np.array([10, 11, 12, 13, 14])
    labels = np.array([0, 0, 0, -1, 1])
    xy = np.array([[5.0, 0.0], [5.0, 1.0], [5.0, 8.0], [6.0, 0.5], [np.nan, np.nan]])  # 12 is 7 m from 11
    visible = np.array([10, 11, 12, 13])
    boxes = _boxes([10, 20, 30, 100], [40, 25, 60, 110], [200, 30, 210, 60], [35, 22, 45, 90])
    lab = frame_labels(visible, boxes, np.array([50, 60, 20, 30]), ids, xy, labels, np.zeros(2), 0.0)
    assert lab.group_ids.tolist() == [GROUP_ENTITY_BASE + 10]  # 10 + 11; 12 shares the label but is too far
    assert lab.group_boxes_px.tolist() == [[10, 20, 60, 110]]  # union of the two members' boxes
    assert lab.group_visible.tolist() == [2]
    np.testing.assert_allclose(lab.group_xy_robot_m, [[5.0, 0.5]])
    np.testing.assert_allclose(lab.person_xy_robot_m[3], [6.0, 0.5])


def test_a_group_with_one_visible_member_has_no_box():
    ids = np.array([1, 2])
    xy = np.array([[3.0, 0.0], [3.0, 0.8]])
    lab = frame_labels(
        np.array([1]), _boxes([5, 5, 20, 80]), np.array([99]), ids, xy, np.array([4, 4]), np.zeros(2), 0.0
    )
    assert lab.group_ids.size == 0 and lab.group_boxes_px.shape == (0, 4)
    assert lab.person_ids.tolist() == [1]


def test_a_visible_person_without_a_position_is_an_error():
    with pytest.raises(ValueError, match="no position"):
        frame_labels(
            np.array([1]),
            _boxes([0, 0, 5, 5]),
            np.array([25]),
            np.array([1]),
            np.full((1, 2), np.nan),
            np.array([-1]),
            np.zeros(2),
            0.0,
        )


def test_appearance_is_drawn_per_person_not_per_group():
    rgba, radius, height = random_appearance(np.random.default_rng(0), 50, DatasetConfig())
    assert rgba.shape == (50, 4) and np.unique(rgba[:, :3], axis=0).shape[0] == 50
    assert np.all((radius >= 0.17) & (radius <= 0.27)) and np.all((height >= 1.5) & (height <= 1.95))


def test_val_steps_are_disjoint_from_train_steps():
    cfg = DatasetConfig(val_fraction=0.25)
    tr, va = part_steps(1000, "train", cfg), part_steps(1000, "val", cfg)
    assert tr == (0, 750) and va == (750, 1000)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"train_scenes": ("eth", "hotel"), "test_scenes": ("hotel",)}, "both train and test"),
        ({"test_scenes": ("nowhere",)}, "unknown scene"),
        ({"frames": 0}, "frames"),
        ({"radius_m": (0.3, 0.2)}, "radius_m"),
    ],
)
def test_bad_dataset_config_is_refused(kw, match):
    with pytest.raises(ConfigError, match=match):
        DatasetConfig(**kw)


def test_reader_names_a_missing_dataset(tmp_path):
    with pytest.raises(DatasetError, match="no detector dataset"):
        DetectorFrames.load(tmp_path, "train")


def test_person_bodies_take_appearance_independent_of_group():
    from edge.replay.crowd import load_replay
    from sim.crowd.replay import CrowdReplay

    crowd = CrowdReplay.window(load_replay("zara01"), 100, 110)
    n = crowd.n_people
    rgba = np.tile([0.1, 0.2, 0.3, 1.0], (n, 1))
    rgba[:, 0] = np.linspace(0.0, 1.0, n)
    bodies = crowd.person_bodies(rgba=rgba, radius_m=np.full(n, 0.2), height_m=np.full(n, 1.6))
    assert [b.rgba[0] for b in bodies] == pytest.approx(rgba[:, 0].tolist())
    assert {b.radius_m for b in bodies} == {0.2} and {b.height_m for b in bodies} == {1.6}
    with pytest.raises(ValueError, match="rgba must be"):
        crowd.person_bodies(rgba=rgba[:-1])


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    from training.detector.data import render_dataset

    root = tmp_path_factory.mktemp("det_data")
    cfg = DatasetConfig(frames=40, frames_per_episode=5, test_share=0.3, val_share=0.2, seed=3)
    manifest = render_dataset(root, cfg, progress=False)
    return root, manifest


def test_manifest_records_a_scene_disjoint_split(tiny_dataset):
    root, manifest = tiny_dataset
    on_disk = json.loads((root / "manifest.json").read_text())
    assert on_disk == manifest
    split = manifest["split"]
    assert set(split["train"]["scenes"]).isdisjoint(split["test"]["scenes"])
    for e in manifest["episodes"]:
        scenes = split[e["part"]]["scenes"]
        assert e["scene"] in scenes and (root / e["file"]).is_file()
    assert sum(e["frames"] for e in manifest["episodes"]) > 0


def test_rendered_labels_agree_with_the_images(tiny_dataset):
    root, manifest = tiny_dataset
    frames = DetectorFrames.load(root, "train")
    assert frames.rgb.dtype == np.uint8 and frames.rgb.shape[1:] == (240, 320, 3)
    assert len(frames) == manifest["split"]["train"]["frames"] == len(frames.tables)
    checked = 0
    for i, table in enumerate(frames.tables):
        depth = frames.depth_m(i)
        boxes = table["person_boxes_px"]
        for k, (box, xy) in enumerate(zip(boxes, table["person_xy_robot_m"], strict=True)):
            x0, y0, x1, y1 = box.tolist()
            assert 0 <= x0 < x1 <= 320 and 0 <= y0 < y1 <= 240
            others = np.delete(boxes, k, axis=0)
            alone = not np.any((others[:, 0] < x1) & (others[:, 2] > x0) & (others[:, 1] < y1) & (others[:, 3] > y0))
            # camera 0.34 m ahead of the base; the capsule's near surface ~0.22 m before its axis
            expect_m = float(np.hypot(xy[0] - 0.34, xy[1])) - 0.22
            if alone and (x1 - x0) * (y1 - y0) >= 400 and 1.0 < expect_m < 10.0:
                patch = depth[y0:y1, x0:x1]
                near = float(np.percentile(patch[patch > 0], 2))
                assert abs(near - expect_m) < 0.25, (near, expect_m)
                checked += 1
        for gbox in table["group_boxes_px"]:
            inside = (
                (table["person_boxes_px"][:, 0] >= gbox[0])
                & (table["person_boxes_px"][:, 2] <= gbox[2])
                & (table["person_boxes_px"][:, 1] >= gbox[1])
                & (table["person_boxes_px"][:, 3] <= gbox[3])
            )
            assert inside.sum() >= 2  # a group box encloses at least two member boxes
    assert checked > 0
    item = frames[0]
    assert item["boxes_px"].shape == (item["classes"].size, 4)
    assert item["depth_m"].dtype == np.float32
