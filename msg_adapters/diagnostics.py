"""``diagnostic_msgs/DiagnosticStatus`` and ``DiagnosticArray`` builders (``/diagnostics``).

Values become ``KeyValue`` strings with :func:`format_value`: ``str`` as is; ``bool`` as
``True``/``False``; integers in decimal; floats with 6 significant digits (``%.6g``:
``0.000123457``, ``1.5e+07``, ``nan``, ``inf``); ``None`` as ``None``; enums by their
value; sequences and arrays as ``[a, b, c]`` of formatted items; anything else ``str()``.
Pass a pre-formatted string where more digits matter.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Mapping, Sequence
from enum import Enum, IntEnum
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from msg_adapters.errors import DiagnosticsConversionError
from msg_adapters.header import StampLike, make_header


class DiagnosticLevel(IntEnum):
    """``DiagnosticStatus.level`` values (the message field is a one-byte ``octet``)."""

    OK = 0
    WARN = 1
    ERROR = 2
    STALE = 3


LevelLike = DiagnosticLevel | int | str | bytes
"""A level: a :class:`DiagnosticLevel`, its int (0-3), its name (any case) or one byte."""


def as_level(level: LevelLike) -> DiagnosticLevel:
    """The :class:`DiagnosticLevel` of a :data:`LevelLike`.

    Raises:
        DiagnosticsConversionError: anything that is not one of the four levels.
    """
    try:
        if isinstance(level, DiagnosticLevel):
            return level
        if isinstance(level, str):
            return DiagnosticLevel[level.upper()]
        if isinstance(level, (bytes, bytearray)) and len(level) == 1:
            return DiagnosticLevel(level[0])
        if isinstance(level, numbers.Integral) and not isinstance(level, bool):
            return DiagnosticLevel(int(level))
    except (KeyError, ValueError):
        pass
    raise DiagnosticsConversionError(
        f"level: {level!r} is not one of {', '.join(m.name for m in DiagnosticLevel)} (0-3)"
    )


def format_value(value: Any) -> str:
    """A ``KeyValue`` string for ``value`` (rules in the module docstring)."""
    if isinstance(value, str):
        return value.value if isinstance(value, Enum) else value
    if isinstance(value, Enum):
        return format_value(value.value)
    if value is None:
        return "None"
    if isinstance(value, (bool, np.bool_)):
        return str(bool(value))
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if isinstance(value, numbers.Real):
        number = float(value)
        return str(number) if not math.isfinite(number) else f"{number:.6g}"
    if isinstance(value, np.ndarray) and value.ndim == 0:
        return format_value(value.item())
    if isinstance(value, (np.ndarray, Sequence)) and not isinstance(value, (bytes, bytearray)):
        return "[" + ", ".join(format_value(v) for v in value) + "]"
    return str(value)


def diagnostic_status(
    name: str,
    hardware_id: str,
    level: LevelLike,
    message: str,
    values: Mapping[str, Any] | None = None,
) -> DiagnosticStatus:
    """A ``DiagnosticStatus``; ``values`` become ``KeyValue`` pairs in their order.

    Args:
        name: status name, ``"<node>: <task>"`` as diagnostic_updater names them, e.g.
            ``"segment_pose: segment poses"`` (non-empty).
        hardware_id: the device or input the status is about (may be empty).
        level: OK, WARN, ERROR or STALE (:data:`LevelLike`).
        message: one-line human summary.
        values: keys (non-empty ``str``) to values, formatted by :func:`format_value`.

    Raises:
        DiagnosticsConversionError: empty or non-str name, non-str hardware id or message,
            a bad level, a non-str or empty key.
    """
    if not isinstance(name, str) or not name:
        raise DiagnosticsConversionError(f"name: expected a non-empty str, got {name!r}")
    for field, text in (("hardware_id", hardware_id), ("message", message)):
        if not isinstance(text, str):
            raise DiagnosticsConversionError(f"{field}: expected a str, got {text!r}")
    pairs = []
    for key, value in (values or {}).items():
        if not isinstance(key, str) or not key:
            raise DiagnosticsConversionError(f"values: key {key!r} is not a non-empty str")
        pairs.append(KeyValue(key=key, value=format_value(value)))
    return DiagnosticStatus(
        level=bytes([as_level(level)]),
        name=name,
        message=message,
        hardware_id=hardware_id,
        values=pairs,
    )


def diagnostic_array(
    stamp: StampLike, statuses: Iterable[DiagnosticStatus], frame_id: str = ""
) -> DiagnosticArray:
    """A ``DiagnosticArray`` with a new header (``frame_id`` empty by default).

    Raises:
        DiagnosticsConversionError: an item that is not a ``DiagnosticStatus``.
    """
    items = list(statuses)
    for i, status in enumerate(items):
        if not isinstance(status, DiagnosticStatus):
            raise DiagnosticsConversionError(
                f"statuses[{i}]: expected DiagnosticStatus, got {type(status).__name__}"
            )
    return DiagnosticArray(header=make_header(stamp, frame_id), status=items)


def status_level(status: DiagnosticStatus) -> DiagnosticLevel:
    """The :class:`DiagnosticLevel` of a ``DiagnosticStatus``."""
    return as_level(status.level)


def status_values(status: DiagnosticStatus) -> dict[str, str]:
    """The ``KeyValue`` pairs of a ``DiagnosticStatus`` as a dict (later keys win)."""
    return {kv.key: kv.value for kv in status.values}
