"""Reading fluoroscopy frames from image files (PNG, TIFF) into arrays.

What ``stent-instantiation detect IMAGE`` accepts (DESIGN.md, "Contracts"): an 8/16-bit
single-channel PNG or TIFF, as the simulator writes it, or a float TIFF (JPEG, BMP and
PNM greys are read too). The pixel values are returned as stored (no scaling); the
detector normalises them.

Limits (:data:`~stent_instantiation.io.limits.LIMITS`): the file is read whole but at most
``image.file_bytes``; its header's declared width and height
(:func:`~stent_instantiation.io.image_headers.image_header`) must be within
``image.side_px`` *before* a decoder runs. Decoding is from the bytes in memory with
OpenCV's log silenced and the C libraries' messages (libpng, libtiff write to the
process's stderr) captured: a broken file gives one line, with what the library said.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path

import cv2
import numpy as np

from stent_instantiation.errors import DetectionError
from stent_instantiation.io.image_headers import HeaderError, image_header
from stent_instantiation.io.limits import LIMITS, limit_error
from stent_instantiation.io.messages import one_line, source_name
from stent_instantiation.io.text_file import read_bytes

#: One decode at a time: the stderr capture and OpenCV's log level are process-wide.
_DECODE_LOCK = threading.Lock()


@contextlib.contextmanager
def _captured_stderr() -> Iterator[list[str]]:
    """Capture what C code writes to file descriptor 2; the list gets it on exit.

    Also silences OpenCV's own log for the duration (restored after). Where fd 2 cannot
    be redirected, nothing is captured.
    """
    captured: list[str] = []
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    with _DECODE_LOCK, tempfile.TemporaryFile() as sink:
        try:
            sys.stderr.flush()
            saved = os.dup(2)
        except (OSError, ValueError):
            saved = None
        try:
            if saved is not None:
                os.dup2(sink.fileno(), 2)
            yield captured
        finally:
            if saved is not None:
                os.dup2(saved, 2)
                os.close(saved)
            cv2.utils.logging.setLogLevel(level)
            sink.seek(0)
            captured.append(sink.read(4096).decode("utf-8", "replace"))


def _decode(data: bytes, name: str, fmt: str) -> np.ndarray:
    """The decoded image of ``data`` (``IMREAD_UNCHANGED``), or a one-line error."""
    img, problem = None, ""
    with _captured_stderr() as said:
        try:
            img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
        except cv2.error as exc:
            problem = str(exc)
    if img is None:
        detail = " ".join((problem or "".join(said)).split())
        detail = f" ({one_line(detail, 160)})" if detail else ""
        raise DetectionError(f"{name}: cannot decode the {fmt} image{detail}")
    return img


def read_image(path: str | Path) -> np.ndarray:
    """A single-channel 8/16-bit (or float TIFF) image file as an ``(H, W)`` array.

    The dtype is the file's (``uint8``, ``uint16``, ``float32``); a ``(H, W, 1)`` image
    is squeezed.

    Raises:
        DetectionError: the file cannot be read, is not an image of a known format,
            cannot be decoded, or is not single-channel; a LimitError (also
            ``DetectionError``) when the file or its declared size is over the limit.
            Every message names the file.
    """
    name = source_name(path)
    data = read_bytes(path, DetectionError, "image", int(LIMITS["image.file_bytes"].high))
    try:
        header = image_header(data)
    except HeaderError as exc:
        raise DetectionError(f"{name}: cannot read image: {exc}") from None
    side = LIMITS["image.side_px"]
    if not all(1 <= n <= side.high for n in (header.width, header.height)):
        raise limit_error(DetectionError)(
            f"{name}: the {header.format} header declares {header.width} x {header.height} "
            f"pixels; each side must be within {side.describe()} (refused before decoding)"
        )
    img = _decode(data, name, header.format)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim != 2:
        raise DetectionError(
            f"image {name} must be single-channel, got shape {img.shape} (convert it to grey)"
        )
    return img
