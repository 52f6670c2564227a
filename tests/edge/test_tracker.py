"""Tracker: persistent ids, ego-motion removal, birth/coast/delete, group membership; the assignment solver."""

import itertools
import math

import numpy as np
import pytest

from edge.entities import Entity
from edge.perception.assignment import AssignmentError, assign, hungarian
from edge.perception.tracker import GROUP_ID_BASE, Tracker, TrackerConfig, TrackerError
from firmware_bridge.errors import ConfigError

FPS = 15.0


def to_robot(world_xy: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    x, y, yaw = pose
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.asarray(world_xy, dtype=float) - [x, y]
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]], axis=1)


def frame(tracker, t, pose, world_xy, groups=(), noise_m=0.0, rng=None) -> list[Entity]:
    """One update: persons at world_xy (n, 2); groups: lists of person rows, detected at their centroid."""
    world_xy = np.asarray(world_xy, dtype=float).reshape(-1, 2)
    det = to_robot(world_xy, pose)
    if noise_m:
        det = det + rng.normal(0.0, noise_m, det.shape)
    owner = np.full(det.shape[0], -1)
    g_xy = np.zeros((len(groups), 2))
    for g, rows in enumerate(groups):
        owner[list(rows)] = g
        g_xy[g] = det[list(rows)].mean(axis=0)
    return tracker.update(t, pose, det, g_xy, owner)


def by_id(entities):
    return {e.entity_id: e for e in entities}


def test_ids_persist_and_histories_follow_world_motion_while_the_robot_moves_and_turns():
    rng = np.random.default_rng(0)
    start = np.array([[3.0, 1.0], [5.0, -2.0], [2.0, 4.0]])
    vel = np.array([[1.2, 0.0], [0.0, 0.8], [0.0, 0.0]])  # the third stands still
    tracker = Tracker(TrackerConfig())
    seen_ids = []
    for k in range(int(5 * FPS)):
        t = k / FPS
        pose = (0.6 * t, 0.2 * t, 0.5 * t)  # drives and turns: the detections swing in the robot frame
        ents = frame(tracker, t, pose, start + vel * t, noise_m=0.03, rng=rng)
        if k >= 3:
            seen_ids.append(sorted(e.entity_id for e in ents))
    assert all(ids == [0, 1, 2] for ids in seen_ids)  # confirmed on the third frame, never renamed
    for pid, e in by_id(ents).items():
        assert e.kind == "person" and e.dt_s == 0.4 and e.stamp_s == pytest.approx(t)
        assert e.history_m.shape == (8, 2)
        row_t = t - 0.4 * np.arange(7, -1, -1)
        truth = start[pid] + vel[pid] * row_t[:, None]  # odometry frame = world here: no ego motion left
        assert np.max(np.hypot(*(e.history_m - truth).T)) < 0.08
        v_est = (e.history_m[-1] - e.history_m[-4]) / 1.2
        assert np.hypot(*(v_est - vel[pid])) < 0.12


def test_history_only_reaches_back_to_the_tracks_birth():
    tracker = Tracker(TrackerConfig(birth_hits=2))
    for k in range(int(1.0 * FPS) + 1):  # 1 s of track: rows at t, t-0.4, t-0.8
        ents = frame(tracker, k / FPS, (0.0, 0.0, 0.0), [[2.0 + 0.5 * k / FPS, 0.0]])
    (e,) = ents
    assert e.history_m.shape == (3, 2)
    assert np.allclose(e.history_m[:, 0], 2.0 + 0.5 * (1.0 - 0.4 * np.arange(2, -1, -1)), atol=0.03)


def test_crossing_people_keep_their_ids():
    tracker = Tracker()
    rng = np.random.default_rng(1)
    for k in range(int(8 * FPS)):
        t = k / FPS
        a = [-4.0 + 1.2 * t, 0.15]  # A walks +x, B walks +y; they pass 0.3 m apart near t = 3.3 s
        b = [-0.15, -4.0 + 1.2 * t]
        ents = frame(tracker, t, (0.0, 0.0, 0.0), [a, b], noise_m=0.05, rng=rng)
    got = by_id(ents)
    assert sorted(got) == [0, 1]
    assert np.hypot(*(got[0].position_m - a)) < 0.2 and np.hypot(*(got[1].position_m - b)) < 0.2


def test_birth_after_m_hits_and_a_one_frame_clutter_is_never_reported():
    tracker = Tracker(TrackerConfig(birth_hits=3))
    reported = []
    for k in range(6):
        xy = [[3.0, 0.0]] + ([[6.0, 2.0]] if k == 1 else [])  # clutter at frame 1 only
        reported.append(sorted(e.entity_id for e in frame(tracker, k / FPS, (0.0, 0.0, 0.0), xy)))
    assert reported == [[], [], [0], [0], [0], [0]]
    assert tracker.stats.person_births == 2 and tracker.stats.person_deletions == 1


def test_an_unseen_track_is_extrapolated_for_max_coast_s_then_deleted():
    cfg = TrackerConfig(max_coast_s=0.8)
    tracker = Tracker(cfg)
    last = 0
    for k in range(int(3 * FPS)):
        last = k
        frame(tracker, k / FPS, (0.0, 0.0, 0.0), [[2.0 + 1.0 * k / FPS, 1.0]])
    t_lost = last / FPS
    coast = []
    for k in range(last + 1, last + int(1.5 * FPS)):
        t = k / FPS
        ents = tracker.update(t, (0.0, 0.0, 0.0), np.zeros((0, 2)))
        coast.append((t - t_lost, ents))
    for gap_s, ents in coast:
        if gap_s <= 0.8 - 1e-6:
            (e,) = ents  # still reported, at the constant-velocity prediction
            assert e.entity_id == 0
            assert np.hypot(*(e.position_m - [2.0 + 1.0 * (t_lost + gap_s), 1.0])) < 0.1
        elif gap_s > 0.8 + 1e-6:
            assert ents == []
    assert tracker.stats.person_deletions == 1
    back = [frame(tracker, coast[-1][0] + t_lost + (j + 1) / FPS, (0.0, 0.0, 0.0), [[4.0, 1.0]]) for j in range(3)]
    assert [e.entity_id for e in back[-1]] == [1]  # a track that comes back is a new one: ids are never reused


def test_a_hidden_track_coasts_to_max_hidden_s_and_is_reported_to_max_report_coast_s():
    """Seen, then out of every sensor's view (`covered` False): kept for max_hidden_s, reported for the
    first max_report_coast_s of it; a track in view that is missed still goes after max_coast_s."""
    cfg = TrackerConfig(max_coast_s=0.4, max_hidden_s=2.0, max_report_coast_s=1.0, birth_hits=1)
    nobody = lambda xy: np.zeros(len(xy), dtype=bool)  # noqa: E731
    everybody = lambda xy: np.ones(len(xy), dtype=bool)  # noqa: E731
    for covered, gone_s in ((nobody, 2.0), (everybody, 0.4)):
        tracker = Tracker(cfg)
        for k in range(10):
            frame(tracker, k / FPS, (0.0, 0.0, 0.0), [[2.0 + 0.5 * k / FPS, 1.0]])
        t_lost, reported, alive = 9 / FPS, [], []
        for k in range(10, 10 + int(2.5 * FPS)):
            t = k / FPS
            reported.append((t - t_lost, len(tracker.update(t, (0.0, 0.0, 0.0), np.zeros((0, 2)), covered=covered))))
            alive.append((t - t_lost, int(tracker._persons.alive.sum())))
        assert all(n == (gap <= min(1.0, gone_s) + 1e-6) for gap, n in reported)
        assert all(n == (gap <= gone_s + 1e-6) for gap, n in alive)
    # found again while hidden but kept: the same id
    tracker = Tracker(cfg)
    for k in range(10):
        frame(tracker, k / FPS, (0.0, 0.0, 0.0), [[2.0 + 0.5 * k / FPS, 1.0]])
    for k in range(10, 10 + int(1.5 * FPS)):
        tracker.update(k / FPS, (0.0, 0.0, 0.0), np.zeros((0, 2)), covered=nobody)
    t = (10 + int(1.5 * FPS)) / FPS
    (e,) = frame(tracker, t, (0.0, 0.0, 0.0), [[2.0 + 0.5 * t, 1.0]])
    assert e.entity_id == 0


def test_per_detection_noise_widens_the_gate_of_a_rough_detection():
    """The same detection 0.9 m from a settled track: beyond the gate at the tracker's noise, inside it
    when the detection says it is rough (a far camera person); the noise must be positive and one per row."""
    for std, same in ((None, False), (np.array([0.6]), True)):
        tracker = Tracker(TrackerConfig(birth_hits=1, meas_std_m=0.1, accel_std_mps2=0.2))
        for k in range(20):
            frame(tracker, k / FPS, (0.0, 0.0, 0.0), [[3.0, 1.0]])
        ents = tracker.update(20 / FPS, (0.0, 0.0, 0.0), np.array([[3.9, 1.0]]), person_std_m=std)
        assert (sorted(e.entity_id for e in ents) == [0]) is same
    with pytest.raises(TrackerError, match="person_std_m must be \\(1,\\)"):
        tracker.update(30.0, (0.0, 0.0, 0.0), np.array([[3.0, 1.0]]), person_std_m=np.array([0.1, 0.2]))
    with pytest.raises(TrackerError, match="finite and > 0"):
        tracker.update(31.0, (0.0, 0.0, 0.0), np.array([[3.0, 1.0]]), person_std_m=np.array([0.0]))


def test_nonfinite_detections_are_dropped_and_counted():
    tracker = Tracker(TrackerConfig(birth_hits=1))
    det = np.array([[2.0, 0.0], [np.nan, 1.0], [3.0, np.inf]])
    groups = np.array([[np.nan, 0.0]])
    ents = tracker.update(0.0, (0.0, 0.0, 0.0), det, groups, np.array([0, -1, -1]))
    assert [e.entity_id for e in ents] == [0] and ents[0].kind == "person"  # its group was dropped
    assert tracker.stats.nonfinite_dropped == 3



def test_last_person_track_ids_name_the_reported_track_of_every_detection_row():
    tracker = Tracker(TrackerConfig(birth_hits=3))
    assert tracker.last_person_track_ids.shape == (0,)  # before any update
    world = np.array([[3.0, 1.0], [5.0, -2.0]])
    seen = []
    for k in range(3):  # tentative for birth_hits - 1 frames, then the ids of the reported tracks
        frame(tracker, k / FPS, (0.0, 0.0, 0.0), world)
        seen.append(tracker.last_person_track_ids.tolist())
    assert seen == [[-1, -1], [-1, -1], [0, 1]]
    pose = (0.5, 0.0, 0.3)  # rows in another order, a non-finite row, and a clutter detection far away
    det = np.vstack([to_robot(world[::-1], pose), [[np.nan, 0.0]], [[9.0, 9.0]]])
    ents = tracker.update(3 / FPS, pose, det)
    ids = tracker.last_person_track_ids
    assert ids.dtype == np.int64 and ids.tolist() == [1, 0, -1, -1]  # follows the rows; clutter is tentative
    position = {e.entity_id: e.position_m for e in ents}
    assert sorted(position) == [0, 1]
    for row in (0, 1):  # the id named for a row is the reported track at that detection
        assert np.hypot(*(position[int(ids[row])] - world[::-1][row])) < 0.05
    with pytest.raises(ValueError):
        ids[0] = 5  # read-only
    tracker.update(4 / FPS, pose, np.zeros((0, 2)))
    assert tracker.last_person_track_ids.shape == (0,) and ids.tolist() == [1, 0, -1, -1]  # replaced, not edited
    tracker.reset()
    assert tracker.last_person_track_ids.shape == (0,)

def test_bad_input_is_named():
    tracker = Tracker()
    tracker.update(1.0, (0.0, 0.0, 0.0), np.zeros((0, 2)))
    with pytest.raises(TrackerError, match="t_s must increase"):
        tracker.update(1.0, (0.0, 0.0, 0.0), np.zeros((0, 2)))
    with pytest.raises(TrackerError, match="pose must be"):
        tracker.update(2.0, (0.0, 0.0), np.zeros((0, 2)))
    with pytest.raises(TrackerError, match="pose must be"):
        tracker.update(2.0, (0.0, np.nan, 0.0), np.zeros((0, 2)))
    with pytest.raises(TrackerError, match="person_xy_m must be"):
        tracker.update(2.0, (0.0, 0.0, 0.0), np.zeros((3, 3)))
    with pytest.raises(TrackerError, match="person_group values"):
        tracker.update(2.0, (0.0, 0.0, 0.0), np.ones((2, 2)), np.ones((1, 2)), np.array([0, 1]))
    with pytest.raises(TrackerError, match="person_group must be"):
        tracker.update(2.0, (0.0, 0.0, 0.0), np.ones((2, 2)), np.ones((1, 2)), np.array([0]))
    with pytest.raises(TrackerError, match="t_s must be a finite"):
        tracker.update(float("nan"), (0.0, 0.0, 0.0), np.zeros((0, 2)))
    with pytest.raises(ConfigError, match="birth_hits"):
        TrackerConfig(birth_hits=0)
    with pytest.raises(ConfigError, match="unknown key"):
        TrackerConfig.from_dict({"gate": 1.0})


def test_a_group_detection_owns_its_members_and_becomes_one_group_entity():
    tracker = Tracker()
    people = np.array([[3.0, 0.5], [3.2, -0.3], [6.0, 3.0]])
    for k in range(10):
        ents = frame(tracker, k / FPS, (0.0, 0.0, 0.0), people, groups=[[0, 1]])
    kinds = sorted((e.kind, e.entity_id) for e in ents)
    assert kinds == [("group", GROUP_ID_BASE), ("person", 2)]
    g = by_id(ents)[GROUP_ID_BASE]
    assert g.member_count == 2 and np.allclose(g.position_m, people[:2].mean(axis=0), atol=0.02)
    spread = np.hypot(*(people[:2] - people[:2].mean(axis=0)).T).max()
    assert g.radius_m == pytest.approx(spread + 0.25, abs=0.02)
    assert tracker.group_members() == {GROUP_ID_BASE: (0, 1)}


def run_groups(tracker, people, phases, t0=0.0, n_frames=10):
    """Run each phase (list of groups) for n_frames; returns entities and group_members after each phase."""
    out = []
    t = t0
    for groups in phases:
        for _ in range(n_frames):
            ents = frame(tracker, t, (0.0, 0.0, 0.0), people, groups=groups)
            t += 1 / FPS
        out.append((ents, tracker.group_members()))
    return out


def test_split_the_part_with_most_old_members_keeps_the_id_and_person_ids_stay():
    people = np.array([[4.0, -1.0], [4.0, -0.4], [4.0, 0.2], [4.0, 0.8], [4.0, 1.4]])
    tracker = Tracker()
    (_, before), (ents, after) = run_groups(tracker, people, [[[0, 1, 2, 3, 4]], [[0, 1], [2, 3, 4]]])
    assert before == {GROUP_ID_BASE: (0, 1, 2, 3, 4)}
    assert after == {GROUP_ID_BASE: (2, 3, 4), GROUP_ID_BASE + 1: (0, 1)}
    assert sorted(e.member_count for e in ents) == [2, 3] and all(e.kind == "group" for e in ents)


def test_split_in_equal_parts_the_id_goes_to_the_part_with_the_oldest_person():
    people = np.array([[4.0, -1.0], [4.0, -0.4], [4.0, 0.4], [4.0, 1.0]])
    tracker = Tracker()
    # the detections list the part with the younger persons first: the rule must not depend on order
    (_, before), (_, after) = run_groups(tracker, people, [[[0, 1, 2, 3]], [[2, 3], [0, 1]]])
    assert before == {GROUP_ID_BASE: (0, 1, 2, 3)}
    assert after == {GROUP_ID_BASE: (0, 1), GROUP_ID_BASE + 1: (2, 3)}


def test_merge_keeps_the_oldest_groups_id_and_ends_the_other():
    people = np.array([[4.0, 1.2], [4.0, 0.6], [4.2, -0.4], [4.2, -1.0]])
    tracker = Tracker()
    phases = [[[0, 1]], [[0, 1], [2, 3]], [[2, 3, 0, 1]]]  # group B (2, 3) is born after group A
    (_, first), (_, both), (ents, merged) = run_groups(tracker, people, phases)
    assert first == {GROUP_ID_BASE: (0, 1)}
    assert both == {GROUP_ID_BASE: (0, 1), GROUP_ID_BASE + 1: (2, 3)}
    assert merged == {GROUP_ID_BASE: (0, 1, 2, 3)}
    assert [e.entity_id for e in ents] == [GROUP_ID_BASE] and ents[0].member_count == 4
    assert tracker.stats.groups_merged == 1


def test_a_member_who_leaves_becomes_a_person_again():
    people = np.array([[4.0, -0.5], [4.0, 0.1], [4.0, 0.7]])
    tracker = Tracker()
    (_, before), (ents, after) = run_groups(tracker, people, [[[0, 1, 2]], [[0, 1]]])
    assert before == {GROUP_ID_BASE: (0, 1, 2)} and after == {GROUP_ID_BASE: (0, 1)}
    assert sorted((e.kind, e.entity_id) for e in ents) == [("group", GROUP_ID_BASE), ("person", 2)]


def test_a_group_whose_members_are_not_detected_is_reported_from_its_own_track():
    tracker = Tracker(TrackerConfig(unresolved_group_radius_m=0.7))
    for k in range(6):
        ents = tracker.update(k / FPS, (1.0, 0.0, 0.5 * math.pi), np.zeros((0, 2)), np.array([[3.0, 0.0]]))
    (g,) = ents
    assert g.kind == "group" and g.member_count == 2 and g.radius_m == 0.7
    assert np.allclose(g.position_m, [1.0, 3.0], atol=1e-6)  # 3 m ahead of a robot facing +y


def test_a_coasting_group_keeps_its_members():
    people = np.array([[4.0, -0.3], [4.0, 0.3]])
    tracker = Tracker()
    run_groups(tracker, people, [[[0, 1]]])
    for k in range(3):  # the group detector misses three frames; the persons are still seen
        frame(tracker, 1.0 + k / FPS, (0.0, 0.0, 0.0), people)
    assert tracker.group_members() == {GROUP_ID_BASE: (0, 1)}


# ---- assignment ----------------------------------------------------------------------------------------
def brute_force(cost, allowed):
    """(-matched pairs, total cost) of the best partial matching, by enumeration."""
    n, m = cost.shape
    best = (0, 0.0)
    for k in range(1, min(n, m) + 1):
        for rows in itertools.combinations(range(n), k):
            for cols in itertools.permutations(range(m), k):
                if all(allowed[r, c] for r, c in zip(rows, cols, strict=True)):
                    key = (-k, float(sum(cost[r, c] for r, c in zip(rows, cols, strict=True))))
                    best = min(best, key)
    return best


@pytest.mark.parametrize("seed", range(40))
def test_assignment_is_optimal_against_brute_force(seed):
    rng = np.random.default_rng(seed)
    n, m = rng.integers(1, 6, size=2)
    cost = rng.normal(size=(n, m))
    allowed = rng.random((n, m)) < rng.uniform(0.2, 1.0)
    rows, cols = assign(cost, allowed)
    assert len(set(rows.tolist())) == rows.size and len(set(cols.tolist())) == cols.size
    assert np.all(allowed[rows, cols])
    want = brute_force(cost, allowed)
    assert -rows.size == want[0]
    assert cost[rows, cols].sum() == pytest.approx(want[1])


def test_hungarian_dense_square_and_bad_input():
    cost = np.array([[4.0, 1.0, 3.0], [2.0, 0.0, 5.0], [3.0, 2.0, 2.0]])
    rows, cols = hungarian(cost)
    assert rows.tolist() == [0, 1, 2] and cost[rows, cols].sum() == 5.0  # 1 + 2 + 2
    with pytest.raises(AssignmentError, match="rows <= cols"):
        hungarian(np.zeros((3, 2)))
    with pytest.raises(AssignmentError, match="finite"):
        assign(np.array([[np.nan]]), np.array([[True]]))
    with pytest.raises(AssignmentError, match="match cost"):
        assign(np.zeros((2, 2)), np.ones((2, 3), dtype=bool))
    r, c = assign(np.array([[np.inf, 1.0]]), np.array([[False, True]]))  # not-allowed entries may be inf
    assert r.tolist() == [0] and c.tolist() == [1]


@pytest.mark.parametrize("seed", range(30))
def test_warm_started_assignment_is_optimal_and_the_same_as_the_cold_start(seed):
    rng = np.random.default_rng(1000 + seed)
    n, m = rng.integers(1, 6, size=2)
    cost = rng.normal(size=(n, m))  # continuous: the optimum is unique
    allowed = rng.random((n, m)) < rng.uniform(0.3, 1.0)
    rows, cols = assign(cost, allowed, warm_start=True)
    want = brute_force(cost, allowed)
    assert -rows.size == want[0] and cost[rows, cols].sum() == pytest.approx(want[1])
    cold = assign(cost, allowed)
    assert rows.tolist() == cold[0].tolist() and cols.tolist() == cold[1].tolist()


def test_warm_start_on_a_crowd_with_many_conflicts_matches_the_cold_start():
    rng = np.random.default_rng(5)
    tracks = rng.uniform(0.0, 4.0, (40, 2))  # 40 people in 4 x 4 m: most gates overlap
    dets = np.concatenate([tracks[rng.permutation(40)[:35]] + rng.normal(0.0, 0.2, (35, 2)), rng.uniform(0, 4, (3, 2))])
    cost = np.hypot(*(tracks[:, None, :] - dets[None, :, :]).transpose(2, 0, 1))  # (40, 38)
    allowed = cost < 0.8
    warm, cold = assign(cost, allowed, warm_start=True), assign(cost, allowed)
    assert warm[0].tolist() == cold[0].tolist() and warm[1].tolist() == cold[1].tolist()
    assert rows_sum(cost, warm) == pytest.approx(rows_sum(cost, cold))
    dense_warm, dense_cold = hungarian(cost.T, warm_start=True), hungarian(cost.T)
    assert dense_warm[1].tolist() == dense_cold[1].tolist()


def rows_sum(cost, pairs):
    return float(cost[pairs[0], pairs[1]].sum())
