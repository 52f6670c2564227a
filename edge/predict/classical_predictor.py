"""The classical predictors behind the learned predictors' interface (NumPy only).

    p = load_predictor("cv")                                   # static, cv, linear
    p = load_predictor("models/standard/sg-lstm_eth.sgm")      # a learned model file
    mean_m, sigma_m, rho = p.predict(obs_m, labels, dt_s)

Means come from `edge.predict.classical` (the same functions `sgnav eval` scores). The
classical predictors have no uncertainty model of their own; they report the
constant-velocity error model of `edge.predict.registry.ConstantVelocityPredictor`
(sigma growing linearly with lead time, faster for walkers) on both axes, rho 0.
"""

from __future__ import annotations

import math
import os

import numpy as np

from edge.predict.classical import CLASSICAL
from edge.predict.predictor import MAX_ABS_POSITION_M, Int8Predictor
from edge.predict.registry import ConstantVelocityPredictor


class ClassicalPredictor:
    """static / cv / linear with the learned predictors' predict signature."""

    uses_entities = False

    def __init__(self, name: str, obs_len: int = 8, pred_len: int = 12, dt_s: float = 0.4):
        if name not in CLASSICAL:
            raise ValueError(f"unknown classical predictor {name!r}; choose one of {', '.join(CLASSICAL)}")
        if obs_len < 2 or pred_len < 1 or not (math.isfinite(dt_s) and dt_s > 0):
            raise ValueError(f"{name}: need obs_len >= 2, pred_len >= 1 and dt_s > 0, got {obs_len}, {pred_len}, "
                             f"{dt_s}")
        self.name, self.obs_len, self.pred_len, self.dt_s = name, int(obs_len), int(pred_len), float(dt_s)
        self._mean = CLASSICAL[name]
        self._sigma = ConstantVelocityPredictor(obs_len=self.obs_len, pred_len=self.pred_len, dt_s=self.dt_s)

    def predict(self, obs_m: np.ndarray, labels: np.ndarray | None = None, dt_s: float | None = None,
                annotated: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(mean_m (n, pred_len, 2), sigma_m (n, pred_len, 2), rho (n, pred_len)); labels are ignored."""
        obs = np.asarray(obs_m, dtype=np.float64)
        if obs.ndim != 3 or obs.shape[1:] != (self.obs_len, 2):
            raise ValueError(f"{self.name}: observed positions must be (n, {self.obs_len}, 2), got {obs.shape}")
        if not np.all(np.isfinite(obs)) or (obs.size and np.abs(obs).max() > MAX_ABS_POSITION_M):
            raise ValueError(f"{self.name}: observed positions must be finite and within +-{MAX_ABS_POSITION_M:g} m")
        mean = self._mean(obs, self.pred_len)  # (n, pred_len, 2)
        _, sigma = self._sigma.predict(obs)  # (n, pred_len, 2)
        return mean, sigma, np.zeros(mean.shape[:2])


def load_predictor(spec: str | os.PathLike, obs_len: int = 8, pred_len: int = 12,
                   dt_s: float = 0.4) -> Int8Predictor | ClassicalPredictor:
    """A classical predictor by name, or a learned one from its model file."""
    if isinstance(spec, str) and spec in CLASSICAL:
        return ClassicalPredictor(spec, obs_len, pred_len, dt_s)
    return Int8Predictor.load(spec)
