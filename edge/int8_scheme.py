"""The one definition of the int8 arithmetic of the edge predictors (NumPy only).

`quantize/` uses it to write model files, `edge.predict.predictor` to run them, and
`quantize/predictor/fake_quant.py` mirrors it in PyTorch for the parity tests.

Weights, symmetric and per output channel (row o of a (out, in) matrix):

    scale[o] = max_k |W[o, k]| / 127          (1.0 for an all-zero row)
    Wq[o, k] = clip(rint(W[o, k] / scale[o]), -127, 127)      int8, -128 never used
    W[o, k] ~ scale[o] * Wq[o, k]

computed in float64 from the float32 checkpoint, scale stored as float32 (the
division uses the stored float32 scale, so dequantising is exactly reproducible).
Biases stay float32.

Activations, two modes (`ACTIVATION_MODES`, the file's `quant.activations`):

    "float32": y = x @ (scale * Wq)^T + b                  x float32
    "int8":    xq = clip(rint(x * (1 / s_x)), -127, 127)   one calibrated s_x per site
               y  = (xq @ Wq^T) * (s_x * scale) + b

`rint` rounds half to even (numpy.rint, torch.round). `1 / s_x` and
`s_x * scale` are float32 products formed once. In int8 mode `xq @ Wq^T` is an
integer; a float32 product computes it exactly while K * 127 * 127 < 2**24
(`MAX_EXACT_K`), which every matrix of these models satisfies (checked at load).
Sites quantised in int8 mode (`INT8_SITES`): the LSTM input embedding `e`, the
pooled-grid embedding `a` and the hidden state `h` (the input of the recurrent,
social-pooling and head matrices). The 2-wide displacement input and the
5-wide per-cell motion features stay float32 in both modes.
"""

from __future__ import annotations

import numpy as np

QMAX = 127
ACTIVATION_MODES = ("float32", "int8")
INT8_SITES = ("e", "a", "h")
MAX_EXACT_K = (1 << 24) // (QMAX * QMAX)  # 1040: largest K whose int8 dot products float32 holds exactly


def quantize_weight(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(out, in) float weights -> (Wq int8 (out, in), scale float32 (out,)), symmetric per output channel."""
    w64 = np.asarray(w, dtype=np.float64)
    if w64.ndim != 2:
        raise ValueError(f"quantize_weight needs a (out, in) matrix, got shape {w64.shape}")
    if not np.all(np.isfinite(w64)):
        raise ValueError("quantize_weight: the weights hold NaN or inf")
    amax = np.abs(w64).max(axis=1) if w64.shape[1] else np.zeros(w64.shape[0])  # (out,)
    scale = np.where(amax > 0, amax / QMAX, 1.0).astype(np.float32)  # (out,)
    q = np.clip(np.rint(w64 / scale.astype(np.float64)[:, None]), -QMAX, QMAX).astype(np.int8)
    return q, scale


def dequantize_weight(q: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(out, in) int8 and (out,) float32 -> (out, in) float32 = scale[o] * Wq[o, k], rounded once."""
    return (np.asarray(scale, np.float32)[:, None] * np.asarray(q).astype(np.float32)).astype(np.float32)


def activation_scale(amax: float) -> np.float32:
    """Calibrated absolute maximum of a site -> its float32 scale (amax / 127, never 0)."""
    amax = float(amax)
    if not np.isfinite(amax) or amax < 0:
        raise ValueError(f"activation range must be finite and >= 0, got {amax}")
    return np.float32(amax / QMAX if amax > 0 else 1.0 / QMAX)


def inverse_scale(s_x: np.float32) -> np.float32:
    return np.float32(np.float32(1.0) / np.float32(s_x))


def quantize_activation(x: np.ndarray, inv_s_x: np.float32, out: np.ndarray | None = None) -> np.ndarray:
    """float32 x -> float32 array holding the int8 values clip(rint(x / s_x), -127, 127)."""
    out = np.multiply(x, inv_s_x, out=out, dtype=np.float32)
    np.rint(out, out=out)
    np.clip(out, -QMAX, QMAX, out=out)
    return out
