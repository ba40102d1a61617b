"""Exit statuses and one-line failure messages, shared by every program of the package.

The command line (:mod:`stent_instantiation.cli.boundary`) and the node scripts
(:mod:`stent_instantiation.nodes.script_boundary`) report a failure the same way: bad
input exits with :data:`EXIT_BAD_INPUT` and ``PROG: error: MESSAGE``; anything else is a
defect of the package, :data:`EXIT_INTERNAL_ERROR` and ``PROG: internal error: TYPE:
MESSAGE (please report; ...)``; an interrupt exits with :data:`EXIT_INTERRUPTED`. This
module holds what both need: the statuses, :func:`one_line` (the message on one bounded
line), :func:`type_name`, the ``OSError`` numbers that are about a path the user gave
(:data:`PATH_ERRNOS`, :func:`path_error`) and :class:`Failure`. Each boundary decides
which of its exceptions are bad input.

A foundation module: it imports nothing of the package.
"""

from __future__ import annotations

import errno
import os
from dataclasses import dataclass

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_INTERNAL_ERROR",
    "EXIT_INTERRUPTED",
    "MESSAGE_CHARS",
    "PATH_ERRNOS",
    "Failure",
    "internal_error",
    "one_line",
    "path_error",
    "type_name",
]

#: Exit status of bad input: options, input files, output paths, parameters.
EXIT_BAD_INPUT = 2
#: Exit status of an internal error: a defect of the package (please report it).
EXIT_INTERNAL_ERROR = 1
#: Exit status of an interrupted program (Ctrl-C; 128 + SIGINT, as shells report it).
EXIT_INTERRUPTED = 130
#: The longest message printed (characters; longer ones are cut in the middle).
MESSAGE_CHARS = 300
#: ``OSError`` numbers that are about a path the user gave (bad input, not a defect).
PATH_ERRNOS = frozenset(
    {
        errno.ENOENT,
        errno.EISDIR,
        errno.ENOTDIR,
        errno.EACCES,
        errno.EPERM,
        errno.EEXIST,
        errno.ENAMETOOLONG,
        errno.ELOOP,
        errno.ENOSPC,
        errno.EDQUOT,
    }
)


@dataclass(frozen=True)
class Failure:
    """How a program reports one exception.

    Attributes:
        status: the exit status (:data:`EXIT_INTERNAL_ERROR`, :data:`EXIT_BAD_INPUT`).
        message: the one line printed on stderr.
    """

    status: int
    message: str


def _escaped(text: str) -> str:
    """``text`` with newlines, tabs and other control characters escaped."""
    out = []
    for ch in text:
        if ch == "\n":
            out.append("\\n")
        elif ch == "\r":
            out.append("\\r")
        elif ch == "\t":
            out.append(" ")
        elif ch.isprintable():
            out.append(ch)
        else:
            out.append(ascii(ch)[1:-1])
    return "".join(out)


def one_line(text: str, limit: int = MESSAGE_CHARS) -> str:
    """``text`` on one line of at most ``limit`` characters, control characters escaped.

    A longer text keeps its start (the file, the field) and its end (often the reason),
    joined by `` ... ``. The work is bounded whatever the length of ``text``.
    """
    window = 4 * limit
    head = _escaped(text[:window])
    if len(text) <= window and len(head) <= limit:
        return head
    tail_chars = limit // 3
    tail = _escaped(text[-window:])[-tail_chars:]
    return head[: limit - tail_chars - 5] + " ... " + tail


def type_name(exc: BaseException) -> str:
    """``exc``'s type, with its module unless it is a built-in (``numpy.linalg.LinAlgError``)."""
    kind = type(exc)
    module = kind.__module__
    return kind.__qualname__ if module == "builtins" else f"{module}.{kind.__qualname__}"


def path_error(exc: OSError) -> str | None:
    """``PATH: reason`` of an ``OSError`` about a named path (None: not such an error)."""
    if exc.errno not in PATH_ERRNOS or exc.filename is None:
        return None
    names = [os.fsdecode(exc.filename)]
    if exc.filename2 is not None:
        names.append(os.fsdecode(exc.filename2))
    return f"{' -> '.join(names)}: {exc.strerror or exc}"


def internal_error(prog: str, exc: BaseException, hint: str) -> Failure:
    """The :class:`Failure` of a defect: ``PROG: internal error: TYPE: MESSAGE HINT``."""
    text = str(exc)
    what = f"{type_name(exc)}: {text}" if text else type_name(exc)
    budget = max(MESSAGE_CHARS - len(prog) - len(hint) - 20, 80)
    return Failure(EXIT_INTERNAL_ERROR, f"{prog}: internal error: {one_line(what, budget)} {hint}")
