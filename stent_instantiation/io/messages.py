"""Error-message text: one line, with every quoted value cut short.

Bad-input errors name the file, the field and the value on one line
(:mod:`stent_instantiation.errors`). The value and the file name come from the input,
so they may be huge (a 2 GB list), nested without end, or hold newlines and control
characters: :func:`quote` and :func:`one_line` make them safe to print.
"""

from __future__ import annotations

import reprlib
from pathlib import Path
from typing import Any

from stent_instantiation.io.limits import LIMITS

#: Longest quoted value in a message (characters; the ``text.message_value_chars`` limit).
MAX_VALUE_CHARS = int(LIMITS["text.message_value_chars"].high)

_repr = reprlib.Repr()
_repr.maxlevel = 3
_repr.maxlist = _repr.maxtuple = _repr.maxdict = _repr.maxset = 4
_repr.maxstring = _repr.maxother = MAX_VALUE_CHARS
_repr.maxlong = 40


def one_line(text: str, limit: int | None = None) -> str:
    """``text`` with line breaks and control characters escaped, cut to ``limit`` chars."""
    if not text.isprintable():
        text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)
    if limit is not None and len(text) > limit:
        text = text[: max(limit - 3, 1)] + "..."
    return text


def quote(value: Any) -> str:
    """A short, one-line ``repr`` of ``value`` (never walks more than a few items)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 128:
        return f"<an integer of about {int(value.bit_length() * 0.30103) + 1} digits>"
    try:
        text = _repr.repr(value)
    except Exception:  # a foreign object's __repr__ may fail: name its type
        text = f"<{type(value).__name__}>"
    return one_line(text, MAX_VALUE_CHARS)


def source_name(path: str | Path) -> str:
    """A file name as messages show it (control characters escaped, long names cut)."""
    return one_line(str(path), 400)
