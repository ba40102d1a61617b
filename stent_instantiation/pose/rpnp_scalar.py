"""Scalar (plain Python floats) RPnP for one small problem: the fast path of ``rpnp``.

For a handful of points NumPy's per-call overhead (about a microsecond per array
operation) dominates; the same maths written on Python floats is several times faster
for one problem. This is steps 1-8 of the algorithm of :mod:`stent_instantiation.pose.rpnp`,
with the same formulas, tolerances and candidate selection (the step numbers are those
of that module's docstring); step 9, the refinement, is
:func:`~stent_instantiation.pose.refine.refine_one` (the package's one refinement,
:func:`~stent_instantiation.pose.refine.refine_poses`, on floats for one problem), which
:func:`~stent_instantiation.pose.rpnp.rpnp` runs on this module's pose. ``rpnp`` uses it
for ``n <= SCALAR_MAX_POINTS`` and the vectorised solver above that; the tests check
that both agree.
"""

from __future__ import annotations

import math

import numpy as np

from stent_instantiation.pose.solver_status import PnPStatus

#: Largest n for which ``rpnp`` takes this path (above it NumPy's vectorisation wins).
SCALAR_MAX_POINTS = 12

Vec = list[float]
Mat = list[list[float]]

_SUB7 = (np.arange(1, 7), np.arange(6))


def _frame_with_z(z0: float, z1: float, z2: float) -> Mat:
    """Rows of the rotation whose third column is the unit ``z`` (as ``rpnp._frame_with_z``)."""
    a0, a1, a2 = abs(z0), abs(z1), abs(z2)
    # helper e_k, k = first index of the smallest |z_k|; x = e_k × z.
    if a0 <= a1 and a0 <= a2:
        x0, x1, x2 = 0.0, -z2, z1
    elif a1 <= a2:
        x0, x1, x2 = z2, 0.0, -z0
    else:
        x0, x1, x2 = -z1, z0, 0.0
    s = 1.0 / math.sqrt(x0 * x0 + x1 * x1 + x2 * x2)
    x0, x1, x2 = x0 * s, x1 * s, x2 * s
    y0, y1, y2 = z1 * x2 - z2 * x1, z2 * x0 - z0 * x2, z0 * x1 - z1 * x0
    return [[x0, y0, z0], [x1, y1, z1], [x2, y2, z2]]


def _solve_eq3(
    a00: float,
    a01: float,
    a11: float,
    n0: tuple,
    n1: tuple,
    tn: float,
    su: float,
    sv: float,
    tuv: float,
    g: tuple,
) -> Vec | None:
    """The 5 × 5 least-squares system of eq. 3, solved by eliminating the translation block.

    ``N = [[A, C^T], [C, T]]`` with ``A = [[a00, a01], [a01, a11]]`` (the (c, s) block),
    ``C = [n0 n1]`` (3 × 2) and the translation block ``T = [[tn, 0, -su], [0, tn, -sv],
    [-su, -sv, tuv]]``; ``(A - C^T T⁻¹ C) w_cs = g_cs - C^T T⁻¹ g_t`` and
    ``t = T⁻¹ (g_t - C w_cs)`` — the same solution as solving ``N w = g`` directly.
    """
    # T⁻¹ by its adjugate (T is symmetric).
    c00 = tn * tuv - sv * sv
    c01 = su * sv
    c02 = su * tn
    c11 = tn * tuv - su * su
    c12 = sv * tn
    c22 = tn * tn
    det = tn * c00 - su * c02
    if not det > 0.0:
        return None
    inv = 1.0 / det
    Ti = (
        (c00 * inv, c01 * inv, c02 * inv),
        (c01 * inv, c11 * inv, c12 * inv),
        (c02 * inv, c12 * inv, c22 * inv),
    )
    Tn0 = [Ti[i][0] * n0[0] + Ti[i][1] * n0[1] + Ti[i][2] * n0[2] for i in range(3)]
    Tn1 = [Ti[i][0] * n1[0] + Ti[i][1] * n1[1] + Ti[i][2] * n1[2] for i in range(3)]
    gt = g[2:]
    Tg = [Ti[i][0] * gt[0] + Ti[i][1] * gt[1] + Ti[i][2] * gt[2] for i in range(3)]
    s00 = a00 - (n0[0] * Tn0[0] + n0[1] * Tn0[1] + n0[2] * Tn0[2])
    s01 = a01 - (n0[0] * Tn1[0] + n0[1] * Tn1[1] + n0[2] * Tn1[2])
    s11 = a11 - (n1[0] * Tn1[0] + n1[1] * Tn1[1] + n1[2] * Tn1[2])
    r0 = g[0] - (n0[0] * Tg[0] + n0[1] * Tg[1] + n0[2] * Tg[2])
    r1 = g[1] - (n1[0] * Tg[0] + n1[1] * Tg[1] + n1[2] * Tg[2])
    sdet = s00 * s11 - s01 * s01
    if not sdet > 0.0:
        return None
    c = (s11 * r0 - s01 * r1) / sdet
    s = (s00 * r1 - s01 * r0) / sdet
    return [c, s] + [Tg[i] - Tn0[i] * c - Tn1[i] * s for i in range(3)]


def _cost(R: Mat, t: Vec, P: list[Vec], m: list[Vec]) -> tuple[float, bool]:
    """Sum of squared reprojection distances and whether every point has z > 0."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    tx, ty, tz = t
    cost = 0.0
    front = True
    for (p0, p1, p2), (u, v) in zip(P, m, strict=True):
        Z = r20 * p0 + r21 * p1 + r22 * p2 + tz
        if not Z > 0.0:
            front = False
        du = (r00 * p0 + r01 * p1 + r02 * p2 + tx) / Z - u
        dv = (r10 * p0 + r11 * p1 + r12 * p2 + ty) / Z - v
        cost += du * du + dv * dv
    return cost, front


def degenerate(
    P: list[Vec], m: list[Vec], rtol: float, coincident_rtol: float
) -> tuple[bool, bool]:
    """Object / image degeneracy tests of ``rpnp._degenerate`` for one problem."""
    n = len(P)
    mu0 = mu1 = mu2 = 0.0
    for p0, p1, p2 in P:
        mu0 += p0
        mu1 += p1
        mu2 += p2
    mu0, mu1, mu2 = mu0 / n, mu1 / n, mu2 / n
    c00 = c01 = c02 = c11 = c12 = c22 = 0.0
    for p0, p1, p2 in P:
        d0, d1, d2 = p0 - mu0, p1 - mu1, p2 - mu2
        c00 += d0 * d0
        c01 += d0 * d1
        c02 += d0 * d2
        c11 += d1 * d1
        c12 += d1 * d2
        c22 += d2 * d2
    tr = c00 + c11 + c22
    fro = c00 * c00 + c11 * c11 + c22 * c22 + 2.0 * (c01 * c01 + c02 * c02 + c12 * c12)
    ratio = math.sqrt(max(0.5 * (tr * tr - fro), 0.0)) / (tr if tr > 0.0 else 1.0)
    size = max(abs(mu0), abs(mu1), abs(mu2), 1.0)
    lim = coincident_rtol * size
    obj = ratio <= rtol or tr <= n * lim * lim
    u0 = u1 = 0.0
    for q0, q1 in m:
        u0 += q0
        u1 += q1
    u0, u1 = u0 / n, u1 / n
    c00 = c01 = c11 = 0.0
    for q0, q1 in m:
        d0, d1 = q0 - u0, q1 - u1
        c00 += d0 * d0
        c01 += d0 * d1
        c11 += d1 * d1
    tr = c00 + c11
    fro = c00 * c00 + c11 * c11 + 2.0 * c01 * c01
    ratio = math.sqrt(max(0.5 * (tr * tr - fro), 0.0)) / (tr if tr > 0.0 else 1.0)
    img = ratio <= rtol or tr <= n * coincident_rtol * coincident_rtol
    return obj, img


def _longest_edge_first(Pl: list[Vec], ml: list[Vec]) -> tuple[list[Vec], list[Vec]]:
    """Step 2: the points reordered ``[i1, i2, others...]`` (longest projected edge first).

    ``(i1, i2)`` is the first maximum in row-major order, as ``np.argmax`` finds it.
    """
    n = len(Pl)
    best = -1.0
    i1, i2 = 0, 1
    for i in range(n):
        xi, yi = ml[i]
        for j in range(i + 1, n):
            dx = ml[j][0] - xi
            dy = ml[j][1] - yi
            d = dx * dx + dy * dy
            if d > best:
                best, i1, i2 = d, i, j
    order = [i1, i2] + [k for k in range(n) if k != i1 and k != i2]
    return [Pl[k] for k in order], [ml[k] for k in order]


def _quartic_derivative(
    P: list[Vec], v: list[tuple[float, float, float]]
) -> tuple[Vec, float, float, float] | None:
    """Steps 3-4: ``F'(x) / 2 = Σ_j f_j f_j'`` summed over the ``n - 2`` P3P quartics.

    Returns its coefficients (degree 7, highest first; the quartics of eq. 1-2 are
    accumulated as they are formed), ``l1 = cos γ1``, ``C1² = sin² γ1`` and ``D1²``;
    None if the axis points coincide.
    """
    (v10, v11, v12), (v20, v21, v22) = v[0], v[1]
    c0, c1, c2 = v11 * v22 - v12 * v21, v12 * v20 - v10 * v22, v10 * v21 - v11 * v20  # v1 × v2
    l1 = v20 * v10 + v21 * v11 + v22 * v12
    C1s = c0 * c0 + c1 * c1 + c2 * c2
    (p10, p11, p12), (p20, p21, p22) = P[0], P[1]
    e0, e1, e2 = p20 - p10, p21 - p11, p22 - p12
    D1s = e0 * e0 + e1 * e1 + e2 * e2
    if not D1s > 0.0:
        return None
    D7 = [0.0] * 8
    for j in range(2, len(P)):
        w0, w1, w2 = v[j]
        q0, q1, q2 = P[j]
        a0, a1, a2 = v11 * w2 - v12 * w1, v12 * w0 - v10 * w2, v10 * w1 - v11 * w0  # v1 × vj
        b0, b1, b2 = v21 * w2 - v22 * w1, v22 * w0 - v20 * w2, v20 * w1 - v21 * w0  # v2 × vj
        l2 = w0 * v10 + w1 * v11 + w2 * v12
        A5 = w0 * v20 + w1 * v21 + w2 * v22
        C2s = a0 * a0 + a1 * a1 + a2 * a2
        A3 = -(a0 * b0 + a1 * b1 + a2 * b2)
        A4 = c0 * b0 + c1 * b1 + c2 * b2
        d0, d1, d2 = q0 - p10, q1 - p11, q2 - p12
        A1 = (d0 * d0 + d1 * d1 + d2 * d2) / D1s
        d0, d1, d2 = q0 - p20, q1 - p21, q2 - p22
        A2 = A1 * C1s - C2s
        A6 = 0.5 * ((d0 * d0 + d1 * d1 + d2 * d2) / D1s - 1.0 - A1)
        A7 = C1s * (1.0 + A6) + l2 * A4
        A4A5 = A4 * A5
        f = (
            A6 * A6 - A1 * A5 * A5,
            2.0 * (A3 * A6 - A1 * A4A5),
            A3 * A3 + 2.0 * A6 * A7 - A1 * A4 * A4 - A2 * A5 * A5,
            2.0 * (A3 * A7 - A2 * A4A5),
            A7 * A7 - A2 * A4 * A4,
        )
        # Step 4 (accumulated here): F'/2 = Σ f f'.
        fp = (4.0 * f[0], 3.0 * f[1], 2.0 * f[2], f[3])
        for i in range(5):
            fi = f[i]
            D7[i] += fi * fp[0]
            D7[i + 1] += fi * fp[1]
            D7[i + 2] += fi * fp[2]
            D7[i + 3] += fi * fp[3]
    return D7, l1, C1s, D1s


def _minima(D7: Vec, l1: float) -> list[float]:
    """Step 4: the real roots of ``F'`` with ``F'' > 0`` and ``x + l1 > 0``.

    Eigenvalues of the companion matrix, each polished by one Newton step.
    """
    scale = max(abs(c) for c in D7)
    if not scale > 0.0:
        return []
    D7 = [c / scale for c in D7]
    lead = max(D7[0], 1e-13)
    comp = np.zeros((7, 7))
    comp[0] = D7[1:]
    comp[0] /= -lead
    comp[_SUB7] = 1.0
    roots = np.linalg.eigvals(comp).tolist()
    D6 = [D7[k] * (7 - k) for k in range(7)]
    tol = 1e-3 * max(abs(z.real) for z in roots)
    xs = []
    for z in roots:
        if not abs(z.imag) <= tol:
            continue
        x = z.real
        fx = dfx = 0.0
        for k in range(7):
            fx = fx * x + D7[k]
            dfx = dfx * x + D6[k]
        fx = fx * x + D7[7]
        x = x - fx / dfx if dfx != 0.0 else math.inf
        ddf = 0.0
        for c in D6:
            ddf = ddf * x + c
        if ddf > 0.0 and x + l1 > 0.0 and math.isfinite(x):
            xs.append(x)
    return xs


class _ObjectAxis:
    """The object axis frame ``O_a`` and the points in it (steps 5-6).

    ``o``: the rows of ``Ro``; ``P0``: its origin; ``Q``: ``Q_j = Ro^T (P_j - P0)``;
    ``sums``: ``Σ u``, ``Σ v`` and ``Σ (u² + v²)`` of the image points (eq. 3).
    """

    def __init__(self, P: list[Vec], m: list[Vec], D1s: float) -> None:
        (p10, p11, p12), (p20, p21, p22) = P[0], P[1]
        D1 = math.sqrt(D1s)
        self.o = _frame_with_z((p20 - p10) / D1, (p21 - p11) / D1, (p22 - p12) / D1)
        (o00, o01, o02), (o10, o11, o12), (o20, o21, o22) = self.o
        self.P0 = (0.5 * (p10 + p20), 0.5 * (p11 + p21), 0.5 * (p12 + p22))
        P00, P01, P02 = self.P0
        self.Q = []
        su = sv = suv = 0.0
        for (q0, q1, q2), (u, vv) in zip(P, m, strict=True):
            d0, d1, d2 = q0 - P00, q1 - P01, q2 - P02
            self.Q.append(
                (
                    d0 * o00 + d1 * o10 + d2 * o20,
                    d0 * o01 + d1 * o11 + d2 * o21,
                    d0 * o02 + d1 * o12 + d2 * o22,
                )
            )
            su += u
            sv += vv
            suv += u * u + vv * vv
        self.sums = (su, sv, suv)


def _pose_of_root(
    x: float,
    v: list[tuple[float, float, float]],
    m: list[Vec],
    ax: _ObjectAxis,
    l1: float,
    C1s: float,
    D1s: float,
) -> tuple[Mat, Vec] | None:
    """Steps 5-6 for one root ``x``: the rigid pose ``R0 = Rc Rz(α) Ro^T``, ``t0``.

    Returns None if the least-squares system of eq. 3 is singular.
    """
    (v10, v11, v12), (v20, v21, v22) = v[0], v[1]
    # Step 5: depths of the axis points by similar triangles.
    d1 = math.sqrt(D1s / (x * x + C1s))
    d2 = d1 * (x + l1)
    z0, z1, z2 = d2 * v20 - d1 * v10, d2 * v21 - d1 * v11, d2 * v22 - d1 * v12
    s = 1.0 / math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
    Rc = _frame_with_z(z0 * s, z1 * s, z2 * s)
    (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = Rc
    # Step 6: the least-squares system N w = g of eq. 3 in w = (c, s, tx, ty, tz).
    n00 = n01 = n02 = n03 = n04 = n11 = n12 = n13 = n14 = 0.0
    g0 = g1 = g2 = g3 = g4 = 0.0
    for (qx, qy, qz), (u, vv) in zip(ax.Q, m, strict=True):
        a0, a1, a2 = k00 - u * k20, k01 - u * k21, k02 - u * k22
        b0, b1, b2 = k10 - vv * k20, k11 - vv * k21, k12 - vv * k22
        al = a0 * qx + a1 * qy
        be = a1 * qx - a0 * qy
        ga = b0 * qx + b1 * qy
        de = b1 * qx - b0 * qy
        rho_u = -a2 * qz
        rho_v = -b2 * qz
        n00 += al * al + ga * ga
        n01 += al * be + ga * de
        n02 += al
        n03 += ga
        n04 -= al * u + ga * vv
        n11 += be * be + de * de
        n12 += be
        n13 += de
        n14 -= be * u + de * vv
        g0 += al * rho_u + ga * rho_v
        g1 += be * rho_u + de * rho_v
        g2 += rho_u
        g3 += rho_v
        g4 -= u * rho_u + vv * rho_v
    su, sv, suv = ax.sums
    w = _solve_eq3(
        n00,
        n01,
        n11,
        (n02, n03, n04),
        (n12, n13, n14),
        float(len(m)),
        su,
        sv,
        suv,
        (g0, g1, g2, g3, g4),
    )
    if w is None:
        return None
    rho = math.hypot(w[0], w[1])
    if not rho > 0.0:
        return None
    c, s = w[0] / rho, w[1] / rho
    (o00, o01, o02), (o10, o11, o12), (o20, o21, o22) = ax.o
    P00, P01, P02 = ax.P0
    Rcz = [(r0 * c + r1 * s, r1 * c - r0 * s, r2) for r0, r1, r2 in Rc]
    R0 = [
        [
            a * o00 + b * o01 + cc * o02,
            a * o10 + b * o11 + cc * o12,
            a * o20 + b * o21 + cc * o22,
        ]
        for a, b, cc in Rcz
    ]
    t0 = [w[2 + i] - (R0[i][0] * P00 + R0[i][1] * P01 + R0[i][2] * P02) for i in range(3)]
    return R0, t0


def _normalise(R0: Mat, t0: Vec, P: list[Vec], m: list[Vec]) -> tuple[Mat, Vec]:
    """Step 8: normalisation of the step-6 pose ``R0, t0``.

    The points are placed on their observed rays at the step-6 depths and the object
    points aligned onto them by least squares (Umeyama); returns ``R, t``.
    """
    n = len(P)
    r20, r21, r22 = R0[2]
    tz = t0[2]
    mp0 = sum(p[0] for p in P) / n
    mp1 = sum(p[1] for p in P) / n
    mp2 = sum(p[2] for p in P) / n
    Xh = []
    for (q0, q1, q2), (u, vv) in zip(P, m, strict=True):
        Z = r20 * q0 + r21 * q1 + r22 * q2 + tz
        Xh.append((Z * u, Z * vv, Z))
    mx0 = sum(X[0] for X in Xh) / n
    mx1 = sum(X[1] for X in Xh) / n
    mx2 = sum(X[2] for X in Xh) / n
    cov = [[0.0] * 3 for _ in range(3)]
    for (X0, X1, X2), (q0, q1, q2) in zip(Xh, P, strict=True):
        a0, a1, a2 = q0 - mp0, q1 - mp1, q2 - mp2
        for row, dx in zip(cov, (X0 - mx0, X1 - mx1, X2 - mx2), strict=True):
            row[0] += dx * a0
            row[1] += dx * a1
            row[2] += dx * a2
    U, _, Vt = np.linalg.svd(np.array(cov))
    Rn = U @ Vt
    (a0, a1, a2), (b0, b1, b2), (c0, c1, c2) = Rn.tolist()
    if a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0) < 0.0:
        Rn = Rn - 2.0 * np.outer(U[:, 2], Vt[2])
    R: Mat = Rn.tolist()
    t = [
        mx - (Ri[0] * mp0 + Ri[1] * mp1 + Ri[2] * mp2)
        for mx, Ri in zip((mx0, mx1, mx2), R, strict=True)
    ]
    return R, t


def solve(P_in: np.ndarray, m_in: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, PnPStatus]:
    """RPnP steps 1-8 on one finite, non-degenerate problem ``P (n, 3)``, ``m (n, 2)``.

    Returns:
        ``R (3, 3)``, ``t (3,)``, the cost (sum of squared reprojection distances) and a
        :class:`PnPStatus` (OK, BEHIND_CAMERA or NO_SOLUTION, with NaN ``R, t``).
    """
    no_solution = (np.full((3, 3), np.nan), np.full(3, np.nan), math.inf, PnPStatus.NO_SOLUTION)
    P, m = _longest_edge_first(P_in.tolist(), m_in.tolist())
    v = []  # step 1: unit rays
    for x, y in m:
        s = 1.0 / math.sqrt(x * x + y * y + 1.0)
        v.append((x * s, y * s, s))
    quartic = _quartic_derivative(P, v)
    if quartic is None:
        return no_solution
    D7, l1, C1s, D1s = quartic
    xs = _minima(D7, l1)
    if not xs:
        return no_solution
    ax = _ObjectAxis(P, m, D1s)
    # Steps 5, 6 and 7 for every root: axis, eq. 3, step-6 reprojection error.
    best_cost = math.inf
    best_pose: tuple[Mat, Vec] | None = None
    for x in xs:
        pose = _pose_of_root(x, v, m, ax, l1, C1s, D1s)
        if pose is None:
            continue
        cost, _ = _cost(pose[0], pose[1], P, m)
        if cost < best_cost:
            best_cost, best_pose = cost, pose
    if best_pose is None or not math.isfinite(best_cost):
        return no_solution
    R, t = _normalise(*best_pose, P, m)
    cost, front = _cost(R, t, P, m)
    if not math.isfinite(cost):
        return no_solution
    return np.array(R), np.array(t), cost, PnPStatus.OK if front else PnPStatus.BEHIND_CAMERA
