"""The GVO controller: car-like kinematics, obstacles from predictions, collision check, the command."""
