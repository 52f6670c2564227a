"""The project's folders and the shipped model files' names: the one place each is written down.

Nothing numerical is imported here: `edge-run` reads these before it sets its thread policy.

    REPO_ROOT          the checkout (or the folder the package was installed from)
    MODELS_DIR         int8 model files `edge-run` loads: models/<protocol>/<model>_<split>.sgm, models/detector.sgm
    DATA_DIR           the ETH/UCY data (override with SGNAV_DATA)
    CHECKPOINTS_DIR    float training checkpoints (not needed on the robot)
    RUNS_DIR           everything a run writes (not committed)
"""

from __future__ import annotations

from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parent.parent
MODELS_DIR = REPO_ROOT / "models"
DATA_DIR = REPO_ROOT / "data"
CHECKPOINTS_DIR = REPO_ROOT / "checkpoints"
RUNS_DIR = REPO_ROOT / "runs"
MODEL_SUFFIX = ".sgm"  # every int8 model file, trajectory models and the detector alike
DETECTOR_FILE = MODELS_DIR / f"detector{MODEL_SUFFIX}"


def model_path(model: str, split: str, protocol: str, root: Path = MODELS_DIR) -> Path:
    """The int8 file of a trajectory model trained on one split under one protocol."""
    return Path(root) / protocol / f"{model}_{split}{MODEL_SUFFIX}"
