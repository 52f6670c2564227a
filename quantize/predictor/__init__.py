"""The learned predictors: checkpoint -> int8 model file, calibration, fake-quant reference, ONNX, parity."""
