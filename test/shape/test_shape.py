"""Shape stage: graft-gap interpolation against analytic circles, continuity, targets."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from stent_instantiation.geometry.design import load_design
from stent_instantiation.geometry.mesh import build_mesh
from stent_instantiation.geometry.mesh_distance import MeshDistance, closest_points_on_triangles
from stent_instantiation.io.resources import config_dir
from stent_instantiation.pose.status import SegmentStatus
from stent_instantiation.shape.builder import ShapeBuilder, ShapeConfig, ShapeError
from stent_instantiation.shape.graft_gap import gap_frames, gap_twist, rotation_between

DESIGNS = config_dir() / "designs"
OK = [SegmentStatus.OK] * 5


@pytest.fixture(scope="module")
def builder(design):
    return ShapeBuilder(design, build_mesh(design), ShapeConfig(continuity=False))


def rigid_poses(design, R0=None, t0=(5.0, -8.0, 780.0)):
    """Poses of the straight design placed rigidly: segment centre i at t0 + R0 [0,0,z_i]."""
    R0 = np.eye(3) if R0 is None else R0
    n = len(design.segments)
    R = np.repeat(R0[None], n, axis=0)
    t = np.array([np.asarray(t0) + R0 @ [0, 0, s.center_height_mm] for s in design.segments])
    return R, t


def _gap_rows(design, mesh_graft, g):
    """Indices of graft vertices strictly inside gap g, with their design fraction."""
    owner, frac = design.locate_heights(mesh_graft.height_mm)
    idx = np.flatnonzero(owner == -(g + 1))
    return idx, frac[idx]


def test_rigid_poses_reproduce_the_design_exactly(design, builder) -> None:
    R0 = Rotation.from_euler("xyz", [20, -35, 70], degrees=True).as_matrix()
    R, t = rigid_poses(design, R0)
    shape = ShapeBuilder(design, builder.reference_mesh).build(R, t, OK)  # continuity on
    ref = builder.reference_mesh
    t_graft = np.asarray([5.0, -8.0, 780.0])
    np.testing.assert_allclose(
        shape.mesh.graft.vertices, ref.graft.vertices @ R0.T + t_graft, atol=1e-9
    )
    for a, b in zip(shape.mesh.stents, ref.stents, strict=True):
        np.testing.assert_allclose(a.vertices, b.vertices @ R0.T + t_graft, atol=1e-9)
    np.testing.assert_allclose(
        shape.markers_mm.reshape(-1, 3),
        design.all_markers().reshape(-1, 3) @ R0.T + t_graft,
        atol=1e-9,
    )
    assert max(np.abs(s.correction_mm).max() for s in shape.segments) < 1e-9


def test_pure_translation_of_one_segment(design, builder) -> None:
    R, t = rigid_poses(design)
    delta = np.array([1.5, -0.7, 2.0])
    t_moved = t.copy()
    t_moved[2] += delta
    shape = builder.build(R, t_moved, OK)
    ref = builder.reference_mesh.graft
    base = ref.vertices + [5.0, -8.0, 780.0]
    for g, sign in ((1, 1.0), (2, -1.0)):  # gap below segment 2 and gap above it
        idx, f = _gap_rows(design, ref, g)
        weight = f if sign > 0 else 1.0 - f  # the moved end's share
        expected = base[idx] + weight[:, None] * delta
        np.testing.assert_allclose(shape.mesh.graft.vertices[idx], expected, atol=1e-9)
    # Segment 2 itself moves rigidly; the other gaps do not move.
    idx0, _ = _gap_rows(design, ref, 0)
    np.testing.assert_allclose(shape.mesh.graft.vertices[idx0], base[idx0], atol=1e-9)


def test_pure_twist_rotates_gap_circles_linearly(design, builder) -> None:
    R, t = rigid_poses(design)
    tau = np.radians(24.0)
    twist = Rotation.from_euler("z", tau).as_matrix()
    R_tw = R.copy()
    R_tw[3:] = twist  # segments 3 and 4 twisted about the (common) axis
    shape = builder.build(R_tw, t, OK)
    ref = builder.reference_mesh.graft
    idx, f = _gap_rows(design, ref, 2)  # gap between segments 2 and 3
    theta = ref.angle_rad[idx] + f * tau
    r = np.hypot(ref.vertices[idx, 0], ref.vertices[idx, 1])
    expected = np.column_stack([r * np.cos(theta), r * np.sin(theta), ref.vertices[idx, 2]]) + [
        5.0,
        -8.0,
        780.0,
    ]
    np.testing.assert_allclose(shape.mesh.graft.vertices[idx], expected, atol=1e-9)


def test_pure_bend_interpolates_normals_and_centres(design, builder) -> None:
    R, t = rigid_poses(design)
    seg_a, seg_b = design.segments[1], design.segments[2]
    c_a = t[1] + [0, 0, seg_a.height_mm / 2]
    c_b0 = t[2] - [0, 0, seg_b.height_mm / 2]
    # Bend everything above gap 1 by 30 degrees about x through the gap's upper circle.
    bend = Rotation.from_euler("x", 30.0, degrees=True).as_matrix()
    R_b, t_b = R.copy(), t.copy()
    for i in range(2, 5):
        R_b[i] = bend
        t_b[i] = c_b0 + bend @ (t[i] - c_b0)
    shape = builder.build(R_b, t_b, OK)
    ref = builder.reference_mesh.graft
    idx, f = _gap_rows(design, ref, 1)
    n_a, n_b = np.array([0, 0, 1.0]), bend[:, 2]
    for fk in np.unique(f):
        ring = shape.mesh.graft.vertices[idx[f == fk]]
        centre = (1 - fk) * c_a + fk * c_b0
        normal = (1 - fk) * n_a + fk * n_b
        normal /= np.linalg.norm(normal)
        # The ring is a circle of the design radius around the interpolated centre, in the
        # plane of the interpolated normal.
        np.testing.assert_allclose((ring - centre) @ normal, 0.0, atol=1e-9)
        radius = design.graft_radius(ref.height_mm[idx[f == fk]][0])
        np.testing.assert_allclose(np.linalg.norm(ring - centre, axis=1), radius, atol=1e-9)


def test_gap_frames_match_both_ends_and_twist_helpers() -> None:
    rng = np.random.default_rng(0)
    R_a = Rotation.random(random_state=1).as_matrix()
    R_b = Rotation.from_rotvec([0.2, -0.1, 0.3]).as_matrix() @ R_a
    Rf, cf = gap_frames(R_a, np.zeros(3), R_b, np.ones(3), np.array([0.0, 0.5, 1.0]))
    np.testing.assert_allclose(Rf[0], R_a, atol=1e-12)
    np.testing.assert_allclose(Rf[2], R_b, atol=1e-12)
    np.testing.assert_allclose(cf[1], [0.5, 0.5, 0.5])
    z = Rotation.from_euler("z", 0.4).as_matrix()
    assert gap_twist(np.eye(3), z) == pytest.approx(0.4)
    a = rng.normal(size=(10, 3))
    b = rng.normal(size=(10, 3))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    rot = rotation_between(a, b)
    np.testing.assert_allclose(np.einsum("kij,kj->ki", rot, a), b, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(rot), 1.0)
    with pytest.raises(ValueError, match="opposite"):
        rotation_between(np.array([[0, 0, 1.0]]), np.array([[0, 0, -1.0]]))


def test_failed_segments_are_interpolated_and_flagged(design, builder) -> None:
    R, t = rigid_poses(design)
    for failed in (2, 0, 4):
        status = list(OK)
        status[failed] = SegmentStatus.FAILED
        R_bad, t_bad = R.copy(), t.copy()
        R_bad[failed] = np.nan
        t_bad[failed] = np.nan
        shape = builder.build(R_bad, t_bad, status)
        assert shape.segments[failed].status == SegmentStatus.INTERPOLATED
        np.testing.assert_allclose(shape.segments[failed].t, t[failed], atol=1e-9)
        np.testing.assert_allclose(shape.segments[failed].R, R[failed], atol=1e-9)
        assert all(shape.segments[i].status == SegmentStatus.OK for i in range(5) if i != failed)


def test_no_usable_segment_or_bad_shapes_raise(design, builder) -> None:
    R, t = rigid_poses(design)
    with pytest.raises(ShapeError, match="no stent segment has a usable pose"):
        builder.build(R, t, [SegmentStatus.FAILED] * 5)
    with pytest.raises(ShapeError, match=r"R \(5, 3, 3\)"):
        builder.build(R[:4], t, OK)


def test_continuity_pulls_a_depth_error_back(design) -> None:
    # Graft axis across the view (as in an AP view of an abdominal graft).
    R, t = rigid_poses(design, Rotation.from_euler("x", 90, degrees=True).as_matrix())
    t_err = t.copy()
    ray = t[2] / np.linalg.norm(t[2])
    t_err[2] += 4.0 * ray  # RPnP's typical error: along the viewing ray
    on = ShapeBuilder(design, config=ShapeConfig(continuity=True)).build(R, t_err, OK)
    # Most of the 4 mm error is removed; the neighbours share a little of it.
    assert np.linalg.norm(on.segments[2].t - t[2]) < 1.0
    others = [np.linalg.norm(on.segments[i].t - t[i]) for i in (0, 1, 3, 4)]
    assert max(others) < 1.0
    off = ShapeBuilder(design, config=ShapeConfig(continuity=False)).build(R, t_err, OK)
    assert np.linalg.norm(off.segments[2].t - t[2]) == pytest.approx(4.0)


def test_targets_centres_normals_and_paths(design, builder) -> None:
    R0 = Rotation.from_euler("y", 40, degrees=True).as_matrix()
    R, t = rigid_poses(design, R0)
    shape = builder.build(R, t, OK)
    t_graft = np.asarray([5.0, -8.0, 780.0])
    assert [tg.name for tg in shape.targets] == [h.name for h in design.holes]
    seg = design.segments[-1]  # every hole centre lies on the last segment
    slope = (seg.radius_proximal_mm - seg.radius_distal_mm) / seg.height_mm
    for tg, hole in zip(shape.targets, design.holes, strict=True):
        z = hole.center_height_mm
        if hole.kind == "scallop":
            z -= 4 * hole.semi_height_mm / (3 * np.pi)
        r = design.graft_radius(z)
        c, s = np.cos(hole.center_angle_rad), np.sin(hole.center_angle_rad)
        np.testing.assert_allclose(tg.center_mm, R0 @ [r * c, r * s, z] + t_graft, atol=1e-9)
        n = np.array([c, s, -slope]) / np.hypot(1.0, slope)
        np.testing.assert_allclose(tg.normal, R0 @ n, atol=1e-6)
        steps = np.linalg.norm(np.diff(tg.path_mm, axis=0), axis=1)
        assert np.all(steps <= 1.0 + 1e-9) and np.all(steps[:-1] >= 1.0 - 1e-9)
        np.testing.assert_allclose(tg.path_mm[0], shape.centerline_mm[-1], atol=1e-12)
        np.testing.assert_allclose(tg.path_mm[-1], tg.center_mm, atol=1e-12)
    cl = shape.centerline_mm
    np.testing.assert_allclose(cl[0], t_graft, atol=1e-9)
    steps = np.linalg.norm(np.diff(cl, axis=0), axis=1)
    assert np.all(np.abs(steps[:-1] - 1.0) < 1e-9)
    top = max(h.center_height_mm for h in design.fenestrations)
    assert np.linalg.norm(cl[-1] - t_graft) == pytest.approx(
        max(top, 117.0 - 32 / (3 * np.pi)), abs=1e-9
    )


def test_mesh_distance_matches_brute_force() -> None:
    rng = np.random.default_rng(3)
    design = load_design(DESIGNS / "iliac.yaml")
    g = build_mesh(design, height_step_mm=3.0, angle_step_deg=10.0).graft
    pts = g.vertices[rng.choice(len(g.vertices), 200)] + rng.normal(scale=1.0, size=(200, 3))
    fast = MeshDistance(g.vertices, g.faces)(pts)
    tri = g.vertices[g.faces]
    brute = np.empty(len(pts))
    for k, p in enumerate(pts):
        P = np.repeat(p[None], len(tri), axis=0)
        q = closest_points_on_triangles(P, tri[:, 0], tri[:, 1], tri[:, 2])
        brute[k] = np.linalg.norm(P - q, axis=1).min()
    np.testing.assert_allclose(fast, brute, atol=1e-12)
    # A point on a face has distance 0; one 2 mm outside a flat face has distance 2.
    a, b, c = np.zeros((1, 3)), np.array([[4.0, 0, 0]]), np.array([[0, 4.0, 0]])
    assert (
        np.linalg.norm(
            closest_points_on_triangles(np.array([[1.0, 1.0, 2.0]]), a, b, c) - [1, 1, 0]
        )
        < 1e-12
    )


def _bent_poses(design, seed: int):
    """Poses of the design bent and twisted a little at every segment (seeded)."""
    rng = np.random.default_rng(seed)
    n = len(design.segments)
    R0 = Rotation.from_euler("xyz", rng.uniform(-40, 40, 3), degrees=True)
    R = np.array(
        [(R0 * Rotation.from_rotvec(rng.normal(size=3) * 0.15)).as_matrix() for _ in range(n)]
    )
    t = np.array([R0.apply([0.0, 0.0, s.center_height_mm]) for s in design.segments])
    return R, t + [0.0, 0.0, 800.0] + rng.normal(size=(n, 3))


def test_gap_frames_batch_equals_one_call_per_gap() -> None:
    """All gaps at once give each gap's gap_frames and gap_twist (to float64 rounding)."""
    from stent_instantiation.shape.graft_gap import gap_frames_batch, gap_twists

    rng = np.random.default_rng(3)
    for trial in range(20):
        R = Rotation.random(5, random_state=trial).as_matrix()
        top, bottom = rng.normal(size=(5, 3)) * 40, rng.normal(size=(5, 3)) * 40
        fractions = [np.unique(rng.random(int(rng.integers(1, 7)))) for _ in range(4)]
        gap = np.concatenate([np.full(len(f), g) for g, f in enumerate(fractions)])
        Rb, cb = gap_frames_batch(
            R[:-1], top[:-1], R[1:], bottom[1:], gap, np.concatenate(fractions)
        )
        twists = gap_twists(R[:-1], R[1:])
        for g, f in enumerate(fractions):
            Rg, cg = gap_frames(R[g], top[g], R[g + 1], bottom[g + 1], f)
            np.testing.assert_allclose(Rb[gap == g], Rg, rtol=0, atol=1e-13)
            np.testing.assert_allclose(cb[gap == g], cg, rtol=0, atol=1e-11)
            assert abs(twists[g] - gap_twist(R[g], R[g + 1])) < 1e-13


def test_gap_vertices_follow_the_circles_of_gap_frames(design) -> None:
    """Every graft vertex in a gap is C(f) + R(f) [s x, s y, 0] of its gap's gap_frames.

    Independent of the builder's shared circle table: one gap_frames call per vertex's
    gap and fraction, the radius scale interpolated linearly across the gap.
    """
    mesh = build_mesh(design, 4.0, 6.0, 4)
    builder = ShapeBuilder(design, mesh, ShapeConfig(continuity=False))
    R, t = _bent_poses(design, seed=11)
    scale = np.array([1.0, 1.04, 0.97, 1.02, 1.0])
    shape = builder.build(R, t, OK, scale)
    half = np.array([s.height_mm / 2 for s in design.segments])
    top = t + R[:, :, 2] * half[:, None]
    bottom = t - R[:, :, 2] * half[:, None]
    checked = 0
    for g in range(len(design.segments) - 1):
        idx, frac = _gap_rows(design, mesh.graft, g)
        Rf, cf = gap_frames(R[g], top[g], R[g + 1], bottom[g + 1], frac)
        s = (1 - frac) * scale[g] + frac * scale[g + 1]
        local = mesh.graft.vertices[idx, :2] * s[:, None]
        expected = cf + np.einsum("kij,kj->ki", Rf[:, :, :2], local)
        np.testing.assert_allclose(shape.mesh.graft.vertices[idx], expected, rtol=0, atol=1e-9)
        checked += len(idx)
    assert checked > 0


def test_the_mesh_is_placed_on_first_read_only(design, builder, monkeypatch) -> None:
    R0 = Rotation.from_euler("xyz", [10, 25, -40], degrees=True).as_matrix()
    R, t = rigid_poses(design, R0)
    calls = []
    placed = ShapeBuilder._placed_mesh

    def counting(self, frames):
        calls.append(1)
        return placed(self, frames)

    monkeypatch.setattr(ShapeBuilder, "_placed_mesh", counting)
    shape = builder.build(R, t, OK)
    assert calls == [] and "mesh" not in shape.timings_ms  # paths and centreline only
    assert len(shape.targets) == len(design.holes) and len(shape.centerline_mm) > 10
    graft = shape.mesh.graft.vertices
    assert shape.mesh.graft.vertices is graft and calls == [1]  # placed once, then kept
    assert shape.timings_ms["mesh"] >= 0.0
    np.testing.assert_allclose(
        graft,
        builder.reference_mesh.graft.vertices @ R0.T + np.array([5.0, -8.0, 780.0]),
        atol=1e-9,
    )
