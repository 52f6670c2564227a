"""The robot side (edge, firmware_bridge) must import with torch and mujoco absent."""

import subprocess
import sys

SCRIPT = r"""
import importlib, pkgutil, sys
sys.modules["torch"] = None
sys.modules["mujoco"] = None
failed = []
for pkg in ("edge", "firmware_bridge"):
    root = importlib.import_module(pkg)
    for m in pkgutil.walk_packages(root.__path__, pkg + "."):
        try:
            importlib.import_module(m.name)
        except Exception as e:
            failed.append(f"{m.name}: {type(e).__name__}: {e}")
assert "torch" not in sys.modules or sys.modules["torch"] is None
print("\n".join(failed))
sys.exit(1 if failed else 0)
"""


def test_edge_and_firmware_bridge_import_without_torch_or_mujoco():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
