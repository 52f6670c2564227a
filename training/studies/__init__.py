"""Benches and studies: GVO, predictor timing, fuzzing of every parser, the eth ceiling, synthetic scenes."""
