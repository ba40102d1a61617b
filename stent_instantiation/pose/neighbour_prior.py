"""Poses of segments with too few markers, checked against their neighbours.

Four markers determine a pose only weakly: with marker drift (0.5-1.5 mm on a 3-15 mm
radius) a four-point perspective problem often has a second pose that fits the centres
as well as -- or better than -- the true one, turned by 60-100 degrees. RPnP then returns
the wrong one with a small reprojection error, and the mesh around that segment is
destroyed. Five markers rarely have this alias; four often do.

Stent segments of one graft are joined by fabric, so a segment's pose is close to the
pose its neighbours predict. For every posed segment with at most ``max_markers``
markers and a well-posed neighbour (more markers), this step:

1. predicts its pose from the neighbours: rotation by slerp between the nearest
   well-posed segments below and above at its design height (one neighbour: that
   neighbour's rotation), centre on the line joining theirs (one neighbour: along its
   axis by the design spacing);
2. minimises ``sum |r_px|^2 / marker_sigma_px^2 + (angle(R, R_pred) /
   rotation_sigma_deg)^2 + |t - t_pred|^2 / position_sigma_mm^2`` (reprojection error of
   its own markers plus the neighbours' prior) from the prediction and from the RPnP
   pose (Levenberg-Marquardt, :func:`_minimise`; the rotation is ``exp(w) R_pred``);
3. keeps the lower of the two minima when it beats the RPnP pose's cost by more than
   ``min_improvement`` (small pulls toward the prediction are not worth a change: the
   step exists to catch aliases, not to smooth).

With exact centres the true pose has zero reprojection error and the prior decides only
between exact fits, so exact data keep their pose whenever the neighbours are right.

Why a hand-written minimiser (issue #17: this runs on every frame with a four-marker
segment). It was ``scipy.optimize.least_squares(method="lm")`` per start, with a
finite-difference Jacobian and ``scipy.spatial.transform`` rotations inside the
residuals: at six unknowns and a few markers the per-call and per-evaluation overheads
were nearly all of the cost. :func:`_minimise` runs Levenberg-Marquardt on every start of
every weak segment at once (numpy, batched), with the analytic Jacobian
(:func:`_linearise`: a marker moves by ``-[exp(w) R_pred p]x J_l(w) dw + dt``, ``J_l`` the
left Jacobian of SO(3); the prior's rows are constant) and
:mod:`stent_instantiation.pose.so3`'s rotations. Same cost, same parametrisation, same
starts and decision rule; it converges further than scipy's default tolerances did: on
recorded frames its minima lie within 1e-8 (rotation entries) and 1e-7 mm of the fully
converged optimum, scipy's within 1.2e-6 and 3.2e-6 mm (test/pose/test_neighbour_prior.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.pose import so3


class NeighbourPriorError(StentInstantiationError):
    """Bad input to :func:`check_weak_segments`."""


@dataclass(frozen=True)
class NeighbourPriorConfig:
    """Options of :func:`check_weak_segments`.

    Attributes:
        enabled: run the check.
        max_markers: segments with at most this many markers are checked.
        marker_sigma_px: marker centre error (px) in the cost (drift plus detection).
        rotation_sigma_deg: how far a segment's rotation may stray from its neighbours'
            prediction (deg), in the cost.
        position_sigma_mm: the same for its centre (mm).
        min_improvement: least cost decrease (units of the cost above) for a change.
        iterations: at most this many function evaluations per minimisation, times 10.
    """

    enabled: bool = True
    max_markers: int = 4
    marker_sigma_px: float = 2.0
    rotation_sigma_deg: float = 20.0
    position_sigma_mm: float = 5.0
    min_improvement: float = 4.0
    iterations: int = 10

    def __post_init__(self) -> None:
        for name in ("marker_sigma_px", "rotation_sigma_deg", "position_sigma_mm"):
            if not getattr(self, name) > 0:
                raise NeighbourPriorError(
                    f"NeighbourPriorConfig.{name} must be > 0, got {getattr(self, name)!r}"
                )


def _prediction(
    i: int, good: np.ndarray, R: np.ndarray, t: np.ndarray, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray] | None:
    below, above = good[good < i], good[good > i]
    if len(below) and len(above):
        j, k = below[-1], above[0]
        w = (z[i] - z[j]) / (z[k] - z[j])
        # slerp from R[j] (w = 0) to R[k] (w = 1): R[j] (R[j]^T R[k])^w
        Rp = R[j] @ so3.power(R[j].T @ R[k], float(w))
        return Rp, (1.0 - w) * t[j] + w * t[k]
    if len(below) or len(above):
        j = below[-1] if len(below) else above[0]
        return R[j].copy(), t[j] + R[j][:, 2] * (z[i] - z[j])
    return None


_EYE3 = np.eye(3)
_MIN_DEPTH_MM = 1e-6  # depths below this are clamped (a point behind the source)
_LAMBDA0 = 1e-3  # the first relative damping of the normal equations' diagonal
_LAMBDA_MAX = 1e12  # a step this damped that still raises the cost: at the minimum
_STEP_TOL = 1e-8  # converged: every step component below this times (1 + |x_i|) (rad, mm)
_COST_RTOL = 1e-15  # converged: an accepted step lowered the cost by at most this share


@dataclass(frozen=True)
class _Problems:
    """``B`` re-solves (one per start of a weak segment), padded to ``q`` markers.

    ``P (B, q, 3)`` seen markers (mm, segment frame), ``c (B, q)`` their residual
    factor (``focal / marker_sigma_px``, 0 for padding), ``m (B, q, 2)`` their normalised
    centres (0 for padding), ``Rp (B, 3, 3)``, ``tp (B, 3)`` the neighbours' prediction,
    ``k_rot`` (per rad) and ``k_pos`` (per mm) the prior's weights.
    """

    P: np.ndarray
    c: np.ndarray
    m: np.ndarray
    Rp: np.ndarray
    tp: np.ndarray
    k_rot: float
    k_pos: float

    def take(self, rows: np.ndarray) -> _Problems:
        return _Problems(
            self.P[rows], self.c[rows], self.m[rows], self.Rp[rows], self.tp[rows],
            self.k_rot, self.k_pos,
        )  # fmt: skip


def _exp_and_left_jacobian(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``exp(w)`` and the left Jacobian ``J_l(w)`` of SO(3), both ``(B, 3, 3)``, of ``w (B, 3)``.

    ``exp = I + a [w]x + b [w]x²`` (Rodrigues, as :func:`so3.exp`) and
    ``J_l = I + b [w]x + c [w]x²`` (``exp(w + dw) ≈ exp(J_l dw) exp(w)``) with
    ``a = sin θ / θ``, ``b = (1 - cos θ) / θ²``, ``c = (θ - sin θ) / θ³``; below
    :data:`so3.SMALL_ANGLE_RAD` their series ``1 - θ²/6``, ``1/2 - θ²/24``,
    ``1/6 - θ²/120``. One pass for both: this runs on every residual evaluation.
    """
    th2 = np.einsum("bi,bi->b", w, w)
    th = np.sqrt(th2)
    if th.min() >= so3.SMALL_ANGLE_RAD:
        sn = np.sin(th)
        a, b, c = sn / th, (1.0 - np.cos(th)) / th2, (th - sn) / (th2 * th)
    else:
        small = th < so3.SMALL_ANGLE_RAD
        safe = np.where(small, 1.0, th)
        sn = np.sin(safe)
        a = np.where(small, 1.0 - th2 / 6.0, sn / safe)
        b = np.where(small, 0.5 - th2 / 24.0, (1.0 - np.cos(safe)) / (safe * safe))
        c = np.where(small, 1.0 / 6.0 - th2 / 120.0, (safe - sn) / safe**3)
    K = so3.hat(w)
    KK = K @ K
    b = b[:, None, None]
    return _EYE3 + a[:, None, None] * K + b * KK, _EYE3 + b * K + c[:, None, None] * KK


def _markers(x: np.ndarray, pr: _Problems, left: bool):
    """The markers at ``x (B, 6) = (w, t)`` (pose ``exp(w) Rp``, ``t``).

    Returns ``(Q (B, q, 3) rotated markers, proj (B, q, 2) π(X), Z (B, q) clamped
    depths, front (B, q) unclamped, J_l (B, 3, 3) or None)``.
    """
    exp_w, jl = _exp_and_left_jacobian(x[:, :3])
    Q = np.einsum("bij,bqj->bqi", exp_w @ pr.Rp, pr.P)
    X = Q + x[:, None, 3:]
    front = X[..., 2] > _MIN_DEPTH_MM
    Z = np.where(front, X[..., 2], _MIN_DEPTH_MM)
    return Q, X[..., :2] / Z[..., None], Z, front, jl if left else None


def _prior(x: np.ndarray, pr: _Problems) -> np.ndarray:
    """``(B, 6)`` the prior's residuals ``k_rot w``, ``k_pos (t - tp)``."""
    return np.concatenate([x[:, :3] * pr.k_rot, (x[:, 3:] - pr.tp) * pr.k_pos], axis=1)


def _cost(x: np.ndarray, pr: _Problems) -> np.ndarray:
    """``(B,)`` the cost ``Σ |c (π(X) - m)|² + |k_rot w|² + |k_pos (t - tp)|²`` at ``x``."""
    _, proj, _, _, _ = _markers(x, pr, False)
    r = (proj - pr.m) * pr.c[..., None]
    p = _prior(x, pr)
    return np.einsum("bqi,bqi->b", r, r) + np.einsum("bi,bi->b", p, p)


def _linearise(x: np.ndarray, pr: _Problems) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The cost ``(B,)``, ``H = J^T J (B, 6, 6)`` and ``g = J^T r (B, 6)`` at ``x``.

    ``r`` the residuals: per marker ``c (π(X) - m)`` (u, v), then the prior's ``k_rot w``,
    ``k_pos (t - tp)``. The Jacobian ``J``: a marker ``X = exp(w) Rp p + t`` moves by
    ``dX = -[exp(w) Rp p]x J_l(w) dw + dt`` and its residual by ``A dX`` with
    ``A = (c / Z) [I | -π(X)]`` (a clamped depth is a constant: no ``dZ`` column); the
    prior's rows are the constant diagonal ``(k_rot I, k_pos I)``, added to ``H``, ``g``
    in closed form.
    """
    B, q = pr.c.shape
    Q, proj, Z, front, jl = _markers(x, pr, True)
    s = pr.c / Z
    M = np.zeros((B, q, 2, 7))  # per residual row: its Jacobian (6) and its value
    M[..., 0, 3] = s
    M[..., 1, 4] = s
    M[..., 5] = np.where(front[..., None], proj, 0.0) * -s[..., None]
    M[..., :3] = -(M[..., 3:6] @ (so3.hat(Q) @ jl[:, None]))
    M[..., 6] = (proj - pr.m) * pr.c[..., None]
    M = M.reshape(B, 2 * q, 7)
    N = np.einsum("bki,bkj->bij", M, M)
    p = _prior(x, pr)
    kk = np.repeat([pr.k_rot, pr.k_pos], 3)
    H = N[:, :6, :6]
    H[:, _I6, _I6] += kk * kk
    return N[:, 6, 6] + np.einsum("bi,bi->b", p, p), H, N[:, :6, 6] + kk * p


_I6 = np.arange(6)


def _minimise(x: np.ndarray, pr: _Problems, max_nfev: int) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt on every problem at once: ``(x (B, 6), cost (B,))`` at the minima.

    Marquardt's damping ``H + λ diag(H)`` (``H = J^T J``), ``λ`` divided by 10 after a
    step that lowers the cost and multiplied by 10 after one that does not (which is not
    taken). A problem stops when every component of a step is below ``_STEP_TOL (1 + |x_i|)``
    (rad, mm; the step is taken if it lowers the cost), when a taken step lowered
    the cost by at most ``_COST_RTOL`` of it, when ``λ`` exceeds ``_LAMBDA_MAX``, or after
    ``max_nfev`` evaluations of its residuals. The problems step together (a stopped one
    is still evaluated, not moved: cheaper than selecting the live ones at these sizes).
    """
    x = np.array(x, dtype=float)
    E, H, g = _linearise(x, pr)
    lam = np.full(len(x), _LAMBDA0)
    active = np.isfinite(E)
    for _ in range(max_nfev - 1):
        if not active.any():
            break
        # H + λ diag(H): the diagonal times 1 + λ
        delta = np.linalg.solve(H * (1.0 + lam[:, None, None] * _EYE6), -g[..., None])[..., 0]
        xn = x + delta
        En, Hn, gn = _linearise(xn, pr)
        ok = active & (En < E)  # False for NaN
        # a step this small is at the minimum to rounding, whether or not it lowered the cost
        tiny = np.all(np.abs(delta) <= _STEP_TOL * (np.abs(x) + 1.0), axis=1)
        flat = ok & (E - En <= _COST_RTOL * E)
        x[ok], E[ok], H[ok], g[ok] = xn[ok], En[ok], Hn[ok], gn[ok]
        lam = np.where(ok, 0.1 * lam, np.where(active, 10.0 * lam, lam))
        active &= ~(tiny | flat | (lam > _LAMBDA_MAX))
    return x, E


_EYE6 = np.eye(6)


def check_weak_segments(
    R: np.ndarray,
    t: np.ndarray,
    markers_local: np.ndarray,
    observed_xy: np.ndarray,
    observed: np.ndarray,
    usable: np.ndarray,
    centers_z_mm: np.ndarray,
    focal_px: float,
    config: NeighbourPriorConfig | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Re-solve weakly determined segments from their neighbours (module docstring).

    Args:
        R: ``(n, 3, 3)`` segment rotations, segment -> camera frame.
        t: ``(n, 3)`` segment translations (camera frame, mm).
        markers_local: ``(n, m, 3)`` design markers in each segment's frame (mm).
        observed_xy: ``(n, m, 2)`` observed centres, normalised image coordinates.
        observed: ``(n, m)`` bool, which markers have a centre.
        usable: ``(n,)`` bool, segments with a pose.
        centers_z_mm: ``(n,)`` design heights of the segment centres (mm).
        focal_px: focal length (px), to express residuals in pixels.
        config: :class:`NeighbourPriorConfig`.

    Returns:
        ``R``, ``t`` (copies, changed where the neighbours' pose won) and ``changed (n,)``.
    """
    cfg = config or NeighbourPriorConfig()
    R = np.array(R, dtype=float)
    t = np.array(t, dtype=float)
    seen = np.asarray(observed, dtype=bool)
    n = len(R)
    if R.shape != (n, 3, 3) or t.shape != (n, 3) or seen.shape[0] != n or len(usable) != n:
        raise NeighbourPriorError(
            f"check_weak_segments needs R (n, 3, 3), t (n, 3), observed (n, m), usable (n,); "
            f"got R {R.shape}, t {t.shape}, observed {seen.shape}, usable {np.shape(usable)}"
        )
    changed = np.zeros(n, dtype=bool)
    if not cfg.enabled:
        return R, t, changed
    usable = np.asarray(usable, dtype=bool)
    counts = seen.sum(axis=1)
    weak = usable & (counts <= cfg.max_markers) & (counts >= 4)
    if not weak.any():
        return R, t, changed
    good = np.flatnonzero(usable & (counts > cfg.max_markers))
    z = np.asarray(centers_z_mm, dtype=float)
    idx, preds = [], []
    for i in np.flatnonzero(weak):
        pred = _prediction(i, good, R, t, z)
        if pred is not None and pred[1][2] > 0:
            idx.append(i)
            preds.append(pred)
    if not idx:
        return R, t, changed
    sel = np.array(idx)
    q = int(counts[sel].max())
    # the seen markers of each weak segment first, padded (factor 0) to q
    order = np.argsort(~seen[sel], axis=1, kind="stable")[:, :q]
    on = np.take_along_axis(seen[sel], order, axis=1)
    P = np.take_along_axis(np.asarray(markers_local, dtype=float)[sel], order[..., None], axis=1)
    m = np.take_along_axis(np.asarray(observed_xy, dtype=float)[sel], order[..., None], axis=1)
    pr = _Problems(
        P,
        np.where(on, float(focal_px) / cfg.marker_sigma_px, 0.0),
        np.where(on[..., None], m, 0.0),
        np.array([p[0] for p in preds]),
        np.array([p[1] for p in preds]),
        math.degrees(1.0) / cfg.rotation_sigma_deg,
        1.0 / cfg.position_sigma_mm,
    )
    x_rpnp = np.concatenate([so3.log(R[sel] @ np.swapaxes(pr.Rp, 1, 2)), t[sel]], axis=1)
    rpnp_cost = _cost(x_rpnp, pr)
    # no pose can beat a cost within the margin (costs are >= 0): those skip the search
    go = np.flatnonzero(rpnp_cost > cfg.min_improvement)
    if not len(go):
        return R, t, changed
    k = len(go)
    # two starts per segment, solved together: the prediction (w = 0, tp), the RPnP pose
    x0 = np.concatenate([np.concatenate([np.zeros((k, 3)), pr.tp[go]], axis=1), x_rpnp[go]])
    x, cost = _minimise(x0, pr.take(np.concatenate([go, go])), 10 * cfg.iterations)
    for j, g in enumerate(go):
        best_x, best_cost = x_rpnp[g], rpnp_cost[g]
        for c, xs in ((cost[j], x[j]), (cost[k + j], x[k + j])):
            if np.isfinite(c) and c < best_cost:
                best_x, best_cost = xs, c
        if best_cost < rpnp_cost[g] - cfg.min_improvement:
            i = sel[g]
            R[i] = so3.exp(best_x[:3]) @ pr.Rp[g]
            t[i] = best_x[3:]
            changed[i] = True
    return R, t, changed
