"""The learned trajectory predictors: training, checkpoints, ADE/FDE evaluation (PyTorch and the int8 runtime)."""
