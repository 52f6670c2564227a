"""The gait controller: VelocityCommand + LowState -> LowCmd (stand, trot and their building blocks)."""
