"""Two data-parallel ranks (torchrun, gloo) train a few steps and rank 0 writes the checkpoint."""

import json
import os
import subprocess
import sys

import pytest


@pytest.mark.slow
def test_torchrun_two_ranks(tmp_path):
    env = dict(os.environ, OMP_NUM_THREADS="1")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
           "-m", "training.cli", "train", "--model", "lstm", "--split", "zara1", "--protocol", "paper",
           "--max-steps", "3", "--no-progress", "--out", str(tmp_path)]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, env=env)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    log = json.loads((tmp_path / "paper" / "logs" / "lstm_zara1.json").read_text())
    assert log["world_size"] == 2
    assert len(log["step_losses"]) == 3
    assert (tmp_path / "paper" / "lstm_zara1.pt").is_file()
