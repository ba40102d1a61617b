"""Reference (straight, undeployed) meshes of a stent graft design, built vectorised.

The mesh has three kinds of labelled parts (reference paper §II-A, Fig. 3):

- the **graft** surface: circles every ``height_step_mm`` (1 mm) in height and every
  ``angle_step_deg`` (1°) around, neighbours joined by triangles; vertices inside a
  fenestration or scallop removed, and the vertices left on the hole's rim moved onto the
  designed edge so the hole has a clean boundary of the designed size;
- one **stent** wire per segment: the paper's sine-wave vertices
  ``[r cos(2 pi i/N_v), r sin(2 pi i/N_v), h' sin(2 pi i N_s/N_v)/2]`` with
  ``r = r_n + (r_x - r_n)(z + h'/2)/h'``, wires that would cross a fenestration or scallop
  moved onto its nearest edge, swept into a tube of the wire diameter;
- one **marker** solid per marker, centred on the graft surface at its designed angle and
  height: a box (axial length x circumferential width x radial thickness) for the default
  ``bar`` shape, a union of ``k`` boxes for the other shapes
  (:mod:`stent_instantiation.geometry.marker_shapes`).

All coordinates are in the graft frame (mm). Every part keeps what later stages need to
deform it: the design height and angle of every graft vertex, each stent's wire path and
each marker's segment and type.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from stent_instantiation.geometry.design import Design
from stent_instantiation.geometry.holes import TWO_PI, EllipticHole, wrap_angle

#: Export formats supported by :func:`export_mesh`, by file suffix.
EXPORT_FORMATS = (".ply", ".stl", ".obj")
#: Part colours (RGBA) in exported .ply files.
PART_COLORS = {
    "graft": (200, 200, 210, 255),
    "stent": (90, 90, 100, 255),
    "marker": (230, 180, 40, 255),
}
#: Faces smaller than this (mm²) after moving rim vertices onto a hole edge are dropped.
_DEGENERATE_AREA_MM2 = 1e-10


@dataclass(frozen=True)
class GraftSurface:
    """The graft fabric surface.

    Attributes:
        vertices: ``(V, 3)`` positions (mm, graft frame).
        faces: ``(F, 3)`` vertex indices, counter-clockwise seen from outside.
        height_mm: ``(V,)`` design height of every vertex (mm).
        angle_rad: ``(V,)`` design angle of every vertex (rad, [0, 2 pi)).
        edge_hole: ``(V,)`` index into ``Design.holes`` of the hole whose edge the vertex
            lies on, -1 for grid vertices.
        grid_shape: (rows, columns) of the full grid before holes were cut.
    """

    vertices: np.ndarray
    faces: np.ndarray
    height_mm: np.ndarray
    angle_rad: np.ndarray
    edge_hole: np.ndarray
    grid_shape: tuple[int, int]


@dataclass(frozen=True)
class StentWire:
    """One stent segment's sine-wave wire.

    Attributes:
        segment: segment index.
        path: ``(N_v, 3)`` closed wire path (mm, graft frame), the paper's vertices.
        moved: ``(N_v,)`` True where a vertex was moved onto a hole edge.
        vertices: ``(N_v * K, 3)`` tube surface vertices (mm).
        faces: ``(2 N_v K, 3)`` tube faces, counter-clockwise seen from outside.
    """

    segment: int
    path: np.ndarray
    moved: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class MarkerSolid:
    """One marker's solid: the ``k`` boxes of its shape (``k = 1`` for a bar).

    Attributes:
        segment: segment index.
        type: marker type.
        center: ``(3,)`` centre (mm, graft frame), on the graft surface.
        vertices: ``(8 k, 3)`` box corners (mm), 8 per box.
        faces: ``(12 k, 3)`` faces, counter-clockwise seen from outside.
    """

    segment: int
    type: int
    center: np.ndarray
    vertices: np.ndarray
    faces: np.ndarray


@dataclass(frozen=True)
class StentGraftMesh:
    """The labelled parts of a stent graft mesh (graft frame, mm)."""

    design_name: str
    graft: GraftSurface
    stents: tuple[StentWire, ...]
    markers: tuple[MarkerSolid, ...]
    resolution: tuple[float, float] = field(default=(1.0, 1.0))

    def parts(self) -> Iterator[tuple[str, str, np.ndarray, np.ndarray]]:
        """Yield ``(name, kind, vertices, faces)`` for every part."""
        yield "graft", "graft", self.graft.vertices, self.graft.faces
        for s in self.stents:
            yield f"stent_{s.segment:02d}", "stent", s.vertices, s.faces
        for m in self.markers:
            yield f"marker_{m.segment:02d}_{m.type}", "marker", m.vertices, m.faces

    def to_trimesh(self, kinds: tuple[str, ...] = ("graft", "stent", "marker")) -> trimesh.Trimesh:
        """All parts of the given kinds in one mesh, faces coloured by kind."""
        verts, faces, colors = [], [], []
        offset = 0
        for _, kind, v, f in self.parts():
            if kind not in kinds:
                continue
            verts.append(v)
            faces.append(f + offset)
            colors.append(np.tile(PART_COLORS[kind], (len(f), 1)))
            offset += len(v)
        if not verts:
            raise ValueError(f"kinds={kinds!r} selects no part (use graft, stent, marker)")
        return trimesh.Trimesh(
            np.concatenate(verts),
            np.concatenate(faces),
            face_colors=np.concatenate(colors).astype(np.uint8),
            process=False,
        )

    def to_scene(self) -> trimesh.Scene:
        """A scene with one named geometry per part (kept as groups in .obj files)."""
        scene = trimesh.Scene()
        for name, kind, v, f in self.parts():
            mesh = trimesh.Trimesh(v, f, process=False)
            mesh.visual.face_colors = PART_COLORS[kind]
            scene.add_geometry(mesh, geom_name=name, node_name=name)
        return scene

    def counts(self) -> dict[str, int]:
        """Vertex and face counts per kind of part."""
        return {
            "graft_vertices": len(self.graft.vertices),
            "graft_faces": len(self.graft.faces),
            "stent_vertices": sum(len(s.vertices) for s in self.stents),
            "stent_faces": sum(len(s.faces) for s in self.stents),
            "marker_vertices": sum(len(m.vertices) for m in self.markers),
            "marker_faces": sum(len(m.faces) for m in self.markers),
        }


# --------------------------------------------------------------------------- graft
def graft_grid(
    design: Design, height_step_mm: float = 1.0, angle_step_deg: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Heights ``(rows,)`` (mm) and angles ``(cols,)`` (rad) of the full graft grid.

    Rows are every ``height_step_mm`` from 0, plus the graft height when it is not a
    multiple of the step; columns every ``angle_step_deg`` around (360 must divide).
    """
    if height_step_mm <= 0.0:
        raise ValueError(f"height_step_mm must be > 0, got {height_step_mm!r}")
    n_cols = round(360.0 / angle_step_deg) if angle_step_deg > 0 else 0
    if n_cols < 3 or abs(n_cols * angle_step_deg - 360.0) > 1e-9:
        raise ValueError(f"angle_step_deg must divide 360 into >= 3 steps, got {angle_step_deg!r}")
    height = design.height_mm
    n_full = int(np.floor(height / height_step_mm + 1e-9))
    z = np.arange(n_full + 1) * height_step_mm
    if height - z[-1] > 1e-9:
        z = np.append(z, height)
    theta = np.arange(n_cols) * (TWO_PI / n_cols)
    return z, theta


def _surface_point(
    design: Design, hole: EllipticHole, s: np.ndarray, w: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Graft-surface (height, angle, radius) of unrolled hole coordinates (s, w)."""
    z = hole.center_height_mm + w
    r = design.graft_radius(z)
    theta = (hole.center_angle_rad + s / r) % TWO_PI
    return z, theta, r


def _hole_window(
    hole: EllipticHole,
    z_rows: np.ndarray,
    theta_cols: np.ndarray,
    r_rows: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Row and column indices of the grid around a hole (its bounding box plus one cell)."""
    step_z = np.max(np.diff(z_rows)) if len(z_rows) > 1 else 1.0
    step_t = theta_cols[1] - theta_cols[0]
    rows = np.flatnonzero(np.abs(z_rows - hole.center_height_mm) <= hole.semi_height_mm + step_z)
    if len(rows) == 0:
        return rows, rows
    lo, hi = max(rows[0] - 1, 0), min(rows[-1] + 1, len(z_rows) - 1)
    rows = np.arange(lo, hi + 1)
    half = hole.semi_width_mm / np.min(r_rows[rows]) + 2.0 * step_t
    if half >= np.pi:
        cols = np.arange(len(theta_cols))
    else:
        cols = np.flatnonzero(np.abs(wrap_angle(theta_cols - hole.center_angle_rad)) <= half)
    return rows, cols


def build_graft_surface(
    design: Design, height_step_mm: float = 1.0, angle_step_deg: float = 1.0
) -> GraftSurface:
    """The graft surface with fenestration and scallop holes (see module docstring)."""
    z_rows, theta_cols = graft_grid(design, height_step_mm, angle_step_deg)
    n_rows, n_cols = len(z_rows), len(theta_cols)
    r_rows = design.graft_radius(z_rows)
    zz = np.repeat(z_rows, n_cols)
    tt = np.tile(theta_cols, n_rows)
    rr = np.repeat(r_rows, n_cols)

    # Quad q = k * n_cols + j joins rows k, k+1 and columns j, j+1 (wrapping): triangle
    # q = (v00, v01, v11) and triangle n_quads + q = (v00, v11, v10), counter-clockwise
    # seen from outside (the normal (d/dtheta) x (d/dz) points away from the axis).
    k = np.arange(n_rows - 1)[:, None]
    j = np.arange(n_cols)[None, :]
    v00 = (k * n_cols + j).ravel()
    v01 = (k * n_cols + (j + 1) % n_cols).ravel()
    v10 = v00 + n_cols
    v11 = v01 + n_cols
    n_quads = len(v00)
    faces = np.concatenate([np.column_stack([v00, v01, v11]), np.column_stack([v00, v11, v10])])

    removed = np.zeros(len(zz), dtype=bool)
    face_removed = np.zeros(len(faces), dtype=bool)
    edge_hole = np.full(len(zz), -1, dtype=np.int64)
    for h_idx, hole in enumerate(design.holes):
        rows, cols = _hole_window(hole, z_rows, theta_cols, r_rows)
        if len(rows) == 0 or len(cols) == 0:
            continue
        cand = (rows[:, None] * n_cols + cols[None, :]).ravel()
        s, w = hole.unrolled(zz[cand], tt[cand], rr[cand])
        inside_c = hole.contains(s, w)
        if not inside_c.any():
            continue
        inside = np.zeros(len(zz), dtype=bool)
        inside[cand[inside_c]] = True
        quad_rows = rows[rows < n_rows - 1]
        quads = (quad_rows[:, None] * n_cols + cols[None, :]).ravel()
        local = np.concatenate([quads, quads + n_quads])
        cut = local[inside[faces[local]].any(axis=1)]
        face_removed[cut] = True
        rim = np.zeros(len(zz), dtype=bool)
        rim[faces[cut].ravel()] = True
        rim &= ~inside
        s_r, w_r = hole.unrolled(zz[rim], tt[rim], rr[rim])
        s_new, w_new = hole.project_radially(s_r, w_r)
        zz[rim], tt[rim], rr[rim] = _surface_point(design, hole, s_new, w_new)
        edge_hole[rim] = h_idx
        removed |= inside

    vertices = np.column_stack([rr * np.cos(tt), rr * np.sin(tt), zz])
    # Moving rim vertices onto the edge can collapse a triangle; drop those (zero area).
    on_edge = edge_hole >= 0
    near = np.flatnonzero(~face_removed & on_edge[faces].any(axis=1))
    tri = vertices[faces[near]]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    face_removed[near[area <= _DEGENERATE_AREA_MM2]] = True
    faces = faces[~face_removed]

    keep = ~removed
    remap = np.full(len(zz), -1, dtype=np.int64)
    remap[keep] = np.arange(int(keep.sum()))
    return GraftSurface(
        vertices=vertices[keep],
        faces=remap[faces],
        height_mm=zz[keep],
        angle_rad=tt[keep],
        edge_hole=edge_hole[keep],
        grid_shape=(n_rows, n_cols),
    )


# --------------------------------------------------------------------------- stents
def stent_path(design: Design, segment: int) -> tuple[np.ndarray, np.ndarray]:
    """The paper's stent vertices of one segment, moved off holes.

    Returns:
        ``(N_v, 3)`` wire path (mm, graft frame) and ``(N_v,)`` mask of moved vertices.
    """
    seg = design.segments[segment]
    i = np.arange(seg.vertices)
    theta = TWO_PI * i / seg.vertices
    z_local = seg.height_mm * np.sin(TWO_PI * i * seg.sine_cycles / seg.vertices) / 2.0
    z = seg.center_height_mm + z_local
    moved = np.zeros(seg.vertices, dtype=bool)
    for hole in design.holes:
        s, w = hole.unrolled(z, theta, design.graft_radius(z))
        inside = hole.contains(s, w)
        if not inside.any():
            continue
        s_e, w_e = hole.nearest_edge_point(s[inside], w[inside])
        z_e, t_e, _ = _surface_point(design, hole, s_e, w_e)
        z[inside], theta[inside] = z_e, t_e
        moved |= inside
    r = seg.stent_radius(z - seg.center_height_mm)
    return np.column_stack([r * np.cos(theta), r * np.sin(theta), z]), moved


def tube_mesh(path: np.ndarray, radius_mm: float, sides: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube of ``radius_mm`` around a closed polyline ``path`` ``(N, 3)``.

    Cross-sections are oriented with the radial direction of the graft (away from the
    z axis), so the tube does not twist. Returns ``(N * sides, 3)`` vertices and
    ``(2 N sides, 3)`` faces, counter-clockwise seen from outside.
    """
    n = len(path)
    tangent = np.roll(path, -1, axis=0) - np.roll(path, 1, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    radial = np.column_stack([path[:, 0], path[:, 1], np.zeros(n)])
    normal = radial - np.sum(radial * tangent, axis=1, keepdims=True) * tangent
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    binormal = np.cross(tangent, normal)
    phi = TWO_PI * np.arange(sides) / sides
    ring = (
        np.cos(phi)[None, :, None] * normal[:, None, :]
        + np.sin(phi)[None, :, None] * (binormal[:, None, :])
    )
    vertices = (path[:, None, :] + radius_mm * ring).reshape(-1, 3)
    i = np.arange(n)[:, None]
    k = np.arange(sides)[None, :]
    a = (i * sides + k).ravel()
    b = (i * sides + (k + 1) % sides).ravel()
    c = (((i + 1) % n) * sides + (k + 1) % sides).ravel()
    d = (((i + 1) % n) * sides + k).ravel()
    faces = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    return vertices, faces


# --------------------------------------------------------------------------- markers
_BOX = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
_BOX_VERTICES = np.asarray(_BOX.vertices, dtype=float)
_BOX_FACES = np.asarray(_BOX.faces, dtype=np.int64)


def marker_boxes(centers: np.ndarray, size_mm: tuple[float, float, float]) -> np.ndarray:
    """``(m, 8, 3)`` corners of marker boxes centred at ``centers`` ``(m, 3)`` (mm).

    Box axes: radial (thickness), circumferential (width), axial (length), with
    ``size_mm = (length, width, thickness)``. Faces are ``_BOX_FACES`` for every box.
    """
    length, width, thickness = size_mm
    theta = np.arctan2(centers[:, 1], centers[:, 0])
    e_r = np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])
    e_t = np.column_stack([-np.sin(theta), np.cos(theta), np.zeros_like(theta)])
    e_z = np.tile([0.0, 0.0, 1.0], (len(centers), 1))
    basis = np.stack([e_r * thickness, e_t * width, e_z * length], axis=1)  # (m, 3, 3)
    return centers[:, None, :] + np.einsum("vk,mkd->mvd", _BOX_VERTICES, basis)


def box_faces(k: int) -> np.ndarray:
    """``(12 k, 3)`` faces of ``k`` boxes whose corners are stacked 8 per box."""
    return (_BOX_FACES[None, :, :] + 8 * np.arange(k)[:, None, None]).reshape(-1, 3)


def local_marker_corners(design: Design) -> list[np.ndarray]:
    """Per marker type, ``(8 k, 3)`` corners of its shape's boxes (mm) in marker axes.

    Columns are the marker's (radial, circumferential, axial) axes, the order of the box
    axes of :func:`marker_boxes` and of ``Deployment.marker_axes``, so a solid is
    ``center + corners @ axes`` with ``axes (3, 3)`` rows radial, circumferential, axial.
    """
    return [
        design.marker_local_boxes(j)[:, :, ::-1].reshape(-1, 3) for j in range(len(design.markers))
    ]


def place_marker_solids(
    design: Design,
    centers: np.ndarray,
    axes: np.ndarray,
    segments: np.ndarray,
    types: np.ndarray,
) -> tuple[MarkerSolid, ...]:
    """Marker solids of the design's shapes at given centres and orientations.

    Args:
        design: the design (its marker shapes and sizes).
        centers: ``(M, 3)`` marker centres (mm).
        axes: ``(M, 3, 3)`` marker axes, rows radial, circumferential, axial (unit).
        segments: ``(M,)`` segment of each marker.
        types: ``(M,)`` marker type of each marker.
    """
    local = local_marker_corners(design)
    out = []
    for k in range(len(centers)):
        t = int(types[k])
        corners = centers[k][None, :] + np.einsum("vk,kd->vd", local[t], axes[k])
        out.append(
            MarkerSolid(int(segments[k]), t, centers[k], corners, box_faces(len(local[t]) // 8))
        )
    return tuple(out)


def surface_axes(points_graft: np.ndarray) -> np.ndarray:
    """``(k, 3, 3)`` marker axes (rows radial, circumferential, axial) of surface points."""
    theta = np.arctan2(points_graft[:, 1], points_graft[:, 0])
    e_r = np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])
    e_t = np.column_stack([-np.sin(theta), np.cos(theta), np.zeros_like(theta)])
    e_z = np.tile([0.0, 0.0, 1.0], (len(theta), 1))
    return np.stack([e_r, e_t, e_z], axis=1)


# --------------------------------------------------------------------------- all
def build_mesh(
    design: Design,
    height_step_mm: float = 1.0,
    angle_step_deg: float = 1.0,
    tube_sides: int = 8,
) -> StentGraftMesh:
    """Build the full-resolution reference mesh of a design (graft frame, mm)."""
    graft = build_graft_surface(design, height_step_mm, angle_step_deg)
    stents = []
    for seg in design.segments:
        path, moved = stent_path(design, seg.index)
        v, f = tube_mesh(path, design.stent_wire_diameter_mm / 2.0, tube_sides)
        stents.append(StentWire(seg.index, path, moved, v, f))
    centers = design.all_markers().reshape(-1, 3)
    n_types = len(design.markers)
    if not design.plain_markers:
        idx = np.arange(len(centers))
        markers = place_marker_solids(
            design,
            centers,
            surface_axes(centers),
            idx // n_types,
            np.array([design.markers[i % n_types].type for i in idx]),
        )
        return StentGraftMesh(
            design.name, graft, tuple(stents), markers, (height_step_mm, angle_step_deg)
        )
    boxes = marker_boxes(centers, design.marker_size_mm)
    markers = tuple(
        MarkerSolid(
            segment=idx // n_types,
            type=design.markers[idx % n_types].type,
            center=centers[idx],
            vertices=boxes[idx],
            faces=_BOX_FACES,
        )
        for idx in range(len(centers))
    )
    return StentGraftMesh(
        design.name, graft, tuple(stents), markers, (height_step_mm, angle_step_deg)
    )


def export_mesh(mesh: StentGraftMesh, path: str | Path) -> Path:
    """Write the mesh to a file; returns the path written (its folder is created).

    ``.ply`` / ``.stl``: one mesh (``.ply`` coloured by part); ``.obj``: one named group
    per part.

    Raises:
        ValueError: another file suffix (:data:`EXPORT_FORMATS`).
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in EXPORT_FORMATS:
        raise ValueError(
            f"mesh file {str(path)!r}: unsupported format {suffix!r} "
            f"(use one of {', '.join(EXPORT_FORMATS)})"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    if suffix == ".obj":
        mesh.to_scene().export(path, file_type="obj", include_texture=False)
    else:
        mesh.to_trimesh().export(path, file_type=suffix[1:])
    return path
