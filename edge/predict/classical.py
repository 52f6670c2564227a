"""Classical predictors, vectorised over all samples: static, constant velocity, straight line.

Shared by evaluation (training/) and the robot runtime (edge/): one definition.
Each takes observed positions (n, obs_len, 2) and returns (n, pred_len, 2).
"""

from __future__ import annotations

import numpy as np


def _check(obs_m: np.ndarray, pred_len: int, min_obs: int) -> np.ndarray:
    obs_m = np.asarray(obs_m, dtype=np.float64)
    if obs_m.ndim != 3 or obs_m.shape[-1] != 2:
        raise ValueError(f"observed positions must be (n, obs_len, 2), got {obs_m.shape}")
    if obs_m.shape[1] < min_obs:
        raise ValueError(f"this predictor needs at least {min_obs} observed steps, got {obs_m.shape[1]}")
    if pred_len < 1:
        raise ValueError("pred_len must be at least 1")
    return obs_m


def predict_static(obs_m: np.ndarray, pred_len: int) -> np.ndarray:
    """Everyone stays at their last observed position."""
    obs_m = _check(obs_m, pred_len, 1)
    return np.repeat(obs_m[:, -1:], pred_len, axis=1)


def predict_cv(obs_m: np.ndarray, pred_len: int) -> np.ndarray:
    """Constant velocity from the last two observed points (no future leaks in)."""
    obs_m = _check(obs_m, pred_len, 2)
    vel = obs_m[:, -1] - obs_m[:, -2]  # (n, 2) per step
    steps = np.arange(1, pred_len + 1, dtype=np.float64)[None, :, None]
    return obs_m[:, -1:, :] + steps * vel[:, None, :]


def predict_linear(obs_m: np.ndarray, pred_len: int) -> np.ndarray:
    """Least-squares straight line x(t) = a + b t over all observed points, extrapolated."""
    obs_m = _check(obs_m, pred_len, 2)
    obs_len = obs_m.shape[1]
    t = np.arange(obs_len, dtype=np.float64)
    t_mean = t.mean()
    tc = t - t_mean
    mean = obs_m.mean(axis=1)  # (n, 2)
    slope = np.einsum("t,ntc->nc", tc, obs_m - mean[:, None, :]) / np.dot(tc, tc)
    t_future = np.arange(obs_len, obs_len + pred_len, dtype=np.float64) - t_mean
    return mean[:, None, :] + t_future[None, :, None] * slope[:, None, :]


CLASSICAL = {
    "static": predict_static,
    "cv": predict_cv,
    "linear": predict_linear,
}
