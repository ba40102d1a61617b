"""Headers and stamps (the frame ids are in :mod:`msg_adapters.frames`).

The adapters never read a clock: every stamp comes from the caller, normally the stamp of
the input image that produced the output (DESIGN.md, "Units, frames, arrays"), so bag
replays are deterministic.

A *stamp* (:data:`StampLike`) is one of

- a ``builtin_interfaces/Time`` (or any object with integer ``sec`` and ``nanosec``
  attributes, such as the ``stamp`` of another message's header): copied, never shared;
- a ``(sec, nanosec)`` pair of integers, ``0 <= nanosec < 1e9``;
- a real number of seconds (``float``/``int``, not ``bool``), split into whole seconds
  (floor) and nanoseconds (rounded to the nearest nanosecond).

``sec`` must fit an ``int32`` (the message field).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

from builtin_interfaces.msg import Time
from std_msgs.msg import Header

from msg_adapters.errors import HeaderConversionError

StampLike = Time | tuple[int, int] | float
"""What the builders accept as a stamp (see the module docstring)."""

_NS_PER_S = 1_000_000_000
_INT32_MIN = -(2**31)
_INT32_MAX = 2**31 - 1


def _is_integer(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


def _checked_time(sec: int, nanosec: int, what: str) -> Time:
    if not _INT32_MIN <= sec <= _INT32_MAX:
        raise HeaderConversionError(f"stamp {what}: sec={sec} does not fit an int32")
    if not 0 <= nanosec < _NS_PER_S:
        raise HeaderConversionError(f"stamp {what}: nanosec={nanosec} is outside [0, {_NS_PER_S})")
    return Time(sec=int(sec), nanosec=int(nanosec))


def make_stamp(stamp: StampLike) -> Time:
    """A new ``builtin_interfaces/Time`` from any :data:`StampLike` (see module docstring).

    Raises :class:`HeaderConversionError` for anything else, for a non-finite number of
    seconds and for out-of-range fields.
    """
    if hasattr(stamp, "sec") and hasattr(stamp, "nanosec"):
        sec, nanosec = stamp.sec, stamp.nanosec
        if not (_is_integer(sec) and _is_integer(nanosec)):
            raise HeaderConversionError(
                f"stamp: sec={sec!r} and nanosec={nanosec!r} must be integers"
            )
        return _checked_time(int(sec), int(nanosec), "(Time)")
    if isinstance(stamp, tuple):
        if len(stamp) != 2 or not all(_is_integer(v) for v in stamp):
            raise HeaderConversionError(
                f"stamp: a tuple must be (sec, nanosec) with two integers, got {stamp!r}"
            )
        return _checked_time(int(stamp[0]), int(stamp[1]), f"{stamp!r}")
    if isinstance(stamp, numbers.Real) and not isinstance(stamp, bool):
        seconds = float(stamp)
        if not math.isfinite(seconds):
            raise HeaderConversionError(f"stamp: seconds={seconds!r} is not finite")
        sec = math.floor(seconds)
        nanosec = round((seconds - sec) * _NS_PER_S)
        if nanosec >= _NS_PER_S:
            sec, nanosec = sec + 1, nanosec - _NS_PER_S
        return _checked_time(sec, nanosec, f"{seconds!r} s")
    raise HeaderConversionError(
        "stamp: expected builtin_interfaces/Time, (sec, nanosec) or float seconds, "
        f"got {type(stamp).__name__} {stamp!r}"
    )


def stamp_to_seconds(stamp: StampLike) -> float:
    """The stamp as float seconds (``sec + nanosec * 1e-9``; loses sub-µs precision)."""
    time = make_stamp(stamp)
    return time.sec + time.nanosec * 1e-9


def make_header(stamp: StampLike, frame_id: str) -> Header:
    """A new ``std_msgs/Header`` (never a shared object) with a copy of ``stamp``.

    ``frame_id`` must be a ``str`` (may be empty, as for ``/diagnostics``).
    """
    if not isinstance(frame_id, str):
        raise HeaderConversionError(
            f"frame_id: expected a str, got {type(frame_id).__name__} {frame_id!r}"
        )
    return Header(stamp=make_stamp(stamp), frame_id=frame_id)
