"""Graft-gap interpolation between neighbouring stent segments (reference paper §II-C).

A graft gap is fabric only; its shape is interpolated from the two stent segments it
joins. With segment ``a`` below and ``b`` above (poses ``p_cam = R p_seg + t``), the end
circles of the gap are ``a``'s proximal circle (centre ``C_a = R_a [0, 0, h_a/2] + t_a``,
normal ``n_a = R_a e_z``) and ``b``'s distal circle (``C_b = R_b [0, 0, -h_b/2] + t_b``,
``n_b = R_b e_z``). At a fraction ``f`` across the gap (0 at ``a``, 1 at ``b``), as in
the paper:

- the circle centre is interpolated linearly: ``C(f) = (1 - f) C_a + f C_b``;
- the circle normal is interpolated linearly and normalised:
  ``n(f) = normalise((1 - f) n_a + f n_b)``;
- the circle's orientation is the rotation taking the initial circle normal to ``n(f)``
  (the paper's Rodrigues matrix of eq. 4), combined with a twist ``T(f)`` about the
  normal that is interpolated linearly from ``a``'s orientation to ``b``'s.

The paper measures that rotation from a fixed initial normal; we measure it from ``n_a``
(``Rot(n_a -> n(f))``, Rodrigues' formula, :func:`~stent_instantiation.pose.so3.rotation_between`),
which gives the same interpolated circles without the paper's singularity when a normal
points opposite the initial one:

    R(f) = Rot(n_a -> n(f)) · R_a · R_z(f · T),   R_z(T) = R_a^T Rot(n_a -> n_b)^T R_b,

so that ``R(0) = R_a`` and ``R(1) = R_b`` exactly. A vertex of the gap at design angle
``theta`` and radius ``r`` is ``C(f) + R(f) [r cos theta, r sin theta, 0]``.

:func:`gap_frames_batch` evaluates the circles of every gap of a graft at once (one set
of array operations for all ``(gap, fraction)`` pairs instead of a call per gap: the
shape stage's graft, centreline and hole points in a few NumPy calls), with the same
elementwise operations as :func:`gap_frames`.
"""

from __future__ import annotations

import numpy as np

from stent_instantiation.pose.so3 import rotation_between


def gap_twist(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Twist ``T`` (rad) of the gap from ``a`` to ``b`` about the normal, in (-pi, pi]."""
    n_a, n_b = R_a[:, 2], R_b[:, 2]
    M = R_a.T @ rotation_between(n_a[None], n_b[None])[0].T @ R_b
    return float(np.arctan2(M[1, 0], M[0, 0]))


def gap_twists(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """:func:`gap_twist` of ``G`` gaps at once: ``R_a``, ``R_b`` ``(G, 3, 3)`` -> ``(G,)``."""
    n_a, n_b = R_a[:, :, 2], R_b[:, :, 2]
    align_t = np.swapaxes(rotation_between(n_a, n_b), 1, 2)
    M = np.swapaxes(R_a, 1, 2) @ align_t @ R_b
    return np.arctan2(M[:, 1, 0], M[:, 0, 0])


def gap_frames(
    R_a: np.ndarray,
    center_a: np.ndarray,
    R_b: np.ndarray,
    center_b: np.ndarray,
    fractions: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Interpolated gap circles (module docstring).

    Args:
        R_a: ``(3, 3)`` rotation of the segment below the gap.
        center_a: ``(3,)`` centre of its proximal circle (mm).
        R_b: ``(3, 3)`` rotation of the segment above.
        center_b: ``(3,)`` centre of its distal circle (mm).
        fractions: ``(K,)`` positions across the gap in [0, 1].

    Returns:
        ``(K, 3, 3)`` circle rotations and ``(K, 3)`` circle centres (mm).
    """
    f = np.asarray(fractions, dtype=float)
    n_a, n_b = R_a[:, 2], R_b[:, 2]
    n = (1.0 - f)[:, None] * n_a + f[:, None] * n_b
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    align = rotation_between(np.broadcast_to(n_a, n.shape), n)
    twist = gap_twist(R_a, R_b) * f
    c, s = np.cos(twist), np.sin(twist)
    Rz = np.zeros((len(f), 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    R = align @ R_a @ Rz
    centers = (1.0 - f)[:, None] * center_a + f[:, None] * center_b
    return R, centers


def gap_frames_batch(
    R_a: np.ndarray,
    center_a: np.ndarray,
    R_b: np.ndarray,
    center_b: np.ndarray,
    gap: np.ndarray,
    fractions: np.ndarray,
    twists: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`gap_frames` of many gaps at once (module docstring).

    Args:
        R_a: ``(G, 3, 3)`` rotation of the segment below each gap.
        center_a: ``(G, 3)`` centre of its proximal circle (mm).
        R_b: ``(G, 3, 3)`` rotation of the segment above.
        center_b: ``(G, 3)`` centre of its distal circle (mm).
        gap: ``(K,)`` int, the gap of each circle to evaluate.
        fractions: ``(K,)`` its position across that gap in [0, 1].
        twists: ``(G,)`` :func:`gap_twists` of ``R_a``, ``R_b`` (None: computed here).

    Returns:
        ``(K, 3, 3)`` circle rotations and ``(K, 3)`` circle centres (mm).
    """
    f = np.asarray(fractions, dtype=float)
    if twists is None:
        twists = gap_twists(R_a, R_b)
    n_a, n_b = R_a[gap, :, 2], R_b[gap, :, 2]
    n = (1.0 - f)[:, None] * n_a + f[:, None] * n_b
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    align = rotation_between(n_a, n)
    twist = twists[gap] * f
    c, s = np.cos(twist), np.sin(twist)
    Rz = np.zeros((len(f), 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    R = align @ R_a[gap] @ Rz
    centers = (1.0 - f)[:, None] * center_a[gap] + f[:, None] * center_b[gap]
    return R, centers
