"""Recorded worlds the pipeline and the sim can be fed from; NumPy only, so every layer may read them.

    recording   RGB-D sequences with odometry and optional people (`edge-run --replay DIR`)
    ethucy      the real ETH/UCY data: Social-GAN leave-one-out splits, raw BIWI/UCY scenes and groups
    crowd       a raw scene on a regular 0.4 s grid, the crossings drawn through it, the episode rules
"""
