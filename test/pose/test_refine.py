"""The one pose refinement (stent_instantiation.pose.refine)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from stent_instantiation.pose import LMOptions, ScalePrior, refine_poses, rotation_error_rad, so3

F_PX = 3700.0


def stent_problems(rng: np.random.Generator, k: int, n: int):
    """Markers on cylinders (radius 5-15 mm, heights ±10 mm), 700-800 mm from the source."""
    r = rng.uniform(5, 15, (k, 1))
    theta = rng.uniform(0, 2 * np.pi, (k, 1)) + 2 * np.pi * np.arange(n) / n
    P = np.stack([r * np.cos(theta), r * np.sin(theta), rng.uniform(-10, 10, (k, n))], -1)
    R = so3.exp(rng.normal(size=(k, 3)))
    t = np.column_stack([rng.uniform(-20, 20, (k, 2)), rng.uniform(700, 800, k)])
    X = np.einsum("kij,knj->kni", R, P) + t[:, None, :]
    return P, X, R, t


def project(X: np.ndarray) -> np.ndarray:
    return X[..., :2] / X[..., 2:3]


def _perturbed(rng: np.random.Generator, k: int, n: int = 5, deg: float = 2.0, mm: float = 5.0):
    """Stent problems and starting poses off the truth by about ``deg`` and ``mm``."""
    P, X, R, t = stent_problems(rng, k, n)
    R0 = so3.exp(rng.normal(0.0, np.radians(deg), (k, 3))) @ R
    t0 = t + rng.normal(0.0, mm, (k, 3))
    return P, project(X), R, t, R0, t0


def test_noise_free_starts_converge_to_the_truth() -> None:
    rng = np.random.default_rng(20)
    P, m, R, t, R0, t0 = _perturbed(rng, 200)
    res = refine_poses(R0, t0, P, m, options=LMOptions(iterations=20))
    assert np.degrees(rotation_error_rad(res.R, R)).max() < 1e-8
    assert np.abs(res.t - t).max() < 1e-6
    assert res.cost.max() < 1e-20 and res.residuals is None
    # The inputs are never written to.
    assert not np.shares_memory(res.R, R0) and not np.shares_memory(res.t, t0)


def test_cost_never_rises_and_stopped_problems_keep_their_pose() -> None:
    rng = np.random.default_rng(21)
    P, m, _, _, R0, t0 = _perturbed(rng, 100, deg=10.0, mm=30.0)
    m = m + rng.normal(0.0, 1.0 / F_PX, m.shape)
    start = refine_poses(R0, t0, P, m, options=LMOptions(iterations=0))
    assert np.array_equal(start.R, R0) and not np.shares_memory(start.R, R0)
    prev = start.cost
    for it in range(1, 6):
        res = refine_poses(R0, t0, P, m, options=LMOptions(iterations=it))
        assert (res.cost <= prev).all()
        prev = res.cost
    # One problem at a time gives the same numbers as the batch (the active set).
    one = refine_poses(R0[7:8], t0[7:8], P[7:8], m[7:8])
    full = refine_poses(R0, t0, P, m)
    np.testing.assert_array_equal(one.R[0], full.R[7])
    assert refine_poses(R0[:0], t0[:0], P[:0], m[:0]).R.shape == (0, 3, 3)


def test_pixels_and_weights() -> None:
    rng = np.random.default_rng(22)
    P, m, R, _, R0, t0 = _perturbed(rng, 50, n=6)
    outlier = m.copy()
    outlier[:, 5] += 40.0 / F_PX
    w = np.ones(P.shape[:2])
    w[:, 5] = 0.0  # the outlier does not count
    opts = LMOptions(iterations=20, stop_rtol=None)
    res = refine_poses(R0, t0, P, outlier, weights=w, focal=F_PX, options=opts)
    assert np.degrees(rotation_error_rad(res.R, R)).max() < 1e-8
    # Pixels: the same minimum, the cost scaled by f².
    noisy = m + rng.normal(0.0, 1.0 / F_PX, m.shape)
    a = refine_poses(R0, t0, P, noisy, options=opts)
    b = refine_poses(R0, t0, P, noisy, focal=(F_PX, F_PX), options=opts)
    np.testing.assert_allclose(b.R, a.R, atol=1e-9)
    np.testing.assert_allclose(b.cost, a.cost * F_PX**2, rtol=1e-6)


def test_a_step_behind_the_camera_or_uphill_is_refused_or_halved() -> None:
    rng = np.random.default_rng(23)
    P, m, _, _, R0, t0 = _perturbed(rng, 20)
    far = t0.copy()
    far[:, 2] = 1.0  # the start puts markers behind the focal spot
    res = refine_poses(R0, far, P, m, options=LMOptions(iterations=3, min_depth=1e-6))
    X = np.einsum("bij,bnj->bni", res.R, P) + res.t[:, None]
    behind = ~((np.einsum("bij,bnj->bni", R0, P) + far[:, None])[..., 2].min(axis=1) > 0)
    assert ((X[..., 2] > 1e-6).all(axis=1) | behind).all()
    # A damping that makes every full step overshoot: halving still lowers the cost.
    wild = LMOptions(iterations=1, damping=-0.9, stop_rtol=None)
    full = refine_poses(R0, t0, P, m, options=wild)
    halved = refine_poses(R0, t0, P, m, options=replace(wild, halvings=8))
    start = refine_poses(R0, t0, P, m, options=LMOptions(iterations=0)).cost
    assert (halved.cost <= full.cost).all() and (halved.cost < start).sum() > (
        full.cost < start
    ).sum()


def test_scale_prior_recovers_a_compressed_segment_and_keeps_its_normal_matrix() -> None:
    rng = np.random.default_rng(24)
    P, _, R, t, R0, t0 = _perturbed(rng, 4, n=6, deg=1.0, mm=2.0)
    s = np.full(4, 0.9)  # one compression: the prior costs nothing at the truth
    X = np.einsum("bij,bnj->bni", R, P * np.stack([s, s, np.ones(4)], 1)[:, None]) + t[:, None]
    prior = ScalePrior(np.zeros(4), 0.0, 0.02, None, (np.log(0.6), np.log(1.4)))
    opts = LMOptions(iterations=30, stop_rtol=None, converge_rtol=1e-12, halvings=5)
    res = refine_poses(R0, t0, P, project(X), focal=F_PX, scale=prior, options=opts)
    np.testing.assert_allclose(np.exp(res.log_scale), s, atol=1e-6)
    assert res.normal_matrix.shape == (4, 7, 7) and res.residuals.shape == (4, 6, 2)
    assert res.log_graft_scale == pytest.approx(np.log(s).mean(), abs=1e-3)
    with pytest.raises(ValueError, match="stop_rtol"):
        refine_poses(R0, t0, P, project(X), scale=prior)


def test_singular_normal_equations() -> None:
    rng = np.random.default_rng(25)
    P, m, _, _, R0, t0 = _perturbed(rng, 3)
    zero = np.zeros(P.shape[:2])  # no residual at all: H is the damping floor only
    opts = LMOptions(iterations=2, damping_floor=0.0, stop_rtol=None)
    res = refine_poses(R0, t0, P, m, weights=zero, options=opts)  # pseudo-inverse: no step
    np.testing.assert_array_equal(res.R, R0)
    with pytest.raises(np.linalg.LinAlgError):
        refine_poses(R0, t0, P, m, weights=zero, options=replace(opts, pinv_fallback=False))
