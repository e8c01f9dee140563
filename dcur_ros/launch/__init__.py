"""Launching runs: the process environment, the supervisor, and the in-process and ROS launchers."""
