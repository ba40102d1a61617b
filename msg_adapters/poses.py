"""Rotations, ``geometry_msgs/Pose`` and ``geometry_msgs/PoseArray`` ↔ ``(R, t)``.

Core poses follow DESIGN.md: ``p_camera = R @ p_object + t`` with ``R`` a proper rotation
``(3, 3)`` and ``t`` in **millimetres**. In messages the position is ``t`` in **metres**
(``t_mm / 1000``) and the orientation is the unit quaternion of ``R``. Quaternions here are
``(..., 4)`` arrays in the ROS order ``[x, y, z, w]``, normalised, with ``w >= 0``.

Failed segments in a ``PoseArray`` (segment poses, ``/stent/segment_poses``): the array
index always equals the segment index, so a failed segment keeps its slot and is encoded,
by the ``failed`` argument of :func:`poses_to_msg`, as

- ``"nan"`` (default): position and all four quaternion components NaN;
- ``"zero"``: a NaN-free sentinel for consumers that reject NaN: position ``(0, 0, 0)``
  and the all-zero (invalid, norm 0) quaternion.

:func:`msg_to_poses` reads both: a pose with any non-finite value or a quaternion of norm
below :data:`MIN_QUATERNION_NORM` is failed, and comes back as NaN ``R`` and ``t`` with
``valid = False``.
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
from geometry_msgs.msg import Point, Pose, PoseArray, Quaternion

from msg_adapters.errors import PoseConversionError
from msg_adapters.frames import XRAY_SOURCE_FRAME
from msg_adapters.header import StampLike, make_header
from msg_adapters.units import m_to_mm, mm_to_m

ROTATION_TOLERANCE = 1e-6
"""Largest accepted ``|R^T R - I|`` entry for a rotation matrix."""

MIN_QUATERNION_NORM = 1e-6
"""A message quaternion shorter than this is the "failed" sentinel (or garbage)."""


class SegmentPoses(NamedTuple):
    """Per-segment poses read from a ``PoseArray`` (index = segment index).

    Attributes:
        R: ``(n, 3, 3)`` rotations, NaN for failed segments.
        t_mm: ``(n, 3)`` translations in mm, NaN for failed segments.
        valid: ``(n,)`` bool, False for failed segments.
    """

    R: np.ndarray
    t_mm: np.ndarray
    valid: np.ndarray


def _check_rotations(R: np.ndarray, what: str, indices: np.ndarray | None = None) -> None:
    """Raise unless every finite ``R[i]`` of ``(n, 3, 3)`` is a proper rotation.

    ``indices`` (``(n,)``) are the indices to name in the message (default ``0..n-1``).
    """
    if len(R) == 0:
        return
    err = np.abs(np.einsum("nji,njk->nik", R, R) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > ROTATION_TOLERANCE) | (det <= 0))
    if bad.size:
        i = int(bad[0])
        name = i if indices is None else int(indices[i])
        raise PoseConversionError(
            f"{what}[{name}]: not a proper rotation (max |R^T R - I| = {err[i]:.3g}, "
            f"det = {det[i]:.6g}; tolerance {ROTATION_TOLERANCE})"
        )


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Unit quaternions ``(..., 4)`` ``[x, y, z, w]``, ``w >= 0``, of rotations ``(..., 3, 3)``.

    Shepperd's method: of ``trace``, ``R00``, ``R11``, ``R22`` the largest picks the
    component computed from a square root (always >= 1/2 in magnitude), the other three
    come from sums/differences of off-diagonal entries, so the result is accurate for every
    rotation, 180° turns included. The result is normalised and made canonical (``w >= 0``;
    for ``w == 0`` the square-root component is positive). The input must be finite.

    Raises:
        PoseConversionError: wrong shape, non-finite values or not a proper rotation.
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise PoseConversionError(f"R: expected shape (..., 3, 3), got {R.shape}")
    lead = R.shape[:-2]
    Rn = R.reshape(-1, 3, 3)
    if not np.all(np.isfinite(Rn)):
        raise PoseConversionError("R: contains non-finite values")
    _check_rotations(Rn, "R")
    r00, r11, r22 = Rn[:, 0, 0], Rn[:, 1, 1], Rn[:, 2, 2]
    trace = r00 + r11 + r22
    diag = np.stack([trace, r00, r11, r22], axis=1)  # (n, 4)
    k = np.argmax(diag, axis=1)
    # Radicand 1 + 2 d_k - trace: 1 + trace, 1 + R00 - R11 - R22, ... (>= 1 for the max).
    s = 2.0 * np.sqrt(np.maximum(1.0 + 2.0 * diag[np.arange(len(k)), k] - trace, 1e-300))
    a21_12 = Rn[:, 2, 1] - Rn[:, 1, 2]
    a02_20 = Rn[:, 0, 2] - Rn[:, 2, 0]
    a10_01 = Rn[:, 1, 0] - Rn[:, 0, 1]
    s01_10 = Rn[:, 0, 1] + Rn[:, 1, 0]
    s02_20 = Rn[:, 0, 2] + Rn[:, 2, 0]
    s12_21 = Rn[:, 1, 2] + Rn[:, 2, 1]
    # Candidate quaternions [x, y, z, w] * s for each choice of k.
    cand = np.stack(
        [
            np.stack([a21_12, a02_20, a10_01, 0.25 * s * s], axis=1),  # k = 0: w
            np.stack([0.25 * s * s, s01_10, s02_20, a21_12], axis=1),  # k = 1: x
            np.stack([s01_10, 0.25 * s * s, s12_21, a02_20], axis=1),  # k = 2: y
            np.stack([s02_20, s12_21, 0.25 * s * s, a10_01], axis=1),  # k = 3: z
        ],
        axis=1,
    )  # (n, 4 choices, 4)
    q = cand[np.arange(len(k)), k] / s[:, None]
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q.reshape(*lead, 4)


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Rotations ``(..., 3, 3)`` of quaternions ``(..., 4)`` ``[x, y, z, w]`` (normalised first).

    Raises:
        PoseConversionError: wrong shape, non-finite values or a (near-)zero quaternion.
    """
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise PoseConversionError(f"quaternion: expected shape (..., 4), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise PoseConversionError("quaternion: contains non-finite values")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm < MIN_QUATERNION_NORM):
        raise PoseConversionError(
            f"quaternion: norm {float(norm.min()):.3g} is below {MIN_QUATERNION_NORM}"
        )
    x, y, z, w = np.moveaxis(q / norm, -1, 0)
    R = np.empty((*q.shape[:-1], 3, 3))
    R[..., 0, 0] = 1.0 - 2.0 * (y * y + z * z)
    R[..., 0, 1] = 2.0 * (x * y - z * w)
    R[..., 0, 2] = 2.0 * (x * z + y * w)
    R[..., 1, 0] = 2.0 * (x * y + z * w)
    R[..., 1, 1] = 1.0 - 2.0 * (x * x + z * z)
    R[..., 1, 2] = 2.0 * (y * z - x * w)
    R[..., 2, 0] = 2.0 * (x * z - y * w)
    R[..., 2, 1] = 2.0 * (y * z + x * w)
    R[..., 2, 2] = 1.0 - 2.0 * (x * x + y * y)
    return R


def _pose(position_m: list[float], quaternion: list[float]) -> Pose:
    return Pose(
        position=Point(x=position_m[0], y=position_m[1], z=position_m[2]),
        orientation=Quaternion(x=quaternion[0], y=quaternion[1], z=quaternion[2], w=quaternion[3]),
    )


def pose_to_msg(R: np.ndarray, t_mm: np.ndarray) -> Pose:
    """A ``geometry_msgs/Pose`` (position in metres) from ``R (3, 3)``, ``t_mm (3,)``.

    Raises:
        PoseConversionError: wrong shapes, non-finite values, ``R`` not a rotation.
    """
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t_mm, dtype=np.float64)
    if R.shape != (3, 3) or t.shape != (3,):
        raise PoseConversionError(
            f"pose: expected R (3, 3) and t_mm (3,), got {R.shape} and {t.shape}"
        )
    if not np.all(np.isfinite(t)):
        raise PoseConversionError(f"t_mm: {t.tolist()} is not finite")
    return _pose(mm_to_m(t).tolist(), rotation_to_quaternion(R).tolist())


def _pose_arrays(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    p, o = pose.position, pose.orientation
    return np.array([p.x, p.y, p.z]), np.array([o.x, o.y, o.z, o.w])


def msg_to_pose(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """``(R (3, 3), t_mm (3,))`` of a ``geometry_msgs/Pose`` (quaternion normalised).

    Raises:
        PoseConversionError: non-finite position, or a non-finite or zero quaternion
            (a failed-segment sentinel is not a pose; use :func:`msg_to_poses`).
    """
    position_m, q = _pose_arrays(pose)
    if not np.all(np.isfinite(position_m)):
        raise PoseConversionError(f"pose.position: {position_m.tolist()} is not finite")
    return quaternion_to_rotation(q), m_to_mm(position_m)


def poses_to_msg(
    R: np.ndarray,
    t_mm: np.ndarray,
    stamp: StampLike,
    frame_id: str = XRAY_SOURCE_FRAME,
    *,
    valid: np.ndarray | None = None,
    failed: Literal["nan", "zero"] = "nan",
) -> PoseArray:
    """A ``geometry_msgs/PoseArray`` with one pose per segment, index = segment index.

    Args:
        R: ``(n, 3, 3)`` rotations (``n`` may be 0).
        t_mm: ``(n, 3)`` translations in mm.
        stamp: header stamp (:data:`msg_adapters.header.StampLike`).
        frame_id: header frame id.
        valid: optional ``(n,)`` bool; False marks a failed segment. A segment whose ``R``
            or ``t_mm`` has a non-finite value (the core's NaN poses) is failed as well.
        failed: how failed segments are encoded (module docstring): ``"nan"`` or ``"zero"``.

    Raises:
        PoseConversionError: wrong shapes, an unknown ``failed`` value, or a segment that is
            not failed whose ``R`` is not a proper rotation.
    """
    if failed not in ("nan", "zero"):
        raise PoseConversionError(f"failed: expected 'nan' or 'zero', got {failed!r}")
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t_mm, dtype=np.float64)
    if R.ndim != 3 or R.shape[1:] != (3, 3) or t.shape != (len(R), 3):
        raise PoseConversionError(
            f"poses: expected R (n, 3, 3) and t_mm (n, 3), got {R.shape} and {t.shape}"
        )
    ok = np.all(np.isfinite(R), axis=(1, 2)) & np.all(np.isfinite(t), axis=1)
    if valid is not None:
        v = np.asarray(valid)
        if v.shape != (len(R),) or v.dtype != np.bool_:
            raise PoseConversionError(
                f"valid: expected a ({len(R)},) bool array, got {v.dtype} {v.shape}"
            )
        ok &= v
    quats = np.full((len(R), 4), np.nan)
    if np.any(ok):
        _check_rotations(R[ok], "R", np.flatnonzero(ok))
        quats[ok] = rotation_to_quaternion(R[ok])
    positions = mm_to_m(t)
    if failed == "nan":
        positions[~ok] = np.nan
    else:
        positions[~ok] = 0.0
        quats[~ok] = 0.0
    msg = PoseArray(header=make_header(stamp, frame_id))
    msg.poses = [_pose(p, q) for p, q in zip(positions.tolist(), quats.tolist(), strict=True)]
    return msg


def msg_to_poses(msg: PoseArray) -> SegmentPoses:
    """Per-segment ``(R, t_mm, valid)`` of a ``geometry_msgs/PoseArray`` (module docstring).

    Quaternions are normalised before conversion; failed poses (NaN or zero sentinel, or
    any non-finite value) come back as NaN with ``valid = False``.
    """
    n = len(msg.poses)
    positions = np.empty((n, 3))
    quats = np.empty((n, 4))
    for i, pose in enumerate(msg.poses):
        positions[i], quats[i] = _pose_arrays(pose)
    ok = np.all(np.isfinite(positions), axis=1) & np.all(np.isfinite(quats), axis=1)
    ok[ok] &= np.linalg.norm(quats[ok], axis=1) >= MIN_QUATERNION_NORM
    R = np.full((n, 3, 3), np.nan)
    t = np.full((n, 3), np.nan)
    if np.any(ok):
        R[ok] = quaternion_to_rotation(quats[ok])
        t[ok] = m_to_mm(positions[ok])
    return SegmentPoses(R=R, t_mm=t, valid=ok)
