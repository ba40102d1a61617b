"""Bounds-checked fields of MCAP records, and bounded chunk decompression.

:class:`Fields` reads the little-endian fields of one record body and refuses, through a
``fail(offset, text)`` callback, any field that declares more bytes than are left (before
anything is sliced or allocated) and any string that is not UTF-8. :func:`decompress`
decompresses a chunk (zstd, lz4 or none) to at most its declared size and reports every
failure as a problem text, never an exception (``ZstdError``, lz4's ``RuntimeError``,
``MemoryError`` ...).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NoReturn

import lz4.frame

try:  # Python >= 3.14
    from compression import zstd  # type: ignore[import-not-found]
except ImportError:
    from backports import zstd

__all__ = ["Fields", "decompress", "one_line"]


def one_line(text: object, limit: int = 200) -> str:
    """``text`` on one line (whitespace runs become one space), at most ``limit`` characters."""
    s = " ".join(str(text).split())
    return s if len(s) <= limit else s[: limit - 3] + "..."


# ---------------------------------------------------------------------- fields

#: ``fail(offset, text)``: raises the bag error for a byte offset in the file.
_Fail = Callable[[int, str], NoReturn]


class Fields:
    """Little-endian fields of one record body, each bounds-checked before it is read.

    Args:
        data: the body.
        base: the byte offset of ``data[0]`` in the file (for messages).
        exact: report the offset of the field (True) or always ``base`` (for records inside
            a compressed chunk, which have no offset in the file: ``base`` is the chunk's).
        fail: raises the :class:`BagError` for an offset and a text.
        what: the record's name.
    """

    __slots__ = ("_base", "_data", "_exact", "_fail", "_pos", "_what")

    def __init__(
        self, data: bytes | memoryview, base: int, fail: _Fail, what: str, exact: bool = True
    ) -> None:
        self._data = memoryview(data)
        self._pos = 0
        self._base = base
        self._fail = fail
        self._what = what
        self._exact = exact

    def _where(self) -> int:
        return self._base + self._pos if self._exact else self._base

    @property
    def size(self) -> int:
        """Bytes in the body."""
        return len(self._data)

    @property
    def left(self) -> int:
        """Bytes not read yet."""
        return len(self._data) - self._pos

    def take(self, n: int, name: str) -> memoryview:
        """The next ``n`` bytes (refused if fewer are left)."""
        if n < 0 or n > self.left:
            self._fail(
                self._where(),
                f"{self._what}: {name} declares {n} bytes, {self.left} left in the record",
            )
        out = self._data[self._pos : self._pos + n]
        self._pos += n
        return out

    def uint(self, size: int, name: str) -> int:
        """An unsigned little-endian integer of ``size`` bytes."""
        return int.from_bytes(self.take(size, name), "little")

    def text(self, name: str) -> str:
        """A ``uint32``-prefixed UTF-8 string."""
        size = self.uint(4, name)
        start = self._where()
        raw = self.take(size, name)
        try:
            return bytes(raw).decode("utf-8")
        except UnicodeDecodeError:
            self._fail(start, f"{self._what}: {name} is not UTF-8")

    def blob(self, name: str) -> bytes:
        """``uint32``-prefixed bytes."""
        return bytes(self.take(self.uint(4, name), name))

    def string_map(self, name: str) -> dict[str, str]:
        """A ``uint32``-byte-length-prefixed map of string pairs."""
        size = self.uint(4, name)
        start = self._where()
        inner = Fields(self.take(size, name), start, self._fail, self._what, self._exact)
        out: dict[str, str] = {}
        while inner.left:
            key = inner.text(f"{name} key")
            out[key] = inner.text(f"{name} value")
        return out

    def head(self, n: int) -> memoryview:
        """The first ``n`` bytes of the body (already read or not)."""
        return self._data[:n]

    def rest(self) -> memoryview:
        """Everything not read yet."""
        return self.take(self.left, "rest")

    def fail_here(self, text: str) -> NoReturn:
        """Refuse the record at the current field with ``text``."""
        self._fail(self._where(), f"{self._what}: {text}")

    def end(self) -> None:
        """Refuse bytes left over (a record longer than its fields)."""
        if self.left:
            self._fail(self._where(), f"{self._what}: {self.left} unexpected bytes")


# ---------------------------------------------------------------------- decompression


def _decompress_frames(
    new: Callable[[], Any], data: bytes, size: int, name: str
) -> tuple[bytes, str | None]:
    """Bounded multi-frame decompression: (output, problem or None)."""
    out = bytearray()
    rest = data
    while rest:
        d = new()
        out += d.decompress(rest, max_length=size - len(out) + 1)
        if len(out) > size:
            return b"", f"{name} data decompresses to more than the declared {size} bytes"
        if not d.eof:
            return b"", f"{name} data ends before its frame does (truncated or corrupt)"
        rest = d.unused_data
    return bytes(out), None


def decompress(compression: str, data: bytes, size: int) -> tuple[bytes, str | None]:
    """The uncompressed chunk records, or a problem (never an exception)."""
    try:
        if compression == "":
            return data, None
        if compression == "zstd":
            return _decompress_frames(zstd.ZstdDecompressor, data, size, "zstd")
        if compression == "lz4":
            return _decompress_frames(lz4.frame.LZ4FrameDecompressor, data, size, "lz4")
    except Exception as exc:  # ZstdError, RuntimeError (lz4), MemoryError, ...
        return b"", f"{compression} decompression failed: {type(exc).__name__}: {one_line(exc)}"
    return b"", f"unknown chunk compression {compression!r}"
