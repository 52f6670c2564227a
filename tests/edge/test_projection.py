"""Box -> robot-frame projection against a ray-cast scene of vertical bodies, built here independently."""

import math

import numpy as np
import pytest

from edge.detector_config import Detections
from edge.projection import GROUP, PERSON, BoxProjector, PinholeCamera, ProjectionConfig, ProjectionError, box_owner
from firmware_bridge.errors import ConfigError

MOUNT_M = (0.34, 0.0, 0.03)
FLOOR_Z_M = -0.30  # base frame: the base stands 0.30 m above the floor
BODY_R_M = 0.25
BODY_H_M = 1.70
MAX_RANGE_M = 12.0


def camera(pitch_down_deg: float = 0.0) -> PinholeCamera:
    return PinholeCamera.from_fov(320, 240, 58.0, mount_m=MOUNT_M, pitch_down_deg=pitch_down_deg)


def render(cam: PinholeCamera, bodies_xy: list[tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Ray depth (H, W) and the index of the body each pixel sees (-1: floor or nothing)."""
    cols = (np.arange(cam.width_px) + 0.5 - cam.cx_px) / cam.f_px
    rows = (np.arange(cam.height_px) + 0.5 - cam.cy_px) / cam.f_px
    # camera frame: x forward, y left, z up; pixel ray (1, -u, -v), then the pitch rotates about +y
    d_cam = np.stack(np.broadcast_arrays(np.ones((1, 1)), -cols[None, :], -rows[:, None]), axis=-1)  # (H, W, 3)
    p = math.radians(pitch_down_deg_of(cam))
    rot = np.array([[math.cos(p), 0.0, math.sin(p)], [0.0, 1.0, 0.0], [-math.sin(p), 0.0, math.cos(p)]])
    d = d_cam @ rot.T
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = np.array(MOUNT_M)
    best = np.full(d.shape[:2], np.inf)
    who = np.full(d.shape[:2], -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = np.where(d[..., 2] < 0, (FLOOR_Z_M - o[2]) / d[..., 2], np.inf)
    best = np.minimum(best, t_floor)
    for k, (bx, by) in enumerate(bodies_xy):
        ox, oy = o[0] - bx, o[1] - by
        a = d[..., 0] ** 2 + d[..., 1] ** 2
        b = 2 * (d[..., 0] * ox + d[..., 1] * oy)
        c = ox * ox + oy * oy - BODY_R_M**2
        disc = b * b - 4 * a * c
        with np.errstate(invalid="ignore"):
            t = (-b - np.sqrt(disc)) / (2 * a)
        z = o[2] + t * d[..., 2]
        hit = (disc >= 0) & (t > 0) & (z >= FLOOR_Z_M) & (z <= FLOOR_Z_M + BODY_H_M) & (t < best)
        best = np.where(hit, t, best)
        who = np.where(hit, k, who)
    depth = np.where(best < MAX_RANGE_M, best, 0.0).astype(np.float32)
    return depth, who


def pitch_down_deg_of(cam: PinholeCamera) -> float:
    return math.degrees(cam.pitch_down_rad)


def box_of(who: np.ndarray, ks) -> list[int]:
    rows, cols = np.nonzero(np.isin(who, ks))
    return [int(cols.min()), int(rows.min()), int(cols.max()) + 1, int(rows.max()) + 1]


def test_intrinsics_from_fov_are_the_mujoco_pinhole():
    cam = camera()
    assert cam.f_px == pytest.approx(120.0 / math.tan(math.radians(29.0)))
    assert (cam.cx_px, cam.cy_px) == (160.0, 120.0)
    with pytest.raises(ConfigError, match="fovy_deg"):
        PinholeCamera.from_fov(320, 240, 0.0)
    with pytest.raises(ConfigError, match="mount_m"):
        PinholeCamera(320, 240, 200.0, 160.0, 120.0, mount_m=(0.0, 0.0))


@pytest.mark.parametrize("pitch_deg", [0.0, 12.0])
@pytest.mark.parametrize("xy", [(2.0, 0.0), (4.0, 1.6), (6.5, -2.5), (7.8, 0.4)])
def test_a_person_projects_to_its_centre_in_the_base_frame(xy, pitch_deg):
    cam = camera(pitch_deg)
    depth, who = render(cam, [xy])
    out = BoxProjector(cam).project(np.array([box_of(who, [0])]), np.array([PERSON]), depth)
    assert out.n_no_depth == 0 and out.box_index.tolist() == [0]
    err = np.hypot(*(out.positions_m[0] - np.array(xy)))
    assert err < 0.06, f"position {out.positions_m[0]} vs truth {xy}"
    rel = np.array(xy) - np.array(MOUNT_M[:2])
    assert out.range_m[0] == pytest.approx(np.hypot(*rel), abs=0.06)
    assert np.sign(out.bearing_rad[0]) == np.sign(xy[1]) or xy[1] == 0.0  # left of the axis is +y


def test_without_the_surface_offset_the_range_is_the_front_of_the_body():
    cam = camera()
    depth, who = render(cam, [(5.0, 0.0)])
    cfg = ProjectionConfig(surface_to_centre_m=0.0)
    out = BoxProjector(cam, cfg).project(np.array([box_of(who, [0])]), np.array([PERSON]), depth)
    assert out.range_m[0] == pytest.approx(5.0 - MOUNT_M[0] - BODY_R_M, abs=0.03)


def test_ray_depth_is_not_mistaken_for_planar_depth():
    """A body near the image edge: the raw ray depth is longer than its forward distance."""
    cam = camera()
    depth, who = render(cam, [(3.0, 1.5)])
    box = box_of(who, [0])
    assert 0 < box[0] < 60  # well off-axis, not clipped by the image edge
    out = BoxProjector(cam).project(np.array([box]), np.array([PERSON]), depth)
    assert np.hypot(*(out.positions_m[0] - [3.0, 1.5])) < 0.06
    planar = depth.copy()  # the same scene reported as planar z: projecting it as ray depth must be off
    u = (np.arange(320) + 0.5 - cam.cx_px) / cam.f_px
    v = (np.arange(240) + 0.5 - cam.cy_px) / cam.f_px
    planar /= np.sqrt(1 + u[None, :] ** 2 + v[:, None] ** 2).astype(np.float32)
    wrong = BoxProjector(cam).project(np.array([box]), np.array([PERSON]), planar)
    assert np.hypot(*(wrong.positions_m[0] - [3.0, 1.5])) > 0.3


def test_missing_returns_are_ignored_and_a_box_without_depth_is_dropped_and_counted():
    cam = camera()
    depth, who = render(cam, [(4.0, 0.5), (5.0, -1.5)])
    boxes = np.array([box_of(who, [0]), box_of(who, [1]), [400, 10, 420, 40]])
    x0, y0, x1, y1 = boxes[0]
    depth[y0:y1:2, x0:x1] = np.nan  # every other row of the first box: no value
    depth[y0 + 1 : y1 : 4, x0:x1] = np.inf
    x0, y0, x1, y1 = boxes[1]
    depth[y0:y1, x0:x1] = 0.0  # the second box: no return at all
    out = BoxProjector(cam).project(boxes, np.array([PERSON, PERSON, PERSON]), depth)
    assert out.n_no_depth == 2  # the blanked box and the one outside the image
    assert out.box_index.tolist() == [0]
    assert np.all(np.isfinite(out.positions_m))
    assert np.hypot(*(out.positions_m[0] - [4.0, 0.5])) < 0.06


def test_a_background_body_inside_a_loose_box_does_not_pull_the_range():
    cam = camera()
    depth, who = render(cam, [(3.0, 0.0), (9.0, 1.06)])
    x0, y0, x1, y1 = box_of(who, [0])
    w = x1 - x0
    box = [x0 - w, y0, x1 + w, y1]  # a detector box three times too wide
    r0, r1 = y0 + (y1 - y0) // 4, y1 - (y1 - y0) // 4
    centre = who[r0:r1, x0 - w // 4 : x1 + w // 4]  # about the central half the projection uses
    assert np.count_nonzero(centre == 1) > 20  # the far body shows there
    out = BoxProjector(cam).project(np.array([box]), np.array([PERSON]), depth)
    assert np.hypot(*(out.positions_m[0] - [3.0, 0.0])) < 0.06


@pytest.mark.parametrize(
    "members",
    [[(3.0, 0.6), (3.2, -0.5)], [(5.0, 1.0), (6.0, 0.2), (5.5, -0.8)], [(4.0, -1.0), (5.6, -1.6)]],
)
def test_a_group_box_projects_near_its_members_centroid(members):
    cam = camera()
    depth, who = render(cam, members + [(11.0, -0.3)])  # plus someone far behind, seen between them
    box = box_of(who, list(range(len(members))))
    visible = [k for k in range(len(members)) if np.count_nonzero(who == k) >= 12]
    truth = np.mean([members[k] for k in visible], axis=0)
    out = BoxProjector(cam).project(np.array([box]), np.array([GROUP]), depth)
    assert out.classes.tolist() == [GROUP]
    assert np.hypot(*(out.positions_m[0] - truth)) < 0.2, f"{out.positions_m[0]} vs centroid {truth}"


def test_detections_go_through_unchanged_and_empty_input_gives_empty_output():
    cam = camera()
    depth, who = render(cam, [(4.0, 0.5)])
    det = Detections(np.array([box_of(who, [0])], np.float32), np.array([0.9], np.float32), np.array([PERSON]))
    proj = BoxProjector(cam)
    assert np.allclose(proj.project_detections(det, depth).positions_m, [[4.0, 0.5]], atol=0.06)
    out = proj.project_detections(Detections.empty(), depth)
    assert out.positions_m.shape == (0, 2) and out.n_no_depth == 0


def test_bad_input_is_named():
    cam = camera()
    proj = BoxProjector(cam)
    depth = np.ones((240, 320), np.float32)
    ok = np.array([[10, 10, 20, 20]])
    with pytest.raises(ProjectionError, match="depth_m must be"):
        proj.project(ok, np.array([PERSON]), np.ones((120, 160), np.float32))
    with pytest.raises(ProjectionError, match="floating-point"):
        proj.project(ok, np.array([PERSON]), np.ones((240, 320), np.uint16))
    with pytest.raises(ProjectionError, match="boxes_px must be"):
        proj.project(np.zeros((1, 3)), np.array([PERSON]), depth)
    with pytest.raises(ProjectionError, match="classes must index"):
        proj.project(ok, np.array([5]), depth)
    with pytest.raises(ProjectionError, match="inverted"):
        proj.project(np.array([[20, 10, 10, 20]]), np.array([PERSON]), depth)
    with pytest.raises(ProjectionError, match="finite"):
        proj.project(np.array([[np.nan, 10, 10, 20]]), np.array([PERSON]), depth)
    with pytest.raises(ConfigError, match="central_width_frac"):
        ProjectionConfig(central_width_frac=1.5)


def test_an_occluder_covering_a_small_part_of_the_box_does_not_pull_the_range():
    cam = camera()
    _, alone = render(cam, [(5.0, 0.0)])
    box = box_of(alone, [0])  # the whole body's box, as a detector would draw it
    depth, who = render(cam, [(5.0, 0.0), (3.0, 0.3)])  # someone nearer cuts into its left side
    x0, y0, x1, y1 = box
    w = x1 - x0
    central = who[y0 + (y1 - y0) // 4 : y1 - (y1 - y0) // 4, x0 + w // 4 : x1 - w // 4]
    share = np.count_nonzero(central == 1) / central.size
    assert 0.05 < share < 0.3, share
    out = BoxProjector(cam).project(np.array([box]), np.array([PERSON]), depth)
    assert np.hypot(*(out.positions_m[0] - [5.0, 0.0])) < 0.08
    nearest = BoxProjector(cam, ProjectionConfig(min_layer_share=0.01)).project(
        np.array([box]), np.array([PERSON]), depth
    )
    assert nearest.range_m[0] < out.range_m[0] - 1.0  # taking the nearest layer would range the occluder


def test_box_owner_gives_each_person_the_smallest_group_box_holding_its_centre():
    persons = np.array([[10, 10, 20, 40], [50, 10, 60, 40], [200, 10, 210, 40]])
    groups = np.array([[0, 0, 100, 60], [45, 5, 70, 50]])
    assert box_owner(persons, groups).tolist() == [0, 1, -1]
    assert box_owner(persons, np.zeros((0, 4))).tolist() == [-1, -1, -1]
    assert box_owner(np.zeros((0, 4)), groups).tolist() == []
