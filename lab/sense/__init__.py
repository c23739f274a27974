"""Perception: the robot's cameras rendered with OpenCV and the colour-blob vision features."""
