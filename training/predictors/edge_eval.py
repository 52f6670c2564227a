"""`sgnav eval --runtime edge`: learned models evaluated through the int8 NumPy runtime.

`load_edge_predictor(name, split, protocol)` returns a predictor for
`training.predictors.evaluate` (`(WindowSet) -> (n_samples, pred_len, 2)` means) that runs
`models/<protocol>/<name>_<split>.sgm` with `edge.predict.predictor.Int8Predictor` one
window (= one scene) at a time, exactly as the robot would: SG-LSTM forms its
entities itself from the window's group labels (`training.data.agents.window_labels`:
groups.txt where the ids allow, else the online detector on the observed
window) and the window's observation step; annotated (groups.txt) labels link
by distance alone, detected ones must also move together, as in
`training.data.agents.entity_agents`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edge.paths import model_path, models_dir
from edge.predict.predictor import Int8Predictor
from training.data.agents import window_labels


def predict_windows_edge(predictor: Int8Predictor, ws) -> np.ndarray:
    """(n_samples, pred_len, 2) world-frame means for every sample of a WindowSet."""
    if (ws.protocol.obs_len, ws.protocol.pred_len) != (predictor.obs_len, predictor.pred_len):
        raise ValueError(f"{predictor.path} observes {predictor.obs_len} / predicts {predictor.pred_len}, not "
                         f"protocol {ws.protocol.name} ({ws.protocol.obs_len} / {ws.protocol.pred_len})")
    labels = window_labels(ws) if predictor.uses_entities else None
    out = np.zeros((ws.n_samples, predictor.pred_len, 2))
    for w, sl in ws.windows():
        annotated = bool(ws.has_groups[ws.window_table[w]])  # groups.txt labels: linked by distance alone
        mean, _, _ = predictor.predict(ws.obs_m[sl], None if labels is None else labels[sl],
                                       float(ws.window_dt_s[w]), annotated=annotated)
        out[sl] = mean
    return out


def load_edge_predictor(name: str, split: str, protocol, root: Path | None = None):
    """A `training.predictors.evaluate` predictor running the int8 model file of (name, split, protocol)."""
    protocol_name = getattr(protocol, "name", protocol)
    root = Path(root or models_dir())
    path = model_path(name, split, protocol_name, root)
    if not path.is_file():
        raise FileNotFoundError(f"no edge model file {path}; make it with: sgnav quantize --models {name} "
                                f"--splits {split} --protocols {protocol_name}")
    predictor = Int8Predictor.load(path)
    if predictor.name != name:
        raise ValueError(f"{path} holds model {predictor.name!r}, not {name!r}")

    def predict(ws) -> np.ndarray:
        return predict_windows_edge(predictor, ws)

    return predict
