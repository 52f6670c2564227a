"""Synthetic crowd scenes for timing benchmarks (NumPy only).

n pedestrians at the density of the busiest univ frames (about 0.1 per m^2),
40 % of them in groups of 2 to 4 walking side by side at a shared velocity,
the rest alone; 0.4 s steps. Labels are known: -1 for people alone.
"""

from __future__ import annotations

import numpy as np

DENSITY_PER_M2 = 0.1


def synthetic_scene(n: int, obs_len: int = 8, dt_s: float = 0.4, group_fraction: float = 0.4,
                    seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Returns (obs_m (n, obs_len, 2), labels (n,))."""
    if n < 1:
        raise ValueError("a synthetic scene needs at least one pedestrian")
    rng = np.random.default_rng(seed)
    side_m = float(np.sqrt(n / DENSITY_PER_M2))
    labels = -np.ones(n, np.int64)
    obs = np.zeros((n, obs_len, 2))
    t = np.arange(obs_len)[None, :, None] * dt_s
    i, label = 0, 0
    n_grouped = int(round(group_fraction * n))
    while i < n:
        size = int(rng.integers(2, 5)) if i < n_grouped else 1
        size = min(size, n - i) if i < n_grouped else 1
        start = rng.uniform(0, side_m, 2)
        speed = rng.uniform(0.6, 1.5)
        heading = rng.uniform(-np.pi, np.pi)
        vel = speed * np.array([np.cos(heading), np.sin(heading)])
        side = np.array([-vel[1], vel[0]]) / speed
        for k in range(size):
            offset = side * 0.7 * (k - (size - 1) / 2)
            obs[i] = start + offset + t[0] * vel + rng.normal(0, 0.03, (obs_len, 2))
            labels[i] = label if size > 1 else -1
            i += 1
        label += size > 1
    return obs, labels
