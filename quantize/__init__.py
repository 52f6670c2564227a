"""Float checkpoints -> int8 edge model files, their ONNX exports, parity and runtime benchmarks.

cli (`sgnav quantize`), convert (tensors + meta, deterministic), calibrate (int8 activation ranges),
fake_quant (PyTorch reference of edge.int8_scheme, parity tests only), onnx_export (float / QDQ graphs),
parity (`sgnav quantize parity`), edge_eval (`sgnav eval --runtime edge`), runtimes + bench_runtime
(`sgnav bench runtime`).
"""
