"""Rotation-vector maths on SO(3): the one Rodrigues of the package.

A rotation vector ``w`` (axis times angle, rad) and its rotation matrix are related by
Rodrigues' formula

    exp(w) = I + a(θ) [w]x + b(θ) [w]x²,   a = sin θ / θ,   b = (1 - cos θ) / θ²,

with ``θ = |w|`` and ``[w]x`` the cross-product matrix (:func:`hat`). The one
small-angle rule: below ``small_angle_rad`` (default :data:`SMALL_ANGLE_RAD`, 1e-4 rad)
``a`` and ``b`` are their series ``1 - θ²/6`` and ``1/2 - θ²/24``, whose neglected
terms (``θ⁴/120``, ``θ⁴/720``) are below 1e-18 there; above it the closed forms are
used, whose rounding (that of ``1 - cos θ`` in ``b``, about ``1e-16 / θ²``
relative) is at most ulp-level in the matrix because ``b`` multiplies ``[w]x² ~ θ²``.
Callers that must reproduce an older cut-off bit for bit pass their own
``small_angle_rad`` (the classifier: 1e-6 in its chain extrapolation, 1e-9 in its
weak-perspective fit, where the series equals the limits ``1`` and ``1/2`` exactly).

:func:`log` inverts :func:`exp` (angle in ``[0, π]``), :func:`power` scales a rotation's
angle about its axis (``R^f``), :func:`chordal_mean` averages rotations,
:func:`rotation_between` is the smallest rotation taking one unit vector onto another.
Everything is batched over leading axes; arrays are float64. Slerp between two
rotations is left to :class:`scipy.spatial.transform.Slerp` (not on a hot path).
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "SMALL_ANGLE_RAD",
    "chordal_mean",
    "exp",
    "hat",
    "log",
    "power",
    "rotation_between",
]

#: Below this angle (rad) :func:`exp` uses the Taylor series of its coefficients.
SMALL_ANGLE_RAD = 1e-4
_EYE3 = np.eye(3)
# hat(w) = w[..., _HAT_IDX] * _HAT_SIGN.
_HAT_IDX = np.array([[0, 2, 1], [2, 0, 0], [1, 0, 0]])
_HAT_SIGN = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])


def hat(w: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``[w]x (..., 3, 3)`` of ``w (..., 3)``: ``[w]x v = w × v``."""
    return w[..., _HAT_IDX] * _HAT_SIGN


def exp(w: np.ndarray, small_angle_rad: float = SMALL_ANGLE_RAD) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` of rotation vectors ``w (..., 3)`` (Rodrigues).

    Args:
        w: rotation vectors, axis times angle (rad).
        small_angle_rad: below this angle the series of the coefficients (module
            docstring); keep the default unless an older result must be reproduced
            bit for bit.

    Returns:
        ``exp([w]x)``, proper rotations.
    """
    theta2 = np.einsum("...i,...i->...", w, w)
    theta = np.sqrt(theta2)
    small = theta < small_angle_rad
    n_small = np.count_nonzero(small)
    if n_small == 0:  # the same values as the np.where below, in fewer operations
        a = np.sin(theta) / theta
        b = (1.0 - np.cos(theta)) / (theta * theta)
    elif n_small == small.size:
        a = 1.0 - theta2 / 6.0
        b = 0.5 - theta2 / 24.0
    else:
        safe = np.where(small, 1.0, theta)
        a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
        b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = hat(w)
    return _EYE3 + a[..., None, None] * K + b[..., None, None] * (K @ K)


def log(R: np.ndarray) -> np.ndarray:
    """Rotation vectors ``(..., 3)`` of rotations ``R (..., 3, 3)``, angle in ``[0, π]``.

    With ``v = vee(R - R^T) = 2 sin θ u`` (``u`` the unit axis) and ``cos θ = (tr R - 1) / 2``,
    the angle is ``atan2(|v| / 2, cos θ)``, accurate over the whole range (``arccos``
    alone loses half the digits near 0 and π), and ``w = v θ / |v|``, with the series
    ``θ / |v| = (1 + θ²/6) / 2`` below :data:`SMALL_ANGLE_RAD`. Where ``sin θ < 1e-6``
    near π, ``v`` no longer gives the axis to full precision; it is then taken from the
    symmetric part, ``(R + R^T) / 2 - cos θ I = (1 - cos θ) u u^T`` (its largest
    column), with the sign of ``v``.
    """
    R = np.asarray(R, dtype=float)
    c = 0.5 * (np.trace(R, axis1=-2, axis2=-1) - 1.0)
    v = np.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]],
        axis=-1,
    )
    nrm = np.sqrt(np.einsum("...i,...i->...", v, v))
    ang = np.arctan2(0.5 * nrm, c)
    small = ang < SMALL_ANGLE_RAD
    k = np.where(small, 0.5 + ang * ang / 12.0, ang / np.where(small, 1.0, nrm))
    w = v * k[..., None]
    near_pi = (0.5 * nrm < 1e-6) & (c < 0.0)
    if np.any(near_pi):
        S = 0.5 * (R + np.swapaxes(R, -1, -2)) - c[..., None, None] * _EYE3
        j = np.argmax(np.diagonal(S, axis1=-2, axis2=-1), axis=-1)
        col = np.take_along_axis(S, j[..., None, None], axis=-1)[..., 0]
        u = col / np.sqrt(np.einsum("...i,...i->...", col, col))[..., None]
        sign = np.where(np.einsum("...i,...i->...", u, v) < 0.0, -1.0, 1.0)
        w = np.where(near_pi[..., None], u * (sign * ang)[..., None], w)
    return w


def power(R: np.ndarray, f: float, small_angle_rad: float = SMALL_ANGLE_RAD) -> np.ndarray:
    """``R^f``: the rotation about ``R``'s axis by ``f`` times its angle, ``exp(f log R)``.

    Args:
        R: ``(..., 3, 3)`` rotations.
        f: the exponent (0: identity, 1: ``R``, 0.5: half-way, negative: the inverse's).
        small_angle_rad: :func:`exp`'s small-angle cut-off.
    """
    return exp(log(R) * f, small_angle_rad)


def chordal_mean(R: np.ndarray) -> np.ndarray:
    """The rotation closest (Frobenius norm) to the mean of ``R (k, 3, 3)``.

    The chordal L2 mean: the SVD projection ``U diag(1, 1, det(U V^T)) V^T`` of
    ``Σ R_i = U S V^T`` onto SO(3).
    """
    U, _, Vt = np.linalg.svd(R.sum(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(K, 3, 3)`` smallest rotations taking unit vectors ``a (K, 3)`` onto ``b (K, 3)``.

    Rodrigues' formula for the rotation about ``a × b``: ``I + [v]x + [v]x² / (1 + c)``
    with ``v = a × b``, ``c = a · b`` (``[v]x² / (1 + c) = b(θ) θ² [axis]x²`` since
    ``|v| = sin θ``); ``a`` and ``b`` must not be opposite (``c > -1``).

    Raises:
        ValueError: ``a`` and ``b`` (nearly) opposite.
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    v = np.cross(a, b)
    c = np.sum(a * b, axis=-1)
    if np.any(c <= -1.0 + 1e-12):
        raise ValueError("rotation_between: opposite vectors have no unique smallest rotation")
    vx = np.zeros((*v.shape[:-1], 3, 3))
    vx[..., 0, 1], vx[..., 0, 2], vx[..., 1, 2] = -v[..., 2], v[..., 1], -v[..., 0]
    vx[..., 1, 0], vx[..., 2, 0], vx[..., 2, 1] = v[..., 2], -v[..., 1], v[..., 0]
    return np.eye(3) + vx + (vx @ vx) / (1.0 + c)[..., None, None]
