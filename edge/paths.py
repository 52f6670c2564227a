"""The project's folders and the shipped model files' names: the one place each is written down.

Nothing numerical is imported here: `edge-run` reads these before it sets its thread policy.

    CHECKOUT           the source checkout edge/ runs from (a source tree or an editable install); None when
                       the package is installed from a wheel
    SHIPPED_DIR        an installed wheel's copy of models/ and data/ (edge/_shipped/, written by the build:
                       build_shipped.py); absent in a checkout
    REPO_ROOT          the checkout; in a wheel install, the current directory (where runs/ and checkpoints/ go)
    MODELS_DIR         int8 model files `edge-run` loads: models/<protocol>/<model>_<split>.sgm, models/detector.sgm
    DATA_DIR           the ETH/UCY data (a wheel carries the raw scenes edge-run --sim replays, not the splits)
    CHECKPOINTS_DIR    float training checkpoints (not needed on the robot)
    RUNS_DIR           everything a run writes (not committed)

MODELS_DIR and DATA_DIR resolve in this order: the environment (SGNAV_MODELS, SGNAV_DATA), then the
checkout's models/ and data/, then the installed copy under SHIPPED_DIR. The constants are taken at
import; models_dir() and data_dir() read the environment again at each call.
"""

from __future__ import annotations

import os
from pathlib import Path

MODELS_ENV = "SGNAV_MODELS"
DATA_ENV = "SGNAV_DATA"
MODEL_SUFFIX = ".sgm"  # every int8 model file, trajectory models and the detector alike

PACKAGE_DIR = Path(__file__).resolve().parent
SHIPPED_DIR = PACKAGE_DIR / "_shipped"
# A checkout has pyproject.toml beside edge/; an installed wheel has site-packages there.
CHECKOUT: Path | None = PACKAGE_DIR.parent if (PACKAGE_DIR.parent / "pyproject.toml").is_file() else None


def _resolve(env: str, name: str) -> Path:
    override = os.environ.get(env)
    if override:
        return Path(override)
    if CHECKOUT is not None:
        return CHECKOUT / name
    return SHIPPED_DIR / name


def models_dir() -> Path:
    """The int8 model files' root: $SGNAV_MODELS, else the checkout's models/, else the installed copy."""
    return _resolve(MODELS_ENV, "models")


def data_dir() -> Path:
    """The ETH/UCY data folder: $SGNAV_DATA, else the checkout's data/, else the installed copy."""
    return _resolve(DATA_ENV, "data")


REPO_ROOT = CHECKOUT if CHECKOUT is not None else Path.cwd()
MODELS_DIR = models_dir()
DATA_DIR = data_dir()
CHECKPOINTS_DIR = REPO_ROOT / "checkpoints"
RUNS_DIR = REPO_ROOT / "runs"
DETECTOR_FILE = MODELS_DIR / f"detector{MODEL_SUFFIX}"


def model_path(model: str, split: str, protocol: str, root: Path | None = None) -> Path:
    """The int8 file of a trajectory model trained on one split under one protocol (root: models_dir())."""
    return Path(root if root is not None else models_dir()) / protocol / f"{model}_{split}{MODEL_SUFFIX}"
