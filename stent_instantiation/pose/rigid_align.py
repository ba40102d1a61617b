"""Least-squares rigid alignment of two point sets (Umeyama 1991, without scaling).

Given corresponding points ``source_i`` and ``target_i`` this finds the proper rotation
``R`` (det +1) and translation ``t`` minimising ``Σ_i w_i |target_i - (R source_i + t)|²``
(Umeyama, "Least-squares estimation of transformation parameters between two point
patterns", IEEE TPAMI 13(4), 1991, Theorem / eq. 39-42 with c = 1):

1. centroids ``μ_s = Σ w_i s_i / Σ w_i`` and ``μ_t`` likewise;
2. cross-covariance ``Σ_ts = Σ w_i (t_i - μ_t)(s_i - μ_s)^T / Σ w_i`` (3 × 3);
3. SVD ``Σ_ts = U D V^T``; ``S = diag(1, 1, sign(det U · det V))``;
4. ``R = U S V^T``, ``t = μ_t - R μ_s``.

Step 3 is what makes the result a rotation rather than a reflection: when the best
orthogonal fit is a reflection (a mirrored target, or noisy coplanar points) the
smallest singular direction is flipped, which is the least-squares optimum among
rotations (Umeyama's Lemma). The result is unique when ``Σ_ts`` has rank >= 2, i.e.
the source points are not all collinear.
"""

from __future__ import annotations

import numpy as np

from stent_instantiation.errors import PoseError

__all__ = ["rigid_align"]

#: Relative singular-value threshold below which a point set counts as collinear.
COLLINEAR_RTOL = 1e-9


def _rigid_align_batch(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Unchecked batched Umeyama alignment.

    Args:
        source: ``(..., n, 3)`` points.
        target: ``(..., n, 3)`` points.
        weights: optional ``(..., n)`` non-negative weights (not all zero).

    Returns:
        ``R (..., 3, 3)``, ``t (..., 3)`` with ``target ≈ source @ R^T + t``.
    """
    if weights is None:
        mu_s = source.mean(axis=-2)
        mu_t = target.mean(axis=-2)
        cov = np.einsum(
            "...ni,...nj->...ij", target - mu_t[..., None, :], source - mu_s[..., None, :]
        )
    else:
        w = weights / weights.sum(axis=-1, keepdims=True)
        mu_s = np.einsum("...n,...ni->...i", w, source)
        mu_t = np.einsum("...n,...ni->...i", w, target)
        cov = np.einsum(
            "...n,...ni,...nj->...ij",
            w,
            target - mu_t[..., None, :],
            source - mu_s[..., None, :],
        )
    U, _, Vt = np.linalg.svd(cov)
    det = np.linalg.det(U) * np.linalg.det(Vt)
    # R = U diag(1, 1, sign(det)) V^T: flip the last column of U where det < 0.
    U = U.copy()
    U[..., :, 2] *= np.where(det < 0.0, -1.0, 1.0)[..., None]
    R = U @ Vt
    t = mu_t - np.einsum("...ij,...j->...i", R, mu_s)
    return R, t


def rigid_align(
    source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares rotation and translation taking ``source`` onto ``target``.

    Args:
        source: ``(n, 3)`` or batched ``(B, n, 3)`` points (any length unit).
        target: same shape as ``source``, the corresponding points.
        weights: optional ``(n,)`` / ``(B, n)`` non-negative weights.

    Returns:
        ``(R, t)``: ``(3, 3)``, ``(3,)`` (or ``(B, 3, 3)``, ``(B, 3)``), a proper
        rotation (det +1) and translation minimising ``Σ w_i |target_i - R source_i - t|²``.

    Raises:
        PoseError: wrong shapes, non-finite values, fewer than 3 points, negative or
            all-zero weights, or collinear/coincident source points (the rotation about
            their line is undetermined); the message names the argument.
    """
    s = np.asarray(source, dtype=float)
    d = np.asarray(target, dtype=float)
    for name, a in (("source", s), ("target", d)):
        if a.ndim not in (2, 3) or a.shape[-1] != 3:
            raise PoseError(f"{name} must have shape (n, 3) or (B, n, 3), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise PoseError(f"{name} contains non-finite values (NaN or inf)")
    if s.shape != d.shape:
        raise PoseError(f"source has shape {s.shape} but target has shape {d.shape}")
    n = s.shape[-2]
    if n < 3:
        raise PoseError(f"source has {n} points; rigid alignment needs n >= 3")
    w = None
    if weights is not None:
        w = np.asarray(weights, dtype=float)
        if w.shape != s.shape[:-1]:
            raise PoseError(f"weights must have shape {s.shape[:-1]}, got {w.shape}")
        if not np.all(np.isfinite(w)) or np.any(w < 0.0):
            raise PoseError("weights must be finite and non-negative")
        if np.any(w.sum(axis=-1) <= 0.0):
            raise PoseError("weights must not all be zero")
    centred = s - s.mean(axis=-2, keepdims=True)
    sv = np.linalg.svd(centred, compute_uv=False)  # (..., 3) descending
    scale = np.maximum(sv[..., 0], 1e-300)
    bad = sv[..., 1] <= COLLINEAR_RTOL * np.maximum(scale, np.abs(s).max(axis=(-2, -1)))
    if np.any(bad):
        where = "" if s.ndim == 2 else f" (batch index {int(np.flatnonzero(bad)[0])})"
        raise PoseError(
            f"source points are collinear or coincident{where}; the rotation about their "
            "line is undetermined"
        )
    return _rigid_align_batch(s, d, w)
