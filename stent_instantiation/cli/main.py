"""The ``stent-instantiation`` command (one command, subcommands; ``--help`` on each).

:func:`build_parser` puts the command groups together in the order ``--help`` lists
them; each group's options and its run function are in its own module (``cli.design``,
``cli.simulate``, ``cli.solve``, ``cli.detect``, ``cli.evaluate``, ``cli.ros``,
``cli.demo``). :func:`main` is the console script (``setup.py``).
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence

from stent_instantiation import __version__
from stent_instantiation.cli import ros as ros_commands
from stent_instantiation.cli.arguments import (
    EXIT_BAD_INPUT,
    add_design_and_carm,
    add_scene_arguments,
)
from stent_instantiation.cli.demo import add_demo_command
from stent_instantiation.cli.design import add_design_commands
from stent_instantiation.cli.detect import add_detect_command
from stent_instantiation.cli.evaluate import add_evaluate_command
from stent_instantiation.cli.simulate import add_simulate_command
from stent_instantiation.cli.solve import add_solve_command
from stent_instantiation.errors import StentInstantiationError

# add_design_and_carm and add_scene_arguments are imported from here by ``record-sim``
# (nodes.tools.bag_record), which builds its options like ``simulate``.
__all__ = ["EXIT_BAD_INPUT", "add_design_and_carm", "add_scene_arguments", "build_parser", "main"]


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser of the ``stent-instantiation`` command.

    The ROS subcommands' options (which import rclpy) are only built when ``argv`` (None:
    ``sys.argv[1:]``) asks for one of them or for help.
    """
    parser = argparse.ArgumentParser(
        prog="stent-instantiation",
        description="3D shape instantiation of fenestrated stent grafts from fluoroscopy.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    add_design_commands(sub)
    add_simulate_command(sub)
    add_solve_command(sub)
    add_detect_command(sub)
    add_evaluate_command(sub)
    args = list(sys.argv[1:] if argv is None else argv)
    wanted = (
        any(a in ros_commands.NAMES for a in args[:1]) or not args or args[0] in ("-h", "--help")
    )
    ros_commands.add_subcommands(sub, full=wanted)
    add_demo_command(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit status (2 on bad input, with the reason on stderr)."""
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except (StentInstantiationError, FileNotFoundError, ValueError) as exc:
        print(f"stent-instantiation: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:  # the reader went away (| head): not an error of ours
        sys.stdout = open(os.devnull, "w")  # silences the flush at exit
        return 0


if __name__ == "__main__":
    sys.exit(main())
