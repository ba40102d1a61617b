"""RPnP steps 1-8 vectorised over problems: the closed form of :func:`~.rpnp.rpnp_batch`.

The algorithm of :mod:`stent_instantiation.pose.rpnp` (the step numbers are those of its
docstring) on ``(B, n, ...)`` arrays, every problem at once: the longest projected edge
as the rotation axis, the ``n - 2`` P3P quartics, the minima of their summed squares
(eigenvalues of a companion matrix), the axis in the camera frame per minimum, the
rotation about it and the translation by linear least squares (eq. 3), the candidate
with the least reprojection error and its Umeyama normalisation (its rotation by a
polar-decomposition iteration instead of one LAPACK SVD call per problem, which costs
several times more for ``B`` 3 × 3 matrices; the SVD where the iteration is not safe).
:mod:`~stent_instantiation.pose.rpnp_scalar` is the same on Python floats for one
problem; step 9, the refinement, is :mod:`~stent_instantiation.pose.refine`.

For a few hundred problems of ~5 points the cost is the number of NumPy operations
(a few µs each), not the arithmetic, so: steps 5-7 run on the real minima only,
compacted once into ``M`` rows (about two per problem, against seven eigenvalue slots);
step 6, the polar iteration and the root polishing work component-major (``(3, n, M)``,
``(3, 3, B)``, ``(7, B)``), where every operation runs over one contiguous run of the
batch, because a small trailing axis (3, 5 or 7 values) makes NumPy's loops restart
that often and costs 2-3 times more per operation.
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
_C1 = [1, 2, 0]
_C2 = [2, 0, 1]
_SUBDIAG7 = (np.arange(1, 7), np.arange(6))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (broadcasting; cheaper than np.cross)."""
    return a[..., _C1] * b[..., _C2] - a[..., _C2] * b[..., _C1]


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` right-handed rotations whose third column is the unit ``z (..., 3)``."""
    helper = _EYE3[np.argmin(np.abs(z), axis=-1)]
    x = _cross(helper, z)
    x /= np.sqrt(np.einsum("...i,...i->...", x, x))[..., None]
    return np.stack([x, _cross(z, x), z], axis=-1)


#: :func:`_polar_rotation` iterates at most this many times (it needs 5-9 for the
#: condition numbers it is given).
_POLAR_ITERATIONS = 20
#: :func:`_polar_rotation` stops after a step that changed no entry by more than this.
_POLAR_STOP = 1e-8
#: Where ``det(M) / |M|_F³`` is at most this (``s1 s2 s3 / |s|³`` of the singular values:
#: a condition number above about 1e4 for two small singular values, 1e7 for one, or a
#: reflection) :func:`_align` takes the SVD instead of the polar iteration.
_POLAR_MIN_DET = 1e-8


def _polar_rotation(M: np.ndarray) -> np.ndarray:
    """Orthogonal polar factors ``(B, 3, 3)`` of ``M (B, 3, 3)`` with ``det M > 0``.

    The polar factor ``Q`` of ``M = Q H`` (``H`` symmetric positive definite) is ``U V^T``
    of the SVD ``M = U S V^T``, the rotation of Umeyama's solution when ``det M > 0``.
    Computed by Newton's iteration ``X <- (ζ X + (ζ X)^{-T}) / 2`` with Frobenius-norm
    scaling ``ζ = (|X^{-1}|_F / |X|_F)^{1/2}`` (Higham 1986), the inverse transpose as
    the cofactor matrix over the determinant (rows: cross products of rows): a few
    dozen whole-batch NumPy operations in place of one LAPACK SVD call per problem,
    which costs several times more for ``B`` 3 × 3 matrices. It converges
    quadratically, near the solution ``|X_{k+1} - Q| <= |X_k - Q|² / 2`` (``|X_k⁻¹| ≈ 1``
    there), so the loop ends after a step that changed no entry by more than
    :data:`_POLAR_STOP` (1e-8): the error after it is below 1e-16, as after one more
    step that would only confirm it.
    """
    # Component-major layout (3, 3, B): every slice below is a contiguous run of B values,
    # which NumPy's loops take in one pass (a (B, 3, 3) layout costs ~3x more per
    # operation). W holds X in [:3, :3], its rows 0, 1 again below and its columns 0, 1
    # again to the right, so the cofactors (cross products of rows) are four slices.
    W = np.empty((5, 5, len(M)))
    X = W[:3, :3]
    np.divide(M.transpose(1, 2, 0), np.sqrt(np.einsum("bij,bij->b", M, M)), out=X)
    for _ in range(_POLAR_ITERATIONS):
        W[3:, :3] = W[:2, :3]
        W[:, 3:] = W[:, :2]
        # cof[i, k] = X[i+1, k+1] X[i+2, k+2] - X[i+1, k+2] X[i+2, k+1] = X^{-T} det X
        cof = W[1:4, 1:4] * W[2:5, 2:5] - W[1:4, 2:5] * W[2:5, 1:4]
        det = (X[0] * cof[0]).sum(axis=0)
        zeta = np.sqrt(
            np.sqrt((cof * cof).sum(axis=(0, 1)) / (X * X).sum(axis=(0, 1))) / det
        )  # (|X^{-1}|_F / |X|_F)^{1/2}, det > 0 throughout
        Xn = 0.5 * (zeta * X + cof / (zeta * det))
        change = np.abs(Xn - X).max()
        X[...] = Xn
        if change <= _POLAR_STOP:
            break
    return Xn.transpose(2, 0, 1).copy()


def _align(Pc: np.ndarray, mu_p: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Umeyama alignment of centred object points onto camera points ``X (B, n, 3)``.

    ``Pc (B, n, 3)`` are the object points minus their centroid ``mu_p (B, 3)``; returns
    ``R (B, 3, 3)``, ``t (B, 3)`` with ``X ≈ R P + t``.

    The maths of :func:`~stent_instantiation.pose.rigid_align.rigid_align`: the rotation
    is ``U V^T`` of the SVD of the cross-covariance ``M = U S V^T``, with the smallest
    singular direction flipped when ``det(U V^T) < 0``. Where ``M`` is well conditioned
    with ``det M > 0`` (almost always) ``U V^T`` is its polar factor, computed without
    the SVD (:func:`_polar_rotation`); the others take the SVD, the determinant by a
    triple product.
    """
    mu_x = X.mean(axis=1)
    cov = np.swapaxes(X - mu_x[:, None, :], 1, 2) @ Pc  # (B, 3, 3)
    nrm = np.sqrt(np.einsum("bij,bij->b", cov, cov))
    det = np.einsum("bi,bi->b", cov[:, 0], _cross(cov[:, 1], cov[:, 2]))
    polar = det > _POLAR_MIN_DET * nrm**3
    if polar.all():
        R = _polar_rotation(cov)
    else:
        R = np.empty_like(cov)
        if polar.any():
            R[polar] = _polar_rotation(cov[polar])
        rest = ~polar
        U, _, Vt = np.linalg.svd(cov[rest])
        Rs = U @ Vt
        det = np.einsum("bi,bi->b", Rs[:, 0, :], _cross(Rs[:, 1, :], Rs[:, 2, :]))
        # det(U V^T) < 0: R = U diag(1, 1, -1) V^T = U V^T - 2 u_3 v_3^T.
        flip = np.where(det < 0.0, 2.0, 0.0)[:, None, None]
        R[rest] = Rs - flip * (U[:, :, 2:3] * Vt[:, 2:3, :])
    t = mu_x - np.einsum("bij,bj->bi", R, mu_p)
    return R, t


def _solve_eq3(
    a00: np.ndarray,
    a01: np.ndarray,
    a11: np.ndarray,
    C0: tuple[np.ndarray, ...],
    C1: tuple[np.ndarray, ...],
    tn: float,
    su: np.ndarray,
    sv: np.ndarray,
    tuv: np.ndarray,
    g0: np.ndarray,
    g1: np.ndarray,
    gt: tuple[np.ndarray, ...],
) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """Solve the 5 × 5 least-squares system of eq. 3 by eliminating the translation block.

    ``N = [[A, C^T], [C, T]]`` with ``A = [[a00, a01], [a01, a11]]`` (the (c, s) block),
    ``C = [C0 C1]`` (3 × 2) and ``T = [[tn, 0, -su], [0, tn, -sv], [-su, -sv, tuv]]``;
    then ``(A - C^T T⁻¹ C) (c, s) = g_cs - C^T T⁻¹ g_t`` and ``t = T⁻¹ (g_t - C (c, s))``,
    the same solution as ``N w = g``. Every argument is ``(M,)`` (``C0, C1, gt``: three
    components each); returns the components ``(c, s, tx, ty, tz)`` of ``w`` and a bool
    mask ``(M,)`` of the systems that were non-singular.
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
    T = (
        (c00 * inv, c01 * inv, c02 * inv),
        (c01 * inv, c11 * inv, c12 * inv),
        (c02 * inv, c12 * inv, c22 * inv),
    )

    def times_t(x: tuple[np.ndarray, ...]) -> tuple[np.ndarray, ...]:
        return tuple(r0 * x[0] + r1 * x[1] + r2 * x[2] for r0, r1, r2 in T)

    def dot(x: tuple[np.ndarray, ...], y: tuple[np.ndarray, ...]) -> np.ndarray:
        return x[0] * y[0] + x[1] * y[1] + x[2] * y[2]

    TC0, TC1, Tg = times_t(C0), times_t(C1), times_t(gt)
    s00 = a00 - dot(C0, TC0)
    s01 = a01 - dot(C0, TC1)
    s11 = a11 - dot(C1, TC1)
    r0 = g0 - dot(C0, Tg)
    r1 = g1 - dot(C1, Tg)
    sdet = s00 * s11 - s01 * s01
    ok = ok & (sdet > 0.0)
    isd = 1.0 / np.where(ok, sdet, 1.0)
    c = (s11 * r0 - s01 * r1) * isd
    s = (s00 * r1 - s01 * r0) * isd
    t = tuple(Tg[i] - TC0[i] * c - TC1[i] * s for i in range(3))
    return (c, s, *t), ok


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
    diff = m[:, :, None, :] - m[:, None, :, :]
    flat = np.argmax(np.einsum("bijk,bijk->bij", diff, diff).reshape(B, n * n), axis=1)
    i1, i2 = flat // n, flat % n
    if (i1 != i2).all():  # always, for image points that are not all coincident
        j = np.arange(n)
        rest = np.nonzero((j != i1[:, None]) & (j != i2[:, None]))[1].reshape(B, n - 2)
        perm = np.concatenate([i1[:, None], i2[:, None], rest], axis=1)
    else:
        key = np.broadcast_to(np.arange(n), (B, n)).copy()
        key[b1, i1] = -2
        key[b1, i2] = -1
        perm = np.argsort(key, axis=1)
    rows = (perm + n * b1[:, None]).ravel()  # one take along the flattened points
    return P.reshape(B * n, 3)[rows].reshape(B, n, 3), m.reshape(B * n, 2)[rows].reshape(B, n, 2)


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


def _cost_minima(f: np.ndarray, axis: _Axis) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Step 4: the local minima of ``F(x) = Σ_j f_j(x)²``.

    They are the real roots of ``F'(x) / 2 = Σ_j f_j f_j'`` (degree 7) with ``F''(x) > 0``
    and ``x + l1 > 0``. Returned compacted, one row per minimum of every problem in
    problem order (each problem's in the order of the eigenvalues): ``x (M,)``, its
    problem ``bi (M,)`` and its eigenvalue slot ``ki (M,)`` (0-6); None if no problem has
    one. Steps 5-7 then run on the ``M`` rows only.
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
    # The roots component-major, (7, B): every operation below runs over B values at a
    # time (a (B, 7) layout broadcasts each coefficient over 7, which costs more).
    x = np.ascontiguousarray(roots.real.T)
    real_ok = np.abs(roots.imag.T) <= 1e-3 * np.abs(x).max(axis=0)
    D7 = D7.T.copy()  # (8, B)
    D6 = D7[:7] * _D7_SCALE[:, None]  # F''/2
    # One Newton step on F' (Horner for F' and F''), then F'' at the polished roots.
    fx = D7[0] * x + D7[1]
    dfx = D6[0] * x + D6[1]
    for k in range(2, 7):
        fx = fx * x + D7[k]
        dfx = dfx * x + D6[k]
    x = x - (fx * x + D7[7]) / dfx
    ddf = D6[0] * x + D6[1]
    for k in range(2, 7):
        ddf = ddf * x + D6[k]
    valid = real_ok & (ddf > 0.0) & (x + axis.l1[:, 0] > 0.0) & np.isfinite(x) & poly_ok
    valid, x = valid.T, x.T
    bi, ki = np.nonzero(valid)
    if bi.size == 0:
        return None
    return x[bi, ki], bi, ki


def _axis_frames(
    P: np.ndarray, v: np.ndarray, x: np.ndarray, bi: np.ndarray, axis: _Axis
) -> tuple[np.ndarray, ...]:
    """Step 5: the axis in the camera frame for every minimum, and the object axis frame.

    ``x (M,)`` are the minima of problems ``bi (M,)``. Returns the camera frames
    ``Rc (M, 3, 3)`` of the axis (the depths of the axis points by similar triangles),
    the object axis frame ``Ro (B, 3, 3)``, its origin ``P0 (B, 3)`` and the points in
    it, ``Q (B, n, 3)``.
    """
    d1 = np.sqrt(axis.D1s[bi] / (x * x + axis.C1s[bi, 0]))  # (M,)
    d2 = d1 * (x + axis.l1[bi, 0])
    vb = v[bi]
    zc = d2[:, None] * vb[:, 1] - d1[:, None] * vb[:, 0]
    zc /= np.sqrt(np.einsum("ki,ki->k", zc, zc))[:, None]
    Rc = _frame_with_z(zc)  # (M, 3, 3)
    Ro = _frame_with_z(axis.e12 / np.sqrt(axis.D1s)[:, None])  # object axis frame O_a
    P0 = 0.5 * (P[:, 0] + P[:, 1])
    Q = (P - P0[:, None, :]) @ Ro  # rows Q_j = Ro^T (P_j - P0)
    return Rc, Ro, P0, Q


def _rotation_about_axis(
    mT: np.ndarray, Rc: np.ndarray, Ro: np.ndarray, P0: np.ndarray, QT: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 6: the rotation about the axis and the translation of every minimum (eq. 3).

    The rows' problem data: image points ``mT (2, n, M)`` and points in the object axis
    frame ``QT (3, n, M)`` (component-major: each ``(n, M)`` slice contiguous, so that
    the operations below run over ``M`` values at a time), ``Rc (M, 3, 3)``,
    ``Ro (M, 3, 3)``, ``P0 (M, 3)``. Returns the rigid poses ``R0 (M, 3, 3)``,
    ``t0 (M, 3)`` from the linear least squares in ``w = (c, s, tx, ty, tz)``, and which
    are valid ``(M,)``.

    Rows (u, v) of point j: ``a_k . (c qx - s qy, s qx + c qy, qz) + t_k - m_jk t_z = 0``
    with ``a_k = Rc[k] - m_jk Rc[2]``, i.e. the row ``(al, be, 1, 0, -u | -a_2 qz)`` for u
    and ``(ga, de, 0, 1, -v | -b_2 qz)`` for v (``a = ua, b = va`` below). The
    least-squares system ``N w = g`` is summed directly and solved by eliminating the
    translation block.
    """
    n = mT.shape[1]
    u, vv = mT[0], mT[1]  # (n, M)
    qx, qy, qz = QT[0], QT[1], QT[2]
    Rk = Rc.transpose(1, 2, 0).copy()  # Rk[i, j]: (M,) contiguous
    ua0 = Rk[0, 0] - u * Rk[2, 0]
    ua1 = Rk[0, 1] - u * Rk[2, 1]
    ua2 = Rk[0, 2] - u * Rk[2, 2]
    va0 = Rk[1, 0] - vv * Rk[2, 0]
    va1 = Rk[1, 1] - vv * Rk[2, 1]
    va2 = Rk[1, 2] - vv * Rk[2, 2]
    al, be = ua0 * qx + ua1 * qy, ua1 * qx - ua0 * qy  # (n, M)
    ga, de = va0 * qx + va1 * qy, va1 * qx - va0 * qy
    ru, rv = -ua2 * qz, -va2 * qz
    n00 = (al * al + ga * ga).sum(0)
    n01 = (al * be + ga * de).sum(0)
    n11 = (be * be + de * de).sum(0)
    C0 = (al.sum(0), ga.sum(0), -(al * u + ga * vv).sum(0))  # (M,) each
    C1 = (be.sum(0), de.sum(0), -(be * u + de * vv).sum(0))
    gcs0 = (al * ru + ga * rv).sum(0)
    gcs1 = (be * ru + de * rv).sum(0)
    gt = (ru.sum(0), rv.sum(0), -(u * ru + vv * rv).sum(0))
    su, sv = u.sum(0), vv.sum(0)  # (M,)
    suv = (u * u + vv * vv).sum(0)
    # No ridge: a singular system (det <= 0 in _solve_eq3) only invalidates its root.
    (c, s, tx, ty, tz), valid = _solve_eq3(
        n00, n01, n11, C0, C1, float(n), su, sv, suv, gcs0, gcs1, gt
    )
    rho = np.hypot(c, s)
    valid &= rho > 0.0
    rho = np.where(rho > 0.0, rho, 1.0)
    c, s = c / rho, s / rho  # (cos α, sin α) on the unit circle
    # R0 = Rc Rz(α) Ro^T: columns 0, 1 of Rc Rz are Rc[:, 0] c + Rc[:, 1] s and
    # -Rc[:, 0] s + Rc[:, 1] c.
    Rcz = np.empty((3, 3, len(c)))
    Rcz[:, 0] = Rk[:, 0] * c + Rk[:, 1] * s
    Rcz[:, 1] = Rk[:, 1] * c - Rk[:, 0] * s
    Rcz[:, 2] = Rk[:, 2]
    R0 = Rcz.transpose(2, 0, 1) @ np.swapaxes(Ro, 1, 2)
    t0 = np.stack([tx, ty, tz], axis=-1) - np.einsum("kij,kj->ki", R0, P0)
    return R0, t0, valid


def _select_and_normalise(
    R0: np.ndarray,
    t0: np.ndarray,
    valid: np.ndarray,
    bi: np.ndarray,
    ki: np.ndarray,
    P: np.ndarray,
    m: np.ndarray,
    mh: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 7-8: the minimum whose step-6 pose has the least reprojection error, normalised.

    ``R0 (M, 3, 3)``, ``t0 (M, 3)``, ``valid (M,)`` are the poses of the minima ``ki``
    of problems ``bi`` (:func:`_cost_minima`); of a problem's minima the first with the
    least error is kept. Normalisation: the points on their observed rays at the
    step-6 depths, then the least-squares rigid alignment (Umeyama) of the object points
    onto them. Returns ``R (B, 3, 3)``, ``t (B, 3)``, the camera points ``X (B, n, 3)`` and
    projections ``(B, n, 2)`` of :func:`project` of that pose, and the cost ``(B,)`` (inf
    where no minimum is valid).
    """
    B = len(P)
    b1 = np.arange(B)
    _, proj = project(R0, t0, P[bi])
    r = proj - m[bi]
    cost = np.einsum("kni,kni->k", r, r)
    cost = np.where(valid & np.isfinite(cost), cost, np.inf)
    by_slot = np.full((B, 7), np.inf)  # the costs by (problem, eigenvalue slot)
    by_slot[bi, ki] = cost
    row = np.zeros((B, 7), dtype=np.intp)
    row[bi, ki] = np.arange(len(bi))
    best = np.argmin(by_slot, axis=1)
    best_cost = by_slot[b1, best]
    sel = row[b1, best]  # a problem without a valid minimum gets some row; its cost is inf
    R0, t0 = R0[sel], t0[sel]
    Z = np.einsum("bj,bnj->bn", R0[:, 2, :], P) + t0[:, 2:3]  # (B, n)
    mu_p = P.mean(axis=1)
    R, t = _align(P - mu_p[:, None, :], mu_p, Z[..., None] * mh)
    X, proj = project(R, t, P)
    r = proj - m
    cost = np.where(np.isfinite(best_cost), np.einsum("bni,bni->b", r, r), np.inf)
    return R, t, X, proj, np.where(np.isfinite(cost), cost, np.inf)


def solve(P: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, ...] | None:
    """Steps 1-8 on ``B`` finite, non-degenerate problems.

    Args:
        P: ``(B, n, 3)`` object points.
        m: ``(B, n, 2)`` normalised image points.

    Returns:
        The points reordered by step 2 (``P``, ``m``), ``R (B, 3, 3)``, ``t (B, 3)``, the
        camera points ``X (B, n, 3)`` and projections ``(B, n, 2)`` of that pose, and the
        cost ``(B,)`` (sum of squared reprojection distances, inf where no root gave a
        pose); None if no problem has a root (step 4).
    """
    P, m = _longest_edge_first(P, m)
    mh = np.ones((len(P), P.shape[1], 3))  # step 1: unit rays
    mh[..., :2] = m
    v = mh / np.sqrt(np.einsum("bni,bni->bn", mh, mh))[..., None]
    f, axis = _quartics(P, v)
    roots = _cost_minima(f, axis)
    if roots is None:
        return None
    x, bi, ki = roots
    Rc, Ro, P0, Q = _axis_frames(P, v, x, bi, axis)
    # (2, n, M), (3, n, M) component-major and C-contiguous (indexing the last axis of a
    # transposed view gives a strided layout, which every later operation inherits and
    # which costs 1.6 × more in step 6).
    mT = np.take(np.ascontiguousarray(m.transpose(2, 1, 0)), bi, axis=2)
    QT = np.take(np.ascontiguousarray(Q.transpose(2, 1, 0)), bi, axis=2)
    R0, t0, solved = _rotation_about_axis(mT, Rc, Ro[bi], P0[bi], QT)
    R, t, X, proj, cost = _select_and_normalise(R0, t0, solved, bi, ki, P, m, mh)
    return P, m, R, t, X, proj, cost
