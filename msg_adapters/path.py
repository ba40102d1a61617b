"""Polylines (mm) ↔ ``nav_msgs/Path`` (metres): the centreline and the target paths.

A polyline is ``(K, 3)`` float64 points in **mm**; the path's poses carry them in
**metres**. Every ``PoseStamped`` gets its own new ``Header`` with the path's stamp and
frame id (never a shared object).

Orientation of each pose: its x axis points along the path. The tangent at point ``i`` is
the forward difference ``p[i+1] - p[i]``; the last point reuses the previous tangent; a
zero-length step (repeated point) reuses the nearest non-zero tangent before it (or after
it, at the start). The quaternion is that of the minimal rotation taking ``+x`` to the unit
tangent (axis ``x × d``); for ``d = -x`` it is the half turn about ``+z``. A single point,
or a path whose points all coincide, gets the identity orientation.

An empty polyline gives an empty path that still has its stamp and frame id (DESIGN.md:
publish an empty path when there is nothing to plan).

:func:`polyline_to_path_bytes` gives the CDR bytes of the same message without building a
``PoseStamped`` per point (:mod:`msg_adapters.cdr_template`): a ``Path`` of two sentinel
poses is serialised once per frame id; in CDR every pose after the first starts at a
multiple of 8 (the previous one ends with float64s), so poses ``1..K-1`` are the same
record (header, padding, 7 float64) repeated, and NumPy writes the records.
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from nav_msgs.msg import Path
from std_msgs.msg import Header

from msg_adapters.cdr_template import (
    POINT_SENTINEL,
    TemplateCache,
    TemplateError,
    sentinel_point,
    sentinel_stamp,
    serialize,
    stamp_bytes,
)
from msg_adapters.errors import PathConversionError
from msg_adapters.frames import XRAY_SOURCE_FRAME
from msg_adapters.header import StampLike, make_header, make_stamp
from msg_adapters.units import m_to_mm, mm_to_m

_MIN_STEP_MM = 1e-12
"""Steps shorter than this (mm) count as zero-length."""


def _as_polyline(points_mm: np.ndarray) -> np.ndarray:
    points = np.asarray(points_mm, dtype=np.float64)
    if points.size == 0:
        return points.reshape(0, 3)
    if points.ndim != 2 or points.shape[1] != 3:
        raise PathConversionError(f"points_mm: expected shape (K, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(points), axis=1))[0])
        raise PathConversionError(f"points_mm[{bad}]: {points[bad].tolist()} is not finite")
    return points


def tangent_quaternions(points_mm: np.ndarray) -> np.ndarray:
    """``(K, 4)`` quaternions ``[x, y, z, w]`` turning ``+x`` onto the path tangent.

    See the module docstring for the tangent rule; ``K = 0`` gives ``(0, 4)``.
    """
    points = _as_polyline(points_mm)
    k = len(points)
    identity = np.zeros((k, 4))
    identity[:, 3] = 1.0
    if k < 2:
        return identity
    steps = points[1:] - points[:-1]  # (K-1, 3)
    lengths = np.sqrt(np.add.reduce(steps * steps, axis=1))  # = np.linalg.norm(axis=1)
    good = lengths > _MIN_STEP_MM
    if good.all():  # the usual case: every point its own forward step, the last the previous
        d = np.empty((k, 3))
        np.divide(steps, lengths[:, None], out=d[:-1])
        d[-1] = d[-2]
    elif not good.any():
        return identity
    else:
        # Index of the tangent used at each point: own forward step, else the nearest good
        # one before it, else the first good one after it.
        idx = np.where(good, np.arange(k - 1), -1)
        idx = np.maximum.accumulate(idx)
        idx[idx < 0] = int(np.flatnonzero(good)[0])
        idx = np.append(idx, idx[-1])  # the last point reuses the previous tangent
        d = steps[idx] / lengths[idx, None]  # (K, 3) unit tangents
    dx, dy, dz = d[:, 0], d[:, 1], d[:, 2]
    # q ∝ (x × d, 1 + x·d) = (0, -dz, dy, 1 + dx); 1 + dx without cancellation for dx < 0.
    # (1 - dx is 0 only where dx = 1, a point of the other branch: no division by zero.)
    forward = dx >= 0
    q = np.empty((k, 4))
    q[:, 0] = 0.0
    np.subtract(0.0, dz, out=q[:, 1])
    q[:, 2] = dy
    q[:, 3] = np.where(forward, 1.0 + dx, (dy * dy + dz * dz) / np.where(forward, 2.0, 1.0 - dx))
    norm = np.sqrt(np.add.reduce(q * q, axis=1))
    antiparallel = norm < 1e-150
    if antiparallel.any():
        q[antiparallel] = (0.0, 0.0, 1.0, 0.0)
        norm[antiparallel] = 1.0
    return q / norm[:, None]


def polyline_to_path(
    points_mm: np.ndarray, stamp: StampLike, frame_id: str = XRAY_SOURCE_FRAME
) -> Path:
    """A ``nav_msgs/Path`` through ``points_mm (K, 3)`` (mm; ``K`` may be 0).

    Raises:
        PathConversionError: wrong shape or non-finite points.
    """
    points = _as_polyline(points_mm)
    quats = tangent_quaternions(points)
    msg = Path(header=make_header(stamp, frame_id))
    msg.poses = [
        PoseStamped(
            header=make_header(msg.header.stamp, frame_id),
            pose=Pose(
                position=Point(x=p[0], y=p[1], z=p[2]),
                orientation=Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )
        for p, q in zip(mm_to_m(points).tolist(), quats.tolist(), strict=True)
    ]
    return msg


class _PathTemplate:
    """The constant bytes of a ``Path`` in one frame id (:func:`polyline_to_path_bytes`).

    ``prefix``: up to the first pose's float64s (the path's header, the pose count, the
    first pose's header and padding); ``record``: a later pose's header and padding
    (its float64s follow); ``empty``: the path with no poses. Stamps are written at
    ``prefix_stamps``, ``record_stamp`` and ``empty_stamp``; the count at ``count_at``.
    """

    def __init__(self, frame_id: str) -> None:
        def path(k: int) -> Path:
            msg = Path(header=Header(stamp=sentinel_stamp(), frame_id=frame_id))
            msg.poses = [
                PoseStamped(
                    header=Header(stamp=sentinel_stamp(), frame_id=frame_id),
                    pose=Pose(position=sentinel_point()),
                )
                for _ in range(k)
            ]
            return msg

        data = serialize(path(2))
        empty = serialize(path(0))
        stamp = stamp_bytes(sentinel_stamp())
        point = np.array(POINT_SENTINEL, "<f8").tobytes()
        s0 = data.find(stamp)
        s1 = data.find(stamp, s0 + 8)
        p0 = data.find(point)
        p1 = data.find(point, p0 + 56)
        s2 = data.find(stamp, p0 + 56)
        if (
            data[:2] != b"\x00\x01"
            or min(s0, s1, s2, p0, p1) < 0
            or not s1 < p0 < s2 < p1
            or data[s1 - 4 : s1] != (2).to_bytes(4, "little")
            or p1 + 56 != len(data)
            or (p1 - p0) % 8
        ):
            raise TemplateError(f"unexpected CDR layout of nav_msgs/Path in {frame_id!r}")
        self.prefix = data[:p0]
        self.prefix_stamps = (s0, s1)
        self.count_at = s1 - 4
        self.record = np.frombuffer(data[p0 + 56 : p1], np.uint8)
        self.record_stamp = s2 - (p0 + 56)
        self.empty = empty
        self.empty_stamp = empty.find(stamp)
        if self.empty_stamp < 0 or empty[:2] != b"\x00\x01":
            raise TemplateError(f"unexpected CDR layout of an empty nav_msgs/Path in {frame_id!r}")


_TEMPLATES = TemplateCache(_PathTemplate)


def polyline_to_path_bytes(
    points_mm: np.ndarray, stamp: StampLike, frame_id: str = XRAY_SOURCE_FRAME
) -> bytes:
    """The CDR bytes of :func:`polyline_to_path` (module docstring), for ``publish(data)``.

    Deserialises to a message equal field by field to :func:`polyline_to_path`'s (the same
    float64 values); only unspecified padding bytes may differ from rclpy's serialisation.

    Raises:
        PathConversionError: as :func:`polyline_to_path`.
    """
    points = _as_polyline(points_mm)
    if not isinstance(frame_id, str):
        return serialize(polyline_to_path(points, stamp, frame_id))
    time = stamp_bytes(make_stamp(stamp))
    try:
        tpl = _TEMPLATES.get(frame_id)
    except TemplateError:  # not little-endian CDR: rclpy serialises
        return serialize(polyline_to_path(points, stamp, frame_id))
    k = len(points)
    if k == 0:
        at = tpl.empty_stamp
        return b"".join((tpl.empty[:at], time, tpl.empty[at + 8 :]))
    values = np.empty((k, 7), "<f8")
    values[:, :3] = mm_to_m(points)
    values[:, 3:] = tangent_quaternions(points)
    prefix = bytearray(tpl.prefix)
    for at in tpl.prefix_stamps:
        prefix[at : at + 8] = time
    prefix[tpl.count_at : tpl.count_at + 4] = k.to_bytes(4, "little")
    g = len(tpl.record)
    records = np.empty((k - 1, g + 56), np.uint8)
    records[:, :g] = tpl.record
    records[:, tpl.record_stamp : tpl.record_stamp + 8] = np.frombuffer(time, np.uint8)
    records[:, g:] = values[1:].view(np.uint8).reshape(k - 1, 56)
    return b"".join((prefix, values[0].tobytes(), records.tobytes()))


def path_to_polyline(msg: Path) -> np.ndarray:
    """The ``(K, 3)`` positions (mm) of a ``nav_msgs/Path``; orientations are ignored.

    Raises:
        PathConversionError: non-finite positions.
    """
    positions_m = np.array(
        [(s.pose.position.x, s.pose.position.y, s.pose.position.z) for s in msg.poses],
        dtype=np.float64,
    ).reshape(-1, 3)
    return _as_polyline(m_to_mm(positions_m))
