"""Conversions between core types and ROS 2 messages (metres at the ROS side, mm in the core).

Only this package and ``stent_instantiation.nodes`` may import ROS message packages.
"""
