"""`edge-run` end to end in subprocesses: SIGTERM leaves a complete run folder, no torch/mujoco without
--sim, bad model files are refused, and a short --sim run reports the episode."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from edge.paths import model_path
from edge.replay.recording import ReplayWriter
from edge.runtime.pipeline import Frame
from edge.runtime.run_folder import CAN_LOG
from firmware_bridge.protocol.messages import EStop
from firmware_bridge.protocol.spec import BY_TYPE

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MUJOCO_GL": "egl", "PYTHONPATH": str(ROOT)}
ESTOP_ID = BY_TYPE[EStop].can_id


def crowd_replay(root: Path, seconds: float = 20.0, fps: float = 30.0) -> Path:
    """People walking past a robot standing at the origin (no images: ground-truth perception)."""
    n = int(seconds * fps)
    with ReplayWriter(root, 32, 24, fps, depth="none", goal_m=(10.0, 0.0), source="test") as w:
        for k in range(n):
            t = k / fps
            xy = np.array([[8.0 - t, 1.0], [8.0 - t, 1.6], [2.0 + 0.3 * t, -3.0], [5.0, 4.0 - 0.5 * t]])
            w.write(
                Frame(
                    t, 0.0, 0.0, 0.0, 0.0, truth_xy_m=xy, truth_ids=np.arange(4), truth_labels=np.array([0, 0, -1, -1])
                )
            )
    return root


def edge_run(*args: str) -> list[str]:
    return [sys.executable, "-c", "import sys; from edge.runtime.cli import main; sys.exit(main())", *args]


def test_sigterm_leaves_a_complete_readable_run_folder(tmp_path):
    replay = crowd_replay(tmp_path / "seq")
    out = tmp_path / "runs"
    cmd = edge_run(
        "--replay", str(replay), "--can", "virtual:sigterm-test", "--out", str(out), "--name", "r", "--no-plots"
    )
    proc = subprocess.Popen(cmd, env=ENV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = [proc.stdout.readline() for _ in range(2)]  # the thread policy, then "running"
        assert "edge-run: 1 BLAS/OpenMP thread" in lines[0], lines
        assert "edge-run: running" in lines[1], "".join(lines) + proc.stderr.read()
        time.sleep(1.5)  # let it plan some frames
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    summary = json.loads((out / "r" / "summary.json").read_text())
    assert summary["stopped_by"] == "SIGTERM"
    assert summary["timing"]["frames"] > 10
    assert summary["commands_sent"] > 10 and summary["command_stream"]["estops_sent"] >= 1
    for stage in ("tracker", "grouping", "predictor", "gvo", "command"):
        assert summary["timing"]["stages_ms"][stage]["p99"] is not None
    frames = list(can.LogReader(str(out / "r" / CAN_LOG)))
    ids = [m.arbitration_id for m in frames]
    assert len(frames) >= summary["commands_sent"]  # every command sent is in the log, and the EStop after them
    assert ESTOP_ID in ids and ids[-1] == ESTOP_ID
    assert "run folder" in stdout


def test_no_torch_or_mujoco_without_sim_and_startup_figures(tmp_path):
    replay = crowd_replay(tmp_path / "seq", seconds=1.0)
    out = tmp_path / "runs"
    code = (
        "import sys\n"
        "for name in ('torch', 'mujoco'):\n"
        "    sys.modules[name] = None  # any import of them now fails\n"
        "from edge.runtime.cli import main\n"
        f"rc = main(['--replay', {str(replay)!r}, '--dry-run', '--out', {str(out)!r}, '--name', 'd', '--no-plots'])\n"
        "assert rc == 0, rc\n"
        "loaded = [m for m in ('torch', 'mujoco', 'sim', 'training') if sys.modules.get(m) is not None]\n"
        "assert not loaded, loaded\n"
    )
    res = subprocess.run([sys.executable, "-c", code], env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "d" / "summary.json").read_text())
    assert summary["edge_run"]["output"] == "dry-run"
    assert summary["commands_sent"] == summary["timing"]["frames"] > 0
    assert summary["startup_s"] is not None and summary["peak_rss_mb"] > 0


def test_a_bad_model_file_is_refused_with_the_reason(tmp_path):
    replay = crowd_replay(tmp_path / "seq", seconds=0.5)
    good = model_path("sg-lstm", "univ", "standard").read_bytes()
    bad = tmp_path / "bad.sgm"
    bad.write_bytes(good[:-100] + bytes(100))
    res = subprocess.run(
        edge_run("--replay", str(replay), "--dry-run", "--model", str(bad), "--out", str(tmp_path)),
        env=ENV,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2
    assert "refusing to start" in res.stderr and "bad.sgm" in res.stderr
    res = subprocess.run(
        edge_run("--replay", str(tmp_path / "nothing"), "--dry-run"),
        env=ENV,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "not a directory" in res.stderr
    res = subprocess.run(
        edge_run("--replay", str(replay)), env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 2 and "give an output" in res.stderr


@pytest.mark.slow
def test_short_sim_run_reports_the_episode_and_timing(tmp_path):
    out = tmp_path / "runs"
    res = subprocess.run(
        edge_run("--sim", "students03_00", "--duration", "2", "--out", str(out), "--no-plots"),
        env=ENV,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "students03_00" / "summary.json").read_text())
    ep = summary["episode"]
    assert ep["scene"] == "students03" and not ep["fell"]
    timing = summary["timing"]  # 2 s at 30 fps in sim time: each frame ran, or was dropped behind an overrun
    assert timing["frames"] + timing["dropped_frames"] == pytest.approx(60, abs=2) and timing["frames"] > 10
    assert summary["commands_sent"] >= 150  # 50 Hz over the stand-up and the run
    assert summary["predictions_mismatched"] == 0
    assert "group splits" in res.stdout and "per-stage p99" in res.stdout
    assert len(list(can.LogReader(str(out / "students03_00" / CAN_LOG)))) > 100


@pytest.mark.slow
def test_bench_budget_json_has_exactly_the_documented_keys(tmp_path):
    out = tmp_path / "budget.json"
    cmd = [
        sys.executable,
        "-c",
        "import sys; from training.cli import main; sys.exit(main())",
        "bench",
        "budget",
        "--cores",
        "1",
        "--fps",
        "30",
        "--minutes",
        "0.03",
        "--json",
        str(out),
    ]
    res = subprocess.run(cmd, env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert res.returncode in (0, 1), res.stderr  # 1: this (shared) machine missed the frame budget
    doc = json.loads(out.read_text())
    assert set(doc) == {
        "fps",
        "cores",
        "frames",
        "e2e_ms",
        "stages_ms",
        "miss_rate",
        "max_command_gap_periods",
        "load_avg",
    }
    assert doc["fps"] == 30.0 and doc["cores"] == 1 and doc["frames"] > 20
    assert set(doc["e2e_ms"]) == {"p50", "p99", "max"}
    assert set(doc["stages_ms"]) == {
        "capture",
        "detector",
        "projection",
        "tracker",
        "grouping",
        "predictor",
        "gvo",
        "command",
    }
    assert all(set(v) == {"p50", "p99"} for v in doc["stages_ms"].values())
    assert doc["max_command_gap_periods"] is not None and doc["max_command_gap_periods"] >= 0.5
    assert (res.returncode == 0) == (doc["e2e_ms"]["p99"] <= 1000.0 / 30.0)
    assert "end-to-end" in res.stdout and "command stream (process" in res.stdout


@pytest.mark.slow
def test_sim_record_then_replay(tmp_path):
    seq = tmp_path / "seq"
    sgnav = [sys.executable, "-c", "import sys; from training.cli import main; sys.exit(main())"]
    res = subprocess.run(
        [*sgnav, "sim", "--scenario", "students03_00", "--record", str(seq), "--camera-hz", "10", "--duration", "1",
         "--lidar"],
        env=ENV,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    from edge.replay.recording import ReplayReader

    reader = ReplayReader(seq)
    assert len(reader) == 10 and reader.has_people and reader.goal_m is not None
    frame = reader.frame(5)
    assert frame.rgb.shape == (240, 320, 3) and frame.depth_m.shape == (240, 320)
    assert frame.depth_m.max() > 0.5 and frame.truth_ids.size > 0
    # the LiDAR at 10 Hz with the camera at 10 Hz: a new sweep on every frame, stamped at its capture
    assert len(reader.scans) == 10 and reader.frame(5).scan is reader.scans[5]
    assert frame.scan.stamp_s == frame.t_s and frame.scan.ranges_m.shape == (5, 432)
    assert (frame.scan.valid() & (frame.scan.ranges_m < 10.0)).sum() > 100  # the crowd and the ground returns
    out = tmp_path / "runs"
    res = subprocess.run(
        edge_run("--replay", str(seq), "--dry-run", "--out", str(out), "--name", "r", "--no-plots"),
        env=ENV,
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "r" / "summary.json").read_text())
    assert summary["stopped_by"] == "end" and summary["timing"]["frames"] >= 9
    res = subprocess.run(  # camera and LiDAR from the recording into one tracker
        edge_run("--replay", str(seq), "--perception", "sensors", "--dry-run", "--out", str(out), "--name", "s",
                 "--no-plots"),
        env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=60,
    )
    assert res.returncode == 0, res.stderr
    summary = json.loads((out / "s" / "summary.json").read_text())
    assert summary["stopped_by"] == "end" and summary["timing"]["frames"] >= 9
    budget = tmp_path / "budget.json"
    res = subprocess.run(
        [*sgnav, "bench", "budget", "--cores", "1", "--fps", "10", "--minutes", "0.05", "--replay", str(seq),
         "--perception", "lidar", "--json", str(budget)],
        env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=120,
    )
    assert res.returncode in (0, 1), res.stderr  # 1: this (shared) machine missed the frame budget
    doc = json.loads(budget.read_text())
    assert set(doc["substages_ms"]) == {"range_detector"} and doc["substages_ms"]["range_detector"]["calls"] > 0
    assert doc["sweeps"] > 10 and "range detector (per new sweep)" in res.stdout  # more than one pass: restamped
