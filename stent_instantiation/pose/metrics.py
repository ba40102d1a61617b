"""Pose error metrics: reprojection error, rotation geodesic angle, translation error.

Poses follow DESIGN.md: ``p_camera = R @ p_object + t`` (mm). All functions accept a
single pose or a leading batch axis where noted.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stent_instantiation.errors import PoseError

if TYPE_CHECKING:
    from stent_instantiation.geometry.carm import CArm

__all__ = [
    "reprojection_error_px",
    "reprojection_errors_normalized",
    "rms",
    "rotation_error_rad",
    "translation_error",
]


def _project(R: np.ndarray, t: np.ndarray, points_object: np.ndarray) -> np.ndarray:
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    P = np.asarray(points_object, dtype=float)
    if R.shape[-2:] != (3, 3) or t.shape[-1:] != (3,) or P.shape[-1:] != (3,):
        raise PoseError(
            f"expected R (..., 3, 3), t (..., 3), points_object (..., n, 3); got "
            f"{R.shape}, {t.shape}, {P.shape}"
        )
    X = np.einsum("...ij,...nj->...ni", R, P) + t[..., None, :]
    return X[..., :2] / X[..., 2:3]


def reprojection_errors_normalized(
    R: np.ndarray, t: np.ndarray, points_object: np.ndarray, points_normalized: np.ndarray
) -> np.ndarray:
    """Per-point reprojection distances in normalised image units (focal length 1).

    Args:
        R: ``(3, 3)`` or ``(B, 3, 3)`` rotation, object to camera.
        t: ``(3,)`` or ``(B, 3)`` translation, mm.
        points_object: ``(n, 3)`` / ``(B, n, 3)`` object points, mm.
        points_normalized: ``(n, 2)`` / ``(B, n, 2)`` observed normalised coordinates.

    Returns:
        ``(n,)`` / ``(B, n)`` Euclidean distances between projection and observation.
    """
    proj = _project(R, t, points_object)
    return np.linalg.norm(proj - np.asarray(points_normalized, dtype=float), axis=-1)


def reprojection_error_px(
    R: np.ndarray, t: np.ndarray, points_object: np.ndarray, uv_px: np.ndarray, carm: CArm
) -> np.ndarray:
    """Per-point reprojection distances in pixels for a C-arm's intrinsics.

    Args:
        R: ``(3, 3)`` rotation, object to X-ray source frame.
        t: ``(3,)`` translation, mm.
        points_object: ``(n, 3)`` object points, mm.
        uv_px: ``(n, 2)`` observed pixels ``(u, v)``.
        carm: the C-arm whose ``K`` maps normalised coordinates to pixels.

    Returns:
        ``(n,)`` distances in pixels. The RMS the CLI reports is ``rms(...)`` of it.
    """
    proj = _project(R, t, points_object)
    uv_est = proj * carm.f_px + np.asarray(carm.principal_point_px)
    return np.linalg.norm(uv_est - np.asarray(uv_px, dtype=float), axis=-1)


def rms(errors: np.ndarray, axis: int = -1) -> np.ndarray:
    """Root mean square of per-point errors along ``axis``."""
    e = np.asarray(errors, dtype=float)
    return np.sqrt(np.mean(e * e, axis=axis))


def rotation_error_rad(R_est: np.ndarray, R_true: np.ndarray) -> np.ndarray | float:
    """Geodesic angle (radians, in [0, π]) between rotations ``(..., 3, 3)``.

    ``θ = atan2(|vee(R_est^T R_true - R_true^T R_est)| / 2, (tr(R_est^T R_true) - 1) / 2)``:
    the atan2 form keeps full precision at small angles where ``arccos`` loses it.
    """
    A = np.asarray(R_est, dtype=float)
    Bm = np.asarray(R_true, dtype=float)
    D = np.einsum("...ji,...jk->...ik", A, Bm)
    cos = (np.trace(D, axis1=-2, axis2=-1) - 1.0) / 2.0
    w = np.stack(
        [D[..., 2, 1] - D[..., 1, 2], D[..., 0, 2] - D[..., 2, 0], D[..., 1, 0] - D[..., 0, 1]],
        axis=-1,
    )
    sin = np.linalg.norm(w, axis=-1) / 2.0
    ang = np.arctan2(sin, cos)
    return float(ang) if np.ndim(ang) == 0 else ang


def translation_error(
    t_est: np.ndarray, t_true: np.ndarray
) -> tuple[np.ndarray | float, np.ndarray | float]:
    """``(absolute, relative)`` translation error: ``|t_est - t_true|`` and that / ``|t_true|``.

    Args:
        t_est: ``(3,)`` or ``(..., 3)`` estimated translation (mm).
        t_true: same shape, the true translation (mm).
    """
    te = np.asarray(t_est, dtype=float)
    tt = np.asarray(t_true, dtype=float)
    absolute = np.linalg.norm(te - tt, axis=-1)
    relative = absolute / np.linalg.norm(tt, axis=-1)
    if np.ndim(absolute) == 0:
        return float(absolute), float(relative)
    return absolute, relative
