"""Radial scale: joint estimation with the segment poses, and its use in the shape."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stent_instantiation.geometry.carm import load_carm, project_points
from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.mesh import build_mesh
from stent_instantiation.io.resources import config_dir
from stent_instantiation.pipeline import Instantiator, InstantiatorConfig
from stent_instantiation.pose import rpnp
from stent_instantiation.pose.radial_scale import (
    RadialScaleConfig,
    RadialScaleError,
    estimate_radial_scale,
)
from stent_instantiation.shape.builder import ShapeBuilder
from stent_instantiation.sim.deployment import DeploymentParams, deploy

CONFIG = config_dir()
EXACT = RadialScaleConfig(graft_sigma=None)


@pytest.fixture(scope="module")
def thoracic():
    design = load_design(CONFIG / "designs" / "thoracic.yaml")
    n = len(design.segments)
    P = np.stack([design.segment_markers_local(i) for i in range(n)])
    return design, P


def _poses(n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Segments stacked along the image's v axis, 785 mm away, axes roughly along v."""
    R = Rotation.from_rotvec(np.array([np.pi / 2, 0, 0]) + rng.normal(0, 0.2, (n, 3)))
    t = np.column_stack([rng.normal(0, 10, n), np.linspace(-80, 80, n), 785 + rng.normal(0, 5, n)])
    return R.as_matrix(), t


def _observe(R, t, P, scale):
    S = np.stack([scale, scale, np.ones_like(scale)], axis=1)[:, None, :]
    X = np.einsum("nij,nmj->nmi", R, P * S) + t[:, None]
    return X[..., :2] / X[..., 2:]


def _rpnp_all(P, xy):
    out = [rpnp(P[i], xy[i]) for i in range(len(P))]
    return np.array([o[0] for o in out]), np.array([o[1] for o in out])


def test_exact_compressed_segments_are_recovered(thoracic) -> None:
    _, P = thoracic
    rng = np.random.default_rng(0)
    R, t = _poses(len(P), rng)
    scale = np.full(len(P), 0.9)
    xy = _observe(R, t, P, scale)
    R0, t0 = _rpnp_all(P, xy)
    # Rigid RPnP reads the compressed rings as farther ones (tens of mm).
    assert np.abs(t0[:, 2] - t[:, 2]).mean() > 30.0
    res = estimate_radial_scale(
        R0, t0, P, xy, np.ones(P.shape[:2], bool), (3900.0, 3900.0), config=EXACT
    )
    np.testing.assert_allclose(res.scale, 0.9, atol=1e-6)
    assert abs(res.graft_scale - 0.9) < 1e-6
    np.testing.assert_allclose(res.t, t, atol=1e-4)
    np.testing.assert_allclose(res.R, R, atol=1e-7)
    assert res.refined.all() and np.all(res.rms_px < 1e-6)


def test_uncompressed_exact_data_keep_the_rpnp_pose(thoracic) -> None:
    _, P = thoracic
    rng = np.random.default_rng(1)
    R, t = _poses(len(P), rng)
    xy = _observe(R, t, P, np.ones(len(P)))
    R0, t0 = _rpnp_all(P, xy)
    res = estimate_radial_scale(R0, t0, P, xy, np.ones(P.shape[:2], bool), (3900.0, 3900.0))
    np.testing.assert_allclose(res.scale, 1.0, atol=1e-7)
    np.testing.assert_allclose(res.t, t, atol=1e-5)


def test_noise_depth_error_shrinks_and_sparse_segments_take_the_graft_scale(thoracic) -> None:
    _, P = thoracic
    rng = np.random.default_rng(2)
    R, t = _poses(len(P), rng)
    scale = 0.9 + rng.normal(0, 0.01, len(P))
    xy = _observe(R, t, P, scale) + rng.normal(0, 0.5 / 3900.0, (*P.shape[:2], 2))
    R0, t0 = _rpnp_all(P, xy)
    seen = np.ones(P.shape[:2], bool)
    seen[3, 1:] = False  # one marker only: not refined
    res = estimate_radial_scale(R0, t0, P, xy, seen, (3900.0, 3900.0))
    good = np.arange(len(P)) != 3
    err_before = np.abs(t0[good, 2] - t[good, 2]).mean()
    err_after = np.abs(res.t[good, 2] - t[good, 2]).mean()
    assert err_after < 0.2 * err_before
    assert np.abs(res.scale[good] - scale[good]).max() < 0.03
    assert not res.refined[3] and res.scale[3] == pytest.approx(res.graft_scale)
    np.testing.assert_array_equal(res.t[3], t0[3])
    assert np.isnan(res.rms_px[3])


def test_bad_input_is_rejected(thoracic) -> None:
    _, P = thoracic
    n = len(P)
    with pytest.raises(RadialScaleError, match="observed_xy"):
        estimate_radial_scale(
            np.tile(np.eye(3), (n, 1, 1)),
            np.zeros((n, 3)),
            P,
            np.zeros((n, 4, 2)),
            np.ones(P.shape[:2], bool),
            (1.0, 1.0),
        )
    with pytest.raises(RadialScaleError, match="segment_sigma"):
        RadialScaleConfig(segment_sigma=0.0)
    with pytest.raises(RadialScaleError, match="min_scale"):
        RadialScaleConfig(min_scale=1.2)


def test_shape_places_points_at_the_scaled_radius(thoracic) -> None:
    design, _ = thoracic
    n = len(design.segments)
    builder = ShapeBuilder(design)
    R = np.tile(np.eye(3), (n, 1, 1))
    t = np.column_stack([np.zeros(n), np.zeros(n), [s.center_height_mm for s in design.segments]])
    scale = np.linspace(0.85, 1.0, n)
    shape = builder.build(R, t, ["ok"] * n, scale)
    ref = builder.reference_mesh.graft.vertices
    got = shape.mesh.graft.vertices
    owner, frac = design.locate_heights(ref[:, 2])
    expect = np.ones(len(ref))
    inside = owner >= 0
    expect[inside] = scale[owner[inside]]
    gap = ~inside
    g = -owner[gap] - 1
    expect[gap] = (1 - frac[gap]) * scale[g] + frac[gap] * scale[g + 1]
    np.testing.assert_allclose(got[:, :2], ref[:, :2] * expect[:, None], atol=1e-9)
    np.testing.assert_allclose(got[:, 2], ref[:, 2], atol=1e-9)
    markers = np.stack([design.segment_markers(i) for i in range(n)])
    np.testing.assert_allclose(shape.markers_mm[..., :2], markers[..., :2] * scale[:, None, None])
    assert [s.radial_scale for s in shape.segments] == pytest.approx(scale.tolist())


def test_instantiator_is_exact_on_a_compressed_rigid_graft() -> None:
    design = load_design(CONFIG / "designs" / "fenestrated.yaml")
    carm = load_carm(CONFIG / "carm" / "flat_panel_512.yaml").with_angles(30.0, 0.0)
    rng = np.random.default_rng(5)
    params = replace(DeploymentParams.random(rng, "rigid"), radial_scale=0.9)
    dep = deploy(design, params, rng)
    R_ci, t_ci = carm.camera_from_isocenter()
    cam = dep.marker_positions @ R_ci.T + t_ci
    uv = project_points(cam.reshape(-1, 3), carm)
    m = cam.shape[1]
    labels = np.column_stack([np.repeat(np.arange(len(cam)), m), np.tile(np.arange(m), len(cam))])
    gt = dep.deformed_mesh(build_mesh(design)).graft.vertices @ R_ci.T + t_ci
    # Without the graft prior (which pulls the scale towards 1) exact data are exact.
    on = Instantiator(design, carm, InstantiatorConfig(radial_scale=EXACT))
    result = on.solve(uv, known=labels)
    assert [s.radial_scale for s in result.segments] == pytest.approx([0.9] * len(cam), abs=1e-6)
    assert np.abs(np.array([s.markers_mm for s in result.segments]) - cam).max() < 1e-4
    assert np.abs(result.mesh.graft.vertices - gt).max() < 1e-4
    # The default prior costs a little of the compression on exact data.
    default = Instantiator(design, carm).solve(uv, known=labels)
    assert [s.radial_scale for s in default.segments] == pytest.approx([0.9] * len(cam), abs=0.02)
    off = Instantiator(design, carm, replace(on.config, radial_scale=RadialScaleConfig(False)))
    rigid = off.solve(uv, known=labels)
    # Without the scale the rings are placed ~10 % too far: centimetres off.
    assert np.abs(rigid.mesh.graft.vertices - gt).max() > 20.0


def test_singular_normal_equations_keep_the_rpnp_poses(thoracic, monkeypatch) -> None:
    import stent_instantiation.pose.radial_scale as rs

    _, P = thoracic
    rng = np.random.default_rng(4)
    R, t = _poses(len(P), rng)
    xy = _observe(R, t, P, np.full(len(P), 0.9))

    def singular(*args, **kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(rs, "_solve", singular)
    res = rs.estimate_radial_scale(R, t, P, xy, np.ones(P.shape[:2], bool), (3900.0, 3900.0))
    assert not res.refined.any() and np.all(res.scale == 1.0)
    np.testing.assert_array_equal(res.R, R)
    np.testing.assert_array_equal(res.t, t)
