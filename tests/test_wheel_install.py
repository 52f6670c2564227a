"""A wheel install finds its models and data: `edge-run --sim` from any directory, nothing read from the checkout.

The slow test builds a wheel from a copy of the working tree (`pip wheel --no-deps --no-build-isolation`:
offline, with the setuptools of the running environment), installs it with `pip --python NEW install --no-deps`
into a fresh venv made `--without-pip`, and only then gives that venv the third-party packages through a
.pth file naming the folders the running environment holds them in (a path line in a .pth does not run the
.pth files of that folder, so this environment's editable-install finder stays off: `edge` can only come
from the wheel). The same .pth hides the train and dev extras (pyproject.toml), so the venv holds what
`pip install '.[sim]'` gives a robotics user. Nothing is downloaded.

The fast tests check the resolution order in the checkout: environment, then checkout, then installed copy.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import tomllib
from importlib.metadata import packages_distributions
from pathlib import Path

import pytest

import edge.paths as paths

ROOT = Path(__file__).resolve().parents[1]
# what `pip install .` needs of the tree; the rest (and anything big a run left) is not copied
NOT_COPIED = (".git", ".venv", "venv", "runs", "checkpoints", "tests", "build", "dist", "out", "*.egg-info",
              "__pycache__", "*.pyc", ".pytest_cache", ".ruff_cache", ".hypothesis", ".mypy_cache")
RUNTIME_IMPORTS = ("numpy", "can", "pymavlink", "cv2", "msgpack", "mujoco")  # the base and sim dependencies
PYTHON_PROBE = """
import json, sys
from pathlib import Path
import edge, edge.paths as p
from edge.paths import model_path, DETECTOR_FILE
numpy_loaded = 'numpy' in sys.modules
from edge.replay.ethucy import data_root
found = {"edge": edge.__file__, "models": p.MODELS_DIR, "data": p.DATA_DIR, "data_root": data_root(),
         "runs": p.RUNS_DIR, "checkpoints": p.CHECKPOINTS_DIR, "model": model_path("sg-lstm", "univ", "standard"),
         "detector": DETECTOR_FILE}
print(json.dumps({**{k: str(Path(v).resolve()) for k, v in found.items()}, "checkout": str(p.CHECKOUT),
                  "numpy_loaded_by_paths": numpy_loaded}))
"""


def clean_env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", paths.MODELS_ENV, paths.DATA_ENV)}
    return {**env, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MUJOCO_GL": "egl", **extra}


def run(cmd: list[str], timeout: float, **kw) -> subprocess.CompletedProcess:
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, **kw)
    assert res.returncode == 0, f"{' '.join(map(str, cmd))}: exit {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res


def extras_only_modules() -> list[str]:
    """Top-level modules of the train and dev extras' distributions (what `pip install '.[sim]'` lacks)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    extras = project["optional-dependencies"]

    def names(reqs: list[str]) -> set[str]:
        return {re.split(r"[<>=!~\[; ]", r, maxsplit=1)[0].lower().replace("_", "-") for r in reqs}

    wanted = names(extras["train"] + extras["dev"]) - names(project["dependencies"] + extras["sim"])
    modules = {m for m, dists in packages_distributions().items()
               if any(d.lower().replace("_", "-") in wanted for d in dists)}
    return sorted(modules - set(RUNTIME_IMPORTS))


HIDER = '''"""Test venv: the train and dev extras are not installed (pip install '.[sim]')."""
import sys
from importlib.abc import MetaPathFinder

HIDDEN = frozenset({hidden!r})


class _Hidden(MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in HIDDEN:
            raise ModuleNotFoundError(f"No module named {{name!r}} (not part of sgnav[sim])", name=name)
        return None


sys.meta_path.insert(0, _Hidden())
'''


@pytest.fixture(scope="module")
def wheel_venv(tmp_path_factory) -> dict:
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=shutil.ignore_patterns(*NOT_COPIED))
    pip = [sys.executable, "-m", "pip", "--disable-pip-version-check", "--no-input"]
    run([*pip, "wheel", "--no-deps", "--no-build-isolation", "--no-index", "-q", "-w", str(tmp / "dist"), str(src)],
        timeout=300)
    (wheel,) = (tmp / "dist").glob("sgnav-*.whl")
    venv = tmp / "venv"
    run([sys.executable, "-m", "venv", "--without-pip", str(venv)], timeout=60)
    python = venv / "bin" / "python"
    # the wheel goes into a bare venv: pip sees no other sgnav there (the .pth below comes after)
    run([*pip, "--python", str(python), "install", "--no-deps", "--no-index", "--no-compile", "-q", str(wheel)],
        timeout=300)
    purelib = run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], 30).stdout.strip()
    site = Path(purelib).resolve()
    dep_dirs = []
    for name in RUNTIME_IMPORTS:
        spec = importlib.util.find_spec(name)
        assert spec is not None and spec.origin, f"{name} is not installed here"
        where = str(Path(spec.origin).resolve().parents[1 if spec.submodule_search_locations else 0])
        dep_dirs += [] if where in dep_dirs else [where]
    (site / "_sgnav_sim_extra_only.py").write_text(HIDER.format(hidden=extras_only_modules()))
    (site / "zz_sgnav_test_deps.pth").write_text("\n".join([*dep_dirs, "import _sgnav_sim_extra_only", ""]))
    cwd = (tmp / "elsewhere").resolve()
    cwd.mkdir()
    return {"wheel": wheel, "venv": venv, "python": python, "site": site, "cwd": cwd}


@pytest.mark.slow
def test_edge_run_sim_from_a_wheel_install_uses_the_installed_models_and_data(wheel_venv):
    site, cwd, venv = wheel_venv["site"], wheel_venv["cwd"], wheel_venv["venv"]
    shipped = site / "edge" / "_shipped"
    assert (shipped / "models" / "detector.sgm").is_file()
    assert (shipped / "data" / "PROVENANCE.md").is_file() and (shipped / "data" / "FORMAT.md").is_file()
    assert wheel_venv["wheel"].stat().st_size < 8 << 20  # the raw scenes and the int8 files, not splits/ (14 MB)

    probe = json.loads(run([str(wheel_venv["python"]), "-c", PYTHON_PROBE], 60, cwd=cwd, env=clean_env()).stdout)
    assert probe["edge"] == str(site / "edge" / "__init__.py")  # the wheel's copy, not the checkout
    assert probe["checkout"] == "None"
    assert probe["models"] == str(shipped / "models") and probe["data"] == probe["data_root"] == str(shipped / "data")
    assert probe["model"] == str(shipped / "models" / "standard" / "sg-lstm_univ.sgm")
    assert probe["detector"] == str(shipped / "models" / "detector.sgm")
    assert probe["runs"] == str(cwd / "runs") and probe["checkpoints"] == str(cwd / "checkpoints")
    assert not probe["numpy_loaded_by_paths"]

    res = subprocess.run([str(venv / "bin" / "edge-run"), "--sim", "students03_00", "--duration", "3"],
                         cwd=cwd, env=clean_env(), capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stdout + res.stderr
    (summary_file,) = (cwd / "runs").glob("*/students03_00/summary.json")  # written under the cwd
    summary = json.loads(summary_file.read_text())
    assert summary["error"] in (None, "") and summary["episode"]["time_s"] > 2.5
    assert summary["edge_run"]["model"] == probe["model"]  # the int8 file came from the installed package
    assert "matplotlib is not installed" in summary["plots_skipped"]  # a [sim] install: the extras were hidden
    assert str(ROOT) not in res.stdout + res.stderr


@pytest.mark.slow
def test_wheel_install_environment_overrides_win(wheel_venv, tmp_path):
    tmp = tmp_path.resolve()
    env = clean_env(SGNAV_MODELS=str(tmp / "m"), SGNAV_DATA=str(tmp / "d"))
    probe = json.loads(run([str(wheel_venv["python"]), "-c", PYTHON_PROBE], 60, cwd=tmp, env=env).stdout)
    assert probe["models"] == str(tmp / "m") and probe["data"] == probe["data_root"] == str(tmp / "d")
    assert probe["detector"] == str(tmp / "m" / "detector.sgm")


def test_in_the_checkout_the_checkouts_folders_are_used(tmp_path):
    probe = json.loads(run([sys.executable, "-c", PYTHON_PROBE], 60, cwd=tmp_path,
                           env=clean_env(PYTHONPATH=str(ROOT))).stdout)
    assert probe["checkout"] == str(ROOT)
    assert probe["models"] == str(ROOT / "models") and probe["data"] == probe["data_root"] == str(ROOT / "data")
    assert probe["runs"] == str(ROOT / "runs") and probe["checkpoints"] == str(ROOT / "checkpoints")
    assert Path(probe["model"]).is_file() and Path(probe["detector"]).is_file()
    assert not probe["numpy_loaded_by_paths"]


def test_environment_overrides_are_read_at_each_call(monkeypatch, tmp_path):
    monkeypatch.setenv(paths.MODELS_ENV, str(tmp_path / "m"))
    monkeypatch.setenv(paths.DATA_ENV, str(tmp_path / "d"))
    assert paths.models_dir() == tmp_path / "m" and paths.data_dir() == tmp_path / "d"
    assert paths.model_path("lstm", "eth", "paper") == tmp_path / "m" / "paper" / "lstm_eth.sgm"
    monkeypatch.delenv(paths.MODELS_ENV)
    monkeypatch.setenv(paths.DATA_ENV, "")  # empty: not set
    home = paths.CHECKOUT if paths.CHECKOUT is not None else paths.SHIPPED_DIR
    assert paths.models_dir() == home / "models" and paths.data_dir() == home / "data"
