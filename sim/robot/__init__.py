"""The simulated Go2: model, world, motor drivers, the low-level seam and the firmware running on it."""
