"""The ``stent-instantiation`` command: one module per command group.

May import: every core package; the ROS subcommands import ``nodes`` lazily, only when
they run (``cli.ros``).
"""
