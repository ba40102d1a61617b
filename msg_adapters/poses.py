"""Rotations, ``geometry_msgs/Pose`` and ``geometry_msgs/PoseArray`` ↔ ``(R, t)``.

Core poses follow DESIGN.md: ``p_camera = R @ p_object + t`` with ``R`` a proper rotation
``(3, 3)`` and ``t`` in **millimetres**. In messages the position is ``t`` in **metres**
(``t_mm / 1000``) and the orientation is the unit quaternion of ``R``. Quaternions here are
``(..., 4)`` arrays in the ROS order ``[x, y, z, w]``, normalised, with ``w >= 0``.

Failed segments in a ``PoseArray`` (segment poses, ``stent/segment_poses``), by the
``failed`` argument of :func:`poses_to_msg`:

- ``"omit"``: failed segments are left out; the array holds the valid segments in
  segment order, and :func:`pose_indices` gives each segment's entry (-1: left out).
  NaN-free, so RViz draws it (RViz drops a whole message that holds a NaN). The graph's
  default: ``segment_pose`` sends the index map in each segment's status
  (``msg_adapters.segment_status``, ``pose_index``);
- ``"nan"`` (this function's default, kept for callers that want index = segment): the
  array index equals the segment index, and a failed segment's position and all four
  quaternion components are NaN;
- ``"zero"``: index = segment as for ``"nan"``, with a NaN-free sentinel: position
  ``(0, 0, 0)`` and the all-zero (invalid, norm 0) quaternion.

:func:`msg_to_poses` reads all three: a pose with any non-finite value or a quaternion
of norm below :data:`MIN_QUATERNION_NORM` is failed, and comes back as NaN ``R`` and
``t`` with ``valid = False``; with ``pose_index`` (the index map) it returns one pose per
segment, the segments left out failed.

A frame's few rotations are converted on Python floats (:func:`_quaternions_small`,
the same arithmetic as the batched numpy path, bit for bit): at ``n = 5`` numpy's stacking
of Shepperd's candidates cost more than the conversion (issue #17).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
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

FAILED_ENCODINGS = ("omit", "nan", "zero")
"""The ways :func:`poses_to_msg` can encode failed segments (module docstring)."""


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
    return _unit_quaternions(Rn).reshape(*lead, 4)


def _unit_quaternions(Rn: np.ndarray) -> np.ndarray:
    """:func:`rotation_to_quaternion` of finite, checked rotations ``(n, 3, 3)``: ``(n, 4)``."""
    q = _quaternions_small(Rn) if len(Rn) <= _SMALL_BATCH else _quaternions_batched(Rn)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q


#: Up to this many rotations, Shepperd's candidates are picked on Python floats.
_SMALL_BATCH = 16


def _quaternions_small(Rn: np.ndarray) -> np.ndarray:
    """:func:`_quaternions_batched` row by row on Python floats (bit for bit the same).

    Why: a frame's few segment poses; numpy's stacking of four candidates per row costs
    far more than the arithmetic (issue #17). The same operations in the same order
    (IEEE double arithmetic, correctly rounded square roots), the first largest
    diagonal entry picked as ``np.argmax`` does.
    """
    out = []
    for (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) in Rn.tolist():
        trace = r00 + r11 + r22
        diag = (trace, r00, r11, r22)
        k = max(range(4), key=diag.__getitem__)
        s = 2.0 * math.sqrt(max(1.0 + 2.0 * diag[k] - trace, 1e-300))
        big = 0.25 * s * s
        if k == 0:
            c = (r21 - r12, r02 - r20, r10 - r01, big)
        elif k == 1:
            c = (big, r01 + r10, r02 + r20, r21 - r12)
        elif k == 2:
            c = (r01 + r10, big, r12 + r21, r02 - r20)
        else:
            c = (r02 + r20, r12 + r21, big, r10 - r01)
        out.append([c[0] / s, c[1] / s, c[2] / s, c[3] / s])
    return np.array(out, dtype=np.float64).reshape(len(Rn), 4)


def _quaternions_batched(Rn: np.ndarray) -> np.ndarray:
    """Shepperd's unnormalised quaternions ``(n, 4)`` of rotations ``Rn (n, 3, 3)``."""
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
    return cand[np.arange(len(k)), k] / s[:, None]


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


def _ok_mask(R: np.ndarray, t: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """``(n,)`` bool: finite poses not marked failed by ``valid``."""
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
    return ok


def pose_indices(ok: np.ndarray, failed: Literal["omit", "nan", "zero"] = "omit") -> np.ndarray:
    """``(n,)`` int: each segment's entry in the ``PoseArray`` of :func:`poses_to_msg`.

    ``ok`` is the ``(n,)`` bool mask of the segments with a pose. With ``"omit"`` the
    valid segments are numbered ``0, 1, ...`` in segment order and the others get -1;
    with ``"nan"`` / ``"zero"`` every segment keeps its own index (a failed one holds the
    sentinel there).

    Raises:
        PoseConversionError: an unknown ``failed`` value.
    """
    if failed not in FAILED_ENCODINGS:
        raise PoseConversionError(f"failed: expected one of {FAILED_ENCODINGS}, got {failed!r}")
    ok = np.asarray(ok, dtype=bool)
    if failed != "omit":
        return np.arange(len(ok))
    index = np.full(len(ok), -1)
    index[ok] = np.arange(int(ok.sum()))
    return index


def poses_to_msg(
    R: np.ndarray,
    t_mm: np.ndarray,
    stamp: StampLike,
    frame_id: str = XRAY_SOURCE_FRAME,
    *,
    valid: np.ndarray | None = None,
    failed: Literal["omit", "nan", "zero"] = "nan",
) -> PoseArray:
    """A ``geometry_msgs/PoseArray`` of segment poses (failed ones as ``failed`` says).

    Args:
        R: ``(n, 3, 3)`` rotations (``n`` may be 0).
        t_mm: ``(n, 3)`` translations in mm.
        stamp: header stamp (:data:`msg_adapters.header.StampLike`).
        frame_id: header frame id.
        valid: optional ``(n,)`` bool; False marks a failed segment. A segment whose ``R``
            or ``t_mm`` has a non-finite value (the core's NaN poses) is failed as well.
        failed: how failed segments are encoded (module docstring): ``"omit"``,
            ``"nan"`` or ``"zero"``; :func:`pose_indices` gives the index map.

    Raises:
        PoseConversionError: wrong shapes, an unknown ``failed`` value, or a segment that is
            not failed whose ``R`` is not a proper rotation.
    """
    if failed not in FAILED_ENCODINGS:
        raise PoseConversionError(f"failed: expected one of {FAILED_ENCODINGS}, got {failed!r}")
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t_mm, dtype=np.float64)
    ok = _ok_mask(R, t, valid)
    quats = np.full((len(R), 4), np.nan)
    if np.any(ok):
        Rok = R[ok]  # finite (_ok_mask)
        _check_rotations(Rok, "R", np.flatnonzero(ok))
        quats[ok] = _unit_quaternions(Rok)
    positions = mm_to_m(t)
    if failed == "omit":
        positions, quats = positions[ok], quats[ok]
    elif failed == "nan":
        positions[~ok] = np.nan
    else:
        positions[~ok] = 0.0
        quats[~ok] = 0.0
    msg = PoseArray(header=make_header(stamp, frame_id))
    msg.poses = [_pose(p, q) for p, q in zip(positions.tolist(), quats.tolist(), strict=True)]
    return msg


def msg_to_poses(msg: PoseArray, *, pose_index: Sequence[int] | None = None) -> SegmentPoses:
    """Per-segment ``(R, t_mm, valid)`` of a ``geometry_msgs/PoseArray`` (module docstring).

    Quaternions are normalised before conversion; failed poses (NaN or zero sentinel, or
    any non-finite value) come back as NaN with ``valid = False``.

    Args:
        msg: the message.
        pose_index: the index map, one entry per segment: the segment's index in
            ``msg.poses``, or -1 for a segment left out (``failed="omit"``; the
            ``pose_index`` values of the segment statuses). None: index = segment.

    Raises:
        PoseConversionError: a ``pose_index`` entry beyond the message's poses, or one
            entry used by two segments.
    """
    if pose_index is not None:
        return _reindexed(msg_to_poses(msg), pose_index)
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


def _reindexed(poses: SegmentPoses, pose_index: Sequence[int]) -> SegmentPoses:
    """``poses`` (index = message entry) as one pose per segment of ``pose_index``."""
    index = np.asarray(pose_index)
    if index.ndim != 1 or (index.size and index.dtype.kind not in "iu"):
        raise PoseConversionError(
            f"pose_index: expected a sequence of ints, got {np.asarray(pose_index).tolist()!r}"
        )
    index = index.astype(np.int64)
    n_msg = len(poses.valid)
    bad = np.flatnonzero((index < -1) | (index >= n_msg))
    if bad.size:
        i = int(bad[0])
        raise PoseConversionError(
            f"pose_index[{i}]: {int(index[i])} is outside the message's {n_msg} poses (-1: none)"
        )
    used = index[index >= 0]
    if len(np.unique(used)) != len(used):
        raise PoseConversionError(f"pose_index: an entry is used twice in {index.tolist()}")
    R = np.full((len(index), 3, 3), np.nan)
    t = np.full((len(index), 3), np.nan)
    valid = np.zeros(len(index), dtype=bool)
    has = index >= 0
    entry = index[has]
    R[has], t[has], valid[has] = poses.R[entry], poses.t_mm[entry], poses.valid[entry]
    return SegmentPoses(R=R, t_mm=t, valid=valid)
