"""Float checkpoints -> int8 edge model files, their ONNX exports, parity and runtime benchmarks.

predictor/: convert (tensors + meta, deterministic), calibrate (int8 activation ranges), fake_quant (PyTorch
reference of edge.int8_scheme, parity tests only), onnx_export (float / QDQ graphs), parity (`sgnav quantize
parity`), runtimes (one model, six runtimes, for the bench). detector/: convert, onnx_export, bench (`sgnav bench
runtime --detector`). At the top: cli (`sgnav quantize`) and bench_runtime (`sgnav bench runtime`).
"""
