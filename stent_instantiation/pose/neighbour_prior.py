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
A frame has one or two weak segments (two to four problems): there even batched numpy
is mostly per-call overhead, so up to :data:`_FLOATS_MAX_PROBLEMS` problems run the same
iteration on Python floats, one problem at a time (:func:`_minimise_small`; ~0.25x the
batched minimiser's time on recorded frames, minima equal to 1e-8 rad / 1e-7 mm).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stent_instantiation.errors import StentInstantiationError
from stent_instantiation.pose import so3
from stent_instantiation.pose.cholesky6 import solve_spd6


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

#: Problems up to this many are minimised on Python floats (:func:`_minimise_floats`).
_FLOATS_MAX_PROBLEMS = 6


def _linearise_floats(x: list[float], pr: tuple) -> tuple[float, tuple[float, ...], list[float]]:
    """:func:`_linearise` of one problem on Python floats: ``(cost, H, g (6,))``.

    ``pr = (P, c, m, Rp, tp, k_rot, k_pos)`` as nested lists (one problem of
    :class:`_Problems`, padding left out); ``H`` as its lower triangle by rows. A marker
    row ``a`` of ``A`` (``u`` or ``v``) has the rotation Jacobian
    ``-a^T [Q]x J_l = (Q x a)^T J_l``: the cross products are summed over the markers
    first and multiplied by ``J_l`` once.
    """
    P, c, m, Rp, tp, k_rot, k_pos = pr
    w0, w1, w2, t0, t1, t2 = x
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    th = math.sqrt(th2)
    if th >= so3.SMALL_ANGLE_RAD:
        sn = math.sin(th)
        a = sn / th
        b = (1.0 - math.cos(th)) / th2
        cc = (th - sn) / (th2 * th)
    else:
        a = 1.0 - th2 / 6.0
        b = 0.5 - th2 / 24.0
        cc = 1.0 / 6.0 - th2 / 120.0
    # [w]x² = w w^T - θ² I
    k00, k11, k22 = w0 * w0 - th2, w1 * w1 - th2, w2 * w2 - th2
    k01, k02, k12 = w0 * w1, w0 * w2, w1 * w2
    E = (
        (1.0 + b * k00, -a * w2 + b * k01, a * w1 + b * k02),
        (a * w2 + b * k01, 1.0 + b * k11, -a * w0 + b * k12),
        (-a * w1 + b * k02, a * w0 + b * k12, 1.0 + b * k22),
    )
    J = (
        (1.0 + cc * k00, -b * w2 + cc * k01, b * w1 + cc * k02),
        (b * w2 + cc * k01, 1.0 + cc * k11, -b * w0 + cc * k12),
        (-b * w1 + cc * k02, b * w0 + cc * k12, 1.0 + cc * k22),
    )
    cols = list(zip(*Rp, strict=True))
    ER = [[e0 * q0 + e1 * q1 + e2 * q2 for q0, q1, q2 in cols] for e0, e1, e2 in E]
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = ER
    # sums over the marker rows: C = Σ v v^T, D = Σ v a^T (v = Q x a), T = Σ a a^T, and
    # Σ v r, Σ a r; a = (s, 0, nu) for u, (0, s, nv) for v
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    d00 = d01 = d02 = d10 = d11 = d12 = d20 = d21 = d22 = 0.0
    tt00 = tt02 = tt11 = tt12 = tt22 = 0.0
    gv0 = gv1 = gv2 = ga0 = ga1 = ga2 = 0.0
    cost = 0.0
    for (p0, p1, p2), ci, (mu, mv) in zip(P, c, m, strict=True):
        qx = r00 * p0 + r01 * p1 + r02 * p2
        qy = r10 * p0 + r11 * p1 + r12 * p2
        qz = r20 * p0 + r21 * p1 + r22 * p2
        z = qz + t2
        front = z > _MIN_DEPTH_MM
        if not front:
            z = _MIN_DEPTH_MM
        pu = (qx + t0) / z
        pv = (qy + t1) / z
        s = ci / z
        nu = -s * pu if front else 0.0
        nv = -s * pv if front else 0.0
        ru = (pu - mu) * ci
        rv = (pv - mv) * ci
        cost += ru * ru + rv * rv
        # v_u = Q x (s, 0, nu), v_v = Q x (0, s, nv)
        u0, u1, u2 = qy * nu, qz * s - qx * nu, -qy * s
        v0, v1, v2 = qy * nv - qz * s, -qx * nv, qx * s
        c00 += u0 * u0 + v0 * v0
        c01 += u0 * u1 + v0 * v1
        c02 += u0 * u2 + v0 * v2
        c11 += u1 * u1 + v1 * v1
        c12 += u1 * u2 + v1 * v2
        c22 += u2 * u2 + v2 * v2
        d00 += u0 * s
        d01 += v0 * s
        d02 += u0 * nu + v0 * nv
        d10 += u1 * s
        d11 += v1 * s
        d12 += u1 * nu + v1 * nv
        d20 += u2 * s
        d21 += v2 * s
        d22 += u2 * nu + v2 * nv
        ss = s * s
        tt00 += ss
        tt02 += s * nu
        tt11 += ss
        tt12 += s * nv
        tt22 += nu * nu + nv * nv
        gv0 += u0 * ru + v0 * rv
        gv1 += u1 * ru + v1 * rv
        gv2 += u2 * ru + v2 * rv
        ga0 += s * ru
        ga1 += s * rv
        ga2 += nu * ru + nv * rv
    (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = J
    # C J_l, then H_ww = J_l^T (C J_l), H_wt = J_l^T D, g_w = J_l^T Σ v r
    e00 = c00 * j00 + c01 * j10 + c02 * j20
    e01 = c00 * j01 + c01 * j11 + c02 * j21
    e02 = c00 * j02 + c01 * j12 + c02 * j22
    e10 = c01 * j00 + c11 * j10 + c12 * j20
    e11 = c01 * j01 + c11 * j11 + c12 * j21
    e12 = c01 * j02 + c11 * j12 + c12 * j22
    e20 = c02 * j00 + c12 * j10 + c22 * j20
    e21 = c02 * j01 + c12 * j11 + c22 * j21
    e22 = c02 * j02 + c12 * j12 + c22 * j22
    h00 = j00 * e00 + j10 * e10 + j20 * e20
    h01 = j00 * e01 + j10 * e11 + j20 * e21
    h02 = j00 * e02 + j10 * e12 + j20 * e22
    h11 = j01 * e01 + j11 * e11 + j21 * e21
    h12 = j01 * e02 + j11 * e12 + j21 * e22
    h22 = j02 * e02 + j12 * e12 + j22 * e22
    h03 = j00 * d00 + j10 * d10 + j20 * d20
    h04 = j00 * d01 + j10 * d11 + j20 * d21
    h05 = j00 * d02 + j10 * d12 + j20 * d22
    h13 = j01 * d00 + j11 * d10 + j21 * d20
    h14 = j01 * d01 + j11 * d11 + j21 * d21
    h15 = j01 * d02 + j11 * d12 + j21 * d22
    h23 = j02 * d00 + j12 * d10 + j22 * d20
    h24 = j02 * d01 + j12 * d11 + j22 * d21
    h25 = j02 * d02 + j12 * d12 + j22 * d22
    p = (k_rot * w0, k_rot * w1, k_rot * w2, k_pos * (t0 - tp[0]), k_pos * (t1 - tp[1]))
    p = (*p, k_pos * (t2 - tp[2]))
    kr, kp = k_rot * k_rot, k_pos * k_pos
    # the lower triangle by rows, the prior's k² on the diagonal
    H = (
        h00 + kr,
        h01, h11 + kr,
        h02, h12, h22 + kr,
        h03, h13, h23, tt00 + kp,
        h04, h14, h24, 0.0, tt11 + kp,
        h05, h15, h25, tt02, tt12, tt22 + kp,
    )  # fmt: skip
    g = [
        j00 * gv0 + j10 * gv1 + j20 * gv2,
        j01 * gv0 + j11 * gv1 + j21 * gv2,
        j02 * gv0 + j12 * gv1 + j22 * gv2,
        ga0,
        ga1,
        ga2,
    ]
    kk = (k_rot, k_rot, k_rot, k_pos, k_pos, k_pos)
    for i in range(6):
        g[i] += kk[i] * p[i]
        cost += p[i] * p[i]
    return cost, H, g


def _solve6(H: tuple[float, ...], lam: float, g: list[float]) -> list[float] | None:
    """``(H + λ diag(H)) d = -g`` (:func:`~stent_instantiation.pose.cholesky6.solve_spd6`).

    ``H`` the lower triangle of the symmetric ``6 x 6`` matrix by rows (21 values); None
    if a pivot is not positive.
    """
    f = 1.0 + lam
    damped = tuple(h * f if k in _DIAGONAL6 else h for k, h in enumerate(H))
    return solve_spd6(damped, [-gi for gi in g])


#: Positions of the diagonal in a 6 x 6 lower triangle stored by rows.
_DIAGONAL6 = frozenset((0, 2, 5, 9, 14, 20))


def _minimise_floats(x0: list[float], pr: tuple, max_nfev: int) -> tuple[list[float], float] | None:
    """:func:`_minimise` of one problem on Python floats: ``(x (6,), cost)`` or None.

    The same steps and stopping rules; Cholesky instead of LU for the damped system and
    the sums in another order (equal to rounding). None where a damped system is not
    positive definite (the caller then runs :func:`_minimise`).
    """
    x = list(x0)
    E, H, g = _linearise_floats(x, pr)
    if not math.isfinite(E):
        return x, E
    lam = _LAMBDA0
    for _ in range(max_nfev - 1):
        delta = _solve6(H, lam, g)
        if delta is None:
            return None
        xn = [xi + di for xi, di in zip(x, delta, strict=True)]
        En, Hn, gn = _linearise_floats(xn, pr)
        ok = En < E
        tiny = all(abs(di) <= _STEP_TOL * (abs(xi) + 1.0) for xi, di in zip(x, delta, strict=True))
        flat = ok and E - En <= _COST_RTOL * E
        if ok:
            x, E, H, g = xn, En, Hn, gn
            lam *= 0.1
        else:
            lam *= 10.0
        if tiny or flat or lam > _LAMBDA_MAX:
            break
    return x, E


def _minimise_small(x: np.ndarray, pr: _Problems, max_nfev: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_minimise`, on Python floats problem by problem for a few problems.

    Why: a frame has one or two weak segments, two starts each; at ``B = 2-4`` numpy's
    per-call overhead is nearly all of :func:`_minimise`'s time (issue #17), a float
    iteration of one problem costs a fraction of a batched one. Same algorithm; results
    equal to rounding (test/pose/test_neighbour_prior.py).
    """
    if len(x) > _FLOATS_MAX_PROBLEMS:
        return _minimise(x, pr, max_nfev)
    xs, Es = [], []
    try:
        for b in range(len(x)):
            on = pr.c[b] != 0.0
            one = (
                pr.P[b][on].tolist(), pr.c[b][on].tolist(), pr.m[b][on].tolist(),
                pr.Rp[b].tolist(), pr.tp[b].tolist(), float(pr.k_rot), float(pr.k_pos),
            )  # fmt: skip
            out = _minimise_floats(x[b].tolist(), one, max_nfev)
            if out is None:
                return _minimise(x, pr, max_nfev)
            xs.append(out[0])
            Es.append(out[1])
    except (ZeroDivisionError, OverflowError, ValueError):  # inf or NaN met
        return _minimise(x, pr, max_nfev)
    return np.array(xs, dtype=float).reshape(len(x), 6), np.array(Es, dtype=float)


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
    x, cost = _minimise_small(x0, pr.take(np.concatenate([go, go])), 10 * cfg.iterations)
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
