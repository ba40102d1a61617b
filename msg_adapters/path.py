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
"""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
from nav_msgs.msg import Path

from msg_adapters.errors import PathConversionError
from msg_adapters.frames import XRAY_SOURCE_FRAME
from msg_adapters.header import StampLike, make_header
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
    quats = np.zeros((k, 4))
    quats[:, 3] = 1.0
    if k < 2:
        return quats
    steps = np.diff(points, axis=0)  # (K-1, 3)
    lengths = np.linalg.norm(steps, axis=1)
    good = lengths > _MIN_STEP_MM
    if not np.any(good):
        return quats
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
    w = np.where(dx >= 0, 1.0 + dx, (dy * dy + dz * dz) / np.where(dx >= 0, 2.0, 1.0 - dx))
    q = np.stack([np.zeros(k), 0.0 - dz, dy, w], axis=1)
    norm = np.linalg.norm(q, axis=1)
    antiparallel = norm < 1e-150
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
