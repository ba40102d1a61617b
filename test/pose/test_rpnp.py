"""Tests of RPnP, the rigid alignment and the pose metrics (stent_instantiation.pose)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from stent_instantiation.errors import PoseError
from stent_instantiation.geometry.carm import CArm
from stent_instantiation.pose import (
    PnPStatus,
    reprojection_error_px,
    reprojection_errors_normalized,
    rigid_align,
    rms,
    rotation_error_rad,
    rpnp,
    rpnp_batch,
    rpnp_each,
    translation_error,
)

F_PX = 3700.0  # the stent bench's focal length (pixels)


def random_rotations(rng: np.random.Generator, k: int) -> np.ndarray:
    """``(k, 3, 3)`` uniformly distributed rotations (normalised Gaussian quaternions)."""
    q = rng.normal(size=(k, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def stent_problems(rng: np.random.Generator, k: int, n: int = 5):
    """Markers on a cylinder (radius 5-15 mm, heights 0-20 mm), 700-800 mm from the source.

    Returns object points (k, n, 3) mm, camera points (k, n, 3) mm, R (k, 3, 3), t (k, 3).
    """
    r = rng.uniform(5, 15, (k, 1))
    theta = rng.uniform(0, 2 * np.pi, (k, 1)) + 2 * np.pi * np.arange(n) / n
    theta = theta + rng.uniform(-np.pi / (2 * n), np.pi / (2 * n), (k, n))
    P = np.stack([r * np.cos(theta), r * np.sin(theta), rng.uniform(0, 20, (k, n)) - 10], -1)
    R = random_rotations(rng, k)
    direction = np.stack([rng.uniform(-0.03, 0.03, k), rng.uniform(-0.03, 0.03, k), np.ones(k)], 1)
    t = direction / np.linalg.norm(direction, axis=1, keepdims=True) * rng.uniform(700, 800, (k, 1))
    X = np.einsum("kij,knj->kni", R, P) + t[:, None, :]
    return P, X, R, t


def generic_problems(rng: np.random.Generator, k: int, n: int):
    """Points uniform in [-2, 2]² × [4, 8] in the camera frame (Li et al.'s set-up)."""
    X = np.stack(
        [rng.uniform(-2, 2, (k, n)), rng.uniform(-2, 2, (k, n)), rng.uniform(4, 8, (k, n))], -1
    )
    R = random_rotations(rng, k)
    t = X.mean(axis=1)
    P = np.einsum("kji,knj->kni", R, X - t[:, None, :])  # R^T (X - t)
    return P, X, R, t


def project(X: np.ndarray) -> np.ndarray:
    return X[..., :2] / X[..., 2:3]


# ----------------------------------------------------------------------------- noise-free


@pytest.mark.parametrize("kind", ["generic", "stent"])
def test_noise_free_batch_is_exact(kind: str) -> None:
    rng = np.random.default_rng(10)
    for n in [4, 5, 6, 7, 8, 10, 12, 15, 20]:
        gen = stent_problems if kind == "stent" else generic_problems
        P, X, R, t = gen(rng, 1000, n)
        res = rpnp_batch(P, project(X))
        assert (res.status == PnPStatus.OK).all(), (n, np.bincount(res.status))
        rot = np.degrees(rotation_error_rad(res.R, R))
        _, rel = translation_error(res.t, t)
        assert rot.max() < 1e-6, (n, rot.max())
        assert rel.max() < 1e-9, (n, rel.max())
        assert res.reprojection_rms.max() < 1e-12


@pytest.mark.parametrize("kind", ["generic", "stent"])
def test_noise_free_single_is_exact(kind: str) -> None:
    rng = np.random.default_rng(11)
    for n in [4, 5, 6, 9, 12, 13, 20]:  # 13 and 20 take the vectorised path
        gen = stent_problems if kind == "stent" else generic_problems
        P, X, R, t = gen(rng, 60, n)
        m = project(X)
        for b in range(60):
            Rb, tb = rpnp(P[b], m[b])
            assert math.degrees(rotation_error_rad(Rb, R[b])) < 1e-6
            assert translation_error(tb, t[b])[1] < 1e-9
            np.testing.assert_allclose(Rb @ Rb.T, np.eye(3), atol=1e-14)
            assert np.linalg.det(Rb) == pytest.approx(1.0, abs=1e-14)


def test_published_algorithm_without_refinement() -> None:
    """RPnP's closed form (steps 1-8, no Gauss-Newton) alone is exact on noise-free data."""
    rng = np.random.default_rng(12)
    for gen, tol_deg, tol_rel in [(generic_problems, 1e-6, 1e-9), (stent_problems, 1e-6, 1e-9)]:
        for n in [4, 5, 6, 8, 12, 20]:
            P, X, R, t = gen(rng, 1000, n)
            res = rpnp_batch(P, project(X), refine=False)
            assert res.ok.all()
            assert np.degrees(rotation_error_rad(res.R, R)).max() < tol_deg
            assert translation_error(res.t, t)[1].max() < tol_rel
            Rs, _ts = rpnp(P[0], project(X[0]), refine=False)
            np.testing.assert_allclose(Rs, res.R[0], atol=1e-12)
            Rz, _tz = rpnp(P[0], project(X[0]), refine_iterations=0)
            np.testing.assert_array_equal(Rz, Rs)


# ----------------------------------------------------------------------------- noisy, vs OpenCV


def sqpnp(P: np.ndarray, uv: np.ndarray, K: np.ndarray) -> np.ndarray:
    ok, rvec, _ = cv2.solvePnP(P, uv, K, None, flags=cv2.SOLVEPNP_SQPNP)
    assert ok
    return cv2.Rodrigues(rvec)[0]


@pytest.mark.parametrize(
    ("kind", "n", "sigma"), [("stent", 5, 0.5), ("stent", 8, 1.0), ("generic", 6, 1.0)]
)
def test_noisy_accuracy_matches_sqpnp(kind: str, n: int, sigma: float) -> None:
    rng = np.random.default_rng(13)
    f = F_PX if kind == "stent" else 800.0
    gen = stent_problems if kind == "stent" else generic_problems
    P, X, R, _t = gen(rng, 300, n)
    uv = project(X) * f + rng.normal(0.0, sigma, (300, n, 2))
    res = rpnp_batch(P, uv / f)
    assert res.ok.all()
    ours = np.degrees(rotation_error_rad(res.R, R))
    K = np.array([[f, 0, 0], [0, f, 0], [0, 0, 1.0]])
    theirs = np.degrees([rotation_error_rad(sqpnp(P[b], uv[b], K), R[b]) for b in range(300)])
    med_ours, med_theirs = np.median(ours), np.median(theirs)
    # With the refinement: the maximum-likelihood pose, as good as SQPnP's or better.
    assert med_ours < 1.03 * med_theirs, (med_ours, med_theirs)
    assert med_ours > 0.8 * med_theirs  # same order: both near the noise floor
    # The reported rms is the image residual: n rms² / (sigma / f)² ~ chi² with 2n - 6 dof.
    chi2 = n * res.reprojection_rms**2 / (sigma / f) ** 2
    assert 0.85 * (2 * n - 6) < np.mean(chi2) < 1.15 * (2 * n - 6)
    # The published closed form alone: within 15 % of SQPnP (the criterion), and
    # the refinement does not make it worse.
    res0 = rpnp_batch(P, uv / f, refine=False)
    assert res0.ok.all()
    med_paper = np.median(np.degrees(rotation_error_rad(res0.R, R)))
    assert med_paper < 1.15 * med_theirs, (med_paper, med_theirs)
    assert med_ours <= med_paper * 1.001


def test_batched_equals_single() -> None:
    rng = np.random.default_rng(14)
    for n in [4, 5, 6, 9, 12, 16]:
        for gen, f in [(stent_problems, F_PX), (generic_problems, 800.0)]:
            P, X, _, _ = gen(rng, 40, n)
            m = project(X) + rng.normal(0.0, 1.0 / f, (40, n, 2))
            for refine in [True, False]:
                res = rpnp_batch(P, m, refine=refine)
                for b in range(40):
                    Rb, tb = rpnp(P[b], m[b], refine=refine)
                    np.testing.assert_allclose(Rb, res.R[b], atol=1e-9)
                    np.testing.assert_allclose(tb, res.t[b], rtol=1e-9, atol=1e-9)
                    e = rms(reprojection_errors_normalized(Rb, tb, P[b], m[b]))
                    assert e == pytest.approx(res.reprojection_rms[b], rel=1e-6)


def test_batch_of_one_empty_and_order_independence() -> None:
    rng = np.random.default_rng(15)
    P, X, _, _ = stent_problems(rng, 6, 5)
    m = project(X)
    res = rpnp_batch(P, m)
    one = rpnp_batch(P[2:3], m[2:3])
    np.testing.assert_allclose(one.R[0], res.R[2], atol=1e-12)
    empty = rpnp_batch(np.zeros((0, 5, 3)), np.zeros((0, 5, 2)))
    assert empty.R.shape == (0, 3, 3) and len(empty) == 0
    perm = rng.permutation(5)
    Rp, tp = rpnp(P[0][perm], m[0][perm])
    np.testing.assert_allclose(Rp, res.R[0], atol=1e-9)
    np.testing.assert_allclose(tp, res.t[0], atol=1e-7)


def test_each_solves_problems_of_any_size_by_the_fastest_path() -> None:
    rng = np.random.default_rng(17)
    sizes = [4, 5, 5, 6, 13, 13, 14, 3]
    Ps, ms = [], []
    for n in sizes:
        P, X, _, _ = stent_problems(rng, 1, n)
        Ps.append(P[0])
        ms.append(project(X)[0] + rng.normal(0.0, 1.0 / F_PX, (n, 2)))
    ms[3] = ms[3].copy()
    ms[3][2] = np.nan  # a lone problem with a NaN: its status, as in a batch
    res = rpnp_each(Ps, ms)
    assert res.status.tolist() == [0, 0, 0, PnPStatus.NON_FINITE, 0, 0, 0, PnPStatus.TOO_FEW_POINTS]
    # Lone problems (n = 4, 14) are exactly rpnp's; groups (n = 5, 13) exactly rpnp_batch's.
    for i in (0, 6):
        R, t = rpnp(Ps[i], ms[i])
        np.testing.assert_array_equal(res.R[i], R)
        np.testing.assert_array_equal(res.t[i], t)
    for rows in ([1, 2], [4, 5]):
        batch = rpnp_batch(np.stack([Ps[r] for r in rows]), np.stack([ms[r] for r in rows]))
        np.testing.assert_array_equal(res.R[rows], batch.R)
        np.testing.assert_array_equal(res.reprojection_rms[rows], batch.reprojection_rms)
    assert np.isnan(res.R[[3, 7]]).all()
    e = rms(reprojection_errors_normalized(res.R[0], res.t[0], Ps[0], ms[0]))
    assert e == pytest.approx(res.reprojection_rms[0], rel=1e-9)
    assert len(rpnp_each([], [])) == 0
    with pytest.raises(PoseError, match="image point sets"):
        rpnp_each(Ps[:2], ms[:1])
    with pytest.raises(PoseError, match="points_object"):
        rpnp_each([Ps[0][:, :2]], [ms[0]])


# ----------------------------------------------------------------------------- bad input


def good_problem(n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    P, X, _, _ = generic_problems(np.random.default_rng(16), 1, n)
    return P[0], project(X)[0]


def test_too_few_points() -> None:
    P, m = good_problem(3)
    with pytest.raises(PoseError, match=r"points_normalized has 3 points; RPnP needs n >= 4"):
        rpnp(P, m)
    res = rpnp_batch(P[None], m[None])
    assert res.status[0] == PnPStatus.TOO_FEW_POINTS
    assert np.isnan(res.R).all() and np.isnan(res.t).all() and np.isnan(res.reprojection_rms).all()


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite(bad: float) -> None:
    P, m = good_problem()
    P2 = P.copy()
    P2[2, 1] = bad
    with pytest.raises(PoseError, match=r"points_object contains non-finite .* index 2"):
        rpnp(P2, m)
    m2 = m.copy()
    m2[4, 0] = bad
    with pytest.raises(PoseError, match=r"points_normalized contains non-finite .* index 4"):
        rpnp(P, m2)
    Pb = np.stack([P, P2, P])
    mb = np.stack([m, m, m2])
    res = rpnp_batch(Pb, mb)
    assert list(res.status) == [PnPStatus.OK, PnPStatus.NON_FINITE, PnPStatus.NON_FINITE]
    assert np.isnan(res.R[1:]).all() and np.isnan(res.t[1:]).all()
    R0, _t0 = rpnp(P, m)
    np.testing.assert_allclose(res.R[0], R0, atol=1e-12)


def test_shapes() -> None:
    P, m = good_problem()
    with pytest.raises(PoseError, match=r"points_object must have shape \(n, 3\)"):
        rpnp(P[:, :2], m)
    with pytest.raises(PoseError, match=r"points_normalized must have shape \(n, 2\)"):
        rpnp(P, np.hstack([m, m]))
    with pytest.raises(PoseError, match=r"do not correspond"):
        rpnp(P, m[:5])
    with pytest.raises(PoseError, match=r"points_object must have shape \(n, 3\)"):
        rpnp(P[None], m)
    with pytest.raises(PoseError, match=r"points_object must have shape \(B, n, 3\)"):
        rpnp_batch(P, m)
    with pytest.raises(PoseError, match=r"do not correspond"):
        rpnp_batch(np.stack([P, P]), np.stack([m, m, m]))
    with pytest.raises(PoseError, match=r"do not correspond"):
        rpnp_batch(P[None], m[None, :5])


def test_degenerate_image() -> None:
    P, m = good_problem()
    line = np.stack([np.linspace(-0.2, 0.3, 6), 0.5 * np.linspace(-0.2, 0.3, 6) + 0.01], 1)
    near = line + np.array([[0, 0], [0, 1e-7], [0, -1e-7], [0, 0], [0, 2e-7], [0, 0]])
    same = np.full((6, 2), 0.1)
    for bad in (line, near, same):
        with pytest.raises(PoseError, match=r"points_normalized are coincident or .*collinear"):
            rpnp(P, bad)
    res = rpnp_batch(np.stack([P] * 4), np.stack([line, near, same, m]))
    assert list(res.status[:3]) == [PnPStatus.DEGENERATE_IMAGE] * 3
    assert res.status[3] == PnPStatus.OK
    assert np.isnan(res.R[:3]).all()


def test_degenerate_object() -> None:
    P, m = good_problem()
    d = np.array([1.0, 2.0, -0.5])
    line = np.outer(np.linspace(-3, 3, 6), d) + 4.0
    near = line + 1e-6 * np.random.default_rng(17).normal(size=line.shape)
    same = np.tile([1.0, 2.0, 3.0], (6, 1))
    for bad in (line, near, same):
        with pytest.raises(PoseError, match=r"points_object are coincident or .*collinear"):
            rpnp(bad, m)
    res = rpnp_batch(np.stack([line, near, same, P]), np.stack([m] * 4))
    assert list(res.status) == [PnPStatus.DEGENERATE_OBJECT] * 3 + [PnPStatus.OK]
    # Coplanar objects are fine (RPnP handles planar targets).
    rng = np.random.default_rng(18)
    Pl = np.hstack([rng.uniform(-1, 1, (6, 2)), np.zeros((6, 1))])
    R = random_rotations(rng, 1)[0]
    X = Pl @ R.T + [0.1, -0.2, 5.0]
    Rp, _tp = rpnp(Pl, project(X))
    assert rotation_error_rad(Rp, R) < 1e-10


def test_behind_camera() -> None:
    """A point behind the focal spot: the exact pose is found and flagged, not returned."""
    P = np.array(
        [[-3, -2, 10], [3, -2, 10.5], [2.5, 3, 9], [-2.5, 2.5, 11], [0.5, 0.2, 8], [0.4, 0.6, -6.0]]
    )
    X = P.copy()  # R = I, t = 0: the last point is behind the camera (z = -6)
    m = project(X)
    with pytest.raises(PoseError, match=r"at or behind the camera"):
        rpnp(P, m)
    res = rpnp_batch(P[None], m[None])
    assert res.status[0] == PnPStatus.BEHIND_CAMERA
    assert np.isnan(res.R).all()
    res0 = rpnp_batch(P[None], m[None], refine=False)
    assert res0.status[0] == PnPStatus.BEHIND_CAMERA


def test_no_solution() -> None:
    """Inconsistent data: the two farthest image points share one object point."""
    P, m = good_problem()
    i, j = np.unravel_index(np.argmax(((m[:, None] - m[None]) ** 2).sum(-1)), (len(m), len(m)))
    P = P.copy()
    P[j] = P[i]
    with pytest.raises(PoseError, match=r"no valid solution"):
        rpnp(P, m)
    assert rpnp_batch(P[None], m[None]).status[0] == PnPStatus.NO_SOLUTION


# ----------------------------------------------------------------------------- rigid_align


def horn(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Independent reference: Horn's (1987) unit-quaternion solution (always a rotation)."""
    S = (target - target.mean(0)).T @ (source - source.mean(0))  # S[i, j] = Σ t_i s_j
    Sxx, Sxy, Sxz, Syx, Syy, Syz, Szx, Szy, Szz = S.ravel()
    N = np.array(
        [
            [Sxx + Syy + Szz, Szy - Syz, Sxz - Szx, Syx - Sxy],
            [Szy - Syz, Sxx - Syy - Szz, Sxy + Syx, Szx + Sxz],
            [Sxz - Szx, Sxy + Syx, -Sxx + Syy - Szz, Syz + Szy],
            [Syx - Sxy, Szx + Sxz, Syz + Szy, -Sxx - Syy + Szz],
        ]
    )
    w, x, y, z = np.linalg.eigh(N)[1][:, -1]
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def test_rigid_align_known_transform_and_noise() -> None:
    rng = np.random.default_rng(19)
    Rs = random_rotations(rng, 20)
    for R in Rs:
        src = rng.normal(size=(8, 3)) * 10
        t = rng.normal(size=3) * 100
        dst = src @ R.T + t
        Re, te = rigid_align(src, dst)
        assert rotation_error_rad(Re, R) < 1e-12
        np.testing.assert_allclose(te, t, atol=1e-10)
        noisy = dst + rng.normal(size=dst.shape) * 0.5
        Rn, tn = rigid_align(noisy * 0 + src, noisy)
        np.testing.assert_allclose(Rn, horn(src, noisy), atol=1e-10)
        res_est = np.sum((noisy - src @ Rn.T - tn) ** 2)
        res_true = np.sum((noisy - src @ R.T - t) ** 2)
        assert res_est <= res_true  # the least-squares optimum
        assert rotation_error_rad(Rn, R) < 0.1


def test_rigid_align_reflection_case() -> None:
    rng = np.random.default_rng(20)
    src = rng.normal(size=(10, 3))
    mirror = src * [-1.0, 1.0, 1.0]  # best orthogonal fit is a reflection
    R, _t = rigid_align(src, mirror)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
    np.testing.assert_allclose(R, horn(src, mirror), atol=1e-10)  # best rotation
    # Noisy coplanar points, where the unconstrained SVD solution can flip.
    flat = np.hstack([rng.normal(size=(12, 2)), np.zeros((12, 1))])
    Rt = random_rotations(rng, 1)[0]
    target = flat @ Rt.T + rng.normal(size=(12, 3)) * 0.05
    R2, _ = rigid_align(flat, target)
    assert np.linalg.det(R2) == pytest.approx(1.0)
    np.testing.assert_allclose(R2, horn(flat, target), atol=1e-10)


def test_rigid_align_batched_weights_and_errors() -> None:
    rng = np.random.default_rng(21)
    src = rng.normal(size=(5, 7, 3))
    Rt = random_rotations(rng, 5)
    dst = np.einsum("bij,bnj->bni", Rt, src) + rng.normal(size=(5, 1, 3))
    dst = dst + rng.normal(size=dst.shape) * 0.01
    R, t = rigid_align(src, dst)
    assert R.shape == (5, 3, 3) and t.shape == (5, 3)
    for b in range(5):
        Rb, tb = rigid_align(src[b], dst[b])
        np.testing.assert_allclose(R[b], Rb, atol=1e-13)
        np.testing.assert_allclose(t[b], tb, atol=1e-13)
    # Weights: zero weight on an outlier ignores it.
    s, d = src[0], np.einsum("ij,nj->ni", Rt[0], src[0])
    d[3] += 50.0
    w = np.ones(7)
    w[3] = 0.0
    Rw, _ = rigid_align(s, d, weights=w)
    assert rotation_error_rad(Rw, Rt[0]) < 1e-12
    with pytest.raises(PoseError, match=r"source has 2 points"):
        rigid_align(s[:2], d[:2])
    with pytest.raises(PoseError, match=r"collinear"):
        rigid_align(np.outer(np.arange(5.0), [1, 2, 3]), d[:5])
    with pytest.raises(PoseError, match=r"target has shape"):
        rigid_align(s, d[:6])
    with pytest.raises(PoseError, match=r"non-finite"):
        rigid_align(s, d * np.nan)
    with pytest.raises(PoseError, match=r"weights"):
        rigid_align(s, d, weights=-w)


# ----------------------------------------------------------------------------- metrics


def test_metrics() -> None:
    rng = np.random.default_rng(22)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R0 = random_rotations(rng, 1)[0]
    for angle in [0.0, 1e-9, 0.3, 2.0, math.pi]:
        Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        dR = np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx
        assert rotation_error_rad(dR @ R0, R0) == pytest.approx(angle, abs=1e-12)
    batch = rotation_error_rad(np.stack([R0, R0]), np.stack([R0, R0]))
    assert batch.shape == (2,)
    a, r = translation_error([3.0, 4.0, 120.0], [0.0, 0.0, 120.0])
    assert (a, r) == (pytest.approx(5.0), pytest.approx(5.0 / 120.0))
    carm = CArm.from_dict(
        {
            "source_to_detector_mm": 1000.0,
            "source_to_isocenter_mm": 700.0,
            "pixel_spacing_mm": [0.5, 0.25],
            "image_size_px": [400, 300],
        }
    )
    P = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10]])
    t = np.array([1.0, 2.0, 700.0])
    uv = np.array([[1.0 / 700 * 2000 + 199.5, 2.0 / 700 * 4000 + 149.5]] * 4)
    err = reprojection_error_px(np.eye(3), t, P, uv, carm)
    assert err[0] == pytest.approx(0.0, abs=1e-12)
    assert err[1] == pytest.approx(10.0 / 700 * 2000)
    assert err[2] == pytest.approx(10.0 / 700 * 4000)
    expected3 = math.hypot(1 / 710 * 2000 - 1 / 700 * 2000, 2 / 710 * 4000 - 2 / 700 * 4000)
    assert err[3] == pytest.approx(expected3)
