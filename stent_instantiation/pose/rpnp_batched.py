"""RPnP steps 1-8 vectorised over problems: the closed form of :func:`~.rpnp.rpnp_batch`.

The algorithm of :mod:`stent_instantiation.pose.rpnp` (the step numbers are those of its
docstring) on ``(B, n, ...)`` arrays, every problem at once: the longest projected edge
as the rotation axis, the ``n - 2`` P3P quartics, the minima of their summed squares
(eigenvalues of a companion matrix), the axis in the camera frame per minimum, the
rotation about it and the translation by linear least squares (eq. 3), the candidate
with the least reprojection error and its Umeyama normalisation.
:mod:`~stent_instantiation.pose.rpnp_scalar` is the same on Python floats for one
problem; step 9, the refinement, is :mod:`~stent_instantiation.pose.refine`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from stent_instantiation.pose.refine import project

__all__ = ["solve"]

# D7[k] = Σ_{i + j = k} G[i, j] with G = Σ_j f (outer) f' (f: 5 coefficients, f': 4).
_CONV_5x4 = np.zeros((20, 8))
for _i in range(5):
    for _j in range(4):
        _CONV_5x4[_i * 4 + _j, _i + _j] = 1.0
_FP_SCALE = np.array([4.0, 3.0, 2.0, 1.0])
_D7_SCALE = np.arange(7, 0, -1, dtype=float)  # derivative of a degree-7 polynomial
_EYE3 = np.eye(3)
_SUBDIAG7 = (np.arange(1, 7), np.arange(6))
_C1 = [1, 2, 0]
_C2 = [2, 0, 1]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (broadcasting; cheaper than np.cross)."""
    return a[..., _C1] * b[..., _C2] - a[..., _C2] * b[..., _C1]


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` right-handed rotations whose third column is the unit ``z (..., 3)``."""
    helper = _EYE3[np.argmin(np.abs(z), axis=-1)]
    x = _cross(helper, z)
    x /= np.sqrt(np.einsum("...i,...i->...", x, x))[..., None]
    return np.stack([x, _cross(z, x), z], axis=-1)


def _align(Pc: np.ndarray, mu_p: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Umeyama alignment of centred object points onto camera points ``X (B, n, 3)``.

    ``Pc (B, n, 3)`` are the object points minus their centroid ``mu_p (B, 3)``; returns
    ``R (B, 3, 3)``, ``t (B, 3)`` with ``X ≈ R P + t``.

    The maths of :func:`~stent_instantiation.pose.rigid_align.rigid_align` (SVD of the
    cross-covariance, the smallest singular direction flipped when ``det(U V^T) < 0``),
    with the determinant taken by a triple product.
    """
    mu_x = X.mean(axis=1)
    cov = np.swapaxes(X - mu_x[:, None, :], 1, 2) @ Pc  # (B, 3, 3)
    U, _, Vt = np.linalg.svd(cov)
    R = U @ Vt
    det = np.einsum("bi,bi->b", R[:, 0, :], _cross(R[:, 1, :], R[:, 2, :]))
    # det(U V^T) < 0: R = U diag(1, 1, -1) V^T = U V^T - 2 u_3 v_3^T.
    flip = np.where(det < 0.0, 2.0, 0.0)[:, None, None]
    R = R - flip * (U[:, :, 2:3] * Vt[:, 2:3, :])
    t = mu_x - np.einsum("bij,bj->bi", R, mu_p)
    return R, t


def _solve_eq3(
    a00: np.ndarray,
    a01: np.ndarray,
    a11: np.ndarray,
    C0: np.ndarray,
    C1: np.ndarray,
    tn: np.ndarray,
    su: np.ndarray,
    sv: np.ndarray,
    tuv: np.ndarray,
    g0: np.ndarray,
    g1: np.ndarray,
    gt: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Solve the 5 × 5 least-squares system of eq. 3 by eliminating the translation block.

    ``N = [[A, C^T], [C, T]]`` with ``A = [[a00, a01], [a01, a11]]`` (the (c, s) block),
    ``C = [C0 C1]`` (3 × 2) and ``T = [[tn, 0, -su], [0, tn, -sv], [-su, -sv, tuv]]``;
    then ``(A - C^T T⁻¹ C) (c, s) = g_cs - C^T T⁻¹ g_t`` and ``t = T⁻¹ (g_t - C (c, s))``,
    the same solution as ``N w = g``. Arrays broadcast over leading axes; returns
    ``w (..., 5)`` and a bool mask of the systems that were non-singular.
    """
    c00 = tn * tuv - sv * sv  # cofactors of the symmetric T
    c01 = su * sv
    c02 = su * tn
    c11 = tn * tuv - su * su
    c12 = sv * tn
    c22 = tn * tn
    det = tn * c00 - su * c02
    ok = det > 0.0
    inv = 1.0 / np.where(ok, det, 1.0)
    c00, c01, c02, c11, c12, c22 = np.broadcast_arrays(c00, c01, c02, c11, c12, c22)
    Ti = (
        np.stack(
            [
                np.stack([c00, c01, c02], -1),
                np.stack([c01, c11, c12], -1),
                np.stack([c02, c12, c22], -1),
            ],
            -2,
        )
        * inv[..., None, None]
    )  # (..., 3, 3)
    Ti = np.broadcast_to(Ti, (*C0.shape, 3))
    TC0 = np.einsum("...ij,...j->...i", Ti, C0)
    TC1 = np.einsum("...ij,...j->...i", Ti, C1)
    Tg = np.einsum("...ij,...j->...i", Ti, gt)
    s00 = a00 - np.einsum("...i,...i->...", C0, TC0)
    s01 = a01 - np.einsum("...i,...i->...", C0, TC1)
    s11 = a11 - np.einsum("...i,...i->...", C1, TC1)
    r0 = g0 - np.einsum("...i,...i->...", C0, Tg)
    r1 = g1 - np.einsum("...i,...i->...", C1, Tg)
    sdet = s00 * s11 - s01 * s01
    ok = ok & (sdet > 0.0)
    isd = 1.0 / np.where(ok, sdet, 1.0)
    c = (s11 * r0 - s01 * r1) * isd
    s = (s00 * r1 - s01 * r0) * isd
    t = Tg - TC0 * c[..., None] - TC1 * s[..., None]
    return np.concatenate([c[..., None], s[..., None], t], axis=-1), ok


class _Axis(NamedTuple):
    """Step 3's quantities of the rotation axis ``P_i1 P_i2`` that later steps use."""

    l1: np.ndarray  # (B, 1) cos γ1 = v_i1 · v_i2
    C1s: np.ndarray  # (B, 1) sin² γ1
    D1s: np.ndarray  # (B,) D1² = |P_i2 - P_i1|² (1 where that is 0)
    e12: np.ndarray  # (B, 3) P_i2 - P_i1 (the z axis where that is 0)
    ok: np.ndarray  # (B,) bool, D1 > 0


def _longest_edge_first(P: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 2: the points reordered as ``[i1, i2, others...]``.

    ``(i1, i2)`` is the longest projected edge over all pairs (the first maximum in
    row-major order); the pose does not depend on the order.
    """
    B, n, _ = P.shape
    b1 = np.arange(B)
    bb = b1[:, None]
    diff = m[:, :, None, :] - m[:, None, :, :]
    flat = np.argmax(np.einsum("bijk,bijk->bij", diff, diff).reshape(B, n * n), axis=1)
    key = np.broadcast_to(np.arange(n), (B, n)).copy()
    key[b1, flat // n] = -2
    key[b1, flat % n] = -1
    perm = np.argsort(key, axis=1)
    return P[bb, perm], m[bb, perm]


def _quartics(P: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, _Axis]:
    """Step 3: the P3P quartics of the ``n - 2`` triangles (eq. 1-2) and the axis.

    Returns the coefficients ``(B, n - 2, 5)`` (highest power first) and the axis
    quantities (:class:`_Axis`) of the rays ``v (B, n, 3)``, points ``P (B, n, 3)``.

    Column ``j`` of the ``(B, n)`` arrays is point ``j``; columns 0, 1 (the axis
    points) are not used.
    """
    cos_ = v @ np.swapaxes(v[:, :2], 1, 2)  # (B, n, 2): v_j . v_i1, v_j . v_i2
    c1 = _cross(v[:, :1], v)  # v_i1 x v_j
    c2 = _cross(v[:, 1:2], v)  # v_i2 x v_j
    sin2 = np.einsum("bni,bni->bn", c1, c1)  # sin² of the angle between v_i1 and v_j
    l1 = cos_[:, 1:2, 0]  # cos γ1   (B, 1)
    C1s = sin2[:, 1:2]  # sin² γ1
    l2 = cos_[:, 2:, 0]  # cos γ2   (B, n - 2)
    A5 = cos_[:, 2:, 1]  # cos γ3
    C2s = sin2[:, 2:]  # sin² γ2
    A3 = -np.einsum("bni,bni->bn", c1[:, 2:], c2[:, 2:])  # = l2 A5 - l1
    A4 = np.einsum("bi,bni->bn", c1[:, 1], c2[:, 2:])  # = l1 A5 - l2
    e12 = P[:, 1] - P[:, 0]
    D1s = np.einsum("bi,bi->b", e12, e12)  # D1²
    axis_ok = D1s > 0.0  # else the data are inconsistent (one object point, two images)
    if not axis_ok.all():
        D1s = np.where(axis_ok, D1s, 1.0)
        e12[~axis_ok] = (0.0, 0.0, 1.0)
    dP = P[:, 2:, None, :] - P[:, None, :2, :]  # (B, n - 2, 2, 3)
    dist2 = np.einsum("bmki,bmki->bmk", dP, dP) / D1s[:, None, None]
    A1 = dist2[..., 0]  # k² = (D2 / D1)²
    A2 = A1 * C1s - C2s
    A6 = 0.5 * (dist2[..., 1] - 1.0 - A1)
    A7 = C1s * (1.0 + A6) + l2 * A4
    A4A5 = A4 * A5
    f = np.stack(
        [
            A6 * A6 - A1 * A5 * A5,
            2.0 * (A3 * A6 - A1 * A4A5),
            A3 * A3 + 2.0 * A6 * A7 - A1 * A4 * A4 - A2 * A5 * A5,
            2.0 * (A3 * A7 - A2 * A4A5),
            A7 * A7 - A2 * A4 * A4,
        ],
        axis=-1,
    )
    return f, _Axis(l1, C1s, D1s, e12, axis_ok)


def _cost_minima(f: np.ndarray, axis: _Axis) -> tuple[np.ndarray, np.ndarray] | None:
    """Step 4: the local minima of ``F(x) = Σ_j f_j(x)²``.

    They are the real roots ``x (B, K)`` of ``F'(x) / 2 = Σ_j f_j f_j'`` (degree 7) with
    ``F''(x) > 0`` and ``x + l1 > 0``; returned with which slots hold one ``(B, K)``,
    or None if no problem has a root.
    """
    B = len(f)
    G = np.swapaxes(f, 1, 2) @ (f[..., :4] * _FP_SCALE)  # (B, 5, 4)
    D7 = G.reshape(B, 20) @ _CONV_5x4  # (B, 8)
    scale = np.abs(D7).max(axis=1)
    poly_ok = axis.ok & (scale > 0.0) & np.isfinite(scale)
    if not poly_ok.all():
        D7[~poly_ok] = (1.0, 0, 0, 0, 0, 0, 0, 0)  # placeholder x^7, never a candidate
        scale = np.where(poly_ok, scale, 1.0)
    D7 /= scale[:, None]
    comp = np.zeros((B, 7, 7))
    comp[:, 0, :] = D7[:, 1:] / -np.maximum(D7[:, :1], 1e-13)  # lead 4 Σ a_j² >= 0
    comp[:, _SUBDIAG7[0], _SUBDIAG7[1]] = 1.0
    roots = np.linalg.eigvals(comp)  # (B, 7)
    x = roots.real
    real_ok = np.abs(roots.imag) <= 1e-3 * np.abs(x).max(axis=1, keepdims=True)
    D6 = D7[:, :7] * _D7_SCALE  # F''/2
    # One Newton step on F' (Horner for F' and F''), then F'' at the polished roots.
    fx = np.broadcast_to(D7[:, :1], x.shape)
    dfx = np.broadcast_to(D6[:, :1], x.shape)
    for k in range(1, 7):
        fx = fx * x + D7[:, k : k + 1]
        dfx = dfx * x + D6[:, k : k + 1]
    x = x - (fx * x + D7[:, 7:8]) / dfx
    ddf = np.broadcast_to(D6[:, :1], x.shape)
    for k in range(1, 7):
        ddf = ddf * x + D6[:, k : k + 1]
    valid = real_ok & (ddf > 0.0) & (x + axis.l1 > 0.0) & np.isfinite(x) & poly_ok[:, None]
    K = int(valid.sum(axis=1).max())
    if K == 0:
        return None
    slot = np.argsort(~valid, axis=1, kind="stable")[:, :K]
    valid = np.take_along_axis(valid, slot, axis=1)  # (B, K)
    return np.where(valid, np.take_along_axis(x, slot, axis=1), 0.0), valid


def _axis_frames(
    P: np.ndarray, v: np.ndarray, x: np.ndarray, axis: _Axis
) -> tuple[np.ndarray, ...]:
    """Step 5: the axis in the camera frame for every root, and the object axis frame.

    Returns the camera frames ``Rc (B, K, 3, 3)`` of the axis (the depths of the axis
    points by similar triangles), the object axis frame ``Ro (B, 3, 3)``, its origin
    ``P0 (B, 3)`` and the points in it, ``Q (B, n, 3)``.
    """
    d1 = np.sqrt(axis.D1s[:, None] / (x * x + axis.C1s))  # (B, K)
    d2 = d1 * (x + axis.l1)
    zc = d2[..., None] * v[:, None, 1] - d1[..., None] * v[:, None, 0]
    zc /= np.sqrt(np.einsum("bki,bki->bk", zc, zc))[..., None]
    Rc = _frame_with_z(zc)  # (B, K, 3, 3)
    Ro = _frame_with_z(axis.e12 / np.sqrt(axis.D1s)[:, None])  # object axis frame O_a
    P0 = 0.5 * (P[:, 0] + P[:, 1])
    Q = (P - P0[:, None, :]) @ Ro  # rows Q_j = Ro^T (P_j - P0)
    return Rc, Ro, P0, Q


def _rotation_about_axis(
    m: np.ndarray, Rc: np.ndarray, Ro: np.ndarray, P0: np.ndarray, Q: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 6: the rotation about the axis and the translation of every root (eq. 3).

    Returns the rigid poses ``R0 (B, K, 3, 3)``, ``t0 (B, K, 3)`` from the linear least
    squares in ``w = (c, s, tx, ty, tz)``, and which are valid ``(B, K)``.

    Rows (u, v) of point j: ``a_k . (c qx - s qy, s qx + c qy, qz) + t_k - m_jk t_z = 0``
    with ``a_k = Rc[k] - m_jk Rc[2]``, i.e. the row ``(al, be, 1, 0, -u | -a_2 qz)`` for u
    and ``(ga, de, 0, 1, -v | -b_2 qz)`` for v (``a = ua, b = va`` below). The
    least-squares system ``N w = g`` is summed directly and solved by eliminating the
    translation block.
    """
    n = m.shape[1]
    u, vv = m[:, None, :, 0], m[:, None, :, 1]  # (B, 1, n)
    qx, qy, qz = Q[:, None, :, 0], Q[:, None, :, 1], Q[:, None, :, 2]
    Rk = Rc[..., None, :, :]  # (B, K, 1, 3, 3)
    ua0 = Rk[..., 0, 0] - u * Rk[..., 2, 0]
    ua1 = Rk[..., 0, 1] - u * Rk[..., 2, 1]
    ua2 = Rk[..., 0, 2] - u * Rk[..., 2, 2]
    va0 = Rk[..., 1, 0] - vv * Rk[..., 2, 0]
    va1 = Rk[..., 1, 1] - vv * Rk[..., 2, 1]
    va2 = Rk[..., 1, 2] - vv * Rk[..., 2, 2]
    al, be = ua0 * qx + ua1 * qy, ua1 * qx - ua0 * qy  # (B, K, n)
    ga, de = va0 * qx + va1 * qy, va1 * qx - va0 * qy
    ru, rv = -ua2 * qz, -va2 * qz
    n00 = (al * al + ga * ga).sum(-1)
    n01 = (al * be + ga * de).sum(-1)
    n11 = (be * be + de * de).sum(-1)
    C0 = np.stack([al.sum(-1), ga.sum(-1), -(al * u + ga * vv).sum(-1)], axis=-1)  # (B, K, 3)
    C1 = np.stack([be.sum(-1), de.sum(-1), -(be * u + de * vv).sum(-1)], axis=-1)
    gcs0 = (al * ru + ga * rv).sum(-1)
    gcs1 = (be * ru + de * rv).sum(-1)
    gt = np.stack([ru.sum(-1), rv.sum(-1), -(u * ru + vv * rv).sum(-1)], axis=-1)
    su, sv = u.sum(-1), vv.sum(-1)  # (B, 1)
    suv = (u * u + vv * vv).sum(-1)
    # No ridge: a singular system (det <= 0 in _solve_eq3) only invalidates its root.
    w, valid = _solve_eq3(n00, n01, n11, C0, C1, float(n), su, sv, suv, gcs0, gcs1, gt)
    rho = np.hypot(w[..., 0], w[..., 1])
    valid &= rho > 0.0
    rho = np.where(rho > 0.0, rho, 1.0)
    cs = w[..., :2] / rho[..., None]  # (cos α, sin α) on the unit circle
    # R0 = Rc Rz(α) Ro^T: columns 0, 1 of Rc Rz are Rc[:, 0] c + Rc[:, 1] s and
    # -Rc[:, 0] s + Rc[:, 1] c.
    Rcz = np.empty_like(Rc)
    Rcz[..., 0] = Rc[..., 0] * cs[..., None, 0] + Rc[..., 1] * cs[..., None, 1]
    Rcz[..., 1] = Rc[..., 1] * cs[..., None, 0] - Rc[..., 0] * cs[..., None, 1]
    Rcz[..., 2] = Rc[..., 2]
    R0 = Rcz @ np.swapaxes(Ro, 1, 2)[:, None]
    t0 = w[..., 2:] - np.einsum("bkij,bj->bki", R0, P0)
    return R0, t0, valid


def _select_and_normalise(
    R0: np.ndarray, t0: np.ndarray, valid: np.ndarray, P: np.ndarray, m: np.ndarray, mh: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 7-8: the root whose step-6 pose has the least reprojection error, normalised.

    Normalisation: the points on their observed rays at the step-6 depths, then the
    least-squares rigid alignment (Umeyama) of the object points onto them. Returns
    ``R (B, 3, 3)``, ``t (B, 3)`` and the cost ``(B,)`` (inf where no root is valid).
    """
    b1 = np.arange(len(P))
    _, proj = project(R0, t0, P[:, None])
    r = proj - m[:, None]
    cost = np.einsum("bkni,bkni->bk", r, r)
    cost = np.where(valid & np.isfinite(cost), cost, np.inf)
    best = np.argmin(cost, axis=1)
    R0, t0 = R0[b1, best], t0[b1, best]
    Z = np.einsum("bj,bnj->bn", R0[:, 2, :], P) + t0[:, 2:3]  # (B, n)
    mu_p = P.mean(axis=1)
    R, t = _align(P - mu_p[:, None, :], mu_p, Z[..., None] * mh)
    _, proj = project(R, t, P)
    r = proj - m
    cost = np.where(np.isfinite(cost[b1, best]), np.einsum("bni,bni->b", r, r), np.inf)
    return R, t, np.where(np.isfinite(cost), cost, np.inf)


def solve(
    P: np.ndarray, m: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """Steps 1-8 on ``B`` finite, non-degenerate problems.

    Args:
        P: ``(B, n, 3)`` object points.
        m: ``(B, n, 2)`` normalised image points.

    Returns:
        The points reordered by step 2 (``P``, ``m``), ``R (B, 3, 3)``, ``t (B, 3)`` and
        the cost ``(B,)`` (sum of squared reprojection distances, inf where no root gave
        a pose); None if no problem has a root (step 4).
    """
    P, m = _longest_edge_first(P, m)
    mh = np.ones((len(P), P.shape[1], 3))  # step 1: unit rays
    mh[..., :2] = m
    v = mh / np.sqrt(np.einsum("bni,bni->bn", mh, mh))[..., None]
    f, axis = _quartics(P, v)
    roots = _cost_minima(f, axis)
    if roots is None:
        return None
    x, valid = roots
    Rc, Ro, P0, Q = _axis_frames(P, v, x, axis)
    R0, t0, solved = _rotation_about_axis(m, Rc, Ro, P0, Q)
    R, t, cost = _select_and_normalise(R0, t0, valid & solved, P, m, mh)
    return P, m, R, t, cost
