"""Constant-velocity Kalman filter for a batch of 2-D tracks, in place on preallocated arrays.

State per track [x, y, vx, vy] (metres, m/s), covariance (4, 4). Motion: constant velocity driven by white
acceleration noise of spectral density q = accel_std_mps2^2 (m^2/s^3), so the filter behaves the same at
any frame rate; per axis over dt

    F = [[1, dt], [0, 1]],  Q = q [[dt^3 / 3, dt^2 / 2], [dt^2 / 2, dt]]

Measurement: position only, noise std meas_std_m on each axis: one number for every measurement, or
one per measurement (a tracker fed by several sensors). NumPy only.
"""

from __future__ import annotations

import numpy as np


def predict(x: np.ndarray, p: np.ndarray, dt_s: float, accel_std_mps2: float) -> None:
    """x (k, 4), p (k, 4, 4): advance every row by dt_s, in place."""
    if dt_s <= 0.0 or x.shape[0] == 0:
        return
    x[:, 0:2] += dt_s * x[:, 2:4]
    q = accel_std_mps2 * accel_std_mps2
    # P <- F P F^T + Q with F = [[I, dt I], [0, I]], written out by blocks (no (4, 4) matmul per track)
    pp, pv, vv = p[:, 0:2, 0:2], p[:, 0:2, 2:4], p[:, 2:4, 2:4]
    pv_t = np.swapaxes(pv, 1, 2)
    new_pp = pp + dt_s * (pv + pv_t) + dt_s * dt_s * vv
    new_pv = pv + dt_s * vv
    eye = np.eye(2)
    p[:, 0:2, 0:2] = new_pp + (q * dt_s**3 / 3.0) * eye
    p[:, 0:2, 2:4] = new_pv + (q * dt_s**2 / 2.0) * eye
    p[:, 2:4, 0:2] = np.swapaxes(p[:, 0:2, 2:4], 1, 2)
    p[:, 2:4, 2:4] = vv + (q * dt_s) * eye


def mahalanobis2(
    x: np.ndarray, p: np.ndarray, z: np.ndarray, meas_std_m: float | np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Squared Mahalanobis distance (k, n) and Euclidean distance (k, n) of detections z (n, 2) to tracks;
    meas_std_m: a number, or (n,) one per detection."""
    var = _variance(meas_std_m, z.shape[0])[None, :]  # (1, n)
    s_xx = p[:, 0, 0, None] + var  # (k, n)
    s_yy = p[:, 1, 1, None] + var
    s_xy = p[:, 0, 1, None]
    det = s_xx * s_yy - s_xy * s_xy  # (k, n) > 0: P is positive definite and R adds to it
    dx = z[None, :, 0] - x[:, 0, None]  # (k, n)
    dy = z[None, :, 1] - x[:, 1, None]
    d2 = (dx * dx * s_yy - 2.0 * dx * dy * s_xy + dy * dy * s_xx) / det
    return d2, np.hypot(dx, dy)


def update(x: np.ndarray, p: np.ndarray, z: np.ndarray, meas_std_m: float | np.ndarray) -> None:
    """x (k, 4), p (k, 4, 4) corrected in place by one position measurement each, z (k, 2); meas_std_m: a
    number, or (k,) one per measurement."""
    if x.shape[0] == 0:
        return
    var = _variance(meas_std_m, x.shape[0])
    s = p[:, 0:2, 0:2] + var[:, None, None] * np.eye(2)  # (k, 2, 2)
    det = s[:, 0, 0] * s[:, 1, 1] - s[:, 0, 1] * s[:, 1, 0]
    s_inv = np.empty_like(s)
    s_inv[:, 0, 0] = s[:, 1, 1] / det
    s_inv[:, 1, 1] = s[:, 0, 0] / det
    s_inv[:, 0, 1] = -s[:, 0, 1] / det
    s_inv[:, 1, 0] = -s[:, 1, 0] / det
    gain = p[:, :, 0:2] @ s_inv  # (k, 4, 2)
    innovation = z - x[:, 0:2]  # (k, 2)
    x += np.einsum("kij,kj->ki", gain, innovation)
    p -= gain @ p[:, 0:2, :]  # (I - K H) P
    p[:] = 0.5 * (p + np.swapaxes(p, 1, 2))  # keep it symmetric


def initial_covariance(k: int, meas_std_m: float | np.ndarray, speed_std_mps: float) -> np.ndarray:
    """(k, 4, 4) covariance of tracks born from one detection each (meas_std_m: a number or (k,)) with an
    unknown velocity."""
    p = np.zeros((k, 4, 4))
    p[:, 0, 0] = p[:, 1, 1] = _variance(meas_std_m, k)
    p[:, 2, 2] = p[:, 3, 3] = speed_std_mps**2
    return p


def _variance(meas_std_m: float | np.ndarray, n: int) -> np.ndarray:
    """(n,) measurement variances from one std for all or one std per measurement."""
    return np.square(np.broadcast_to(np.asarray(meas_std_m, dtype=np.float64), (n,)))
