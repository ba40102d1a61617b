"""The parser class and the options shared by several ``stent-instantiation`` subcommands.

:class:`CommandParser` is the parser of every (sub)command: a wrong command line raises
:class:`~stent_instantiation.errors.UsageError` (one line, handled by
:mod:`stent_instantiation.cli.boundary`) instead of printing the usage and exiting, every
parser has ``--debug``, and every ``--help`` ends with the exit statuses.

Option values are checked when they are parsed, by the ``type=`` functions here: numbers
within a range (:func:`int_in`, :func:`float_in`), output files and folders that can be
written (:func:`output_file`, :func:`output_folder`), input files that exist
(:func:`input_file`). ``--design`` and ``--carm`` take a file or the name of a shipped one
(:mod:`stent_instantiation.io.resources`); the scene options are those of ``simulate`` and
``record-sim`` (:mod:`stent_instantiation.nodes.tools.bag_record`).
"""

from __future__ import annotations

import argparse
import math
import os
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from stent_instantiation.errors import UsageError

# Re-exported (``cli.EXIT_BAD_INPUT``): the statuses are the package's (exit_status).
from stent_instantiation.exit_status import EXIT_BAD_INPUT as EXIT_BAD_INPUT
from stent_instantiation.exit_status import EXIT_INTERNAL_ERROR as EXIT_INTERNAL_ERROR
from stent_instantiation.exit_status import EXIT_INTERRUPTED as EXIT_INTERRUPTED
from stent_instantiation.io.resources import DEFAULT_CARM, resolve_carm, resolve_design

#: The exit statuses, as every ``--help`` ends (README, "Command line").
EXIT_STATUS_HELP = """\
exit status:
  0    done
  1    internal error: a defect of stent-instantiation, not of its input; one line on
       stderr (please report it, with the traceback that --debug prints)
  2    bad input: options, input files or output paths; one line on stderr naming the
       file (or option), the field and the value
  130  interrupted (Ctrl-C)"""

#: The mesh file formats (:data:`stent_instantiation.geometry.mesh.EXPORT_FORMATS`).
MESH_SUFFIXES = (".ply", ".stl", ".obj")
#: The longest option value quoted in a message (characters).
_SHOWN_CHARS = 40
#: The largest model file ``--model`` accepts (bytes): the shipped ones are ~115 kB.
MAX_MODEL_BYTES = 256 * 1024 * 1024


class CommandParser(argparse.ArgumentParser):
    """An ``argparse`` parser whose errors raise :class:`UsageError` (one line).

    Every instance (the sub-parsers are made with the parent's class) has ``--debug``
    and, unless told otherwise, :data:`EXIT_STATUS_HELP` as its epilog.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        """As ``argparse.ArgumentParser``; adds ``--debug``."""
        kwargs.setdefault("epilog", EXIT_STATUS_HELP)
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)
        self.add_argument(
            "--debug",
            action="store_true",
            default=argparse.SUPPRESS,
            help="print the traceback of an internal error, warnings and library output",
        )

    def error(self, message: str) -> NoReturn:
        """Raise :class:`UsageError` with ``message`` (instead of printing the usage)."""
        raise UsageError(f"{message} (see {self.prog} --help)", self.prog)


def shown(value: object) -> str:
    """``repr(value)``, at most :data:`_SHOWN_CHARS` characters (for messages)."""
    text = repr(value)
    return text if len(text) <= _SHOWN_CHARS else text[: _SHOWN_CHARS - 4] + "...'"


def int_in(low: int, high: int) -> Callable[[str], int]:
    """An ``argparse`` type: an integer from ``low`` to ``high`` (both included)."""

    def parse(value: str) -> int:
        try:
            n = int(value)
        except ValueError:
            n = None
        if n is None or not low <= n <= high:
            raise argparse.ArgumentTypeError(
                f"must be an integer from {low} to {high}, got {shown(value)}"
            )
        return n

    parse.__name__ = f"integer {low}..{high}"
    return parse


def float_in(low: float, high: float, low_open: bool = False) -> Callable[[str], float]:
    """An ``argparse`` type: a finite number from ``low`` to ``high``.

    ``low_open``: ``low`` itself excluded (``> low``).
    """
    lower = f"> {low:g}" if low_open else f">= {low:g}"

    def parse(value: str) -> float:
        try:
            x = float(value)
        except ValueError:
            x = math.nan
        inside = (x > low if low_open else x >= low) and x <= high
        if not (math.isfinite(x) and inside):
            raise argparse.ArgumentTypeError(
                f"must be a number {lower} and <= {high:g}, got {shown(value)}"
            )
        return x

    parse.__name__ = f"number {lower}, <= {high:g}"
    return parse


#: Seeds: what every random generator of the package takes (and ROS int parameters hold).
seed_arg = int_in(0, 2**32 - 1)


def _path(value: str) -> Path:
    """``value`` as a path; refuses an empty string and a NUL byte."""
    if not value or "\0" in value:
        raise argparse.ArgumentTypeError(f"not a usable path: {shown(value)}")
    return Path(value)


def _existing(path: Path) -> Path | None:
    """The nearest of ``path`` and its ancestors that exists (None: none does).

    Raises:
        argparse.ArgumentTypeError: the system refuses the path itself (a name too long,
            a loop of links, no permission to look).
    """
    for p in (path, *path.parents):
        try:
            os.lstat(p)
        except (FileNotFoundError, NotADirectoryError):
            continue
        except OSError as exc:
            raise argparse.ArgumentTypeError(f"{path}: {exc.strerror or exc}") from exc
        return p
    return None


def _check_writable_place(path: Path, folder: bool) -> None:
    """Refuse an output ``path`` that cannot be written (``folder``: a folder, else a file).

    Raises:
        argparse.ArgumentTypeError: ``path`` is a folder where a file is wanted (or the
            reverse), sits below a file, or its nearest existing folder is not writable.
    """
    try:
        full = path.absolute()
    except OSError as exc:  # e.g. the current folder was removed
        raise argparse.ArgumentTypeError(f"{path}: unusable ({exc.strerror or exc})") from exc
    base = _existing(full)
    if base is None:
        raise argparse.ArgumentTypeError(f"{path}: no part of it exists")
    if base == full and folder and not base.is_dir():
        raise argparse.ArgumentTypeError(f"{path}: exists and is not a folder")
    if base == full and not folder and base.is_dir():
        raise argparse.ArgumentTypeError(f"{path}: is a folder, expected a file")
    if base != full and not base.is_dir():
        raise argparse.ArgumentTypeError(f"{path}: {base} is not a folder")
    if not os.access(base, os.W_OK | (os.X_OK if base.is_dir() else 0)):
        raise argparse.ArgumentTypeError(f"{path}: {base} is not writable")


def output_file(suffixes: Sequence[str] | None = None) -> Callable[[str], Path]:
    """An ``argparse`` type: a file to write (:func:`_check_writable_place`).

    ``suffixes``: the accepted file suffixes (lower case, with the dot); None: any.
    """

    def parse(value: str) -> Path:
        path = _path(value)
        if suffixes is not None and path.suffix.lower() not in suffixes:
            raise argparse.ArgumentTypeError(
                f"{path}: unsupported format {path.suffix.lower()!r} "
                f"(use one of {', '.join(suffixes)})"
            )
        _check_writable_place(path, folder=False)
        return path

    parse.__name__ = "output file"
    return parse


def output_folder(value: str) -> Path:
    """An ``argparse`` type: a folder to write into (created if missing)."""
    path = _path(value)
    _check_writable_place(path, folder=True)
    return path


def _regular_file(path: Path) -> Path:
    """``path`` if it is an existing regular file (not a folder, device or pipe).

    Raises:
        argparse.ArgumentTypeError: it is not (the message says what it is).
    """
    try:
        if path.is_file():
            return path
        exists, is_dir = path.exists(), path.is_dir()
    except OSError as exc:
        raise argparse.ArgumentTypeError(f"{path}: {exc.strerror or exc}") from exc
    what = "is a folder" if is_dir else "not a regular file" if exists else "no such file"
    raise argparse.ArgumentTypeError(f"{path}: {what}")


def input_file(value: str) -> Path:
    """An ``argparse`` type: an existing regular file."""
    return _regular_file(_path(value))


def input_path(value: str) -> Path:
    """An ``argparse`` type: an existing file or folder (e.g. a rosbag2 directory)."""
    path = _path(value)
    if _existing(path) != path:
        raise argparse.ArgumentTypeError(f"{path}: no such file or folder")
    return path


def model_file(value: str) -> Path:
    """An ``argparse`` type: an existing model file of at most :data:`MAX_MODEL_BYTES`."""
    path = input_file(value)
    size = path.stat().st_size
    if size > MAX_MODEL_BYTES:
        raise argparse.ArgumentTypeError(
            f"{path}: not a usable ONNX model ({size} bytes, the limit is {MAX_MODEL_BYTES})"
        )
    return path


def _resolved(resolve: Callable[[str], Path], what: str) -> Callable[[str], Path]:
    """An ``argparse`` type: a shipped file's name or a path, resolved by ``resolve``.

    A path that exists must be a regular file.
    """

    def parse(value: str) -> Path:
        _path(value)
        try:
            path = resolve(value)
        except (OSError, ValueError) as exc:  # e.g. a name too long for the system
            reason = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
            raise argparse.ArgumentTypeError(
                f"{shown(value)}: not a usable {what} ({reason})"
            ) from exc
        if _existing(path) == path:
            _regular_file(path)
        return path

    parse.__name__ = what
    return parse


#: ``argparse`` type of a design option: a YAML file or a shipped design's name.
design_arg = _resolved(resolve_design, "design file or name")
#: ``argparse`` type of a C-arm option: a YAML file or a shipped C-arm's name.
carm_arg = _resolved(resolve_carm, "C-arm file or name")


def add_carm(p: argparse.ArgumentParser) -> None:
    """Add ``--carm`` (a C-arm file or a shipped one's name; default the shipped C-arm)."""
    p.add_argument(
        "--carm", type=carm_arg, default=resolve_carm(DEFAULT_CARM), help="C-arm file or name"
    )


def add_design_and_carm(p: argparse.ArgumentParser, design_default: str | None = None) -> None:
    """Add ``--design`` (required unless ``design_default``) and ``--carm`` to ``p``."""
    if design_default is None:
        p.add_argument("--design", required=True, type=design_arg, help="design file or name")
    else:
        p.add_argument(
            "--design",
            type=design_arg,
            default=resolve_design(design_default),
            help=f"design file or name (default {design_default})",
        )
    add_carm(p)


def add_scene_arguments(p: argparse.ArgumentParser) -> None:
    """Add the simulated scene's options to ``p`` (``simulate``, ``record-sim``).

    They are ``--preset`` (deployment), ``--distractors``, ``--catheter`` and
    ``--background``.
    """
    p.add_argument(
        "--preset", choices=["rigid", "mild", "paper"], default="paper", help="deployment"
    )
    p.add_argument("--distractors", action="store_true", help="commercial markers at holes")
    p.add_argument("--catheter", action="store_true", help="add a delivery catheter")
    p.add_argument(
        "--background",
        choices=["bank", "procedural", "none"],
        default="bank",
        help="patient background: real-anatomy bank, procedural, or none",
    )
