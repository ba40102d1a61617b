"""RPnP (Li, Xu & Xie 2012): single, batched and per-list Perspective-n-Point solvers.

The method of "A Robust O(n) Solution to the Perspective-n-Point Problem", IEEE TPAMI
34(7), 2012; the solvers are vectorised over problems.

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
   in the five unknowns (its 5 × 5 system N w = g, the translation block eliminated exactly;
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
   :mod:`~stent_instantiation.pose.rigid_align`, reflection excluded; the batched path
   takes the rotation as the polar factor of the cross-covariance by Newton's
   iteration where that is well conditioned, the same ``U V^T`` without a LAPACK call
   per problem). This is RPnP's output (``refine=False``).
9. **Refinement (beyond the paper; on by default, ``refine=False`` turns it off).** A few
   damped Gauss-Newton (Levenberg-Marquardt with fixed damping 1e-6) steps minimising
   the same reprojection error over the six pose parameters, rotation as a
   left-multiplied exponential map, from the step-8 pose: the package's one pose
   refinement, :func:`~stent_instantiation.pose.refine.refine_poses` with its default
   :class:`~stent_instantiation.pose.refine.LMOptions`. RPnP's
   closed form is exact on noise-free data (about 1e-12° here) but with noise it
   minimises algebraic residuals, not the image error: its median errors are 1-25 %
   above those of the maximum-likelihood pose this step converges to, and it has rare
   gross failures that the refinement removes (1 in 1000 generic n = 6 problems at
   1 px; docs/pose.md has the numbers). That failure is why the step is on by default.

Implementation notes: the pair search of step 2 tests all pairs (O(n²) distances,
deterministic; negligible for the n <= 20 of marker sets). Steps 1-8 are written twice:
vectorised over problems (:mod:`~stent_instantiation.pose.rpnp_batched`, the path of
:func:`rpnp_batch`) and on Python floats (:mod:`~stent_instantiation.pose.rpnp_scalar`),
which ``rpnp`` runs for ``n <= SCALAR_MAX_POINTS`` (12), several times faster than NumPy
for one small problem; step 9 is :func:`~stent_instantiation.pose.refine.refine_poses`
on the batched path and its float twin :func:`~stent_instantiation.pose.refine.refine_one`
on the scalar one (same steps and stopping, about four times faster for one problem;
the batched refinement where that declines a problem). The batched path hands step 8's
projections to the refinement (:func:`~stent_instantiation.pose.refine.refine_evaluated`,
which would otherwise recompute them) and takes the behind-camera test from step 8's
depths (a refinement step is taken only if every point stays in front, so only a pose
behind the camera before it is projected again). :func:`rpnp_each` solves a list
of problems of varying ``n`` the fastest way (the scalar path for a lone problem, one
batch per ``n`` otherwise). The tests check that the paths agree.

Failure handling: :func:`rpnp` raises :class:`~stent_instantiation.errors.PoseError`
naming the argument and the problem; :func:`rpnp_batch` and :func:`rpnp_each` return a
per-problem :class:`PnPStatus` and NaN ``R, t`` for every problem that is not ``OK``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from stent_instantiation.errors import PoseError
from stent_instantiation.pose import rpnp_batched as _rpnp_batched
from stent_instantiation.pose import rpnp_scalar as _rpnp_scalar
from stent_instantiation.pose.refine import (
    LMOptions,
    project,
    refine_evaluated,
    refine_one,
    refine_poses,
)
from stent_instantiation.pose.solver_status import PnPStatus

__all__ = [
    "DEGENERACY_RTOL",
    "SCALAR_MAX_POINTS",
    "PnPStatus",
    "RPnPBatchResult",
    "rpnp",
    "rpnp_batch",
    "rpnp_each",
]

#: A point set (object or image) whose second largest principal spread is below this
#: fraction of its largest one is (near-)collinear; its pose is undetermined.
DEGENERACY_RTOL = 1e-4
#: Object points whose spread is below this fraction of their distance from the origin
#: (or 1 unit, whichever is larger) are coincident.
COINCIDENT_RTOL = 1e-12
#: Default maximum number of Gauss-Newton steps of the refinement (step 9).
REFINE_ITERATIONS = 5
#: Largest ``n`` for which :func:`rpnp` runs steps 1-8 on Python floats.
SCALAR_MAX_POINTS = _rpnp_scalar.SCALAR_MAX_POINTS
#: Step 9: the refinement's options (those of :class:`LMOptions`, damping 1e-6, stop
#: on a predicted decrease below ``1e-8 E + n 1e-30``).
_REFINE = LMOptions(iterations=REFINE_ITERATIONS)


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


def _refine_options(iterations: int) -> LMOptions:
    """Step 9's options with at most ``iterations`` steps."""
    return _REFINE if iterations == REFINE_ITERATIONS else replace(_REFINE, iterations=iterations)


def _refined(
    R: np.ndarray,
    t: np.ndarray,
    P: np.ndarray,
    m: np.ndarray,
    X: np.ndarray,
    proj: np.ndarray,
    cost: np.ndarray,
    iterations: int,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Step 9 on the problems with a finite cost (the package's one refinement).

    ``X``, ``proj`` are step 8's camera points and projections (its start, already
    evaluated: :func:`~stent_instantiation.pose.refine.refine_evaluated`).
    """
    opts = _refine_options(iterations)
    sel = np.flatnonzero(np.isfinite(cost))
    if sel.size == len(cost):
        res = refine_evaluated(R, t, P, m, X, proj, cost, options=opts)
        return res.R, res.t, res.cost
    if sel.size:
        res = refine_evaluated(R[sel], t[sel], P[sel], m[sel], X[sel], proj[sel], cost[sel], opts)
        R[sel], t[sel], cost[sel] = res.R, res.t, res.cost
    return R, t, cost


def _solve_valid(
    P: np.ndarray, m: np.ndarray, refine: bool, iterations: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """RPnP (steps 1-9 of the module docstring) on ``B`` finite, non-degenerate problems.

    Args:
        P: ``(B, n, 3)`` object points.
        m: ``(B, n, 2)`` normalised image points.
        refine: run step 9.
        iterations: its maximum number of iterations.

    Returns:
        ``R (B, 3, 3)``, ``t (B, 3)``, cost ``(B,)`` (sum of squared reprojection
        distances, inf where no pose) and status ``(B,)`` (OK, BEHIND_CAMERA or
        NO_SOLUTION).
    """
    B = len(P)
    status = np.zeros(B, dtype=np.int8)
    closed = _rpnp_batched.solve(P, m)
    if closed is None:
        status[:] = PnPStatus.NO_SOLUTION
        return np.full((B, 3, 3), np.nan), np.full((B, 3), np.nan), np.full(B, np.inf), status
    P, m, R, t, X, proj, cost = closed
    finite = np.isfinite(cost)
    status[~finite] = PnPStatus.NO_SOLUTION
    behind = ~(X[..., 2] > 0.0).all(axis=-1)  # at step 8's pose
    if refine and iterations > 0:
        R, t, cost = _refined(R, t, P, m, X, proj, cost, iterations)
        # The refinement takes a step only if it keeps every point in front (z > 0): a
        # pose in front stays so; one behind may have come out in front.
        rows = np.flatnonzero(behind & finite)
        if rows.size:
            Xf, _ = project(R[rows], t[rows], P[rows])
            behind[rows] = ~(Xf[..., 2] > 0.0).all(axis=-1)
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
    if not finite_checked and not (np.isfinite(P).all() and np.isfinite(m).all()):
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
    R, t, _, st = _solve_one(P, m, refine, refine_iterations)
    if st != PnPStatus.OK:
        raise PoseError(f"rpnp: {_STATUS_MESSAGES.get(st, st.name)}")
    return R, t


def _solve_one(
    P: np.ndarray, m: np.ndarray, refine: bool, iterations: int
) -> tuple[np.ndarray, np.ndarray, float, PnPStatus]:
    """One finite problem of ``n >= 4`` points: ``R, t``, cost and status.

    Steps 1-8 run on Python floats for ``n <= SCALAR_MAX_POINTS`` (the vectorised path
    above that, or where the scalar one meets an exactly zero depth or length, or an
    overflow: it has NaN semantics and reports the status); step 9 then runs on floats
    too (:func:`refine_one`), or batched where that returns None.
    """
    if P.shape[0] > SCALAR_MAX_POINTS:
        return _solve_one_batched(P, m, refine, iterations)
    deg_obj, deg_img = _rpnp_scalar.degenerate(
        P.tolist(), m.tolist(), DEGENERACY_RTOL, COINCIDENT_RTOL
    )
    if deg_obj or deg_img:
        st = PnPStatus.DEGENERATE_OBJECT if deg_obj else PnPStatus.DEGENERATE_IMAGE
        return np.full((3, 3), np.nan), np.full(3, np.nan), np.inf, st
    try:
        R, t, cost, st = _rpnp_scalar.solve(P, m)
    except (ZeroDivisionError, ValueError, OverflowError, np.linalg.LinAlgError):
        return _solve_one_batched(P, m, refine, iterations)
    if st == PnPStatus.NO_SOLUTION or not (refine and iterations > 0):
        return R, t, cost, st
    opts = _refine_options(iterations)
    one = refine_one(R, t, P, m, options=opts)
    if one is None:  # not positive definite or not finite: the batched refinement
        with np.errstate(all="ignore"):
            res = refine_poses(R[None], t[None], P[None], m[None], options=opts)
        one = res.R[0], res.t[0], float(res.cost[0])
    R, t, cost = one
    front = bool((P @ R[2] + t[2] > 0.0).all())
    st = PnPStatus.OK if front else PnPStatus.BEHIND_CAMERA
    return R, t, cost, st


def _solve_one_batched(
    P: np.ndarray, m: np.ndarray, refine: bool, iterations: int
) -> tuple[np.ndarray, np.ndarray, float, PnPStatus]:
    """:func:`_solve_one` by the vectorised path (a batch of one)."""
    res = _run(P[None], m[None], refine, iterations, finite_checked=True)
    st = PnPStatus(int(res.status[0]))
    n = P.shape[0]
    return res.R[0], res.t[0], float(res.reprojection_rms[0] ** 2 * n), st


def rpnp_each(
    points_object: Sequence[np.ndarray],
    points_normalized: Sequence[np.ndarray],
    *,
    refine: bool = True,
    refine_iterations: int = REFINE_ITERATIONS,
) -> RPnPBatchResult:
    """Solve ``B`` PnP problems of varying sizes, each the fastest way.

    Problems are grouped by their number of points ``n``: a group of several goes
    through :func:`rpnp_batch`; a lone problem with ``n <= SCALAR_MAX_POINTS`` through
    the scalar path of :func:`rpnp` (its results are those of :func:`rpnp`), a larger one
    through :func:`rpnp_batch`.

    Args:
        points_object: ``B`` arrays ``(n_b, 3)`` of object points (mm).
        points_normalized: ``B`` arrays ``(n_b, 2)`` of normalised image coordinates.
        refine: run the Gauss-Newton refinement (step 9).
        refine_iterations: its maximum number of iterations.

    Returns:
        :class:`RPnPBatchResult` in the order of the problems (status per problem, NaN
        pose where not OK).

    Raises:
        PoseError: a different number of object and image point sets, or arrays of the
            wrong shape.
    """
    Ps = [np.asarray(p, dtype=float) for p in points_object]
    ms = [np.asarray(q, dtype=float) for q in points_normalized]
    if len(Ps) != len(ms):
        raise PoseError(f"rpnp_each: {len(Ps)} object point sets but {len(ms)} image point sets")
    for P, m in zip(Ps, ms, strict=True):
        _check_shapes(P, m, batched=False)
    B = len(Ps)
    out = RPnPBatchResult(
        np.full((B, 3, 3), np.nan),
        np.full((B, 3), np.nan),
        np.full(B, np.nan),
        np.zeros(B, np.int8),
    )
    sizes = np.array([len(P) for P in Ps], dtype=int)
    for n in np.unique(sizes):
        rows = np.flatnonzero(sizes == n)
        if len(rows) == 1 and 4 <= n <= SCALAR_MAX_POINTS:
            r = rows[0]
            if np.isfinite(Ps[r]).all() and np.isfinite(ms[r]).all():
                R, t, cost, st = _solve_one(Ps[r], ms[r], refine, refine_iterations)
                out.status[r] = st
                if st == PnPStatus.OK:
                    out.R[r], out.t[r], out.reprojection_rms[r] = R, t, np.sqrt(cost / n)
                continue
        res = rpnp_batch(
            np.stack([Ps[r] for r in rows]),
            np.stack([ms[r] for r in rows]),
            refine=refine,
            refine_iterations=refine_iterations,
        )
        out.R[rows], out.t[rows] = res.R, res.t
        out.reprojection_rms[rows], out.status[rows] = res.reprojection_rms, res.status
    return out
