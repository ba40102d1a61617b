"""Exception types of the package.

Every error raised on bad input is a subclass of :class:`StentInstantiationError` and of
``ValueError``, so callers can catch either. Messages name the offending file (where there
is one), the field and the value, on one line.

The command line (:mod:`stent_instantiation.cli.boundary`) maps them to exit status 2;
any other exception reaching it is a defect of the package (exit status 1, "internal
error"), :class:`InternalError` included.
"""

from __future__ import annotations


class StentInstantiationError(ValueError):
    """Base class for every bad-input error raised by this package."""


class DesignError(StentInstantiationError):
    """A stent graft design file or object is invalid (names file, field path and value)."""


class CArmError(StentInstantiationError):
    """A C-arm geometry file or object is invalid."""


class PoseError(StentInstantiationError):
    """A pose problem (PnP, rigid alignment) is ill-posed or its input is invalid."""


class DetectionError(StentInstantiationError):
    """An image handed to a detector, or an image file, is unusable (shape, dtype, values)."""


class LimitError(StentInstantiationError):
    """An input exceeds a documented limit: nesting, size, count or magnitude.

    Raised before the work (or the allocation) the input asks for; the message names the
    file, the field, the value and the limit. Subclass it together with the file kind's
    error (e.g. ``class DesignLimitError(DesignError, LimitError)``) where callers catch
    that kind.
    """


class UsageError(StentInstantiationError):
    """A command line is wrong: an unknown option, a missing or out-of-range value.

    Attributes:
        prog: the (sub)command whose options are wrong, e.g. ``"stent-instantiation solve"``.
    """

    def __init__(self, message: str, prog: str = "stent-instantiation") -> None:
        """One line, ``message``, about the command line of ``prog``."""
        super().__init__(message)
        self.prog = prog


class InternalError(RuntimeError):
    """A defect of the package, not of its input (the command line exits 1: please report).

    Deliberately not a :class:`StentInstantiationError`: an invariant of the code broke,
    and no change of the input would be the fix.
    """
