"""The detector: float checkpoint -> int8 edge detector file, its ONNX graphs, its runtime bench."""
