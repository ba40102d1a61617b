"""The fast paths of RPnP (issue #17) give the results of the general code they replace.

* :func:`~stent_instantiation.pose.refine.refine_one` (one problem on Python floats)
  against :func:`~stent_instantiation.pose.refine.refine_poses` on a batch of one;
* the polar-decomposition rotation of the batched Umeyama step against the SVD;
* the scalar degeneracy test against the batched one;
* the batched closed form (roots compacted to one row per minimum, step 6 component-major)
  against the scalar path, statuses included, on consistent and inconsistent problems;
* :func:`~stent_instantiation.pose.refine.refine_evaluated` against
  :func:`~stent_instantiation.pose.refine.refine_poses`, the component-wise eq. 3 solve
  against a dense 5 × 5 solve.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from stent_instantiation.pose import (
    LMOptions,
    PnPStatus,
    refine_poses,
    rigid_align,
    rpnp_batch,
    so3,
)
from stent_instantiation.pose import rpnp_batched as batched
from stent_instantiation.pose.refine import project, refine_evaluated, refine_one
from stent_instantiation.pose.rpnp import (
    COINCIDENT_RTOL,
    DEGENERACY_RTOL,
    _degenerate,
    _solve_one,
)
from stent_instantiation.pose.rpnp_scalar import degenerate as degenerate_scalar


def _problems(rng: np.random.Generator, k: int, n: int, noise: float):
    """Stent-like problems (markers on a cylinder 700-800 mm away), perturbed starts."""
    r = rng.uniform(5, 15, (k, 1))
    theta = rng.uniform(0, 2 * np.pi, (k, 1)) + 2 * np.pi * np.arange(n) / n
    P = np.stack([r * np.cos(theta), r * np.sin(theta), rng.uniform(-10, 10, (k, n))], -1)
    R = so3.exp(rng.normal(size=(k, 3)))
    t = np.column_stack([rng.uniform(-20, 20, (k, 2)), rng.uniform(700, 800, k)])
    X = np.einsum("kij,knj->kni", R, P) + t[:, None, :]
    m = X[..., :2] / X[..., 2:3] + rng.normal(0.0, noise, (k, n, 2))
    R0 = so3.exp(rng.normal(0.0, np.radians(2.0), (k, 3))) @ R
    t0 = t + rng.normal(0.0, 3.0, (k, 3))
    return P, m, R0, t0


@pytest.mark.parametrize(("n", "noise"), [(4, 0.0), (5, 1.0 / 3700), (8, 3.0 / 3700)])
@pytest.mark.parametrize("iterations", [1, 5, 20])
def test_refine_one_is_refine_poses_on_floats(n: int, noise: float, iterations: int) -> None:
    rng = np.random.default_rng([30, n, iterations])
    P, m, R0, t0 = _problems(rng, 50, n, noise)
    opts = LMOptions(iterations=iterations)
    for b in range(50):
        ref = refine_poses(R0[b : b + 1], t0[b : b + 1], P[b : b + 1], m[b : b + 1], options=opts)
        one = refine_one(R0[b], t0[b], P[b], m[b], options=opts)
        assert one is not None
        R, t, cost = one
        # Same steps, accepted and stopped alike; only the rounding differs (Cholesky
        # instead of LU, the Jacobian's products in another order).
        np.testing.assert_allclose(R, ref.R[0], rtol=0, atol=1e-12)
        np.testing.assert_allclose(t, ref.t[0], rtol=1e-12, atol=1e-9)
        assert cost == pytest.approx(float(ref.cost[0]), rel=1e-6, abs=1e-24)
        X0 = P[b] @ R0[b].T + t0[b]
        assert cost <= float(np.sum((X0[:, :2] / X0[:, 2:] - m[b]) ** 2))


def test_refine_one_other_options_and_its_fallbacks() -> None:
    rng = np.random.default_rng(31)
    P, m, R0, t0 = _problems(rng, 20, 6, 1.0 / 3700)
    opts = replace(LMOptions(iterations=8), stop_rtol=None, converge_rtol=1e-10, accept_ties=True)
    for b in range(20):
        ref = refine_poses(R0[b : b + 1], t0[b : b + 1], P[b : b + 1], m[b : b + 1], options=opts)
        R, t, _ = refine_one(R0[b], t0[b], P[b], m[b], options=opts)
        np.testing.assert_allclose(R, ref.R[0], atol=1e-12)
        np.testing.assert_allclose(t, ref.t[0], rtol=1e-12, atol=1e-9)
    # Every point on the optical axis: a singular Jacobian, zero residuals; the start
    # is kept, as by refine_poses.
    P_line = np.zeros((5, 3))
    P_line[:, 2] = np.arange(5.0)
    start = np.eye(3), np.array([0.0, 0.0, 100.0])
    R, t, cost = refine_one(*start, P_line, np.zeros((5, 2)))
    ref = refine_poses(start[0][None], start[1][None], P_line[None], np.zeros((1, 5, 2)))
    np.testing.assert_array_equal(R, ref.R[0])
    np.testing.assert_array_equal(t, ref.t[0])
    assert cost == 0.0
    # Not finite: None, the caller takes refine_poses.
    t_nan = np.array([0.0, 0.0, np.nan])
    assert refine_one(R0[0], t_nan, P[0], m[0]) is None
    with pytest.raises(ValueError, match="min_depth"):
        refine_one(R0[0], t0[0], P[0], m[0], options=LMOptions(min_depth=1.0))


def test_polar_rotation_is_the_svd_rotation() -> None:
    rng = np.random.default_rng(32)
    # Cross-covariances of the alignment step: a rotation times an SPD scatter matrix,
    # condition numbers 1 to 1e4.
    k = 500
    R = so3.exp(rng.normal(size=(k, 3)))
    s = 10.0 ** rng.uniform(-2, 2, (k, 3))
    V = so3.exp(rng.normal(size=(k, 3)))
    M = R @ (V * s[:, None, :]) @ np.swapaxes(V, 1, 2)
    Q = batched._polar_rotation(M)
    U, _, Vt = np.linalg.svd(M)
    np.testing.assert_allclose(Q, U @ Vt, rtol=0, atol=1e-13)
    np.testing.assert_allclose(Q, R, rtol=0, atol=1e-13)


def test_align_matches_rigid_align_also_for_reflections_and_planar_points() -> None:
    rng = np.random.default_rng(33)
    k, n = 300, 6
    P = rng.normal(0.0, 10.0, (k, n, 3))
    P[:100, :, 2] *= 1e-9  # (nearly) planar: the SVD branch
    R = so3.exp(rng.normal(size=(k, 3)))
    X = np.einsum("kij,knj->kni", R, P) + rng.normal(0.0, 1.0, (k, 1, 3))
    X = X + rng.normal(0.0, 0.5, X.shape)
    X[100:150] *= np.array([1.0, 1.0, -1.0])  # mirrored targets: det M < 0
    mu = P.mean(axis=1)
    R_fast, t_fast = batched._align(P - mu[:, None, :], mu, X)
    R_ref, t_ref = rigid_align(P, X)
    np.testing.assert_allclose(R_fast, R_ref, rtol=0, atol=1e-12)
    np.testing.assert_allclose(t_fast, t_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.linalg.det(R_fast), 1.0, atol=1e-12)


def test_scalar_degeneracy_test_is_the_batched_one() -> None:
    rng = np.random.default_rng(34)
    k, n = 400, 5
    P = rng.normal(0.0, 10.0, (k, n, 3))
    m = rng.normal(0.0, 0.01, (k, n, 2))
    line = rng.normal(size=(k, 1, 3)) * rng.uniform(-5, 5, (k, n, 1))
    P[:100] = line[:100] + rng.normal(0.0, 10.0, (100, 1, 3))  # collinear objects
    P[100:150] = P[100:150, :1]  # coincident
    m[150:250] = m[150:250, :1] + rng.normal(size=(100, 1, 2)) * rng.uniform(-1, 1, (100, n, 1))
    P[250:300] *= 1e-5  # tiny but not degenerate
    obj, img = _degenerate(P, m)
    assert obj[:150].all() and img[150:250].all() and not obj[250:].any()
    for b in range(k):
        o, i = degenerate_scalar(P[b].tolist(), m[b].tolist(), DEGENERACY_RTOL, COINCIDENT_RTOL)
        assert (o, i) == (bool(obj[b]), bool(img[b])), b


def test_refine_evaluated_is_refine_poses_bit_for_bit() -> None:
    rng = np.random.default_rng(35)
    P, m, R0, t0 = _problems(rng, 300, 6, 1.0 / 3700)
    t0[:20, 2] = -t0[:20, 2]  # starts behind the camera: no step is taken there
    for opts in (LMOptions(), LMOptions(iterations=2), replace(LMOptions(), converge_rtol=1e-9)):
        X, proj = project(R0, t0, P)
        r = proj - m
        cost = np.einsum("bni,bni->b", r, r)
        ref = refine_poses(R0, t0, P, m, options=opts)
        got = refine_evaluated(R0, t0, P, m, X, proj, cost, options=opts)
        np.testing.assert_array_equal(got.R, ref.R)
        np.testing.assert_array_equal(got.t, ref.t)
        np.testing.assert_array_equal(got.cost, ref.cost)
        assert (got.cost[20:] < cost[20:]).all()
    with pytest.raises(ValueError, match="min_depth"):
        refine_evaluated(R0, t0, P, m, X, proj, cost, options=LMOptions(min_depth=1.0))


def test_eq3_solve_is_the_dense_solve() -> None:
    rng = np.random.default_rng(37)
    k, n = 200, 6
    A = rng.normal(size=(k, 2 * n, 5))
    A[:, :, 2:] = 0.0  # the rows of eq. 3: (al, be, 1, 0, -u) and (ga, de, 0, 1, -v)
    u, v = rng.normal(0.0, 0.05, (2, k, n))
    A[:, 0::2, 2], A[:, 0::2, 4] = 1.0, -u
    A[:, 1::2, 3], A[:, 1::2, 4] = 1.0, -v
    rhs = rng.normal(size=(k, 2 * n))
    N = np.swapaxes(A, 1, 2) @ A
    g = np.einsum("kri,kr->ki", A, rhs)
    w_ref = np.linalg.solve(N, g[..., None])[..., 0]
    w, ok = batched._solve_eq3(
        N[:, 0, 0],
        N[:, 0, 1],
        N[:, 1, 1],
        tuple(N[:, 2 + i, 0] for i in range(3)),
        tuple(N[:, 2 + i, 1] for i in range(3)),
        float(n),
        u.sum(1),
        v.sum(1),
        (u * u + v * v).sum(1),
        g[:, 0],
        g[:, 1],
        tuple(g[:, 2 + i] for i in range(3)),
    )
    assert ok.all()
    np.testing.assert_allclose(np.stack(w, axis=-1), w_ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("refine", [True, False])
def test_batched_statuses_and_poses_are_the_scalar_paths(refine: bool) -> None:
    """Consistent problems (several minima each), random inconsistent ones and exact
    ones with a point behind the camera, in one batch: the batched path (compacted
    minima, the behind-camera test from step 8's depths) against the scalar one."""
    rng = np.random.default_rng([38, refine])
    k, n = 300, 5
    P, m, _, _ = _problems(rng, k, n, 1.0 / 3700)
    m[200:250] = rng.normal(0.0, 0.01, (50, n, 2))  # inconsistent correspondences
    # Exact images of points of which the last is behind the camera (z = -6 .. -3).
    X = np.concatenate(
        [
            np.stack([rng.uniform(-3, 3, (50, n - 1)), rng.uniform(-3, 3, (50, n - 1))], -1),
            rng.uniform(8.0, 12.0, (50, n - 1, 1)),
        ],
        axis=-1,
    )
    X = np.concatenate(
        [X, np.column_stack([rng.uniform(-1, 1, (50, 2)), -rng.uniform(3, 6, 50)])[:, None]], 1
    )
    Rb = so3.exp(rng.normal(size=(50, 3)))
    P[250:] = np.einsum("kji,knj->kni", Rb, X)  # X = Rb P
    m[250:] = X[..., :2] / X[..., 2:]
    res = rpnp_batch(P, m, refine=refine)
    seen = set()
    for b in range(k):
        R, t, _, st = _solve_one(P[b], m[b], refine, 5)
        assert res.status[b] == st, b
        seen.add(PnPStatus(int(st)))
        if st == PnPStatus.OK:
            np.testing.assert_allclose(res.R[b], R, atol=1e-9)
            np.testing.assert_allclose(res.t[b], t, rtol=1e-9, atol=1e-9)
            Xb = P[b] @ res.R[b].T + res.t[b]
            assert (Xb[:, 2] > 0.0).all()
        else:
            assert np.isnan(res.R[b]).all()
    assert {PnPStatus.OK, PnPStatus.BEHIND_CAMERA} <= seen
    assert (res.status[250:] == PnPStatus.BEHIND_CAMERA).mean() > 0.5
