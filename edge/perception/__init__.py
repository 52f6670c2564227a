"""Camera frame -> tracked people and groups: the int8 detector, projection into the robot frame, the tracker."""
