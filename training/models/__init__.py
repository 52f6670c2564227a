"""Learned predictors: one module each on one shared LSTM backbone.

| name    | pooling                                   | agents              |
|---------|-------------------------------------------|---------------------|
| lstm    | none                                      | pedestrians         |
| o-lstm  | occupancy grid (neighbour counts per cell) | pedestrians         |
| s-lstm  | social grid (sum of neighbour hidden states per cell) | pedestrians |
| sg-lstm | social grid over entities                 | groups + singles    |
"""

from training.models.backbone import BackboneConfig, TrajectoryLSTM

MODEL_NAMES = ("lstm", "o-lstm", "s-lstm", "sg-lstm")
POOLING = {"lstm": "none", "o-lstm": "occupancy", "s-lstm": "social", "sg-lstm": "social"}


def build_model(name: str, config: BackboneConfig | None = None) -> TrajectoryLSTM:
    if name not in POOLING:
        raise ValueError(f"unknown model {name!r}; choose one of {', '.join(MODEL_NAMES)}")
    base = config or BackboneConfig()
    if base.pooling != POOLING[name]:
        base = base.replace(pooling=POOLING[name])
    return TrajectoryLSTM(base)


__all__ = ["BackboneConfig", "TrajectoryLSTM", "build_model", "MODEL_NAMES", "POOLING"]
