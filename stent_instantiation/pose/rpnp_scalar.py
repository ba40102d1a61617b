"""Scalar (plain Python floats) RPnP for one small problem: the fast path of ``rpnp``.

For a handful of points NumPy's per-call overhead (about a microsecond per array
operation) dominates; the same maths written on Python floats is several times faster
for one problem. This is the algorithm of :mod:`stent_instantiation.pose.rpnp`, step
by step, with the same formulas, tolerances, candidate selection and refinement (the
step numbers are those of that module's docstring); the tests check that both agree.
:func:`~stent_instantiation.pose.rpnp.rpnp` uses it for ``n <= SCALAR_MAX_POINTS`` and
the vectorised solver above that.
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


def _solve(A: Mat, b: Vec) -> Vec | None:
    """``A x = b`` (LAPACK through NumPy); ``None`` if singular or not finite."""
    try:
        x = np.linalg.solve(np.array(A), np.array(b))
    except np.linalg.LinAlgError:
        return None
    return x.tolist() if np.isfinite(x).all() else None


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
    """The 5 × 5 normal equations of eq. 3 by eliminating the translation block.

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


def _rodrigues_times(w: Vec, R: Mat) -> Mat:
    """``exp([w]×) @ R``."""
    x, y, z = w
    theta2 = x * x + y * y + z * z
    if theta2 < 1e-8:
        a = 1.0 - theta2 / 6.0
        b = 0.5 - theta2 / 24.0
    else:
        theta = math.sqrt(theta2)
        a = math.sin(theta) / theta
        b = (1.0 - math.cos(theta)) / theta2
    E = (
        (1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z),
        (a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z),
        (-a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)),
    )
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    return [
        [
            e0 * r00 + e1 * r10 + e2 * r20,
            e0 * r01 + e1 * r11 + e2 * r21,
            e0 * r02 + e1 * r12 + e2 * r22,
        ]
        for e0, e1, e2 in E
    ]


def _normal_equations(R: Mat, t: Vec, P: list[Vec], m: list[Vec]) -> tuple[Mat, Vec]:
    """``J^T J`` (6 × 6) and ``J^T r`` of the reprojection residuals at ``(R, t)``."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R
    tx, ty, tz = t
    h = [0.0] * 20
    g0 = g1 = g2 = g3 = g4 = g5 = 0.0
    for (p0, p1, p2), (u, v) in zip(P, m, strict=True):
        Yx = r00 * p0 + r01 * p1 + r02 * p2
        Yy = r10 * p0 + r11 * p1 + r12 * p2
        Yz = r20 * p0 + r21 * p1 + r22 * p2
        iz = 1.0 / (Yz + tz)
        x = (Yx + tx) * iz
        y = (Yy + ty) * iz
        ru = x - u
        rv = y - v
        # Rows of d proj / d(ω, δt) (see rpnp._refine); a3 = b4 = iz, a4 = b3 = 0.
        a0 = -x * Yy * iz
        a1 = (Yz + x * Yx) * iz
        a2 = -Yy * iz
        a5 = -x * iz
        b0 = (-Yz - y * Yy) * iz
        b1 = y * Yx * iz
        b2 = Yx * iz
        b5 = -y * iz
        g0 += a0 * ru + b0 * rv
        g1 += a1 * ru + b1 * rv
        g2 += a2 * ru + b2 * rv
        g3 += iz * ru
        g4 += iz * rv
        g5 += a5 * ru + b5 * rv
        h[0] += a0 * a0 + b0 * b0
        h[1] += a0 * a1 + b0 * b1
        h[2] += a0 * a2 + b0 * b2
        h[3] += a0 * iz
        h[4] += b0 * iz
        h[5] += a0 * a5 + b0 * b5
        h[6] += a1 * a1 + b1 * b1
        h[7] += a1 * a2 + b1 * b2
        h[8] += a1 * iz
        h[9] += b1 * iz
        h[10] += a1 * a5 + b1 * b5
        h[11] += a2 * a2 + b2 * b2
        h[12] += a2 * iz
        h[13] += b2 * iz
        h[14] += a2 * a5 + b2 * b5
        h[15] += iz * iz
        h[16] += a5 * iz
        h[17] += iz * iz
        h[18] += b5 * iz
        h[19] += a5 * a5 + b5 * b5
    H = [
        [h[0], h[1], h[2], h[3], h[4], h[5]],
        [h[1], h[6], h[7], h[8], h[9], h[10]],
        [h[2], h[7], h[11], h[12], h[13], h[14]],
        [h[3], h[8], h[12], h[15], 0.0, h[16]],
        [h[4], h[9], h[13], 0.0, h[17], h[18]],
        [h[5], h[10], h[14], h[16], h[18], h[19]],
    ]
    return H, [g0, g1, g2, g3, g4, g5]


def _refine(
    R: Mat, t: Vec, P: list[Vec], m: list[Vec], cost: float, iterations: int
) -> tuple[Mat, Vec, float]:
    """Damped Gauss-Newton as ``rpnp._refine`` (same damping, acceptance and stop)."""
    n = len(P)
    for _ in range(iterations):
        H, g = _normal_equations(R, t, P, m)
        for i in range(6):
            H[i][i] += 1e-6 * H[i][i] + 1e-300
        delta = _solve(H, [-gi for gi in g])
        if delta is None:
            break
        predicted = -(g[0] * delta[0] + g[1] * delta[1] + g[2] * delta[2])
        predicted -= g[3] * delta[3] + g[4] * delta[4] + g[5] * delta[5]
        if not predicted > 1e-8 * cost + n * 1e-30:
            break
        R_new = _rodrigues_times(delta[:3], R)
        t_new = [t[0] + delta[3], t[1] + delta[4], t[2] + delta[5]]
        c_new, front = _cost(R_new, t_new, P, m)
        if not (c_new < cost and front):
            break
        R, t, cost = R_new, t_new, c_new
    return R, t, cost


def _spread_ratio(C: Mat) -> tuple[float, float]:
    """As ``rpnp._spread_ratio`` for one scatter matrix (2 × 2 or 3 × 3)."""
    d = len(C)
    tr = sum(C[i][i] for i in range(d))
    fro = sum(C[i][j] * C[i][j] for i in range(d) for j in range(d))
    e2 = max(0.5 * (tr * tr - fro), 0.0)
    return math.sqrt(e2) / (tr if tr > 0.0 else 1.0), tr


def degenerate(
    P: list[Vec], m: list[Vec], rtol: float, coincident_rtol: float
) -> tuple[bool, bool]:
    """Object / image degeneracy tests of ``rpnp._degenerate`` for one problem."""
    n = len(P)
    mu = [sum(p[k] for p in P) / n for k in range(3)]
    C = [[0.0] * 3 for _ in range(3)]
    for p in P:
        d = (p[0] - mu[0], p[1] - mu[1], p[2] - mu[2])
        for i in range(3):
            for j in range(3):
                C[i][j] += d[i] * d[j]
    ratio, tr = _spread_ratio(C)
    size = max(abs(mu[0]), abs(mu[1]), abs(mu[2]), 1.0)
    lim = coincident_rtol * size
    obj = ratio <= rtol or tr <= n * lim * lim
    mu2 = [sum(q[0] for q in m) / n, sum(q[1] for q in m) / n]
    C2 = [[0.0, 0.0], [0.0, 0.0]]
    for q in m:
        d2 = (q[0] - mu2[0], q[1] - mu2[1])
        for i in range(2):
            for j in range(2):
                C2[i][j] += d2[i] * d2[j]
    ratio, tr = _spread_ratio(C2)
    img = ratio <= rtol or tr <= n * coincident_rtol * coincident_rtol
    return obj, img


def solve(
    P_in: np.ndarray, m_in: np.ndarray, refine: bool, iterations: int
) -> tuple[np.ndarray, np.ndarray, float, int]:
    """RPnP on one finite, non-degenerate problem ``P (n, 3)``, ``m (n, 2)``.

    Returns ``R (3, 3)``, ``t (3,)``, the cost (sum of squared reprojection distances)
    and a :class:`PnPStatus` code (OK, BEHIND_CAMERA or NO_SOLUTION).
    """
    Pl: list[Vec] = P_in.tolist()
    ml: list[Vec] = m_in.tolist()
    n = len(Pl)
    no_solution = (
        np.full((3, 3), np.nan),
        np.full(3, np.nan),
        math.inf,
        int(PnPStatus.NO_SOLUTION),
    )

    # Step 2: longest projected edge (first maximum in row-major order, as np.argmax).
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
    P = [Pl[k] for k in order]
    m = [ml[k] for k in order]

    # Step 1: unit rays.
    v = []
    for x, y in m:
        s = 1.0 / math.sqrt(x * x + y * y + 1.0)
        v.append((x * s, y * s, s))
    (v10, v11, v12), (v20, v21, v22) = v[0], v[1]

    # Step 3: the n - 2 P3P quartics (eq. 1-2).
    c0, c1, c2 = v11 * v22 - v12 * v21, v12 * v20 - v10 * v22, v10 * v21 - v11 * v20  # v1 × v2
    l1 = v20 * v10 + v21 * v11 + v22 * v12
    C1s = c0 * c0 + c1 * c1 + c2 * c2
    (p10, p11, p12), (p20, p21, p22) = P[0], P[1]
    e0, e1, e2 = p20 - p10, p21 - p11, p22 - p12
    D1s = e0 * e0 + e1 * e1 + e2 * e2
    if not D1s > 0.0:
        return no_solution
    D7 = [0.0] * 8
    for j in range(2, n):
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

    # Step 4: real roots of F' with F'' > 0 (companion matrix, one Newton step).
    scale = max(abs(c) for c in D7)
    if not scale > 0.0:
        return no_solution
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
    if not xs:
        return no_solution

    # Object axis frame O_a and Q_j = Ro^T (P_j - P0).
    D1 = math.sqrt(D1s)
    (o00, o01, o02), (o10, o11, o12), (o20, o21, o22) = _frame_with_z(e0 / D1, e1 / D1, e2 / D1)
    P00, P01, P02 = 0.5 * (p10 + p20), 0.5 * (p11 + p21), 0.5 * (p12 + p22)
    Q = []
    su = sv = suv = 0.0
    for (q0, q1, q2), (u, vv) in zip(P, m, strict=True):
        d0, d1, d2 = q0 - P00, q1 - P01, q2 - P02
        Q.append(
            (
                d0 * o00 + d1 * o10 + d2 * o20,
                d0 * o01 + d1 * o11 + d2 * o21,
                d0 * o02 + d1 * o12 + d2 * o22,
            )
        )
        su += u
        sv += vv
        suv += u * u + vv * vv
    fn = float(n)

    # Steps 5, 6 and 7 for every root: axis, eq. 3, step-6 reprojection error.
    best_cost = math.inf
    best_pose: tuple[Mat, Vec] | None = None
    for x in xs:
        # Step 5: depths of the axis points by similar triangles.
        d1 = math.sqrt(D1s / (x * x + C1s))
        d2 = d1 * (x + l1)
        z0, z1, z2 = d2 * v20 - d1 * v10, d2 * v21 - d1 * v11, d2 * v22 - d1 * v12
        s = 1.0 / math.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
        Rc = _frame_with_z(z0 * s, z1 * s, z2 * s)
        (k00, k01, k02), (k10, k11, k12), (k20, k21, k22) = Rc
        # Step 6: normal equations of eq. 3 in w = (c, s, tx, ty, tz).
        n00 = n01 = n02 = n03 = n04 = n11 = n12 = n13 = n14 = 0.0
        g0 = g1 = g2 = g3 = g4 = 0.0
        for (qx, qy, qz), (u, vv) in zip(Q, m, strict=True):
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
        w = _solve_eq3(
            n00, n01, n11, (n02, n03, n04), (n12, n13, n14), fn, su, sv, suv, (g0, g1, g2, g3, g4)
        )
        if w is None:
            continue
        rho = math.hypot(w[0], w[1])
        if not rho > 0.0:
            continue
        c, s = w[0] / rho, w[1] / rho
        # R0 = Rc Rz(α) Ro^T, t0 = t - R0 P0.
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
        # Step 7: the root whose step-6 pose has the least reprojection error.
        cost, _ = _cost(R0, t0, P, m)
        if cost < best_cost:
            best_cost, best_pose = cost, (R0, t0)
    if best_pose is None or not math.isfinite(best_cost):
        return no_solution

    # Step 8: normalisation of the selected pose: points on their observed rays at the
    # step-6 depths, least-squares rigid alignment (Umeyama) of the object points.
    R0, t0 = best_pose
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
    cost, front = _cost(R, t, P, m)
    if not math.isfinite(cost):
        return no_solution
    # Step 9 (optional): refinement.
    if refine and iterations > 0:
        R, t, cost = _refine(R, t, P, m, cost, iterations)
        _, front = _cost(R, t, P, m)
    status = PnPStatus.OK if front else PnPStatus.BEHIND_CAMERA
    return np.array(R), np.array(t), cost, int(status)
