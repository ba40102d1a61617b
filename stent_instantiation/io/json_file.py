"""The one bounded JSON loader of the package (the markers JSON and any other JSON input).

``json.loads`` recurses once per nesting level (a ``RecursionError`` at ~1000 levels),
accepts ``NaN`` and ``Infinity`` (not JSON), turns ``1e400`` into ``inf``, converts
integer literals of any length, and keeps the last of two equal keys. This loader checks
the nesting depth on the raw text first (strings blanked out, no parsing, no recursion),
then parses with hooks that refuse non-finite numbers, integer literals of more than
``json.integer_digits`` digits and duplicate keys. The file is read with
:func:`~stent_instantiation.io.text_file.read_text` (``json.file_bytes``, UTF-8). Limits:
:data:`~stent_instantiation.io.limits.LIMITS`.

Every error is the caller's error type, one line, starting with the file name; limit
errors are also :class:`~stent_instantiation.errors.LimitError`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.io.limits import LIMITS, limit_error
from stent_instantiation.io.messages import one_line, quote, source_name
from stent_instantiation.io.text_file import read_text

_MAX_DEPTH = int(LIMITS["json.depth"].high)
_MAX_INT_DIGITS = int(LIMITS["json.integer_digits"].high)
#: Every byte but the quote and the brackets (deleted before the depth is counted).
_NOT_STRUCTURE = bytes(sorted(set(range(256)) - set(b'"[]{}')))


class _RefusedError(Exception):
    """A value the hooks refuse (internal; turned into the caller's error type)."""

    def __init__(self, message: str, limit: bool = False) -> None:
        super().__init__(message)
        self.message = message
        self.limit = limit


def nesting_depth(text: str) -> int:
    """The deepest nesting of ``[`` / ``{`` in JSON ``text``, brackets in strings ignored.

    Linear in the length of the text, vectorised and without recursion, so it can run
    before ``json.loads`` (whose recursion it protects): escaped backslashes and quotes
    are dropped, then a bracket is inside a string when an odd number of quotes precede it.
    """
    raw = text.encode("utf-8", "surrogatepass").replace(b"\\\\", b"").replace(b'\\"', b"")
    b = np.frombuffer(raw.translate(None, _NOT_STRUCTURE), dtype=np.uint8)
    quotes = b == ord('"')
    outside = (np.cumsum(quotes) % 2 == 0) & ~quotes
    opens = outside & ((b == ord("[")) | (b == ord("{")))
    closes = outside & ((b == ord("]")) | (b == ord("}")))
    steps = opens.astype(np.int32) - closes
    return int(np.cumsum(steps, dtype=np.int64).max(initial=0))


def _parse_constant(name: str) -> float:
    raise _RefusedError(f"{name} is not a JSON number (numbers must be finite)")


def _parse_float(literal: str) -> float:
    value = float(literal)
    if not math.isfinite(value):
        raise _RefusedError(f"number {quote(literal)} is out of the float range", limit=True)
    return value


def _parse_int(literal: str) -> int:
    if len(literal.lstrip("-")) > _MAX_INT_DIGITS:
        raise _RefusedError(
            f"integer literal of {len(literal)} digits is longer than the limit of "
            f"{_MAX_INT_DIGITS}",
            limit=True,
        )
    return int(literal)


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _RefusedError(f"duplicate key {quote(key)} in an object")
        out[key] = value
    return out


def loads_json(text: str, source: str, error: type[StentInstantiationError]) -> Any:
    """The JSON document of ``text``, bounded as the module docstring says.

    Args:
        text: the JSON text.
        source: what to call it in messages (its file name).
        error: the error type to raise.

    Raises:
        error: not valid JSON, ``NaN`` / ``Infinity``, a duplicate key; a LimitError
            (also ``error``) when nested deeper than ``json.depth``, a number out of the
            float range (``1e400``) or an overlong integer literal.
    """
    name = source_name(source)
    depth = nesting_depth(text)
    if depth > _MAX_DEPTH:
        raise limit_error(error)(
            f"{name}: nested {depth} levels deep, deeper than the limit of {_MAX_DEPTH}"
        )
    try:
        return json.loads(
            text,
            parse_constant=_parse_constant,
            parse_float=_parse_float,
            parse_int=_parse_int,
            object_pairs_hook=_unique_keys,
        )
    except _RefusedError as exc:
        kind = limit_error(error) if exc.limit else error
        raise kind(f"{name}: {exc.message}") from None
    except json.JSONDecodeError as exc:
        raise error(
            f"{name}: not valid JSON ({one_line(exc.msg, 100)} at line {exc.lineno}, "
            f"column {exc.colno})"
        ) from None
    except RecursionError:  # not reached below the depth limit; kept as a last guard
        raise limit_error(error)(f"{name}: nested too deep for the JSON parser") from None


def read_json(
    path: str | Path,
    error: type[StentInstantiationError],
    what: str,
    max_bytes: int | None = None,
) -> Any:
    """The JSON document of the file ``path`` (:func:`loads_json` of its bounded text).

    Args:
        path: the file.
        error: the error type to raise.
        what: what the file is, for messages (``"markers JSON"``).
        max_bytes: the size limit (default ``json.file_bytes`` of the limits table).

    Raises:
        error: unreadable, not UTF-8 text, not valid JSON (see :func:`loads_json`); a
            LimitError (also ``error``) over a limit.
    """
    limit = int(LIMITS["json.file_bytes"].high) if max_bytes is None else max_bytes
    text = read_text(path, error, what, limit)
    return loads_json(text, str(path), error)
