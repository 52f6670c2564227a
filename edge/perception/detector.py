"""The edge detector: an int8 detector file run with NumPy alone, one camera frame per call.

    det = Detector.load("models/detector.sgm")
    dets = det.detect(rgb, depth_m)      # rgb (H, W, 3) uint8, depth_m (H, W) float32 metres or None
    head = det.forward(rgb, depth_m)     # (10, Hg, Wg) float32 raw head output (what decode reads)

How a frame runs (activations channels-last, (rows, cols, channels), every buffer allocated at load):
  - the input is written into the stem's zero-padded buffer, which alone is planar (C, H + 2, W + 2)
    (RGB * 1/255, depth / scale, edge.perception.detector_input's rule, so it equals the training tensor bit for bit);
  - each 3x3 conv: im2col as ONE copy from a strided view of the padded input (for a fixed kernel
    row ky, the kx * C_in values of an output pixel are contiguous in the padded buffer; the stem,
    with 3-4 channels, builds the matrix transposed from its planes, see `_im2col`), then one
    float32 BLAS sgemm (rows = output pixels, K = 9 * C_in + 1) with the dequantised (scale * Wq)
    weights and the bias as their last row (the im2col buffer's last column is a constant 1), then
    ReLU written into the interior of the next conv's padded buffer (whose border stays zero);
  - SPP: the last backbone conv writes block 0 of the (Hg * Wg, 4 * C) concat buffer; each max-pool is
    a separable running max (rows, then columns; a window of k in ceil(log2 k) + 1 passes by doubling)
    computed from the previous, smaller pool
    (pool_b = pool_{b - a + 1}(pool_a) exactly, as SPPF), padding 0 (inputs are >= 0 after ReLU, and
    the centre is in every window, so a zero border never wins where the -inf of max_pool2d would not);
  - neck (1x1) and out (1x1) are plain products; decode (edge.perception.detector_decode) runs on the head.

int8 activations (files written with --activations int8): each conv's input (all but the stem's)
is quantised with its calibrated scale s_x when the previous layer writes it (clip(rint(relu(y) / s_x),
0, 127)); max-pool commutes with that rounding, so SPP pools integers; the product of integer-valued
float32 arrays is exact (K * 127^2 < 2^24, checked at load); y = acc * (s_x * scale[o]) + b.

Bad input is refused with DetectorInputError naming the problem; non-finite or <= 0 depth is no
return (0). The head is checked finite before decoding.
"""

from __future__ import annotations

import os

import numpy as np
from numpy.lib.stride_tricks import as_strided

from edge.int8_scheme import QMAX, dequantize_weight, inverse_scale
from edge.model_file import ModelFile, ModelFileError, decode_model_bytes, read_model_bytes
from edge.perception.detector_config import OUT_CHANNELS, ConvSpec, Detections, conv_layout
from edge.perception.detector_decode import DecodeConfig, decode
from edge.perception.detector_file import check_meta, file_schema, tensor_layout
from edge.perception.detector_input import RGB_SCALE, check_frame, depth_scale

TRANSPOSED_IM2COL_MIN_C = 8  # convs with fewer input channels build their im2col matrix transposed


class _Conv:
    """One conv's weights (K, C_out) float32, per-channel output scale (int8 mode) and bias."""

    def __init__(self, spec: ConvSpec, w: np.ndarray, out_scale: np.ndarray | None, bias: np.ndarray):
        self.spec = spec
        self.out_scale = out_scale  # (C_out,) float32 s_x * scale, int8 mode only
        self.bias = bias  # (C_out,) float32
        # float activations, 3x3: the bias is the last row of w, the im2col buffer's last column is 1
        self.bias_in_w = out_scale is None and spec.kernel == 3
        self.w = np.ascontiguousarray(np.vstack([w, bias[None]])) if self.bias_in_w else w  # (K [+ 1], C_out)


class Detector:
    """One edge detector (see the module docstring)."""

    def __init__(self, model_file: ModelFile, decode_config: DecodeConfig | None = None):
        where = model_file.path
        config, file_decode, mode, act_scales = check_meta(model_file.meta, where)
        self.config = config
        self.decode_config = decode_config or file_decode
        self.activations = mode
        self.meta = model_file.meta
        self.sha256 = model_file.sha256
        self.path = where
        self._prepare(model_file.tensors, act_scales, where)
        self._allocate()

    @classmethod
    def load(cls, path: str | os.PathLike, decode_config: DecodeConfig | None = None) -> Detector:
        """Read, validate (format, layout, meta, exact tensor set and shapes) and prepare a detector file."""
        return cls.from_bytes(read_model_bytes(path), os.fspath(path), decode_config)

    @classmethod
    def from_bytes(cls, blob: bytes, where: str = "<bytes>", decode_config: DecodeConfig | None = None) -> Detector:
        first = decode_model_bytes(blob, where=where)  # format and checksum; then the layout named by the meta
        config, _, _, _ = check_meta(first.meta, where)
        return cls(decode_model_bytes(blob, where=where, expect=file_schema(config)), decode_config)

    # ---------------------------------------------------------------- setup

    def _prepare(self, tensors: dict[str, np.ndarray], act_scales: dict[str, float], where: str) -> None:
        layout = tensor_layout(self.config)
        if set(tensors) != set(layout):
            raise ModelFileError(f"{where}: tensors {sorted(tensors)} differ from the layout {sorted(layout)}")
        for name, (_, shape) in layout.items():
            if tensors[name].shape != shape:
                raise ModelFileError(f"{where}: tensor {name!r} has shape {tensors[name].shape}, expected {shape}")
        self.specs = conv_layout(self.config)
        int8 = self.activations == "int8"
        self._convs: list[_Conv] = []
        self._in_scale: dict[str, np.float32] = {}  # conv -> 1 / s_x of its input (int8 mode)
        for spec in self.specs:
            q, s, b = (tensors[f"{spec.name}.{k}"] for k in ("weight_q", "weight_scale", "bias"))
            if int8 and spec.name != "stem":
                s_x = np.float32(act_scales[spec.name])
                self._in_scale[spec.name] = inverse_scale(s_x)
                w = np.ascontiguousarray(np.asarray(q, np.float32).T)  # (K, C_out) integer values
                out_scale = (s_x * np.asarray(s, np.float32)).astype(np.float32)
            else:
                w = np.ascontiguousarray(dequantize_weight(q, s).T)  # (K, C_out)
                out_scale = None
            self._convs.append(_Conv(spec, w, out_scale, np.asarray(b, np.float32).copy()))

    def _allocate(self) -> None:
        """Padded input buffer per 3x3 conv, im2col and product buffers, the SPP concat buffer."""
        c = self.config
        h, w = c.height_px, c.width_px
        self._plan = []  # per conv: (conv, padded input or None, im2col or None, out (rows, C_out), (Ho, Wo))
        n_back = len(c.widths) + c.extra_convs
        for conv in self._convs:
            spec = conv.spec
            ho, wo = h // spec.stride, w // spec.stride
            pad = None
            im2col = None
            if spec.kernel == 3 and not self._plan:  # the stem: its input is written planar (see _write_input)
                pad = np.zeros((spec.in_channels, h + 2, w + 2), np.float32)  # (C_in, H + 2, W + 2)
                im2col = self._im2col(pad, spec, conv.w.shape[0], planar=True)
            elif spec.kernel == 3:
                pad = np.zeros((h + 2, w + 2, spec.in_channels), np.float32)  # (H + 2, W + 2, C_in)
                im2col = self._im2col(pad, spec, conv.w.shape[0])
            out = np.empty((ho * wo, spec.out_channels), np.float32)  # (Ho * Wo, C_out)
            self._plan.append((conv, pad, im2col, out, (ho, wo)))
            h, w = ho, wo
        hg, wg = c.grid_hw
        cb = c.widths[-1]
        self._spp = np.empty((hg * wg, c.spp_channels), np.float32)  # (Hg * Wg, (1 + pools) * C)
        self._pools = self._pool_steps()
        r_max = max((k // 2 for _, k in self._pools), default=0)
        self._pool_pad = np.zeros((hg + 2 * r_max, wg + 2 * r_max, cb), np.float32)  # zero border
        self._pool_rows = np.empty((hg, wg + 2 * r_max, cb), np.float32)
        self._pool_scratch = [np.empty(self._pool_pad.size, np.float32) for _ in range(2)]
        self._head = np.empty((OUT_CHANNELS, hg, wg), np.float32)  # (10, Hg, Wg)
        self._rgb_f = np.empty((c.height_px, c.width_px, 3), np.float32)  # the frame's RGB as float32
        self._n_back = n_back

    def _pool_steps(self) -> list[tuple[int, int]]:
        """Per SPP pool (in concat order): (source block, window). A pool at least as large as the one
        before it is computed from that one (pool_b = pool_{b - a + 1}(pool_a)), otherwise from block 0."""
        steps, prev = [], 1
        for b, k in enumerate(self.config.spp_pools, start=1):
            steps.append((b - 1, k - prev + 1) if k >= prev else (0, k))
            prev = k
        return steps

    @staticmethod
    def _im2col(pad: np.ndarray, spec: ConvSpec, k_rows: int,
                planar: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(destination, source view, A) of one conv's im2col: np.copyto(destination, source), then
        out = A @ w with A (Ho * Wo, k_rows) holding row (y, x) = pad[s*y + ky, s*x + kx, c] at column
        (ky * 3 + kx) * C + c, and a constant 1 in column 9 * C (the bias row of w) when k_rows = 9 * C + 1.

        pad is (H + 2, W + 2, C), or (C, H + 2, W + 2) when planar (the stem, whose input is written planar
        because filling 3-4 interleaved channels from the camera's (H, W, 3) bytes was the slowest step of
        a frame: measured 0.44 vs 0.15 ms).
        Channels-last with C >= TRANSPOSED_IM2COL_MIN_C: A is a row-major buffer filled from a
        (Ho, Wo, 3, 3 * C) view (for a fixed ky the 3 * C values of an output pixel are contiguous in pad).
        Otherwise a (k_rows, Ho * Wo) buffer filled from a (3, 3, C, Ho, Wo) view (long inner runs over x),
        used transposed (BLAS takes it as is); measured 1.7x faster for C = 3."""
        if planar:
            ch, hp, wp = pad.shape
            row, col, chan = wp, 1, hp * wp  # element strides of y, x, c in pad
        else:
            hp, wp, ch = pad.shape
            row, col, chan = wp * ch, ch, 1
        s, e, k = spec.stride, pad.itemsize, spec.k_in
        ho, wo = (hp - 2) // s, (wp - 2) // s
        if not planar and ch >= TRANSPOSED_IM2COL_MIN_C:
            cols = np.ones((ho * wo, k_rows), np.float32)  # (Ho * Wo, 9 * C [+ 1])
            src = as_strided(
                pad, shape=(ho, wo, 3, 3 * ch), strides=(s * row * e, s * col * e, row * e, e), writeable=False
            )
            return cols[:, :k].reshape(ho, wo, 3, 3 * ch), src, cols
        cols_t = np.ones((k_rows, ho * wo), np.float32)  # (9 * C [+ 1], Ho * Wo)
        strides = tuple(v * e for v in (row, col, chan, s * row, s * col))
        src = as_strided(pad, shape=(3, 3, ch, ho, wo), strides=strides, writeable=False)
        return cols_t[:k].reshape(3, 3, ch, ho, wo), src, cols_t.T

    # ---------------------------------------------------------------- running

    def _emit(self, out: np.ndarray, conv: _Conv, dst: np.ndarray, next_name: str | None) -> None:
        """out (rows, C) = acc -> dst (Ho, Wo, C) view: rescale (int8), bias, ReLU, quantise for the next conv."""
        if conv.out_scale is not None:
            np.multiply(out, conv.out_scale, out=out)
        if not conv.bias_in_w:
            np.add(out, conv.bias, out=out)
        src = out.reshape(dst.shape)
        inv = self._in_scale.get(next_name) if next_name else None
        if inv is None:
            np.maximum(src, 0.0, out=dst)
        else:
            np.multiply(src, inv, out=src)
            np.rint(src, out=src)
            np.clip(src, 0.0, QMAX, out=dst)

    def _max_pool(self, src: np.ndarray, k: int, dst: np.ndarray) -> None:
        """dst (Hg, Wg, C) = k x k max-pool, stride 1, of src (Hg, Wg, C) >= 0 (zero padding)."""
        r = k // 2
        hg, wg, _ = src.shape
        pad = self._pool_pad
        r0 = (pad.shape[0] - hg) // 2
        inner = pad[r0 - r : r0 + hg + r, r0 - r : r0 + wg + r]  # (Hg + 2r, Wg + 2r, C), border zero
        inner[r : r + hg, r : r + wg] = src
        rows = self._pool_rows[:, : wg + 2 * r]
        self._window_max(inner, 0, k, rows)
        self._window_max(rows, 1, k, dst)

    def _window_max(self, a: np.ndarray, axis: int, k: int, out: np.ndarray) -> None:
        """out[i] = max(a[i : i + k]) along axis 0 or 1 (a is k - 1 longer there), by doubling: after
        log2(k) passes cur[i] = max(a[i : i + span]), then one pass of two overlapping spans."""

        def part(x: np.ndarray, lo: int, hi: int) -> np.ndarray:
            return x[lo:hi] if axis == 0 else x[:, lo:hi]

        n = a.shape[axis] - k + 1
        cur, span, flip = a, 1, 0
        while 2 * span <= k:
            length = cur.shape[axis] - span
            shape = list(cur.shape)
            shape[axis] = length
            nxt = self._pool_scratch[flip][: int(np.prod(shape))].reshape(shape)
            np.maximum(part(cur, 0, length), part(cur, span, span + length), out=nxt)
            cur, span, flip = nxt, 2 * span, 1 - flip
        if span == k:
            np.copyto(out, part(cur, 0, n))
        else:
            np.maximum(part(cur, 0, n), part(cur, k - span, k - span + n), out=out)

    def _write_input(self, rgb: np.ndarray, depth_m: np.ndarray | None) -> None:
        interior = self._plan[0][1][:, 1:-1, 1:-1]  # (C, H, W) planes of the stem's padded input
        rgb_f = self._rgb_f
        np.multiply(rgb, RGB_SCALE, out=rgb_f, dtype=np.float32)  # contiguous, then one plane-wise copy
        np.copyto(interior[:3], rgb_f.transpose(2, 0, 1))
        if self.config.in_channels == 4:
            d = interior[3]
            np.multiply(depth_m, depth_scale(self.config), out=d)
            d[~(np.isfinite(depth_m) & (depth_m > 0))] = 0.0

    def forward(self, rgb: np.ndarray, depth_m: np.ndarray | None = None) -> np.ndarray:
        """(10, Hg, Wg) float32 raw head output of one frame (a buffer reused by the next call: copy to keep)."""
        c = self.config
        check_frame(rgb, depth_m, c)
        self._write_input(rgb, depth_m)
        hg, wg = c.grid_hw
        n = len(self._plan)
        spp3 = self._spp.reshape(hg, wg, -1)
        cb = c.widths[-1]
        for i, (conv, _, im2col, out, (ho, wo)) in enumerate(self._plan):
            name = conv.spec.name
            if im2col is not None:
                dst, src, a = im2col
                np.copyto(dst, src)
                np.matmul(a, conv.w, out=out)
            elif name == "neck":
                np.matmul(self._spp, conv.w, out=out)
            else:  # "out": input is the head conv's output
                np.matmul(self._plan[i - 1][3], conv.w, out=out)
            nxt = self._plan[i + 1] if i + 1 < n else None
            if i == n - 1:  # the head output: no ReLU ("out" is 1x1: its bias is never folded into w)
                if conv.out_scale is not None:
                    np.multiply(out, conv.out_scale, out=out)
                np.add(out, conv.bias, out=out)
                np.copyto(self._head, out.T.reshape(self._head.shape))
            elif i == self._n_back - 1:  # into block 0 of the SPP buffer, then the pools
                self._emit(out, conv, spp3[:, :, :cb], "neck")
                for b, (src, window) in enumerate(self._pools, start=1):
                    self._max_pool(spp3[:, :, src * cb : (src + 1) * cb], window, spp3[:, :, b * cb : (b + 1) * cb])
            elif nxt[1] is not None:  # into the padded input of the next 3x3 conv
                self._emit(out, conv, nxt[1][1:-1, 1:-1], nxt[0].spec.name)
            else:  # the head conv feeds the 1x1 "out": in place
                self._emit(out, conv, out.reshape(ho, wo, -1), nxt[0].spec.name)
        if not np.isfinite(self._head).all():
            raise FloatingPointError(f"{self.path}: the detector head produced NaN/inf for this frame")
        return self._head

    def detect(self, rgb: np.ndarray, depth_m: np.ndarray | None = None) -> Detections:
        """Boxes of one frame after decoding and NMS, best score first (edge.perception.detector_decode)."""
        return decode(self.forward(rgb, depth_m), self.config, self.decode_config)
