"""`edge-run`'s safety on what an outside test found: a stage that raises, the thread policy, the CAN log's
clock and a killed log, the summary's counts, and a host with no firmware answering.

Every run is a real edge-run process (`python -c "... edge.runtime.cli.main()"`) on real python-can buses; the
CAN log each leaves is read back with python-can's own reader and decoded with the protocol's codec.
"""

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
from test_edge_run import ENV, ROOT, crowd_replay

from edge.runtime.run_folder import CAN_LOG
from firmware_bridge.host.can_log import meta_path
from firmware_bridge.protocol.can_codec import decode_can_message
from firmware_bridge.protocol.messages import Command, EStop, HostHeartbeat
from firmware_bridge.protocol.spec import BY_TYPE

COMMAND_ID = BY_TYPE[Command].can_id
ESTOP_ID = BY_TYPE[EStop].can_id
HEARTBEAT_ID = BY_TYPE[HostHeartbeat].can_id

# edge-run with one stage made to raise from 1 s of frame time on: the pipeline's own `predictor` stage
RAISING_STAGE = (
    "import sys\n"
    "import edge.runtime.pipeline as P\n"
    "real = P.Pipeline._predict\n"
    "def broken(self, tracks, part, model):\n"
    "    if tracks.t_s >= 1.0:\n"
    "        raise RuntimeError('stage made to raise on purpose')\n"
    "    return real(self, tracks, part, model)\n"
    "P.Pipeline._predict = broken\n"
    "from edge.runtime.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)


def run(args: list[str], code: str | None = None, env: dict | None = None, timeout: float = 180.0):
    prog = code or "import sys; from edge.runtime.cli import main; sys.exit(main())"
    return subprocess.run(
        [sys.executable, "-c", prog, *args], env=env or ENV, cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


def host_frames(folder: Path) -> list[can.Message]:
    """The frames the host sent (is_rx False), in log order."""
    return [m for m in can.LogReader(str(folder / CAN_LOG)) if not m.is_rx]


def assert_orderly_stop(sent: list[can.Message], zero_commands: int) -> None:
    """The wire ends with zero-speed commands and then EStops only (the firmware latches the first)."""
    ids = [m.arbitration_id for m in sent if m.arbitration_id != HEARTBEAT_ID]
    first_estop = ids.index(ESTOP_ID)
    assert set(ids[first_estop:]) == {ESTOP_ID}
    before = [m for m in sent if m.arbitration_id == COMMAND_ID][-zero_commands:]  # the stop periods
    assert len(before) == zero_commands and all(decode_can_message(m).speed_mps == 0.0 for m in before)


@pytest.mark.slow
def test_sim_stage_that_raises_stops_in_order_writes_the_folder_and_exits_1(tmp_path):
    out = tmp_path / "runs"
    res = run(["--sim", "students03_00", "--duration", "3", "--out", str(out), "--name", "s"], RAISING_STAGE)
    assert res.returncode == 1, res.stderr
    assert "stage made to raise on purpose" in res.stderr
    folder = out / "s"
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["error"]["message"] == "RuntimeError: stage made to raise on purpose"
    assert "broken" in summary["error"]["traceback"]
    assert summary["stopped_by"].startswith("error: RuntimeError")
    timing = summary["timing"]  # frames up to 1 s ran (or were dropped behind an overrun on a loaded machine)
    assert timing["frames"] + timing["dropped_frames"] == pytest.approx(30, abs=2)
    for name in ("topdown.png", "latency.png", "path.png", CAN_LOG):
        assert (folder / name).is_file(), name
    sent = host_frames(folder)
    assert_orderly_stop(sent, 3)  # STOP_PERIODS, exactly, on the sim clock
    # the counts in the summary are the frames on the wire
    stream = summary["command_stream"]
    assert stream["estops_sent"] == sum(m.arbitration_id == ESTOP_ID for m in sent) >= 1
    assert stream["commands_sent"] == summary["commands_sent"] == sum(m.arbitration_id == COMMAND_ID for m in sent)
    assert stream["heartbeats_sent"] == sum(m.arbitration_id == HEARTBEAT_ID for m in sent)
    assert summary["edge_run"]["output"].startswith("can:virtual:")
    # the log runs on the sim clock, and says so: commands 20 ms apart in simulated time, the DBC's cycle
    meta = json.loads(meta_path(folder / CAN_LOG).read_text())
    assert meta["clock"] == "sim" and summary["can_log_clock"] == "sim"
    t_cmd = np.array([m.timestamp for m in sent if m.arbitration_id == COMMAND_ID])
    assert np.median(np.diff(t_cmd)) == pytest.approx(0.020, abs=1e-6)
    assert t_cmd[-1] == pytest.approx(1.0 + 1.0 + 0.06, abs=0.1)  # stand-up + 1 s + the stop periods


@pytest.mark.slow
def test_live_stage_that_raises_stops_in_order_writes_the_folder_and_exits_1(tmp_path):
    replay = crowd_replay(tmp_path / "seq", seconds=6.0)
    out = tmp_path / "runs"
    t0 = time.time()
    res = run(
        ["--replay", str(replay), "--can", "virtual:raise-live", "--no-feedback", "--out", str(out), "--name", "r"],
        RAISING_STAGE,
    )
    assert res.returncode == 1, res.stderr
    folder = out / "r"
    summary = json.loads((folder / "summary.json").read_text())
    assert summary["error"]["message"] == "RuntimeError: stage made to raise on purpose"
    assert (folder / "latency.png").is_file() and (folder / "path.png").is_file()
    sent = host_frames(folder)
    assert_orderly_stop(sent, 2)  # 3 periods of wall time: at least 2 stream steps whatever the scheduler did
    # the stream process's counts are taken after it sent its last frame
    assert summary["command_stream"]["estops_sent"] == sum(m.arbitration_id == ESTOP_ID for m in sent)
    assert summary["commands_sent"] == sum(m.arbitration_id == COMMAND_ID for m in sent)
    assert summary["can_log_clock"] == "wall"
    assert t0 - 1.0 <= sent[0].timestamp <= sent[-1].timestamp <= time.time()


def test_killed_run_leaves_a_log_with_absolute_timestamps(tmp_path):
    """SIGKILL to edge-run and its stream process at once: nothing is finalised, every line keeps its time."""
    replay = crowd_replay(tmp_path / "seq", seconds=20.0)
    out = tmp_path / "runs"
    cmd = [sys.executable, "-c", "import sys; from edge.runtime.cli import main; sys.exit(main())"]
    cmd += ["--replay", str(replay), "--can", "virtual:kill-test", "--out", str(out), "--name", "k", "--no-plots"]
    t0 = time.time()
    proc = subprocess.Popen(
        cmd, env=ENV, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        lines = [proc.stdout.readline()]
        while "edge-run: running" not in lines[-1] and len(lines) < 3:  # after the thread policy line
            lines.append(proc.stdout.readline())
        assert "edge-run: running" in lines[-1], lines
        time.sleep(1.5)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    t1 = time.time()
    frames = list(can.LogReader(str(out / "k" / CAN_LOG)))
    assert len(frames) > 20
    stamps = np.array([m.timestamp for m in frames])
    assert np.all(np.diff(stamps) >= 0)
    assert t0 - 1.0 <= stamps[0] and stamps[-1] <= t1  # absolute Unix time, not time since a missing header
    assert json.loads(meta_path(out / "k" / CAN_LOG).read_text())["clock"] == "wall"


def test_threads_are_set_by_edge_run_whatever_the_environment_says(tmp_path):
    replay = crowd_replay(tmp_path / "seq", seconds=0.5)
    out = tmp_path / "runs"
    env = {k: v for k, v in ENV.items() if k not in ("OMP_NUM_THREADS", "MUJOCO_GL")}
    env["OPENBLAS_NUM_THREADS"] = "4"
    res = run(["--replay", str(replay), "--dry-run", "--out", str(out), "--name", "t", "--no-plots"], env=env)
    assert res.returncode == 0, res.stderr
    assert "edge-run: 1 BLAS/OpenMP thread" in res.stdout
    threads = json.loads((out / "t" / "summary.json").read_text())["edge_run"]["threads"]
    assert threads["threads"] == 1 and threads["environment_before"]["OPENBLAS_NUM_THREADS"] == "4"
    assert threads["set_by"].startswith("environment")
    assert threads["pools"] and all(p["num_threads"] == 1 for p in threads["pools"])  # what the pools really run


@pytest.mark.slow
def test_host_with_no_firmware_answering_never_arms_and_warns(tmp_path):
    replay = crowd_replay(tmp_path / "seq", seconds=2.0)
    out = tmp_path / "runs"
    res = run(["--replay", str(replay), "--can", "virtual:nobody-home", "--out", str(out), "--name", "n", "--no-plots"])
    assert res.returncode == 0, res.stderr
    assert "WARNING" in res.stderr and "no firmware state" in res.stderr
    summary = json.loads((out / "n" / "summary.json").read_text())
    commands = [decode_can_message(m) for m in host_frames(out / "n") if m.arbitration_id == COMMAND_ID]
    assert len(commands) > 50
    assert not any(c.drive_enable for c in commands) and all(c.speed_mps == 0.0 for c in commands)
    stream = summary["command_stream"]
    assert stream["no_feedback_commands"] == stream["commands_sent"] == len(commands)
    assert stream["firmware_silences"] and summary["edge_run"]["require_feedback"] is True
    # --no-feedback: a link without telemetry streams the planner's commands
    res = run(
        ["--replay", str(replay), "--can", "virtual:nobody-home", "--no-feedback", "--out", str(out), "--name", "f"]
    )
    assert res.returncode == 0, res.stderr
    commands = [decode_can_message(m) for m in host_frames(out / "f") if m.arbitration_id == COMMAND_ID]
    assert sum(c.drive_enable for c in commands) > 0.9 * len(commands)
