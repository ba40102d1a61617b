"""Checks of single ROS 2 messages read from a bag: CDR against the schema, then sizes.

:class:`MessageChecker` deserialises each message with the ``rosbags`` ``ROS2_JAZZY``
typestore (types it does not know are registered from the bag's ``ros2msg`` schema): the
lengths inside the CDR must fit and nothing may be left over. Then, per type,
``sensor_msgs/Image``: ``step * height == len(data)`` and ``step >= width *``
:func:`bytes_per_pixel` ``(encoding)``; ``sensor_msgs/PointCloud2``: ``row_step * height ==
len(data)``, ``point_step * width <= row_step`` and every field inside a point.
"""

from __future__ import annotations

import re
from collections.abc import Callable
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from stent_instantiation.nodes.tools.mcap_check import BagChannel, one_line

__all__ = ["MessageChecker", "bytes_per_pixel"]

_FIXED_BPP = {
    "mono8": 1,
    "mono16": 2,
    "rgb8": 3,
    "bgr8": 3,
    "rgba8": 4,
    "bgra8": 4,
    "rgb16": 6,
    "bgr16": 6,
    "rgba16": 8,
    "bgra16": 8,
    "yuv422": 2,
    "uyvy": 2,
    "yuyv": 2,
    "yuv422_yuy2": 2,
}
_CV_ENCODING = re.compile(r"^(8|16|32|64)(U|S|F)C([1-9][0-9]?)$")
_BAYER = re.compile(r"^bayer_(rggb|bggr|gbrg|grbg)(8|16)$")
#: PointCloud2 PointField datatype -> bytes.
_FIELD_BYTES = {1: 1, 2: 1, 3: 2, 4: 2, 5: 4, 6: 4, 7: 4, 8: 8}


def bytes_per_pixel(encoding: str) -> int | None:
    """Bytes per pixel of a ``sensor_msgs/Image`` encoding (None when it is not known)."""
    if encoding in _FIXED_BPP:
        return _FIXED_BPP[encoding]
    m = _CV_ENCODING.match(encoding)
    if m:
        return int(m.group(1)) // 8 * int(m.group(3))
    m = _BAYER.match(encoding)
    return int(m.group(2)) // 8 if m else None


def _image_problem(msg: Any) -> str | None:
    height, width, step, n = int(msg.height), int(msg.width), int(msg.step), len(msg.data)
    if step * height != n:
        return f"Image step * height = {step} * {height} = {step * height} != len(data) {n}"
    bpp = bytes_per_pixel(str(msg.encoding))
    if bpp is not None and step < width * bpp:
        return f"Image step {step} < width {width} * {bpp} bytes per pixel ({msg.encoding!r})"
    return None


def _cloud_problem(msg: Any) -> str | None:
    height, width, n = int(msg.height), int(msg.width), len(msg.data)
    row_step, point_step = int(msg.row_step), int(msg.point_step)
    if row_step * height != n:
        return f"PointCloud2 row_step * height = {row_step * height} != len(data) {n}"
    if point_step * width > row_step:
        return f"PointCloud2 point_step * width = {point_step * width} > row_step {row_step}"
    for f in msg.fields:
        size = _FIELD_BYTES.get(int(f.datatype))
        if size is None:
            return f"PointCloud2 field {f.name!r}: datatype {int(f.datatype)} is not 1..8"
        if int(f.offset) + size * max(int(f.count), 1) > point_step:
            return f"PointCloud2 field {f.name!r} ends beyond point_step {point_step}"
    return None


_SEMANTIC_CHECKS: dict[str, Callable[[Any], str | None]] = {
    "sensor_msgs/msg/Image": _image_problem,
    "sensor_msgs/msg/PointCloud2": _cloud_problem,
}


class MessageChecker:
    """Deserialises messages with the ``rosbags`` typestore and checks their sizes.

    Call :meth:`problem` (or the object) with a channel and the CDR bytes.
    """

    def __init__(self) -> None:
        self._store = get_typestore(Stores.ROS2_JAZZY)

    def _ensure_type(self, channel: BagChannel) -> str | None:
        if channel.msgtype in self._store.fielddefs:
            return None
        if channel.schema_encoding != "ros2msg" or not channel.schema_data:
            return f"type {channel.msgtype!r} is unknown and its schema is not ros2msg"
        try:
            self._store.register(get_types_from_msg(channel.schema_data, channel.msgtype))
        except Exception as exc:  # rosbags' parser errors have no common base
            return f"schema of {channel.msgtype!r} cannot be parsed ({one_line(exc, 80)})"
        return None

    def problem(self, channel: BagChannel, data: bytes | memoryview) -> str | None:
        """What is wrong with one message of ``channel`` (None: nothing)."""
        if channel.message_encoding != "cdr":
            return f"channel {channel.topic!r}: message encoding {channel.message_encoding!r}"
        where = f"message on {channel.topic!r} ({channel.msgtype})"
        bad_type = self._ensure_type(channel)
        if bad_type:
            return f"{where}: {bad_type}"
        try:
            msg = self._store.deserialize_cdr(bytes(data), channel.msgtype)
            check = _SEMANTIC_CHECKS.get(channel.msgtype)
            issue = check(msg) if check else None
        except Exception as exc:  # SerdeError, ValueError, MemoryError, ...
            return f"{where} does not deserialise: {type(exc).__name__}: {one_line(exc, 100)}"
        return f"{where}: {issue}" if issue else None

    def __call__(self, channel: BagChannel, data: bytes | memoryview) -> str | None:
        """The same as :meth:`problem`."""
        return self.problem(channel, data)
