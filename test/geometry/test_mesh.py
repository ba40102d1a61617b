"""Reference meshes checked against the design (independent formulas), not against themselves."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from trimesh.grouping import group_rows

from stent_instantiation.geometry.design import Design, load_design
from stent_instantiation.geometry.marker_shapes import shape_parts
from stent_instantiation.geometry.mesh import build_mesh, export_mesh
from stent_instantiation.io.resources import shipped_designs

DESIGN_PATHS = shipped_designs()


@pytest.fixture(scope="module", params=DESIGN_PATHS, ids=[p.stem for p in DESIGN_PATHS])
def built(request: pytest.FixtureRequest) -> tuple[Design, object]:
    design = load_design(request.param)
    return design, build_mesh(design)


def _unrolled(hole, z, theta, r):
    """The hole's unrolled coordinates, written out independently of holes.py."""
    d_theta = (theta - hole.center_angle_rad + math.pi) % (2 * math.pi) - math.pi
    return r * d_theta, z - hole.center_height_mm


def _ellipse_rho(hole, s, w):
    return np.sqrt((s / hole.semi_width_mm) ** 2 + (w / hole.semi_height_mm) ** 2)


def test_every_graft_vertex_on_the_designed_surface(built) -> None:
    design, mesh = built
    g = mesh.graft
    r = np.hypot(g.vertices[:, 0], g.vertices[:, 1])
    np.testing.assert_allclose(r, design.graft_radius(g.vertices[:, 2]), atol=1e-9)
    np.testing.assert_allclose(g.vertices[:, 2], g.height_mm, atol=1e-12)
    # Grid vertices (not moved onto a hole edge) sit on the 1 mm x 1 deg grid.
    grid = g.edge_hole < 0
    z = g.vertices[grid, 2]
    on_row = np.isclose(z, np.round(z), atol=1e-9) | np.isclose(z, design.height_mm, atol=1e-9)
    assert on_row.all()
    theta_deg = np.degrees(np.arctan2(g.vertices[grid, 1], g.vertices[grid, 0])) % 360.0
    frac = np.abs(theta_deg - np.round(theta_deg))
    assert frac.max() < 1e-9


def test_vertex_count_matches_resolution(built) -> None:
    design, mesh = built
    rows = math.floor(design.height_mm + 1e-9) + 1
    if design.height_mm - math.floor(design.height_mm + 1e-9) > 1e-9:
        rows += 1
    assert mesh.graft.grid_shape == (rows, 360)
    # Count the grid nodes strictly inside a hole by brute force over the full grid.
    z = np.repeat(np.arange(rows, dtype=float).clip(max=design.height_mm), 360)
    theta = np.tile(np.radians(np.arange(360.0)), rows)
    r = design.graft_radius(z)
    inside = np.zeros(len(z), dtype=bool)
    for hole in design.holes:
        inside |= _ellipse_rho(hole, *_unrolled(hole, z, theta, r)) < 1.0
    assert len(mesh.graft.vertices) == rows * 360 - int(inside.sum())


def test_graft_topology_one_loop_per_fenestration(built) -> None:
    design, mesh = built
    g = mesh.graft
    tm = trimesh.Trimesh(g.vertices, g.faces, process=False)
    edges = tm.edges_sorted
    n_edges = len(group_rows(edges, require_count=1)) + len(group_rows(edges, require_count=2))
    assert len(group_rows(edges, require_count=3)) == 0  # manifold
    assert n_edges == len(np.unique(edges, axis=0))
    # An open tube has Euler characteristic 0; every fenestration hole subtracts one; a
    # scallop opens the proximal rim without changing the topology.
    chi = len(g.vertices) - n_edges + len(g.faces)
    assert chi == -len(design.fenestrations)
    assert len(tm.outline().entities) == 2 + len(design.fenestrations)


def test_graft_normals_point_outward(built) -> None:
    _, mesh = built
    tm = trimesh.Trimesh(mesh.graft.vertices, mesh.graft.faces, process=False)
    radial = tm.triangles_center.copy()
    radial[:, 2] = 0.0
    radial /= np.linalg.norm(radial, axis=1, keepdims=True)
    assert np.min(np.sum(tm.face_normals * radial, axis=1)) > 0.5
    assert tm.area_faces.min() > 1e-6


def _boundary_loops(mesh) -> list[np.ndarray]:
    g = mesh.graft
    tm = trimesh.Trimesh(g.vertices, g.faces, process=False)
    outline = tm.outline()
    return [outline.vertices[e.points] for e in outline.entities]


def test_fenestration_holes_have_designed_size(built) -> None:
    design, mesh = built
    loops = _boundary_loops(mesh)
    for hole in design.fenestrations:
        center = np.array(
            [
                design.graft_radius(hole.center_height_mm) * math.cos(hole.center_angle_rad),
                design.graft_radius(hole.center_height_mm) * math.sin(hole.center_angle_rad),
                hole.center_height_mm,
            ]
        )
        loop = min(loops, key=lambda p: np.linalg.norm(p.mean(axis=0) - center))
        z = loop[:, 2]
        theta = np.arctan2(loop[:, 1], loop[:, 0])
        s, w = _unrolled(hole, z, theta, design.graft_radius(z))
        # Every boundary vertex lies on the designed edge ...
        np.testing.assert_allclose(_ellipse_rho(hole, s, w), 1.0, atol=1e-9)
        # ... and the loop spans the designed width and height, enclosing its area.
        assert s.max() - s.min() == pytest.approx(2 * hole.semi_width_mm, abs=0.05)
        assert w.max() - w.min() == pytest.approx(2 * hole.semi_height_mm, abs=0.05)
        area = 0.5 * abs(np.dot(s, np.roll(w, -1)) - np.dot(w, np.roll(s, -1)))
        assert area == pytest.approx(math.pi * hole.semi_width_mm * hole.semi_height_mm, rel=0.03)


def test_scallops_have_designed_width_and_depth(built) -> None:
    design, mesh = built
    g = mesh.graft
    for idx, hole in enumerate(design.holes):
        if hole.kind != "scallop":
            continue
        rim = g.vertices[g.edge_hole == idx]
        z = rim[:, 2]
        s, w = _unrolled(hole, z, np.arctan2(rim[:, 1], rim[:, 0]), design.graft_radius(z))
        np.testing.assert_allclose(_ellipse_rho(hole, s, w), 1.0, atol=1e-9)
        assert s.max() - s.min() == pytest.approx(2 * hole.semi_width_mm, abs=0.05)
        assert -w.min() == pytest.approx(hole.semi_height_mm, abs=0.05)
        # Nothing of the graft is left inside the scallop.
        z_all = g.vertices[:, 2]
        s_all, w_all = _unrolled(
            hole, z_all, np.arctan2(g.vertices[:, 1], g.vertices[:, 0]), design.graft_radius(z_all)
        )
        assert np.min(_ellipse_rho(hole, s_all, w_all)) >= 1.0 - 1e-9


def test_stent_vertices_follow_the_sine_formula(built) -> None:
    design, mesh = built
    for wire, seg in zip(mesh.stents, design.segments, strict=True):
        i = np.arange(seg.vertices)
        h, n_v, n_s = seg.height_mm, seg.vertices, seg.sine_cycles
        z_local = h * np.sin(2 * np.pi * i * n_s / n_v) / 2
        r = (
            seg.radius_distal_mm
            + (seg.radius_proximal_mm - seg.radius_distal_mm) * (z_local + h / 2) / h
        )
        expected = np.column_stack(
            [
                r * np.cos(2 * np.pi * i / n_v),
                r * np.sin(2 * np.pi * i / n_v),
                seg.center_height_mm + z_local,
            ]
        )
        keep = ~wire.moved
        np.testing.assert_allclose(wire.path[keep], expected[keep], atol=1e-9)
        # Moved vertices were inside a hole and now lie on its edge.
        for hole in design.holes:
            z0 = expected[:, 2]
            rho0 = _ellipse_rho(
                hole, *_unrolled(hole, z0, 2 * np.pi * i / n_v, design.graft_radius(z0))
            )
            zp = wire.path[:, 2]
            theta_p = np.arctan2(wire.path[:, 1], wire.path[:, 0])
            rho = _ellipse_rho(hole, *_unrolled(hole, zp, theta_p, design.graft_radius(zp)))
            assert np.all(rho >= 1.0 - 1e-6)
            moved_here = rho0 < 1.0
            assert np.all(wire.moved[moved_here])
            np.testing.assert_allclose(rho[moved_here], 1.0, atol=1e-6)


def test_struts_move_to_the_nearest_edge_point() -> None:
    design = load_design(shipped_designs()[0].parent / "fenestrated.yaml")
    mesh = build_mesh(design)
    checked = 0
    for wire, seg in zip(mesh.stents, design.segments, strict=True):
        if not wire.moved.any():
            continue
        i = np.flatnonzero(wire.moved)
        z0 = (
            seg.center_height_mm
            + seg.height_mm * np.sin(2 * np.pi * i * seg.sine_cycles / seg.vertices) / 2
        )
        t0 = 2 * np.pi * i / seg.vertices
        zp = wire.path[i, 2]
        tp = np.arctan2(wire.path[i, 1], wire.path[i, 0])
        for hole in design.holes:
            s0, w0 = _unrolled(hole, z0, t0, design.graft_radius(z0))
            sel = _ellipse_rho(hole, s0, w0) < 1.0
            if not sel.any():
                continue
            sp, wp = _unrolled(hole, zp[sel], tp[sel], design.graft_radius(zp[sel]))
            phi = np.linspace(0, 2 * np.pi, 20001)
            es, ew = hole.semi_width_mm * np.cos(phi), hole.semi_height_mm * np.sin(phi)
            if hole.kind == "scallop":
                es, ew = es[ew <= 0], ew[ew <= 0]
            best = np.min(np.hypot(s0[sel, None] - es, w0[sel, None] - ew), axis=1)
            got = np.hypot(s0[sel] - sp, w0[sel] - wp)
            np.testing.assert_allclose(got, best, atol=2e-3)
            checked += int(sel.sum())
    assert checked > 0


def test_markers_on_surface_at_designed_angle_and_height(built) -> None:
    design, mesh = built
    n_types = len(design.markers)
    assert len(mesh.markers) == len(design.segments) * n_types
    for m in mesh.markers:
        spec = design.markers[m.type]
        seg = design.segments[m.segment]
        z = seg.center_height_mm + spec.height_mm
        assert m.center[2] == pytest.approx(z, abs=1e-12)
        assert np.hypot(m.center[0], m.center[1]) == pytest.approx(
            float(design.graft_radius(z)), abs=1e-9
        )
        theta = math.atan2(m.center[1], m.center[0]) % (2 * math.pi)
        assert theta == pytest.approx(spec.angle_rad % (2 * math.pi), abs=1e-12)
        box = trimesh.Trimesh(m.vertices, m.faces, process=False)
        assert box.is_watertight
        # The shape's boxes do not overlap: the volume is the sum of theirs.
        _, halves = shape_parts(spec.shape, design.marker_shape_size(m.type))
        assert box.volume == pytest.approx(float(np.prod(2 * halves, axis=1).sum()), rel=1e-9)
        if spec.shape == "bar" and spec.size_mm is None:
            assert box.volume == pytest.approx(float(np.prod(design.marker_size_mm)), rel=1e-9)
        boxes = m.vertices.reshape(-1, 8, 3)
        vols = np.prod(2 * halves, axis=1)
        centroid = (vols[:, None] * boxes.mean(axis=1)).sum(axis=0) / vols.sum()
        np.testing.assert_allclose(centroid, m.center, atol=1e-12)
        # Its axial extent is the designed length.
        length = design.marker_shape_size(m.type)[0]
        assert np.ptp(box.vertices[:, 2]) == pytest.approx(length, abs=1e-12)


def test_stent_tubes_are_closed_solids(built) -> None:
    design, mesh = built
    radius = design.stent_wire_diameter_mm / 2
    for wire in mesh.stents:
        tube = trimesh.Trimesh(wire.vertices, wire.faces, process=False)
        assert tube.is_watertight
        length = np.sum(np.linalg.norm(np.roll(wire.path, -1, axis=0) - wire.path, axis=1))
        # An 8-sided tube holds 8 sin(pi/4) cos(pi/8)... ~0.90 of the circle's area.
        polygon_area = 0.5 * 8 * radius**2 * math.sin(2 * math.pi / 8)
        assert tube.volume == pytest.approx(polygon_area * length, rel=0.05)


def test_coarser_resolution_changes_counts() -> None:
    design = Design.from_dict(
        {
            "name": "plain",
            "segment_defaults": {
                "height_mm": 10,
                "radius_distal_mm": 10,
                "radius_proximal_mm": 10,
                "sine_cycles": 4,
                "vertices": 64,
            },
            "segments": [{}, {}],
            "gaps_mm": 2,
            "markers": [
                {"type": i, "angle_deg": 70 * i, "height_mm": [-4, 4, -4, 4, 0][i]}
                for i in range(5)
            ],
        }
    )
    mesh = build_mesh(design, height_step_mm=2.0, angle_step_deg=5.0)
    assert mesh.graft.grid_shape == (12, 72)
    assert len(mesh.graft.vertices) == 12 * 72
    assert len(mesh.graft.faces) == 2 * 11 * 72
    with pytest.raises(ValueError, match="angle_step_deg"):
        build_mesh(design, angle_step_deg=7.0)


@pytest.mark.parametrize("suffix", [".ply", ".stl", ".obj"])
def test_export_round_trip(tmp_path: Path, suffix: str) -> None:
    design = load_design(shipped_designs()[0].parent / "iliac.yaml")
    mesh = build_mesh(design)
    path = export_mesh(mesh, tmp_path / f"iliac{suffix}")
    assert path.stat().st_size > 0
    n_faces = sum(len(f) for _, _, _, f in mesh.parts())
    if suffix == ".obj":
        lines = path.read_text().splitlines()
        objects = [line[2:] for line in lines if line.startswith("o ")]
        assert objects == [name for name, _, _, _ in mesh.parts()]
        assert sum(line.startswith("f ") for line in lines) == n_faces
    else:
        loaded = trimesh.load(path, force="mesh", process=False)
        assert len(loaded.faces) == n_faces
        np.testing.assert_allclose(loaded.bounds, mesh.to_trimesh().bounds, atol=1e-4)


def test_export_rejects_unknown_format(tmp_path: Path) -> None:
    mesh = build_mesh(load_design(shipped_designs()[0].parent / "iliac.yaml"))
    with pytest.raises(ValueError, match=r"unsupported format '\.vtk'"):
        export_mesh(mesh, tmp_path / "x.vtk")
