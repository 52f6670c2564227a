"""Evaluation data: the two protocols and Social-GAN windows, the agents a model runs on, `sgnav data`."""
