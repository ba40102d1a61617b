"""The declared size of an image file, read from its header without decoding it.

A 74-byte PNG can declare 100000 x 100000 pixels (``test/data/fuzz/``); decoding it
would ask for 10 GB (OpenCV refuses with a ``cv2.error`` traceback). :func:`image_header`
reads the format and the declared width and height from the first bytes of the file, so
:func:`~stent_instantiation.io.images.read_image` can refuse an oversized image before
any decoder runs. Formats: PNG (``IHDR``), TIFF and BigTIFF (the first IFD's
``ImageWidth`` / ``ImageLength``), JPEG (the ``SOFn`` segment), BMP (the DIB header),
PNM / PAM (the text header).
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass

#: The formats :func:`image_header` reads (and ``read_image`` accepts).
FORMATS = ("PNG", "TIFF", "JPEG", "BMP", "PNM")

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_TIFF_WIDTH, _TIFF_LENGTH = 256, 257
#: TIFF field type -> (struct code, size): SHORT, LONG, LONG8 (BigTIFF).
_TIFF_TYPES = {3: ("H", 2), 4: ("I", 4), 16: ("Q", 8)}
#: JPEG start-of-frame markers (C4 DHT, C8 JPG and CC DAC are not frames).
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
_PNM = re.compile(rb"P[1-6](?:\s+|#[^\n]*\n)+(\d{1,12})(?:\s+|#[^\n]*\n)+(\d{1,12})")
_PAM = re.compile(rb"P7\s.*?WIDTH\s+(\d{1,12})\s.*?HEIGHT\s+(\d{1,12})", re.DOTALL)


class HeaderError(ValueError):
    """The bytes are not an image of a known format, or its header is broken."""


@dataclass(frozen=True)
class ImageHeader:
    """What an image file's header declares.

    Attributes:
        format: one of :data:`FORMATS`.
        width: declared width (pixels).
        height: declared height (pixels).
    """

    format: str
    width: int
    height: int


def _unpack(fmt: str, data: bytes, offset: int) -> tuple:
    """``struct.unpack_from`` that says "truncated header" instead of ``struct.error``."""
    if offset < 0 or offset + struct.calcsize(fmt) > len(data):
        raise HeaderError("truncated header")
    return struct.unpack_from(fmt, data, offset)


def _png(data: bytes) -> ImageHeader:
    if data[12:16] != b"IHDR":
        raise HeaderError("PNG without an IHDR chunk first")
    width, height = _unpack(">II", data, 16)
    return ImageHeader("PNG", width, height)


def _tiff(data: bytes) -> ImageHeader:
    order = "<" if data[:2] == b"II" else ">"
    (version,) = _unpack(order + "H", data, 2)
    big = version == 43
    if big:
        (ifd,) = _unpack(order + "Q", data, 8)
        (n,) = _unpack(order + "Q", data, ifd)
        first, size, head, value_at = ifd + 8, 20, "HHQ", 12
    else:
        (ifd,) = _unpack(order + "I", data, 4)
        (n,) = _unpack(order + "H", data, ifd)
        first, size, head, value_at = ifd + 2, 12, "HHI", 8
    dims: dict[int, int] = {}
    for i in range(min(n, 4096)):
        entry = first + i * size
        tag, typ, _count = _unpack(order + head, data, entry)
        if tag in (_TIFF_WIDTH, _TIFF_LENGTH) and typ in _TIFF_TYPES:
            code, _ = _TIFF_TYPES[typ]
            (dims[tag],) = _unpack(order + code, data, entry + value_at)
    if _TIFF_WIDTH not in dims or _TIFF_LENGTH not in dims:
        raise HeaderError("TIFF without ImageWidth and ImageLength in its first directory")
    return ImageHeader("TIFF", dims[_TIFF_WIDTH], dims[_TIFF_LENGTH])


def _jpeg(data: bytes) -> ImageHeader:
    pos = 2
    while pos < len(data):
        if data[pos] != 0xFF:
            raise HeaderError(f"JPEG marker expected at byte {pos}")
        while pos < len(data) and data[pos] == 0xFF:  # fill bytes
            pos += 1
        if pos >= len(data):
            break
        marker = data[pos]
        pos += 1
        if marker == 0x01 or 0xD0 <= marker <= 0xD8:  # no length
            continue
        if marker in (0xD9, 0xDA):
            raise HeaderError("JPEG without a frame header before its scan")
        (length,) = _unpack(">H", data, pos)
        if marker in _JPEG_SOF:
            height, width = _unpack(">HH", data, pos + 3)
            return ImageHeader("JPEG", width, height)
        pos += max(length, 2)
    raise HeaderError("truncated header")


def _bmp(data: bytes) -> ImageHeader:
    (dib,) = _unpack("<I", data, 14)
    if dib == 12:
        width, height = _unpack("<HH", data, 18)
    else:
        width, height = _unpack("<ii", data, 18)
    return ImageHeader("BMP", abs(width), abs(height))


def _pnm(data: bytes) -> ImageHeader:
    head = data[:4096]
    match = _PNM.match(head) or _PAM.match(head)
    if match is None:
        raise HeaderError("PNM without a readable width and height")
    return ImageHeader("PNM", int(match.group(1)), int(match.group(2)))


def image_header(data: bytes) -> ImageHeader:
    """The format and declared size of the image file whose content is ``data``.

    Raises:
        HeaderError: not one of :data:`FORMATS`, or a header too short or inconsistent
            to give a width and height.
    """
    if data.startswith(_PNG_SIGNATURE):
        return _png(data)
    if data[:4] in (b"II*\x00", b"MM\x00*", b"II+\x00", b"MM\x00+"):
        return _tiff(data)
    if data.startswith(b"\xff\xd8"):
        return _jpeg(data)
    if data.startswith(b"BM"):
        return _bmp(data)
    if len(data) > 2 and data[:1] == b"P" and data[1:2] in b"1234567":
        return _pnm(data)
    raise HeaderError(f"not a {', '.join(FORMATS[:-1])} or {FORMATS[-1]} image")
