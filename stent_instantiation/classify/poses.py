"""Final segment poses of a classification: RPnP or a warm Gauss-Newton step per segment.

The last step of :func:`stent_instantiation.classify.classify_markers`: once every segment's
markers are chosen, each segment is posed from its assigned markers.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.pose import PnPStatus, rpnp, rpnp_batch

if TYPE_CHECKING:
    from stent_instantiation.classify.classifier import _Frame, _Verified


def _project_q(R: np.ndarray, t: np.ndarray, P: np.ndarray, fx: float) -> tuple[np.ndarray, ...]:
    """Image points ``q (..., m, 2)`` (fx-pixels) and depths ``(..., m)`` of ``P (..., m, 3)``
    under poses ``R (..., 3, 3)``, ``t (..., 3)``."""
    X = P @ np.swapaxes(R, -1, -2) + t[..., None, :]
    z = X[..., 2]
    safe = np.where(z > 1e-9, z, 1e-9)
    return fx * X[..., :2] / safe[..., None], z


def _rodrigues(w: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(B, 3, 3)`` of rotation vectors ``w (B, 3)``."""
    th2 = np.einsum("bi,bi->b", w, w)
    th = np.sqrt(th2)
    small = th < 1e-6
    safe = np.where(small, 1.0, th)
    a = np.where(small, 1.0 - th2 / 6.0, np.sin(safe) / safe)
    bb = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
    K = np.zeros((w.shape[0], 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -w[:, 2], w[:, 1], -w[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = w[:, 2], -w[:, 1], w[:, 0]
    return np.eye(3) + a[:, None, None] * K + bb[:, None, None] * (K @ K)


def _gauss_newton(
    R: np.ndarray,
    t: np.ndarray,
    P: np.ndarray,
    q: np.ndarray,
    mask: np.ndarray,
    fx: float,
    iterations: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Refine poses ``(B, 3, 3), (B, 3)`` on the perspective reprojection error.

    Levenberg-Marquardt steps (fixed damping 1e-6) on ``Σ |fx X_xy / X_z - q|²`` over the
    assigned markers (``mask (B, m)``), rotation updated as ``exp([ω]x) R``; a step that
    does not lower a problem's error is not taken.
    """
    R, t = R.copy(), t.copy()
    w = mask.astype(float)

    def cost_of(Rc: np.ndarray, tc: np.ndarray) -> tuple[np.ndarray, ...]:
        Y = P @ np.swapaxes(Rc, -1, -2)
        X = Y + tc[:, None, :]
        Z = X[..., 2]
        okz = (Z > 1e-6).all(-1)
        iz = 1.0 / np.where(Z > 1e-6, Z, 1e-6)
        uv = X[..., :2] * iz[..., None]
        r = (fx * uv - q) * w[..., None]
        return np.einsum("bmi,bmi->b", r, r), r, Y, iz, uv, okz

    cost, r, Y, iz, uv, _ = cost_of(R, t)
    for _ in range(iterations):
        u, v = uv[..., 0], uv[..., 1]
        Yx, Yy, Yz = Y[..., 0], Y[..., 1], Y[..., 2]
        f = fx * iz * w
        J = np.empty((*iz.shape, 2, 6))
        J[..., 0, 0] = -u * Yy
        J[..., 0, 1] = Yz + u * Yx
        J[..., 0, 2] = -Yy
        J[..., 0, 3] = 1.0
        J[..., 0, 4] = 0.0
        J[..., 0, 5] = -u
        J[..., 1, 0] = -Yz - v * Yy
        J[..., 1, 1] = v * Yx
        J[..., 1, 2] = Yx
        J[..., 1, 3] = 0.0
        J[..., 1, 4] = 1.0
        J[..., 1, 5] = -v
        J *= f[..., None, None]
        J = J.reshape(J.shape[0], -1, 6)
        rr = r.reshape(r.shape[0], -1)
        H = np.swapaxes(J, 1, 2) @ J
        g = np.einsum("bki,bk->bi", J, rr)
        H[:, range(6), range(6)] *= 1.0 + 1e-6
        H[:, range(6), range(6)] += 1e-12
        delta = -np.linalg.solve(H, g[..., None])[..., 0]
        Rn = _rodrigues(delta[:, :3]) @ R
        tn = t + delta[:, 3:]
        cn, rn, Yn, izn, uvn, okz = cost_of(Rn, tn)
        better = (cn < cost) & okz
        if not better.any():
            break
        R = np.where(better[:, None, None], Rn, R)
        t = np.where(better[:, None], tn, t)
        cost = np.where(better, cn, cost)
        r = np.where(better[:, None, None], rn, r)
        Y = np.where(better[:, None, None], Yn, Y)
        iz = np.where(better[:, None], izn, iz)
        uv = np.where(better[:, None, None], uvn, uv)
    return R, t


def _solve_poses(
    frame: _Frame,
    ver: dict[int, _Verified],
    solver: str,
) -> dict[int, tuple[np.ndarray, np.ndarray, float, str]]:
    """Final pose, RMS (px) and failure reason per verified segment."""
    model = frame.model
    out: dict[int, tuple[np.ndarray, np.ndarray, float, str]] = {}
    items = [(i, v) for i, v in ver.items() if (v.det >= 0).sum() >= 4]
    if not items:
        return out
    idx = np.array([i for i, _ in items])
    det = np.stack([v.det for _, v in items])
    mask = det >= 0
    P = model.P[idx]
    qd = frame.q[np.maximum(det, 0)]
    if solver == "gauss_newton":
        R0 = np.stack([v.R for _, v in items])
        t0 = np.stack([v.t for _, v in items])
        R, t = _gauss_newton(R0, t0, P, qd, mask, frame.fx, frame.cfg.gauss_newton_iterations)
        ok = np.ones(len(items), bool)
    else:
        R = np.full((len(items), 3, 3), np.nan)
        t = np.full((len(items), 3), np.nan)
        ok = np.zeros(len(items), bool)
        xn = qd / frame.fx
        counts = mask.sum(-1)
        for cnt in np.unique(counts):
            rows = np.flatnonzero(counts == cnt)
            if len(rows) == 1 and cnt <= 12:
                r = rows[0]
                try:
                    Rr, tr = rpnp(P[r][mask[r]], xn[r][mask[r]])
                except StentInstantiationError:
                    continue
                R[r], t[r], ok[r] = Rr, tr, True
                continue
            Pb = np.stack([P[r][mask[r]] for r in rows])
            xb = np.stack([xn[r][mask[r]] for r in rows])
            res = rpnp_batch(Pb, xb, refine=True)
            good = res.status == PnPStatus.OK
            R[rows[good]], t[rows[good]] = res.R[good], res.t[good]
            ok[rows] = good
    qp, z = _project_q(R, t, P, frame.fx)
    d = (qp - qd) * mask[..., None]
    d[..., 1] /= frame.v_scale  # back to pixels (q's v axis is scaled by fx / fy)
    rms = np.sqrt(np.einsum("bmi,bmi->b", d, d) / np.maximum(mask.sum(-1), 1))
    for k, (i, _) in enumerate(items):
        if not ok[k] or not np.isfinite(rms[k]) or not (z[k][mask[k]] > 0).all():
            out[i] = (np.full((3, 3), np.nan), np.full(3, np.nan), float("nan"), "no pose")
        else:
            out[i] = (R[k], t[k], float(rms[k]), "")
    return out
