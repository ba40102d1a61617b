"""Tools around the ROS 2 graph: bag record and play, an in-process graph harness, the demo job.

May import: the core, ``msg_adapters``, ``nodes``, rclpy, rosbags.
"""
