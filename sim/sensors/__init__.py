"""What the robot senses in the sim: the head RGB-D camera, recordings, the projection check."""
