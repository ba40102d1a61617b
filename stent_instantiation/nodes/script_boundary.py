"""The node scripts' error boundary: every start-up failure becomes one line and an exit status.

The console scripts of the graph (``fluoro_ingest``, ``marker_segmentation``,
``segment_pose``, ``graft_mesh``, ``stent_instantiation_bringup``;
:mod:`stent_instantiation.nodes.bringup`) follow the command line's rules
(:mod:`stent_instantiation.cli.boundary`, which a node may not import: DESIGN.md's
package map):

- bad input, exit status 2: a
  :class:`~stent_instantiation.errors.StentInstantiationError` (a design or C-arm file
  that cannot be used, a parameter a node refuses: :class:`ParameterError`, ROS
  arguments ``rclpy.init`` refuses, such as a parameter file it cannot parse:
  :class:`RosArgumentsError`), and an ``OSError`` about a named path (a missing
  ``--params`` file): ``PROG: error: MESSAGE``;
- an internal error, exit status 1: anything else (``numpy.linalg.LinAlgError``,
  onnxruntime's errors, ...), a defect of the package: ``PROG: internal error: TYPE:
  MESSAGE (please report; rerun with --debug or STENT_INSTANTIATION_DEBUG=1 for the
  traceback)``;
- ``KeyboardInterrupt``: exit status 130.

Every message is one line of at most
:data:`~stent_instantiation.exit_status.MESSAGE_CHARS` characters (control
characters escaped). ``--debug`` on the script's command line (before ``--ros-args``)
or :data:`DEBUG_ENV` set (not ``0``) also prints the traceback of an internal error.
What ROS itself logs (rcl's "Failed to parse global arguments", a node's "configure
failed" record) still goes to the ROS log as usual.
"""

from __future__ import annotations

import contextlib
import os
import sys
import traceback
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import rclpy
from rclpy.exceptions import ParameterException

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.exit_status import (
    EXIT_BAD_INPUT,
    EXIT_INTERNAL_ERROR,
    EXIT_INTERRUPTED,
    PATH_ERRNOS,
    Failure,
    internal_error,
    one_line,
)

#: Environment variable that asks for the traceback of an internal error (as ``--debug``).
DEBUG_ENV = "STENT_INSTANTIATION_DEBUG"
_INTERNAL_HINT = f"(please report; rerun with --debug or {DEBUG_ENV}=1 for the traceback)"


class RosArgumentsError(StentInstantiationError):
    """``rclpy.init`` refused the ROS arguments (a parameter file it cannot parse, ...)."""


class ParameterError(StentInstantiationError):
    """A node refused a parameter value (its type or range) from a file or ``-p``."""


class ConfigureError(StentInstantiationError, RuntimeError):
    """A node's ``configure`` refused its input (a design or C-arm file, a parameter).

    A ``RuntimeError`` too, as every failed lifecycle transition of
    :func:`~stent_instantiation.nodes.bringup.drive_lifecycle`.
    """


#: How a node script reports one exception (the command line's :class:`Failure`).
ScriptFailure = Failure


def is_bad_input(exc: BaseException) -> bool:
    """Whether ``exc`` is about the user's input (module docstring), not a defect."""
    if isinstance(exc, (StentInstantiationError, ParameterException)):
        return True
    return isinstance(exc, OSError) and exc.errno in PATH_ERRNOS and exc.filename is not None


def init_ros(args: Sequence[str], **kwargs: Any) -> None:
    """``rclpy.init(args=args, **kwargs)``.

    Raises:
        RosArgumentsError: ``rclpy.init`` refused the arguments (rcl's message).
    """
    try:
        rclpy.init(args=list(args), **kwargs)
    except RuntimeError as exc:  # rclpy's RCLError: "failed to initialize rcl: ..."
        raise RosArgumentsError(f"bad ROS arguments: {exc}") from exc


def classify(prog: str, exc: BaseException) -> ScriptFailure:
    """The exit status and the one-line message for an exception (module docstring)."""
    if is_bad_input(exc):
        if isinstance(exc, OSError) and not isinstance(exc, StentInstantiationError):
            what = f"{os.fsdecode(exc.filename)}: {exc.strerror or exc}"
        elif isinstance(exc, ParameterException):
            what = f"bad parameter: {exc}"
        else:
            what = str(exc)
        return ScriptFailure(EXIT_BAD_INPUT, one_line(f"{prog}: error: {what}"))
    return internal_error(prog, exc, _INTERNAL_HINT)


def debug_requested(
    argv: Sequence[str], environ: Mapping[str, str] | None = None
) -> tuple[bool, list[str]]:
    """``(debug, argv without --debug)``.

    ``debug``: ``--debug`` is among the arguments before ``--ros-args``, or
    :data:`DEBUG_ENV` is set and not ``0`` (in ``environ``; default ``os.environ``).
    """
    args = list(argv)
    end = args.index("--ros-args") if "--ros-args" in args else len(args)
    flag = "--debug" in args[:end]
    if flag:
        args.remove("--debug")
    env = (os.environ if environ is None else environ).get(DEBUG_ENV, "")
    return flag or env not in ("", "0"), args


def _print(line: str) -> None:
    """Print one line on stderr; a closed stderr is not an error of the script."""
    with contextlib.suppress(OSError, ValueError):
        print(line, file=sys.stderr, flush=True)


def run_script(prog: str, command: Callable[[], int], debug: bool = False) -> int:
    """Run a node script's ``command``; its exit status, or that of what it raised.

    Args:
        prog: the script's name (the messages' prefix).
        command: the script's work (start-up and spinning), returning an exit status.
        debug: print the traceback of an internal error on stderr.

    Returns:
        ``command``'s status, 1 internal error, 2 bad input, 130 interrupted;
        ``SystemExit``'s own status.
    """
    try:
        return int(command())
    except KeyboardInterrupt:
        _print(f"{prog}: interrupted")
        return EXIT_INTERRUPTED
    except SystemExit as exc:
        if exc.code is None or isinstance(exc.code, int):
            return exc.code or 0
        _print(one_line(str(exc.code)))  # sys.exit("message")
        return EXIT_INTERNAL_ERROR
    except Exception as exc:  # the boundary: every failure becomes one line
        failure = classify(prog, exc)
        if debug:
            with contextlib.suppress(OSError, ValueError):
                traceback.print_exc(file=sys.stderr)
        _print(failure.message)
        return failure.status
