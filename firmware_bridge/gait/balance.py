"""Stance-force distribution: one desired body wrench -> ground reaction forces at the stance feet.

Minimises  sum_k s_k (A f - W)_k^2 + alpha |f|^2  over the forces of the stance
feet, where A maps the four foot forces (12,) to the net force and the torque
about the centre of mass (6,). Swing feet are left out exactly by the
push-through form

    f = C A^T (A C A^T + alpha S^-1)^-1 W,     C = diag(stance mask)

so one 6x6 solve serves every contact pattern. The result is then clipped to
a friction cone (mu) and a normal-force range, in the world frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from firmware_bridge.config import FrozenConfig, require_positive
from firmware_bridge.errors import ConfigError


@dataclass(frozen=True)
class BalanceConfig(FrozenConfig):
    friction_mu: float = 0.5
    normal_min_n: float = 3.0  # a stance foot always presses a little
    normal_max_n: float = 220.0
    regularisation: float = 1e-4  # alpha
    wrench_weights: tuple[float, float, float, float, float, float] = (1.0, 1.0, 1.0, 20.0, 20.0, 10.0)

    def __post_init__(self) -> None:
        require_positive(
            "BalanceConfig",
            friction_mu=self.friction_mu,
            normal_max_n=self.normal_max_n,
            regularisation=self.regularisation,
        )
        if len(self.wrench_weights) != 6 or min(self.wrench_weights) <= 0:
            raise ConfigError(f"BalanceConfig.wrench_weights must be 6 numbers > 0, got {self.wrench_weights}")
        if not 0.0 <= self.normal_min_n < self.normal_max_n:
            raise ConfigError("BalanceConfig: need 0 <= normal_min_n < normal_max_n")


class ForceDistributor:
    """Preallocated A matrix; `solve` is called once per control period."""

    def __init__(self, config: BalanceConfig | None = None) -> None:
        self.config = config or BalanceConfig()
        c = self.config
        self._a = np.zeros((6, 12))  # (6, 12) wrench map, force rows fixed
        for leg in range(4):
            self._a[0:3, 3 * leg : 3 * leg + 3] = np.eye(3)
        self._slack = np.diag(c.regularisation / np.asarray(c.wrench_weights, dtype=float))  # (6, 6)
        self._mask12 = np.zeros(12)  # (12,)

    def solve(self, wrench: np.ndarray, arm_m: np.ndarray, stance: np.ndarray) -> np.ndarray:
        """Foot forces (4, 3), world frame, on the robot, for `wrench` (6,) = (force, torque about the CoM),
        lever arms `arm_m` (4, 3) from the CoM to each contact (world orientation), `stance` (4,) bool."""
        a = self._a
        x, y, z = arm_m[:, 0], arm_m[:, 1], arm_m[:, 2]
        # torque rows: skew(arm) per leg, columns (fx, fy, fz)
        a[3, 1::3] = -z
        a[3, 2::3] = y
        a[4, 0::3] = z
        a[4, 2::3] = -x
        a[5, 0::3] = -y
        a[5, 1::3] = x
        mask = self._mask12
        mask.reshape(4, 3)[:] = stance[:, None]
        ac = a * mask  # (6, 12)
        lam = np.linalg.solve(ac @ a.T + self._slack, wrench)  # (6,)
        f = (ac.T @ lam).reshape(4, 3)  # (4, 3)
        c = self.config
        fz = np.where(stance, np.minimum(np.maximum(f[:, 2], c.normal_min_n), c.normal_max_n), 0.0)
        tangential = np.hypot(f[:, 0], f[:, 1])
        scale = np.minimum(1.0, c.friction_mu * fz / np.maximum(tangential, 1e-9))
        f[:, 0] *= scale
        f[:, 1] *= scale
        f[:, 2] = fz
        return f
