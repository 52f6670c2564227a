"""Recorded RGB-D and LiDAR sequences: writer -> reader round trip, and one clear ReplayError per defect."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scan_cast import BEAMS, ELEV

from edge.perception.scan import LaserScan
from edge.replay.recording import SCANS_FILE, ReplayError, ReplayReader, ReplayWriter
from edge.runtime.pipeline import Frame

H, W = 24, 32


def make_frame(k: int, rng: np.random.Generator, with_images: bool = True) -> Frame:
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8) if with_images else None
    depth = rng.uniform(0.0, 12.0, (H, W)).astype(np.float32) if with_images else None
    if depth is not None:
        depth[0, :4] = 0.0  # no return
    xy = np.array([[1.0 + 0.1 * k, 2.0], [3.0, -1.0 - 0.05 * k]])
    return Frame(0.5 + k / 15.0, 0.1 * k, 0.0, 0.01 * k, 0.3, rgb, depth, xy, np.array([4, 9]), np.array([2, -1]))


def write(root, n=5, depth="png16", images=True, seed=0):
    rng = np.random.default_rng(seed)
    frames = [make_frame(k, rng, images) for k in range(n)]
    with ReplayWriter(root, W, H, fps=15.0, depth=depth, goal_m=(8.0, 1.0), source="test") as w:
        for f in frames:
            w.write(f)
    return frames


@pytest.mark.parametrize("depth", ["png16", "npy"])
def test_round_trip(tmp_path, depth):
    frames = write(tmp_path, depth=depth)
    r = ReplayReader(tmp_path)
    assert len(r) == 5 and r.has_people and r.goal_m == (8.0, 1.0)
    assert r.duration_s == pytest.approx(4 / 15.0)
    for k, f in enumerate(frames):
        g = r.frame(k)
        assert (g.t_s, g.x_m, g.y_m, g.yaw_rad, g.speed_mps) == (f.t_s, f.x_m, f.y_m, f.yaw_rad, f.speed_mps)
        np.testing.assert_array_equal(g.rgb, f.rgb)
        tol = 0.0005 if depth == "png16" else 0.0
        np.testing.assert_allclose(g.depth_m, f.depth_m, atol=tol + 1e-7)
        assert g.depth_m[0, 0] == 0.0
        np.testing.assert_array_equal(g.truth_ids, [4, 9])
        np.testing.assert_array_equal(g.truth_labels, [2, -1])
        np.testing.assert_allclose(g.truth_xy_m, f.truth_xy_m)
    assert r.frame(2, load_images=False).rgb is None


def test_index_at_is_the_newest_frame_already_captured(tmp_path):
    write(tmp_path, images=False)
    r = ReplayReader(tmp_path)
    assert r.index_at(-0.01) == -1
    assert r.index_at(0.0) == 0
    assert r.index_at(1.5 / 15.0) == 1
    assert r.index_at(2 / 15.0) == 2
    assert r.index_at(100.0) == 4
    # jittered stamps (0, .034, .068, .100, ...) played at 30 fps: with half a frame of tolerance every
    # tick gets its own frame, without it a third of them repeat the previous one
    times = np.array([0.0, 0.034, 0.068, 0.100, 0.134, 0.168, 0.200])
    r.times_s = times
    assert [r.index_at(k / 30.0, 0.5 / 30.0) for k in range(7)] == [0, 1, 2, 3, 4, 5, 6]
    assert [r.index_at(k / 30.0) for k in range(7)] == [0, 0, 1, 3, 3, 4, 6]


def _edit_csv(path, line_no, new_line):
    lines = path.read_text().splitlines()
    lines[line_no] = new_line
    path.write_text("\n".join(lines) + "\n")


def test_errors_name_the_file_and_the_problem(tmp_path):
    with pytest.raises(ReplayError, match="not a directory"):
        ReplayReader(tmp_path / "nope")
    write(tmp_path)
    index = tmp_path / "index.json"
    meta = json.loads(index.read_text())

    index.write_text(json.dumps({**meta, "version": 3}))
    with pytest.raises(ReplayError, match=r"index\.json: version 3 is not supported"):
        ReplayReader(tmp_path)
    index.write_text(json.dumps({**meta, "colour": "yes"}))
    with pytest.raises(ReplayError, match="unknown key"):
        ReplayReader(tmp_path)
    index.write_text("{not json")
    with pytest.raises(ReplayError, match="not readable JSON"):
        ReplayReader(tmp_path)
    index.write_text(json.dumps(meta))

    frames_csv = tmp_path / "frames.csv"
    good = frames_csv.read_text()
    row2 = good.splitlines()[3].split(",")
    row2[1] = "0.0"  # time goes backwards
    _edit_csv(frames_csv, 3, ",".join(row2))
    with pytest.raises(ReplayError, match=r"frames\.csv line 4: t_s 0\.0 does not increase"):
        ReplayReader(tmp_path)
    frames_csv.write_text(good)

    (tmp_path / "rgb" / "000003.png").unlink()
    with pytest.raises(ReplayError, match=r"rgb file .*000003\.png is missing"):
        ReplayReader(tmp_path)
    frames_csv.write_text(good.replace("rgb/000003.png", ""))

    (tmp_path / "depth" / "000001.png").write_bytes(b"not a png")
    r = ReplayReader(tmp_path)
    with pytest.raises(ReplayError, match=r"000001\.png: not a PNG file"):
        r.frame(1)
    good_png = (tmp_path / "depth" / "000002.png").read_bytes()
    bad = bytearray(good_png)
    bad[33:37] = (0xCA000000).to_bytes(4, "big")  # the chunk after IHDR claims 3.4 GB
    (tmp_path / "depth" / "000001.png").write_bytes(bytes(bad))
    with pytest.raises(ReplayError, match=r"000001\.png: PNG chunk .* runs past the end"):
        r.frame(1)
    (tmp_path / "depth" / "000001.png").write_bytes(good_png[: len(good_png) // 2])
    with pytest.raises(ReplayError, match=r"000001\.png: PNG (chunk|is truncated)"):
        r.frame(1)
    with pytest.raises(ReplayError, match="out of range"):
        r.frame(99)

    people = tmp_path / "people.csv"
    people.write_text("frame,id,label,x_m,y_m\n0,1,-1,nan,0\n")
    with pytest.raises(ReplayError, match=r"people\.csv line 2: positions must be finite"):
        ReplayReader(tmp_path)
    people.write_text("frame,id,label,x_m,y_m\n0,1,-1,0,0\n0,1,-1,1,1\n")
    with pytest.raises(ReplayError, match="lists a person id twice"):
        ReplayReader(tmp_path)
    frames_csv.write_text("index,t,x\n")
    with pytest.raises(ReplayError, match="header must be"):
        ReplayReader(tmp_path)


def test_writer_refuses_bad_frames(tmp_path):
    w = ReplayWriter(tmp_path, W, H, fps=10.0)
    rng = np.random.default_rng(1)
    w.write(make_frame(3, rng))
    with pytest.raises(ReplayError, match="does not increase"):
        w.write(make_frame(3, rng))
    bad = Frame(9.0, 0, 0, 0, 0, np.zeros((H, W), np.uint8))
    with pytest.raises(ReplayError, match="rgb must be uint8"):
        w.write(bad)
    w.close()
    with pytest.raises(ReplayError, match="depth must be one of"):
        ReplayWriter(tmp_path / "x", W, H, fps=10.0, depth="jpeg")


# ---------------------------------------------------------------- LiDAR sweeps



def sweep(stamp_s: float, rng: np.random.Generator) -> LaserScan:
    """A sweep with every kind of REP 117 value: returns, no return, blind zone, dropouts."""
    r = rng.uniform(0.3, 25.0, (len(ELEV), BEAMS))
    r[:, :20] = np.inf
    r[0, 20:23] = -np.inf
    r[1, 30:33] = np.nan
    return LaserScan(stamp_s, -np.pi, 2 * np.pi / BEAMS, 0.05, 30.0, ELEV.copy(), r.astype(np.float32),
                     mount_m=(0.28, 0.0, 0.1))


def write_with_scans(root, n=10, every=3, seed=0):
    """Frames 1/15 s apart carrying a new sweep every `every` frames (the LiDAR slower than the camera), the
    same sweep on the frames between: as a sim episode hands them on."""
    rng = np.random.default_rng(seed)
    frames, scans, scan = [], [], None
    for k in range(n):
        f = make_frame(k, rng)
        if k % every == 0:
            scan = sweep(f.t_s - 0.01, rng)
            scans.append(scan)
        frames.append(Frame(**{**f.__dict__, "scan": scan}))
    with ReplayWriter(root, W, H, fps=15.0, goal_m=(8.0, 1.0), source="test") as w:
        for f in frames:
            w.write(f)
    return frames, scans


def test_round_trip_with_lidar_sweeps(tmp_path):
    frames, scans = write_with_scans(tmp_path)
    r = ReplayReader(tmp_path)
    assert r.has_scans and len(r.scans) == len(scans) == 4 and r.meta["version"] == 2
    assert r.meta["lidar"] == {"beams": BEAMS, "elevations_rad": ELEV.tolist(), "mount_m": [0.28, 0.0, 0.1],
                               "frame_id": "lidar"}
    for k, f in enumerate(frames):
        g = r.frame(k, load_images=False).scan
        assert g is r.scans[k // 3]  # the frames between sweeps carry the last one
        for name in ("stamp_s", "angle_min_rad", "angle_increment_rad", "range_min_m", "range_max_m", "mount_m",
                     "frame_id"):
            assert getattr(g, name) == getattr(f.scan, name), name
        np.testing.assert_array_equal(g.elevations_rad, f.scan.elevations_rad)
        assert g.ranges_m.dtype == np.float32 and g.ranges_m.tobytes() == f.scan.ranges_m.tobytes()  # inf, NaN too
    assert [r.sweep_at(k) for k in (-1, 0, 2, 3, 9)] == [-1, 0, 0, 1, 3]


def test_sequences_without_lidar_still_load(tmp_path):
    write(tmp_path)  # version 2, no sweeps
    r = ReplayReader(tmp_path)
    assert not r.has_scans and r.frame(0).scan is None and r.meta["lidar"] is None
    index = tmp_path / "index.json"
    meta = json.loads(index.read_text())
    del meta["lidar"]
    index.write_text(json.dumps({**meta, "version": 1}))  # as version 1 wrote them
    r = ReplayReader(tmp_path)
    assert len(r) == 5 and not r.has_scans and r.frame(4).scan is None


def test_bad_sweeps_are_refused_by_file_and_line(tmp_path):
    write_with_scans(tmp_path)
    scans_csv, data = tmp_path / "scans.csv", tmp_path / SCANS_FILE
    good_csv, good_data = scans_csv.read_text(), data.read_bytes()
    data.write_bytes(good_data[:-4])
    with pytest.raises(ReplayError, match=r"scans\.f32: \d+ bytes, but scans\.csv lists 4 sweeps of 4 x 540"):
        ReplayReader(tmp_path)
    data.write_bytes(good_data)
    _edit_csv(scans_csv, 2, good_csv.splitlines()[2].replace(",3,", ",0,", 1))  # sweep 1 first carried by frame 0
    with pytest.raises(ReplayError, match=r"scans\.csv line 3: frame and stamp_s must increase"):
        ReplayReader(tmp_path)
    scans_csv.write_text(good_csv)
    row = good_csv.splitlines()[1].split(",")
    row[2] = "5.0"  # stamped after the frame that carried it
    _edit_csv(scans_csv, 1, ",".join(row))
    with pytest.raises(ReplayError, match=r"scans\.csv line 2: stamped 5\.0 s, after frame 0"):
        ReplayReader(tmp_path)
    scans_csv.write_text(good_csv)
    row = good_csv.splitlines()[1].split(",")
    row[4] = "-0.1"  # a negative angle increment: LaserScan's own check
    _edit_csv(scans_csv, 1, ",".join(row))
    with pytest.raises(ReplayError, match=r"scans\.f32: sweep 0: LaserScan\.angle_increment_rad must be > 0"):
        ReplayReader(tmp_path)
    scans_csv.write_text(good_csv)
    bad = np.frombuffer(good_data, dtype="<f4").copy()
    bad[100] = -1.0
    data.write_bytes(bad.tobytes())
    with pytest.raises(ReplayError, match=r"sweep 0: LaserScan\.ranges_m has a negative range"):
        ReplayReader(tmp_path)
    data.unlink()
    with pytest.raises(ReplayError, match=r"scans\.f32: missing"):
        ReplayReader(tmp_path)
    data.write_bytes(good_data)
    index = tmp_path / "index.json"
    meta = json.loads(index.read_text())
    index.write_text(json.dumps({**meta, "lidar": {**meta["lidar"], "beams": 0}}))
    with pytest.raises(ReplayError, match=r"lidar\.beams must be an int"):
        ReplayReader(tmp_path)
    index.write_text(json.dumps({**meta, "lidar": None}))
    with pytest.raises(ReplayError, match="scans are present but index.json has no lidar"):
        ReplayReader(tmp_path)


def test_writer_refuses_sweeps_that_go_back_or_change_sensor(tmp_path):
    rng = np.random.default_rng(2)
    w = ReplayWriter(tmp_path, W, H, fps=15.0)
    w.write(Frame(**{**make_frame(0, rng).__dict__, "scan": sweep(0.4, rng)}))
    with pytest.raises(ReplayError, match="scan stamp 0.3 goes back"):
        w.write(Frame(**{**make_frame(1, rng).__dict__, "scan": sweep(0.3, rng)}))
    with pytest.raises(ReplayError, match="after the frame"):
        w.write(Frame(**{**make_frame(1, rng).__dict__, "scan": sweep(9.0, rng)}))
    other = sweep(0.5, rng)
    other = LaserScan(0.5, other.angle_min_rad, other.angle_increment_rad, 0.05, 30.0, ELEV.copy(),
                      other.ranges_m.copy(), mount_m=(0.0, 0.0, 0.5))
    with pytest.raises(ReplayError, match="differ from the first sweep's"):
        w.write(Frame(**{**make_frame(1, rng).__dict__, "scan": other}))
    w.close()
    assert w.n == 1 and w.n_scans == 1  # nothing of a refused frame was written
    assert len(ReplayReader(tmp_path).scans) == 1


def test_edge_run_replays_on_the_senses_a_recording_has(tmp_path):
    """edge-run --replay without --perception: camera + LiDAR for a recording with both, the camera alone
    without sweeps; ground truth (an oracle) only when the recording carries no sensor data at all."""
    import argparse

    from edge.runtime.cli import _open_replay
    from edge.runtime.errors import StartupError

    both, camera, people = tmp_path / "both", tmp_path / "camera", tmp_path / "people"
    write_with_scans(both)
    write(camera)
    write(people, images=False)
    for root, expected in ((both, "sensors"), (camera, "detector"), (people, "truth")):
        args = argparse.Namespace(replay=root, perception=None)
        _open_replay(args)
        assert args.perception == expected, root.name
    args = argparse.Namespace(replay=camera, perception="lidar")  # asked for, not there: named, not swapped
    with pytest.raises(StartupError, match="no LiDAR sweeps"):
        _open_replay(args)
