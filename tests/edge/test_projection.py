"""Box -> robot-frame projection against a ray-cast scene of vertical bodies, built here independently."""

import math

import numpy as np
import pytest

from edge.perception.detector_config import Detections
from edge.perception.projection import (
    GROUP,
    PERSON,
    BoxProjector,
    PinholeCamera,
    ProjectionConfig,
    ProjectionError,
    box_owner,
)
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


# ---- the batched path against a plain per-box reference ---------------------------------------------------
def reference_project(cam: PinholeCamera, cfg: ProjectionConfig, boxes, classes, depth):
    """The module docstring's rules written box by box: {box row: (range_m, bearing_rad)}."""
    cp, sp = math.cos(cam.pitch_down_rad), math.sin(cam.pitch_down_rad)
    horizon = math.ceil(cam.cy_px - cam.f_px * math.tan(cam.pitch_down_rad) - 0.5)

    def ray(col: float, row: int) -> tuple[float, float]:  # (u, v) of a column edge position and a row
        return (col - cam.cx_px) / cam.f_px, (row + 0.5 - cam.cy_px) / cam.f_px

    def forward(row: int, col: int) -> float:  # horizontal forward metres per metre of ray depth
        u, v = ray(col + 0.5, row)
        return (cp - v * sp) / math.sqrt(1.0 + u * u + v * v)

    out = {}
    for i, (box, cls) in enumerate(zip(np.rint(boxes).astype(int).tolist(), classes.tolist(), strict=True)):
        x0, x1 = (min(max(b, 0), cam.width_px) for b in box[0::2])
        y0, y1 = (min(max(b, 0), cam.height_px) for b in box[1::2])
        if x1 <= x0 or y1 <= y0:
            continue
        trim = int(cfg.trim_rows_frac * (y1 - y0))
        r0, r1 = y0 + trim, max(y1 - trim, y0 + trim + 1)
        if cfg.above_horizon_only and horizon - r0 >= 2:
            r1 = min(r1, horizon)
        if cls == PERSON:
            margin = int(0.5 * (1.0 - cfg.central_width_frac) * (x1 - x0))
            c0, c1 = x0 + margin, max(x1 - margin, x0 + margin + 1)
        else:
            c0, c1 = x0, x1
        returns = [  # (forward metres, row, col) of every valid return in the window
            (float(depth[r, c]) * forward(r, c), r, c)
            for r in range(r0, r1)
            for c in range(c0, c1)
            if depth[r, c] > 0 and math.isfinite(depth[r, c])
        ]
        if len(returns) < cfg.min_valid_pixels:
            continue
        if cls == PERSON:
            returns.sort()
            layers = [[returns[0]]]
            for prev, cur in zip(returns, returns[1:], strict=False):
                if cur[0] - prev[0] > cfg.cluster_gap_m:
                    layers.append([])
                layers[-1].append(cur)
            shares = [len(layer) / len(returns) for layer in layers]
            big = [k for k, share in enumerate(shares) if share >= cfg.min_layer_share]
            layer = layers[big[0] if big else shares.index(max(shares))]
            n = len(layer)
            fwd = 0.5 * (layer[(n - 1) // 2][0] + layer[n // 2][0])
            mean_row = sum(r - r0 for _, r, _ in layer) / n
            v = ray(0.0, r0 + int(mean_row + 0.5))[1] if sp else 0.0
            bearing = math.atan2(-ray(0.5 * (x0 + x1), 0)[0], cp - v * sp)
            out[i] = (fwd / math.cos(bearing) + cfg.surface_to_centre_m, bearing)
            continue
        cols = []  # (col, its low percentile) of columns with two returns or more
        for c in range(c0, c1):
            mine = sorted(f for f, _, cc in returns if cc == c)
            if len(mine) >= 2:
                cols.append((c, mine[int(math.floor(0.01 * cfg.group_column_percentile * (len(mine) - 1)))]))
        blobs = []
        for c, f in cols:
            if blobs and c - blobs[-1][-1][0] == 1 and abs(f - blobs[-1][-1][1]) <= cfg.blob_jump_m:
                blobs[-1].append((c, f))
            else:
                blobs.append([(c, f)])
        v = ray(0.0, (r0 + r1) // 2)[1]
        pts = []
        for blob in blobs:
            if len(blob) >= cfg.min_blob_columns:
                bearing = math.atan2(-ray(0.5 * (blob[0][0] + blob[-1][0] + 1), 0)[0], cp - v * sp)
                fwd = sum(f for _, f in blob) / len(blob)
                pts.append((fwd / math.cos(bearing) + cfg.surface_to_centre_m, bearing))
        if not pts:
            continue
        lo = min(pts[0][0], pts[-1][0]) - cfg.group_depth_margin_m
        hi = max(pts[0][0], pts[-1][0]) + cfg.group_depth_margin_m
        pts = [(r, b) for r, b in pts if lo <= r <= hi]
        x = sum(r * math.cos(b) for r, b in pts) / len(pts)
        y = sum(r * math.sin(b) for r, b in pts) / len(pts)
        out[i] = (math.hypot(x, y), math.atan2(y, x))
    return out


def random_scene(rng, cam: PinholeCamera, n_boxes: int):
    """Blocky depth layers with noise, holes, NaN, inf and negative values; boxes of both classes."""
    h, w = cam.height_px, cam.width_px
    depth = rng.choice([1.0, 2.2, 3.5, 6.0, 9.0], size=(h, w)) + rng.normal(0.0, 0.1, (h, w))
    for _ in range(20):
        x, y = rng.integers(0, w), rng.integers(0, h)
        depth[y : y + rng.integers(2, 80), x : x + rng.integers(2, 60)] = rng.uniform(0.5, 10.0)
    depth[rng.random((h, w)) < 0.3] = 0.0
    depth[rng.random((h, w)) < 0.02] = np.nan
    depth[rng.random((h, w)) < 0.01] = np.inf
    depth[rng.random((h, w)) < 0.01] = -1.0
    x0, y0 = rng.uniform(-20, w, n_boxes), rng.uniform(-20, h, n_boxes)
    boxes = np.stack([x0, y0, x0 + rng.uniform(0, 90, n_boxes), y0 + rng.uniform(0, 120, n_boxes)], axis=1)
    return depth.astype(np.float32), boxes, rng.integers(0, 2, n_boxes)


@pytest.mark.parametrize("seed", range(6))
def test_batched_projection_matches_a_per_box_reference_on_random_scenes(seed):
    rng = np.random.default_rng(seed)
    cam = camera([0.0, 10.0, -6.0][seed % 3])
    cfg = ProjectionConfig() if seed < 3 else ProjectionConfig(min_layer_share=0.3, min_blob_columns=3)
    depth, boxes, classes = random_scene(rng, cam, 40)
    if seed == 5:  # returns beyond 65 km: those boxes take the per-box sort, the others the batched one
        depth[::7, ::5] = 1e6
    out = BoxProjector(cam, cfg).project(boxes, classes, depth)
    want = reference_project(cam, cfg, boxes, classes, depth)
    assert out.box_index.tolist() == sorted(want)
    assert out.n_no_depth == len(boxes) - len(want)
    got_r, got_b = out.range_m, out.bearing_rad
    want_r, want_b = (np.array([want[i][k] for i in sorted(want)]) for k in (0, 1))
    np.testing.assert_allclose(got_r, want_r, rtol=0.0, atol=1e-9)
    np.testing.assert_allclose(got_b, want_b, rtol=0.0, atol=1e-12)
    assert out.classes.tolist() == classes[out.box_index].tolist()


def test_more_person_boxes_than_one_sort_holds_and_one_projector_over_many_frames():
    rng = np.random.default_rng(7)
    cam = camera()
    proj = BoxProjector(cam)
    for n_boxes in (150, 3, 0, 90):  # 64 boxes per integer sort; buffers grow and are reused
        depth, boxes, _ = random_scene(rng, cam, n_boxes)
        classes = np.full(n_boxes, PERSON)
        out = proj.project(boxes, classes, depth)
        want = reference_project(cam, ProjectionConfig(), boxes, classes, depth)
        assert out.box_index.tolist() == sorted(want)
        np.testing.assert_allclose(out.range_m, [want[i][0] for i in sorted(want)], rtol=0.0, atol=1e-9)
