"""``sensor_msgs/Image`` ↔ 2D ``numpy`` array, for single-channel encodings.

Supported encodings (:data:`ENCODING_DTYPES`): ``mono8`` (uint8), ``mono16`` and
``16UC1`` (uint16), ``32FC1`` (float32). Arrays are ``(height, width)``, row ``v``,
column ``u`` (pixel values carry no unit; no mm/m conversion applies to images).

Reading honours ``is_bigendian`` (the result is always native byte order) and row padding
(``step > width * bytes_per_pixel``); writing produces little-endian data with
``is_bigendian = 0`` and ``step = width * bytes_per_pixel`` unless a larger ``step`` is
asked for (the padding bytes are zero). ``data`` is built with ``ndarray.tobytes()``.
Every malformed message or unfit array raises :class:`ImageConversionError`.
"""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import Image

from msg_adapters.errors import ImageConversionError
from msg_adapters.frames import XRAY_SOURCE_FRAME
from msg_adapters.header import StampLike, make_header

ENCODING_DTYPES: dict[str, np.dtype] = {
    "mono8": np.dtype(np.uint8),
    "mono16": np.dtype(np.uint16),
    "16UC1": np.dtype(np.uint16),
    "32FC1": np.dtype(np.float32),
}
"""Supported encodings and the (native) dtype of their arrays."""

_UINT32_MAX = 2**32 - 1


def _encoding_dtype(encoding: object) -> np.dtype:
    dtype = ENCODING_DTYPES.get(encoding) if isinstance(encoding, str) else None
    if dtype is None:
        raise ImageConversionError(
            f"encoding: {encoding!r} is not supported; supported: {', '.join(ENCODING_DTYPES)}"
        )
    return dtype


def image_to_msg(
    array: np.ndarray,
    encoding: str,
    stamp: StampLike,
    frame_id: str = XRAY_SOURCE_FRAME,
    *,
    step: int | None = None,
) -> Image:
    """A ``sensor_msgs/Image`` from a ``(height, width)`` array.

    Args:
        array: ``(height, width)`` array whose dtype matches ``encoding`` exactly (uint8 for
            ``mono8``, uint16 for ``mono16``/``16UC1``, float32 for ``32FC1``; any byte
            order). No silent casting: a float64 image for ``32FC1`` is an error.
        encoding: one of :data:`ENCODING_DTYPES`.
        stamp: header stamp (:data:`msg_adapters.header.StampLike`).
        frame_id: header frame id.
        step: row length in bytes; default ``width * bytes_per_pixel``. A larger value pads
            each row with zero bytes.

    Raises:
        ImageConversionError: unsupported encoding, wrong dtype or shape, zero height or
            width, ``step`` too small.
    """
    dtype = _encoding_dtype(encoding)
    arr = np.asarray(array)
    if arr.ndim != 2:
        raise ImageConversionError(
            f"array: expected a 2D (height, width) array for {encoding}, got shape {arr.shape}"
        )
    if arr.dtype.kind != dtype.kind or arr.dtype.itemsize != dtype.itemsize:
        raise ImageConversionError(
            f"array: dtype {arr.dtype} does not match encoding {encoding} (needs {dtype})"
        )
    height, width = arr.shape
    if height == 0 or width == 0:
        raise ImageConversionError(f"array: height={height} and width={width} must be > 0")
    row_bytes = width * dtype.itemsize
    step = row_bytes if step is None else step
    if isinstance(step, bool) or not isinstance(step, (int, np.integer)):
        raise ImageConversionError(f"step: expected an int, got {step!r}")
    step = int(step)
    if step < row_bytes:
        raise ImageConversionError(
            f"step: {step} is smaller than width * bytes_per_pixel = {width} * "
            f"{dtype.itemsize} = {row_bytes}"
        )
    if height > _UINT32_MAX or width > _UINT32_MAX or step > _UINT32_MAX:
        raise ImageConversionError(f"step={step}/width={width}/height={height} exceed uint32")
    little = np.ascontiguousarray(arr, dtype=dtype.newbyteorder("<"))
    if step == row_bytes:
        data = little.tobytes()
    else:
        padded = np.zeros((height, step), dtype=np.uint8)
        padded[:, :row_bytes] = little.view(np.uint8).reshape(height, row_bytes)
        data = padded.tobytes()
    msg = Image(
        header=make_header(stamp, frame_id),
        height=height,
        width=width,
        encoding=encoding,
        is_bigendian=0,
        step=step,
    )
    msg.data = data
    return msg


def msg_to_image(msg: Image) -> np.ndarray:
    """The ``(height, width)`` array of a ``sensor_msgs/Image`` (a new, native-order array).

    The dtype is :data:`ENCODING_DTYPES` ``[msg.encoding]``. Row padding is dropped and
    big-endian data (``is_bigendian != 0``) is converted to native byte order.

    Raises:
        ImageConversionError: unsupported encoding; ``height`` or ``width`` zero; ``step``
            smaller than ``width * bytes_per_pixel``; ``len(data) != height * step``.
    """
    dtype = _encoding_dtype(msg.encoding)
    height, width, step = int(msg.height), int(msg.width), int(msg.step)
    if height == 0 or width == 0:
        raise ImageConversionError(
            f"height={height}, width={width}: an image must have at least one pixel"
        )
    row_bytes = width * dtype.itemsize
    if step < row_bytes:
        raise ImageConversionError(
            f"step: {step} is smaller than width * bytes_per_pixel = {width} * "
            f"{dtype.itemsize} = {row_bytes} ({msg.encoding})"
        )
    raw = np.frombuffer(msg.data, dtype=np.uint8)
    if raw.size != height * step:
        short = "too short" if raw.size < height * step else "too long"
        raise ImageConversionError(
            f"data: length {raw.size} is {short}; expected height * step = {height} * {step} "
            f"= {height * step}"
        )
    rows = raw.reshape(height, step)[:, :row_bytes]
    order = ">" if msg.is_bigendian and dtype.itemsize > 1 else "<"
    wire = np.ascontiguousarray(rows).view(dtype.newbyteorder(order)).reshape(height, width)
    return wire.astype(dtype)  # always a copy: never aliases the message buffer
