"""Predictors the GVO controller plans against, registered by name.

Interface (any object with these attributes fits, e.g. the int8 SG-LSTM
runtime once it lands):

    name: str; obs_len: int; pred_len: int; dt_s: float
    predict(obs_m (n, obs_len, 2)) -> (mean_m (n, pred_len, 2), sigma_m (n, pred_len, 2))

`mean_m[:, k]` is the predicted position (k + 1) * dt_s after the last
observation; `sigma_m` is a per-axis standard deviation in metres.

Constant velocity ("cv") takes its mean from `edge.predict.classical.predict_cv` (the
last two observed points) and models sigma as growing linearly with lead
time at a rate that depends on the observed speed v:

    sigma(t) = sigma0_m + (growth_still_mps + (growth_moving_mps - growth_still_mps) * min(v / 0.3, 1)) * t

on both axes. Fitted to CV's per-axis RMS error on the raw 0.4 s obsmat of
the five replay scenes (leads 0.4-3.2 s): people slower than 0.2 m/s err by
0.05 m at 0.4 s and 0.37 m at 3.2 s (about 0.11 m/s), moving people by
0.10 m and 0.79-0.95 m (about 0.26 m/s), nearly independent of how fast they
move above 0.3 m/s. A still person is not a certain one (they may start
walking), but is twice as predictable as a walker.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from edge.predict.classical import predict_cv
from edge.predict.predictor import Int8Predictor as EdgePredictor

MOVING_SPEED_MPS = 0.3  # at and above this observed speed a person counts as walking


class Predictor(Protocol):
    name: str
    obs_len: int
    pred_len: int
    dt_s: float

    def predict(self, obs_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class ConstantVelocityPredictor:
    """Constant velocity from the last two points, with a speed-dependent linear-in-time sigma."""

    name = "cv"

    def __init__(
        self,
        obs_len: int = 2,
        pred_len: int = 12,
        dt_s: float = 0.4,
        sigma0_m: float = 0.01,
        growth_still_mps: float = 0.11,
        growth_moving_mps: float = 0.26,
    ) -> None:
        if obs_len < 2 or pred_len < 1:
            raise ValueError(f"cv needs obs_len >= 2 and pred_len >= 1, got {obs_len} and {pred_len}")
        if not (dt_s > 0 and sigma0_m >= 0 and 0 <= growth_still_mps <= growth_moving_mps):
            raise ValueError("cv needs dt_s > 0, sigma0_m >= 0 and 0 <= growth_still_mps <= growth_moving_mps")
        self.obs_len = int(obs_len)
        self.pred_len = int(pred_len)
        self.dt_s = float(dt_s)
        self.sigma0_m = float(sigma0_m)
        self.growth_still_mps = float(growth_still_mps)
        self.growth_moving_mps = float(growth_moving_mps)
        self._lead_s = np.arange(1, pred_len + 1, dtype=np.float64) * dt_s  # (pred_len,)

    def predict(self, obs_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        obs_m = np.asarray(obs_m, dtype=np.float64)
        if obs_m.ndim != 3 or obs_m.shape[1:] != (self.obs_len, 2):
            raise ValueError(f"cv: observed positions must be (n, {self.obs_len}, 2), got {obs_m.shape}")
        mean_m = predict_cv(obs_m, self.pred_len)  # (n, pred_len, 2)
        step = obs_m[:, -1] - obs_m[:, -2]  # (n, 2)
        speed = np.hypot(step[:, 0], step[:, 1]) / self.dt_s  # (n,)
        moving = np.minimum(speed / MOVING_SPEED_MPS, 1.0)
        growth = self.growth_still_mps + (self.growth_moving_mps - self.growth_still_mps) * moving  # (n,)
        sigma = self.sigma0_m + growth[:, None] * self._lead_s[None, :]  # (n, pred_len)
        return mean_m, np.repeat(sigma[:, :, None], 2, axis=2)


class EdgeModelPredictor:
    """A learned model file (int8, `edge.predict.predictor.Int8Predictor`) behind the GVO predictor interface.

    GVO hands it entities that are already groups or people (a group's history is
    its members' centroid), so every entity is predicted as its own agent; the
    model's sigma is its per-axis standard deviation (rho is not used by GVO).
    """

    def __init__(self, model_path: str) -> None:
        self._model = EdgePredictor.load(model_path)
        self.name = str(self._model.name)
        self.obs_len = int(self._model.obs_len)
        self.pred_len = int(self._model.pred_len)
        self.dt_s = float(self._model.dt_s)

    def predict(self, obs_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        mean_m, sigma_m, _rho = self._model.predict(obs_m, None, self.dt_s)
        return mean_m, sigma_m


PREDICTORS: dict[str, Callable[..., Predictor]] = {
    "cv": ConstantVelocityPredictor,
    "sg-lstm": EdgeModelPredictor,  # needs model_path=...: the bench picks each scene's held-out model
}


def make_predictor(name: str, **options: Any) -> Predictor:
    """A predictor by its registered name (unknown names are an error listing the known ones)."""
    if name not in PREDICTORS:
        raise ValueError(f"unknown predictor {name!r}; registered: {', '.join(sorted(PREDICTORS))}")
    return PREDICTORS[name](**options)
