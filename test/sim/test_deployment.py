"""Deployment model: exact rigid placement, bending/twist/compression bounds, drift statistics."""

from __future__ import annotations

import numpy as np
import pytest

from stent_instantiation.geometry.mesh import build_mesh
from stent_instantiation.io.resources import config_dir
from stent_instantiation.sim.deployment import (
    PAPER_DRIFT_AXIAL_MM,
    PAPER_DRIFT_CIRC_DEG,
    DeploymentParams,
    deploy,
)

DESIGNS = config_dir() / "designs"


@pytest.fixture(scope="module")
def mesh(design):
    return build_mesh(design)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b), -1.0, 1.0))))


def test_rigid_deployment_is_a_rigid_motion_of_the_design(design, mesh) -> None:
    params = DeploymentParams.rigid(position_iso_mm=(3.0, -4.0, 5.0), tilt_deg=10.0, roll_deg=20.0)
    dep = deploy(design, params)
    ref = design.all_markers().reshape(-1, 3)
    got = dep.marker_positions.reshape(-1, 3)
    # One rotation and translation maps every design point to the deployed one.
    R = dep.segment_R[0]
    t = dep.segment_t[0] - R @ [0.0, 0.0, design.segments[0].center_height_mm]
    np.testing.assert_allclose(got, ref @ R.T + t, atol=1e-9)
    for i in range(len(design.segments)):
        np.testing.assert_allclose(dep.segment_R[i], R, atol=1e-12)
    deformed = dep.deformed_mesh(mesh)
    np.testing.assert_allclose(deformed.graft.vertices, mesh.graft.vertices @ R.T + t, atol=1e-9)
    for a, b in zip(deformed.markers, mesh.markers, strict=True):
        np.testing.assert_allclose(a.vertices, b.vertices @ R.T + t, atol=1e-9)
    # The graft's middle is where it was asked to be.
    centers = dep.segment_t
    np.testing.assert_allclose(0.5 * (centers.min(0) + centers.max(0)), [3.0, -4.0, 5.0], atol=1e-9)


def test_placement_axes(design) -> None:
    dep = deploy(design, DeploymentParams.rigid())
    R = dep.segment_R[0]
    np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-12)  # graft axis to the head
    np.testing.assert_allclose(R[:, 0], [0, -1, 0], atol=1e-12)  # angle 0 anterior (-y LPS)


def test_pure_bend_angle_and_planarity(design) -> None:
    dep = deploy(design, DeploymentParams(bend_deg=40.0, bend_azimuth_deg=0.0))
    axes = dep.segment_axes
    first_last = _angle_deg(axes[0], axes[-1])
    assert 0.0 < first_last < 40.0  # segment centres sit inside the bend's span
    # A planar bend: all axes in one plane (the placement maps design x,z to iso -y,z).
    normal = np.cross(axes[0], axes[-1])
    normal /= np.linalg.norm(normal)
    np.testing.assert_allclose(axes @ normal, 0.0, atol=1e-9)
    # Consecutive segment axes turn monotonically toward the last one.
    angles = [_angle_deg(axes[0], a) for a in axes]
    assert np.all(np.diff(angles) >= -1e-9)
    # The centreline is continuous and keeps the graft length in segments (~1 mm steps).
    steps = np.linalg.norm(np.diff(dep.centerline(), axis=0), axis=1)
    assert steps.max() < 1.05 and steps.min() > 0.9


def test_pure_twist_rotates_segments_about_the_axis(design) -> None:
    dep = deploy(design, DeploymentParams(twist_deg=30.0))
    R0 = dep.segment_R[0]
    segs = design.segments
    total = segs[-1].top_mm - segs[0].bottom_mm  # deployed length (no gap compression)
    for i, seg in enumerate(segs):
        rel = R0.T @ dep.segment_R[i]
        np.testing.assert_allclose(rel[:, 2], [0, 0, 1], atol=1e-12)
        angle = np.degrees(np.arctan2(rel[1, 0], rel[0, 0]))
        expected = 30.0 * (seg.center_height_mm - segs[0].center_height_mm) / total
        assert angle == pytest.approx(expected, abs=1e-6)


def test_gap_compression_shortens_gaps_only(design) -> None:
    dep = deploy(design, DeploymentParams(gap_compression=0.5))
    segs = design.segments
    d = np.diff(dep.segment_t, axis=0)
    for i in range(len(segs) - 1):
        expected = segs[i].height_mm / 2 + segs[i + 1].height_mm / 2 + 0.5 * design.gaps_mm[i]
        assert np.linalg.norm(d[i]) == pytest.approx(expected, abs=1e-9)


def test_gaps_join_neighbouring_segments_continuously(design, mesh) -> None:
    rng = np.random.default_rng(3)
    dep = deploy(design, DeploymentParams.random(rng, "paper"), rng)
    theta = np.radians(np.arange(0, 360, 7.0))
    for seg in design.segments[:-1]:
        for z in (seg.top_mm, seg.top_mm + design.gaps_mm[seg.index]):
            r = design.graft_radius(z)
            ring = np.column_stack([r * np.cos(theta), r * np.sin(theta), np.full_like(theta, z)])
            below = dep.deform_design_points(ring - np.array([0, 0, 1e-7]))
            above = dep.deform_design_points(ring + np.array([0, 0, 1e-7]))
            np.testing.assert_allclose(below, above, atol=1e-5)


@pytest.mark.parametrize("preset", ["paper", "harsh_drift"])
def test_paper_preset_bounds_and_drift_statistics(design, preset) -> None:
    """Drift statistics: per-axis standardised drift ~ N(0, 1) for both drift models."""
    rng = np.random.default_rng(11)
    circ, axial, bends = [], [], []
    r_design = np.hypot(*design.all_markers()[..., :2].transpose(2, 0, 1))
    for _ in range(40):
        params = DeploymentParams.random(rng, preset)
        assert params.bend_deg <= 60.0
        assert 0.7 <= params.gap_compression <= 1.0
        dep = deploy(design, params, rng)
        d = dep.marker_drift_mm
        if preset == "paper":
            assert params.marker_drift_mm == 0.0
            assert (
                PAPER_DRIFT_AXIAL_MM[0] <= params.marker_drift_axial_mm <= PAPER_DRIFT_AXIAL_MM[1]
            )
            assert (
                PAPER_DRIFT_CIRC_DEG[0] <= params.marker_drift_circ_deg <= PAPER_DRIFT_CIRC_DEG[1]
            )
            # Circumferential drift is an angle: the arc (mm) over the radius.
            circ.append(d[..., 0] / r_design / np.radians(params.marker_drift_circ_deg))
            axial.append(d[..., 1] / params.marker_drift_axial_mm)
        else:
            assert 0.5 <= params.marker_drift_mm <= 1.5
            assert params.marker_drift_axial_mm == params.marker_drift_circ_deg == 0.0
            circ.append(d[..., 0] / params.marker_drift_mm)
            axial.append(d[..., 1] / params.marker_drift_mm)
        axes = dep.segment_axes
        bends.append(_angle_deg(axes[0], axes[-1]))
        # Markers stay on their (deformed) segment surface: radius within the scale bounds.
        local = dep.marker_local_mm
        r = np.hypot(local[..., 0], local[..., 1])
        ratio = r / r_design
        assert np.all((ratio > 0.75) & (ratio < 1.2))
    for z in (np.concatenate(circ).ravel(), np.concatenate(axial).ravel()):
        assert np.std(z) == pytest.approx(1.0, abs=0.06)
        assert abs(np.mean(z)) < 0.06
    # Bending up to ~60 degrees in total, plus the small per-segment tilt jitter.
    assert max(bends) < 60.0 + 4 * 2.0 * 2


def test_deformed_mesh_keeps_topology_and_markers(design, mesh) -> None:
    rng = np.random.default_rng(5)
    dep = deploy(design, DeploymentParams.random(rng, "paper"), rng)
    out = dep.deformed_mesh(mesh)
    assert out.graft.faces is mesh.graft.faces
    assert out.graft.vertices.shape == mesh.graft.vertices.shape
    np.testing.assert_allclose(
        np.array([m.center for m in out.markers]), dep.marker_positions.reshape(-1, 3), atol=1e-12
    )
    box = out.markers[7]
    edges = np.linalg.norm(box.vertices[:, None] - box.vertices[None], axis=-1)
    ref = np.linalg.norm(
        mesh.markers[7].vertices[:, None] - mesh.markers[7].vertices[None], axis=-1
    )
    np.testing.assert_allclose(edges, ref, atol=1e-9)  # markers move rigidly


def test_camera_poses_match_transformed_markers(design) -> None:
    rng = np.random.default_rng(8)
    dep = deploy(design, DeploymentParams.random(rng, "paper"), rng)
    R_ci = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])
    t_ci = np.array([1.0, 2.0, 785.0])
    R, t = dep.in_camera(R_ci, t_ci)
    cam = dep.marker_positions @ R_ci.T + t_ci
    via_pose = np.einsum("nij,nmj->nmi", R, dep.marker_local_mm) + t[:, None, :]
    np.testing.assert_allclose(via_pose, cam, atol=1e-9)


def test_bad_parameters_raise() -> None:
    with pytest.raises(ValueError, match=r"DeploymentParams.bend_deg must be in \[0, 90"):
        DeploymentParams(bend_deg=120.0)
    with pytest.raises(ValueError, match=r"gap_compression"):
        DeploymentParams(gap_compression=0.0)
    with pytest.raises(ValueError, match="finite"):
        DeploymentParams(twist_deg=float("nan"))
    with pytest.raises(ValueError, match="preset"):
        DeploymentParams.random(np.random.default_rng(0), "wild")


def test_random_effects_need_an_rng(design) -> None:
    with pytest.raises(ValueError, match="rng must be given"):
        deploy(design, DeploymentParams(marker_drift_mm=1.0))


def test_deterministic_for_a_seed(design) -> None:
    a = deploy(design, DeploymentParams.random(np.random.default_rng(4)), np.random.default_rng(9))
    b = deploy(design, DeploymentParams.random(np.random.default_rng(4)), np.random.default_rng(9))
    np.testing.assert_array_equal(a.marker_positions, b.marker_positions)


def test_deformed_mesh_places_shape_coded_marker_solids() -> None:
    """Each deployed marker solid is its type's shape (k boxes) around the drifted centre."""
    from stent_instantiation.geometry.design import load_design
    from stent_instantiation.geometry.mesh import place_marker_solids

    coded = load_design(DESIGNS / "fenestrated_coded.yaml")
    rng = np.random.default_rng(3)
    dep = deploy(coded, DeploymentParams.random(rng, "paper"), rng)
    mesh = dep.deformed_mesh(build_mesh(coded))
    n, m = dep.marker_positions.shape[:2]
    expected = place_marker_solids(
        coded,
        dep.marker_positions.reshape(-1, 3),
        dep.marker_axes().reshape(-1, 3, 3),
        np.repeat(np.arange(n), m),
        np.tile([mk.type for mk in coded.markers], n),
    )
    assert len({len(s.vertices) for s in mesh.markers}) > 1  # shapes differ in box count
    for got, want in zip(mesh.markers, expected, strict=True):
        assert got.vertices.shape == want.vertices.shape == (len(got.faces) // 12 * 8, 3)
        np.testing.assert_allclose(got.vertices, want.vertices, atol=1e-9)
        np.testing.assert_allclose(got.center, want.center, atol=1e-9)
