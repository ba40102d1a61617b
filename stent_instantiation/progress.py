"""Progress bars of the long-running commands, through ``tqdm``.

Every command that works for more than a few seconds (evaluation, detection evaluation,
simulation, bag recording, the CT bank, training) shows its progress through
:func:`progress`: a bar on a terminal, nothing when the stream is not a terminal (a log
file, CI) or when the caller asks for quiet (``file=None``, the commands' ``--quiet``).
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any, TypeVar

from tqdm import tqdm

T = TypeVar("T")

_DEFAULT = object()


def progress(
    iterable: Iterable[T] | None = None,
    *,
    desc: str,
    total: int | float | None = None,
    file: Any = _DEFAULT,
    unit: str = "it",
    **kwargs: Any,
) -> tqdm:
    """A ``tqdm`` bar over ``iterable`` (or a manual one, ``update(n)``, with ``total``).

    Args:
        iterable: what to iterate over; None for a manual bar.
        desc: the text in front of the bar (the command's name).
        total: the number of steps (default: ``len(iterable)``).
        file: the stream of the bar (default ``sys.stderr``); None: no bar. A stream that
            is not a terminal gets no bar either (tqdm's ``disable=None``).
        unit: the unit of a step.
        **kwargs: further ``tqdm`` options (``postfix``, ``unit_scale`` ...).

    Returns:
        The ``tqdm`` object; iterate over it, or call ``update`` / ``set_postfix`` and
        ``close`` (or use it as a context manager).
    """
    stream = sys.stderr if file is _DEFAULT else file
    return tqdm(
        iterable,
        desc=desc,
        total=total,
        file=stream if stream is not None else sys.stderr,
        disable=True if stream is None else None,
        unit=unit,
        **kwargs,
    )
