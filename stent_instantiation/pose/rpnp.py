"""RPnP: Li, Xu & Xie, "A Robust O(n) Solution to the Perspective-n-Point Problem",
IEEE TPAMI 34(7), 2012 — single and batched (vectorised over problems) solvers.

Contract (DESIGN.md): ``p_camera = R @ p_object + t``; image points are *normalised*
image coordinates (focal length 1, principal point 0), i.e. ``x = X / Z, y = Y / Z`` of
the camera-frame point; ``n >= 4``. Lengths keep the unit of ``points_object`` (mm here).

The algorithm, step by step (the reference paper summarises it in §II-B, eq. 1-3; the
derivation is Li et al. 2012 §3 with the P3P of Li & Xu 2011):

1. **Rays.** ``v_j = [x_j, y_j, 1] / |[x_j, y_j, 1]|`` (unit line-of-sight vectors).
2. **Rotation axis.** The longest projected edge ``P_i1 P_i2`` (largest distance between
   two image points; we test all pairs, deterministic, where Li et al. sample ``n``
   random pairs to stay O(n)). Object frame ``O_a``: origin at the edge midpoint
   ``P_0``, ``z_a`` along ``P_i2 - P_i1``; ``Q_j = R_o^T (P_j - P_0)``.
3. **(n - 2) P3P quartics (eq. 1-2).** Each other point ``P_j`` forms a triangle with the
   axis; with ``D_1 = |P_i1 P_i2|, D_2 = |P_i1 P_j|, D_3 = |P_i2 P_j|``, ``l_1 = cos γ_1 =
   v_i1·v_i2``, ``l_2 = cos γ_2 = v_i1·v_j``, ``A_5 = cos γ_3 = v_i2·v_j``, ``C_1 = sin γ_1``,
   ``C_2 = sin γ_2`` and the unknown ``x = d_2 / d_1 - cos γ_1`` (``d_k`` the distances of
   ``P_i1, P_i2`` from the focal spot along their rays) the law of cosines in the three
   triangles ``O P_i1 P_i2``, ``O P_i1 P_j``, ``O P_i2 P_j`` gives
   ``(A_6 x² + A_3 x + A_7)² = (A_1 x² + A_2)(A_5 x + A_4)²``, i.e.
   ``f_j(x) = a x⁴ + b x³ + c x² + d x + e`` with
   ``a = A_6² - A_1 A_5²``, ``b = 2(A_3 A_6 - A_1 A_4 A_5)``,
   ``c = A_3² + 2 A_6 A_7 - A_1 A_4² - A_2 A_5²``, ``d = 2(A_3 A_7 - A_2 A_4 A_5)``,
   ``e = A_7² - A_2 A_4²`` and ``A_1 = k² = (D_2/D_1)²``, ``A_2 = k² C_1² - C_2²``,
   ``A_3 = l_2 A_5 - l_1``, ``A_4 = l_1 A_5 - l_2``, ``A_6 = (D_3² - D_1² - D_2²)/(2 D_1²)``,
   ``A_7 = 1 - l_1² - l_2² + l_1 l_2 A_5 + A_6 C_1²`` (the paper's ``l_0 = 1``). We evaluate
   ``A_3, A_4, A_7`` through the equivalent cross-product forms
   ``A_3 = -(v_i1 × v_j)·(v_i2 × v_j)``, ``A_4 = -(v_i1 × v_i2)·(v_j × v_i2)``,
   ``A_7 = C_1² (1 + A_6) + l_2 A_4`` and the sines as ``|v × v'|``: algebraically the
   same, but without the cancellation of ``1 - cos²`` for the narrow X-ray field of view.
4. **Cost minima.** ``x`` minimises ``F(x) = Σ_j f_j(x)²`` (degree 8). Its local minima are
   the real roots of the degree-7 ``F'(x) = 2 Σ_j f_j f_j'`` with ``F''(x) > 0``: the
   eigenvalues of its companion matrix (``np.linalg.eigvals`` on a ``(B, 7, 7)`` stack),
   imaginary parts below 1e-3 of the largest root magnitude taken as real (so that a
   minimum is not lost to rounding near a double root), each polished by one Newton
   step on ``F'`` (ours). Roots with ``d_2 <= 0`` (``x + l_1 <= 0``) are dropped; no
   root left: ``NO_SOLUTION``.
5. **Axis in the camera frame (similar triangles).** From the triangle ``O P_i1 P_i2``:
   ``d_1 = D_1 / sqrt(x² + C_1²)``, ``d_2 = d_1 (x + l_1)``, ``X_i1 = d_1 v_i1``,
   ``X_i2 = d_2 v_i2``, axis ``z_c = (X_i2 - X_i1) / D_1``; any frame ``R_c = [x_c y_c z_c]``.
6. **Rotation about the axis and translation (eq. 3).** With ``R = R_c R_z(α) R_o^T``
   the projection equations ``x_j (r_3·(R_z Q_j) + t_z) = r_1·(R_z Q_j) + t_x`` (and
   ``y_j`` with ``r_2``) are linear in ``(c, s, t_x, t_y, t_z) = (cos α, sin α, t)``:
   ``[A_{2n×2} B_{2n×4}] [c s t_x t_y t_z 1]^T = 0``, solved by linear least squares
   in the five unknowns (normal equations, the translation block eliminated exactly;
   no regularisation, which would bias ``t_z``); ``(c, s)`` is then scaled onto the unit
   circle, giving the rigid pose ``R_0 = R_c R_z(α) R_o^T``, ``t_0 = t - R_0 P_0``.
7. **Candidate selection.** Steps 5-6 run for every local minimum of step 4; the pose
   with the least reprojection error ``Σ_j |π(R_0 P_j + t_0) - [x_j, y_j]|²`` is kept.
8. **Normalisation (Umeyama 1991).** The selected pose is not exactly consistent with
   the rays, so, as in the paper, the camera-frame points are recovered and the pose is
   re-estimated by least-squares rigid alignment: each point's depth is taken from the
   step-6 pose, ``Z_j = (R_0 P_j + t_0)_z``, and the point is placed *on its observed
   ray* at that depth, ``X̂_j = Z_j [x_j, y_j, 1]``; then ``(R, t) = argmin Σ |X̂_j - R P_j -
   t|²`` over rotations (the SVD solution of
   :mod:`~stent_instantiation.pose.rigid_align`, reflection excluded). This is RPnP's
   output (``refine=False``).
9. **Refinement (beyond the paper; on by default, ``refine=False`` turns it off).** A few
   damped Gauss-Newton (Levenberg-Marquardt with fixed damping 1e-6) steps minimising
   the same reprojection error over the six pose parameters, rotation as a
   left-multiplied exponential map, from the step-8 pose; see :func:`_refine`. RPnP's
   closed form is exact on noise-free data (about 1e-12° here) but with noise it
   minimises algebraic residuals, not the image error: its median errors are 1-25 %
   above those of the maximum-likelihood pose this step converges to, and it has rare
   gross failures that the refinement removes (1 in 1000 generic n = 6 problems at
   1 px; docs/pose.md has the numbers). That failure is why the step is on by default.

Implementation notes: the pair search of step 2 tests all pairs (O(n²) distances,
deterministic; negligible for the n <= 20 of marker sets); ``rpnp`` runs the same
steps on Python floats (:mod:`~stent_instantiation.pose.rpnp_scalar`) for
``n <= 12``, several times faster than NumPy for one small problem, and the vectorised
:func:`rpnp_batch` path above that; the tests check that the two agree.

Failure handling: :func:`rpnp` raises :class:`~stent_instantiation.errors.PoseError`
naming the argument and the problem; :func:`rpnp_batch` returns a per-problem
:class:`PnPStatus` and NaN ``R, t`` for every problem that is not ``OK``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stent_instantiation.errors import PoseError
from stent_instantiation.pose import rpnp_scalar as _rpnp_scalar
from stent_instantiation.pose.solver_status import PnPStatus

__all__ = [
    "DEGENERACY_RTOL",
    "PnPStatus",
    "RPnPBatchResult",
    "rpnp",
    "rpnp_batch",
]

#: A point set (object or image) whose second largest principal spread is below this
#: fraction of its largest one is (near-)collinear; its pose is undetermined.
DEGENERACY_RTOL = 1e-4
#: Object points whose spread is below this fraction of their distance from the origin
#: (or 1 unit, whichever is larger) are coincident.
COINCIDENT_RTOL = 1e-12
#: Default maximum number of Gauss-Newton steps of the refinement (step 9).
REFINE_ITERATIONS = 5


@dataclass(frozen=True)
class RPnPBatchResult:
    """Result of :func:`rpnp_batch` for ``B`` problems.

    Attributes:
        R: ``(B, 3, 3)`` rotations, object to camera; NaN where ``status != OK``.
        t: ``(B, 3)`` translations (unit of the object points); NaN where not OK.
        reprojection_rms: ``(B,)`` RMS over points of the reprojection distance, in
            normalised image units (multiply by the focal length for pixels); NaN
            where not OK.
        status: ``(B,)`` int8 :class:`PnPStatus` codes.
    """

    R: np.ndarray
    t: np.ndarray
    reprojection_rms: np.ndarray
    status: np.ndarray

    @property
    def ok(self) -> np.ndarray:
        """``(B,)`` bool, ``status == OK``."""
        return self.status == PnPStatus.OK

    def __len__(self) -> int:
        return int(self.status.shape[0])


# ----------------------------------------------------------------------------- helpers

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
# [w]x = w[..., _SKEW_IDX] * _SKEW_SIGN (the cross-product matrix of w).
_SKEW_IDX = np.array([[0, 2, 1], [2, 0, 0], [1, 0, 0]])
_SKEW_SIGN = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (broadcasting; cheaper than np.cross)."""
    return a[..., _C1] * b[..., _C2] - a[..., _C2] * b[..., _C1]


def _frame_with_z(z: np.ndarray) -> np.ndarray:
    """``(..., 3, 3)`` right-handed rotations whose third column is the unit ``z (..., 3)``."""
    helper = _EYE3[np.argmin(np.abs(z), axis=-1)]
    x = _cross(helper, z)
    x /= np.sqrt(np.einsum("...i,...i->...", x, x))[..., None]
    return np.stack([x, _cross(z, x), z], axis=-1)


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``A x = b`` for ``A (..., k, k)``, ``b (..., k)``; pseudo-inverse if singular."""
    try:
        return np.linalg.solve(A, b[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return (np.linalg.pinv(A) @ b[..., None])[..., 0]


def _project(R: np.ndarray, t: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Camera points ``(..., n, 3)`` and their normalised projections ``(..., n, 2)``."""
    X = P @ np.swapaxes(R, -1, -2) + t[..., None, :]
    return X, X[..., :2] / X[..., 2:3]


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(M, 3, 3)`` of rotation vectors ``w (M, 3)``."""
    theta2 = np.einsum("mi,mi->m", w, w)
    theta = np.sqrt(theta2)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    # Series below 1e-4 rad: the neglected terms are < 1e-17.
    a = np.where(small, 1.0 - theta2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    Kx = w[:, _SKEW_IDX] * _SKEW_SIGN
    return _EYE3 + a[:, None, None] * Kx + b[:, None, None] * (Kx @ Kx)


def _align(Pc: np.ndarray, mu_p: np.ndarray, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Umeyama alignment of centred object points ``Pc (B, n, 3)`` (centroid ``mu_p``)
    onto camera points ``X (B, n, 3)`` -> ``R (B, 3, 3)``, ``t (B, 3)``.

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


def _refine(
    R: np.ndarray, t: np.ndarray, P: np.ndarray, m: np.ndarray, iterations: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Damped Gauss-Newton on the reprojection error, vectorised over problems.

    Minimises ``E = Σ_j |π(R P_j + t) - m_j|²`` over ``(ω, δt)`` with the update
    ``R <- exp([ω]×) R``, ``t <- t + δt`` and ``(H + 1e-6 diag H) δ = -g``, ``H = J^T J``,
    ``g = J^T r`` (a Levenberg-Marquardt step with a fixed small damping). A problem
    stops when the model's predicted decrease ``-g·δ`` is below ``1e-8 E + n 1e-30``
    (the remaining error is then far below the estimate's own uncertainty; noise-free
    problems stop at machine precision), when a step does not lower ``E`` or would put
    a point behind the camera (that step is not taken), or after ``iterations`` steps.

    Args:
        R: ``(M, 3, 3)``, t: ``(M, 3)`` initial poses.
        P: ``(M, n, 3)`` object points; m: ``(M, n, 2)`` normalised image points.
        iterations: maximum number of steps.

    Returns:
        refined ``R``, ``t`` and the final ``E`` ``(M,)``.
    """
    M, n, _ = P.shape
    X, proj = _project(R, t, P)
    r = proj - m
    cost = np.einsum("mni,mni->m", r, r)
    R, t = R.copy(), t.copy()
    active = np.arange(M)
    Ra, ta, Pa, ma, Xa, pa, ra, ca = R, t, P, m, X, proj, r, cost
    diag = np.arange(6)
    for _ in range(iterations):
        Y = Xa - ta[:, None, :]  # R P
        Yx, Yy, Yz = Y[..., 0], Y[..., 1], Y[..., 2]
        iz = 1.0 / Xa[..., 2]
        px, py = pa[..., 0] * iz, pa[..., 1] * iz  # p / Z
        # d proj / d ω = (1/Z) [I | -p] (-[Y]x), d proj / d δt = (1/Z) [I | -p]:
        # u row (-x Yy, Yz + x Yx, -Yy, 1, 0, -x) / Z, v row (-Yz - y Yy, y Yx, Yx, 0, 1, -y) / Z.
        J = np.empty((*iz.shape, 2, 6))
        J[..., 0, 0] = -px * Yy
        J[..., 0, 1] = Yz * iz + px * Yx
        J[..., 0, 2] = -Yy * iz
        J[..., 0, 3] = iz
        J[..., 0, 4] = 0.0
        J[..., 0, 5] = -px
        J[..., 1, 0] = -Yz * iz - py * Yy
        J[..., 1, 1] = py * Yx
        J[..., 1, 2] = Yx * iz
        J[..., 1, 3] = 0.0
        J[..., 1, 4] = iz
        J[..., 1, 5] = -py
        J = J.reshape(-1, 2 * n, 6)
        JT = np.swapaxes(J, 1, 2)
        H = JT @ J
        g = (JT @ ra.reshape(-1, 2 * n, 1))[..., 0]
        H[:, diag, diag] *= 1.0 + 1e-6
        H[:, diag, diag] += 1e-300
        delta = _solve(H, -g)
        go = -np.einsum("mi,mi->m", g, delta) > 1e-8 * ca + n * 1e-30
        if not go.all():
            keep = np.flatnonzero(go)
            if keep.size == 0:
                break
            active, Ra, ta, Pa, ma, ca = (
                active[keep],
                Ra[keep],
                ta[keep],
                Pa[keep],
                ma[keep],
                ca[keep],
            )
            delta = delta[keep]
        R_new = _rodrigues(delta[:, :3]) @ Ra
        t_new = ta + delta[:, 3:]
        X_new, p_new = _project(R_new, t_new, Pa)
        r_new = p_new - ma
        c_new = np.einsum("mni,mni->m", r_new, r_new)
        better = (c_new < ca) & (X_new[..., 2] > 0.0).all(axis=-1)
        if not better.all():
            keep = np.flatnonzero(better)
            if keep.size == 0:
                break
            active, Pa, ma = active[keep], Pa[keep], ma[keep]
            R_new, t_new, X_new, p_new = R_new[keep], t_new[keep], X_new[keep], p_new[keep]
            r_new, c_new = r_new[keep], c_new[keep]
        Ra, ta, Xa, pa, ra, ca = R_new, t_new, X_new, p_new, r_new, c_new
        R[active], t[active], cost[active] = Ra, ta, ca
    return R, t, cost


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
    """Solve the 5 × 5 normal equations of eq. 3 by eliminating the translation block.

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


# ----------------------------------------------------------------------------- solver


def _solve_valid(
    P: np.ndarray, m: np.ndarray, refine: bool, iterations: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """RPnP on ``B`` finite, non-degenerate problems.

    Args:
        P: ``(B, n, 3)`` object points; m: ``(B, n, 2)`` normalised image points.
        refine: run step 9; iterations: its maximum number of iterations.

    Returns:
        ``R (B, 3, 3)``, ``t (B, 3)``, cost ``(B,)`` (sum of squared reprojection
        distances, inf where no pose) and status ``(B,)`` (OK, BEHIND_CAMERA or
        NO_SOLUTION).
    """
    B, n, _ = P.shape
    b1 = np.arange(B)
    bb = b1[:, None]
    status = np.zeros(B, dtype=np.int8)

    # Step 2: the longest projected edge (i1, i2) over all pairs; the points are
    # reordered as [i1, i2, others...] (the pose does not depend on the order).
    diff = m[:, :, None, :] - m[:, None, :, :]
    flat = np.argmax(np.einsum("bijk,bijk->bij", diff, diff).reshape(B, n * n), axis=1)
    key = np.broadcast_to(np.arange(n), (B, n)).copy()
    key[b1, flat // n] = -2
    key[b1, flat % n] = -1
    perm = np.argsort(key, axis=1)
    P = P[bb, perm]
    m = m[bb, perm]

    # Step 1: unit rays.
    mh = np.ones((B, n, 3))
    mh[..., :2] = m
    v = mh / np.sqrt(np.einsum("bni,bni->bn", mh, mh))[..., None]

    # Step 3: P3P quartic coefficients of the n - 2 triangles (eq. 1-2). Column j of
    # the (B, n) arrays is point j; columns 0, 1 (the axis points) are not used.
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
    )  # (B, n - 2, 5), highest power first

    # Step 4: F'(x) / 2 = Σ_j f_j f_j' (degree 7), its real roots with F''(x) > 0.
    G = np.swapaxes(f, 1, 2) @ (f[..., :4] * _FP_SCALE)  # (B, 5, 4)
    D7 = G.reshape(B, 20) @ _CONV_5x4  # (B, 8)
    scale = np.abs(D7).max(axis=1)
    poly_ok = axis_ok & (scale > 0.0) & np.isfinite(scale)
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
    valid = real_ok & (ddf > 0.0) & (x + l1 > 0.0) & np.isfinite(x) & poly_ok[:, None]
    count = valid.sum(axis=1)
    K = int(count.max())
    if K == 0:
        status[:] = PnPStatus.NO_SOLUTION
        return np.full((B, 3, 3), np.nan), np.full((B, 3), np.nan), np.full(B, np.inf), status
    slot = np.argsort(~valid, axis=1, kind="stable")[:, :K]
    valid = np.take_along_axis(valid, slot, axis=1)  # (B, K)
    x = np.where(valid, np.take_along_axis(x, slot, axis=1), 0.0)

    # Step 5: depths of the axis points by similar triangles; axis in camera frame.
    d1 = np.sqrt(D1s[:, None] / (x * x + C1s))  # (B, K)
    d2 = d1 * (x + l1)
    zc = d2[..., None] * v[:, None, 1] - d1[..., None] * v[:, None, 0]
    zc /= np.sqrt(np.einsum("bki,bki->bk", zc, zc))[..., None]
    Rc = _frame_with_z(zc)  # (B, K, 3, 3)
    Ro = _frame_with_z(e12 / np.sqrt(D1s)[:, None])  # object axis frame O_a, (B, 3, 3)
    P0 = 0.5 * (P[:, 0] + P[:, 1])
    Q = (P - P0[:, None, :]) @ Ro  # rows Q_j = Ro^T (P_j - P0)

    # Step 6: linear least squares in w = (c, s, tx, ty, tz) (eq. 3). Rows (u, v) of
    # point j: a_k . (c qx - s qy, s qx + c qy, qz) + t_k - m_jk t_z = 0 with
    # a_k = Rc[k] - m_jk Rc[2], i.e. the row (al, be, 1, 0, -u | -a_2 qz) for u and
    # (ga, de, 0, 1, -v | -b_2 qz) for v (a = ua, b = va below). The normal equations
    # N w = g are summed directly and solved by eliminating the translation block.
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
    w, solved = _solve_eq3(n00, n01, n11, C0, C1, float(n), su, sv, suv, gcs0, gcs1, gt)
    valid &= solved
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

    # Step 7: the root whose step-6 pose has the least reprojection error.
    _, proj = _project(R0, t0, P[:, None])
    r = proj - m[:, None]
    cost = np.einsum("bkni,bkni->bk", r, r)
    cost = np.where(valid & np.isfinite(cost), cost, np.inf)
    best = np.argmin(cost, axis=1)
    R0, t0 = R0[b1, best], t0[b1, best]

    # Step 8 (on the selected pose): normalisation: the points on their observed rays
    # at the step-6 depths, then least-squares rigid alignment (Umeyama) of the object
    # points onto them.
    Z = np.einsum("bj,bnj->bn", R0[:, 2, :], P) + t0[:, 2:3]  # (B, n)
    mu_p = P.mean(axis=1)
    R, t = _align(P - mu_p[:, None, :], mu_p, Z[..., None] * mh)
    _, proj = _project(R, t, P)
    r = proj - m
    cost = np.where(np.isfinite(cost[b1, best]), np.einsum("bni,bni->b", r, r), np.inf)
    cost = np.where(np.isfinite(cost), cost, np.inf)
    # Step 9 (optional): refinement of the selected pose.
    if refine and iterations > 0:
        sel = np.flatnonzero(np.isfinite(cost))
        if sel.size == B:
            R, t, cost = _refine(R, t, P, m, iterations)
        elif sel.size:
            R[sel], t[sel], cost[sel] = _refine(R[sel], t[sel], P[sel], m[sel], iterations)
    status[~np.isfinite(cost)] = PnPStatus.NO_SOLUTION
    Xf, _ = _project(R, t, P)
    behind = ~(Xf[..., 2] > 0.0).all(axis=-1)
    status[(status == PnPStatus.OK) & behind] = PnPStatus.BEHIND_CAMERA
    return R, t, cost, status


def _check_shapes(P: np.ndarray, m: np.ndarray, batched: bool) -> None:
    nd = 3 if batched else 2
    lead = "(B, n, " if batched else "(n, "
    if P.ndim != nd or P.shape[-1] != 3:
        raise PoseError(f"points_object must have shape {lead}3), got {P.shape}")
    if m.ndim != nd or m.shape[-1] != 2:
        raise PoseError(f"points_normalized must have shape {lead}2), got {m.shape}")
    if P.shape[:-1] != m.shape[:-1]:
        raise PoseError(
            f"points_object {P.shape} and points_normalized {m.shape} do not correspond "
            "(different number of problems or points)"
        )


def _spread_ratio(C: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Second-to-first principal spread of point sets from their scatter ``C (B, d, d)``.

    Returns ``(ratio, trace)``: ``ratio = sqrt(e_2) / tr C`` with ``e_2`` the sum of the
    2 × 2 principal minors (``λ1 λ2 + λ1 λ3 + λ2 λ3``); it equals ``s2 / s1`` (singular
    values of the centred points) to first order when ``s2 << s1``, is 0 for collinear
    points and at most 1/sqrt(2) (d = 2) or 1/sqrt(3) (d = 3).
    """
    tr = np.trace(C, axis1=1, axis2=2)
    e2 = 0.5 * (tr * tr - np.einsum("bij,bij->b", C, C))
    return np.sqrt(np.maximum(e2, 0.0)) / np.where(tr > 0.0, tr, 1.0), tr


def _degenerate(P: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(B,)`` bools: object points / image points coincident or (near-)collinear."""
    n = P.shape[1]
    mu = P.mean(axis=1, keepdims=True)
    Pc = P - mu
    ratio, tr = _spread_ratio(np.swapaxes(Pc, 1, 2) @ Pc)
    size = np.maximum(np.abs(mu).max(axis=(1, 2)), 1.0)
    obj = (ratio <= DEGENERACY_RTOL) | (tr <= n * (COINCIDENT_RTOL * size) ** 2)
    mc = m - m.mean(axis=1, keepdims=True)
    ratio, tr = _spread_ratio(np.swapaxes(mc, 1, 2) @ mc)
    img = (ratio <= DEGENERACY_RTOL) | (tr <= n * COINCIDENT_RTOL**2)
    return obj, img


def _run(
    P: np.ndarray, m: np.ndarray, refine: bool, iterations: int, finite_checked: bool = False
) -> RPnPBatchResult:
    B, n = P.shape[:2]
    R = np.full((B, 3, 3), np.nan)
    t = np.full((B, 3), np.nan)
    rms = np.full(B, np.nan)
    status = np.zeros(B, dtype=np.int8)
    if n < 4:
        status[:] = PnPStatus.TOO_FEW_POINTS
        return RPnPBatchResult(R, t, rms, status)
    if B == 0:
        return RPnPBatchResult(R, t, rms, status)
    idx = None
    if not finite_checked:
        finite = np.isfinite(P).all(axis=(1, 2)) & np.isfinite(m).all(axis=(1, 2))
        if not finite.all():
            status[~finite] = PnPStatus.NON_FINITE
            idx = np.flatnonzero(finite)
            P, m = P[idx], m[idx]
    with np.errstate(all="ignore"):
        deg_obj, deg_img = _degenerate(P, m)
        deg_img &= ~deg_obj
        if deg_obj.any() or deg_img.any():
            if idx is None:
                idx = np.arange(B)
            status[idx[deg_obj]] = PnPStatus.DEGENERATE_OBJECT
            status[idx[deg_img]] = PnPStatus.DEGENERATE_IMAGE
            keep = ~(deg_obj | deg_img)
            idx, P, m = idx[keep], P[keep], m[keep]
        if idx is not None and idx.size == 0:
            return RPnPBatchResult(R, t, rms, status)
        Rv, tv, cost, st = _solve_valid(P, m, refine, iterations)
    ok = st == PnPStatus.OK
    if idx is None:
        status[:] = st
        R[ok], t[ok] = Rv[ok], tv[ok]
        rms[ok] = np.sqrt(cost[ok] / n)
    else:
        status[idx] = st
        R[idx[ok]], t[idx[ok]] = Rv[ok], tv[ok]
        rms[idx[ok]] = np.sqrt(cost[ok] / n)
    return RPnPBatchResult(R, t, rms, status)


def rpnp_batch(
    points_object: np.ndarray,
    points_normalized: np.ndarray,
    *,
    refine: bool = True,
    refine_iterations: int = REFINE_ITERATIONS,
) -> RPnPBatchResult:
    """Solve ``B`` PnP problems of ``n`` points each with RPnP, vectorised over ``B``.

    Args:
        points_object: ``(B, n, 3)`` object points (mm).
        points_normalized: ``(B, n, 2)`` normalised image coordinates of the same points.
        refine: run the Gauss-Newton refinement (step 9, beyond the paper).
        refine_iterations: its maximum number of iterations.

    Returns:
        :class:`RPnPBatchResult`; problems that fail get their :class:`PnPStatus` and
        NaN pose, never a silently wrong one.

    Raises:
        PoseError: arrays of the wrong number of dimensions or mismatched shapes.
    """
    P = np.asarray(points_object, dtype=float)
    m = np.asarray(points_normalized, dtype=float)
    _check_shapes(P, m, batched=True)
    return _run(P, m, refine, refine_iterations)


_STATUS_MESSAGES = {
    PnPStatus.DEGENERATE_OBJECT: (
        "points_object are coincident or (near-)collinear; the rotation about their line "
        "is undetermined"
    ),
    PnPStatus.DEGENERATE_IMAGE: (
        "points_normalized are coincident or (near-)collinear; the pose is undetermined"
    ),
    PnPStatus.BEHIND_CAMERA: (
        "the best pose puts points at or behind the camera (z <= 0); the "
        "correspondences between points_object and points_normalized are inconsistent"
    ),
    PnPStatus.NO_SOLUTION: (
        "RPnP found no valid solution (no real minimum of its cost function); the "
        "correspondences between points_object and points_normalized are inconsistent"
    ),
}


def rpnp(
    points_object: np.ndarray,
    points_normalized: np.ndarray,
    *,
    refine: bool = True,
    refine_iterations: int = REFINE_ITERATIONS,
) -> tuple[np.ndarray, np.ndarray]:
    """Camera pose from ``n >= 4`` 3D-2D correspondences by RPnP (Li, Xu & Xie 2012).

    Args:
        points_object: ``(n, 3)`` object points (mm).
        points_normalized: ``(n, 2)`` normalised image coordinates (focal length 1,
            principal point 0) of the same points, in the same order.
        refine: run the Gauss-Newton refinement (beyond the paper; see the module doc).
        refine_iterations: its maximum number of iterations.

    Returns:
        ``(R (3, 3), t (3,))`` with ``p_camera = R @ p_object + t`` (t in mm).

    Raises:
        PoseError: wrong shapes, ``n < 4``, non-finite values, degenerate object or
            image points, or no valid pose in front of the camera; the message names the
            argument and the problem.
    """
    P = np.asarray(points_object, dtype=float)
    m = np.asarray(points_normalized, dtype=float)
    _check_shapes(P, m, batched=False)
    n = P.shape[0]
    if n < 4:
        raise PoseError(f"points_normalized has {n} points; RPnP needs n >= 4")
    for name, arr in (("points_object", P), ("points_normalized", m)):
        if not np.isfinite(arr).all():
            bad = int(np.flatnonzero(~np.isfinite(arr).all(axis=-1))[0])
            raise PoseError(f"{name} contains non-finite values (NaN or inf) at point index {bad}")
    if n <= _rpnp_scalar.SCALAR_MAX_POINTS:
        # Scalar fast path (same algorithm, Python floats); see _rpnp_scalar.
        deg_obj, deg_img = _rpnp_scalar.degenerate(
            P.tolist(), m.tolist(), DEGENERACY_RTOL, COINCIDENT_RTOL
        )
        if deg_obj:
            st = PnPStatus.DEGENERATE_OBJECT
        elif deg_img:
            st = PnPStatus.DEGENERATE_IMAGE
        else:
            try:
                R, t, _, code = _rpnp_scalar.solve(P, m, refine, refine_iterations)
                st = PnPStatus(code)
            except (ZeroDivisionError, ValueError, OverflowError, np.linalg.LinAlgError):
                # An exactly zero depth or length, or overflow: the vectorised path has
                # NaN semantics and reports the status.
                res = _run(P[None], m[None], refine, refine_iterations, finite_checked=True)
                st = PnPStatus(int(res.status[0]))
                R, t = res.R[0], res.t[0]
    else:
        res = _run(P[None], m[None], refine, refine_iterations, finite_checked=True)
        st = PnPStatus(int(res.status[0]))
        R, t = res.R[0], res.t[0]
    if st != PnPStatus.OK:
        raise PoseError(f"rpnp: {_STATUS_MESSAGES.get(st, st.name)}")
    return R, t


def refine_poses(
    R: np.ndarray, t: np.ndarray, P: np.ndarray, m: np.ndarray, iterations: int = 10
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton refinement of given poses on the reprojection error (RPnP's step 9).

    Args:
        R: ``(M, 3, 3)``, t: ``(M, 3)`` initial poses (``p_cam = R p + t``).
        P: ``(M, n, 3)`` object points; m: ``(M, n, 2)`` normalised image points.
        iterations: at most this many steps (0: just evaluate the error).

    Returns:
        refined ``R``, ``t`` and the final ``E = Σ_j |π(R P_j + t) - m_j|²`` ``(M,)``
        (normalised units; ``inf`` where a point is behind the camera).
    """
    R = np.asarray(R, dtype=float)
    t = np.asarray(t, dtype=float)
    P = np.asarray(P, dtype=float)
    m = np.asarray(m, dtype=float)
    X, proj = _project(R, t, P)
    if not (X[..., 2] > 0.0).all():
        bad = ~(X[..., 2] > 0.0).all(axis=-1)
        r = proj - m
        cost = np.where(bad, np.inf, np.einsum("mni,mni->m", r, r))
        return R.copy(), t.copy(), cost
    if iterations <= 0:
        r = proj - m
        return R.copy(), t.copy(), np.einsum("mni,mni->m", r, r)
    return _refine(R, t, P, m, iterations)


def rotations_from_vectors(w: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(M, 3, 3)`` of rotation vectors ``w (M, 3)`` (axis times angle,
    rad; Rodrigues' formula with a series near 0)."""
    return _rodrigues(np.asarray(w, dtype=float).reshape(-1, 3))
