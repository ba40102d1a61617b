"""ROS 2 nodes: thin wrappers (parameters, topics, diagnostics) around the core.

The only layer that imports rclpy. Each node is a class that can be composed into one
process (``bringup``) or run alone through its console script.
"""
