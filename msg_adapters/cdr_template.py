"""Serialised-message templates: rclpy serialises once, NumPy writes the per-frame values.

Building one rclpy message object per point (``Point``, ``PoseStamped``) and serialising
it costs microseconds per point, milliseconds per frame for the graft's paths, markers
and mesh. The message *layout* does not change between frames (the same frame id, the
same markers), only stamps and coordinates do, so here rclpy serialises a message once
with sentinel values in their places (:data:`STAMP_SENTINEL` in every header stamp,
:data:`POINT_SENTINEL` in every point slot), and each frame the template's bytes are
copied with the real stamp and coordinates written where the sentinels were. Hand-written
code replaces rclpy's serialiser here because only it can skip the per-point Python
objects; the template keeps rclpy the authority on the layout (field order, alignment).

Little-endian CDR (encapsulation ``00 01``) only. Alignment: a ``float64`` sits at a
multiple of 8 from the start of the CDR body. A point *sequence* slot is a uint32 count,
padding to 8, then 24 bytes per point; changing its length from the template's 1 point
to ``K >= 1`` points shifts everything after it by ``24 (K - 1)`` bytes, a multiple of 8,
so every later field keeps its alignment and padding. ``K = 0`` would drop the padding
too (an odd multiple of 4 bytes): :class:`SplicedTemplate` refuses it and callers fall
back to rclpy. Padding bytes are copied from rclpy's output, whose padding bytes are not
specified (not always zero): compare messages field by field, not padding bytes.
"""

from __future__ import annotations

import itertools
import struct
from collections.abc import Callable, Hashable, Sequence
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point

#: ``(sec, nanosec)`` no real stamp has (nanosec >= 1e9): marks every stamp in a template.
STAMP_SENTINEL: tuple[int, int] = (0x6D5A3C1B, 0xF3E2D1C7)
_STAMP_BYTES = struct.pack("<iI", *STAMP_SENTINEL)

#: ``(x, y, z)`` metres no real coordinate takes: marks a point slot in a template.
POINT_SENTINEL: tuple[float, float, float] = (1.234567891e300, -2.345678912e300, 3.456789123e300)
_POINT_BYTES = np.array(POINT_SENTINEL, "<f8").tobytes()

#: A template slot: a fixed number of points written in place, or a point sequence.
FIXED, SEQUENCE = "fixed", "sequence"


def sentinel_stamp() -> Time:
    """A new ``builtin_interfaces/Time`` holding :data:`STAMP_SENTINEL`."""
    return Time(sec=STAMP_SENTINEL[0], nanosec=STAMP_SENTINEL[1])


def sentinel_point() -> Point:
    """A new ``geometry_msgs/Point`` holding :data:`POINT_SENTINEL`."""
    x, y, z = POINT_SENTINEL
    return Point(x=x, y=y, z=z)


def stamp_bytes(stamp: Time) -> bytes:
    """The 8 CDR bytes of a ``Time`` (int32 sec, uint32 nanosec, little-endian)."""
    return struct.pack("<iI", stamp.sec, stamp.nanosec)


def serialize(msg: Any) -> bytes:
    """The CDR bytes rclpy makes of ``msg`` (rclpy imported here only: adapters need none)."""
    from rclpy.serialization import serialize_message

    return serialize_message(msg)


def _find_all(data: bytes, pattern: bytes) -> list[int]:
    out, at = [], data.find(pattern)
    while at >= 0:
        out.append(at)
        at = data.find(pattern, at + 1)
    return out


class TemplateError(ValueError):
    """The serialised template does not have the layout it was built for."""


class SplicedTemplate:
    """A serialised message with stamp and point slots to fill (module docstring).

    Args:
        build: ``k -> message`` in which every header stamp holds :data:`STAMP_SENTINEL`
            and every point slot :data:`POINT_SENTINEL`: ``k`` sentinel points per
            sequence slot, ``count`` per fixed slot. It is serialised with ``k = 1``
            (the template) and ``k = 2``: a sequence's count is where the two read 1
            and 2 (the padding bytes between a count and its points are unspecified
            and cannot be told from a count of 1 in one serialisation alone).
        slots: the kinds of the point slots in message order, ``(FIXED, count)`` or
            ``(SEQUENCE, 1)``.
        stamps: how many stamps the message has.

    Raises:
        TemplateError: not little-endian CDR, or the sentinels are not where ``slots`` and
            ``stamps`` say.
    """

    def __init__(
        self, build: Callable[[int], Any], slots: Sequence[tuple[str, int]], stamps: int
    ) -> None:
        data = serialize(build(1))
        if data[:2] != b"\x00\x01":
            raise TemplateError("not little-endian CDR")
        stamp_at = _find_all(data, _STAMP_BYTES)
        if len(stamp_at) != stamps:
            raise TemplateError(f"{len(stamp_at)} sentinel stamps, expected {stamps}")
        point_at = _find_all(data, _POINT_BYTES)
        twice = serialize(build(2)) if any(kind == SEQUENCE for kind, _ in slots) else data
        twice_at = _find_all(twice, _POINT_BYTES)
        starts = []
        k = k2 = 0
        for kind, count in slots:
            if k + (count if kind == FIXED else 1) > len(point_at):
                raise TemplateError("fewer sentinel points than slots")
            at = point_at[k]
            if kind == FIXED:
                if point_at[k : k + count] != [at + 24 * j for j in range(count)]:
                    raise TemplateError(f"fixed slot of {count} points is not contiguous")
                k += count
                k2 += count
                starts.append((at, at, at + 24 * count))
                continue
            if k2 + 2 > len(twice_at) or twice_at[k2 + 1] != twice_at[k2] + 24:
                raise TemplateError("the two-point serialisation has another layout")
            shift = twice_at[k2] - at
            count_at = [
                c
                for c in (at - 4, at - 8)
                if c >= 4
                and data[c : c + 4] == (1).to_bytes(4, "little")
                and twice[c + shift : c + shift + 4] == (2).to_bytes(4, "little")
            ]
            if len(count_at) != 1:
                raise TemplateError("cannot locate a point sequence's count")
            k += 1
            k2 += 2
            starts.append((count_at[0], at, at + 24))
        if k != len(point_at) or k2 != len(twice_at):
            raise TemplateError(f"{len(point_at)} sentinel points, {k} in slots")
        # Cuts in message order: the stamps and the slots.
        cuts = sorted(
            [(at, "stamp", at + 8, (at, at, at + 8)) for at in stamp_at]
            + [(s[0], kind, s[2], s) for s, (kind, _) in zip(starts, slots, strict=True)]
        )
        for (_, _, end, _), (nxt, _, _, _) in itertools.pairwise(cuts):
            if end > nxt:
                raise TemplateError("overlapping sentinels")
        self.n_slots = len(slots)
        self.slot_kinds = tuple(slots)
        self._pieces: list[bytes] = []  # constant bytes before each cut
        self._cuts: list[tuple[str, int, bytes]] = []  # (kind, slot index, padding bytes)
        pos = 0
        slot = 0
        for at, kind, end, s in cuts:
            self._pieces.append(data[pos:at])
            if kind == "stamp":
                self._cuts.append(("stamp", -1, b""))
            else:  # a sequence keeps the padding between its count and its points
                self._cuts.append((kind, slot, data[s[0] + 4 : s[1]] if kind == SEQUENCE else b""))
                slot += 1
            pos = end
        self._tail = data[pos:]
        self.size = len(data)

    def fill(self, stamp: bytes, points_m: Sequence[np.ndarray]) -> bytes:
        """The message bytes with ``stamp`` (8 bytes) and one ``(K, 3)`` array per slot.

        Args:
            stamp: :func:`stamp_bytes` of the stamp, written into every header.
            points_m: per slot in order, float64 ``(K, 3)`` metres; ``K`` = the slot's
                count for a fixed slot, ``K >= 1`` for a sequence.

        Raises:
            ValueError: a wrong number of slots or points.
        """
        if len(points_m) != self.n_slots:
            raise ValueError(f"{len(points_m)} point arrays for {self.n_slots} slots")
        out: list[bytes] = []
        for piece, (kind, slot, gap) in zip(self._pieces, self._cuts, strict=True):
            out.append(piece)
            if kind == "stamp":
                out.append(stamp)
                continue
            p = np.ascontiguousarray(points_m[slot], dtype="<f8")
            if p.ndim != 2 or p.shape[1] != 3:
                raise ValueError(f"slot {slot}: expected (K, 3) points, got {p.shape}")
            if kind == FIXED:
                if len(p) != self.slot_kinds[slot][1]:
                    raise ValueError(f"slot {slot}: {len(p)} points in a fixed slot")
            else:
                if len(p) == 0:
                    raise ValueError(f"slot {slot}: an empty point sequence (alignment)")
                out.append(len(p).to_bytes(4, "little"))
                out.append(gap)
            out.append(p.tobytes())
        out.append(self._tail)
        return b"".join(out)


class TemplateCache:
    """At most ``size`` templates by key, made on first use (the oldest dropped first).

    Args:
        make: ``key -> template`` (called once per key while it is cached).
        size: how many to keep.
    """

    def __init__(self, make: Callable[[Any], Any], size: int = 16) -> None:
        self._make = make
        self._size = size
        self._items: dict[Hashable, Any] = {}

    def get(self, key: Hashable) -> Any:
        """The template of ``key``."""
        item = self._items.get(key)
        if item is None:
            item = self._make(key)
            if len(self._items) >= self._size:
                self._items.pop(next(iter(self._items)))
            self._items[key] = item
        return item
