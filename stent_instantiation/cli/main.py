"""The ``stent-instantiation`` command (one command, subcommands; ``--help`` on each).

:func:`build_parser` puts the command groups together in the order ``--help`` lists
them; each group's options and its run function are in its own module (``cli.design``,
``cli.simulate``, ``cli.solve``, ``cli.detect``, ``cli.evaluate``, ``cli.ros``,
``cli.demo``). :func:`main` is the console script (``setup.py``): it parses and runs
inside the error boundary (:mod:`stent_instantiation.cli.boundary`), so that every
failure is one line on stderr and an exit status (:data:`EXIT_STATUS_HELP`).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from stent_instantiation import __version__
from stent_instantiation.cli import ros as ros_commands
from stent_instantiation.cli.arguments import (
    EXIT_BAD_INPUT,
    EXIT_STATUS_HELP,
    CommandParser,
    add_design_and_carm,
    add_scene_arguments,
)
from stent_instantiation.cli.boundary import run_guarded
from stent_instantiation.cli.demo import add_demo_command
from stent_instantiation.cli.design import add_design_commands
from stent_instantiation.cli.detect import add_detect_command
from stent_instantiation.cli.evaluate import add_evaluate_command
from stent_instantiation.cli.simulate import add_simulate_command
from stent_instantiation.cli.solve import add_solve_command

# add_design_and_carm and add_scene_arguments are imported from here by ``record-sim``
# (nodes.tools.bag_record), which builds its options like ``simulate``.
__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_STATUS_HELP",
    "add_design_and_carm",
    "add_scene_arguments",
    "build_parser",
    "main",
]


def _command_word(args: Sequence[str]) -> str | None:
    """The first argument that is not an option (the subcommand), None if there is none."""
    return next((a for a in args if not a.startswith("-")), None)


def build_parser(argv: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The argument parser of the ``stent-instantiation`` command.

    The ROS subcommands' options (which import rclpy) are only built when ``argv`` (None:
    ``sys.argv[1:]``) asks for one of them or for help. Its errors raise
    :class:`~stent_instantiation.errors.UsageError` (:class:`CommandParser`).
    """
    parser = CommandParser(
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
    word = _command_word(args)
    wanted = word in ros_commands.NAMES or word is None
    ros_commands.add_subcommands(sub, full=wanted)
    add_demo_command(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point: parse ``argv`` (None: ``sys.argv[1:]``), run the command.

    Nothing is raised: returns the exit status (0 done, 1 internal error, 2 bad input,
    130 interrupted; :data:`EXIT_STATUS_HELP`), with the reason on one line of stderr.
    ``--debug`` anywhere on the command line prints the traceback of an internal error.
    """
    args = list(sys.argv[1:] if argv is None else argv)

    def command() -> int:
        options = build_parser(args).parse_args(args)
        return options.func(options)

    return run_guarded(command, debug="--debug" in args)


if __name__ == "__main__":
    sys.exit(main())
