"""The ROS 2 subcommands of ``stent-instantiation`` (``bringup``, ``record-sim``, ``play``).

Their modules import rclpy only when a subcommand runs, so the rest of the command line
works where ROS 2 is not installed; there these subcommands exit with a clear message.
"""

from __future__ import annotations

import argparse
from typing import Any

# (name, help, module, add-arguments function, run function)
_COMMANDS = (
    (
        "bringup",
        "run the whole ROS 2 graph in one process",
        "stent_instantiation.nodes.bringup",
        "add_bringup_arguments",
        "run_bringup",
    ),
    (
        "record-sim",
        "record a simulated fluoroscopy stream as a rosbag2 MCAP",
        "stent_instantiation.nodes.tools.bag_record",
        "add_record_sim_arguments",
        "run_record_sim",
    ),
    (
        "play",
        "publish a bag into a running ROS 2 graph",
        "stent_instantiation.nodes.tools.bag_play",
        "add_play_arguments",
        "run_play",
    ),
)


def import_ros_module(name: str) -> Any:
    """Import a module that needs ROS 2; exit with a clear message where it is missing."""
    import importlib

    try:
        return importlib.import_module(name)
    except ImportError as exc:
        raise SystemExit(
            f"stent-instantiation: error: this subcommand needs ROS 2 Jazzy (rclpy) and "
            f"rosbags: pip install 'stent_instantiation[ros]' ({exc})"
        ) from exc


#: The subcommand names.
NAMES = tuple(c[0] for c in _COMMANDS)


def add_subcommands(sub: Any, full: bool = True) -> None:
    """Add the ROS subcommands to the ``stent-instantiation`` sub-parsers ``sub``.

    ``full=False`` adds them by name only, without importing rclpy (about 1 s): for a
    command line that runs another subcommand.
    """
    for name, text, module, add_args, run in _COMMANDS:
        p = sub.add_parser(name, help=text)
        try:
            if not full:
                raise SystemExit
            getattr(import_ros_module(module), add_args)(p)
        except SystemExit:
            # Not needed now, or ROS missing: keep the subcommand, fail when it is run.
            p.add_argument("rest", nargs=argparse.REMAINDER)
        p.set_defaults(func=_runner(module, run))


def _runner(module: str, run: str) -> Any:
    def call(args: argparse.Namespace) -> int:
        return int(getattr(import_ros_module(module), run)(args))

    return call
