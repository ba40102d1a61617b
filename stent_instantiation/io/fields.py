"""Typed readers for the fields of a parsed YAML or JSON document.

What a loader hands back is untyped: ``true`` where a number belongs, ``"123.5"``,
``1e308``, a list of 10,000 entries. These readers take one raw value, the place it came
from (``where``: ``"file.yaml: segments[2].height_mm"``) and the error type of the
input's kind, and either return the typed value or raise one line naming the place, the
problem and the value (cut short, :func:`~stent_instantiation.io.messages.quote`).

- numbers: ``int`` or ``float`` (numpy's too), never ``bool`` or a string; finite;
  within a :class:`~stent_instantiation.io.limits.Bound`;
- integers: the same, and whole;
- counts: the length of a list, checked before its items are looked at;
- names: ``[A-Za-z][A-Za-z0-9_]*`` without ``__``, so a name is a ROS topic token and a
  file name (:func:`name`); free text: a string of bounded length.

A value beyond a bound raises a :class:`~stent_instantiation.errors.LimitError` that is
also the error type given (:func:`~stent_instantiation.io.limits.limit_error`); a sign
error (``must be > 0``) and a wrong type raise the error type itself.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sized
from typing import Any

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.io.limits import LIMITS, Bound, limit_error
from stent_instantiation.io.messages import quote

#: A name: a letter, then letters, digits and single underscores (a ROS topic token).
NAME_PATTERN = re.compile(r"[A-Za-z][A-Za-z0-9_]*")

Error = type[StentInstantiationError]


def is_number(value: Any) -> bool:
    """Whether ``value`` is an int or float (Python or numpy), not a bool or a string."""
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(
        value, (bool, np.bool_)
    )


def check_bound(value: float, bound: Bound, where: str, error: Error, raw: Any = None) -> None:
    """Raise unless ``value`` lies within ``bound`` (``raw``: the value as given, quoted).

    Raises:
        error: below a lower bound of 0 (a sign error: ``must be > 0``).
        LimitError: (also ``error``) any other value outside the bound.
    """
    problem = bound.problem(value)
    if problem is None:
        return
    shown = quote(value if raw is None else raw)
    sign_error = problem in ("must be > 0", "must be >= 0", "must be finite")
    kind = error if sign_error else limit_error(error)
    raise kind(f"{where}: {problem}, got {shown}")


def number(
    value: Any, where: str, error: Error, bound: Bound | None = None, what: str = "a number"
) -> float:
    """``value`` as a finite float within ``bound``.

    Args:
        value: the raw value.
        where: ``"source: field.path"``, the start of every message.
        error: the error type of this kind of input.
        bound: the allowed interval (None: any finite number).
        what: how the message names the expected type (``"a number (pixels)"``).

    Raises:
        error: not a number (a bool, a string, null ...), or not finite; LimitError
            (also ``error``) outside ``bound``.
    """
    if not is_number(value):
        raise error(f"{where}: must be {what}, got {quote(value)}")
    try:
        x = float(value)
    except OverflowError:  # an int beyond the float range (10**400): compared as an int
        if bound is not None:
            check_bound(int(value), bound, where, error)
        x = math.inf
    if not math.isfinite(x):
        raise error(f"{where}: must be finite, got {quote(value)}")
    if bound is not None:
        check_bound(x, bound, where, error)
    return x


def integer(value: Any, where: str, error: Error, bound: Bound | None = None) -> int:
    """``value`` as an int within ``bound`` (ints only: ``2.0`` and ``True`` are refused).

    Raises:
        error: not an integer; LimitError (also ``error``) outside ``bound``.
    """
    if not isinstance(value, (int, np.integer)) or isinstance(value, (bool, np.bool_)):
        raise error(f"{where}: must be an integer, got {quote(value)}")
    if bound is not None:
        check_bound(int(value), bound, where, error)
    return int(value)


def count(items: Sized, where: str, error: Error, bound: Bound) -> int:
    """``len(items)``, refused above ``bound.high`` before any item is read.

    The lower bound is the caller's to check (its message says why the minimum is what
    it is, e.g. RPnP's four points).

    Raises:
        LimitError: (also ``error``) more items than ``bound.high``.
    """
    n = len(items)
    if bound.high is not None and n > bound.high:
        raise limit_error(error)(
            f"{where}: {n} entries, more than the limit of {int(bound.high)} ({bound.why})"
        )
    return n


def text(value: Any, where: str, error: Error, max_chars: int, empty: bool = True) -> str:
    """``value`` as a string of at most ``max_chars`` characters (free text).

    Raises:
        error: not a string, or empty (``empty=False``); LimitError (also ``error``)
            longer than ``max_chars``.
    """
    if not isinstance(value, str) or (not empty and not value.strip()):
        what = "a string" if empty else "a non-empty string"
        raise error(f"{where}: must be {what}, got {quote(value)}")
    if len(value) > max_chars:
        raise limit_error(error)(
            f"{where}: {len(value)} characters, longer than the limit of {max_chars}, "
            f"got {quote(value)}"
        )
    return value


def name(value: Any, where: str, error: Error, max_chars: int | None = None) -> str:
    """``value`` as a name: ``[A-Za-z][A-Za-z0-9_]*``, no ``__``, at most ``max_chars``.

    A name is used as a ROS topic token (``/stent/targets/<name>``) and in file names
    (``<name>.ply``): no ``/``, ``.``, spaces or other characters, no leading digit, no
    repeated underscore (ROS reserves ``__``); so two different names never share a topic
    or a file.

    Raises:
        error: not a string or not such a name; LimitError (also ``error``) too long.
    """
    limit = int(LIMITS["design.name_chars"].high) if max_chars is None else max_chars
    value = text(value, where, error, limit, empty=False)
    if NAME_PATTERN.fullmatch(value) is None or "__" in value:
        raise error(
            f"{where}: must be a name of letters, digits and single underscores, starting "
            f"with a letter (a ROS topic token and a file name), got {quote(value)}"
        )
    return value
