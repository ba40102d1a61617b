"""The rotation-vector maths (stent_instantiation.pose.so3)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stent_instantiation.pose import so3


def _vectors(rng: np.random.Generator, angles: np.ndarray) -> np.ndarray:
    axis = rng.normal(size=(len(angles), 3))
    return axis / np.linalg.norm(axis, axis=1, keepdims=True) * angles[:, None]


ANGLES = np.concatenate([[0.0], 10.0 ** np.linspace(-12, 0.45, 400), [np.pi - 1e-9, np.pi]])


def test_exp_is_a_rotation_and_matches_scipy() -> None:
    w = _vectors(np.random.default_rng(0), ANGLES)
    R = so3.exp(w)
    np.testing.assert_allclose(
        R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), R.shape), atol=1e-15
    )
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-15)
    np.testing.assert_allclose(R, Rotation.from_rotvec(w).as_matrix(), atol=1e-15)


def test_exp_is_continuous_at_the_small_angle_cut_off() -> None:
    u = np.array([[0.6, 0.0, 0.8]])
    for cut in (so3.SMALL_ANGLE_RAD, 1e-6):
        below = so3.exp(u * np.nextafter(cut, 0.0), cut)
        above = so3.exp(u * cut, cut)
        np.testing.assert_allclose(below, above, atol=4e-16)
    # Any leading shape, and the series equals the limits 1, 1/2 far below the cut-off.
    w = _vectors(np.random.default_rng(1), ANGLES[:400]).reshape(2, -1, 3)
    np.testing.assert_array_equal(so3.exp(w).reshape(-1, 3, 3), so3.exp(w.reshape(-1, 3)))
    tiny = np.array([1e-10, 2e-10, -3e-10])
    K = so3.hat(tiny)
    np.testing.assert_array_equal(so3.exp(tiny, 1e-9), np.eye(3) + 1.0 * K + 0.5 * (K @ K))


def test_hat_is_the_cross_product() -> None:
    rng = np.random.default_rng(2)
    w, v = rng.normal(size=(10, 3)), rng.normal(size=(10, 3))
    np.testing.assert_allclose(np.einsum("bij,bj->bi", so3.hat(w), v), np.cross(w, v), atol=1e-15)


def test_log_inverts_exp_over_the_whole_range() -> None:
    w = _vectors(np.random.default_rng(3), ANGLES[:-2])
    np.testing.assert_allclose(so3.log(so3.exp(w)), w, rtol=1e-14, atol=1e-17)
    # Near and at π the axis comes from the symmetric part; the rotation is recovered.
    for angle in (np.pi - 1e-3, np.pi - 1e-8, np.pi):
        wp = _vectors(np.random.default_rng(4), np.full(50, angle))
        R = so3.exp(wp)
        back = so3.log(R)
        np.testing.assert_allclose(np.linalg.norm(back, axis=1), angle, atol=1e-14)
        np.testing.assert_allclose(so3.exp(back), R, atol=1e-12)
    assert np.array_equal(so3.log(np.eye(3)), np.zeros(3))


def test_power_scales_the_angle_about_the_same_axis() -> None:
    R = so3.exp(_vectors(np.random.default_rng(5), np.linspace(0.01, 3.0, 40)))
    half = so3.power(R, 0.5)
    np.testing.assert_allclose(half @ half, R, atol=1e-14)
    np.testing.assert_allclose(so3.power(R, -1.0), np.swapaxes(R, 1, 2), atol=1e-14)
    np.testing.assert_allclose(so3.power(R, 0.0), np.broadcast_to(np.eye(3), R.shape), atol=0)


def test_chordal_mean_and_rotation_between() -> None:
    a = 0.3
    Rz = so3.exp(np.array([[0.0, 0.0, a], [0.0, 0.0, -a]]))
    np.testing.assert_allclose(so3.chordal_mean(Rz), np.eye(3), atol=1e-15)
    rng = np.random.default_rng(6)
    u = rng.normal(size=(20, 3))
    v = rng.normal(size=(20, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    R = so3.rotation_between(u, v)
    np.testing.assert_allclose(np.einsum("bij,bj->bi", R, u), v, atol=1e-14)
    with pytest.raises(ValueError, match="opposite"):
        so3.rotation_between(u[:1], -u[:1])
