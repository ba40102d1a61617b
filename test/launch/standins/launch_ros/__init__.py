"""Stand-in for ROS 2's ``launch_ros`` package (tests only; see ../README.md)."""

from launch_ros import actions, substitutions

__all__ = ["actions", "substitutions"]
