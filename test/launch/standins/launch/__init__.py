"""Stand-in for ROS 2's ``launch`` package (tests only; see ../README.md)."""

from launch.action import Action
from launch.conditions import Condition
from launch.launch_context import LaunchContext, ProcessRecord
from launch.launch_description import LaunchDescription
from launch.launch_service import LaunchService
from launch.substitution import Substitution

__all__ = [
    "Action",
    "Condition",
    "LaunchContext",
    "LaunchDescription",
    "LaunchService",
    "ProcessRecord",
    "Substitution",
]
