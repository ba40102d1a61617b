"""The weak-perspective (scaled orthographic) fit of a segment's pattern to detections.

Every hypothesis the classifier scores -- a seed, a matched neighbour, a pooled
candidate -- is fitted here: the least-squares affine camera (one product with the
pattern's pseudo-inverse table), its nearest scaled orthographic camera (polar
decomposition), then Gauss-Newton steps on the scaled orthographic residual. Batched
over any leading shape.

This is a fit of the *affine* camera model (4 unknowns: rotation and scale; no depth,
no perspective division), used to rank thousands of hypotheses cheaply. It is not a
pose refinement: every perspective pose is refined by the package's one
Gauss-Newton / Levenberg-Marquardt, :func:`stent_instantiation.pose.refine.refine_poses`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stent_instantiation.pose import so3


@dataclass
class _Fit:
    """Weak-perspective fits (arrays share the leading batch shape ``...``).

    Attributes:
        R: ``(..., 3, 3)`` rotation, segment frame -> X-ray source frame.
        t: ``(..., 3)`` translation (mm), at depth ``fx / scale``.
        scale: ``(...,)`` image scale, fx-pixels per mm.
        centre: ``(..., 2)`` image of the segment origin (fx-pixels).
        res2: ``(..., m)`` squared residuals (fx-pixels²), 0 where unassigned.
        ok: ``(...,)`` bool, the affine camera was not degenerate.
    """

    R: np.ndarray
    t: np.ndarray
    scale: np.ndarray
    centre: np.ndarray
    res2: np.ndarray
    ok: np.ndarray


#: The array fields of :class:`_Fit`, in constructor order (to concatenate fits).
_FIT_FIELDS = ("R", "t", "scale", "centre", "res2", "ok")


def _wp_fit(
    q: np.ndarray,
    mask: np.ndarray,
    W: np.ndarray,
    P: np.ndarray,
    fx: float,
    iterations: int = 2,
) -> _Fit:
    """Weak-perspective (scaled orthographic) fit of segments to assigned detections.

    The affine camera ``q = A P + b`` is the least-squares fit (``W`` is the
    pseudo-inverse of ``[P 1]`` over the assigned rows, zero columns elsewhere); its
    nearest scaled orthographic camera is ``s (A A^T)^{-1/2} A`` (polar decomposition),
    ``s`` the mean singular value of ``A``. The translation puts the assigned markers'
    centroid on the detections' centroid; depth ``fx / s``.

    Args:
        q: ``(..., m, 2)`` detection coordinates per marker type (fx-pixels); rows of
            unassigned types are ignored.
        mask: ``(..., m)`` bool, assigned types (at least 4).
        W: ``(..., 4, m)`` pseudo-inverse tables for the pattern of ``mask``.
        P: ``(..., m, 3)`` model marker positions (mm), segment frame.
        fx: focal length (px).
        iterations: Gauss-Newton steps after the polar decomposition.

    Returns:
        The fits, batch shape ``...``.
    """
    maskf = mask.astype(float)
    qm = q * maskf[..., None]
    G = W @ qm  # (..., 4, 2)
    R, scale, ok = _polar_camera(G[..., :3, 0], G[..., :3, 1])
    cnt = np.maximum(maskf.sum(-1), 1.0)
    Pbar = np.einsum("...m,...mj->...j", maskf, P) / cnt[..., None]
    qbar = qm.sum(-2) / cnt[..., None]
    Pc = (P - Pbar[..., None, :]) * maskf[..., None]  # centred assigned model points
    qc = (q - qbar[..., None, :]) * maskf[..., None]
    # Gauss-Newton on the scaled orthographic model q_c = s R2 P_c (the translation is
    # the centroid's): the polar decomposition of the affine camera is not its
    # least-squares fit, and is poor when the assigned points are nearly coplanar
    # (4 markers).
    # A fit the step cannot improve (its affine camera degenerate, fewer than 3 assigned
    # markers: its normal equations may be singular) may be left as it is; every caller
    # discards fits that are not ``ok`` or have fewer than 4 markers.
    steppable = ok & (cnt >= 3)
    for _ in range(iterations):
        R, scale = _scaled_orthographic_step(R, scale, Pc, qc, maskf, steppable)
    R2 = R[..., :2, :]
    PR = P @ np.swapaxes(R2, -1, -2)  # (..., m, 2)
    centre = qbar - scale[..., None] * np.einsum("...ij,...j->...i", R2, Pbar)
    pred = scale[..., None, None] * PR + centre[..., None, :]
    d = q - pred
    res2 = np.einsum("...i,...i->...", d, d) * maskf
    Z = fx / scale
    cbar = np.concatenate([qbar / scale[..., None], Z[..., None]], axis=-1)
    t = cbar - np.einsum("...ij,...j->...i", R, Pbar)
    return _Fit(R, t, scale, centre, res2, ok)


def _polar_camera(a1: np.ndarray, a2: np.ndarray) -> tuple[np.ndarray, ...]:
    """Nearest scaled orthographic camera of the affine camera rows ``a1, a2 (..., 3)``.

    Returns:
        ``R (..., 3, 3)`` (rows: the orthonormalised ``a1``, ``a2`` and their cross
        product), ``scale (...,)`` (mean singular value) and ``ok (...,)`` (the rows
        are neither zero nor nearly parallel).
    """
    s11 = np.einsum("...i,...i->...", a1, a1)
    s22 = np.einsum("...i,...i->...", a2, a2)
    s12 = np.einsum("...i,...i->...", a1, a2)
    tr = s11 + s22
    det = s11 * s22 - s12 * s12
    ok = (tr > 1e-12) & (det > 1e-6 * tr * tr)
    sq = np.sqrt(np.where(ok, det, 1.0))
    k = np.sqrt(np.where(ok, tr, 1.0) + 2.0 * sq)
    inv = 1.0 / (k * sq)
    r1 = ((s22 + sq) * inv)[..., None] * a1 - (s12 * inv)[..., None] * a2
    r2 = ((s11 + sq) * inv)[..., None] * a2 - (s12 * inv)[..., None] * a1
    r3 = np.cross(r1, r2)
    R = np.stack([r1, r2, r3], axis=-2)
    return R, 0.5 * k, ok


def _scaled_orthographic_step(
    R: np.ndarray,
    scale: np.ndarray,
    Pc: np.ndarray,
    qc: np.ndarray,
    maskf: np.ndarray,
    steppable: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """One Gauss-Newton step on the residual ``s (R P_c)_xy - q_c``.

    Parameters: the rotation (left-multiplied exponential) and the log scale (step
    clipped to ±0.5). The batch never raises :class:`numpy.linalg.LinAlgError`: when
    some fit's normal equations are numerically singular (rank below 4 after the 1e-9
    ridge), the fits outside ``steppable`` and the singular ones take no step
    (:func:`_solve_steps`). Every other fit's step is the one it would get alone (each
    system is solved on its own).

    Args:
        R: ``(..., 3, 3)`` current rotations.
        scale: ``(...,)`` current image scales (fx-pixels per mm).
        Pc: ``(..., m, 3)`` centred model points, zero where unassigned (mm).
        qc: ``(..., m, 2)`` centred detections, zero where unassigned (fx-pixels).
        maskf: ``(..., m)`` 1.0 where assigned, else 0.0.
        steppable: ``(...,)`` bool, the fits to step (None: all).

    Returns:
        The updated ``R`` and ``scale``.
    """
    Y = Pc @ np.swapaxes(R, -1, -2)  # (..., m, 3) rotated points
    r = scale[..., None, None] * Y[..., :2] - qc  # (..., m, 2)
    # d(s Y_xy)/d omega = s * rows 0, 1 of -[Y]x ; d/d log s = s Y_xy.
    J = np.zeros((*Y.shape[:-1], 2, 4))
    J[..., 0, 1] = scale[..., None] * Y[..., 2]
    J[..., 0, 2] = -scale[..., None] * Y[..., 1]
    J[..., 1, 0] = -scale[..., None] * Y[..., 2]
    J[..., 1, 2] = scale[..., None] * Y[..., 0]
    J[..., 0, 3] = scale[..., None] * Y[..., 0]
    J[..., 1, 3] = scale[..., None] * Y[..., 1]
    J = J * maskf[..., None, None]
    Jf = J.reshape(*J.shape[:-3], -1, 4)
    rf = r.reshape(*r.shape[:-2], -1)
    H = np.swapaxes(Jf, -1, -2) @ Jf
    g = np.einsum("...ki,...k->...i", Jf, rf)
    H = H + 1e-9 * np.eye(4)
    delta = _solve_steps(H, g, steppable)
    # Below 1e-9 rad so3.exp's series is exactly 1 and 1/2 in float64 (the former cut-off).
    R = so3.exp(delta[..., :3], 1e-9) @ R
    scale = scale * np.exp(np.clip(delta[..., 3], -0.5, 0.5))
    return R, scale


def _solve_steps(H: np.ndarray, g: np.ndarray, steppable: np.ndarray | None) -> np.ndarray:
    """``-H^{-1} g`` per fit (``H (..., 4, 4)``, ``g (..., 4)``); 0 where it cannot be taken.

    One batched solve. Only if LAPACK finds a singular pivot: the fits outside
    ``steppable`` (and those with a non-finite system) get the identity system, a zero
    step, and the batch is solved again; should that fail too, the fits are solved one
    by one and the singular ones keep a zero step.
    """
    try:
        return -np.linalg.solve(H, g[..., None])[..., 0]
    except np.linalg.LinAlgError:
        pass
    keep = np.isfinite(H).all(axis=(-2, -1)) & np.isfinite(g).all(axis=-1)
    if steppable is not None:
        keep &= np.asarray(steppable, dtype=bool)
    H = np.where(keep[..., None, None], H, np.eye(4))
    g = np.where(keep[..., None], g, 0.0)
    try:
        return -np.linalg.solve(H, g[..., None])[..., 0]
    except np.linalg.LinAlgError:
        pass
    Hf, gf = H.reshape(-1, 4, 4), g.reshape(-1, 4)
    out = np.zeros_like(gf)
    for k in range(len(Hf)):
        try:
            out[k] = -np.linalg.solve(Hf[k], gf[k])
        except np.linalg.LinAlgError:
            out[k] = 0.0
    return out.reshape(g.shape)
