"""The command line's one error boundary: every failure becomes one line and an exit status.

:func:`run_guarded` runs a command and maps what it raises (:func:`classify`):

- bad input, exit status 2 (:data:`~stent_instantiation.exit_status.EXIT_BAD_INPUT`):
  a :class:`~stent_instantiation.errors.StentInstantiationError` (a wrong command line
  is its subclass :class:`~stent_instantiation.errors.UsageError`), and an ``OSError``
  about a named path that the user chose (missing, a folder, not a folder, not
  writable, a name too long);
- an internal error, exit status 1: anything else (``numpy.linalg.LinAlgError``,
  ``cv2.error``, onnxruntime's errors, ``MemoryError``, ``RecursionError``, ...), a
  defect of the package: ``stent-instantiation: internal error: TYPE: MESSAGE (please
  report; rerun with --debug for the traceback)``;
- ``KeyboardInterrupt``: exit status 130; a closed pipe on stdout (``| head``): 0.

Every message is one line of at most
:data:`~stent_instantiation.exit_status.MESSAGE_CHARS` characters (newlines and
other control characters escaped). Python warnings, libraries' log records and what
native libraries write on stderr (:func:`native_stderr_captured`) go to the logger
``stent_instantiation.cli`` at debug level: they are printed only with ``--debug``,
which also prints the traceback of an internal error.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile
import traceback
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path

from stent_instantiation.errors import StentInstantiationError, UsageError
from stent_instantiation.exit_status import (
    EXIT_BAD_INPUT,
    EXIT_INTERNAL_ERROR,
    EXIT_INTERRUPTED,
    MESSAGE_CHARS,
    Failure,
    internal_error,
    one_line,
    path_error,
)

# Re-exported: the command line's users (tests, ``cli.detect``) take them from here.
__all__ = [
    "MESSAGE_CHARS",
    "Failure",
    "classify",
    "errors_naming",
    "native_stderr_captured",
    "one_line",
    "run_guarded",
]

PROG = "stent-instantiation"
#: How much of what native libraries wrote on stderr is kept for the debug log (bytes).
NATIVE_OUTPUT_BYTES = 64 * 1024
_INTERNAL_HINT = "(please report; rerun with --debug for the traceback)"

log = logging.getLogger("stent_instantiation.cli")


def classify(exc: BaseException) -> Failure:
    """The exit status and the one-line message for an exception (module docstring)."""
    if isinstance(exc, UsageError):
        return Failure(EXIT_BAD_INPUT, one_line(f"{exc.prog}: error: {exc}"))
    if isinstance(exc, StentInstantiationError):
        return Failure(EXIT_BAD_INPUT, one_line(f"{PROG}: error: {exc}"))
    if isinstance(exc, OSError):
        message = path_error(exc)
        if message is not None:
            return Failure(EXIT_BAD_INPUT, one_line(f"{PROG}: error: {message}"))
    return internal_error(PROG, exc, _INTERNAL_HINT)


def _exit_status(exc: SystemExit) -> int:
    """The status of a ``SystemExit`` (a message in it is printed, status 1)."""
    if exc.code is None:
        return 0
    if isinstance(exc.code, int):
        return exc.code
    _print(one_line(str(exc.code)))
    return EXIT_INTERNAL_ERROR


def _print(line: str) -> None:
    """Print one line on stderr; a closed stderr is not an error of the command."""
    with contextlib.suppress(OSError, ValueError):
        print(line, file=sys.stderr, flush=True)


@contextlib.contextmanager
def _quiet_diagnostics(debug: bool) -> Iterator[None]:
    """Warnings and libraries' log records to :data:`log` (shown only with ``debug``)."""
    root = logging.getLogger()
    handler: logging.Handler
    if debug:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("%(name)s: %(levelname)s: %(message)s"))
        old_level = log.level
        log.setLevel(logging.DEBUG)
        log.addHandler(handler)
        log.propagate = False
    else:
        handler = logging.NullHandler()  # no handler on root would print WARNING records
        root.addHandler(handler)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("default")
            try:
                yield
            finally:
                for w in caught:
                    log.debug("warning: %s: %s", w.category.__name__, one_line(str(w.message)))
    finally:
        if debug:
            log.removeHandler(handler)
            log.setLevel(old_level)
            log.propagate = True
        else:
            root.removeHandler(handler)


def run_guarded(command: Callable[[], int], debug: bool = False) -> int:
    """Run ``command``; its exit status, or that of what it raised (module docstring).

    Args:
        command: the command (parsing its options included), returning an exit status.
        debug: print the traceback of an internal error and the diagnostics (warnings,
            log records, native libraries' output) on stderr.

    Returns:
        0 done (or stdout closed by its reader), 1 internal error, 2 bad input, 130
        interrupted; ``SystemExit``'s own status (``--help``, ``--version``).
    """
    try:
        with _quiet_diagnostics(debug):
            return int(command())
    except KeyboardInterrupt:
        _print(f"{PROG}: interrupted")
        return EXIT_INTERRUPTED
    except SystemExit as exc:
        return _exit_status(exc)
    except BrokenPipeError:  # the reader went away (| head): not an error of ours
        with contextlib.suppress(OSError, ValueError):
            sys.stdout = open(os.devnull, "w")  # silences the flush at exit
        return 0
    except Exception as exc:  # the boundary: every failure becomes one line
        failure = classify(exc)
        if debug and not isinstance(exc, UsageError):  # argparse's frames tell nothing
            with contextlib.suppress(OSError, ValueError):
                traceback.print_exc(file=sys.stderr)
        _print(failure.message)
        return failure.status


@contextlib.contextmanager
def native_stderr_captured() -> Iterator[None]:
    """Send what native code (OpenCV, libpng, onnxruntime) writes on stderr to :data:`log`.

    File descriptor 2 points to a temporary file inside the block; its first
    :data:`NATIVE_OUTPUT_BYTES` are logged at debug level afterwards. Python's own
    ``sys.stderr`` writes inside the block go there too: print nothing in it. Where
    descriptor 2 is closed, nothing is captured.
    """
    try:
        saved = os.dup(2)
    except OSError:
        yield
        return
    with tempfile.TemporaryFile() as tmp:
        with contextlib.suppress(OSError, ValueError):
            sys.stderr.flush()
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            with contextlib.suppress(OSError, ValueError):
                sys.stderr.flush()
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            text = tmp.read(NATIVE_OUTPUT_BYTES).decode("utf-8", errors="replace")
            for line in text.splitlines():
                if line.strip():
                    log.debug("native: %s", one_line(line))


@contextlib.contextmanager
def errors_naming(path: str | Path) -> Iterator[None]:
    """Bad-input errors raised in the block name ``path`` (prefixed ``PATH: `` if not).

    The exception keeps its type and traceback; only its message changes.
    """
    try:
        yield
    except StentInstantiationError as exc:
        name = str(path)
        if name not in str(exc):
            exc.args = (f"{name}: {exc}",)
        raise
