"""Image files: the declared size read from the header and refused before decoding."""

from __future__ import annotations

import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from stent_instantiation.errors import DetectionError, LimitError
from stent_instantiation.io.image_headers import HeaderError, ImageHeader, image_header
from stent_instantiation.io.images import read_image
from stent_instantiation.io.limits import LIMITS

SIDE = int(LIMITS["image.side_px"].high)


def _png(width: int, height: int) -> bytes:
    """A PNG with a valid IHDR declaring ``width x height`` and a tiny IDAT."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        body = kind + data
        return struct.pack(">I", len(data)) + body + struct.pack(">I", zlib.crc32(body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 16)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def _tiff(width: int, height: int, big_endian: bool = False) -> bytes:
    """A TIFF header with one IFD of ImageWidth / ImageLength (LONG) and no image data."""
    o = ">" if big_endian else "<"
    head = (b"MM\x00*" if big_endian else b"II*\x00") + struct.pack(o + "I", 8)
    entries = struct.pack(o + "HHII", 256, 4, 1, width) + struct.pack(o + "HHII", 257, 4, 1, height)
    return head + struct.pack(o + "H", 2) + entries + struct.pack(o + "I", 0)


def _bigtiff(width: int, height: int) -> bytes:
    head = b"II+\x00" + struct.pack("<HHQ", 8, 0, 16)
    entries = struct.pack("<HHQQ", 256, 16, 1, width) + struct.pack("<HHQQ", 257, 3, 1, height)
    return head + struct.pack("<Q", 2) + entries + struct.pack("<Q", 0)


@pytest.mark.parametrize("ext", [".png", ".tif", ".jpg", ".bmp", ".pgm"])
def test_header_matches_what_opencv_decodes(tmp_path: Path, ext: str) -> None:
    img = (np.arange(48 * 64).reshape(48, 64) % 251).astype(np.uint8)
    path = tmp_path / f"frame{ext}"
    assert cv2.imwrite(str(path), img)
    header = image_header(path.read_bytes())
    assert (header.width, header.height) == (64, 48)
    assert read_image(path).shape == (48, 64)


@pytest.mark.parametrize(
    ("data", "expected"),
    [
        (_png(100_000, 100_000), ImageHeader("PNG", 100_000, 100_000)),
        (_tiff(70_000, 3), ImageHeader("TIFF", 70_000, 3)),
        (_tiff(5, 9, big_endian=True), ImageHeader("TIFF", 5, 9)),
        (_bigtiff(2**40, 7), ImageHeader("TIFF", 2**40, 7)),
        (b"P5\n# comment\n 640 480\n255\n", ImageHeader("PNM", 640, 480)),
        (b"P7\nWIDTH 9\nHEIGHT 4\nDEPTH 1\nMAXVAL 255\nENDHDR\n", ImageHeader("PNM", 9, 4)),
        (
            b"\xff\xd8\xff\xe0\x00\x04ab\xff\xc0\x00\x0b\x08\x12\x34\x56\x78\x01",
            ImageHeader("JPEG", 0x5678, 0x1234),
        ),
        (b"BM" + bytes(12) + struct.pack("<Iii", 40, 30, -20), ImageHeader("BMP", 30, 20)),
    ],
)
def test_declared_sizes(data: bytes, expected: ImageHeader) -> None:
    assert image_header(data) == expected


@pytest.mark.parametrize(
    "data",
    [
        b"",
        b"GIF89a....",
        b"\x89PNG\r\n\x1a\n\x00\x00",
        _png(4, 4)[:20],
        b"II*\x00\xff\xff\xff\x7f",
        _tiff(4, 4)[:14],
        b"II*\x00" + struct.pack("<I", 8) + struct.pack("<H", 0) + bytes(4),
        b"\xff\xd8\xff\xda\x00\x02",
        b"\xff\xd8\x00",
        b"BM\x00",
        b"P5 wide tall",
    ],
)
def test_broken_headers_are_header_errors(data: bytes) -> None:
    with pytest.raises(HeaderError):
        image_header(data)


def test_oversized_declaration_is_refused_before_decoding(tmp_path: Path, capfd, one_line) -> None:
    for name, data in (("huge.png", _png(100_000, 100_000)), ("wide.tif", _tiff(SIDE + 1, 2))):
        path = tmp_path / name
        path.write_bytes(data)
        with pytest.raises(DetectionError) as info:
            read_image(path)
        assert isinstance(info.value, LimitError)
        one_line(info.value, str(path), "declares", f"within [1, {SIDE}] px", "before decoding")
    assert capfd.readouterr().err == ""


def test_corrupt_data_is_one_line_and_prints_nothing(tmp_path: Path, capfd, one_line) -> None:
    img = (np.arange(64 * 64).reshape(64, 64)).astype(np.uint16)
    good = tmp_path / "good.png"
    cv2.imwrite(str(good), img)
    data = good.read_bytes()
    bad = tmp_path / "bad.png"
    bad.write_bytes(data[:60] + b"\x00" * 20 + data[80:])
    with pytest.raises(DetectionError) as info:
        read_image(bad)
    one_line(info.value, str(bad), "cannot decode the PNG image")
    tif = tmp_path / "good.tif"
    cv2.imwrite(str(tif), img)
    broken = tmp_path / "bad.tif"
    t = tif.read_bytes()
    broken.write_bytes(t[:8] + b"\xff" * 40 + t[48:])
    with pytest.raises(DetectionError) as info:
        read_image(broken)
    one_line(info.value, str(broken), "TIFF")
    assert capfd.readouterr().err == ""  # libpng / libtiff / OpenCV said nothing
    np.testing.assert_array_equal(read_image(good), img)


def test_not_an_image_and_unreadable(tmp_path: Path, one_line) -> None:
    text = tmp_path / "notes.png"
    text.write_text("hello")
    with pytest.raises(DetectionError) as info:
        read_image(text)
    one_line(info.value, str(text), "not a PNG, TIFF, JPEG, BMP or PNM image")
    with pytest.raises(DetectionError) as info:
        read_image(tmp_path)
    one_line(info.value, str(tmp_path), "cannot read image file")
    with pytest.raises(DetectionError, match="cannot read"):
        read_image(tmp_path / "absent.png")


def test_file_size_limit(tmp_path: Path, one_line) -> None:
    path = tmp_path / "big.png"
    limit = int(LIMITS["image.file_bytes"].high)
    with open(path, "wb") as f:
        f.write(_png(4, 4))
        f.truncate(limit + 1)  # sparse: no disk used
    with pytest.raises(LimitError) as info:
        read_image(path)
    one_line(info.value, str(path), f"larger than the limit of {limit} bytes")


def test_stderr_works_after_a_decode(tmp_path: Path, capfd) -> None:
    path = tmp_path / "a.png"
    cv2.imwrite(str(path), np.zeros((8, 8), np.uint8))
    read_image(path)
    import sys

    print("still here", file=sys.stderr)
    assert "still here" in capfd.readouterr().err
