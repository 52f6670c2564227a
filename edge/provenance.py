"""Where a figure was measured: the machine and the commit, for every JSON a long run writes.

NumPy-free (edge-run may read it before it sets its thread policy).
"""

from __future__ import annotations

import os
import platform
import subprocess
from pathlib import Path

from edge.paths import REPO_ROOT


def git_commit(root: Path = REPO_ROOT) -> str:
    """`git rev-parse --short HEAD`, plus "+dirty" when a tracked file differs from it ("unknown" outside git)."""

    def git(*argv: str) -> str:
        try:
            proc = subprocess.run(["git", *argv], cwd=root, capture_output=True, text=True, check=False)
        except OSError:  # no git on this machine
            return ""
        return proc.stdout.strip() if proc.returncode == 0 else ""

    head = git("rev-parse", "--short", "HEAD") or "unknown"
    dirty = git("status", "--porcelain", "--untracked-files=no")
    return head + ("+dirty" if dirty else "")


def machine() -> str:
    """CPU model, core count, Python version and the BLAS thread setting."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    blas = os.environ.get("OPENBLAS_NUM_THREADS", "unset")
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, OPENBLAS_NUM_THREADS={blas}"


def provenance() -> dict:
    """{"machine", "commit"}: the keys a long run's JSON carries so its figures can be traced."""
    return {"machine": machine(), "commit": git_commit()}
