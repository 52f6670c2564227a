"""Displacement errors, shared by training, evaluation and the runtime's self-checks."""

from __future__ import annotations

import numpy as np


def displacement_errors(pred_m: np.ndarray, true_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-sample ADE and FDE in metres.

    pred_m, true_m: (n_samples, pred_len, 2). Returns (ade (n,), fde (n,)).
    """
    pred_m = np.asarray(pred_m, dtype=np.float64)
    true_m = np.asarray(true_m, dtype=np.float64)
    if pred_m.shape != true_m.shape or pred_m.ndim != 3 or pred_m.shape[-1] != 2:
        raise ValueError(f"prediction {pred_m.shape} and truth {true_m.shape} must both be (n, pred_len, 2)")
    dist = np.linalg.norm(pred_m - true_m, axis=-1)  # (n, pred_len)
    return dist.mean(axis=1), dist[:, -1]
