"""firmware_bridge is robot-side: it imports with only numpy, python-can, pymavlink and the stdlib."""

import subprocess
import sys

SCRIPT = r"""
import importlib, pkgutil, sys
for name in ("torch", "mujoco", "cv2", "cantools", "hypothesis", "onnxruntime", "crccheck"):
    sys.modules[name] = None  # importing any of these now fails
import firmware_bridge
for m in pkgutil.walk_packages(firmware_bridge.__path__, "firmware_bridge."):
    importlib.import_module(m.name)
loaded = {n.split(".")[0] for n, mod in sys.modules.items() if mod is not None}
third_party = loaded - set(sys.stdlib_module_names)
print(sorted(third_party))
"""


def test_imports_without_dev_or_training_packages():
    proc = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    allowed = {
        "firmware_bridge",
        "numpy",
        "can",
        "pymavlink",
        "fastcrc",
        "wrapt",
        "packaging",
        "typing_extensions",
        "msgpack",
        "serial",
        "_distutils_hack",
        "__editable___sgnav_0_1_0_finder",
        "__main__",
        "__mp_main__",  # multiprocessing (process_host) aliases __main__ under this name
        "_cython_3_2_4",
        "lxml",
    }
    loaded = set(eval(proc.stdout.strip().splitlines()[-1]))
    assert loaded - allowed == set(), loaded - allowed
